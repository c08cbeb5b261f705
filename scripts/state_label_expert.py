"""The memoryless expert: execute the state-based labels themselves, closed loop.

    .venv/bin/python scripts/state_label_expert.py --split simple_test --scenes 0 24 [--planner landmark] \
        [--out outputs/state_label_expert.json]

A policy that imitated ``HandoverPlanner.label`` perfectly would act as this expert does: each step it
executes the label planned afresh from the current state (no memory of an earlier plan), and once the label
says close, it runs the shared post-grasp script (``post_grasp.PostGrasp``) open-loop, as the policy's grasp
rule does. Its S, T and AS are the ceiling of what imitating these labels can reach. Prints HandoverSim's
one-line summary and writes the episodes as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="simple_test")
    ap.add_argument("--scenes", type=int, nargs=2, default=[0, 24], metavar=("START", "STOP"))
    ap.add_argument("--planner", default="landmark", help="destination | dense | landmark")
    ap.add_argument("--out", type=Path, default=Path("outputs/state_label_expert.json"))
    a = ap.parse_args(argv)
    import gymnasium as gym
    import torch
    from tqdm import tqdm

    import genh2r_plugin  # noqa: F401  (registers the task)
    from genh2r_plugin.demos.planners import HandoverPlanner, PlannerConfig
    from genh2r_plugin.sim.metrics import EpisodeResult, compute_metrics
    from genh2r_plugin.sim.rules import Outcome

    torch.set_num_threads(1)
    env = gym.make("GenH2R-Handover-v0", split=a.split, camera="raycast")
    episodes = []
    for scene in tqdm(range(*a.scenes), desc=f"memoryless {a.planner} on {a.split}", unit="scene"):
        env.reset(options={"scene_index": scene})
        expert = HandoverPlanner(env, PlannerConfig(a.planner))
        u, closed_at, phases = env.unwrapped, None, {}
        while True:
            if closed_at is None:
                label = expert.label()
                phases[label.phase] = phases.get(label.phase, 0) + 1
                if label.phase == "close":
                    closed_at, hand = 0, expert.hand_center_now()
            if closed_at is not None:
                action = expert.cfg.post_grasp.action(u.tcp_world_pose(0), closed_at, hand)
                closed_at += 1
            else:
                action = label.action
            *_, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        episodes.append(
            {
                "scene_index": scene,
                "outcome": Outcome(int(info["outcome"])).label,
                "time": float(info["outcome_time"]),
                "label_phases": phases,
            }
        )
    env.close()
    metrics = compute_metrics([EpisodeResult(e["outcome"], e["time"]) for e in episodes])
    print(metrics.summary())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    result = {"split": a.split, "planner": a.planner, "metrics": metrics.to_dict(), "episodes": episodes}
    a.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

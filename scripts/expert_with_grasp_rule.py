"""The genh2r policy's grasp rule on the expert's approach: does the rule itself grasp and hold?

    .venv/bin/python scripts/expert_with_grasp_rule.py [--split simple_test] [--scenes 24] \
        [--planner landmark] [--closing-region-z LO HI] [--closing-region-half-y Y] \
        [--out outputs/expert_with_grasp_rule.json]

A learned policy's failures mix two things: where its network drives the gripper, and when its grasp rule
closes. This separates them. The expert drives (it knows the object and the hand), but the moment to
close is the policy's: a ``GenH2RPolicy`` acts through its own ``select_action``, with its network's
output replaced by the expert's motion, so the rule (``grasp_min_points`` object points in the closing
region) closes the gripper and the policy's post-grasp script (close, back out, carry) follows.
Beside it, the expert alone on the same scenes. Prints a table of outcomes and writes JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

OUTCOMES = ("success", "hand_contact", "drop", "timeout")


def run(env, scene: int, planner: str, cfg, with_rule: bool) -> dict:
    """One episode. ``with_rule``: a ``GenH2RPolicy`` acts, its network's output replaced by the expert's
    motion, so its own ``select_action`` decides when to close (the rule) and what follows (post-grasp)."""
    from genh2r_plugin.demos.planners import HandoverPlanner, PlannerConfig
    from genh2r_plugin.observation import policy_observation
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy
    from genh2r_plugin.policies.genh2r.processor_genh2r import network_batch
    from genh2r_plugin.sim.rules import Outcome

    obs, info = env.reset(options={"scene_index": scene})
    expert = HandoverPlanner(env, PlannerConfig(planner))
    policy = GenH2RPolicy(cfg)
    motion = torch.zeros(1, 6)
    policy._network = lambda *args: (motion, None)  # the expert drives; everything else is the policy's
    fired, t = None, 0
    while True:
        if with_rule and fired is None and policy._grasp_step is not None and policy._grasp_step[0] >= 0:
            fired = t - 1  # the rule fired at the previous frame
        if not with_rule:
            action = expert.act()
        else:
            if fired is None:  # the expert only plans while it still drives
                motion = torch.from_numpy(np.asarray(expert.act()[:6], np.float32))[None]
            seen = policy_observation(env, obs)
            action = policy.select_action(network_batch(seen["pointcloud"], seen["agent_pos"]))[0].numpy()
        obs, _, term, trunc, info = env.step(action)
        t += 1
        if term or trunc:
            break
    return {"scene_index": scene, "outcome": Outcome(int(info["outcome"])).label, "rule_fired_at": fired}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="simple_test")
    ap.add_argument("--scenes", type=int, default=24, help="scenes 0..N-1 of the split")
    ap.add_argument("--planner", default="landmark", choices=["destination", "dense", "landmark"])
    ap.add_argument("--closing-region-z", type=float, nargs=2, metavar=("LO", "HI"), help="metres, TCP frame")
    ap.add_argument("--closing-region-half-y", type=float)
    ap.add_argument("--out", type=Path, default=Path("outputs/expert_with_grasp_rule.json"))
    a = ap.parse_args(argv)
    if a.scenes < 1:
        raise SystemExit(f"--scenes must be >= 1, got {a.scenes}")
    import gymnasium as gym

    import genh2r_plugin  # noqa: F401  (registers the task)
    from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig

    region = {}
    if a.closing_region_z is not None:
        region["closing_region_z"] = tuple(a.closing_region_z)
    if a.closing_region_half_y is not None:
        region["closing_region_half_y"] = a.closing_region_half_y
    from lerobot.configs import FeatureType, PolicyFeature

    n = 1024
    features = {
        "observation.pointcloud": PolicyFeature(FeatureType.STATE, (n, 4)),
        "observation.state": PolicyFeature(FeatureType.STATE, (16,)),
    }
    action = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    cfg = GenH2RConfig(input_features=features, output_features=action, device="cpu", num_points=n, **region)
    torch.set_num_threads(1)
    env = gym.make("GenH2R-Handover-v0", split=a.split, camera="raycast", num_points=cfg.num_points)
    rows = {}
    for name, with_rule in (("expert alone", False), ("expert + policy's grasp rule", True)):
        rows[name] = [
            run(env, s, a.planner, cfg, with_rule) for s in tqdm(range(a.scenes), desc=name, unit="scene")
        ]
    env.close()
    print(
        f"\n{a.planner} on {a.scenes} {a.split} scenes; closing region z {cfg.closing_region_z}, "
        f"|y| < {cfg.closing_region_half_y}, |x| < {cfg.closing_region_half_x}, {cfg.grasp_min_points} points"
    )
    print(f"{'':>30}" + "".join(f"{o:>14}" for o in OUTCOMES))
    summary = {}
    for name, episodes in rows.items():
        counts = Counter(e["outcome"] for e in episodes)
        summary[name] = {o: 100.0 * counts[o] / len(episodes) for o in OUTCOMES}
        print(f"{name:>30}" + "".join(f"{summary[name][o]:>13.1f}%" for o in OUTCOMES))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(
        json.dumps(
            {
                "split": a.split,
                "planner": a.planner,
                "scenes": a.scenes,
                "closing_region": {
                    "z": list(cfg.closing_region_z),
                    "half_y": cfg.closing_region_half_y,
                    "half_x": cfg.closing_region_half_x,
                    "min_points": cfg.grasp_min_points,
                },
                "summary": summary,
                "episodes": rows,
            },
            indent=1,
        )
    )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

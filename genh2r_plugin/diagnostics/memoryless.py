"""The memoryless expert: execute the state-based labels themselves, closed loop.

A policy that imitated ``HandoverPlanner.label`` perfectly would act as this expert does (the planner with
``act_by_label``): each step it executes the label planned afresh from the current state (no memory of an
earlier plan), and once the label says close, it runs the shared post-grasp script
(``post_grasp.PostGrasp``) open loop, as the policy's grasp rule does. Its S, T and AS are the ceiling of
what imitating these labels can reach.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ..constants import ENV_ID
from ..demos.planners import LABEL_REACH, PLANNERS, HandoverPlanner, PlannerConfig
from ..sim.metrics import EpisodeResult, compute_metrics
from ..sim.rules import Outcome


def run_episode(env, scene: int, cfg: PlannerConfig) -> dict:
    """One episode of the planner executing its own state-based labels (``act_by_label``)."""
    env.reset(options={"scene_index": scene})
    expert = HandoverPlanner(env, replace(cfg, act_by_label=True))
    phases: dict[str, int] = {}
    while True:
        label = None
        if expert.phase != "post_grasp":
            label = expert.label()
            phases[label.phase] = phases.get(label.phase, 0) + 1
        *_, terminated, truncated, info = env.step(expert.act(label))
        if terminated or truncated:
            break
    return {
        "scene_index": scene,
        "outcome": Outcome(int(info["outcome"])).label,
        "time": float(info["outcome_time"]),
        "label_phases": phases,
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--split", default="simple_test")
    ap.add_argument("--scenes", type=int, nargs=2, default=[0, 24], metavar=("START", "STOP"))
    ap.add_argument("--planner", default="landmark", choices=PLANNERS)
    ap.add_argument(
        "--label-lead", type=int, default=1, help="the waypoint of the fresh path a reach label steps to"
    )
    ap.add_argument(
        "--label-reach",
        default="straight",
        choices=LABEL_REACH,
        help="the reach label: straight (the version-5 experts'), clear, or along the path",
    )
    ap.add_argument(
        "--guard-step",
        action=argparse.BooleanOptionalAction,
        default=PlannerConfig.guard_step,
        help="the hand guard checks the arm where a straight or clear reach step would take it, not where "
        "it is (PlannerConfig.guard_step; the default since experts version 6). Version 5's experts: "
        "--no-guard-step --step-clearance 0.01",
    )
    ap.add_argument(
        "--step-clearance",
        type=float,
        default=PlannerConfig.step_clearance,
        help="metres from where the hand will be at which the guard backs the arm away",
    )
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/memoryless.json"))


def run(a: argparse.Namespace) -> dict:
    import gymnasium as gym
    import torch
    from tqdm import tqdm

    start, stop = a.scenes
    if not 0 <= start < stop:
        raise ValueError(f"--scenes START STOP must satisfy 0 <= START < STOP, got {start} {stop}")
    if a.step_clearance < 0:
        raise ValueError(f"--step-clearance must be >= 0 metres (0: no guard), got {a.step_clearance}")
    # a bad value fails before the env starts
    cfg = PlannerConfig(
        a.planner,
        label_lead=a.label_lead,
        label_reach=a.label_reach,
        guard_step=a.guard_step,
        step_clearance=a.step_clearance,
    )
    torch.set_num_threads(1)
    env = gym.make(ENV_ID, split=a.split, camera="raycast")
    scenes = tqdm(range(start, stop), desc=f"memoryless {a.planner} on {a.split}", unit="scene")
    episodes = [run_episode(env, s, cfg) for s in scenes]
    env.close()
    metrics = compute_metrics([EpisodeResult(e["outcome"], e["time"]) for e in episodes])
    print(metrics.summary())
    return {
        "split": a.split,
        "planner": a.planner,
        "label_lead": a.label_lead,
        "label_reach": a.label_reach,
        "guard_step": a.guard_step,
        "step_clearance": a.step_clearance,
        "metrics": metrics.to_dict(),
        "episodes": episodes,
    }

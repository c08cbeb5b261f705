"""The genh2r policy's grasp rule on the expert's approach: does the rule itself grasp and hold?

A learned policy's failures mix two things: where its network drives the gripper, and when its grasp rule
closes. This separates them. The expert drives (it knows the object and the hand), but the moment to close
is the policy's: an ``ExpertDrivenPolicy`` acts through the policy's own ``select_action``, its network
replaced by the expert's motion (``GenH2RPolicy.network_action``), so the rule (``grasp_min_points`` object
points in the closing region) closes the gripper and the policy's post-grasp script (close, back out,
carry) follows. Beside it, the expert alone on the same scenes.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from ..constants import ENV_ID
from ..demos.planners import PLANNERS, HandoverPlanner, PlannerConfig
from ..observation import policy_observation
from ..policies.genh2r.modeling_genh2r import GenH2RPolicy
from ..policies.genh2r.processor_genh2r import network_batch
from ..sim.rules import Outcome
from .labels import add_region_arguments, closing_region, region_config

OUTCOMES = ("success", "hand_contact", "drop", "timeout")
NUM_POINTS = 1024


class ExpertDrivenPolicy(GenH2RPolicy):
    """The policy with the expert's motion in place of its network: its tracker, grasp rule and
    post-grasp script run as they do in ``lerobot-eval``."""

    motion = torch.zeros(1, 6)

    def network_action(self, pc, tcp, past=None, past_tcp=None, motion=None, state=None, previous=None):
        return self.motion


def run_episode(env, scene: int, planner: str, policy: ExpertDrivenPolicy | None) -> dict:
    """One episode: the expert alone (``policy`` None), or driving an ``ExpertDrivenPolicy``."""
    obs, info = env.reset(options={"scene_index": scene})
    expert = HandoverPlanner(env, PlannerConfig(planner))
    if policy is not None:
        policy.reset()
    fired, t = None, 0
    while True:
        if policy is not None and fired is None and policy.grasp_started(0):
            fired = t - 1  # the rule fired at the previous frame
        if policy is None:
            action = expert.act()
        else:
            if fired is None:  # the expert only plans while it still drives
                policy.motion = torch.from_numpy(np.asarray(expert.act()[:6], np.float32))[None]
            seen = policy_observation(env, obs)
            action = policy.select_action(network_batch(seen["pointcloud"], seen["agent_pos"]))[0].numpy()
        obs, _, term, trunc, info = env.step(action)
        t += 1
        if term or trunc:
            break
    return {"scene_index": scene, "outcome": Outcome(int(info["outcome"])).label, "rule_fired_at": fired}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--split", default="simple_test")
    ap.add_argument("--scenes", type=int, default=24, help="N scenes of the split, from --start")
    ap.add_argument("--start", type=int, default=0, help="the first scene (tune on a training split's)")
    ap.add_argument("--planner", default="landmark", choices=PLANNERS)
    add_region_arguments(ap)
    ap.add_argument(
        "--no-expert-alone",
        action="store_true",
        help="only the rule's episodes (the expert's own on the same scenes are in an earlier report)",
    )
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/grasp_rule.json"))


def run(a: argparse.Namespace) -> dict:
    if a.scenes < 1 or a.start < 0:
        raise ValueError(f"--scenes must be >= 1 and --start >= 0, got {a.scenes} and {a.start}")
    import gymnasium as gym
    from tqdm import tqdm

    cfg = region_config(a, NUM_POINTS)
    torch.set_num_threads(1)
    env = gym.make(ENV_ID, split=a.split, camera="raycast", num_points=NUM_POINTS)
    policy = ExpertDrivenPolicy(cfg).eval()
    rows = {}
    arms = (("expert alone", None), ("expert + policy's grasp rule", policy))
    for name, driven in arms[1:] if a.no_expert_alone else arms:
        scenes = tqdm(range(a.start, a.start + a.scenes), desc=name, unit="scene")
        rows[name] = [run_episode(env, s, a.planner, driven) for s in scenes]
    env.close()
    print(
        f"\n{a.planner} on {a.split} scenes {a.start}-{a.start + a.scenes - 1}; "
        f"closing region z {cfg.closing_region_z}, "
        f"|y| < {cfg.closing_region_half_y}, |x| < {cfg.closing_region_half_x}, {cfg.grasp_min_points} points"
        + (
            f"; or z {cfg.still_region_z} once a step moves under {cfg.still_translation} m"
            if cfg.still_region_z is not None
            else ""
        )
    )
    print(f"{'':>30}" + "".join(f"{o:>14}" for o in OUTCOMES))
    summary = {}
    for name, episodes in rows.items():
        counts = Counter(e["outcome"] for e in episodes)
        summary[name] = {o: 100.0 * counts[o] / len(episodes) for o in OUTCOMES}
        print(f"{name:>30}" + "".join(f"{summary[name][o]:>13.1f}%" for o in OUTCOMES))
    return {
        "split": a.split,
        "planner": a.planner,
        "scenes": a.scenes,
        "start": a.start,
        "closing_region": closing_region(cfg),
        "summary": summary,
        "episodes": rows,
    }

"""Where a checkpoint's open-loop action error lies: by how near the object and the hand are to the gripper.

``genh2r-imitation-error`` gives one number per dataset. This splits it. The checkpoint runs on each
frame of the first ``--episodes`` successful episodes of a dataset before the expert's close, as
``genh2r-diagnose rollout`` runs it open loop (the stored flow it was trained on). Each frame is binned by
the distance from the TCP to the nearest seen object point, and again to the nearest hand point. For
each bin the table gives:

- its share of the frames;
- the policy's error (the training loss, point matching, mm), and its translation (mm) and rotation
  (degrees) parts;
- the policy's error with its translation replaced by the label's, and with its rotation replaced by the
  label's (what a policy perfect in that part alone would score), and the rotation it commands beside the
  label's (degrees a step): which part of the action it has not learnt;
- the error of the mean expert action over all the frames (a policy that learnt nothing of the scene);
- the error of the bin's own mean action (a policy that knows only how near things are);
- how many of SA1's centres the checkpoint's sampling puts within ``sa1_near_radius`` (10 cm) of the TCP:
  how much of what the network resolves finely is near the gripper (``policy.sa1_near_centres``).

A bin where the policy is no better than its own mean action has learnt nothing there beyond the distance.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from ..motion import delta_to_matrix
from ..policies.genh2r.imitation_error import mean_action_error
from ..policies.genh2r.modeling_genh2r import (
    HAND_CHANNEL,
    OBJECT_CHANNEL,
    nearest_point_distance,
    point_matching_distance,
    rotation_angle,
)
from ..policies.genh2r.pointnet2 import gather
from .rollout import add_checkpoint_arguments, expert_episodes, open_loop_frames

BIN_EDGES_M = (0.05, 0.10, 0.20)  # nearest-point distance bins: < 5 cm, 5-10, 10-20, >= 20 cm or none seen


def bin_names() -> list[str]:
    cm = [f"{100 * e:g}" for e in BIN_EDGES_M]
    return (
        [f"< {cm[0]} cm"]
        + [f"{a}-{b} cm" for a, b in zip(cm[:-1], cm[1:], strict=True)]
        + [f">= {cm[-1]} cm or none"]
    )


def rotation_angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The angle between the rotations of (F, 4, 4) transforms, degrees."""
    return torch.rad2deg(rotation_angle(a, b))


def distance_bins(distance: np.ndarray) -> np.ndarray:
    """(F) each frame's ``bin_names`` index for its nearest-point distance (m)."""
    return np.digitize(distance, BIN_EDGES_M)


STEP_BINS = 5  # by_step: an episode's first five open-gripper frames one by one, then the rest


def step_bin_names() -> list[str]:
    return [f"step {i}" for i in range(STEP_BINS)] + [f"step {STEP_BINS}+"]


def step_bins(steps: np.ndarray) -> np.ndarray:
    """(F) each frame's ``step_bin_names`` index for its place among its episode's open-gripper frames:
    the labels turn the gripper most in an episode's first steps (docs/results_dagger.md, section 18)."""
    return np.minimum(steps, STEP_BINS)


def binned_table(
    which: np.ndarray, names: list[str], errors: dict[str, np.ndarray], expert: torch.Tensor, policy
) -> list[dict]:
    """One row per bin (frame i in bin ``which[i]`` of ``names``): its frame share, the mean of each
    per-frame error there, and the error there of the mean expert action of all the frames and of the
    bin's own frames."""
    rows = []
    for i, name in enumerate(names):
        keep = which == i
        row = {"bin": name, "frames": int(keep.sum()), "share": float(keep.mean()) if len(keep) else 0.0}
        row.update({k: (float(v[keep].mean()) if keep.any() else None) for k, v in errors.items()})
        here = expert[torch.from_numpy(keep)]
        for key, mean_of in (("mean_action_mm", expert), ("bin_mean_action_mm", here)):
            error = mean_action_error(mean_of, here, policy)
            row[key] = None if error is None else 1000 * error
        rows.append(row)
    return rows


@torch.no_grad()
def near_centre_count(policy, cloud: torch.Tensor) -> torch.Tensor:
    """(F) how many of SA1's centres ``policy`` samples within its ``sa1_near_radius`` of the TCP, per
    network-layout frame (F, N, 5)."""
    xyz = cloud[..., :3]
    chosen = torch.cat([policy.encoder.sa1.sample_centres(part) for part in xyz.split(256)])
    centres = gather(xyz, chosen)
    return (centres.norm(dim=-1) <= policy.config.sa1_near_radius).sum(-1)


def part_errors(delta: torch.Tensor, expert: torch.Tensor, points: torch.Tensor) -> dict[str, np.ndarray]:
    """Per frame (F, 6 actions): the point-matching error (mm) with the policy's translation replaced by
    the label's and with its rotation replaced by the label's, and the rotation angles (degrees) of the
    policy's action and of the label."""
    target = delta_to_matrix(expert)
    identity = torch.eye(4, dtype=delta.dtype).expand(len(delta), 4, 4)

    def error(action: torch.Tensor) -> np.ndarray:
        return 1000 * point_matching_distance(delta_to_matrix(action), target, points).numpy()

    return {
        "with_label_translation_mm": error(torch.cat([expert[:, :3], delta[:, 3:6]], -1)),
        "with_label_rotation_mm": error(torch.cat([delta[:, :3], expert[:, 3:6]], -1)),
        "policy_rotation_deg": rotation_angle_deg(delta_to_matrix(delta), identity).numpy(),
        "label_rotation_deg": rotation_angle_deg(target, identity).numpy(),
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    add_checkpoint_arguments(
        ap, "a dataset written by genh2r-generate (held-out or its own)", 40, "error_map.json"
    )


def run(a: argparse.Namespace) -> dict:
    if a.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
    from tqdm import tqdm

    from ..policies.genh2r.modeling_genh2r import GenH2RPolicy

    episodes = expert_episodes(a.root, a.episodes)
    if not episodes:
        raise ValueError(f"{a.root}: no successful episode to score")
    policy = GenH2RPolicy.from_pretrained(a.checkpoint).eval()
    parts = [open_loop_frames(policy, e) for e in tqdm(episodes, desc="open loop", unit="episode")]
    if any(p is None for p in parts):
        raise ValueError(f"{a.checkpoint}: the policy needs its past frames; this probe scores single frames")
    cloud = torch.cat([p.cloud for p in parts])
    delta, expert = torch.cat([p.delta for p in parts]), torch.cat([p.expert for p in parts])
    pred_m, expert_m = delta_to_matrix(delta), delta_to_matrix(expert)
    obj_d, hand_d = (nearest_point_distance(cloud, c).numpy() for c in (OBJECT_CHANNEL, HAND_CHANNEL))

    errors = {
        "policy_mm": 1000 * torch.cat([p.error for p in parts]).numpy(),
        "translation_mm": 1000 * (delta[:, :3] - expert[:, :3]).norm(dim=-1).numpy(),
        "rotation_deg": rotation_angle_deg(pred_m, expert_m).numpy(),
        "label_mm": 1000 * expert[:, :3].norm(dim=-1).numpy(),
        **part_errors(delta, expert, policy.gripper_points),
        "near_centres": near_centre_count(policy, cloud).numpy().astype(np.float64),
    }
    steps = np.concatenate([np.arange(len(p.frames)) for p in parts])
    tables = {
        "object": binned_table(distance_bins(obj_d), bin_names(), errors, expert, policy),
        "hand": binned_table(distance_bins(hand_d), bin_names(), errors, expert, policy),
        "step": binned_table(step_bins(steps), step_bin_names(), errors, expert, policy),
    }
    print(f"\n{a.checkpoint} on {len(episodes)} episodes of {a.root} ({len(expert)} frames before the close)")
    overall = {k: float(v.mean()) for k, v in errors.items()}
    overall["mean_action_mm"] = 1000 * mean_action_error(expert, expert, policy)
    print(f"all frames: policy {overall['policy_mm']:.1f} mm, mean action {overall['mean_action_mm']:.1f} mm")
    head = ["share", "policy", "transl.", "rot.", "label len", "w/ l. tr.", "w/ l. rot", "its rot."]
    head += ["label rot", "mean act.", "bin mean", "near SA1"]
    keys = [
        "policy_mm",
        "translation_mm",
        "rotation_deg",
        "label_mm",
        "with_label_translation_mm",
        "with_label_rotation_mm",
        "policy_rotation_deg",
        "label_rotation_deg",
        "mean_action_mm",
        "bin_mean_action_mm",
        "near_centres",
    ]
    titles = {
        "object": "the nearest object point",
        "hand": "the nearest hand point",
        "step": "the frame's step in its episode",
    }
    for name, rows in tables.items():
        print(
            f"\nby {titles[name]} (errors in mm, rotation in degrees; "
            "w/ l. tr., w/ l. rot: the policy's error with the label's translation, with the label's "
            "rotation)"
        )
        print(f"{'bin':>22} | " + " | ".join(f"{h:>9}" for h in head))
        for r in rows:
            cells = [f"{100 * r['share']:8.1f}%"] + [
                f"{r[k]:9.1f}" if r[k] is not None else f"{'-':>9}" for k in keys
            ]
            print(f"{r['bin']:>22} | " + " | ".join(cells))
    return {
        "checkpoint": str(a.checkpoint),
        "root": str(a.root),
        "episodes": len(episodes),
        "frames": len(expert),
        "overall": overall,
        "by_object_distance": tables["object"],
        "by_hand_distance": tables["hand"],
        "by_step": tables["step"],
    }

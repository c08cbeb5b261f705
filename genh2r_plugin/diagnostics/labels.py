"""What a dataset's labels let a one-frame policy learn, and where the policy's grasp rule would fire.

Two checks on the frames before the gripper closes:

1. Label noise, DART episodes against clean ones: the error of always answering the mean action, and the
   distance between consecutive labels of one episode (both the policy's point-matching loss, m). A label
   that jumps as far from one frame to the next as it lies from the mean is not a function of one frame
   that a network can fit: under DART the expert corrects the last random push it got.
2. The grasp rule on the expert's own clouds: the frame it first fires at, against the frame the expert
   closes at. Firing earlier closes on air in front of the object; never firing times out.
3. Step lengths, on a ``--labels replan`` dataset (which stores what was executed beside the label): the
   label's translation, the command executed, and how far the TCP then moved. The controller moves the
   TCP part of a command per step, and the planning expert's plan runs ahead of the arm, so its commands
   are longer than a step planned from where the arm is: a policy imitating the labels moves slower.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ..constants import OBS_POINTCLOUD
from ..motion import network_pointcloud
from ..observation import STATE_TCP_XYZ
from ..policies.genh2r.configuration_genh2r import GenH2RConfig, handover_config
from ..policies.genh2r.modeling_genh2r import closing_region_count
from .dataset import episode_records, first_close, gripper_open, read_frames
from .predictability import mean_action_error, point_error


def label_noise(action: np.ndarray, episode: np.ndarray, dart: np.ndarray) -> list[dict]:
    """Mean-action error and consecutive-label distance of DART, clean and all episodes."""
    label = torch.from_numpy(action[:, :6]).float()
    open_ = gripper_open(action)
    pairs = (episode[1:] == episode[:-1]) & open_[1:] & open_[:-1]
    step_error = point_error(label[1:], label[:-1]).numpy()
    rows = []
    for name, subset in (("DART", dart), ("clean", ~dart), ("all", np.ones_like(dart))):
        m = open_ & subset
        if not m.any():
            continue
        y = label[torch.from_numpy(m)]
        rows.append(
            {
                "subset": name,
                "episodes": int(np.unique(episode[m]).size),
                "frames": int(m.sum()),
                "mean_action_error": mean_action_error(y),
                "consecutive_label_distance": float(step_error[pairs & subset[1:]].mean()),
            }
        )
    return rows


def grasp_rule_offsets(action: np.ndarray, cloud: np.ndarray, episode: np.ndarray, cfg: GenH2RConfig) -> dict:
    """Per episode that closes: the first frame the rule fires minus the frame the expert closes at."""
    fires = (
        closing_region_count(network_pointcloud(torch.from_numpy(cloud)), cfg) >= cfg.grasp_min_points
    ).numpy()
    offsets = []
    for e in np.unique(episode):
        rows = np.flatnonzero(episode == e)
        close = first_close(action[rows])
        if close is None:
            continue
        hit = np.flatnonzero(fires[rows[: close + 1]])
        offsets.append(int(hit[0]) - close if len(hit) else None)
    fired = np.array([o for o in offsets if o is not None])
    n = max(len(offsets), 1)
    return {
        "episodes": len(offsets),
        "closing_region": closing_region(cfg),
        "never_fires": (len(offsets) - len(fired)) / n,
        "fires_more_than_2_frames_early": float((fired < -2).sum()) / n,
        "fires_within_2_frames": float(((fired >= -2) & (fired <= 0)).sum()) / n,
        "median_offset": float(np.median(fired)) if len(fired) else None,
        "offsets": offsets,
    }


def closing_region(cfg: GenH2RConfig) -> dict:
    return {
        "z": list(cfg.closing_region_z),
        "half_y": cfg.closing_region_half_y,
        "half_x": cfg.closing_region_half_x,
        "min_points": cfg.grasp_min_points,
        "still_z": None if cfg.still_region_z is None else list(cfg.still_region_z),
        "still_translation": cfg.still_translation,
    }


def add_region_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--closing-region-z", type=float, nargs=2, metavar=("LO", "HI"), help="metres, TCP frame")
    ap.add_argument("--closing-region-half-y", type=float)
    ap.add_argument("--grasp-min-points", type=int, help="object points in the region that close the gripper")
    ap.add_argument(
        "--still-region-z",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        help="the stillness-gated region (policy.still_region_z): it also closes once the motion is still",
    )
    ap.add_argument("--still-translation", type=float, help="metres a step: below it the motion is still")


def region_config(a: argparse.Namespace, num_points: int = 1024) -> GenH2RConfig:
    """The policy config for the task's observations with the grasp rule's closing region of the command
    line."""
    region = {}
    if a.closing_region_z is not None:
        region["closing_region_z"] = tuple(a.closing_region_z)
    if a.closing_region_half_y is not None:
        region["closing_region_half_y"] = a.closing_region_half_y
    if getattr(a, "grasp_min_points", None) is not None:
        if a.grasp_min_points < 1:
            raise ValueError(f"--grasp-min-points must be >= 1, got {a.grasp_min_points}")
        region["grasp_min_points"] = a.grasp_min_points
    if getattr(a, "still_region_z", None) is not None:
        region["still_region_z"] = tuple(a.still_region_z)
    if getattr(a, "still_translation", None) is not None:
        region["still_translation"] = a.still_translation
    return handover_config(num_points, **region)


def step_lengths(frames: dict[str, np.ndarray]) -> dict | None:
    """Median translation (m) of the label, of the executed command and of the TCP's motion over the step,
    on the frames where both keep the gripper open and a next frame of the episode follows; None for a
    dataset without ``executed_action``."""
    if "executed_action" not in frames:
        return None
    label, executed, episode = frames["action"], frames["executed_action"], frames["episode"]
    tcp = frames["observation.state"][:, STATE_TCP_XYZ]
    rows = np.flatnonzero(
        (episode[:-1] == episode[1:]) & gripper_open(label[:-1]) & gripper_open(executed[:-1])
    )
    if len(rows) == 0:
        return None
    moved = np.linalg.norm(tcp[rows + 1] - tcp[rows], axis=1)
    command = np.linalg.norm(executed[rows, :3], axis=1)
    return {
        "frames": len(rows),
        "label": float(np.median(np.linalg.norm(label[rows, :3], axis=1))),
        "executed": float(np.median(command)),
        "moved": float(np.median(moved)),
        "moved_per_command": float(np.median(moved / np.maximum(command, 1e-9))),
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("root", type=Path, help="a LeRobotDataset root written by genh2r-generate")
    add_region_arguments(ap)
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/labels.json"))


def run(a: argparse.Namespace) -> dict:
    columns = ["action", OBS_POINTCLOUD, "episode_index", "observation.state"]
    try:
        frames = read_frames(a.root, [*columns, "executed_action"])
    except KeyError:  # a dataset of the expert's plan labels: what it executed is its label
        frames = read_frames(a.root, columns)
    records = episode_records(a.root, frames["episode_index"])
    dart = np.array([bool(records[int(e)].get("dart", False)) for e in frames["episode_index"]])
    noise = label_noise(frames["action"], frames["episode"], dart)
    rule = grasp_rule_offsets(frames["action"], frames[OBS_POINTCLOUD], frames["episode"], region_config(a))
    print(f"\n{a.root}: frames before the gripper closes (point-matching error, m)")
    print(f"{'subset':>7} {'episodes':>9} {'frames':>7} {'mean action':>12} {'consecutive labels':>19}")
    for r in noise:
        print(
            f"{r['subset']:>7} {r['episodes']:>9} {r['frames']:>7} {r['mean_action_error']:>12.4f} "
            f"{r['consecutive_label_distance']:>19.4f}"
        )
    print(
        f"\ngrasp rule on the expert's clouds ({rule['episodes']} episodes that close): within 2 frames "
        f"before the expert closes {100 * rule['fires_within_2_frames']:.1f} %, earlier "
        f"{100 * rule['fires_more_than_2_frames_early']:.1f} %, never {100 * rule['never_fires']:.1f} %, "
        f"median offset {rule['median_offset']} frames"
    )
    steps = step_lengths(frames)
    if steps is not None:
        print(
            f"\nstep lengths (median translation, {steps['frames']} frames): "
            f"label {1000 * steps['label']:.1f} mm, executed {1000 * steps['executed']:.1f} mm, "
            f"the TCP moved {1000 * steps['moved']:.1f} mm "
            f"({100 * steps['moved_per_command']:.0f} % of the command)"
        )
    return {"root": str(a.root), "label_noise": noise, "grasp_rule": rule, "step_lengths": steps}

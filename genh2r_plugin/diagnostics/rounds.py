"""What each DAgger round's episodes show: how the driver moved against the expert's labels, round by round.

A learner that regresses labels pointing different ways from one observation learns their mean, which is
shorter than any of them: rounds of its own states can make it slower while every label still asks for
the expert's full step. This table shows that before the closed loop does (timeouts):

    genh2r-diagnose rounds RUN/dataset

Per ``dagger_round``: episodes and their outcomes (the episodes' metadata), frames per episode, and over
the frames before the label closes the gripper the median translation of the label and of the executed
action, the share of frames where the expert's label itself was executed (beta's draws; round 0's expert
episodes execute theirs, DART's noise aside), and over the other frames (the learner's own actions in a
driven round, DART's noisy ones in the expert's) the median ratio of executed to label translation and
the median cosine between the two.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .dataset import episode_records, gripper_open, read_frames

OUTCOMES = ("success", "hand_contact", "drop", "timeout")
SAME_ACTION = 1e-6  # executed and label translations this close (metres) are the same action


@dataclass(frozen=True)
class RoundRow:
    round: int
    episodes: int
    outcomes: dict[str, int]
    frames_per_episode: float
    label_step_mm: float  # median translation of the labels, before the close
    executed_step_mm: float  # median translation of what was executed, before the close
    label_executed_share: float  # frames whose executed action was the label
    step_ratio: float  # median of executed / label translation where the label was not executed
    cosine: float  # median cosine between the executed and the label translation there


def round_rows(root: Path) -> list[RoundRow]:
    """One row per DAgger round of a ``--labels replan`` dataset (``genh2r-dagger``'s ``RUN/dataset``)."""
    frames = read_frames(root, ["action", "executed_action", "dagger_round", "episode_index"])
    meta = episode_records(root, frames["episode_index"])
    rounds = frames["dagger_round"].reshape(len(frames["action"]), -1)[:, 0].astype(int)
    label, executed = frames["action"], frames["executed_action"]
    label_t, executed_t = np.linalg.norm(label[:, :3], axis=1), np.linalg.norm(executed[:, :3], axis=1)
    moving = gripper_open(label) & (label_t > SAME_ACTION)
    cosine = (label[:, :3] * executed[:, :3]).sum(1) / np.maximum(label_t * executed_t, 1e-12)
    same = np.abs(label[:, :3] - executed[:, :3]).max(1) < SAME_ACTION
    rows = []
    for k in np.unique(rounds):
        in_round = rounds == k
        episodes = np.unique(frames["episode_index"][in_round])
        outcomes = Counter(meta[int(e)]["outcome"] for e in episodes)
        m = in_round & moving
        off = m & ~same  # the frames the learner (or DART's noise) chose
        rows.append(
            RoundRow(
                round=int(k),
                episodes=len(episodes),
                outcomes={o: outcomes.get(o, 0) for o in OUTCOMES},
                frames_per_episode=float(in_round.sum() / max(len(episodes), 1)),
                label_step_mm=float(1000 * np.median(label_t[m])) if m.any() else float("nan"),
                executed_step_mm=float(1000 * np.median(executed_t[m])) if m.any() else float("nan"),
                label_executed_share=float(same[m].mean()) if m.any() else float("nan"),
                step_ratio=float(np.median(executed_t[off] / label_t[off])) if off.any() else float("nan"),
                cosine=float(np.median(cosine[off])) if off.any() else float("nan"),
            )
        )
    return rows


def table(rows: list[RoundRow]) -> str:
    head = (
        "| round | episodes | S / hand contact / drop / timeout (%) | frames an episode | label step (mm) "
        "| executed step (mm) | label executed | executed / label, elsewhere | cosine, elsewhere |"
    )
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        share = "/".join(f"{100 * r.outcomes[o] / max(r.episodes, 1):.0f}" for o in OUTCOMES)
        lines.append(
            f"| {r.round} | {r.episodes} | {share} | {r.frames_per_episode:.1f} | {r.label_step_mm:.1f} "
            f"| {r.executed_step_mm:.1f} | {100 * r.label_executed_share:.0f} % "
            f"| {r.step_ratio:.2f} | {r.cosine:.2f} |"
        )
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("root", type=Path, help="a genh2r-dagger run's dataset (RUN/dataset)")
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/rounds.json"))


def run(a: argparse.Namespace) -> dict:
    rows = round_rows(a.root)
    print(table(rows))
    return {"root": str(a.root), "rounds": [asdict(r) for r in rows]}

"""How fast the genh2r policy fits a dataset's frames, at each of several learning rates.

lerobot-train logs a running batch loss on shuffled frames. This trains the policy in one process on the
frames of a dataset's first ``--episodes`` episodes (the stored object motions, as lerobot-train gives
them), from the same initial weights for every ``--lr``, and every ``--every`` steps scores the action
loss on all of those frames in eval mode: how closely the network fits what it is trained on. Beside it,
the loss of always answering the frames' mean action (a fit that learnt nothing of the scene). On 20
landmark episodes at batch 32, Adam at the paper's 1e-3 stops improving after 100 steps while 1e-4 keeps
fitting (docs/results_dagger.md, "The learning rate").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..constants import FUTURE_OBJECT_POSES, OBS_POINTCLOUD, PAST_OBJECT_MOTION
from ..policies.genh2r.configuration_genh2r import handover_config
from ..policies.genh2r.modeling_genh2r import GenH2RPolicy
from .dataset import episode_metadata, gripper_open, read_frames
from .predictability import mean_action_error

COLUMNS = [
    OBS_POINTCLOUD,
    "observation.state",
    "observation.environment_state",
    "action",
    FUTURE_OBJECT_POSES,
    PAST_OBJECT_MOTION,
]
EVAL_BATCH = 256
SCORED = ("loss_action", "turn_deg", "label_turn_deg", "turn_error_deg")  # GenH2RPolicy.forward's logs
EPISODE_KINDS = ("all", "clean", "dart")  # --kind: every episode, those without DART noise, those with it


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("root", type=Path, help="a LeRobotDataset root written by genh2r-generate")
    ap.add_argument("--episodes", type=int, default=20, help="train on the first N episodes (of --kind)")
    ap.add_argument(
        "--kind", choices=EPISODE_KINDS, default="all", help="episodes with DART noise, without, or both"
    )
    ap.add_argument(
        "--set",
        dest="overrides",
        metavar="FIELD=JSON",
        nargs="*",
        default=[],
        help="policy config fields, e.g. sa1=[64,0.02,64,[64,64,128]] prediction_weight=0 (JSON values)",
    )
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, nargs="+", default=[1e-3, 1e-4], help="Adam's (weight decay 1e-4)")
    ap.add_argument("--cosine", action="store_true", help="decay each rate on a cosine to 1e-6")
    ap.add_argument("--every", type=int, default=100, help="score the fit every N steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/fit.json"))


def policy_overrides(pairs: list[str]) -> dict:
    """``FIELD=JSON`` pairs -> GenH2RConfig fields (lists become tuples, as the config's fields are), or
    an error that names the pair and the fields there are."""
    names = {f.name for f in dataclasses.fields(handover_config())}

    def tuples(v):
        return tuple(tuples(x) for x in v) if isinstance(v, list) else v

    out = {}
    for pair in pairs:
        field, sep, value = pair.partition("=")
        if not sep or field not in names:
            raise ValueError(f"--set {pair!r}: expected FIELD=JSON with FIELD a genh2r config field")
        try:
            out[field] = tuples(json.loads(value))
        except json.JSONDecodeError as exc:
            raise ValueError(f"--set {pair!r}: the value is not JSON ({exc})") from exc
    return out


def chosen_episodes(root: Path, episodes: int, kind: str) -> np.ndarray:
    """The dataset episode numbers of the first ``episodes`` episodes of ``kind`` (``EPISODE_KINDS``)."""
    if kind == "all":
        return np.arange(episodes)
    dart = np.array([bool(m.get("dart")) for m in episode_metadata(root)])
    chosen = np.flatnonzero(dart if kind == "dart" else ~dart)[:episodes]
    if len(chosen) < episodes:
        raise ValueError(f"{root}: only {len(chosen)} episodes of kind {kind!r}, asked for {episodes}")
    return chosen


def _tensors(root: Path, episodes: int, kind: str = "all") -> dict[str, torch.Tensor]:
    frames = read_frames(root, COLUMNS)
    keep = np.flatnonzero(np.isin(frames["episode"], chosen_episodes(root, episodes, kind)))
    if len(keep) == 0:
        raise ValueError(f"{root}: no frames in its first {episodes} episodes")
    data = {k: torch.from_numpy(np.ascontiguousarray(frames[k][keep])).float() for k in COLUMNS}
    data["index"] = torch.from_numpy(keep)  # the per-frame caches (SA1's centres) key on it
    return data


def fit_curve(
    data: dict[str, torch.Tensor], lr: float, a: argparse.Namespace, overrides: dict | None = None
) -> list[dict]:
    """Train from the seed's initial weights at ``lr`` (the policy config with ``overrides``: fields of
    ``policy_overrides``); the fit every ``a.every`` steps."""
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(a.seed)
    cfg = handover_config(device="cpu", **(overrides or {}))
    policy = GenH2RPolicy(cfg)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=None)
    opt = torch.optim.Adam(policy.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, a.steps, eta_min=1e-6) if a.cosine else None
    n, rng = len(data["index"]), np.random.default_rng(a.seed)
    open_ = gripper_open(data["action"].numpy())  # the frames the action loss counts

    def batch(rows: np.ndarray) -> dict:
        return pre({k: v[rows] for k, v in data.items()})

    def score() -> dict[str, float]:
        """The action loss (m) and the turns (degrees) on all the frames, each batch weighted by its
        open-gripper frames as the loss weighs them."""
        policy.eval()
        totals, weight = dict.fromkeys(SCORED, 0.0), 0.0
        with torch.no_grad():
            for start in range(0, n, EVAL_BATCH):
                rows = np.arange(start, min(start + EVAL_BATCH, n))
                _, logs = policy.forward(batch(rows))
                for key in SCORED:
                    totals[key] += logs[key] * open_[rows].sum()
                weight += open_[rows].sum()
        policy.train()
        return {key: total / max(weight, 1) for key, total in totals.items()}

    curve, recent, t0 = [], [], time.perf_counter()
    policy.train()
    for step in tqdm(range(1, a.steps + 1), desc=f"fit at lr {lr:g}", leave=False):
        loss, logs = policy.forward(batch(rng.integers(0, n, a.batch_size)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        recent.append(logs["loss_action"])
        if step % a.every == 0 or step == a.steps:
            scored = score()
            curve.append(
                {
                    "step": step,
                    "batch_loss": float(np.mean(recent)),
                    "fit": float(scored.pop("loss_action")),
                    **{key: float(v) for key, v in scored.items()},
                    "wall_s": time.perf_counter() - t0,
                }
            )
            recent = []
    return curve


def run(a: argparse.Namespace) -> dict:
    if a.episodes < 1 or a.steps < 1 or a.batch_size < 1 or a.every < 1:
        raise ValueError("--episodes, --steps, --batch-size and --every must be >= 1")
    overrides = policy_overrides(a.overrides)  # a bad --set fails before the data are read
    data = _tensors(a.root, a.episodes, a.kind)
    labels = data["action"]
    open_ = torch.from_numpy(gripper_open(labels.numpy()))
    mean_error = mean_action_error(labels[open_, :6].double())
    curves = {f"{lr:g}": fit_curve(data, lr, a, overrides) for lr in a.lr}
    schedule = "cosine" if a.cosine else "constant"
    print(
        f"\n{a.root}: the first {a.episodes} episodes of kind {a.kind} ({int(open_.sum())} frames before "
        f"the close); config overrides {overrides or 'none'}"
    )
    print(f"batch {a.batch_size}, {schedule} rate; the action loss on those frames (mm), eval mode")
    print(f"the mean action's: {1000 * mean_error:.1f} mm")
    print(f"{'step':>6} | " + " | ".join(f"lr {lr:>8}: turn, label's, error (deg)" for lr in curves))
    for i, point in enumerate(next(iter(curves.values()))):
        cells = " | ".join(
            f"{1000 * c[i]['fit']:11.1f}: {c[i]['turn_deg']:4.1f}, {c[i]['label_turn_deg']:4.1f}, "
            f"{c[i]['turn_error_deg']:4.1f}"
            for c in curves.values()
        )
        print(f"{point['step']:>6} | {cells}")
    return {
        "root": str(a.root),
        "episodes": a.episodes,
        "kind": a.kind,
        "overrides": list(a.overrides),
        "frames": int(open_.sum()),
        "batch_size": a.batch_size,
        "schedule": schedule,
        "mean_action_error": mean_error,
        "curves": curves,
    }

"""How closely a genh2r checkpoint imitates an expert on recorded frames: its own training losses, open loop.

    genh2r-imitation-error CHECKPOINT --dataset NAME=ROOT[@EPISODES] [--dataset ...] [--out FILE.json]

Closed-loop success says little when every policy fails: at a small training budget it is 0-4 % for
every row, so it cannot tell the ablations or the data scales apart. This scores a checkpoint
(``lerobot-train``'s ``pretrained_model``) on a dataset written by ``genh2r-generate`` with the losses it
was trained on: the action's point-matching distance (mean L1 over the gripper's control points, metres)
on the frames before the expert closes, and the forecast's (``use_prediction``). Scored on the training
demonstrations it measures the fit; on another split's expert episodes (scenes it never saw), how the fit
carries over. Only successful episodes count (what the demonstrations keep). Beside each, the same
distance for always answering the mean expert action of one dataset (``--mean-action-of``, the first by
default): the score of a policy that learnt nothing of the scene.

The checkpoint's own preprocessor and LeRobot's dataset loader build the batches, as in ``lerobot-train``,
and the network runs in eval mode (BatchNorm's running statistics, as in ``lerobot-eval``). It is an open-
loop score: the policy is shown the expert's states, not its own, so it does not see its own drift
(``genh2r-diagnose rollout`` measures that).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tqdm import tqdm

ACTION_FRAME_GRIPPER_OPEN = 0.0  # the loss counts frames whose expert gripper command is above this
# what a result file holds; genh2r-reproduce scores a checkpoint again when its file is of another version
# (1: each dataset's action and forecast errors and the mean action's)
RESULT_VERSION = 1


def successful_episodes(root: Path) -> list[int]:
    """Episode indices of ``root`` whose expert handed over (``meta/genh2r_episodes.json``)."""
    meta = Path(root) / "meta" / "genh2r_episodes.json"
    if not meta.exists():
        raise FileNotFoundError(f"{meta}: not found; {root} is not a dataset written by genh2r-generate")
    return [int(e["episode_index"]) for e in json.loads(meta.read_text()) if e["outcome"] == "success"]


def load_checkpoint(checkpoint: Path):
    """The genh2r policy of ``checkpoint`` in eval mode and its saved preprocessor."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    from .modeling_genh2r import GenH2RPolicy

    checkpoint = Path(checkpoint)
    if not (checkpoint / "config.json").exists():
        raise FileNotFoundError(f"{checkpoint}/config.json: not found; pass lerobot-train's pretrained_model")
    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    if cfg.type != "genh2r":
        raise ValueError(
            f"{checkpoint}/config.json: policy type {cfg.type!r}; the imitation error is the genh2r policy's "
            "own training loss (type 'genh2r')"
        )
    cfg.device = "cpu"
    policy = GenH2RPolicy.from_pretrained(checkpoint, config=cfg).eval()
    pre, _ = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    return policy, pre


@torch.no_grad()
def imitation_error(policy, pre, root: Path, episodes: list[int] | None = None, batch_size: int = 64) -> dict:
    """The mean action (and forecast) loss over the frames before the expert's close, in metres, on the
    successful ``episodes`` of ``root`` (all successful ones by default); with the episode and frame
    counts, and the expert's actions on those frames (``expert_actions``, (F, 6), for
    ``mean_action_error``)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    root = Path(root)
    successes = successful_episodes(root)
    chosen = successes if episodes is None else [e for e in episodes if e in set(successes)]
    if not chosen:
        among = "its episodes" if episodes is None else f"episodes {episodes}"
        raise ValueError(f"{root}: no successful episode among {among}")
    repo_id = f"local/{root.name}"
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    ds = LeRobotDataset(
        repo_id, root=root, episodes=chosen, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0)
    sums = {
        "action_error": 0.0,
        "prediction_error": 0.0,
        "best_hypothesis_error": 0.0,
        "hypothesis_accuracy": 0.0,
        "goal_error": 0.0,  # with goal_head, on frames that record the label's aimed grasp (--goal-labels)
        "goal_translation": 0.0,
        "action_head_error": 0.0,  # with act_toward_goal: the action head's own, beside the executed step
        "goal_centroid_translation": 0.0,  # the visible object points' centroid as the goal: the reference
    }
    actions = []
    for batch in tqdm(loader, desc=f"imitation error on {root.name}", leave=False):
        batch = pre(batch)
        counted = batch["action"][:, 6] > ACTION_FRAME_GRIPPER_OPEN
        if not counted.any():
            continue
        _, logs = policy.forward(batch)
        n = int(counted.sum())
        # with action hypotheses, the executed (best-scored) one's distance, not the training loss's winner
        sums["action_error"] += logs.get("loss_action_chosen", logs["loss_action"]) * n
        sums["prediction_error"] += logs.get("loss_prediction", float("nan")) * n
        # with hypotheses: the nearest one's distance, and how often the scores pick it
        sums["best_hypothesis_error"] += logs.get("loss_action_best", float("nan")) * n
        sums["hypothesis_accuracy"] += logs.get("hypothesis_accuracy", float("nan")) * n
        sums["goal_error"] += logs.get("loss_goal", float("nan")) * n
        sums["goal_translation"] += logs.get("goal_translation_mm", float("nan")) / 1000.0 * n
        sums["goal_centroid_translation"] += logs.get("goal_centroid_mm", float("nan")) / 1000.0 * n
        sums["action_head_error"] += (
            logs["loss_action"] if "loss_action_goal_step" in logs else float("nan")
        ) * n
        actions.append(batch["action"][counted, :6])
    frames = sum(len(a) for a in actions)
    return {
        "root": str(root),
        "episodes": len(chosen),
        "frames": frames,
        **{k: (v / frames if frames and v == v else None) for k, v in sums.items()},
        "expert_actions": torch.cat(actions) if actions else torch.zeros(0, 6),
    }


# imitation_error's, with goal_head
GOAL_SCORES = ("goal_error", "goal_translation", "goal_centroid_translation", "action_head_error")


def mean_action_error(mean_of: torch.Tensor, actions: torch.Tensor, policy) -> float | None:
    """The same distance for always answering the mean of the expert actions ``mean_of`` (F, 6): what a
    policy that learnt nothing of the scene scores."""
    from ...motion import delta_to_matrix
    from .modeling_genh2r import point_matching_distance

    if not len(mean_of) or not len(actions):
        return None
    mean = delta_to_matrix(mean_of.mean(0, keepdim=True).expand(len(actions), -1))
    return float(point_matching_distance(mean, delta_to_matrix(actions), policy.gripper_points).mean())


def _parse_dataset(text: str) -> tuple[str, Path, list[int] | None]:
    """NAME=ROOT or NAME=ROOT@0,1,2 (only those episodes)."""
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise argparse.ArgumentTypeError(f"--dataset {text!r}: expected NAME=ROOT or NAME=ROOT@0,1,2")
    root, _, picked = rest.partition("@")
    try:
        episodes = [int(e) for e in picked.split(",")] if picked else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"--dataset {text!r}: episodes after @ must be integers") from None
    return name, Path(root), episodes


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="genh2r-imitation-error",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("checkpoint", type=Path, help="lerobot-train's .../checkpoints/last/pretrained_model")
    ap.add_argument("--dataset", type=_parse_dataset, action="append", required=True, metavar="NAME=ROOT")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument(
        "--mean-action-of", default=None, metavar="NAME", help="the reference's dataset (default: the first)"
    )
    ap.add_argument("--out", type=Path, default=None, help="write the errors here as JSON")
    a = ap.parse_args(argv)
    if a.batch_size < 1:
        ap.error(f"--batch-size must be >= 1, got {a.batch_size}")
    names = [name for name, _, _ in a.dataset]
    reference = a.mean_action_of or names[0]
    if reference not in names or len(set(names)) < len(names):
        ap.error(f"--mean-action-of {reference!r} must name one --dataset; the names must differ: {names}")
    policy, pre = load_checkpoint(a.checkpoint)
    scores = {
        name: imitation_error(policy, pre, root, episodes, a.batch_size) for name, root, episodes in a.dataset
    }
    mean_of = scores[reference]["expert_actions"]
    for r in scores.values():
        r["mean_action_error"] = mean_action_error(mean_of, r.pop("expert_actions"), policy)
    result = {
        "version": RESULT_VERSION,
        "checkpoint": str(a.checkpoint),
        "mean_action_of": reference,
        "datasets": scores,
    }
    head = [
        "dataset",
        "episodes",
        "frames",
        "action (mm)",
        "forecast (mm)",
        f"mean action of {reference} (mm)",
    ]
    hypotheses = policy.config.action_hypotheses > 1
    if hypotheses:
        head += ["best of the hypotheses (mm)", "scores pick it"]
    goal = policy.config.goal_head
    if goal:
        head += ["goal (mm)", "goal translation (mm)", "object centroid's (mm)", "action head (mm)"]
    print(" | ".join(head))
    for name, r in scores.items():
        mm = [
            None if r[k] is None else f"{1000 * r[k]:.2f}"
            for k in ("action_error", "prediction_error", "mean_action_error")
        ]
        if hypotheses:
            mm += [f"{1000 * r['best_hypothesis_error']:.2f}", f"{r['hypothesis_accuracy']:.3f}"]
        if goal:
            mm += [None if r[k] is None else f"{1000 * r[k]:.2f}" for k in GOAL_SCORES]
        print(" | ".join(str(x if x is not None else "-") for x in (name, r["episodes"], r["frames"], *mm)))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.out.with_name(f"tmp_{a.out.name}")
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(a.out)  # a stage's output appears whole or not at all


if __name__ == "__main__":
    main()

"""The commands a stage runs (``lerobot-train``, ``lerobot-eval``) and what of them decides a result:
a recorded stage is run again when its settings differ. LeRobot's ACT and diffusion take their settings
from ``policies/<name>/train_genh2r_small.json``."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from ..constants import FUTURE_OBJECT_POSES, OBS_POINTCLOUD, PAST_OBJECT_MOTION


def lerobot_train_args(
    bin_dir: Path,
    dataset: Path,
    policy_args: list[str],
    device: str,
    steps: int,
    batch_size: int,
    out: Path,
    seed: int,
    num_workers: int = 2,
    save_freq: int | None = None,
) -> list[str]:
    """``lerobot-train`` on a local genh2r dataset into ``out``, saving at the end only unless
    ``save_freq`` is given (what every stage here and every ``genh2r-dagger`` round runs; a recorded stage
    compares this list)."""
    return [
        str(bin_dir / "lerobot-train"),
        f"--dataset.repo_id=local/{dataset.name}",
        f"--dataset.root={dataset}",
        *policy_args,
        f"--policy.device={device}",
        "--policy.push_to_hub=false",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        f"--output_dir={out}",
        f"--save_freq={save_freq or steps}",
        f"--log_freq={max(1, steps // 20)}",
        f"--num_workers={num_workers}",
        "--wandb.enable=false",
        f"--seed={seed}",
    ]


def lerobot_eval_args(
    bin_dir: Path,
    model: Path,
    device: str,
    split: str,
    episodes: int,
    workers: int,
    video_size: int,
    out: Path,
    extra: tuple[str, ...] = (),
) -> list[str]:
    """``lerobot-eval`` of ``model`` on the first ``episodes`` scenes of ``split``, ``workers`` at a time."""
    return [
        str(bin_dir / "lerobot-eval"),
        f"--policy.path={model}",
        f"--policy.device={device}",
        *extra,
        "--env.type=genh2r",
        f"--env.split={split}",
        f"--env.num_scenes={episodes}",
        f"--env.video_size={video_size}",
        f"--eval.n_episodes={episodes}",
        f"--eval.batch_size={min(workers, episodes)}",
        f"--output_dir={out}",
    ]


# what only genh2r reads: LeRobot's ACT and diffusion read observation.state and environment_state
POINT_CLOUD_FEATURES = (OBS_POINTCLOUD, FUTURE_OBJECT_POSES, PAST_OBJECT_MOTION)


def state_only_args(bin_dir: Path, data: Path, out: Path) -> list[str]:
    """``lerobot-edit-dataset`` copying ``data`` to ``out`` without the point-cloud columns, for LeRobot's
    own policies (their reader would convert the 1024 x 4 cloud of every frame a sample queries)."""
    return [
        str(bin_dir / "lerobot-edit-dataset"),
        f"--repo_id=local/{data.name}",
        f"--root={data}",
        f"--new_repo_id=local/{out.name}",
        f"--new_root={out}",
        "--operation.type=remove_feature",
        f"--operation.feature_names={json.dumps(list(POINT_CLOUD_FEATURES))}",
    ]


def current_commit() -> str:
    git = ["git", "rev-parse", "--short", "HEAD"]
    return subprocess.run(git, capture_output=True, text=True, cwd=Path(__file__).parent).stdout.strip()


def stage_settings(command: list[str]) -> list[str]:
    """What decides a stage's result: its command less the executable, paths and parallelism."""
    ignored = ("--root", "--workers", "--output_dir=", "--dataset.root=", "--policy.path=", "--num_workers=")
    ignored += ("--eval.batch_size=", "--ray-address", "--policy.device=")
    # a local dataset's repo id is its folder's name: a path (a Hub dataset's is kept)
    ignored += ("--dataset.repo_id=local/",)
    kept, skip_next = [], False
    for a in command[1:]:
        if skip_next:
            skip_next = False
            continue
        if a.startswith(ignored):
            skip_next = "=" not in a  # "--root DIR" takes the next argument with it
            continue
        kept.append(_normalised(a))
    return sorted(kept)


def _normalised(arg: str) -> str:
    """``--key=value`` with a number written one way (``1e-4`` and ``0.0001`` are one setting)."""
    key, sep, value = arg.partition("=")
    try:
        number = float(value)
    except ValueError:
        return arg
    return f"{key}{sep}{number!r}" if sep else arg


POLICY_CONFIGS = Path(__file__).resolve().parents[2] / "policies"  # lerobot-train --config_path files


BASELINE_CONFIG = "train_genh2r_small.json"  # policies/<name>/: ACT's and diffusion's settings here


RUN_FIELDS = ("device", "push_to_hub")  # set by each stage's own command, not by the policy's settings


def _cli_value(value) -> str:
    """A JSON value as draccus reads it on LeRobot's command line."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def baseline_args(name: str, steps: int) -> list[str]:
    """LeRobot's ACT and diffusion with the settings of ``policies/<name>/train_genh2r_small.json``, the
    one source for the documented ``--config_path`` commands and the reproduced tables.

    Their defaults are for 50 Hz bimanual image policies on a GPU. On 2 CPU cores ACT's 40M parameters
    take 2.6 s a step of 32 and the diffusion U-Net's 17M 2.6 s; at a quarter of the width they take 1.2
    and 0.8 s (``lerobot-train``, 30 and 20 steps, one run). ACT's learning rate 1e-5 is for fine-tuning
    with a pretrained backbone: 1e-4 here, diffusion's own. Diffusion warms up over 500 steps by
    default, longer than a small run: a tenth of the steps here (from the run's length, so not a file
    setting).
    """
    path = POLICY_CONFIGS / name / BASELINE_CONFIG
    if not path.exists():
        raise ValueError(f"unknown baseline {name!r}: no {path} (allowed: act, diffusion)")
    policy = json.loads(path.read_text())["policy"]
    args = [f"--policy.{k}={_cli_value(v)}" for k, v in policy.items() if k not in RUN_FIELDS]
    if name == "diffusion":
        args.append(f"--policy.scheduler_warmup_steps={min(500, max(1, steps // 10))}")
    return args


def baseline_eval_args(name: str) -> list[str]:
    # 10 DDIM steps instead of 100 DDPM steps: a CPU episode otherwise takes over 10 minutes
    return (
        ["--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10"]
        if name == "diffusion"
        else []
    )

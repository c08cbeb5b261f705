"""The stage runner: each stage is one user-facing command run as a process, with a marker in
``<out>/stages/`` that a re-run skips while its settings are unchanged; ``run`` is a whole scale."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from ..constants import METRICS_FILE
from ..demos import EXPERT_VERSION
from .commands import (
    current_commit,
    lerobot_eval_args,
    lerobot_train_args,
    stage_settings,
    state_only_args,
)
from .plan import (
    SCALES,
    Scale,
    episodes_to_evaluate,
    evaluations,
    expert_of,
    no_endpoints_experts,
    plan_runs,
    planner_args,
    planner_of,
)
from .record import expert_versions
from .report import (
    CLEAN_TRAINING_SET,
    SHIPPED_CHECKPOINT,
    TRAINING_SET,
    eval_metrics,
    imitation_errors,
    write_results,
)

log = logging.getLogger("genh2r.reproduce")


class Pipeline:
    def __init__(self, out: Path, workers: int, device: str, ray_address: str | None):
        self.out, self.workers, self.device, self.ray_address = out, workers, device, ray_address
        self.bin = Path(sys.executable).parent
        for sub in ("stages", "logs"):
            (out / sub).mkdir(parents=True, exist_ok=True)

    def stage(
        self,
        name: str,
        args: list[str],
        output: Path | None = None,
        meta: dict | None = None,
        clean: Path | None = None,
    ) -> None:
        """Run one command, unless its marker (with the same settings) and its ``output`` are there.

        ``clean``: a folder emptied before the command runs (lerobot-train refuses to overwrite one).
        """
        marker = self.out / "stages" / f"{name}.json"
        if marker.exists() and not self.unchanged(name, args):
            log.info("stage %-32s done before with other settings: running it again", name)
            marker.unlink()
        if marker.exists() and (output is None or output.exists()):
            log.info("stage %-32s done before, skipped", name)
            return
        if marker.exists():  # e.g. resumed from a record, which keeps the results, not the checkpoints
            log.info("stage %-32s done before, but %s is gone: running it again", name, output)
        log.info("stage %-32s running: %s", name, " ".join(args))
        if clean is not None:
            shutil.rmtree(clean, ignore_errors=True)
        t0 = time.time()
        env = {**os.environ, "HF_HUB_OFFLINE": os.environ.get("HF_HUB_OFFLINE", "1")}
        with (self.out / "logs" / f"{name}.log").open("w") as f:
            rc = subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
        if rc != 0:
            raise RuntimeError(f"stage {name} failed (exit {rc}); see {self.out / 'logs' / f'{name}.log'}")
        done = {"command": args, "wall_s": time.time() - t0, "commit": current_commit(), **(meta or {})}
        marker.write_text(json.dumps(done, indent=1))
        log.info("stage %-32s done in %.0f s", name, time.time() - t0)

    def unchanged(self, name: str, args: list[str]) -> bool:
        """Whether stage ``name`` is recorded with the settings of ``args`` (or not recorded at all)."""
        marker = self.out / "stages" / f"{name}.json"
        if not marker.exists():
            return True
        recorded = json.loads(marker.read_text()).get("command")
        return recorded is None or stage_settings(recorded) == stage_settings(args)

    def forget(self, name: str) -> None:
        (self.out / "stages" / f"{name}.json").unlink(missing_ok=True)

    def generate(
        self,
        name: str,
        split: str,
        planner: str,
        scenes: int,
        root: Path,
        keep_failures: bool,
        extra: tuple[str, ...] = (),
    ) -> None:
        args = [
            str(self.bin / "genh2r-generate"),
            "--split",
            split,
            "--planner",
            planner,
            "--num-scenes",
            str(scenes),
            "--workers",
            str(self.workers),
            "--root",
            str(root),
            "--repo-id",
            f"local/{root.name}",
            *extra,
        ]
        if keep_failures:
            args.append("--keep-failures")
        if self.ray_address:
            args += ["--ray-address", self.ray_address]
        self.stage(name, args, root / "meta" / "genh2r_episodes.json", {"expert_version": EXPERT_VERSION})

    def train(self, name: str, command: tuple[list[str], Path]) -> Path:
        """Run a ``train_command``; returns the trained model's folder."""
        args, model = command
        self.stage(f"train_{name}", args, model, clean=self.out / "train" / name)
        return model

    def train_command(
        self,
        name: str,
        dataset: Path,
        policy_args: list[str],
        steps: int,
        batch_size: int,
        seed: int = 1000,
        episodes: list[int] | None = None,
    ) -> tuple[list[str], Path]:
        out = self.out / "train" / name
        args = lerobot_train_args(self.bin, dataset, policy_args, self.device, steps, batch_size, out, seed)
        if episodes is not None:
            args.append(f"--dataset.episodes=[{','.join(map(str, episodes))}]")
        return args, out / "checkpoints" / "last" / "pretrained_model"

    def evaluate(
        self, name: str, model: Path, split: str, episodes: int, extra: tuple[str, ...] = (), video_size=256
    ) -> Path:
        out = self.out / "eval" / name
        self.stage(
            f"eval_{name}",
            lerobot_eval_args(
                self.bin, model, self.device, split, episodes, self.workers, video_size, out, extra
            ),
            out / METRICS_FILE,
        )
        return out

    def imitation_error(
        self, name: str, model: Path, datasets: dict[str, tuple[Path, list[int] | None]]
    ) -> Path:
        """``genh2r-imitation-error`` of a genh2r checkpoint on ``{name: (root, episodes or all)}``."""
        out = self.out / "imitation" / f"{name}.json"
        specs = [
            f"--dataset={key}={root}" + (f"@{','.join(map(str, eps))}" if eps is not None else "")
            for key, (root, eps) in datasets.items()
        ]
        self.stage(
            f"imitation_{name}",
            [str(self.bin / "genh2r-imitation-error"), str(model), *specs, f"--out={out}"],
            out,
        )
        return out


def run(
    scale_name: str,
    out: Path,
    workers: int = 2,
    device: str = "cpu",
    ray_address: str | None = None,
    publish: Path | None = None,
    command: str = "",
) -> dict:
    scale = SCALES[scale_name]
    p = Pipeline(out, workers, device, ray_address)
    check_expert_version(out)
    state = {"scale": scale_name, "command": command, "publish": publish}
    for split in scale.eval_splits:  # the experts themselves, on the evaluation scenes
        for planner in scale.planners:
            root = out / "expert_eval" / f"{split}_{planner}"
            p.generate(f"expert_{split}_{planner}", split, planner, scale.expert_eval_episodes, root, True)
    for _, split, key in no_endpoints_experts(scale):  # beside the w/o-endpoints row, with its expert
        root = out / "expert_eval" / f"{split}_{key}"
        n, extra = scale.expert_eval_episodes, planner_args(key)
        p.generate(f"expert_{split}_{key}", split, "landmark", n, root, True, extra)
    write_results(out, scale, state)
    if scale.shipped_episodes:  # what a trained policy does, within the small run's minutes
        if (SHIPPED_CHECKPOINT / "model.safetensors").exists():
            split = scale.eval_splits[0]
            p.evaluate(f"shipped_genh2r_{split}", SHIPPED_CHECKPOINT, split, scale.shipped_episodes)
            write_results(out, scale, state)
        else:
            log.warning("no shipped checkpoint at %s: its row is left out", SHIPPED_CHECKPOINT)
    for r in plan_runs(scale):
        evals = evaluations(scale, r)
        # a data-fraction run's recorded episodes, to compare like with like
        recorded = recorded_episodes(out, r.name)
        args, _ = p.train_command(
            r.name,
            # (a baseline's state-only copy compares the same: paths)
            demo_root(p, scale, r.demos, r.demo_split),
            list(r.policy_args),
            scale.steps,
            scale.batch_size,
            r.seed,
            recorded,
        )
        scored = out / "imitation" / f"{r.name}.json"
        if scored.exists() and imitation_errors(out, r.name) is None:  # scored by another version: again
            log.info("run %-34s imitation error of another version: scoring it again", r.name)
            p.forget(f"imitation_{r.name}")
            scored.unlink()
        if not p.unchanged(f"train_{r.name}", args):  # e.g. a baseline's settings changed since the record
            log.info("run %-34s recorded with other settings: training and evaluating again", r.name)
            for _, name in evals:
                p.forget(f"eval_{name}")
                (out / "eval" / name / METRICS_FILE).unlink(missing_ok=True)
            p.forget(f"imitation_{r.name}")
            scored.unlink(missing_ok=True)
        elif all(eval_metrics(out, name) is not None for _, name in evals) and (
            r.policy != "genh2r" or imitation_errors(out, r.name) is not None
        ):
            log.info("run %-34s evaluated before, skipped", r.name)
            continue  # nothing to train for (a resumed record keeps results, not checkpoints)
        data = training_demos(p, scale, r.demos, r.demo_split)
        if r.policy != "genh2r":
            data = state_only_demos(p, data)
        episodes = None
        if r.data_fraction < 1.0:
            total = json.loads((data / "meta" / "info.json").read_text())["total_episodes"]
            episodes = list(range(max(1, round(r.data_fraction * total))))
        model = p.train(
            r.name,
            p.train_command(
                r.name, data, list(r.policy_args), scale.steps, scale.batch_size, r.seed, episodes
            ),
        )
        if r.policy == "genh2r":
            split = r.eval_split or scale.eval_splits[0]
            held_out = held_out_demos(p, scale, split, expert_of(r.demos))
            clean = clean_episodes(data, episodes)  # none where every episode has DART noise
            datasets = {
                TRAINING_SET: (data, episodes),
                **({CLEAN_TRAINING_SET: (data, clean)} if clean else {}),
            }
            datasets[split] = (held_out, None)
            p.imitation_error(r.name, model, datasets)
        for split, name in evals:
            n = episodes_to_evaluate(scale, r.policy, split, first_column=split == evals[0][0])
            p.evaluate(name, model, split, n, r.eval_args, scale.video_size)
            write_results(out, scale, state)
    return write_results(out, scale, state, finished=True)


def check_expert_version(out: Path) -> None:
    """Refuse to continue a run whose demonstrations came from experts of another version."""
    for marker, version in expert_versions(out).items():
        if version != EXPERT_VERSION:
            raise RuntimeError(
                f"{marker}: expert_version is {version}, but this code's experts are version "
                f"{EXPERT_VERSION}, and every row of the tables depends on them: start a new run "
                "(another --out, without --resume-from)"
            )


def recorded_episodes(out: Path, name: str) -> list[int] | None:
    """The --dataset.episodes a recorded training used (a data-fraction run), so that settings compare."""
    marker = out / "stages" / f"train_{name}.json"
    if not marker.exists():
        return None
    for a in json.loads(marker.read_text())["command"]:
        if a.startswith("--dataset.episodes="):
            return json.loads(a.split("=", 1)[1])
    return None


def demo_root(p: Pipeline, scale: Scale, key: str, split: str | None = None) -> Path:
    return p.out / "data" / f"{split or scale.demo_split}_{key}"


def state_only_demos(p: Pipeline, data: Path) -> Path:
    """A copy of ``data`` without the point cloud, written by ``lerobot-edit-dataset``, for the baselines.

    LeRobot's reader converts every column of every frame a sample queries, so the 1024 x 4 point cloud
    came along with each of the 16 action frames of a diffusion sample: 203 ms a sample with it against
    16 ms without (``observation.state``, ``environment_state`` and a 16-step action chunk).
    """
    out = data.with_name(f"{data.name}_state")
    name = f"state_only_{data.name}"
    source = json.loads((data / "meta" / "info.json").read_text())
    source = {k: source[k] for k in ("total_episodes", "total_frames")}
    marker = p.out / "stages" / f"{name}.json"
    if marker.exists() and json.loads(marker.read_text()).get("source") != source:
        log.info("stage %-32s made from other demonstrations: running it again", name)
        p.forget(name)
    done = out / "meta" / "info.json"
    p.stage(name, state_only_args(p.bin, data, out), done, {"source": source}, clean=out)
    return out


def training_demos(p: Pipeline, scale: Scale, key: str, split: str | None = None) -> Path:
    """The training demonstrations ``key`` (a planner, landmark_no_endpoints or landmark_no_dart) of
    ``split`` (default: the scale's), generated on first use."""
    planner, extra = planner_of(key), ("--dart-fraction", str(scale.dart_fraction), *planner_args(key))
    if key == "landmark_no_dart":
        extra = ("--dart-fraction", "0")
    split = split or scale.demo_split
    data = demo_root(p, scale, key, split)
    name = f"demos_{key}" if split == scale.demo_split else f"demos_{split}_{key}"
    p.generate(name, split, planner, scale.demo_scenes, data, False, extra)
    return data


def clean_episodes(data: Path, episodes: list[int] | None) -> list[int]:
    """The episodes of ``data`` (of ``episodes``, if given) recorded without DART noise."""
    recorded = json.loads((data / "meta" / "genh2r_episodes.json").read_text())
    clean = [e["episode_index"] for e in recorded if not e.get("dart")]
    return clean if episodes is None else [e for e in clean if e in set(episodes)]


def held_out_demos(p: Pipeline, scale: Scale, split: str, expert: str) -> Path:
    """The expert's episodes on the scenes of ``split`` a policy is evaluated on, for its imitation error:
    the expert-row evaluation's dataset, or (resumed from a record, which keeps only its episode list) the
    same scenes generated again into ``heldout/`` (deterministic: the same episodes). ``expert``: a planner
    or ``landmark_no_endpoints``."""
    root = p.out / "expert_eval" / f"{split}_{expert}"
    if any(root.glob("data/*/*.parquet")):
        return root
    root = p.out / "heldout" / f"{split}_{expert}"
    planner, extra = planner_of(expert), planner_args(expert)
    p.generate(f"heldout_{split}_{expert}", split, planner, scale.expert_eval_episodes, root, False, extra)
    return root

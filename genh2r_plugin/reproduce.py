"""genh2r-reproduce: scenes -> demonstrations -> training -> evaluation, stage by stage, resumable.

Every stage is one of the user-facing commands (``genh2r-generate``, ``lerobot-train``,
``lerobot-eval``) run as a process, so a result here is what a user gets from the same commands. A
finished stage leaves a marker in ``<out>/stages/``; a re-run skips it. Each stage's output goes to
``<out>/logs/<stage>.log`` and the progress to ``<out>/reproduce.log``. After every evaluation the
tables are rewritten from the stages done so far (``results.md``, ``results.json``, the success-vs-time
curves and a GIF grid of episodes), so an interrupted run still shows what it has measured;
``--publish docs`` copies them into the repository's ``docs/``, with a record of the stages
(``docs/results_record/<scale>/``: markers and metrics, about 1 MB at ``small``) that ``--resume-from``
continues from on another machine: recorded evaluations are kept, and only what the missing ones need is
re-run.

The runs are ordered so that one training seed of every row comes first (the main table, then the
ablations and the data-scale row), then the other seeds of the main table.

    genh2r-reproduce --scale tiny --out outputs/reproduce_tiny
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .constants import FUTURE_OBJECT_POSES, OBS_POINTCLOUD, PAST_OBJECT_MOTION
from .demos import EXPERT_VERSION

log = logging.getLogger("genh2r.reproduce")

RESULT_FILES = (
    "results.md",
    "results.json",
    "results_success_curves.png",
    "results_ablation_curves.png",
    "results_episodes.gif",
)
# the imitation error's names for a policy's own demonstrations, and for those of them without DART noise
# (the same states as the expert's own episodes it is also scored on)
TRAINING_SET = "training demonstrations"
CLEAN_TRAINING_SET = "clean training episodes"
# the checkpoint the repository ships (genh2r-dagger's CPU recipe; policies/genh2r/README.md)
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "policies" / "genh2r" / "dagger_simple_cpu"
SHIPPED_METHOD = "genh2r, shipped checkpoint (policies/genh2r/dagger_simple_cpu)"
RECORD_DIR = "results_record"  # under --publish: what a run on another machine resumes from
# the paper's own t0 row for its method (Table 1), shown beside ours and labelled as the paper's
PAPER_T0_GENH2R = {"S": 41.43, "AS": 22.3}


@dataclass(frozen=True)
class Scale:
    demo_split: str
    demo_scenes: int  # attempted expert episodes per planner (successes are kept)
    planners: tuple[str, ...]
    steps: int  # training steps per policy
    batch_size: int
    eval_splits: tuple[str, ...]  # the main table's columns; ablations use the first
    eval_episodes: int  # first scenes of each evaluation split
    expert_eval_episodes: int  # expert rows of the table, on the evaluation splits
    baselines: tuple[str, ...] = ("act",)
    seeds: tuple[int, ...] = (1000,)  # training seeds of the main table's rows
    ablations: bool = False  # w/o flow, w/o prediction, w/o both, frame stacking, w/o endpoints, w/o DART
    data_fraction: float | None = None  # also train on this share of the landmark demonstrations
    dart_fraction: float = 0.5  # DART noise on the training demonstrations (the paper's 0.5)
    diffusion_eval_episodes: int | None = None  # diffusion's sampling is slow on a CPU
    column_episodes: int | None = None  # learned policies on the splits after the first (None: eval_episodes)
    # (training split, evaluation split) of the w/o-endpoints ablation where demo_split has no endpoints: the
    # landmark demonstrations with and without them, each row trained there (table "endpoints")
    endpoints_pair: tuple[str, str] | None = None
    video_size: int = 256  # LeRobot's eval videos (its first 10 episodes)
    # also evaluate the shipped genh2r checkpoint (SHIPPED_CHECKPOINT) on this many scenes of the first
    # evaluation split, beside what the run trains (0: not)
    shipped_episodes: int = 0


SCALES_DIR = Path(__file__).resolve().parents[1] / "datasets" / "scales"  # one recipe file per scale


def load_scale(path: Path) -> Scale:
    """A scale recipe (``datasets/scales/<name>.json``): ``Scale``'s fields by name, lists for tuples, and a
    free-text ``description``. A wrong file names the file, the field and what is allowed."""
    from .demos.planners import PLANNERS
    from .scenes import check_split

    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    fields = {f.name: f for f in dataclasses.fields(Scale)}
    unknown = sorted(set(data) - set(fields) - {"description"})
    if unknown:
        raise ValueError(f"{path}: unknown field {unknown}; allowed: description, {', '.join(fields)}")
    missing = [n for n, f in fields.items() if f.default is dataclasses.MISSING and n not in data]
    if missing:
        raise ValueError(f"{path}: missing field {missing}")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k != "description"}
    scale = Scale(**kw)
    for name in ("demo_scenes", "steps", "batch_size", "eval_episodes", "expert_eval_episodes"):
        if not isinstance(getattr(scale, name), int) or getattr(scale, name) < 1:
            raise ValueError(f"{path}: {name} must be an integer >= 1, got {getattr(scale, name)!r}")
    if not scale.planners or set(scale.planners) - set(PLANNERS):
        raise ValueError(f"{path}: planners must be some of {list(PLANNERS)}, got {list(scale.planners)}")
    for split in (scale.demo_split, *scale.eval_splits, *(scale.endpoints_pair or ())):
        try:
            check_split(split)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    if scale.data_fraction is not None and not 0 < scale.data_fraction <= 1:
        raise ValueError(f"{path}: data_fraction must be in (0, 1] or null, got {scale.data_fraction}")
    if not 0 <= scale.dart_fraction <= 1:
        raise ValueError(f"{path}: dart_fraction must be in [0, 1], got {scale.dart_fraction}")
    return scale


def load_scales(directory: Path = SCALES_DIR) -> dict[str, Scale]:
    """Every scale recipe under ``directory``, by file name (``tiny``, ``small``, ``medium``, ``paper``)."""
    return {p.stem: load_scale(p) for p in sorted(Path(directory).glob("*.json"))}


SCALES = load_scales()

ABLATIONS = (  # (row, policy options, demonstrations)
    ("genh2r w/o flow", ("--policy.use_flow=false",), "landmark"),
    ("genh2r w/o prediction", ("--policy.use_prediction=false",), "landmark"),
    (
        "genh2r w/o flow, w/o prediction",
        ("--policy.use_flow=false", "--policy.use_prediction=false"),
        "landmark",
    ),
    (
        "genh2r with frame stacking (no flow)",
        ("--policy.use_flow=false", "--policy.frame_stacking=true"),
        "landmark",
    ),
    ("genh2r w/o endpoints (landmark demos planned without endpoints)", (), "landmark_no_endpoints"),
    # not one of the paper's rows: the same scenes with no DART noise, whose corrections a one-frame policy
    # cannot predict (README, "What stops it fitting")
    ("genh2r w/o DART (landmark demos without noise; not a paper row)", (), "landmark_no_dart"),
)


@dataclass(frozen=True)
class Run:
    """One trained policy: its row, its demonstrations and its seed."""

    name: str
    table: str  # "main", "ablation", "endpoints" or "data"
    method: str
    policy: str  # genh2r | act | diffusion
    demos: str  # a planner, landmark_no_endpoints or landmark_no_dart
    policy_args: tuple[str, ...]
    seed: int
    data_fraction: float = 1.0
    eval_args: tuple[str, ...] = field(default=())
    demo_split: str | None = None  # where its demonstrations come from (None: the scale's demo_split)
    eval_split: str | None = None  # its one evaluation split (None: the table's)


def plan_runs(scale: Scale) -> list[Run]:
    """Every training run of ``scale``: one seed of every row first, then the main table's other seeds."""

    def genh2r(planner: str, seed: int) -> Run:
        return Run(
            f"genh2r_{planner}_s{seed}",
            "main",
            f"genh2r from {planner} demonstrations",
            "genh2r",
            planner,
            ("--policy.type=genh2r",),
            seed,
        )

    def baseline(name: str, seed: int) -> Run:  # LeRobot's own policies on the landmark demonstrations
        label = "ACT" if name == "act" else name
        return Run(
            f"{name}_landmark_s{seed}",
            "main",
            f"LeRobot {label} from landmark demonstrations",
            name,
            "landmark",
            tuple(_baseline_args(name, scale.steps)),
            seed,
            eval_args=tuple(_baseline_eval_args(name)),
        )

    def main_rows(seed: int) -> list[Run]:
        rows = [genh2r("landmark", seed)] if "landmark" in scale.planners else []
        rows += [baseline(b, seed) for b in scale.baselines if b == "act"]
        rows += [genh2r(p, seed) for p in scale.planners if p != "landmark"]
        # diffusion last: its evaluation is the slowest on a CPU
        return rows + [baseline(b, seed) for b in scale.baselines if b != "act"]

    first = scale.seeds[0]
    runs = main_rows(first)
    if scale.ablations:
        for i, (method, args, demos) in enumerate(ABLATIONS):
            if demos == "landmark_no_endpoints" and not _has_endpoints(scale.demo_split):
                # nothing to leave out there (the demonstrations would be the landmark ones): on t0, as a pair
                runs += _endpoints_pair(scale, f"ablation{i}_s{first}", method, first)
                continue
            if demos == "landmark_no_dart" and scale.dart_fraction == 0:
                continue  # the landmark demonstrations have no noise already
            runs.append(
                Run(
                    f"ablation{i}_s{first}",
                    "ablation",
                    method,
                    "genh2r",
                    demos,
                    ("--policy.type=genh2r", *args),
                    first,
                )
            )
    if scale.data_fraction:
        pct = round(100 * scale.data_fraction)
        runs.append(
            Run(
                f"genh2r_landmark_{pct}pct_s{first}",
                "data",
                f"genh2r, {pct} % of the landmark demonstrations",
                "genh2r",
                "landmark",
                ("--policy.type=genh2r",),
                first,
                data_fraction=scale.data_fraction,
            )
        )
    for seed in scale.seeds[1:]:
        runs += main_rows(seed)
    return runs


def _endpoints_pair(scale: Scale, name: str, method: str, seed: int) -> list[Run]:
    """The w/o-endpoints ablation of a scale trained on ``simple`` scenes: genh2r from landmark
    demonstrations of ``endpoints_pair``'s training split, planned with and without endpoints, both
    evaluated on its evaluation split (none without an ``endpoints_pair``)."""
    if scale.endpoints_pair is None:
        return []
    train, test = scale.endpoints_pair
    common = dict(policy="genh2r", policy_args=("--policy.type=genh2r",), seed=seed, demo_split=train)
    return [
        Run(f"endpoints_landmark_s{seed}", "endpoints", f"genh2r from landmark demonstrations of `{train}`",
            demos="landmark", eval_split=test, **common),
        Run(name, "endpoints", method, demos="landmark_no_endpoints", eval_split=test, **common),
    ]  # fmt: skip


def _has_endpoints(split: str) -> bool:
    """Whether the split's trajectories have segments to cut: a ``simple`` one is a single straight reach,
    so the forecaster finds no endpoint and the landmark planner plans the same without endpoints (the
    small run's two demonstration sets were equal action for action)."""
    return not split.startswith("simple")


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
        done = {"command": args, "wall_s": time.time() - t0, "commit": _commit(), **(meta or {})}
        marker.write_text(json.dumps(done, indent=1))
        log.info("stage %-32s done in %.0f s", name, time.time() - t0)

    def unchanged(self, name: str, args: list[str]) -> bool:
        """Whether stage ``name`` is recorded with the settings of ``args`` (or not recorded at all)."""
        marker = self.out / "stages" / f"{name}.json"
        if not marker.exists():
            return True
        recorded = json.loads(marker.read_text()).get("command")
        return recorded is None or _settings(recorded) == _settings(args)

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
            out / "genh2r_metrics.json",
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
    _check_expert_version(out)
    state = {"scale": scale_name, "command": command, "publish": publish}
    for split in scale.eval_splits:  # the experts themselves, on the evaluation scenes
        for planner in scale.planners:
            root = out / "expert_eval" / f"{split}_{planner}"
            p.generate(f"expert_{split}_{planner}", split, planner, scale.expert_eval_episodes, root, True)
    for _, split, key in _no_endpoints_experts(scale):  # beside the w/o-endpoints row, with its expert
        root = out / "expert_eval" / f"{split}_{key}"
        n, extra = scale.expert_eval_episodes, _planner_args(key)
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
        evaluations = _evaluations(scale, r)
        # a data-fraction run's recorded episodes, to compare like with like
        recorded_episodes = _recorded_episodes(out, r.name)
        args, _ = p.train_command(
            r.name,
            # (a baseline's state-only copy compares the same: paths)
            _demo_root(p, scale, r.demos, r.demo_split),
            list(r.policy_args),
            scale.steps,
            scale.batch_size,
            r.seed,
            recorded_episodes,
        )
        scored = out / "imitation" / f"{r.name}.json"
        if scored.exists() and _imitation(out, r.name) is None:  # scored by another version: again
            log.info("run %-34s imitation error of another version: scoring it again", r.name)
            p.forget(f"imitation_{r.name}")
            scored.unlink()
        if not p.unchanged(f"train_{r.name}", args):  # e.g. a baseline's settings changed since the record
            log.info("run %-34s recorded with other settings: training and evaluating again", r.name)
            for _, name in evaluations:
                p.forget(f"eval_{name}")
                (out / "eval" / name / "genh2r_metrics.json").unlink(missing_ok=True)
            p.forget(f"imitation_{r.name}")
            scored.unlink(missing_ok=True)
        elif all(_eval_metrics(out, name) is not None for _, name in evaluations) and (
            r.policy != "genh2r" or _imitation(out, r.name) is not None
        ):
            log.info("run %-34s evaluated before, skipped", r.name)
            continue  # nothing to train for (a resumed record keeps results, not checkpoints)
        data = _demos(p, scale, r.demos, r.demo_split)
        if r.policy != "genh2r":
            data = _state_only_demos(p, data)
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
            held_out = _held_out_demos(p, scale, split, _expert_of(r.demos))
            clean = _clean_episodes(data, episodes)  # none where every episode has DART noise
            datasets = {
                TRAINING_SET: (data, episodes),
                **({CLEAN_TRAINING_SET: (data, clean)} if clean else {}),
            }
            datasets[split] = (held_out, None)
            p.imitation_error(r.name, model, datasets)
        for split, name in evaluations:
            n = _eval_episodes(scale, r.policy, split, first_column=split == evaluations[0][0])
            p.evaluate(name, model, split, n, r.eval_args, scale.video_size)
            write_results(out, scale, state)
    return write_results(out, scale, state, finished=True)


def _evaluations(scale: Scale, r: Run) -> list[tuple[str, str]]:
    """(split, evaluation name) of run ``r``: every split for the main table, the first for the others
    (or the run's own ``eval_split``)."""
    splits = scale.eval_splits if r.table == "main" else scale.eval_splits[:1]
    splits = (r.eval_split,) if r.eval_split else splits
    return [(split, f"{r.name}_{split}") for split in splits]


def _no_endpoints_experts(scale: Scale) -> list[tuple[str, str, str]]:
    """(table, split, expert) beside each evaluation of a w/o-endpoints row: the landmark expert planned
    without endpoints, and in the pair's own table the one with them too (the ablation table has it in the
    main table)."""
    runs = [r for r in plan_runs(scale) if r.demos == "landmark_no_endpoints"]
    splits = sorted({(r.table, split) for r in runs for split, _ in _evaluations(scale, r)})
    keys = {"endpoints": ("landmark", "landmark_no_endpoints")}
    return [(t, split, k) for t, split in splits for k in keys.get(t, ("landmark_no_endpoints",))]


def _eval_episodes(scale: Scale, policy: str, split: str, first_column: bool | None = None) -> int:
    """How many scenes of ``split`` a learned ``policy`` is evaluated on: the first split's count, fewer on
    the other columns (``column_episodes``) and for diffusion (``diffusion_eval_episodes``), whose sampling
    is slow. ``first_column``: whether ``split`` is the run's first (default: the scale's first split)."""
    n = scale.eval_episodes
    first_column = split == scale.eval_splits[0] if first_column is None else first_column
    if not first_column and scale.column_episodes:
        n = min(n, scale.column_episodes)
    if policy == "diffusion" and scale.diffusion_eval_episodes:
        n = min(n, scale.diffusion_eval_episodes)
    return n


def _all_evaluated(out: Path, scale: Scale) -> bool:
    """Whether every evaluation the plan of ``scale`` asks for is there (then a report is a finished one)."""
    runs = plan_runs(scale)
    evaluated = all(_eval_metrics(out, name) is not None for r in runs for _, name in _evaluations(scale, r))
    return evaluated and all(_imitation(out, r.name) is not None for r in runs if r.policy == "genh2r")


def _check_expert_version(out: Path) -> None:
    """Refuse to continue a run whose demonstrations came from experts of another version."""
    for marker in sorted((out / "stages").glob("*.json")):
        if marker.name.startswith(("demos_", "expert_")):
            version = json.loads(marker.read_text()).get("expert_version", 1)  # 1: before versions
            if version != EXPERT_VERSION:
                raise RuntimeError(
                    f"{marker}: expert_version is {version}, but this code's experts are version "
                    f"{EXPERT_VERSION}, and every row of the tables depends on them: start a new run "
                    "(another --out, without --resume-from)"
                )


def _normalised(arg: str) -> str:
    """``--key=value`` with a number written one way (``1e-4`` and ``0.0001`` are one setting)."""
    key, sep, value = arg.partition("=")
    try:
        number = float(value)
    except ValueError:
        return arg
    return f"{key}{sep}{number!r}" if sep else arg


def _settings(command: list[str]) -> list[str]:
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


def _recorded_episodes(out: Path, name: str) -> list[int] | None:
    """The --dataset.episodes a recorded training used (a data-fraction run), so that settings compare."""
    marker = out / "stages" / f"train_{name}.json"
    if not marker.exists():
        return None
    for a in json.loads(marker.read_text())["command"]:
        if a.startswith("--dataset.episodes="):
            return json.loads(a.split("=", 1)[1])
    return None


def _demo_root(p: Pipeline, scale: Scale, key: str, split: str | None = None) -> Path:
    return p.out / "data" / f"{split or scale.demo_split}_{key}"


# what only genh2r reads: LeRobot's ACT and diffusion read observation.state and environment_state
POINT_CLOUD_FEATURES = (OBS_POINTCLOUD, FUTURE_OBJECT_POSES, PAST_OBJECT_MOTION)


def _state_only_demos(p: Pipeline, data: Path) -> Path:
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
    args = [
        str(p.bin / "lerobot-edit-dataset"),
        f"--repo_id=local/{data.name}",
        f"--root={data}",
        f"--new_repo_id=local/{out.name}",
        f"--new_root={out}",
        "--operation.type=remove_feature",
        f"--operation.feature_names={json.dumps(list(POINT_CLOUD_FEATURES))}",
    ]
    p.stage(name, args, out / "meta" / "info.json", {"source": source}, clean=out)
    return out


def _demos(p: Pipeline, scale: Scale, key: str, split: str | None = None) -> Path:
    """The training demonstrations ``key`` (a planner, landmark_no_endpoints or landmark_no_dart) of
    ``split`` (default: the scale's), generated on first use."""
    planner, extra = _planner_of(key), ("--dart-fraction", str(scale.dart_fraction), *_planner_args(key))
    if key == "landmark_no_dart":
        extra = ("--dart-fraction", "0")
    split = split or scale.demo_split
    data = _demo_root(p, scale, key, split)
    name = f"demos_{key}" if split == scale.demo_split else f"demos_{split}_{key}"
    p.generate(name, split, planner, scale.demo_scenes, data, False, extra)
    return data


def _planner_of(demos: str) -> str:
    """The planner of a demonstration set (``landmark_no_dart`` and ``landmark_no_endpoints``: landmark)."""
    return demos.split("_", 1)[0]


def _expert_of(demos: str) -> str:
    """The expert a demonstration set's policy is scored against: its planner, as it plans (without
    endpoints for ``landmark_no_endpoints``; DART's noise is not the expert's)."""
    return demos if demos == "landmark_no_endpoints" else _planner_of(demos)


def _planner_args(expert: str) -> tuple[str, ...]:
    """genh2r-generate's planner options for an expert key (``landmark_no_endpoints``: --endpoints none)."""
    return ("--endpoints", "none") if expert == "landmark_no_endpoints" else ()


def _clean_episodes(data: Path, episodes: list[int] | None) -> list[int]:
    """The episodes of ``data`` (of ``episodes``, if given) recorded without DART noise."""
    recorded = json.loads((data / "meta" / "genh2r_episodes.json").read_text())
    clean = [e["episode_index"] for e in recorded if not e.get("dart")]
    return clean if episodes is None else [e for e in clean if e in set(episodes)]


def _held_out_demos(p: Pipeline, scale: Scale, split: str, expert: str) -> Path:
    """The expert's episodes on the scenes of ``split`` a policy is evaluated on, for its imitation error:
    the expert-row evaluation's dataset, or (resumed from a record, which keeps only its episode list) the
    same scenes generated again into ``heldout/`` (deterministic: the same episodes). ``expert``: a planner
    or ``landmark_no_endpoints``."""
    root = p.out / "expert_eval" / f"{split}_{expert}"
    if any(root.glob("data/*/*.parquet")):
        return root
    root = p.out / "heldout" / f"{split}_{expert}"
    planner, extra = _planner_of(expert), _planner_args(expert)
    p.generate(f"heldout_{split}_{expert}", split, planner, scale.expert_eval_episodes, root, False, extra)
    return root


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
) -> list[str]:
    """``lerobot-train`` on a local genh2r dataset into ``out``, saving only at the end (what every stage
    here and every ``genh2r-dagger`` round runs; a recorded stage compares this list)."""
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
        f"--save_freq={steps}",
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


def _commit() -> str:
    git = ["git", "rev-parse", "--short", "HEAD"]
    return subprocess.run(git, capture_output=True, text=True, cwd=Path(__file__).parent).stdout.strip()


POLICY_CONFIGS = Path(__file__).resolve().parents[1] / "policies"  # lerobot-train --config_path files
BASELINE_CONFIG = "train_genh2r_small.json"  # policies/<name>/: ACT's and diffusion's settings here
RUN_FIELDS = ("device", "push_to_hub")  # set by each stage's own command, not by the policy's settings


def _cli_value(value) -> str:
    """A JSON value as draccus reads it on LeRobot's command line."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def _baseline_args(name: str, steps: int) -> list[str]:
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


def _baseline_eval_args(name: str) -> list[str]:
    # 10 DDIM steps instead of 100 DDPM steps: a CPU episode otherwise takes over 10 minutes
    return (
        ["--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10"]
        if name == "diffusion"
        else []
    )


# ----------------------------------------------------------------------------------------- results


def _expert_episodes(out: Path, split: str, planner: str) -> list[dict] | None:
    path = out / "expert_eval" / f"{split}_{planner}" / "meta" / "genh2r_episodes.json"
    if not path.exists():
        return None
    return [
        {"outcome": e["outcome"], "time": e["time"], "scene_index": e["scene_index"]}
        for e in json.loads(path.read_text())
    ]


def _imitation(out: Path, name: str) -> dict | None:
    """Run ``name``'s imitation errors (``genh2r-imitation-error``), if scored by this version of it."""
    from .policies.genh2r.imitation_error import RESULT_VERSION

    path = out / "imitation" / f"{name}.json"
    if not path.exists():
        return None
    result = json.loads(path.read_text())
    return result["datasets"] if result.get("version") == RESULT_VERSION else None


def _eval_metrics(out: Path, name: str) -> dict | None:
    path = out / "eval" / name / "genh2r_metrics.json"
    return json.loads(path.read_text()) if path.exists() else None


def _metrics(episodes: list[dict]) -> dict:
    from .sim.metrics import EpisodeResult, compute_metrics

    m = compute_metrics([EpisodeResult.from_record(e) for e in episodes])
    return m.to_dict()


KEYS = (
    "success_rate",
    "mean_success_time",
    "average_success",
    "hand_contact_rate",
    "drop_rate",
    "timeout_rate",
)


def _aggregate(per_seed: list[dict]) -> dict:
    """Mean and standard deviation over seeds (population std; T over the seeds that had a success)."""
    agg = {"seeds": len(per_seed), "episodes": sum(m["num_episodes"] for m in per_seed)}
    for k in KEYS:
        vals = [m[k] for m in per_seed if m[k] is not None and m[k] == m[k]]
        agg[k] = float(np.mean(vals)) if vals else None
        agg[k + "_std"] = float(np.std(vals)) if len(vals) > 1 else None
    return agg


def collect(out: Path, scale: Scale) -> dict:
    """Every measured row so far: {table: [{method, split: {aggregate, per_seed, episodes}}]}."""
    tables: dict[str, list[dict]] = {"main": [], "ablation": [], "endpoints": [], "data": []}

    def expert_row(method: str, key: str, splits: tuple[str, ...]) -> dict:
        row = {"method": f"{method} (expert, privileged)", "kind": "expert", "splits": {}}
        for split in splits:
            eps = _expert_episodes(out, split, key)
            if eps:
                m = _metrics(eps)
                row["splits"][split] = {**_aggregate([m]), "per_seed": [m], "episodes_list": eps}
        return row

    for planner in scale.planners:
        row = expert_row(f"{planner} planner", planner, scale.eval_splits)
        if row["splits"]:
            tables["main"].append(row)
    for table, split, key in _no_endpoints_experts(scale):
        method = "landmark planner" + (" w/o endpoints" if key == "landmark_no_endpoints" else "")
        row = expert_row(method, key, (split,))
        if row["splits"]:
            tables[table].append(row)
    if scale.shipped_episodes:
        split = scale.eval_splits[0]
        m = _eval_metrics(out, f"shipped_genh2r_{split}")
        if m is not None:
            per = {k: m[k] for k in (*KEYS, "num_episodes", "mean_planning_time")}
            cell = {"per_seed": [per], "episodes_list": m["episodes"], "seed_values": [None]}
            cell.update(_aggregate([per]))
            tables["main"].append(
                {"method": SHIPPED_METHOD, "kind": "genh2r", "splits": {split: cell}, "runs": []}
            )
    by_method: dict[tuple[str, str], dict] = {}
    for r in plan_runs(scale):
        row = by_method.setdefault(
            (r.table, r.method), {"method": r.method, "kind": r.policy, "splits": {}, "runs": []}
        )
        for split, name in _evaluations(scale, r):
            m = _eval_metrics(out, name)
            if m is None:
                continue
            s = row["splits"].setdefault(split, {"per_seed": [], "episodes_list": [], "seed_values": []})
            s["per_seed"].append({k: m[k] for k in (*KEYS, "num_episodes", "mean_planning_time")})
            s["seed_values"].append(r.seed)
            s["episodes_list"] += m["episodes"]
            row["runs"].append(name)
        errors = _imitation(out, r.name) if r.policy == "genh2r" else None
        if errors is not None:
            row.setdefault("imitation", []).append(errors)
    for (table, _), row in by_method.items():
        for s in row["splits"].values():
            s.update(_aggregate(s["per_seed"]))
        if row["splits"] or row.get("imitation"):  # the imitation error comes before the evaluations
            tables[table].append(row)
    return tables


def _cell(agg: dict, key: str, digits: int = 1) -> str:
    v, sd = agg.get(key), agg.get(key + "_std")
    if v is None:
        return "-"
    return f"{v:.{digits}f} ± {sd:.{digits}f}" if sd is not None else f"{v:.{digits}f}"


def _table(rows: list[dict], splits: tuple[str, ...]) -> list[str]:
    head = (
        "| method | "
        + " | ".join(f"{s}: S | T | AS" for s in splits)
        + " | hand contact | drop | timeout | seeds × episodes |"
    )
    cols = 3 * len(splits) + 5
    lines = [head, "|" + "---|" * cols]
    for row in rows:
        cells = [row["method"]]
        first = None
        for split in splits:
            agg = row["splits"].get(split)
            if agg is None:
                cells += ["not run yet"] * 3
                continue
            first = first or agg
            cells += [
                _cell(agg, "success_rate"),
                _cell(agg, "mean_success_time", 2),
                _cell(agg, "average_success"),
            ]
        if first is None:
            continue
        cells += [_cell(first, "hand_contact_rate"), _cell(first, "drop_rate"), _cell(first, "timeout_rate")]
        cells.append(f"{first['seeds']} × {first['episodes'] // max(1, first['seeds'])}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _failure_table(rows: list[dict], splits: tuple[str, ...]) -> list[str]:
    """The failure breakdown on the main table's columns after the first (the main table carries the
    first column's): hand contact, drop, timeout per column, mean ± std over the seeds."""
    if len(splits) < 2:
        return []
    kinds = ("hand_contact_rate", "drop_rate", "timeout_rate")
    lines = []
    for row in rows:
        if not any(split in row["splits"] for split in splits[1:]):
            continue  # nothing measured beyond the first column yet
        cells = []
        for split in splits[1:]:
            agg = row["splits"].get(split)
            cells += [_cell(agg, k) for k in kinds] if agg else ["not run yet"] * len(kinds)
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    if not lines:
        return []  # a partial run that has evaluated no later column yet
    head = "| method | " + " | ".join(f"{s}: hand contact | drop | timeout" for s in splits[1:]) + " |"
    return [
        f"### Failures on {', '.join(f'`{s}`' for s in splits[1:])} (percent of episodes)",
        "",
        head,
        "|" + "---|" * (1 + len(kinds) * (len(splits) - 1)),
        *lines,
        "",
    ]


PHASE_COLUMNS = (  # (failure, phase, column): failure_phases' keys, as the phase table's columns
    ("hand_contact", "before_close", "hand contact before the close"),
    ("hand_contact", "after_close", "after"),
    ("drop", "released_before_close", "drop, let go before the close"),
    ("drop", "released_after_close", "after"),
    ("timeout", "never_closed", "timeout, never closed"),
    ("timeout", "closed", "closed"),
)


def _phase_table(rows: list[dict], split: str) -> list[str]:
    """Each learned row's failures split at its first close command (``sim.metrics.failure_phases``), in
    percent of its episodes over all seeds: a bad approach fails before the close, a bad grasp after.
    Rows whose evaluations predate the close and release times are left out."""
    from .sim.metrics import EpisodeResult, failure_phases

    lines = []
    for row in rows:
        episodes = row["splits"].get(split, {}).get("episodes_list") or []
        if row["kind"] == "expert" or not episodes or any("close_time" not in e for e in episodes):
            continue
        results = [EpisodeResult.from_record(e) for e in episodes]
        phases = failure_phases(results)
        cells = [f"{100.0 * phases[f][p] / len(results):.1f}" for f, p, _ in PHASE_COLUMNS]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + f" | {len(results)} |")
    if not lines:
        return []
    head = "| method | " + " | ".join(c for _, _, c in PHASE_COLUMNS) + " | episodes |"
    return [
        f"### When the learned policies fail ({split}, all seeds pooled)",
        "",
        "Each failure against the policy's first close command: hand contact before it is the approach "
        "running into the hand; a drop whose object the person let go of before it was knocked loose by "
        "a finger pad on the way in; a timeout that closed carried nothing. Percent of all episodes. "
        "genh2r closes by its grasp rule; ACT and diffusion output the gripper themselves, and their close "
        "is their first gripper command below half open (for diffusion often sampling noise in the first "
        "steps, so its split says little).",
        "",
        head,
        "|" + "---|" * (len(PHASE_COLUMNS) + 2),
        *lines,
        "",
    ]


IMITATION_COLUMNS = ((TRAINING_SET, "action_error"), (CLEAN_TRAINING_SET, "action_error"))
HELD_OUT_COLUMNS = ("action_error", "prediction_error", "mean_action_error")


def _imitation_table(rows: list[dict], split: str, intro: list[str] | None = None) -> list[str]:
    """Each genh2r row's open-loop imitation error (``genh2r-imitation-error``) in mm, mean ± std over its
    seeds: on its own training demonstrations (the fit) and on its expert's episodes of ``split``.
    ``intro``: the heading and text above it (default: the main one's)."""
    lines = []
    for row in rows:
        per_seed = row.get("imitation") or []
        if not per_seed:
            continue
        cells = []
        for dataset, key in (*IMITATION_COLUMNS, *((split, k) for k in HELD_OUT_COLUMNS)):
            vals = [1000 * e[dataset][key] for e in per_seed if e.get(dataset, {}).get(key) is not None]
            agg = {"v": np.mean(vals), "v_std": np.std(vals) if len(vals) > 1 else None} if vals else {}
            cells.append(_cell(agg, "v", 2))
        frames = per_seed[0].get(split, {}).get("frames", "-")
        lines.append(f"| {row['method']} | " + " | ".join(cells) + f" | {len(per_seed)} | {frames} |")
    if not lines:
        return []
    intro = intro or [
        "## Imitation error on the experts' frames (open loop)",
        "",
        "Each genh2r checkpoint's own training losses in eval mode (`genh2r-imitation-error`): the action's "
        "point-matching distance (mean L1 over the gripper's control points) and the forecast's, in mm, on "
        "the frames before the expert closes. On the training demonstrations it is the fit (on all of them, "
        "DART's corrections from perturbed states included, and on the episodes recorded without noise); "
        f"on `{split}` it is the same planner's expert on the evaluation scenes, never trained on (a row "
        "distilled from dense demonstrations is scored on the dense expert's episodes, w/o endpoints on the "
        "landmark expert's planned without them). Open loop: the policy sees the expert's states, not its "
        "own drift. Beside it, the same distance for always answering the mean action of the training "
        "demonstrations: a policy that learnt nothing of the scene. Mean ± std over the seeds.",
    ]
    return [
        *intro,
        "",
        f"| method | training demonstrations: action | clean ones: action | {split}: action | forecast | "
        f"the mean training action | seeds | {split} frames |",
        "|---|---|---|---|---|---|---|---|",
        *lines,
        "",
    ]


def _markdown(results: dict, scale: Scale) -> str:
    s = results["config"]
    splits = tuple(s["eval_splits"])
    t = results["tables"]
    status = (
        "finished"
        if results["finished"]
        else "**partial: the run was still going or stopped; re-running resumes it**"
    )
    lines = [
        f"# Results at scale `{results['scale']}`",
        "",
        f"Produced by `{results['command']}`; {results['wall_s'] / 60:.0f} min of stages so far "
        f"({status}); stages done: {results['stages_done']}, at commits "
        + ", ".join(f"`{c}` ({n})" for c, n in results.get("stage_commits", {}).items())
        + f"; tables written at `{results['commit']}`.",
        "",
        f"- Demonstrations: {s['demo_scenes']} attempted scenes of `{s['demo_split']}` per planner "
        f"(successful episodes kept), DART noise on {100 * s['dart_fraction']:.0f} % of them.",
        f"- Training: {s['steps']} steps of {s['batch_size']} per policy, training seeds {list(s['seeds'])} "
        "for the main table (one seed for the ablations and the data-scale row).",
        f"- Evaluation: {_evaluation_counts(scale)} (experts: {s['expert_eval_episodes']} of each; "
        f"diffusion: {max(_eval_episodes(scale, 'diffusion', x) for x in splits)} at most). S and AS in "
        "percent, T in seconds; mean ± std over the seeds"
        + (
            "; Table 1's failure shares are the first split's, the other splits' follow it."
            if len(splits) > 1
            else "."
        ),
        *_carry_over_note(scale),
        "",
        "## Table 1 form: experts, the distilled genh2r policy, LeRobot baselines",
        "",
        *_table(t["main"], splits),
        "",
        *_failure_table(t["main"], splits),
        f"For reference, **the paper's** reported t0 row for its own method (ShapeNet objects, DexYCB "
        f"and GenH2R-Sim hands, 1M demonstrations, GPU training): S {PAPER_T0_GENH2R['S']}, "
        f"AS {PAPER_T0_GENH2R['AS']}. It is not a number of ours.",
        "",
        "![success vs. time](results_success_curves.png)",
        "",
        *_phase_table(t["main"] + t["ablation"] + t["data"], splits[0]),
    ]
    if s["ablations"]:
        base = [r for r in t["main"] if r["method"] == "genh2r from landmark demonstrations"]
        lines += [
            "## Table 2 form: ablations (landmark demonstrations, first seed)",
            "",
            *_table(_first_seed(base) + t["ablation"], splits[:1]),
            "",
            "![ablations](results_ablation_curves.png)",
            "",
            *_endpoints_section(t["endpoints"], scale),
        ]
    if s["data_fraction"]:
        base = [r for r in t["main"] if r["method"] == "genh2r from landmark demonstrations"]
        lines += ["## Data scale (first seed)", "", *_table(_first_seed(base) + t["data"], splits[:1]), ""]
    lines += _imitation_table(t["main"] + t["ablation"] + t["data"], splits[0])
    lines += [
        "## Episodes",
        "",
        "A success and each failure kind, from the evaluation videos (LeRobot renders the first 10 "
        "episodes of each run):",
        "",
        "![episodes](results_episodes.gif)",
        "",
    ]
    return "\n".join(lines) + "\n"


def _endpoints_section(rows: list[dict], scale: Scale) -> list[str]:
    """The w/o-endpoints ablation of a scale trained on ``simple`` scenes, which have no endpoint to leave
    out: the pair trained on ``endpoints_pair``'s split, both experts beside it (or why there is none)."""
    if _has_endpoints(scale.demo_split):
        return []  # the w/o-endpoints row is in the ablation table
    why = (
        f"Every `{scale.demo_split}` trajectory is one straight reach, so there is no endpoint to leave out "
        "there (the forecaster cuts none, and the landmark demonstrations planned without endpoints are the "
        "same, action for action)."
    )
    if scale.endpoints_pair is None:
        return [f"No w/o-endpoints row: {why} It is an ablation for `t0`.", ""]
    train, test = scale.endpoints_pair
    n = _eval_episodes(scale, "genh2r", test, first_column=True)
    return [
        f"### w/o endpoints, on `{train}` (first seed)",
        "",
        f"{why} So the pair is trained on `{train}`: landmark demonstrations of its first "
        f"{scale.demo_scenes} scenes planned with the forecaster's endpoints and without any "
        f"(`--endpoints none`), DART on {100 * scale.dart_fraction:.0f} % of them, {scale.steps} steps "
        f"of {scale.batch_size} each, the first seed; both evaluated on the first {n} scenes of `{test}`, "
        f"with the two experts on the same scenes ({scale.expert_eval_episodes}).",
        "",
        *_table(rows, (test,)),
        "",
        *_phase_table(rows, test),
        *_imitation_table(
            rows,
            test,
            [
                f"#### The pair's imitation error (open loop, mm; `{test}`: each row's own expert)",
                "",
                "As in the imitation-error table below: the w/o-endpoints row is scored on the episodes of "
                "the landmark expert planned without endpoints, the other on the one with them.",
            ],
        ),
    ]


def _evaluation_counts(scale: Scale) -> str:
    """'the first 24 scenes of `simple_test`, 12 of `t0_test` and `unseen_test`': the learned policies'
    counts (``_eval_episodes``), the splits that share one grouped."""
    groups: list[tuple[int, list[str]]] = []
    for split in scale.eval_splits:
        n = _eval_episodes(scale, "genh2r", split)
        if groups and groups[-1][0] == n:
            groups[-1][1].append(split)
        else:
            groups.append((n, [split]))
    (n, first), rest = groups[0], groups[1:]
    text = f"the first {n} scenes of " + ", ".join(f"`{x}`" for x in first)
    return text + "".join(f", {k} of " + " and ".join(f"`{x}`" for x in names) for k, names in rest)


def _carry_over_note(scale: Scale) -> list[str]:
    """A line saying which columns test a policy on trajectories or objects it was not trained on."""
    from .scenes import SPLITS

    train = SPLITS[scale.demo_split]
    notes = []
    for name in scale.eval_splits:
        split, differs = SPLITS[name], []
        if split.kind != train.kind:
            differs.append(f"`{split.kind}` trajectories (trained on `{train.kind}` ones)")
        if split.object_split == "unseen":
            differs.append("object families never trained on")
        if differs:
            notes.append(f"`{name}`: " + " and ".join(differs))
    if not notes:
        return []
    return ["- Columns that test what the learned policies carry over: " + "; ".join(notes) + "."]


def _first_seed(rows: list[dict]) -> list[dict]:
    """The main-table row restricted to its first seed, to compare with single-seed rows."""
    out = []
    for row in rows:
        splits = {}
        for split, s in row["splits"].items():
            m = s["per_seed"][:1]
            splits[split] = {**_aggregate(m), "per_seed": m}
        out.append({**row, "method": row["method"] + " (first seed)", "splits": splits})
    return out


def write_results(out: Path, scale: Scale, state: dict, finished: bool = False) -> dict:
    """Rewrite the tables and pictures from every stage done so far (and copy them to ``--publish``)."""
    tables = collect(out, scale)
    markers = [json.loads(m.read_text()) for m in sorted((out / "stages").glob("*.json"))]
    stage_commits: dict[str, int] = {}
    for m in markers:
        stage_commits[m.get("commit", "unknown")] = stage_commits.get(m.get("commit", "unknown"), 0) + 1
    results = {
        "scale": state["scale"],
        "command": state["command"],
        "config": asdict(scale),
        "commit": _commit(),
        "stage_commits": stage_commits,
        "wall_s": sum(m["wall_s"] for m in markers),
        "stages_done": len(markers),
        "finished": finished,
        "tables": tables,
    }
    slim = json.loads(json.dumps(results, default=str))
    for rows in slim["tables"].values():
        for row in rows:
            for s in row["splits"].values():
                s.pop("episodes_list", None)
    (out / "results.json").write_text(json.dumps(slim, indent=1))
    (out / "results.md").write_text(_markdown(results, scale))
    _plots(out, scale, tables)
    if state.get("publish"):
        dest = Path(state["publish"])
        dest.mkdir(parents=True, exist_ok=True)
        for name in RESULT_FILES:
            if (out / name).exists():
                shutil.copy2(out / name, dest / name)
        _copy_record(out, dest / RECORD_DIR / state["scale"])
    return results


def _record_files(root: Path) -> list[Path]:
    """What the tables are made of, relative to ``root``: stage markers, evaluation metrics, expert
    episodes (small JSON files; no datasets, checkpoints or videos)."""
    patterns = (
        "stages/*.json",
        "eval/*/genh2r_metrics.json",
        "expert_eval/*/meta/genh2r_episodes.json",
        "imitation/*.json",
    )
    return sorted(f.relative_to(root) for pattern in patterns for f in root.glob(pattern))


def _copy_record(src: Path, dest: Path, overwrite: bool = True) -> int:
    copied = 0
    for rel in _record_files(src):
        if overwrite or not (dest / rel).exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / rel, dest / rel)
            copied += 1
    return copied


def resume_from_record(record: Path, out: Path) -> int:
    """Seed ``out`` with a published record (``--publish`` writes one), so that a run on another machine
    continues: the recorded evaluations are kept, and only what the missing ones need is run again
    (demonstrations and checkpoints are regenerated on demand; scenes and seeds are deterministic)."""
    if not (record / "stages").is_dir():
        raise FileNotFoundError(f"{record} is not a reproduce record (no stages/ folder)")
    return _copy_record(record, out, overwrite=False)


def _plots(out: Path, scale: Scale, tables: dict) -> None:
    from .sim.metrics import EpisodeResult
    from .viz import episode_grid_gif, plot_success_curves

    split = scale.eval_splits[0]

    def curves(rows):
        return {
            r["method"]: [EpisodeResult.from_record(e) for e in r["splits"][split]["episodes_list"]]
            for r in rows
            if split in r["splits"] and r["splits"][split].get("episodes_list")
        }

    main = curves(tables["main"])
    if main:
        plot_success_curves(
            main, out / "results_success_curves.png", f"{split}: success vs. time (area = AS)"
        )
    landmark = [r for r in tables["main"] if r["method"] == "genh2r from landmark demonstrations"]
    ablation = curves(landmark + tables["ablation"] + tables["data"])
    if len(ablation) > 1:
        plot_success_curves(ablation, out / "results_ablation_curves.png", f"{split}: ablations")
    learned = _pick_videos(out, tables)
    if learned:
        episode_grid_gif(_expert_video(out, scale) + learned, out / "results_episodes.gif")
    else:  # e.g. resumed from a record, which keeps no videos: a grid of the expert alone would replace one
        log.info("no learned policy's episode video here: results_episodes.gif is left as it was")


def _expert_video(out: Path, scale: Scale) -> list[tuple[Path, str]]:
    """A success of the landmark expert (privileged), rendered once: what the policies imitate."""
    from .viz import record_episode

    split = scale.eval_splits[0]
    episodes = _expert_episodes(out, split, "landmark") or []
    success = next((e for e in episodes if e["outcome"] == "success"), None)
    if success is None:
        return []
    video = out / "expert_videos" / f"{split}_landmark_{success['scene_index']}.mp4"
    if not video.exists():
        tmp = video.with_name(f"tmp_{video.name}")
        record_episode(split, success["scene_index"], tmp, policy="landmark")
        tmp.replace(video)
    label = (
        f"landmark expert (privileged), scene {success['scene_index']}: success at {success['time']:.1f} s"
    )
    return [(video, label)]


def _pick_videos(out: Path, tables: dict) -> list[tuple[Path, str]]:
    """One rendered episode per outcome (success twice), from the learned policies' evaluation runs."""
    wanted = {"success": 2, "hand_contact": 1, "drop": 1, "timeout": 1}
    picks: list[tuple[Path, str]] = []
    for rows in (tables["main"], tables["ablation"], tables["data"]):
        for row in rows:
            for run_name in row.get("runs", []):
                metrics = _eval_metrics(out, run_name)
                videos = sorted((out / "eval" / run_name / "videos").glob("*/eval_episode_*.mp4"))
                for video in videos:
                    i = int(video.stem.rsplit("_", 1)[1])
                    if metrics is None or i >= len(metrics["episodes"]):
                        continue
                    e = metrics["episodes"][i]
                    if wanted.get(e["outcome"], 0) > 0:
                        wanted[e["outcome"]] -= 1
                        label = (
                            f"{row['method']}, scene {e['scene_index']}: {e['outcome']} at {e['time']:.1f} s"
                        )
                        picks.append((video, label))
    return picks


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="genh2r-reproduce", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scale", choices=sorted(SCALES), default="tiny")
    ap.add_argument("--out", type=Path, default=None, help="default: outputs/reproduce_<scale>")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--publish", type=Path, default=None, help="also copy the results here (e.g. docs)")
    ap.add_argument("--report-only", action="store_true", help="rewrite the results from the stages done")
    ap.add_argument(
        "--resume-from",
        type=Path,
        default=None,
        help=f"continue a run from its published record (e.g. docs/{RECORD_DIR}/small)",
    )
    a = ap.parse_args(argv)
    if a.workers < 1:
        ap.error(f"--workers must be >= 1, got {a.workers}")
    out = a.out or Path("outputs") / f"reproduce_{a.scale}"
    out.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(message)s",
        handlers=[logging.StreamHandler(), logging.FileHandler(out / "reproduce.log")],
    )
    command = "genh2r-reproduce " + " ".join(sys.argv[1:] if argv is None else argv)
    if a.resume_from:
        log.info("resumed %d recorded files from %s", resume_from_record(a.resume_from, out), a.resume_from)
    if a.report_only:  # keep the command that ran the stages
        previous = out / "results.json"
        command = json.loads(previous.read_text())["command"] if previous.exists() else command
        state = {"scale": a.scale, "command": command, "publish": a.publish}
        write_results(out, SCALES[a.scale], state, finished=_all_evaluated(out, SCALES[a.scale]))
    else:
        run(a.scale, out, a.workers, a.device, a.ray_address, a.publish, command)
    print((out / "results.md").read_text())


if __name__ == "__main__":
    main()

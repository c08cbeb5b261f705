"""What a scale runs: the scale recipes (``datasets/scales/*.json``), the named ablations, and the
training runs with their evaluations, in the order they run (one seed of every row first)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from .commands import baseline_args, baseline_eval_args

SCALES_DIR = Path(__file__).resolve().parents[2] / "datasets" / "scales"  # one recipe file per scale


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


def load_scale(path: Path) -> Scale:
    """A scale recipe (``datasets/scales/<name>.json``): ``Scale``'s fields by name, lists for tuples, and a
    free-text ``description``. A wrong file names the file, the field and what is allowed."""
    from ..demos.planners import PLANNERS
    from ..scenes import check_split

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


@dataclass(frozen=True)
class Ablation:
    """One ablation row: its run is named by ``key`` (``genh2r_<key>_s<seed>``), and a record finds its
    results by that name, so a key is never renamed or reused; the order of ``ABLATIONS`` is the tables'."""

    key: str
    method: str  # the row's name in the tables
    policy_args: tuple[str, ...] = ()  # lerobot-train options beside --policy.type=genh2r
    demos: str = "landmark"  # a planner, landmark_no_endpoints or landmark_no_dart

    @property
    def run_name(self) -> str:
        return f"genh2r_{self.key}"


ABLATIONS = (
    Ablation("no_flow", "genh2r w/o flow", ("--policy.use_flow=false",)),
    Ablation("no_prediction", "genh2r w/o prediction", ("--policy.use_prediction=false",)),
    Ablation(
        "no_flow_no_prediction",
        "genh2r w/o flow, w/o prediction",
        ("--policy.use_flow=false", "--policy.use_prediction=false"),
    ),
    Ablation(
        "frame_stacking",
        "genh2r with frame stacking (no flow)",
        ("--policy.use_flow=false", "--policy.frame_stacking=true"),
    ),
    Ablation(
        "no_endpoints",
        "genh2r w/o endpoints (landmark demos planned without endpoints)",
        demos="landmark_no_endpoints",
    ),
    # not one of the paper's rows: the same scenes with no DART noise, whose corrections a one-frame policy
    # cannot predict (docs/findings.md, "What stops it fitting")
    Ablation(
        "no_dart", "genh2r w/o DART (landmark demos without noise; not a paper row)", demos="landmark_no_dart"
    ),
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
            tuple(baseline_args(name, scale.steps)),
            seed,
            eval_args=tuple(baseline_eval_args(name)),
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
        for a in ABLATIONS:
            name = f"{a.run_name}_s{first}"
            if a.demos == "landmark_no_endpoints" and not has_endpoints(scale.demo_split):
                # nothing to leave out there (the demonstrations would be the landmark ones): on t0, as a pair
                runs += endpoints_pair_runs(scale, name, a.method, first)
                continue
            if a.demos == "landmark_no_dart" and scale.dart_fraction == 0:
                continue  # the landmark demonstrations have no noise already
            policy_args = ("--policy.type=genh2r", *a.policy_args)
            runs.append(Run(name, "ablation", a.method, "genh2r", a.demos, policy_args, first))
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


def endpoints_pair_runs(scale: Scale, name: str, method: str, seed: int) -> list[Run]:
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


def has_endpoints(split: str) -> bool:
    """Whether the split's trajectories have segments to cut: a ``simple`` one is a single straight reach,
    so the forecaster finds no endpoint and the landmark planner plans the same without endpoints (the
    small run's two demonstration sets were equal action for action)."""
    return not split.startswith("simple")


def evaluations(scale: Scale, r: Run) -> list[tuple[str, str]]:
    """(split, evaluation name) of run ``r``: every split for the main table, the first for the others
    (or the run's own ``eval_split``)."""
    splits = scale.eval_splits if r.table == "main" else scale.eval_splits[:1]
    splits = (r.eval_split,) if r.eval_split else splits
    return [(split, f"{r.name}_{split}") for split in splits]


def no_endpoints_experts(scale: Scale) -> list[tuple[str, str, str]]:
    """(table, split, expert) beside each evaluation of a w/o-endpoints row: the landmark expert planned
    without endpoints, and in the pair's own table the one with them too (the ablation table has it in the
    main table)."""
    runs = [r for r in plan_runs(scale) if r.demos == "landmark_no_endpoints"]
    splits = sorted({(r.table, split) for r in runs for split, _ in evaluations(scale, r)})
    keys = {"endpoints": ("landmark", "landmark_no_endpoints")}
    return [(t, split, k) for t, split in splits for k in keys.get(t, ("landmark_no_endpoints",))]


def episodes_to_evaluate(scale: Scale, policy: str, split: str, first_column: bool | None = None) -> int:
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


def planner_of(demos: str) -> str:
    """The planner of a demonstration set (``landmark_no_dart`` and ``landmark_no_endpoints``: landmark)."""
    return demos.split("_", 1)[0]


def expert_of(demos: str) -> str:
    """The expert a demonstration set's policy is scored against: its planner, as it plans (without
    endpoints for ``landmark_no_endpoints``; DART's noise is not the expert's)."""
    return demos if demos == "landmark_no_endpoints" else planner_of(demos)


def planner_args(expert: str) -> tuple[str, ...]:
    """genh2r-generate's planner options for an expert key (``landmark_no_endpoints``: --endpoints none)."""
    return ("--endpoints", "none") if expert == "landmark_no_endpoints" else ()

"""Compare finished ``genh2r-dagger`` runs: DAgger against DART against neither, seeds grouped.

Each ``--run LABEL=DIR`` is one run's ``--out``; runs with one label are the seeds of one arm, and the
arm's row gives the mean and the spread (sample standard deviation) over them. A row counts what the
comparison must hold equal: the expert-labelled frames (every frame of the dataset, rounds included) and
the training steps. ``--report NAME`` also reads ``DIR/NAME/genh2r_metrics.json``, a ``lerobot-eval`` of
the run's last checkpoint on a report split (``--output_dir=DIR/NAME``), where the curve's own
evaluation is on tuning scenes; several ``--report`` (a split evaluated in parts, e.g. two halves run side
by side) are pooled episode by episode.

    python scripts/dagger_table.py --run DAgger=outputs/dagger_a --run DART=outputs/dart_a \\
        --report eval_simple_test --out docs/dagger_table

writes ``OUT.md`` (the table), ``OUT.json`` (every run's numbers) and ``OUT.png`` (S against wall time).
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path

from genh2r_plugin.constants import METRICS_FILE
from genh2r_plugin.dagger import CURVE_FILE, STATE_FILE
from genh2r_plugin.dagger import CURVE_RATES as RATES
from genh2r_plugin.sim.metrics import metrics_of_records


@dataclass(frozen=True)
class RunRow:
    label: str
    run: str
    seed: int
    episodes: int
    labelled_frames: int
    driven_frames: int  # frames of the driven rounds (rounds 1 and later)
    train_steps: int
    wall_min: float  # every stage: data, training, evaluation
    train_min: float  # the training stages alone
    tuning: dict  # the curve's last point: the rates on the recipe's evaluation scenes
    report: dict | None  # the rates on the report split, where evaluated


def _dataset_counts(dataset: Path) -> tuple[int, int, int]:
    """(episodes, frames, frames of rounds >= 1) from the run's LeRobotDataset on disk."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((dataset / "data").glob("**/*.parquet"))
    if not files:
        raise ValueError(f"{dataset}: no data/**/*.parquet: not a finished run's dataset")
    table = pq.ParquetDataset(files).read(columns=["episode_index", "dagger_round"])
    rounds = table.column("dagger_round").combine_chunks()
    if pa.types.is_list(rounds.type) or pa.types.is_fixed_size_list(rounds.type):
        rounds = rounds.flatten()  # LeRobot stores a (1,) feature as a one-element list
    rounds = rounds.to_numpy()
    episodes = len(set(table.column("episode_index").to_pylist()))
    return episodes, len(table), int((rounds >= 1).sum())


def read_run(label: str, run_dir: Path, report: list[str] | None) -> RunRow:
    state_path = run_dir / STATE_FILE
    curve_path = run_dir / CURVE_FILE
    for path in (state_path, curve_path):
        if not path.exists():
            raise ValueError(f"--run {label}={run_dir}: no {path.name}: not a finished genh2r-dagger run")
    state = json.loads(state_path.read_text())
    recipe = state["recipe"]
    curve = json.loads(curve_path.read_text())
    if len(curve) != len(recipe["rounds"]) + 1:
        raise ValueError(f"{curve_path}: {len(curve)} rounds evaluated of {len(recipe['rounds']) + 1}")
    episodes, frames, driven = _dataset_counts(run_dir / "dataset")
    report_rates = None
    if report:
        reported, splits = [], set()
        for name in report:
            path = run_dir / name / METRICS_FILE
            if not path.exists():
                raise ValueError(f"--report {name}: no {path} (lerobot-eval --output_dir={run_dir / name})")
            m = json.loads(path.read_text())
            reported += m["episodes"]
            splits.add(m["env"]["split"])
        if len(splits) > 1:
            raise ValueError(f"--report {report}: the parts are of different splits {sorted(splits)}")
        pooled = metrics_of_records(reported).to_dict()
        report_rates = {k: pooled[k] for k in RATES} | {"episodes": len(reported), "split": splits.pop()}
    return RunRow(
        label=label,
        run=str(run_dir),
        seed=recipe["seed"],
        episodes=episodes,
        labelled_frames=frames,
        driven_frames=driven,
        train_steps=recipe["train"]["first_steps"] + sum(r["steps"] for r in recipe["rounds"]),
        wall_min=sum(s["wall_s"] for s in state["stages"].values()) / 60,
        train_min=sum(s["wall_s"] for name, s in state["stages"].items() if name.startswith("train_")) / 60,
        tuning={k: curve[-1][k] for k in RATES},
        report=report_rates,
    )


def _spread(values: list[float], digits: int = 1) -> str:
    mean = statistics.fmean(values)
    if len(values) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def table(rows: list[RunRow], tuning_name: str) -> str:
    report_split = next((r.report["split"] for r in rows if r.report), None)
    head = [
        "arm",
        "seeds",
        "labelled frames (driven)",
        "train steps",
        "wall (min)",
        "of it training",
        f"S, {tuning_name}",
    ]
    if report_split:
        head += [f"{k} on {report_split}" for k in ("S", "AS", "hand contact", "drop", "timeout")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label in dict.fromkeys(r.label for r in rows):
        arm = [r for r in rows if r.label == label]
        cells = [
            label,
            ", ".join(str(r.seed) for r in arm),
            f"{_spread([r.labelled_frames for r in arm], 0)} ({_spread([r.driven_frames for r in arm], 0)})",
            _spread([r.train_steps for r in arm], 0),
            _spread([r.wall_min for r in arm], 0),
            _spread([r.train_min for r in arm], 0),
            _spread([r.tuning["success_rate"] for r in arm]),
        ]
        if report_split:
            reported = [r.report for r in arm if r.report]
            cells += [_spread([m[k] for m in reported]) if reported else "-" for k in RATES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[RunRow], path: Path, tuning_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    colours = {label: f"C{i}" for i, label in enumerate(dict.fromkeys(r.label for r in rows))}
    seen: dict[str, int] = {}
    for r in rows:
        curve = json.loads((Path(r.run) / CURVE_FILE).read_text())
        k = seen[r.label] = seen.get(r.label, -1) + 1  # an arm's seeds: one colour, a line style each
        ax.plot(
            [p["wall_min"] for p in curve],
            [p["success_rate"] for p in curve],
            marker="osd^v"[k % 5],
            linestyle=("-", "--", ":", "-.")[k % 4],
            color=colours[r.label],
            label=f"{r.label}, seed {r.seed}",
        )
    ax.set_xlabel("wall time of the run (min, 2 cores)")
    ax.set_ylabel(f"S (%) on {tuning_name}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    p.add_argument(
        "--report",
        action="append",
        default=None,
        help="each run's lerobot-eval folder on a report split (repeated: its parts, pooled)",
    )
    p.add_argument("--out", type=Path, required=True, help="writes OUT.md, OUT.json and OUT.png")
    a = p.parse_args(argv)
    rows = []
    for spec in a.run:
        label, sep, run_dir = spec.partition("=")
        if not sep or not label or not run_dir:
            p.error(f"--run {spec!r}: expected LABEL=DIR")
        try:
            rows.append(read_run(label, Path(run_dir), a.report))
        except ValueError as exc:
            p.error(str(exc))
    recipe = json.loads((Path(rows[0].run) / STATE_FILE).read_text())["recipe"]
    start = recipe["eval_start"]
    tuning_name = f"{recipe['eval_split']} {start}-{start + recipe['eval_scenes'] - 1}"
    text = table(rows, tuning_name)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".md").write_text(text + "\n")
    a.out.with_suffix(".json").write_text(json.dumps([asdict(r) for r in rows], indent=1) + "\n")
    plot(rows, a.out.with_suffix(".png"), tuning_name)
    print(text)


if __name__ == "__main__":
    main()

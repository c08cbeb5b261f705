"""The experts' table: S, T, AS and the failure breakdown of each planner on test scenes.

    .venv/bin/python scripts/expert_table.py --t0 200 --simple 100 [--dense-t0 200 --dense-simple 100] \\
        [--workers 1] [--root outputs/expert_table] [--out docs/expert_table.md]

Each (split, planner) is one ``genh2r-generate`` run over scenes 0..N-1 with every episode kept, so it
is resumable: run it again and only the missing scenes are simulated. Writes a Markdown table and JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    from genh2r_plugin.demos.generate import GenerateConfig, generate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t0", type=int, default=200, help="t0_test scenes for destination and landmark")
    ap.add_argument("--simple", type=int, default=100, help="simple_test scenes for destination and landmark")
    ap.add_argument("--dense-t0", type=int, default=None, help="t0_test scenes for dense (default: --t0)")
    ap.add_argument("--dense-simple", type=int, default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--root", type=Path, default=Path("outputs/expert_table"))
    ap.add_argument("--out", type=Path, default=Path("docs/expert_table.md"))
    ap.add_argument("--report-only", action="store_true", help="write the table from the runs so far")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")

    sizes = {"simple_test": (args.simple, args.dense_simple), "t0_test": (args.t0, args.dense_t0)}
    runs = []  # the slow dense planner last, so that a cut-short run still has the other rows
    for planner in ("landmark", "destination", "dense"):
        for split, (n, n_dense) in sizes.items():
            count = (n if n_dense is None else n_dense) if planner == "dense" else n
            if count > 0:
                runs.append((split, planner, count))
    rows = []
    for split, planner, count in runs:
        root = args.root / f"{split}_{planner}"
        if not args.report_only:
            cfg = GenerateConfig(
                split,
                planner,
                count,
                root=root,
                repo_id=f"local/{root.name}",
                workers=args.workers,
                keep_failures=True,
            )
            generate(cfg)
        row = _row(root, split, planner, count)
        if row:
            rows.append(row)
        _write(args.out, rows)


def _row(root: Path, split: str, planner: str, count: int) -> dict | None:
    """The metrics of the scenes attempted so far (all of them once the run is complete)."""
    from genh2r_plugin.sim.metrics import EpisodeResult, compute_metrics

    path = root.with_name(root.name + ".genh2r") / "generation_state.json"
    if not path.exists():
        return None
    attempts = {int(k): v for k, v in json.loads(path.read_text())["attempts"].items() if int(k) < count}
    if not attempts:
        return None
    m = compute_metrics([EpisodeResult(v["outcome"], v["time"]) for _, v in sorted(attempts.items())])
    wall = [v["wall_s"] for v in attempts.values()]
    return {
        "split": split,
        "planner": planner,
        "scenes": len(attempts),
        "of": count,
        **m.to_dict(),
        "wall_s_per_episode": sum(wall) / len(wall),
        "core_hours": sum(wall) / 3600,
    }


def _write(out: Path, rows: list[dict]) -> None:
    from genh2r_plugin.demos import EXPERT_VERSION

    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    lines = [
        "# Expert planners on the test splits",
        "",
        f"Produced by `scripts/expert_table.py` (written at commit `{commit}`, {time.strftime('%Y-%m-%d')};",
        f"{sum(r['core_hours'] for r in rows):.1f} core-hours of episodes). Scenes 0..N-1 of each split (a",
        "row with fewer scenes than asked is a run still in progress); privileged experts; landmark with",
        "the forecaster's endpoints (experts version "
        f"{EXPERT_VERSION}, `genh2r_plugin.demos.EXPERT_VERSION`). S and AS in percent, T in seconds;",
        "s / episode: one worker's wall time as recorded, a timing and not a result (a row run beside",
        "other work is slower; `scripts/bench_generate.py` measures speed on an idle machine).",
        "",
        "| split | planner | scenes | S | T | AS | hand contact | drop | timeout | s / episode |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = "-" if r["mean_success_time"] != r["mean_success_time"] else f"{r['mean_success_time']:.2f}"
        lines.append(
            f"| {r['split']} | {r['planner']} | {r['scenes']} of {r['of']} | {r['success_rate']:.1f} | {t} | "
            f"{r['average_success']:.1f} | {r['hand_contact_rate']:.1f} | {r['drop_rate']:.1f} | "
            f"{r['timeout_rate']:.1f} | {r['wall_s_per_episode']:.1f} |"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    record = {"commit": commit, "expert_version": EXPERT_VERSION, "rows": rows}
    out.with_suffix(".json").write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()

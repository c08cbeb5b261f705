"""The experts' table: S, T, AS and the failure breakdown of each planner on test scenes.

    .venv/bin/python scripts/expert_table.py --t0 200 --simple 100 --unseen 100 \\
        [--dense-t0 200 --dense-simple 100 --dense-unseen 100] [--planners landmark dense destination] \\
        [--object-source DIR] [--workers 1] [--root outputs/expert_table] [--out docs/expert_table.md]

Each (split, planner) is one ``genh2r-generate`` run over scenes 0..N-1 with every episode kept, so it
is resumable: run it again and only the missing scenes are simulated. Writes a Markdown table and JSON:
S, T, AS and the outcomes, then "When the experts fail", each failure by the phase it happened in
(``genh2r_plugin.demos.failures``). With ``--object-source`` the scenes hold the user's own meshes (the
runs and the table go under ``<root>_<folder name>`` unless ``--root`` / ``--out`` are given).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import time
from pathlib import Path

from genh2r_plugin.demos import (
    DEFAULT_CARRY_GUARD,
    DEFAULT_GRASP_CHOICE,
    DEFAULT_HAND_CHECK,
    DEFAULT_LABEL_REACH,
)
from genh2r_plugin.demos.card import recorded_flag
from genh2r_plugin.demos.failures import FAILURE_CAUSES, LAST_WINDOW_S, WAITING_MOTION, failure_counts
from genh2r_plugin.demos.planners import PLANNERS


def main(argv: list[str] | None = None) -> None:
    from genh2r_plugin.demos.generate import GenerateConfig, generate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t0", type=int, default=200, help="t0_test scenes for destination and landmark")
    ap.add_argument("--simple", type=int, default=100, help="simple_test scenes for destination and landmark")
    ap.add_argument("--dense-t0", type=int, default=None, help="t0_test scenes for dense (default: --t0)")
    ap.add_argument("--dense-simple", type=int, default=None)
    ap.add_argument("--unseen", type=int, default=100, help="unseen_test scenes for destination and landmark")
    ap.add_argument("--dense-unseen", type=int, default=None)
    ap.add_argument(
        "--planners",
        nargs="+",
        default=list(PLANNERS),
        choices=PLANNERS,
        help="the rows to run (all rows found under --root are written)",
    )
    ap.add_argument("--object-source", default=None, help="a folder of your own meshes (genh2r-generate's)")
    ap.add_argument(
        "--act-by-label",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the experts execute their state-based labels (the default since experts version 5); "
        "--no-act-by-label: they follow their plans (genh2r-generate's option)",
    )
    ap.add_argument(
        "--label-reach", default=None, help="the label's reach: along (default) | straight | clear | path"
    )
    ap.add_argument(
        "--grasp-choice",
        default=None,
        help="the grasp rule: steady (default) | nearest | steady_wide | away (genh2r-generate's option)",
    )
    ap.add_argument(
        "--carry-guard",
        action=argparse.BooleanOptionalAction,
        default=DEFAULT_CARRY_GUARD,
        help="the carry checks the arm against the hand (genh2r-generate's option; the default since experts "
        "version 8)",
    )
    ap.add_argument(
        "--hand-margin",
        type=float,
        default=0.0,
        help="metres a grasp's gripper should keep from the hand (genh2r-generate's option; 0: off)",
    )
    ap.add_argument(
        "--hand-check",
        default=DEFAULT_HAND_CHECK,
        help="the gripper the grasp candidates keep clear of the hand with: prefer (default) | points | "
        "collision | insert (genh2r-generate's option)",
    )
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--root", type=Path, default=None, help="default outputs/expert_table")
    ap.add_argument("--out", type=Path, default=None, help="default docs/expert_table.md")
    ap.add_argument("--report-only", action="store_true", help="write the table from the runs so far")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    source = None if args.object_source is None else Path(args.object_source)
    if args.root is None:
        args.root = Path("outputs/expert_table" + (f"_{source.name}" if source else ""))
    if args.out is None:
        args.out = args.root / "expert_table.md" if source else Path("docs/expert_table.md")

    sizes = {
        "simple_test": (args.simple, args.dense_simple),
        "t0_test": (args.t0, args.dense_t0),
        "unseen_test": (args.unseen, args.dense_unseen),
    }
    runs = []  # the slow dense planner last, so that a cut-short run still has the other rows
    for planner in ("landmark", "destination", "dense"):
        for split, (n, n_dense) in sizes.items():
            count = (n if n_dense is None else n_dense) if planner == "dense" else n
            if count > 0:
                runs.append((split, planner, count))
    rows = {}
    for split, planner, count in runs:  # what is already there first, so the table is whole at every step
        row = _row(args.root / f"{split}_{planner}", split, planner, count)
        if row:
            rows[split, planner] = row
    for split, planner, count in runs:
        if args.report_only or planner not in args.planners:
            continue
        root = args.root / f"{split}_{planner}"
        cfg = GenerateConfig(
            split,
            planner,
            count,
            root=root,
            repo_id=f"local/{root.name}",
            workers=args.workers,
            keep_failures=True,
            object_source=None if source is None else str(source),
            act_by_label=args.act_by_label,
            label_reach=args.label_reach,
            **({} if args.grasp_choice is None else {"grasp_choice": args.grasp_choice}),
            carry_guard=args.carry_guard,
            hand_margin=args.hand_margin,
            hand_check=args.hand_check,
        )
        try:
            cfg.validate()
        except ValueError as exc:
            ap.error(str(exc))
        generate(cfg)
        rows[split, planner] = _row(root, split, planner, count)
        _write(args.out, list(rows.values()), source)
    _write(args.out, list(rows.values()), source)


def _row(root: Path, split: str, planner: str, count: int) -> dict | None:
    """The metrics of the scenes attempted so far (all of them once the run is complete)."""
    from genh2r_plugin.sim.metrics import EpisodeResult, compute_metrics

    path = root.with_name(root.name + ".genh2r") / "generation_state.json"
    if not path.exists():
        return None
    state = json.loads(path.read_text())
    attempts = {int(k): v for k, v in state["attempts"].items() if int(k) < count}
    config = state.get("config", {})
    reach = config.get("label_reach", "path")
    if not recorded_flag(config, "act_by_label"):  # genh2r-generate --no-act-by-label, or version <= 4
        planner = f"{planner} (planning)"
    elif reach != DEFAULT_LABEL_REACH:  # the experts execute their own labels: the default goes unnamed
        planner = f"{planner} by its {reach} labels"
    choice = config.get("grasp_choice", "nearest")  # a dataset made before grasp_choice existed: nearest
    if choice != DEFAULT_GRASP_CHOICE:  # the default grasp rule goes unnamed
        planner = f"{planner}, {choice} grasp choice"
    guarded = recorded_flag(config, "carry_guard")  # a run made before the field: off
    if guarded != DEFAULT_CARRY_GUARD:  # the default goes unnamed
        planner = f"{planner}, {'carry guard' if guarded else 'no carry guard'}"
    if float(config.get("hand_margin", 0.0)) > 0:
        planner = f"{planner}, hand margin {1000 * float(config['hand_margin']):.0f} mm"
    check = config.get("hand_check", "points")  # a run made before hand_check existed: points
    if check != DEFAULT_HAND_CHECK:  # the default check goes unnamed
        planner = f"{planner}, {check} hand check"
    if not attempts:
        return None
    m = compute_metrics([EpisodeResult(v["outcome"], v["time"]) for _, v in sorted(attempts.items())])
    wall = [v["wall_s"] for v in attempts.values()]
    traced, causes = failure_counts(attempts.values())
    return {
        "split": split,
        "planner": planner,
        "scenes": len(attempts),
        "of": count,
        "expert_version": state.get("expert_version", 1),
        **m.to_dict(),
        "wall_s_per_episode": sum(wall) / len(wall),
        "core_hours": sum(wall) / 3600,
        "traced": traced,
        "failure_causes": causes,
    }


def _write(out: Path, rows: list[dict], source: Path | None = None) -> None:
    from genh2r_plugin.demos import EXPERT_VERSION

    versions = sorted({r["expert_version"] for r in rows}) or [EXPERT_VERSION]
    objects = f"the user's meshes in `{source}`" if source else "the procedural objects"
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    lines = [
        "# Expert planners on the test splits",
        "",
        f"Objects: {objects}.",
        "",
        f"Produced by `scripts/expert_table.py` (written at commit `{commit}`, {time.strftime('%Y-%m-%d')};",
        f"{sum(r['core_hours'] for r in rows):.1f} core-hours of episodes). Scenes 0..N-1 of each split (a",
        "row with fewer scenes than asked is a run still in progress); privileged experts; landmark with",
        f"the forecaster's endpoints (experts version {', '.join(map(str, versions))} as the runs record it,",
        "`genh2r_plugin.demos.EXPERT_VERSION`; from version 5 each expert executes its own state-based",
        "labels, straight ones in versions 5-6 and, from version 7, along ones with the steady grasp choice;",
        "from version 8 the hand guard checks the arm's fingers where they are, the reach prefers a grasp",
        "whose collision shapes keep clear of the hand and the carry is guarded (the prefer hand check and",
        'the carry guard, unnamed where on); "(planning)": it follows its optimised plan, as up to version',
        "4). S and AS",
        "in percent, T in seconds;",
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
    lines += _failure_table(rows)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    record = {"commit": commit, "expert_versions": versions, "rows": rows}
    out.with_suffix(".json").write_text(json.dumps(record, indent=2))


def _failure_table(rows: list[dict]) -> list[str]:
    """Each failure by the phase it happened in, in percent of the row's traced scenes (one planner
    episode's record: ``genh2r_plugin.demos.failures``); rows run before the traces are left out."""
    traced = [r for r in rows if r.get("traced")]
    if not traced:
        return []
    lines = [
        "",
        "## When the experts fail",
        "",
        "Every failed episode by the phase it ended in, in percent of the scenes (the same runs as above).",
        "No grasp: the planner never held a reachable, hand-clear grasp. Reaching: before the stand-off;",
        "inserting: from the stand-off into the grasp; the close: after the gripper closed. A timeout was",
        f"waiting when the TCP moved less than {WAITING_MOTION * 100:.0f} cm in the last "
        f"{LAST_WINDOW_S:g} s.",
        "",
        "| split | planner | scenes | " + " | ".join(FAILURE_CAUSES) + " |",
        "|---|---|---|" + "---|" * len(FAILURE_CAUSES),
    ]
    for r in traced:
        n, causes = r["traced"], r["failure_causes"]
        cells = " | ".join(f"{100 * causes[c] / n:.1f}" for c in FAILURE_CAUSES)
        lines.append(f"| {r['split']} | {r['planner']} | {n} | {cells} |")
    return lines


if __name__ == "__main__":
    main()

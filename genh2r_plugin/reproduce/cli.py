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
import json
import logging
import sys
from pathlib import Path

from .plan import SCALES
from .record import RECORD_DIR, rename_legacy_runs, resume_from_record
from .report import all_evaluated, write_results
from .stages import run

log = logging.getLogger("genh2r.reproduce")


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
    renamed = rename_legacy_runs(out)  # a record or run folder from before ablations had names
    if renamed:
        log.info(
            "renamed %d files of index-named ablation runs (ablation0 ...) to the ablations' names", renamed
        )
    if a.report_only:  # keep the command that ran the stages
        previous = out / "results.json"
        command = json.loads(previous.read_text())["command"] if previous.exists() else command
        state = {"scale": a.scale, "command": command, "publish": a.publish}
        write_results(out, SCALES[a.scale], state, finished=all_evaluated(out, SCALES[a.scale]))
    else:
        run(a.scale, out, a.workers, a.device, a.ray_address, a.publish, command)
    print((out / "results.md").read_text())

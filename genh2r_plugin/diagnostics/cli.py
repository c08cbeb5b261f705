"""``genh2r-diagnose``: the probes of ``genh2r_plugin.diagnostics`` as subcommands.

    genh2r-diagnose predictability ROOT [ROOT ...] [--fractions 0.25 0.5 1] [--steps 3000]
    genh2r-diagnose labels ROOT
    genh2r-diagnose rollout CHECKPOINT ROOT [--episodes 6]
    genh2r-diagnose grasp-rule [--split simple_test] [--scenes 24] [--planner landmark]
    genh2r-diagnose memoryless [--split simple_test] [--scenes 0 24] [--planner landmark]
    genh2r-diagnose label-twin ROOT TWIN
    genh2r-diagnose fit ROOT [--episodes 20] [--steps 300] [--lr 1e-3 1e-4] [--cosine]
    genh2r-diagnose error-map CHECKPOINT ROOT [--episodes 40]
    genh2r-diagnose rounds ROOT

Each prints a table and writes its result as JSON (``--out``, under ``outputs/diagnose/`` by default).
"""

from __future__ import annotations

import argparse
import json
import sys

from . import error_map, fit, grasp_rule, label_twin, labels, memoryless, predictability, rollout, rounds

PROBES = {
    "predictability": predictability,
    "labels": labels,
    "rollout": rollout,
    "grasp-rule": grasp_rule,
    "memoryless": memoryless,
    "label-twin": label_twin,
    "fit": fit,
    "error-map": error_map,
    "rounds": rounds,
}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="genh2r-diagnose", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="probe", required=True)
    for name, probe in PROBES.items():
        probe.add_arguments(
            sub.add_parser(name, help=probe.__doc__.splitlines()[0], description=probe.__doc__)
        )
    a = ap.parse_args(argv)
    try:
        result = PROBES[a.probe].run(a)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        sys.exit(f"genh2r-diagnose {a.probe}: {exc}")
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=1))
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

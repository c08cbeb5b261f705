"""Plot what part of the action checkpoints get wrong, from ``genh2r-diagnose error-map`` results: per
distance bin (or per step of the episode, ``--by step``), the policy's error, the same with the label's
translation put in and with the label's rotation put in, and the turn it commands beside its labels'.

    .venv/bin/python scripts/error_parts.py --map NAME=error_map.json [--map NAME=...] [--by step] \
        --out docs/NAME.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

BY = {  # --by: the error map's table, and what its bins are
    "distance": ("by_object_distance", "nearest seen object point"),
    "step": ("by_step", "the frame's step in its episode (gripper open)"),
}
PARTS = (
    ("policy_mm", "policy"),
    ("with_label_translation_mm", "with the label's translation"),
    ("with_label_rotation_mm", "with the label's rotation"),
)


def load(pairs: list[str], table: str = "by_object_distance") -> dict[str, dict]:
    maps = {}
    for pair in pairs:
        name, sep, path = pair.partition("=")
        if not sep:
            raise SystemExit(f"--map {pair!r}: expected NAME=error_map.json")
        result = json.loads(Path(path).read_text())
        if table not in result:
            raise SystemExit(f"{path}: no {table} table (an error map older than it: run it again)")
        rows = result[table]
        if "with_label_translation_mm" not in rows[0]:
            raise SystemExit(f"{path}: no part errors (an error map older than them: run it again)")
        maps[name] = result
    return maps


def plot(maps: dict[str, dict], out: Path, by: str = "distance") -> None:
    table, what = BY[by]
    bins = [r["bin"] for r in next(iter(maps.values()))[table]]
    fig, (ax, ax_rot) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [2, 1]})
    x, width = np.arange(len(bins)), 0.8 / (len(maps) * len(PARTS))
    for m, (name, result) in enumerate(maps.items()):
        rows = result[table]
        for p, (key, label) in enumerate(PARTS):
            k = m * len(PARTS) + p
            values = [r[key] or 0.0 for r in rows]
            left = x - 0.4 + (k + 0.5) * width
            ax.bar(left, values, width, label=f"{name}: {label}", alpha=0.55 + 0.45 * m)
        (line,) = ax_rot.plot(x, [r["policy_rotation_deg"] for r in rows], "o-", label=f"{name}: commanded")
        ax_rot.plot(
            x, [r["label_rotation_deg"] for r in rows], "--", color=line.get_color(), label=f"{name}: labels"
        )
    ax.set_xticks(x, bins)
    ax.set_ylabel("open-loop error, mm (point matching)")
    ax.set_xlabel(what)
    ax.legend(fontsize=7)
    ax_rot.set_xticks(x, bins, fontsize=7)
    ax_rot.set_ylabel("turn a step, degrees")
    ax_rot.legend(fontsize=7)
    fig.suptitle("What the policy gets wrong: the step's direction (translation) and the turn")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", action="append", required=True, help="NAME=error_map.json (repeatable)")
    ap.add_argument("--by", choices=list(BY), default="distance", help="the bins: distance or step")
    ap.add_argument("--out", type=Path, default=Path("outputs/error_parts.png"))
    a = ap.parse_args()
    plot(load(a.map, BY[a.by][0]), a.out, a.by)


if __name__ == "__main__":
    main()

"""Closed-loop rates and training loss along one training schedule: a table, JSON and a picture.

    .venv/bin/python scripts/steps_curve.py --train-log RUN/logs/train_round_0.log \\
        --eval 2000=RUN/eval_tuning_002000 --eval 4000=RUN/eval_tuning_004000 --eval 6000=RUN/eval/round_0 \\
        --out docs/steps_curve_6k

Each ``--eval STEP=DIR`` is a ``lerobot-eval --output_dir=DIR`` of the checkpoint saved at STEP (with
``genh2r-dagger``'s ``train.save_every``, ``RUN/train/round_0/checkpoints/<STEP>/pretrained_model``); the
loss is ``lerobot-train``'s logged ``loss_action`` (metres: the action's translation and rotation error).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from genh2r_plugin.constants import METRICS_FILE
from genh2r_plugin.dagger import CURVE_RATES as RATES  # the rates a genh2r-dagger curve point keeps

# one lerobot-train log line: "step:1K smpl:77K ... loss_action:0.030" (LeRobot rounds the step to "K")
LOG_LINE = re.compile(r"smpl:(?P<samples>[0-9.]+)(?P<unit>[KM]?) .*?loss_action:(?P<loss>[0-9.]+)")


def read_losses(log: Path, batch_size: int) -> list[dict]:
    """(step, loss_action) of each logged line, the step read from the sample count over the batch size
    (LeRobot prints the step itself to the thousand past 999; the sample count to three digits)."""
    scale = {"": 1, "K": 1e3, "M": 1e6}
    points = []
    for m in LOG_LINE.finditer(log.read_text(errors="replace").replace("\r", "\n")):
        samples = float(m["samples"]) * scale[m["unit"]]
        points.append({"step": round(samples / batch_size), "loss_action": float(m["loss"])})
    if not points:
        raise ValueError(f"{log}: no 'smpl:... loss_action:...' line: not a lerobot-train log")
    return points


def read_eval(spec: str) -> dict:
    step, sep, folder = spec.partition("=")
    if not sep or not step.isdigit():
        raise ValueError(f"--eval {spec!r}: expected STEP=DIR")
    path = Path(folder) / METRICS_FILE
    if not path.exists():
        raise ValueError(f"--eval {spec!r}: no {path} (lerobot-eval --output_dir={folder})")
    m = json.loads(path.read_text())
    return {"step": int(step), "episodes": m["num_episodes"], **{k: m[k] for k in RATES}}


def plot(evals: list[dict], losses: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.4))
    steps = [e["step"] for e in evals]
    ax.plot(steps, [e["success_rate"] for e in evals], "o-", label="S")
    ax.plot(steps, [e["hand_contact_rate"] for e in evals], "s--", label="hand contact")
    ax.plot(steps, [e["drop_rate"] for e in evals], "^:", label="drop")
    ax.set_xlabel("training step")
    ax.set_ylabel(f"% of {evals[0]['episodes']} tuning episodes")
    ax.legend(fontsize=7)
    bx.plot([p["step"] for p in losses], [1000 * p["loss_action"] for p in losses], "-")
    bx.set_xlabel("training step")
    bx.set_ylabel("training loss_action (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--train-log", type=Path, required=True)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--eval", action="append", required=True, metavar="STEP=DIR")
    p.add_argument("--out", type=Path, required=True, help="writes OUT.md, OUT.json and OUT.png")
    a = p.parse_args(argv)
    try:
        evals = sorted((read_eval(s) for s in a.eval), key=lambda e: e["step"])
        losses = read_losses(a.train_log, a.batch_size)
    except ValueError as exc:
        p.error(str(exc))
    at = {e["step"]: min(losses, key=lambda q: abs(q["step"] - e["step"]))["loss_action"] for e in evals}
    lines = [
        "| step | episodes | S | AS | hand contact | drop | timeout | training loss_action (mm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in evals:
        rates = " | ".join(f"{e[k]:.1f}" for k in RATES)
        lines.append(f"| {e['step']} | {e['episodes']} | {rates} | {1000 * at[e['step']]:.1f} |")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    a.out.with_suffix(".json").write_text(json.dumps({"evals": evals, "losses": losses}, indent=1))
    plot(evals, losses, a.out.with_suffix(".png"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

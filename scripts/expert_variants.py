"""The landmark expert with candidate changes, on tuning scenes: S, T, AS and the failures by phase.

    .venv/bin/python scripts/expert_variants.py --variant both --split t0_val --start 0 --scenes 48 \\
        --root outputs/expert_variants

Variants (what decided experts version 4): ``base`` (version 3: neither change), ``carry`` (the post-grasp
carry at 5 cm a step instead of 3, the retreat still 3 cm), ``fallbacks`` (``PlannerConfig.plan_fallbacks``:
where no grasp is reachable for the planned pose, seeded also from the ready pose, then the object's pose
now, then a quarter of the joint-limit margin), ``both`` (version 4). Each is one ``genh2r-generate`` run
(every episode kept, one worker, so several variants run side by side), resumable; a summary JSON goes
beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from genh2r_plugin.constants import GOAL_CENTER
from genh2r_plugin.post_grasp import PostGrasp

SLOW_CARRY = PostGrasp(goal=tuple(map(float, GOAL_CENTER)))  # version 3's: 3 cm a step
FAST_CARRY = PostGrasp(goal=tuple(map(float, GOAL_CENTER)), carry_step=0.05, retreat_step=0.03)
VARIANTS = {
    "base": {"post_grasp": SLOW_CARRY, "plan_fallbacks": False},
    "carry": {"post_grasp": FAST_CARRY, "plan_fallbacks": False},
    "fallbacks": {"post_grasp": SLOW_CARRY, "plan_fallbacks": True},
    "both": {"post_grasp": FAST_CARRY, "plan_fallbacks": True},
}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    ap.add_argument("--split", default="t0_val", help="tune on t0_val or training scenes, never a test split")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=48)
    ap.add_argument("--root", type=Path, default=Path("outputs/expert_variants"))
    a = ap.parse_args(argv)
    import genh2r_plugin.demos.planners as planners

    real = planners.PlannerConfig

    def config(*args, **kwargs):  # run_episode builds its PlannerConfig from the planners module
        return dataclasses.replace(real(*args, **kwargs), **VARIANTS[a.variant])

    planners.PlannerConfig = config
    from genh2r_plugin.demos.failures import failure_counts
    from genh2r_plugin.demos.generate import GenerateConfig, generate, sidecar
    from genh2r_plugin.sim.metrics import EpisodeResult, compute_metrics

    root = a.root / f"{a.split}_{a.variant}"
    cfg = GenerateConfig(a.split, "landmark", a.scenes, root=root, repo_id=f"local/{root.name}",
                         start=a.start, workers=1, keep_failures=True)  # fmt: skip
    cfg.validate()
    generate(cfg)
    attempts = json.loads((sidecar(root) / "generation_state.json").read_text())["attempts"].values()
    m = compute_metrics([EpisodeResult(v["outcome"], v["time"]) for v in attempts])
    _, causes = failure_counts(attempts)
    summary = {
        "variant": a.variant,
        "split": a.split,
        "scenes": len(attempts),
        **m.to_dict(),
        "wall_s_per_episode": sum(v["wall_s"] for v in attempts) / len(attempts),
        "failure_causes": causes,
    }
    (a.root / f"{a.split}_{a.variant}.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()

"""The twin of a ``--labels replan`` dataset with the expert's own plan labels (the paper's DART labels).

    .venv/bin/python scripts/plan_label_twin.py ROOT OUT

A ``--labels replan`` run executes the expert's plan (plus DART noise where drawn) and records the
state-based label in ``action`` and the executed action in ``executed_action``. The plan's own action is
the executed one less the DART noise, which is a pure function of the scene (``generate.dart_for_scene``)
and the step, so the twin is exact: the same frames, the same episodes, only the label differs. Training
one policy on each compares the two labellings at equal data and equal compute. The twin is a copy of the
dataset folder with the ``action`` column of its parquet files replaced (LeRobot loads it as it is).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def plan_labels(root: Path) -> None:
    from genh2r_plugin.demos.generate import GenerateConfig, dart_for_scene, sidecar

    state = json.loads((sidecar(root) / "generation_state.json").read_text())["config"]
    cfg = GenerateConfig(
        split=state["split"],
        planner=state["planner"],
        num_scenes=1,
        root=root,
        repo_id=state["repo_id"],
        dart_fraction=float(state["dart_fraction"]),
        dart_steps=int(state["dart_steps"]),
        dart_translation=float(state["dart_translation"]),
        dart_rotation=float(state["dart_rotation"]),
    )
    if state.get("labels") != "replan":
        raise SystemExit(f"{root}: not a --labels replan dataset (labels = {state.get('labels', 'plan')!r})")
    for path in sorted(root.glob("data/*/*.parquet")):
        table = pq.read_table(path)
        executed = np.array(table.column("executed_action").to_pylist(), np.float32)
        rounds = np.array(table.column("dagger_round").to_pylist()).reshape(-1)
        if (rounds != 0).any():
            raise SystemExit(f"{path}: DAgger rounds have no expert plan to take labels from")
        scenes = np.array(table.column("scene_index").to_pylist()).reshape(-1)
        frames = np.array(table.column("frame_index").to_pylist()).reshape(-1)
        episodes = np.array(table.column("episode_index").to_pylist()).reshape(-1)
        action = executed.copy()
        for e in np.unique(episodes):
            rows = np.flatnonzero(episodes == e)
            rows = rows[np.argsort(frames[rows])]
            dart = dart_for_scene(cfg, int(scenes[rows[0]]))
            if dart is None:
                continue
            rng = np.random.default_rng(dart.seed)
            for r in rows[: dart.steps]:
                action[r] = executed[r] - dart.noise(rng)
        column = pa.array(list(action), type=table.schema.field("action").type)
        table = table.set_column(table.schema.get_field_index("action"), "action", column)
        pq.write_table(table, path)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a genh2r-generate --labels replan dataset")
    ap.add_argument("out", type=Path, help="where the twin goes (must not exist)")
    a = ap.parse_args(argv)
    if a.out.exists():
        raise SystemExit(f"{a.out} exists; choose a new folder")
    from genh2r_plugin.demos.generate import sidecar

    shutil.copytree(a.root, a.out)
    shutil.copytree(sidecar(a.root), sidecar(a.out))
    plan_labels(a.out)
    print(f"wrote {a.out}: the plan labels of {a.root}'s frames")


if __name__ == "__main__":
    main()

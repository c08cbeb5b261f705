"""The twin of a ``--labels replan`` dataset with the expert's own plan labels (the paper's DART labels).

A ``--labels replan`` run executes the expert's plan (plus DART noise where drawn) and records the
state-based label in ``action`` and the executed action in ``executed_action``. The plan's own action is the
executed one less the DART noise, a pure function of the scene (``generate.dart_for_scene``) and the step,
so the twin is exact: the same frames and episodes, only the label differs. Training one policy on each
compares the two labellings at equal data and equal compute. The twin is a copy of the dataset folder with
the ``action`` column of its parquet files replaced (LeRobot loads it as it is).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..demos.generate import GenerateConfig, dart_for_scene, sidecar
from ..lerobot_compat import column_array


def _recorded_config(root: Path) -> GenerateConfig:
    state = json.loads((sidecar(root) / "generation_state.json").read_text())["config"]
    if state.get("labels") != "replan":
        raise ValueError(f"{root}: not a --labels replan dataset (labels = {state.get('labels', 'plan')!r})")
    return GenerateConfig(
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


def plan_labels(root: Path) -> None:
    """Replace, in place, every frame's ``action`` of the replan dataset ``root`` by the plan's action."""
    cfg = _recorded_config(root)
    for path in sorted(root.glob("data/*/*.parquet")):
        table = pq.read_table(path)
        executed = column_array(table.column("executed_action"), (7,)).astype(np.float32)
        if (column_array(table.column("dagger_round"), ()) != 0).any():
            raise ValueError(f"{path}: DAgger rounds have no expert plan to take labels from")
        scenes = column_array(table.column("scene_index"), ())
        frames = column_array(table.column("frame_index"), ())
        episodes = column_array(table.column("episode_index"), ())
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


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("root", type=Path, help="a genh2r-generate --labels replan dataset")
    ap.add_argument("twin", type=Path, help="where the twin goes (must not exist)")
    ap.add_argument("--out", type=Path, default=None, help="(no report: the twin is the result)")


def run(a: argparse.Namespace) -> dict:
    if a.twin.exists():
        raise ValueError(f"{a.twin} exists; choose a new folder")
    _recorded_config(a.root)  # refuse before copying anything
    shutil.copytree(a.root, a.twin)
    shutil.copytree(sidecar(a.root), sidecar(a.twin))
    plan_labels(a.twin)
    print(f"wrote {a.twin}: the plan labels of {a.root}'s frames")
    return {"root": str(a.root), "twin": str(a.twin)}

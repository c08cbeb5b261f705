"""genh2r-generate: parallel workers, one writer, resumable, clear errors on bad options."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.demos.generate import GenerateConfig, generate, sidecar


def _scenes(root) -> list[int]:
    ds = LeRobotDataset(root.name, root=root)
    return sorted(int(x) for x in np.unique(np.asarray(ds.hf_dataset["scene_index"]).reshape(-1)))


def test_generate_two_workers_then_resume_without_duplicates(tmp_path):
    root = tmp_path / "scripted"
    first = generate(
        GenerateConfig(
            "simple_test",
            "scripted",
            num_scenes=4,
            start=3,
            workers=2,
            root=root,
            repo_id="local/scripted",
            checkpoint_every=1,
        )
    )
    assert first["scenes"] == 4
    kept_first = _scenes(root)
    assert kept_first == [4]  # simple_test 3..6: the scripted reference succeeds on scene 4 only
    # a second run over a larger range runs only the new scenes, through a local Ray cluster
    second = generate(
        GenerateConfig(
            "simple_test",
            "scripted",
            num_scenes=8,
            start=3,
            workers=1,
            root=root,
            repo_id="local/scripted",
            ray_address="local",
        )
    )
    state = json.loads((sidecar(root) / "generation_state.json").read_text())
    assert sorted(int(k) for k in state["attempts"]) == list(range(3, 11))
    kept = _scenes(root)
    assert kept == sorted(set(kept)) and set(kept_first) <= set(kept) and 10 in kept
    ds = LeRobotDataset("local/scripted", root=root)
    assert ds.num_episodes == len(kept) == second["kept_episodes"]
    assert second["metrics"]["counts"]["success"] == len(kept)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--split", "nope"], "unknown split 'nope'"),
        (["--planner", "magic"], "unknown planner 'magic'"),
        (["--num-scenes", "-3"], "--num-scenes must be >= 1"),
        (["--start", "200"], "out of range"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--camera", "lidar"], "unknown camera 'lidar'"),
    ],
)
def test_bad_options_fail_before_any_work(tmp_path, args, message):
    base = {
        "--split": "simple_test",
        "--planner": "scripted",
        "--num-scenes": "2",
        "--root": str(tmp_path / "d"),
        "--repo-id": "local/d",
    }
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    argv = [x for kv in base.items() for x in kv]
    out = subprocess.run(
        [sys.executable, "-m", "genh2r_plugin.demos.generate", *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and message in out.stderr
    assert not (tmp_path / "d").exists()

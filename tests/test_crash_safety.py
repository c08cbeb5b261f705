"""Crash safety: SIGKILL the generator at random moments, resume, and get exactly the dataset of an
uninterrupted run (no lost, duplicated or corrupt episode)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.demos.generate import GenerateConfig, generate, sidecar
from genh2r_plugin.demos.writer import episode_and_scene_indices

SCENES = list(range(3, 17))  # enough work that every one of the KILLS runs is still going when killed
KILLS = 4


def _command(root) -> list[str]:
    return [
        sys.executable,
        "-m",
        "genh2r_plugin.demos.generate",
        "--split",
        "simple_test",
        "--planner",
        "scripted",
        "--start",
        "3",
        "--num-scenes",
        str(len(SCENES)),
        "--root",
        str(root),
        "--repo-id",
        "local/crash",
        "--keep-failures",
        "--checkpoint-every",
        "2",
    ]


def _frames(root, repo_id) -> dict[int, dict[str, np.ndarray]]:
    ds = LeRobotDataset(repo_id, root=root)
    scenes = episode_and_scene_indices(ds)[1]
    out = {}
    for key in ("action", "observation.state", "observation.pointcloud"):
        values = np.stack([np.asarray(x) for x in ds.hf_dataset[key]])
        for s in np.unique(scenes):
            out.setdefault(int(s), {})[key] = values[scenes == s]
    return out


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_gives_the_uninterrupted_dataset(tmp_path):
    root = tmp_path / "crash"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    rng = np.random.default_rng(3)  # 6.6, 7.7, 11.6 and 10.1 s: two in start-up, two later
    kills = 0
    # start-up takes ~8 s, a scripted episode ~1.5 s, a checkpoint ~0.2 s: kills land in start-up, in
    # an episode and in the writer; these 4 runs make about 4 episodes (at most 13 if each lasted 13 s),
    # so the last run finishes the rest
    for delay in rng.uniform(6.0, 13.0, size=KILLS):
        proc = subprocess.Popen(_command(root), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
    assert kills == KILLS
    done = subprocess.run(_command(root), env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]

    ds = LeRobotDataset("local/crash", root=root)
    assert ds.num_episodes == len(SCENES)
    episodes, scenes = episode_and_scene_indices(ds)
    per_episode = [set(scenes[episodes == e].tolist()) for e in range(ds.num_episodes)]
    assert all(len(s) == 1 for s in per_episode)  # one scene per episode
    assert sorted(next(iter(s)) for s in per_episode) == SCENES  # each requested scene exactly once
    for path in root.rglob("*.parquet"):  # every file on disk is a complete parquet file
        pq.read_metadata(path)

    reference = tmp_path / "reference"
    generate(
        GenerateConfig(
            "simple_test",
            "scripted",
            len(SCENES),
            start=3,
            root=reference,
            repo_id="local/ref",
            keep_failures=True,
        )
    )
    got, want = _frames(root, "local/crash"), _frames(reference, "local/ref")
    assert got.keys() == want.keys()
    for scene in want:
        for key in want[scene]:
            assert np.array_equal(got[scene][key], want[scene][key]), (scene, key)


@pytest.mark.parametrize("state", [{"attempts": {}, "format": 2}, {"attempts": {}}], ids=["new", "older"])
def test_a_dataset_killed_before_its_first_checkpoint_is_started_again(tmp_path, state):
    """Files of a run that never finalized (a parquet without footer) are not trusted, whatever wrote them."""
    root = tmp_path / "d"
    (root / "meta").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    (root / "data" / "chunk-000" / "file-000.parquet").write_bytes(b"PAR1 half written")
    side = sidecar(root)
    side.mkdir()
    (side / "generation_state.json").write_text(json.dumps(state))
    generate(GenerateConfig("simple_test", "scripted", 1, start=4, root=root, repo_id="local/d"))
    assert LeRobotDataset("local/d", root=root).num_episodes == 1

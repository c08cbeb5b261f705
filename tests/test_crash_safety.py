"""Crash safety: SIGKILL the generator at random moments, resume, and get exactly the dataset of an
uninterrupted run (no lost, duplicated or corrupt episode)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.demos.generate import STATE_FILE, GenerateConfig, generate, sidecar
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


def _attempts(root) -> int:
    """Scenes the generator has recorded as attempted (its state file is replaced atomically)."""
    path = sidecar(root) / STATE_FILE
    return len(json.loads(path.read_text())["attempts"]) if path.exists() else 0


def _kill_after_progress(root, env, episodes: int, delay: float) -> bool:
    """Start a run, wait until it has recorded ``episodes`` more attempts, then ``delay`` s more, and SIGKILL
    it. Tied to the run's progress, not to wall time, so a fast machine cannot finish before the kill.
    Returns whether the run was still going when killed."""
    before = _attempts(root)
    proc = subprocess.Popen(_command(root), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while _attempts(root) < before + episodes and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(delay)
    alive = proc.poll() is None
    proc.kill()
    proc.wait()
    return alive


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_gives_the_uninterrupted_dataset(tmp_path):
    root = tmp_path / "crash"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    rng = np.random.default_rng(3)
    # two kills in start-up or the first episode (a random moment of the first 0.5-4 s), two after one or
    # two recorded episodes plus a random part of the next one or of the writer's checkpoint (every 2):
    # at most ~6 of the 14 scenes are done before the last run, which finishes the rest
    schedule = [(0, rng.uniform(0.5, 4.0)), (0, rng.uniform(0.5, 4.0))]
    schedule += [(int(rng.integers(1, 3)), rng.uniform(0.0, 1.0)) for _ in range(KILLS - 2)]
    kills = sum(_kill_after_progress(root, env, episodes, delay) for episodes, delay in schedule)
    assert kills == KILLS, f"{KILLS - kills} of {KILLS} runs ended before their kill"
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
    (side / STATE_FILE).write_text(json.dumps(state))
    generate(GenerateConfig("simple_test", "scripted", 1, start=4, root=root, repo_id="local/d"))
    assert LeRobotDataset("local/d", root=root).num_episodes == 1

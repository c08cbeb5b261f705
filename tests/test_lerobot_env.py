"""The benchmark as a LeRobot env: registration by plugin discovery, options, scene order, metrics."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, preprocess_observation

from genh2r_plugin.lerobot_env import CURVE_FILE, METRICS_FILE, GenH2REnv


@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_plugin_discovery_registers_the_env_and_the_policy():
    """What lerobot-train / lerobot-eval do at start-up, in a fresh interpreter."""
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.policies.factory import get_policy_class\n"
        "assert 'genh2r' in EnvConfig.get_known_choices()\n"
        "assert 'genh2r' in PreTrainedConfig.get_known_choices()\n"
        "print(get_policy_class('genh2r').__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("GenH2RPolicy")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"split": "t1_test"}, "unknown split"),
        ({"split": "simple_test", "scene_start": 144}, "env.scene_start=144 out of range"),
        ({"split": "simple_test", "scene_start": 140, "num_scenes": 5}, "env.num_scenes=5 out of range"),
        ({"camera": "lidar"}, "env.camera='lidar'"),
        ({"num_points": 0}, "env.num_points must be >= 1"),
        ({"video_size": 8}, r"env.video_size=8 out of range: allowed 16..2048"),
    ],
)
def test_bad_options_are_refused_before_any_env_is_built(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GenH2REnv(**kwargs)


def test_episodes_play_the_scene_range_in_order_and_each_run_writes_handover_metrics(tmp_path):
    cfg = GenH2REnv(
        split="simple_test",
        scene_start=7,
        num_scenes=3,
        episode_length=3,
        metrics_dir=str(tmp_path),
        video_size=96,
    )
    vec = cfg.create_envs(n_envs=2)["genh2r"][0]
    assert vec.call("_max_episode_steps") == (3, 3)
    obs, info = vec.reset(seed=[1000, 1001], options={NEW_ROLLOUT_OPTION: True})
    assert list(info["scene_index"]) == [7, 8]  # seed 1000 + k plays scene scene_start + k
    policy_obs = preprocess_observation(obs)
    assert policy_obs["observation.pointcloud"].shape == (2, 1024, 4)
    assert policy_obs["observation.state"].shape == (2, 16)
    assert policy_obs["observation.environment_state"].shape == (2, 14)
    for _ in range(5):  # past the end: the finished envs are frozen, not counted twice
        obs, reward, terminated, truncated, info = vec.step(np.zeros((2, 7), np.float32))
    assert truncated.all()
    vec.reset(seed=[1002, 1003], options={NEW_ROLLOUT_OPTION: True})  # scene 9, then 7 again (mod 3)
    for _ in range(3):
        vec.step(np.zeros((2, 7), np.float32))
    frame = vec.call("render")[0]
    assert frame.dtype == np.uint8 and frame.shape == (96, 96, 3)  # env.video_size
    vec.close()
    metrics = json.loads((tmp_path / METRICS_FILE).read_text())
    assert [e["scene_index"] for e in metrics["episodes"]] == [7, 8, 9, 7]
    assert metrics["num_episodes"] == 4 and metrics["counts"]["timeout"] == 4
    assert metrics["summary"].startswith("0.00 (0/4)")
    assert (tmp_path / CURVE_FILE).stat().st_size > 1000


def test_each_episode_records_its_first_close_command(tmp_path):
    """The gripper's first close command (action[6] < 0) and the release are timed per episode, so the
    metrics can tell a failed approach from a failed grasp."""
    from genh2r_plugin.constants import CONTROL_DT

    cfg = GenH2REnv(split="simple_test", num_scenes=1, episode_length=4, metrics_dir=str(tmp_path))
    vec = cfg.create_envs(n_envs=1)["genh2r"][0]
    vec.reset(seed=[1000], options={NEW_ROLLOUT_OPTION: True})
    for gripper in (1.0, 1.0, -1.0, 1.0):  # told to close at the third step, reopened after
        vec.step(np.array([[0, 0, 0, 0, 0, 0, gripper]], np.float32))
    vec.close()
    metrics = json.loads((tmp_path / METRICS_FILE).read_text())
    (episode,) = metrics["episodes"]
    assert episode["close_time"] == pytest.approx(2 * CONTROL_DT)
    assert episode["release_time"] is None  # nothing touched the object
    assert metrics["failure_phases"]["timeout"] == {"never_closed": 0, "closed": 1}


def test_wrist_pixels_reach_the_policy_as_an_image(tmp_path):
    cfg = GenH2REnv(
        split="simple_test", scene_start=4, num_scenes=1, wrist_pixels=True, metrics_dir=str(tmp_path)
    )
    vec = cfg.create_envs(n_envs=1)["genh2r"][0]
    obs, _ = vec.reset(seed=[1000], options={NEW_ROLLOUT_OPTION: True})
    image = preprocess_observation(obs)["observation.images.wrist"]
    assert image.shape == (1, 3, 128, 128) and 0 <= float(image.min()) and float(image.max()) <= 1
    assert float(image.std()) > 0.05  # a rendered view (table, hand, object), not a blank frame
    vec.close()


def test_a_camera_the_machine_cannot_render_is_refused_up_front(monkeypatch):
    import genh2r_plugin.sim.render_check as render_check

    monkeypatch.setattr(render_check, "has_render_device", lambda: False)
    with pytest.raises(ValueError, match="need a Vulkan render device and this machine has none"):
        GenH2REnv(camera="sapien")
    with pytest.raises(ValueError, match="need a Vulkan render device"):
        GenH2REnv(wrist_pixels=True)

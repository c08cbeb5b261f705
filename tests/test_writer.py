"""Episodes written as a real LeRobotDataset on disk, and read back by LeRobot."""

from __future__ import annotations

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.demos.writer import FPS, dataset_features, frame_from_step
from genh2r_plugin.observation import decode_pointcloud, encode_pointcloud
from genh2r_plugin.sim.scripted import ScriptedHandover


def test_pointcloud_encoding_loses_under_a_millimetre():
    rng = np.random.default_rng(0)
    pc = np.zeros((1024, 5), np.float32)
    pc[:, :3] = rng.uniform(-1, 1, (1024, 3))
    pc[np.arange(1024) % 3 == 0, 3] = 1
    pc[np.arange(1024) % 3 == 1, 4] = 1
    back = decode_pointcloud(encode_pointcloud(pc))
    assert np.abs(back[:, :3] - pc[:, :3]).max() <= 0.0005 + 1e-7
    np.testing.assert_array_equal(back[:, 3:], pc[:, 3:])


def test_a_recorded_episode_loads_back_with_lerobot(simple_env, tmp_path):
    root = tmp_path / "ds"
    ds = LeRobotDataset.create(
        "local/genh2r_unit",
        fps=FPS,
        features=dataset_features(),
        root=root,
        use_videos=False,
        robot_type="panda",
    )
    obs, info = simple_env.reset(options={"scene_index": 4})
    expert = ScriptedHandover(simple_env)
    actions = []
    for _ in range(12):
        action = expert.act()
        ds.add_frame(frame_from_step(simple_env, obs, info, action))
        actions.append(action)
        obs, _, term, trunc, info = simple_env.step(action)
        if term or trunc:
            break
    ds.save_episode()
    ds.finalize()
    back = LeRobotDataset("local/genh2r_unit", root=root)
    assert back.num_episodes == 1 and len(back) == len(actions)
    item = back[3]
    assert tuple(item["observation.pointcloud"].shape) == (1024, 4)
    assert tuple(item["future_object_poses"].shape) == (3, 7)
    torch.testing.assert_close(item["action"], torch.from_numpy(actions[3]))
    assert int(item["scene_index"]) == 4
    files = list(root.rglob("*.parquet"))
    data_bytes = sum(f.stat().st_size for f in files if "data" in f.parts)
    assert data_bytes / len(actions) < 12_000  # int16 clouds: well under 8 KB of point cloud a frame

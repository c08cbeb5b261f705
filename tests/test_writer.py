"""Episodes written as a real LeRobotDataset on disk, and read back by LeRobot."""

from __future__ import annotations

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.constants import FPS
from genh2r_plugin.demos.scripted import ScriptedHandover
from genh2r_plugin.demos.writer import (
    add_object_motions,
    dataset_features,
    frame_from_step,
)
from genh2r_plugin.motion import invert, pose_to_matrix, transform
from genh2r_plugin.observation import decode_pointcloud, encode_pointcloud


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
    actions, frames = [], []
    for _ in range(12):
        action = expert.act()
        frames.append(frame_from_step(simple_env, obs, info, action))
        actions.append(action)
        obs, _, term, trunc, info = simple_env.step(action)
        if term or trunc:
            break
    for f in add_object_motions(frames):
        ds.add_frame(f)
    ds.save_episode()
    ds.finalize()
    back = LeRobotDataset("local/genh2r_unit", root=root)
    assert back.num_episodes == 1 and len(back) == len(actions)
    item = back[3]
    assert tuple(item["observation.pointcloud"].shape) == (1024, 4)
    assert tuple(item["future_object_poses"].shape) == (3, 7)
    assert tuple(item["past_object_motion"].shape) == (3, 7)
    torch.testing.assert_close(item["action"], torch.from_numpy(actions[3]))
    assert int(item["scene_index"]) == 4
    files = list(root.rglob("*.parquet"))
    data_bytes = sum(f.stat().st_size for f in files if "data" in f.parts)
    assert data_bytes / len(actions) < 12_000  # int16 clouds: well under 8 KB of point cloud a frame


def test_stored_object_motions_follow_the_true_motion(simple_env):
    """The tracker's ICP motions (from the clouds alone) move each object point back to about where the
    privileged object poses put it: far closer than assuming the object stood still."""
    obs, info = simple_env.reset(options={"scene_index": 4})
    expert = ScriptedHandover(simple_env)
    frames = []
    for _ in range(10):
        action = expert.act()
        frames.append(frame_from_step(simple_env, obs, info, action))
        obs, _, term, trunc, info = simple_env.step(action)
    add_object_motions(frames)
    first = torch.as_tensor(frames[0]["past_object_motion"])
    torch.testing.assert_close(pose_to_matrix(first), torch.eye(4).expand(3, 4, 4))  # nothing before
    obj = pose_to_matrix(torch.as_tensor(np.stack([f["observation.environment_state"][:7] for f in frames])))
    errors, moves = [], []
    for t in range(3, len(frames)):
        pc = torch.as_tensor(frames[t]["observation.pointcloud"]).float()
        tcp = pose_to_matrix(torch.as_tensor(frames[t]["observation.state"][-7:]))
        points = transform(tcp, pc[pc[:, 3] == 1, :3] / 1000)  # the object's points now, world frame
        stored = pose_to_matrix(torch.as_tensor(frames[t]["past_object_motion"]))  # t-3, t-2, t-1 -> t
        for k in range(3):
            true_past = transform(invert(obj[t] @ invert(obj[t - 3 + k])), points)
            errors.append((transform(invert(stored[k]), points) - true_past).norm(dim=-1).mean().item())
            moves.append((points - true_past).norm(dim=-1).mean().item())
    assert np.mean(moves) > 0.01  # the hand carries the object: there is motion to find
    assert np.mean(errors) < 0.5 * np.mean(moves), (errors, moves)  # ICP on partial views: mm, not cm

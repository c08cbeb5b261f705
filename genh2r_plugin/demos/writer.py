"""Episodes of the handover task as a LeRobotDataset (v3), written with LeRobot's own API.

One episode per scene, one frame per control step (fps = 1 / 0.13 s). Per frame:
- ``observation.pointcloud``: int16 (N, 4) -- xyz in the end-effector frame in millimetres (under 1 mm
  of rounding) and a label (0 nothing, 1 object, 2 hand): 8 KB for 1,024 points;
- ``observation.state``: float32 (16,) -- 9 joint positions and the TCP pose (xyz, wxyz quaternion);
- ``observation.environment_state``: float32 (14,) -- privileged object and hand poses (xyz + wxyz), so
  LeRobot's state-based policies can be compared;
- ``action``: float32 (7,) -- the egocentric delta and the gripper command (``genh2r_plugin.geometry``);
- ``future_object_poses``: float32 (3, 7) -- the object's pose at the next 3 control steps, in the
  current end-effector frame (the target of the policy's forecasting head);
- ``scene_index``: int64 (1,) -- which scene of the split the episode replays.
"""

from __future__ import annotations

import numpy as np

from ..geometry import invert_pose, matrix_to_quat

CONTROL_DT = 0.13
FPS = 1.0 / CONTROL_DT
TASK = "take the object from the person's hand and bring it to the goal"


def dataset_features(num_points: int = 1024) -> dict:
    pose = ["x", "y", "z", "qw", "qx", "qy", "qz"]
    return {
        "observation.pointcloud": {
            "dtype": "int16",
            "shape": (num_points, 4),
            "names": ["x_mm", "y_mm", "z_mm", "label"],
        },
        "observation.state": {
            "dtype": "float32",
            "shape": (16,),
            "names": [f"q{i}" for i in range(9)] + [f"tcp_{n}" for n in pose],
        },
        "observation.environment_state": {
            "dtype": "float32",
            "shape": (14,),
            "names": [f"object_{n}" for n in pose] + [f"hand_{n}" for n in pose],
        },
        "action": {
            "dtype": "float32",
            "shape": (7,),
            "names": ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"],
        },
        "future_object_poses": {"dtype": "float32", "shape": (3, 7), "names": pose},
        "scene_index": {"dtype": "int64", "shape": (1,), "names": None},
    }


def encode_pointcloud(pc: np.ndarray) -> np.ndarray:
    """(N, 5) float (xyz m + one-hot) -> (N, 4) int16 (xyz mm + label)."""
    out = np.empty((len(pc), 4), np.int16)
    out[:, :3] = np.clip(np.round(pc[:, :3] * 1000.0), -32768, 32767)
    out[:, 3] = np.where(pc[:, 3] > 0, 1, np.where(pc[:, 4] > 0, 2, 0))
    return out


def decode_pointcloud(stored: np.ndarray) -> np.ndarray:
    """(N, 4) int16 -> (N, 5) float32, the env's observation layout."""
    stored = np.asarray(stored)
    out = np.zeros((len(stored), 5), np.float32)
    out[:, :3] = stored[:, :3] / 1000.0
    out[:, 3] = stored[:, 3] == 1
    out[:, 4] = stored[:, 3] == 2
    return out


def _pq(pose: np.ndarray) -> np.ndarray:
    return np.concatenate([pose[:3, 3], matrix_to_quat(pose[:3, :3])])


def frame_from_step(env, obs: dict, info: dict, action: np.ndarray) -> dict:
    """The dataset frame for the observation ``obs`` and the action taken from it."""
    u = env.unwrapped
    tcp = u.tcp_world_pose(0)
    tcp_inv = invert_pose(tcp)
    future = info["future_object_poses"][0].cpu().numpy()
    return {
        "observation.pointcloud": encode_pointcloud(obs["extra"]["pointcloud"][0].cpu().numpy()),
        "observation.state": np.concatenate([obs["agent"]["qpos"][0].cpu().numpy(), _pq(tcp)]).astype(
            np.float32
        ),
        "observation.environment_state": np.concatenate(
            [_pq(u.object_world_pose(0)), _pq(u.hand_world_pose(0))]
        ).astype(np.float32),
        "action": np.asarray(action, np.float32),
        "future_object_poses": np.stack([_pq(tcp_inv @ f) for f in future]).astype(np.float32),
        "scene_index": np.array([u.scene_specs[0].index], np.int64),
        "task": TASK,
    }

"""The observation contract shared by the dataset, the LeRobot env and the policy.

One definition, so that a policy trained on the dataset sees exactly the same arrays in ``lerobot-eval``:
- ``pointcloud``: int16 (N, 4) -- xyz in the end-effector frame in millimetres (under 1 mm of
  rounding) and a label (0 nothing, 1 object, 2 hand); stored as ``observation.pointcloud``;
- ``agent_pos``: float32 (16,) -- 9 joint positions and the TCP world pose (xyz, wxyz quaternion);
  LeRobot maps it to ``observation.state``;
- ``environment_state``: float32 (14,) -- privileged object and hand world poses (xyz + wxyz), so
  LeRobot's state-based policies (ACT, diffusion) can be compared; ``observation.environment_state``.
"""

from __future__ import annotations

import numpy as np

from .geometry import matrix_to_quat

LABEL_NONE, LABEL_OBJECT, LABEL_HAND = 0, 1, 2
POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]
POSE_DIM = len(POSE_NAMES)
JOINT_DIM = 9  # the Panda's 7 arm joints and 2 finger joints
STATE_DIM = JOINT_DIM + POSE_DIM
ENV_STATE_DIM = 2 * POSE_DIM  # the object's pose, then the hand's
# where the TCP world pose (and its position) lies in ``agent_pos`` / ``observation.state``, and the
# object's and the hand's poses in ``environment_state``: slices, so one spelling indexes numpy arrays and
# torch tensors alike
STATE_TCP_POSE = slice(JOINT_DIM, STATE_DIM)
STATE_TCP_XYZ = slice(JOINT_DIM, JOINT_DIM + 3)
ENV_OBJECT_POSE = slice(0, POSE_DIM)
ENV_HAND_POSE = slice(POSE_DIM, ENV_STATE_DIM)


def encode_pointcloud(pc: np.ndarray) -> np.ndarray:
    """(N, 5) float (xyz m + one-hot object/hand) -> (N, 4) int16 (xyz mm + label)."""
    out = np.empty((len(pc), 4), np.int16)
    out[:, :3] = np.clip(np.round(pc[:, :3] * 1000.0), -32768, 32767)
    out[:, 3] = np.where(pc[:, 3] > 0, LABEL_OBJECT, np.where(pc[:, 4] > 0, LABEL_HAND, LABEL_NONE))
    return out


def decode_pointcloud(stored: np.ndarray) -> np.ndarray:
    """(N, 4) int16 -> (N, 5) float32, the task's own observation layout."""
    stored = np.asarray(stored)
    out = np.zeros((len(stored), 5), np.float32)
    out[:, :3] = stored[:, :3] / 1000.0
    out[:, 3] = stored[:, 3] == LABEL_OBJECT
    out[:, 4] = stored[:, 3] == LABEL_HAND
    return out


def pose_vector(pose: np.ndarray) -> np.ndarray:
    """4x4 -> (7,) xyz + wxyz."""
    return np.concatenate([pose[:3, 3], matrix_to_quat(pose[:3, :3])])


def policy_observation(env, obs: dict, i: int = 0) -> dict[str, np.ndarray]:
    """The arrays a policy sees for sub-scene ``i`` of a ``GenH2R-Handover-v0`` observation."""
    u = env.unwrapped
    return {
        "pointcloud": encode_pointcloud(obs["extra"]["pointcloud"][i].cpu().numpy()),
        "agent_pos": np.concatenate(
            [obs["agent"]["qpos"][i].cpu().numpy(), pose_vector(u.tcp_world_pose(i))]
        ).astype(np.float32),
        "environment_state": np.concatenate(
            [pose_vector(u.object_world_pose(i)), pose_vector(u.hand_world_pose(i))]
        ).astype(np.float32),
    }

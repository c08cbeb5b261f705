"""Episodes of the handover task as a LeRobotDataset (v3), written with LeRobot's own API.

One episode per scene, one frame per control step (fps = 1 / 0.13 s). Per frame:
- ``observation.pointcloud``, ``observation.state``, ``observation.environment_state``: the arrays of
  ``genh2r_plugin.observation`` (the same ones ``lerobot-eval --env.type=genh2r`` gives a policy);
- ``action``: float32 (7,) -- the egocentric delta and the gripper command (``genh2r_plugin.geometry``);
- ``future_object_poses``: float32 (3, 7) -- the object's pose at the next 3 control steps, in the
  current end-effector frame (the target of the policy's forecasting head);
- ``past_object_motion``: float32 (3, 7) -- the object's world motion from each of the 3 previous frames
  to now, oldest first, as the genh2r policy's ICP tracker sees it from the clouds (not privileged: the
  same computation the policy runs online, stored so that training needs neither the past clouds nor
  ICP);
- ``scene_index``: int64 (1,) -- which scene of the split the episode replays;
- ``observation.images.wrist`` (only with ``genh2r-generate --wrist-rgb N``): uint8 (N, N, 3), the wrist
  camera's RGB for image policies, the key ``lerobot-eval --env.wrist_pixels=true`` gives them.
"""

from __future__ import annotations

import numpy as np

from ..constants import EXPERT_GRASP, EXPERT_GRASP_NOW, EXPERT_GRASP_VALID, OBS_POINTCLOUD, TASK
from ..geometry import invert_pose
from ..motion import MOTION_HISTORY, ObjectMotionTracker, network_pointcloud, pose_to_matrix
from ..observation import POSE_NAMES, STATE_TCP_POSE, policy_observation, pose_vector

WRIST_IMAGE_KEY = "observation.images.wrist"  # lerobot-eval's name for the env's ``pixels/wrist``


DAGGER_FEATURES = {
    # what was executed from the frame (the expert's plan with DART noise, or the learner in DAgger) where
    # ``action`` is the expert's state-based label; and the DAgger round the episode was collected in
    "executed_action": {
        "dtype": "float32",
        "shape": (7,),
        "names": ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"],
    },
    "dagger_round": {"dtype": "int64", "shape": (1,), "names": None},
}


GOAL_FEATURES = {
    # the grasp the state-based label heads for (``ExpertLabel.aim``) in the frame's TCP frame, and 1 where
    # the label has one (0: waiting, backing away with no grasp found, after the close; the pose is zeros)
    EXPERT_GRASP: {"dtype": "float32", "shape": (7,), "names": POSE_NAMES},
    # that grasp on the object as it is in the frame (the reach aims at the landmark's forecast pose)
    EXPERT_GRASP_NOW: {"dtype": "float32", "shape": (7,), "names": POSE_NAMES},
    EXPERT_GRASP_VALID: {"dtype": "float32", "shape": (1,), "names": None},
}


def goal_columns(tcp: np.ndarray, aim: np.ndarray | None, aim_now: np.ndarray | None) -> dict:
    """A frame's ``GOAL_FEATURES``: the label's aimed grasp and the same grasp on the object now (world, or
    None where the label has none) seen from the TCP (world)."""
    if aim is None or aim_now is None:
        zeros = np.zeros(7, np.float32)
        return {EXPERT_GRASP: zeros, EXPERT_GRASP_NOW: zeros, EXPERT_GRASP_VALID: np.zeros(1, np.float32)}
    to_tcp = invert_pose(tcp)
    return {
        EXPERT_GRASP: pose_vector(to_tcp @ aim).astype(np.float32),
        EXPERT_GRASP_NOW: pose_vector(to_tcp @ aim_now).astype(np.float32),
        EXPERT_GRASP_VALID: np.ones(1, np.float32),
    }


def dataset_features(
    num_points: int = 1024, wrist_rgb: int = 0, dagger: bool = False, goal: bool = False
) -> dict:
    """LeRobot features of the frames; ``wrist_rgb`` > 0 adds the wrist image (PNG, in the parquet);
    ``dagger`` the columns of state-based labels (``DAGGER_FEATURES``); ``goal`` the label's aimed grasp
    (``GOAL_FEATURES``)."""
    pose = POSE_NAMES
    images = {
        WRIST_IMAGE_KEY: {
            "dtype": "image",
            "shape": (wrist_rgb, wrist_rgb, 3),
            "names": ["height", "width", "channels"],
        }
    }
    return {
        **(images if wrist_rgb else {}),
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
        "past_object_motion": {"dtype": "float32", "shape": (MOTION_HISTORY, 7), "names": pose},
        "scene_index": {"dtype": "int64", "shape": (1,), "names": None},
        **(DAGGER_FEATURES if dagger else {}),
        **(GOAL_FEATURES if goal else {}),
    }


def frame_from_step(env, obs: dict, info: dict, action: np.ndarray, wrist_image: bool = False) -> dict:
    """The dataset frame for the observation ``obs`` and the action taken from it (and, with
    ``wrist_image``, the wrist camera's image of the same state: it is rendered before the step)."""
    u = env.unwrapped
    seen = policy_observation(env, obs)
    tcp_inv = invert_pose(u.tcp_world_pose(0))
    future = info["future_object_poses"][0].cpu().numpy()
    return {
        "observation.pointcloud": seen["pointcloud"],
        "observation.state": seen["agent_pos"],
        "observation.environment_state": seen["environment_state"],
        "action": np.asarray(action, np.float32),
        "future_object_poses": np.stack([pose_vector(tcp_inv @ f) for f in future]).astype(np.float32),
        "scene_index": np.array([u.scene_specs[0].index], np.int64),
        "task": TASK,
        **({WRIST_IMAGE_KEY: u.wrist_rgb(0)} if wrist_image else {}),
    }


def add_object_motions(frames: list[dict]) -> list[dict]:
    """Fill every frame's ``past_object_motion``: the policy's tracker run over the episode's clouds in
    order, each cloud in the layout the policy gets it (the processor's mm -> metres, one-hot labels)."""
    import torch

    tracker = ObjectMotionTracker()
    for f in frames:
        pc = network_pointcloud(torch.from_numpy(f[OBS_POINTCLOUD])[None])
        tcp = pose_to_matrix(torch.from_numpy(f["observation.state"][STATE_TCP_POSE]))[None]
        motions = tracker.update(tracker.see(pc, tcp), tcp)[0].double().numpy()
        f["past_object_motion"] = np.stack([pose_vector(m) for m in motions]).astype(np.float32)
    return frames


def episode_and_scene_indices(ds) -> tuple[np.ndarray, np.ndarray]:
    """Every frame's episode and scene index (1-D int64) of a LeRobotDataset. Only these two columns are
    read: indexing a column of the full dataset decodes every row, point clouds included (18 s for 100
    episodes, against 0.01 s)."""
    columns = ds.hf_dataset.select_columns(["episode_index", "scene_index"]).with_format("numpy")[:]
    return columns["episode_index"].reshape(-1), columns["scene_index"].reshape(-1)

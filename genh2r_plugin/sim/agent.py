"""The robot: ManiSkill's wrist-camera Panda with an egocentric end-effector delta controller.

ManiSkill's ``pd_ee_delta_pose`` expresses rotation deltas as XYZ Euler angles; GenH2R's action is a
rotation vector in the end-effector frame (see ``genh2r_plugin.geometry``). The controller below keeps
ManiSkill's IK (Pinocchio on the CPU) and changes only how an action becomes a target pose.
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass

import numpy as np
import torch
from mani_skill.agents.controllers import PDJointPosMimicControllerConfig
from mani_skill.agents.controllers.pd_ee_pose import PDEEPoseController, PDEEPoseControllerConfig
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda.panda_wristcam import PandaWristCam
from mani_skill.utils.geometry.rotation_conversions import (
    axis_angle_to_quaternion,
    quaternion_apply,
    quaternion_multiply,
)
from mani_skill.utils.structs import Pose

from ..geometry import MAX_DELTA_POS, MAX_DELTA_ROT
from .assets import light_panda_urdf

CONTROL_MODE = "pd_ee_ego_delta_pose"


class EgocentricEEPoseController(PDEEPoseController):
    """Target = current EE pose composed with (translation, rotation vector), both in the EE frame."""

    config: EgocentricEEPoseControllerConfig

    def _preprocess_action(self, action: torch.Tensor) -> torch.Tensor:
        """Always clip: translation per axis to +-6 cm, rotation by its norm to pi/6."""
        return self._clip_and_scale_action(super()._preprocess_action(action))

    def _clip_and_scale_action(self, action: torch.Tensor) -> torch.Tensor:
        pos = torch.clamp(action[:, :3], -MAX_DELTA_POS, MAX_DELTA_POS)
        rot = action[:, 3:6]
        norm = torch.linalg.norm(rot, dim=1, keepdim=True)
        rot = torch.where(norm > MAX_DELTA_ROT, rot * (MAX_DELTA_ROT / norm.clamp_min(1e-12)), rot)
        return torch.hstack([pos, rot])

    def compute_target_pose(self, prev_ee_pose_at_base: Pose, action: torch.Tensor) -> Pose:
        q_delta = axis_angle_to_quaternion(action[:, 3:6])
        q = quaternion_multiply(prev_ee_pose_at_base.q, q_delta)
        p = prev_ee_pose_at_base.p + quaternion_apply(prev_ee_pose_at_base.q, action[:, :3])
        return Pose.create_from_pq(p, q)


@dataclass
class EgocentricEEPoseControllerConfig(PDEEPoseControllerConfig):
    controller_cls = EgocentricEEPoseController


@register_agent()
class GenH2RPanda(PandaWristCam):
    """The wrist-camera Panda, plus the egocentric controller as control mode ``pd_ee_ego_delta_pose``."""

    uid = "genh2r_panda"
    urdf_path = property(lambda self: light_panda_urdf())  # the same robot, 576k -> 155k render triangles
    wrist_camera_enabled = True
    wrist_camera_size = 128

    @property
    def _sensor_configs(self):
        if not self.wrist_camera_enabled:
            return []
        configs = super()._sensor_configs
        for c in configs:
            c.width = c.height = self.wrist_camera_size
        return configs

    @property
    def _controller_configs(self):
        configs = deepcopy(super()._controller_configs)
        arm = EgocentricEEPoseControllerConfig(
            joint_names=self.arm_joint_names,
            pos_lower=-MAX_DELTA_POS,
            pos_upper=MAX_DELTA_POS,
            rot_lower=-MAX_DELTA_ROT,
            rot_upper=MAX_DELTA_ROT,
            stiffness=self.arm_stiffness,
            damping=self.arm_damping,
            force_limit=self.arm_force_limit,
            ee_link=self.ee_link_name,
            urdf_path=self.urdf_path,
            normalize_action=False,
        )
        gripper = PDJointPosMimicControllerConfig(
            self.gripper_joint_names,
            lower=-0.01,  # as ManiSkill's Panda: a little force left when the object is thin
            upper=0.04,
            stiffness=self.gripper_stiffness,
            damping=self.gripper_damping,
            force_limit=self.gripper_force_limit,
            mimic={"panda_finger_joint2": {"joint": "panda_finger_joint1"}},
            normalize_action=True,
        )
        configs[CONTROL_MODE] = dict(arm=arm, gripper=gripper)
        return configs


# HandoverSim's Panda base pose (SPEC section 1): facing +y, towards the person across the table.
ROBOT_BASE_POSITION = np.array([0.61, -0.50, 0.875])
ROBOT_BASE_QUAT = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # +90 deg about z
# A ready pose with the gripper pointing at the handover region (HandoverSim's initial configuration).
READY_QPOS = np.array([0.0, -1.285, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04])

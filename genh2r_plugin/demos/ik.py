"""Seeded inverse kinematics for the Panda's TCP, with SAPIEN's Pinocchio model (about 0.1 ms a solve).

The model is the one ManiSkill's arm controller already built, so joint order and link names agree.
"""

from __future__ import annotations

import numpy as np
import sapien

from ..geometry import invert_pose, matrix_to_quat, pose_from_pq, quat_to_matrix
from ..scenes.grasps import MAX_OPENING

# Each finger joint of the open gripper (metres): the experts reach and insert with it open. The model's
# links include both fingers, so the arm's points on them (``optimizer.RobotPoints``) sit where the joints
# say; at 0 (up to experts version 7) they sat 4 cm in, on a closed gripper, and the hand guard missed the
# fingers' outer sides.
OPEN_FINGER_JOINT = MAX_OPENING / 2


class ArmIK:
    def __init__(self, env):
        u = env.unwrapped
        kin = u.agent.controller.controllers["arm"].kinematics
        self._pmodel = kin.pmodel
        self._link = kin.end_link_idx
        self._mask = kin.qmask.cpu().numpy().astype(int).tolist()
        self._active = kin.pmodel_active_joint_indices.cpu().numpy()
        self._link_names = [
            link.name for link in u.agent.robot.links if link.name in kin._kinematic_chain_link_names
        ]
        limits = u.agent.robot.get_qlimits()[0].cpu().numpy()
        self.lower, self.upper = limits[:7, 0], limits[:7, 1]
        base = u.agent.robot.pose
        self._base = pose_from_pq(base.p[0].cpu().numpy(), base.q[0].cpu().numpy())
        self._base_inv = invert_pose(self._base)

    def solve(
        self, target_world: np.ndarray, q0: np.ndarray, max_iterations: int = 100, limit_margin: float = 0.0
    ) -> np.ndarray | None:
        """Joint positions (all 9) reaching ``target_world`` from seed ``q0``, or None; with
        ``limit_margin``, also None when an arm joint ends within that many radians of its limit (the
        arm controller's differential IK stalls against a limit on the way there)."""
        T = self._base_inv @ target_world
        pose = sapien.Pose(T[:3, 3].astype(np.float32), matrix_to_quat(T[:3, :3]).astype(np.float32))
        q, ok, _ = self._pmodel.compute_inverse_kinematics(
            self._link,
            pose,
            initial_qpos=np.asarray(q0, np.float64)[self._active],
            active_qmask=self._mask,
            max_iterations=max_iterations,
        )
        if not ok:
            return None
        q = np.asarray(q)
        if limit_margin > 0 and (
            np.any(q[:7] < self.lower + limit_margin) or np.any(q[:7] > self.upper - limit_margin)
        ):
            return None
        return q

    def fk(self, q: np.ndarray) -> np.ndarray:
        """World pose (4x4) of the TCP at joint positions ``q`` (the 7 arm joints, or all 9)."""
        full = np.zeros(9)
        full[: len(q)] = q
        self._pmodel.compute_forward_kinematics(full[self._active] if len(self._active) == 9 else full)
        p = self._pmodel.get_link_pose(self._link)
        return self._base @ pose_from_pq(np.asarray(p.p, np.float64), np.asarray(p.q, np.float64))

    @property
    def base_position(self) -> np.ndarray:
        return self._base[:3, 3]

    @property
    def link_names(self) -> list[str]:
        return list(self._link_names)

    def link_poses(self, q: np.ndarray, links: np.ndarray) -> np.ndarray:
        """World poses (L, 4, 4) of Pinocchio links ``links`` at joints ``q`` (7 arm joints, the gripper
        open, or all 9), in that order."""
        self._pmodel.compute_forward_kinematics(_with_fingers(q))
        poses = [self._pmodel.get_link_pose(int(k)) for k in links]
        local = np.zeros((len(poses), 4, 4))
        local[:, :3, :3] = quat_to_matrix(np.array([x.q for x in poses], np.float64))
        local[:, :3, 3] = np.array([x.p for x in poses], np.float64)
        local[:, 3, 3] = 1.0
        return self._base @ local

    def link_jacobians(self, q: np.ndarray, links: np.ndarray) -> np.ndarray:
        """World-frame spatial Jacobians (L, 6, 9) of the links at ``q`` (as ``link_poses``; rotated from the
        base frame)."""
        self._pmodel.compute_full_jacobian(_with_fingers(q))
        J = np.stack([np.asarray(self._pmodel.get_link_jacobian(int(k), local=False)) for k in links])
        R = self._base[:3, :3]
        return np.concatenate([R @ J[:, :3], R @ J[:, 3:]], axis=1)


def _with_fingers(q: np.ndarray) -> np.ndarray:
    """The model's 9 joint positions: ``q``'s, its fingers where it has them (all 9: the robot's joints, in
    the carry closed on the object), else open (7 arm joints: a reach's plan)."""
    full = np.full(9, OPEN_FINGER_JOINT)
    full[: min(len(q), 9)] = q[:9]
    return full

"""What happens once the gripper is at the grasp: close, back out, carry the object to the goal.

The experts record these steps in every demonstration, and the learned policy runs the same script
open-loop after its grasp rule fires (GA-DDPG / GenH2R), so both end an episode the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import GOAL_CENTER
from .geometry import bounded_action, make_pose

GRIPPER_OPEN, GRIPPER_CLOSE = 1.0, -1.0
# The TCP's orientation at the Panda's rest configuration, approach axis 0.5 rad forward of straight down:
# the goal is well inside the arm's workspace for it, which it is not for many grasps' orientations
# (the differential-IK controller stalled 15-40 cm short of the goal, holding the object, until timeout)
CARRY_ROTATION = (
    (0.0, 1.0, 0.0),
    (float(np.cos(0.5)), 0.0, float(np.sin(0.5))),
    (float(np.sin(0.5)), 0.0, -float(np.cos(0.5))),
)


@dataclass(frozen=True)
class PostGrasp:
    close_steps: int = 4  # 0.52 s with the gripper closing in place
    retreat_steps: int = 3  # 9 cm back along the approach axis (at ``retreat_step``), away from the hand
    carry_step: float = 0.03  # metres per control step toward the goal
    goal: tuple[float, float, float] = GOAL_CENTER
    carry_rotation: tuple[tuple[float, float, float], ...] | None = CARRY_ROTATION  # None: keep the grasp's
    # the carry steps sideways while its straight line to the goal passes this close to the person's hand
    # (where the robot took the object from the far side, the line went through the hand)
    detour_radius: float = 0.15
    retreat_step: float | None = None  # metres per retreat step; None: carry_step (the policy's script)

    def stage(self, k: int) -> str:
        """Which part of the script its ``k``-th step (from 0) is: "close", "retreat" or "carry"."""
        if k < self.close_steps:
            return "close"
        return "retreat" if k < self.close_steps + self.retreat_steps else "carry"

    def action(self, tcp_pose: np.ndarray, k: int, hand_center: np.ndarray | None = None) -> np.ndarray:
        """The 7D action for the ``k``-th control step (from 0) after the grasp was reached; ``hand_center``:
        where the person's hand was seen at the grasp (world frame), if it was."""
        stage = self.stage(k)
        if stage == "close":
            return np.array([0, 0, 0, 0, 0, 0, GRIPPER_CLOSE], np.float32)
        if stage == "retreat":
            back = self.carry_step if self.retreat_step is None else self.retreat_step
            return np.array([0, 0, -back, 0, 0, 0, GRIPPER_CLOSE], np.float32)
        target, sideways = np.asarray(self.goal, float), None
        if hand_center is not None and self.detour_radius > 0:
            sideways = self._sideways(tcp_pose[:3, 3], target, np.asarray(hand_center, float))
        if sideways is not None:  # around the hand first, in the grasp's orientation
            goal = make_pose(tcp_pose[:3, :3], tcp_pose[:3, 3] + self.carry_step * sideways)
        else:
            rotation = tcp_pose[:3, :3] if self.carry_rotation is None else np.asarray(self.carry_rotation)
            goal = make_pose(rotation, target)  # turned at most 30 degrees a step
        return bounded_action(tcp_pose, goal, GRIPPER_CLOSE, max_pos=self.carry_step)

    def _sideways(self, p: np.ndarray, goal: np.ndarray, hand: np.ndarray) -> np.ndarray | None:
        """A unit step away from the hand, across the way to the goal, while that way passes the hand within
        ``detour_radius``; None when it is clear."""
        way = goal - p
        length = float(np.linalg.norm(way))
        if length < 1e-6:
            return None
        u = way / length
        t = float((hand - p) @ u)
        if not 0.0 < t < length:
            return None  # the hand is behind, or beyond the goal
        off = p + t * u - hand  # from the hand to the nearest point of the way
        if np.linalg.norm(off) >= self.detour_radius:
            return None
        if np.linalg.norm(off) < 1e-6:  # straight through the hand's centre: go over it
            off = np.array([0.0, 0.0, 1.0]) - u[2] * u
        return off / np.linalg.norm(off)

"""What happens once the gripper is at the grasp: close, back out, carry the object to the goal.

The experts record these steps in every demonstration, and the learned policy runs the same script
open-loop after its grasp rule fires (GA-DDPG / GenH2R), so both end an episode the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import bounded_action, make_pose

GRIPPER_OPEN, GRIPPER_CLOSE = 1.0, -1.0


@dataclass(frozen=True)
class PostGrasp:
    close_steps: int = 4  # 0.52 s with the gripper closing in place
    retreat_steps: int = 3  # 9 cm back along the approach axis, away from the person's hand
    carry_step: float = 0.03  # metres per control step toward the goal
    goal: tuple[float, float, float] = (0.61, -0.2, 1.25)

    def action(self, tcp_pose: np.ndarray, k: int) -> np.ndarray:
        """The 7D action for the ``k``-th control step (from 0) after the grasp was reached."""
        if k < self.close_steps:
            return np.array([0, 0, 0, 0, 0, 0, GRIPPER_CLOSE], np.float32)
        if k < self.close_steps + self.retreat_steps:
            return np.array([0, 0, -self.carry_step, 0, 0, 0, GRIPPER_CLOSE], np.float32)
        goal = make_pose(tcp_pose[:3, :3], np.asarray(self.goal, float))
        return bounded_action(tcp_pose, goal, GRIPPER_CLOSE, max_pos=self.carry_step)

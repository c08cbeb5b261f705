"""HandoverSim's outcome rules, as a small state machine fed with contact and pose readings.

Kept apart from the simulator so the rules can be read and tested on their own (SPEC section 2):
- hand contact: any robot-hand contact with force > 0 -> failure, at any time;
- release: the object leaves the person's hand once it has touched the gripper's finger pads for 0.1 s;
- after release: success when both fingers touch the object and the end effector is inside the goal
  sphere for 0.1 s; drop when the object is not held by both fingers and touches the table or is below
  the table height;
- timeout at T_max = 13 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from ..constants import GOAL_CENTER, GOAL_RADIUS, T_MAX

RELEASE_CONTACT_TIME = 0.1
SUCCESS_HOLD_TIME = 0.1
GOAL_CENTER = np.array(GOAL_CENTER)


class Outcome(IntEnum):
    """HandoverSim's status codes (bit flags in its code base)."""

    RUNNING = 0
    SUCCESS = 1
    HAND_CONTACT = 2
    DROP = 4
    TIMEOUT = 8

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass
class Reading:
    """What the rules need from the simulator at one check."""

    t: float  # seconds since the episode started
    robot_hand_force: float  # total robot-hand contact force
    left_finger_contact: bool  # left finger pad touches the object
    right_finger_contact: bool
    object_table_contact: bool
    object_z: float
    ee_position: np.ndarray


@dataclass
class HandoverRules:
    table_height: float
    released: bool = False
    outcome: Outcome = Outcome.RUNNING
    outcome_time: float = float("nan")
    _pad_contact_since: float | None = None
    _goal_since: float | None = None
    release_time: float = float("nan")
    history: list[str] = field(default_factory=list)

    def update(self, r: Reading) -> bool:
        """Advance the rules by one reading; returns True when the object should be released now."""
        if self.outcome != Outcome.RUNNING:
            return False
        release_now = False
        if r.robot_hand_force > 0:
            return self._finish(Outcome.HAND_CONTACT, r.t)
        both = r.left_finger_contact and r.right_finger_contact
        if not self.released:
            if r.left_finger_contact or r.right_finger_contact:
                self._pad_contact_since = r.t if self._pad_contact_since is None else self._pad_contact_since
                if r.t - self._pad_contact_since >= RELEASE_CONTACT_TIME - 1e-9:
                    self.released, self.release_time, release_now = True, r.t, True
            else:
                self._pad_contact_since = None
        else:
            if not both and (r.object_table_contact or r.object_z < self.table_height):
                self._finish(Outcome.DROP, r.t)
                return False
            in_goal = float(np.linalg.norm(r.ee_position - GOAL_CENTER)) < GOAL_RADIUS
            if both and in_goal:
                self._goal_since = r.t if self._goal_since is None else self._goal_since
                if r.t - self._goal_since >= SUCCESS_HOLD_TIME - 1e-9:
                    self._finish(Outcome.SUCCESS, r.t)
                    return False
            else:
                self._goal_since = None
        if r.t >= T_MAX - 1e-9:
            self._finish(Outcome.TIMEOUT, r.t)
        return release_now

    def _finish(self, outcome: Outcome, t: float) -> bool:
        self.outcome, self.outcome_time = outcome, t
        return False

"""A privileged scripted handover: a reference behaviour for tests, pictures and smoke runs.

It reads the object and hand poses (privileged), picks a side grasp that keeps the gripper clear of
the hand, and servoes the end effector there with bounded egocentric actions, closes, and carries
the object to the goal. It does not forecast or plan around motion (the experts in ``demos/`` do):
it relies on the person stopping once the gripper is within 0.1 m.
"""

from __future__ import annotations

import numpy as np

from ..geometry import MAX_DELTA_POS, MAX_DELTA_ROT, egocentric_delta, make_pose, transform_points, unit_vector
from ..scenes.hand import hand_mesh
from ..scenes.objects.library import object_mesh
from .rules import GOAL_CENTER

# Gripper volume in the TCP frame (z = approach): finger slabs either side and the hand body behind.
_FINGERS = np.array([[x, y, z] for x in (-0.01, 0.01) for y in (-0.05, -0.045, 0.045, 0.05)
                     for z in np.linspace(-0.05, 0.0, 6)])
_BODY = np.array([[x, y, z] for x in (-0.03, 0.0, 0.03) for y in np.linspace(-0.1, 0.1, 9)
                  for z in (-0.11, -0.08, -0.06)])
GRIPPER_POINTS = np.concatenate([_FINGERS, _BODY])


def choose_grasp(obj_pose: np.ndarray, hand_pose: np.ndarray, object_id: int, hand_grasp, robot_base: np.ndarray,
                 n_dirs: int = 96, seed: int = 0) -> np.ndarray | None:
    """A TCP grasp pose (world 4x4): centred on the object, approach from the robot's side, clear of the hand."""
    rng = np.random.default_rng(seed)
    obj_pts = transform_points(obj_pose, object_mesh(object_id).sample(300, seed=1))
    hand_pts = transform_points(hand_pose, hand_mesh(hand_grasp).sample(300, seed=1))
    centroid = obj_pts.mean(axis=0)
    away = centroid - hand_pts.mean(axis=0)
    away /= max(np.linalg.norm(away), 1e-9)
    best, best_score = None, -np.inf
    for k in range(n_dirs):
        center = centroid + away * 0.015 * (k % 3)  # also try grasp centres shifted away from the hand
        d = unit_vector(rng.random(2))
        toward = (center - robot_base) / np.linalg.norm(center - robot_base)
        if np.dot(d, toward) < 0.5:
            continue  # approach from the robot's side only (within 60 degrees of base -> object)
        helper = np.array([0, 0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0, 0])
        for roll in np.linspace(0, np.pi, 6, endpoint=False):
            x0 = np.cross(helper, d)
            x0 /= np.linalg.norm(x0)
            y0 = np.cross(d, x0)
            y = np.cos(roll) * y0 + np.sin(roll) * x0
            x = np.cross(y, d)
            pose = make_pose(np.stack([x, y, d], axis=1), center)
            local_obj = transform_points(np.linalg.inv(pose), obj_pts)
            width = np.ptp(local_obj[np.abs(local_obj[:, 2]) < 0.02, 1]) if np.any(np.abs(local_obj[:, 2]) < 0.02) else 1
            if width > 0.075:
                continue
            clearance = np.linalg.norm(transform_points(pose, GRIPPER_POINTS)[:, None] - hand_pts[None], axis=-1).min()
            score = clearance - 0.5 * width + 0.02 * np.dot(d, toward)
            if clearance > 0.015 and score > best_score:
                best, best_score = pose, score
    return best  # None when no side grasp fits the gripper


def servo_action(tcp_pose: np.ndarray, target: np.ndarray, gripper: float, max_pos: float = MAX_DELTA_POS
                 ) -> np.ndarray:
    """One bounded egocentric action towards ``target`` (world 4x4); translation slows while the
    orientation is still far off, so the fingers do not sweep through the surroundings."""
    delta = egocentric_delta(tcp_pose, target)
    angle = np.linalg.norm(delta[3:])
    scale = min(1.0, np.linalg.norm(delta[:3]) / max_pos) if np.linalg.norm(delta[:3]) > 0 else 0.0
    delta[:3] = delta[:3] / max(np.linalg.norm(delta[:3]), 1e-9) * max_pos * scale / max(1.0, 2 * angle)
    if angle > MAX_DELTA_ROT:
        delta[3:] *= MAX_DELTA_ROT / angle
    return np.concatenate([delta, [gripper]]).astype(np.float32)


class ScriptedHandover:
    """Phases: approach (pre-grasp 8 cm out), insert, close (0.52 s), carry to the goal."""

    def __init__(self, env):
        self.env = env.unwrapped
        self.reset()

    def reset(self) -> None:
        self.phase, self.grasp, self.counter = "approach", None, 0

    def act(self) -> np.ndarray:
        env, i = self.env, 0
        tcp = env.tcp_world_pose(i)
        spec = env.scene_specs[i]
        if self.grasp is None or (self.phase == "approach" and self.counter % 4 == 0):
            grasp = choose_grasp(env.object_world_pose(i), env.hand_world_pose(i), spec.object_id, spec.hand,
                                 env.agent.robot.pose.p[0].numpy())
            self.grasp = grasp if grasp is not None else self.grasp
        self.counter += 1
        if self.grasp is None:
            return np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32)
        pre = self.grasp @ make_pose(translation=[0, 0, -0.12])
        if self.phase == "approach":
            rot_err = np.linalg.norm(egocentric_delta(tcp, pre)[3:])
            if np.linalg.norm(tcp[:3, 3] - pre[:3, 3]) < 0.015 and rot_err < 0.1:
                self.phase, self.counter = "insert", 0
            return servo_action(tcp, pre, 1.0)
        if self.phase == "insert":
            if np.linalg.norm(tcp[:3, 3] - self.grasp[:3, 3]) < 0.008 or self.counter > 10:
                self.phase, self.counter = "close", 0
            return servo_action(tcp, self.grasp, 1.0, max_pos=0.03)
        if self.phase == "close":
            if self.counter >= 4:
                self.phase = "carry"
            return np.array([0, 0, 0, 0, 0, 0, -1.0], np.float32)
        goal = make_pose(tcp[:3, :3], GOAL_CENTER)
        return servo_action(tcp, goal, -1.0, max_pos=0.03)

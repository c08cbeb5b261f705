"""A privileged scripted handover: a reference behaviour for tests, pictures and smoke runs.

It reads the scene (privileged), picks a sampled grasp that keeps the gripper clear of the hand where
the person will stop, and servoes the end effector there with bounded egocentric actions, closes, and carries
the object to the goal. It does not forecast or plan around motion (the experts in ``demos/`` do):
it relies on the person stopping once the gripper is within 0.1 m.
"""

from __future__ import annotations

import numpy as np

from ..geometry import MAX_DELTA_POS, MAX_DELTA_ROT, egocentric_delta, make_pose
from ..scenes.trajectories import object_pose_at
from ..sim.rules import GOAL_CENTER
from .ik import ArmIK
from .planners import select_grasp


def servo_action(
    tcp_pose: np.ndarray, target: np.ndarray, gripper: float, max_pos: float = MAX_DELTA_POS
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


def joint_servo_action(
    ik,
    q_now: np.ndarray,
    tcp_pose: np.ndarray,
    target: np.ndarray,
    gripper: float,
    max_joint_step: float = 0.2,
    max_pos: float = MAX_DELTA_POS,
) -> np.ndarray:
    """Move towards ``target`` along a straight line in joint space (IK seeded with the current joints),
    expressed as the egocentric action to the next waypoint's TCP pose. Unlike Cartesian servoing it
    does not drift into joint limits."""
    q_goal = ik.solve(target, q_now)
    if q_goal is None:
        return servo_action(tcp_pose, target, gripper, max_pos)
    dq = q_goal[:7] - q_now[:7]
    dq *= min(1.0, max_joint_step / max(np.abs(dq).max(), 1e-9))
    return servo_action(tcp_pose, ik.fk(q_now[:7] + dq), gripper, max_pos)


class ScriptedHandover:
    """Phases: approach (pre-grasp 8 cm out), insert, close (0.52 s), carry to the goal."""

    def __init__(self, env):
        self.env = env.unwrapped
        self.reset()

    def reset(self) -> None:
        self.phase, self.grasp_in_object, self.grasp, self.counter = "approach", None, None, 0

    def act(self) -> np.ndarray:
        env, i = self.env, 0
        tcp = env.tcp_world_pose(i)
        spec = env.scene_specs[i]
        obj_pose = env.object_world_pose(i)
        if self.grasp_in_object is None:
            # Privileged: choose the grasp where the person will stop (the trajectory's end), keep it in
            # the object frame, and follow the object there.

            final = object_pose_at(spec.trajectory, spec.trajectory.duration)
            self.ik = ArmIK(env)
            q0 = env.agent.robot.get_qpos()[0].cpu().numpy()
            choice = select_grasp(final, spec.object_id, spec.hand, tcp, self.ik, q0, standoff=0.12)
            if choice is None:
                return np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32)
            self.grasp_in_object = np.linalg.inv(final) @ choice[0]
        if self.phase in ("approach", "insert"):
            self.grasp = obj_pose @ self.grasp_in_object
        self.counter += 1
        pre = self.grasp @ make_pose(translation=[0, 0, -0.12])
        if self.phase == "approach":
            rot_err = np.linalg.norm(egocentric_delta(tcp, pre)[3:])
            if np.linalg.norm(tcp[:3, 3] - pre[:3, 3]) < 0.015 and rot_err < 0.1:
                self.phase, self.counter = "insert", 0
            return joint_servo_action(self.ik, env.agent.robot.get_qpos()[0].cpu().numpy(), tcp, pre, 1.0)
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

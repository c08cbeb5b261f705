"""The privileged experts: destination, dense and landmark planning (paper section 3.3, supp. A.2).

All three share one sequential step (SPEC section 3): take the object pose to plan for, sort the
scene's candidate grasps by pose distance to the current end effector, try IK from the nearest
(seeded with the current arm configuration) until one reaches both the grasp and its stand-off, and
optimise a joint path there (``optimizer.py``) only for that grasp. They differ in which pose they plan
for and how often:

- destination: once, for the pose where the trajectory ends;
- dense: every control step, for the current pose;
- landmark: every ``period`` steps, for the pose at min(t + period, next endpoint), the endpoints coming
  from the object-pose forecaster (``forecaster.py``), or the scene's true segment ends, or none.

The path is resampled to a constant joint-space step and executed as egocentric end-effector actions;
once at the grasp the shared ``post_grasp.PostGrasp`` script closes the gripper (0.52 s), backs out 9 cm
along the approach axis and carries the object to the goal in 3 cm steps, around the person's hand.
Every reach step is checked against where the hand will be one step later: if the arm's next
configuration would come within ``step_clearance`` of it, the TCP backs away and the expert replans.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..geometry import bounded_action, make_pose
from ..post_grasp import PostGrasp
from ..scenes.hand import hand_mesh
from ..scenes.objects.library import object_mesh
from ..scenes.trajectories import object_pose_at
from ..sim.rules import GOAL_CENTER
from .grasps import scene_grasps
from .ik import ArmIK
from .optimizer import Obstacle, RobotPoints, clearance, mesh_obstacle, optimize_path, resample_path

PLANNERS = ("destination", "dense", "landmark")
ENDPOINTS = ("forecast", "true", "none")
CONTROL_DT = 0.13


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = "landmark"
    period: int = 5  # control steps between replans (0.65 s), landmark only
    standoff: float = 0.1  # pre-grasp distance behind the grasp along the approach axis, metres
    limit_margin: float = 0.2  # radians an IK solution keeps from every joint limit
    # metres the arm keeps from the person's hand at the stand-off and (less the fingers) at the grasp;
    # 0: not checked
    hand_clearance: float = 0.015
    # every reach step: if the arm's next configuration would come within this of where the hand will be
    # one step later, back the TCP away from the hand by ``back_away`` instead, and replan (0: off)
    step_clearance: float = 0.01
    back_away: float = 0.03
    resample_step: float = 0.08  # joint-space distance between executed waypoints (supp. eq. 2)
    # landmark foresight is capped at the next endpoint: from the forecaster (the paper's), the scene's
    # true segment ends, or none (the "w/o endpoints" ablation)
    endpoints: str = "forecast"
    post_grasp: PostGrasp = PostGrasp(
        goal=tuple(map(float, GOAL_CENTER))
    )  # close, back out, carry to the goal

    def __post_init__(self):
        if self.kind not in PLANNERS:
            raise ValueError(f"unknown planner {self.kind!r}; allowed: {list(PLANNERS)}")
        if self.endpoints not in ENDPOINTS:
            raise ValueError(f"unknown endpoints {self.endpoints!r}; allowed: {list(ENDPOINTS)}")


def select_grasp(
    obj_pose: np.ndarray,
    object_id: int,
    hand_grasp,
    tcp_pose: np.ndarray,
    ik: ArmIK,
    q0: np.ndarray,
    standoff: float,
    max_tries: int = 40,
    limit_margin: float = 0.0,
    clear_of: Callable[..., float] | None = None,
    min_clearance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(grasp pose, IK solution) of the nearest reachable candidate grasp for the object at ``obj_pose``.

    ``clear_of(q, fingers)`` is the arm's clearance (m) at configuration ``q`` from the person's hand: a
    candidate is passed over if the whole arm at its stand-off, or the arm less the fingers at the grasp,
    comes closer than ``min_clearance``; if every candidate does, the clearest one above a third of it
    is taken. (At the grasp the fingers are near the hand by design; the grasp filter keeps them 6 mm
    clear with their exact shapes.)
    """
    grasps = scene_grasps(object_id, hand_grasp)
    if len(grasps) == 0:
        return None
    flip = make_pose(np.diag([-1.0, -1.0, 1.0]))  # a parallel gripper is symmetric under a half turn
    world = np.concatenate([obj_pose @ grasps, obj_pose @ grasps @ flip])
    toward = world[:, :3, 3] - ik.base_position
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    world = world[np.einsum("ij,ij->i", world[:, :3, 2], toward) > 0.2]  # approach from the robot's side
    if len(world) == 0:
        return None
    rot = np.arccos(np.clip((np.einsum("nij,ij->n", world[:, :3, :3], tcp_pose[:3, :3]) - 1) / 2, -1, 1))
    dist = np.linalg.norm(world[:, :3, 3] - tcp_pose[:3, 3], axis=1) + 0.1 * rot
    best, best_clear = None, min_clearance / 3  # none clear enough: the clearest above a third of it
    for k in np.argsort(dist)[:max_tries]:
        q_pre = ik.solve(world[k] @ make_pose(translation=[0, 0, -standoff]), q0, limit_margin=limit_margin)
        if q_pre is None:
            continue
        q_grasp = ik.solve(world[k], q_pre, limit_margin=limit_margin)
        if q_grasp is None:
            continue
        if clear_of is None:
            return world[k], q_pre
        clear = min(clear_of(q_pre), clear_of(q_grasp, fingers=False))
        if clear >= min_clearance:
            return world[k], q_pre
        if clear > best_clear:
            best, best_clear = (world[k], q_pre), clear
    return best


class HandoverPlanner:
    """A privileged expert over ``GenH2R-Handover-v0`` (num_envs = 1): ``reset()``, then ``act()`` a step."""

    def __init__(self, env, config: PlannerConfig):
        self.env, self.cfg = env.unwrapped, config
        self.ik = ArmIK(env)
        self.points = RobotPoints(env, self.ik)
        self.reset()

    def reset(self) -> None:
        self.phase, self.step, self.waypoints, self.grasp_in_object = "reach", 0, [], None
        self.plan_count, self.counter, self.guard_count, self.replan_now = 0, 0, 0, False
        self.hand_center = None
        self.endpoints = self._endpoints() if self.cfg.kind == "landmark" else ()
        self._meshes = None  # the scene's hand and object obstacles, built on the first plan

    def _obstacles(self, obj_pose: np.ndarray) -> list[Obstacle]:
        """Table, hand and object at the planned object pose (the meshes' distance fields built once)."""
        spec = self.env.scene_specs[0]
        if self._meshes is None:
            self._meshes = (
                mesh_obstacle(hand_mesh(spec.hand), np.eye(4)),
                mesh_obstacle(object_mesh(spec.object_id), np.eye(4)),
            )
        hand, obj = self._meshes
        return [
            Obstacle(None, make_pose(translation=[0.61, 0.28, 0.9]), box_half=np.array([0.6, 0.45, 0.02])),
            replace(hand, pose=obj_pose @ spec.hand.T_obj_hand),
            replace(obj, pose=obj_pose),
        ]

    def _hand_clearance(self, obj_pose: np.ndarray) -> Callable[..., float] | None:
        """The arm's clearance at a configuration from the hand holding the object at ``obj_pose``."""
        if self.cfg.hand_clearance <= 0:
            return None
        hand, cutoff = self._obstacles(obj_pose)[1], 2 * self.cfg.hand_clearance

        def clear_of(q: np.ndarray, fingers: bool = True) -> float:
            pts = self.points.world(q[:7])
            return float(clearance([hand], pts if fingers else pts[~self.points.finger], cutoff)[0].min())

        return clear_of

    def _endpoints(self) -> tuple[float, ...]:
        traj = self.env.scene_specs[0].trajectory
        if self.cfg.endpoints == "true":
            return traj.endpoint_times
        if self.cfg.endpoints == "none":
            return (traj.duration,)
        from .forecaster import forecast_endpoints

        return forecast_endpoints(traj)

    # -- what to plan for
    def _target_time(self) -> float:
        env, spec = self.env, self.env.scene_specs[0]
        t = float(env._human_t[0])
        if env._stopped[0]:
            return t  # the person waits: plan for where the object is
        if self.cfg.kind == "destination":
            return spec.trajectory.duration
        if self.cfg.kind == "dense":
            return t
        ends = [e for e in self.endpoints if e > t + 1e-6]
        horizon = t + self.cfg.period * CONTROL_DT
        return min(horizon, ends[0]) if ends else horizon

    def _due(self) -> bool:
        if self.grasp_in_object is None:
            return True  # nothing reachable yet: try again as the person moves
        if self.cfg.kind == "destination":
            return False
        period = 1 if self.cfg.kind == "dense" else self.cfg.period
        return self.step % period == 0

    def _plan(self) -> None:
        env, spec = self.env, self.env.scene_specs[0]
        obj_pose = object_pose_at(spec.trajectory, self._target_time())
        q_now = env.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        tcp = env.tcp_world_pose(0)
        choice, clear_of = None, self._hand_clearance(obj_pose)
        if self.grasp_in_object is not None:  # keep the current grasp while it stays reachable and clear
            grasp = obj_pose @ self.grasp_in_object
            pre = grasp @ make_pose(translation=[0, 0, -self.cfg.standoff])
            q_pre = self.ik.solve(pre, q_now, limit_margin=self.cfg.limit_margin)
            if q_pre is not None and (clear_of is None or clear_of(q_pre) >= self.cfg.hand_clearance):
                choice = (grasp, q_pre)
        if choice is None:
            choice = select_grasp(
                obj_pose,
                spec.object_id,
                spec.hand,
                tcp,
                self.ik,
                q_now,
                self.cfg.standoff,
                limit_margin=self.cfg.limit_margin,
                clear_of=clear_of,
                min_clearance=self.cfg.hand_clearance,
            )
        self.plan_count += 1
        if choice is None:  # keep the previous plan while it stays clear of the hand, else wait
            if clear_of is not None and any(clear_of(q) < self.cfg.hand_clearance for q in self.waypoints):
                self.grasp_in_object, self.waypoints = None, []
            return
        grasp, q_pre = choice
        self.grasp_in_object = np.linalg.inv(obj_pose) @ grasp
        path, _ = optimize_path(
            self.points, q_now[:7], q_pre[:7], self._obstacles(obj_pose), self.ik.lower, self.ik.upper
        )
        self.waypoints = list(resample_path(path, self.cfg.resample_step))

    def _hand_next_step(self) -> Obstacle:
        """The hand where it will be at the next control step (privileged: the person's trajectory)."""
        env, spec = self.env, self.env.scene_specs[0]
        t = float(env._human_t[0]) + (0.0 if env._stopped[0] else CONTROL_DT)
        obj_pose = object_pose_at(spec.trajectory, min(t, spec.trajectory.duration))
        return self._obstacles(obj_pose)[1]

    def _guard(self, tcp: np.ndarray) -> np.ndarray | None:
        """An action that backs the TCP away from the hand when the arm's next configuration would come
        within ``step_clearance`` of it; None when the next step is clear."""
        if self.cfg.step_clearance <= 0:
            return None
        q = self.env.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)[:7]
        q_next = self.waypoints[0][:7] if self.waypoints else q
        hand = self._hand_next_step()
        d, g = clearance([hand], self.points.world(q_next), 2 * self.cfg.step_clearance)
        if d.min() >= self.cfg.step_clearance:
            return None
        d, g = clearance([hand], self.points.world(q), 4 * self.cfg.step_clearance)
        away = g[np.argmin(d)]  # the hand's outward normal at the arm's nearest point
        self.waypoints, self.replan_now = [], True
        self.guard_count += 1
        target = make_pose(
            tcp[:3, :3], tcp[:3, 3] + self.cfg.back_away * away / max(np.linalg.norm(away), 1e-9)
        )
        return bounded_action(tcp, target, 1.0)

    # -- the action
    def act(self) -> np.ndarray:
        env = self.env
        tcp = env.tcp_world_pose(0)
        self.step += 1
        if self.phase == "reach":
            if self._due() or self.replan_now:
                self.replan_now = False
                self._plan()
            guard = self._guard(tcp)
            if guard is not None:
                return guard
            if self.grasp_in_object is None:
                return np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32)
            grasp = env.object_world_pose(0) @ self.grasp_in_object
            pre = grasp @ make_pose(translation=[0, 0, -self.cfg.standoff])
            near = np.linalg.norm(tcp[:3, 3] - pre[:3, 3]) < 0.02
            if near or (env._stopped[0] and not self.waypoints):
                self.phase, self.counter = "insert", 0
            elif self.waypoints:
                return bounded_action(tcp, self.ik.fk(self.waypoints.pop(0)), 1.0)
            else:
                return bounded_action(tcp, pre, 1.0)
        if self.phase == "insert":
            grasp = env.object_world_pose(0) @ self.grasp_in_object
            self.counter += 1
            if np.linalg.norm(tcp[:3, 3] - grasp[:3, 3]) < 0.01 or self.counter > 8:
                self.phase, self.counter = "post_grasp", 0
                self.hand_center = self._hand_center()
            else:
                return bounded_action(tcp, grasp, 1.0, max_pos=0.03)
        self.counter += 1
        return self.cfg.post_grasp.action(tcp, self.counter - 1, self.hand_center)

    def _hand_center(self) -> np.ndarray:
        """The centre of the person's hand now (world; privileged: the policy uses the hand points it saw)."""
        center = hand_mesh(self.env.scene_specs[0].hand).centroid
        return (self.env.hand_world_pose(0) @ np.append(center, 1.0))[:3]

"""Joint-space trajectory optimisation in the spirit of CHOMP / OMG-Planner.

The robot is a cloud of points on its links' collision meshes; obstacles are signed-distance
functions (the table as a box, the person's hand and the object as meshes). The cost of a path
q_0..q_T (ends fixed) is smoothness (squared joint accelerations) plus a hinge on each point's
clearance below ``margin``; the update is CHOMP's covariant gradient step, preconditioned by the
smoothness metric, with joint limits enforced by clipping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..geometry import box_distance
from ..scenes.sdf import SignedDistance


@dataclass
class Obstacle:
    """A signed distance in a moving frame: world point p -> sdf(inv(pose) p)."""

    sdf: SignedDistance | None
    pose: np.ndarray
    box_half: np.ndarray | None = None  # analytic box instead of a mesh

    def distance(self, pts: np.ndarray) -> np.ndarray:
        local = (pts - self.pose[:3, 3]) @ self.pose[:3, :3]
        if self.box_half is not None:
            return box_distance(local, self.box_half)
        return self.sdf(local)

    def distance_and_gradient(self, pts: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
        """World-frame distance (P,) and gradient (P, 3); exact below ``cutoff``, a lower bound above it."""
        R, t = self.pose[:3, :3], self.pose[:3, 3]
        local = (pts - t) @ R
        if self.box_half is not None:
            d, g = _box_distance_and_gradient(local, self.box_half)
            return d, g @ R.T
        d = self.sdf.lower_bound(local)
        g = np.zeros_like(local)
        near = d < cutoff  # only points near the mesh's box need the mesh
        if near.any():
            d[near], g[near] = self.sdf.distance_and_gradient(local[near])
        return d, g @ R.T


def _box_distance_and_gradient(local: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.abs(local) - half
    out = np.maximum(q, 0.0)
    norm = np.linalg.norm(out, axis=-1)
    inside = norm <= 0.0
    grad = out / np.maximum(norm, 1e-12)[:, None]
    axis = q.argmax(axis=-1)  # inside: the nearest face's normal
    grad[inside] = 0.0
    grad[inside, axis[inside]] = 1.0
    grad *= np.where(local < 0, -1.0, 1.0)
    return norm + np.minimum(q.max(axis=-1), 0.0), grad


def mesh_obstacle(mesh: trimesh.Trimesh, pose: np.ndarray) -> Obstacle:
    return Obstacle(SignedDistance(mesh), pose)


class RobotPoints:
    """Points on the Panda's collision meshes, each attached to a link of the Pinocchio model."""

    def __init__(self, env, ik, per_link: int = 24, seed: int = 0):
        from mani_skill.utils.geometry.trimesh_utils import get_component_mesh

        u = env.unwrapped
        self.ik = ik
        names = ik.link_names
        rng = np.random.default_rng(seed)
        hand = u.agent.robot.links_map["panda_hand"]
        hand_pose = hand._objs[0].entity_pose.to_transformation_matrix()
        link_idx, local, finger = [], [], []
        for link in u.agent.robot.links:
            mesh = get_component_mesh(link._objs[0], to_world_frame=False)
            if mesh is None or link.name in ("panda_link0",):
                continue  # the base never moves
            pts = mesh.sample(per_link, seed=int(rng.integers(2**31)))
            finger.append(np.full(len(pts), "finger" in link.name))
            if link.name in names:
                link_idx.append(np.full(len(pts), names.index(link.name)))
                local.append(pts)
            else:  # the fingers: fixed to the hand while they are open
                T = np.linalg.inv(hand_pose) @ link._objs[0].entity_pose.to_transformation_matrix()
                link_idx.append(np.full(len(pts), names.index("panda_hand")))
                local.append(pts @ T[:3, :3].T + T[:3, 3])
        self.link_idx = np.concatenate(link_idx)
        self.finger = np.concatenate(finger)  # the points on the two fingers
        self.local = np.concatenate(local)
        self.links = np.unique(self.link_idx)
        self._slot = np.searchsorted(self.links, self.link_idx)  # each point's row in link_poses

    def world(self, q: np.ndarray, jacobian: bool = False):
        """World points (P, 3) at joints ``q`` (7 arm joints, the gripper open, or all 9, the fingers as
        given), and with ``jacobian`` their (P, 3, 7) derivatives w.r.t. the arm joints."""
        T = self.ik.link_poses(q, self.links)[self._slot]  # each point's link pose (P, 4, 4)
        pts = np.einsum("pij,pj->pi", T[:, :3, :3], self.local) + T[:, :3, 3]
        if not jacobian:
            return pts
        J = self.ik.link_jacobians(q, self.links)[self._slot, :, :7]
        # velocity of a point p on the link: v + w x p (world-frame spatial Jacobian, linear part at the
        # base origin), for each joint's column w
        p = pts - self.ik.base_position
        w = J[:, 3:]
        px, py, pz = p[:, 0, None], p[:, 1, None], p[:, 2, None]
        w_cross_p = np.stack(
            [w[:, 1] * pz - w[:, 2] * py, w[:, 2] * px - w[:, 0] * pz, w[:, 0] * py - w[:, 1] * px], 1
        )
        return pts, J[:, :3] + w_cross_p


def clearance(obstacles: list[Obstacle], pts: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the nearest obstacle (P,) and its gradient (P, 3), exact below ``cutoff``."""
    ds, gs = zip(*(o.distance_and_gradient(pts, cutoff) for o in obstacles))
    nearest, rows = np.argmin(ds, axis=0), np.arange(len(pts))  # ties: the first obstacle, as before
    return np.stack(ds)[nearest, rows], np.stack(gs)[nearest, rows]


def optimize_path(
    points: RobotPoints,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    obstacles: list[Obstacle],
    lower: np.ndarray,
    upper: np.ndarray,
    num_waypoints: int = 10,
    iterations: int = 25,
    margin: float = 0.03,
    step: float = 0.5,
    collision_weight: float = 20.0,
) -> tuple[np.ndarray, float]:
    """A smooth collision-avoiding joint path from ``q_start`` to ``q_goal`` (7 arm joints each).

    Returns the path (num_waypoints + 2, 7) and its smallest clearance to any obstacle.
    """
    n = num_waypoints
    alphas = np.linspace(0, 1, n + 2)[1:-1, None]
    xi = (1 - alphas) * q_start + alphas * q_goal
    # finite-difference acceleration operator over interior points (ends fixed): A = K^T K
    K = np.zeros((n + 1, n))
    for i in range(n):
        K[i, i], K[i + 1, i] = 1.0, -1.0
    A = K.T @ K
    A_inv = np.linalg.inv(A)
    e = np.zeros((n + 1, 7))
    e[0], e[-1] = -q_start, q_goal
    min_clear = np.inf
    for _ in range(iterations):
        g_smooth = A @ xi + K.T @ e
        g_coll = np.zeros_like(xi)
        pts = np.concatenate([points.world(xi[t]) for t in range(n)])
        d, grad = clearance(obstacles, pts, margin)
        min_clear = float(d.min())
        for t, (d_t, g_t) in enumerate(zip(np.split(d, n), np.split(grad, n))):
            active = d_t < margin
            if active.any():  # the Jacobian only where a point is within the margin
                w = (margin - d_t[active])[:, None] * -g_t[active]  # push along the outward normal
                g_coll[t] = -np.einsum("pi,pij->j", w, points.world(xi[t], jacobian=True)[1][active])
        xi = np.clip(xi - step * A_inv @ (0.05 * g_smooth + collision_weight * g_coll) / n, lower, upper)
        if min_clear > margin:
            break
    path = np.concatenate([q_start[None], xi, q_goal[None]])
    return path, min_clear


def resample_path(path: np.ndarray, step: float) -> np.ndarray:
    """Resample a joint path to waypoints a constant joint-space distance ``step`` apart (supp. eq. 2)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return path[-1:]
    targets = np.append(np.arange(step, s[-1], step), s[-1])
    return np.stack([np.interp(targets, s, path[:, j]) for j in range(path.shape[1])], axis=1)

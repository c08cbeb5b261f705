"""The signed distance to a watertight mesh, for the hand's solver, the gripper's collision check and the
trajectory optimiser's obstacles."""

from __future__ import annotations

import numpy as np
import trimesh

from ..geometry import box_distance

# Open3D computes in float32: a point whose box distance is this close above a threshold is queried
BOUND_SLACK = 1e-4  # metres


class SignedDistance:
    """Signed distance to a watertight mesh (negative inside), backed by Open3D's RaycastingScene."""

    def __init__(self, mesh: trimesh.Trimesh):
        import open3d as o3d

        self.bounds = np.asarray(mesh.bounds, np.float64)  # (2, 3), for cheap lower bounds
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)),
        )

    def __call__(self, points: np.ndarray) -> np.ndarray:
        import open3d as o3d

        flat = np.asarray(points, np.float32).reshape(-1, 3)
        d = self._scene.compute_signed_distance(o3d.core.Tensor(flat), nsamples=3).numpy()
        return d.reshape(points.shape[:-1])

    def lower_bound(self, points: np.ndarray) -> np.ndarray:
        """The distance to the mesh's bounding box: never more than the distance to the mesh itself."""
        centre, half = self.bounds.mean(axis=0), (self.bounds[1] - self.bounds[0]) / 2
        return box_distance(np.asarray(points) - centre, half)

    def within(self, points: np.ndarray, reach: float) -> np.ndarray:
        """The signed distance where it can be at most ``reach``; elsewhere the bounding box's distance,
        which is then above ``reach`` (and never above the mesh's). Any test ``d <= t`` or ``d > t`` with
        t <= reach gives what ``__call__`` gives, at the cost of querying only the points near the box:
        most of a gripper's or a hand's points, most of the time."""
        points = np.asarray(points)
        # float32, as ``__call__`` answers: every comparison then rounds as it did with every point queried
        d = self.lower_bound(points).astype(np.float32)
        near = d <= reach + BOUND_SLACK
        if near.any():
            d[near] = self(points[near])
        return d

    def distance_and_gradient(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (P,) and its unit gradient (P, 3) from one closest-point query per point.

        The sign comes from the closest face's normal, or from ray parity where the closest point is
        on an edge or a vertex (the normal is then ambiguous); ~10x cheaper than ``__call__`` with
        finite differences, which is what trajectory optimisation needs.
        """
        import open3d as o3d

        flat = np.asarray(points, np.float32).reshape(-1, 3)
        ans = self._scene.compute_closest_points(o3d.core.Tensor(flat))
        diff = flat - ans["points"].numpy()
        dist = np.linalg.norm(diff, axis=1)
        along = np.einsum("ij,ij->i", diff, ans["primitive_normals"].numpy())
        sign = np.where(along < 0, -1.0, 1.0)
        unsure = np.abs(along) < 0.1 * dist  # closest to an edge or a vertex: ask ray parity instead
        if unsure.any():
            sign[unsure] = np.where(self(flat[unsure]) < 0, -1.0, 1.0)
        grad = sign[:, None] * diff / np.maximum(dist, 1e-9)[:, None]
        return sign * dist, grad

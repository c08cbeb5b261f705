"""The wrist camera's segmented point cloud, by ray casting (no Vulkan needed) or by SAPIEN rendering.

Both return the same thing: the world-frame points that hit the object or the hand, and their labels.
The ray-cast camera casts the camera's pixel rays against each mesh in that mesh's own frame (one
static Open3D scene per mesh, so moving meshes never rebuild a BVH) and keeps the nearest hit, so the
gripper fingers occlude just as they do in the rendered image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..geometry import invert_pose

LABEL_NONE, LABEL_OBJECT, LABEL_HAND = 0, 1, 2
CAMERA_BACKENDS = ("raycast", "sapien")


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int = 128
    height: int = 128
    fovy: float = np.pi / 2

    def ray_directions(self) -> np.ndarray:
        """(H*W, 3) unit rays through pixel centres, in SAPIEN's camera frame (x forward, y left, z up)."""
        f = (self.height / 2) / np.tan(self.fovy / 2)
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack(
            [np.full(u.size, f), -(u.ravel() - self.width / 2), -(v.ravel() - self.height / 2)], axis=1
        )
        return d / np.linalg.norm(d, axis=1, keepdims=True)


class RaycastCamera:
    """Casts the camera's rays against labelled meshes; ``label`` 0 marks occluders (gripper fingers)."""

    def __init__(self, intrinsics: CameraIntrinsics, far: float = 2.0):
        import open3d as o3d

        self._o3d = o3d
        self.intrinsics = intrinsics
        self.far = far
        self._dirs = intrinsics.ray_directions().astype(np.float32)
        self._meshes: dict[str, tuple[object, int, np.ndarray, float]] = {}

    def set_mesh(self, name: str, mesh: trimesh.Trimesh, label: int) -> None:
        o3d = self._o3d
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)),
        )
        center = np.asarray(mesh.bounds, np.float64).mean(axis=0)
        radius = float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max()) + 1e-4
        self._meshes[name] = (scene, label, center, radius)

    def capture(
        self, cam_pose: np.ndarray, mesh_poses: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) and labels (N,) of object/hand hits, camera at ``cam_pose`` (world 4x4)."""
        origin = cam_pose[:3, 3]
        dirs_world = self._dirs @ cam_pose[:3, :3].T.astype(np.float32)
        best_t = np.full(len(dirs_world), np.inf, np.float32)
        best_label = np.zeros(len(dirs_world), np.int64)
        for name, (scene, label, center, radius) in self._meshes.items():
            pose = mesh_poses[name]
            # Cull: only the rays that pass through the mesh's bounding sphere are cast.
            oc = pose[:3, :3] @ center + pose[:3, 3] - origin
            along = dirs_world @ oc.astype(np.float32)
            near = (float(oc @ oc) - along**2 <= radius**2) & (along + radius > 0)
            if not near.any():
                continue
            idx = np.nonzero(near)[0]
            inv = invert_pose(pose)
            o_local = (inv[:3, :3] @ origin + inv[:3, 3]).astype(np.float32)
            d_local = dirs_world[idx] @ inv[:3, :3].T.astype(np.float32)
            rays = np.concatenate([np.broadcast_to(o_local, d_local.shape), d_local], axis=1)
            t = scene.cast_rays(self._o3d.core.Tensor(np.ascontiguousarray(rays)), nthreads=1)[
                "t_hit"
            ].numpy()
            closer = t < best_t[idx]
            best_t[idx[closer]] = t[closer]
            best_label[idx[closer]] = label
        keep = (best_t < self.far) & (best_label != LABEL_NONE)
        points = origin + dirs_world[keep] * best_t[keep, None]
        return points.astype(np.float64), best_label[keep]


def sapien_camera_points(
    position_mm: np.ndarray, segmentation: np.ndarray, cam2world_gl: np.ndarray, id_to_label: dict[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """World points and labels from a rendered SAPIEN camera (ManiSkill's position in mm, GL camera frame)."""
    seg = segmentation.reshape(-1)
    labels = np.zeros_like(seg, dtype=np.int64)
    for seg_id, label in id_to_label.items():
        labels[seg == seg_id] = label
    keep = labels != LABEL_NONE
    cam_pts = position_mm.reshape(-1, 3)[keep].astype(np.float64) / 1000.0
    world = cam_pts @ cam2world_gl[:3, :3].T + cam2world_gl[:3, 3]
    return world, labels[keep]


def sample_fixed(
    points: np.ndarray, labels: np.ndarray, num_points: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Exactly ``num_points`` points: a random subset, or all points plus random repeats when fewer.

    With nothing visible the result is all zeros with label 0, which a policy can recognise.
    """
    n = len(points)
    if n == 0:
        return np.zeros((num_points, 3)), np.zeros(num_points, np.int64)
    if n >= num_points:
        idx = rng.choice(n, num_points, replace=False)
    else:
        idx = np.concatenate([np.arange(n), rng.integers(0, n, num_points - n)])
    return points[idx], labels[idx]


def encode_point_cloud(points_ee: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(N, 5) float32: xyz in the end-effector frame and a one-hot (object, hand) label."""
    out = np.zeros((len(points_ee), 5), np.float32)
    out[:, :3] = points_ee
    out[:, 3] = labels == LABEL_OBJECT
    out[:, 4] = labels == LABEL_HAND
    return out

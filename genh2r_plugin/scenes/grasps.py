"""Parallel-jaw grasps for the Panda gripper: antipodal sampling on the mesh, a collision check of the
gripper against the object, cached per object (as ACRONYM gives a grasp set per object). The person's
hand then filters them per scene (``scenes.hand.scene_grasps``), and the hand's own solver counts the
ones it leaves free.

A grasp is a TCP pose (4x4, object frame): +z is the approach direction, +y the finger-closing axis,
the origin midway between the finger pads. ACRONYM is not available here, so this sampler is the
source of candidate grasps (SPEC section 3).
"""

from __future__ import annotations

import functools
import logging
import os

import numpy as np
import trimesh

from .objects.collision import ROBOT_GRASPS_DIR, cache_dir, mesh_hash
from .sdf import SignedDistance

log = logging.getLogger(__name__)

MAX_OPENING = 0.08
FRICTION_CONE = np.arctan(0.5)  # half-angle of the friction cone for mu = 0.5
MIN_GRASPS = 200
NUM_SAMPLED = 600  # candidates kept per object before the per-scene hand filter
GRASP_VERSION = 2  # bump when the sampler changes: cached grasps (and hand grasps) are keyed by it
GRIPPER_CLEARANCE = 0.002  # metres between the open gripper and the object


def finger_points(opening: float = MAX_OPENING) -> np.ndarray:
    """Points on the open Panda gripper's two fingers (TCP frame)."""
    half = opening / 2
    return np.array(
        [
            [x, s * y, z]
            for s in (-1, 1)
            for x in (-0.009, 0.0, 0.009)
            for y in (half + 0.002, half + 0.012)
            for z in np.linspace(-0.045, 0.0, 6)
        ]
    )


def body_points() -> np.ndarray:
    """Points on the Panda hand's body behind the fingers (TCP frame)."""
    return np.array(
        [
            [x, y, z]
            for x in (-0.025, 0.0, 0.025)
            for y in np.linspace(-0.1, 0.1, 11)
            for z in (-0.065, -0.085, -0.105)
        ]
    )


def gripper_points(opening: float = MAX_OPENING) -> np.ndarray:
    """Points on the open Panda gripper (TCP frame): both fingers, then the hand body behind them."""
    return np.concatenate([finger_points(opening), body_points()])


# The Panda's collision shapes as the simulator builds them (ManiSkill's panda_v2.urdf): the hand link is the
# convex hull of its collision mesh, 10.34 cm behind the TCP; each finger is four boxes, its frame 4.5 cm
# behind the TCP and ``opening / 2`` out along +-y (centre xyz, size xyz, rotation about x; finger frame)
PANDA_COLLISION_MESH = "assets/robots/panda/franka_description/meshes/collision/hand.stl"
HAND_LINK_TO_TCP = 0.1034
FINGER_JOINT_TO_TCP = HAND_LINK_TO_TCP - 0.0584
FINGER_BOXES = (
    ((0.0, 0.0185, 0.011), (0.022, 0.015, 0.020), 0.0),  # screw mount
    ((0.0, 0.0068, 0.0022), (0.022, 0.0088, 0.0038), 0.0),  # carriage sledge
    ((0.0, 0.0159, 0.02835), (0.0175, 0.007, 0.0235), np.pi / 6),  # diagonal finger
    ((0.0, 0.00758, 0.04525), (0.0175, 0.0152, 0.0185), 0.0),  # rubber tip
)
COLLISION_POINT_SPACING = 0.004  # metres between the surface points of ``gripper_collision_points``


def _box_surface(centre, size, roll: float, spacing: float) -> np.ndarray:
    """A grid of points ``spacing`` apart on the surface of a box (its frame rotated ``roll`` about x)."""
    axes = [np.linspace(-h / 2, h / 2, max(2, int(np.ceil(h / spacing)) + 1)) for h in size]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_face = np.isclose(np.abs(grid), np.asarray(size) / 2).any(axis=1)
    c, s = np.cos(roll), np.sin(roll)
    return grid[on_face] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T + np.asarray(centre)


@functools.lru_cache(maxsize=4)
def gripper_collision_points(opening: float = MAX_OPENING) -> np.ndarray:
    """(N, 3) points about ``COLLISION_POINT_SPACING`` apart on the surfaces the open Panda gripper collides
    with (TCP frame): the hand link's hull and both fingers' boxes. ``gripper_points`` samples less of it:
    nothing of the palm's front 2.7 cm (its face lies 3.7 cm behind the TCP, 19 cm wide), of the fingertips'
    last 9.5 mm past the TCP or of the finger bases 5-6.6 cm out, where the experts' grasps touched the hand
    while inserting (docs/experts.md)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("mani_skill")  # its robot assets ship with the package: no download
    mesh = trimesh.load(Path(spec.origin).parent / PANDA_COLLISION_MESH, force="mesh").convex_hull
    count = int(mesh.area / COLLISION_POINT_SPACING**2)
    palm = np.concatenate([mesh.vertices, trimesh.sample.sample_surface(mesh, count, seed=0)[0]])
    palm = palm - [0.0, 0.0, HAND_LINK_TO_TCP]
    finger = np.concatenate(
        [_box_surface(c, size, r, COLLISION_POINT_SPACING) for c, size, r in FINGER_BOXES]
    )
    left = finger + [0.0, opening / 2, -FINGER_JOINT_TO_TCP]
    right = left * [-1.0, -1.0, 1.0]  # the right finger is the left turned half about z
    return np.concatenate([palm, left, right])


def outside_object(object_id: int, grasps: np.ndarray) -> np.ndarray:
    """(N,) whether each grasp's gripper, as the simulator collides with it (``gripper_collision_points``),
    stays outside the object: the sampler's own check (``gripper_points``) starts 6.5 cm behind the TCP, so
    about half its grasps put the palm's front up to 2 cm inside the object (docs/experts.md)."""
    from .objects.library import object_mesh

    pts = gripper_collision_points()
    world = np.einsum("nij,pj->npi", grasps[:, :3, :3], pts) + grasps[:, None, :3, 3]
    inside = SignedDistance(object_mesh(object_id))(world.reshape(-1, 3)).reshape(len(grasps), -1)
    return inside.min(axis=1) > 0


def _frames(
    centers: np.ndarray, axes: np.ndarray, angles: np.ndarray, inward: np.ndarray | None = None
) -> np.ndarray:
    """TCP poses with closing axis ``axes`` (y) and the approach (z) rotated by ``angles`` about it from
    ``inward`` (projected perpendicular to y), or from an arbitrary perpendicular when not given."""
    y = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    helper = np.where(np.abs(y[:, 2:3]) < 0.9, [[0.0, 0, 1]], [[1.0, 0, 0]])
    z0 = np.cross(helper, y)
    if inward is not None:
        proj = inward - np.einsum("ij,ij->i", inward, y)[:, None] * y
        ok = np.linalg.norm(proj, axis=1) > 1e-3
        z0[ok] = proj[ok]
    z0 /= np.linalg.norm(z0, axis=1, keepdims=True)
    x0 = np.cross(y, z0)
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    z = c * z0 + s * x0
    x = np.cross(y, z)
    poses = np.tile(np.eye(4), (len(centers), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2], poses[:, :3, 3] = x, y, z, centers
    return poses


def _clear_of_object(sdf: SignedDistance, poses: np.ndarray) -> np.ndarray:
    """Which poses keep the open gripper's points ``GRIPPER_CLEARANCE`` from the object: the fingers
    first (where most blocked poses are found), the hand body only for the poses still clear, and only
    its points near the object's box queried (``SignedDistance.within``: the same answer as every point
    queried, in a fraction of the time)."""
    clear = np.ones(len(poses), bool)
    for chunk in (finger_points(), body_points()):  # together: gripper_points()
        alive = np.flatnonzero(clear)
        if len(alive) == 0:
            break
        world = np.einsum("nij,pj->npi", poses[alive, :3, :3], chunk) + poses[alive, None, :3, 3]
        clear[alive] = sdf.within(world, GRIPPER_CLEARANCE).min(axis=1) > GRIPPER_CLEARANCE
    return clear


def sample_antipodal_grasps(
    mesh: trimesh.Trimesh, rng: np.random.Generator, num: int = 300, max_tries: int = 12
) -> np.ndarray:
    """(N, 4, 4) collision-free antipodal grasps in the mesh frame (N >= ``num`` when the shape allows)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)),
    )
    sdf = SignedDistance(mesh)
    found = []
    for _ in range(max_tries):
        pts, face = trimesh.sample.sample_surface(mesh, 2000, seed=int(rng.integers(2**31)))
        normals = mesh.face_normals[face]
        # Cast into the object from just inside the surface to find the opposite contact.
        rays = np.concatenate([pts - normals * 1e-4, -normals], axis=1).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t) & (t < MAX_OPENING - 0.006) & (t > 0.004)
        if not ok.any():
            continue
        p1, n1, t = pts[ok], normals[ok], t[ok]
        p2 = p1 - n1 * t[:, None]
        n2 = hit["primitive_normals"].numpy()[ok]
        axis = (p2 - p1) / t[:, None]
        # Antipodal: both contact normals inside the friction cone of the closing axis.
        good = (np.einsum("ij,ij->i", -n1, axis) > np.cos(FRICTION_CONE)) & (
            np.einsum("ij,ij->i", n2, axis) > np.cos(FRICTION_CONE)
        )
        if not good.any():
            continue
        centers = ((p1 + p2) / 2)[good]
        axes = axis[good]
        k = 4  # approach directions around each closing axis
        poses = _frames(
            np.repeat(centers, k, 0), np.repeat(axes, k, 0), rng.uniform(0, 2 * np.pi, len(centers) * k)
        )
        found.append(poses[_clear_of_object(sdf, poses)])
        if sum(len(f) for f in found) >= num:
            break
    grasps = np.concatenate(found) if found else np.zeros((0, 4, 4))
    return grasps[:num] if len(grasps) > num else grasps


@functools.lru_cache(maxsize=256)
def object_grasps(object_id: int) -> np.ndarray:
    """The object's candidate grasps (object frame), sampled once and cached on disk by mesh content."""
    from .objects.library import object_mesh, object_rng

    mesh = object_mesh(object_id)
    path = cache_dir() / ROBOT_GRASPS_DIR / f"{mesh_hash(mesh)}_v{GRASP_VERSION}_{NUM_SAMPLED}.npy"
    if path.exists():
        return np.load(path)
    grasps = sample_antipodal_grasps(mesh, object_rng(object_id, "gripper-grasps"), num=NUM_SAMPLED)
    if len(grasps) < MIN_GRASPS:
        log.warning("object %d: only %d collision-free antipodal grasps", object_id, len(grasps))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}.npy")
    np.save(tmp, grasps)
    os.replace(tmp, path)
    return grasps


def closing_region_points() -> np.ndarray:
    """Points the fingers sweep through while closing (TCP frame): the person's hand must not be there."""
    return np.array(
        [
            [x, y, z]
            for x in (-0.009, 0.0, 0.009)
            for y in np.linspace(-0.04, 0.04, 9)
            for z in np.linspace(-0.045, 0.0, 4)
        ]
    )

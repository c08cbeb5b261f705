"""The object library: object ids -> (family, size, physical properties, mesh), and the train/test split.

Ids 0..9,999 use the eight seen families (family = id % 8); ids 10,000..11,999 use the two held-out
families, which no training scene ever draws. Among seen ids, every tenth group of eight is reserved
for evaluation (val and test), so t0 test objects never appear in t0 train.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass

import numpy as np
import trimesh

from .procedural import (
    HELD_OUT_FAMILIES,
    MAX_SIZE,
    MIN_SIZE,
    NON_CONVEX_FAMILIES,
    SEEN_FAMILIES,
    build_family_mesh,
)
from .user_meshes import USER_ID_BASE, user_mesh

NUM_SEEN_OBJECTS = 10_000
NUM_HELD_OUT_OBJECTS = 2_000
NUM_OBJECTS = NUM_SEEN_OBJECTS + NUM_HELD_OUT_OBJECTS
# Graspable sizes per family: (min, max) largest extent in metres, within the 3-30 cm hand-held range.
SIZE_RANGE = {
    "box": (0.05, 0.2),
    "cylinder": (0.06, 0.22),
    "bottle": (0.12, 0.3),
    "cup": (0.07, 0.16),
    "ellipsoid": (0.04, 0.14),
    "superquadric": (0.04, 0.16),
    "tool": (0.15, 0.3),
    "convex_blob": (0.03, 0.14),
    "torus": (0.06, 0.16),
    "lobed_blob": (0.05, 0.15),
}
assert all(MIN_SIZE <= lo < hi <= MAX_SIZE for lo, hi in SIZE_RANGE.values())


@dataclass(frozen=True)
class ObjectSpec:
    """Everything about one object that a scene needs, derived from its id alone."""

    object_id: int
    family: str
    size: float  # largest extent, metres
    density: float  # kg/m^3
    static_friction: float
    dynamic_friction: float

    @property
    def convex(self) -> bool:
        if self.family == "user":  # a user's mesh is decomposed unless it is its own hull
            mesh = object_mesh(self.object_id)
            return bool(np.isclose(mesh.convex_hull.volume, mesh.volume, rtol=1e-3))
        return self.family not in NON_CONVEX_FAMILIES


def object_rng(object_id: int, purpose: str) -> np.random.Generator:
    """A generator that depends only on (object id, purpose): the same numbers on every machine."""
    return np.random.default_rng([zlib.crc32(purpose.encode()), int(object_id)])


def family_of(object_id: int) -> str:
    if object_id >= USER_ID_BASE:
        return "user"
    if not 0 <= object_id < NUM_OBJECTS:
        raise ValueError(f"object_id={object_id} out of range; allowed: 0..{NUM_OBJECTS - 1}")
    if object_id < NUM_SEEN_OBJECTS:
        return SEEN_FAMILIES[object_id % len(SEEN_FAMILIES)]
    return HELD_OUT_FAMILIES[(object_id - NUM_SEEN_OBJECTS) % len(HELD_OUT_FAMILIES)]


def object_split(object_id: int) -> str:
    """'train', 'val', 'test' (seen families) or 'unseen' (held-out families)."""
    if family_of(object_id) in HELD_OUT_FAMILIES:
        return "unseen"
    group = (object_id // len(SEEN_FAMILIES)) % 10
    return {0: "val", 5: "test"}.get(group, "train")


@functools.lru_cache(maxsize=4)
def object_ids(split: str) -> np.ndarray:
    """All object ids of one object split, sorted."""
    ids = np.array([i for i in range(NUM_OBJECTS) if object_split(i) == split], dtype=np.int64)
    if len(ids) == 0:
        raise ValueError(f"unknown object split {split!r}; allowed: train, val, test, unseen")
    return ids


MAX_GRASP_WIDTH = 0.07  # the Panda opens 8 cm: every object keeps one dimension it can close across


def _sampled_size(object_id: int) -> float:
    lo, hi = SIZE_RANGE[family_of(object_id)]
    u = object_rng(object_id, "object-props").random(4)[0]
    return float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))))


@functools.lru_cache(maxsize=256)
def object_mesh(object_id: int) -> trimesh.Trimesh:
    """The watertight mesh of a procedural object in its own frame (bounding-box centred).

    The family's shape is scaled to the sampled largest extent, then shrunk where needed so that its
    thinnest dimension fits the gripper (as the paper keeps only objects with ACRONYM grasps).
    """
    if object_id >= USER_ID_BASE:
        return user_mesh(object_id).mesh
    family = family_of(object_id)
    mesh = build_family_mesh(family, object_rng(object_id, "object-shape"), _sampled_size(object_id))
    thinnest = float(mesh.extents.min())
    if thinnest > MAX_GRASP_WIDTH:
        mesh.apply_scale(MAX_GRASP_WIDTH / thinnest)
    return mesh


@functools.lru_cache(maxsize=65536)
def object_spec(object_id: int) -> ObjectSpec:
    family = family_of(object_id)
    u = object_rng(object_id, "object-props").random(4)
    return ObjectSpec(
        object_id=int(object_id),
        family=family,
        size=float(object_mesh(object_id).extents.max()),
        density=float(300 + 500 * u[1]),
        static_friction=float(0.6 + 0.4 * u[2]),
        dynamic_friction=float(0.5 + 0.3 * u[3]),
    )

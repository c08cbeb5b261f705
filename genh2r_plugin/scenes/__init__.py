"""Scenes as data: ``make_scene(split, index)`` is a pure, cheap function of its arguments.

A million training scenes cost no storage: any worker rebuilds scene ``i`` of a split bit-for-bit
from ``(split, i)``. The only expensive part, posing the hand on an object, is solved once per
(object, grasp index) and memoised, as a grasp data set (DexGraspNet in the paper) would be.
"""

from __future__ import annotations

import functools
import json
import zlib
from dataclasses import asdict, dataclass

import numpy as np

from ..geometry import random_quaternion
from .hand import MIN_FREE_GRASPS, HandGrasp, object_hand_grasp
from .objects.library import object_ids, object_spec
from .objects.user_meshes import load_mesh_folder
from .trajectories import Trajectory, facing_person_quat, sample_simple_trajectory, sample_t0_trajectory

HAND_GRASPS_PER_OBJECT = 8
MAX_SEGMENTS = 6


@dataclass(frozen=True)
class SplitInfo:
    name: str
    size: int
    object_split: str  # which object ids the split draws from
    kind: str  # "t0" (Bezier curves, 8 s) or "simple" (straight reach, ~3 s)


SPLITS: dict[str, SplitInfo] = {
    s.name: s
    for s in (
        SplitInfo("t0_train", 1_000_000, "train", "t0"),
        SplitInfo("t0_val", 1_000, "val", "t0"),
        SplitInfo("t0_test", 3_260, "test", "t0"),
        SplitInfo("simple_train", 10_000, "train", "simple"),
        SplitInfo("simple_test", 144, "test", "simple"),
        SplitInfo("unseen_test", 1_000, "unseen", "t0"),
    )
}


@dataclass(frozen=True)
class SceneSpec:
    """A complete handover scene: the object, the hand's grasp on it, and the object's trajectory."""

    split: str
    index: int
    object_source: str | None  # None: the procedural library; else the user's mesh folder
    object_id: int
    object_family: str
    object_size: float
    hand: HandGrasp  # includes T_obj^hand (hand.pose_in_object) and the handedness (hand.side)
    trajectory: Trajectory

    def to_json(self) -> str:
        """A canonical text form: byte-identical for the same (split, index) on every machine."""
        return json.dumps(asdict(self), sort_keys=True, separators=(",", ":"))


def check_split(split: str, index: int | None = None) -> SplitInfo:
    """The split's description; a clear error for an unknown split or an index out of range."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; allowed: {sorted(SPLITS)}")
    info = SPLITS[split]
    if index is not None and not (isinstance(index, int | np.integer) and 0 <= index < info.size):
        raise ValueError(
            f"scene index {index!r} out of range for split {split!r}; allowed: 0..{info.size - 1}"
        )
    return info


@functools.lru_cache(maxsize=64)
def _split_key(split: str) -> int:
    return zlib.crc32(split.encode())


def scene_rng(split: str, index: int) -> np.random.Generator:
    """The scene's own generator: PCG64 seeded by (split checksum, index), the same on every machine."""
    return np.random.Generator(np.random.PCG64(_split_key(split) << 32 | int(index)))


def _t0_trajectory(u: np.ndarray, rng: np.random.Generator):
    quat = random_quaternion(u[2:5])  # uniform on SO(3), as GenH2R-Sim
    return sample_t0_trajectory(u[5:], rng.standard_normal(6 * MAX_SEGMENTS), quat, MAX_SEGMENTS)


def t0_trajectory(split: str, index: int):
    """Just the trajectory of t0 scene ``index`` (as ``make_scene(...).trajectory``, without solving the
    hand grasp): what the endpoint forecaster trains on."""
    info = check_split(split, index)
    if info.kind != "t0":
        raise ValueError(f"t0_trajectory needs a t0 split; got {split!r} (its trajectories follow the hand)")
    rng = scene_rng(split, index)
    u = rng.random(8 + 5 * MAX_SEGMENTS)
    return _t0_trajectory(u, rng)


def _object_and_hand(ids, first: int, grasp_index: int) -> tuple[int, HandGrasp]:
    """The drawn object and hand grasp, or, when that hand leaves the robot fewer than
    ``MIN_FREE_GRASPS`` grasps, the next object's hand grasp of the same index (an object whose drawn
    grasp blocks the robot is usually one the hand engulfs whatever the grasp, so the next object is
    the cheaper search): every scene can be solved by some robot grasp, as the paper's scenes keep only
    hand grasps a robot can take the object from."""
    for k in range(len(ids)):
        object_id = int(ids[(first + k) % len(ids)])
        hand = object_hand_grasp(object_id, grasp_index)
        if hand.free_grasps >= MIN_FREE_GRASPS:
            return object_id, hand
    raise RuntimeError(f"no object among {len(ids)} has a hand grasp leaving {MIN_FREE_GRASPS} robot grasps")


def make_scene(split: str, index: int, object_source: str | None = None) -> SceneSpec:
    """Scene ``index`` of ``split``: the same description on every call and every machine.

    With ``object_source`` (a folder of OBJ/GLB/STL/PLY meshes), objects come from that folder instead of
    the procedural library; the trajectories and hands are drawn exactly as for the library.
    """
    info = check_split(split, index)
    rng = scene_rng(split, index)
    u = rng.random(8 + 5 * MAX_SEGMENTS)
    if object_source is None:
        ids = object_ids(info.object_split)
    else:
        ids = [m.object_id for m in load_mesh_folder(str(object_source))[0]]
    object_id, hand = _object_and_hand(ids, int(u[0] * len(ids)), int(u[1] * HAND_GRASPS_PER_OBJECT))
    if info.kind == "t0":
        traj = _t0_trajectory(u, rng)
    else:
        quat = facing_person_quat(hand.T_obj_hand[:3, 3], 2 * np.pi * u[2])
        traj = sample_simple_trajectory(u[5:], quat)
    obj = object_spec(object_id)
    return SceneSpec(
        split=split,
        index=int(index),
        object_source=None if object_source is None else str(object_source),
        object_id=object_id,
        object_family=obj.family,
        object_size=obj.size,
        hand=hand,
        trajectory=traj,
    )


__all__ = ["SPLITS", "SceneSpec", "SplitInfo", "check_split", "make_scene", "t0_trajectory"]

"""A user's own meshes (ShapeNet, YCB, Objaverse exports ...) as scene objects.

``load_mesh_folder(path)`` reads every OBJ / GLB / GLTF / STL / PLY file in a folder (sorted, so the
same folder gives the same ids everywhere), repairs what trimesh can repair, rescales each mesh to a
hand-held size, and skips what cannot be used with a logged reason that names the file. Usable meshes
get object ids ``USER_ID_BASE + i`` in the order of their file names.
"""

from __future__ import annotations

import functools
import logging
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

log = logging.getLogger(__name__)

USER_ID_BASE = 1_000_000
MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".stl", ".ply")
MAX_FACES = 20_000  # larger meshes are decimated: the hand solver and the ray-cast camera stay fast
MIN_SIZE, MAX_SIZE = 0.05, 0.25  # rescaled largest extent, inside the 3-30 cm hand-held range
MAX_GRASP_WIDTH = 0.07


@dataclass(frozen=True)
class UserMesh:
    object_id: int
    path: str
    mesh: trimesh.Trimesh
    scale: float  # applied to the file's units


@dataclass(frozen=True)
class SkippedMesh:
    path: str
    reason: str


class MeshFolderError(ValueError):
    pass


def _load_one(path: Path, repairs: list[str] | None = None) -> trimesh.Trimesh:
    """Load, clean, repair and centre one mesh; raise ValueError with the reason when unusable. What was
    repaired is appended to ``repairs`` (for the log line that names the file)."""
    repairs = [] if repairs is None else repairs
    if path.stat().st_size == 0:
        raise ValueError("empty file")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)  # unprocessed: NaNs are not hidden
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds for bad files
        raise ValueError(f"cannot be parsed as a mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError("contains no triangles")
    if not np.all(np.isfinite(loaded.vertices)):
        raise ValueError("has NaN or infinite vertex coordinates")
    mesh = trimesh.Trimesh(loaded.vertices, loaded.faces, process=True)  # merge duplicate vertices
    mesh.remove_unreferenced_vertices()
    degenerate = len(mesh.faces) - int(mesh.nondegenerate_faces().sum())
    mesh.update_faces(mesh.nondegenerate_faces())
    if degenerate:
        repairs.append(f"dropped {degenerate} degenerate faces")
    if len(mesh.faces) > MAX_FACES:
        before = len(mesh.faces)
        mesh = _decimate(mesh, MAX_FACES)
        repairs.append(f"decimated {before:,} -> {len(mesh.faces):,} faces")
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_normals(mesh)
        if mesh.is_watertight:
            repairs.append("closed its holes")
    if not mesh.is_watertight:
        raise ValueError(
            "is not watertight and trimesh could not close it (the hand solver and physics need "
            "a closed surface)"
        )
    trimesh.repair.fix_normals(mesh)
    if mesh.volume < 0:
        mesh.invert()
        repairs.append("turned its faces outward")
    if not mesh.volume > 1e-12 or float(mesh.extents.min()) <= 1e-9:
        raise ValueError("encloses no volume (flat or degenerate)")
    return mesh


def _decimate(mesh: trimesh.Trimesh, faces: int) -> trimesh.Trimesh:
    import open3d as o3d

    o3 = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces)
    )
    o3 = o3.simplify_quadric_decimation(target_number_of_triangles=faces)
    return trimesh.Trimesh(np.asarray(o3.vertices), np.asarray(o3.triangles), process=True)


def _hand_held(mesh: trimesh.Trimesh, key: str) -> tuple[trimesh.Trimesh, float]:
    """Centre and rescale: largest extent to a size drawn from the file name (same on every machine),
    then shrink until the thinnest dimension fits the gripper."""
    u = (zlib.crc32(key.encode()) % 10_000) / 10_000
    target = float(np.exp(np.log(MIN_SIZE) + u * (np.log(MAX_SIZE) - np.log(MIN_SIZE))))
    scale = target / float(mesh.extents.max())
    thinnest = float(mesh.extents.min()) * scale
    if thinnest > MAX_GRASP_WIDTH:
        scale *= MAX_GRASP_WIDTH / thinnest
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(scale)
    return mesh, scale


@functools.lru_cache(maxsize=8)
def load_mesh_folder(folder: str) -> tuple[tuple[UserMesh, ...], tuple[SkippedMesh, ...]]:
    """(usable meshes, skipped files) of ``folder``; a folder with no usable mesh is an error."""
    root = Path(folder)
    if not root.is_dir():
        raise MeshFolderError(f"object_source={folder!r} is not a folder")
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    usable, skipped = [], []
    for path in files:
        rel = str(path.relative_to(root))
        repairs: list[str] = []
        try:
            raw = _load_one(path, repairs)
            mesh, scale = _hand_held(raw, rel)
            size = f"largest extent {raw.extents.max():.3g} -> {mesh.extents.max():.3f} m"
            repairs.append(f"rescaled x{scale:.3g} ({size})")
            log.info("mesh %s: %s", path, "; ".join(repairs))
        except ValueError as exc:
            log.warning("skipping mesh %s: %s", path, exc)
            skipped.append(SkippedMesh(str(path), str(exc)))
            continue
        usable.append(UserMesh(USER_ID_BASE + len(usable), str(path), mesh, scale))
    if not usable:
        raise MeshFolderError(
            f"object_source={folder!r}: no usable mesh among {len(files)} files with suffixes {MESH_SUFFIXES}"
            + "".join(f"\n  {s.path}: {s.reason}" for s in skipped)
        )
    log.info("object_source %s: %d meshes loaded, %d skipped", folder, len(usable), len(skipped))
    _ACTIVE.update({m.object_id: m for m in usable})
    return tuple(usable), tuple(skipped)


_ACTIVE: dict[int, UserMesh] = {}


def user_mesh(object_id: int) -> UserMesh:
    """The loaded user mesh with this id (its folder must have been loaded in this process)."""
    if object_id not in _ACTIVE:
        raise KeyError(
            f"object id {object_id} belongs to a user mesh folder that is not loaded; "
            "pass object_source=<folder> (make_scene / the env) first"
        )
    return _ACTIVE[object_id]

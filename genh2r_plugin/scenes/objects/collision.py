"""Collision shapes for meshes: the convex hull for convex shapes, CoACD parts otherwise, cached by content.

The cache key is a hash of the mesh's vertex and face bytes, so the same geometry is decomposed once
per machine whatever id or file name it came from.
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

import numpy as np
import trimesh

log = logging.getLogger(__name__)

# The cache's folders of per-object entries, each filled the first time a machine loads an object: its
# collision shapes (here), its robot grasps (``scenes.grasps``), the hand's grasps of it (``scenes.hand``)
# and its exported mesh files (``sim.assets``). Everything else in the cache is made once per machine.
COLLISION_SHAPES_DIR = "coacd"
ROBOT_GRASPS_DIR = "grasps"
HAND_GRASPS_DIR = "hand_grasps"
EXPORTED_MESHES_DIR = "meshes"
PER_OBJECT_CACHE_DIRS = (COLLISION_SHAPES_DIR, ROBOT_GRASPS_DIR, HAND_GRASPS_DIR, EXPORTED_MESHES_DIR)


def cache_dir() -> Path:
    """``$GENH2R_CACHE`` or ``~/.cache/genh2r``."""
    root = Path(os.environ.get("GENH2R_CACHE", Path.home() / ".cache" / "genh2r"))
    root.mkdir(parents=True, exist_ok=True)
    return root


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:24]


def convex_parts(mesh: trimesh.Trimesh, convex: bool, threshold: float = 0.05) -> list[trimesh.Trimesh]:
    """Convex pieces whose union approximates ``mesh``; cached on disk by content hash."""
    if convex:
        return [mesh.convex_hull]
    path = cache_dir() / COLLISION_SHAPES_DIR / f"{mesh_hash(mesh)}_{threshold:g}.npz"
    if path.exists():
        data = np.load(path)
        return [trimesh.Trimesh(data[f"v{i}"], data[f"f{i}"], process=False) for i in range(int(data["n"]))]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(mesh.vertices, mesh.faces), threshold=threshold, max_convex_hull=16, seed=0
    )
    meshes = [trimesh.Trimesh(v, f).convex_hull for v, f in parts]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    arrays = {f"v{i}": m.vertices for i, m in enumerate(meshes)} | {
        f"f{i}": m.faces for i, m in enumerate(meshes)
    }
    np.savez(tmp, n=len(meshes), **arrays)
    os.replace(tmp, path)  # atomic: a crash never leaves a half-written cache entry
    log.info("coacd: %d convex parts -> %s", len(meshes), path)
    return meshes

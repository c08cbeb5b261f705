"""Meshes the simulator and the ray-cast camera share: object meshes and collision parts on disk, the
hand mesh, and the Panda finger meshes."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import trimesh
from mani_skill import PACKAGE_ASSET_DIR

from ..scenes.objects.collision import cache_dir, convex_parts, mesh_hash

FINGER_MESH = Path(PACKAGE_ASSET_DIR) / "robots/panda/franka_description/meshes/visual/finger.glb"


@functools.lru_cache(maxsize=256)
def mesh_files(mesh: trimesh.Trimesh, convex: bool) -> tuple[str, tuple[str, ...]]:
    """(visual .obj, collision part .obj files) for a mesh, written once into the cache by content hash."""
    root = cache_dir() / "meshes"
    root.mkdir(parents=True, exist_ok=True)
    h = mesh_hash(mesh)
    visual = root / f"{h}.obj"
    if not visual.exists():
        _atomic_export(mesh, visual)
    parts = []
    for i, part in enumerate(convex_parts(mesh, convex)):
        path = root / f"{h}_{'hull' if convex else 'coacd'}{i}.obj"
        if not path.exists():
            _atomic_export(part, path)
        parts.append(str(path))
    return str(visual), tuple(parts)


def _atomic_export(mesh: trimesh.Trimesh, path: Path) -> None:
    tmp = path.with_name(path.stem + f".tmp{np.random.default_rng().integers(1 << 30)}.obj")
    mesh.export(tmp)
    tmp.replace(path)


@functools.lru_cache(maxsize=1)
def finger_mesh() -> trimesh.Trimesh:
    """The Panda finger visual mesh, in the finger link frame (the same file SAPIEN renders)."""
    loaded = trimesh.load(FINGER_MESH, force="mesh")
    return loaded

"""Meshes the simulator and the ray-cast camera share: object meshes and collision parts on disk, the
hand mesh, and the Panda finger meshes."""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import trimesh
from mani_skill import PACKAGE_ASSET_DIR

from ..scenes.objects.collision import EXPORTED_MESHES_DIR, cache_dir, convex_parts, mesh_hash

FINGER_MESH = Path(PACKAGE_ASSET_DIR) / "robots/panda/franka_description/meshes/visual/finger.glb"


@functools.lru_cache(maxsize=256)
def mesh_files(mesh: trimesh.Trimesh, convex: bool) -> tuple[str, tuple[str, ...]]:
    """(visual .obj, collision part .obj files) for a mesh, written once into the cache by content hash."""
    root = cache_dir() / EXPORTED_MESHES_DIR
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
    tmp = path.with_name(path.stem + f".tmp{np.random.default_rng().integers(1 << 30)}{path.suffix}")
    mesh.export(tmp)
    tmp.replace(path)


@functools.lru_cache(maxsize=1)
def finger_mesh() -> trimesh.Trimesh:
    """The Panda finger visual mesh, in the finger link frame (the same file SAPIEN renders)."""
    loaded = trimesh.load(FINGER_MESH, force="mesh")
    return loaded


PANDA_URDF = Path(PACKAGE_ASSET_DIR) / "robots/panda/panda_v3.urdf"
CAMERA_MESH = "realsense2_description/meshes/d415.stl"
CAMERA_MESH_TRIANGLES = 4000  # the stock RealSense mesh has 425k: three quarters of the scene's triangles


def light_panda_urdf() -> str:
    """ManiSkill's wrist-camera Panda URDF with the camera's visual mesh decimated, written into the cache.

    SAPIEN's CPU renderer (lavapipe) takes time in proportion to the triangles drawn, not the pixels, and
    the 425k-triangle RealSense mesh on the wrist made each video frame 2.6x slower (137 -> 54 ms at any
    size). Collision shapes, links and joints are unchanged; mesh paths become absolute.
    """
    root = cache_dir() / "robot"
    root.mkdir(parents=True, exist_ok=True)
    camera = root / f"d415_{CAMERA_MESH_TRIANGLES}.stl"
    urdf = root / f"panda_v3_light_{CAMERA_MESH_TRIANGLES}.urdf"
    if urdf.exists() and camera.exists():
        return str(urdf)
    if not camera.exists():
        import open3d as o3d

        mesh = o3d.io.read_triangle_mesh(str(PANDA_URDF.parent / CAMERA_MESH))
        mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=CAMERA_MESH_TRIANGLES)
        _atomic_export(trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles)), camera)
    text = PANDA_URDF.read_text().replace(f'filename="{CAMERA_MESH}"', f'filename="{camera}"')
    text = re.sub(r'filename="(?!/)([^"]+)"', lambda m: f'filename="{PANDA_URDF.parent / m.group(1)}"', text)
    srdf = PANDA_URDF.with_suffix(".srdf").read_text()  # SAPIEN reads <name>.srdf beside the URDF
    for path, content in ((urdf.with_suffix(".srdf"), srdf), (urdf, text)):
        tmp = path.with_name(f"{path.name}.tmp{np.random.default_rng().integers(1 << 30)}")
        tmp.write_text(content)
        tmp.replace(path)  # the URDF last: its presence means both are complete
    return str(urdf)

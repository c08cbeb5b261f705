"""Procedural object families: each is a pure function of (family, rng) that returns a watertight mesh.

The paper draws 3,266 ShapeNet objects; none can be downloaded here, so shapes come from families of
parametric solids at hand-held sizes. Every mesh is centred at its bounding-box centre and scaled so
that its largest extent is the sampled size (3-30 cm).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

MIN_SIZE, MAX_SIZE = 0.03, 0.30

# Families seen in training, and families held out for the "unseen geometry" test.
SEEN_FAMILIES = ("box", "cylinder", "bottle", "cup", "ellipsoid", "superquadric", "tool", "convex_blob")
HELD_OUT_FAMILIES = ("torus", "lobed_blob")
FAMILIES = SEEN_FAMILIES + HELD_OUT_FAMILIES
NON_CONVEX_FAMILIES = frozenset({"cup", "tool", "torus", "lobed_blob", "bottle"})


def _sphere_dirs(subdivisions: int = 3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)


def _box(rng: np.random.Generator) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=rng.uniform([0.3, 0.3, 0.15], [1.0, 1.0, 1.0]))


def _cylinder(rng: np.random.Generator) -> trimesh.Trimesh:
    radius, height = rng.uniform(0.15, 0.5), rng.uniform(0.4, 1.0)
    return trimesh.creation.cylinder(radius=radius, height=height, sections=32)


def _revolve(profile: np.ndarray, sections: int = 32) -> trimesh.Trimesh:
    """Revolve a closed (r, z) polygon (r > 0) about z into a watertight solid."""
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.merge_vertices()
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    body_r, height = rng.uniform(0.18, 0.32), 1.0
    neck_r = body_r * rng.uniform(0.3, 0.55)
    shoulder = rng.uniform(0.45, 0.7) * height
    neck_start = shoulder + rng.uniform(0.1, 0.2)
    profile = np.array(
        [
            [0.0, 0.0],
            [body_r, 0.0],
            [body_r, shoulder],
            [neck_r, neck_start],
            [neck_r, height],
            [0.0, height],
        ]
    )
    return _revolve(profile)


def _cup(rng: np.random.Generator) -> trimesh.Trimesh:
    """An open cup: a revolved wall with a floor, so it is non-convex and watertight."""
    top_r = rng.uniform(0.3, 0.45)
    bottom_r = top_r * rng.uniform(0.65, 1.0)
    height = rng.uniform(0.6, 1.0)
    wall = rng.uniform(0.04, 0.07)
    floor = rng.uniform(0.05, 0.1)
    profile = np.array(
        [
            [0.0, 0.0],
            [bottom_r, 0.0],
            [top_r, height],
            [top_r - wall, height],
            [bottom_r - wall, floor],
            [0.0, floor],
        ]
    )
    return _revolve(profile)


def _ellipsoid(rng: np.random.Generator) -> trimesh.Trimesh:
    mesh = _sphere_dirs(3)
    mesh.apply_scale(rng.uniform(0.35, 1.0, size=3))
    return mesh


def _superquadric(rng: np.random.Generator) -> trimesh.Trimesh:
    """Superellipsoid (|x/a|^(2/e2)+|y/b|^(2/e2))^(e2/e1)+|z/c|^(2/e1)=1: star-shaped, so mapped radially."""
    mesh = _sphere_dirs(4)
    axes = rng.uniform(0.35, 1.0, size=3)
    e1, e2 = rng.uniform(0.3, 1.0, size=2)
    d = mesh.vertices / axes
    f = (np.abs(d[:, 0]) ** (2 / e2) + np.abs(d[:, 1]) ** (2 / e2)) ** (e2 / e1) + np.abs(d[:, 2]) ** (2 / e1)
    mesh.vertices = mesh.vertices * (f ** (-e1 / 2))[:, None]
    return mesh


def _tool(rng: np.random.Generator) -> trimesh.Trimesh:
    """A handle with a head (hammer / spatula / mallet): union of two primitives."""
    handle_len, handle_r = 1.0, rng.uniform(0.06, 0.1)
    handle = trimesh.creation.cylinder(radius=handle_r, height=handle_len, sections=24)
    kind = rng.integers(3)
    if kind == 0:  # hammer: a cross box
        head = trimesh.creation.box(
            extents=[rng.uniform(0.35, 0.6), rng.uniform(0.12, 0.2), rng.uniform(0.12, 0.2)]
        )
    elif kind == 1:  # spatula: a flat plate
        head = trimesh.creation.box(
            extents=[rng.uniform(0.2, 0.35), rng.uniform(0.03, 0.06), rng.uniform(0.25, 0.4)]
        )
    else:  # mallet: a fat cylinder across
        head = trimesh.creation.cylinder(
            radius=rng.uniform(0.1, 0.18), height=rng.uniform(0.3, 0.5), sections=24
        )
        head.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    head.apply_translation([0, 0, handle_len / 2])
    return trimesh.boolean.union([handle, head], engine="manifold")


def _convex_blob(rng: np.random.Generator) -> trimesh.Trimesh:
    pts = rng.normal(size=(int(rng.integers(12, 40)), 3)) * rng.uniform(0.4, 1.0, size=3)
    return trimesh.convex.convex_hull(pts)


def _torus(rng: np.random.Generator) -> trimesh.Trimesh:
    major = 1.0
    minor = rng.uniform(0.12, 0.35)
    mesh = trimesh.creation.torus(
        major_radius=major, minor_radius=minor, major_sections=48, minor_sections=16
    )
    mesh.apply_scale([1.0, rng.uniform(0.6, 1.0), 1.0])
    return mesh


def _lobed_blob(rng: np.random.Generator) -> trimesh.Trimesh:
    """A star-shaped non-convex blob: a sphere whose radius is modulated by a few Gaussian lobes."""
    mesh = _sphere_dirs(4)
    n_lobes = int(rng.integers(3, 7))
    centers = rng.normal(size=(n_lobes, 3))
    centers /= np.linalg.norm(centers, axis=1, keepdims=True)
    heights = rng.uniform(0.3, 0.8, size=n_lobes)
    widths = rng.uniform(0.3, 0.6, size=n_lobes)
    cosang = mesh.vertices @ centers.T
    radius = 0.6 + (heights * np.exp((cosang - 1) / widths**2)).sum(axis=1)
    mesh.vertices = mesh.vertices * radius[:, None] * rng.uniform(0.6, 1.0, size=3)
    return mesh


BUILDERS: dict[str, Callable[[np.random.Generator], trimesh.Trimesh]] = {
    "box": _box,
    "cylinder": _cylinder,
    "bottle": _bottle,
    "cup": _cup,
    "ellipsoid": _ellipsoid,
    "superquadric": _superquadric,
    "tool": _tool,
    "convex_blob": _convex_blob,
    "torus": _torus,
    "lobed_blob": _lobed_blob,
}


def normalize_mesh(mesh: trimesh.Trimesh, size: float) -> trimesh.Trimesh:
    """Centre a mesh at its bounding-box centre and scale its largest extent to ``size`` metres."""
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(size / float(mesh.extents.max()))
    return mesh


def build_family_mesh(family: str, rng: np.random.Generator, size: float) -> trimesh.Trimesh:
    """Build one watertight mesh of ``family`` at largest extent ``size`` (metres)."""
    if family not in BUILDERS:
        raise ValueError(f"unknown object family {family!r}; allowed: {sorted(BUILDERS)}")
    mesh = normalize_mesh(BUILDERS[family](rng), size)
    if not mesh.is_watertight:
        raise RuntimeError(f"procedural family {family!r} produced a non-watertight mesh")
    return mesh

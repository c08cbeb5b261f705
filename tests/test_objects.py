"""The object library and the procedural hand: every family builds, collision shapes are valid, the
hand touches the object without sinking into it."""

from __future__ import annotations

import numpy as np
import pytest

from genh2r_plugin.scenes.hand import (
    FINGER_RADIUS,
    PENETRATION_TOL,
    finger_segments,
    hand_mesh,
    object_hand_grasp,
    sample_segments,
)
from genh2r_plugin.scenes.objects.collision import convex_parts
from genh2r_plugin.scenes.objects.library import NUM_OBJECTS, family_of, object_mesh, object_spec
from genh2r_plugin.scenes.objects.procedural import FAMILIES, HELD_OUT_FAMILIES, SEEN_FAMILIES
from genh2r_plugin.scenes.sdf import SignedDistance

# One id of each family: seen families are id % 8, held-out ones start at 10,000.
FAMILY_IDS = {family_of(i): i for i in [*range(8), 10_000, 10_001]}


def test_library_size_and_families():
    assert NUM_OBJECTS >= 10_000
    assert len(FAMILIES) >= 8 and set(FAMILY_IDS) == set(FAMILIES)
    assert not set(SEEN_FAMILIES) & set(HELD_OUT_FAMILIES)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_builds_a_valid_object(family, tmp_path, monkeypatch):
    monkeypatch.setenv("GENH2R_CACHE", str(tmp_path))
    oid = FAMILY_IDS[family]
    spec = object_spec(oid)
    mesh = object_mesh(oid)
    assert mesh.is_watertight and mesh.volume > 0
    assert 0.03 <= mesh.extents.max() <= 0.30 + 1e-9
    assert mesh.extents.max() == pytest.approx(spec.size)
    assert mesh.extents.min() <= 0.07 + 1e-9  # graspable across its thinnest dimension
    assert 300 <= spec.density <= 800 and 0.5 <= spec.dynamic_friction <= spec.static_friction + 0.3
    parts = convex_parts(mesh, spec.convex)
    assert parts and all(len(p.faces) >= 4 for p in parts)
    for p in parts:  # each part is convex: it equals its own hull
        assert p.volume == pytest.approx(p.convex_hull.volume, rel=1e-6)
    # the parts cover the shape: most surface points lie inside or on some part
    pts = mesh.sample(500, seed=0)
    inside = np.zeros(len(pts), bool)
    for p in parts:
        inside |= SignedDistance(p)(pts) < 0.004  # within 4 mm of a part, or inside it
    assert inside.mean() > 0.95
    # cached: a second call reads the same parts back
    again = convex_parts(mesh, spec.convex)
    assert len(again) == len(parts)


def test_objects_are_deterministic():
    a, b = object_mesh.__wrapped__(123), object_mesh.__wrapped__(123)
    np.testing.assert_array_equal(a.vertices, b.vertices)


@pytest.mark.parametrize("oid", [0, 1, 2, 3, 4, 5, 6, 7, 10_000, 10_001])
def test_hand_grasp_touches_without_deep_penetration(oid):
    grasp = object_hand_grasp(oid, 0)
    mesh = object_mesh(oid)
    sdf = SignedDistance(mesh)
    segs = finger_segments(grasp.side, grasp.scale, np.array(grasp.curls))
    pts = sample_segments(segs).reshape(-1, 3)
    world = pts @ grasp.T_obj_hand[:3, :3].T + grasp.T_obj_hand[:3, 3]
    d = sdf(world.reshape(5, -1, 3)) - FINGER_RADIUS * grasp.scale
    assert d.min() >= -PENETRATION_TOL - 1e-4  # no finger sinks deeper than 3 mm
    assert grasp.fingers_in_contact >= 3
    assert grasp.covered_fraction <= 0.9  # part of the object stays free for the gripper
    hm = hand_mesh(grasp)
    assert len(hm.faces) > 0


def test_left_and_right_hands_mirror():
    right = finger_segments("right", 1.0, np.full(5, 0.5))
    left = finger_segments("left", 1.0, np.full(5, 0.5))
    np.testing.assert_allclose(left[..., 1], -right[..., 1])
    np.testing.assert_allclose(left[..., [0, 2]], right[..., [0, 2]])

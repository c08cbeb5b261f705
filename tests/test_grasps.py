"""Candidate parallel-jaw grasps: antipodal, collision-free, cached, filtered against the hand."""

from __future__ import annotations

import numpy as np

from genh2r_plugin.demos.grasps import (
    MAX_OPENING,
    MIN_GRASPS,
    gripper_points,
    object_grasps,
    scene_grasps,
)
from genh2r_plugin.scenes import make_scene
from genh2r_plugin.scenes.hand import SignedDistance, hand_mesh
from genh2r_plugin.scenes.objects.library import object_mesh


def test_grasps_are_antipodal_collision_free_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("GENH2R_CACHE", str(tmp_path))
    for oid in (0, 1, 6):  # a box, a cylinder, a tool
        object_grasps.cache_clear()
        grasps = object_grasps(oid)
        assert len(grasps) >= MIN_GRASPS
        rot = grasps[:, :3, :3]
        np.testing.assert_allclose(
            rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9
        )
        mesh = object_mesh(oid)
        sdf = SignedDistance(mesh)
        # the closing axis spans the object within the opening: both jaws' rays leave the surface
        centers = grasps[:, :3, 3]
        assert np.all(sdf(centers) < 0.0)  # grasp centres lie inside the object
        y = grasps[:, :3, 1]
        for sign in (1, -1):
            outside = centers + sign * y * (MAX_OPENING / 2)
            assert np.all(sdf(outside) > 0.0)  # ... and the open fingers are outside it
        pts = np.einsum("nij,pj->npi", rot, gripper_points()) + centers[:, None]
        assert sdf(pts).min() > 0.0019
        object_grasps.cache_clear()
        np.testing.assert_array_equal(object_grasps(oid), grasps)  # read back from the disk cache
        assert any(tmp_path.joinpath("grasps").iterdir())


def test_scene_grasps_keep_clear_of_the_hand():
    spec = make_scene("simple_test", 4)
    grasps = scene_grasps(spec.object_id, spec.hand)
    assert 0 < len(grasps) < len(object_grasps(spec.object_id))
    T = spec.hand.T_obj_hand
    hand_sdf = SignedDistance(hand_mesh(spec.hand))
    pts = np.einsum("nij,pj->npi", grasps[:, :3, :3], gripper_points()) + grasps[:, None, :3, 3]
    assert hand_sdf((pts - T[:3, 3]) @ T[:3, :3]).min() > 0.0059

"""Candidate parallel-jaw grasps: antipodal, collision-free, cached, filtered against the hand."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from genh2r_plugin.scenes import make_scene
from genh2r_plugin.scenes.grasps import (
    MAX_OPENING,
    MIN_GRASPS,
    closing_region_points,
    gripper_points,
    object_grasps,
)
from genh2r_plugin.scenes.hand import filter_against_hand, hand_mesh, scene_grasps
from genh2r_plugin.scenes.objects.library import object_mesh
from genh2r_plugin.scenes.sdf import SignedDistance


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


def test_the_collision_gripper_is_the_urdf_s_and_covers_the_sampled_one():
    """``gripper_collision_points`` is built from ManiSkill's Panda as it is installed (the finger boxes and
    the joint offsets read back from its URDF: a ManiSkill upgrade that moves them fails here), spans the
    shapes the simulator collides with, and covers the points the scenes' filter samples."""
    import importlib.util
    import xml.etree.ElementTree as ET
    from pathlib import Path

    from genh2r_plugin.scenes import grasps as g

    root = Path(importlib.util.find_spec("mani_skill").origin).parent
    urdf = ET.parse(root / "assets/robots/panda/panda_v2.urdf").getroot()
    link = {e.get("name"): e for e in urdf.iter("link")}
    joint = {e.get("name"): e for e in urdf.iter("joint")}
    boxes = [
        (
            tuple(float(v) for v in c.find("origin").get("xyz").split()),
            tuple(float(v) for v in c.find("geometry/box").get("size").split()),
            float(c.find("origin").get("rpy").split()[0]),
        )
        for c in link["panda_leftfinger"].iter("collision")
    ]
    np.testing.assert_allclose(
        np.array([b[0] + b[1] + (b[2],) for b in boxes]), [c + s + (r,) for c, s, r in g.FINGER_BOXES]
    )
    z = {name: float(joint[name].find("origin").get("xyz").split()[2]) for name in joint}
    assert z["panda_hand_tcp_joint"] == pytest.approx(g.HAND_LINK_TO_TCP)
    assert z["panda_finger_joint1"] == pytest.approx(g.HAND_LINK_TO_TCP - g.FINGER_JOINT_TO_TCP)
    assert link["panda_hand"].find("collision/geometry/mesh").get("filename").endswith("collision/hand.stl")

    pts = g.gripper_collision_points()
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    np.testing.assert_allclose(lo, [-0.0316, -0.1040, -0.1293], atol=5e-4)  # the palm's hull
    np.testing.assert_allclose(hi[:2], [0.0316, 0.1004], atol=5e-4)
    assert hi[2] == pytest.approx(0.0095, abs=2e-4)  # the fingertips, 9.5 mm past the TCP
    assert pts[:, 1].max() > MAX_OPENING / 2 + 0.025  # ... and the finger bases' screw mounts
    # every sampled point of the scenes' filter lies within the collision shapes' span, which also holds
    # the palm's front, 3.7-6.5 cm behind the TCP and out beside the fingers, where it samples nothing
    sampled = gripper_points()
    assert (sampled >= lo - 1e-6).all() and (sampled <= hi + 1e-6).all()

    def palm_front(p: np.ndarray) -> np.ndarray:
        return p[(p[:, 2] > -0.065) & (p[:, 2] < -0.037) & (np.abs(p[:, 1]) > 0.07)]

    assert len(palm_front(pts)) > 50 and len(palm_front(sampled)) == 0


def test_the_collision_hand_check_drops_the_grasps_whose_real_gripper_nears_the_hand():
    """``scene_grasps_clear_of_collision``: of the scene's candidates, exactly those whose collision-shape
    gripper (and closing sweep) keeps the 6 mm from the hand; the scene's own set is left as it is."""
    from genh2r_plugin.scenes.grasps import gripper_collision_points
    from genh2r_plugin.scenes.hand import hand_distance, scene_grasps_clear_of_collision

    spec = make_scene("t0_val", 0)
    loose = scene_grasps(spec.object_id, spec.hand)
    strict = scene_grasps_clear_of_collision(spec.object_id, spec.hand)
    assert 0 < len(strict) < len(loose)
    np.testing.assert_array_equal(scene_grasps(spec.object_id, spec.hand), loose)
    T = spec.hand.T_obj_hand
    gpts = np.concatenate([closing_region_points(), gripper_collision_points()])
    world = np.einsum("nij,pj->npi", loose[:, :3, :3], gpts) + loose[:, None, :3, 3]
    margin = hand_distance(spec.hand, (world - T[:3, 3]) @ T[:3, :3]).min(axis=1)
    np.testing.assert_array_equal(strict, loose[margin > 0.006])


def test_hand_distance_matches_the_hand_mesh_and_the_filter_uses_it():
    """The filter's analytic distance (box and capsules, as simulated) agrees with the hand's triangle
    mesh up to the mesh's polygonal capsules, and the filter keeps exactly the grasps it clears."""
    from genh2r_plugin.scenes.hand import hand_distance

    spec = make_scene("t0_test", 3)
    mesh = hand_mesh(spec.hand)
    pts = np.random.default_rng(3).uniform(mesh.bounds[0] - 0.02, mesh.bounds[1] + 0.02, (5000, 3))
    exact = hand_distance(spec.hand, pts)
    # the mesh's parts overlap, so only its unsigned distance is reliable: compare outside the hand
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
    )
    ref = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    outside = exact > 0.002
    assert outside.sum() > 1000 and (~outside).sum() > 100
    np.testing.assert_allclose(exact[outside], ref[outside], atol=1.5e-3)  # 8-sided capsules: 0.7 mm in
    grasps = object_grasps(spec.object_id)
    T = spec.hand.T_obj_hand
    gpts = np.concatenate([gripper_points(), closing_region_points()])
    world = np.einsum("nij,pj->npi", grasps[:, :3, :3], gpts) + grasps[:, None, :3, 3]
    brute = grasps[hand_distance(spec.hand, (world - T[:3, 3]) @ T[:3, :3]).min(axis=1) > 0.006]
    np.testing.assert_array_equal(filter_against_hand(grasps, spec.hand), brute)
    assert 0 < len(brute) < len(grasps)


def test_closest_point_distance_and_gradient_match_the_signed_distance():
    spec = make_scene("t0_test", 3)
    rng = np.random.default_rng(0)
    for mesh in (hand_mesh(spec.hand), trimesh.creation.box((0.1, 0.06, 0.04))):
        sdf = SignedDistance(mesh)
        lo, hi = mesh.bounds
        pts = rng.uniform(lo - 0.03, hi + 0.03, (3000, 3))
        d, g = sdf.distance_and_gradient(pts)
        ref = sdf(pts)
        # ray parity itself is unreliable for a few points of the hand (a union of overlapping parts)
        assert np.mean(np.abs(d - ref) < 1e-4) > 0.98
        eps = 1e-4
        fd = np.stack([(sdf(pts + eps * e) - sdf(pts - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
        ok = (np.abs(d - ref) < 1e-4) & (np.abs(d) > 2 * eps)
        cos = np.einsum("ij,ij->i", g[ok], fd[ok]) / np.maximum(np.linalg.norm(fd[ok], axis=1), 1e-9)
        assert np.percentile(cos, 5) > 0.99
        np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("split", ["simple_test", "t0_test"])
def test_every_scene_leaves_the_robot_grasps_clear_of_the_hand(split):
    """A hand that covers every robot grasp makes a scene no robot can solve; scenes never have one."""
    from genh2r_plugin.scenes.hand import MIN_FREE_GRASPS

    for index in range(6):
        spec = make_scene(split, index)
        assert spec.hand.free_grasps >= MIN_FREE_GRASPS
        assert len(scene_grasps(spec.object_id, spec.hand)) == spec.hand.free_grasps


def test_hand_grasps_are_cached_on_disk_and_a_damaged_file_is_solved_again(tmp_path, monkeypatch):
    from genh2r_plugin.scenes.hand import object_hand_grasp

    monkeypatch.setenv("GENH2R_CACHE", str(tmp_path))
    object_hand_grasp.cache_clear()
    first = object_hand_grasp(3, 0)
    (path,) = tmp_path.joinpath("hand_grasps").iterdir()
    object_hand_grasp.cache_clear()
    assert object_hand_grasp(3, 0) == first  # read back exactly
    path.write_text("{not json")
    object_hand_grasp.cache_clear()
    assert object_hand_grasp(3, 0) == first  # solved again, the same
    object_hand_grasp.cache_clear()


def test_the_box_bound_skips_only_queries_whose_answer_it_knows():
    """``SignedDistance.within``: the signed distance wherever it can be at most ``reach``, elsewhere a
    value above ``reach``, so every threshold at or below ``reach`` reads as with every point queried."""
    sdf = SignedDistance(object_mesh(6))
    rng = np.random.default_rng(0)
    lo, hi = sdf.bounds
    points = rng.uniform(lo - 0.05, hi + 0.05, (4000, 3))
    exact, bounded = sdf(points), sdf.within(points, 0.004)
    queried = bounded <= 0.004 + 1e-4
    np.testing.assert_array_equal(bounded[queried], exact[queried])
    assert np.all(bounded[~queried] > 0.004) and np.all(exact[~queried] >= bounded[~queried] - 1e-6)
    assert 0 < queried.mean() < 1  # some points were far from the box, some near it


@pytest.mark.parametrize("oid", [0, 6, 11003])  # a box, a tool, a late family
def test_grasps_and_the_hand_are_those_of_every_point_queried(oid, monkeypatch):
    """The gripper's collision check and the hand's solver query only the points near the object's box;
    their grasps are exactly those of querying every point (what GRASP_VERSION 2 and HAND_GRASP_VERSION 4
    cached before the bound), so the caches stay valid."""
    from genh2r_plugin.scenes.grasps import NUM_SAMPLED, body_points, finger_points, sample_antipodal_grasps
    from genh2r_plugin.scenes.hand import solve_grasp
    from genh2r_plugin.scenes.objects.library import object_rng

    # the check tests the fingers, then the body: together the gripper's points
    np.testing.assert_array_equal(np.concatenate([finger_points(), body_points()]), gripper_points())
    assert np.all(finger_points()[:, 2] >= -0.045) and np.all(body_points()[:, 2] <= -0.065)
    mesh = object_mesh(oid)

    def solve():
        grasps = sample_antipodal_grasps(mesh, object_rng(oid, "gripper-grasps"), num=NUM_SAMPLED)
        free = lambda hand: len(filter_against_hand(grasps, hand))  # noqa: E731
        return grasps, solve_grasp(mesh, object_rng(oid, "hand-grasp-0"), free_grasps=free)

    bounded = solve()
    monkeypatch.setattr(SignedDistance, "within", lambda self, points, reach: self(points))
    every_point = solve()
    np.testing.assert_array_equal(bounded[0], every_point[0])
    assert bounded[1] == every_point[1]

"""The ray-cast and the SAPIEN-rendered wrist cameras see the same thing, with the right labels."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial import cKDTree

from genh2r_plugin.geometry import transform_points
from genh2r_plugin.scenes.hand import hand_mesh
from genh2r_plugin.scenes.objects.library import object_mesh
from genh2r_plugin.scenes.sdf import SignedDistance
from genh2r_plugin.sim.camera import LABEL_HAND, LABEL_OBJECT
from genh2r_plugin.sim.render_check import has_render_device

SCENES = [1, 14]
PUSH = np.array([0, 0, 0.02, 0, 0, 0, 1.0], np.float32)


def _clouds(backend: str):
    env = gym.make("GenH2R-Handover-v0", split="simple_test", camera=backend)
    out = []
    for idx in SCENES:
        env.reset(options={"scene_index": idx})
        for _ in range(12):
            env.step(PUSH)
        u = env.unwrapped
        pts, labels = u.world_point_cloud(0)
        out.append((pts, labels, u.object_world_pose(0), u.hand_world_pose(0), u.scene_specs[0]))
    env.close()
    return out


@pytest.fixture(scope="module")
def raycast_clouds():
    return _clouds("raycast")


@pytest.mark.skipif(
    not has_render_device(), reason="SAPIEN finds no Vulkan render device (run scripts/setup.sh)"
)
@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_raycast_and_sapien_cameras_agree(raycast_clouds):
    for (a, la, *_), (b, lb, *_) in zip(raycast_clouds, _clouds("sapien")):
        assert len(a) > 100 and abs(len(a) - len(b)) < 0.05 * len(a)
        for label in (LABEL_OBJECT, LABEL_HAND):
            pa, pb = a[la == label], b[lb == label]
            assert abs(len(pa) - len(pb)) <= 0.1 * max(len(pa), 1) + 5
        chamfer = (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / 2
        assert chamfer < 0.005


def test_labels_are_right(raycast_clouds):
    for pts, labels, obj_pose, hand_pose, spec in raycast_clouds:
        obj_local = transform_points(np.linalg.inv(obj_pose), pts[labels == LABEL_OBJECT])
        hand_local = transform_points(np.linalg.inv(hand_pose), pts[labels == LABEL_HAND])
        assert len(obj_local) > 50 and len(hand_local) > 20
        assert np.abs(SignedDistance(object_mesh(spec.object_id))(obj_local)).max() < 1e-3
        assert np.abs(SignedDistance(hand_mesh(spec.hand))(hand_local)).max() < 1e-3


def test_point_cloud_is_in_the_end_effector_frame(simple_env):
    obs, _ = simple_env.reset(options={"scene_index": SCENES[0]})
    u = simple_env.unwrapped
    pc = obs["extra"]["pointcloud"][0].numpy()
    world = transform_points(u.tcp_world_pose(0), pc[:, :3])
    obj_pts = world[pc[:, 3] > 0]
    local = transform_points(np.linalg.inv(u.object_world_pose(0)), obj_pts)
    assert np.abs(SignedDistance(object_mesh(u.scene_specs[0].object_id))(local)).max() < 1e-3
    assert np.median(pc[:, 2]) > 0  # the camera looks along the approach axis (+z)

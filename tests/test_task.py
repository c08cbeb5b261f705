"""GenH2R-Handover-v0 in the real SAPIEN scene with CPU physics: each HandoverSim outcome, the reactive
human, the action bounds, and the observation."""

from __future__ import annotations

import numpy as np
import pytest

from genh2r_plugin.demos.scripted import ScriptedHandover, servo_action
from genh2r_plugin.geometry import make_pose, transform_points
from genh2r_plugin.sim.rules import Outcome
from genh2r_plugin.sim.task import CONTROL_DT, MAX_EPISODE_STEPS, STOP_DISTANCE

EASY_SCENE = 4  # simple_test scene 4: a 7 cm box the scripted reference grasps


def _tip_distance(env) -> float:
    u = env.unwrapped
    tcp = u.tcp_world_pose(0)[:3, 3]
    return float(
        np.linalg.norm(transform_points(u.object_world_pose(0), u._object_surface[0]) - tcp, axis=1).min()
    )


def _run_scripted(env, scene: int, until_phase: str | None = None, max_steps: int = MAX_EPISODE_STEPS):
    env.reset(options={"scene_index": scene})
    policy = ScriptedHandover(env)
    info = {}
    for step in range(max_steps):
        _, _, term, trunc, info = env.step(policy.act())
        if until_phase and policy.phase == until_phase:
            return policy, info, step
        if term or trunc:
            break
    return policy, info, step


def test_scripted_grasp_succeeds_on_an_easy_scene(simple_env):
    _, info, step = _run_scripted(simple_env, EASY_SCENE)
    assert int(info["outcome"]) == Outcome.SUCCESS
    assert bool(info["success"]) and not bool(info["fail"])
    assert bool(info["released"])
    t = float(info["outcome_time"])
    assert 0 < t <= (step + 1) * CONTROL_DT + 1e-6
    # the object is in the gripper, at the goal
    u = simple_env.unwrapped
    assert np.linalg.norm(u.tcp_world_pose(0)[:3, 3] - np.array([0.61, -0.20, 1.25])) < 0.15


def test_opening_the_gripper_in_the_air_drops_the_object(simple_env):
    policy, info, _ = _run_scripted(simple_env, EASY_SCENE, until_phase="carry")
    for _ in range(3):  # carry a little, then let go
        simple_env.step(policy.act())
    assert bool(simple_env.unwrapped.evaluate()["released"])
    for _ in range(15):
        _, _, term, _, info = simple_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32))
        if term:
            break
    assert int(info["outcome"]) == Outcome.DROP
    assert bool(info["drop"]) and bool(info["fail"]) and bool(term)


def test_driving_into_the_hand_is_hand_contact(simple_env):
    simple_env.reset(options={"scene_index": EASY_SCENE})
    u = simple_env.unwrapped
    info = {}
    for _ in range(60):
        tcp = u.tcp_world_pose(0)
        target = make_pose(tcp[:3, :3], u.hand_world_pose(0)[:3, 3])
        _, _, term, _, info = simple_env.step(servo_action(tcp, target, 1.0))
        if term:
            break
    assert int(info["outcome"]) == Outcome.HAND_CONTACT
    assert bool(info["hand_contact"]) and bool(info["fail"]) and not bool(info["released"])


def test_doing_nothing_times_out_at_13_s(t0_env):
    t0_env.reset(options={"scene_index": 0})
    info, steps = {}, 0
    while True:
        _, _, term, trunc, info = t0_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32))
        steps += 1
        if term or trunc or steps >= 200:
            break
    assert steps == MAX_EPISODE_STEPS and bool(trunc) and not bool(term)
    assert int(info["outcome"]) == Outcome.TIMEOUT and bool(info["timeout"])
    assert float(info["elapsed_time"]) == pytest.approx(13.0)


def test_reactive_stop_triggers_at_10_cm(simple_env):
    simple_env.reset(options={"scene_index": EASY_SCENE})
    u = simple_env.unwrapped
    stopped_at = None
    for step in range(60):
        was_stopped = bool(u.evaluate()["human_stopped"])
        before = _tip_distance(simple_env)
        tcp = u.tcp_world_pose(0)
        target = make_pose(tcp[:3, :3], u.object_world_pose(0)[:3, 3])
        _, _, _, _, info = simple_env.step(servo_action(tcp, target, 1.0, max_pos=0.02))
        if bool(info["human_stopped"]) and not was_stopped:
            stopped_at = step
            assert before > STOP_DISTANCE - 0.02  # it was not already close at the previous step
            assert _tip_distance(simple_env) <= STOP_DISTANCE + 1e-3
            break
        assert _tip_distance(simple_env) > STOP_DISTANCE - 1e-3  # no stop while still far
    assert stopped_at is not None
    # the person then holds still
    pose = u.object_world_pose(0).copy()
    simple_env.step(np.array([0, 0, -0.02, 0, 0, 0, 1.0], np.float32))
    np.testing.assert_allclose(u.object_world_pose(0), pose, atol=1e-5)


def test_object_and_hand_follow_the_trajectory(t0_env):
    from genh2r_plugin.scenes.trajectories import object_pose_at

    t0_env.reset(options={"scene_index": 3})
    u = t0_env.unwrapped
    for _ in range(5):
        _, _, _, _, info = t0_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32))
    spec = u.scene_specs[0]
    expected = object_pose_at(spec.trajectory, float(info["human_time"]))
    np.testing.assert_allclose(u.object_world_pose(0), expected, atol=1e-4)
    np.testing.assert_allclose(u.hand_world_pose(0), expected @ spec.hand.T_obj_hand, atol=1e-4)
    assert float(info["human_time"]) == pytest.approx(5 * CONTROL_DT)


def test_observation_and_action_space(simple_env):
    obs, info = simple_env.reset(options={"scene_index": EASY_SCENE})
    pc = obs["extra"]["pointcloud"]
    assert tuple(pc.shape) == (1, 1024, 5)
    onehot = pc[0, :, 3:].numpy()
    assert set(np.unique(onehot.sum(axis=1))) <= {0.0, 1.0}
    assert tuple(obs["agent"]["qpos"].shape) == (1, 9)
    for key in ("object_pose", "hand_pose", "future_object_poses"):
        assert key in info
    assert tuple(info["future_object_poses"].shape) == (1, 3, 4, 4)
    space = simple_env.action_space
    np.testing.assert_allclose(space.high[:3], 0.06)
    np.testing.assert_allclose(space.high[3:6], np.pi / 6, rtol=1e-6)


def test_actions_are_bounded(simple_env):
    simple_env.reset(options={"scene_index": EASY_SCENE})
    u = simple_env.unwrapped
    before = u.tcp_world_pose(0)[:3, 3].copy()
    simple_env.step(np.array([0, 0, 1.0, 0, 0, 0, 1.0], np.float32))  # 1 m asked: 6 cm at most
    moved = np.linalg.norm(u.tcp_world_pose(0)[:3, 3] - before)
    assert 0.02 < moved <= 0.065


def test_dense_reward_is_finite_and_normalized(simple_env):
    simple_env.reset(options={"scene_index": EASY_SCENE})
    _, reward, *_ = simple_env.step(np.zeros(7, np.float32))
    assert np.isfinite(float(reward))
    u = simple_env.unwrapped
    info = u.evaluate()
    norm = u.compute_normalized_dense_reward(None, None, info)
    assert -0.2 <= float(norm) <= 1.0


@pytest.mark.parametrize("bad", [np.full(7, np.nan), np.array([0, 0, np.inf, 0, 0, 0, 1.0]), np.zeros(6)])
def test_bad_actions_are_rejected(simple_env, bad):
    simple_env.reset(options={"scene_index": EASY_SCENE})
    with pytest.raises(ValueError, match="action"):
        simple_env.step(bad.astype(np.float32))


def test_bad_options_fail_before_any_work():
    import gymnasium as gym

    with pytest.raises(ValueError, match="unknown split 'x'.*allowed"):
        gym.make("GenH2R-Handover-v0", split="x")
    with pytest.raises(ValueError, match="camera='lidar'.*allowed.*raycast"):
        gym.make("GenH2R-Handover-v0", camera="lidar")
    with pytest.raises(ValueError, match="out of range"):
        gym.make("GenH2R-Handover-v0", split="simple_test", scene_indices=[144])


def test_the_same_scene_and_actions_give_the_same_episode(simple_env):
    rng = np.random.default_rng(3)
    actions = [np.concatenate([rng.uniform(-0.03, 0.03, 6), [1.0]]).astype(np.float32) for _ in range(8)]
    runs = []
    for _ in range(2):
        obs, _ = simple_env.reset(options={"scene_index": EASY_SCENE})
        clouds, qpos = [obs["extra"]["pointcloud"].numpy()], []
        for a in actions:
            obs, *_ = simple_env.step(a)
            clouds.append(obs["extra"]["pointcloud"].numpy())
            qpos.append(obs["agent"]["qpos"].numpy())
        runs.append((np.stack(clouds), np.stack(qpos)))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_the_robot_is_maniskills_panda_with_a_lighter_camera_mesh(tmp_path, monkeypatch):
    """Only the wrist camera's visual mesh differs: same links, joints, inertias and collision shapes."""
    import xml.etree.ElementTree as ET

    import trimesh

    from genh2r_plugin.sim import assets

    monkeypatch.setenv("GENH2R_CACHE", str(tmp_path))
    light = ET.parse(assets.light_panda_urdf()).getroot()
    stock = ET.parse(assets.PANDA_URDF).getroot()

    def strip(root):
        files = [m.attrib.pop("filename") for m in root.iter("mesh")]
        return ET.tostring(root), files

    light_xml, light_files = strip(light)
    stock_xml, stock_files = strip(stock)
    assert light_xml == stock_xml
    changed = [(a, b) for a, b in zip(light_files, stock_files) if a != str(assets.PANDA_URDF.parent / b)]
    assert [b for _, b in changed] == [assets.CAMERA_MESH]
    camera = trimesh.load(changed[0][0], force="mesh")
    assert len(camera.faces) <= assets.CAMERA_MESH_TRIANGLES
    original = trimesh.load(assets.PANDA_URDF.parent / assets.CAMERA_MESH, force="mesh")
    assert np.allclose(camera.bounds, original.bounds, atol=2e-3)  # the same camera, in fewer triangles
    assert (tmp_path / "robot" / "panda_v3_light_4000.srdf").read_text() == assets.PANDA_URDF.with_suffix(
        ".srdf"
    ).read_text()

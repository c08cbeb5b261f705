"""The genh2r policy: shapes, gradients, the ablation flags, the ICP flow, the grasp rule, its processor."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from genh2r_plugin import motion as flow
from genh2r_plugin.constants import EXPERT_GRASP, EXPERT_GRASP_VALID
from genh2r_plugin.demos.planners import PlannerConfig, goal_step
from genh2r_plugin.geometry import MAX_DELTA_ROT, make_pose
from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig
from genh2r_plugin.policies.genh2r.modeling_genh2r import (
    HALF_TURN,
    GenH2RPolicy,
    closing_region_count,
    goal_pose,
    steps_toward_goals,
    symmetric_goal_distance,
)
from genh2r_plugin.policies.genh2r.processor_genh2r import GenH2RPointCloudProcessorStep
from genh2r_plugin.scenes.objects.library import object_mesh

N = 256
FEATURES = {
    "observation.pointcloud": PolicyFeature(FeatureType.STATE, (N, 4)),
    "observation.state": PolicyFeature(FeatureType.STATE, (16,)),
    "observation.environment_state": PolicyFeature(FeatureType.ENV, (14,)),
}
ACTION = {"action": PolicyFeature(FeatureType.ACTION, (7,))}


def _config(**kw) -> GenH2RConfig:
    return GenH2RConfig(input_features=FEATURES, output_features=ACTION, device="cpu", num_points=N, **kw)


def _object_cloud(n: int = N, seed: int = 0) -> torch.Tensor:
    """Surface points of a real procedural object (an asymmetric blob), 30 cm in front of the gripper."""
    pts = object_mesh(7).sample(n, seed=seed) + np.array([0.0, 0.0, 0.3])
    return torch.from_numpy(np.asarray(pts, np.float32))


def _rigid(rotvec, translation) -> torch.Tensor:
    pose = torch.eye(4)
    pose[:3, :3] = flow.axis_angle_to_matrix(torch.tensor(rotvec, dtype=torch.float32))
    pose[:3, 3] = torch.tensor(translation, dtype=torch.float32)
    return pose


def _batch(b: int = 4, frames: int = 4) -> dict:
    g = torch.Generator().manual_seed(0)
    pc = torch.zeros(b, frames, N, 5)
    pc[..., :3] = _object_cloud()[None, None] + 0.01 * torch.randn(b, frames, N, 3, generator=g)
    pc[..., 3] = 1
    state = torch.zeros(b, frames, 16)
    state[..., 9:12] = torch.tensor([0.5, 0.0, 1.0])
    state[..., 12] = 1
    env_state = torch.zeros(b, frames, 14)
    env_state[..., :3] = torch.tensor([0.5, 0.0, 1.3])
    env_state[..., 3] = env_state[..., 10] = 1
    action = torch.zeros(b, 7)
    action[:, :3] = 0.02
    action[:, 6] = 1
    future = torch.zeros(b, 3, 7)
    future[..., 2] = 0.3
    future[..., 3] = 1
    return {
        "observation.pointcloud": pc,
        "observation.state": state,
        "observation.environment_state": env_state,
        "action": action,
        "future_object_poses": future,
        "observation.pointcloud_is_pad": torch.tensor([[True, False, False, False]] * b),
    }


def _still(b: int) -> torch.Tensor:
    """Stored object motions (B, 3, 7) of an object that did not move."""
    motion = torch.zeros(b, 3, 7)
    motion[..., 3] = 1
    return motion


def _single_frame(batch: dict) -> dict:
    return {k: v[:, -1] for k, v in batch.items() if k in ("observation.pointcloud", "observation.state")}


@pytest.mark.parametrize(
    "flags, feature_dim",
    [
        ({}, 5 + 9),
        ({"use_flow": False}, 5),
        ({"use_prediction": False}, 5 + 9),
        ({"use_flow": False, "use_prediction": False}, 5),
        ({"use_flow": False, "frame_stacking": True}, 5 + 4),
        ({"flow_from_dataset": False}, 5 + 9),
        ({"state_input": True}, 5 + 9),
        ({"state_input": True, "flow_from_dataset": False}, 5 + 9),
    ],
    ids=[
        "full",
        "no_flow",
        "no_prediction",
        "neither",
        "frame_stacking",
        "flow_from_past_frames",
        "state_input",
        "state_input_past_frames",
    ],
)
def test_every_ablation_trains_and_acts(flags, feature_dim):
    torch.manual_seed(0)
    cfg = _config(**flags)
    assert cfg.point_feature_dim == feature_dim
    loads_past = cfg.frame_stacking or (cfg.use_flow and not cfg.flow_from_dataset)
    assert (cfg.observation_delta_indices is not None) == loads_past == cfg.uses_history
    policy = GenH2RPolicy(cfg)
    assert (policy.prediction_head is None) == (not cfg.use_prediction)
    batch = _batch()
    if not cfg.uses_history:
        batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in batch.items()}
        batch["past_object_motion"] = _still(len(batch["action"]))
    policy.train()
    loss, logs = policy.forward(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert ("loss_prediction" in logs) == cfg.use_prediction
    loss.backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    policy.reset()
    frame = _single_frame(_batch())
    for _ in range(3):  # history fills up
        action = policy.select_action(frame)
    assert action.shape == (4, 7)
    assert (action[:, :3].abs() <= cfg.max_delta_pos + 1e-6).all()
    assert (action[:, 3:6].abs() <= cfg.max_delta_rot + 1e-6).all()
    assert (action[:, 6] == 1).all()  # nothing in the closing region: the gripper stays open


def test_the_state_input_reads_the_robots_joints_and_pose():
    """``state_input``: the same cloud at two arm configurations gives two actions (the plain network's
    are equal), and the network refuses to run without the state. The state's features are continuous
    where its quaternion flips sign."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import state_features

    torch.manual_seed(0)
    frame = _single_frame(_batch(b=2))
    frame["observation.pointcloud"][1] = frame["observation.pointcloud"][0]  # one cloud
    frame["observation.state"][1, :7] = 0.5  # env 1's joints differ, the TCP pose the same
    tcp = flow.pose_to_matrix(frame["observation.state"][:, -7:])
    pc = frame["observation.pointcloud"]
    motion = torch.eye(4).expand(2, 3, 4, 4)
    for state_input in (False, True):
        policy = GenH2RPolicy(_config(state_input=state_input)).eval()
        delta = policy.network_action(pc, tcp, motion=motion, state=frame["observation.state"])
        assert torch.allclose(delta[0], delta[1]) != state_input
    with pytest.raises(ValueError, match="state_input is set"):
        policy.network_action(pc, tcp, motion=motion)
    flipped = frame["observation.state"].clone()
    flipped[:, -4:] *= -1
    assert torch.allclose(state_features(flipped), state_features(frame["observation.state"]), atol=1e-6)


def test_flags_that_exclude_each_other_are_refused():
    with pytest.raises(ValueError, match="use_flow and policy.frame_stacking"):
        _config(frame_stacking=True)
    with pytest.raises(ValueError, match="observation.pointcloud"):
        GenH2RPolicy(GenH2RConfig(input_features={}, output_features=ACTION, device="cpu"))


def test_icp_recovers_a_known_rigid_motion_between_different_samples():
    motion = _rigid([0.1, -0.15, 0.2], [0.03, -0.02, 0.04])
    src = _object_cloud(1024, seed=1)[None]
    dst = flow.transform(motion, _object_cloud(1024, seed=2))[None]  # other points of the same surface
    mask = torch.ones(1, 1024, dtype=torch.bool)
    est = flow.icp(src, mask, dst, mask, iterations=30)[0]
    angle = torch.arccos((((est[:3, :3].T @ motion[:3, :3]).trace() - 1) / 2).clamp(-1, 1))
    assert float(angle) < np.deg2rad(2)
    assert float((flow.transform(est, src[0]) - flow.transform(motion, src[0])).norm(dim=-1).max()) < 0.004
    # too few object points in either cloud: no motion is claimed
    few = torch.zeros_like(mask)
    few[:, :5] = True
    assert torch.allclose(flow.icp(src, few, dst, mask), torch.eye(4))


def test_flow_gives_each_point_its_past_position_in_the_current_frame():
    """The object moved by ``motion`` (world) while the gripper moved too; each current point's past
    coordinates must land on where that surface point was, expressed in the current EE frame."""
    motion = _rigid([0.0, 0.1, -0.1], [0.02, 0.01, -0.03])
    tcp_past, tcp_now = _rigid([0, 0, 0], [0.5, 0, 1.0]), _rigid([0.05, 0, 0], [0.52, 0.01, 1.02])
    obj_past_world = flow.transform(tcp_past, _object_cloud(512, seed=4))
    obj_now_world = flow.transform(motion, obj_past_world)
    now_ego = flow.transform(torch.linalg.inv(tcp_now), obj_now_world)[None]
    past_ego = flow.transform(torch.linalg.inv(tcp_past), obj_past_world)[None, None]
    mask = torch.ones(1, 512, dtype=torch.bool)
    est = flow.object_motion(now_ego, mask, tcp_now[None], past_ego, mask[:, None], tcp_past[None, None])
    back = flow.coordinates_in_past(now_ego, tcp_now[None], est)[0]
    truth = flow.transform(torch.linalg.inv(tcp_now), obj_past_world)
    assert float((back - truth).norm(dim=-1).max()) < 1e-3


def test_grasp_rule_closes_then_retreats_and_carries():
    cfg = _config()
    policy = GenH2RPolicy(cfg)
    frame = _single_frame(_batch(b=2))
    pc = frame["observation.pointcloud"].clone()
    pc[1, :60, :3] = torch.tensor([0.0, 0.0, -0.02])  # 60 object points between the finger pads of env 1
    frame["observation.pointcloud"] = pc
    steps = [policy.select_action(frame) for _ in range(cfg.close_steps + cfg.retreat_steps + 1)]
    assert all(a[0, 6] == 1 for a in steps)  # env 0 keeps reaching with an open gripper
    assert all(a[1, 6] == -1 for a in steps)  # env 1 closes and keeps the gripper closed
    assert all(torch.allclose(a[1, :6], torch.zeros(6)) for a in steps[: cfg.close_steps])
    assert torch.allclose(steps[cfg.close_steps][1, :3], torch.tensor([0, 0, -cfg.carry_step]))
    # then toward the goal (the TCP sits at (0.5, 0, 1.0), the goal at (0.61, -0.2, 1.25))
    carry = steps[-1][1, :3]
    assert float(carry.norm()) == pytest.approx(cfg.carry_step, abs=1e-5)
    assert float(carry @ torch.tensor([0.11, -0.2, 0.25])) > 0
    policy.reset()
    assert policy.select_action(_single_frame(_batch(b=2)))[1, 6] == 1  # reset forgets the grasp


@pytest.mark.parametrize("still", [True, False])
def test_the_stillness_gated_region_closes_only_a_policy_that_has_stopped(still):
    """Object points 2 mm ahead of the fingertips: outside a deep closing region (z < -5 mm), inside the
    stillness-gated one. The rule closes there only when the commanded step is under still_translation."""
    cfg = _config(closing_region_z=(-0.045, -0.005), still_region_z=(-0.045, 0.01), still_translation=0.005)
    policy = GenH2RPolicy(cfg)
    step = torch.tensor([[0.0, 0.0, 0.002 if still else 0.02, 0.0, 0.0, 0.0]])
    policy.network_action = lambda *args, **kwargs: step
    frame = _single_frame(_batch(b=1))
    frame["observation.pointcloud"][0, :60, :3] = torch.tensor([0.0, 0.0, 0.002])
    first = policy.select_action(frame)
    assert first[0, 6] == (-1 if still else 1)
    if not still:
        torch.testing.assert_close(first[0, :6], step[0])  # it keeps moving in with an open gripper
    unset = GenH2RPolicy(_config(closing_region_z=(-0.045, -0.005)))
    unset.network_action = lambda *args, **kwargs: torch.zeros(1, 6)
    assert unset.select_action(frame)[0, 6] == 1  # without the gated region: stopped or not, no close


def test_the_closing_regions_are_checked():
    with pytest.raises(ValueError, match="still_region_z must be"):
        _config(still_region_z=(0.01, -0.045))
    with pytest.raises(ValueError, match="still_translation must be in"):
        _config(still_translation=0.0)


def test_the_carry_goes_around_the_hand_the_policy_last_saw():
    cfg = _config()
    policy = GenH2RPolicy(cfg)
    frame = _single_frame(_batch(b=2))
    pc = frame["observation.pointcloud"].clone()
    pc[:, :60, :3] = torch.tensor([0.0, 0.0, -0.02])  # both grasp at once
    way = np.array([0.11, -0.2, 0.25]) / np.linalg.norm([0.11, -0.2, 0.25])  # TCP (identity) -> goal
    side = np.cross(way, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    pc[1, 60:90, :3] = torch.tensor(0.15 * way + 0.05 * side, dtype=torch.float32)  # env 1 sees a hand there
    pc[1, 60:90, 3], pc[1, 60:90, 4] = 0, 1
    frame["observation.pointcloud"] = pc
    steps = [policy.select_action(frame) for _ in range(cfg.close_steps + cfg.retreat_steps + 1)]
    carry_plain, carry_around = steps[-1][0, :3].numpy(), steps[-1][1, :3].numpy()
    assert carry_plain @ way == pytest.approx(cfg.carry_step, abs=1e-5)  # no hand seen: to the goal
    np.testing.assert_allclose(carry_around, -cfg.carry_step * side, atol=1e-5)  # away from the hand


def test_an_env_gets_the_same_actions_in_a_batch_as_alone():
    """lerobot-eval's --eval.batch_size must not change an episode: in a batch the CPU kernels change the
    network's output in its last bits and the closed loop grows that, so each env's action, flow included,
    is computed as if it were alone: bit for bit."""
    torch.manual_seed(0)
    batched = GenH2RPolicy(_config()).eval()
    alone = [GenH2RPolicy(_config()).eval() for _ in range(2)]
    for policy in alone:
        policy.load_state_dict(batched.state_dict())
    motion = _rigid([0.02, -0.03, 0.01], [0.01, 0.005, -0.01])
    clouds = [_object_cloud(seed=0), _object_cloud(seed=1) + torch.tensor([0.03, 0.0, 0.05])]
    state = torch.zeros(2, 16)
    state[:, 9:12] = torch.tensor([0.5, 0.0, 1.0])
    state[:, 12] = 1
    for _ in range(4):  # past frames accumulate in the tracker: its ICP runs from the second step on
        pc = torch.zeros(2, N, 5)
        pc[..., :3] = torch.stack(clouds)
        pc[..., 3] = 1
        actions = batched.select_action({"observation.pointcloud": pc, "observation.state": state})
        for i, policy in enumerate(alone):
            own = policy.select_action(
                {"observation.pointcloud": pc[i : i + 1], "observation.state": state[i : i + 1]}
            )
            assert torch.equal(actions[i], own[0])
        clouds = [flow.transform(motion, c) for c in clouds]


def test_occluded_object_keeps_the_last_cloud_that_saw_it():
    policy = GenH2RPolicy(_config())
    frame = _single_frame(_batch(b=1))
    policy.select_action(frame)
    blind = {k: v.clone() for k, v in frame.items()}
    blind["observation.pointcloud"][..., 3] = 0  # nothing of the object visible now
    blind["observation.state"][..., 9] += 0.01  # and the gripper moved 1 cm along world x
    seen = policy._tracker.see(
        blind["observation.pointcloud"], flow.pose_to_matrix(blind["observation.state"][..., -7:])
    )
    assert int((seen[..., 3] > 0).sum()) == N
    shift = (seen[0, :, :3] - frame["observation.pointcloud"][0, :, :3]).mean(0)
    assert torch.allclose(shift, torch.tensor([-0.01, 0, 0]), atol=1e-5)


def test_chained_motion_matches_direct_icp():
    tracker = flow.ObjectMotionTracker()
    tcp = _rigid([0, 0, 0], [0.5, 0, 1.0])[None]
    base = _object_cloud(512, seed=5)
    step = _rigid([0.02, 0.03, 0], [0.01, 0, 0.005])
    clouds, pose = [], torch.eye(4)
    for _ in range(4):
        pc = torch.zeros(1, 512, 5)
        pc[0, :, :3] = flow.transform(pose, base)
        pc[..., 3] = 1
        clouds.append(pc)
        pose = step @ pose
    for pc in clouds[:3]:
        tracker.update(pc, tcp)
    chained = tracker.update(clouds[3], tcp)[0]  # oldest first: 3, 2, 1 steps of motion
    world = tcp[0] @ step @ torch.linalg.inv(tcp[0])  # the step was applied in the (fixed) gripper frame
    for k, expected in enumerate([world @ world @ world, world @ world, world]):
        assert torch.allclose(chained[k], expected, atol=2e-3)


def test_a_preprocessor_rebuilt_from_a_checkpoint_keeps_the_training_targets(tmp_path, monkeypatch):
    """lerobot-train --resume / --policy.path rebuild the preprocessor with LeRobot's stock converter: it
    keeps the columns the losses read and gives the same loss as the policy's own pipeline; a LeRobot
    whose converter cannot be told to keep them stops training with that cause."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.processor import converters

    from genh2r_plugin.policies.genh2r.processor_genh2r import (
        TRAINING_TARGETS,
        make_genh2r_pre_post_processors,
    )

    cfg = _config()
    pre, post = make_genh2r_pre_post_processors(cfg)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    rebuilt, _ = make_pre_post_processors(cfg, pretrained_path=str(tmp_path))
    raw = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    raw["past_object_motion"] = _still(len(raw["action"]))
    policy = GenH2RPolicy(cfg).eval()  # eval: BatchNorm and dropout give both passes the same numbers
    with torch.no_grad():
        loss, _ = policy.forward(pre(dict(raw)))
        rebuilt_loss, _ = policy.forward(rebuilt(dict(raw)))
    assert torch.isfinite(loss) and torch.equal(loss, rebuilt_loss)
    stock = tuple(k for k in converters._COMPLEMENTARY_KEYS if k not in TRAINING_TARGETS)
    monkeypatch.setattr(converters, "_COMPLEMENTARY_KEYS", stock)
    with pytest.raises(ValueError, match="preprocessor dropped them.*does not support this LeRobot"):
        policy.forward(rebuilt(dict(raw)))


def test_training_on_stored_motions_needs_them_and_the_settings_they_were_made_with():
    policy = GenH2RPolicy(_config())
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    with pytest.raises(ValueError, match="past_object_motion.*flow_from_dataset=false"):
        policy.forward(batch)
    with pytest.raises(ValueError, match="history=3.*flow_from_dataset=false"):
        _config(history=5)
    with pytest.raises(ValueError, match="flow_from_dataset=false"):
        _config(icp_iterations=20)
    assert _config(history=5, flow_from_dataset=False).observation_delta_indices == [-5, -4, -3, -2, -1, 0]


def test_stored_motions_move_the_flow_features():
    """A stored motion reaches the network: each point's past coordinates are moved back by it."""
    policy = GenH2RPolicy(_config())
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch(b=2).items()}
    moved = _still(2)
    moved[1, :, 0] = 0.05  # the second sample's object moved 5 cm along world x since each past frame
    batch["past_object_motion"] = moved
    captured = {}
    policy.encoder.register_forward_pre_hook(lambda m, args: captured.update(features=args[1]))
    policy.eval()
    policy.forward(batch)
    f = captured["features"]
    xyz = batch["observation.pointcloud"][..., :3]
    assert torch.allclose(f[0, :, 5:8], xyz[0], atol=1e-6)  # still: the past position is the current one
    shift = (f[1, :, 5:8] - xyz[1]).mean(0)  # the tcp is the identity rotation here: world = ego axes
    assert torch.allclose(shift, torch.tensor([-0.05, 0, 0]), atol=1e-5)


def test_processor_turns_stored_millimetres_into_metres_and_one_hot():
    stored = torch.tensor([[[100, -20, 300, 1], [0, 0, 0, 0], [5, 6, 7, 2]]], dtype=torch.int64)
    out = GenH2RPointCloudProcessorStep().observation({"observation.pointcloud": stored})[
        "observation.pointcloud"
    ]
    assert out.dtype == torch.float32 and out.shape == (1, 3, 5)
    assert torch.allclose(out[0, 0], torch.tensor([0.1, -0.02, 0.3, 1, 0]))
    assert torch.allclose(out[0, 2, 3:], torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match="4 channels"):
        GenH2RPointCloudProcessorStep().observation({"observation.pointcloud": torch.zeros(1, 3, 6)})


def test_training_reuses_the_flow_of_frames_it_has_seen():
    torch.manual_seed(0)
    policy = GenH2RPolicy(_config(flow_from_dataset=False))
    batch = {**_batch(), "index": torch.arange(4)}
    policy.train()
    first, _ = policy.forward(batch)
    assert sorted(policy._motion_cache) == [0, 1, 2, 3]
    cached = dict(policy._motion_cache)
    again, _ = policy.forward(batch)
    assert all(policy._motion_cache[k] is cached[k] for k in cached)  # not recomputed
    direct = {k: v for k, v in batch.items() if k != "index"}
    fresh, _ = policy.forward(direct)  # without an index: computed now
    assert torch.allclose(again, fresh, atol=1e-6)


def test_the_policy_and_the_experts_carry_to_the_task_goal():
    """The goal is written out where the policy cannot import the simulator; they must agree."""
    from genh2r_plugin.post_grasp import PostGrasp
    from genh2r_plugin.sim.rules import GOAL_CENTER

    assert np.allclose(GenH2RConfig().goal_position, GOAL_CENTER)
    assert np.allclose(PostGrasp().goal, GOAL_CENTER)


@pytest.mark.parametrize("scene", [1, 2])  # where the landmark expert (versions 5 and 6) succeeds
def test_grasp_rule_fires_where_the_landmark_expert_closes(scene):
    """On a real expert episode's clouds (TCP frame) the rule first fires at the frame the expert closes
    at, or at most 2 frames (a few cm of approach) before it: not while the object is still ahead."""
    from genh2r_plugin.demos.generate import run_episode

    record = run_episode("simple_test", scene, "landmark", "raycast", 1024)
    assert record.outcome == "success"
    cfg = GenH2RConfig(input_features=FEATURES, output_features=ACTION, device="cpu")
    to_network = GenH2RPointCloudProcessorStep()
    key = to_network.key
    clouds = torch.cat(
        [
            to_network.observation({key: torch.from_numpy(f["observation.pointcloud"])})[key]
            for f in record.frames
        ]
    )
    fires = (closing_region_count(clouds, cfg) >= cfg.grasp_min_points).numpy()
    close = next(i for i, f in enumerate(record.frames) if f["action"][6] < 0)
    first = int(np.argmax(fires)) if fires.any() else None
    assert first is not None and close - 2 <= first <= close, (first, close)


@pytest.mark.slow
def test_the_policy_grasp_rule_takes_the_object_on_the_expert_approach(tmp_path):
    """genh2r-diagnose grasp-rule: the policy's own select_action, driven by the expert's motion, closes by
    its rule and hands the object over (scene 1 of simple_test, where the expert succeeds; on scene 0 the
    expert of versions 5 and 6 drops the object)."""
    import subprocess
    import sys

    out = tmp_path / "rule.json"
    diagnose = [sys.executable, "-m", "genh2r_plugin.diagnostics.cli", "grasp-rule"]
    proc = subprocess.run([*diagnose, "--scenes", "2", "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(out.read_text())
    episodes = report["episodes"]
    expert, ruled = episodes["expert alone"][1], episodes["expert + policy's grasp rule"][1]
    assert expert["outcome"] == "success" and expert["rule_fired_at"] is None
    assert ruled["outcome"] == "success" and ruled["rule_fired_at"] is not None


needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device (scripts/gpu_check.sh)")


@needs_cuda
def test_the_policy_trains_and_acts_on_cuda_as_on_the_cpu():
    """--policy.device=cuda: the same loss, gradients and actions as on the CPU (to float rounding), and
    under bf16 autocast (lerobot-train --policy.use_amp=true) a loss within 2 % of fp32's."""
    torch.manual_seed(0)
    cpu = GenH2RPolicy(_config()).train()
    gpu_config = _config()
    gpu_config.device = "cuda"
    gpu = GenH2RPolicy(gpu_config).to("cuda").train()
    gpu.load_state_dict(cpu.state_dict())
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    batch["past_object_motion"] = _still(len(batch["action"]))
    loss, _ = cpu.forward(batch)
    loss.backward()
    loss_gpu, _ = gpu.forward({k: v.cuda() for k, v in batch.items()})
    loss_gpu.backward()
    assert abs(float(loss_gpu) - float(loss)) <= 1e-4 * max(1.0, abs(float(loss)))
    for (name, p), q in zip(cpu.named_parameters(), gpu.parameters(), strict=True):
        torch.testing.assert_close(q.grad.cpu(), p.grad, rtol=1e-3, atol=1e-5, msg=name)
    with torch.autocast("cuda", dtype=torch.bfloat16):
        loss_amp, _ = gpu.forward({k: v.cuda() for k, v in batch.items()})
    assert abs(float(loss_amp) - float(loss_gpu)) <= 0.02 * abs(float(loss_gpu))
    cpu.eval(), gpu.eval()
    cpu.reset(), gpu.reset()
    for _ in range(3):
        frame = _single_frame(_batch())
        actions = cpu.select_action(frame)
        actions_gpu = gpu.select_action({k: v.cuda() for k, v in frame.items()})
        torch.testing.assert_close(actions_gpu.cpu(), actions, rtol=0, atol=1e-4)


def test_still_labels_can_be_left_out_of_the_loss():
    """--policy.skip_still_labels=true: a frame whose label neither moves nor closes (the expert waiting)
    adds nothing to the loss; the others count as before."""
    torch.manual_seed(0)
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    batch["past_object_motion"] = _still(len(batch["action"]))
    still = batch["action"].clone()
    still[:2, :6] = 0  # two waiting frames
    plain, skipping = GenH2RPolicy(_config()).eval(), GenH2RPolicy(_config(skip_still_labels=True)).eval()
    skipping.load_state_dict(plain.state_dict())
    with torch.no_grad():
        moving_only = {k: v[2:] for k, v in batch.items()}
        expected = plain.forward(moving_only)[0]
        got = skipping.forward({**batch, "action": still})[0]
        counted = plain.forward({**batch, "action": still})[0]
    torch.testing.assert_close(got, expected)
    assert not torch.allclose(counted, expected)


def test_frames_near_the_object_weigh_more_in_the_action_loss():
    """--policy.near_object_weight=w: the action loss is the mean of the frames' losses weighted w where the
    nearest object point is within near_object_distance of the TCP and 1 elsewhere; w=1 is the plain mean;
    bad values are refused."""
    torch.manual_seed(0)
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    batch["past_object_motion"] = _still(len(batch["action"]))
    batch["observation.pointcloud"][:2, :, 2] -= 0.25  # frames 0-1: the object 5 cm from the TCP
    batch["action"][:2, :3] = -0.03  # ... and labels unlike the others'
    plain, weighted = GenH2RPolicy(_config()).eval(), GenH2RPolicy(_config(near_object_weight=3.0)).eval()
    weighted.load_state_dict(plain.state_dict())
    with torch.no_grad():
        each = torch.tensor(
            [plain.forward({k: v[i : i + 1] for k, v in batch.items()})[1]["loss_action"] for i in range(4)]
        )
        got = weighted.forward(batch)[1]["loss_action"]
        mean = plain.forward(batch)[1]["loss_action"]
    w = torch.tensor([3.0, 3.0, 1.0, 1.0])
    assert got == pytest.approx(float((w * each).sum() / w.sum()), rel=1e-5)
    assert mean == pytest.approx(float(each.mean()), rel=1e-5)
    assert got != pytest.approx(mean, rel=1e-3)
    with pytest.raises(ValueError, match="near_object_weight and policy.near_object_distance must be > 0"):
        _config(near_object_weight=0.0)


def test_the_training_logs_say_how_far_the_network_and_the_labels_turn():
    """``turn_deg``, ``label_turn_deg``, ``turn_error_deg``: the frames' turns in degrees, weighted as the
    action loss weighs them; a network that answers the labels exactly has no turn error."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import turn_logs

    torch.manual_seed(0)
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    batch["past_object_motion"] = _still(len(batch["action"]))
    batch["action"][:, 3:6] = torch.tensor([0.0, 0.12, 0.0])  # labels that turn 6.9 degrees
    with torch.no_grad():
        _, logs = GenH2RPolicy(_config(use_prediction=False)).eval().forward(batch)
    assert logs["label_turn_deg"] == pytest.approx(np.degrees(0.12), rel=1e-4)
    assert 0 <= logs["turn_deg"] < 30 and logs["turn_error_deg"] > 0
    labelled = flow.delta_to_matrix(batch["action"][:, :6])
    exact = turn_logs(labelled, labelled, torch.mean)
    assert exact["turn_error_deg"] == pytest.approx(0.0, abs=0.1)
    assert exact["turn_deg"] == pytest.approx(exact["label_turn_deg"], rel=1e-6)


def test_the_translation_gain_scales_only_the_networks_translation_within_its_bound():
    """--policy.translation_gain multiplies the network's translation at run time (clamped to the
    controller's bound), leaves its rotation as it is, and is checked."""
    torch.manual_seed(0)
    plain, doubled = GenH2RPolicy(_config()).eval(), GenH2RPolicy(_config(translation_gain=2.0)).eval()
    doubled.load_state_dict(plain.state_dict())
    frame = _single_frame(_batch())
    plain.reset(), doubled.reset()
    a, b = plain.select_action(frame), doubled.select_action(frame)
    bound = plain.config.max_delta_pos
    torch.testing.assert_close(b[:, :3], (2 * a[:, :3]).clamp(-bound, bound))
    torch.testing.assert_close(b[:, 3:], a[:, 3:])
    with pytest.raises(ValueError, match=r"translation_gain must be in \(0, 4\]"):
        _config(translation_gain=0.0)


def _moved_pair(seed: int, n: int = 1024) -> tuple[torch.Tensor, ...]:
    """Two partial views (masks) of one object, the second moved rigidly: a tracker step's input."""
    g = torch.Generator().manual_seed(seed)
    src = _object_cloud(n, seed=seed) + torch.tensor([0.5, 0.0, 1.0])
    motion = _rigid(
        (0.05 * torch.randn(3, generator=g)).tolist(), (0.02 * torch.randn(3, generator=g)).tolist()
    )
    dst = flow.transform(motion, _object_cloud(n, seed=seed + 100) + torch.tensor([0.5, 0.0, 1.0]))
    src_mask, dst_mask = torch.rand(n, generator=g) < 0.3, torch.rand(n, generator=g) < 0.3
    return src[None], src_mask[None], dst[None], dst_mask[None]


def test_icp_on_one_pair_in_numpy_is_the_batched_torch_icp():
    """The policy's step runs one cloud pair through NumPy (a k-d tree for the nearest targets); batches
    and CUDA run torch. Both compute in float64, so they agree to rounding, and float32 clouds give the
    float64 result (in float32 the rounding moved the result by up to 1.5 cm on real wrist clouds)."""
    settings = flow.IcpSettings(**flow.ICP_SETTINGS, tolerance=1e-6)
    for seed in range(8):
        src, sm, dst, dm = _moved_pair(seed)
        one = flow.icp(src, sm, dst, dm)
        batched = flow.icp(
            torch.cat([src, src]), torch.cat([sm, sm]), torch.cat([dst, dst]), torch.cat([dm, dm])
        )
        reference = flow._icp_torch(src.double(), sm, dst.double(), dm, None, settings)
        assert one.dtype == torch.float32
        assert torch.allclose(one.double(), reference, atol=1e-6)
        assert torch.equal(batched[:1], batched[1:]) and torch.allclose(batched[:1], one, atol=1e-6)
        assert torch.allclose(flow.icp(src.double(), sm, dst.double(), dm), reference, atol=1e-12)
        init = reference[0].float()
        assert torch.allclose(
            flow.icp(src, sm, dst, dm, init=init).double(),
            flow._icp_torch(src.double(), sm, dst.double(), dm, init.double(), settings),
            atol=1e-6,
        )


def test_the_policys_numpy_steps_give_the_torch_actions(monkeypatch):
    """select_action with its one-cloud NumPy paths (ICP, farthest-point sampling) against the same
    steps forced through torch: the same actions to 1e-5 over a moving episode. BatchNorm holds these
    frames' statistics, so the actions depend on both (the wrong centres move them by ~0.1)."""
    from genh2r_plugin.policies.genh2r import pointnet2

    torch.manual_seed(0)
    policy = GenH2RPolicy(_config())
    frames = []
    for k in range(6):
        pc = torch.zeros(1, N, 5)  # the network's layout: metres, one-hot (object, hand)
        pc[0, :, :3] = flow.transform(_rigid([0, 0.05 * k, 0], [0.01 * k, 0, -0.01 * k]), _object_cloud())
        pc[0, :, 3] = 1
        state = torch.zeros(1, 16)
        state[0, 9:12] = torch.tensor([0.5, 0.0, 1.0])
        state[0, 12] = 1
        frames.append({"observation.pointcloud": pc, "observation.state": state})
    norms = [m for m in policy.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    for m in norms:
        m.momentum = 1.0
    policy.train()
    clouds = torch.cat([f["observation.pointcloud"] for f in frames])
    tcp = flow.pose_to_matrix(torch.cat([f["observation.state"] for f in frames])[:, -7:])
    with torch.no_grad():
        policy._outputs(clouds, tcp, None, None, torch.eye(4).expand(len(frames), 3, 4, 4))

    def actions() -> torch.Tensor:
        policy.reset()
        return torch.cat([policy.select_action(f) for f in frames])

    fast = actions()
    assert fast[:, :6].abs().max() > 0.05  # the network's own actions, not the grasp rule's

    monkeypatch.setattr(flow, "_icp_one_numpy", flow._icp_torch)
    monkeypatch.setattr(pointnet2, "_farthest_point_sample_one_numpy", pointnet2._farthest_point_sample_torch)
    assert torch.allclose(fast, actions(), atol=1e-5)


def test_the_hypotheses_loss_moves_the_nearest_and_scores_it():
    """The winner (the hypothesis nearest the label) takes 1 - relax of the action loss, the others share
    relax; the scores' loss is the cross entropy against the winner."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import hypotheses_loss

    distances = torch.tensor([[0.1, 0.02, 0.3], [0.05, 0.2, 0.01]])
    scores = torch.tensor([[0.0, 2.0, 0.0], [1.0, 0.0, 0.0]])
    parts = hypotheses_loss(distances, scores, relax=0.1)
    assert parts.winner.tolist() == [1, 2]
    torch.testing.assert_close(parts.action, torch.tensor([0.9 * 0.02 + 0.1 * 0.2, 0.9 * 0.01 + 0.1 * 0.125]))
    torch.testing.assert_close(
        parts.score, torch.nn.functional.cross_entropy(scores, parts.winner, reduction="none")
    )
    one = hypotheses_loss(distances[:, :1], scores[:, :1], relax=0.1)
    torch.testing.assert_close(one.action, distances[:, 0])


def _stored_motion_outputs(policy: GenH2RPolicy, batch: dict):
    """The network's outputs on a batch of single frames with stored object motions."""
    return policy._outputs(
        batch["observation.pointcloud"],
        flow.pose_to_matrix(batch["observation.state"][:, -7:]),
        None,
        None,
        flow.pose_to_matrix(batch["past_object_motion"]),
    )


def _two_way_batch() -> dict:
    """Four frames, each twice: labelled 3 cm along +x, then along -x (labels no frame can tell apart)."""
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    batch = {k: torch.cat([v, v]) for k, v in batch.items()}
    batch["past_object_motion"] = _still(8)
    batch["action"][:, :6] = 0
    batch["action"][:4, 0], batch["action"][4:, 0] = 0.03, -0.03
    return batch


def test_action_hypotheses_keep_both_ways_where_one_action_cannot():
    """Labels that point two ways from the same frames: with two hypotheses each way gets one, at the
    label's full step, and the executed (best-scored) action is one of them; one action cannot fit both.
    The policy saves and loads with its hypotheses; the count is checked."""
    batch = _two_way_batch()
    fitted = {}
    for k in (1, 2):
        torch.manual_seed(0)
        policy = GenH2RPolicy(_config(use_prediction=False, action_hypotheses=k)).train()
        optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
        for _ in range(60):
            loss, logs = policy.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        fitted[k] = (policy, logs)
    assert fitted[2][1]["loss_action"] < 0.3 * fitted[1][1]["loss_action"]
    policy = fitted[2][0]
    with torch.no_grad():
        hypotheses = _stored_motion_outputs(policy, batch).hypotheses
    x = hypotheses.actions[..., 0]  # (8, 2)
    assert (x.amax(-1) > 0.025).all() and (x.amin(-1) < -0.025).all()
    assert hypotheses.chosen()[:, 0].abs().min() > 0.025
    logs = fitted[2][1]
    assert logs["loss_action_best"] <= logs["loss_action_chosen"] and 0 <= logs["hypothesis_accuracy"] <= 1
    with pytest.raises(ValueError, match="action_hypotheses must be in"):
        _config(action_hypotheses=0)


def test_a_policy_with_hypotheses_saves_and_loads(tmp_path):
    torch.manual_seed(0)
    policy = GenH2RPolicy(_config(action_hypotheses=3)).eval()
    policy.save_pretrained(tmp_path)
    loaded = GenH2RPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.action_hypotheses == 3
    frame = _single_frame(_batch())
    torch.testing.assert_close(loaded.select_action(frame), policy.select_action(frame))


def test_nearest_last_keeps_to_the_way_the_policy_went():
    """hypothesis_choice "nearest_last": the hypothesis nearest the last executed action, whatever the
    scores say; "score" (and the first step, with no last action) the best-scored one."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import ActionHypotheses, choose_hypothesis

    actions = torch.zeros(2, 2, 6)
    actions[:, 0, 0], actions[:, 1, 0] = 0.03, -0.03
    hypotheses = ActionHypotheses(actions, torch.tensor([[2.0, 0.0], [2.0, 0.0]]))
    last = torch.zeros(2, 6)
    last[0, 0], last[1, 0] = 0.02, -0.02
    assert choose_hypothesis(hypotheses, last, "nearest_last")[:, 0].tolist() == pytest.approx([0.03, -0.03])
    assert choose_hypothesis(hypotheses, last, "score")[:, 0].tolist() == pytest.approx([0.03, 0.03])
    assert choose_hypothesis(hypotheses, None, "nearest_last")[:, 0].tolist() == pytest.approx([0.03, 0.03])
    with pytest.raises(ValueError, match="hypothesis_choice must be one of"):
        _config(hypothesis_choice="mean")
    policy = GenH2RPolicy(_config(action_hypotheses=2, hypothesis_choice="nearest_last")).eval()
    frame = _single_frame(_batch())
    first = policy.select_action(frame)
    assert policy._last_network_action is not None
    policy.reset()
    torch.testing.assert_close(policy.select_action(frame), first)


# ---------------------------------------------------------------- the goal head (--policy.goal_head)


def test_goal_step_inserts_inside_the_corridor_and_reaches_for_the_standoff_outside():
    planner = PlannerConfig()
    ahead = make_pose(translation=[0.0, 0.0, 0.05])  # 5 cm straight ahead: inside the grasp's corridor
    inserting = goal_step(np.eye(4), ahead, planner)
    np.testing.assert_allclose(inserting[:3], [0, 0, 0.03], atol=1e-6)  # INSERT_STEP into the grasp
    far = make_pose(translation=[0.3, 0.0, 0.4])
    reaching = goal_step(np.eye(4), far, planner)
    standoff = np.array([0.3, 0.0, 0.4 - planner.standoff])
    np.testing.assert_allclose(reaching[:3], 0.03 * standoff / np.linalg.norm(standoff), atol=1e-6)
    assert reaching[6] > 0  # gripper open


def test_the_goal_pose_is_a_rigid_transform_and_its_loss_ignores_the_half_turn():
    raw = torch.randn(5, 9, generator=torch.Generator().manual_seed(0))
    pose = goal_pose(raw)
    rot = pose[:, :3, :3]
    torch.testing.assert_close(rot @ rot.transpose(1, 2), torch.eye(3).expand(5, 3, 3), atol=1e-5, rtol=0)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(5), atol=1e-5)
    torch.testing.assert_close(pose[:, :3, 3], raw[:, :3] * 0.1)
    points = torch.tensor([[0.0, 0.04, 0.0], [0.0, -0.04, 0.0], [0.0, 0.0, -0.1]])
    turned = pose @ HALF_TURN
    zero = symmetric_goal_distance(pose, turned, points)
    torch.testing.assert_close(zero, torch.zeros(5), atol=1e-6, rtol=0)
    # and the step toward a goal is the same from the goal and from its half turn
    torch.testing.assert_close(steps_toward_goals(pose), steps_toward_goals(turned), atol=1e-6, rtol=0)


def test_a_goal_from_the_object_starts_at_its_points_centroid():
    """goal_from_object: the head's translation is an offset from the centroid of the object points (the
    TCP where none is seen), so a zero offset is that centroid."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import object_centroid

    pc = torch.zeros(2, 4, 5)
    pc[0, :, :3] = torch.tensor([[0.1, 0.0, 0.3], [0.3, 0.0, 0.3], [9.0, 9.0, 9.0], [0.2, 0.3, 0.3]])
    pc[0, [0, 1, 3], 3] = 1  # object points; the third is the hand's
    pc[0, 2, 4] = 1
    centroid = object_centroid(pc)
    torch.testing.assert_close(centroid, torch.tensor([[0.2, 0.1, 0.3], [0.0, 0.0, 0.0]]))
    raw = torch.zeros(2, 9)
    raw[:, 3], raw[:, 7] = 1.0, 1.0
    torch.testing.assert_close(goal_pose(raw, centroid)[:, :3, 3], centroid)
    policy = GenH2RPolicy(_config(use_prediction=False, goal_head=True, goal_from_object=True)).eval()
    assert policy.config.goal_from_object


def _goal_batch() -> dict:
    """Single frames whose label heads for a grasp 30 cm ahead and 10 cm to the side (x)."""
    batch = {k: (v[:, -1] if k.startswith("observation.") else v) for k, v in _batch().items()}
    batch["past_object_motion"] = _still(len(batch["action"]))
    grasp = torch.tensor([0.1, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])
    batch[EXPERT_GRASP] = grasp.expand(len(batch["action"]), 7).clone()
    batch[EXPERT_GRASP_VALID] = torch.ones(len(batch["action"]), 1)
    return batch


def test_the_goal_head_learns_the_aimed_grasp_and_the_policy_steps_toward_it(tmp_path):
    """Training lowers the goal loss; with act_toward_goal the executed action is the label's step toward
    the predicted goal (logged as the open-loop error), it survives save and load, and training without
    the goal columns says how to make them."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import object_centroid

    batch = _goal_batch()
    torch.manual_seed(0)
    policy = GenH2RPolicy(_config(use_prediction=False, goal_head=True, act_toward_goal=True)).train()
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    first = None
    for _ in range(80):
        loss, logs = policy.forward(batch)
        first = logs["loss_goal"] if first is None else first
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert logs["loss_goal"] < 0.2 * first and logs["goal_translation_mm"] < 20
    assert logs["loss_action_chosen"] == logs["loss_action_goal_step"]
    # beside it, the reference: how far the object points' centroid alone lies from the grasp
    centroid = object_centroid(batch["observation.pointcloud"])
    expected = 1000 * (centroid - batch[EXPERT_GRASP][:, :3]).norm(dim=-1).mean()
    assert logs["goal_centroid_mm"] == pytest.approx(float(expected), rel=1e-5)
    policy.eval()
    frame = _single_frame(_batch())
    action = policy.select_action(frame)
    goal = _stored_motion_outputs(policy, batch).goal
    torch.testing.assert_close(action[:, :6], steps_toward_goals(goal), atol=1e-5, rtol=0)
    policy.save_pretrained(tmp_path)
    loaded = GenH2RPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.goal_head and loaded.config.act_toward_goal
    loaded.reset()
    torch.testing.assert_close(loaded.select_action(frame), action)
    del batch[EXPERT_GRASP]
    with pytest.raises(ValueError, match="--goal-labels"):
        policy.train().forward(batch)
    _, scored = policy.eval().forward(batch)  # evaluation on frames without goals: the step's error only
    assert "loss_goal" not in scored and "loss_action_goal_step" in scored


def test_the_goal_options_are_checked():
    with pytest.raises(ValueError, match="act_toward_goal steps toward the goal head"):
        _config(act_toward_goal=True)
    with pytest.raises(ValueError, match="goal_target must be one of"):
        _config(goal_head=True, goal_target="future")
    batch = _goal_batch()  # it records the aim only: a "now" head asks for the column it learns
    with pytest.raises(ValueError, match=r"expert_grasp_now.*--goal-labels"):
        GenH2RPolicy(_config(use_prediction=False, goal_head=True, goal_target="now")).train().forward(batch)
    with pytest.raises(ValueError, match="goal_weight must be >= 0"):
        _config(goal_head=True, goal_weight=-1.0)


def _first_actions(pc: torch.Tensor, field: str, values: tuple) -> dict:
    """The first select_action of one frame's cloud by the same initialised policy at each value of a
    run-time ``field``."""
    frame = {
        "observation.pointcloud": pc,
        "observation.state": _single_frame(_batch(b=1))["observation.state"],
    }
    actions = {}
    for value in values:
        torch.manual_seed(0)
        policy = GenH2RPolicy(_config(use_flow=False, use_prediction=False, **{field: value}))
        actions[value] = policy.eval().select_action(frame)[0]
    return actions


def test_the_hand_shield_backs_away_from_the_hand_points_a_step_would_reach():
    """hand_shield: a step that would bring a finger within the clearance of the hand points the frame
    shows becomes a back-away from the nearest hand point; a step that stays clear, or a frame with too
    few hand points, is kept; the policy applies it before the grasp rule only when it is switched on."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import MIN_HAND_POINTS, hand_shield

    pc = torch.zeros(3, 64, 5)
    pc[..., 2] = 0.5  # object points 50 cm ahead
    pc[..., 3] = 1
    hand = torch.zeros(MIN_HAND_POINTS, 3)
    hand[:, 1], hand[:, 2] = 0.04, 0.04 + 0.001 * torch.arange(MIN_HAND_POINTS)  # 4 cm ahead of a fingertip
    for i in (0, 1):
        pc[i, :MIN_HAND_POINTS, :3], pc[i, :MIN_HAND_POINTS, 3:] = hand, torch.tensor([0.0, 1.0])
    pc[2, : MIN_HAND_POINTS - 1, :3], pc[2, : MIN_HAND_POINTS - 1, 3:] = hand[1:], torch.tensor([0.0, 1.0])
    forward = torch.tensor([0.0, 0.0, 0.03, 0.0, 0.0, 0.0])
    sideways = torch.tensor([-0.03, 0.0, 0.0, 0.0, 0.0, 0.0])
    delta = torch.stack([forward, sideways, forward])
    shielded = hand_shield(delta, pc, clearance=0.025, back_away=0.03)
    # frame 0: 3 cm forward leaves the fingertip 1 cm from the hand: backed away along -z, no turn
    torch.testing.assert_close(shielded[0], torch.tensor([0.0, 0.0, -0.03, 0.0, 0.0, 0.0]))
    torch.testing.assert_close(shielded[1:], delta[1:])  # clear of the hand; too few hand points
    assert torch.equal(hand_shield(delta, pc, clearance=0.005, back_away=0.03), delta)
    # slide: a step in and to the side keeps its sideways part; one straight at the hand keeps nothing
    diagonal = torch.tensor([[0.02, 0.0, 0.03, 0.0, 0.0, 0.0]])
    slid = hand_shield(torch.cat([diagonal, forward[None]]), pc[:2].clone(), 0.025, 0.03, slide=True)
    torch.testing.assert_close(slid, torch.tensor([[0.02, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 6]))

    actions = _first_actions(pc[:1], "hand_shield_clearance", (0.0, 0.1))
    own, backed = actions[0.0], actions[0.1]
    assert backed[3:6].abs().max() == 0 and float(backed[:3].norm()) == pytest.approx(0.03)
    assert own[3:6].abs().max() > 0 and backed[6] == own[6] > 0  # the network's own step; still open
    with pytest.raises(ValueError, match=r"hand_shield_clearance must be in \[0, 0.1\]"):
        _config(hand_shield_clearance=-0.01)
    with pytest.raises(ValueError, match="hand_shield_back_away must be in"):
        _config(hand_shield_back_away=0.0)


def test_the_shield_roll_turns_the_fingers_away_from_the_hand_before_backing_away(monkeypatch):
    """hand_shield with ``roll``: a step that would bring a fingertip to the hand is first tried turned about
    the approach axis, the smallest turn that clears kept with the step's translation; where no turn clears
    (the hand on the approach axis) it backs away as without it; the policy passes the field on."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import (
        MIN_HAND_POINTS,
        SHIELD_ROLL_LEVELS,
        hand_shield,
        roll_candidates,
    )

    forward = torch.tensor([0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    turns = [float(c[5]) for c in roll_candidates(forward, 0.3)]
    assert turns == pytest.approx([0.1, -0.1, 0.2, -0.2, 0.3, -0.3])
    assert len(turns) == 2 * SHIELD_ROLL_LEVELS
    big = roll_candidates(torch.tensor([0.0, 0.0, 0.02, 0.0, 0.0, 0.5]), 0.5)  # 0.5 + 0.5 rad: capped
    assert float(big[-2][3:].norm()) == pytest.approx(MAX_DELTA_ROT)

    pc = torch.zeros(2, 64, 5)
    pc[..., 2], pc[..., 3] = 0.5, 1  # object points 50 cm ahead
    beside_tip = torch.zeros(MIN_HAND_POINTS, 3)  # in front of the +y fingertip, 2.8 cm ahead
    beside_tip[:, 1], beside_tip[:, 2] = 0.04 + 0.001 * torch.arange(MIN_HAND_POINTS), 0.028
    on_axis = torch.zeros(MIN_HAND_POINTS, 3)  # straight ahead of the TCP, where a turn moves nothing
    on_axis[:, 2] = 0.028 + 0.001 * torch.arange(MIN_HAND_POINTS)
    for i, hand in enumerate((beside_tip, on_axis)):
        pc[i, :MIN_HAND_POINTS, :3], pc[i, :MIN_HAND_POINTS, 3:] = hand, torch.tensor([0.0, 1.0])
    delta = forward.expand(2, 6).clone()
    rolled = hand_shield(delta, pc, clearance=0.015, back_away=0.03, roll=0.6)
    plain = hand_shield(delta, pc, clearance=0.015, back_away=0.03)
    assert plain[0, 2] < 0  # without the roll it backs away
    torch.testing.assert_close(rolled[0, :3], forward[:3])  # the translation kept, the fingers turned
    assert abs(float(rolled[0, 5])) == pytest.approx(0.4)  # 0.2 rad does not clear the hand, 0.4 does
    torch.testing.assert_close(rolled[1], plain[1])  # no turn clears a hand on the axis: backed away
    wide = hand_shield(delta, pc, clearance=0.015, back_away=0.03, roll=0.6, roll_clearance=0.05)
    torch.testing.assert_close(wide, plain)  # no turn keeps 5 cm: backed away as without the roll
    from genh2r_plugin.policies.genh2r import modeling_genh2r

    passed = []  # select_action hands the config's roll to the shield
    monkeypatch.setattr(modeling_genh2r, "hand_shield", lambda delta, *args: passed.append(args[4:]) or delta)
    frame = {
        "observation.pointcloud": pc[:1],
        "observation.state": _single_frame(_batch(b=1))["observation.state"],
    }
    for roll in (0.0, 0.5):
        cfg = _config(
            use_flow=False, use_prediction=False, hand_shield_clearance=0.015, hand_shield_roll=roll
        )
        GenH2RPolicy(cfg).eval().select_action(frame)
    assert passed == [(0.0, 0.0), (0.5, 0.0)]  # (roll, roll clearance)
    with pytest.raises(
        ValueError, match=r"hand_shield_roll must be in \[0, policy.max_delta_rot = 0.523599\]"
    ):
        _config(hand_shield_roll=0.6)
    with pytest.raises(ValueError, match=r"hand_shield_roll_clearance must be in \[0, 0.1\] m"):
        _config(hand_shield_roll_clearance=0.2)


def test_centring_moves_the_sideways_step_toward_the_object_in_front_of_the_pads():
    """centre_on_object: with enough object points in front of the pads the step's x and y move the gain's
    share of the way toward their centroid (z and the turn kept, the length bounded); too few points, or
    points beyond the range, leave the step; the policy applies it only when it is switched on."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import MIN_CENTRE_POINTS, centre_on_object

    cfg = _config(centre_object_gain=0.5)
    pc = torch.zeros(3, 64, 5)
    pc[..., 2] = 0.5  # far points: outside the range
    pc[..., 3] = 1
    n = MIN_CENTRE_POINTS
    pc[0, :n, :3] = torch.tensor([0.01, 0.03, 0.02])  # 2 cm ahead, 3 cm off toward +y
    pc[1, : n - 1, :3] = torch.tensor([0.01, 0.03, 0.02])  # too few
    pc[2, :n, :3] = torch.tensor([0.01, 0.03, 0.2])  # beyond centre_object_ahead
    delta = torch.tensor([[0.0, 0.0, 0.02, 0.01, 0.0, 0.0]]).repeat(3, 1)
    centred = centre_on_object(delta, pc, cfg)
    torch.testing.assert_close(centred[0], torch.tensor([0.005, 0.015, 0.02, 0.01, 0.0, 0.0]))
    torch.testing.assert_close(centred[1:], delta[1:])
    far = centre_on_object(
        delta[:1], pc[:1] * torch.tensor([1.0, 4.0, 1.0, 1.0, 1.0]), _config(centre_object_gain=1.0)
    )
    torch.testing.assert_close(far, delta[:1])  # 12 cm to the side: not in front of the pads
    long = centre_on_object(
        torch.tensor([[0.0, 0.0, 0.06, 0, 0, 0]]), pc[:1], _config(centre_object_gain=1.0)
    )
    assert float(long[0, :3].norm()) == pytest.approx(cfg.max_delta_pos)

    actions = _first_actions(pc[:1], "centre_object_gain", (0.0, 1.0))
    torch.testing.assert_close(actions[1.0][:2], torch.tensor([0.01, 0.03]))  # all the way to the centroid
    torch.testing.assert_close(actions[1.0][2:], actions[0.0][2:])
    with pytest.raises(ValueError, match=r"centre_object_gain must be in \[0, 1\]"):
        _config(centre_object_gain=1.5)


def test_centring_clear_of_the_hand_leaves_out_the_object_points_beside_it():
    """centre_hand_clearance: object points within it of a hand point the frame shows are not centred on
    (the gripper centres on the part of the object clear of the hand); with too few hand points, or off,
    every object point in front of the pads counts."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import (
        MIN_CENTRE_POINTS,
        MIN_HAND_POINTS,
        centre_on_object,
    )

    n = MIN_CENTRE_POINTS
    pc = torch.zeros(2, 64, 5)
    pc[..., 2], pc[..., 3] = 0.5, 1  # far object points: outside the range
    pc[:, :n, :3] = torch.tensor([0.01, -0.03, 0.02])  # clear of the hand
    pc[:, n : 2 * n, :3] = torch.tensor([0.01, 0.03, 0.02])  # 1 cm from it
    hand = slice(2 * n, 2 * n + MIN_HAND_POINTS)
    pc[0, hand, :3], pc[0, hand, 3:] = torch.tensor([0.01, 0.04, 0.02]), torch.tensor([0.0, 1.0])
    pc[1, hand.start + 1 : hand.stop, :3] = torch.tensor([0.01, 0.04, 0.02])
    pc[1, hand.start + 1 : hand.stop, 3:] = torch.tensor([0.0, 1.0])  # one hand point too few
    delta = torch.tensor([[0.0, 0.0, 0.02, 0.0, 0.0, 0.0]]).repeat(2, 1)
    clear = centre_on_object(delta, pc, _config(centre_object_gain=1.0, centre_hand_clearance=0.02))
    torch.testing.assert_close(clear[0, :2], torch.tensor([0.01, -0.03]))  # the hand-clear points only
    torch.testing.assert_close(clear[1, :2], torch.tensor([0.01, 0.0]))  # all of them
    every = centre_on_object(delta, pc, _config(centre_object_gain=1.0))
    torch.testing.assert_close(every[:, :2], torch.tensor([[0.01, 0.0], [0.01, 0.0]]))
    with pytest.raises(ValueError, match=r"centre_hand_clearance must be in \[0, 0.1\]"):
        _config(centre_hand_clearance=0.2)


def test_the_slow_approach_cuts_the_step_where_the_object_lies_in_front_of_the_pads():
    """slow_near_object: with enough object points in front of the pads a step's translation is cut to
    near_object_step (its direction and the turn kept); a short step, too few points, or points beyond the
    range leave it; the policy applies it only when it is switched on."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import MIN_CENTRE_POINTS, slow_near_object

    n = MIN_CENTRE_POINTS
    pc = torch.zeros(3, 64, 5)
    pc[..., 2], pc[..., 3] = 0.5, 1  # far object points: outside the range
    pc[0, :n, :3] = torch.tensor([0.0, 0.01, 0.03])  # 3 cm ahead
    pc[1, : n - 1, :3] = torch.tensor([0.0, 0.01, 0.03])  # too few
    pc[2, :n, :3] = torch.tensor([0.0, 0.01, 0.2])  # beyond centre_object_ahead
    delta = torch.tensor([[0.0, 0.018, 0.024, 0.1, 0.0, 0.0]]).repeat(3, 1)  # 3 cm
    slow = slow_near_object(delta, pc, _config(near_object_step=0.01))
    torch.testing.assert_close(slow[0], torch.tensor([0.0, 0.006, 0.008, 0.1, 0.0, 0.0]))
    torch.testing.assert_close(slow[1:], delta[1:])
    torch.testing.assert_close(slow_near_object(delta, pc, _config(near_object_step=0.05)), delta)

    actions = _first_actions(pc[:1], "near_object_step", (0.0, 0.002))
    assert float(actions[0.0][:3].norm()) > 0.002
    assert float(actions[0.002][:3].norm()) == pytest.approx(0.002)
    torch.testing.assert_close(actions[0.002][3:], actions[0.0][3:])
    with pytest.raises(ValueError, match=r"near_object_step must be in \[0, 0.06\]"):
        _config(near_object_step=0.1)


def test_the_close_push_moves_the_first_close_step_in_to_the_depth_asked():
    """close_push: the object points between the pads 6 mm behind the fingertips and a depth of 15 mm asked
    -> 9 mm forward along the approach axis; halved where the pushed fingertip would come within the
    shield's clearance of the hand, none with too few object points; select_action adds it to the first
    close step only (the gripper closing), and only when it is switched on."""
    from genh2r_plugin.policies.genh2r.modeling_genh2r import MIN_CENTRE_POINTS, MIN_HAND_POINTS, close_push

    n = MIN_CENTRE_POINTS
    pc = torch.zeros(3, 64, 5)
    pc[..., 2], pc[..., 3] = 0.5, 1  # far object points: outside the pads
    between = torch.zeros(n, 3)
    between[:, 1], between[:, 2] = torch.linspace(-0.02, 0.02, n), -0.006
    pc[:, :n, :3] = between
    pc[2, 1:n, 2] = 0.5  # one point between the pads: too few
    hand = slice(n, n + MIN_HAND_POINTS)  # env 1: a hand 2 cm ahead of the +y fingertip
    pc[1, hand, :3], pc[1, hand, 3:] = torch.tensor([0.0, 0.04, 0.02]), torch.tensor([0.0, 1.0])
    cfg = _config(close_push_depth=0.015, hand_shield_clearance=0.015)
    torch.testing.assert_close(close_push(pc, cfg), torch.tensor([0.009, 0.0045, 0.0]))
    unshielded = close_push(pc, _config(close_push_depth=0.015))
    torch.testing.assert_close(unshielded[:2], torch.tensor([0.009, 0.009]))  # no shield, no hand check

    pc[0, : 6 * n, :3] = between.repeat(6, 1)  # enough points for the grasp rule (grasp_min_points 50)
    frame = {
        "observation.pointcloud": pc[:1],
        "observation.state": _single_frame(_batch(b=1))["observation.state"],
    }
    for depth, first_z in ((0.0, 0.0), (0.015, 0.009)):
        policy = GenH2RPolicy(_config(use_flow=False, use_prediction=False, close_push_depth=depth)).eval()
        steps = [policy.select_action(frame)[0] for _ in range(2)]
        assert steps[0][6] == steps[1][6] == -1  # the grasp rule fired: closing
        assert float(steps[0][2]) == pytest.approx(first_z)
        torch.testing.assert_close(steps[1][:6], torch.zeros(6))  # the rest of the close in place
    with pytest.raises(ValueError, match=r"close_push_depth must be in \[0, 0.045\] m"):
        _config(close_push_depth=0.05)

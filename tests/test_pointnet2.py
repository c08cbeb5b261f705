"""The PointNet++ encoder computes each distinct ball-query pair once: the same network as the padded
formulation (the CUDA op's), outputs, gradients and BatchNorm statistics alike."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig
from genh2r_plugin.policies.genh2r.pointnet2 import (
    NearField,
    PointNet2Encoder,
    ball_groups,
    ball_query,
    farthest_point_sample,
)
from genh2r_plugin.scenes.objects.library import object_mesh

CFG = GenH2RConfig()


def _clouds(b: int, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Wrist-like clouds: 1024 surface points of procedural objects (dense balls, whose padding repeats
    members), a few stray points far away (balls of one point), and random per-point features."""
    rng = np.random.default_rng(0)
    clouds = []
    for i in range(b):
        pts = np.asarray(object_mesh(i % 5).sample(1000, seed=i)) + rng.normal(0, 0.05, 3)
        stray = rng.uniform(-0.5, 0.5, (24, 3))
        clouds.append(np.concatenate([pts, stray])[rng.permutation(1024)])
    xyz = torch.from_numpy(np.stack(clouds)).to(dtype)
    features = torch.from_numpy(rng.normal(size=(b, 1024, CFG.point_feature_dim))).to(dtype)
    return xyz, features


def _encoders(dtype) -> tuple[PointNet2Encoder, PointNet2Encoder]:
    torch.manual_seed(0)
    packed = PointNet2Encoder(CFG.point_feature_dim, CFG.sa1, CFG.sa2, CFG.sa3_mlp).to(dtype)
    return packed, copy.deepcopy(packed)


def test_ball_groups_are_the_padded_groups_without_the_padding():
    xyz, _ = _clouds(3)
    centres = xyz[:, :32]
    for radius, samples in ((0.02, 64), (0.04, 128), (1e-9, 16)):
        padded = ball_query(xyz, centres, radius, samples)
        groups = ball_groups(xyz, centres, radius, samples)
        k = padded.shape[-1]
        assert groups.slots == padded.numel() and float(groups.weight.sum()) == padded.numel()
        start = 0
        for g, length in enumerate(groups.lengths.tolist()):
            b, s = divmod(g, centres.shape[1])
            members = (groups.point[start : start + length] - b * xyz.shape[1]).tolist()
            counts = groups.weight[start : start + length].tolist()
            row = padded[b, s].tolist()
            assert members == sorted(set(row)) and [row.count(m) for m in members] == counts
            assert len(row) == k
            start += length


def test_the_packed_network_is_the_padded_one_in_float64():
    packed, padded = _encoders(torch.float64)
    xyz, features = _clouds(6, torch.float64)
    for _ in range(2):  # two training steps: the running statistics as well
        out_packed, out_padded = packed(xyz, features), padded(xyz, features, padded=True)
        torch.testing.assert_close(out_packed, out_padded, rtol=0, atol=1e-10)
        out_packed.square().mean().backward()
        out_padded.square().mean().backward()
    for (name, a), b in zip(packed.named_parameters(), padded.parameters(), strict=True):
        torch.testing.assert_close(a.grad, b.grad, rtol=0, atol=1e-10, msg=name)
    for (name, a), b in zip(packed.named_buffers(), padded.buffers(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10, msg=name)
    packed.eval(), padded.eval()
    with torch.no_grad():
        out_packed, out_padded = packed(xyz, features), padded(xyz, features, padded=True)
    torch.testing.assert_close(out_packed, out_padded, rtol=0, atol=1e-10)


def test_the_packed_loss_matches_the_padded_one_in_float32():
    packed, padded = _encoders(torch.float32)
    xyz, features = _clouds(8)
    with torch.no_grad():  # training mode: BatchNorm on the batch's statistics
        loss = packed(xyz, features).square().mean().item()
        reference = padded(xyz, features, padded=True).square().mean().item()
    assert abs(loss - reference) <= 1e-5 * max(1.0, abs(reference))


def test_checkpoints_of_the_convolution_layout_load():
    """Checkpoints saved when the shared MLPs were 1x1 convolutions hold (out, in, 1, 1) weights."""
    packed, _ = _encoders(torch.float32)
    old = {
        k: (v[..., None, None] if k.endswith("weight") and v.dim() == 2 and "sa" in k else v)
        for k, v in packed.state_dict().items()
    }
    fresh = PointNet2Encoder(CFG.point_feature_dim, CFG.sa1, CFG.sa2, CFG.sa3_mlp)
    fresh.load_state_dict(old)
    for key, value in packed.state_dict().items():
        assert torch.equal(fresh.state_dict()[key], value), key


def test_a_ball_with_no_point_groups_point_zero():
    """The padded query's guard: a centre with nothing in its ball groups point 0, K times."""
    xyz, _ = _clouds(1)
    far = torch.full((1, 1, 3), 10.0)
    groups = ball_groups(xyz, far, 1e-9, 16)
    assert groups.lengths.tolist() == [1] and groups.point.tolist() == [0] and groups.weight.tolist() == [16]
    assert ball_query(xyz, far, 1e-9, 16).tolist() == [[[0] * 16]]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device (scripts/gpu_check.sh)")
def test_the_packed_network_is_the_padded_one_on_cuda():
    packed, padded = _encoders(torch.float32)
    packed, padded = packed.cuda(), padded.cuda()
    xyz, features = (t.cuda() for t in _clouds(8))
    with torch.no_grad():
        loss = packed(xyz, features).square().mean().item()
        reference = padded(xyz, features, padded=True).square().mean().item()
    assert abs(loss - reference) <= 1e-5 * max(1.0, abs(reference))


@pytest.mark.parametrize("near_centres", [0, 16])
def test_training_keeps_each_frames_centres_and_gives_the_same_loss(near_centres):
    """SA1's farthest-point sample depends on a frame's points alone: training samples it once per
    dataset frame (by LeRobot's ``index``) and the loss is the one it computes afresh (with the near
    field's sampling too)."""
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    torch.manual_seed(0)
    policy = GenH2RPolicy(handover_config(sa1_near_centres=near_centres)).train()
    xyz, _ = _clouds(4)
    pc = torch.cat([xyz, torch.ones(4, 1024, 1), torch.zeros(4, 1024, 1)], -1)
    state = torch.zeros(4, 16)
    state[:, 12] = 1
    env_state = torch.zeros(4, 14)
    env_state[:, 3] = env_state[:, 10] = 1
    motion = torch.zeros(4, 3, 7)
    motion[..., 3] = 1
    future = torch.zeros(4, 3, 7)
    future[..., 3] = 1
    batch = {
        "observation.pointcloud": pc,
        "observation.state": state,
        "observation.environment_state": env_state,
        "action": torch.tensor([[0.01, 0.0, 0.02, 0.0, 0.0, 0.0, 1.0]]).expand(4, -1),
        "future_object_poses": future,
        "past_object_motion": motion,
    }
    reference = copy.deepcopy(policy)
    with torch.no_grad():
        afresh = reference.forward(dict(batch))[0]  # no index: sampled in the encoder
        first = policy.forward({**batch, "index": torch.arange(10, 14)})[0]
        kept = policy.forward({**batch, "index": torch.arange(10, 14)})[0]
    assert sorted(policy._centre_cache) == [10, 11, 12, 13]
    assert torch.equal(first, afresh) and abs(kept.item() - afresh.item()) < 1e-6


def test_one_clouds_numpy_farthest_point_sample_is_the_batched_one():
    """The policy's step samples one cloud in NumPy: the same picks as the batched torch loop, on clouds
    with ties too (the stored clouds are in whole millimetres)."""
    g = torch.Generator().manual_seed(0)
    for k in range(40):
        xyz = torch.rand(1, 1024, 3, generator=g) * 0.2 - 0.1
        if k % 2:
            xyz = torch.round(xyz * 1000) / 1000
        one = farthest_point_sample(xyz, 32)
        assert torch.equal(one, farthest_point_sample(xyz.expand(2, -1, -1), 32)[:1])


def _near_and_far_cloud(near_points: int, seed: int = 0) -> torch.Tensor:
    """(1, 1024, 3): ``near_points`` points within 8 cm of the TCP (the origin), the rest 15-40 cm away."""
    g = torch.Generator().manual_seed(seed)
    direction = torch.nn.functional.normalize(torch.randn(1024, 3, generator=g), dim=-1)
    far = 0.15 + 0.25 * torch.rand(1024, 1, generator=g)
    near = 0.08 * torch.rand(1024, 1, generator=g)
    radius = torch.where(torch.arange(1024)[:, None] < near_points, near, far)
    return (direction * radius)[torch.randperm(1024, generator=g)][None]


@pytest.mark.parametrize("near_points", [0, 5, 300])
def test_near_field_centres_come_first_from_the_points_near_the_tcp(near_points):
    """SA1's near field: the first centres are the points within the radius (all of them where fewer lie
    there), farthest-point sampled from the nearest; then the sampling goes on over the whole cloud, with
    no centre twice. NumPy's one-cloud path picks the same."""
    xyz = _near_and_far_cloud(near_points)
    near = NearField(16, 0.1)
    picks = farthest_point_sample(xyz.expand(2, -1, -1), 32, near)[0]
    assert torch.equal(farthest_point_sample(xyz, 32, near)[0], picks)
    assert len(set(picks.tolist())) == 32
    inside = xyz[0].norm(dim=-1) <= 0.1
    first = min(near_points, 16)
    assert inside[picks[:first]].all() and not inside[picks[first:16]].any()
    if near_points:
        assert picks[0] == xyz[0].norm(dim=-1).argmin()  # from the point nearest the TCP
    else:  # nothing near: the plain sampling, from point 0
        assert torch.equal(picks, farthest_point_sample(xyz, 32)[0])
    plain = farthest_point_sample(xyz, 32)[0]
    assert inside[plain].sum() < inside[picks].sum() or near_points == 0


def test_near_field_centres_are_checked():
    with pytest.raises(ValueError, match=r"sa1_near_centres must be in \[0, 32\]"):
        GenH2RConfig(sa1_near_centres=33)
    with pytest.raises(ValueError, match="sa1_near_radius must be > 0"):
        GenH2RConfig(sa1_near_radius=0.0)


def test_normalized_coordinates_are_the_plain_network_with_rescaled_first_layers():
    """``normalize_xyz`` changes the units the first layers read (ball offsets in radii, coordinates in
    ``XYZ_UNIT``s), not the function class: the plain policy with those layers' coordinate weights
    rescaled gives the normalized one's actions, packed and padded alike."""
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy, feature_scale
    from genh2r_plugin.policies.genh2r.pointnet2 import XYZ_UNIT

    torch.manual_seed(0)
    plain = GenH2RPolicy(handover_config()).double()
    normalized = GenH2RPolicy(handover_config(normalize_xyz=True)).double()
    cfg = normalized.config
    scale = feature_scale(cfg)
    assert scale[:3].tolist() == [1 / XYZ_UNIT] * 3 and scale[3:5].tolist() == [1, 1]
    assert torch.all(scale[5:] == 1 / XYZ_UNIT) and torch.all(feature_scale(plain.config) == 1)
    weights = {k: v.clone() for k, v in plain.state_dict().items()}
    sa1 = weights["encoder.sa1.mlp.0.weight"]
    sa1[:, :3] *= cfg.sa1[1]  # offsets: the plain layer's weight per metre is this one's per radius
    sa1[:, 3:] *= scale.double().reciprocal()
    weights["encoder.sa2.mlp.0.weight"][:, :3] *= cfg.sa2[1]
    weights["encoder.sa3.mlp.0.weight"][:, :3] *= XYZ_UNIT
    normalized.load_state_dict(weights)
    plain.eval(), normalized.eval()
    xyz, _ = _clouds(2, torch.float64)
    pc = torch.cat([xyz, (torch.rand(2, 1024, 2) > 0.5).double()], -1)
    tcp = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    motion = torch.eye(4, dtype=torch.float64).repeat(2, cfg.history, 1, 1)
    motion[..., :3, 3] = torch.tensor([0.01, -0.02, 0.005], dtype=torch.float64)
    with torch.no_grad():
        a = plain._outputs(pc, tcp, None, None, motion).hypotheses.chosen()
        b = normalized._outputs(pc, tcp, None, None, motion).hypotheses.chosen()
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
        features = torch.cat([pc, torch.zeros(2, 1024, 3 * cfg.history, dtype=torch.float64)], -1) * scale
        packed = normalized.encoder(xyz, features.double())
        padded = normalized.encoder(xyz, features.double(), padded=True)
        torch.testing.assert_close(packed, padded, rtol=0, atol=1e-10)

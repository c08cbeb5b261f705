"""PointNet++ set abstraction in plain torch (no CUDA-only ops), as GenH2R's / GA-DDPG's backbone.

Farthest point sampling picks the centres, a ball query groups up to ``samples`` neighbours within
``radius`` (padding with the first neighbour found, as the CUDA op does), a shared MLP (pointwise
linear layers with BatchNorm) runs on the local coordinates and features, and a max pool gives each
centre's feature.

The padding only repeats a member, so the set abstraction computes each distinct (centre, point) pair
once: the shared MLP runs on the packed pairs, BatchNorm weighs each pair by how often the padded group
holds it, and the max pool reduces each group's pairs. On wrist clouds about 60 % of SA1's and 18 % of
SA2's padded slots are distinct, so this is the padded network's arithmetic (the same outputs,
gradients and running statistics, to float rounding) at about half its training time
(``scripts/bench_policy.py``'s ``padded groups`` rows). The first layer is linear
in (point - centre, features), so it is computed once per point and shifted per centre. Where every
point is a centre (SA2: 32 of 32), the sampling's order is skipped: nothing downstream depends on it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn


class NearField(NamedTuple):
    """Where SA1 draws its first centres: ``centres`` of them by farthest-point sampling among the points
    within ``radius`` (m) of the TCP, the cloud frame's origin, before the rest over the whole cloud. With
    32 centres of 2 cm balls over a cloud that spans half a metre, the object between the fingers otherwise
    gets a handful of them (docs/results_dagger.md, section 13)."""

    centres: int = 0
    radius: float = 0.1


NO_NEAR_FIELD = NearField()

# With ``normalize_xyz``: coordinates enter the first layers in units of this length (metres) and each ball's
# offsets in units of its radius, instead of metres: the same functions (a rescaling of those layers'
# weights), but Adam's per-weight steps then move a 2 cm offset's weight as fast as a label channel's.
XYZ_UNIT = 0.1


def farthest_point_sample(xyz: Tensor, num: int, near: NearField = NO_NEAR_FIELD) -> Tensor:
    """(B, N, 3) -> (B, num) indices, starting from point 0 (deterministic). With ``near.centres`` the first
    picks come from the points within ``near.radius`` of the origin, starting from the nearest one; where
    fewer lie there, the sampling goes on over the whole cloud. One cloud on the CPU (the policy's step)
    goes through NumPy: the same arithmetic, without torch's ~7 op dispatches a pick."""
    if xyz.device.type == "cpu" and len(xyz) == 1 and not xyz.requires_grad:
        return _farthest_point_sample_one_numpy(xyz, num, near)
    return _farthest_point_sample_torch(xyz, num, near)


def _farthest_point_sample_torch(xyz: Tensor, num: int, near: NearField = NO_NEAR_FIELD) -> Tensor:
    """``farthest_point_sample`` batched in torch (CPU or CUDA)."""
    b, n, _ = xyz.shape
    idx = torch.zeros(b, num, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    last = torch.zeros(b, dtype=torch.long, device=xyz.device)
    rows = torch.arange(b, device=xyz.device)
    if near.centres:
        r2 = xyz.square().sum(-1)
        inside = r2 <= near.radius * near.radius
        last = torch.where(inside.any(-1), r2.argmin(-1), last)
    for i in range(num):
        idx[:, i] = last
        d = ((xyz - xyz[rows, last][:, None]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        if i + 1 < near.centres:  # the next pick from the near field, while an unpicked point lies there
            masked = dist.masked_fill(~inside, -1.0)
            best = masked.argmax(-1)
            last = torch.where(masked[rows, best] > 0, best, dist.argmax(-1))
        else:
            last = dist.argmax(-1)
    return idx


def _farthest_point_sample_one_numpy(xyz: Tensor, num: int, near: NearField = NO_NEAR_FIELD) -> Tensor:
    """``farthest_point_sample`` of one (1, N, 3) cloud in NumPy: (1, num) indices, the same picks."""
    x, y, z = np.ascontiguousarray(xyz[0].numpy().T)  # rows: a reduction over a 3-long last axis costs ~20 us
    idx = np.zeros(num, dtype=np.int64)
    dist = np.full(xyz.shape[1], np.inf, dtype=x.dtype)
    last = 0
    if near.centres:
        r2 = x * x + y * y + z * z
        inside = r2 <= np.asarray(near.radius * near.radius, dtype=x.dtype)
        if inside.any():
            last = int(r2.argmin())
    for i in range(num):
        idx[i] = last
        dx, dy, dz = x - x[last], y - y[last], z - z[last]
        np.minimum(dist, dx * dx + dy * dy + dz * dz, out=dist)
        if i + 1 < near.centres:
            masked = np.where(inside, dist, -1.0)
            best = int(masked.argmax())
            last = best if masked[best] > 0 else int(dist.argmax())
        else:
            last = int(dist.argmax())
    return torch.from_numpy(idx)[None]


def ball_query(xyz: Tensor, centres: Tensor, radius: float, samples: int) -> Tensor:
    """(B, S, K) indices of up to K points within ``radius`` of each centre, padded with the first one.

    K = min(samples, N): with fewer points than samples every group holds all its in-radius points and
    the padding only repeats one of them, which the max pool ignores (the CUDA op's output exactly).
    The network uses ``ball_groups`` (the same groups without the padding); this is its reference.
    """
    n = xyz.shape[1]
    k = min(samples, n)
    ids = torch.arange(n, device=xyz.device).expand(*centres.shape[:2], n)
    ids = torch.where(in_ball(xyz, centres, radius), ids, n)
    ids = ids.sort(-1).values[..., :k]
    first = ids[..., :1].expand_as(ids)
    ids = torch.where(ids == n, first, ids)
    return torch.where(ids == n, 0, ids)  # a centre always lies in its own ball; guard anyway


def in_ball(xyz: Tensor, centres: Tensor, radius: float) -> Tensor:
    """(B, S, N) whether each point lies within ``radius`` of each centre."""
    return torch.cdist(centres, xyz) ** 2 <= radius * radius


class BallGroups(NamedTuple):
    """The distinct members of every padded ball-query group, packed group after group.

    Group g = b * S + s holds ``lengths[g]`` pairs; pair p joins centre ``centre[p]`` (a flat b * S + s
    index) and point ``point[p]`` (a flat b * N + n index), and the padded group holds it ``weight[p]``
    times (1, or 1 + the padding for a group's first member). ``slots`` = B * S * K padded slots in all.
    """

    centre: Tensor
    point: Tensor
    weight: Tensor
    lengths: Tensor
    slots: int


@torch.no_grad()
def ball_groups(xyz: Tensor, centres: Tensor, radius: float, samples: int) -> BallGroups:
    """``ball_query``'s groups as distinct pairs with multiplicities (same members, same padding)."""
    b, n, _ = xyz.shape
    s = centres.shape[1]
    k = min(samples, n)
    member = in_ball(xyz, centres, radius)
    member &= member.cumsum(-1) <= k  # the k lowest-index points in the ball, as the query keeps
    empty = ~member.any(-1)
    member[..., 0] |= empty  # no point in the ball: the query's guard groups point 0 alone
    lengths = member.sum(-1).reshape(-1)
    group, point = member.reshape(b * s, n).nonzero(as_tuple=True)
    weight = torch.ones(len(group), dtype=xyz.dtype, device=xyz.device)
    first = torch.cumsum(lengths, 0) - lengths
    weight[first] += (k - lengths).to(xyz.dtype)
    batch = torch.div(group, s, rounding_mode="floor")
    return BallGroups(group, batch * n + point, weight, lengths, b * s * k)


def gather(points: Tensor, idx: Tensor) -> Tensor:
    """points (B, N, C), idx (B, ...) -> (B, ..., C)."""
    b = points.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def shared_mlp(dims: list[int]) -> nn.Sequential:
    """Pointwise linear layers (no bias: BatchNorm follows), BatchNorm and ReLU, on (M, C) rows."""
    layers: list[nn.Module] = []
    for a, c in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(a, c, bias=False), nn.BatchNorm1d(c), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class _WeightedBatchNormReLU(torch.autograd.Function):
    """relu(BatchNorm(x)) in training, with weighted statistics. The normalisation and its backward are
    ATen's fused eval-mode kernels (statistics held fixed), plus the statistics' own terms: about a
    third of the passes over the rows that autograd through the statistics makes."""

    @staticmethod
    @torch.amp.custom_fwd(device_type="cuda", cast_inputs=torch.float32)  # statistics in fp32 under AMP
    def forward(ctx, x: Tensor, weight: Tensor, slots: int, gamma: Tensor, beta: Tensor, eps: float):
        mean = weight @ x / slots
        var = weight @ (x - mean).square_() / slots
        out = F.batch_norm(x, mean, var, gamma, beta, False, 0.0, eps).relu_()
        ctx.save_for_backward(x, out, weight, mean, var, gamma)
        ctx.slots, ctx.eps = slots, eps
        ctx.mark_non_differentiable(mean, var)
        return out, mean, var

    @staticmethod
    @torch.amp.custom_bwd(device_type="cuda")
    def backward(ctx, grad_out: Tensor, _mean, _var):
        x, out, weight, mean, var, gamma = ctx.saved_tensors
        grad_y = torch.ops.aten.threshold_backward(grad_out, out, 0)
        # with the statistics fixed: gamma * inv_std * g, sum g * normed, sum g
        grad_x, grad_gamma, grad_beta = torch.ops.aten.native_batch_norm_backward(
            grad_y, x, gamma, mean, var, None, None, False, ctx.eps, [True, True, True]
        )
        # the statistics' terms: - w_i * gamma * inv_std * (sum g + normed_i * sum g normed) / slots,
        # with normed_i = (x_i - mean) * inv_std, as a per-channel affine function of x_i
        inv_std = torch.rsqrt(var + ctx.eps)
        scale = gamma * inv_std / ctx.slots
        slope = scale * inv_std * grad_gamma
        offset = scale * grad_beta - slope * mean
        correction = torch.addcmul(offset, x, slope)
        return grad_x.addcmul_(correction, weight[:, None], value=-1), None, None, grad_gamma, grad_beta, None


def weighted_batch_norm_relu(x: Tensor, weight: Tensor, slots: int, bn: nn.BatchNorm1d) -> Tensor:
    """relu(BatchNorm(x)) of (M, C) rows, each standing for ``weight`` identical rows of a ``slots``-row
    batch: the statistics (and the running ones) are those ``bn`` computes on the padded batch."""
    if not bn.training:
        normed = F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps)
        return torch.relu(normed)
    out, mean, var = _WeightedBatchNormReLU.apply(x, weight, slots, bn.weight, bn.bias, bn.eps)
    with torch.no_grad():
        bn.num_batches_tracked.add_(1)
        momentum = bn.momentum if bn.momentum is not None else 1.0 / float(bn.num_batches_tracked)
        bn.running_mean.lerp_(mean, momentum)
        bn.running_var.lerp_(var * (slots / max(slots - 1, 1)), momentum)
    return out


def _layers(mlp: nn.Sequential) -> list[tuple[nn.Linear, nn.BatchNorm1d]]:
    mods = list(mlp)
    return [(mods[i], mods[i + 1]) for i in range(0, len(mods), 3)]


class SetAbstraction(nn.Module):
    """Sample ``centres`` points, group ``samples`` within ``radius``, shared MLP, max pool."""

    def __init__(
        self,
        centres: int,
        radius: float,
        samples: int,
        in_dim: int,
        mlp: tuple[int, ...],
        near: NearField = NO_NEAR_FIELD,
        normalize_xyz: bool = False,
    ):
        super().__init__()
        if not 0 <= near.centres <= centres:
            raise ValueError(f"near-field centres must be in [0, {centres}], got {near.centres}")
        self.centres, self.radius, self.samples, self.near = centres, radius, samples, near
        self.offset_scale = 1.0 / radius if normalize_xyz else 1.0  # offsets in radii, or in metres
        self.mlp = shared_mlp([in_dim + 3, *mlp])

    @torch.no_grad()
    def sample_centres(self, xyz: Tensor) -> Tensor:
        """(B, N, 3) -> (B, S) indices of the centres: a function of the points alone (callers keep it)."""
        return farthest_point_sample(xyz, self.centres, self.near)

    def forward(self, xyz: Tensor, features: Tensor, chosen: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """xyz (B, N, 3), features (B, N, C) -> centres (B, S, 3), features (B, S, C'). ``chosen``: the
        farthest-point sample's (B, S) indices where the caller has them (a function of xyz alone)."""
        b, n, _ = xyz.shape
        if self.centres == n:  # every point a centre (SA2): the sampling only orders them, which the
            centres = xyz  # groups, BatchNorm and SA3's global pool do not see
        else:
            if chosen is None:
                chosen = self.sample_centres(xyz)
            centres = gather(xyz, chosen)
        groups = ball_groups(xyz, centres, self.radius, self.samples)
        layers = _layers(self.mlp)
        # layer 1 on (point - centre, features) = W_xyz point + W_f features - W_xyz centre
        w = layers[0][0].weight
        w_xyz = w[:, :3] * self.offset_scale
        per_point = (F.linear(xyz, w_xyz) + F.linear(features, w[:, 3:])).reshape(b * n, -1)
        per_centre = F.linear(centres, w_xyz).reshape(-1, w.shape[0])
        x = per_point.index_select(0, groups.point) - per_centre.index_select(0, groups.centre)
        for i, (linear, bn) in enumerate(layers):
            if i:
                x = linear(x)
            x = weighted_batch_norm_relu(x, groups.weight, groups.slots, bn)
        pooled = torch.segment_reduce(x, "max", lengths=groups.lengths)
        return centres, pooled.reshape(b, self.centres, -1)

    def forward_padded(self, xyz: Tensor, features: Tensor) -> tuple[Tensor, Tensor]:
        """``forward`` as the CUDA op's formulation computes it, on every padded slot: the reference the
        packed groups are tested and benchmarked against."""
        centres = gather(xyz, self.sample_centres(xyz))
        idx = ball_query(xyz, centres, self.radius, self.samples)
        local = (gather(xyz, idx) - centres[:, :, None]) * self.offset_scale  # (B, S, K, 3)
        x = torch.cat([local, gather(features, idx)], -1)  # (B, S, K, 3 + C)
        out = self.mlp(x.flatten(0, 2)).reshape(*x.shape[:3], -1)
        return centres, out.max(2).values


class GlobalAbstraction(nn.Module):
    """All points in one group: shared MLP on xyz + features, max pool to a global feature."""

    def __init__(self, in_dim: int, mlp: tuple[int, ...], normalize_xyz: bool = False):
        super().__init__()
        self.mlp = shared_mlp([in_dim + 3, *mlp])
        self.xyz_scale = 1.0 / XYZ_UNIT if normalize_xyz else 1.0

    def forward(self, xyz: Tensor, features: Tensor) -> Tensor:
        x = torch.cat([xyz * self.xyz_scale, features], -1)  # (B, S, 3 + C)
        return self.mlp(x.flatten(0, 1)).reshape(*x.shape[:2], -1).max(1).values


def _squeeze_pointwise_conv_weights(state_dict: dict, prefix: str, *args) -> None:
    """Checkpoints saved when the shared MLPs were 1x1 convolutions hold (out, in, 1[, 1]) weights: the
    same numbers as the linear layers' (out, in)."""
    for key, value in state_dict.items():
        if key.startswith(prefix) and key.endswith(".weight") and value.dim() > 2:
            state_dict[key] = value.flatten(1)


class PointNet2Encoder(nn.Module):
    """SA1 -> SA2 -> global SA3: (B, N, 3) xyz and (B, N, C) per-point features -> (B, out_dim)."""

    def __init__(
        self,
        in_dim: int,
        sa1,
        sa2,
        sa3_mlp: tuple[int, ...],
        sa1_near: NearField = NO_NEAR_FIELD,
        normalize_xyz: bool = False,
    ):
        """``normalize_xyz``: ball offsets in radii and SA3's centres in ``XYZ_UNIT``s (the caller scales
        the per-point features it passes)."""
        super().__init__()
        self.sa1 = SetAbstraction(*sa1[:3], in_dim, tuple(sa1[3]), sa1_near, normalize_xyz)
        self.sa2 = SetAbstraction(*sa2[:3], sa1[3][-1], tuple(sa2[3]), NO_NEAR_FIELD, normalize_xyz)
        self.sa3 = GlobalAbstraction(sa2[3][-1], tuple(sa3_mlp), normalize_xyz)
        self.out_dim = sa3_mlp[-1]
        self._register_load_state_dict_pre_hook(_squeeze_pointwise_conv_weights)

    def forward(
        self, xyz: Tensor, features: Tensor, padded: bool = False, sa1_centres: Tensor | None = None
    ) -> Tensor:
        """``padded``: the reference formulation (``SetAbstraction.forward_padded``), same numbers;
        ``sa1_centres``: SA1's farthest-point sample (B, S) where the caller keeps it per frame."""
        if padded:
            xyz, features = self.sa1.forward_padded(xyz, features)
            xyz, features = self.sa2.forward_padded(xyz, features)
        else:
            xyz, features = self.sa1(xyz, features, sa1_centres)
            xyz, features = self.sa2(xyz, features)
        return self.sa3(xyz, features)

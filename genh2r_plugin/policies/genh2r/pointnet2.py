"""PointNet++ set abstraction in plain torch (no CUDA-only ops), as GenH2R's / GA-DDPG's backbone.

Farthest point sampling picks the centres, a ball query groups up to ``samples`` neighbours within
``radius`` (padding with the first neighbour found, as the CUDA op does), a shared MLP (1x1 convs with
BatchNorm) runs on the local coordinates and features, and a max pool gives each centre's feature.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def farthest_point_sample(xyz: Tensor, num: int) -> Tensor:
    """(B, N, 3) -> (B, num) indices, starting from point 0 (deterministic)."""
    b, n, _ = xyz.shape
    idx = torch.zeros(b, num, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    last = torch.zeros(b, dtype=torch.long, device=xyz.device)
    rows = torch.arange(b, device=xyz.device)
    for i in range(num):
        idx[:, i] = last
        d = ((xyz - xyz[rows, last][:, None]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        last = dist.argmax(-1)
    return idx


def ball_query(xyz: Tensor, centres: Tensor, radius: float, samples: int) -> Tensor:
    """(B, S, K) indices of up to K points within ``radius`` of each centre, padded with the first one.

    K = min(samples, N): with fewer points than samples every group holds all its in-radius points and
    the padding only repeats one of them, which the max pool ignores (the CUDA op's output exactly).
    """
    n = xyz.shape[1]
    k = min(samples, n)
    d2 = torch.cdist(centres, xyz) ** 2  # (B, S, N)
    ids = torch.arange(n, device=xyz.device).expand_as(d2)
    ids = torch.where(d2 <= radius * radius, ids, n)
    ids = ids.sort(-1).values[..., :k]
    first = ids[..., :1].expand_as(ids)
    ids = torch.where(ids == n, first, ids)
    return torch.where(ids == n, 0, ids)  # a centre always lies in its own ball; guard anyway


def gather(points: Tensor, idx: Tensor) -> Tensor:
    """points (B, N, C), idx (B, ...) -> (B, ..., C)."""
    b = points.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def shared_mlp(dims: list[int], conv: type[nn.Module]) -> nn.Sequential:
    bn = nn.BatchNorm2d if conv is nn.Conv2d else nn.BatchNorm1d
    layers: list[nn.Module] = []
    for a, c in zip(dims[:-1], dims[1:], strict=True):
        layers += [conv(a, c, 1, bias=False), bn(c), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """Sample ``centres`` points, group ``samples`` within ``radius``, shared MLP, max pool."""

    def __init__(self, centres: int, radius: float, samples: int, in_dim: int, mlp: tuple[int, ...]):
        super().__init__()
        self.centres, self.radius, self.samples = centres, radius, samples
        self.mlp = shared_mlp([in_dim + 3, *mlp], nn.Conv2d)

    def forward(self, xyz: Tensor, features: Tensor) -> tuple[Tensor, Tensor]:
        """xyz (B, N, 3), features (B, N, C) -> centres (B, S, 3), features (B, S, C')."""
        centres = gather(xyz, farthest_point_sample(xyz, self.centres))
        idx = ball_query(xyz, centres, self.radius, self.samples)
        local = gather(xyz, idx) - centres[:, :, None]  # (B, S, K, 3)
        grouped = torch.cat([local, gather(features, idx)], -1)  # (B, S, K, 3 + C)
        out = self.mlp(grouped.permute(0, 3, 1, 2))  # (B, C', S, K)
        return centres, out.max(-1).values.transpose(1, 2)


class GlobalAbstraction(nn.Module):
    """All points in one group: shared MLP on xyz + features, max pool to a global feature."""

    def __init__(self, in_dim: int, mlp: tuple[int, ...]):
        super().__init__()
        self.mlp = shared_mlp([in_dim + 3, *mlp], nn.Conv1d)

    def forward(self, xyz: Tensor, features: Tensor) -> Tensor:
        x = torch.cat([xyz, features], -1).transpose(1, 2)  # (B, 3 + C, S)
        return self.mlp(x).max(-1).values


class PointNet2Encoder(nn.Module):
    """SA1 -> SA2 -> global SA3: (B, N, 3) xyz and (B, N, C) per-point features -> (B, out_dim)."""

    def __init__(self, in_dim: int, sa1, sa2, sa3_mlp: tuple[int, ...]):
        super().__init__()
        self.sa1 = SetAbstraction(sa1[0], sa1[1], sa1[2], in_dim, tuple(sa1[3]))
        self.sa2 = SetAbstraction(sa2[0], sa2[1], sa2[2], sa1[3][-1], tuple(sa2[3]))
        self.sa3 = GlobalAbstraction(sa2[3][-1], tuple(sa3_mlp))
        self.out_dim = sa3_mlp[-1]

    def forward(self, xyz: Tensor, features: Tensor) -> Tensor:
        xyz, features = self.sa1(xyz, features)
        xyz, features = self.sa2(xyz, features)
        return self.sa3(xyz, features)

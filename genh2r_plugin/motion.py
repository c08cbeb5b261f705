"""The 4D input of the policy: each current point's coordinates in the past frames, from ICP.

Shared by the dataset writer (which stores the tracker's motions with every frame) and the policy (which
runs the same tracker at run time), so both live below them: the network's cloud layout
(``network_pointcloud``), the object motion tracker, and the pose helpers they use.

Between the current and each past object cloud (both in the world frame, so the robot's own motion
cancels) a batched point-to-point ICP finds the rigid motion of the object; applying its inverse to
every current point and mapping back to the current end-effector frame gives where that point was.
Plain torch, batched over the batch and the past frames, on CPU or CUDA.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor


def network_pointcloud(pc: Tensor) -> Tensor:
    """(..., N, 4) stored cloud (xyz in mm, label: 1 object, 2 hand) -> (..., N, 5) float32 metres +
    one-hot (object, hand): the layout the tracker and the network read."""
    label = pc[..., 3]
    return torch.cat(
        [pc[..., :3].float() / 1000.0, (label == 1).float()[..., None], (label == 2).float()[..., None]], -1
    )


def quat_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) wxyz -> (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def make_pose(rotation: Tensor, translation: Tensor) -> Tensor:
    """(..., 3, 3) and (..., 3) -> (..., 4, 4) rigid transforms (in ``translation``'s dtype).

    Two concatenations, not a zero matrix filled by index: the tracker builds several per ICP iteration
    and this halves their cost on the CPU.
    """
    batch = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    rotation = rotation.to(translation.dtype).expand(*batch, 3, 3)
    top = torch.cat([rotation, translation.expand(*batch, 3)[..., None]], -1)
    bottom = torch.tensor([0, 0, 0, 1], dtype=translation.dtype, device=translation.device)
    return torch.cat([top, bottom.expand(*batch, 1, 4)], -2)


def pose_to_matrix(pq: Tensor) -> Tensor:
    """(..., 7) xyz + wxyz -> (..., 4, 4)."""
    return make_pose(quat_to_matrix(pq[..., 3:7]), pq[..., :3])


def delta_to_matrix(delta: Tensor) -> Tensor:
    """(..., 6) translation + rotation vector (an egocentric action) -> (..., 4, 4)."""
    return make_pose(axis_angle_to_matrix(delta[..., 3:6]), delta[..., :3])


def axis_angle_to_matrix(rotvec: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3), Rodrigues; differentiable, exact near zero."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)
    theta = theta2.clamp_min(1e-12).sqrt()
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


def transform(pose: Tensor, points: Tensor) -> Tensor:
    """(..., 4, 4) applied to (..., N, 3)."""
    return points @ pose[..., :3, :3].transpose(-1, -2) + pose[..., None, :3, 3]


def invert(pose: Tensor) -> Tensor:
    rt = pose[..., :3, :3].transpose(-1, -2)
    return make_pose(rt, -(rt @ pose[..., :3, 3:4])[..., 0])


def _subsample(points: Tensor, mask: Tensor, m: int) -> tuple[Tensor, Tensor]:
    """The first ``m`` masked points of each cloud (points are already in random order), deterministic."""
    order = torch.argsort((~mask).to(torch.int8), dim=-1, stable=True)[..., :m]
    return torch.gather(points, -2, order[..., None].expand(*order.shape, 3)), torch.gather(mask, -1, order)


def _det3(m: Tensor) -> Tensor:
    """det of (..., 3, 3) matrices as the triple product of their rows."""
    return (m[..., 0, :] * torch.linalg.cross(m[..., 1, :], m[..., 2, :])).sum(-1)


def _kabsch(src: Tensor, dst: Tensor, w: Tensor) -> Tensor:
    """Weighted rigid transform (..., 4, 4) that best maps ``src`` onto ``dst`` (both (..., M, 3))."""
    wsum = w.sum(-1, keepdim=True).clamp_min(1e-9)
    cs = (w[..., None] * src).sum(-2) / wsum
    cd = (w[..., None] * dst).sum(-2) / wsum
    h = ((src - cs[..., None, :]) * w[..., None]).transpose(-1, -2) @ (dst - cd[..., None, :])
    u, _, vt = torch.linalg.svd(h)
    # the sign of det(V U^T) = det(V) det(U), each a triple product (a 3x3 det through LU cost ~100 us)
    d = torch.sign(_det3(vt) * _det3(u))
    # V diag(1, 1, d): scale V's last column (the same numbers as the product with the diagonal matrix)
    fix = torch.cat([torch.ones_like(d)[..., None].expand(*d.shape, 2), d[..., None]], -1)
    r = (vt.transpose(-1, -2) * fix[..., None, :]) @ u.transpose(-1, -2)
    return make_pose(r, cd - (r @ cs[..., None])[..., 0])


class IcpSettings(NamedTuple):
    """``icp``'s options, as its two paths take them."""

    iterations: int
    num_points: int
    max_correspondence: float
    min_points: int
    tolerance: float


@torch.no_grad()
def icp(
    src: Tensor,
    src_mask: Tensor,
    dst: Tensor,
    dst_mask: Tensor,
    iterations: int = 10,
    num_points: int = 256,
    max_correspondence: float = 0.05,
    min_points: int = 16,
    init: Tensor | None = None,
    tolerance: float = 1e-6,
) -> Tensor:
    """Rigid (..., 4, 4) taking cloud ``src`` onto ``dst`` ((..., N, 3) with masks); identity where either
    cloud has fewer than ``min_points`` valid points.

    Starts from ``init`` or the centroid offset; ``num_points`` source points are matched against
    ``2 num_points`` destination points; stops early once no transform changes by more than
    ``tolerance``. No gradient flows through it (the motion is an input feature, not a prediction).

    It computes in float64 whatever the clouds' dtype: in float32 the rounding decided which points
    matched and when it stopped, and the result moved by up to 1.5 cm between the float32 and float64
    runs of one pair (and would between any two float32 implementations). In float64 the torch and the
    NumPy paths agree to 1e-15 (``tests/test_policy.py``).
    """
    settings = IcpSettings(iterations, num_points, max_correspondence, min_points, tolerance)
    dtype, src, dst = src.dtype, src.double(), dst.double()
    init = None if init is None else init.double()
    if src.device.type == "cpu" and src.shape[:-2].numel() == 1:  # one cloud pair: the policy's step
        return _icp_one_numpy(src, src_mask, dst, dst_mask, init, settings).to(dtype)
    return _icp_torch(src, src_mask, dst, dst_mask, init, settings).to(dtype)


def _icp_torch(
    src: Tensor, src_mask: Tensor, dst: Tensor, dst_mask: Tensor, init: Tensor | None, settings: IcpSettings
) -> Tensor:
    """``icp`` batched in torch (any leading shape, CPU or CUDA)."""
    iterations, num_points, max_correspondence, min_points, tolerance = settings
    s, sm = _subsample(src, src_mask, num_points)
    d, dm = _subsample(dst, dst_mask, 2 * num_points)  # twice as many targets as sources
    ok = (sm.sum(-1) >= min_points) & (dm.sum(-1) >= min_points)
    smf, dmf = sm.to(src.dtype), dm.to(src.dtype)
    if init is None:
        pose = torch.eye(4, dtype=src.dtype, device=src.device).expand(*src.shape[:-2], 4, 4).clone()
        pose[..., :3, 3] = (d * dmf[..., None]).sum(-2) / dmf.sum(-1, keepdim=True).clamp_min(1) - (
            s * smf[..., None]
        ).sum(-2) / smf.sum(-1, keepdim=True).clamp_min(1)
    else:
        pose = init.to(src.dtype).clone()
    lead = s.shape[:-2]
    d3 = d.reshape(-1, *d.shape[-2:])
    d_t = d3.transpose(1, 2)
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, with masked-out targets pushed 1 km away: one batched matmul
    d_norm = ((d3 * d3).sum(-1) + (~dm.reshape(len(d3), -1)).to(src.dtype) * 1e6)[:, None]
    for _ in range(iterations):
        moved = transform(pose, s).reshape(len(d3), -1, 3)
        d2, nn = torch.baddbmm(d_norm, moved, d_t, alpha=-2).min(-1)
        nn_dist = (d2 + (moved * moved).sum(-1)).clamp_min(0).sqrt().reshape(*lead, -1)
        nn = nn.reshape(*lead, -1)
        matched = torch.gather(d, -2, nn[..., None].expand(*nn.shape, 3))
        w = smf * (nn_dist < max_correspondence).to(src.dtype)
        w = torch.where(w.sum(-1, keepdim=True) >= 3, w, smf)  # nothing close yet: use every point
        new = _kabsch(s, matched, w)
        change = (new - pose).abs().max()
        pose = new
        if change < tolerance:
            break
    eye = torch.eye(4, dtype=src.dtype, device=src.device).expand_as(pose)
    return torch.where(ok[..., None, None], pose, eye)


def _icp_one_numpy(
    src: Tensor, src_mask: Tensor, dst: Tensor, dst_mask: Tensor, init: Tensor | None, settings: IcpSettings
) -> Tensor:
    """``icp`` on one cloud pair in NumPy, step for step: the same subsample, start, correspondences (the
    nearest target, from a k-d tree instead of the all-pairs distances), weights and stop. The policy runs
    one ICP a control step, where torch's per-op overhead and its index reductions (``min(-1)`` with
    indices: ~0.4 ms on one 256 x 512 block) made ICP 14 ms of a 34 ms step (``scripts/bench_policy.py``)."""
    iterations, num_points, max_correspondence, min_points, tolerance = settings
    lead = src.shape[:-2]
    p_src, m_src = src.reshape(-1, 3).numpy(), src_mask.reshape(-1).numpy()
    p_dst, m_dst = dst.reshape(-1, 3).numpy(), dst_mask.reshape(-1).numpy()
    eye = np.eye(4, dtype=p_src.dtype)
    order_s = np.argsort(~m_src, kind="stable")[:num_points]  # the first masked points, as _subsample
    order_d = np.argsort(~m_dst, kind="stable")[: 2 * num_points]
    s, sm, d, dm = p_src[order_s], m_src[order_s], p_dst[order_d], m_dst[order_d]
    if sm.sum() < min_points or dm.sum() < min_points:
        return torch.from_numpy(eye).expand(*lead, 4, 4).clone()
    smf, dmf = sm.astype(s.dtype), dm.astype(s.dtype)
    if init is None:
        pose = eye.copy()
        pose[:3, 3] = (d * dmf[:, None]).sum(0) / max(dmf.sum(), 1) - (s * smf[:, None]).sum(0) / max(
            smf.sum(), 1
        )
    else:
        pose = init.reshape(4, 4).numpy().astype(s.dtype)
    targets = d[dm]  # icp's masked-out targets lie 1 km away: never the nearest
    tree = cKDTree(targets)
    for _ in range(iterations):
        moved = s @ pose[:3, :3].T + pose[:3, 3]
        nn_dist, nn = tree.query(moved)
        matched = targets[nn]
        w = smf * (nn_dist < max_correspondence).astype(s.dtype)
        if w.sum() < 3:  # nothing close yet: use every point
            w = smf
        new = _kabsch_numpy(s, matched, w)
        change = np.abs(new - pose).max()
        pose = new
        if change < tolerance:
            break
    return torch.from_numpy(pose).expand(*lead, 4, 4).clone()


def _kabsch_numpy(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``_kabsch`` for one (M, 3) pair in NumPy."""
    wsum = max(w.sum(), 1e-9)
    cs, cd = (w @ src) / wsum, (w @ dst) / wsum
    h = ((src - cs) * w[:, None]).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    fix = np.array([1, 1, np.sign(_det3_numpy(vt) * _det3_numpy(u))], dtype=src.dtype)
    r = (vt.T * fix) @ u.T
    pose = np.eye(4, dtype=src.dtype)
    pose[:3, :3], pose[:3, 3] = r, cd - r @ cs
    return pose


def _det3_numpy(m: np.ndarray) -> float:
    """det of a 3x3 matrix as the triple product of its rows (np.cross and np.linalg.det cost ~50 us)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def one_env_at_a_time(fn, *args, **kwargs) -> Tensor:
    """``fn`` on each env's slice (along dim 0) of its tensor arguments, the others passed as they are,
    concatenated. In a batch the CPU kernels change the numbers in their last bits (~4e-9) and a closed loop
    grows that into a different episode, so an env's result must not depend on the envs beside it
    (``lerobot-eval``'s ``--eval.batch_size``)."""
    b = next(len(x) for x in (*args, *kwargs.values()) if isinstance(x, Tensor))

    def part(x, k: int):
        return x[k : k + 1] if isinstance(x, Tensor) else x

    return torch.cat(
        [fn(*(part(x, k) for x in args), **{n: part(x, k) for n, x in kwargs.items()}) for k in range(b)]
    )


def object_motion(
    points: Tensor,
    object_mask: Tensor,
    tcp: Tensor,
    past_points: Tensor,
    past_object_mask: Tensor,
    past_tcp: Tensor,
    **icp_kwargs,
) -> Tensor:
    """The object's rigid motion from each past frame to now, in the world frame: (B, n, 4, 4).

    points (B, N, 3) ego, object_mask (B, N), tcp (B, 4, 4) world; past_* with a frame axis after B:
    (B, n, N, 3), (B, n, N), (B, n, 4, 4).
    """  # fmt: skip
    n = past_points.shape[1]
    world = transform(tcp, points)
    past_world = transform(past_tcp, past_points)
    return icp(
        past_world,
        past_object_mask,
        world[:, None].expand_as(past_world),
        object_mask[:, None].expand(-1, n, -1),
        **icp_kwargs,
    )


def coordinates_in_past(points: Tensor, tcp: Tensor, motion: Tensor) -> Tensor:
    """Where each current point (B, N, 3, ego) was before each motion (B, n, 4, 4, past -> now, world),
    in the current end-effector frame: (B, N, 3 n), the frames in the order given."""
    n = motion.shape[1]
    ego_back = invert(tcp)[:, None] @ invert(motion) @ tcp[:, None]
    past = transform(ego_back, points[:, None].expand(-1, n, -1, -1))  # (B, n, N, 3)
    return past.permute(0, 2, 1, 3).reshape(points.shape[0], points.shape[1], 3 * n)


# The tracker's settings that the demonstrations' stored motions (``past_object_motion``) are computed
# with; a policy that changes any of them computes its flow from the past frames instead.
MOTION_HISTORY = 3
ICP_SETTINGS = {"iterations": 10, "num_points": 256, "max_correspondence": 0.05, "min_points": 16}


class ObjectMotionTracker:
    """The object's motion from each of the last ``history`` frames to now, online, as the policy runs.

    One ICP per step: the newest frame-to-frame motion (started from the previous one: constant
    velocity) composed with the ones kept from earlier steps. While the object is occluded (fewer than
    ``min_points`` object points) the last cloud that saw it, moved into the current end-effector frame,
    stands in for the current one. The demonstrations store the same motions (``past_object_motion``),
    so training sees exactly what the policy computes at run time.
    """

    def __init__(self, history: int = MOTION_HISTORY, **icp_settings):
        self.history = history
        self.icp_settings = {**ICP_SETTINGS, **icp_settings}
        self.reset()

    def reset(self) -> None:
        self.last_seen: tuple[Tensor, Tensor] | None = None  # (cloud, tcp) that last saw the object
        self.previous: tuple[Tensor, Tensor] | None = None  # the previous step's (cloud, tcp)
        self.steps: list[Tensor] = []  # frame-to-frame motions, newest last

    def see(self, pc: Tensor, tcp: Tensor) -> Tensor:
        """The current cloud (B, N, C; channel 3 > 0 on object points, ego frame), or the last one that
        saw the object moved into the current frame where the object is occluded now."""
        visible = (pc[..., 3] > 0).sum(-1) >= self.icp_settings["min_points"]
        if self.last_seen is None or len(self.last_seen[0]) != len(pc):
            self.last_seen = (pc, tcp)
            return pc
        old_pc, old_tcp = self.last_seen
        moved = torch.cat([transform(invert(tcp) @ old_tcp, old_pc[..., :3]), old_pc[..., 3:]], -1)
        seen = torch.where(visible[:, None, None], pc, moved)
        keep_tcp = torch.where(visible[:, None, None], tcp, old_tcp)
        self.last_seen = (torch.where(visible[:, None, None], pc, old_pc), keep_tcp)
        return seen

    def update(self, seen: Tensor, tcp: Tensor) -> Tensor:
        """Add the step's (seen) cloud and TCP pose; the motions (B, history, 4, 4), oldest first."""
        n, b = self.history, len(seen)
        eye = torch.eye(4, dtype=seen.dtype, device=seen.device).expand(b, 4, 4)
        if self.previous is not None and len(self.previous[0]) == b:
            prev, prev_tcp = self.previous
            init = self.steps[-1] if self.steps else None
            prev_world, now_world = transform(prev_tcp, prev[..., :3]), transform(tcp, seen[..., :3])
            step = one_env_at_a_time(
                icp, prev_world, prev[..., 3] > 0, now_world, seen[..., 3] > 0, init=init, **self.icp_settings
            )
            self.steps = [*self.steps[-(n - 1) :], step] if n > 1 else [step]
        self.previous = (seen, tcp)
        chained, out = eye, []
        for step in reversed(self.steps):  # newest first: T(t-k -> t) = m_t ... m_(t-k+1)
            chained = chained @ step
            out.append(chained)
        out += [out[-1] if out else eye] * (n - len(out))  # frames before the episode: as the oldest one
        return torch.stack(out[::-1], 1)

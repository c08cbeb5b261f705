"""The object-pose forecaster and the endpoints it gives landmark planning (paper section 3.3).

A small MLP forecasts where the person will hold the object ``horizon`` seconds ahead from its last
``history`` poses (positions and rotations relative to the current pose). It is trained on t0 training
trajectories, which are pure functions of (split, index), so the weights are a deterministic function
of the seed and are cached in ``$GENH2R_CACHE``. Along a scene's trajectory, wherever the forecast made
at time t misses the true pose at t + horizon by more than a threshold, the motion is no longer
predictable from its past: t is an endpoint, and landmark planning never looks beyond it.
"""

from __future__ import annotations

import json
import logging
import os
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from scipy.spatial.transform import Rotation
from torch import nn

from ..constants import CONTROL_DT
from ..geometry import quat_to_matrix
from ..scenes.trajectories import Trajectory, object_poses_at

log = logging.getLogger("genh2r.forecaster")

VERSION = 1


@dataclass(frozen=True)
class ForecasterConfig:
    history: int = 3  # past poses, one control step apart
    horizon_steps: int = 5  # 0.65 s: the landmark planner's foresight
    hidden: int = 128
    train_scenes: int = 2000
    samples_per_scene: int = 16
    iterations: int = 1500
    seed: int = 0
    translation_threshold: float = 0.03  # metres of forecast error that make an endpoint
    rotation_threshold: float = 0.3  # radians


def _features(pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Past poses (..., history + 1, 3) and (..., history + 1, 3, 3), the last one now -> the current pose's
    frame: past positions and rotation vectors relative to now (the forecast is translation-invariant)."""
    now_r = rot[..., -1, :, :]
    rel_p = np.einsum("...ji,...kj->...ki", now_r, pos[..., :-1, :] - pos[..., -1:, :])
    rel_r = np.einsum("...ji,...kjl->...kil", now_r, rot[..., :-1, :, :])
    return np.concatenate(
        [rel_p.reshape(*pos.shape[:-2], -1), _rotvec(rel_r).reshape(*pos.shape[:-2], -1)], -1
    )


def _rotvec(m: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec().reshape(*m.shape[:-2], 3)


def _targets(pos_now, rot_now, pos_future, rot_future) -> np.ndarray:
    rel_p = np.einsum("...ji,...j->...i", rot_now, pos_future - pos_now)
    rel_r = np.einsum("...ji,...jk->...ik", rot_now, rot_future)
    return np.concatenate([rel_p, _rotvec(rel_r)], -1)


class PoseForecaster(nn.Module):
    def __init__(self, cfg: ForecasterConfig):
        super().__init__()
        self.cfg = cfg
        d = 6 * cfg.history
        h = cfg.hidden
        self.net = nn.Sequential(nn.Linear(d, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 6))
        self.register_buffer("scale", torch.ones(d))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x / self.scale)


def _poses(traj: Trajectory, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, q = object_poses_at(traj, np.clip(ts, 0.0, traj.duration))
    return p, np.stack([quat_to_matrix(x) for x in q])


def _windows(traj: Trajectory, ts: np.ndarray, cfg: ForecasterConfig):
    """Past windows at times ``ts`` and the true future pose ``horizon`` later."""
    offsets = np.arange(-cfg.history, 1) * CONTROL_DT
    p, r = _poses(traj, (ts[:, None] + offsets[None]).reshape(-1))
    p, r = p.reshape(len(ts), cfg.history + 1, 3), r.reshape(len(ts), cfg.history + 1, 3, 3)
    pf, rf = _poses(traj, ts + cfg.horizon_steps * CONTROL_DT)
    return _features(p, r), _targets(p[:, -1], r[:, -1], pf, rf)


def train_forecaster(cfg: ForecasterConfig = ForecasterConfig()) -> PoseForecaster:
    """Fit on ``train_scenes`` t0 training trajectories (deterministic for a seed)."""
    from ..scenes import t0_trajectory

    rng = np.random.default_rng(cfg.seed)
    xs, ys = [], []
    for _ in range(cfg.train_scenes):
        traj = t0_trajectory("t0_train", int(rng.integers(0, 1_000_000)))
        ts = rng.uniform(cfg.history * CONTROL_DT, traj.duration, cfg.samples_per_scene)
        x, y = _windows(traj, ts, cfg)
        xs.append(x)
        ys.append(y)
    x = torch.from_numpy(np.concatenate(xs)).float()
    y = torch.from_numpy(np.concatenate(ys)).float()
    torch.manual_seed(cfg.seed)
    model = PoseForecaster(cfg)
    model.scale.copy_(x.std(0).clamp_min(1e-4))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(cfg.seed)
    for it in range(cfg.iterations):
        idx = torch.randint(0, len(x), (512,), generator=g)
        loss = (model(x[idx]) - y[idx]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 500 == 0:
            log.info("forecaster iteration %d: L1 %.4f", it, loss.item())
    return model.eval()


def _cache_path(cfg: ForecasterConfig) -> Path:
    from ..scenes.objects.collision import cache_dir

    digest = zlib.crc32(json.dumps(vars(cfg), sort_keys=True).encode())  # stable across processes
    key = f"forecaster_v{VERSION}_{digest:08x}.safetensors"
    return cache_dir() / key


@lru_cache(maxsize=2)
def load_forecaster(cfg: ForecasterConfig = ForecasterConfig()) -> PoseForecaster:
    """The trained forecaster, from the cache or trained now (tens of seconds, once per machine)."""
    path = _cache_path(cfg)
    model = PoseForecaster(cfg)
    if path.exists():
        model.load_state_dict(load_file(path))  # safetensors: no unpickling
        return model.eval()
    log.info("training the endpoint forecaster on t0_train trajectories (once): %s", path)
    model = train_forecaster(cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    save_file(model.state_dict(), tmp)
    os.replace(tmp, path)
    return model


def forecast_errors(traj: Trajectory, ts: np.ndarray, model: PoseForecaster) -> tuple[np.ndarray, np.ndarray]:
    """(translation m, rotation rad) errors of the forecasts made at times ``ts``."""
    x, y = _windows(traj, ts, model.cfg)
    with torch.no_grad():
        pred = model(torch.from_numpy(x).float()).numpy()
    return np.linalg.norm(pred[:, :3] - y[:, :3], axis=1), np.linalg.norm(pred[:, 3:] - y[:, 3:], axis=1)


def forecast_endpoints(traj: Trajectory, model: PoseForecaster | None = None) -> tuple[float, ...]:
    """Times where the trajectory stops being forecastable: the first control time of every run of
    forecasts whose error exceeds the thresholds (the pose there is the last one worth planning for)."""
    model = model or load_forecaster()
    cfg = model.cfg
    # forecasts need a full history: from history steps in (the planner has no past before that either)
    ts = np.arange(cfg.history * CONTROL_DT, traj.duration + 1e-9, CONTROL_DT)
    e_t, e_r = forecast_errors(traj, ts, model)
    bad = (e_t > cfg.translation_threshold) | (e_r > cfg.rotation_threshold)
    starts = np.flatnonzero(bad & ~np.concatenate([[False], bad[:-1]]))
    # a forecast made at t that fails means the motion changes within (t, t + horizon]: cut at t + horizon
    # at the latest, i.e. the pose the failed forecast aimed at
    cuts = [float(min(ts[i] + cfg.horizon_steps * CONTROL_DT, traj.duration)) for i in starts]
    return tuple(sorted(set(cuts + [float(traj.duration)])))

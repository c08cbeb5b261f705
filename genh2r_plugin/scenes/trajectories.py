"""Handover trajectories: quadratic Bezier curves between sampled end points, at constant speed, with
a constant-rate rotation about a random axis on each curve (GenH2R-Sim, SPEC section 1).

A trajectory is data -- a tuple of segments -- and :func:`object_pose_at` evaluates it at any time.
After the last segment the object holds still (the person waits).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..geometry import axis_angle_to_matrix, axis_angle_to_quat, make_pose, quat_multiply, quat_to_matrix

TABLE_HEIGHT = 0.92
START_LOW, START_HIGH = (0.3, 0.0, TABLE_HEIGHT + 0.1), (0.9, 0.2, TABLE_HEIGHT + 0.3)
ACTIVE_LOW, ACTIVE_HIGH = (0.1, -0.3, TABLE_HEIGHT + 0.1), (1.1, 0.1, TABLE_HEIGHT + 0.7)
T0_DURATION = 8.0
_LO_S, _RANGE_S = np.array(START_LOW), np.subtract(START_HIGH, START_LOW)
_LO_A, _HI_A = np.array(ACTIVE_LOW), np.array(ACTIVE_HIGH)
_RANGE_A = _HI_A - _LO_A
SIMPLE_DURATION = 3.0


@dataclass(frozen=True)
class Segment:
    """One curve: positions p0 -> p2 through control point p1, from t_start to t_end, rotating at omega."""

    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    p2: tuple[float, float, float]
    t_start: float
    t_end: float
    rot_axis: tuple[float, float, float]
    omega: float  # rad/s


@dataclass(frozen=True)
class Trajectory:
    start_quat: tuple[float, float, float, float]  # wxyz, orientation at t = 0
    segments: tuple[Segment, ...]

    @property
    def duration(self) -> float:
        return self.segments[-1].t_end

    @property
    def endpoint_times(self) -> tuple[float, ...]:
        """Times at which a segment ends (the "endpoints" that landmark planning caps its foresight at)."""
        return tuple(s.t_end for s in self.segments)


def bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, u: np.ndarray) -> np.ndarray:
    u = np.asarray(u)[..., None]
    return (1 - u) ** 2 * p0 + 2 * (1 - u) * u * p1 + u**2 * p2


_N_ARC = 33
_U_ARC = np.linspace(0, 1, _N_ARC)
_BASIS = np.stack([(1 - _U_ARC) ** 2, 2 * (1 - _U_ARC) * _U_ARC, _U_ARC**2], axis=1)  # (n, 3)


_DBASIS = np.diff(_BASIS, axis=0)  # (n - 1, 3): chord vectors of the samples, as a linear map


def bezier_arc(ctrl: np.ndarray) -> np.ndarray:
    """Cumulative arc length at the samples ``_U_ARC`` of quadratic Bezier curves: (S, 3, 3) -> (S, n)."""
    chords = _DBASIS @ ctrl
    arc = np.zeros((len(ctrl), _N_ARC))
    np.cumsum(np.sqrt((chords * chords).sum(-1)), axis=1, out=arc[:, 1:])
    return arc


@functools.lru_cache(maxsize=4096)
def _arc_table(seg: Segment) -> tuple[np.ndarray, np.ndarray]:
    """(u, normalised arc length) samples, to invert the curve's parameter for constant speed."""
    pts = _BASIS @ np.array([seg.p0, seg.p1, seg.p2])
    s = np.concatenate([[0.0], np.cumsum(np.sqrt((np.diff(pts, axis=0) ** 2).sum(-1)))])
    return _U_ARC, s / max(s[-1], 1e-12)


@functools.lru_cache(maxsize=4096)
def _segment_start_quats(traj: Trajectory) -> np.ndarray:
    """(S, 4) orientation at the start of each segment."""
    quats = [np.array(traj.start_quat, np.float64)]
    for seg in traj.segments[:-1]:
        angle = seg.omega * (seg.t_end - seg.t_start)
        quats.append(quat_multiply(axis_angle_to_quat(seg.rot_axis, angle), quats[-1]))
    return np.stack(quats)


def object_poses_at(traj: Trajectory, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T, 3) and wxyz quaternions (T, 4) of the object at times ``ts`` (vectorised).

    Constant before 0 and after the last segment: the person holds still.
    """
    ts = np.clip(np.asarray(ts, np.float64).reshape(-1), 0.0, traj.duration)
    t_ends = np.array([s.t_end for s in traj.segments])
    ks = np.minimum(np.searchsorted(t_ends, ts, side="left"), len(traj.segments) - 1)
    pos, quat = np.empty((len(ts), 3)), np.empty((len(ts), 4))
    q_start = _segment_start_quats(traj)
    for k in np.unique(ks):
        m = ks == k
        seg = traj.segments[k]
        frac = (ts[m] - seg.t_start) / max(seg.t_end - seg.t_start, 1e-12)
        u_tab, s_tab = _arc_table(seg)
        u = np.interp(frac, s_tab, u_tab)  # constant speed: invert the arc-length table
        pos[m] = bezier(np.array(seg.p0), np.array(seg.p1), np.array(seg.p2), u)
        quat[m] = quat_multiply(
            axis_angle_to_quat(seg.rot_axis, seg.omega * (ts[m] - seg.t_start)), q_start[k]
        )
    return pos, quat


def object_pose_at(traj: Trajectory, t: float) -> np.ndarray:
    """World pose (4x4) of the object at time ``t`` seconds (see :func:`object_poses_at`)."""
    pos, quat = object_poses_at(traj, np.array([t]))
    return make_pose(quat_to_matrix(quat[0]), pos[0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(np.linalg.norm(v), 1e-12)


def sample_t0_trajectory(
    u: np.ndarray, normal: np.ndarray, start_quat: np.ndarray, max_segments: int = 6
) -> Trajectory:
    """The t0 trajectory from pre-drawn uniforms ``u`` (3 + 5 per segment) and normals (6 per segment)."""
    per_seg = u[3 : 3 + 5 * max_segments].reshape(max_segments, 5)
    ctrl = np.empty((max_segments, 3, 3))  # (segment, start/control/end, xyz)
    ctrl[:, 2] = _LO_A + per_seg[:, :3] * _RANGE_A
    ctrl[0, 0] = _LO_S + u[:3] * _RANGE_S
    ctrl[1:, 0] = ctrl[:-1, 2]
    mid = (ctrl[:, 0] + ctrl[:, 2]) * 0.5 + 0.2 * normal[: 3 * max_segments].reshape(-1, 3)
    ctrl[:, 1] = np.minimum(np.maximum(mid, _LO_A), _HI_A)
    starts, controls, ends = ctrl[:, 0], ctrl[:, 1], ctrl[:, 2]
    speeds = 0.1 + 0.1 * per_seg[:, 3]
    omegas = 0.5 + 0.5 * per_seg[:, 4]
    axes = normal[3 * max_segments : 6 * max_segments].reshape(-1, 3)
    axes = axes / np.sqrt((axes * axes).sum(axis=1, keepdims=True))
    arc = bezier_arc(ctrl)
    durations = arc[:, -1] / speeds
    t_end = durations.cumsum()
    n = min(int(np.searchsorted(t_end, T0_DURATION)) + 1, max_segments)
    t_start = t_end - durations
    t_start[0] = 0.0
    cols = (
        starts[:n].tolist(),
        controls[:n].tolist(),
        ends[:n].tolist(),
        t_start[:n].tolist(),
        t_end[:n].tolist(),
        axes[:n].tolist(),
        omegas[:n].tolist(),
    )
    segments = [
        Segment(tuple(a), tuple(b), tuple(c), t0, t1, tuple(ax), om) for a, b, c, t0, t1, ax, om in zip(*cols)
    ]
    # Cut the last curve at 8 s: the trajectory ends where the person is at the duration.
    if segments[-1].t_end > T0_DURATION:
        last = segments[-1]
        frac = (T0_DURATION - last.t_start) / (last.t_end - last.t_start)
        u_cut = float(np.interp(frac * arc[n - 1, -1], arc[n - 1], _U_ARC))
        segments[-1] = _split_segment(last, ctrl[n - 1], u_cut, T0_DURATION)
    return Trajectory(tuple(float(x) for x in start_quat), tuple(segments))


def _split_segment(seg: Segment, ctrl: np.ndarray, u: float, t_cut: float) -> Segment:
    """The part of ``seg`` before curve parameter ``u``, as a Bezier curve of its own (de Casteljau)."""
    p0, p1, p2 = ctrl
    q1 = (1 - u) * p0 + u * p1
    end = (1 - u) * q1 + u * ((1 - u) * p1 + u * p2)
    return Segment(
        seg.p0, tuple(q1.tolist()), tuple(end.tolist()), seg.t_start, t_cut, seg.rot_axis, seg.omega
    )


def facing_person_quat(hand_dir_obj: np.ndarray, roll: float) -> np.ndarray:
    """An object orientation that puts the hand on the person's side (+y, away from the robot)."""
    from ..geometry import matrix_to_quat

    a = _unit(np.asarray(hand_dir_obj, np.float64))
    b = np.array([0.0, 1.0, 0.0])
    axis = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(axis), np.dot(a, b))
    align = (
        axis_angle_to_matrix(_unit(axis) * angle)
        if np.linalg.norm(axis) > 1e-9
        else (np.eye(3) if angle < 1 else axis_angle_to_matrix(np.array([0, 0, np.pi])))
    )
    return matrix_to_quat(axis_angle_to_matrix(b * roll) @ align)


def sample_simple_trajectory(u: np.ndarray, start_quat: np.ndarray) -> Trajectory:
    """HandoverSim-like: a straight reach from the start region to a handover point in front of the
    robot in about 3 s, with a slow rotation, then hold still. ``start_quat`` should put the hand on
    the person's side (:func:`facing_person_quat`), as a person offering an object does."""
    lo_s, hi_s = np.array(START_LOW), np.array(START_HIGH)
    p0 = lo_s + u[:3] * (hi_s - lo_s)
    handover_lo = np.array([0.45, -0.2, TABLE_HEIGHT + 0.2])
    handover_hi = np.array([0.8, 0.0, TABLE_HEIGHT + 0.45])
    p2 = handover_lo + u[3:6] * (handover_hi - handover_lo)
    duration = SIMPLE_DURATION * (0.8 + 0.4 * u[6])
    axis = _unit(np.array([u[7], u[8], u[9]]) - 0.5)
    seg = Segment(
        tuple(p0.tolist()),
        tuple(((p0 + p2) / 2).tolist()),
        tuple(p2.tolist()),
        0.0,
        float(duration),
        tuple(axis.tolist()),
        float(0.2 * u[10]),
    )
    return Trajectory(tuple(float(x) for x in start_quat), (seg,))

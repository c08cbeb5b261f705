"""Rigid-body conventions shared by every stage: quaternions are (w, x, y, z), poses are 4x4 matrices.

One definition of the frames used by the task, the experts, the dataset and the policy:
- world: HandoverSim's frame (metres, z up).
- end effector (EE): the Panda's ``panda_hand_tcp`` link; +z is the approach direction out of the
  gripper, +y the finger-opening axis. Observations (point clouds) and actions are expressed in it.
- action: ``[dx, dy, dz, rx, ry, rz, gripper]`` -- the translation and rotation vector of the next EE
  pose in the current EE frame (egocentric), and the gripper command (+1 open, -1 close).
"""

from __future__ import annotations

import math

import numpy as np

ACTION_DIM = 7
MAX_DELTA_POS = 0.06  # metres per control step
MAX_DELTA_ROT = np.pi / 6  # radians per control step


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz quaternion to (..., 3, 3) rotation matrix."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # one quaternion (most calls, several per control step) in Python floats: 10x faster than array ops
    w, x, y, z = q.tolist() if q.ndim == 1 else np.moveaxis(q, -1, 0)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    if q.ndim == 1:
        return np.array(rows)
    m = np.empty(q.shape[:-1] + (3, 3))
    for i, row in enumerate(rows):
        for j, v in enumerate(row):
            m[..., i, j] = v
    return m


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix to a wxyz quaternion with w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (..., 3) vectors by (..., 4) wxyz unit quaternions."""
    q = np.asarray(q, np.float64)
    w, u = q[..., :1], q[..., 1:]
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def axis_angle_to_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions for rotations by ``angle`` (...) about unit ``axis`` (3,) or (..., 3)."""
    half = np.asarray(angle, np.float64)[..., None] / 2
    return np.concatenate([np.cos(half), np.sin(half) * np.asarray(axis, np.float64)], -1)


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a (3,) rotation vector."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def matrix_to_axis_angle(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`axis_angle_to_matrix` (angle in [0, pi])."""
    q = matrix_to_quat(m)
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return np.zeros(3)
    angle = 2 * np.arctan2(s, q[0])
    return q[1:] / s * angle


def make_pose(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """4x4 homogeneous transform from a 3x3 rotation and a 3-vector."""
    pose = np.eye(4)
    if rotation is not None:
        pose[:3, :3] = rotation
    if translation is not None:
        pose[:3, 3] = translation
    return pose


def pose_from_pq(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """4x4 transform from a position and a wxyz quaternion."""
    return make_pose(quat_to_matrix(q), p)


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    inv = np.eye(4)
    inv[:3, :3] = pose[:3, :3].T
    inv[:3, 3] = -pose[:3, :3].T @ pose[:3, 3]
    return inv


def box_distance(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance of points (..., 3) to an axis-aligned box of half-extents ``half`` at the origin."""
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def random_quaternion(u: np.ndarray) -> np.ndarray:
    """Uniform quaternion on SO(3) from three uniforms in [0, 1) (Shoemake, 1992)."""
    u1, u2, u3 = (float(x) for x in u)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    q = (
        b * math.cos(2 * math.pi * u3),
        a * math.sin(2 * math.pi * u2),
        a * math.cos(2 * math.pi * u2),
        b * math.sin(2 * math.pi * u3),
    )
    return np.array(q if q[0] >= 0 else [-x for x in q])


def unit_vector(u: np.ndarray) -> np.ndarray:
    """Uniform direction on the unit sphere from two uniforms in [0, 1)."""
    z = 2 * u[0] - 1
    phi = 2 * np.pi * u[1]
    r = np.sqrt(max(0.0, 1 - z * z))
    return np.array([r * np.cos(phi), r * np.sin(phi), z])


def egocentric_delta(ee_pose: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
    """The 6D egocentric action that moves ``ee_pose`` to ``target_pose`` (both world 4x4)."""
    rel = invert_pose(ee_pose) @ target_pose
    return np.concatenate([rel[:3, 3], matrix_to_axis_angle(rel[:3, :3])])


def bounded_action(
    tcp_pose: np.ndarray,
    target: np.ndarray,
    gripper: float,
    max_pos: float = MAX_DELTA_POS,
    turn_with_step: bool = False,
) -> np.ndarray:
    """The 7D action toward ``target``, shortened to at most ``max_pos`` metres and ``MAX_DELTA_ROT``;
    with ``turn_with_step`` its rotation is shortened by the same factor as its translation, so that a
    sequence of such steps reaches the target's position and orientation together."""
    delta = egocentric_delta(tcp_pose, target)
    norm = np.linalg.norm(delta[:3])
    if norm > max_pos:
        delta[:3] *= max_pos / norm
        if turn_with_step:
            delta[3:] *= max_pos / norm
    angle = np.linalg.norm(delta[3:])
    if angle > MAX_DELTA_ROT:
        delta[3:] *= MAX_DELTA_ROT / angle
    return np.concatenate([delta, [gripper]]).astype(np.float32)

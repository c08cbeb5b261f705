"""Quaternion conventions (wxyz): one quaternion and a batch give the same rotations, and they are
rotations (orthonormal, det +1) that round-trip through matrix_to_quat."""

from __future__ import annotations

import numpy as np

from genh2r_plugin.geometry import matrix_to_quat, quat_to_matrix


def test_one_quaternion_and_a_batch_give_the_same_rotations():
    q = np.random.default_rng(0).normal(size=(5, 3, 4)) * 3  # unnormalised on purpose
    batch = quat_to_matrix(q)
    assert batch.shape == (5, 3, 3, 3)
    for i in range(5):
        for j in range(3):
            np.testing.assert_array_equal(quat_to_matrix(q[i, j]), batch[i, j])
            np.testing.assert_array_equal(quat_to_matrix(list(q[i, j])), batch[i, j])
    flat = batch.reshape(-1, 3, 3)
    np.testing.assert_allclose(
        flat @ flat.transpose(0, 2, 1), np.broadcast_to(np.eye(3), flat.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(flat), 1.0, atol=1e-12)
    for m, qq in zip(flat, q.reshape(-1, 4)):
        back = matrix_to_quat(m)
        qn = qq / np.linalg.norm(qq)
        np.testing.assert_allclose(back, qn if qn[0] >= 0 else -qn, atol=1e-9)


def test_a_quarter_turn_about_z():
    c = np.sqrt(0.5)
    np.testing.assert_allclose(quat_to_matrix([c, 0, 0, c]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)

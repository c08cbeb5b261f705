"""The shared post-grasp script: close, back out, then carry to the goal in the carry orientation, going
around the person's hand where the straight way would pass through it."""

from __future__ import annotations

import numpy as np

from genh2r_plugin.geometry import make_pose, quat_to_matrix
from genh2r_plugin.post_grasp import CARRY_ROTATION, GRIPPER_CLOSE, PostGrasp

GOAL = np.array([0.61, -0.2, 1.25])


def _world_step(tcp: np.ndarray, action: np.ndarray) -> np.ndarray:
    return tcp[:3, :3] @ action[:3]


def test_it_closes_then_backs_out_along_the_approach_axis():
    pg, tcp = PostGrasp(), make_pose(quat_to_matrix([0.9, 0.1, 0.3, 0.2]), [0.4, 0.1, 1.2])
    for k in range(pg.close_steps):
        np.testing.assert_array_equal(pg.action(tcp, k), [0, 0, 0, 0, 0, 0, GRIPPER_CLOSE])
    back = pg.action(tcp, pg.close_steps)
    np.testing.assert_allclose(back[:6], [0, 0, -pg.carry_step, 0, 0, 0], atol=1e-7)
    fast = PostGrasp(carry_step=0.05, retreat_step=0.03)  # the experts' (PlannerConfig.post_grasp)
    np.testing.assert_allclose(fast.action(tcp, fast.close_steps)[:3], [0, 0, -0.03], atol=1e-7)
    carry = fast.action(tcp, fast.close_steps + fast.retreat_steps)
    np.testing.assert_allclose(np.linalg.norm(carry[:3]), 0.05, atol=1e-6)


def test_the_carry_goes_to_the_goal_turning_toward_the_carry_orientation():
    pg = PostGrasp()
    k = pg.close_steps + pg.retreat_steps
    tcp = make_pose(quat_to_matrix([0.3, 0.8, 0.1, 0.5]), [0.3, 0.2, 1.1])
    action = pg.action(tcp, k)
    move = _world_step(tcp, action)
    np.testing.assert_allclose(np.linalg.norm(move), pg.carry_step, atol=1e-6)
    assert move @ (GOAL - tcp[:3, 3]) / np.linalg.norm(GOAL - tcp[:3, 3]) > 0.99 * pg.carry_step
    target = np.asarray(CARRY_ROTATION)
    before = np.arccos(np.clip((np.trace(tcp[:3, :3].T @ target) - 1) / 2, -1, 1))
    from scipy.spatial.transform import Rotation

    turned = tcp[:3, :3] @ Rotation.from_rotvec(action[3:6]).as_matrix()
    after = np.arccos(np.clip((np.trace(turned.T @ target) - 1) / 2, -1, 1))
    assert after < before - 0.4  # 30 degrees a step toward it
    kept = PostGrasp(carry_rotation=None).action(tcp, k)
    np.testing.assert_allclose(kept[3:6], 0, atol=1e-6)  # the grasp's orientation, as before


def test_the_carry_steps_around_a_hand_in_its_way_and_ignores_one_behind():
    pg = PostGrasp()
    k = pg.close_steps + pg.retreat_steps
    tcp = make_pose(np.eye(3), [0.3, -0.2, 1.25])  # the goal straight along +x, 31 cm away
    hand = np.array([0.42, -0.15, 1.25])  # 12 cm ahead, 5 cm to the side of the way
    move = _world_step(tcp, pg.action(tcp, k, hand))
    np.testing.assert_allclose(move, [0, -pg.carry_step, 0], atol=1e-6)  # sideways, away from the hand
    np.testing.assert_allclose(pg.action(tcp, k, hand)[3:6], 0, atol=1e-6)  # not turning near the hand
    behind = np.array([0.2, -0.15, 1.25])
    np.testing.assert_allclose(pg.action(tcp, k, behind), pg.action(tcp, k))
    far = np.array([0.42, 0.1, 1.25])  # 30 cm off the way
    np.testing.assert_allclose(pg.action(tcp, k, far), pg.action(tcp, k))
    through = np.array([0.42, -0.2, 1.25])  # on the way itself: over it
    np.testing.assert_allclose(_world_step(tcp, pg.action(tcp, k, through)), [0, 0, pg.carry_step], atol=1e-6)

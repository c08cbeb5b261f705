"""The privileged planners: trajectory optimisation clears obstacles, paths are resampled evenly, and
the landmark and destination experts take an object from the hand on an easy scene."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from genh2r_plugin.demos import DEFAULT_GRASP_CHOICE, DEFAULT_LABEL_REACH
from genh2r_plugin.demos.ik import ArmIK
from genh2r_plugin.demos.optimizer import Obstacle, RobotPoints, clearance, optimize_path, resample_path
from genh2r_plugin.demos.planners import HandoverPlanner, PlannerConfig
from genh2r_plugin.geometry import make_pose
from genh2r_plugin.scenes.trajectories import object_pose_at
from genh2r_plugin.sim.rules import Outcome

# version 4's planning expert (it follows its optimised plan; its labels step along the path): the tests of
# the plan, the replanning and the path labels name it; the default is the reactive expert (versions 5 to 7)
PLANNING = {"act_by_label": False, "label_reach": "path"}


def test_resample_path_has_constant_steps():
    path = np.array([[0.0] * 7, [0.2] * 7, [1.0] * 7])  # uneven segments along one line, length sqrt(7)
    out = resample_path(path, 0.3)
    steps = np.linalg.norm(np.diff(np.concatenate([path[:1], out]), axis=0), axis=1)
    np.testing.assert_allclose(steps[:-1], 0.3, atol=1e-9)
    assert 0 < steps[-1] <= 0.3
    np.testing.assert_allclose(out[-1], path[-1])


def test_optimizer_moves_the_arm_around_an_obstacle(simple_env):
    simple_env.reset(options={"scene_index": 4})
    ik = ArmIK(simple_env)
    points = RobotPoints(simple_env, ik)
    q0 = simple_env.unwrapped.agent.robot.get_qpos()[0].numpy().astype(np.float64)[:7]
    q1 = q0.copy()
    q1[0] += 0.8  # swing the arm sideways
    mid = points.world((q0 + q1) / 2)
    hand_mid = mid[points.link_idx == ik.link_names.index("panda_hand")].mean(axis=0)
    box = Obstacle(None, make_pose(translation=hand_mid), box_half=np.array([0.05, 0.05, 0.05]))
    lower, upper = np.full(7, -2.9), np.full(7, 2.9)
    straight = np.linspace(q0, q1, 12)
    before = min(box.distance(points.world(q)).min() for q in straight)
    path, clearance = optimize_path(points, q0, q1, [box], lower, upper, iterations=60)
    assert before < 0.0  # the straight path goes through the box
    assert clearance > before + 0.02  # the optimised one clears it by much more
    np.testing.assert_allclose(path[0], q0)
    np.testing.assert_allclose(path[-1], q1)


def test_robot_points_follow_forward_kinematics_and_their_jacobian_is_the_slope(simple_env):
    simple_env.reset(options={"scene_index": 4})
    ik = ArmIK(simple_env)
    points = RobotPoints(simple_env, ik)
    q = simple_env.unwrapped.agent.robot.get_qpos()[0].numpy().astype(np.float64)[:7] + 0.1
    pts, jac = points.world(q, jacobian=True)
    np.testing.assert_array_equal(pts, points.world(q))
    # the hand's points move rigidly with the TCP (the hand and the TCP are fixed to each other)
    hand = points.link_idx == ik.link_names.index("panda_hand")
    tcp0, tcp1 = ik.fk(q), ik.fk(q + 0.05)
    moved = (tcp1 @ np.linalg.inv(tcp0))[:3] @ np.c_[pts[hand], np.ones(hand.sum())].T
    np.testing.assert_allclose(moved.T, points.world(q + 0.05)[hand], atol=1e-9)
    eps = 1e-3  # link poses come out of SAPIEN in float32: a smaller step measures its rounding
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        slope = (points.world(q + dq) - points.world(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], slope, atol=2e-4)


def test_robot_points_lie_on_the_simulators_collision_shapes_with_the_fingers_open(simple_env):
    """Each link's points, placed by the IK model at the arm's joints now, lie on that link's collision
    shapes where the simulator has them (the open gripper's fingers included: the model's finger joints at 0
    put them 4 cm in, on a closed gripper, and the hand guard missed their outer sides)."""
    from mani_skill.utils.geometry.trimesh_utils import get_component_mesh
    from scipy.spatial import cKDTree

    simple_env.reset(options={"scene_index": 4})
    u = simple_env.unwrapped
    assert np.allclose(u.agent.robot.get_qpos()[0, 7:].numpy(), 0.04)  # the gripper starts open
    ik = ArmIK(simple_env)
    points = RobotPoints(simple_env, ik)
    world = points.world(u.agent.robot.get_qpos()[0].numpy().astype(np.float64)[:7])
    names = ik.link_names
    for link in u.agent.robot.links:
        if link.name not in names or not (points.link_idx == names.index(link.name)).any():
            continue
        surface = get_component_mesh(link._objs[0], to_world_frame=True).sample(20_000, seed=0)
        on_link = world[points.link_idx == names.index(link.name)]
        gap, _ = cKDTree(surface).query(on_link)  # to a dense sample of the surface: within its spacing
        assert gap.max() < 0.004, (link.name, gap.max())
    assert points.finger.sum() > 0
    closing = np.r_[u.agent.robot.get_qpos()[0].numpy().astype(np.float64)[:7], 0.03, 0.03]  # all 9 joints
    moved = np.linalg.norm(points.world(closing) - world, axis=1)  # fingers 1 cm in each: only they move
    np.testing.assert_allclose(moved[points.finger], 0.01, atol=1e-5)
    np.testing.assert_allclose(moved[~points.finger], 0.0, atol=1e-9)


@pytest.mark.parametrize(
    "kind, planning", [("landmark", False), ("destination", False), ("destination", True)]
)
def test_planner_takes_the_object_on_an_easy_scene(simple_env, kind, planning):
    simple_env.reset(options={"scene_index": 4})
    planner = HandoverPlanner(simple_env, PlannerConfig(kind, **(PLANNING if planning else {})))
    for _ in range(100):
        _, _, term, trunc, info = simple_env.step(planner.act())
        if term or trunc:
            break
    assert int(info["outcome"]) == Outcome.SUCCESS
    assert planner.plan_count == (1 if planning else 0)  # destination plans once; the reactive expert never


def test_unknown_planner_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown planner 'oracle'.*allowed"):
        PlannerConfig("oracle")


def test_obstacle_distance_is_exact_near_and_a_lower_bound_far():
    from genh2r_plugin.demos.optimizer import mesh_obstacle
    from genh2r_plugin.scenes import make_scene
    from genh2r_plugin.scenes.hand import hand_mesh
    from genh2r_plugin.scenes.sdf import SignedDistance

    mesh = hand_mesh(make_scene("t0_test", 3).hand)
    pose = make_pose(np.eye(3)[[1, 2, 0]], [0.4, 0.1, 1.0])
    obstacle = mesh_obstacle(mesh, pose)
    local = np.random.default_rng(1).uniform(mesh.bounds[0] - 0.1, mesh.bounds[1] + 0.1, (4000, 3))
    world = local @ pose[:3, :3].T + pose[:3, 3]
    d, g = obstacle.distance_and_gradient(world, cutoff=0.03)
    ref, ref_g = SignedDistance(mesh).distance_and_gradient(local)
    near = d < 0.03
    assert near.sum() > 100 and (~near).sum() > 100
    np.testing.assert_allclose(d[near], ref[near], atol=1e-6)
    np.testing.assert_allclose(g[near], ref_g[near] @ pose[:3, :3].T, atol=1e-6)  # back in the world frame
    assert np.all(d[~near] <= ref[~near] + 1e-6)  # the box bound never claims more clearance


def test_box_obstacle_gradient_is_the_distance_slope():
    box = Obstacle(None, make_pose(translation=[0.6, 0.3, 0.9]), box_half=np.array([0.6, 0.45, 0.02]))
    pts = np.random.default_rng(2).uniform([-0.2, -0.4, 0.8], [1.4, 1.0, 1.0], (2000, 3))
    d, g = box.distance_and_gradient(pts, cutoff=0.03)
    np.testing.assert_allclose(d, box.distance(pts), atol=1e-9)
    eps = 1e-6
    fd = np.stack(
        [(box.distance(pts + eps * e) - box.distance(pts - eps * e)) / (2 * eps) for e in np.eye(3)], 1
    )
    assert np.percentile(np.linalg.norm(g - fd, axis=1), 99) < 1e-4


def test_a_grasp_whose_arm_would_touch_the_hand_is_skipped(t0_env):
    from genh2r_plugin.demos.planners import select_grasp
    from genh2r_plugin.scenes.trajectories import object_pose_at

    t0_env.reset(options={"scene_index": 0})
    u = t0_env.unwrapped
    spec, ik = u.scene_specs[0], ArmIK(t0_env)
    q0 = u.agent.robot.get_qpos()[0].numpy().astype(np.float64)
    args = (object_pose_at(spec.trajectory, 0.0), spec.object_id, spec.hand, u.tcp_world_pose(0), ik, q0, 0.1)
    first_grasp, first_q = select_grasp(*args)

    def clear_of(q, fingers=True):  # the nearest candidate's stand-off touches the hand; no other one
        return 0.0 if np.allclose(q[:7], first_q[:7]) else 1.0

    grasp, q = select_grasp(*args, clear_of=clear_of, min_clearance=0.015)
    assert not np.allclose(grasp, first_grasp) and clear_of(q) == 1.0
    assert select_grasp(*args, clear_of=lambda q, fingers=True: 0.0, min_clearance=0.015) is None
    # none clear enough: the clearest one, if it clears a third of the margin (the first candidate here)
    calls = []

    def first_is_clearest(q, fingers=True):  # called for the stand-off and the grasp of each candidate
        calls.append(q)
        return 0.01 if len(calls) <= 2 else 0.004

    grasp, q = select_grasp(*args, clear_of=first_is_clearest, min_clearance=0.015)
    assert np.allclose(grasp, first_grasp) and len(calls) > 2  # every candidate was tried first


def test_the_planner_stops_following_a_plan_that_the_hand_has_moved_into(t0_env, monkeypatch):
    from genh2r_plugin.demos import planners

    t0_env.reset(options={"scene_index": 0})
    planner = HandoverPlanner(t0_env, PlannerConfig("landmark", **PLANNING))
    planner.act()
    assert planner.waypoints and planner.grasp_in_object is not None
    # nothing reachable now, and the remaining path comes within 1.5 cm of where the hand will be
    monkeypatch.setattr(planners, "select_grasp", lambda *a, **k: None)
    monkeypatch.setattr(planner, "_hand_clearance", lambda obj_pose: lambda q, fingers=True: 0.005)
    planner.grasp_in_object = None  # as if the current grasp went out of reach
    planner._plan()
    assert planner.waypoints == [] and planner.grasp_in_object is None
    np.testing.assert_array_equal(planner.act(), [0, 0, 0, 0, 0, 0, 1.0])  # it waits, gripper open


def test_the_planner_backs_away_when_the_hand_will_be_where_the_arm_goes_next(t0_env, monkeypatch):
    t0_env.reset(options={"scene_index": 0})
    planner = HandoverPlanner(t0_env, PlannerConfig("landmark", **PLANNING))
    planner.act()
    assert planner.waypoints
    tcp = t0_env.unwrapped.tcp_world_pose(0)
    # the hand, one step from now, right where the TCP's next waypoint is (3 cm ahead of it)
    ahead = planner.ik.fk(planner.waypoints[0])[:3, 3]
    ahead = tcp[:3, 3] + 0.03 * (ahead - tcp[:3, 3]) / max(np.linalg.norm(ahead - tcp[:3, 3]), 1e-9)
    box = Obstacle(None, make_pose(translation=ahead), box_half=np.array([0.02, 0.02, 0.02]))
    monkeypatch.setattr(planner, "_hand_next_step", lambda: box)
    action = planner.act()
    assert planner.guard_count == 1 and planner.waypoints == [] and planner.replan_now
    move = tcp[:3, :3] @ action[:3]  # the action's translation, in the world frame
    d, g = clearance([box], planner.points.world(planner._joints()), 0.2)
    assert np.linalg.norm(move) > 0.01 and move @ g[np.argmin(d)] > 0  # away from the hand, where nearest
    assert action[6] == 1.0  # the gripper stays open
    monkeypatch.setattr(
        planner, "_hand_next_step", lambda: replace(box, pose=make_pose(translation=[9, 9, 9]))
    )
    planner.act()  # the hand has gone: it plans again at once and follows the new path
    assert not planner.replan_now and planner.waypoints and planner.guard_count == 1


def test_the_state_based_label_equals_the_expert_where_it_has_just_planned_afresh(simple_env):
    """``label()`` plans from the state alone: where the expert has just replanned to the grasp a fresh
    choice picks, its action is the one the expert executes (the same target, IK seeds, path and guard)."""
    simple_env.reset(options={"scene_index": 0})
    expert = HandoverPlanner(simple_env, PlannerConfig("landmark", **PLANNING))
    compared = 0
    for _ in range(40):
        label = expert.label()
        plans, had_grasp = expert.plan_count, expert.grasp_in_object is not None
        action = expert.act()
        replanned = expert.plan_count > plans and expert.phase == "reach" and expert.waypoints
        same_grasp = label.grasp_in_object is not None and expert.grasp_in_object is not None
        if replanned and same_grasp and np.allclose(label.grasp_in_object, expert.grasp_in_object):
            np.testing.assert_allclose(label.action, action, atol=1e-6)
            compared += 1
        if replanned and not had_grasp:  # the expert chose its grasp afresh
            assert label.phase == "reach" and same_grasp  # a fresh plan is the label's own choice
        *_, term, trunc, _ = simple_env.step(action)
        if term or trunc:
            break
    assert compared >= 2


def test_the_label_reads_its_phase_from_the_state_and_leaves_the_plan_alone(simple_env):
    """The expert's own plan, phase and counters are untouched by ``label()``; at the stand-off of the
    grasp the expert inserts into, the label inserts too, and at the grasp it closes."""
    simple_env.reset(options={"scene_index": 0})
    expert = HandoverPlanner(simple_env, PlannerConfig("landmark", **PLANNING))
    phases = []
    for _ in range(60):
        before = (expert.phase, expert.step, expert.plan_count, len(expert.waypoints), expert.counter)
        label = expert.label()
        assert (expert.phase, expert.step, expert.plan_count, len(expert.waypoints), expert.counter) == before
        action = expert.act()
        if expert.phase == "insert":
            phases.append(label.phase)
        *_, term, trunc, _ = simple_env.step(action)
        if term or trunc or action[6] < 0:
            break
    assert phases and phases.count("insert") >= len(phases) - 1, phases


def test_where_no_grasp_is_reachable_the_label_heads_back_to_the_ready_pose(simple_env, monkeypatch):
    """A learner that drifted where nothing is reachable is told to go back where plans start (a quarter
    of DAgger's labels were "stand still" there, and the policy learnt to stop); at the ready pose: wait."""
    simple_env.reset(options={"scene_index": 0})
    expert = HandoverPlanner(simple_env, PlannerConfig("landmark"))
    monkeypatch.setattr(expert, "_fresh_choice", lambda *a, **k: None)
    monkeypatch.setattr(expert, "_guard_action", lambda *a, **k: None)
    at_ready = expert.label()
    assert at_ready.phase == "wait" and np.allclose(at_ready.action, [0, 0, 0, 0, 0, 0, 1])
    for _ in range(4):  # drift 16 cm along the approach axis
        simple_env.step(np.array([0, 0, 0.04, 0, 0, 0, 1.0], np.float32))
    u = simple_env.unwrapped
    before = np.linalg.norm(u.tcp_world_pose(0)[:3, 3] - expert._ready_tcp[:3, 3])
    label = expert.label()
    assert label.phase == "wait" and label.action[6] == 1.0 and np.linalg.norm(label.action[:3]) > 0.02
    for _ in range(3):
        simple_env.step(expert.label().action)
    after = np.linalg.norm(u.tcp_world_pose(0)[:3, 3] - expert._ready_tcp[:3, 3])
    assert after < before - 0.05, (before, after)


def test_a_label_with_a_longer_lead_steps_further_along_the_same_fresh_path(simple_env):
    """``label_lead=2`` steps to the fresh path's second waypoint: the same grasp and phase as the first's,
    a longer step (about what the planning expert executes); a lead below 1 is refused."""
    simple_env.reset(options={"scene_index": 0})
    first = HandoverPlanner(simple_env, PlannerConfig("landmark", **PLANNING)).label()
    second = HandoverPlanner(simple_env, PlannerConfig("landmark", label_lead=2, **PLANNING)).label()
    assert first.phase == second.phase == "reach"
    np.testing.assert_allclose(first.grasp_in_object, second.grasp_in_object)
    assert np.linalg.norm(second.action[:3]) > 1.3 * np.linalg.norm(first.action[:3])
    with pytest.raises(ValueError, match="label_lead must be >= 1"):
        PlannerConfig("landmark", label_lead=0)


def test_a_straight_reach_label_steps_toward_the_same_grasps_standoff(simple_env):
    """``label_reach="straight"``: the same grasp and phase as the path's label, a step of at most
    ``straight_step`` straight toward that grasp's stand-off (no joint path); an unknown mode is refused."""
    simple_env.reset(options={"scene_index": 0})
    path = HandoverPlanner(simple_env, PlannerConfig("landmark", **PLANNING)).label()
    cfg = PlannerConfig("landmark", label_reach="straight")
    expert = HandoverPlanner(simple_env, cfg)
    straight = expert.label()
    assert path.phase == straight.phase == "reach"
    np.testing.assert_allclose(path.grasp_in_object, straight.grasp_in_object)
    u = simple_env.unwrapped
    tcp = u.tcp_world_pose(0)
    planned_for = object_pose_at(u.scene_specs[0].trajectory, expert._target_time())  # 0.65 s ahead
    pre = planned_for @ straight.grasp_in_object @ make_pose(translation=[0, 0, -cfg.standoff])
    toward = np.linalg.inv(tcp)[:3, :3] @ (pre[:3, 3] - tcp[:3, 3])  # the stand-off in the TCP frame
    assert np.linalg.norm(straight.action[:3]) == pytest.approx(cfg.straight_step, rel=1e-4)
    cosine = straight.action[:3] @ toward / np.linalg.norm(straight.action[:3]) / np.linalg.norm(toward)
    assert cosine > 0.999
    with pytest.raises(ValueError, match="unknown label_reach 'curved'"):
        PlannerConfig("landmark", label_reach="curved")


def test_an_along_reach_label_turns_in_proportion_to_its_step(simple_env):
    """``label_reach="along"``: the straight label's step, with its turn shortened by the factor its
    translation was (the gripper turns across the whole approach, not by the 30 degree bound in its first
    steps); where the stand-off is within one step, the two labels are the same."""
    from genh2r_plugin.geometry import MAX_DELTA_ROT, axis_angle_to_matrix, bounded_action, egocentric_delta

    simple_env.reset(options={"scene_index": 0})
    straight = HandoverPlanner(simple_env, PlannerConfig("landmark", label_reach="straight")).label()
    along = HandoverPlanner(simple_env, PlannerConfig("landmark", label_reach="along")).label()
    assert straight.phase == along.phase == "reach"
    np.testing.assert_allclose(along.grasp_in_object, straight.grasp_in_object)
    np.testing.assert_allclose(along.action[:3], straight.action[:3], atol=1e-6)
    assert np.linalg.norm(along.action[3:6]) < np.linalg.norm(straight.action[3:6])

    tcp = make_pose()
    target = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 1.0])), [0.0, 0.0, 0.3])  # 30 cm, 57 deg
    whole = egocentric_delta(tcp, target)
    first = bounded_action(tcp, target, 1.0, max_pos=0.03)
    proportional = bounded_action(tcp, target, 1.0, max_pos=0.03, turn_with_step=True)
    assert np.linalg.norm(first[3:6]) == pytest.approx(MAX_DELTA_ROT, rel=1e-5)
    np.testing.assert_allclose(proportional[3:6], whole[3:] * 0.1, rtol=1e-5)
    near = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 0.2])), [0.0, 0.0, 0.02])
    within = bounded_action(tcp, near, 1.0, max_pos=0.03, turn_with_step=True)
    np.testing.assert_allclose(within, bounded_action(tcp, near, 1.0, max_pos=0.03))


def test_passed_over_names_why_a_grasp_is_no_longer_the_labels_choice(simple_env):
    """``HandoverPlanner.passed_over``: the label's own grasp is still valid (it only ranks, "scores_worse"
    where another is chosen); turned to approach from beyond the robot's side it is "off_side"; moved out
    of the arm's reach its stand-off's IK fails; found by another fallback than the choice, "stage"."""
    from genh2r_plugin.demos.planners import SWITCH_CAUSES
    from genh2r_plugin.geometry import axis_angle_to_matrix

    simple_env.reset(options={"scene_index": 0})
    expert = HandoverPlanner(simple_env, PlannerConfig("landmark"))
    label = expert.label()
    assert label.phase == "reach" and label.stage in {s.name for s in expert.fallback_stages()}
    grasp = label.grasp_in_object
    assert expert.passed_over(grasp, label.stage, label.stage) == "scores_worse"
    other = next(s.name for s in expert.fallback_stages() if s.name != label.stage)
    assert expert.passed_over(grasp, other, label.stage) == "stage"
    # the same grasp, approaching along the opposite direction (a half-turn about its closing axis)
    flipped = grasp @ make_pose(axis_angle_to_matrix(np.array([np.pi, 0.0, 0.0])))
    assert expert.passed_over(flipped, label.stage, label.stage) == "off_side"
    far = grasp @ make_pose(translation=[0.0, 0.0, 3.0])  # 3 m on along its approach: beyond the arm
    assert expert.passed_over(far, label.stage, label.stage) == "standoff_ik"
    assert set(SWITCH_CAUSES) >= {"stage", "off_side", "standoff_ik", "scores_worse"}


def test_a_clear_reach_label_turns_away_from_the_hand_smoothly(simple_env):
    """``label_reach="clear"``: the straight step where the arm is far from the hand; near it, the step
    loses its component into the hand and gains one away from it, by weights that grow continuously
    (a hand 1 mm nearer changes the step by a fraction of a millimetre, not by the guard's 3 cm)."""
    from genh2r_plugin.demos import planners

    simple_env.reset(options={"scene_index": 0})
    straight = HandoverPlanner(simple_env, PlannerConfig("landmark", label_reach="straight"))
    clear = HandoverPlanner(simple_env, PlannerConfig("landmark", label_reach="clear"))
    np.testing.assert_allclose(clear.label().action, straight.label().action, atol=1e-6)  # far from it
    u = simple_env.unwrapped
    tcp, q = u.tcp_world_pose(0), u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    pre = make_pose(tcp[:3, :3], tcp[:3, 3] + np.array([0.0, 0.0, 0.1]))  # the stand-off 10 cm up

    class HandAt:  # a flat hand surface below the arm's lowest point, its outward normal up
        def __init__(self, gap: float):
            self.gap = gap

        def distance_and_gradient(self, pts, cutoff):
            floor = clear.points.world(q[:7])[:, 2].min() - self.gap
            return pts[:, 2] - floor, np.tile([0.0, 0.0, 1.0], (len(pts), 1))

    def step(gap: float) -> np.ndarray:
        original = clear._hand_next_step
        clear._hand_next_step = lambda: HandAt(gap)
        try:
            return clear._around_hand(tcp, pre, q)[:3, 3] - tcp[:3, 3]
        finally:
            clear._hand_next_step = original

    far, near, nearer = step(0.2), step(0.03), step(0.029)
    np.testing.assert_allclose(far, [0, 0, clear.cfg.straight_step], atol=1e-9)
    assert near[2] > far[2]  # pushed further away (up) than the straight step
    assert np.linalg.norm(nearer - near) < 1e-3
    down = make_pose(tcp[:3, :3], tcp[:3, 3] - np.array([0.0, 0.0, 0.1]))  # the stand-off through the hand
    original = clear._hand_next_step
    clear._hand_next_step = lambda: HandAt(0.01)
    try:
        assert (clear._around_hand(tcp, down, q)[:3, 3] - tcp[:3, 3])[2] > -0.005
    finally:
        clear._hand_next_step = original
    assert "clear" in planners.LABEL_REACH


def test_the_guard_with_guard_step_checks_where_the_step_takes_the_arm(simple_env):
    """``guard_step``: a reach step that would carry the arm into the hand is caught before it is taken.
    A flat hand 3 cm below the gripper is clear of the arm where it is (version 5's check) and not of the
    arm 3 cm lower (its IK, which reaches the stepped TCP pose); the back-away points up, away from it."""
    from genh2r_plugin.geometry import bounded_action

    simple_env.reset(options={"scene_index": 0})
    expert = HandoverPlanner(simple_env, PlannerConfig("landmark", guard_step=True, step_clearance=0.025))
    u = simple_env.unwrapped
    tcp, q = u.tcp_world_pose(0), u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    gripper = expert.points.finger | (expert.points.link_idx == expert.ik.link_names.index("panda_hand"))
    floor = expert.points.world(q[:7])[gripper, 2].min() - 0.03

    class HandBelow:  # a flat surface under the gripper, its outward normal up; the rest of the arm far
        def distance_and_gradient(self, pts, cutoff):
            return np.where(gripper, pts[:, 2] - floor, 1.0), np.tile([0.0, 0.0, 1.0], (len(pts), 1))

    expert._hand_next_step = lambda: HandBelow()
    down = bounded_action(tcp, make_pose(tcp[:3, :3], tcp[:3, 3] - [0.0, 0.0, 0.1]), 1.0, max_pos=0.03)
    q_next = expert._stepped_joints(tcp, down, q)
    assert q_next is not None
    np.testing.assert_allclose(expert.ik.fk(q_next)[:3, 3], tcp[:3, 3] - [0.0, 0.0, 0.03], atol=2e-3)
    assert expert._guard_action(tcp, None) is None  # where the arm is: 3 cm clear
    back = expert._guard_action(tcp, q_next)
    assert back is not None
    assert (tcp[:3, :3] @ back[:3])[2] == pytest.approx(expert.cfg.back_away, abs=1e-3)


def test_the_carry_guard_backs_away_from_the_hand_with_the_gripper_closed(simple_env):
    """``carry_guard``: in the carry (after the close and the retreat) a step whose arm would come within the
    clearance of the hand becomes the guard's back-away, gripper closed; a clear step is the script's."""
    from genh2r_plugin.post_grasp import GRIPPER_CLOSE

    class Hand:  # every robot point at ``d`` metres from the hand, its outward normal up
        def __init__(self, d):
            self.d = d

        def distance_and_gradient(self, pts, cutoff):
            return np.full(len(pts), self.d), np.tile([0.0, 0.0, 1.0], (len(pts), 1))

    simple_env.reset(options={"scene_index": 0})
    tcp = simple_env.unwrapped.tcp_world_pose(0)
    actions = {}
    for guarded, d in ((True, 0.01), (True, 1.0), (False, 0.01)):
        expert = HandoverPlanner(simple_env, PlannerConfig("landmark", carry_guard=guarded))
        script = expert.cfg.post_grasp
        expert.phase, expert.counter = "post_grasp", script.close_steps + script.retreat_steps
        expert.hand_center = None
        expert._hand_next_step = lambda d=d: Hand(d)
        actions[guarded, d] = expert.act()
    carry = script.action(tcp, script.close_steps + script.retreat_steps)
    np.testing.assert_allclose(actions[True, 1.0], carry)
    np.testing.assert_allclose(actions[False, 0.01], carry)
    back = actions[True, 0.01]
    assert back[6] == GRIPPER_CLOSE
    assert (tcp[:3, :3] @ back[:3])[2] == pytest.approx(expert.cfg.back_away, abs=1e-3)  # up, off the hand


def test_a_planner_acting_by_label_executes_its_state_based_label(simple_env):
    """``act_by_label``: each step before the close the action is the label of the state (computed by
    the planner, or handed in), and the planner's phase and grasp follow the label's."""
    simple_env.reset(options={"scene_index": 0})
    cfg = PlannerConfig("landmark", label_reach="straight", act_by_label=True)
    expert = HandoverPlanner(simple_env, cfg)
    for _ in range(3):
        label = expert.label()
        action = expert.act()
        np.testing.assert_allclose(action, label.action)
        assert expert.phase == "reach" and expert.grasp_in_object is not None
        np.testing.assert_array_equal(expert.act(label), label.action)
        simple_env.step(action)


def test_a_larger_turn_weight_chooses_a_grasp_nearer_the_grippers_orientation(simple_env):
    """``select_grasp``'s ``turn_weight`` (``PlannerConfig.grasp_turn_weight``): candidates are ranked by
    distance plus that many metres a radian of turn, so a larger weight picks a reachable grasp that turns
    the gripper no more; a negative weight is refused."""
    from genh2r_plugin.demos.planners import select_grasp

    simple_env.reset(options={"scene_index": 0})
    env = simple_env.unwrapped
    spec, tcp, obj = env.scene_specs[0], env.tcp_world_pose(0), env.object_world_pose(0)
    ik, q0 = ArmIK(simple_env), env.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    turns = []
    for weight in (0.0, 0.1, 10.0):
        grasp, _ = select_grasp(obj, spec.object_id, spec.hand, tcp, ik, q0, 0.1, turn_weight=weight)
        cos = (np.trace(tcp[:3, :3].T @ grasp[:3, :3]) - 1) / 2
        turns.append(float(np.arccos(np.clip(cos, -1, 1))))
    assert turns[2] <= turns[1] <= turns[0] and turns[2] < turns[0] - 0.1  # by position only: > 5° more
    with pytest.raises(ValueError, match="grasp_turn_weight must be >= 0"):
        PlannerConfig("landmark", grasp_turn_weight=-0.1)


def _step_toward(tcp: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The TCP after a straight reach label's step toward ``target`` (bounded_action, then applied)."""
    from genh2r_plugin.geometry import axis_angle_to_matrix, bounded_action

    action = bounded_action(tcp, target, 1.0, max_pos=PlannerConfig.straight_step).astype(np.float64)
    return tcp @ make_pose(axis_angle_to_matrix(action[3:6]), action[:3])


def test_measured_by_its_standoff_the_nearest_grasp_stays_nearest_after_a_step_toward_it():
    """``grasp_distances`` with ``score="standoff"`` (the "steady" grasp choice): the reach label's
    straight step toward the nearest grasp's stand-off leaves it the nearest (random grasps and TCPs, a
    still object). Measured by the grasp pose (the "nearest" choice) it need not: grasp A ahead of the TCP
    approaching sideways, B on the line to A's stand-off, 0.5 mm farther; one step and B is nearer."""
    from genh2r_plugin.demos.planners import grasp_distances
    from genh2r_plugin.geometry import axis_angle_to_matrix

    rng = np.random.default_rng(0)
    for _ in range(300):
        turns, places = rng.normal(size=(12, 3)), rng.uniform(-0.1, 0.1, (12, 3))
        grasps = np.stack([make_pose(axis_angle_to_matrix(r), p) for r, p in zip(turns, places)])
        tcp = make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.uniform(-0.3, 0.3, 3))
        for weight in (0.1, 1.0):
            best = int(np.argmin(grasp_distances(grasps, tcp, 0.1, weight, "standoff")))
            stepped = _step_toward(tcp, grasps[best] @ make_pose(translation=[0, 0, -0.1]))
            assert int(np.argmin(grasp_distances(grasps, stepped, 0.1, weight, "standoff"))) == best

    sideways = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # approach axis +y
    a = make_pose(sideways, [0.2, 0.0, 0.0])
    line = (a @ make_pose(translation=[0, 0, -0.1]))[:3, 3] / np.linalg.norm([0.2, 0.1])
    b = make_pose(sideways, 0.2005 * line / np.linalg.norm(line))
    tcp, grasps = make_pose(sideways), np.stack([a, b])
    for score, switches in (("grasp", True), ("standoff", False)):
        best = int(np.argmin(grasp_distances(grasps, tcp, 0.1, 0.1, score)))
        stepped = _step_toward(tcp, grasps[best] @ make_pose(translation=[0, 0, -0.1]))
        assert (int(np.argmin(grasp_distances(grasps, stepped, 0.1, 0.1, score))) != best) == switches


def test_the_grasp_choices_are_named_planner_fields_and_their_bounds_are_checked(simple_env):
    """``GRASP_CHOICES``: "steady" is the experts' own rule since version 7 (PlannerConfig's defaults),
    "nearest" (versions 1-6) a valid config; an unknown name and out-of-range fields are refused.
    ``side_weight`` prefers grasps whose approach axis points away from the robot's base."""
    from genh2r_plugin.demos.planners import GRASP_CHOICES, away_from_hand, grasp_choice_fields, select_grasp

    defaults = PlannerConfig("landmark")
    assert all(getattr(defaults, k) == v for k, v in GRASP_CHOICES[DEFAULT_GRASP_CHOICE].items())
    assert DEFAULT_GRASP_CHOICE == "steady" and defaults.label_reach == DEFAULT_LABEL_REACH == "along"
    for name in GRASP_CHOICES:
        PlannerConfig("landmark", **grasp_choice_fields(name))
    with pytest.raises(ValueError, match="unknown grasp choice 'sticky'"):
        grasp_choice_fields("sticky")
    with pytest.raises(ValueError, match="side_min must be in"):
        PlannerConfig("landmark", side_min=1.0)
    with pytest.raises(ValueError, match="side_weight must be >= 0"):
        PlannerConfig("landmark", side_weight=-1.0)
    with pytest.raises(ValueError, match="away_weight must be >= 0"):
        PlannerConfig("landmark", away_weight=-0.1)
    with pytest.raises(ValueError, match="unknown grasp_score"):
        PlannerConfig("landmark", grasp_score="pose")

    simple_env.reset(options={"scene_index": 0})
    env = simple_env.unwrapped
    spec, tcp, obj = env.scene_specs[0], env.tcp_world_pose(0), env.object_world_pose(0)
    ik, q0 = ArmIK(simple_env), env.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def side(grasp: np.ndarray) -> float:
        toward = grasp[:3, 3] - ik.base_position
        return float(grasp[:3, 2] @ toward / np.linalg.norm(toward))

    sides = []
    for weight in (0.0, 10.0):
        grasp, _ = select_grasp(
            obj, spec.object_id, spec.hand, tcp, ik, q0, 0.1, side_min=0.0, side_weight=weight
        )
        sides.append(side(grasp))
    assert sides[1] >= sides[0] and sides[1] > 0.5

    # away_weight prefers grasps that come in from the side opposite the person's palm
    aways = []
    for weight in (0.0, 10.0):
        grasp, _ = select_grasp(
            obj, spec.object_id, spec.hand, tcp, ik, q0, 0.1, side_min=-1.0, away_weight=weight
        )
        aways.append(float(away_from_hand(grasp[None], obj, spec.hand)[0]))
    assert aways[1] >= aways[0] and aways[1] > 0.5


def test_away_from_hand_is_the_cosine_to_the_palm_direction_in_the_world():
    """The object-to-palm direction turns with the object: a grasp whose approach axis points at the palm
    scores 1, the opposite -1, a perpendicular one 0, whatever the object's pose."""
    from types import SimpleNamespace

    from genh2r_plugin.demos.planners import away_from_hand

    hand = SimpleNamespace(T_obj_hand=make_pose(translation=[0.0, 0.0, 0.07]))  # palm on the object's +z
    turn = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    obj = make_pose(turn, [0.3, -0.2, 1.0])
    palm_dir = turn[:, 2]  # the palm's direction in the world
    side = np.cross(palm_dir, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(palm_dir, side)

    def grasp(approach: np.ndarray, x: np.ndarray) -> np.ndarray:
        return make_pose(np.stack([x, np.cross(approach, x), approach], 1), [0.3, -0.2, 1.1])

    grasps = np.stack([grasp(palm_dir, side), grasp(-palm_dir, side), grasp(up, side)])
    np.testing.assert_allclose(away_from_hand(grasps, obj, hand), [1.0, -1.0, 0.0], atol=1e-12)


def _grasp_around(spec, tcp: np.ndarray, **fields):
    """``HandoverPlanner._grasp_around`` of a landmark expert with ``fields`` in scene ``spec``, the object at
    the origin, without an env."""
    from types import SimpleNamespace

    planner = SimpleNamespace(
        env=SimpleNamespace(scene_specs=[spec]), cfg=PlannerConfig("landmark", **fields)
    )
    return HandoverPlanner._grasp_around(planner, tcp, np.eye(4))


def _index_of(grasps: np.ndarray, grasp: np.ndarray) -> int:
    return int(np.flatnonzero((grasps == grasp).all(axis=(1, 2)))[0])


def test_a_hand_margin_makes_the_insert_prefer_a_grasp_that_keeps_it():
    """``hand_margin``: of the grasps whose insertion corridor holds the TCP, the insert goes for one whose
    gripper keeps the margin from the hand where any does, else as without it; the margins are what the
    scene's hand filter tests (its 6 mm cut, reproduced)."""

    from genh2r_plugin.demos.planners import candidate_grasps, candidate_margins
    from genh2r_plugin.scenes import make_scene
    from genh2r_plugin.scenes.grasps import object_grasps
    from genh2r_plugin.scenes.hand import filter_against_hand, hand_margins

    spec = make_scene("t0_val", 23)  # a scene whose version-7 expert touched the hand while inserting
    grasps = object_grasps(spec.object_id)
    np.testing.assert_array_equal(
        filter_against_hand(grasps, spec.hand), grasps[hand_margins(grasps, spec.hand) > 0.006]
    )
    in_object, margins = (
        candidate_grasps(spec.object_id, spec.hand),
        candidate_margins(spec.object_id, spec.hand),
    )
    assert len(margins) == len(in_object) and margins.min() > 0.006
    short = np.flatnonzero(margins < 0.012)
    assert len(short) and (margins >= 0.012).any()

    def around(margin: float, tcp: np.ndarray):
        return _grasp_around(spec, tcp, hand_margin=margin)

    def margin_of(grasp: np.ndarray) -> float:
        return float(margins[_index_of(in_object, grasp)])

    preferred = 0
    for k in short:  # the TCP 5 cm behind a grasp short of the margin, on its approach axis
        tcp = in_object[k] @ make_pose(translation=[0.0, 0.0, -0.05])
        plain, kept = around(0.0, tcp), around(0.012, tcp)
        assert plain is not None and kept is not None
        if margin_of(kept[0]) < 0.012:  # none in reach keeps it: as without the margin
            np.testing.assert_array_equal(kept[0], plain[0])
        else:
            preferred += margin_of(plain[0]) < 0.012
    assert preferred > 0
    with pytest.raises(ValueError, match=r"hand_margin must be in \[0, 0.05\] metres"):
        PlannerConfig("landmark", hand_margin=-0.01)


def test_the_collision_hand_check_narrows_the_candidates_and_keeps_them_where_none_would_be_left(monkeypatch):
    """``hand_check="collision"``: the candidates (both half turns) are the scene's collision-clear grasps,
    a subset of the default's; where no grasp is collision-clear they are the default's; a bad name fails."""
    from genh2r_plugin.demos import planners
    from genh2r_plugin.scenes import make_scene

    spec = make_scene("t0_val", 0)
    loose = planners.candidate_grasps(spec.object_id, spec.hand)
    strict = planners.candidate_grasps(spec.object_id, spec.hand, "collision")
    assert 0 < len(strict) < len(loose) and len(strict) % 2 == 0
    assert all((loose == g).all(axis=(1, 2)).any() for g in strict)
    assert len(planners.candidate_margins(spec.object_id, spec.hand, "collision")) == len(strict)
    monkeypatch.setattr(planners, "scene_grasps_clear_of_collision", lambda *_: np.zeros((0, 4, 4)))
    planners._checked_scene_grasps.cache_clear()
    np.testing.assert_array_equal(planners.candidate_grasps(spec.object_id, spec.hand, "collision"), loose)
    with pytest.raises(
        ValueError, match=r"unknown hand_check 'mesh'; allowed: \['points', 'collision', 'insert', 'prefer'\]"
    ):
        PlannerConfig("landmark", hand_check="mesh")


def test_the_insert_hand_check_prefers_a_corridor_grasp_whose_real_gripper_keeps_clear():
    """``hand_check="insert"``: the reach's candidates are the scene's, and of the grasps whose insertion
    corridor holds the TCP the insert goes for one that is collision-clear where any is, else as without."""

    from genh2r_plugin.demos import planners
    from genh2r_plugin.scenes import make_scene

    spec = make_scene("t0_val", 23)  # a scene whose version-7 expert touched the hand while inserting
    in_object = planners.candidate_grasps(spec.object_id, spec.hand)
    clear = planners.collision_clear_candidates(spec.object_id, spec.hand)
    strict = planners.candidate_grasps(spec.object_id, spec.hand, "collision")
    assert len(strict) == clear.sum() and all((in_object[clear] == g).all(axis=(1, 2)).any() for g in strict)
    assert clear.any() and not clear.all()

    def around(check: str, tcp: np.ndarray):
        return _grasp_around(spec, tcp, hand_check=check)

    def is_clear(grasp: np.ndarray) -> bool:
        return bool(clear[_index_of(in_object, grasp)])

    preferred = 0
    for k in np.flatnonzero(~clear):  # the TCP 5 cm behind a grasp that is not collision-clear
        tcp = in_object[k] @ make_pose(translation=[0.0, 0.0, -0.05])
        plain, kept = around("points", tcp), around("insert", tcp)
        if is_clear(kept[0]):
            preferred += not is_clear(plain[0])
        else:  # no corridor grasp in reach is collision-clear: as without the check
            np.testing.assert_array_equal(kept[0], plain[0])
    assert preferred > 0


@pytest.mark.parametrize("object_check", [False, True])
def test_the_collision_clear_candidates_are_the_margins_the_real_gripper_keeps(object_check):
    """``collision_clear_candidates`` (the scene's set reused for the first half turn, the early-out test
    for the rest) is exactly ``hand_margins`` over both half turns with the collision shapes, cut at 6 mm."""
    from genh2r_plugin.demos import planners
    from genh2r_plugin.scenes import make_scene
    from genh2r_plugin.scenes.grasps import gripper_collision_points
    from genh2r_plugin.scenes.hand import HAND_CLEARANCE, hand_margins

    for index in (0, 23):
        spec = make_scene("t0_val", index)
        grasps = planners.candidate_grasps(spec.object_id, spec.hand, "points", object_check)
        exact = hand_margins(grasps, spec.hand, gripper_collision_points()) > HAND_CLEARANCE
        clear = planners.collision_clear_candidates(spec.object_id, spec.hand, object_check)
        np.testing.assert_array_equal(clear, exact)
        assert clear.any() and not clear.all()


def test_the_prefer_hand_check_reaches_for_a_collision_clear_grasp_first_and_inserts_as_insert():
    """``hand_check="prefer"``: the fresh choice is the nearest reachable collision-clear grasp, and where
    none is reachable the nearest of the scene's others (where "collision" would find none and wait); the
    insert prefers a collision-clear corridor grasp exactly as "insert" does."""
    from types import SimpleNamespace

    from genh2r_plugin.demos import planners
    from genh2r_plugin.scenes import make_scene

    def fresh(check: str, reachable: set[str]) -> list[str]:
        tried = []

        def among(hand_check, *_):
            tried.append(hand_check)
            return ("grasp", "q") if hand_check in reachable else None

        planner = SimpleNamespace(cfg=PlannerConfig("landmark", hand_check=check), _fresh_choice_among=among)
        found = HandoverPlanner._fresh_choice(planner, np.eye(4), np.zeros(9), np.eye(4))
        return tried + ([] if found is None else ["found"])

    assert fresh("prefer", {"collision", "points"}) == ["collision", "found"]
    assert fresh("prefer", {"points"}) == ["collision", "points", "found"]
    assert fresh("prefer", set()) == ["collision", "points"]
    assert fresh("collision", {"points"}) == ["collision"]
    assert fresh("points", {"points"}) == ["points", "found"]

    spec = make_scene("t0_val", 23)
    in_object = planners.candidate_grasps(spec.object_id, spec.hand)
    np.testing.assert_array_equal(planners.candidate_grasps(spec.object_id, spec.hand, "prefer"), in_object)
    for k in range(0, len(in_object), max(1, len(in_object) // 12)):
        tcp = in_object[k] @ make_pose(translation=[0.0, 0.0, -0.05])
        prefer, insert = (
            _grasp_around(spec, tcp, hand_check="prefer"),
            _grasp_around(spec, tcp, hand_check="insert"),
        )
        np.testing.assert_array_equal(prefer[0], insert[0])


def test_the_object_check_keeps_the_candidates_whose_real_gripper_stays_out_of_the_object():
    """``object_check``: the candidates are those of the scene's whose gripper collision shapes stay out of
    the object (``outside_object``), a subset; the sampler's own point check lets the palm's front in."""
    from genh2r_plugin.demos import planners
    from genh2r_plugin.scenes import make_scene
    from genh2r_plugin.scenes.grasps import outside_object

    spec = make_scene("t0_val", 2)
    loose = planners.candidate_grasps(spec.object_id, spec.hand)
    kept = planners.candidate_grasps(spec.object_id, spec.hand, "points", True)
    outside = outside_object(spec.object_id, loose)
    assert 0 < len(kept) < len(loose) and outside.sum() == len(kept)
    np.testing.assert_array_equal(
        kept[: len(kept) // 2], loose[: len(loose) // 2][outside[: len(loose) // 2]]
    )
    assert PlannerConfig("landmark").object_check is False


@pytest.fixture(scope="module")
def simple_train_env():
    import gymnasium as gym

    env = gym.make("GenH2R-Handover-v0", split="simple_train", camera="raycast")
    yield env
    env.close()


def _label_once_stopped(env, scene: int, cfg: PlannerConfig):
    """The label of ``cfg``'s expert once the person has come to rest, the arm left at the ready pose."""
    from genh2r_plugin.demos.planners import _WAIT

    env.reset(options={"scene_index": scene})
    expert = HandoverPlanner(env, cfg)
    for _ in range(40):  # 5.2 s: a simple scene's person is still after ~3 s
        env.step(_WAIT.copy())
    return expert, expert.label()


def test_the_wide_fallbacks_try_every_candidate_then_any_approach_side(simple_env, simple_train_env):
    """Version 9's last fallbacks: the loose stage tries IK on every candidate, not the nearest MAX_TRIES,
    and a last stage takes any approach side. simple_train 5070 holds the object where the arm's only
    reachable grasps rank beyond MAX_TRIES (version 8 waited 13 s); in 5025 the hand covers the robot's
    side, so none approaches from it (version 8 waited too)."""
    from genh2r_plugin.demos.planners import ANY_SIDE, MAX_TRIES

    simple_env.reset(options={"scene_index": 0})
    wide = HandoverPlanner(simple_env, PlannerConfig("landmark")).fallback_stages()
    narrow = HandoverPlanner(simple_env, PlannerConfig("landmark", wide_fallbacks=False)).fallback_stages()
    assert [s.name for s in narrow] == ["ahead", "now", "now_loose"]
    assert all(s.max_tries == MAX_TRIES and s.side_min == PlannerConfig("landmark").side_min for s in narrow)
    assert [s.name for s in wide] == ["ahead", "now", "now_loose", "now_any_side"]
    assert wide[:2] == narrow[:2] and wide[2] == narrow[2]._replace(max_tries=None)
    assert wide[3].side_min == ANY_SIDE and wide[3].max_tries is None

    for scene, stage in ((5070, "now_loose"), (5025, "now_any_side")):
        _, old = _label_once_stopped(simple_train_env, scene, PlannerConfig("landmark", wide_fallbacks=False))
        assert old.phase == "wait", (scene, old.phase)
        expert, new = _label_once_stopped(simple_train_env, scene, PlannerConfig("landmark"))
        assert new.phase == "reach" and new.stage == stage, (scene, new.phase, new.stage)
        if stage == "now_any_side":
            from genh2r_plugin.demos.planners import approach_side

            aim = new.aim
            assert approach_side(aim[None], expert.ik.base_position)[0] <= expert.cfg.side_min


def test_the_planners_table_is_the_simulators_table(simple_env):
    """The path optimiser's table box (``_obstacles``) is the table the simulator collides with: the same
    top, the same extent (one definition, ``sim.task``'s)."""
    import sapien

    simple_env.reset(options={"scene_index": 0})
    u = simple_env.unwrapped
    table = HandoverPlanner(simple_env, PlannerConfig("landmark"))._obstacles(np.eye(4))[0]
    actor = u.table._objs[0]
    shape = actor.find_component_by_type(sapien.physx.PhysxRigidStaticComponent)
    (box,) = shape.get_collision_shapes()
    np.testing.assert_allclose(table.pose[:3, 3], actor.pose.p, atol=1e-6)
    np.testing.assert_allclose(table.box_half, box.half_size, atol=1e-6)

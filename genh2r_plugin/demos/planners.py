"""The privileged experts: destination, dense and landmark planning (paper section 3.3, supp. A.2).

All three share one sequential step (SPEC section 3): take the object pose to plan for, sort the
scene's candidate grasps by pose distance to the current end effector, try IK from the nearest
(seeded with the current arm configuration) until one reaches both the grasp and its stand-off, and
optimise a joint path there (``optimizer.py``) only for that grasp. They differ in which pose they plan
for and how often:

- destination: once, for the pose where the trajectory ends;
- dense: every control step, for the current pose;
- landmark: every ``period`` steps, for the pose at min(t + period, next endpoint), the endpoints coming
  from the object-pose forecaster (``forecaster.py``), or the scene's true segment ends, or none.

The path is resampled to a constant joint-space step and executed as egocentric end-effector actions;
once at the grasp the shared ``post_grasp.PostGrasp`` script closes the gripper (0.52 s), backs out 9 cm
along the approach axis and carries the object to the goal in 3 cm steps, around the person's hand.
Every reach step is checked against where the hand will be one step later: if the arm's next
configuration would come within ``step_clearance`` of it, the TCP backs away and the expert replans.

``label()`` is the state-based label: the action planned afresh from the current state, with no memory of
an earlier plan (DAgger's and DART's labels). With ``act_by_label`` (the default since experts version 5)
an expert executes it every step instead of its plan: a memoryless, reactive expert, which with the
straight reach label (``label_reach``) steps toward the grasp it chooses afresh from each state, with the
same grasp rule, target pose, fallbacks and hand guard (docs/experts.md). ``act_by_label=False`` is the
planning expert described above (version 4).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..constants import CONTROL_DT
from ..geometry import axis_angle_to_matrix, bounded_action, make_pose
from ..post_grasp import GRIPPER_CLOSE, PostGrasp
from ..scenes.grasps import gripper_collision_points, outside_object
from ..scenes.hand import (
    HAND_CLEARANCE,
    clear_of_hand,
    hand_margins,
    hand_mesh,
    scene_grasps,
    scene_grasps_clear_of_collision,
    scene_grasps_collision_clear,
)
from ..scenes.objects.library import object_mesh
from ..scenes.trajectories import object_pose_at
from ..sim.agent import READY_QPOS
from ..sim.rules import GOAL_CENTER
from ..sim.task import TABLE_BOX_CENTER, TABLE_HALF_SIZE
from . import DEFAULT_CARRY_GUARD, DEFAULT_GRASP_CHOICE, DEFAULT_HAND_CHECK, DEFAULT_LABEL_REACH
from .ik import ArmIK
from .optimizer import Obstacle, RobotPoints, clearance, mesh_obstacle, optimize_path, resample_path

PLANNERS = ("destination", "dense", "landmark")
# why a reach label's target grasp changed from one step to the next (``HandoverPlanner.passed_over``):
# a different fallback found it; the old grasp now approaches from beyond the robot's side cut; its
# stand-off's or its grasp's IK fails; the arm at it would touch the hand; it is still valid and ranks lower
SWITCH_CAUSES = ("stage", "off_side", "standoff_ik", "grasp_ik", "hand", "scores_worse")
# Raised whenever ``HandoverPlanner.label`` changes (a --labels replan dataset never mixes two): 2, where no
# grasp is reachable the label steps toward the ready pose instead of standing still.
LABEL_VERSION = 2
ENDPOINTS = ("forecast", "true", "none")
HAND_CHECKS = ("points", "collision", "insert", "prefer")  # PlannerConfig.hand_check
# how the state-based label reaches for the grasp's stand-off: a step along the optimised joint path
# (``label_lead``), or a straight, bounded step in the TCP's space (a function of where the grasp lies from
# the gripper, which the wrist cloud shows; the path also depends on the arm's joints, which it does not),
# or that straight step deflected smoothly around the hand ("clear": ``HandoverPlanner._around_hand``),
# or the straight step with its turn shortened as its translation is ("along": the gripper turns toward the
# stand-off's orientation across the whole approach instead of in its first steps, where the straight
# label turns by the 30 degree bound while the step is still 3 cm of 40 and a policy hardly turns at all:
# docs/results_dagger.md, section 18)
LABEL_REACH = ("path", "straight", "clear", "along")
STRAIGHT_REACH = ("straight", "clear", "along")  # the reach labels that step in the TCP's space
# where the nearest candidate grasp is measured from the TCP: its grasp pose, or its stand-off (the pose a
# reach step heads for: a straight step toward the nearest stand-off keeps it the nearest while the object
# is still, so the choice does not switch between neighbouring states; docs/results_dagger.md, section 16)
GRASP_SCORES = ("grasp", "standoff")
# named grasp rules (PlannerConfig fields), the recipe field ``grasp_choice``: "nearest", the experts' from
# version 1 to 6 (by the grasp pose, nearly by position, any candidate approaching from the robot's side);
# "steady", the experts' since version 7, chosen so that the target grasp rarely changes between
# consecutive reach steps (21.5 -> 11.4 % on simple_train 9000-9023, the expert's S the same 19 of 24;
# docs/results_dagger.md, section 16)
_STEADY = {
    "grasp_score": "standoff",
    "grasp_turn_weight": 1.0,
    "side_min": 0.0,
    "side_weight": 0.1,
    "away_weight": 0.0,
}
GRASP_CHOICES = {
    "nearest": {
        "grasp_score": "grasp",
        "grasp_turn_weight": 0.1,
        "side_min": 0.2,
        "side_weight": 0.0,
        "away_weight": 0.0,
    },
    "steady": _STEADY,
    # steady with the side cut at a cosine of -0.5: a quarter of the nearest rule's switches left on
    # simple_train 9000-9023 (5.9 %), two thirds on t0_val 0-23 (docs/results_dagger.md, section 16)
    "steady_wide": {**_STEADY, "side_min": -0.5},
    # steady_wide preferring to come in from the side opposite the person's palm (``away_from_hand``): a
    # target a point cloud shows (docs/results_dagger.md, section 17)
    "away": {**_STEADY, "side_min": -0.5, "away_weight": 0.3},
}


def grasp_choice_fields(name: str) -> dict:
    """The PlannerConfig fields of the named grasp rule (GRASP_CHOICES)."""
    if name not in GRASP_CHOICES:
        raise ValueError(f"unknown grasp choice {name!r}; allowed: {list(GRASP_CHOICES)}")
    return dict(GRASP_CHOICES[name])


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = "landmark"
    period: int = 5  # control steps between replans (0.65 s), landmark only
    standoff: float = 0.1  # pre-grasp distance behind the grasp along the approach axis, metres
    # the grasp rule's fields default to DEFAULT_GRASP_CHOICE's (GRASP_CHOICES names the others).
    # grasp_turn_weight: metres a radian of turn weighs against distance when the nearest candidate grasp
    # is chosen (at the nearest rule's 0.1 the choice is nearly by position, so neighbouring states can aim
    # for grasps that differ by tens of degrees: docs/results_dagger.md, section 15).
    # grasp_score: GRASP_SCORES, the nearest grasp by its grasp pose or by its stand-off.
    # side_min, side_weight: a candidate approaches from the robot's side: the cosine between its approach
    # axis and the direction from the robot's base to it is above ``side_min``; ``side_weight`` metres per
    # unit of (1 - cosine) are added to its distance, so a grasp turning away from the robot loses to a
    # neighbour before the cut drops it (the cut alone was the largest cause of target switches: section 16).
    # away_weight: metres per unit of (1 - the cosine between a candidate's approach axis and the
    # object-to-palm direction) added to its distance, a preference for coming in from the side opposite
    # the hand (``away_from_hand``); 0: none.
    grasp_turn_weight: float = GRASP_CHOICES[DEFAULT_GRASP_CHOICE]["grasp_turn_weight"]
    grasp_score: str = GRASP_CHOICES[DEFAULT_GRASP_CHOICE]["grasp_score"]
    side_min: float = GRASP_CHOICES[DEFAULT_GRASP_CHOICE]["side_min"]
    side_weight: float = GRASP_CHOICES[DEFAULT_GRASP_CHOICE]["side_weight"]
    away_weight: float = GRASP_CHOICES[DEFAULT_GRASP_CHOICE]["away_weight"]
    limit_margin: float = 0.2  # radians an IK solution keeps from every joint limit
    # where no fallback finds a grasp among the nearest MAX_TRIES candidates, the last tries every candidate,
    # and then every approach side (fallback_stages; since experts version 9; False: version 8's fallbacks)
    wide_fallbacks: bool = True
    # metres the arm keeps from the person's hand at the stand-off and (less the fingers) at the grasp;
    # 0: not checked
    hand_clearance: float = 0.015
    # every reach step: if the arm's next configuration would come within this of where the hand will be
    # one step later, back the TCP away from the hand by ``back_away`` instead, and replan (0: off).
    # 2.5 cm since experts version 6 (1 cm before)
    step_clearance: float = 0.025
    back_away: float = 0.03
    # a straight or clear reach label: the guard checks the arm where the step would take it (its IK from
    # the joints now), not where it is (since experts version 6; version 5: False with a 1 cm clearance)
    guard_step: bool = True
    resample_step: float = 0.08  # joint-space distance between executed waypoints (supp. eq. 2)
    # the state-based label's insertion corridor: (lateral metres, metres past the stand-off, radians) a
    # TCP may be off a grasp's approach axis and still insert, as ``act`` does from 2 cm of the stand-off
    insert_corridor: tuple[float, float, float] = (0.02, 0.02, 0.3)
    # where no grasp is reachable from the state, the label steps this far toward the ready pose's TCP
    ready_step: float = 0.03
    # the waypoint of the fresh path that the reach label steps to: 1, its first (what ``act`` commands
    # just after a replan); 2 is about the step the planning expert executes, whose plan runs ahead of the
    # arm (its commands are twice a fresh first step: docs/results_dagger.md, section 5)
    label_lead: int = 1
    label_reach: str = DEFAULT_LABEL_REACH  # LABEL_REACH; "straight": versions 5-6; "path": version 4
    straight_step: float = 0.03  # metres a straight reach label commands (the lead-2 labels' median)
    # label_reach "clear": within ``clear_radius`` of the hand the straight step loses its component
    # toward the hand and gains up to ``clear_push`` away from it, both growing smoothly as (1 - d / r)^2
    clear_radius: float = 0.06
    clear_push: float = 0.03
    # landmark foresight is capped at the next endpoint: from the forecaster (the paper's), the scene's
    # true segment ends, or none (the "w/o endpoints" ablation)
    endpoints: str = "forecast"
    # close, back out 9 cm, carry to the goal at 5 cm a step (the policy's script carries at 3): a third of
    # the version-3 landmark expert's t0 timeouts were still carrying at 13 s (docs/expert_table.md)
    post_grasp: PostGrasp = PostGrasp(goal=tuple(map(float, GOAL_CENTER)), carry_step=0.05, retreat_step=0.03)
    # the carry (after the close and the retreat) checks the arm where each step would take it against the
    # hand, as the reach's guard does, and backs away from the hand instead, gripper closed (the default since
    # version 8); False: the script alone, whose detour checks only the TCP's way against the hand's centre
    # seen at the grasp
    carry_guard: bool = DEFAULT_CARRY_GUARD
    # metres the open gripper (and its closing sweep) should keep from the hand at the grasp the insert
    # goes for, beyond the 6 mm every candidate keeps: of the candidates whose corridor holds the TCP, those
    # that keep it first, where any does; 0: off (the experts' default). The reach's choice is left as it
    # is: ranking its candidates by the margin too cost more than it saved on t0_test (docs/experts.md)
    hand_margin: float = 0.0
    # which gripper the candidates keep 6 mm from the hand with (HAND_CHECKS): "points", the scene's own
    # check (``scenes.grasps.gripper_points``, which leaves out the palm's front and parts of the fingers);
    # "collision", also the gripper's collision shapes as the simulator builds them, where any candidate
    # keeps it (``scenes.hand.scene_grasps_clear_of_collision``); "insert", the reach as "points" and the
    # insert preferring, of the grasps whose corridor holds the TCP, one whose collision shapes keep it;
    # "prefer", the reach going for the nearest reachable collision-clear grasp and, where none is
    # reachable, the nearest of the others (not waiting for one), the insert as "insert" (the default since
    # version 8: on t0_val it keeps "points"' successes with a third of its hand contacts, docs/experts.md)
    hand_check: str = DEFAULT_HAND_CHECK
    # the candidates whose gripper's collision shapes stay out of the object, where any does: the sampler
    # checks the gripper's points from 6.5 cm behind the TCP, the palm's front lies 3.7 cm behind it
    object_check: bool = False
    # where no grasp is reachable and hand-clear for the planned pose, try as the label does: seeded also
    # from the ready pose, then the object's pose now, then a quarter of the joint-limit margin (on t0_val
    # 0-23: S 12 -> 18 of 24, hand contact 8 -> 2; scripts/expert_variants.py)
    plan_fallbacks: bool = True
    # execute the state-based label (``label``) each step instead of following a plan: a memoryless,
    # reactive expert whose demonstrations are its own labels (the close, then the same post-grasp script).
    # The experts of version 5; False: version 4's planning experts, which follow their optimised plans
    act_by_label: bool = True

    def __post_init__(self):
        if self.kind not in PLANNERS:
            raise ValueError(f"unknown planner {self.kind!r}; allowed: {list(PLANNERS)}")
        if self.endpoints not in ENDPOINTS:
            raise ValueError(f"unknown endpoints {self.endpoints!r}; allowed: {list(ENDPOINTS)}")
        if self.label_reach not in LABEL_REACH:
            raise ValueError(f"unknown label_reach {self.label_reach!r}; allowed: {list(LABEL_REACH)}")
        if self.label_lead < 1:
            raise ValueError(f"label_lead must be >= 1 (the first waypoint is 1), got {self.label_lead}")
        if self.grasp_score not in GRASP_SCORES:
            raise ValueError(f"unknown grasp_score {self.grasp_score!r}; allowed: {list(GRASP_SCORES)}")
        if not -1.0 <= self.side_min < 1.0:
            raise ValueError(f"side_min must be in [-1, 1) (a cosine), got {self.side_min}")
        if self.side_weight < 0:
            raise ValueError(f"side_weight must be >= 0 (m per unit of 1 - cosine), got {self.side_weight}")
        if self.away_weight < 0:
            raise ValueError(f"away_weight must be >= 0 (m per unit of 1 - cosine), got {self.away_weight}")
        if not 0.0 <= self.hand_margin <= MAX_HAND_MARGIN:
            raise ValueError(
                f"hand_margin must be in [0, {MAX_HAND_MARGIN}] metres (0: off), got {self.hand_margin}"
            )
        if self.hand_check not in HAND_CHECKS:
            raise ValueError(f"unknown hand_check {self.hand_check!r}; allowed: {list(HAND_CHECKS)}")
        if self.grasp_turn_weight < 0:
            raise ValueError(f"grasp_turn_weight must be >= 0 (m a radian), got {self.grasp_turn_weight}")


_WAIT = np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32)  # hold still, gripper open
# a parallel gripper grasps alike turned half about its approach axis (z)
GRIPPER_HALF_TURN = make_pose(np.diag([-1.0, -1.0, 1.0]))
INSERT_STEP = 0.03  # metres per control step from the stand-off into the grasp
AT_GRASP = 0.01  # metres from the grasp at which the insert is done and the gripper closes


def in_insert_corridor(tcp_in_grasps: np.ndarray, standoff: float, corridor) -> np.ndarray:
    """(N,) whether the TCP, given in each grasp's frame (N, 4, 4), lies in that grasp's insertion corridor
    (``PlannerConfig.insert_corridor``: off its approach axis by at most the lateral width, from the
    stand-off plus ``reach`` behind it to the width past it, turned by at most ``turn``)."""
    lateral = np.linalg.norm(tcp_in_grasps[:, :2, 3], axis=1)
    depth = tcp_in_grasps[:, 2, 3]  # < 0: behind the grasp, on its approach axis
    angle = np.arccos(np.clip((np.einsum("nii->n", tcp_in_grasps[:, :3, :3]) - 1) / 2, -1, 1))
    width, reach, turn = corridor
    return (lateral < width) & (depth > -(standoff + reach)) & (depth < width) & (angle < turn)


def standoff_pose(grasp: np.ndarray, standoff: float) -> np.ndarray:
    """The pre-grasp pose ``standoff`` metres behind ``grasp`` along its approach axis."""
    return grasp @ make_pose(translation=[0, 0, -standoff])


def insert_step(tcp: np.ndarray, grasp: np.ndarray) -> np.ndarray:
    """The insert's step (7D, gripper open): at most ``INSERT_STEP`` from ``tcp`` into ``grasp``."""
    return bounded_action(tcp, grasp, 1.0, max_pos=INSERT_STEP)


def reach_step(tcp: np.ndarray, pre: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """A straight reach label's step (7D, gripper open) toward the stand-off ``pre``: at most
    ``straight_step``, its turn shortened with it under ``label_reach`` "along"."""
    return bounded_action(tcp, pre, 1.0, max_pos=cfg.straight_step, turn_with_step=cfg.label_reach == "along")


def goal_step(tcp: np.ndarray, grasp: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The label's step (7D, gripper open) toward one known grasp (``ExpertLabel.aim``, world or any frame
    ``tcp`` is in): inside the grasp's insertion corridor the insert step into it, else the straight reach
    step toward its stand-off (turning with the step under ``label_reach`` "along"). What a policy that
    predicts the grasp executes (``GenH2RConfig.act_toward_goal``): where its prediction is the label's
    aim and the corridor holding the TCP is the aim's, it is the label."""
    if in_insert_corridor((np.linalg.inv(grasp) @ tcp)[None], cfg.standoff, cfg.insert_corridor)[0]:
        return insert_step(tcp, grasp)
    return reach_step(tcp, standoff_pose(grasp, cfg.standoff), cfg)


def candidate_grasps(
    object_id: int, hand_grasp, hand_check: str = "points", object_check: bool = False
) -> np.ndarray:
    """(2N, 4, 4) the scene's hand-clear robot grasps in the object frame, each also turned half about its
    approach axis (the same grasp for a parallel gripper); empty where the scene has none. ``hand_check``
    (HAND_CHECKS) "collision" keeps only those whose gripper's collision shapes keep the 6 mm too, and
    ``object_check`` only those whose collision shapes stay out of the object, each where any is left."""
    grasps = _checked_scene_grasps(object_id, hand_grasp, hand_check, object_check)
    return np.concatenate([grasps, grasps @ GRIPPER_HALF_TURN]) if len(grasps) else grasps


@functools.lru_cache(maxsize=256)
def _checked_scene_grasps(object_id: int, hand_grasp, hand_check: str, object_check: bool) -> np.ndarray:
    """The scene's grasps after the optional checks, once per scene: the expert asks for them every step."""
    grasps = scene_grasps(object_id, hand_grasp)
    if hand_check == "collision":
        strict = scene_grasps_clear_of_collision(object_id, hand_grasp)
        grasps = strict if len(strict) else grasps
    if object_check and len(grasps):
        outside = outside_object(object_id, grasps)
        grasps = grasps[outside] if outside.any() else grasps
    return grasps


@functools.lru_cache(maxsize=64)
def candidate_margins(
    object_id: int, hand_grasp, hand_check: str = "points", object_check: bool = False
) -> np.ndarray:
    """(2N,) metres each of ``candidate_grasps`` keeps from the hand (``scenes.hand.hand_margins``)."""
    return hand_margins(candidate_grasps(object_id, hand_grasp, hand_check, object_check), hand_grasp)


@functools.lru_cache(maxsize=64)
def collision_clear_candidates(object_id: int, hand_grasp, object_check: bool = False) -> np.ndarray:
    """(2N,) whether each of ``candidate_grasps`` (the scene's, ``object_check`` as given) keeps the scene's
    6 mm from the hand with the gripper's collision shapes too (``gripper_collision_points``)."""
    grasps = _checked_scene_grasps(object_id, hand_grasp, "points", object_check)
    if len(grasps) == 0:
        return np.zeros(0, bool)
    gripper = gripper_collision_points()
    # without the object check these are the scene's grasps, whose check the reach's set has made already
    first = (
        clear_of_hand(grasps, hand_grasp, HAND_CLEARANCE, gripper)
        if object_check
        else scene_grasps_collision_clear(object_id, hand_grasp)
    )
    turned = clear_of_hand(grasps @ GRIPPER_HALF_TURN, hand_grasp, HAND_CLEARANCE, gripper)
    return np.concatenate([first, turned])  # in candidate_grasps' order


# metres: the largest ``PlannerConfig.hand_margin`` (at 25 mm no candidate keeps it in 59 of t0_val's first
# 144 scenes; beyond 5 cm it would rank nearly every grasp by its margin alone)
MAX_HAND_MARGIN = 0.05


@dataclass(frozen=True)
class ExpertLabel:
    """The expert's state-based label (``HandoverPlanner.label``): the action, the phase it was read
    from (reach, back_away, wait, insert, close) and the grasp it aims for (object frame; None: none)."""

    action: np.ndarray
    phase: str
    grasp_in_object: np.ndarray | None
    stage: str | None = None  # which fallback found the grasp (``FallbackStage.name``)
    # the grasp the action heads for (world; None: none): the reach steps toward its stand-off (on the
    # landmark's forecast object pose), the insert into it; a goal a learner can predict from the frame
    # and step toward as the label does (``goal_step``)
    aim: np.ndarray | None = None


def grasp_distances(
    world: np.ndarray, tcp_pose: np.ndarray, standoff: float, turn_weight: float, score: str
) -> np.ndarray:
    """(N,) how far each grasp (N, 4, 4, world) lies from the TCP: metres to the grasp (``score`` "grasp")
    or to its stand-off ("standoff"), plus ``turn_weight`` metres a radian of turn.

    By the stand-off, a reach step toward the nearest one's stand-off (straight, the turn along its
    geodesic: ``bounded_action``) brings it nearer by the whole step and any other by no more (the triangle
    inequality, in position and in rotation), so while the object is still the nearest stays the nearest."""
    rot = np.arccos(np.clip((np.einsum("nij,ij->n", world[:, :3, :3], tcp_pose[:3, :3]) - 1) / 2, -1, 1))
    where = world[:, :3, 3] - (standoff * world[:, :3, 2] if score == "standoff" else 0.0)
    return np.linalg.norm(where - tcp_pose[:3, 3], axis=1) + turn_weight * rot


def ranked_candidates(
    obj_pose: np.ndarray,
    object_id: int,
    hand_grasp,
    tcp_pose: np.ndarray,
    ik: ArmIK,
    *,
    standoff: float,
    turn_weight: float,
    score: str,
    side_min: float,
    side_weight: float,
    away_weight: float = 0.0,
    hand_check: str = "points",
    object_check: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """((N, 4, 4) world poses, (N,) distances) of the scene's candidate grasps for the object at
    ``obj_pose`` that approach from the robot's side (the cosine between the approach axis and the
    direction from the robot's base above ``side_min``), each at ``grasp_distances`` from the TCP plus
    ``side_weight`` metres per unit of (1 - that cosine) and ``away_weight`` metres per unit of (1 - the
    cosine between the approach axis and the direction from the object to the person's palm)."""
    in_object = candidate_grasps(object_id, hand_grasp, hand_check, object_check)
    if len(in_object) == 0:
        return np.zeros((0, 4, 4)), np.zeros(0)
    world = obj_pose @ in_object
    side = approach_side(world, ik.base_position)
    world, side = world[side > side_min], side[side > side_min]
    dist = grasp_distances(world, tcp_pose, standoff, turn_weight, score) + side_weight * (1 - side)
    if away_weight > 0 and len(world):
        dist = dist + away_weight * (1 - away_from_hand(world, obj_pose, hand_grasp))
    return world, dist


def away_from_hand(world: np.ndarray, obj_pose: np.ndarray, hand_grasp) -> np.ndarray:
    """(N,) the cosine between each grasp's approach axis (N, 4, 4, world) and the direction from the
    object's origin to the person's palm: 1 for a gripper that comes in from the side opposite the hand,
    moving toward it. Both are what a frame shows (the object's and the hand's points), so a rule that
    prefers it aims where a point-cloud policy can see (docs/results_dagger.md, section 17)."""
    palm = hand_grasp.T_obj_hand[:3, 3]
    toward = obj_pose[:3, :3] @ (palm / max(float(np.linalg.norm(palm)), 1e-9))
    return world[:, :3, 2] @ toward


def approach_side(world: np.ndarray, base: np.ndarray) -> np.ndarray:
    """(N,) the cosine between each grasp's approach axis (N, 4, 4, world) and the direction from the
    robot's base to it: above ``PlannerConfig.side_min``, it approaches from the robot's side."""
    toward = world[:, :3, 3] - base
    toward = toward / np.linalg.norm(toward, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", world[:, :3, 2], toward)


MAX_TRIES = 40  # select_grasp's IK tries: the nearest candidates only (fallback_stages' last: every one)
ANY_SIDE = -1.0 - 1e-9  # a side cut no approach axis fails (approach_side is a cosine)


class FallbackStage(NamedTuple):
    """One try of the grasp choice's fallbacks: its name, the person's time it plans for, the IK margin,
    the side cut and how many of the nearest candidates it tries IK on (None: all)."""

    name: str
    time: float
    margin: float
    side_min: float
    max_tries: int | None = MAX_TRIES


@dataclass(frozen=True)
class GraspPick:
    """A reachable, hand-clear grasp chosen for a pose of the object: the grasp (world), IK at its
    stand-off, the object pose it was chosen for, the joint-limit margin its IK kept and which of the
    fallbacks found it."""

    grasp: np.ndarray
    q_pre: np.ndarray
    obj_pose: np.ndarray
    margin: float
    stage: str = "ahead"


def select_grasp(
    obj_pose: np.ndarray,
    object_id: int,
    hand_grasp,
    tcp_pose: np.ndarray,
    ik: ArmIK,
    q0: np.ndarray,
    standoff: float,
    max_tries: int | None = MAX_TRIES,
    limit_margin: float = 0.0,
    clear_of: Callable[..., float] | None = None,
    min_clearance: float = 0.0,
    extra_seeds: tuple[np.ndarray, ...] = (),
    turn_weight: float = 0.1,
    score: str = "grasp",
    side_min: float = 0.2,
    side_weight: float = 0.0,
    away_weight: float = 0.0,
    hand_check: str = "points",
    object_check: bool = False,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(grasp pose, IK solution) of the nearest reachable candidate grasp for the object at ``obj_pose``.

    ``clear_of(q, fingers)`` is the arm's clearance (m) at configuration ``q`` from the person's hand: a
    candidate is passed over if the whole arm at its stand-off, or the arm less the fingers at the grasp,
    comes closer than ``min_clearance``; if every candidate does, the clearest one above a third of it
    is taken. (At the grasp the fingers are near the hand by design; the grasp filter keeps them 6 mm
    clear with their exact shapes.) IK is seeded with ``q0``, then with each of ``extra_seeds``.
    Nearest: by distance plus ``turn_weight`` metres a radian of turn from the TCP's orientation, the
    distance to the grasp (``score`` "grasp") or to its stand-off ("standoff", GRASP_SCORES).
    """
    world, dist = ranked_candidates(
        obj_pose,
        object_id,
        hand_grasp,
        tcp_pose,
        ik,
        standoff=standoff,
        turn_weight=turn_weight,
        score=score,
        side_min=side_min,
        side_weight=side_weight,
        away_weight=away_weight,
        hand_check=hand_check,
        object_check=object_check,
    )
    if len(world) == 0:
        return None
    best, best_clear = None, min_clearance / 3  # none clear enough: the clearest above a third of it
    seeds = [q0, *extra_seeds]
    for k in np.argsort(dist)[:max_tries]:
        reached = _reach(world[k], ik, seeds, standoff, limit_margin)
        if reached is None:
            continue
        q_pre, q_grasp = reached
        if clear_of is None:
            return world[k], q_pre
        clear = _grasp_clearance(clear_of, q_pre, q_grasp)
        if clear >= min_clearance:
            return world[k], q_pre
        if clear > best_clear:
            best, best_clear = (world[k], q_pre), clear
    return best


def _grasp_clearance(clear_of: Callable[..., float], q_pre: np.ndarray, q_grasp: np.ndarray) -> float:
    """The arm's clearance from the hand over a grasp: the whole arm at the stand-off, all but the
    fingers at the grasp."""
    return min(clear_of(q_pre), clear_of(q_grasp, fingers=False))


def _standoff_ik(grasp: np.ndarray, ik: ArmIK, seeds, standoff: float, limit_margin: float):
    """IK at a grasp's (world) stand-off, seeded with each of ``seeds`` in turn; None where all fail."""
    pre = standoff_pose(grasp, standoff)
    return next(
        (q for q in (ik.solve(pre, s, limit_margin=limit_margin) for s in seeds) if q is not None), None
    )


def _reach(grasp: np.ndarray, ik: ArmIK, seeds, standoff: float, limit_margin: float):
    """(IK at the stand-off, IK at the grasp) of a grasp (world), the stand-off seeded with each of
    ``seeds`` in turn; None where either fails."""
    q_pre = _standoff_ik(grasp, ik, seeds, standoff, limit_margin)
    if q_pre is None:
        return None
    q_grasp = ik.solve(grasp, q_pre, limit_margin=limit_margin)
    return None if q_grasp is None else (q_pre, q_grasp)


class HandoverPlanner:
    """A privileged expert over ``GenH2R-Handover-v0`` (num_envs = 1): ``reset()``, then ``act()`` a step."""

    def __init__(self, env, config: PlannerConfig):
        self.env, self.cfg = env.unwrapped, config
        self.ik = ArmIK(env)
        self.points = RobotPoints(env, self.ik)
        self._ready_tcp = self.ik.fk(READY_QPOS[:7])  # where every episode starts
        self.reset()

    def reset(self) -> None:
        self.phase, self.step, self.waypoints, self.grasp_in_object = "reach", 0, [], None
        self.plan_count, self.counter, self.guard_count, self.replan_now = 0, 0, 0, False
        self.hand_center = None
        self.endpoints = self._endpoints() if self.cfg.kind == "landmark" else ()
        self._meshes = None  # the scene's hand and object obstacles, built on the first plan

    def _joints(self) -> np.ndarray:
        """(9,) the robot's joint positions now (sub-scene 0), as float64 for the IK and the clearances."""
        return self.env.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def _obstacles(self, obj_pose: np.ndarray) -> list[Obstacle]:
        """Table, hand and object at the planned object pose (the meshes' distance fields built once)."""
        spec = self.env.scene_specs[0]
        if self._meshes is None:
            self._meshes = (
                mesh_obstacle(hand_mesh(spec.hand), np.eye(4)),
                mesh_obstacle(object_mesh(spec.object_id), np.eye(4)),
            )
        hand, obj = self._meshes
        return [
            Obstacle(None, make_pose(translation=TABLE_BOX_CENTER), box_half=np.array(TABLE_HALF_SIZE)),
            replace(hand, pose=obj_pose @ spec.hand.T_obj_hand),
            replace(obj, pose=obj_pose),
        ]

    def _hand_clearance(self, obj_pose: np.ndarray) -> Callable[..., float] | None:
        """The arm's clearance at a configuration from the hand holding the object at ``obj_pose``."""
        if self.cfg.hand_clearance <= 0:
            return None
        hand, cutoff = self._obstacles(obj_pose)[1], 2 * self.cfg.hand_clearance

        def clear_of(q: np.ndarray, fingers: bool = True) -> float:
            pts = self.points.world(q[:7])
            return float(clearance([hand], pts if fingers else pts[~self.points.finger], cutoff)[0].min())

        return clear_of

    def _endpoints(self) -> tuple[float, ...]:
        traj = self.env.scene_specs[0].trajectory
        if self.cfg.endpoints == "true":
            return traj.endpoint_times
        if self.cfg.endpoints == "none":
            return (traj.duration,)
        from .forecaster import forecast_endpoints

        return forecast_endpoints(traj)

    # -- what to plan for
    def _target_time(self) -> float:
        env, spec = self.env, self.env.scene_specs[0]
        t = env.person_time(0)
        if env.person_stopped(0):
            return t  # the person waits: plan for where the object is
        if self.cfg.kind == "destination":
            return spec.trajectory.duration
        if self.cfg.kind == "dense":
            return t
        ends = [e for e in self.endpoints if e > t + 1e-6]
        horizon = t + self.cfg.period * CONTROL_DT
        return min(horizon, ends[0]) if ends else horizon

    def _due(self) -> bool:
        if self.grasp_in_object is None:
            return True  # nothing reachable yet: try again as the person moves
        if self.cfg.kind == "destination":
            return False
        period = 1 if self.cfg.kind == "dense" else self.cfg.period
        return self.step % period == 0

    def _plan(self) -> None:
        env, spec = self.env, self.env.scene_specs[0]
        obj_pose = object_pose_at(spec.trajectory, self._target_time())
        q_now = self._joints()
        tcp = env.tcp_world_pose(0)
        choice, clear_of = None, self._hand_clearance(obj_pose)
        if self.grasp_in_object is not None:  # keep the current grasp while it stays reachable and clear
            grasp = obj_pose @ self.grasp_in_object
            pre = standoff_pose(grasp, self.cfg.standoff)
            q_pre = self.ik.solve(pre, q_now, limit_margin=self.cfg.limit_margin)
            if q_pre is not None and (clear_of is None or clear_of(q_pre) >= self.cfg.hand_clearance):
                choice = (grasp, q_pre)
        if choice is None:
            choice = self._fresh_choice(obj_pose, q_now, tcp)
        if choice is None and self.cfg.plan_fallbacks:
            found = self._fallback_choice(q_now, tcp)
            if found is not None:
                choice, obj_pose = (found.grasp, found.q_pre), found.obj_pose
        self.plan_count += 1
        if choice is None:  # keep the previous plan while it stays clear of the hand, else wait
            if clear_of is not None and any(clear_of(q) < self.cfg.hand_clearance for q in self.waypoints):
                self.grasp_in_object, self.waypoints = None, []
            return
        grasp, q_pre = choice
        self.grasp_in_object = np.linalg.inv(obj_pose) @ grasp
        self.waypoints = self._path(q_now, q_pre, obj_pose)

    def _path(self, q_now: np.ndarray, q_pre: np.ndarray, obj_pose: np.ndarray) -> list[np.ndarray]:
        """The optimised joint path from ``q_now`` to the stand-off ``q_pre``, at the constant step."""
        path, _ = optimize_path(
            self.points, q_now[:7], q_pre[:7], self._obstacles(obj_pose), self.ik.lower, self.ik.upper
        )
        return list(resample_path(path, self.cfg.resample_step))

    def _fresh_choice(
        self,
        obj_pose: np.ndarray,
        q_now: np.ndarray,
        tcp: np.ndarray,
        extra_seeds=(),
        stage: FallbackStage | None = None,
    ):
        """(grasp pose, IK at its stand-off) of the nearest reachable, hand-clear grasp, chosen afresh (with
        ``hand_check`` "prefer": a collision-clear one where any is reachable), with a fallback ``stage``'s
        IK margin, side cut and tries (None: the config's, on the nearest ``MAX_TRIES``)."""
        checks = ("collision", "points") if self.cfg.hand_check == "prefer" else (self.cfg.hand_check,)
        for check in checks:
            found = self._fresh_choice_among(check, obj_pose, q_now, tcp, extra_seeds, stage)
            if found is not None:
                return found
        return None

    def _fresh_choice_among(self, hand_check: str, obj_pose, q_now, tcp, extra_seeds, stage):
        """``_fresh_choice`` among the candidates of one ``hand_check``."""
        side_min = self.cfg.side_min if stage is None else stage.side_min
        return select_grasp(
            obj_pose,
            self.env.scene_specs[0].object_id,
            self.env.scene_specs[0].hand,
            tcp,
            self.ik,
            q_now,
            self.cfg.standoff,
            max_tries=MAX_TRIES if stage is None else stage.max_tries,
            limit_margin=self.cfg.limit_margin if stage is None else stage.margin,
            clear_of=self._hand_clearance(obj_pose),
            min_clearance=self.cfg.hand_clearance,
            extra_seeds=extra_seeds,
            turn_weight=self.cfg.grasp_turn_weight,
            score=self.cfg.grasp_score,
            side_min=side_min,
            side_weight=self.cfg.side_weight,
            away_weight=self.cfg.away_weight,
            hand_check=hand_check,
            object_check=self.cfg.object_check,
        )

    def _fallback_choice(self, q_now: np.ndarray, tcp: np.ndarray) -> GraspPick | None:
        """The grasp of the first of the fallbacks that finds a reachable, hand-clear one; None where none
        does. The state-based label plans this way,
        and ``_plan`` too where its own choice finds none (``plan_fallbacks``).

        The pose planned for, then (a person still reaching is often beyond the arm's reach at t + 0.65 s)
        the object's pose now. IK is seeded from here, then from the ready pose every episode starts at (a
        constant, not a memory): mid-reach, a solve from the current joints often ends within the limit
        margin. Last, the object now with a quarter of the limit margin: an arm stretched toward a person
        still reaching in has its elbow near its limit. Where the person has stopped, the pose planned for
        is the pose now, and it is tried once.
        """
        traj = self.env.scene_specs[0].trajectory
        for stage in self.fallback_stages():
            obj_pose = object_pose_at(traj, stage.time)
            choice = self._fresh_choice(obj_pose, q_now, tcp, (READY_QPOS,), stage)
            if choice is not None:
                return GraspPick(choice[0], choice[1], obj_pose, stage.margin, stage.name)
        return None

    def fallback_stages(self) -> list[FallbackStage]:
        """``_fallback_choice``'s tries in order, each once (where the person has stopped, the pose
        planned for is the pose now). With ``wide_fallbacks`` the loose one tries every candidate, not the
        nearest ``MAX_TRIES`` (an object the person holds near the arm's limits leaves its reachable grasps
        far down the ranking: simple_train 5058 and 5070 waited 13 s with 8 and 4 of them, ranked 46-126),
        and a last one takes any approach side (5025: a hand that covers the robot's side leaves none)."""
        margin, now, ahead = self.cfg.limit_margin, self.env.person_time(0), self._target_time()
        tries = [(ahead, margin), (now, margin), (now, margin / 4)]
        stages = [
            FallbackStage(
                ("now" if t == now else "ahead") + ("" if m == margin else "_loose"), t, m, self.cfg.side_min
            )
            for t, m in dict.fromkeys(tries)
        ]
        if self.cfg.wide_fallbacks:
            stages[-1] = stages[-1]._replace(max_tries=None)
            stages.append(FallbackStage("now_any_side", now, margin / 4, side_min=ANY_SIDE, max_tries=None))
        return stages

    def passed_over(self, grasp_in_object: np.ndarray, stage: str | None, chosen_stage: str | None) -> str:
        """Why the state-based label's choice from the current state (found at ``chosen_stage``) is no
        longer ``grasp_in_object``, the grasp a fallback ``stage`` found a step before: the first of
        SWITCH_CAUSES that holds, checked as ``select_grasp`` checks each candidate
        (``genh2r-diagnose memoryless`` counts them; docs/results_dagger.md, section 16)."""
        stages = {s.name: s for s in self.fallback_stages()}
        if stage != chosen_stage or chosen_stage not in stages:
            return "stage"
        chosen = stages[chosen_stage]
        t, margin = chosen.time, chosen.margin
        obj_pose = object_pose_at(self.env.scene_specs[0].trajectory, t)
        grasp = obj_pose @ grasp_in_object
        if approach_side(grasp[None], self.ik.base_position)[0] <= chosen.side_min:
            return "off_side"
        q_now = self._joints()
        q_pre = _standoff_ik(grasp, self.ik, (q_now, READY_QPOS), self.cfg.standoff, margin)
        if q_pre is None:
            return "standoff_ik"
        q_grasp = self.ik.solve(grasp, q_pre, limit_margin=margin)
        if q_grasp is None:
            return "grasp_ik"
        clear_of = self._hand_clearance(obj_pose)
        if clear_of is not None and _grasp_clearance(clear_of, q_pre, q_grasp) < self.cfg.hand_clearance:
            return "hand"
        return "scores_worse"

    def _hand_next_step(self) -> Obstacle:
        """The hand where it will be at the next control step (privileged: the person's trajectory)."""
        env, spec = self.env, self.env.scene_specs[0]
        t = env.person_time(0) + (0.0 if env.person_stopped(0) else CONTROL_DT)
        obj_pose = object_pose_at(spec.trajectory, min(t, spec.trajectory.duration))
        return self._obstacles(obj_pose)[1]

    def _guard(self, tcp: np.ndarray) -> np.ndarray | None:
        """An action that backs the TCP away from the hand when the arm's next configuration would come
        within ``step_clearance`` of it (then the plan is dropped and the expert replans); None when clear."""
        action = self._guard_action(tcp, self.waypoints[0] if self.waypoints else None)
        if action is not None:
            self.waypoints, self.replan_now = [], True
            self.guard_count += 1
        return action

    def _guard_action(self, tcp: np.ndarray, q_next: np.ndarray | None) -> np.ndarray | None:
        """The back-away action if the arm at ``q_next`` (None: where it is) would come within
        ``step_clearance`` of where the hand will be one step later; None when that step is clear."""
        if self.cfg.step_clearance <= 0:
            return None
        q = self._joints()  # all 9: the fingers where they are (open in the reach, on the object in a carry)
        q_next = q if q_next is None else q_next
        hand = self._hand_next_step()
        d, g = clearance([hand], self.points.world(q_next), 2 * self.cfg.step_clearance)
        if d.min() >= self.cfg.step_clearance:
            return None
        d, g = clearance([hand], self.points.world(q), 4 * self.cfg.step_clearance)
        away = g[np.argmin(d)]  # the hand's outward normal at the arm's nearest point
        target = make_pose(
            tcp[:3, :3], tcp[:3, 3] + self.cfg.back_away * away / max(np.linalg.norm(away), 1e-9)
        )
        return bounded_action(tcp, target, 1.0)

    # -- the state-based label
    def label(self) -> ExpertLabel:
        """The action this expert takes from the env's current state if it plans from here: the same
        target pose, grasp choice, path optimiser and hand guard as ``act``, with no memory of an earlier
        plan (DART's perturbed states and a learner's states get a correction the frame itself shows).

        The phase is read from the state: the TCP at a hand-clear candidate grasp -> close; inside a
        grasp's insertion corridor (behind it along its approach axis, within ``insert_corridor``) ->
        insert; else reach: plan to the nearest reachable grasp's stand-off and take the path's first step.
        Nothing of the planner's own episode state (``act``'s plan, phase, counters) is read or changed.
        """
        env = self.env
        tcp = env.tcp_world_pose(0)
        obj_now = env.object_world_pose(0)
        inside = self._grasp_around(tcp, obj_now)
        if inside is not None:
            grasp_in_object, at_grasp = inside
            grasp = obj_now @ grasp_in_object
            if at_grasp:
                return ExpertLabel(self.cfg.post_grasp.action(tcp, 0), "close", grasp_in_object, aim=grasp)
            return ExpertLabel(insert_step(tcp, grasp), "insert", grasp_in_object, aim=grasp)
        q_now = self._joints()
        found = self._fallback_choice(q_now, tcp)
        if found is None:  # nothing reachable from here: back toward the ready pose, where plans start
            guard = self._guard_action(tcp, None)
            if guard is not None:
                return ExpertLabel(guard, "back_away", None)
            return ExpertLabel(self._toward_ready(tcp), "wait", None)
        grasp, q_pre, obj_pose = found.grasp, found.q_pre, found.obj_pose
        grasp_in_object = np.linalg.inv(obj_pose) @ grasp
        pre = standoff_pose(grasp, self.cfg.standoff)
        if self.cfg.label_reach in STRAIGHT_REACH:
            if self.cfg.label_reach == "clear":
                pre = self._around_hand(tcp, pre, q_now)
            action = reach_step(tcp, pre, self.cfg)
            q_next = self._stepped_joints(tcp, action, q_now) if self.cfg.guard_step else None
            guard = self._guard_action(tcp, q_next)
            if guard is not None:
                return ExpertLabel(guard, "back_away", grasp_in_object, found.stage, grasp)
            return ExpertLabel(action, "reach", grasp_in_object, found.stage, grasp)
        waypoints = self._path(q_now, q_pre, obj_pose)
        guard = self._guard_action(tcp, waypoints[0] if waypoints else None)
        if guard is not None:
            return ExpertLabel(guard, "back_away", grasp_in_object, found.stage, grasp)
        lead = min(self.cfg.label_lead, len(waypoints)) - 1
        target = self.ik.fk(waypoints[lead]) if waypoints else pre
        return ExpertLabel(bounded_action(tcp, target, 1.0), "reach", grasp_in_object, found.stage, grasp)

    def _stepped_joints(self, tcp: np.ndarray, action: np.ndarray, q_now: np.ndarray) -> np.ndarray | None:
        """The arm's joints once ``action`` is taken from ``tcp`` (IK seeded here; None where it fails)."""
        stepped = tcp @ make_pose(axis_angle_to_matrix(action[3:6].astype(np.float64)), action[:3])
        return self.ik.solve(stepped, q_now)

    def _around_hand(self, tcp: np.ndarray, pre: np.ndarray, q_now: np.ndarray) -> np.ndarray:
        """The target of a "clear" reach label: the straight step toward ``pre`` deflected around where the
        hand will be one step later, continuously in the state (no threshold where the step turns, as the
        guard's back-away has): a label an imitator can fit from the frame that shows the hand.

        Each arm point within ``clear_radius`` of the hand weighs in with w = (1 - d / r)^2 along the
        hand's outward normal there; with s the largest weight, the step loses s times its component into
        the hand and gains s * ``clear_push`` away from it."""
        step = pre[:3, 3] - tcp[:3, 3]
        length = np.linalg.norm(step)
        if length > self.cfg.straight_step:
            step *= self.cfg.straight_step / length
        d, g = clearance([self._hand_next_step()], self.points.world(q_now[:7]), self.cfg.clear_radius)
        w = np.clip(1.0 - d / self.cfg.clear_radius, 0.0, 1.0) ** 2
        if w.max() <= 0:
            return make_pose(pre[:3, :3], tcp[:3, 3] + step)
        normals = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
        away = (w[:, None] * normals).sum(0)
        away /= max(np.linalg.norm(away), 1e-9)
        s = float(w.max())
        step = step - s * min(float(step @ away), 0.0) * away + s * self.cfg.clear_push * away
        return make_pose(pre[:3, :3], tcp[:3, 3] + step)

    def _toward_ready(self, tcp: np.ndarray) -> np.ndarray:
        """A step of at most ``ready_step`` toward the TCP pose of the ready configuration (gripper open);
        no motion once within ``ready_step`` of it. Standing still where no grasp is reachable left a
        learner that had drifted off the expert's states with a quarter of its DAgger labels "wait", and
        it learnt to stop (genh2r-dagger round 1: 22 % of the labels, 62.5 % timeouts)."""
        ready, step = self._ready_tcp, self.cfg.ready_step
        if np.linalg.norm(tcp[:3, 3] - ready[:3, 3]) <= step:
            return _WAIT.copy()
        return bounded_action(tcp, ready, 1.0, max_pos=step)

    def _grasp_around(self, tcp: np.ndarray, obj_pose: np.ndarray) -> tuple[np.ndarray, bool] | None:
        """(grasp in the object frame, whether the TCP is at it) of the candidate grasp whose insertion
        corridor holds the TCP now, the deepest in if several; None when the TCP is in none."""
        spec = self.env.scene_specs[0]
        checks = (self.cfg.hand_check, self.cfg.object_check)
        in_object = candidate_grasps(spec.object_id, spec.hand, *checks)
        if len(in_object) == 0:
            return None
        rel = np.linalg.inv(obj_pose @ in_object) @ tcp  # the TCP in each grasp's frame
        depth = rel[:, 2, 3]  # < 0: behind the grasp, on its approach axis
        ok = in_insert_corridor(rel, self.cfg.standoff, self.cfg.insert_corridor)
        if not ok.any():
            return None
        if self.cfg.hand_check in ("insert", "prefer"):  # a corridor whose collision shapes keep clear first
            clear = ok & collision_clear_candidates(spec.object_id, spec.hand, self.cfg.object_check)
            ok = clear if clear.any() else ok
        if self.cfg.hand_margin > 0:  # a corridor whose grasp keeps the margin first, where one holds the TCP
            clear = ok & (candidate_margins(spec.object_id, spec.hand, *checks) >= self.cfg.hand_margin)
            ok = clear if clear.any() else ok
        k = np.flatnonzero(ok)[np.argmax(depth[ok])]
        at_grasp = float(np.linalg.norm(rel[k, :3, 3])) < AT_GRASP
        return in_object[k], at_grasp

    # -- the action
    def act(self, label: ExpertLabel | None = None) -> np.ndarray:
        """The next action. With ``act_by_label`` it is the state-based label (``label``, where the caller
        has computed it for this state already) until the label says close."""
        env = self.env
        tcp = env.tcp_world_pose(0)
        self.step += 1
        if self.cfg.act_by_label and self.phase != "post_grasp":
            label = self.label() if label is None else label
            self.grasp_in_object = label.grasp_in_object
            if label.phase != "close":
                self.phase = "insert" if label.phase == "insert" else "reach"
                return label.action
            self.phase, self.counter = "post_grasp", 0
            self.hand_center = self.hand_center_now()
        if self.phase == "reach":
            if self._due() or self.replan_now:
                self.replan_now = False
                self._plan()
            guard = self._guard(tcp)
            if guard is not None:
                return guard
            if self.grasp_in_object is None:
                return _WAIT.copy()
            grasp = env.object_world_pose(0) @ self.grasp_in_object
            pre = standoff_pose(grasp, self.cfg.standoff)
            near = np.linalg.norm(tcp[:3, 3] - pre[:3, 3]) < 0.02
            if near or (env.person_stopped(0) and not self.waypoints):
                self.phase, self.counter = "insert", 0
            elif self.waypoints:
                return bounded_action(tcp, self.ik.fk(self.waypoints.pop(0)), 1.0)
            else:
                return bounded_action(tcp, pre, 1.0)
        if self.phase == "insert":
            grasp = env.object_world_pose(0) @ self.grasp_in_object
            self.counter += 1
            if np.linalg.norm(tcp[:3, 3] - grasp[:3, 3]) < AT_GRASP or self.counter > 8:
                self.phase, self.counter = "post_grasp", 0
                self.hand_center = self.hand_center_now()
            else:
                return insert_step(tcp, grasp)
        self.counter += 1
        action = self.cfg.post_grasp.action(tcp, self.counter - 1, self.hand_center)
        if self.cfg.carry_guard and self.cfg.post_grasp.stage(self.counter - 1) == "carry":
            guard = self._guard_action(tcp, self._stepped_joints(tcp, action, self._joints()))
            if guard is not None:
                guard[6] = GRIPPER_CLOSE
                return guard
        return action

    def hand_center_now(self) -> np.ndarray:
        """The centre of the person's hand now (world; privileged: the policy uses the hand points it saw)."""
        center = hand_mesh(self.env.scene_specs[0].hand).centroid
        return (self.env.hand_world_pose(0) @ np.append(center, 1.0))[:3]

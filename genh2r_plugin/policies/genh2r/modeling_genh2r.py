"""The forecast-aided 4D imitation policy of GenH2R (paper section 3.4, supplementary A.3).

A PointNet++ encoder reads the segmented wrist cloud, each point carrying its coordinates in the past
frames (the 4D flow from ICP, ``motion.py``); one head outputs the 6D egocentric action (or K scored ones,
``action_hypotheses``, not the paper's), another the object's motion over the next frames, and optionally
a third the grasp the expert's label heads for (``goal_head``, not the paper's; with ``act_toward_goal``
the policy steps toward it as the label does). Training minimises L_action + lambda * L_pred (+ the goal's
loss), all L1 distances between gripper control points moved by the
predicted and the true transforms (DeepIM's point-matching loss). At run time the grasp rule takes over
once enough object points lie in the gripper's closing region: close, back out and carry the object to
the goal open-loop.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from scipy.spatial.transform import Rotation
from torch import Tensor, nn

from ...constants import (
    EXPERT_GRASP,
    EXPERT_GRASP_NOW,
    EXPERT_GRASP_VALID,
    FUTURE_OBJECT_POSES,
    OBS_POINTCLOUD,
    PAST_OBJECT_MOTION,
)
from ...demos.planners import GRIPPER_HALF_TURN, PlannerConfig, goal_step
from ...geometry import MAX_DELTA_ROT
from ...motion import (
    ObjectMotionTracker,
    coordinates_in_past,
    delta_to_matrix,
    invert,
    object_motion,
    one_env_at_a_time,
    pose_to_matrix,
    transform,
)
from ...observation import ENV_OBJECT_POSE, JOINT_DIM, STATE_TCP_POSE, STATE_TCP_XYZ
from ...post_grasp import GRIPPER_OPEN, PostGrasp
from .configuration_genh2r import PAD_DEPTH, GenH2RConfig
from .cpu_memory import keep_freed_memory
from .pointnet2 import XYZ_UNIT, PointNet2Encoder
from .processor_genh2r import training_targets_are_kept

STILL_LABEL = 1e-6  # a label below this in every component is no motion (skip_still_labels)
MIN_HAND_POINTS = 10  # fewer hand points in a frame leave the last seen hand centre as it was
MIN_CENTRE_POINTS = 10  # fewer object points in front of the pads leave the step as the network made it

MOTION_CACHE_FRAMES = 2_000_000  # about 400 MB of cached training motions at most

GOAL_COLUMNS = {"aim": EXPERT_GRASP, "now": EXPERT_GRASP_NOW}  # GenH2RConfig.goal_target -> its column

# What the goal head's grasp is stepped toward with (``act_toward_goal``): the experts' own labeller, whose
# stand-off, reach step, insert step and corridor the labels were made with
GOAL_STEP_PLANNER = PlannerConfig()
GOAL_DIM = 9  # the goal head's output: translation (in XYZ_UNIT) and two rotation columns
HALF_TURN = torch.as_tensor(GRIPPER_HALF_TURN, dtype=torch.float32)  # either is the label's grasp

# Control points of the Panda gripper in its TCP frame (z approach, y finger axis): wrist, palm centre,
# the two finger bases and the two fingertips.
GRIPPER_POINTS = [
    [0, 0, -0.10],
    [0, 0, -0.05],
    [0, 0.04, -0.05],
    [0, -0.04, -0.05],
    [0, 0.04, 0],
    [0, -0.04, 0],
]
# The gripper's body for the hand shield: points every ~1 cm along the wrist-palm line, the palm's bar
# and the two fingers (the control points joined as the gripper is built)
_SHIELD_SEGMENTS = ((0, 1), (2, 3), (2, 4), (3, 5))
SHIELD_POINTS = torch.cat(
    [
        torch.lerp(
            torch.tensor(GRIPPER_POINTS[a]), torch.tensor(GRIPPER_POINTS[b]), torch.linspace(0, 1, 9)[:, None]
        )
        for a, b in _SHIELD_SEGMENTS
    ]
)
OBJECT_CHANNEL, HAND_CHANNEL = 3, 4  # the network-layout cloud's one-hot label channels


def _mlp(dims: list[int], batch_norm: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(a, b)] + ([nn.BatchNorm1d(b)] if batch_norm else []) + [nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


# ``state_features``: the joints (the state less the TCP's 7-number pose), the TCP's position and two
# columns of its rotation
STATE_FEATURE_DIM = JOINT_DIM + 3 + 6
STATE_EMBEDDING_DIM = 64


def state_features(state: Tensor) -> Tensor:
    """(..., 16) ``observation.state`` (9 joints, TCP xyz, wxyz) -> (..., 18): the joints, the TCP's
    position and the first two columns of its rotation (continuous, where a quaternion's sign may flip)."""
    rot = pose_to_matrix(state[..., STATE_TCP_POSE])[..., :3, :2]
    joints, tcp_xyz = state[..., :JOINT_DIM], state[..., STATE_TCP_XYZ]
    return torch.cat([joints, tcp_xyz, rot.transpose(-1, -2).flatten(-2)], -1)


def _kept_per_frame(cache: dict[int, Tensor], keys: list[int], compute, device) -> Tensor:
    """A deterministic per-frame result for a training batch, computed only for the frames not kept yet
    (``compute(rows)``, rows a tensor of batch positions) and kept by dataset frame index, up to
    ``MOTION_CACHE_FRAMES`` frames; stacked in batch order."""
    missing = [j for j, k in enumerate(keys) if k not in cache]
    fresh = {}
    if missing:
        new = compute(torch.tensor(missing, device=device))
        fresh = {keys[j]: value for j, value in zip(missing, new, strict=True)}
        if len(cache) < MOTION_CACHE_FRAMES:
            cache.update({k: v.cpu() for k, v in fresh.items()})
    return torch.stack([fresh[k] if k in fresh else cache[k].to(device) for k in keys])


def feature_scale(cfg: GenH2RConfig) -> Tensor:
    """(point_feature_dim,) what each per-point input channel is multiplied by before the encoder: with
    ``normalize_xyz``, 1 / ``XYZ_UNIT`` on the coordinates (now and, with the flow, in each past frame),
    1 on the label channels and frame stamps; all ones without it."""
    scale = torch.ones(cfg.point_feature_dim)
    if cfg.normalize_xyz:
        scale[:3] = 1.0 / XYZ_UNIT
        if cfg.use_flow:
            scale[5:] = 1.0 / XYZ_UNIT
    return scale


def point_matching_distance(a: Tensor, b: Tensor, points: Tensor | None = None) -> Tensor:
    """The policy's loss (DeepIM's point matching): mean L1 distance between the gripper control points
    (``GRIPPER_POINTS`` unless ``points``) moved by transforms ``a`` and ``b`` (..., 4, 4)."""
    pts = (torch.tensor(GRIPPER_POINTS) if points is None else points).to(a.device, a.dtype)
    moved_a = transform(a, pts.expand(*a.shape[:-2], -1, -1))
    return (moved_a - transform(b, pts.expand(*b.shape[:-2], -1, -1))).abs().sum(-1).mean(-1)


def object_centroid(pc: Tensor) -> Tensor:
    """(B, N, 5) network-layout clouds in the TCP frame -> (B, 3) the centroid of each frame's object points
    (the origin, the TCP, where none is seen)."""
    seen = (pc[..., OBJECT_CHANNEL] > 0).to(pc.dtype)
    return (pc[..., :3] * seen[..., None]).sum(1) / seen.sum(1, keepdim=True).clamp_min(1.0)


def goal_pose(raw: Tensor, anchor: Tensor | None = None) -> Tensor:
    """(B, 9) goal head output -> (B, 4, 4): translation in ``XYZ_UNIT`` (from ``anchor`` (B, 3), else the
    TCP), the rotation from two columns by Gram-Schmidt (continuous, as a quaternion or axis-angle output is
    not near a half turn)."""
    a, b = raw[:, 3:6], raw[:, 6:9]
    x = F.normalize(a, dim=-1)
    y = F.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    pose = torch.zeros(len(raw), 4, 4, dtype=raw.dtype, device=raw.device)
    pose[:, :3, :3] = torch.stack([x, y, torch.cross(x, y, dim=-1)], -1)
    pose[:, :3, 3] = raw[:, :3] * XYZ_UNIT + (0.0 if anchor is None else anchor)
    pose[:, 3, 3] = 1.0
    return pose


def symmetric_goal_distance(predicted: Tensor, labelled: Tensor, points: Tensor) -> Tensor:
    """(B,) distance of predicted goal grasps to the labelled ones (B, 4, 4): the translations' L1 plus the
    point matching of the gripper's control points turned by the rotations alone, the nearer of the label
    and the label turned half about its approach axis (the gripper's symmetry). Apart, because the control
    points lie within 10 cm of the TCP: a goal 20 cm off can match them from a pose turned over."""
    translation = (predicted[:, :3, 3] - labelled[:, :3, 3]).abs().sum(-1)
    turned = labelled @ HALF_TURN.to(labelled.device, labelled.dtype)

    def rotation_only(pose: Tensor) -> Tensor:
        turn = pose.clone()
        turn[:, :3, 3] = 0.0
        return turn

    rotated = rotation_only(predicted)
    return translation + torch.minimum(
        point_matching_distance(rotated, rotation_only(labelled), points),
        point_matching_distance(rotated, rotation_only(turned), points),
    )


def steps_toward_goals(goals: Tensor) -> Tensor:
    """(B, 4, 4) grasps in the TCP frame -> (B, 6): the label's step toward each (``planners.goal_step``),
    from whichever of the grasp and its half turn needs the smaller turn (the loss does not tell them
    apart)."""
    eye = np.eye(4)
    steps = []
    for goal in goals.detach().double().cpu().numpy():
        turned = goal @ GRIPPER_HALF_TURN
        nearer = goal if np.trace(goal[:3, :3]) >= np.trace(turned[:3, :3]) else turned
        steps.append(goal_step(eye, nearer, GOAL_STEP_PLANNER)[:6])
    return torch.as_tensor(np.stack(steps), dtype=goals.dtype, device=goals.device)


class ActionHypotheses(NamedTuple):
    """The action head's output: K proposed egocentric actions and, with K > 1, a score for each."""

    actions: Tensor  # (B, K, 6), within the controller's bounds
    scores: Tensor | None  # (B, K) logits; None for the single-action head

    def best(self) -> Tensor:
        """(B,) the best-scored hypothesis of each frame (0 with K = 1)."""
        if self.scores is None:
            return torch.zeros(len(self.actions), dtype=torch.long, device=self.actions.device)
        return self.scores.argmax(-1)

    def chosen(self) -> Tensor:
        """(B, 6): the best-scored hypothesis, what the policy executes (the only one with K = 1)."""
        return pick(self.actions, self.best())


def pick(per_hypothesis: Tensor, index: Tensor) -> Tensor:
    """(B, K, ...) -> (B, ...): each frame's hypothesis ``index`` (B,)."""
    return per_hypothesis[torch.arange(len(index), device=index.device), index]


def choose_hypothesis(hypotheses: ActionHypotheses, previous: Tensor | None, rule: str) -> Tensor:
    """(B, 6) the action to execute (``GenH2RConfig.hypothesis_choice``): the best-scored hypothesis, or
    with "nearest_last" and the last executed actions ``previous`` (B, 6), the one nearest them."""
    if rule == "score" or previous is None or hypotheses.scores is None:
        return hypotheses.chosen()
    moved = delta_to_matrix(hypotheses.actions)
    nearest = point_matching_distance(moved, delta_to_matrix(previous)[:, None]).argmin(-1)
    return pick(hypotheses.actions, nearest)


class NetworkOutput(NamedTuple):
    """What one pass of the network gives: the action hypotheses, the object's forecast motion (B, n, 6;
    None without the prediction head) and the goal grasp in the TCP frame (B, 4, 4; None without it)."""

    hypotheses: ActionHypotheses
    motion: Tensor | None
    goal: Tensor | None


class HypothesesLoss(NamedTuple):
    """Per frame: the relaxed winner-takes-all action loss, the scores' cross entropy against the
    winner, and which hypothesis won (lay nearest the label)."""

    action: Tensor  # (B,)
    score: Tensor  # (B,)
    winner: Tensor  # (B,) long


def hypotheses_loss(distances: Tensor, scores: Tensor, relax: float) -> HypothesesLoss:
    """distances (B, K): each hypothesis's point-matching distance to the label. The winner takes
    ``1 - relax`` of the action loss and the others share ``relax``, so that a hypothesis no label is
    nearest still drifts toward the labels instead of staying where it was initialised."""
    k = distances.shape[-1]
    winner = distances.argmin(-1)
    best = distances.gather(-1, winner[:, None])[:, 0]
    others = (distances.sum(-1) - best) / max(k - 1, 1)
    action = (1 - relax) * best + relax * others if k > 1 else best
    return HypothesesLoss(action, F.cross_entropy(scores, winner, reduction="none"), winner)


def rotation_angle(a: Tensor, b: Tensor) -> Tensor:
    """The angle (radians) between the rotations of transforms ``a`` and ``b`` (..., 4, 4)."""
    r = a[..., :3, :3].transpose(-1, -2) @ b[..., :3, :3]
    return ((r.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1).arccos()


@torch.no_grad()
def turn_logs(predicted: Tensor, labelled: Tensor, mean) -> dict[str, float]:
    """How far the actions ``predicted`` and ``labelled`` (B, 4, 4) turn and how far apart their turns
    are, in degrees, averaged by ``mean`` (the action loss's frame weights): whether the network learns the
    rotation (it hardly turns where the labels turn most: docs/results_dagger.md, section 18)."""
    eye = torch.eye(4, dtype=predicted.dtype, device=predicted.device).expand_as(predicted)
    angles = {
        "turn_deg": rotation_angle(eye, predicted),
        "label_turn_deg": rotation_angle(eye, labelled),
        "turn_error_deg": rotation_angle(predicted, labelled),
    }
    return {k: math.degrees(mean(v).item()) for k, v in angles.items()}


def closing_region_count(
    pc: Tensor, cfg: GenH2RConfig, region_z: tuple[float, float] | None = None
) -> Tensor:
    """(..., N, 5) network-layout clouds in the TCP frame -> (...) object points between the finger pads
    (along z ``region_z``, default ``cfg.closing_region_z``): the grasp rule closes the gripper once there
    are ``cfg.grasp_min_points`` of them."""
    lo, hi = cfg.closing_region_z if region_z is None else region_z
    return object_points_in_box(pc, lo, hi, cfg.closing_region_half_x, cfg.closing_region_half_y).sum(-1)


def object_points_in_box(pc: Tensor, z_lo: float, z_hi: float, half_x: float, half_y: float) -> Tensor:
    """(..., N, 5) network-layout clouds in the TCP frame -> (..., N) whether each is an object point in the
    box z_lo < z < z_hi, |x| < half_x, |y| < half_y (the pads close along y)."""
    x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
    return (pc[..., OBJECT_CHANNEL] > 0) & (z > z_lo) & (z < z_hi) & (y.abs() < half_y) & (x.abs() < half_x)


def nearest_point_distance(pc: Tensor, channel: int = OBJECT_CHANNEL) -> Tensor:
    """(..., N, 5) network-layout clouds in the TCP frame -> (...) the TCP's distance to the nearest point
    labelled ``channel`` (inf where none is seen)."""
    return pc[..., :3].norm(dim=-1).masked_fill(pc[..., channel] <= 0, float("inf")).amin(-1)


def hand_shield(
    delta: Tensor,
    pc: Tensor,
    clearance: float,
    back_away: float,
    slide: bool = False,
    roll: float = 0.0,
    roll_clearance: float = 0.0,
) -> Tensor:
    """(B, 6) egocentric steps and (B, N, 5) network-layout clouds in the TCP frame -> the steps, each one
    that would bring the gripper's body (``SHIELD_POINTS``) within ``clearance`` of the hand points its
    frame shows (at least ``MIN_HAND_POINTS``) replaced by a ``back_away`` translation from the nearest hand
    point to the nearest gripper point now: the experts' hand guard (``PlannerConfig.step_clearance``,
    ``back_away``) on what the wrist camera sees. With ``slide`` the step first only loses its translation
    toward that hand point (it goes on past the hand instead of backing off), and backs away where that
    still comes within the clearance. With ``roll`` (radians) it first tries the step turned about the
    approach axis by up to that much (``roll_candidates``, the smallest turn first), which points the
    fingers another way around the object, as the experts' replan goes to another grasp: backing straight
    off, the policy comes back along the same line (docs/results_dagger.md, section 28); a turned step is
    taken only where it keeps ``roll_clearance`` (0: ``clearance``) from the hand (at the shield's 1.5 cm a
    turned finger meets the side of the hand the frame does not show: section 29). The arm behind the
    gripper is not checked: no wrist frame shows it."""
    body = SHIELD_POINTS.to(delta.device, delta.dtype)

    def nearest_hand(step: Tensor, hand: Tensor) -> Tensor:
        return torch.cdist(transform(delta_to_matrix(step[None]), body[None])[0], hand).min()

    shielded = delta.clone()
    for i in range(len(delta)):
        hand = pc[i, pc[i, :, HAND_CHANNEL] > 0, :3].to(delta.dtype)
        if len(hand) < MIN_HAND_POINTS or nearest_hand(delta[i], hand) >= clearance:
            continue
        if roll > 0:
            keep = max(clearance, roll_clearance)
            clear = (c for c in roll_candidates(delta[i], roll) if nearest_hand(c, hand) >= keep)
            turned = next(clear, None)
            if turned is not None:
                shielded[i] = turned
                continue
        now = torch.cdist(body, hand)  # the way away from the hand: only a slide or a back-away needs it
        nearest = int(now.argmin())
        away = body[nearest // now.shape[1]] - hand[nearest % now.shape[1]]
        away = away / away.norm().clamp_min(1e-9)
        if slide:
            slid = delta[i].clone()
            slid[:3] -= torch.clamp(slid[:3] @ away, max=0.0) * away
            if nearest_hand(slid, hand) >= clearance:
                shielded[i] = slid
                continue
        shielded[i] = torch.cat([back_away * away, torch.zeros_like(away)])
    return shielded


SHIELD_ROLL_LEVELS = 3  # the shield's roll tries 1/3, 2/3 and all of ``hand_shield_roll``, each way


def roll_candidates(step: Tensor, roll: float, max_rot: float = MAX_DELTA_ROT) -> list[Tensor]:
    """(6,) an egocentric step -> the same step with its end pose turned about its own approach axis (z) by
    +-k/``SHIELD_ROLL_LEVELS`` of ``roll`` radians, k = 1.., the smallest turns first; the translation kept
    and the rotation vector shortened to ``max_rot`` (the controller's bound)."""
    net = Rotation.from_rotvec(step[3:].double().cpu().numpy())
    out = []
    for k in range(1, SHIELD_ROLL_LEVELS + 1):
        for sign in (1, -1):
            rotvec = (net * Rotation.from_rotvec([0, 0, sign * roll * k / SHIELD_ROLL_LEVELS])).as_rotvec()
            rotvec *= min(1.0, max_rot / max(float(np.linalg.norm(rotvec)), 1e-12))
            out.append(torch.cat([step[:3], torch.as_tensor(rotvec, dtype=step.dtype, device=step.device)]))
    return out


def object_points_ahead_of_pads(pc: Tensor, cfg: GenH2RConfig) -> Tensor:
    """(B, N, 5) network-layout clouds in the TCP frame -> (B, N) the object points in front of the pads: z
    from the closing region's near end to ``cfg.centre_object_ahead`` beyond its far end, |x| and |y| within
    twice its half widths (what the centring centres on and the slow approach slows for)."""
    lo, hi = cfg.closing_region_z
    half_x, half_y = 2 * cfg.closing_region_half_x, 2 * cfg.closing_region_half_y
    return object_points_in_box(pc, lo, hi + cfg.centre_object_ahead, half_x, half_y)


def slow_near_object(delta: Tensor, pc: Tensor, cfg: GenH2RConfig) -> Tensor:
    """(B, 6) egocentric steps and (B, N, 5) network-layout clouds in the TCP frame -> the steps, each
    translation cut to at most ``cfg.near_object_step`` metres where at least ``MIN_CENTRE_POINTS`` object
    points lie in front of the pads (``object_points_ahead_of_pads``; the turn kept): at 2-3 cm a step a
    pad reaches the object and brushes it for one whole control step (0.13 s, past the rules' 0.1 s
    release) before the grasp rule sees it between the pads (measured: it does not help, section 28)."""
    near = object_points_ahead_of_pads(pc, cfg).sum(-1, keepdim=True) >= MIN_CENTRE_POINTS
    length = delta[:, :3].norm(dim=-1, keepdim=True)
    cut = delta[:, :3] * (cfg.near_object_step / length.clamp_min(1e-9)).clamp(max=1)
    return torch.cat([torch.where(near, cut, delta[:, :3]), delta[:, 3:]], -1)


def centre_on_object(delta: Tensor, pc: Tensor, cfg: GenH2RConfig) -> Tensor:
    """(B, 6) egocentric steps and (B, N, 5) network-layout clouds in the TCP frame -> the steps with their
    sideways translation (x, y) moved ``cfg.centre_object_gain`` of the way toward the centroid of the
    object points in front of the pads (z from the closing region's near end to ``centre_object_ahead``
    beyond its far end, |x| and |y| within twice its half widths; at least ``MIN_CENTRE_POINTS``), the
    step that would centre them between the pads; the translation stays within ``cfg.max_delta_pos``."""
    ahead = object_points_ahead_of_pads(pc, cfg)
    if cfg.centre_hand_clearance > 0:
        ahead &= ~near_hand(pc, cfg.centre_hand_clearance)
    count = ahead.sum(-1, keepdim=True)
    centroid = (pc[..., :2] * ahead[..., None]).sum(-2) / count.clamp_min(1)
    sideways = delta[:, :2] + cfg.centre_object_gain * (centroid.to(delta.dtype) - delta[:, :2])
    centred = torch.cat([sideways, delta[:, 2:3]], -1)
    centred = centred * (cfg.max_delta_pos / centred.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1)
    return torch.where(count >= MIN_CENTRE_POINTS, torch.cat([centred, delta[:, 3:]], -1), delta)


def close_push(pc: Tensor, cfg: GenH2RConfig) -> Tensor:
    """(B, N, 5) network-layout clouds in the TCP frame at the close -> (B) metres the first close step moves
    forward along the approach axis: ``cfg.close_push_depth`` less the median depth behind the fingertips of
    the object points between the pads (from the pads' near end, ``PAD_DEPTH``, to the grasp rule's far end;
    at least ``MIN_CENTRE_POINTS``, else 0), at most ``close_push_depth``; halved, then 0, where the pushed
    gripper (``SHIELD_POINTS``) would come within ``cfg.hand_shield_clearance`` of the hand points seen."""
    far = max(cfg.closing_region_z[1], cfg.still_region_z[1] if cfg.still_region_z else -1.0)
    between = object_points_in_box(pc, -PAD_DEPTH, far, cfg.closing_region_half_x, cfg.closing_region_half_y)
    body = SHIELD_POINTS.to(pc.device, pc.dtype)
    push = torch.zeros(len(pc), dtype=pc.dtype, device=pc.device)
    for i in range(len(pc)):
        z = pc[i, between[i], 2]
        if len(z) < MIN_CENTRE_POINTS:
            continue
        want = float((cfg.close_push_depth + z.median()).clamp(0.0, cfg.close_push_depth))
        push[i] = _push_clear_of_hand(
            want, body, pc[i, pc[i, :, HAND_CHANNEL] > 0, :3], cfg.hand_shield_clearance
        )
    return push


def _push_clear_of_hand(want: float, body: Tensor, hand: Tensor, clearance: float) -> float:
    """The first of ``want``, half of it and 0 metres whose push along the approach axis keeps the gripper's
    ``body`` points ``clearance`` from the ``hand`` points (``want`` itself with the shield off or too few
    hand points to check)."""
    if clearance <= 0 or len(hand) < MIN_HAND_POINTS:
        return want
    for length in (want, want / 2):
        if torch.cdist(body + body.new_tensor([0.0, 0.0, length]), hand).min() >= clearance:
            return length
    return 0.0


def near_hand(pc: Tensor, distance: float) -> Tensor:
    """(B, N, 5) network-layout clouds -> (B, N) whether each point lies within ``distance`` of a hand point
    of its frame (none does in a frame with fewer than ``MIN_HAND_POINTS``)."""
    hand = pc[..., HAND_CHANNEL] > 0
    gaps = torch.cdist(pc[..., :3], pc[..., :3]).masked_fill(~hand[:, None, :], float("inf"))
    return (gaps.amin(-1) < distance) & (hand.sum(-1, keepdim=True) >= MIN_HAND_POINTS)


def near_object_weights(pc: Tensor, cfg: GenH2RConfig) -> Tensor:
    """(B, N, 5) network-layout clouds in the TCP frame -> (B) each frame's weight in the action loss:
    ``cfg.near_object_weight`` where a seen object point lies within ``cfg.near_object_distance`` of the
    TCP, else 1 (a frame that sees no object point is far)."""
    near = nearest_point_distance(pc) < cfg.near_object_distance
    return torch.where(near, cfg.near_object_weight, 1.0).to(pc.dtype)


class GenH2RPolicy(PreTrainedPolicy):
    config_class = GenH2RConfig
    name = "genh2r"

    def __init__(self, config: GenH2RConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        if config.keep_freed_memory and str(config.device).startswith("cpu"):
            keep_freed_memory()
        self.encoder = PointNet2Encoder(
            config.point_feature_dim,
            config.sa1,
            config.sa2,
            config.sa3_mlp,
            config.sa1_near_field,
            config.normalize_xyz,
        )
        self.register_buffer("feature_scale", feature_scale(config), persistent=False)
        self.state_encoder = (
            _mlp([STATE_FEATURE_DIM, STATE_EMBEDDING_DIM, STATE_EMBEDDING_DIM], batch_norm=True)
            if config.state_input
            else None
        )
        width_in = self.encoder.out_dim + (STATE_EMBEDDING_DIM if config.state_input else 0)
        self.fc = _mlp([width_in, *config.fc_dims], batch_norm=True)
        width = config.fc_dims[-1]
        k = config.action_hypotheses
        self.action_head = nn.Sequential(
            _mlp([width, config.head_dim, config.head_dim], False), nn.Linear(config.head_dim, 6 * k)
        )
        self.hypothesis_scores = nn.Linear(width, k) if k > 1 else None
        self.prediction_head = (
            nn.Sequential(
                _mlp([width, config.head_dim, config.head_dim], False),
                nn.Linear(config.head_dim, 6 * config.num_future),
            )
            if config.use_prediction
            else None
        )
        self.goal_head = (
            nn.Sequential(
                _mlp([width, config.head_dim, config.head_dim], False), nn.Linear(config.head_dim, GOAL_DIM)
            )
            if config.goal_head
            else None
        )
        scale = [config.max_delta_pos] * 3 + [config.max_delta_rot] * 3
        self.register_buffer("action_scale", torch.tensor(scale, dtype=torch.float32), persistent=False)
        self.register_buffer(
            "gripper_points", torch.tensor(GRIPPER_POINTS, dtype=torch.float32), persistent=False
        )
        self.post_grasp = PostGrasp(
            config.close_steps, config.retreat_steps, config.carry_step, config.goal_position
        )
        self.reset()

    # ------------------------------------------------------------------ LeRobot's interface
    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self):
        """Called at every episode start: forget the past frames, the last seen object, the grasp."""
        self._history: deque[tuple[Tensor, Tensor]] = deque(maxlen=self.config.history)  # frame stacking
        self._tracker = ObjectMotionTracker(self.config.history, **self.config.icp_settings)
        self._grasp_step: np.ndarray | None = None
        self._last_network_action: Tensor | None = None  # (B, 6), for hypothesis_choice="nearest_last"
        self._hand_seen: list[np.ndarray | None] = []  # per env: the last seen hand points' centre, world
        if not hasattr(self, "_motion_cache"):
            self._motion_cache: dict[int, Tensor] = {}  # training: dataset frame index -> motions
            self._centre_cache: dict[int, Tensor] = {}  # training: dataset frame index -> SA1's centres

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """L = L_action + lambda * L_pred on a batch of dataset frames (with their past frames)."""
        cfg = self.config
        self._check_training_targets(batch)
        pc, state = batch[OBS_POINTCLOUD], batch[OBS_STATE]
        if cfg.uses_history:
            pad = batch.get(f"{OBS_POINTCLOUD}_is_pad")
            pad = torch.zeros(pc.shape[:2], dtype=torch.bool, device=pc.device) if pad is None else pad.bool()
            cur, cur_tcp = pc[:, -1], pose_to_matrix(state[:, -1, STATE_TCP_POSE])
            past, past_tcp = pc[:, :-1], pose_to_matrix(state[:, :-1, STATE_TCP_POSE])
            pad = pad[:, :-1, None, None]
            past = torch.where(pad, cur[:, None], past)  # no past frame yet: the current one (no motion)
            past_tcp = torch.where(pad, cur_tcp[:, None], past_tcp)
            env_state = batch[OBS_ENV_STATE][:, -1] if cfg.use_prediction else None
            flow = (
                self._training_motion(batch.get("index"), cur, cur_tcp, past, past_tcp)
                if cfg.use_flow
                else None
            )
        else:
            cur, cur_tcp = pc, pose_to_matrix(state[..., STATE_TCP_POSE])
            past, past_tcp, flow = None, None, None
            env_state = batch[OBS_ENV_STATE] if cfg.use_prediction else None
            if cfg.use_flow:  # the tracker's motions, stored with the demonstrations
                flow = pose_to_matrix(batch[PAST_OBJECT_MOTION].to(cur.device, cur.dtype))
        now = state[:, -1] if cfg.uses_history else state
        out = self._outputs(cur, cur_tcp, past, past_tcp, flow, batch.get("index"), now)
        hypotheses, motion = out.hypotheses, out.motion

        expert = batch[ACTION].reshape(len(cur), -1)
        mask = (
            torch.ones(len(cur), device=cur.device) if cfg.train_on_post_grasp else (expert[:, 6] > 0).float()
        )
        if cfg.skip_still_labels:
            mask = mask * ~((expert[:, :6].abs().amax(-1) < STILL_LABEL) & (expert[:, 6] > 0))
        denom = mask.sum().clamp_min(1.0)
        pts = self.gripper_points
        moved, labelled = delta_to_matrix(hypotheses.actions), delta_to_matrix(expert[:, :6])
        chosen = hypotheses.best()
        predicted = pick(moved, chosen)  # the executed hypothesis's transform
        weight = mask * near_object_weights(cur, cfg)

        def weighted(per_frame: Tensor) -> Tensor:
            return (per_frame * weight).sum() / weight.sum().clamp_min(1e-12)

        if hypotheses.scores is None:
            loss = loss_action = weighted(point_matching_distance(predicted, labelled, pts))
            logs = {"loss_action": loss_action.item()}
        else:
            distances = point_matching_distance(moved, labelled[:, None], pts)
            parts = hypotheses_loss(distances, hypotheses.scores, cfg.hypothesis_relax)
            loss_action, loss_score = weighted(parts.action), weighted(parts.score)
            loss = loss_action + cfg.hypothesis_score_weight * loss_score
            logs = {  # loss_action_chosen: the executed hypothesis's distance, the open-loop error
                "loss_action": loss_action.item(),
                "loss_action_chosen": weighted(pick(distances, chosen)).item(),
                "loss_action_best": weighted(distances.amin(-1)).item(),  # had the scores picked the winner
                "loss_hypothesis_score": loss_score.item(),
                "hypothesis_accuracy": weighted((chosen == parts.winner).to(weight.dtype)).item(),
            }
        logs.update(turn_logs(predicted, labelled, weighted))
        if out.goal is not None:
            # the step the policy takes toward its goal with act_toward_goal, against the label
            stepped = delta_to_matrix(steps_toward_goals(out.goal))
            logs["loss_action_goal_step"] = weighted(point_matching_distance(stepped, labelled, pts)).item()
            if cfg.act_toward_goal:  # what it executes: the open-loop error (genh2r-imitation-error)
                logs["loss_action_chosen"] = logs["loss_action_goal_step"]
            column = GOAL_COLUMNS[cfg.goal_target]
            if column in batch:
                valid = weight * batch[EXPERT_GRASP_VALID].reshape(len(cur)).to(weight.dtype)
                aimed = pose_to_matrix(batch[column].reshape(len(cur), 7).to(cur.device, cur.dtype))

                def over_goals(per_frame: Tensor) -> Tensor:  # the weighted mean over frames with a goal
                    return (per_frame * valid).sum() / valid.sum().clamp_min(1e-12)

                loss_goal = over_goals(symmetric_goal_distance(out.goal, aimed, pts))
                loss = loss + cfg.goal_weight * loss_goal
                logs["loss_goal"] = loss_goal.item()
                miss = (out.goal[:, :3, 3] - aimed[:, :3, 3]).norm(dim=-1)
                logs["goal_translation_mm"] = 1000.0 * over_goals(miss).item()
                # the reference a goal head has to beat: the visible object points' centroid alone
                centroid_miss = (object_centroid(cur) - aimed[:, :3, 3]).norm(dim=-1)
                logs["goal_centroid_mm"] = 1000.0 * over_goals(centroid_miss).item()
        if motion is not None:
            # the object's motion from now to each future frame, in the current end-effector frame
            obj_now = invert(cur_tcp) @ pose_to_matrix(env_state[:, ENV_OBJECT_POSE])
            future = pose_to_matrix(batch[FUTURE_OBJECT_POSES].to(cur.device))
            target = future @ invert(obj_now)[:, None]
            dist = point_matching_distance(delta_to_matrix(motion), target, pts).mean(-1)
            loss_pred = (dist * mask).sum() / denom
            loss = loss + cfg.prediction_weight * loss_pred
            logs["loss_prediction"] = loss_pred.item()
        return loss, logs

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One 7D action per env from the current frame; the past frames live in the policy."""
        if self.training:  # Module.eval walks every submodule: ~0.5 ms a step
            self.eval()
        cfg = self.config
        pc = batch[OBS_POINTCLOUD]
        tcp = pose_to_matrix(batch[OBS_STATE][..., STATE_TCP_POSE].float())
        b = len(pc)
        if self._grasp_step is None or len(self._grasp_step) != b:
            self._grasp_step = np.full(b, -1)
            self._close_push = np.zeros(b)  # metres the first close step moves in (``close_push_depth``)
            self._hand_seen = [None] * b
        self._remember_hand(pc, tcp)
        in_region = closing_region_count(pc, cfg) >= cfg.grasp_min_points

        seen = self._tracker.see(pc, tcp)
        past = past_tcp = flow = None
        if cfg.use_flow:
            flow = self._tracker.update(seen, tcp)
        elif cfg.frame_stacking:
            frames = list(self._history)
            frames = [(seen, tcp)] * (cfg.history - len(frames)) + frames  # pad with the current frame
            past = torch.stack([f[0] for f in frames], 1)
            past_tcp = torch.stack([f[1] for f in frames], 1)
            self._history.append((seen, tcp))
        previous = self._last_network_action
        previous = previous if previous is not None and len(previous) == b else None
        delta = self.network_action(seen, tcp, past, past_tcp, flow, batch[OBS_STATE], previous=previous)
        self._last_network_action = delta
        if cfg.translation_gain != 1.0:
            bound = cfg.max_delta_pos
            delta = torch.cat([(delta[:, :3] * cfg.translation_gain).clamp(-bound, bound), delta[:, 3:]], -1)

        if cfg.centre_object_gain > 0:  # before the shield: keeping off the hand comes first
            delta = centre_on_object(delta, pc, cfg)
        if cfg.near_object_step > 0:
            delta = slow_near_object(delta, pc, cfg)
        if cfg.hand_shield_clearance > 0:
            delta = hand_shield(
                delta,
                pc,
                cfg.hand_shield_clearance,
                cfg.hand_shield_back_away,
                cfg.hand_shield_slide,
                cfg.hand_shield_roll,
                cfg.hand_shield_roll_clearance,
            )
        if cfg.still_region_z is not None:  # stopped with the object between the pads: close there too
            still = delta[:, :3].norm(dim=-1) < cfg.still_translation
            in_region |= still & (closing_region_count(pc, cfg, cfg.still_region_z) >= cfg.grasp_min_points)
        fires = (self._grasp_step < 0) & in_region.cpu().numpy()
        if cfg.close_push_depth > 0 and fires.any():
            self._close_push[fires] = close_push(pc[torch.from_numpy(fires).to(pc.device)], cfg).cpu().numpy()
        self._grasp_step[fires] = 0
        action = torch.cat([delta, torch.full_like(delta[:, :1], GRIPPER_OPEN)], -1)
        tcp_np = tcp.cpu().numpy().astype(np.float64)
        for i in np.flatnonzero(self._grasp_step >= 0):  # the grasp rule: close, retreat, carry (open loop)
            step = self.post_grasp.action(tcp_np[i], int(self._grasp_step[i]), self._hand_seen[i])
            if self._grasp_step[i] == 0:  # the close: in to the pads' depth first (``close_push_depth``)
                step[2] += self._close_push[i]
            action[i] = torch.from_numpy(step)
            self._grasp_step[i] += 1
        return action

    @torch.no_grad()
    def network_action(
        self,
        pc: Tensor,
        tcp: Tensor,
        past: Tensor | None = None,
        past_tcp: Tensor | None = None,
        motion: Tensor | None = None,
        state: Tensor | None = None,
        previous: Tensor | None = None,
    ) -> Tensor:
        """The network's (B, 6) egocentric action on network-layout clouds (B, N, 5) at TCP poses (B, 4, 4),
        with the flow's object motions (B, n, 4, 4) or the stacked past frames, and (``state_input``) the
        robot's ``observation.state`` (B, 16): what ``select_action`` drives with before the grasp rule
        fires; ``previous`` (B, 6): the network actions of the last step, for ``hypothesis_choice``. Each
        env is computed alone, as the tracker's ICP is: an episode must not depend on how many envs share
        the policy. A probe may override it (the expert drives, the rest stays the policy's:
        ``genh2r-diagnose grasp-rule``)."""
        rule = self.config.hypothesis_choice

        def one_env(*x, state, previous):
            out = self._outputs(*x, state=state)
            if self.config.act_toward_goal:
                return steps_toward_goals(out.goal)
            return choose_hypothesis(out.hypotheses, previous, rule)

        return one_env_at_a_time(one_env, pc, tcp, past, past_tcp, motion, state=state, previous=previous)

    def grasp_started(self, i: int = 0) -> bool:
        """Whether env ``i``'s grasp rule has fired this episode (its actions are now the grasp script's)."""
        return self._grasp_step is not None and i < len(self._grasp_step) and bool(self._grasp_step[i] >= 0)

    # ------------------------------------------------------------------ the network
    def _check_training_targets(self, batch: dict[str, Tensor]) -> None:
        """The dataset columns that training reads beside the observations, or an error that says why
        they are missing: demonstrations written before a column existed, or a LeRobot whose batch
        converter drops them (``lerobot_compat.keep_batch_keys``)."""
        cfg = self.config
        needed = [FUTURE_OBJECT_POSES] if cfg.use_prediction else []
        if cfg.use_flow and cfg.flow_from_dataset:
            needed.append(PAST_OBJECT_MOTION)
        if cfg.goal_head and self.training:  # evaluation (genh2r-imitation-error) may score without them
            needed += [GOAL_COLUMNS[cfg.goal_target], EXPERT_GRASP_VALID]
        missing = [k for k in needed if k not in batch]
        if not missing:
            return
        if not training_targets_are_kept():
            raise ValueError(
                f"the training batch has no {missing}: this LeRobot's batch converter "
                "(lerobot.processor.converters.batch_to_transition) has no list of extra keys to keep any "
                "more, so lerobot_compat.keep_batch_keys() could not register them and the "
                "preprocessor dropped them; the plugin does not support this LeRobot version"
            )
        hint = (
            ", or set --policy.flow_from_dataset=false to compute the flow with ICP from the past frames"
            if PAST_OBJECT_MOTION in missing
            else " with --goal-labels (genh2r-generate; goal_labels in a genh2r-dagger recipe) for "
            "--policy.goal_head"
            if GOAL_COLUMNS[cfg.goal_target] in missing
            else ""
        )
        raise ValueError(
            f"the dataset has no {missing} (demonstrations written before it existed): generate them "
            f"again{hint}"
        )

    def _training_motion(self, index, cur, cur_tcp, past, past_tcp) -> Tensor:
        """Past -> now object motions for a training batch. ICP is a deterministic function of the frames,
        so each dataset frame's motions are computed once and kept (by LeRobot's global frame ``index``)."""

        def motion(rows) -> Tensor:
            c, p = cur[rows], past[rows]
            return object_motion(
                c[..., :3],
                c[..., OBJECT_CHANNEL] > 0,
                cur_tcp[rows],
                p[..., :3],
                p[..., OBJECT_CHANNEL] > 0,
                past_tcp[rows],
                **self.config.icp_settings,
            )

        keys = self._frame_keys(index, len(cur))
        if keys is None:
            return motion(slice(None))
        return _kept_per_frame(self._motion_cache, keys, motion, cur.device)

    def _frame_keys(self, index, b: int) -> list[int] | None:
        """LeRobot's global frame indices of a training batch, or None where the batch has none."""
        keys = None if index is None else [int(i) for i in torch.as_tensor(index).reshape(-1).tolist()]
        return keys if keys is not None and len(keys) == b else None

    def _training_centres(self, index, xyz: Tensor) -> Tensor | None:
        """SA1's farthest-point centres of each frame of a training batch: a function of the frame's points
        alone, so sampled once per dataset frame and kept, as the flow's motions are."""
        keys = self._frame_keys(index, len(xyz))
        if keys is None:
            return None

        def centres(rows: Tensor) -> Tensor:
            return self.encoder.sa1.sample_centres(xyz[rows])

        return _kept_per_frame(self._centre_cache, keys, centres, xyz.device)

    def _outputs(
        self,
        pc: Tensor,
        tcp: Tensor,
        past: Tensor | None,
        past_tcp: Tensor | None,
        motion: Tensor | None,
        index: Tensor | None = None,
        state: Tensor | None = None,
    ) -> NetworkOutput:
        """pc (B, N, 5) ego, tcp (B, 4, 4); past (B, n, N, 5), past_tcp (B, n, 4, 4), oldest first;
        motion (B, n, 4, 4) the object's world motion from each past frame to now (with the flow);
        ``index``: the batch's dataset frame indices, in training (SA1's centres are kept per frame);
        ``state`` (B, 16): the robot's ``observation.state``, read with ``state_input``."""
        cfg = self.config
        if cfg.state_input and state is None:
            raise ValueError("policy.state_input is set: the network needs observation.state (B, 16)")
        xyz = pc[..., :3]
        if cfg.use_flow:
            features = torch.cat([pc, coordinates_in_past(xyz, tcp, motion)], -1)
        elif cfg.frame_stacking:
            n = past.shape[1]
            to_now = invert(tcp)[:, None] @ past_tcp  # each past ego frame -> the current one
            clouds = torch.cat(
                [torch.cat([transform(to_now, past[..., :3]), past[..., 3:5]], -1), pc[:, None]], 1
            )
            stamp = torch.eye(n + 1, dtype=pc.dtype, device=pc.device)[None, :, None].expand(
                len(pc), -1, pc.shape[1], -1
            )
            features = torch.cat([clouds, stamp], -1).flatten(1, 2)
            xyz = features[..., :3]
        else:
            features = pc
        centres = self._training_centres(index, xyz) if self.training and index is not None else None
        if cfg.normalize_xyz:
            features = features * self.feature_scale
        h = self.encoder(xyz, features, sa1_centres=centres)
        if self.state_encoder is not None:
            h = torch.cat([h, self.state_encoder(state_features(state.to(h.dtype)))], -1)
        h = self.fc(h)
        actions = torch.tanh(self.action_head(h).reshape(len(pc), cfg.action_hypotheses, 6))
        scores = self.hypothesis_scores(h) if self.hypothesis_scores is not None else None
        motion = None
        if self.prediction_head is not None:
            motion = self.prediction_head(h).reshape(len(pc), cfg.num_future, 6)
        goal = None
        if self.goal_head is not None:
            goal = goal_pose(self.goal_head(h), object_centroid(pc) if cfg.goal_from_object else None)
        return NetworkOutput(ActionHypotheses(actions * self.action_scale, scores), motion, goal)

    # ------------------------------------------------------------------ helpers
    def _remember_hand(self, pc: Tensor, tcp: Tensor) -> None:
        """Keep where each env last saw the person's hand (the centre of its hand points, world frame):
        the post-grasp carry goes around it, as the experts' does around the hand they know."""
        hand = pc[..., HAND_CHANNEL] > 0
        for i in np.flatnonzero((hand.sum(-1) >= MIN_HAND_POINTS).cpu().numpy()):
            center = pc[i, hand[i], :3].double().mean(0).cpu().numpy()
            self._hand_seen[i] = (tcp[i].double().cpu().numpy() @ np.append(center, 1.0))[:3]

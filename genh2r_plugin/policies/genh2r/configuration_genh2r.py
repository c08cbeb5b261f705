"""Configuration of the GenH2R policy: the network of the official code, its losses and the grasp rule."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim.optimizers import AdamConfig

from ...constants import GOAL_CENTER, OBS_POINTCLOUD
from ...geometry import ACTION_DIM
from ...motion import ICP_SETTINGS, MOTION_HISTORY
from ...observation import ENV_STATE_DIM, STATE_DIM
from .pointnet2 import NearField

HYPOTHESIS_CHOICES = ("score", "nearest_last")
# what the goal head learns (``goal_target``): the grasp where the label aims ("aim": on the landmark's
# forecast object pose while reaching) or that grasp on the object where the frame shows it ("now")
GOAL_TARGETS = ("aim", "now")
PAD_DEPTH = 0.045  # metres: the Panda's finger pads along the approach axis, behind the fingertips (the TCP)


@PreTrainedConfig.register_subclass("genh2r")
@dataclass
class GenH2RConfig(PreTrainedConfig):
    """Inputs: ``observation.pointcloud`` (N, 4: xyz mm in the end-effector frame + label) and
    ``observation.state`` (its last 7 values: the TCP world pose, for the 4D flow and the grasp rule).

    The ablations of the paper's Table 2 are flags: ``use_flow=False`` (w/o flow),
    ``use_prediction=False`` (w/o prediction), both (w/o both), and ``frame_stacking=True`` (the past
    clouds stacked as extra points instead of the flow).
    """

    n_obs_steps: int = 1
    num_points: int = 1024
    history: int = 3  # n past frames for the flow (or the stack)
    use_flow: bool = True
    # train on the object motions stored with the demonstrations (``past_object_motion``: the run-time
    # tracker's, computed once at generation) instead of loading the past clouds and running ICP on them
    flow_from_dataset: bool = True
    use_prediction: bool = True
    frame_stacking: bool = False
    num_future: int = 3  # future object poses the prediction head forecasts
    prediction_weight: float = 0.1  # lambda in L = L_action + lambda * L_pred
    train_on_post_grasp: bool = False  # frames after the gripper closes are the grasp rule's, not learned
    # Leave out of the loss the frames whose label does not move at all with the gripper open: the expert
    # waiting where it finds no reachable grasp (19 % of a driven DAgger round's labels). Measured on that
    # round, it did not change what the fine-tuned policy does (docs/results_dagger.md, section 4).
    skip_still_labels: bool = False
    # Weight in the action loss of the frames whose nearest seen object point lies within
    # ``near_object_distance`` (m) of the TCP, against 1 for the others (1: every frame alike). The learned
    # policies arrive and then fail in the last 10 cm, which is 19 % of the open-gripper training frames
    # (docs/results_dagger.md, section 7).
    near_object_weight: float = 1.0
    near_object_distance: float = 0.1

    # PointNet++ (as the official network): (centres, radius, samples, MLP) per set abstraction
    sa1: tuple[int, float, int, tuple[int, ...]] = (32, 0.02, 64, (64, 64, 128))
    sa2: tuple[int, float, int, tuple[int, ...]] = (32, 0.04, 128, (128, 128, 256))
    sa3_mlp: tuple[int, ...] = (256, 256, 512)
    # Of SA1's centres, how many the farthest-point sampling draws first from the points within
    # ``sa1_near_radius`` (m) of the TCP (0: the official network, every centre over the whole cloud). The
    # open-loop error near the object is no better than a constant's (docs/results_dagger.md, section 12),
    # and 32 centres over the whole cloud leave the object between the fingers a handful of them.
    sa1_near_centres: int = 0
    sa1_near_radius: float = 0.1
    # Coordinates into the network's first layers in units of ``pointnet2.XYZ_UNIT`` (10 cm) and each ball's
    # offsets in units of its radius, instead of metres (as pointnet2_ops' ``normalize_xyz``): the same
    # network up to a rescaling of those layers' weights. In metres a 2 cm ball's offsets are ~50 times
    # smaller than the label channels, and at lr 1e-4 Adam grows their weights too slowly for the local
    # shape to count: the network fits 60 episodes only to 24.6 mm (docs/results_dagger.md, section 15).
    normalize_xyz: bool = False
    # The robot's joints and the TCP's world pose (``observation.state``) into the network beside the
    # cloud's feature (not the paper's, whose network reads the cloud alone). The expert's target depends on
    # what an end-effector-frame cloud does not show: which grasps the arm reaches from its joints, and
    # which side of the object faces the robot's base (docs/results_dagger.md, section 17).
    state_input: bool = False
    fc_dims: tuple[int, ...] = (1024, 512)
    head_dim: int = 256
    # Action hypotheses the head outputs (1: the paper's single action). With K > 1 the head proposes K
    # actions and a score for each; training moves the hypothesis nearest the label (relaxed winner takes
    # all: ``hypothesis_relax`` of the loss spread over the others, so none is left where no label lies)
    # and teaches the scores which one that was (cross entropy, weight ``hypothesis_score_weight``); the
    # policy executes the best-scored one. One regression head averages labels that point different ways
    # from frames it cannot tell apart, and the mean is shorter than any of them: the learner slowed to
    # 0.3 of its labels' step in its own states (docs/results_dagger.md, section 21).
    action_hypotheses: int = 1
    hypothesis_relax: float = 0.05
    hypothesis_score_weight: float = 0.01
    # Run time, with hypotheses: which one the policy executes. "score": the best-scored; "nearest_last":
    # from the second step of an episode on, the one nearest (point matching) the action it executed last,
    # so that it keeps to one way where the scores cannot tell the ways apart.
    hypothesis_choice: str = "score"
    # A goal head (not the paper's): the grasp the expert's label heads for (``expert_grasp``, recorded by
    # genh2r-generate --goal-labels), predicted in the TCP frame (translation in ``pointnet2.XYZ_UNIT``,
    # rotation as two columns) and trained by point matching, a half turn about the approach axis either
    # way (the gripper's symmetry), at ``goal_weight`` beside the action loss. The label is a step of at most
    # 3 cm toward that grasp's stand-off, so its direction is the goal's seen from afar: a goal off by e at
    # distance d turns the step by about e / d, where the step regressed directly is as far off as the labels
    # spread (docs/results_dagger.md, section 23). ``act_toward_goal``: the policy executes the label's own
    # step toward the predicted goal (``demos.planners.goal_step``) instead of the action head's.
    goal_head: bool = False
    goal_target: str = "aim"  # GOAL_TARGETS
    # the goal's translation as an offset from the centroid of the frame's object points (the TCP where none
    # is seen) instead of from the TCP: held out, that centroid alone lies 35 mm from the grasp on the object
    # now, nearer than the TCP-anchored head's 45 (docs/results_dagger.md, section 23)
    goal_from_object: bool = False
    goal_weight: float = 1.0
    act_toward_goal: bool = False

    # ICP between the current and past object clouds (world frame)
    icp_iterations: int = 10
    icp_points: int = 256
    icp_max_correspondence: float = 0.05  # metres
    min_object_points: int = 16  # fewer: the object is occluded; keep the last cloud that saw it

    # The action: tanh scaled to the controller's bounds
    max_delta_pos: float = 0.06
    max_delta_rot: float = math.pi / 6
    # Run time only: the network's translation times this before it is sent (1: as trained). The controller
    # moves the TCP about 74 % of a commanded delta per step, so the planning expert, whose plan runs ahead
    # of the arm, commands a median 29.7 mm where its state-based label (a step from where the arm is) says
    # 15.3 mm: a policy imitating those labels moves at half the expert's speed (docs/results_dagger.md,
    # "The labels are half the expert's step").
    translation_gain: float = 1.0

    # The grasp rule (GA-DDPG heuristic): points in the closing region -> close, retreat, carry to goal.
    # The region is in the cloud's frame, the TCP (origin between the fingertips, +z the approach): the
    # finger pads' span (``scenes.grasps.closing_region_points``: z -4.5..0 cm, y +-4 cm) plus 1 cm ahead.
    # The z 6..11 cm used before (GA-DDPG's) fits only from the hand link, 10.34 cm behind the TCP.
    grasp_min_points: int = 50
    closing_region_z: tuple[float, float] = (-0.045, 0.01)
    closing_region_half_y: float = 0.04
    closing_region_half_x: float = 0.02
    # The stillness-gated region (None: off): the rule also closes once this region holds grasp_min_points
    # object points while the commanded translation is under ``still_translation`` metres, i.e. the policy
    # has stopped with the object between the pads. Beside a deep ``closing_region_z`` (which fires only
    # where the grasp holds, and often never: the camera sees few points there) it closes a policy that has
    # arrived without closing one that is still pushing in (docs/results_dagger.md, section 10).
    still_region_z: tuple[float, float] | None = None
    still_translation: float = 0.005
    # Run time only, a safety layer (not the paper's; 0: off): before the grasp rule fires, a step that
    # would bring the gripper's fingers and palm within ``hand_shield_clearance`` metres of the hand points
    # the frame shows becomes a ``hand_shield_back_away`` step away from the nearest of them, as the
    # experts' hand guard backs the arm away (``PlannerConfig.step_clearance`` 2.5 cm, ``back_away`` 3 cm).
    hand_shield_clearance: float = 0.0
    hand_shield_back_away: float = 0.03
    # the shielded step first only loses its translation toward the hand (it slides past it), backing away
    # where that still comes within the clearance
    hand_shield_slide: bool = False
    # Run time only (not the paper's; 0: off): before backing away, the shield tries the step turned about the
    # approach axis by up to this many radians (``modeling_genh2r.roll_candidates``): the fingers another way
    # round the object instead of back along the same line (the shipped checkpoint: 30°, keeping 2.5 cm;
    # docs/results_dagger.md, section 29)
    hand_shield_roll: float = 0.0
    # metres a turned step must keep from the hand points (0: ``hand_shield_clearance``)
    hand_shield_roll_clearance: float = 0.0
    # Run time only (not the paper's; 0: off): before the grasp rule fires, where at least
    # ``MIN_CENTRE_POINTS`` object points lie in front of the pads (up to ``centre_object_ahead`` metres
    # beyond the closing region, within twice its half widths), the step's sideways translation (TCP x, y)
    # moves ``centre_object_gain`` of the way from the network's to the one that puts those points' centroid
    # between the pads: a drop before the close is a pad brushing an object approached off-centre.
    centre_object_gain: float = 0.0
    centre_object_ahead: float = 0.05
    # Run time only (0: off): object points within this many metres of a hand point the frame shows are left
    # out of that centroid: the gripper centres on the part of the object clear of the hand (the experts
    # grasp only hand-clear candidates), not on the middle, where the shield turns it back from the hand
    centre_hand_clearance: float = 0.0
    # Run time only (not the paper's; 0: off): where those object points lie in front of the pads, the step's
    # translation is cut to at most this many metres (the turn kept), so the pads reach the object slowly
    # enough for the grasp rule to close before a pad brushing it makes the person let go
    near_object_step: float = 0.0
    # Run time only (not the paper's; 0: off): where the grasp rule fires with the object points between the
    # pads a median d behind the fingertips, d under this many metres, the first close step also moves the
    # TCP ``close_push_depth - d`` forward along the approach axis (at most ``close_push_depth``; shorter
    # where the gripper would come within the shield's clearance of the hand points seen): a close at the
    # fingertips (6-9 mm in) is the drop after the close, a close 5-19 mm in holds (section 28)
    close_push_depth: float = 0.0
    close_steps: int = 4
    retreat_steps: int = 3
    carry_step: float = 0.03
    goal_position: tuple[float, float, float] = GOAL_CENTER

    # On CPU, keep freed memory in the process (glibc's mallopt, ``cpu_memory.py``) so that a training
    # step's large tensors reuse the last step's pages instead of faulting fresh ones in: 1.07-1.10x a step
    # at batch 64, 1.7-2.3x at 256 on 2 cores (docs/benchmarks.md). Process-wide, for the life of the process.
    keep_freed_memory: bool = True

    # Training preset (paper: Adam, lr 1e-3, weight decay 1e-4, batch 256)
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self):
        super().__post_init__()
        if self.history < 1:
            raise ValueError(f"policy.history must be >= 1, got {self.history}")
        if self.use_flow and self.frame_stacking:
            raise ValueError("policy.use_flow and policy.frame_stacking are alternatives; set one of them")
        icp = self.icp_settings
        if self.use_flow and self.flow_from_dataset and (self.history, icp) != (MOTION_HISTORY, ICP_SETTINGS):
            raise ValueError(
                f"the demonstrations' stored motions use history={MOTION_HISTORY} and ICP {ICP_SETTINGS}; "
                f"got history={self.history} and ICP {icp}: set --policy.flow_from_dataset=false to "
                "compute the flow from the past frames with these settings"
            )
        if not 0 < self.translation_gain <= 4:
            raise ValueError(f"policy.translation_gain must be in (0, 4], got {self.translation_gain}")
        if self.near_object_weight <= 0 or self.near_object_distance <= 0:
            raise ValueError(
                "policy.near_object_weight and policy.near_object_distance must be > 0, got "
                f"{self.near_object_weight} and {self.near_object_distance}"
            )
        for name in ("closing_region_z", "still_region_z"):
            z = getattr(self, name)
            if z is not None and not (len(z) == 2 and z[0] < z[1]):
                raise ValueError(f"policy.{name} must be [lo, hi] with lo < hi (metres, TCP frame), got {z}")
        if not 0 < self.still_translation <= self.max_delta_pos:
            raise ValueError(
                f"policy.still_translation must be in (0, {self.max_delta_pos}] m, "
                f"got {self.still_translation}"
            )
        if not 0 <= self.hand_shield_clearance <= 0.1:
            raise ValueError(
                "policy.hand_shield_clearance must be in [0, 0.1] m (0: off), "
                f"got {self.hand_shield_clearance}"
            )
        if not 0 <= self.centre_object_gain <= 1 or not 0 < self.centre_object_ahead <= 0.2:
            raise ValueError(
                "policy.centre_object_gain must be in [0, 1] (0: off) and policy.centre_object_ahead in "
                f"(0, 0.2] m, got {self.centre_object_gain} and {self.centre_object_ahead}"
            )
        if not 0 <= self.near_object_step <= self.max_delta_pos:
            raise ValueError(
                f"policy.near_object_step must be in [0, {self.max_delta_pos}] m (0: off), "
                f"got {self.near_object_step}"
            )
        if not 0 <= self.close_push_depth <= PAD_DEPTH:
            raise ValueError(
                f"policy.close_push_depth must be in [0, {PAD_DEPTH}] m (0: off; the pads are "
                f"{PAD_DEPTH} m deep), got {self.close_push_depth}"
            )
        if not 0 <= self.centre_hand_clearance <= 0.1:
            raise ValueError(
                "policy.centre_hand_clearance must be in [0, 0.1] m (0: off), "
                f"got {self.centre_hand_clearance}"
            )
        if not 0 <= self.hand_shield_roll <= self.max_delta_rot:
            raise ValueError(
                "policy.hand_shield_roll must be in [0, policy.max_delta_rot = "
                f"{self.max_delta_rot:.6f}] rad (0: off), got {self.hand_shield_roll}"
            )
        if not 0 <= self.hand_shield_roll_clearance <= 0.1:
            raise ValueError(
                "policy.hand_shield_roll_clearance must be in [0, 0.1] m (0: the shield's clearance), "
                f"got {self.hand_shield_roll_clearance}"
            )
        if not 0 < self.hand_shield_back_away <= self.max_delta_pos:
            raise ValueError(
                f"policy.hand_shield_back_away must be in (0, {self.max_delta_pos}] m, "
                f"got {self.hand_shield_back_away}"
            )
        if not 0 <= self.sa1_near_centres <= self.sa1[0]:
            raise ValueError(
                f"policy.sa1_near_centres must be in [0, {self.sa1[0]}] (SA1's centres), "
                f"got {self.sa1_near_centres}"
            )
        if self.sa1_near_radius <= 0:
            raise ValueError(f"policy.sa1_near_radius must be > 0 (metres), got {self.sa1_near_radius}")
        if not 1 <= self.action_hypotheses <= 16:
            raise ValueError(f"policy.action_hypotheses must be in [1, 16], got {self.action_hypotheses}")
        if not 0 <= self.hypothesis_relax < 1 or self.hypothesis_score_weight < 0:
            raise ValueError(
                "policy.hypothesis_relax must be in [0, 1) and policy.hypothesis_score_weight >= 0, got "
                f"{self.hypothesis_relax} and {self.hypothesis_score_weight}"
            )
        if self.hypothesis_choice not in HYPOTHESIS_CHOICES:
            raise ValueError(
                f"policy.hypothesis_choice must be one of {HYPOTHESIS_CHOICES}, "
                f"got {self.hypothesis_choice!r}"
            )
        if self.goal_target not in GOAL_TARGETS:
            raise ValueError(f"policy.goal_target must be one of {GOAL_TARGETS}, got {self.goal_target!r}")
        if self.goal_weight < 0:
            raise ValueError(f"policy.goal_weight must be >= 0, got {self.goal_weight}")
        if self.act_toward_goal and not self.goal_head:
            raise ValueError(
                "policy.act_toward_goal steps toward the goal head's grasp: set policy.goal_head"
            )
        if self.prediction_weight < 0:
            raise ValueError(f"policy.prediction_weight must be >= 0, got {self.prediction_weight}")

    @property
    def icp_settings(self) -> dict:
        """The tracker's ICP keyword arguments (``flow.icp``)."""
        return {
            "iterations": self.icp_iterations,
            "num_points": self.icp_points,
            "max_correspondence": self.icp_max_correspondence,
            "min_points": self.min_object_points,
        }

    @property
    def uses_history(self) -> bool:
        """Whether a training batch carries the past frames: for frame stacking, and for the flow
        unless it comes stored with the demonstrations."""
        return self.frame_stacking or (self.use_flow and not self.flow_from_dataset)

    @property
    def sa1_near_field(self) -> NearField:
        """Where SA1 draws its first centres (``pointnet2.NearField``)."""
        return NearField(self.sa1_near_centres, self.sa1_near_radius)

    @property
    def point_feature_dim(self) -> int:
        """Per-point input: xyz, one-hot (object, hand), and 3 per past frame (flow) or a frame index."""
        if self.use_flow:
            return 5 + 3 * self.history
        if self.frame_stacking:
            return 5 + self.history + 1
        return 5

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if OBS_POINTCLOUD not in self.input_features:
            raise ValueError(
                f"the genh2r policy needs the input feature {OBS_POINTCLOUD!r} (a GenH2R dataset or "
                f"--env.type=genh2r); got {sorted(self.input_features)}"
            )
        state = self.input_features.get("observation.state")
        if state is None or state.shape[-1] < 7:
            raise ValueError(
                "the genh2r policy needs 'observation.state' ending with the TCP pose (xyz, wxyz)"
            )
        if self.output_features.get("action") is None or self.output_features["action"].shape[-1] != 7:
            raise ValueError("the genh2r policy outputs a 7D action [dx, dy, dz, rx, ry, rz, gripper]")

    @property
    def observation_delta_indices(self) -> list[int] | None:
        return list(range(-self.history, 1)) if self.uses_history else None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None


def handover_config(num_points: int = 1024, device: str = "cpu", **fields) -> GenH2RConfig:
    """The policy's config for the task's observations as a genh2r dataset and the env give them: the
    (num_points, 4) cloud, the state, the privileged environment state and the 7-D action; ``fields``:
    any other GenH2RConfig field. What ``lerobot-train`` builds from a dataset, for code that builds a
    policy without one (benchmarks, probes, tests)."""
    features = {
        OBS_POINTCLOUD: PolicyFeature(FeatureType.STATE, (num_points, 4)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (ENV_STATE_DIM,)),
    }
    action = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    return GenH2RConfig(
        input_features=features, output_features=action, device=device, num_points=num_points, **fields
    )

"""The numbers and names every layer shares, each defined once.

The control period and the time limit are HandoverSim's (paper: 130 ms steps, 13 s episodes); the goal
is the region the object is carried to; the feature keys are the dataset's and the env's names.
"""

from __future__ import annotations

ENV_ID = "GenH2R-Handover-v0"  # the ManiSkill task (``gym.make(ENV_ID, split=...)``)

CONTROL_DT = 0.13  # seconds per control step
FPS = 1.0 / CONTROL_DT  # the datasets' frame rate
T_MAX = 13.0  # seconds: an episode that has not succeeded by then times out

GOAL_CENTER = (0.61, -0.20, 1.25)  # metres, world frame: the centre of the goal region
GOAL_RADIUS = 0.15  # metres: the object's centre within this of GOAL_CENTER succeeds

METRICS_FILE = "genh2r_metrics.json"  # what lerobot-eval --env.type=genh2r writes beside eval_info.json

TASK = "take the object from the person's hand and bring it to the goal"  # the datasets' task string

OBS_POINTCLOUD = "observation.pointcloud"  # (N, 4) wrist cloud: xyz (mm, TCP frame) + label
FUTURE_OBJECT_POSES = "future_object_poses"  # the forecasting loss's target
PAST_OBJECT_MOTION = "past_object_motion"  # the tracker's motions: the flow's input at training
# the grasp the expert's label heads for, in the frame's TCP frame (a pose: xyz, wxyz), and whether the label
# has one (``genh2r-generate --goal-labels``): the goal head's target (``GenH2RConfig.goal_head``)
EXPERT_GRASP = "expert_grasp"
# the same grasp on the object where it is now (the reach's aim is on the landmark's forecast pose)
EXPERT_GRASP_NOW = "expert_grasp_now"
EXPERT_GRASP_VALID = "expert_grasp_valid"

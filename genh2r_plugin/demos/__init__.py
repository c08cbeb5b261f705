"""Expert demonstrations: grasps, planners, and the LeRobotDataset they are written to."""

# Raised whenever what the experts do changes, so that demonstrations of two versions are never mixed in
# one dataset or one results table. 2: the whole arm keeps clear of the person's hand at the chosen
# grasp, and a plan the hand has moved into is dropped. 3: a reach step that would bring the arm within
# 1 cm of where the hand will be backs away instead; the post-grasp carry turns to the arm's rest
# orientation and goes around the hand. 4: where no grasp is reachable for the planned pose, the planner
# tries the ready-pose IK seed, the object's pose now and a quarter of the joint-limit margin (as the
# state-based label does); the carry to the goal moves 5 cm a step, not 3. 5: the experts execute their
# own state-based labels, a straight step toward the chosen grasp's stand-off (``PlannerConfig.act_by_label``
# and ``label_reach``; version 4's planning experts: ``act_by_label=False``, ``label_reach="path"``).
# 6: the hand guard of a straight reach label checks the arm where the step would take it, with a 2.5 cm
# clearance (``guard_step``, ``step_clearance``; version 5: ``guard_step=False, step_clearance=0.01``).
# 7: the reach label turns in proportion to its step, across the whole approach ("along"), and the grasp is
# chosen by its stand-off, turn and approach side ("steady"); version 6: ``label_reach="straight"``,
# ``grasp_choice="nearest"``. On t0_test 0-199 the landmark expert's S 72.5 -> 83.0, AS 42.0 -> 49.6
# (docs/experts.md). 8: the arm's points on the fingers sit where the fingers are (``ik.OPEN_FINGER_JOINT``;
# up to 7 they sat on a closed gripper, 4 cm in, and the hand guard and the path optimiser missed the
# fingers' outer sides, where the reach's hand contacts touched); the reach goes for a grasp whose
# collision shapes keep clear of the hand where one is reachable (``hand_check`` "prefer"), and the carry
# checks the arm against the hand (``carry_guard``); version 7: "points", no carry guard. 9: where no
# fallback finds a grasp among the nearest 40, the last tries every candidate, then every approach side
# (``PlannerConfig.wide_fallbacks``; version 8: False): a person holding the object near the arm's limits or
# with the hand over the robot's side no longer leaves the arm waiting 13 s.
EXPERT_VERSION = 9
# the experts' own reach label and grasp rule (planners.LABEL_REACH, planners.GRASP_CHOICES): the defaults of
# PlannerConfig, genh2r-generate, genh2r-dagger's recipes and the diagnostics, defined here once
DEFAULT_LABEL_REACH = "along"
DEFAULT_GRASP_CHOICE = "steady"
# which gripper a grasp candidate keeps 6 mm from the person's hand with (planners.HAND_CHECKS), and whether
# the carry checks the arm against the hand (PlannerConfig.carry_guard): the experts' own since version 8
DEFAULT_HAND_CHECK = "prefer"
DEFAULT_CARRY_GUARD = True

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
EXPERT_VERSION = 6

"""Expert demonstrations: grasps, planners, and the LeRobotDataset they are written to."""

# Raised whenever what the experts do changes, so that demonstrations of two versions are never mixed in
# one dataset or one results table. 2: the whole arm keeps clear of the person's hand at the chosen
# grasp, and a plan the hand has moved into is dropped.
EXPERT_VERSION = 2

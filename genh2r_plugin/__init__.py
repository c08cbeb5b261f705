"""GenH2R for LeRobot: procedural human-to-robot handover scenes, their ManiSkill task and metrics."""

__version__ = "0.1.0"

"""GenH2R-Sim: a SceneSpec brought to life in ManiSkill3/SAPIEN, with HandoverSim's rules."""


def register() -> None:
    """Register the robot and the task with ManiSkill (idempotent: importing the modules registers)."""
    from . import agent, task  # noqa: F401

"""GenH2R-Sim: a SceneSpec brought to life in ManiSkill3/SAPIEN, with HandoverSim's rules."""

from ..constants import ENV_ID  # noqa: F401  (genh2r_plugin.sim.ENV_ID)


def register() -> None:
    """Register the robot and the task with ManiSkill (idempotent: importing the modules registers)."""
    from . import agent, task  # noqa: F401

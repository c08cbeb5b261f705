"""GenH2R for LeRobot: procedural human-to-robot handover scenes, their ManiSkill task and metrics.

Importing the package registers the ManiSkill task ``GenH2R-Handover-v0`` (and its robot) when
ManiSkill is installed.
"""

__version__ = "0.1.0"


def _register() -> None:
    try:
        import mani_skill  # noqa: F401
    except ImportError:  # scenes and metrics work without a simulator
        return
    from .sim import register

    register()


_register()

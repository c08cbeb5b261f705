"""The module LeRobot's plugin discovery imports (its name equals the distribution name).

Importing it registers the ManiSkill task ``GenH2R-Handover-v0``, the env config ``genh2r``
(``lerobot-eval --env.type=genh2r``) and the policy ``genh2r`` (``--policy.type=genh2r``).
"""

import genh2r_plugin  # noqa: F401  (the ManiSkill task)
import genh2r_plugin.lerobot_env  # noqa: F401  (EnvConfig "genh2r")
import genh2r_plugin.policies.genh2r  # noqa: F401  (PreTrainedConfig "genh2r" and its processor steps)

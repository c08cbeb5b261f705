"""The module LeRobot's plugin discovery imports (its name equals the distribution name)."""

import genh2r_plugin  # noqa: F401  (registrations happen on import)

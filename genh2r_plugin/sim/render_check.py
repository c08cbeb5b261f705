"""Exit 0 when SAPIEN finds a Vulkan render device, 1 otherwise (used by scripts/setup.sh)."""

from __future__ import annotations

import sys


def has_render_device() -> bool:
    """SAPIEN needs a Vulkan device even to build actors with visual materials."""
    try:
        import sapien

        sapien.render.RenderSystem()
        return True
    except Exception:  # noqa: BLE001 - any failure means no usable device
        return False


if __name__ == "__main__":
    ok = has_render_device()
    print("render device:", "found" if ok else "none")
    sys.exit(0 if ok else 1)

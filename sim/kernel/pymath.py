"""Re-exported from offboard.kernel.pymath (the compiled law's package, shared with the runner)."""

from offboard.kernel.pymath import hypot, py_max, py_min, wrap_pi

__all__ = ["hypot", "py_max", "py_min", "wrap_pi"]

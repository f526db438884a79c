"""Re-exported from offboard.kernel.linalg (the compiled law's package, shared with the runner)."""

from offboard.kernel.linalg import euler_zyx, mat_mul, mat_T_mul, matrix_from_euler_zyx, swap_frames

__all__ = ["euler_zyx", "mat_T_mul", "mat_mul", "matrix_from_euler_zyx", "swap_frames"]

"""Re-exported from offboard.kernel.jit (the compiled law's package, shared with the runner)."""

from offboard.kernel.jit import batch_kernel, entry_kernel, inline_kernel, kernel

__all__ = ["batch_kernel", "entry_kernel", "inline_kernel", "kernel"]

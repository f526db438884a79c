"""The flight's reference (its TRAJ_KIND and TRAJ slots) by offboard.kernel.trajectory.base."""

from __future__ import annotations

from offboard.kernel.trajectory import base
from sim.kernel.jit import kernel
from sim.kernel.layout import TRAJ, TRAJ_KIND


@kernel
def sample(p, t: float):
    """offboard.reference.trajectory's reference of the config at t (a flat 12-tuple)."""
    return base(p, TRAJ_KIND, TRAJ, t)

"""What `offboard campaign` takes, named without importing numpy, numba or the campaign machinery:
the command line offers these as ranges and choices at start-up (`offboard --help` imports only
this), and the modules that do the work take them from here."""

from __future__ import annotations

import os

MAX_TOTAL_FLIGHTS = 300_000  # flights x gain sets x methods (sim.campaign.plan)
MAX_WORST = 100  # worst flights kept with their full records (sim.campaign.run)
MAX_GAIN_SETS = 10_000  # a sweep's gain sets (sim.campaign.sweep)

# a sweep's rankings: name -> what it ranks by (sim.campaign.sweep.OBJECTIVES adds how)
OBJECTIVE_TEXT = {
    "p95_rms": "the 95th percentile of the RMS position error over the envelope, m",
    "p99_rms": "the 99th percentile of the RMS position error, m",
    "max_rms": "the largest RMS position error, m",
    "p95_sse": "the 95th percentile of the steady-state error norm, m",
}


def default_workers() -> int:
    """The usable cores: the local worker processes a campaign starts by default."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)

"""The link between the outer law and the vehicle, as the in-process loop models it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LinkImpairment:
    """What the MAVLink loop does to the in-process loop between the outer law and the vehicle.

    Latencies and jitters in s (jitter: an extra delay drawn uniformly from [0, jitter] per
    sample, never reordering samples), losses as probabilities per sample: a lost setpoint leaves
    the vehicle holding the last one it received, a lost telemetry sample leaves the law with the
    last one it saw. `seed` draws the impairment's own random numbers. The failsafe rules are the
    runner's and the vehicle's: telemetry older than `stale_telemetry_s` commands a hold, and a
    setpoint gap longer than `setpoint_timeout_s` is the autopilot's offboard loss; either ends
    the flight as a failsafe (BatchRecord.failsafe), not as a divergence.
    """

    telemetry_latency_s: float = 0.0
    telemetry_jitter_s: float = 0.0
    telemetry_loss: float = 0.0
    setpoint_latency_s: float = 0.0
    setpoint_jitter_s: float = 0.0
    setpoint_loss: float = 0.0
    stale_telemetry_s: float = 0.2
    setpoint_timeout_s: float = 0.5
    seed: int = 0

    @property
    def is_ideal(self) -> bool:
        return (
            self.telemetry_latency_s == self.telemetry_jitter_s == self.telemetry_loss == 0.0
            and self.setpoint_latency_s == self.setpoint_jitter_s == self.setpoint_loss == 0.0
        )


IDEAL_LINK = LinkImpairment()

"""The phases of a flight, in the order they happen (the CSV's `phase` column codes the flying ones)."""

from __future__ import annotations

from enum import Enum


class Phase(str, Enum):
    SETUP = "setup"  # connect, identify, request streams, read parameters, wait for a position
    READY = "ready"  # wait until the vehicle reports it can arm (pre-arm checks, estimator)
    PRESTREAM = "prestream"  # safe setpoints before arming / the mode switch
    ENGAGE = "engage"  # arming / mode commands sent one by one, safe setpoints meanwhile
    TAKEOFF = "takeoff"  # the autopilot's own take-off (ArduPilot, --baseline position, landed): nothing sent
    TRANSFER = "transfer"  # take-off / blend to the scenario's initial position
    SETTLE = "settle"  # hold the initial position until settled
    SCENARIO = "scenario"  # the configured reference
    HANDOVER = "handover"  # streaming stopped; hold or land confirmed
    DONE = "done"


# engaged: the vehicle is ours, in the air or leaving the ground (the failsafe holds or lands it)
FLYING = (Phase.TAKEOFF, Phase.TRANSFER, Phase.SETTLE, Phase.SCENARIO)
# the `phase` column of flight.csv (a number, so that the record stays numeric)
PHASE_CODE = {Phase.TRANSFER: 0.0, Phase.SETTLE: 1.0, Phase.SCENARIO: 2.0}

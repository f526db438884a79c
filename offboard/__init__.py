"""Offboard adaptive position-constrained tracking controller for PX4 and ArduPilot multicopters.

Its packages, bottom layer first (each imports only those below it: docs/architecture.md,
tests/test_architecture.py): `control` (the paper's laws; standard library and numpy only),
`conversions` (frames, thrust) and `command` (what every command shares at its edges),
`reference` (what the vehicle is asked to fly), `config` (typed, validated configs), `link`
(MAVLink), `fleet` (several vehicles), `runner` (one flight), `records` (what flights leave and
what is read back), `identification` (the autopilot's inner loop identified).
"""

__version__ = "0.1.0"

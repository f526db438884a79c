"""Offboard adaptive position-constrained tracking controller for PX4 and ArduPilot multicopters.

`offboard.control` is the pure control core (standard library and numpy only); `offboard.conversions.frames`
holds every frame and attitude-representation conversion; the MAVLink link, runner, logs, plots and
CLI live around them.
"""

__version__ = "0.1.0"

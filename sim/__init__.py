"""The simulated vehicle: the paper's plant, its inner attitude loop, and a MAVLink autopilot
(PX4 or ArduPilot personality) around them. `python -m sim` serves the vehicle."""

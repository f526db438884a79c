"""Conversions at the boundary between the controller and MAVLink.

`frames`: every ENU/FLU <-> NED/FRD, quaternion, Euler and geodetic conversion;
`thrust_model`: collective thrust in Newtons <-> the normalized thrust an autopilot takes.
"""

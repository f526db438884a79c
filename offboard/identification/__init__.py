"""Identification of an autopilot's inner loop (`offboard identify`).

`fit`: the delay and lag fits per channel (pure: numpy, no I/O); `series`: the time series
they fit, read from a flight's tlog or the autopilot's own log; `plots`: the fits drawn
against the data. (The excitation flight's schedule is `offboard.reference.excitation`.)
"""

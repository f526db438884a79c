"""Several vehicles flown together (`offboard fleet`, `offboard sim --vehicles N`).

`formation`: each vehicle's config from the fleet's (the fleet frame, its offsets), the
separation parameters and the board the vehicles' runners share; `ground`: a fleet started
on the ground, its take-off points checked against the formation before anything is armed.
(One vehicle of a fleet in its runner is `offboard.runner.fleet`.)
"""

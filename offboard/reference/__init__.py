"""What the vehicle is asked to fly, world ENU (m, rad).

`trajectory`: references with analytic derivatives (the paper's, hover, circle, figure-eight,
blends, shifts); `path`: paths from waypoints (the least-snap spline, time allocation, limits);
`path_file`: waypoint files (CSV, TOML) into `path.Waypoints`; `excitation`: the schedule of
steps and chirps that `offboard identify --connect` adds to the hover law. All pure.
"""

"""Configuration: typed, validated TOML configs (`configs/*.toml`) with presets.

`schema`: every table and key, with its kind, unit, default, check and range (SCHEMA, RANGES);
`validation`: the merged tables against the schema, and the checks between a table's keys;
`presets`: a file's presets (`extends` chains) and the `--set` overrides merged over its base
tables; `types`: the typed `Config` a load returns; `feasibility`: whether it can be flown as it
promises (the reference against the bounds, the barrier's margin, corridors, the ground);
`loading`: `load` (read, merge, validate, build, check). `default_path` names the default file
without importing numpy (a command line shows it at start-up); `plant_params` holds the true
vehicle's parameters that the `[plant]` table declares (the simulator flies them, the controller
never reads them). This `__init__` imports nothing: name the module you need.
"""

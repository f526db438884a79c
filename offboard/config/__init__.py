"""Configuration: typed, validated TOML configs (`configs/*.toml`) with presets.

`loading` reads a file, merges its preset and `--set` overrides, checks every key and builds
the typed `Config`; `default_path` names the default file without importing numpy (a command
line shows it at start-up); `plant_params` holds the true vehicle's parameters that the
`[plant]` table declares (the simulator flies them, the controller never reads them).
This `__init__` imports nothing: name the module you need.
"""

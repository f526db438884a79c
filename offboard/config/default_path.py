"""Where the default configuration file is, named without loading the configuration machinery
(offboard.config.loading imports numpy and the control law): a command line shows it at start-up."""

from pathlib import Path

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"

"""One module per `offboard` subcommand (see offboard.cli)."""

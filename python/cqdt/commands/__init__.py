"""One module per `cqdt` subcommand (see cqdt.cli.COMMANDS)."""

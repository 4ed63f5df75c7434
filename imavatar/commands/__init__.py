"""One module per `imavatar` subcommand (see imavatar/cli.py)."""

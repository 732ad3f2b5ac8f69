"""Subcommands of `qtm-live`: one module per command, each with `register(subparsers)`."""

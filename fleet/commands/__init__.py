"""The subcommands of `fleet`, one module per group (see fleet/cli.py)."""

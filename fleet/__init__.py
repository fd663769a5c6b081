"""The `fleet` command and the operator's tools, the top layer: the CLI and its commands, the site's
launcher and router, `fleet demo`, exports, the event log as a tool, and test helpers."""

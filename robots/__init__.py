"""The robot side of the app: `robots.app` is shared by simulated and real robots, `robots.real` drives
an OpenBot body over its serial line (docs/robots.md)."""

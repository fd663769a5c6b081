"""The robot-side policy contract that robots and services both import: the observation a policy
sees, the waypoint guide and the unicycle base it drives with, and the worlds the fleet drives in."""

"""What the parts agree on, above the bus library and below robots and services: each stream's
events and commands, the floor labels, and the robot-side policy contract (`contracts.policy`)."""

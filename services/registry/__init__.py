"""The policy registry: versions of control policies and perception backbones, and which is live."""

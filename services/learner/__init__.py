"""The learner: SAC residual navigation policy over the unicycle model (see docs/learner.md)."""

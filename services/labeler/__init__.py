"""The labeler: floor masks for the fleet's images (depth -> y-gradient threshold -> GrabCut)."""

"""The perception half of the paper: the U-Net floor-boundary backbone, its data and the CIL baseline."""

"""Studies that combine robots, the learner and perception offline: the RGB stack in the simulator,
the CIL baseline, and `fleet report`'s tables."""

"""Simulated OpenBots on the bus: the app's interfaces over ProceduralSim, a simulated worker, and a process
that hosts many robots (`python -m robots.sim`). See docs/robots.md,
"Simulated robots at scale"."""

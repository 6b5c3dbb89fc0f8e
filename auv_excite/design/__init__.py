"""Input design: Fisher information and criteria of an input, the constraint-robust
particle swarm, and the robust design problem that uses them."""

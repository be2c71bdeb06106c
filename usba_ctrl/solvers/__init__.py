"""Solving the static model: the loading path, the public solve, the swarm and cold start, sensitivities."""

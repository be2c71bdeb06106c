"""Solving the static model: the loading-path engine and its users (the public solve, the inverse's
branch and targets, the pressure table), the swarm and cold start, sensitivities."""

"""The static model: the actuator and its effects, the rod ODE, the elliptic-integral form and the equilibrium it yields."""

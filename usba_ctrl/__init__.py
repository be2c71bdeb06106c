"""usba-ctrl: model-based control of underwater soft bending actuators.

Data flows one way (each step a module): ``logs`` (read an experiment) → ``identify`` (EI, EA)
→ ``rod``/``elliptic`` + ``continuation``/``solve`` (the static model) → ``inverse`` and
``control`` (what pressure to apply), with ``discover`` (which physics is missing),
``baselines``/``compare`` (CBT, PCC), ``recording`` (rerun) and ``plots`` at the edges.

>>> import usba_ctrl
>>> eq = usba_ctrl.solve(10e3, load=0.49)            # SI: Pa, N; hanging weight by default
>>> round(eq.tip_y, 4)
0.2785
"""

from .errors import ConvergenceError, NoSolutionError, UsageError
from .model.actuator import DEFAULT_ACTUATOR, Actuator, load_actuator, save_actuator
from .model.equilibrium import Condition, Equilibrium
from .solvers.solve import solve

__version__ = "0.1.0"

__all__ = ["Actuator", "DEFAULT_ACTUATOR", "load_actuator", "save_actuator", "Condition", "Equilibrium",
           "solve", "NoSolutionError", "ConvergenceError", "UsageError", "__version__"]

"""usba-ctrl: model-based control of underwater soft bending actuators.

Data flows one way (each step a module): ``logs`` (read an experiment) → ``identify`` (EI, EA)
→ ``rod``/``elliptic`` + ``continuation``/``solve`` (the static model) → ``inverse`` and
``control`` (what pressure to apply), with ``discover`` (which physics is missing),
``baselines``/``compare`` (CBT, PCC), ``recording`` (rerun) and ``plots`` at the edges.

The public names below are imported on first use (PEP 562), so that ``import usba_ctrl`` (and
the command line's ``--help``) does not load CasADi.

>>> import usba_ctrl
>>> eq = usba_ctrl.solve(10e3, load=0.49)            # SI: Pa, N; hanging weight by default
>>> round(eq.tip_y, 4)
0.2785
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import TYPE_CHECKING, Any

if "numpy" not in sys.modules:
    # The package's linear algebra is small (≤ a few hundred unknowns); OpenBLAS's threads make such
    # solves 30-100x slower on a loaded 2-core machine. A user's own setting is kept.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .errors import ConvergenceError, NoSolutionError, UsageError

__version__ = "0.1.0"

_LAZY = {
    "Actuator": ".model.actuator",
    "DEFAULT_ACTUATOR": ".model.actuator",
    "load_actuator": ".model.actuator",
    "save_actuator": ".model.actuator",
    "Condition": ".model.equilibrium",
    "Equilibrium": ".model.equilibrium",
    "solve": ".solvers.solve",
}

__all__ = ["Actuator", "DEFAULT_ACTUATOR", "load_actuator", "save_actuator", "Condition", "Equilibrium",
           "solve", "NoSolutionError", "ConvergenceError", "UsageError", "__version__"]

if TYPE_CHECKING:
    from .model.actuator import DEFAULT_ACTUATOR, Actuator, load_actuator, save_actuator
    from .model.equilibrium import Condition, Equilibrium
    from .solvers.solve import solve


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

"""Paper-like synthetic experiment logs with a known truth.

The logs come from the project's own rod model (:func:`usba_ctrl.solvers.solve.solve_sweep`), run at the
*true* pressure of every row, with one hidden effect (docs/effects.md) or none, and the noise of the
paper's bench (§6): a camera (Gaussian position, length and angle errors), a force sensor and a
pressure gauge whose reading is the round set point while the true pressure is
``logged + U(−h, h)``, clipped at 0.

The plan follows the paper: an identification sweep (no load, horizontal bending plane,
1–14 kPa), 50 g and 100 g hanging weights (0–14 kPa) and contact with planes 40 and 80 mm above
the base (0–16 kPa, only the rows where the tip touches are logged)::

    truth = random_actuator(seed=3, effect="self_weight")
    synth = make_log(truth, seed=3)
    synth.write("out/")          # experiments.csv, truth.json, actuator.toml (geometry only)
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConvergenceError, NoSolutionError
from ..model.actuator import (
    DEFAULT_ACTUATOR,
    Actuator,
    actuator_to_toml,
    write_text_atomic,
)
from ..model.effects import get_effect, to_public
from ..model.equilibrium import Condition
from ..solvers.solve import solve_sweep
from .logs import ExperimentLog, format_log, parse_log, write_log

MEASURED_COLUMNS = ("tip_x_mm", "tip_y_mm", "length_mm", "bend_angle_deg", "force_n", "contact_angle_deg")


@dataclass(frozen=True)
class SweepPlan:
    """One sweep of a plan, in the log's public units.

    Parameters
    ----------
    name : a label for the truth file (e.g. ``"identification"``, ``"free_50g"``)
    test : ``"free"`` or ``"contact"``
    pressures_kpa : the set points (the gauge readings written to the log), in order
    load_n, load_dir_deg : tip dead load
    gravity_dir_deg : in-plane gravity direction, ``None`` for a horizontal bending plane
    contact_dy_mm : the contact plane (contact sweeps)
    measured : the measured columns; ``None`` picks the paper's: tip, length and bend angle on a
        zero-load horizontal sweep, the tip on other free sweeps, force and contact angle in contact
    ei_factor : the truth's EI is multiplied by this on this sweep's rows: physics no effect of the
        registry holds (e.g. a stiffness that differs on the way down, with ``pressures_kpa``
        falling in a sweep of its own that continues the rising one)
    """

    name: str
    test: str
    pressures_kpa: tuple[float, ...]
    load_n: float = 0.0
    load_dir_deg: float = -90.0
    gravity_dir_deg: float | None = None
    contact_dy_mm: float | None = None
    measured: tuple[str, ...] | None = None
    ei_factor: float = 1.0

    def __post_init__(self) -> None:
        if self.test not in ("free", "contact"):
            raise ValueError(f"sweep {self.name!r}: test must be free or contact, got {self.test!r}")
        if (self.test == "contact") != (self.contact_dy_mm is not None):
            raise ValueError(f"sweep {self.name!r}: a contact sweep needs contact_dy_mm, a free sweep has none")
        if not (math.isfinite(self.ei_factor) and self.ei_factor > 0):
            raise ValueError(f"sweep {self.name!r}: ei_factor must be positive, got {self.ei_factor!r}")
        if any(p < 0 for p in self.pressures_kpa):
            raise ValueError(f"sweep {self.name!r}: negative pressure")
        for c in self.measured or ():
            if c not in MEASURED_COLUMNS:
                raise ValueError(f"sweep {self.name!r}: unknown measured column {c!r} (known: {', '.join(MEASURED_COLUMNS)})")

    @property
    def columns(self) -> tuple[str, ...]:
        """The measured columns (explicit or the paper's default for this kind of sweep)."""
        if self.measured is not None:
            return self.measured
        if self.test == "contact":
            return ("force_n", "contact_angle_deg")
        if self.load_n == 0 and self.gravity_dir_deg is None:
            return ("tip_x_mm", "tip_y_mm", "length_mm", "bend_angle_deg")
        return ("tip_x_mm", "tip_y_mm")

    def condition(self, pressure_pa: float) -> Condition:
        """The (SI) condition of a row at ``pressure_pa``."""
        return Condition(
            pressure=pressure_pa,
            load=self.load_n,
            load_dir=math.radians(self.load_dir_deg),
            contact_dy=None if self.contact_dy_mm is None else self.contact_dy_mm * 1e-3,
            gravity_dir=None if self.gravity_dir_deg is None else math.radians(self.gravity_dir_deg),
        )


def _steps(lo: float, hi: float, step: float) -> tuple[float, ...]:
    n = int(math.floor((hi - lo) / step + 1e-9))
    return tuple(round(lo + k * step, 9) for k in range(n + 1))


def paper_plan(
    step_kpa: float = 1.0,
    weights_n: Sequence[float] = (0.4905, 0.981),
    contacts_mm: Sequence[float] = (40.0, 80.0),
    identification_max_kpa: float = 14.0,
    weight_max_kpa: float = 14.0,
    contact_max_kpa: float = 16.0,
    identification: bool = True,
) -> tuple[SweepPlan, ...]:
    """The paper's plan (§6), with the pressure step, weights, planes and ranges changeable.

    The identification sweep starts at ``step_kpa``; the weight and contact sweeps at 0 kPa.
    Weights hang (−90°) and gravity points down (−90°) in every sweep but the identification.
    """
    if not step_kpa > 0:
        raise ValueError(f"step_kpa must be positive, got {step_kpa!r}")
    plan: list[SweepPlan] = []
    if identification:
        plan.append(SweepPlan("identification", "free", _steps(step_kpa, identification_max_kpa, step_kpa)))
    for w in weights_n:
        plan.append(SweepPlan(f"free_{w / 9.81 * 1e3:.0f}g", "free", _steps(0.0, weight_max_kpa, step_kpa),
                              load_n=w, load_dir_deg=-90.0, gravity_dir_deg=-90.0))
    for d in contacts_mm:
        plan.append(SweepPlan(f"contact_{d:g}mm", "contact", _steps(0.0, contact_max_kpa, step_kpa),
                              gravity_dir_deg=-90.0, contact_dy_mm=d))
    return tuple(plan)


def up_down_plan(plan: Sequence[SweepPlan], down_ei_factor: float, tests: tuple[str, ...] = ("free",)) -> tuple[SweepPlan, ...]:
    """Each sweep of ``plan`` whose test is in ``tests`` goes up, then back down through the same set
    points (the top one not repeated), with the truth's EI times ``down_ei_factor`` on the way down.

    In the log the way down continues the same sweep (same test, load, plane), rows in file order.
    """
    out: list[SweepPlan] = []
    for sw in plan:
        out.append(sw)
        if sw.test in tests and len(sw.pressures_kpa) > 1:
            down = tuple(reversed(sw.pressures_kpa[:-1]))
            out.append(replace(sw, name=f"{sw.name}_down", pressures_kpa=down, ei_factor=down_ei_factor))
    return tuple(out)


PAPER_PLAN: tuple[SweepPlan, ...] = paper_plan()
"""The paper's plan: 14 + 15 + 15 + 17 + 17 set points (contact rows logged only where they touch)."""


@dataclass(frozen=True)
class Noise:
    """Measurement noise (SI): Gaussian σ of the camera and force sensor, the gauge's half-width.

    ``gauge`` is the half-width ``h`` of the uniform gauge error: true = logged + U(−h, h),
    clipped at 0 [Pa].
    """

    position: float = 1e-3
    length: float = 1e-3
    angle: float = math.radians(0.5)
    force: float = 0.01
    gauge: float = 250.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"noise {k} must be a finite number >= 0, got {v!r}")


PAPER_NOISE = Noise()
"""The paper's bench: 1 mm, 1 mm, 0.5°, 0.01 N, gauge ±0.25 kPa."""

NO_NOISE = Noise(0.0, 0.0, 0.0, 0.0, 0.0)
"""Exact measurements at the logged pressures."""


@dataclass(frozen=True)
class SyntheticLog:
    """A synthetic log: ``rows`` in public units (for :func:`usba_ctrl.experiments.logs.write_log`) and ``truth``.

    ``truth`` is JSON-ready: ``ei_nm2``, ``ea_n``, ``effect`` (name or ``"none"``), ``params``
    (public keys), ``params_si`` (symbols), ``seed``, ``noise``, and ``rows`` (one per logged row:
    sweep name, logged and true pressure, the noise-free model values) and ``skipped``.
    """

    rows: tuple[dict[str, Any], ...]
    truth: dict[str, Any]
    actuator: Actuator

    def csv_text(self) -> str:
        """The log as CSV text."""
        return format_log(self.rows)

    def experiment_log(self, name: str = "<synthetic>") -> ExperimentLog:
        """The log as an :class:`~usba_ctrl.experiments.logs.ExperimentLog` (SI), as :func:`~usba_ctrl.experiments.logs.read_log` reads it."""
        return parse_log(self.csv_text(), name)

    def write(self, directory: str | os.PathLike[str]) -> Path:
        """Write ``experiments.csv``, ``truth.json`` and ``actuator.toml`` (geometry only) into ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        write_log(d / "experiments.csv", self.rows)
        write_text_atomic(d / "truth.json", json.dumps(self.truth, indent=1) + "\n")
        geometry = replace(self.actuator, ei=DEFAULT_ACTUATOR.ei, ea=DEFAULT_ACTUATOR.ea, effects={})
        text = actuator_to_toml(geometry, "synthetic actuator: geometry only; EI and EA must be identified")
        text = "\n".join(line for line in text.splitlines() if not line.startswith(("ei_nm2", "ea_n"))) + "\n"
        write_text_atomic(d / "actuator.toml", text)
        return d / "experiments.csv"


def _model_values(eq: Any) -> dict[str, float | None]:
    return {
        "tip_x_mm": eq.tip_x * 1e3,
        "tip_y_mm": eq.tip_y * 1e3,
        "length_mm": eq.length * 1e3,
        "bend_angle_deg": math.degrees(eq.tip_angle),
        "force_n": eq.force,
        "contact_angle_deg": None if eq.contact_angle is None else math.degrees(eq.contact_angle),
    }


def noise_sigma(noise: Noise, column: str) -> float:
    """The Gaussian σ of ``noise`` for a measured log column, in its units (mm, deg, N)."""
    if column in ("tip_x_mm", "tip_y_mm"):
        return noise.position * 1e3
    if column == "length_mm":
        return noise.length * 1e3
    if column in ("bend_angle_deg", "contact_angle_deg"):
        return math.degrees(noise.angle)
    return noise.force


def make_log(
    actuator_truth: Actuator,
    plan: Sequence[SweepPlan] = PAPER_PLAN,
    noise: Noise = PAPER_NOISE,
    seed: int = 0,
    solver: Callable[[Actuator, list[Condition]], list[Any]] = solve_sweep,
) -> SyntheticLog:
    """Simulate ``plan`` on ``actuator_truth`` and add ``noise`` (seeded numpy Generator).

    Every sweep follows the loading path row by row at the true pressures. A contact row whose
    tip does not touch the plane, or a row without a solution, is skipped (listed in
    ``truth["skipped"]``). ``solver(actuator, conditions)`` solves one sweep (default the package's
    :func:`~usba_ctrl.solvers.solve.solve_sweep`; another solver gives held-out logs): a state per
    condition with ``tip_x``, ``tip_y``, ``length``, ``tip_angle``, ``force``, ``contact_angle``,
    ``shape_type`` and ``notes``, or the :class:`NoSolutionError` / :class:`ConvergenceError` of
    a row it cannot solve.
    """
    rng = np.random.default_rng(seed)
    h_kpa = noise.gauge / 1e3
    rows: list[dict[str, Any]] = []
    truth_rows: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    for sweep in plan:
        logged = np.asarray(sweep.pressures_kpa, dtype=float)
        true = np.maximum(logged + rng.uniform(-h_kpa, h_kpa, logged.size), 0.0) if h_kpa > 0 else logged.copy()
        truth_here = actuator_truth if sweep.ei_factor == 1.0 else replace(actuator_truth, ei=actuator_truth.ei * sweep.ei_factor)
        results = solver(truth_here, [sweep.condition(p * 1e3) for p in true])
        for p_log, p_true, res in zip(logged, true, results):
            if isinstance(res, (NoSolutionError, ConvergenceError)):
                skipped.append({"sweep": sweep.name, "pressure_kpa_logged": float(p_log),
                                "pressure_kpa_true": float(p_true), "reason": " ".join(str(res).split())})
                continue
            model = _model_values(res)
            row: dict[str, Any] = {
                "test": sweep.test,
                "pressure_kpa": float(p_log),
                "load_n": sweep.load_n,
                "load_dir_deg": sweep.load_dir_deg,
                "gravity_dir_deg": sweep.gravity_dir_deg,
                "contact_dy_mm": sweep.contact_dy_mm,
            }
            for column in sweep.columns:
                value = model[column]
                if value is None:
                    continue
                sigma = noise_sigma(noise, column)
                row[column] = float(value + (rng.normal(0.0, sigma) if sigma > 0 else 0.0))
            rows.append(row)
            truth_rows.append({"row": len(rows) - 1, "sweep": sweep.name, "pressure_kpa_logged": float(p_log),
                               "pressure_kpa_true": float(p_true), "shape_type": res.shape_type,
                               "snapped": bool(res.notes), **model})
    effect = next(iter(actuator_truth.effects), None)
    truth = {
        "ei_nm2": actuator_truth.ei,
        "ea_n": actuator_truth.ea,
        "effect": effect or "none",
        "effects": {n: to_public(n, v) for n, v in actuator_truth.effects.items()},
        "params": to_public(effect, actuator_truth.effects[effect]) if effect else {},
        "params_si": dict(actuator_truth.effects[effect]) if effect else {},
        "seed": seed,
        "noise": {"position_mm": noise.position * 1e3, "length_mm": noise.length * 1e3,
                  "angle_deg": math.degrees(noise.angle), "force_n": noise.force,
                  "pressure_kpa_uniform_halfwidth": h_kpa},
        "noise_notes": "Gaussian sigmas for positions/length/angles/force; pressure: true = logged + U(-h,h), "
                       "clipped at 0; contact_dy_mm and load_n exact",
        "plan": [asdict(s) for s in plan],
        "rows_written": len(rows),
        "rows": truth_rows,
        "skipped": skipped,
    }
    return SyntheticLog(tuple(rows), truth, actuator_truth)


def with_outliers(synth: SyntheticLog, n: int, seed: int = 0, size_mm: float = 25.0) -> SyntheticLog:
    """A copy of ``synth`` with ``n`` gross outliers: ``n`` free rows with a measured tip (chosen by
    ``seed``) get their ``tip_y_mm`` moved by ``±size_mm`` (random sign): a mis-tracked marker.

    ``truth["outliers"]`` lists them as ``{"row", "line", "columns"}`` (``line``: the CSV line, the
    header being line 1).
    """
    rng = np.random.default_rng(seed)
    eligible = [i for i, r in enumerate(synth.rows) if r["test"] == "free" and r.get("tip_y_mm") is not None]
    if n > len(eligible):
        raise ValueError(f"only {len(eligible)} free rows with a measured tip, asked for {n} outliers")
    picked = sorted(int(i) for i in rng.choice(eligible, size=n, replace=False))
    rows = [dict(r) for r in synth.rows]
    for i in picked:
        rows[i]["tip_y_mm"] = float(rows[i]["tip_y_mm"] + rng.choice([-1.0, 1.0]) * size_mm)
    truth = {**synth.truth, "outliers": [{"row": i, "line": i + 2, "columns": ["tip_y_mm"]} for i in picked]}
    return SyntheticLog(tuple(rows), truth, synth.actuator)


def effect_values(name: str, strength: float = 1.0) -> dict[str, float]:
    """SI values of effect ``name`` at ``strength`` × its typical size (1: realistic, 0.5: half).

    The strength scales the departure from the neutral value; for a parameter whose neutral value
    is infinite (a stiffness, e.g. ``k_base``) it scales the compliance ``1/k``.
    """
    if not strength > 0:
        raise ValueError(f"strength must be positive, got {strength!r}")
    out = {}
    for p in get_effect(name).params:
        v = p.typical / strength if math.isinf(p.neutral) else p.neutral + strength * (p.typical - p.neutral)
        out[p.symbol] = min(max(v, p.lower), p.upper)
    return out


def random_actuator(
    seed: int | np.random.Generator = 0,
    effect: str | None = None,
    strength: float | None = None,
    ei_range: tuple[float, float] = (0.06, 0.11),
    ea_range: tuple[float, float] = (220.0, 420.0),
    base: Actuator = DEFAULT_ACTUATOR,
) -> Actuator:
    """A truth actuator: the geometry of ``base``, EI and EA uniform in their ranges, and ``effect``.

    ``strength`` (see :func:`effect_values`) defaults to a random choice of 1 (realistic) or 0.5.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    ei = float(rng.uniform(*ei_range))
    ea = float(rng.uniform(*ea_range))
    act = replace(base, ei=ei, ea=ea, effects={})
    if effect is not None and effect != "none":
        s = float(rng.choice([1.0, 0.5])) if strength is None else strength
        act = act.with_effect(effect, effect_values(effect, s))
    return act


__all__ = ["SweepPlan", "paper_plan", "up_down_plan", "with_outliers", "PAPER_PLAN", "Noise", "PAPER_NOISE", "NO_NOISE", "SyntheticLog",
           "make_log", "effect_values", "random_actuator"]

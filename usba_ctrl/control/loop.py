"""Closed-loop control: linearisation, the pressure loop, PI/PID design, nonlinear simulation.

One loop per *task*: the tip height of a free actuator (optionally holding a load,
:class:`TipHeight`) or the grip force on a contact plane (:class:`GripForce`). Data flow::

    target r ──► inverse model (usba_ctrl.solvers.inverse) ──► u_ff ────────┐
       │                                                            ▼
       └──►(+)── e ──► C(s) (PI/PID) ── u_fb ──────────────────────(+)── u_cmd ─► [0, p_max] ─► u
            ▲ −                                                                                │
            │        static model (the rod, solve.resolve)     pressure loop                  │
            └──── y = g(P) ◄──────────────────────────────── P ◄── 1/(τ s + 1) ◄── e^{−sT} ◄───┘

- :func:`linearise` gives the exact static gains ``d(tip_x, tip_y, tip_angle, length, force)/dP``
  of the rod at an operating point (implicit function theorem, :mod:`usba_ctrl.solvers.sensitivity`).
- :func:`pressure_plant` is the pump/valve → chamber model: a first-order lag with the actuator's
  ``pressure_tau`` (default 0.5 s) behind an optional transport delay (``control.pade``).
- :func:`design_controller` chooses PI (or PID) gains with python-control so that the loop
  ``L = C · G_p · k_static`` crosses over at a given frequency with a given phase margin;
  :func:`design_loop` does it at the operating point of a target, with the feed-forward.
- :func:`simulate_step` runs the loop on the *nonlinear* static model (every output evaluated
  by the rod, warm-started from the previous evaluation) plus the linear pressure dynamics,
  as a ``control.nlsys`` interconnected with the controller and simulated by
  ``control.input_output_response``; the result carries ``control.step_info`` metrics.
- :func:`loop_margins` wraps ``control.stability_margins`` (six values in python-control 0.10).

With a static feed-forward and integral action on ``e = r − y`` the nominal step response
overshoots: the integrator starts and ends at zero (the feed-forward is exact on the nominal
model), so ``∫ e dt = 0`` over the transient and the initial positive error must be paid back by
a negative one (about 30 % at a 60° phase margin behind a 0.1 s delay, 23 % at 70°; the
nonlinear loop matches the linear prediction). The feed-forward alone has none, but it misses the
target as soon as the model is wrong. ``simulate_step(..., reference_model=True)`` is the
two-degree-of-freedom answer: the loop's reference is the nominal model's own response to the
feed-forward (:func:`reference_response`), so on the nominal model the feedback has nothing to
do (no overshoot, the feed-forward's speed) and on a wrong model it corrects only the error.

All values SI inside (Pa, m, N, s, rad); :func:`step_summary` and :func:`margins_summary` give
the public units in their key names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import ClassVar, Protocol

import control as ct
import numpy as np
from scipy.optimize import brentq

from ..errors import NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.equilibrium import HANGING, Condition, Equilibrium
from ..solvers.sensitivity import OUTPUTS, param_index, sensitivities
from ..solvers.solve import resolve, solve_condition

DEFAULT_PHASE_MARGIN_DEG = 60.0
DEFAULT_PADE_ORDER = 3
MAX_INTEGRATOR_LAG_DEG = 85.0
"""A PI whose required phase is below −this is clamped here: the phase margin then exceeds the target."""
SETTLING_THRESHOLD = 0.02
RISE_LIMITS = (0.1, 0.9)


# ---------------------------------------------------------------- tasks


class Task(Protocol):
    """What a loop controls: how a pressure becomes a :class:`Condition` and a measured value."""

    name: ClassVar[str]
    public_name: ClassVar[str]
    public_scale: ClassVar[float]

    def condition(self, pressure: float) -> Condition: ...

    def measure(self, eq: Equilibrium) -> float: ...

    def feedforward(self, act: Actuator, target: float, p_max: float | None = None): ...


@dataclass(frozen=True)
class TipHeight:
    """Control the tip height ``tip_y`` [m] of a free actuator holding a tip dead load.

    Parameters
    ----------
    load : tip dead force [N] (a 50 g object hanging in water: 0.4905 N)
    load_dir : its direction [rad] (−π/2 hangs)
    gravity_dir : in-plane gravity direction [rad] for ``self_weight``, or ``None``
    """

    load: float = 0.0
    load_dir: float = HANGING
    gravity_dir: float | None = HANGING

    name: ClassVar[str] = "tip_y"
    public_name: ClassVar[str] = "tip_y_mm"
    public_scale: ClassVar[float] = 1e3

    def condition(self, pressure: float) -> Condition:
        """The free condition at ``pressure`` [Pa]."""
        return Condition(pressure, self.load, self.load_dir, None, self.gravity_dir)

    def measure(self, eq: Equilibrium) -> float:
        """The controlled value of ``eq``: its tip height [m]."""
        return eq.tip_y

    def feedforward(self, act: Actuator, target: float, p_max: float | None = None):
        """The static inverse: ``usba_ctrl.solvers.inverse.inverse_tip_y`` (an ``InverseResult``)."""
        from ..solvers.inverse import inverse_tip_y

        return inverse_tip_y(act, target, load=self.load, load_dir=self.load_dir,
                             gravity_dir=self.gravity_dir, p_max=p_max)


@dataclass(frozen=True)
class GripForce:
    """Control the contact force [N] of the tip on a frictionless plane ``y = contact_dy``.

    Below the pressure at which the free tip reaches the plane the measured force is 0.

    Parameters
    ----------
    contact_dy : height of the plane [m]
    load, load_dir : an additional tip dead force [N] and its direction [rad]
    gravity_dir : in-plane gravity direction [rad] for ``self_weight``, or ``None``
    """

    contact_dy: float
    load: float = 0.0
    load_dir: float = HANGING
    gravity_dir: float | None = HANGING

    name: ClassVar[str] = "force"
    public_name: ClassVar[str] = "force_n"
    public_scale: ClassVar[float] = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.contact_dy, (int, float)) or not math.isfinite(self.contact_dy) or self.contact_dy <= 0:
            raise UsageError(f"contact_dy must be a positive finite height [m], got {self.contact_dy!r}")

    def condition(self, pressure: float) -> Condition:
        """The contact condition at ``pressure`` [Pa]."""
        return Condition(pressure, self.load, self.load_dir, self.contact_dy, self.gravity_dir)

    def measure(self, eq: Equilibrium) -> float:
        """The controlled value of ``eq``: the contact force [N], 0 if the tip is free."""
        return float(eq.force) if eq.force is not None else 0.0

    def feedforward(self, act: Actuator, target: float, p_max: float | None = None):
        """The static inverse: ``usba_ctrl.solvers.inverse.inverse_force`` (an ``InverseResult``)."""
        from ..solvers.inverse import inverse_force

        return inverse_force(act, target, self.contact_dy, load=self.load, load_dir=self.load_dir,
                             gravity_dir=self.gravity_dir, p_max=p_max)


# ---------------------------------------------------------------- linearisation


@dataclass(frozen=True)
class Linearisation:
    """The static map linearised in pressure at one equilibrium.

    ``values`` are the outputs :data:`usba_ctrl.solvers.sensitivity.OUTPUTS` (SI) and ``gains`` their
    exact derivatives with respect to the pressure [unit/Pa] (``force`` is 0 for a free tip).
    """

    equilibrium: Equilibrium
    values: dict[str, float]
    gains: dict[str, float]

    def gain(self, name: str) -> float:
        """``d name / d pressure`` [unit/Pa]; ``name`` is one of :data:`OUTPUTS`."""
        if name not in self.gains:
            raise ValueError(f"unknown output {name!r} (known: {', '.join(OUTPUTS)})")
        return self.gains[name]


def linearise(act: Actuator, cond: Condition, eq: Equilibrium | None = None) -> Linearisation:
    """Exact ``d(tip_x, tip_y, tip_angle, length, force)/dP`` of the rod at ``cond``.

    ``eq`` is the rod equilibrium at ``cond`` if already known (else it is solved). The
    derivatives come from CasADi by the implicit function theorem (:func:`sensitivities`),
    so they hold on the equilibrium's branch and mode (contact or free).
    """
    if eq is None:
        eq = solve_condition(act, cond)
    if eq.method != "rod":
        raise UsageError("linearise needs a rod equilibrium (method='rod')")
    y, jac = sensitivities(act, cond, eq)
    col = jac[:, param_index("pressure")]
    return Linearisation(eq, {n: float(v) for n, v in zip(OUTPUTS, y)}, {n: float(v) for n, v in zip(OUTPUTS, col)})


# ---------------------------------------------------------------- pressure loop


def pressure_plant(tau: float, delay: float = 0.0, pade_order: int = DEFAULT_PADE_ORDER) -> ct.StateSpace:
    """The pump/valve → chamber pressure model ``G_p(s) = e^{−sT} / (τ s + 1)`` (u [Pa] → P [Pa]).

    The transport delay ``T = delay`` [s] is a Padé approximation of order ``pade_order``
    (``control.pade``); ``delay = 0`` leaves the pure first-order lag. Unit DC gain.
    """
    if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0):
        raise UsageError(f"pressure time constant must be positive, got {tau!r} s")
    if not (isinstance(delay, (int, float)) and math.isfinite(delay) and delay >= 0):
        raise UsageError(f"transport delay must be a non-negative number, got {delay!r} s")
    lag = ct.tf([1.0], [tau, 1.0])
    if delay > 0:
        if not isinstance(pade_order, int) or pade_order < 1:
            raise UsageError(f"pade_order must be a positive integer, got {pade_order!r}")
        num, den = ct.pade(delay, pade_order)
        lag = ct.tf(num, den) * lag
    return ct.ss(lag, inputs="u", outputs="P", name="pressure")


# ---------------------------------------------------------------- controller


@dataclass(frozen=True)
class PID:
    """``C(s) = kp + ki/s + kd·s/(tf·s + 1)`` (kd = 0: a PI). Units: Pa per unit of the output."""

    kp: float
    ki: float
    kd: float = 0.0
    tf: float = 0.0

    def transfer_function(self) -> ct.TransferFunction:
        """``C(s)`` as a python-control transfer function."""
        c = ct.tf([self.kp, self.ki], [1.0, 0.0])
        if self.kd != 0.0:
            c = c + ct.tf([self.kd, 0.0], [self.tf, 1.0])
        return c

    def state_space(self) -> ct.StateSpace:
        """``C(s)`` as a state-space system ``e → u_fb`` named ``controller``."""
        return ct.ss(self.transfer_function(), inputs="e", outputs="u_fb", name="controller")

    def public(self, unit: str = "m", output_scale: float = 1.0) -> dict[str, float]:
        """The gains in Pa per public unit ``unit`` of the output (``output_scale``: SI → unit)."""
        s = 1.0 / output_scale
        return {f"kp_pa_per_{unit}": self.kp * s, f"ki_pa_per_{unit}_s": self.ki * s,
                f"kd_pa_s_per_{unit}": self.kd * s, "tf_s": self.tf}


def _phase_unwrapped(sys: ct.LTI, omega: float) -> tuple[float, float]:
    """Magnitude and continuous phase [rad] of ``sys(jω)`` (phase unwrapped from low frequency)."""
    w = np.geomspace(min(omega, 1.0) * 1e-4, omega, 4000)
    resp = sys(1j * w)
    resp = np.asarray(resp).ravel()
    phase = np.unwrap(np.angle(resp))
    return float(abs(resp[-1])), float(phase[-1])


def pi_at_crossover(magnitude: float, phase: float, crossover: float, *,
                    phase_margin: float = DEFAULT_PHASE_MARGIN_DEG, sign: float = 1.0,
                    max_integrator_lag: float = MAX_INTEGRATOR_LAG_DEG) -> PID:
    """The PI ``kp (1 + 1/(Ti s))`` that crosses over at ``crossover`` [rad/s] with ``phase_margin`` [deg].

    ``magnitude`` and ``phase`` [rad, unwrapped from low frequency] are the plant's (static gain
    included, as a magnitude) at the crossover; ``sign`` is that of the static gain. The integrator's
    lag is clamped at ``max_integrator_lag`` [deg] (the margin is then larger than asked). Raises
    :class:`UsageError` when the plant lags too much for a PI there.
    """
    need = -math.pi + math.radians(phase_margin) - phase  # phase C must supply [rad]
    w = crossover
    if need >= 0:
        raise UsageError(
            f"a PI cannot reach {phase_margin:g}° phase margin at {w:g} rad/s (the plant lags "
            f"{-math.degrees(phase):.1f}°): lower the crossover or use derivative=True")
    need = max(need, -math.radians(max_integrator_lag))
    ti = 1.0 / (w * math.tan(-need))
    mag_c = math.sqrt(1.0 + 1.0 / (w * ti) ** 2)
    kp = 1.0 / (magnitude * mag_c)
    kp = math.copysign(kp, sign)
    return PID(kp=kp, ki=kp / ti)


def design_controller(plant: ct.LTI, k_static: float, crossover: float, *,
                      phase_margin: float = DEFAULT_PHASE_MARGIN_DEG, derivative: bool = False,
                      ti_over_td: float = 4.0, filter_ratio: float = 10.0) -> PID:
    """PI (or PID) gains that place the crossover of ``L = C · plant · k_static`` at ``crossover``.

    At ``ω_c = crossover`` [rad/s] the controller supplies the phase that leaves
    ``phase_margin`` [deg] and the gain that makes ``|L(jω_c)| = 1``. PI:
    ``C = kp (1 + 1/(Ti s))``, phase ``−atan(1/(ω_c Ti))``; a requirement below
    −:data:`MAX_INTEGRATOR_LAG_DEG` (a plant with little lag at ``ω_c``) is clamped there, so the
    margin is then larger than asked. PID (``derivative=True``): ``Ti = ti_over_td · Td`` and a
    derivative filter ``Td/filter_ratio``, the smallest ``Td`` reaching the phase. Raises
    :class:`UsageError` when the phase cannot be reached (lower the crossover, or use a PID).
    ``k_static`` may be negative (a falling static map): the sign goes into the gains.
    """
    if not (math.isfinite(crossover) and crossover > 0):
        raise UsageError(f"crossover must be a positive frequency, got {crossover!r} rad/s")
    if not (math.isfinite(k_static) and k_static != 0):
        raise UsageError(f"static gain must be finite and non-zero, got {k_static!r}")
    if not (0 < phase_margin < 90):
        raise UsageError(f"phase margin must be in (0, 90) deg, got {phase_margin!r}")
    mag_g, phase_g = _phase_unwrapped(plant, crossover)
    mag_g *= abs(k_static)
    need = -math.pi + math.radians(phase_margin) - phase_g  # phase C must supply [rad]
    w = crossover
    if not derivative:
        return pi_at_crossover(mag_g, phase_g, w, phase_margin=phase_margin, sign=k_static)

    def c_of(td: float) -> complex:
        ti = ti_over_td * td
        return 1.0 + 1.0 / (1j * w * ti) + 1j * w * td / (1.0 + 1j * w * td / filter_ratio)

    grid = np.geomspace(1e-4 / w, 1e2 / w, 2000)
    ph = np.array([np.angle(c_of(td)) for td in grid])
    need = max(need, -math.radians(MAX_INTEGRATOR_LAG_DEG))
    hit = np.nonzero(ph >= need)[0]
    if hit.size == 0:
        raise UsageError(
            f"a PID (Ti = {ti_over_td:g} Td, N = {filter_ratio:g}) cannot reach {phase_margin:g}° phase "
            f"margin at {w:g} rad/s (needs {math.degrees(need):.1f}° of lead): lower the crossover")
    i = int(hit[0])
    td = grid[i] if i == 0 else brentq(lambda t: np.angle(c_of(t)) - need, grid[i - 1], grid[i], xtol=1e-14)
    kp = math.copysign(1.0 / (mag_g * abs(c_of(td))), k_static)
    ti = ti_over_td * td
    return PID(kp=kp, ki=kp / ti, kd=kp * td, tf=td / filter_ratio)


# ---------------------------------------------------------------- margins


@dataclass(frozen=True)
class Margins:
    """``control.stability_margins`` of a loop (its six values, SI).

    ``gain_margin`` is a ratio (``inf`` if the phase never crosses −180°), ``phase_margin``
    in degrees, ``stability_margin`` the least distance of ``L(jω)`` to −1; the three
    frequencies [rad/s] are where each is attained (NaN where undefined).
    """

    gain_margin: float
    phase_margin: float
    stability_margin: float
    phase_crossover: float
    gain_crossover: float
    stability_margin_frequency: float

    @property
    def gain_margin_db(self) -> float:
        """The gain margin in dB."""
        return 20.0 * math.log10(self.gain_margin) if self.gain_margin > 0 else float("nan")


def loop_margins(loop: ct.LTI) -> Margins:
    """The stability margins of the open loop ``loop`` (python-control 0.10 returns six values)."""
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(loop)
    return Margins(*(float(v) for v in (gm, pm, sm, wpc, wgc, wms)))


def margins_summary(m: Margins) -> dict[str, float | None]:
    """Public, JSON-ready form of :class:`Margins` (units in the key names; ``None`` for inf/NaN)."""
    return {
        "gain_margin": _finite(m.gain_margin),
        "gain_margin_db": _finite(m.gain_margin_db),
        "phase_margin_deg": _finite(m.phase_margin),
        "stability_margin": _finite(m.stability_margin),
        "gain_crossover_rad_s": _finite(m.gain_crossover),
        "phase_crossover_rad_s": _finite(m.phase_crossover),
    }


# ---------------------------------------------------------------- loop design


@dataclass(frozen=True)
class LoopDesign:
    """A loop designed on a (nominal) model around the operating point of ``target``.

    ``pressure_ff`` is the static-inverse pressure of ``target`` [Pa], ``linearisation`` the
    model linearised there, ``k_static`` the exact static gain of the task's output [unit/Pa],
    ``plant`` the pressure loop ``u → P``, ``controller`` the gains and ``margins`` those of
    ``loop = C · plant · k_static``.
    """

    actuator: Actuator
    task: Task
    target: float
    pressure_ff: float
    linearisation: Linearisation
    k_static: float
    tau: float
    delay: float
    pade_order: int
    crossover: float
    plant: ct.StateSpace
    controller: PID
    margins: Margins
    p_max: float

    @property
    def loop(self) -> ct.LTI:
        """The open loop ``L(s) = C(s) · G_p(s) · k_static``."""
        return self.controller.transfer_function() * ct.tf(self.plant) * self.k_static


def design_loop(act: Actuator, task: Task, target: float, *, crossover: float | None = None,
                phase_margin: float = DEFAULT_PHASE_MARGIN_DEG, delay: float = 0.0,
                pade_order: int = DEFAULT_PADE_ORDER, derivative: bool = False,
                p_max: float | None = None) -> LoopDesign:
    """Feed-forward and PI/PID for ``task`` at ``target`` (SI) on the model ``act``.

    The static inverse gives ``pressure_ff``; the rod is linearised there (exact gain); the
    pressure loop uses ``act.pressure_tau_or_default`` and ``delay``; the crossover defaults to
    ``2/τ`` (twice the open pressure loop's bandwidth).
    """
    p_max = act.p_max_or_default if p_max is None else p_max
    inv = task.feedforward(act, target, p_max)
    pressure = float(inv.pressure)
    cond = task.condition(pressure)
    eq = inv.achieved if _is_rod_state_of(inv.achieved, cond) else solve_condition(act, cond)
    lin = linearise(act, cond, eq)
    k = lin.gain(task.name)
    tau = act.pressure_tau_or_default
    wc = 2.0 / tau if crossover is None else float(crossover)
    plant = pressure_plant(tau, delay, pade_order)
    pid = design_controller(plant, k, wc, phase_margin=phase_margin, derivative=derivative)
    loop = pid.transfer_function() * ct.tf(plant) * k
    return LoopDesign(act, task, float(target), pressure, lin, k, tau, float(delay), pade_order, wc,
                      plant, pid, loop_margins(loop), float(p_max))


def _is_rod_state_of(eq: object, cond: Condition) -> bool:
    return isinstance(eq, Equilibrium) and eq.method == "rod" and eq.condition == cond


def plant_margins(design: LoopDesign, plant_actuator: Actuator) -> tuple[Margins, float]:
    """Margins of the designed controller on another plant, and that plant's static gain.

    The plant is linearised at its own pressure for ``design.target`` (its own static inverse),
    with its own ``pressure_tau``: what the loop really has when the model is wrong.
    """
    inv = design.task.feedforward(plant_actuator, design.target, design.p_max)
    cond = design.task.condition(float(inv.pressure))
    eq = inv.achieved if _is_rod_state_of(inv.achieved, cond) else solve_condition(plant_actuator, cond)
    k = linearise(plant_actuator, cond, eq).gain(design.task.name)
    dyn = pressure_plant(plant_actuator.pressure_tau_or_default, design.delay, design.pade_order)
    return loop_margins(design.controller.transfer_function() * ct.tf(dyn) * k), k


# ---------------------------------------------------------------- nonlinear static map


class StaticMap:
    """``y = g(P)``: the task's output of the rod at pressure ``P``, by warm-started re-solves.

    Each evaluation starts Newton from the previous equilibrium (:func:`usba_ctrl.solvers.solve.resolve`),
    which falls back to the full loading path when the mode changes; a grip task whose tip has
    lifted off the plane measures 0 N. The last evaluation is kept, so repeated calls at the same
    pressure (python-control evaluates every block's output several times per step) are free.
    """

    def __init__(self, act: Actuator, task: Task) -> None:
        self.actuator = act
        self.task = task
        self.evaluations = 0
        self._last: Equilibrium | None = None
        self._last_p: float | None = None
        self._last_y: float = float("nan")

    def equilibrium(self, pressure: float) -> Equilibrium:
        """The rod equilibrium at ``pressure`` [Pa] (negative pressures clip to 0)."""
        p = max(float(pressure), 0.0)
        cond = self.task.condition(p)
        self.evaluations += 1
        try:
            eq = solve_condition(self.actuator, cond) if self._last is None else resolve(self.actuator, cond, self._last)
        except NoSolutionError:
            if cond.contact_dy is None:
                raise
            # lift-off: the tip is free below the plane (resolve cannot start a free state from a
            # contact one, so this starts from the loading path)
            free = replace(cond, contact_dy=None)
            eq = solve_condition(self.actuator, free)
        self._last = eq
        return eq

    def __call__(self, pressure: float) -> float:
        """The task's measured value [SI] at ``pressure`` [Pa]."""
        p = float(pressure)
        if p != self._last_p:
            self._last_y = self.task.measure(self.equilibrium(p))
            self._last_p = p
        return self._last_y


# ---------------------------------------------------------------- closed loop


def closed_loop_system(design: LoopDesign, plant_actuator: Actuator | None = None, *,
                       feedback: bool = True) -> tuple[ct.InterconnectedSystem, StaticMap]:
    """The loop as a python-control interconnection, inputs ``r``, ``u_ff``.

    Blocks: ``actuator`` (a ``control.nlsys``: the pressure dynamics ``u → P`` of
    ``plant_actuator`` as states, output ``y = g(P)`` on the rod and ``P``), the ``controller``
    (``design.controller``, or zero gain when ``feedback`` is false), the error and command
    summing junctions, and the pump's ``saturation`` ``u = clip(u_cmd, 0, p_max)``.
    Outputs: ``y, P, u, u_fb, e``. Returns the system and its static map (for its counters).
    """
    plant_act = design.actuator if plant_actuator is None else plant_actuator
    dyn = pressure_plant(plant_act.pressure_tau_or_default, design.delay, design.pade_order)
    a, b, c = np.asarray(dyn.A), np.asarray(dyn.B).ravel(), np.asarray(dyn.C).ravel()
    g = StaticMap(plant_act, design.task)

    def upd(t, x, u, params):
        return a @ x + b * u[0]

    def out(t, x, u, params):
        p = float(c @ x)
        return np.array([g(p), p])

    actuator = ct.nlsys(upd, out, inputs=["u"], outputs=["y", "P"], states=dyn.nstates, name="actuator")
    if feedback:
        controller = design.controller.state_space()
    else:
        controller = ct.ss([], [], [], [[0.0]], inputs="e", outputs="u_fb", name="controller")
    p_max = design.p_max
    saturation = ct.nlsys(None, lambda t, x, u, params: np.clip(u, 0.0, p_max),
                          inputs=["u_cmd"], outputs=["u"], name="saturation")
    err = ct.summing_junction(["r", "-y"], "e", name="error")
    cmd = ct.summing_junction(["u_ff", "u_fb"], "u_cmd", name="command")
    sys = ct.interconnect([actuator, controller, saturation, err, cmd], inplist=["r", "u_ff"],
                          inputs=["r", "u_ff"], outlist=["y", "P", "u", "u_fb", "e"],
                          outputs=["y", "P", "u", "u_fb", "e"], name="closed_loop")
    return sys, g


@dataclass(frozen=True)
class StepResponse:
    """A simulated step of the target from ``start`` to ``design.target`` (SI time series).

    ``time`` [s] starts at the step; ``reference`` is the loop's reference input (the step, or
    with ``reference_model`` the nominal feed-forward response, :func:`reference_response`); ``output`` is the task's value, ``pressure`` the chamber
    pressure, ``command`` the (saturated) pump command, ``feedforward`` its static part.
    ``info`` is ``control.step_info`` of the output's change (relative to its final value),
    ``steady_state_error`` is ``output[-1] − target`` and ``relative_error`` that over the step
    size ``|target − start|``.
    """

    design: LoopDesign
    plant_actuator: Actuator
    feedback: bool
    reference_model: bool
    start: float
    time: np.ndarray
    reference: np.ndarray
    output: np.ndarray
    pressure: np.ndarray
    command: np.ndarray
    feedforward: np.ndarray
    info: dict[str, float]
    steady_state_error: float
    relative_error: float
    saturated: bool
    evaluations: int
    initial_pressure: float
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def target(self) -> float:
        """The final target [SI]."""
        return self.design.target


def simulate_step(design: LoopDesign, start: float, *, plant_actuator: Actuator | None = None,
                  feedback: bool = True, reference_model: bool = False, duration: float | None = None,
                  n_points: int = 401, rtol: float = 1e-6) -> StepResponse:
    """Step the target from ``start`` to ``design.target`` at ``t = 0`` and simulate the loop.

    Before the step the actuator rests at the feed-forward pressure of ``start`` (computed on the
    design's nominal model) with the controller's state at zero. The plant is
    ``plant_actuator`` (default: the design model): give it a wrong ``ei`` to see what feedback
    buys. ``feedback=False`` runs the feed-forward alone. ``reference_model=True`` feeds the loop
    the nominal model's feed-forward response (:func:`reference_response`) instead of the step:
    no overshoot on the nominal model, feedback only on the model error. ``duration`` defaults to
    ``max(12 τ + delay, 20/ω_c)``, long enough for the feed-forward's lag to die out (e^{−12}). The
    simulation is ``control.input_output_response`` (RK45, relative tolerance ``rtol``) on
    :func:`closed_loop_system`.
    """
    plant_act = design.actuator if plant_actuator is None else plant_actuator
    tau = plant_act.pressure_tau_or_default
    if duration is None:
        duration = max(12.0 * max(tau, design.tau) + design.delay, 20.0 / design.crossover)
    p0 = float(design.task.feedforward(design.actuator, start, design.p_max).pressure)
    u_ff = design.pressure_ff
    sys, g = closed_loop_system(design, plant_act, feedback=feedback)
    dyn = pressure_plant(tau, design.delay, design.pade_order)
    x_plant = -np.linalg.solve(np.asarray(dyn.A), np.asarray(dyn.B).ravel() * p0)
    x0 = np.concatenate([x_plant, np.zeros(sys.nstates - dyn.nstates)])
    t = np.linspace(0.0, duration, n_points)
    ref = reference_response(design, start, t, p0) if reference_model else np.full_like(t, design.target)
    inputs = np.vstack([ref, np.full_like(t, u_ff)])
    resp = ct.input_output_response(sys, t, inputs, x0,
                                    solve_ivp_kwargs={"rtol": rtol, "atol": 1e-9 * max(1.0, p0, u_ff)})
    y, p, u = (np.asarray(resp.outputs[i]) for i in range(3))
    step = design.target - start
    info = _step_info(t, y - start, y[-1] - start)
    err = float(y[-1] - design.target)
    notes = []
    if not resp.success:
        notes.append(f"integration: {resp.message}")
    saturated = bool(np.any(u <= 0.0) or np.any(u >= design.p_max))
    if saturated:
        notes.append("the pump command saturated")
    return StepResponse(design, plant_act, feedback, reference_model, float(start), t, ref, y, p, u,
                        np.full_like(t, u_ff), info,
                        err, abs(err) / abs(step) if step != 0 else float("nan"), saturated,
                        g.evaluations, p0, tuple(notes))


def reference_response(design: LoopDesign, start: float, t: np.ndarray, p0: float | None = None) -> np.ndarray:
    """What the design model does under the feed-forward alone: ``ŷ(t) = g(P̂(t))`` for the step.

    ``P̂`` is the design's pressure loop driven by the step of the feed-forward from ``p0`` (the
    feed-forward pressure of ``start``) to ``design.pressure_ff``; ``g`` the nominal rod. As the
    loop's reference it leaves the feedback nothing to do on the nominal model (no overshoot) and
    only the model error to correct (a two-degree-of-freedom loop).
    """
    if p0 is None:
        p0 = float(design.task.feedforward(design.actuator, start, design.p_max).pressure)
    a, b = np.asarray(design.plant.A), np.asarray(design.plant.B).ravel()
    x0 = -np.linalg.solve(a, b * p0)
    p_hat = ct.forced_response(design.plant, t, np.full_like(t, design.pressure_ff), x0).outputs
    g = StaticMap(design.actuator, design.task)
    return np.array([g(p) for p in np.asarray(p_hat).ravel()])


def _step_info(t: np.ndarray, dy: np.ndarray, final: float) -> dict[str, float]:
    """``control.step_info`` of ``dy`` (a change from 0) with its own final value."""
    if final == 0 or not np.isfinite(final):
        return {k: float("nan") for k in ("RiseTime", "SettlingTime", "Overshoot", "Undershoot", "Peak", "PeakTime")}
    return ct.step_info(dy, t, final_output=final, SettlingTimeThreshold=SETTLING_THRESHOLD,
                        RiseTimeLimits=RISE_LIMITS)


def step_summary(resp: StepResponse) -> dict[str, object]:
    """Public, JSON-ready numbers of a step (units in the key names)."""
    s = resp.design.task.public_scale
    n = resp.design.task.public_name
    unit = n.rsplit("_", 1)[1]
    info = resp.info
    return {
        "feedback": resp.feedback,
        "reference_model": resp.reference_model,
        "plant_ei_nm2": resp.plant_actuator.ei,
        f"start_{n}": resp.start * s,
        f"target_{n}": resp.target * s,
        f"final_{n}": float(resp.output[-1]) * s,
        f"steady_state_error_{unit}": resp.steady_state_error * s,
        "steady_state_error_pct": 100.0 * resp.relative_error,
        "rise_time_s": _finite(info["RiseTime"]),
        "settling_time_s": _finite(info["SettlingTime"]),
        "overshoot_pct": _finite(info["Overshoot"]),
        "peak_time_s": _finite(info["PeakTime"]),
        "pressure_start_kpa": resp.initial_pressure * 1e-3,
        "pressure_final_kpa": float(resp.pressure[-1]) * 1e-3,
        "pressure_feedforward_kpa": resp.design.pressure_ff * 1e-3,
        "command_peak_kpa": float(np.max(resp.command)) * 1e-3,
        "saturated": resp.saturated,
        "duration_s": float(resp.time[-1]),
        "model_evaluations": resp.evaluations,
        "notes": list(resp.notes),
    }


def design_summary(design: LoopDesign) -> dict[str, object]:
    """Public, JSON-ready description of a :class:`LoopDesign`."""
    s = design.task.public_scale
    n = design.task.public_name
    unit = n.rsplit("_", 1)[1]
    return {
        "task": design.task.name,
        f"target_{n}": design.target * s,
        "pressure_ff_kpa": design.pressure_ff * 1e-3,
        f"k_static_{unit}_per_kpa": design.k_static * s * 1e3,
        "pressure_tau_s": design.tau,
        "delay_s": design.delay,
        "pade_order": design.pade_order if design.delay > 0 else 0,
        "crossover_target_rad_s": design.crossover,
        "controller": "PID" if design.controller.kd else "PI",
        **design.controller.public(unit, s),
        "margins": margins_summary(design.margins),
    }


def _finite(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None

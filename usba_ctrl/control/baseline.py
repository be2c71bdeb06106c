"""PI baselines designed on the nominal dynamic plant, and their discrete-time loops (docs/mpc.md#baselines).

Design (:func:`linear_plant`, :func:`design_pi`): the full dynamic model (``N`` segments, in water)
is linearised by CasADi at the target's rest state, ``G_m(s)`` from the chamber pressure to the
task's output, in series with the pressure loop ``G_p(s) = Padé(T)/(τ s + 1)``. Its frequency response
is exact from the modal decomposition of ``G_m``. A PI by the 60° rule of
:func:`usba_ctrl.control.loop.pi_at_crossover` is placed at every crossover of a grid, and the
highest one whose loop has a gain margin ≥ 6 dB, a sensitivity peak ``Ms ≤ 1.7`` and a stable closed
loop (the eigenvalues of the linearised loop) is kept: the margins are those of that plant.

Loops at the control period (:class:`PILoop`): the command passes a rate limit and the bounds
``[0, p_max]``; the integrator stops while the command is limited (conditional integration).

- ``kind="pi"``: ``u = u_0 + C(s)·(r − y)``, the classic loop (one degree of freedom): the
  integrator carries the operating point from the rest command ``u_0``. (With a static feed-forward
  of the present reference, ``P_ff(r(t))``, the same PI passed the grip's limit by 2–14 % on the
  ramp and 19–37 % on the step, where this passes it by 0–5 % and 0–16 %: the integrator pays back
  the feed-forward's lag.)
- ``kind="pi_2dof"``: the feed-forward inverts the delay (the reference previewed ``T`` ahead) and
  the lag, ``u_ff = P_d + τ Ṗ_d`` with ``P_d = P_ff(r(t + T))``, and passes the same rate limit and
  bounds; the loop's reference is the nominal model's response to that feed-forward,
  ``ŷ = g(P̂)`` with ``P̂`` the nominal pressure loop driven by ``u_ff``, so the PI acts on the
  model error ``ŷ − y`` only (two degrees of freedom).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.linalg import expm

from ..dynamics.analysis import MechanicalLinearisation, linearise
from ..dynamics.model import DEFAULT_N, pade_state_space
from ..errors import UsageError
from ..model.actuator import Actuator
from .loop import DEFAULT_PADE_ORDER, PID, Margins, pi_at_crossover
from .reduced import ReducedModel, inverse_table, operating_point

DEFAULT_GAIN_MARGIN_DB = 6.0
DEFAULT_SENSITIVITY_PEAK = 1.7
DESIGN_INTEGRATOR_LAG_DEG = 89.9
"""The search lets the PI's integrator lag up to this (nearly a pure I), so that a slow PI exists
below a lightly damped mode; at the crossovers that win the clamp is not reached."""
KINDS = ("pi", "pi_2dof")


@dataclass(frozen=True)
class LinearPlant:
    """The nominal dynamic plant linearised at an operating point: ``G(s) = G_p(s)·G_m(s)``.

    ``mechanical`` is ``G_m`` (chamber pressure → output); ``poles`` and ``residues`` its modal form
    (``G_m(s) = D + Σ r_i/(s − λ_i)``); ``tau`` [s], ``delay`` [s] and ``pade_order`` the pressure loop.
    """

    mechanical: MechanicalLinearisation
    tau: float
    delay: float
    pade_order: int
    poles: np.ndarray = field(repr=False)
    residues: np.ndarray = field(repr=False)

    @property
    def static_gain(self) -> float:
        """``dy/du`` at rest [unit/Pa] (the pressure loop has unit gain)."""
        return self.mechanical.static_gain

    def pressure_loop(self) -> ct.StateSpace:
        """``G_p`` as a state space (Padé, then the lag)."""
        A, B, C, D = pade_state_space(self.delay, self.pade_order)
        k = A.shape[0]
        Ap = np.zeros((k + 1, k + 1))
        Bp = np.zeros((k + 1, 1))
        Ap[:k, :k], Bp[:k] = A, B
        Ap[k, :k] = C[0] / self.tau
        Ap[k, k] = -1.0 / self.tau
        Bp[k, 0] = D / self.tau
        Cp = np.zeros((1, k + 1))
        Cp[0, k] = 1.0
        return ct.ss(Ap, Bp, Cp, 0.0)

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """``G(jω)`` at the frequencies ``omega`` [rad/s]."""
        s = 1j * np.asarray(omega, dtype=float)
        gm = np.empty(s.size, dtype=complex)
        for i in range(0, s.size, 2000):  # chunks: a (2000 × modes) matrix at a time
            si = s[i:i + 2000]
            gm[i:i + 2000] = self.mechanical.D + (1.0 / (si[:, None] - self.poles[None, :])) @ self.residues
        gp = 1.0 / (self.tau * s + 1.0)
        if self.delay > 0:
            num, den = ct.pade(self.delay, self.pade_order)
            gp = gp * np.polyval(num, s) / np.polyval(den, s)
        return gp * gm

    def closed_loop_poles(self, pid: PID) -> np.ndarray:
        """Eigenvalues of the loop ``u = C(s)(r − y)`` around ``G`` (a PI: ``kd = 0``)."""
        if pid.kd:
            raise UsageError("closed_loop_poles takes a PI (kd = 0)")
        gp = self.pressure_loop()
        Ap, Bp = np.asarray(gp.A), np.asarray(gp.B).ravel()
        m = self.mechanical
        n_p, n_m = Ap.shape[0], m.A.shape[0]
        # states [integral of e, pressure loop, mechanics]; e = −y (r = 0), y = C x_m + D P
        nx = 1 + n_p + n_m
        A = np.zeros((nx, nx))
        cy = np.zeros(nx)
        cy[1 + n_p:] = m.C
        cy[n_p] += m.D  # the chamber pressure is the pressure loop's last state
        A[0] = -cy
        A[1:1 + n_p, 1:1 + n_p] = Ap
        A[1:1 + n_p] += np.outer(Bp, pid.ki * np.eye(nx)[0] - pid.kp * cy)
        A[1 + n_p:, 1 + n_p:] = m.A
        A[1 + n_p:, n_p] += m.B
        return np.linalg.eigvals(A)


def linear_plant(act: Actuator, task, pressure: float, *, delay: float = 0.0,
                 pade_order: int = DEFAULT_PADE_ORDER, n: int = DEFAULT_N) -> LinearPlant:
    """The nominal dynamic model (``n`` segments) linearised for ``task`` at ``pressure`` [Pa]."""
    model, p, d = operating_point(act, task, pressure, n)
    lin = linearise(model, p, d.x, task.name)
    lam, V = np.linalg.eig(lin.A)
    residues = (lin.C @ V) * np.linalg.solve(V, lin.B)
    return LinearPlant(lin, act.pressure_tau_or_default, float(delay), pade_order, lam, residues)


def frequency_margins(omega: np.ndarray, loop: np.ndarray) -> Margins:
    """Gain, phase and stability margins of an open loop sampled as ``loop`` at ``omega`` [rad/s].

    The gain margin is the smallest ``1/|L|`` where ``L`` crosses the negative real axis (``inf`` if it
    never does), the phase margin the smallest ``180° + ∠L`` where ``|L|`` crosses 1, the stability
    margin ``min |1 + L|``; crossings are interpolated linearly between samples.
    """
    w = np.asarray(omega, dtype=float)
    L = np.asarray(loop, dtype=complex)
    im, mag = L.imag, np.abs(L)
    gm, wpc = math.inf, math.nan
    for i in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
        f = im[i] / (im[i] - im[i + 1])
        re = L[i].real + f * (L[i + 1].real - L[i].real)
        if re < 0 and 1.0 / -re < gm:
            gm, wpc = 1.0 / -re, float(w[i] + f * (w[i + 1] - w[i]))
    pm, wgc = math.inf, math.nan
    for i in np.nonzero(np.sign(mag[:-1] - 1) != np.sign(mag[1:] - 1))[0]:
        f = (mag[i] - 1) / (mag[i] - mag[i + 1])
        z = L[i] + f * (L[i + 1] - L[i])
        margin = 180.0 + math.degrees(math.atan2(z.imag, z.real))
        if margin < pm:
            pm, wgc = margin, float(w[i] + f * (w[i + 1] - w[i]))
    j = int(np.argmin(np.abs(1 + L)))
    return Margins(gm, pm, float(np.abs(1 + L[j])), wpc, wgc, float(w[j]))


@dataclass(frozen=True)
class PIDesign:
    """The chosen PI, its crossover [rad/s], its margins on the plant and the closed loop's slowest
    pole's real part [1/s] (negative: stable); ``candidates`` is how many crossovers were tried."""

    plant: LinearPlant
    controller: PID
    crossover: float
    margins: Margins
    sensitivity_peak: float
    max_pole_real: float
    candidates: int


def design_pi(plant: LinearPlant, *, phase_margin: float = 60.0, gain_margin_db: float = DEFAULT_GAIN_MARGIN_DB,
              sensitivity_peak: float = DEFAULT_SENSITIVITY_PEAK, crossovers: np.ndarray | None = None,
              omega: np.ndarray | None = None) -> PIDesign:
    """The PI by the ``phase_margin`` rule at the highest crossover whose loop on ``plant`` has a gain
    margin ≥ ``gain_margin_db``, ``Ms ≤ sensitivity_peak`` and a stable closed loop.

    ``crossovers`` [rad/s] defaults to 400 points from 0.01 to 10; ``omega`` (the margins' grid) to
    40 000 points from 1e-4 to 1e3. Raises :class:`UsageError` if no crossover qualifies.
    """
    crossovers = np.geomspace(0.01, 10.0, 400) if crossovers is None else np.asarray(crossovers, dtype=float)
    w = np.geomspace(1e-4, 1e3, 40000) if omega is None else np.asarray(omega, dtype=float)
    G = plant.frequency_response(w)
    phase = np.unwrap(np.angle(G))
    k = plant.static_gain
    s = 1j * w
    for wc in np.sort(crossovers)[::-1]:  # the highest crossover first
        i = int(np.clip(np.searchsorted(w, wc), 1, w.size - 1))
        f = (math.log(wc) - math.log(w[i - 1])) / (math.log(w[i]) - math.log(w[i - 1]))
        mag = math.exp((1 - f) * math.log(abs(G[i - 1])) + f * math.log(abs(G[i])))
        ph = (1 - f) * phase[i - 1] + f * phase[i]
        try:
            pid = pi_at_crossover(mag, ph, float(wc), phase_margin=phase_margin, sign=k,
                                  max_integrator_lag=DESIGN_INTEGRATOR_LAG_DEG)
        except UsageError:
            continue
        L = (pid.kp + pid.ki / s) * G
        m = frequency_margins(w, L)
        ms = 1.0 / m.stability_margin
        if m.gain_margin_db < gain_margin_db or ms > sensitivity_peak:
            continue
        pole = float(np.max(plant.closed_loop_poles(pid).real))
        if pole < 0:
            return PIDesign(plant, pid, float(wc), m, ms, pole, int(crossovers.size))
    raise UsageError(f"no PI by the {phase_margin:g}° rule has GM ≥ {gain_margin_db:g} dB and "
                     f"Ms ≤ {sensitivity_peak:g} on this plant")


@dataclass
class PILoop:
    """A PI loop at the control period ``dt`` [s]; call :meth:`control` every ``dt``.

    ``kind`` is ``"pi"`` or ``"pi_2dof"`` (module docstring); ``model`` gives the static map (its
    inverse is the feed-forward) and the nominal pressure loop (``tau``, ``delay``, Padé) of the
    2-DOF reference; ``rate`` [Pa/s] and ``p_max`` [Pa] limit the command. ``step_ms`` records the
    time of every :meth:`control` call.
    """

    controller: PID
    model: ReducedModel
    p_max: float
    rate: float
    kind: str = "pi"
    dt: float = 0.01
    step_ms: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise UsageError(f"unknown PI loop {self.kind!r} (choose from {', '.join(KINDS)})")
        if self.controller.kd:
            raise UsageError("PILoop takes a PI (kd = 0)")
        m = self.model
        self._inv = inverse_table(m.pressures, m.outputs)
        A, B, C, D = pade_state_space(m.delay, m.pade_order)
        k = A.shape[0]
        nx = k + 1
        Ac = np.zeros((nx, nx))
        Bc = np.zeros(nx)
        Ac[:k, :k], Bc[:k] = A, B[:, 0]
        if k:
            Ac[k, :k] = C[0] / m.tau
        Ac[k, k] = -1.0 / m.tau
        Bc[k] = D / m.tau
        aug = np.zeros((nx + 1, nx + 1))
        aug[:nx, :nx], aug[:nx, nx] = Ac, Bc
        E = expm(aug * self.dt)
        self._pressure_step = (E[:nx, :nx], E[:nx, nx])  # the nominal pressure loop, held command
        self._pade = (A, B)

    def feedforward(self, target: float) -> float:
        """The static inverse: the pressure [Pa] of ``target`` on the map's rising branch."""
        return float(np.interp(target, *self._inv))

    def reset(self, pressure: float, measured: float) -> None:
        """Start at rest at ``pressure`` [Pa] (``"pi"``: the rest command; ``"pi_2dof"``: the integrator
        holds the static inverse's error there)."""
        A, B = self._pade
        k = A.shape[0]
        x = np.zeros(k + 1)
        if k:
            x[:k] = -np.linalg.solve(A, B[:, 0] * pressure)
        x[k] = pressure
        self._p_hat = x
        self._u_ff = pressure
        self.u_prev = pressure
        self._u_rest = pressure
        # the command at rest is the feed-forward of the measured output plus the integral's share
        ff = pressure if self.kind == "pi" else self.feedforward(measured)
        self._integral = (pressure - ff) / self.controller.ki if self.controller.ki else 0.0
        self.step_ms.clear()

    def _limit(self, u: float, u_prev: float) -> float:
        step = self.rate * self.dt
        return min(max(u, u_prev - step, 0.0), u_prev + step, self.p_max)

    def control(self, measured: float, reference, t: float = 0.0) -> float:
        """The command [Pa] for the next ``dt``; ``reference`` is a callable of the time [s]."""
        t0 = time.perf_counter()
        c = self.controller
        if self.kind == "pi":
            ff = self._u_rest
            e = reference(t) - measured
        else:
            m = self.model
            lead = t + m.delay
            p_lo, p_hi = self.feedforward(reference(lead)), self.feedforward(reference(lead + self.dt))
            ff = self._limit(p_lo + m.tau * (p_hi - p_lo) / self.dt, self._u_ff)
            k = self._pade[0].shape[0]
            y_hat = float(np.interp(self._p_hat[k], m.pressures, m.outputs))
            e = y_hat - measured
            Ad, bd = self._pressure_step
            self._p_hat = Ad @ self._p_hat + bd * ff
            self._u_ff = ff
        integral = self._integral + e * self.dt
        want = ff + c.kp * e + c.ki * integral
        u = self._limit(want, self.u_prev)
        if u == want:
            self._integral = integral  # conditional integration: no wind-up at a limit
        self.u_prev = u
        self.step_ms.append(1e3 * (time.perf_counter() - t0))
        return u

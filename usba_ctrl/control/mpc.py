"""Nonlinear model predictive control of the actuator in CasADi (docs/mpc.md).

The controller predicts with a **reduced model derived from the dynamic model**
(:mod:`usba_ctrl.dynamics`): the pressure loop exactly as the plant has it (Padé delay, first-order
lag ``τ``), the static map ``y = g(P)`` of the task's output (tip height or contact force: the
piecewise-linear interpolant of the static model's states every 1 kPa, its kinks rounded by
softplus so that the NLP is smooth, :func:`smooth_table`) and, between them, the slowest
mechanical mode of the dynamic model linearised at the operating point (``ω``, ``ζ`` from the
eigenvalues of CasADi's Jacobian), as ``ÿ = ω²(g(P) − y) − 2ζω ẏ``. The linear part is discretised
exactly (matrix exponential), ``g`` held over an interval at its mid-interval pressure. Offset-free:
a steady-state Kalman filter estimates the reduced state and a constant output disturbance ``d``
from the measured output, so a wrong model (the plant's EI, drag) leaves no steady-state error.

Each solve is a small NLP over the pressure commands ``U`` (single shooting, ``horizon``
intervals of ``dt_pred``): tracking cost plus a move penalty, ``0 ≤ U ≤ p_max``, a rate limit
``|ΔU| ≤ rate·Δt`` (the first move over the 100 Hz control period), and an output limit (the
contact-force limit for fragile objects) as a constraint softened by an L1+L2 slack so that the
problem stays feasible. Multiple shooting, the NLP expanded to SX. Solved by IPOPT (default),
warm-started from the previous primal and dual solution shifted by one interval; CasADi's
``sqpmethod`` with ``qrqp`` is available (``solver="sqpmethod"``) but stops on "search direction
too small" without converging on these problems (docs/mpc.md has the measurements).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..dynamics.analysis import equilibrium
from ..dynamics.model import DynamicModel, build_model, dynamic_param_vector, state_from_shape
from ..errors import UsageError
from ..model.actuator import Actuator
from ..solvers.solve import solve_condition, solve_sweep

SOLVERS = ("sqpmethod", "ipopt")


@dataclass(frozen=True)
class ReducedModel:
    """The MPC's prediction model (SI): static map table, slow mode, pressure loop."""

    pressures: np.ndarray
    outputs: np.ndarray
    omega: float
    zeta: float
    tau: float
    delay: float
    pade_order: int
    output_name: str


def static_map(act: Actuator, task, p_max: float, step: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """The task's output every ``step`` [Pa] from 0 along the loading path, up to ``p_max`` or the
    last pressure with a state (a contact row before the touch counts as output 0)."""
    grid = np.arange(0.0, p_max + step / 2, step)
    out = []
    for P, res in zip(grid, solve_sweep(act, [task.condition(float(P)) for P in grid])):
        if isinstance(res, Exception):
            if any(v != 0 for v in out):
                break
            out.append(0.0)
            continue
        out.append(task.measure(res))
    return grid[:len(out)], np.array(out)


def smooth_table(pressures: np.ndarray, values: np.ndarray, P: ca.SX, width: float) -> ca.SX:
    """The piecewise-linear interpolant of the table with its kinks rounded over ``width`` [Pa] (SX).

    ``g(P) = g_0 + s_0 (P − P_0) + Σ_i (s_i − s_{i−1})·softplus_w(P − P_i)``, exact between knots
    away from them; smooth, so the NLP has exact second derivatives.
    """
    slopes = np.diff(values) / np.diff(pressures)
    g = values[0] + slopes[0] * (P - pressures[0])
    for i in range(1, slopes.size):
        dz = (P - pressures[i]) / width
        g = g + (slopes[i] - slopes[i - 1]) * width * ca.log1p(ca.exp(-ca.fabs(dz))) + \
            (slopes[i] - slopes[i - 1]) * ca.fmax(P - pressures[i], 0)
    return g


def slow_mode(model: DynamicModel, p: np.ndarray, x_eq: np.ndarray, pressure: float) -> tuple[float, float]:
    """``(ω, ζ)`` of the slowest mechanical eigenvalue of the linearised dynamic model at ``x_eq``."""
    n = model.n
    x = ca.SX.sym("x", model.nx)
    mech = ca.vertcat(x[:4 * n])
    f = model.f(x, pressure, ca.DM(p))[:4 * n]
    jac = np.asarray(ca.Function("usba_mech_jac", [x], [ca.jacobian(f, mech)])(x_eq))
    lam = np.linalg.eigvals(jac)
    slow = lam[np.argmin(np.abs(lam))]
    omega = float(abs(slow))
    return omega, float(-slow.real / omega)


def reduced_model(act: Actuator, task, target_pressure: float, *, delay: float = 0.0, pade_order: int = 3,
                  p_max: float | None = None, n: int = 16) -> ReducedModel:
    """Derive the reduced model of ``task`` for ``act`` around ``target_pressure`` [Pa]."""
    p_max = act.p_max_or_default if p_max is None else p_max
    grid, values = static_map(act, task, p_max)
    cond = task.condition(float(target_pressure))
    eq = solve_condition(act, cond)
    model = build_model(n)
    p = dynamic_param_vector(act, cond)
    d = equilibrium(model, p, cond.pressure, state_from_shape(model, act, eq.s_ref, eq.x, eq.y, cond.pressure))
    omega, zeta = slow_mode(model, p, d.x, cond.pressure)
    return ReducedModel(grid, values, omega, zeta, act.pressure_tau_or_default, float(delay), pade_order, task.name)


def _pade(delay: float, order: int):
    from ..dynamics.model import _pade_ss

    return _pade_ss(delay, order)


@dataclass
class MPC:
    """A nonlinear MPC on a :class:`ReducedModel`; call :meth:`control` every ``dt`` [s].

    ``rate`` is the pressure-rate limit [Pa/s], ``output_max`` the output limit (e.g. the contact
    force [N], or ``None``), ``w_move`` the move penalty per (Pa)² relative to the output error
    per unit², ``solver`` one of :data:`SOLVERS`.
    """

    model: ReducedModel
    p_max: float
    rate: float = 60e3
    output_max: float | None = None
    dt: float = 0.01
    dt_pred: float = 0.075
    horizon: int = 20
    output_scale: float = 1.0
    w_move: float = 1.0
    w_slack: float = 1e4
    measurement_noise: float = 0.3
    disturbance_noise: float = 0.02
    """The output disturbance's random-walk step per control period, relative to ``output_scale``."""
    """The observer's measurement noise, relative to ``output_scale``: larger trusts the model longer."""
    solver: str = "ipopt"
    solve_ms: list[float] = field(default_factory=list)
    failures: int = 0

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise UsageError(f"unknown MPC solver {self.solver!r} (choose from {', '.join(SOLVERS)})")
        m = self.model
        A, B, C, D = _pade(m.delay, m.pade_order)
        self._pade = (A, B, C, D)
        k = A.shape[0]
        self.nx = k + 3
        self.p_max = min(self.p_max, float(m.pressures[-1]))
        # linear part ẋ = A x + B_u u + B_g g, exactly discretised (g held over an interval at the
        # value of its mid-interval pressure, which the linear part alone gives)
        nx = self.nx
        Ac = np.zeros((nx, nx))
        Bu = np.zeros(nx)
        Bg = np.zeros(nx)
        if k:
            Ac[:k, :k], Bu[:k] = A, B[:, 0]
            Ac[k, :k] = C[0] / m.tau
        Ac[k, k] = -1.0 / m.tau
        Bu[k] = D / m.tau
        Ac[k + 1, k + 2] = 1.0
        Ac[k + 2, k + 1] = -m.omega ** 2
        Ac[k + 2, k + 2] = -2 * m.zeta * m.omega
        Bg[k + 2] = m.omega ** 2
        width = 0.25 * float(m.pressures[1] - m.pressures[0])
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u")
        self._g = ca.Function("usba_red_g", [x], [smooth_table(m.pressures, m.outputs, x[k], width)])

        def discrete(h: float) -> ca.Function:
            from scipy.linalg import expm

            aug = np.zeros((nx + 2, nx + 2))
            aug[:nx, :nx] = Ac
            aug[:nx, nx] = Bu
            aug[:nx, nx + 1] = Bg
            E = expm(aug * h)
            Ad, Bud, Bgd = E[:nx, :nx], E[:nx, nx], E[:nx, nx + 1]
            Eh = expm(aug * h / 2)
            p_mid = ca.mtimes(ca.DM(Eh[k:k + 1, :nx]), x) + Eh[k, nx] * u  # P at mid-interval (g-free)
            g = smooth_table(m.pressures, m.outputs, p_mid, width)
            xn = ca.mtimes(ca.DM(Ad), x) + ca.DM(Bud) * u + ca.DM(Bgd) * g
            return ca.Function("usba_red_step", [x, u], [xn])

        self._step_ctrl = discrete(self.dt)
        self._gain = self._observer_gain(Ac, Bg, k)
        self._step_pred = discrete(self.dt_pred)
        self._build_nlp()
        self.x_obs = None
        self.d = 0.0
        self._warm = None

    def _build_nlp(self) -> None:
        """Multiple shooting: variables ``[U (H), S (H), X (nx × H)]``, the interval map called H times."""
        H, nx = self.horizon, self.nx
        Uk = ca.MX.sym("U", H)  # kPa
        S = ca.MX.sym("S", H)
        Xs = ca.MX.sym("X", nx, H)  # scaled by _x_scale
        xs = self._x_scale()
        U = 1e3 * Uk
        X = Xs * ca.repmat(ca.DM(xs), 1, H)
        x0 = ca.MX.sym("x0", nx)
        par = ca.MX.sym("par", 3 + H)  # u_prev, d, output_max, reference[H]
        u_prev, d, ymax, ref = par[0], par[1], par[2], par[3:]
        sc = self.output_scale
        starts = ca.horzcat(x0, X[:, :H - 1])
        nxt = self._step_pred.map(H)(starts, U.T)
        y = X[nx - 2, :].T + d
        prev = ca.vertcat(u_prev, U[:H - 1])
        cost = ca.sumsqr((y - ref) / sc) + self.w_move * ca.sumsqr((U - prev) / 1e3) + \
            self.w_slack * (ca.sum1(S) + ca.sumsqr(S))
        g = ca.vertcat(ca.vec((nxt - X) / ca.repmat(ca.DM(xs), 1, H)), (U - prev) / 1e3, (y - ymax) / sc - S)
        nlp = {"x": ca.vertcat(Uk, S, ca.vec(Xs)), "p": ca.vertcat(x0, par), "f": cost, "g": g}
        if self.solver == "sqpmethod":
            opts = {"qpsol": "qrqp", "print_header": False, "print_iteration": False, "print_time": False,
                    "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
                    "max_iter": 15, "tol_pr": 1e-6, "tol_du": 1e-4, "min_step_size": 1e-12, "error_on_fail": False,
                    "hessian_approximation": "exact", "convexify_strategy": "regularize", "expand": True}
        else:
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 100,
                    "ipopt.tol": 1e-6, "error_on_fail": False, "expand": True,
                    "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
                    "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6}
        self._solver = ca.nlpsol("usba_mpc", self.solver, nlp, opts)
        rate = np.array([self.rate * self.dt] + [self.rate * self.dt_pred] * (H - 1))
        self._lbg = np.concatenate([np.zeros(nx * H), -rate / 1e3, np.full(H, -np.inf)])
        self._ubg = np.concatenate([np.zeros(nx * H), rate / 1e3, np.zeros(H)])
        self._lbx = np.concatenate([np.zeros(H), np.zeros(H), np.full(nx * H, -np.inf)])
        self._ubx = np.concatenate([np.full(H, self.p_max / 1e3), np.full(H, np.inf), np.full(nx * H, np.inf)])

    def _x_scale(self) -> np.ndarray:
        k = self._pade[0].shape[0]
        scale = np.ones(self.nx)
        scale[:k + 1] = 1e3  # pressures in kPa
        scale[k + 1:] = self.output_scale
        scale[k + 2] = self.output_scale * max(self.model.omega, 1.0)
        return scale

    def _observer_gain(self, Ac: np.ndarray, Bg: np.ndarray, k: int) -> np.ndarray:
        """Steady-state Kalman gain of ``[x; d]`` at the control period, on the model linearised at the
        table's mid-range slope. The pressure states are known (the command is), the mode's
        velocity and the output disturbance take the model error."""
        from scipy.linalg import expm, solve_discrete_are

        m, nx = self.model, self.nx
        slope = float(np.median(np.diff(m.outputs) / np.diff(m.pressures)))
        A = Ac.copy()
        A[:, k] += Bg * slope
        Ad = expm(A * self.dt)
        Aa = np.eye(nx + 1)
        Aa[:nx, :nx] = Ad
        Ca = np.zeros((1, nx + 1))
        Ca[0, k + 1] = 1.0
        Ca[0, nx] = 1.0
        sc = self.output_scale
        q = np.full(nx + 1, 1e-12)
        q[k + 1] = (1e-3 * sc) ** 2
        q[k + 2] = (2e-2 * sc * m.omega) ** 2
        q[nx] = (self.disturbance_noise * sc) ** 2
        Rn = np.array([[(self.measurement_noise * sc) ** 2]])
        Pk = solve_discrete_are(Aa.T, Ca.T, np.diag(q), Rn)
        return (Pk @ Ca.T @ np.linalg.inv(Ca @ Pk @ Ca.T + Rn)).ravel()

    def reset(self, pressure: float, measured: float) -> None:
        """Start at rest at ``pressure`` [Pa] with the output ``measured``; one untimed solve there
        initialises the warm start (the controller runs at rest before a task begins)."""
        A, B, _, _ = self._pade
        k = A.shape[0]
        x = np.zeros(self.nx)
        if k:
            x[:k] = -np.linalg.solve(A, B[:, 0] * pressure)
        x[k] = pressure
        x[k + 1] = float(self._g(x))
        self.x_obs = x
        self.d = measured - x[k + 1]
        self.u_prev = pressure
        self._warm = None
        # one solve at rest (holding the measured output), untimed: the first 100 Hz solve is warm
        x_obs, d = self.x_obs.copy(), self.d
        self.control(measured, measured)
        self.solve_ms.clear()
        self.failures = 0
        self.x_obs, self.d, self.u_prev = x_obs, d, pressure

    def control(self, measured: float, reference: np.ndarray | float) -> float:
        """The pressure command [Pa] for the next ``dt`` given the measured output and the reference
        over the horizon (a scalar holds it)."""
        k = self._pade[0].shape[0]
        innovation = measured - self.x_obs[k + 1] - self.d
        self.x_obs = self.x_obs + self._gain[:-1] * innovation
        self.d = self.d + self._gain[-1] * innovation
        ref = np.broadcast_to(np.asarray(reference, dtype=float), (self.horizon,))
        ymax = np.inf if self.output_max is None else self.output_max
        par = np.concatenate([self.x_obs, [self.u_prev, self.d, min(ymax, 1e9)], ref])
        H, nx = self.horizon, self.nx
        if self._warm is None:
            traj, xx = [], self.x_obs
            for _ in range(H):
                xx = np.asarray(self._step_pred(xx, self.u_prev)).ravel()
                traj.append(xx)
            x0 = np.concatenate([np.full(H, self.u_prev / 1e3), np.zeros(H),
                                 (np.array(traj) / self._x_scale()).ravel()])
            lam = None
        else:
            xw, lam = self._warm  # shifted by one interval, the last repeated
            Xw = xw[2 * H:].reshape(H, nx)
            x0 = np.concatenate([xw[1:H], xw[H - 1:H], xw[H + 1:2 * H], xw[2 * H - 1:2 * H],
                                 np.concatenate([Xw[1:], Xw[-1:]]).ravel()])
        t0 = time.perf_counter()
        kw = dict(x0=x0, p=par, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        if lam is not None:
            kw["lam_g0"], kw["lam_x0"] = lam
        sol = self._solver(**kw)
        self.solve_ms.append(1e3 * (time.perf_counter() - t0))
        if not self._solver.stats()["success"]:
            self.failures += 1
        xs = np.asarray(sol["x"]).ravel()
        lam_x = np.asarray(sol["lam_x"]).ravel()
        lam_x = np.concatenate([lam_x[1:H], lam_x[H - 1:H], lam_x[H + 1:2 * H], lam_x[2 * H - 1:2 * H], lam_x[2 * H:]])
        self._warm = (xs, (np.asarray(sol["lam_g"]).ravel(), lam_x))
        u = float(np.clip(1e3 * xs[0], 0.0, self.p_max))
        self.x_obs = np.asarray(self._step_ctrl(self.x_obs, u)).ravel()
        self.u_prev = u
        return u

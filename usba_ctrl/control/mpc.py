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

Each solve is a small NLP over the pressure commands ``U`` (``horizon`` intervals: the first the
100 Hz control period, the rest ``dt_pred``): tracking cost plus a move penalty, ``0 ≤ U ≤ p_max``,
a rate limit ``|ΔU| ≤ rate·Δt``, and an output limit (the contact-force limit for fragile objects)
as a constraint softened by an L1+L2 slack so that the problem stays feasible, backed off by the
model's gain uncertainty (``limit_backoff``, :func:`map_gain_uncertainty`).

Default solver ``"rti"``: the pressure loop is linear and does not see the output, so the mid-
interval pressures are affine in ``U`` and the outputs are ``Yx x0 + Yu U + Yg g(Mx x0 + Mu U)``
(constant matrices). A Gauss–Newton SQP on these condensed commands solves at most
``sqp_iterations`` dense convex QPs (daqp), warm-started from the previous plan shifted by one
interval, within a time budget: about 1 ms a solve. ``"ipopt"`` (multiple shooting, the same
model on a uniform grid, warm-started primal and dual) and ``"sqpmethod"`` (qrqp) are kept for
comparison (docs/mpc.md has the measurements).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..dynamics.analysis import equilibrium
from ..dynamics.model import DynamicModel, build_model, dynamic_param_vector, state_from_shape
from ..errors import UsageError
from ..model.actuator import Actuator
from ..solvers.solve import solve_condition, solve_sweep

SOLVERS = ("rti", "ipopt", "sqpmethod")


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


def map_gain_uncertainty(act: Actuator, task, p_max: float, output_max: float, ei_rel: float = 0.2,
                         step: float = 1000.0) -> float:
    """The largest relative change of the static map's slope when ``EI`` is off by ``±ei_rel``,
    over the rows whose nominal output lies in ``(0, output_max]`` (the range the limit guards)."""
    from dataclasses import replace

    P, y = static_map(act, task, p_max, step)
    slope = np.diff(y) / np.diff(P)
    worst = 0.0
    for f in (1.0 - ei_rel, 1.0 + ei_rel):
        P2, y2 = static_map(replace(act, ei=act.ei * f), task, p_max, step)
        n = min(P.size, P2.size)
        s2 = np.diff(y2[:n]) / np.diff(P2[:n])
        rows = (y[1:n] > 0) & (y[:n - 1] > 0) & (y[1:n] <= output_max)
        if np.any(rows):
            worst = max(worst, float(np.max(np.abs(s2[rows] / slope[:n - 1][rows] - 1))))
    return worst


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
    w_move: float = 10.0
    w_slack: float = 1e4
    measurement_noise: float = 0.3
    disturbance_noise: float = 0.02
    """The output disturbance's random-walk step per control period, relative to ``output_scale``."""
    """The observer's measurement noise, relative to ``output_scale``: larger trusts the model longer."""
    solver: str = "rti"
    sqp_iterations: int = 3
    """The most Gauss–Newton iterations per solve of the ``"rti"`` solver (it stops earlier once the
    commands move by less than ``sqp_tol``)."""
    sqp_tol: float = 1.0
    """[Pa]: the ``"rti"`` solver stops when no command moves by more than this in an iteration."""
    qpsol: str = "daqp"
    time_budget_ms: float = 4.0
    """The ``"rti"`` solver starts another Gauss–Newton iteration only while less than this has
    elapsed in the solve: the last QP's commands are used (real-time iteration)."""
    limit_backoff: float = 0.0
    """``δ``: the output limit holds for the predicted output plus ``δ`` times its predicted change from
    the measurement, ``y_k + δ (y_k − y_meas) ≤ y_max`` (``"rti"``): the relative uncertainty of the
    model's gain, e.g. :func:`map_gain_uncertainty`. At rest it costs nothing."""
    first_interval_dt: bool = True
    """The ``"rti"`` solver's first prediction interval is the control period ``dt`` (as the first
    command is applied), the others ``dt_pred``."""
    solve_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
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

        def discrete(h: float) -> tuple[ca.Function, tuple[np.ndarray, ...]]:
            """The step over ``h`` and its matrices ``(Ad, Bu, Bg, c, e)`` (``P_mid = c·x + e·u``)."""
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
            return ca.Function("usba_red_step", [x, u], [xn]), (Ad, Bud, Bgd, Eh[k, :nx], Eh[k, nx])

        self._step_ctrl, self._matrices_ctrl = discrete(self.dt)
        self._gain = self._observer_gain(Ac, Bg, k)
        self._step_pred, self._matrices_pred = discrete(self.dt_pred)
        self._slopes = np.diff(m.outputs) / np.diff(m.pressures)
        self._width = width
        if self.solver == "rti":
            self._build_condensed()
        else:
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

    def _table(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``g(P)`` of :func:`smooth_table` and its derivative, in numpy (vectorised over ``P``)."""
        m, w = self.model, self._width
        sl = self._slopes
        z = (P[:, None] - m.pressures[None, 1:sl.size]) / w
        ds = np.diff(sl)
        g = m.outputs[0] + sl[0] * (P - m.pressures[0]) + (np.logaddexp(0.0, z) * w) @ ds
        dg = sl[0] + (0.5 * (1.0 + np.tanh(0.5 * z))) @ ds  # the logistic function, overflow-free
        return g, dg

    def _build_condensed(self) -> None:
        """The prediction condensed onto the commands: ``P_mid = Mx x0 + Mu U`` (the pressure loop is
        linear and independent of the output) and ``y = Yx x0 + Yu U + Yg g(P_mid)``, ``y_k`` the
        output at the end of interval ``k``. Everything the solve needs but ``g`` is a constant matrix."""
        H, nx = self.horizon, self.nx
        k = self._pade[0].shape[0]
        # x_{j+1} = Ad x_j + Bu u_j + Bg g_j, P_mid_j = c x_j + e u_j; lift both over the horizon
        Xx, Xu, Xg = np.eye(nx), np.zeros((nx, H)), np.zeros((nx, H))
        Mx, Mu = np.zeros((H, nx)), np.zeros((H, H))
        Yx, Yu, Yg = np.zeros((H, nx)), np.zeros((H, H)), np.zeros((H, H))
        for j in range(H):
            # the first interval is the control period (the command is held that long), then dt_pred
            Ad, Bu, Bg, c, e = self._matrices_ctrl if (j == 0 and self.first_interval_dt) else self._matrices_pred
            Mx[j], Mu[j] = c @ Xx, c @ Xu
            Mu[j, j] += e
            assert np.allclose(c @ Xg, 0.0)  # the pressure does not see the output
            Xx, Xu, Xg = Ad @ Xx, Ad @ Xu, Ad @ Xg
            Xu[:, j] += Bu
            Xg[:, j] += Bg
            Yx[j], Yu[j], Yg[j] = Xx[k + 1], Xu[k + 1], Xg[k + 1]
        self._cond = (Mx, Mu, Yx, Yu, Yg)
        D = np.eye(H) - np.eye(H, k=-1)  # U_j − U_{j−1}, U_{−1} = u_prev
        self._D = D
        rate = np.array([self.rate * self.dt] + [self.rate * self.dt_pred] * (H - 1))
        self._rate_kpa = rate / 1e3
        nz = 2 * H  # [U (kPa), S]
        self._qp = ca.conic("usba_mpc_qp", self.qpsol, {"h": ca.Sparsity.dense(nz, nz),
                                                        "a": ca.Sparsity.dense(2 * H, nz)},
                            {"error_on_fail": False} | ({"printLevel": "none", "sparse": False}
                                                        if self.qpsol == "qpoases" else {}))

    def _solve_rti(self, x0: np.ndarray, ref: np.ndarray, ymax: float, U: np.ndarray,
                   measured: float = 0.0) -> np.ndarray:
        """Gauss–Newton SQP on the condensed problem from the commands ``U`` [Pa]: at most
        :attr:`sqp_iterations` convex QPs, each the cost and the output limit with ``g``
        linearised at the current commands (the Hessian ``2 JᵀJ + …`` is positive definite)."""
        Mx, Mu, Yx, Yu, Yg = self._cond
        H, sc, D = self.horizon, self.output_scale, self._D
        b = np.zeros(H)
        b[0] = self.u_prev / 1e3
        lbx = np.concatenate([np.zeros(H), np.zeros(H)])
        ubx = np.concatenate([np.full(H, self.p_max / 1e3), np.full(H, np.inf)])
        hs = np.zeros((2 * H, 2 * H))
        hs[H:, H:] = 2 * self.w_slack * np.eye(H)
        hs[:H, :H] = 2 * self.w_move * D.T @ D
        gs = np.concatenate([-2 * self.w_move * D.T @ b, np.full(H, self.w_slack)])
        A = np.zeros((2 * H, 2 * H))
        A[:H, :H] = D
        A[H:, H:] = -np.eye(H)
        lba = np.concatenate([b - self._rate_kpa, np.full(H, -np.inf)])
        uba = np.concatenate([b + self._rate_kpa, np.zeros(H)])
        free = Yx @ x0 + self.d
        pm0 = Mx @ x0
        self.iterations.append(0)
        lam = None
        t0 = time.perf_counter()
        for _ in range(max(1, self.sqp_iterations)):
            if lam is not None and 1e3 * (time.perf_counter() - t0) > self.time_budget_ms:
                break  # out of time: the commands of the last QP
            G, dG = self._table(pm0 + Mu @ U)
            y = free + Yu @ U + Yg @ G
            J = (Yu + (Yg * dG[None, :]) @ Mu) * (1e3 / sc)  # ∂((y)/s)/∂U[kPa]
            a = (y - ref) / sc - J @ (U / 1e3)  # residual ≈ J Uk + a
            h = hs.copy()
            h[:H, :H] += 2 * J.T @ J
            g = gs.copy()
            g[:H] += 2 * J.T @ a
            # the limit backed off by the uncertainty of the predicted change:
            # y_k + δ·(y_k − y_meas) ≤ y_max (δ = limit_backoff; no back-off at rest)
            bo = 1.0 + self.limit_backoff
            A[H:, :H] = bo * J
            uba[H:] = (ymax + self.limit_backoff * measured) / sc - bo * (a + ref / sc)
            kw = dict(h=h, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=np.concatenate([U / 1e3, np.zeros(H)]))
            if lam is not None:
                kw["lam_a0"], kw["lam_x0"] = lam
            sol = self._qp(**kw)
            self.iterations[-1] += 1
            if not self._qp.stats()["success"]:
                self.failures += 1
                break
            U_new = 1e3 * np.asarray(sol["x"]).ravel()[:H]
            lam = (sol["lam_a"], sol["lam_x"])
            step = np.max(np.abs(U_new - U))
            U = np.clip(U_new, 0.0, self.p_max)
            if step < self.sqp_tol:
                break
        return U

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
        self.iterations.clear()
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
        if self.solver == "rti":
            t0 = time.perf_counter()
            U = np.full(H, self.u_prev) if self._warm is None else np.concatenate([self._warm[1:], self._warm[-1:]])
            self._x_plan = self.x_obs.copy()  # the state the plan starts from
            U = self._solve_rti(self.x_obs, np.asarray(ref, dtype=float), min(ymax, 1e9), U, measured)
            self._warm = U
            u = float(U[0])
            self.solve_ms.append(1e3 * (time.perf_counter() - t0))
            self.x_obs = np.asarray(self._step_ctrl(self.x_obs, u)).ravel()
            self.u_prev = u
            return u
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
        stats = self._solver.stats()
        self.iterations.append(int(stats.get("iter_count", 0)))
        if not stats["success"]:
            self.failures += 1
        xs = np.asarray(sol["x"]).ravel()
        lam_x = np.asarray(sol["lam_x"]).ravel()
        lam_x = np.concatenate([lam_x[1:H], lam_x[H - 1:H], lam_x[H + 1:2 * H], lam_x[2 * H - 1:2 * H], lam_x[2 * H:]])
        self._warm = (xs, (np.asarray(sol["lam_g"]).ravel(), lam_x))
        u = float(np.clip(1e3 * xs[0], 0.0, self.p_max))
        self.x_obs = np.asarray(self._step_ctrl(self.x_obs, u)).ravel()
        self.u_prev = u
        return u

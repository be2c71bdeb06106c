"""Nonlinear model predictive control of the actuator in CasADi (docs/mpc.md).

The controller predicts with the reduced model of :mod:`usba_ctrl.control.reduced`: the pressure
loop exactly as the plant has it (Padé delay, first-order lag ``τ``), the task's static map
``y = g(P)`` (smoothed table) and one mechanical mode ``ÿ = ω²(g(P) − y) − 2ζω ẏ``. The linear part
is discretised exactly (matrix exponential), ``g`` held over an interval at its mid-interval
pressure. Offset-free: a steady-state Kalman filter estimates the reduced state and a constant
output disturbance ``d`` from the measured output, so a wrong model (the plant's EI, drag) leaves no
steady-state error.

Each solve is a small NLP over the pressure commands ``U`` (``horizon`` intervals: the first the
100 Hz control period, the rest ``dt_pred``): tracking cost plus a move penalty, ``0 ≤ U ≤ p_max``,
a rate limit ``|ΔU| ≤ rate·Δt``, and an output limit (the contact-force limit for fragile objects,
or "do not pass the target") as a constraint softened by one L1+L2 slack (the largest violation)
so that the problem stays feasible, backed off by the static map's slope uncertainty
(``limit_backoff``, :func:`usba_ctrl.control.reduced.map_gain_uncertainty`).

Default solver ``"rti"``: the pressure loop is linear and does not see the output, so the mid-
interval pressures are affine in ``U`` and the outputs are ``Yx x0 + Yg g(Mx x0 + Mu U)``
(constant matrices). A Gauss–Newton SQP on these condensed commands solves at most
``sqp_iterations`` dense convex QPs (daqp, at most ``qp_iterations`` active-set iterations each),
warm-started from the previous plan shifted by one interval; the time budget is checked before
every QP, from the start of the control step. ``"ipopt"`` (multiple shooting, the same model on a
uniform grid, warm-started primal and dual) and ``"sqpmethod"`` (qrqp) are kept for comparison
(docs/mpc.md has the measurements); they have no limit back-off.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..dynamics.model import pade_state_space
from ..errors import UsageError
from .reduced import ReducedModel, rising_branch, smooth_table

SOLVERS = ("rti", "ipopt", "sqpmethod")


@dataclass
class MPC:
    """A nonlinear MPC on a :class:`ReducedModel`; call :meth:`control` every ``dt`` [s].

    ``rate`` is the pressure-rate limit [Pa/s], ``output_max`` the output limit (e.g. the contact
    force [N], or ``None``), ``w_move`` the move penalty per (kPa)² relative to the output error
    per ``output_scale``², ``solver`` one of :data:`SOLVERS`. ``step_ms`` records the time of every
    :meth:`control` call (observer, reference preview, QPs, prediction), ``iterations`` its QPs,
    ``failures`` the QPs that failed (an iteration cap counts), ``fallbacks`` the steps that had no
    QP solution and applied the previous plan.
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
    """The observer's measurement noise, relative to ``output_scale``: larger trusts the model longer."""
    disturbance_noise: float = 0.02
    """The output disturbance's random-walk step per control period, relative to ``output_scale``."""
    solver: str = "rti"
    sqp_iterations: int = 3
    """The most Gauss–Newton iterations per solve of the ``"rti"`` solver (it stops earlier once the
    commands move by less than ``sqp_tol``)."""
    sqp_tol: float = 1.0
    """[Pa]: the ``"rti"`` solver stops when no command moves by more than this in an iteration."""
    qpsol: str = "daqp"
    qp_iterations: int = 25
    """The cap on each QP's active-set iterations (daqp's ``iter_limit``); a QP that reaches it fails.
    The example's QPs need at most 12 (docs/mpc.md#timing)."""
    time_budget_ms: float = 4.0
    """A QP starts only while less than this has elapsed since the control step began (checked before
    every QP, the first included): else the last QP's commands, or the previous plan, are applied."""
    limit_backoff: float = 0.0
    """``δ`` [output unit/Pa]: the output limit holds for the predicted output plus the mode's response
    to a static-map error ``δ·(P − P_now)`` (``"rti"``), ``y_k + δ·[Yg (P_mid − P_now)]_k ≤ y_max``:
    a slope uncertainty, e.g. :func:`usba_ctrl.control.reduced.map_gain_uncertainty`. At rest it
    costs nothing; a falling pressure relaxes it (safe on a rising map whose slope exceeds ``δ``)."""
    first_interval_dt: bool = True
    """The ``"rti"`` solver's first prediction interval is the control period ``dt`` (as the first
    command is applied), the others ``dt_pred``."""
    step_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    failures: int = 0
    fallbacks: int = 0

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise UsageError(f"unknown MPC solver {self.solver!r} (choose from {', '.join(SOLVERS)})")
        if self.solver != "rti" and self.limit_backoff:
            raise UsageError(f"the {self.solver!r} solver has no limit back-off (use solver='rti')")
        m = self.model
        A, B, C, D = pade_state_space(m.delay, m.pade_order)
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

    @property
    def preview_offsets(self) -> np.ndarray:
        """[s] from now: the end of each prediction interval, where the reference is previewed."""
        first = self.dt if (self.solver == "rti" and self.first_interval_dt) else self.dt_pred
        return first + self.dt_pred * np.arange(self.horizon)

    def _build_nlp(self) -> None:
        """Multiple shooting: variables ``[U (H), S, X (nx × H)]``, the interval map called H times."""
        H, nx = self.horizon, self.nx
        Uk = ca.MX.sym("U", H)  # kPa
        S = ca.MX.sym("S")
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
            self.w_slack * (S + S ** 2)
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
        self._lbx = np.concatenate([np.zeros(H), [0.0], np.full(nx * H, -np.inf)])
        self._ubx = np.concatenate([np.full(H, self.p_max / 1e3), [np.inf], np.full(nx * H, np.inf)])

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
        linear and independent of the output) and ``y = Yx x0 + Yg g(P_mid)``, ``y_k`` the output at
        the end of interval ``k`` (the commands reach the output only through ``g``). Everything the
        solve needs but ``g`` is a constant matrix."""
        H, nx = self.horizon, self.nx
        k = self._pade[0].shape[0]
        # x_{j+1} = Ad x_j + Bu u_j + Bg g_j, P_mid_j = c x_j + e u_j; lift both over the horizon
        Xx, Xu, Xg = np.eye(nx), np.zeros((nx, H)), np.zeros((nx, H))
        Mx, Mu = np.zeros((H, nx)), np.zeros((H, H))
        Yx, Yg = np.zeros((H, nx)), np.zeros((H, H))
        for j in range(H):
            # the first interval is the control period (the command is held that long), then dt_pred
            Ad, Bu, Bg, c, e = self._matrices_ctrl if (j == 0 and self.first_interval_dt) else self._matrices_pred
            Mx[j], Mu[j] = c @ Xx, c @ Xu
            Mu[j, j] += e
            Xx, Xu, Xg = Ad @ Xx, Ad @ Xu, Ad @ Xg
            Xu[:, j] += Bu
            Xg[:, j] += Bg
            Yx[j], Yg[j] = Xx[k + 1], Xg[k + 1]  # (Xu[k + 1] = 0: the mode sees u only through g)
        self._cond = (Mx, Mu, Yx, Yg)
        D = np.eye(H) - np.eye(H, k=-1)  # U_j − U_{j−1}, U_{−1} = u_prev
        self._D = D
        rate = np.array([self.rate * self.dt] + [self.rate * self.dt_pred] * (H - 1))
        self._rate_kpa = rate / 1e3
        nz = H + 1  # [U (kPa), S]: one slack, the largest violation of the limit
        opts = {"error_on_fail": False}
        if self.qpsol == "daqp":
            opts["daqp"] = {"iter_limit": int(self.qp_iterations)}
        elif self.qpsol == "qpoases":
            opts |= {"printLevel": "none", "sparse": False}
        self._qp = ca.conic("usba_mpc_qp", self.qpsol, {"h": ca.Sparsity.dense(nz, nz),
                                                        "a": ca.Sparsity.dense(2 * H, nz)}, opts)

    def _solve_rti(self, x0: np.ndarray, ref: np.ndarray, ymax: float, U: np.ndarray, t0: float) -> np.ndarray | None:
        """Gauss–Newton SQP on the condensed problem from the commands ``U`` [Pa]: at most
        :attr:`sqp_iterations` convex QPs, each the cost and the output limit with ``g`` linearised at
        the current commands (the Hessian ``2 JᵀJ + …`` is positive definite), each started only
        within the budget from ``t0``. ``None`` when no QP was solved."""
        Mx, Mu, Yx, Yg = self._cond
        H, sc, D = self.horizon, self.output_scale, self._D
        k = self._pade[0].shape[0]
        b = np.zeros(H)
        b[0] = self.u_prev / 1e3
        lbx = np.zeros(H + 1)
        ubx = np.concatenate([np.full(H, self.p_max / 1e3), [np.inf]])
        hs = np.zeros((H + 1, H + 1))
        hs[H, H] = 2 * self.w_slack
        hs[:H, :H] = 2 * self.w_move * D.T @ D
        gs = np.concatenate([-2 * self.w_move * D.T @ b, [self.w_slack]])
        A = np.zeros((2 * H, H + 1))
        A[:H, :H] = D
        A[H:, H] = -1.0
        lba = np.concatenate([b - self._rate_kpa, np.full(H, -np.inf)])
        uba = np.concatenate([b + self._rate_kpa, np.zeros(H)])
        free = Yx @ x0 + self.d
        pm0 = Mx @ x0
        # the back-off: the mode's response to a map error δ·(P_mid − P_now), affine in U
        bo_u = self.limit_backoff * (Yg @ Mu) * (1e3 / sc)
        bo_0 = self.limit_backoff * (Yg @ (pm0 - x0[k])) / sc
        self.iterations.append(0)
        lam, solved = None, None
        for _ in range(max(1, self.sqp_iterations)):
            if 1e3 * (time.perf_counter() - t0) > self.time_budget_ms:
                break  # out of time: the commands of the last QP (or none)
            G, dG = self._table(pm0 + Mu @ U)
            y = free + Yg @ G
            J = ((Yg * dG[None, :]) @ Mu) * (1e3 / sc)  # ∂(y/s)/∂U[kPa]
            a = (y - ref) / sc - J @ (U / 1e3)  # residual ≈ J Uk + a
            h = hs.copy()
            h[:H, :H] += 2 * J.T @ J
            g = gs.copy()
            g[:H] += 2 * J.T @ a
            A[H:, :H] = J + bo_u
            uba[H:] = ymax / sc - (a + ref / sc) - bo_0
            kw = dict(h=h, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=np.concatenate([U / 1e3, [0.0]]))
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
            U = solved = np.clip(U_new, 0.0, self.p_max)
            if step < self.sqp_tol:
                break
        return solved

    def _x_scale(self) -> np.ndarray:
        k = self._pade[0].shape[0]
        scale = np.ones(self.nx)
        scale[:k + 1] = 1e3  # pressures in kPa
        scale[k + 1:] = self.output_scale
        scale[k + 2] = self.output_scale * max(self.model.omega, 1.0)
        return scale

    def _observer_gain(self, Ac: np.ndarray, Bg: np.ndarray, k: int) -> np.ndarray:
        """Steady-state Kalman gain of ``[x; d]`` at the control period, on the model linearised at the
        median slope of the map's rising branch. The pressure states are known (the command is), the
        mode's velocity and the output disturbance take the model error."""
        from scipy.linalg import expm, solve_discrete_are

        m, nx = self.model, self.nx
        end = rising_branch(m.outputs)
        slope = float(np.median(np.diff(m.outputs[:end]) / np.diff(m.pressures[:end])))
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
        """Start at rest at ``pressure`` [Pa] with the output ``measured``; one untimed step there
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
        # one step at rest (holding the measured output), untimed: the first 100 Hz step is warm
        x_obs, d = self.x_obs.copy(), self.d
        self.control(measured, measured)
        self.step_ms.clear()
        self.iterations.clear()
        self.failures = self.fallbacks = 0
        self.x_obs, self.d, self.u_prev = x_obs, d, pressure

    def control(self, measured: float, reference, t: float = 0.0) -> float:
        """The pressure command [Pa] for the next ``dt`` given the measured output.

        ``reference`` is a callable of the time [s] (previewed at ``t +`` :attr:`preview_offsets`, inside
        the timed step), an array over the horizon, or a scalar held. The step's wall time is appended
        to :attr:`step_ms`.
        """
        t0 = time.perf_counter()
        k = self._pade[0].shape[0]
        innovation = measured - self.x_obs[k + 1] - self.d
        self.x_obs = self.x_obs + self._gain[:-1] * innovation
        self.d = self.d + self._gain[-1] * innovation
        if callable(reference):
            ref = np.array([reference(t + s) for s in self.preview_offsets])
        else:
            ref = np.array(np.broadcast_to(np.asarray(reference, dtype=float), (self.horizon,)))
        ymax = 1e9 if self.output_max is None else min(self.output_max, 1e9)
        H = self.horizon
        if self.solver == "rti":
            U = np.full(H, self.u_prev) if self._warm is None else np.concatenate([self._warm[1:], self._warm[-1:]])
            self._x_plan = self.x_obs.copy()  # the state the plan starts from
            solved = self._solve_rti(self.x_obs, ref, ymax, U, t0)
            if solved is None:  # no QP in time or none solved: the previous plan, within the limits
                self.fallbacks += 1
                step = self.rate * self.dt
                U = U.copy()
                U[0] = min(max(U[0], self.u_prev - step, 0.0), self.u_prev + step, self.p_max)
            else:
                U = solved
            self._warm = U
            u = float(U[0])
        else:
            u = self._control_nlp(ref, ymax)
        self.x_obs = np.asarray(self._step_ctrl(self.x_obs, u)).ravel()
        self.u_prev = u
        self.step_ms.append(1e3 * (time.perf_counter() - t0))
        return u

    def _control_nlp(self, ref: np.ndarray, ymax: float) -> float:
        """One solve of the multiple-shooting NLP (``"ipopt"``, ``"sqpmethod"``), warm-started."""
        H, nx = self.horizon, self.nx
        par = np.concatenate([self.x_obs, [self.u_prev, self.d, ymax], ref])
        if self._warm is None:
            traj, xx = [], self.x_obs
            for _ in range(H):
                xx = np.asarray(self._step_pred(xx, self.u_prev)).ravel()
                traj.append(xx)
            x0 = np.concatenate([np.full(H, self.u_prev / 1e3), [0.0], (np.array(traj) / self._x_scale()).ravel()])
            lam = None
        else:
            xw, lam = self._warm  # shifted by one interval, the last repeated
            Xw = xw[H + 1:].reshape(H, nx)
            x0 = np.concatenate([xw[1:H], xw[H - 1:H], xw[H:H + 1], np.concatenate([Xw[1:], Xw[-1:]]).ravel()])
        kw = dict(x0=x0, p=par, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        if lam is not None:
            kw["lam_g0"], kw["lam_x0"] = lam
        sol = self._solver(**kw)
        stats = self._solver.stats()
        self.iterations.append(int(stats.get("iter_count", 0)))
        if not stats["success"]:
            self.failures += 1
        xs = np.asarray(sol["x"]).ravel()
        lam_x = np.asarray(sol["lam_x"]).ravel()
        lam_x = np.concatenate([lam_x[1:H], lam_x[H - 1:H], lam_x[H:]])
        self._warm = (xs, (np.asarray(sol["lam_g"]).ravel(), lam_x))
        return float(np.clip(1e3 * xs[0], 0.0, self.p_max))

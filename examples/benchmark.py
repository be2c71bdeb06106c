"""Benchmark: usba-ctrl's solvers against the paper's PSO and scipy shooting, in one run.

Usage: ``python examples/benchmark.py [--json] [--repeats N] [--no-demo]``;
``python examples/benchmark.py --table RESULT.json`` prints the README's table of a ``--json`` result.

Problems (the paper's): end-free states with 50 g and 100 g hanging, and contact states at
Δy = 40 and 80 mm, at several pressures. Every time is a median over repeats; speed-ups are
ratios of times measured in this same run, so a noisy machine affects both sides alike.

* ``forward_warm_us``: one warm-started elliptic solve (one compiled CasADi call from Python,
  ``elliptic.warm_call`` on the start's shape family as ``elliptic.warm_solve`` tries first,
  started from the state 0.1 kPa below).
* ``forward_cold_ms``: a cold solve of the tip state, the PSO start (space-filling swarm, loose
  tolerance, coarse quadrature) refined by one compiled Newton solve (``paper_solver.cold_root``);
  ``forward_cold_ipopt_ms``: the same start refined by IPOPT (the paper's path, ``refine="ipopt"``);
  ``cold_wrong_root``: problems where the cold path lands off the loading path's state.
* ``forward_error_mm``: worst tip error of those answers against a high-accuracy solution
  (scipy DOP853 shooting at rtol 1e-13).
* ``pso_only_ms``, ``pso_only_error_mm``: the paper's PSO alone with its stopping rule (fitness
  < 1e-4 free / 1e-3 contact, at most 10 000 / 1 000 iterations), vectorised (one CasADi map
  call per swarm update), 30 particles, on the same quadrature as the cold start's swarm
  (``paper_solver.START_NODES`` nodes), so that the speed-up measures the method, not the
  quadrature. ``pso_only_per_problem_ms`` (and ``forward_cold_per_problem_ms``,
  ``shooting_per_problem_ms``) give the time of each problem, in the order of ``problems``.
* ``shooting_ms``: scipy ``solve_ivp`` (DOP853, rtol 1e-10) inside ``scipy.optimize.fsolve``
  from the straight rod, the way a Python user would write it (one integration per residual
  evaluation).
* ``pso_only_wrong_root``, ``shooting_wrong_root``: how many of the problems each baseline
  answered with a state more than ``WRONG_ROOT_MM`` from the reference tip (another
  equilibrium, or none); their times count all the same.
* ``inverse_force_ms``: the pressure for a grip force (``usba_ctrl.solvers.inverse.inverse_force``) on a
  plane whose pressure sweep is cached; ``inverse_new_plane_ms`` on a plane seen for the first time.
* ``api_solve_free_ms``, ``api_solve_contact_ms``, ``api_sweep_100_ms``: the public ``solve()`` on
  new loads or a new plane, and ``solve_sweep`` over 100 pressures (see :func:`bench_api`);
  ``api_first_solve_s``: import and first ``solve()`` in a new process; ``compile_s``: building
  every compiled function into an empty cache.
* ``grasp_inverse_ms``: the demo's grasp inverse (``usba_ctrl.grasp.grasp_pressure``: 3 fingers on a
  100 mm radius, ``sphere:75``, 2 N × 1.5), pull tests included; ``grasp_forward_ms`` one
  frictionless grasp at 10 kPa; ``grasp_friction_ms``: one grasp
  with friction (μ = 0.3 at 12 kPa).
* ``identify_s``: the full fit (EI, EA) of the 70-row log of ``discover_s``.
* ``jit_vs_vm_rel``: the problems solved with and without compilation (see :func:`bench_jit_vs_vm`).
* ``dynamics_realtime_factor``: 10 s of motion of the dynamic model (``usba_ctrl.dynamics``)
  divided by the wall time it takes (``examples/mpc_grip.py``'s measure).
* ``demo_s``: ``usba-ctrl demo`` as a whole process (``--no-demo`` leaves it out).
* ``batch_solves_per_s``: a 100 × 101 grid of free states (8–14 kPa, 0.3–1 N) by
  ``usba_ctrl.solvers.batch.solve_free_grid``, timed whole (see :func:`bench_batch`).
* ``discover_s``: the discrepancy workflow on a 70-row synthetic paper-like log.
* ``discover_two_effects_s``: the same on a paper-like log with two hidden effects (self-weight
  and a compliant clamp, typical sizes), forward selection and backward check included;
  ``discover_three_effects_s`` on a 150-row log (0.43 kPa steps) with self-weight, a compliant clamp
  and a pressure threshold hidden at their typical sizes, default options (issue 24: ≤ 20 s).
* ``cli_help_s``, ``cli_solve_s``: whole processes, ``usba-ctrl --help`` and ``usba-ctrl solve
  --pressure-kpa 10`` (interpreter start-up, imports, building the CasADi functions, the solve),
  medians of ``CLI_RUNS`` runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
import warnings

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.elliptic import elliptic_params, family_of, warm_call, warm_solve
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers.paper_solver import START_NODES, cold_root, pso_start
from usba_ctrl.solvers.solve import solve_condition

WRONG_ROOT_MM = 1.0  # the paper's camera accuracy: an answer farther away is another state
CLI_RUNS = 5
W50, W100 = 0.05 * 9.81, 0.1 * 9.81
PROBLEMS = [Condition(p * 1e3, W50) for p in (4, 8, 12)] + [Condition(p * 1e3, W100) for p in (4, 8, 12)] + [
    Condition(p * 1e3, 0.0, contact_dy=dy) for p, dy in ((8, 0.04), (12, 0.04), (10, 0.08), (14, 0.08))
]


def _timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def shooting(cond: Condition, rtol: float, guess=None) -> dict[str, float]:
    """scipy shooting: DOP853 inside fsolve on the base moment (and the contact force)."""
    fx, fy = cond.tip_force
    fp = cond.pressure * ACT.a_in
    mp = fp * ACT.e0

    def tip(v):
        mu0, R = v[0], (v[1] if len(v) > 1 else 0.0)

        def rhs(S, st):
            th, x, y, mu, s = st
            c, sn = math.cos(th), math.sin(th)
            stretch = 1 + (fp + fx * c + (fy - R) * sn) / ACT.ea
            return [stretch * (mp + mu) / ACT.ei, stretch * c, stretch * sn, -stretch * (c * (fy - R) - sn * fx), stretch]

        return solve_ivp(rhs, (0, ACT.l0), [0, 0, 0, mu0, 0], method="DOP853", rtol=rtol, atol=rtol * 1e-3).y[:, -1]

    if cond.contact_dy is None:
        v0 = [0.0] if guess is None else guess
        v = fsolve(lambda v: [tip(v)[3]], v0, xtol=1e-12)
    else:
        v0 = [0.0, mp / ACT.l0] if guess is None else guess

        def residual(v):
            st = tip(v)  # one integration per evaluation
            return [st[3], st[2] - cond.contact_dy]

        v = fsolve(residual, v0, xtol=1e-12)
    st = tip(v)
    return {"x": st[1], "y": st[2], "theta": st[0], "mu0": v[0], "R": v[1] if len(v) > 1 else None}


def reference(cond: Condition) -> dict[str, float]:
    """High-accuracy tip: shooting at rtol 1e-13 started from the loading-path solution."""
    eq = solve_condition(ACT, cond)
    guess = [eq.unknowns[0]] + ([eq.force] if eq.in_contact else [])
    return shooting(cond, 1e-13, guess)


def _tip_error_mm(x: float, y: float, ref: dict[str, float]) -> float:
    return math.hypot(x - ref["x"], y - ref["y"]) * 1e3


def bench_forward(repeats: int) -> dict[str, float]:
    warm_t, cold_t, pso_t, shoot_t, cold_ipopt_t = [], [], [], [], []
    err, pso_err, pso_wrong, shoot_fail, cold_wrong = 0.0, 0.0, 0, 0, 0
    pso_errs, shoot_errs = [], []
    for cond in PROBLEMS:
        ref = reference(cond)
        before = solve_condition(ACT, Condition(cond.pressure - 100.0, cond.load, cond.load_dir, cond.contact_dy), method="elliptic")
        branch = 1 if before.theta[1] - before.theta[0] >= 0 else -1
        p = elliptic_params(ACT, cond)
        contact, pure = cond.contact_dy is not None, cond.contact_dy is not None and cond.load == 0
        u0 = np.array(before.unknowns, float)
        fn = warm_call(contact, branch, pure, family_of(u0, p, contact, pure))  # as warm_solve tries first
        fn(u0, p)
        t, (u, out) = _timed(lambda: fn(u0, p), max(200, 20 * repeats))
        warm_t.append(t)
        sol = warm_solve(ACT, cond, u0, branch)
        if sol is None:
            raise RuntimeError(f"warm solve failed on {cond}")
        err = max(err, _tip_error_mm(sol.out[2], sol.out[3], ref))

        t, (sol, _, _, _) = _timed(lambda: cold_root(ACT, cond), repeats)
        cold_t.append(t)
        err = max(err, _tip_error_mm(sol.out[2], sol.out[3], ref))
        path = solve_condition(ACT, cond)  # the loading path's state: the cold path must find it
        cold_wrong += math.hypot(sol.out[2] - path.tip_x, sol.out[3] - path.tip_y) * 1e3 > WRONG_ROOT_MM

        t, (sol_ip, _, _, _) = _timed(lambda: cold_root(ACT, cond, refine="ipopt"), repeats)
        cold_ipopt_t.append(t)
        err = max(err, _tip_error_mm(sol_ip.out[2], sol_ip.out[3], ref))

        t, (res, br) = _timed(lambda: pso_start(ACT, cond, nodes=START_NODES), repeats)
        pso_t.append(t)
        from usba_ctrl.model.elliptic import elliptic_function

        out = np.asarray(elliptic_function(cond.contact_dy is not None, br, cond.contact_dy is not None and cond.load == 0)(res.x, p)[2]).ravel()
        e = _tip_error_mm(out[2], out[3], ref)
        pso_errs.append(e)
        pso_err = max(pso_err, e)
        pso_wrong += e > WRONG_ROOT_MM

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t, sh = _timed(lambda: shooting(cond, 1e-10), max(1, repeats // 2))
        shoot_t.append(t)
        e = _tip_error_mm(sh["x"], sh["y"], ref)
        shoot_errs.append(e)
        shoot_fail += e > WRONG_ROOT_MM
    cold = statistics.median(cold_t)
    cold_ipopt = statistics.median(cold_ipopt_t)
    pso = statistics.median(pso_t)
    shoot = statistics.median(shoot_t)
    return {
        "forward_warm_us": statistics.median(warm_t) * 1e6,
        "forward_cold_ms": cold * 1e3,
        "forward_cold_ipopt_ms": cold_ipopt * 1e3,
        "cold_wrong_root": cold_wrong,
        "forward_error_mm": err,
        "pso_only_ms": pso * 1e3,
        "pso_only_error_mm": pso_err,
        "pso_only_wrong_root": pso_wrong,
        "speedup_vs_pso": pso / cold,
        "speedup_vs_pso_ipopt": pso / cold_ipopt,
        "shooting_ms": shoot * 1e3,
        "shooting_wrong_root": shoot_fail,
        "speedup_vs_shooting": shoot / cold,
        "problems": [_label(c) for c in PROBLEMS],
        "forward_cold_per_problem_ms": [t * 1e3 for t in cold_t],
        "pso_only_per_problem_ms": [t * 1e3 for t in pso_t],
        "shooting_per_problem_ms": [t * 1e3 for t in shoot_t],
        "_pso_only_error_per_problem_mm": pso_errs,
        "_shooting_error_per_problem_mm": shoot_errs,
        "_pso_only_nodes": START_NODES,
    }


def _label(cond: Condition) -> str:
    where = f"contact {cond.contact_dy * 1e3:g} mm" if cond.contact_dy is not None else f"free {cond.load:.4g} N"
    return f"{cond.pressure / 1e3:g} kPa, {where}"


def _cli() -> list[str]:
    """The console script of this interpreter's environment (else ``python -m usba_ctrl.cli``)."""
    exe = os.path.join(os.path.dirname(sys.executable), "usba-ctrl")
    if os.path.exists(exe):
        return [exe]
    found = shutil.which("usba-ctrl")
    return [found] if found else [sys.executable, "-m", "usba_ctrl.cli"]


def bench_cli(runs: int = CLI_RUNS) -> tuple[float, float]:
    """Whole-process wall times [s] of ``usba-ctrl --help`` and a one-row ``usba-ctrl solve`` (medians)."""
    cli = _cli()
    out = []
    for argv in (["--help"], ["solve", "--pressure-kpa", "10"]):
        times = []
        for _ in range(runs):
            t = time.perf_counter()
            subprocess.run(cli + argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            times.append(time.perf_counter() - t)
        out.append(statistics.median(times))
    return out[0], out[1]


def bench_inverse(repeats: int) -> tuple[float, float]:
    """Grip-force inverse solves on planes whose pressure sweep is cached (the control-loop case),
    and, for the record, on planes seen for the first time (the sweep 0 → p_max included)."""
    from usba_ctrl.solvers.inverse import clear_cache, inverse_force

    new_plane = []
    for _ in range(max(1, repeats)):  # each plane new again: its cached sweep forgotten
        for dy in (0.04, 0.08, 0.06):
            clear_cache()
            t = time.perf_counter()
            inverse_force(ACT, 0.8, dy)
            new_plane.append(time.perf_counter() - t)
    for dy in (0.04, 0.08):
        inverse_force(ACT, 0.8, dy)  # the planes' sweeps cached
    times = []
    for force, dy in ((0.5, 0.04), (1.0, 0.04), (0.7, 0.08), (1.2, 0.08)):
        t, _ = _timed(lambda: inverse_force(ACT, force, dy), repeats)
        times.append(t)
    return statistics.median(times) * 1e3, statistics.median(new_plane) * 1e3


def bench_batch(n_p: int = 100, n_f: int = 101) -> tuple[float, int, int, int]:
    """A (pressure × load) grid of free states by :func:`usba_ctrl.solvers.batch.solve_free_grid`,
    timed whole: its table of loading-path states, the compiled mapped Newton solves (hundreds of
    points a call, on every core with OpenMP) and the points it leaves to the loading path.
    Returns solved states per second, the grid's size, the states solved and those left to the path.
    """
    from usba_ctrl.solvers.batch import solve_free_grid

    pressures, loads = np.linspace(8e3, 14e3, n_p), np.linspace(0.3, 1.0, n_f)
    solve_free_grid(ACT, pressures, loads)  # compiled functions loaded
    t, grid = _timed(lambda: solve_free_grid(ACT, pressures, loads), 5)
    return int(grid.solved.sum()) / t, grid.solved.size, int(grid.solved.sum()), grid.resolved


def bench_api(repeats: int) -> dict[str, float]:
    """The public API as a user calls it, in this (warm) process.

    ``api_solve_free_ms`` / ``api_solve_contact_ms``: ``solve()`` on conditions not seen before
    (new loads or a new plane, so the loading path runs from zero); ``_api_solve_known_loads_ms``:
    new pressures under loads already solved (the remembered path continues);
    ``api_sweep_100_ms``: ``solve_sweep`` over 100 pressures.
    """
    from usba_ctrl.solvers.solve import clear_path_cache, solve, solve_sweep

    rng = np.random.default_rng(11)
    solve(10e3, load=0.49)
    solve(10e3, contact_dy=0.04)
    clear_path_cache()
    free, contact, known = [], [], []
    for _ in range(max(20, 4 * repeats)):
        p, f = rng.uniform(4e3, 14e3), rng.uniform(0.1, 1.0)
        t = time.perf_counter()
        solve(p, load=f)
        free.append(time.perf_counter() - t)
        t = time.perf_counter()
        solve(rng.uniform(4e3, 14e3), load=f)
        known.append(time.perf_counter() - t)
    for _ in range(max(10, 2 * repeats)):
        t = time.perf_counter()
        solve(rng.uniform(12e3, 16e3), contact_dy=rng.uniform(0.03, 0.08))
        contact.append(time.perf_counter() - t)
    conds = [Condition(p, W50) for p in np.linspace(0.14e3, 14e3, 100)]
    sweep, _ = _timed(lambda: solve_sweep(ACT, conds), max(3, repeats))
    return {"api_solve_free_ms": statistics.median(free) * 1e3, "api_solve_contact_ms": statistics.median(contact) * 1e3,
            "_api_solve_known_loads_ms": statistics.median(known) * 1e3, "api_sweep_100_ms": sweep * 1e3}


def _subprocess_seconds(code: str, runs: int, env: dict | None = None) -> float:
    """Median of what ``code`` (run in a new interpreter) prints: its own elapsed seconds."""
    times = []
    for _ in range(runs):
        res = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                             env={**os.environ, **(env or {})})
        times.append(float(res.stdout.strip().splitlines()[-1]))
    return statistics.median(times)


_FIRST_SOLVE = ("import time; t = time.perf_counter(); from usba_ctrl import solve; solve(10e3, load=0.49); "
                "print(time.perf_counter() - t)")
_COMPILE_ALL = ("import time; t = time.perf_counter(); from usba_ctrl.compiled import numeric; "
                "from usba_ctrl.model.rod import rod_newton_function, rod_curve_function; "
                "from usba_ctrl.model.elliptic import warm_function, family_warm_function; "
                "from usba_ctrl.solvers.paper_solver import fitness_function, START_PARTICLES, START_NODES; "
                "from usba_ctrl.solvers.sensitivity import param_names, sensitivity_columns_function; "
                "from usba_ctrl.solvers.branch import branch_function; "
                "from usba_ctrl.contact.functions import contact_function; "
                "[numeric(rod_newton_function, c) for c in (False, True)]; numeric(rod_curve_function); "
                "[numeric(sensitivity_columns_function, c, ('ei', 'ea', 'pressure')) for c in (False, True)]; "
                "[numeric(sensitivity_columns_function, c, param_names()) for c in (False, True)]; "
                "[numeric(branch_function, c) for c in (False, True)]; "
                "[numeric(warm_function, c, b, c and p) for c in (False, True) for b in (1, -1) for p in (False, True)]; "
                "[numeric(family_warm_function, c, b, c and p, f) for c in (False, True) for b in (1, -1) "
                "for p in (False, True) for f in 'ab']; "
                "[numeric(fitness_function, c, c and p, n, START_NODES) for c in (False, True) for p in (False, True) "
                "for n in (START_PARTICLES, 30)]; "
                "[numeric(contact_function, ('disc',), f, n) for f in (False, True) for n in (60, 120)]; "
                "from usba_ctrl.solvers.batch import _grid_call; [_grid_call(b, f) for b in (1, -1) for f in 'ab']; "
                "print(time.perf_counter() - t)")


_SOLVE_PROBLEMS = ("import json, sys; sys.path.insert(0, {examples!r}); from benchmark import PROBLEMS, ACT; "
                   "from usba_ctrl.solvers.solve import solve_condition; "
                   "from usba_ctrl.solvers.paper_solver import cold_root; out = []\n"
                   "for c in PROBLEMS:\n"
                   "    e = solve_condition(ACT, c); r = solve_condition(ACT, c, method='elliptic')\n"
                   "    s = cold_root(ACT, c)[0]\n"
                   "    out.append([e.tip_x, e.tip_y, e.tip_angle, r.tip_x, r.tip_y, r.tip_angle, *s.out[2:5]])\n"
                   "print(json.dumps(out))")


def bench_jit_vs_vm() -> float:
    """``jit_vs_vm_rel``: the largest relative difference between the benchmark's problems solved
    with the compiled functions and on CasADi's virtual machine (``USBA_CTRL_JIT=0``), each in a
    new process: the rod's loading path, the elliptic refinement and the cold path."""
    code = _SOLVE_PROBLEMS.format(examples=os.path.dirname(os.path.abspath(__file__)))
    runs = []
    for jit in ("1", "0"):
        res = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                             env={**os.environ, "USBA_CTRL_JIT": jit})
        runs.append(np.array(json.loads(res.stdout.strip().splitlines()[-1])))
    return float(np.max(np.abs(runs[0] - runs[1]) / np.maximum(np.abs(runs[1]), 1e-3)))


def bench_startup() -> tuple[float, float]:
    """``api_first_solve_s`` (import and the first ``solve()`` in a new process, warm cache) and
    ``compile_s`` (every compiled function built into an empty cache)."""
    import tempfile

    first = _subprocess_seconds(_FIRST_SOLVE, 3)
    with tempfile.TemporaryDirectory() as tmp:
        compile_s = _subprocess_seconds(_COMPILE_ALL, 1, {"USBA_CTRL_CACHE_DIR": tmp})
    return first, compile_s


def bench_identify() -> float:
    """The full fit (EI, EA) of the 70-row log of :func:`bench_discover`."""
    from usba_ctrl.experiments.identify import fit
    from usba_ctrl.experiments.synthetic import make_log

    log = make_log(ACT.with_effect("self_weight", {"w": 1.5}), seed=3).experiment_log()
    t = time.perf_counter()
    fit(ACT, log)
    return time.perf_counter() - t


def bench_dynamics() -> float:
    """``dynamics_realtime_factor``: simulated over wall time for 10 s of motion of the dynamic model
    (``examples/mpc_grip.py``'s measure: a 10 kPa step, default N, 5 ms fixed steps in one call)."""
    from mpc_grip import realtime_factor  # examples/ is this script's folder

    return realtime_factor(ACT)


def bench_demo() -> float:
    """``usba-ctrl demo`` as a whole process (warm cache), into a temporary folder."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        subprocess.run(_cli() + ["demo", "--report", os.path.join(tmp, "demo"), "--log", os.path.join(tmp, "demo.rrd")],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp)
        return time.perf_counter() - t


def bench_discover() -> float:
    from usba_ctrl.experiments.discover import discover
    from usba_ctrl.experiments.synthetic import make_log

    log = make_log(ACT.with_effect("self_weight", {"w": 1.5}), seed=3).experiment_log()
    t = time.perf_counter()
    discover(ACT, log)
    return time.perf_counter() - t


def bench_discover_two_effects() -> tuple[float, int, list[str]]:
    from usba_ctrl.experiments.discover import discover
    from usba_ctrl.experiments.synthetic import effect_values, make_log

    truth = ACT.with_effect("self_weight", effect_values("self_weight")).with_effect(
        "base_compliance", effect_values("base_compliance"))
    log = make_log(truth, seed=4).experiment_log()
    t = time.perf_counter()
    d = discover(ACT.without_effects(), log)
    return time.perf_counter() - t, len(log.rows), list(d.effects)


THREE_EFFECTS = ("self_weight", "base_compliance", "pressure_threshold")


def bench_discover_three_effects() -> tuple[float, int, list[str]]:
    """``discover_three_effects_s``: the discrepancy workflow, default options, on a 150-row paper-like
    log (0.43 kPa steps, seed 5) with :data:`THREE_EFFECTS` hidden at their typical sizes."""
    from usba_ctrl.experiments.discover import discover
    from usba_ctrl.experiments.synthetic import effect_values, make_log, paper_plan

    truth = ACT
    for name in THREE_EFFECTS:
        truth = truth.with_effect(name, effect_values(name))
    log = make_log(truth, plan=paper_plan(step_kpa=0.43), seed=5).experiment_log()
    t = time.perf_counter()
    d = discover(ACT.without_effects(), log)
    return time.perf_counter() - t, len(log.rows), list(d.effects)


def bench_grasp() -> tuple[float, float, float, float]:
    """``grasp_inverse_ms``: the demo's grasp inverse (3 fingers on 100 mm, ``sphere:75``, 2 N × 1.5,
    60 nodes), from a cold start of the fingers' path; one frictionless forward grasp at 10 kPa
    (``grasp_forward_ms``) and one with friction (μ = 0.3, 12 kPa) [ms]; the inverse's pressure [kPa]."""
    from usba_ctrl.grasp import Gripper, Sphere, grasp, grasp_pressure

    gripper, ball = Gripper(3, 0.1), Sphere(0.075)
    grasp(12e3, gripper, ball, mu=0.3)  # compiled functions loaded
    t = time.perf_counter()
    res = grasp_pressure(2.0, gripper, ball, safety=1.5)
    inv = time.perf_counter() - t
    t = time.perf_counter()
    grasp(10e3, gripper, ball)
    fwd = time.perf_counter() - t
    t = time.perf_counter()
    grasp(12e3, gripper, ball, mu=0.3)
    return inv * 1e3, fwd * 1e3, (time.perf_counter() - t) * 1e3, res.grasp.pressure / 1e3


WHAT = {  # the README table's third column, one line per key
    "forward_warm_us": "warm elliptic solve, one compiled `fast_newton` call from Python on the start's shape family",
    "forward_cold_ms": ("cold solve of the tip state: PSO start (space-filling swarm, loose tolerance, 6-node quadrature) "
                        "+ compiled Newton, IPOPT where Newton fails"),
    "forward_cold_ipopt_ms": "the same start refined by IPOPT (`solve --cold --refine ipopt`, the paper's path)",
    "cold_wrong_root": "problems where the cold path lands off the loading path's state",
    "forward_error_mm": "worst tip error of the cold and warm answers against DOP853 shooting at rtol 1e-13",
    "pso_only_ms": "the paper's PSO alone (fitness < 1e-4 / 1e-3, ≤ 10 000 / 1 000 iterations), same 6-node quadrature",
    "pso_only_error_mm": "its worst tip error: it stops at other admissible roots (curled shapes)",
    "pso_only_wrong_root": "problems where the PSO alone lands more than 1 mm off",
    "speedup_vs_pso": "`pso_only_ms / forward_cold_ms`",
    "speedup_vs_pso_ipopt": "`pso_only_ms / forward_cold_ipopt_ms`",
    "shooting_ms": "scipy `solve_ivp` (DOP853, rtol 1e-10) in `fsolve` from the straight rod",
    "shooting_wrong_root": "problems where shooting lands on another root (contact roots behind the clamp)",
    "speedup_vs_shooting": "`shooting_ms / forward_cold_ms`",
    "api_solve_free_ms": "public `solve()` under new loads (the loading path from zero), warm process",
    "api_solve_contact_ms": "public `solve()` on a new plane",
    "api_first_solve_s": "import and first `solve()` in a new process (compiled functions cached)",
    "api_sweep_100_ms": "`solve_sweep` over 100 pressures (50 g)",
    "inverse_force_ms": "grip-force inverse on a plane whose pressure sweep is cached",
    "inverse_new_plane_ms": "grip-force inverse on a plane seen for the first time",
    "jit_vs_vm_rel": "largest relative difference of the problems' answers (loading path, elliptic, cold) compiled against CasADi's virtual machine",
    "batch_solves_per_s": ("`solve_free_grid` on a 100 × 101 grid (8–14 kPa, 0.3–1 N), whole call: start table, "
                           "compiled mapped Newton, points left to the path"),
    "grasp_inverse_ms": "pressure for a 2 N × 1.5 hold of `sphere:75` by 3 fingers on 100 mm (60 nodes, pull tests included)",
    "grasp_forward_ms": "one frictionless grasp (10 kPa, the same gripper): closing path and pull test",
    "grasp_friction_ms": "one grasp with friction (μ = 0.3, 12 kPa): closing path and pull test",
    "identify_s": "full fit (EI, EA) of a 70-row paper-like log",
    "discover_s": "discrepancy workflow on the same log (one hidden effect)",
    "discover_two_effects_s": "discrepancy workflow on a 70-row log with two hidden effects",
    "discover_three_effects_s": ("discrepancy workflow, default options, on a 150-row log with three hidden effects "
                                 "(self-weight, clamp compliance, threshold)"),
    "dynamics_realtime_factor": "10 s of motion of the dynamic model / wall time",
    "compile_s": ("building every compiled function (rod, sensitivities, branch, elliptic warm solves, swarm fitness, "
                  "contact with a disc, grid solves) into an empty cache"),
    "cli_help_s": "`usba-ctrl --help`, whole process",
    "cli_solve_s": "`usba-ctrl solve --pressure-kpa 10`, whole process",
    "demo_s": "`usba-ctrl demo`, whole process",
}


def markdown_table(res: dict) -> str:
    """The README's benchmark table from a ``--json`` result."""
    lines = ["| key | value | what |", "|---|---|---|"]
    for key, what in WHAT.items():
        if key in res:
            v = res[key]
            lines.append(f"| `{key}` | {v:.3g} | {what} |" if isinstance(v, float) else f"| `{key}` | {v} | {what} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object with the results")
    ap.add_argument("--repeats", type=int, default=5, help="repeats per timing (median)")
    ap.add_argument("--no-demo", action="store_true", help="leave out demo_s (the demo as a whole process)")
    ap.add_argument("--table", metavar="RESULT.json", help="print the README's markdown table of a --json result and exit")
    args = ap.parse_args(argv)
    if args.table:
        with open(args.table, encoding="utf-8") as fh:
            print(markdown_table(json.load(fh)))
        return 0
    def say(m: str) -> None:
        print(m, file=sys.stderr, flush=True)
    say("command line ...")
    cli_help, cli_solve = bench_cli()
    say("forward solves ...")
    res = bench_forward(args.repeats)
    say("public API ...")
    res.update(bench_api(args.repeats))
    res["api_first_solve_s"], res["compile_s"] = bench_startup()
    res["jit_vs_vm_rel"] = bench_jit_vs_vm()
    say("inverse ...")
    res["inverse_force_ms"], res["inverse_new_plane_ms"] = bench_inverse(args.repeats)
    say("grasp ...")
    res["grasp_inverse_ms"], res["grasp_forward_ms"], res["grasp_friction_ms"], res["_grasp_pressure_kpa"] = bench_grasp()
    say("identify ...")
    res["identify_s"] = bench_identify()
    say("dynamics ...")
    res["dynamics_realtime_factor"] = bench_dynamics()
    say("batch ...")
    rate, n, ok, left = bench_batch()
    res["batch_solves_per_s"] = rate
    res["_batch_conditions"], res["_batch_solved"], res["_batch_left_to_the_path"] = n, ok, left
    say("discover ...")
    res["discover_s"] = bench_discover()
    say("discover, two effects ...")
    res["discover_two_effects_s"], res["_discover_two_effects_rows"], res["_discover_two_effects_named"] = \
        bench_discover_two_effects()
    say("discover, three effects ...")
    res["discover_three_effects_s"], res["_discover_three_effects_rows"], res["_discover_three_effects_named"] = \
        bench_discover_three_effects()
    res["cli_help_s"], res["cli_solve_s"] = cli_help, cli_solve
    if not args.no_demo:
        say("demo ...")
        res["demo_s"] = bench_demo()
    res["_machine"] = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    keys = ["forward_warm_us", "forward_cold_ms", "forward_cold_ipopt_ms", "cold_wrong_root", "forward_error_mm",
            "pso_only_ms", "pso_only_error_mm", "pso_only_wrong_root", "speedup_vs_pso", "speedup_vs_pso_ipopt",
            "shooting_ms", "shooting_wrong_root", "speedup_vs_shooting", "api_solve_free_ms", "api_solve_contact_ms",
            "api_first_solve_s", "api_sweep_100_ms", "inverse_force_ms", "inverse_new_plane_ms", "batch_solves_per_s",
            "jit_vs_vm_rel", "grasp_inverse_ms", "grasp_forward_ms", "grasp_friction_ms", "identify_s", "discover_s",
            "discover_two_effects_s", "discover_three_effects_s", "dynamics_realtime_factor", "compile_s", "cli_help_s", "cli_solve_s", "demo_s",
            "problems", "forward_cold_per_problem_ms", "pso_only_per_problem_ms", "shooting_per_problem_ms"]
    keys = [k for k in keys if k in res]
    if args.json:
        print(json.dumps({k: res[k] for k in keys}))
        say(json.dumps({k: v for k, v in res.items() if k.startswith("_")}))
    else:
        for k in keys:
            v = res[k]
            if isinstance(v, list):
                v = ", ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in v)
            print(f"{k:28s} {v:.4g}" if isinstance(v, float) else f"{k:28s} {v}")
        for k, v in res.items():
            if k.startswith("_"):
                print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Compiled CasADi functions (``usba_ctrl.compiled``): same numbers as the virtual machine, cached, optional."""

from __future__ import annotations

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from usba_ctrl import compiled as jit

CALLS = {"n": 0}


def small_factory(k: int) -> ca.Function:
    """A small but non-trivial function (a few hundred SX nodes) with two outputs."""
    CALLS["n"] += 1
    x = ca.SX.sym("x", 3)
    y = x
    for _ in range(k):
        y = ca.vertcat(ca.sin(y[0]) * y[1] + ca.exp(-y[2] ** 2), ca.cos(y[1]) - y[0] * y[2], ca.atan2(y[0], 1 + y[1] ** 2))
    return ca.Function(f"small_{k}", [x], [y, ca.jacobian(y, x)], ["x"], ["y", "J"])


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A private, empty cache and a fresh in-process table of loaded functions."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("USBA_CTRL_JIT", raising=False)
    monkeypatch.delenv("USBA_CTRL_CACHE_DIR", raising=False)
    monkeypatch.setattr(jit, "_loaded", {})
    monkeypatch.setattr(jit, "_said", set())
    return tmp_path / "cache" / "usba-ctrl" / "jit"


needs_cc = pytest.mark.skipif(jit.compiler() is None, reason="no C compiler on this machine")


@needs_cc
def test_compiled_matches_the_virtual_machine_to_round_off(fresh, capsys):
    fn = small_factory(6)
    c = jit.compiled(fn)
    assert c is not fn and "compiling" in capsys.readouterr().err
    rng = np.random.default_rng(3)
    for x in rng.normal(size=(5, 3)):
        for a, b in zip(fn(x), c(x)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-13, atol=1e-14)
    assert list(fresh.glob("small_6-*.so"))


@needs_cc
def test_numeric_loads_from_the_cache_without_building(fresh, capsys):
    CALLS["n"] = 0
    a = jit.numeric(small_factory, 4)
    assert CALLS["n"] == 1
    assert jit.numeric(small_factory, 4) is a  # same process: the table
    jit._loaded.clear()
    b = jit.numeric(small_factory, 4)  # as a new process would: the index on disk
    assert CALLS["n"] == 1
    x = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(np.asarray(b(x)[0]), np.asarray(small_factory(4)(x)[0]), rtol=1e-13)
    assert capsys.readouterr().err.count("compiling") == 1  # said once


def test_jit_off_runs_the_virtual_machine(fresh, monkeypatch):
    monkeypatch.setenv("USBA_CTRL_JIT", "0")
    fn = small_factory(2)
    assert jit.compiled(fn) is fn
    assert not fresh.exists()


def test_without_a_compiler_everything_works(fresh, monkeypatch, capsys):
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    assert jit.compiler() is None and not jit.jit_enabled()
    f = jit.numeric(small_factory, 3)
    x = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.asarray(f(x)[0]), np.asarray(small_factory(3)(x)[0]), rtol=0, atol=0)
    assert "no C compiler" in capsys.readouterr().err


@needs_cc
def test_a_failing_compiler_falls_back_with_one_line(fresh, monkeypatch, capsys):
    monkeypatch.setenv("CC", f"{sys.executable} -c 'import sys; sys.exit(1)'")
    fn = small_factory(2)
    assert jit.compiled(fn) is fn
    failed = [line for line in capsys.readouterr().err.splitlines() if "failed" in line]
    assert len(failed) == 1 and "virtual machine" in failed[0]
    assert jit.compiled(small_factory(3)) is not None  # a second failure is not repeated
    assert not [line for line in capsys.readouterr().err.splitlines() if "failed" in line]


@needs_cc
def test_concurrent_processes_share_one_library(fresh, tmp_path):
    """Two processes compiling the same function at once both succeed and leave one library."""
    here = str(__import__("pathlib").Path(__file__).parent)
    code = (f"import sys; sys.path.insert(0, {here!r}); import test_compiled as t; from usba_ctrl import compiled as j; "
            "import numpy as np; f = j.numeric(t.small_factory, 5); print(float(f(np.ones(3))[0][0, 0]))")
    env = {**__import__("os").environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("USBA_CTRL_CACHE_DIR", None)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert outs[0][0] == outs[1][0]
    assert len(list(fresh.glob("small_5-*.so"))) == 1


CASES = [  # (effects, condition) covering free, loaded, in contact, with effects
    ({}, dict(pressure=10e3, load=0.49, load_dir=-np.pi / 2)),
    ({"self_weight": {"w": 1.2}, "base_compliance": {"k_base": 5.0}},
     dict(pressure=9e3, load=0.3, load_dir=-1.2, gravity_dir=-np.pi / 2)),
    ({}, dict(pressure=12e3, contact_dy=0.04)),
    ({"pressure_stiffening": {"beta": 5e-6}}, dict(pressure=12e3, load=0.05, load_dir=0.0, contact_dy=0.04)),  # β in 1/Pa
]


@pytest.mark.parametrize("effects,cond", CASES)
def test_rod_newton_matches_the_unrolled_rod_and_its_jacobian(effects, cond):
    """The compile-friendly rod (a fold of RK4 steps with forward sensitivities) against the
    unrolled SX rod of the same steps and CasADi's symbolic Jacobian of that one."""
    from usba_ctrl.model import rod
    from usba_ctrl.model.actuator import DEFAULT_ACTUATOR
    from usba_ctrl.model.equilibrium import Condition

    act = DEFAULT_ACTUATOR
    for name, params in effects.items():
        act = act.with_effect(name, params)
    c = rod.param_vector(act, Condition(**cond))
    contact = "contact_dy" in cond
    u = np.array([-0.05, 0.3]) if contact else np.array([-0.05])
    cc = np.append(c, cond["contact_dy"]) if contact else c
    r, J, out, _ = (np.asarray(v) for v in rod.rod_newton_function(contact)(u, cc))
    z = ca.SX.sym("z", 2)
    unrolled = rod.rod_function()(z, ca.DM(c))
    res = ca.vertcat(unrolled[0], unrolled[2] - cond["contact_dy"]) if contact else unrolled[0]
    ref = ca.Function("ref", [z], [unrolled, ca.jacobian(res, z)])
    out_ref, jac_ref = (np.asarray(v) for v in ref(u if contact else np.append(u, 0.0)))
    np.testing.assert_allclose(out.ravel(), out_ref.ravel(), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(J, jac_ref[:, : u.size], rtol=1e-10, atol=1e-13)


@needs_cc
@pytest.mark.parametrize("effects,cond", CASES)
def test_solve_compiled_and_virtual_machine_agree(effects, cond, monkeypatch, tmp_path):
    """The public solve with the compiled functions and on CasADi's virtual machine: to round-off."""
    from usba_ctrl.model.actuator import DEFAULT_ACTUATOR
    from usba_ctrl.solvers.solve import solve

    act = DEFAULT_ACTUATOR
    for name, params in effects.items():
        act = act.with_effect(name, params)
    results = {}
    for jit_on in ("1", "0"):
        monkeypatch.setenv("USBA_CTRL_JIT", jit_on)
        monkeypatch.setattr(jit, "_loaded", {})
        eq = solve(cond["pressure"], actuator=act, **{k: v for k, v in cond.items() if k != "pressure"})
        results[jit_on] = np.concatenate([[eq.tip_x, eq.tip_y, eq.tip_angle, eq.length, eq.force or 0.0], eq.x, eq.y])
    np.testing.assert_allclose(results["1"], results["0"], rtol=1e-10, atol=1e-13)


def test_fast_function_returns_what_the_ordinary_call_does():
    """Buffers instead of DM conversions: the same numbers, shapes, and structural zeros filled."""
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y", 2, 2)
    f = ca.Function("f", [x, y], [ca.vertcat(x[0] * y[0, 1], ca.sin(x[2])), ca.jacobian(ca.vertcat(x[0] ** 2, x[2]), x),
                                  ca.mtimes(y, y)])
    fast = jit.FastFunction(f)
    xv, yv = np.array([0.5, -1.0, 2.0]), np.array([[1.0, 2.0], [3.0, 4.0]])
    for a, b in zip(fast(xv, yv), f(xv, yv)):
        assert a.shape == np.asarray(b).shape
        np.testing.assert_array_equal(a, np.asarray(b))
    first = fast(xv, yv)[0]
    fast(2 * xv, yv)
    assert first[0, 0] == 0.5 * 2.0  # results are copies, not views of the buffers
    with pytest.raises(TypeError):
        fast(np.ones(4), yv)


@needs_cc
@pytest.mark.parametrize("cond", [dict(pressure=8e3, load=0.4905), dict(pressure=12e3, contact_dy=0.04),
                                  dict(pressure=12e3, load=0.3, contact_dy=0.08)])
def test_elliptic_warm_solve_compiled_and_virtual_machine_agree(cond, monkeypatch):
    """The elliptic form's one-call Newton (built in MX for compilation) on and off the compiler,
    and against the rod formulation (1e-8 relative, as the two agree)."""
    from usba_ctrl.solvers.solve import clear_path_cache, solve

    results = {}
    for jit_on in ("1", "0"):
        monkeypatch.setenv("USBA_CTRL_JIT", jit_on)
        monkeypatch.setattr(jit, "_loaded", {})
        clear_path_cache()
        eq = solve(cond["pressure"], method="elliptic", **{k: v for k, v in cond.items() if k != "pressure"})
        results[jit_on] = np.array([eq.tip_x, eq.tip_y, eq.tip_angle, eq.length, eq.force or 0.0])
    np.testing.assert_allclose(results["1"], results["0"], rtol=1e-12, atol=1e-14)
    rod = solve(cond["pressure"], **{k: v for k, v in cond.items() if k != "pressure"})
    np.testing.assert_allclose(results["1"], [rod.tip_x, rod.tip_y, rod.tip_angle, rod.length, rod.force or 0.0],
                               rtol=1e-8, atol=1e-10)


@needs_cc
@pytest.mark.parametrize("cond", [dict(pressure=8e3, load=0.4905), dict(pressure=12e3, contact_dy=0.04)])
def test_swarm_fitness_compiled_and_virtual_machine_agree(cond, monkeypatch):
    """The cold start's mapped fitness on and off the compiler, on a swarm that includes
    inadmissible particles (their ``inf`` must survive compilation)."""
    from usba_ctrl.model.actuator import DEFAULT_ACTUATOR
    from usba_ctrl.model.equilibrium import Condition
    from usba_ctrl.solvers.paper_solver import swarm_fitness

    c = Condition(**cond)
    dim = 2 if c.contact_dy is not None else 1
    X = np.random.default_rng(3).uniform([-3.0, 0.0][:dim], [6.0, 5.0][:dim], size=(32, dim))
    results = {}
    for jit_on in ("1", "0"):
        monkeypatch.setenv("USBA_CTRL_JIT", jit_on)
        monkeypatch.setattr(jit, "_loaded", {})
        results[jit_on] = swarm_fitness(DEFAULT_ACTUATOR, c, 32, 6)(X)
    f_jit, f_vm = results["1"][0], results["0"][0]
    assert np.isinf(f_vm).any() and np.isfinite(f_vm).any()
    np.testing.assert_array_equal(np.isinf(f_jit), np.isinf(f_vm))
    ok = np.isfinite(f_vm)
    np.testing.assert_allclose(f_jit[ok], f_vm[ok], rtol=1e-10, atol=1e-15)
    np.testing.assert_array_equal(results["1"][1][ok], results["0"][1][ok])

"""Calibration study of ``discover``: how often it is right on synthetic logs whose noise is not the declared one.

Usage: ``python examples/discovery_calibration.py [--logs N] [--seed S] [--quick] [--json] [--held-out]``.

``--held-out`` draws the logs with the independent reference solver of ``tests/reference.py``
(DOP853 shooting along its own loading path, sharing no code with the package; every physical
effect of the registry) instead of the package's simulator: logs the repository does not contain,
from a solver discovery's model is not. Which logs count as detectable is still judged with the
package's simulator.

Each log comes from the package's simulator (:func:`usba_ctrl.experiments.synthetic.make_log`, the
paper's plan at 2 kPa steps) with a random stiffness and one class of truth:

* ``none``: no effect;
* ``one``, ``two``, ``three``: that many physical effects, each at a random strength 0.3–1.5 × its
  typical size (from barely detectable to large);
* ``measurement``: one error of the measurement chain and no physics: a camera offset (1–4 mm on
  each axis), a camera scale (1.5–4 %), a force offset (0.03–0.1 N) or a gauge reading high by
  0.3–1 kPa (indistinguishable from a pressure threshold: counted right when discovery says so);
* ``block``: no effect, 6 consecutive rows of one weight sweep shifted 20–40 mm (a misfit: right
  is a verdict other than ``none``).

Every log has its camera, angle and force noise each 0.5–3 × the declared σ (the gauge at its
declared ±0.25 kPa), a gauge zero offset within its spec (±0.1 kPa) on a third of the logs, and two
gross errors (20–30 mm on a tip) on a fifth. Discovery runs with its defaults (declared noise, the
whole registry), so nothing of the truth feeds it.

Rates, per class and over all: ``right`` (the verdict and the names are right: ``none`` for no
effect, the exact physical set for effects, no physical effect and the right measurement effect
or the indistinguishable pair for a measurement error, not ``none`` for a block), ``exact`` (exactly
the true set named; either way round, a gauge offset with the pair ``gauge_offset`` /
``pressure_threshold`` reported indistinguishable stands for a true threshold as a threshold so
reported stands for a true gauge offset), ``false_names`` (an effect named that is not in the truth), ``false_unexplained``
(``unexplained`` where the truth is in the registry). ``detectable`` logs are those whose effects
each move the logged outputs by at least 5 σ of the noise drawn (RMS over the measured cells
against the truth without that effect).

``--json`` prints one object with at least ``logs``, ``none_rate_no_effect``,
``exact_rate_detectable``, ``physical_named_for_measurement_rate`` and ``false_unexplained_rate``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from usba_ctrl.errors import ConvergenceError, NoSolutionError
from usba_ctrl.experiments.discover import discover
from usba_ctrl.experiments.synthetic import (
    MEASURED_COLUMNS,
    Noise,
    SyntheticLog,
    effect_values,
    make_log,
    noise_sigma,
    paper_plan,
    random_actuator,
)
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR
from usba_ctrl.model.effects import EFFECT_NAMES, is_measurement

PLAN = paper_plan(step_kpa=2.0)
START = DEFAULT_ACTUATOR.without_effects()
CLASSES = ("none", "one", "two", "three", "measurement", "block")
WEIGHTS = (0.3, 0.2, 0.12, 0.08, 0.2, 0.1)
DETECTABLE_SIGMA = 5.0
TESTS = str(Path(__file__).resolve().parent.parent / "tests")  # tests/reference.py, the held-out logs' solver


def _shift_sigma(truth, without, noise: Noise, seed: int) -> float:
    """RMS over the measured cells of the outputs' shift from ``without`` to ``truth``, in σ of ``noise``."""
    quiet = replace(noise, position=0.0, length=0.0, angle=0.0, force=0.0)
    a = make_log(truth, PLAN, quiet, seed).rows
    b = {(r["test"], r["pressure_kpa"], r["load_n"], r["contact_dy_mm"]): r for r in make_log(without, PLAN, quiet, seed).rows}
    z = []
    for r in a:
        other = b.get((r["test"], r["pressure_kpa"], r["load_n"], r["contact_dy_mm"]))
        for c in MEASURED_COLUMNS:
            if other is not None and r.get(c) is not None and other.get(c) is not None:
                z.append((r[c] - other[c]) / noise_sigma(noise, c))
    return float(np.sqrt(np.mean(np.square(z)))) if z else 0.0


@dataclass(frozen=True)
class _Held:
    """A state of the independent reference solver, as :func:`make_log` reads it."""

    tip_x: float
    tip_y: float
    length: float
    tip_angle: float
    force: float | None
    contact_angle: float | None
    shape_type: str = "reference"
    notes: tuple[str, ...] = ()


def reference_sweep(act, conditions) -> list:
    """One sweep solved by tests/reference.py (DOP853 shooting along its own loading path, sharing
    no code with the package), each row continued from the one before: held-out logs."""
    if TESTS not in sys.path:
        sys.path.insert(0, TESTS)
    from reference import reference_loading_path

    out: list = []
    state = None
    for cond in conditions:
        try:
            state = reference_loading_path(act, cond, start=state)
        except Exception as exc:  # a row the reference cannot follow is skipped, as make_log skips its own
            out.append(ConvergenceError(f"reference: {exc}"))
            state = None
            continue
        if cond.contact_dy is not None and state.force is None:  # a contact row the tip does not reach
            out.append(NoSolutionError(f"the tip does not reach the plane y = {cond.contact_dy * 1e3:g} mm"))
            continue
        out.append(_Held(state.x, state.y, state.length, state.theta, state.force,
                         state.theta if state.force is not None else None))
    return out


def make_case(k: int, rng: np.random.Generator, solver=None) -> dict:
    """One random log of the study and its truth (drawn by ``solver``, by default the package's)."""
    cls = str(rng.choice(CLASSES, p=WEIGHTS))
    seed = int(rng.integers(1 << 30))
    truth = random_actuator(seed)
    n_phys = {"one": 1, "two": 2, "three": 3}.get(cls, 0)
    names = [str(n) for n in rng.choice(EFFECT_NAMES, size=n_phys, replace=False)]
    for name in names:
        values = effect_values(name, float(rng.uniform(0.3, 1.5)))
        if name in ("self_weight", "tip_weight") and rng.random() < 0.3:
            values = {s: -v for s, v in values.items()}  # buoyant
        truth = truth.with_effect(name, values)
    f = rng.uniform(0.5, 3.0, 3)
    noise = Noise(1e-3 * f[0], 1e-3 * f[0], math.radians(0.5) * f[1], 0.01 * f[2], 250.0)
    try:
        syn = make_log(truth, PLAN, noise, seed + 1, **({"solver": solver} if solver else {}))
    except Exception as exc:  # a truth the simulator cannot follow: drawn again by the caller
        return {"class": cls, "error": str(exc)}
    rows = [dict(r) for r in syn.rows]
    measurement = None
    if cls == "measurement":
        measurement = str(rng.choice(["camera_offset", "camera_scale", "force_offset", "gauge_offset"]))
        dx, dy = rng.uniform(1, 4, 2) * rng.choice([-1, 1], 2)
        scale = 1 + rng.uniform(0.015, 0.04) * rng.choice([-1, 1])
        df = rng.uniform(0.03, 0.1) * rng.choice([-1, 1])
        dp = rng.uniform(0.3, 1.0)
        for r in rows:
            if measurement == "camera_offset":
                for c, d in (("tip_x_mm", dx), ("tip_y_mm", dy)):
                    if r.get(c) is not None:
                        r[c] += d
            elif measurement == "camera_scale":
                for c in ("tip_x_mm", "tip_y_mm", "length_mm"):
                    if r.get(c) is not None:
                        r[c] *= scale
            elif measurement == "force_offset" and r.get("force_n") is not None:
                r["force_n"] += df
            elif measurement == "gauge_offset":
                r["pressure_kpa"] += dp  # the gauge reads high: true = logged − dp
    elif rng.random() < 1 / 3:
        off = rng.uniform(-0.1, 0.1)  # a zero offset inside the gauge's spec
        for r in rows:
            r["pressure_kpa"] = max(r["pressure_kpa"] + off, 0.0)
    if cls == "block":
        sweep = [i for i, t in enumerate(syn.truth["rows"]) if t["sweep"].startswith("free_") and rows[i].get("tip_y_mm") is not None]
        if len(sweep) >= 7:
            start = int(rng.integers(0, len(sweep) - 6))
            shift = rng.uniform(20, 40) * rng.choice([-1, 1])
            for i in sweep[start:start + 6]:
                rows[i]["tip_y_mm"] += shift
    outliers = cls != "block" and rng.random() < 0.2
    if outliers:
        free = [i for i, r in enumerate(rows) if r["test"] == "free" and r.get("tip_y_mm") is not None]
        for i in rng.choice(free, size=2, replace=False):
            rows[int(i)]["tip_y_mm"] += rng.uniform(20, 30) * rng.choice([-1, 1])
    shifts = {}
    for name in names:
        without = replace(truth, effects={n: v for n, v in truth.effects.items() if n != name})
        shifts[name] = _shift_sigma(truth, without, noise, seed + 1)
    return {"class": cls, "k": k, "seed": seed, "log": SyntheticLog(tuple(rows), syn.truth, truth),
            "physics": sorted(names), "measurement": measurement, "noise_factors": [float(x) for x in f],
            "outliers": outliers, "shift_sigma": shifts,
            "detectable": bool(names) and all(v >= DETECTABLE_SIGMA for v in shifts.values())}


def judge(case: dict, d) -> dict:
    """The outcome of one discovery against its truth."""
    phys = sorted(e for e in d.effects if not is_measurement(e))
    meas = sorted(e for e in d.effects if is_measurement(e))
    twins = {frozenset(t["effects"]) for t in d.indistinguishable}
    cls, truth_phys, truth_meas = case["class"], case["physics"], case["measurement"]
    if cls == "block":
        right = d.verdict != "none"
        exact = right
        false_names = bool(phys or meas)
    elif cls == "measurement":
        gauge_pair = truth_meas == "gauge_offset" and frozenset(("gauge_offset", "pressure_threshold")) in twins
        right = d.verdict == "named" and ((not phys and meas == [truth_meas]) or (gauge_pair and len(d.effects) == 1))
        exact = right
        false_names = bool([e for e in phys if not (gauge_pair and e == "pressure_threshold")]) or \
            any(e != truth_meas for e in meas)
    else:
        if "pressure_threshold" in truth_phys and frozenset(("gauge_offset", "pressure_threshold")) in twins \
                and "gauge_offset" in meas and "pressure_threshold" not in phys:
            # the gauge offset named for the threshold, the pair reported indistinguishable: the log cannot
            # tell them apart, and saying so is the answer the measurement class is held to as well
            phys, meas = sorted(phys + ["pressure_threshold"]), [e for e in meas if e != "gauge_offset"]
        exact = d.verdict in ("named", "none") and phys == truth_phys and not meas
        right = exact and d.verdict == ("none" if not truth_phys else "named")
        false_names = bool(set(phys) - set(truth_phys)) or bool(meas)
    excused = {"pressure_threshold"} if truth_meas == "gauge_offset" and \
        frozenset(("gauge_offset", "pressure_threshold")) in twins else set()
    physical_for_measurement = cls == "measurement" and bool(set(phys) - excused)
    return {"class": cls, "verdict": d.verdict, "named": list(d.effects),
            "indistinguishable": sorted(sorted(t) for t in twins), "right": right, "exact": exact,
            "false_names": false_names, "false_unexplained": cls != "block" and d.verdict == "unexplained",
            "physical_for_measurement": physical_for_measurement, "detectable": case["detectable"],
            "truth": truth_phys + ([truth_meas] if truth_meas else []), "elapsed_s": d.elapsed}


def _rate(xs) -> float | None:
    xs = list(xs)
    return sum(xs) / len(xs) if xs else None


def summarise(results: list[dict]) -> dict:
    per = {}
    for cls in CLASSES:
        rs = [r for r in results if r["class"] == cls]
        if rs:
            per[cls] = {"logs": len(rs), "right": _rate(r["right"] for r in rs), "exact": _rate(r["exact"] for r in rs),
                        "false_names": _rate(r["false_names"] for r in rs),
                        "false_unexplained": _rate(r["false_unexplained"] for r in rs)}
    none = [r for r in results if r["class"] == "none"]
    det = [r for r in results if r["detectable"]]
    meas = [r for r in results if r["class"] == "measurement"]
    return {
        "logs": len(results), "classes": per,
        "none_rate_no_effect": _rate(r["verdict"] == "none" for r in none),
        "exact_rate_detectable": _rate(r["exact"] for r in det), "detectable_logs": len(det),
        "physical_named_for_measurement_rate": _rate(r["physical_for_measurement"] for r in meas),
        "false_unexplained_rate": _rate(r["false_unexplained"] for r in results if r["class"] != "block"),
        "mean_elapsed_s": _rate(r["elapsed_s"] for r in results),
        "results": results,
    }


def table(s: dict) -> str:
    def pct(v):
        return "—" if v is None else f"{100 * v:.0f} %"

    lines = ["| class | logs | right | exact names | false names | false unexplained |", "|---|---|---|---|---|---|"]
    for cls, c in s["classes"].items():
        lines.append(f"| {cls} | {c['logs']} | {pct(c['right'])} | {pct(c['exact'])} | {pct(c['false_names'])} | "
                     f"{pct(c['false_unexplained'])} |")
    lines += ["", f"logs {s['logs']}; none on no-effect logs {pct(s['none_rate_no_effect'])}; exact set on detectable logs "
              f"{pct(s['exact_rate_detectable'])} ({s['detectable_logs']}); a physical effect named for a measurement error "
              f"{pct(s['physical_named_for_measurement_rate'])}; false unexplained {pct(s['false_unexplained_rate'])}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--logs", type=int, default=200, help="logs in the study (default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="a small study (3 logs, no three-effect logs), for the tests")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--progress", action="store_true", help="with --json: a line per log on stderr all the same")
    p.add_argument("--held-out", action="store_true",
                   help="logs drawn by the independent reference solver (tests/reference.py) instead of the package's")
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n = 3 if args.quick else args.logs
    results = []
    t0 = time.perf_counter()
    while len(results) < n:
        case = make_case(len(results), rng, reference_sweep if args.held_out else None)
        if "error" in case or (args.quick and case["class"] == "three"):
            continue
        d = discover(START, case["log"].experiment_log(f"<calibration {case['k']}>"), jobs=1)
        results.append({**judge(case, d), "noise_factors": case["noise_factors"], "outliers": case["outliers"],
                        "shift_sigma": case["shift_sigma"]})
        if not args.json or args.progress:
            r = results[-1]
            print(f"{len(results)}/{n} {r['class']}: truth {r['truth'] or 'none'} -> {r['verdict']} {r['named']} "
                  f"({'right' if r['right'] else 'WRONG'}, {r['elapsed_s']:.0f} s)", file=sys.stderr)
    s = summarise(results)
    s["elapsed_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(s))
    else:
        print(table(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

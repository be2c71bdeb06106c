"""Nonlinear MPC against two PI baselines, all closed around the full dynamic model of the actuator in water.

Three tasks, each run on the nominal plant, the two corners and eight held-out plants (``PLANTS``),
behind the plant's own pressure loop (τ, Padé transport delay):

- ``grip_force``: the tip rests on a plane at Δy = 40 mm (pressure where it just touches); the
  force reference rises 0 → 1.0 N along a 3 s cosine ramp (``--force-ramp-s``), with a
  fragile-object limit of 1.05 N.
- ``grip_force_step``: the same with the force reference stepped to 1.0 N at t = 0.
- ``tip_tracking``: a free tip follows a cosine ramp of its height 50 → 150 mm over 3 s, then holds;
  the target is also a limit ("do not pass the target").

Controllers, all designed on the **nominal** actuator only (``design``: nothing here reads a test
plant), all with the same rate limit and bounds, at the same 100 Hz:

- ``mpc`` (``usba_ctrl.control.mpc``): the reduced model with its mode ``(ω, ζ)`` fitted to the
  nominal plant's step of the task's amplitude, the limit backed off by the static map's slope
  uncertainty under the declared EI ±20 % (``--ei-uncertainty``), the reference previewed;
- ``pi``: a PI on ``r − y`` from the rest command, designed on the nominal plant's CasADi
  linearisation by the 60° rule at the highest crossover with GM ≥ 6 dB and Ms ≤ 1.7
  (``usba_ctrl.control.baseline``);
- ``pi_2dof``: the same PI on the model error, behind the static-inverse feed-forward with the lag
  and delay inverted (the reference previewed by the delay).

Prints one JSON object (per task and plant the three controllers' figures; the MPC's whole control
step timed: median, p99, largest), writes PNG plots to ``--out`` and, with ``--log``, a rerun
recording. ``--quick`` runs the stepped grip and the tracking on three plants (``QUICK_PLANTS``).
Exits 0 when the MPC meets every task's targets on every plant run, except the stated exceptions
(``EXCEPTIONS``, each with its reason), and its p99 step time is within 10 ms.

    python examples/mpc_grip.py [--quick] [--out DIR] [--log RUN.rrd] [--plants NAME ...]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from usba_ctrl.control import loop as uc
from usba_ctrl.control.baseline import PILoop, design_pi, linear_plant
from usba_ctrl.control.mpc import MPC
from usba_ctrl.control.reduced import fit_mode, map_gain_uncertainty, reduced_model
from usba_ctrl.dynamics.identify import rest_state
from usba_ctrl.dynamics.model import DEFAULT_N, build_model, dyn_index, dynamic_param_vector
from usba_ctrl.dynamics.simulate import SimulatedPlant, fixed_step_simulator
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, load_actuator

CONTROL_DT = 0.01
PLANT_SUBSTEPS = 2  # 5 ms ROS2 steps
SETTLING_BAND = 0.02
STEP_MS_P99_MAX = 10.0
PLANTS = {
    "nominal": {},
    "corner_soft": {"ei": 0.8, "drag": 1.5},
    "corner_stiff": {"ei": 1.2, "drag": 0.5},
    "ei_x0.7": {"ei": 0.7},
    "ei_x1.3": {"ei": 1.3},
    "tau_x0.5": {"tau": 0.5},
    "tau_x1.5": {"tau": 1.5},
    "delay_0.05s": {"delay": 0.05},
    "delay_0.2s": {"delay": 0.2},
    "drag_x0.3": {"drag": 0.3},
    "drag_x3": {"drag": 3.0},
}
"""Plant factors on the nominal EI, drag coefficients and τ; ``delay`` replaces the nominal delay [s]."""
_yield = getattr(os, "sched_yield", lambda: None)
HELD_OUT = tuple(name for name in PLANTS if name not in ("nominal", "corner_soft", "corner_stiff"))
QUICK_TASKS = ("grip_force_step", "tip_tracking")
QUICK_PLANTS = ("nominal", "corner_soft", "ei_x0.7")
TARGETS = {"grip": {"steady_state_error_pct": 2.0, "limit_overshoot_pct": 1.0},
           "tracking": {"steady_state_error_pct": 2.0, "limit_overshoot_pct": 2.0}}
"""The MPC's targets on every plant (percent of the step; the grip's overshoot is past the limit)."""
EXCEPTIONS = {
    ("grip_force_step", "tau_x1.5"):
        "the pressure lags 50 % longer than the model's, which the observer takes as known (only the "
        "output is measured): the MPC expects the force earlier than it comes and passes the limit by ~3 %; "
        "the back-off covers the static map's slope, not the pressure loop",
    ("tip_tracking", "ei_x0.7"):
        "the plant's slope is 1.4x the model's, beyond the declared EI +-20 % the back-off covers (1.25x): "
        "it passes the target by ~7 %",
    ("tip_tracking", "tau_x1.5"):
        "near the target the limit's exact penalty makes the MPC dump pressure whenever it predicts a "
        "passing that a smaller move cannot prevent; on a slower pressure loop the dips recover slowly and "
        "the tip is ~3 mm low at 8 s",
    ("tip_tracking", "corner_soft"):
        "at the bound: −1.8 to −2.2 % at 8 s from run to run (the real-time fallbacks differ): the dips "
        "the limit's pressure dumps leave (below) have not recovered by 8 s (−0.2 % at 15 s)",
    ("tip_tracking", "drag_x0.3"):
        "at the bound, as the soft corner: −2.0 % at 8 s, −0.8 % at 15 s",
    ("tip_tracking", "delay_0.2s"):
        "twice the model's delay: the same pressure dumps near the target feed a growing oscillation "
        "(period ~2.3 s); the tip is ~12 mm low at 8 s",
}
"""The MPC's failures, with the reason (docs/mpc.md#held-out-plants): stated, not tuned away."""
MPC_SETTINGS = {"grip": {"w_move": 10.0, "measurement_noise": 0.3},
                "tracking": {"w_move": 1.0, "measurement_noise": 0.05}}
"""Chosen on the nominal plant only (docs/mpc.md#tuning)."""


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="identification/mpc", help="folder for the PNG figures (created)")
    p.add_argument("--log", metavar="RUN.rrd", help="write a rerun recording of the time series")
    p.add_argument("--actuator", metavar="FILE", help="actuator TOML (default: the paper's actuator)")
    p.add_argument("--quick", action="store_true",
                   help=f"only {', '.join(QUICK_TASKS)} on {', '.join(QUICK_PLANTS)}")
    p.add_argument("--plants", nargs="+", choices=list(PLANTS), help="plants to run (default: all)")
    p.add_argument("--tasks", nargs="+", choices=("grip_force", "grip_force_step", "tip_tracking"))
    p.add_argument("--ei-uncertainty", type=float, default=0.2,
                   help="declared relative EI uncertainty the limit's back-off covers (the static map's slope)")
    p.add_argument("--delay-s", type=float, default=0.1, help="the nominal transport delay [s]")
    p.add_argument("--force-n", type=float, default=1.0)
    p.add_argument("--force-limit-n", type=float, default=1.05)
    p.add_argument("--contact-dy-mm", type=float, default=40.0)
    p.add_argument("--rate-kpa-s", type=float, default=40.0, help="pressure-rate limit [kPa/s]")
    p.add_argument("--force-ramp-s", type=float, default=3.0,
                   help="the force reference rises to the target along a cosine ramp of this length")
    p.add_argument("--duration-s", type=float, default=8.0)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return p.parse_args(argv)


# ---------------------------------------------------------------- tasks and design (nominal only)


@dataclass(frozen=True)
class TaskSpec:
    """A task: its static-model task, start and target outputs, the limit, the start pressure and the
    reference (a function of time, the start before 0)."""

    kind: str
    task: object
    start: float
    target: float
    limit: float
    start_pressure: float
    reference: object


def cosine_ramp(start: float, end: float, length: float):
    def ref(t: float) -> float:
        s = min(max(t / length, 0.0), 1.0) if length > 0 else float(t >= 0)
        return start + (end - start) * 0.5 * (1 - math.cos(math.pi * s))
    return ref


def task_specs(act, args) -> dict[str, TaskSpec]:
    grip = uc.GripForce(contact_dy=args.contact_dy_mm * 1e-3, gravity_dir=None)
    p_touch = float(grip.feedforward(act, 0.0).pressure)
    tip = uc.TipHeight(load=0.0, gravity_dir=None)
    y0, y1 = 0.05, 0.15
    p_y0 = float(tip.feedforward(act, y0).pressure)
    return {
        "grip_force": TaskSpec("grip", grip, 0.0, args.force_n, args.force_limit_n, p_touch,
                               cosine_ramp(0.0, args.force_n, args.force_ramp_s)),
        "grip_force_step": TaskSpec("grip", grip, 0.0, args.force_n, args.force_limit_n, p_touch,
                                    lambda t: args.force_n if t >= 0 else 0.0),
        "tip_tracking": TaskSpec("tracking", tip, y0, y1, y1, p_y0, cosine_ramp(y0, y1, 3.0)),
    }


def design(act, spec: TaskSpec, args, p_max: float) -> dict:
    """Everything the controllers know, from the nominal actuator alone."""
    task = spec.task
    p_target = float(task.feedforward(act, spec.target).pressure)
    red = reduced_model(act, task, p_target, delay=args.delay_s, p_max=p_max)
    fit = fit_mode(act, task, red, spec.start_pressure, p_target, 5.0 if spec.kind == "grip" else 8.0)
    fitted = replace(red, omega=fit.omega, zeta=fit.zeta)
    backoff = map_gain_uncertainty(act, task, p_max, spec.limit, args.ei_uncertainty)
    lin = linear_plant(act, task, p_target, delay=args.delay_s)
    pi = design_pi(lin)
    s = task.public_scale
    m = pi.margins
    return {
        "model": fitted,
        "backoff": backoff,
        "pi": pi,
        "summary": {
            "target_pressure_kpa": p_target * 1e-3,
            "mode_linearised": {"omega_rad_s": red.omega, "zeta": red.zeta},
            "mode_fitted": {"omega_rad_s": fit.omega, "zeta": fit.zeta, "rms": fit.rms * s,
                            "oscillation_amplitude": fit.amplitude * s},
            "limit_backoff_per_kpa": backoff * s * 1e3,
            "mpc_settings": MPC_SETTINGS[spec.kind],
            "pi": {"kp_pa_per_unit": pi.controller.kp / s, "ki_pa_per_unit_s": pi.controller.ki / s,
                   "crossover_rad_s": pi.crossover, "gain_margin_db": m.gain_margin_db,
                   "phase_margin_deg": m.phase_margin, "sensitivity_peak": pi.sensitivity_peak,
                   "phase_crossover_rad_s": m.phase_crossover, "slowest_pole_real_1_s": pi.max_pole_real,
                   "static_gain_per_kpa": lin.static_gain * s * 1e3},
        },
    }


def controllers(spec: TaskSpec, d: dict, args, p_max: float) -> dict:
    rate = args.rate_kpa_s * 1e3
    step = abs(spec.target - spec.start)
    mpc = MPC(d["model"], p_max=p_max, rate=rate, output_max=spec.limit, dt=CONTROL_DT, output_scale=step,
              limit_backoff=d["backoff"], **MPC_SETTINGS[spec.kind])
    pid = d["pi"].controller
    return {"mpc": mpc,
            "pi": PILoop(pid, d["model"], p_max, rate, kind="pi", dt=CONTROL_DT),
            "pi_2dof": PILoop(pid, d["model"], p_max, rate, kind="pi_2dof", dt=CONTROL_DT)}


# ---------------------------------------------------------------- plants and closed loops


def make_plant(act, spec: TaskSpec, factors: dict, args) -> SimulatedPlant:
    """The full dynamic model with the plant's EI, τ, drag and delay."""
    plant_act = replace(act, ei=act.ei * factors.get("ei", 1.0),
                        pressure_tau=act.pressure_tau_or_default * factors.get("tau", 1.0))
    cond = spec.task.condition(spec.start_pressure)
    base = dynamic_param_vector(plant_act, cond)
    drag = factors.get("drag", 1.0)
    over = {k: base[dyn_index(k)] * drag for k in ("cd_normal", "cd_tangential")}
    return SimulatedPlant(plant_act, cond, spec.start_pressure, n=DEFAULT_N, delay=factors.get("delay", args.delay_s),
                          overrides=over, dt=CONTROL_DT, substeps=PLANT_SUBSTEPS)


def run(controller, plant: SimulatedPlant, spec: TaskSpec, steps: int) -> dict:
    """The closed loop: the controller at every sample, the plant between samples.

    As a controller woken by its 100 Hz tick would, each control step starts on a fresh time slice
    (the processor is yielded first), and Python's cyclic garbage collector is off during the loop
    (collected before it): the steps' times are then the algorithm's, not the other processes' or
    the collector's (docs/mpc.md#timing).
    """
    name = spec.task.name
    t = np.arange(steps + 1) * CONTROL_DT
    y, u, P = np.zeros(steps + 1), np.zeros(steps + 1), np.zeros(steps + 1)
    y[0], P[0] = plant.output(name), plant.pressure
    controller.reset(spec.start_pressure, y[0])
    gc.collect()
    gc.disable()
    try:
        for k in range(steps):
            _yield()
            u[k] = controller.control(y[k], spec.reference, t[k])
            plant.advance(u[k])
            y[k + 1], P[k + 1] = plant.output(name), plant.pressure
    finally:
        gc.enable()
    u[-1] = u[-2]
    return {"time": t, "output": y, "command": u, "pressure": P,
            "reference": np.array([spec.reference(tt) for tt in t]), "step_ms": np.array(controller.step_ms)}


def metrics(res: dict, spec: TaskSpec, p_max: float, rate: float) -> dict:
    """Figures of one run, in percent of the step; constraints checked on the plant's own trajectory."""
    t, y, u, P = res["time"], res["output"], res["command"], res["pressure"]
    step = abs(spec.target - spec.start)
    final = float(np.mean(y[t >= t[-1] - 0.5]))
    band = SETTLING_BAND * step
    outside = np.nonzero(np.abs(y - spec.target) > band)[0]
    if not outside.size:
        settling = 0.0
    elif outside[-1] + 1 < t.size:
        settling = float(t[outside[-1] + 1])
    else:
        settling = None
    over = 100.0 * max(0.0, float(np.max(y)) - spec.limit) / (abs(spec.limit) if spec.kind == "grip" else step)
    du = np.diff(u[:-1]) / CONTROL_DT
    return {
        "steady_state_error_pct": 100.0 * (final - spec.target) / step,
        "limit_overshoot_pct": over,
        "settling_s": settling,
        "tracking_rms_error_pct": 100.0 * float(np.sqrt(np.mean((y - res["reference"]) ** 2))) / step,
        "max_rate_kpa_s": float(np.max(np.abs(du))) * 1e-3,
        "plant_pressure_kpa": [float(np.min(P)) * 1e-3, float(np.max(P)) * 1e-3],
        "constraints_violated": bool(np.min(P) < -1.0 or np.max(P) > p_max + 1.0
                                     or np.max(np.abs(du)) > rate * (1 + 1e-6)),
    }


def timing(step_ms) -> dict:
    ms = np.asarray(step_ms)
    return {"step_ms_median": float(np.median(ms)), "step_ms_p99": float(np.percentile(ms, 99)),
            "step_ms_max": float(np.max(ms))}


def meets(m: dict, kind: str) -> dict:
    """Which of the task's targets a run meets."""
    tgt = TARGETS[kind]
    return {"steady_state_error": abs(m["steady_state_error_pct"]) <= tgt["steady_state_error_pct"],
            "limit_overshoot": m["limit_overshoot_pct"] <= tgt["limit_overshoot_pct"],
            "constraints": not m["constraints_violated"]}


# ---------------------------------------------------------------- main


def main(argv=None) -> int:
    args = parse_args(argv)
    t_start = time.perf_counter()
    act = load_actuator(args.actuator) if args.actuator else DEFAULT_ACTUATOR
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    p_max = act.p_max_or_default
    rate = args.rate_kpa_s * 1e3
    steps = int(round(args.duration_s / CONTROL_DT))
    plant_names = args.plants or (list(QUICK_PLANTS) if args.quick else list(PLANTS))
    specs = task_specs(act, args)
    task_names = args.tasks or (list(QUICK_TASKS) if args.quick else list(specs))
    summary = {"control_dt_s": CONTROL_DT, "plants": {k: PLANTS[k] for k in plant_names},
               "held_out": [k for k in plant_names if k in HELD_OUT], "targets": TARGETS, "tasks": {}}
    series, designs, all_ms = {}, {}, []
    for name in task_names:
        spec = specs[name]
        key = (spec.task, spec.target, spec.limit)
        if key not in designs:
            designs[key] = design(act, spec, args, p_max)
        d = designs[key]
        entry = {"design": d["summary"], "plants": {}, "failures": {}}
        for plant_name in plant_names:
            row = {}
            for ctrl_name, ctrl in controllers(spec, d, args, p_max).items():
                res = run(ctrl, make_plant(act, spec, PLANTS[plant_name], args), spec, steps)
                row[ctrl_name] = metrics(res, spec, p_max, rate)
                if ctrl_name == "mpc":
                    row[ctrl_name] |= timing(res["step_ms"]) | {
                        "qp_per_step_median": float(np.median(ctrl.iterations)),
                        "qp_per_step_max": int(np.max(ctrl.iterations)),
                        "qp_failures": ctrl.failures, "fallbacks": ctrl.fallbacks}
                    all_ms.append(res["step_ms"])
                row[ctrl_name]["meets_targets"] = meets(row[ctrl_name], spec.kind)
                series[f"{name}/{plant_name}/{ctrl_name}"] = res
            entry["plants"][plant_name] = row
            for ctrl_name, m in row.items():
                missed = [k for k, ok in m["meets_targets"].items() if not ok]
                if missed:
                    entry["failures"].setdefault(ctrl_name, {})[plant_name] = missed
        if not args.no_figures:
            entry["figure"] = figure(name, series, out, spec, plant_names)
        summary["tasks"][name] = entry
    summary["timing"] = timing(np.concatenate(all_ms)) | {"steps": int(sum(a.size for a in all_ms))}
    summary["timing"]["p99_within_10ms"] = summary["timing"]["step_ms_p99"] <= STEP_MS_P99_MAX
    missed = {(name, plant) for name, t in summary["tasks"].items() for plant in t["failures"].get("mpc", {})}
    summary["mpc_failures_outside_stated_exceptions"] = sorted("/".join(k) for k in missed - set(EXCEPTIONS))
    summary["stated_exceptions"] = {"/".join(k): {"reason": v, "failed_in_this_run": k in missed}
                                    for k, v in EXCEPTIONS.items() if k[0] in summary["tasks"] and k[1] in plant_names}
    summary["dynamics_realtime_factor"] = realtime_factor(act)
    if args.log:
        write_recording(Path(args.log), series)
        summary["recording"] = args.log
    summary["runtime_s"] = time.perf_counter() - t_start
    json.dump(summary, sys.stdout, indent=2)
    sys.stdout.write("\n")
    passed = not summary["mpc_failures_outside_stated_exceptions"] and summary["timing"]["p99_within_10ms"]
    return 0 if passed else 1


def realtime_factor(act) -> float:
    """10 s of motion (a 10 kPa step, default N, 5 ms ROS2 steps in one mapaccum call): simulated / wall time."""
    model = build_model(DEFAULT_N)
    p = dynamic_param_vector(act)
    x0 = rest_state(model, act, p, 0.0)
    sim = fixed_step_simulator(model, 5e-3, 2000)
    u = np.full((1, 2000), 10e3)
    sim(x0, u, p)
    t0 = time.perf_counter()
    sim(x0, u, p)
    return 10.0 / (time.perf_counter() - t0)


def figure(name: str, series: dict, out: Path, spec: TaskSpec, plant_names) -> str:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 9), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    scale = spec.task.public_scale
    for ax, ctrl in zip(axes, ("mpc", "pi", "pi_2dof")):
        for plant_name in plant_names:
            r = series[f"{name}/{plant_name}/{ctrl}"]
            ax.plot(r["time"], r["output"] * scale, lw=1.6 if plant_name == "nominal" else 0.8, label=plant_name)
        ax.plot(r["time"], r["reference"] * scale, color="0.3", lw=0.8, ls="--", label="reference")
        ax.axhline(spec.limit * scale, color="tab:red", lw=0.8, label="limit")
        ax.set_title(ctrl, fontsize=9)
        ax.set_ylabel("force [N]" if spec.kind == "grip" else "tip y [mm]")
    axes[0].legend(fontsize=6, ncol=3)
    axes[-1].set_xlabel("time [s]")
    path = out / f"mpc_{name}.png"
    fig.savefig(path, dpi=110)
    return str(path)


def write_recording(path: Path, series) -> None:
    import rerun as rr

    rec = rr.RecordingStream("usba-ctrl")
    rec.save(str(path))
    for key, r in series.items():
        times = [rr.TimeColumn("time", duration=r["time"])]
        for signal in ("output", "reference", "command", "pressure"):
            ent = f"mpc/{key.replace('.', 'p')}/{signal}"
            rec.log(ent, rr.SeriesLines(names=f"{key} {signal}"), static=True)
            rec.send_columns(ent, indexes=times, columns=rr.Scalars.columns(scalars=r[signal]))
    rec.flush()
    rec.disconnect()


if __name__ == "__main__":
    raise SystemExit(main())

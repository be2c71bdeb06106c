"""Nonlinear MPC against the PI loop, both closed around the full dynamic model of the actuator in water.

Two tasks, each run on two plants that differ from the controllers' nominal model (EI ×0.8 with
drag ×1.5, and EI ×1.2 with drag ×0.5), behind the same pressure loop (τ, 0.1 s transport delay):

- ``grip_force``: the tip rests on a plane at Δy = 40 mm (pressure where it just touches); the
  force reference rises 0 → 1.0 N along a 3 s cosine ramp (``--force-ramp-s``), with a
  fragile-object limit of 1.05 N. Both controllers get the same reference.
- ``grip_force_step``: the same with the force reference stepped to 1.0 N at t = 0.
- ``tip_tracking``: a free tip follows a smooth ramp of its height 50 → 150 mm over 3 s, then holds.

The MPC (``usba_ctrl.control.mpc``) predicts with the reduced model derived from the dynamic model
and respects ``0 ≤ P ≤ p_max``, a pressure-rate limit and the force limit; the PI loop is the one
``examples/closed_loop_grip.py`` designs (``control.loop.design_loop``: static feed-forward + PI),
run at the same 100 Hz on the same plant. Prints one JSON object with one entry per task
(``mpc`` and ``pi`` figures, worst over the two plants), writes PNG plots to ``--out`` and, with
``--log``, a rerun recording.

The MPC's force limit is backed off by the static map's gain uncertainty under EI ±20 %
(``control.mpc.map_gain_uncertainty``, from the static model, not from the plants).

    python examples/mpc_grip.py [--out DIR] [--log RUN.rrd] [--solver rti|ipopt|sqpmethod]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from usba_ctrl.control import loop as uc
from usba_ctrl.control.mpc import MPC, map_gain_uncertainty, reduced_model
from usba_ctrl.dynamics.identify import rest_state
from usba_ctrl.dynamics.model import DEFAULT_N, build_model, dyn_index, dynamic_param_vector
from usba_ctrl.dynamics.simulate import fixed_step_simulator, ros2_step
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, load_actuator

CONTROL_DT = 0.01
PLANT_SUBSTEPS = 2  # 5 ms ROS2 steps
PLANTS = ({"ei": 0.8, "drag": 1.5}, {"ei": 1.2, "drag": 0.5})
SETTLING_BAND = 0.02


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="identification/mpc", help="folder for the PNG figures (created)")
    p.add_argument("--log", metavar="RUN.rrd", help="write a rerun recording of the time series")
    p.add_argument("--actuator", metavar="FILE", help="actuator TOML (default: the paper's actuator)")
    p.add_argument("--solver", default="rti", choices=("rti", "ipopt", "sqpmethod"))
    p.add_argument("--ei-uncertainty", type=float, default=0.2,
                   help="relative EI uncertainty the force limit's back-off covers (the static map's gain)")
    p.add_argument("--delay-s", type=float, default=0.1)
    p.add_argument("--force-n", type=float, default=1.0)
    p.add_argument("--force-limit-n", type=float, default=1.05)
    p.add_argument("--contact-dy-mm", type=float, default=40.0)
    p.add_argument("--rate-kpa-s", type=float, default=40.0, help="pressure-rate limit [kPa/s]")
    p.add_argument("--force-ramp-s", type=float, default=3.0,
                   help="the force reference rises to the target along a cosine ramp of this length (0: a step)")
    p.add_argument("--duration-s", type=float, default=8.0)
    p.add_argument("--plants", type=int, default=2, help="how many of the two plant corners to run")
    return p.parse_args(argv)


class Plant:
    """The full dynamic model (N segments) advanced by ROS2 under a held command."""

    def __init__(self, act, task, delay, start_pressure, drag_factor):
        self.model = build_model(DEFAULT_N, delay)
        base = dynamic_param_vector(act, task.condition(start_pressure))
        over = {k: base[dyn_index(k)] * drag_factor for k in ("cd_normal", "cd_tangential")}
        self.p = dynamic_param_vector(act, task.condition(start_pressure), overrides=over)
        self.x = rest_state(self.model, act, self.p, start_pressure)
        self.step = ros2_step(self.model, CONTROL_DT / PLANT_SUBSTEPS)
        self.task = task

    def measure(self) -> float:
        y = np.asarray(self.model.outputs(self.x, 0.0, self.p)).ravel()
        return float(y[3]) if self.task.name == "force" else float(y[1])

    def advance(self, u: float) -> None:
        for _ in range(PLANT_SUBSTEPS):
            self.x = np.asarray(self.step(self.x, u, self.p)).ravel()


def run(controller, plant, reference, steps):
    t = np.arange(steps + 1) * CONTROL_DT
    y, u = np.zeros(steps + 1), np.zeros(steps + 1)
    y[0] = plant.measure()
    for k in range(steps):
        u[k] = controller(y[k], k)
        plant.advance(u[k])
        y[k + 1] = plant.measure()
    u[-1] = u[-2]
    return {"time": t, "output": y, "command": u, "reference": np.array([reference(tt) for tt in t])}


def metrics(res, start, target, limit, p_max, rate, t_step_end, solve_ms=None, limit_is_constraint=True):
    """Figures of one run; ``limit`` is the force limit (a constraint) or, for tracking, the final target."""
    t, y, u = res["time"], res["output"], res["command"]
    tail = t >= t[-1] - 0.5
    final = float(np.mean(y[tail]))
    band = SETTLING_BAND * abs(target - start)
    outside = np.nonzero((np.abs(y - target) > band) & (t >= 0))[0]
    settling = float(t[outside[-1] + 1] - 0.0) if outside.size and outside[-1] + 1 < t.size else (0.0 if not outside.size else None)
    du = np.diff(u) / CONTROL_DT
    over = 100.0 * max(0.0, float(np.max(y)) - limit) / abs(limit)
    out = {
        "steady_state_error_pct": 100.0 * (final - target) / abs(target),
        "limit_overshoot_pct": over,
        "settling_s": settling,
        "tracking_rms_error_pct": 100.0 * float(np.sqrt(np.mean((y - res["reference"]) ** 2))) / abs(target - start),
        "max_rate_kpa_s": float(np.max(np.abs(du))) * 1e-3,
        "constraints_violated": bool(np.any(u < -1e-9) or np.any(u > p_max + 1e-6)
                                     or np.any(np.abs(du) > rate * (1 + 1e-6)) or (limit_is_constraint and over > 1.0)),
    }
    if solve_ms is not None:
        out["solve_ms_median"] = float(np.median(solve_ms))
        out["solve_ms_max"] = float(np.max(solve_ms))
        out["solve_ms_max_at_s"] = float(np.argmax(solve_ms) * CONTROL_DT)
        out["solves_over_10ms"] = int(np.sum(np.asarray(solve_ms) > 10.0))
    else:
        out["solve_ms_median"] = out["solve_ms_max"] = out["solve_ms_max_at_s"] = out["solves_over_10ms"] = None
    return out


def task_setups(act, args):
    grip = uc.GripForce(contact_dy=args.contact_dy_mm * 1e-3, gravity_dir=None)
    p_touch = float(grip.feedforward(act, 0.0).pressure)
    ramp_f = args.force_ramp_s

    def force_ref(t):
        s = min(max(t / ramp_f, 0.0), 1.0) if ramp_f > 0 else 1.0
        return args.force_n * 0.5 * (1 - math.cos(math.pi * s))
    tip = uc.TipHeight(load=0.0, gravity_dir=None)
    y0, y1, ramp = 0.05, 0.15, 3.0

    def tip_ref(t):
        s = min(max(t / ramp, 0.0), 1.0)
        return y0 + (y1 - y0) * 0.5 * (1 - math.cos(math.pi * s))

    p_y0 = float(tip.feedforward(act, y0).pressure)
    return {
        "grip_force": dict(task=grip, start=0.0, target=args.force_n, limit=args.force_limit_n, start_pressure=p_touch,
                           reference=force_ref, t_step_end=ramp_f),
        "grip_force_step": dict(task=grip, start=0.0, target=args.force_n, limit=args.force_limit_n,
                                start_pressure=p_touch, reference=lambda t: args.force_n if t >= 0 else 0.0,
                                t_step_end=0.0),
        "tip_tracking": dict(task=tip, start=y0, target=y1, limit=y1, start_pressure=p_y0, reference=tip_ref,
                             t_step_end=ramp),
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    t_start = time.perf_counter()
    act = load_actuator(args.actuator) if args.actuator else DEFAULT_ACTUATOR
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    p_max = act.p_max_or_default
    rate = args.rate_kpa_s * 1e3
    steps = int(round(args.duration_s / CONTROL_DT))
    summary = {"tasks": {}, "control_dt_s": CONTROL_DT, "solver": args.solver, "plants": list(PLANTS)}
    series = {}
    for name, s in task_setups(act, args).items():
        task = s["task"]
        design = uc.design_loop(act, task, s["target"], delay=args.delay_s)
        inv_p, inv_y = None, None
        red = reduced_model(act, task, design.pressure_ff, delay=args.delay_s, p_max=p_max)
        if name == "tip_tracking":
            mono = np.maximum.accumulate(red.outputs)
            inv_p, inv_y = red.pressures, mono
        grip = name.startswith("grip_force")
        backoff = map_gain_uncertainty(act, task, p_max, s["limit"], args.ei_uncertainty) if grip else 0.0
        entry = {"mpc": [], "pi": [], "reduced_model": {"omega_rad_s": red.omega, "zeta": red.zeta},
                 "limit_backoff": backoff}
        for k_plant, corner in enumerate(PLANTS[:args.plants]):
            plant_act = replace(act, ei=act.ei * corner["ei"])
            # MPC
            # the observer trusts the measurement more on the free tip (its mode rings for tens of seconds)
            mpc = MPC(red, p_max=p_max, rate=rate, output_max=s["limit"] if grip else None,
                      dt=CONTROL_DT, solver=args.solver, output_scale=abs(s["target"] - s["start"]) or 1.0,
                      measurement_noise=0.3 if grip else 0.05, limit_backoff=backoff,
                      w_move=10.0 if grip else 1.0)
            plant = Plant(plant_act, task, args.delay_s, s["start_pressure"], corner["drag"])
            mpc.reset(s["start_pressure"], plant.measure())
            H = mpc.horizon

            def mpc_ctrl(y, k, mpc=mpc, ref=s["reference"]):
                t = k * CONTROL_DT
                r = np.array([ref(t + (j + 1) * mpc.dt_pred) for j in range(H)])
                return mpc.control(y, r)

            res_m = run(mpc_ctrl, plant, s["reference"], steps)
            entry["mpc"].append(metrics(res_m, s["start"], s["target"], s["limit"], p_max, rate, s["t_step_end"],
                                        mpc.solve_ms, grip))
            entry["mpc"][-1]["solver_failures"] = mpc.failures
            entry["mpc"][-1]["iterations_median"] = float(np.median(mpc.iterations))
            entry["mpc"][-1]["iterations_max"] = int(np.max(mpc.iterations))
            # PI (feed-forward + PI on r − y, closed_loop_grip's loop), discrete at 100 Hz
            plant = Plant(plant_act, task, args.delay_s, s["start_pressure"], corner["drag"])
            state = {"i": 0.0}
            kp, ki = design.controller.kp, design.controller.ki

            def pi_ctrl(y, k, state=state, ref=s["reference"]):
                r = ref(k * CONTROL_DT)
                ff = design.pressure_ff if inv_p is None else float(np.interp(r, inv_y, inv_p))
                e = r - y
                u = ff + kp * e + ki * (state["i"] + e * CONTROL_DT)
                if 0.0 < u < p_max:
                    state["i"] += e * CONTROL_DT  # conditional integration: no wind-up at the limits
                return float(np.clip(u, 0.0, p_max))

            res_p = run(pi_ctrl, plant, s["reference"], steps)
            entry["pi"].append(metrics(res_p, s["start"], s["target"], s["limit"], p_max, rate, s["t_step_end"],
                                       None, grip))
            series[f"{name}/plant{k_plant}"] = {"mpc": res_m, "pi": res_p}
        entry["mpc_worst"] = _worst(entry["mpc"])
        entry["pi_worst"] = _worst(entry["pi"])
        summary["tasks"][name] = {"mpc": entry["mpc_worst"], "pi": entry["pi_worst"], "per_plant": {
            "mpc": entry["mpc"], "pi": entry["pi"]}, "reduced_model": entry["reduced_model"],
            "limit_backoff": entry["limit_backoff"]}
        summary["tasks"][name]["figure"] = _figure(name, series, out, s)
        w = entry["mpc_worst"]
        summary["tasks"][name]["acceptance"] = {
            "steady_state_within_2pct": abs(w["steady_state_error_pct"]) <= 2.0,
            "limit_overshoot_within_1pct": w["limit_overshoot_pct"] <= 1.0 if grip else None,
            "solve_ms_max_within_10": w["solve_ms_max"] <= 10.0,
        }
    summary["dynamics_realtime_factor"] = realtime_factor(act)
    if args.log:
        write_recording(Path(args.log), series)
        summary["recording"] = args.log
    summary["runtime_s"] = time.perf_counter() - t_start
    json.dump(summary, sys.stdout, indent=2)
    sys.stdout.write("\n")
    passed = all(v is not False for t in summary["tasks"].values() for v in t["acceptance"].values())
    return 0 if passed else 1


def _worst(items):
    out = {}
    for key in items[0]:
        vals = [it[key] for it in items]
        if any(v is None for v in vals):
            out[key] = None
        elif isinstance(vals[0], bool):
            out[key] = any(vals)
        elif key == "steady_state_error_pct":
            out[key] = max(vals, key=abs)
        else:
            out[key] = max(vals)
    return out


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


def _figure(name, series, out, s):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6.5), layout="constrained")
    ax, axp = fig.subplots(2, 1)
    scale = 1.0 if name.startswith("grip_force") else 1e3
    for key, runs in series.items():
        if not key.startswith(name + "/"):
            continue
        tag = key.split("/")[1]
        for ctrl, style in (("mpc", "-"), ("pi", "--")):
            r = runs[ctrl]
            ax.plot(r["time"], r["output"] * scale, style, label=f"{ctrl.upper()} {tag}")
            axp.plot(r["time"], r["command"] * 1e-3, style, label=f"{ctrl.upper()} {tag}")
        ax.plot(r["time"], r["reference"] * scale, color="0.5", lw=0.8)
    if name.startswith("grip_force"):
        ax.axhline(s["limit"], color="tab:red", lw=0.8, label="force limit")
    ax.set_ylabel("force [N]" if name.startswith("grip_force") else "tip y [mm]")
    ax.legend(fontsize=7)
    axp.set_xlabel("time [s]")
    axp.set_ylabel("command [kPa]")
    path = out / f"mpc_{name}.png"
    fig.savefig(path, dpi=110)
    return str(path)


def write_recording(path: Path, series) -> None:
    import rerun as rr

    rec = rr.RecordingStream("usba-ctrl")
    rec.save(str(path))
    for key, runs in series.items():
        for ctrl, r in runs.items():
            times = [rr.TimeColumn("time", duration=r["time"])]
            for signal in ("output", "reference", "command"):
                ent = f"mpc/{key}/{ctrl}/{signal}"
                rec.log(ent, rr.SeriesLines(names=f"{ctrl} {signal}"), static=True)
                rec.send_columns(ent, indexes=times, columns=rr.Scalars.columns(scalars=r[signal]))
    rec.flush()
    rec.disconnect()


if __name__ == "__main__":
    raise SystemExit(main())

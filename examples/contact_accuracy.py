"""How exact are usba_ctrl's body contacts and grasp holding forces? Measured against the exact
single-contact reference of tests/contact_reference.py (DOP853 shooting with the contact's arc
length and force as unknowns, sharing no code with the package).

For each case the package is run at its default node count and at each of ``--nodes``, every call
in a worker process with a time limit (``--timeout``; a call that passes it is reported as such):

- ``solve_contact`` among one disc at a few pressures: the largest force error [%] and contact
  point error [mm] over the pressures, and the observed order of convergence (the slope of
  log error against log node count, from the node counts solved at every pressure). The error of
  a node-based contact is a saw-tooth in the pressure: it follows the distance from the true
  contact to the nearest node, so at one pressure it need not fall at all as nodes are added
  (a node shared by every count can stay the nearest); the largest over the pressures is the
  figure that converges;
- the frictionless grasp's holding force (3 fingers): the error [%] at each pressure. Where a
  body contact holds the object (no dead load), the exact holding force is also the closed form
  ``N·M_p²/2EI`` of the rod's first integral, printed beside the reference.

    python examples/contact_accuracy.py [--nodes 30,60,120,240,480] [--timeout 300] [--quick] [--json]

``--quick`` measures one pressure per case and nodes 30, 60, 120. The whole run takes about
20 minutes on two cores, most of it the package at 480 nodes.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from contact_reference import PAPER_ROD, Circle, contact_sweep, grasp_reference  # noqa: E402

NODES = (30, 60, 120, 240, 480)
TIMEOUT = 300.0  # s per package call; after one, the case's other pressures at that node count are skipped


@dataclass(frozen=True)
class ContactCase:
    name: str
    disc: tuple[float, float, float]  # m
    pressures: tuple[float, ...]  # Pa
    what: str


@dataclass(frozen=True)
class GraspCase:
    name: str
    pressures: tuple[float, ...]
    fingers: int
    base_radius: float
    radius: float
    depth: float | None
    what: str


CONTACT_CASES = (
    ContactCase("disc:300,250,40", (0.3, 0.25, 0.04), (10e3, 12e3, 14e3), "the tip touches"),
    ContactCase("disc:150,200,30", (0.15, 0.2, 0.03), (14e3, 15e3, 16e3, 17e3, 18e3, 19e3, 20e3),
                "a body contact, from 11.7 kPa"),
    ContactCase("disc:-50,150,60", (-0.05, 0.15, 0.06), (19.2e3, 19.4e3, 19.6e3, 19.8e3, 20.0e3),
                "a body contact, rolled on from the tip at 19.0 kPa"),
    ContactCase("disc:0,250,40", (0.0, 0.25, 0.04), (15.9e3, 16.0e3, 16.1e3, 16.2e3),
                "a body contact on the disc's top, rolled on from the tip at 15.8 kPa"),
)
GRASP_CASES = (
    GraspCase("B 100 mm, sphere:75", (8e3, 10e3, 14e3), 3, 0.1, 0.075, None, "a body contact holds"),
    GraspCase("B 300 mm, sphere:60,110", (12e3,), 3, 0.3, 0.06, 0.11, "the tip holds"),
)


# ------------------------------------------------------------------------------------------
# the package, in a worker process
# ------------------------------------------------------------------------------------------


def _package_contact(disc: tuple[float, float, float], pressure: float, n_nodes: int | None) -> dict:
    from usba_ctrl.grasp import Disc, solve_contact

    t0 = time.perf_counter()
    kw = {} if n_nodes is None else {"n_nodes": n_nodes}
    eq = solve_contact(pressure, [Disc(*disc)], **kw)
    seconds = time.perf_counter() - t0
    total = sum(c.normal_force for c in eq.contacts)
    x = sum(c.normal_force * c.x for c in eq.contacts) / total if total > 0 else math.nan
    y = sum(c.normal_force * c.y for c in eq.contacts) / total if total > 0 else math.nan
    return {"n_nodes": int(eq.lam.shape[0]), "kinds": [c.kind for c in eq.contacts], "force": total,
            "x": x, "y": y, "seconds": seconds}


def _package_grasp(case: GraspCase, pressure: float, n_nodes: int | None) -> dict:
    from dataclasses import replace

    from usba_ctrl.grasp import Gripper, Sphere, grasp
    from usba_ctrl.model.actuator import DEFAULT_ACTUATOR

    t0 = time.perf_counter()
    kw = {} if n_nodes is None else {"n_nodes": n_nodes}
    # the reference's finger: a line (no gripping-face offset) among fingers that pass each other
    line = replace(DEFAULT_ACTUATOR, grip_face=0.0, half_thickness=0.0)
    gripper = Gripper(fingers=case.fingers, base_radius=case.base_radius, actuator=line, finger_contact=False)
    g = grasp(pressure, gripper, Sphere(case.radius, case.depth), **kw)
    return {"n_nodes": int(g.finger.lam.shape[0]), "holding_force": g.holding_force,
            "seconds": time.perf_counter() - t0}


class Worker:
    """One worker process for the package's calls; a call past ``timeout`` ends it (a new one
    takes over)."""

    def __init__(self, timeout: float):
        self.timeout = timeout
        self._pool = None

    def __call__(self, fn, *args) -> dict:
        if self._pool is None:
            self._pool = mp.get_context("spawn").Pool(1)
        job = self._pool.apply_async(fn, args)
        try:
            return job.get(self.timeout)
        except mp.TimeoutError:
            self.close()
            return {"error": f"more than {self.timeout:g} s", "timeout": True}
        except Exception as exc:  # the package's own failure is a result here
            return {"error": f"{type(exc).__name__}: {exc}"}

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


# ------------------------------------------------------------------------------------------
# measurement
# ------------------------------------------------------------------------------------------


def observed_order(nodes: list[int], errors: list[float]) -> float | None:
    """The least-squares slope of log(error) against log(node count), sign flipped (order in h)."""
    pts = [(math.log(n), math.log(e)) for n, e in zip(nodes, errors, strict=True) if e is not None and e > 0 and math.isfinite(e)]
    if len(pts) < 2:
        return None
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return -sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx


def measure_contact(case: ContactCase, nodes: tuple[int, ...], run: Worker) -> dict:
    t0 = time.perf_counter()
    refs = contact_sweep(case.pressures, Circle(*case.disc))
    ref_seconds = time.perf_counter() - t0
    rows = []
    for n in (None,) + tuple(nodes):
        per, n_used, timed_out = [], n, False
        for p, ref in zip(case.pressures, refs, strict=True):
            if timed_out:
                per.append({"pressure_kpa": p / 1e3, "failure": "skipped after a time-out"})
                continue
            got = run(_package_contact, case.disc, p, n)
            if "error" in got:
                per.append({"pressure_kpa": p / 1e3, "failure": got["error"]})
                timed_out = bool(got.get("timeout"))
                continue
            n_used = got["n_nodes"]
            (c,) = ref.contacts
            per.append({"pressure_kpa": p / 1e3, "force_error_pct": (got["force"] / c.force - 1) * 100,
                        "point_error_mm": math.hypot(got["x"] - c.x, got["y"] - c.y) * 1e3,
                        "kinds": got["kinds"], "seconds": got["seconds"]})
        ok = [q for q in per if "failure" not in q]
        rows.append({"nodes": n_used, "default": n is None,
                     "force_error_pct": max((abs(q["force_error_pct"]) for q in ok), default=None),
                     "point_error_mm": max((q["point_error_mm"] for q in ok), default=None),
                     "package_kinds": sorted({"+".join(q["kinds"]) or "none" for q in ok}),
                     "package_seconds": sum(q["seconds"] for q in ok), "solved": len(ok), "per_pressure": per})
    explicit = [r for r in rows if not r["default"] and r["solved"] == len(case.pressures)]
    return {
        "case": case.name, "what": case.what, "pressures_kpa": [p / 1e3 for p in case.pressures],
        "reference": [{"pressure_kpa": r.pressure / 1e3, "kind": r.contacts[0].kind, "force_n": r.contacts[0].force,
                       "x_mm": r.contacts[0].x * 1e3, "y_mm": r.contacts[0].y * 1e3, "s_mm": r.contacts[0].s * 1e3}
                      for r in refs],
        "reference_seconds": ref_seconds,
        "rows": rows,
        # from the node counts solved at every pressure
        "force_order": observed_order([r["nodes"] for r in explicit], [r["force_error_pct"] for r in explicit]),
        "point_order": observed_order([r["nodes"] for r in explicit], [r["point_error_mm"] for r in explicit]),
    }


def measure_grasp(case: GraspCase, nodes: tuple[int, ...], run: Worker) -> list[dict]:
    out = []
    for p in case.pressures:
        t0 = time.perf_counter()
        ref = grasp_reference(p, fingers=case.fingers, base_radius=case.base_radius, radius=case.radius,
                              depth=case.depth)
        ref_seconds = time.perf_counter() - t0
        mp_ = p * PAPER_ROD.a_in * PAPER_ROD.e0
        closed = case.fingers * mp_**2 / (2 * PAPER_ROD.ei)
        rows = []
        for n in (None,) + tuple(nodes):
            got = run(_package_grasp, case, p, n)
            if "error" in got:
                rows.append({"nodes": n, "default": n is None, "error_pct": None, "failure": got["error"]})
                continue
            rows.append({"nodes": got["n_nodes"], "default": n is None, "holding_force_n": got["holding_force"],
                         "error_pct": (got["holding_force"] / ref.holding_force - 1) * 100,
                         "package_seconds": got["seconds"]})
        explicit = [r for r in rows if not r["default"]]
        out.append({
            "case": case.name, "what": case.what, "pressure_kpa": p / 1e3,
            "reference_holding_force_n": ref.holding_force, "reference_delta_mm": ref.delta * 1e3,
            "reference_contact": ref.state.kinds[0] if ref.state.kinds else "none",
            "closed_form_n": closed if ref.state.kinds == ("body",) else None,
            "reference_seconds": ref_seconds, "reference_notes": list(ref.notes), "rows": rows,
            "order": observed_order([r["nodes"] for r in explicit], [abs(r["error_pct"]) if r["error_pct"] is not None
                                                                     else None for r in explicit]),
        })
    return out


def measure(nodes: tuple[int, ...] = NODES, timeout: float = TIMEOUT, quick: bool = False) -> dict:
    """Every case at every node count: the result as plain data (the ``--json`` object)."""
    contact_cases, grasp_cases = CONTACT_CASES, GRASP_CASES
    if quick:
        contact_cases = tuple(ContactCase(c.name, c.disc, c.pressures[-1:], c.what) for c in contact_cases)
        grasp_cases = tuple(GraspCase(g.name, g.pressures[:1], g.fingers, g.base_radius, g.radius, g.depth, g.what)
                            for g in grasp_cases)
    run = Worker(timeout)
    t0 = time.perf_counter()
    try:
        contacts = [measure_contact(c, nodes, run) for c in contact_cases]
        grasps = [row for g in grasp_cases for row in measure_grasp(g, nodes, run)]
    finally:
        run.close()
    return {"nodes": list(nodes), "timeout_s": timeout, "contacts": contacts, "grasps": grasps,
            "seconds": time.perf_counter() - t0}


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def _f(v, fmt: str, width: int) -> str:
    return f"{'—':>{width}}" if v is None else format(v, f"{width}{fmt}")


def report_text(result: dict) -> str:
    """The measurement as a text table."""
    lines = ["solve_contact among one disc: the largest error over the pressures", ""]
    for c in result["contacts"]:
        lines.append(f"{c['case']}: {c['what']}  [reference {c['reference_seconds']:.1f} s]")
        lines.append("  reference: " + ", ".join(f"{r['pressure_kpa']:g} kPa {r['kind']} {r['force_n']:.5g} N "
                                                 f"at s {r['s_mm']:.1f} mm" for r in c["reference"]))
        lines.append(f"  {'nodes':>6} {'force err %':>12} {'point err mm':>13} {'solved':>7} {'package contact':>16} "
                     f"{'time s':>8}")
        for r in c["rows"]:
            label = f"{r['nodes']}{'*' if r['default'] else ''}"
            fails = sorted({q["failure"] for q in r["per_pressure"] if "failure" in q})
            lines.append(f"  {label:>6} {_f(r['force_error_pct'], '.3g', 12)} {_f(r['point_error_mm'], '.3g', 13)} "
                         f"{r['solved']:>3}/{len(c['pressures_kpa']):<3} {','.join(r['package_kinds']):>16} "
                         f"{r['package_seconds']:8.2f}" + (f"  failed: {'; '.join(fails)}" if fails else ""))
        lines.append(f"  observed order: force {_f(c['force_order'], '.2f', 0)}, point {_f(c['point_order'], '.2f', 0)}")
        lines.append("")
    lines += ["grasp holding force, frictionless: the package's error against the reference", ""]
    for g in result["grasps"]:
        closed = f", closed form N·M_p²/2EI {g['closed_form_n']:.6g} N" if g["closed_form_n"] is not None else ""
        lines.append(f"{g['case']} at {g['pressure_kpa']:g} kPa, {g['what']}: reference {g['reference_holding_force_n']:.6g} N "
                     f"at δ {g['reference_delta_mm']:.2f} mm ({g['reference_contact']}){closed}  "
                     f"[reference {g['reference_seconds']:.1f} s]")
        lines.append("  " + "  ".join(
            f"{r['nodes']}{'*' if r['default'] else ''}: "
            + (f"{r['error_pct']:+.3g} %" if r["error_pct"] is not None else f"failed ({r['failure']})")
            for r in g["rows"]) + f"   order {_f(g['order'], '.2f', 0)}")
    lines += ["", "* the package's default node count", f"total {result['seconds']:.0f} s"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", default=",".join(map(str, NODES)), help="node counts, comma-separated")
    ap.add_argument("--timeout", type=float, default=TIMEOUT, help="seconds per package call")
    ap.add_argument("--quick", action="store_true", help="one pressure per case")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    nodes = tuple(int(v) for v in args.nodes.split(",") if v.strip())
    if args.quick and args.nodes == ",".join(map(str, NODES)):
        nodes = (30, 60, 120)
    result = measure(nodes, args.timeout, args.quick)
    print(json.dumps(result) if args.json else report_text(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What ``usba-ctrl grasp`` writes: the table against pressure, the rerun recording and the figure.

The grasps are computed by :mod:`usba_ctrl.contact.grasp` (one loading path per object size);
this module runs them over the table's sizes and pressures, and tabulates, records and draws them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..contact.grasp import GRASP_NODES, Grasp, GraspObject, Gripper, centre_depth, grasp_from_point, grasp_path
from ..output.tables import rows_csv

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from ..output.recording import RunSummary


def grasp_table(gripper: Gripper, objects: Sequence[GraspObject], pressures: Sequence[float], *, mu: float = 0.0,
                weight: float = 0.0, n_nodes: int = GRASP_NODES, progress: Callable[[str], None] | None = None
                ) -> tuple[list[dict[str, object]], list[Grasp]]:
    """One row per object size and pressure (increasing, one loading path per size): holding
    force, contact forces and the finger's shape figures (mm, N, kPa)."""
    say = progress or (lambda _m: None)
    rows, grasps = [], []
    for obj in objects:
        for p, point in grasp_path(gripper, obj, pressures, mu=mu, n_nodes=n_nodes):
            g = grasp_from_point(gripper, obj, p, point, mu, weight)
            grasps.append(g)
            eq = g.finger
            normals = [ct.normal_force for ct in eq.contacts]
            rows.append({
                "radius_mm": obj.r * 1e3, "depth_mm": centre_depth(obj) * 1e3, "pressure_kpa": p / 1e3,
                "holding_force_n": g.holding_force, "max_resistance_n": g.max_resistance,
                "max_contact_force_n": g.max_contact_force, "contacts": len(eq.contacts),
                "total_normal_force_n": float(sum(normals)),
                "tip_x_mm": eq.tip_x * 1e3, "tip_y_mm": eq.tip_y * 1e3, "tip_angle_deg": math.degrees(eq.tip_angle),
                "crosses_axis": g.crosses_axis, "escaped": g.escaped,
            })
            say(f"R {obj.r * 1e3:g} mm, {p / 1e3:.4g} kPa: holding {g.holding_force:.4g} N, "
                f"largest contact {g.max_contact_force:.4g} N")
    return rows, grasps


def table_csv(rows: Sequence[dict[str, object]]) -> str:
    """CSV text of :func:`grasp_table` rows (NaN as an empty cell)."""
    return rows_csv(rows)


def _circle(xc: float, yc: float, r: float, n: int = 97) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, n)
    return np.column_stack([xc + r * np.cos(t), yc + r * np.sin(t)])


def _section(x: np.ndarray, y: np.ndarray, b: float, side: float) -> np.ndarray:
    """Points of a finger's frame (x down the axis, y towards it, clamp at ``b`` from it) in the
    gripper's section: across the axis (the finger on ``side`` −1, its mirror on +1), height
    (the base plane at 0, down negative) [m]."""
    return np.column_stack([side * (b - np.asarray(y, dtype=float)), -np.asarray(x, dtype=float)])


def log_grasps(path: str | os.PathLike[str], grasps: Sequence[Grasp], *, summary: RunSummary | None = None) -> Path:
    """A rerun recording of grasps, drawn as the gripper's section through one finger's plane:
    the finger, its mirror across the axis (the opposite finger, or the others rotated into the
    plane), the axis and base plane, the contacts, and the object as a filled disc; one sweep per
    object size (one colour each), a row per pressure. The pull test's resistance against the
    object's travel is a plot on its own timeline, ``pull_um``.

    A table (several pressures) also records the holding and contact forces and the finger's tip
    angle against pressure; a single grasp opens on ``pull_um``, its figures in the summary
    text (``summary``).
    """
    from ..output.recording import CurveSet, Drawing, Series, actuator_properties, write_recording

    by_size: dict[tuple[str, float], list[Grasp]] = {}
    for g in grasps:
        by_size.setdefault((g.obj.kind, g.obj.r), []).append(g)
    single = len(grasps) == 1
    g0 = grasps[0]
    b = g0.gripper.base_radius
    opposite = g0.gripper.layout == "opposed" or g0.gripper.fingers % 2 == 0
    mirror_label = "the opposite finger" if opposite else "the other fingers, rotated into this plane"
    curves, drawings, series = [], [], []
    depths = [0.0]
    for (kind, r), gs in by_size.items():
        sweep = f"{kind} R{r * 1e3:g}mm"
        rows = np.arange(len(gs))
        pressure = np.array([g.pressure for g in gs])
        fingers = [_section(g.finger.x, g.finger.y, b, -1.0) for g in gs]
        tips = np.array([f[-1] for f in fingers])
        scalars = {} if single else {
            "holding_force_n": np.array([g.holding_force for g in gs]),
            "max_contact_force_n": np.array([g.max_contact_force for g in gs]),
            "normal_force_n": np.array([sum(ct.normal_force for ct in g.finger.contacts) for g in gs]),
            "tangential_force_n": np.array([sum(ct.tangential_force for ct in g.finger.contacts) for g in gs]),
            "tip_angle_deg": np.array([math.degrees(g.finger.tip_angle) for g in gs]),
        }
        curves.append(CurveSet("finger", sweep, rows, pressure, fingers, tips, scalars))
        drawings.append(Drawing(f"gripper/mirrored/{sweep}", mirror_label, strips=[[_section(g.finger.x, g.finger.y, b, 1.0)]
                                for g in gs], sweep=sweep, rows=rows, pressure_pa=pressure))
        contacts = [np.array([[side * (b - ct.y), -ct.x, 0.003] for ct in g.finger.contacts for side in (-1.0, 1.0)])
                    .reshape(-1, 3) for g in gs]
        drawings.append(Drawing(f"gripper/contacts/{sweep}", "contacts", discs=contacts, sweep=sweep, shade=-0.7,
                                rows=rows, pressure_pa=pressure))
        d0 = centre_depth(gs[0].obj)
        drawings.append(Drawing(f"object/{sweep}", f"{kind}, R {r * 1e3:g} mm", strips=[[_circle(0.0, -d0, r)]],
                                discs=[np.array([[0.0, -d0, r]])], label_at=(0.0, -d0), behind=True, sweep=sweep))
        depths += [d0 + r] + [float(np.max(g.finger.x)) for g in gs]
        for i, g in enumerate(gs):
            um = np.rint(np.array([p.delta for p in g.pull]) * 1e6).astype(np.int64)
            keep = np.r_[um[1:] != um[:-1], True] if len(um) else np.zeros(0, dtype=bool)  # the last of equal steps
            shade = 0.0 if len(gs) == 1 else 0.45 - 0.9 * i / (len(gs) - 1)  # darker with pressure
            series.append(Series("resistance_n", sweep, f"{g.pressure / 1e3:g}kPa", "pull_um", um[keep],
                                 np.array([p.resistance for p in g.pull])[keep], shade=shade))
    low = -max(depths) - 0.02
    drawings.append(Drawing("gripper/axis", "gripper axis", strips=[[np.array([[0.0, 0.02], [0.0, low]])]],
                            label_at=(0.0, low)))
    drawings.append(Drawing("gripper/base", f"base plane, clamps at ±{b * 1e3:g} mm",
                            strips=[[np.array([[-b - 0.02, 0.0], [b + 0.02, 0.0]])]], label_at=(-b, 0.012)))
    props = {"command": "grasp", "fingers": g0.gripper.fingers, "layout": g0.gripper.layout,
             "base_radius_mm": b * 1e3, "mu": g0.mu, "object_weight_n": g0.weight,
             **actuator_properties(g0.gripper.actuator)}
    return write_recording(path, "grasp", curves, (), {}, properties=props, drawings=drawings, series=series,
                           summary=summary, timeline="pull_um" if single else "pressure_pa",
                           also_at={"pull_um": 0} if single else None)


def grasp_figure(g: Grasp) -> Figure:
    """The grasp in the plane through the axis and a finger (the opposite finger mirrored, as a
    radial gripper's section shows it), and the pull test: the fingers' axial force on the object
    against its travel, with the weight and the holding force."""
    from ..output.plots import new_figure

    fig, (ax, bx) = new_figure(2, size=(10.0, 4.6))
    b = g.gripper.base_radius
    eq = g.finger
    # the axis is vertical, depth down; a finger's frame has x down the axis and y towards it
    for side in (1, -1):
        ax.plot(side * (eq.y - b) * 1e3, -eq.x * 1e3, color="tab:blue", lw=2, label="finger" if side == 1 else None)
    d0 = centre_depth(g.obj)
    t = np.linspace(0, 2 * math.pi, 200)
    ax.fill(g.obj.r * np.cos(t) * 1e3, (-d0 + g.obj.r * np.sin(t)) * 1e3, color="tab:orange", alpha=0.35,
            label=f"{g.obj.kind}, R {g.obj.r * 1e3:g} mm")
    for ct in eq.contacts:
        fx, fy = ct.force
        for side in (1, -1):
            px, py = side * (ct.y - b) * 1e3, -ct.x * 1e3
            ax.annotate("", xy=(px - side * fy * 40, py + fx * 40), xytext=(px, py),
                        arrowprops={"arrowstyle": "<-", "color": "tab:red"})
    ax.axhline(0.0, color="0.4", lw=1)
    ax.axvline(0.0, color="0.7", lw=0.8, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("across the axis [mm]")
    ax.set_ylabel("height [mm] (base plane at 0)")
    ax.set_title(f"{g.gripper.fingers} fingers at {g.pressure / 1e3:.4g} kPa, mu {g.mu:g}")
    ax.legend(loc="lower left", fontsize=8)
    d = np.array([p.delta for p in g.pull]) * 1e3
    r = np.array([p.resistance for p in g.pull])
    bx.plot(d, r, color="tab:blue", label="fingers' axial force")
    bx.axhline(g.weight, color="0.4", ls="--", lw=1, label="weight in water")
    bx.axhline(g.max_resistance, color="tab:green", ls=":", lw=1,
               label=f"holding {g.holding_force:.3g} N beyond the weight")
    bx.set_xlabel("object pulled down the axis [mm]")
    bx.set_ylabel("force on the object, up the axis [N]")
    bx.set_title("pull test")
    bx.legend(fontsize=8)
    return fig

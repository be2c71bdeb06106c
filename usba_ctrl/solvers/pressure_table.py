"""The one-finger pressure table: the loading path tabulated at given pressures, events included.

For a controller's lookup table (``usba-ctrl inverse --table``): each row is a state of the
inverse model's branch (:mod:`usba_ctrl.solvers.branch`) with its pressure derivatives. (The
multi-finger gripper's table is the grasp table, :mod:`usba_ctrl.commands.grasp`.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..errors import UsageError
from ..model.actuator import Actuator
from ..model.equilibrium import HANGING
from ..output.tables import rows_csv
from .branch import Sample, branch, check_finite, check_p_max, load_case, state_at

TABLE_COLUMNS = ("pressure_kpa", "mode", "tip_x_mm", "tip_y_mm", "tip_angle_deg", "length_mm",
                 "dtip_x_dp_mm_per_kpa", "dtip_y_dp_mm_per_kpa", "dtip_angle_dp_deg_per_kpa")
CONTACT_COLUMNS = ("force_n", "dforce_dp_n_per_kpa")
EVENTS = ("contact_onset", "lift_off", "fold", "snap", "branch_end")


def pressure_table(act: Actuator, pressures: Sequence[float], contact_dy: float | None = None, *,
                load: float = 0.0, load_dir: float = HANGING, gravity_dir: float | None = HANGING,
                p_max: float | None = None, include_events: bool = True) -> list[dict[str, object]]:
    """The loading path tabulated at ``pressures`` [Pa], for a controller's lookup table.

    Each row (public units) has :data:`TABLE_COLUMNS` — pressure, ``mode`` (``free``/``contact``),
    tip pose and its pressure derivatives — then with a plane :data:`CONTACT_COLUMNS` (the grip
    force, 0 while free, and its rate), and last ``event`` (empty on the rows asked for). With
    ``include_events``, rows are added at the exact pressures of the loading path's events up to
    the highest pressure asked for (:data:`EVENTS`): ``contact_onset`` (the contact side, ``R = 0``
    and its rate), ``lift_off``, ``fold`` (the last state before a snap-through; its rates are
    unbounded, left empty) and ``snap`` (the state it snaps to), and ``branch_end`` where a contact
    branch ends: above it the forward model has no state and no rows are given. Rows are in
    pressure order. The range considered is ``[0, max(p_max, max(pressures))]``.
    """
    ps = sorted(float(check_finite("pressure", p)) for p in pressures)
    if any(p < 0 for p in ps):
        raise UsageError("pressures must not be negative")
    top = check_p_max(act, p_max)
    if ps and ps[-1] > top:
        top = ps[-1]
    dy = None if contact_dy is None else check_finite("contact_dy", contact_dy)
    b = branch(act, load_case(load, load_dir, gravity_dir, dy), top)
    rows: list[tuple[float, int, Sample, str]] = [(p, 0, state_at(b, p), "") for p in ps if p <= b.p_end]
    if include_events and ps:
        for k, end in enumerate(b.ends):
            last = b.pieces[k][-1]
            if last.pressure > ps[-1] and end != "branch_end":
                break
            if end == "touch":
                rows.append((last.pressure, 1, b.pieces[k + 1][0], "contact_onset"))
            elif end == "lift":
                rows.append((last.pressure, 1, b.pieces[k + 1][0], "lift_off"))
            elif end == "fold":
                rows.append((last.pressure, 1, last, "fold"))
                nxt = b.pieces[k + 1][0]
                if nxt.pressure <= ps[-1]:
                    rows.append((nxt.pressure, 2, nxt, "snap"))
            elif end == "branch_end" and ps[-1] > last.pressure:
                rows.append((last.pressure, 1, last, "branch_end"))
    rows.sort(key=lambda r: (r[0], r[1]))
    return [_row(s, dy is not None, event) for _, _, s, event in rows]


def _row(s: Sample, plane: bool, event: str) -> dict[str, object]:
    row: dict[str, object] = {
        "pressure_kpa": s.pressure / 1e3, "mode": s.mode,
        "tip_x_mm": float(s.out[1]) * 1e3, "tip_y_mm": float(s.out[2]) * 1e3,
        "tip_angle_deg": math.degrees(s.out[3]), "length_mm": float(s.out[4]) * 1e3,
        "dtip_x_dp_mm_per_kpa": float(s.dout[1]) * 1e6, "dtip_y_dp_mm_per_kpa": float(s.dout[2]) * 1e6,
        "dtip_angle_dp_deg_per_kpa": math.degrees(s.dout[3]) * 1e3,
    }
    if plane:
        row["force_n"] = max(s.q("force"), 0.0)
        row["dforce_dp_n_per_kpa"] = s.dq("force") * 1e3
    row["event"] = event
    return row


def table_csv(rows: Sequence[dict[str, object]]) -> str:
    """CSV text of :func:`pressure_table` rows (NaN as an empty cell; the header alone without rows)."""
    return rows_csv(rows, TABLE_COLUMNS)

"""Multi-finger grasps of a sphere or a cylinder: the fingers' states, the holding force and the
pressure for a safe grasp (docs/grasping.md).

Geometry. ``N`` identical fingers hang from the base plane at the radius ``B`` around the
gripper's axis, pointing down it, each bending towards the axis in its own plane: radially
(planes through the axis, ``N ≥ 2``) or as an opposed pair (``N = 2``, one plane). The object is
centred on the axis at the depth ``D`` of its centre below the base plane; gravity acts down the
axis. In a finger's frame (``x`` down the axis from its clamp, ``y`` towards the axis) the object
is the disc of centre ``(D, B)`` and radius ``R``: a sphere's great circle, or the section of a
cylinder whose axis is normal to the fingers' plane (an opposed pair only).

Symmetry. The fingers are identical and placed symmetrically, so they share one state and the
object only moves along the axis: its equilibrium across the axis holds by symmetry. One finger
is solved (:mod:`usba_ctrl.contact.body`) and its axial force counted ``N`` times.

The finger has a section. An object touches its gripping face, ``c`` (the actuator's
``grip_face``) from the neutral axis: for the neutral axis the object is the disc of radius
``R + c``. Neighbouring fingers meet near the axis: by symmetry each presses on the plane
half-way to its neighbour, which in its own frame is the wall ``y = B − max(c, a/sin(π/N))``
(``a`` the actuator's ``half_thickness``; an opposed pair meets face to face, ``y = B − c``),
frictionless whatever ``μ`` (mirror-image points do not slide on each other). The base plane
(the palm, ``x = 0`` beside the clamp) is a contact object too, with the object's ``μ``.

Holding force. From the grasp at a pressure (the object held at its depth while the fingers
close on it, friction acting along that path), the object is pulled down the axis in steps; the
fingers follow, sticking or slipping. The axial force the fingers exert on the object,
``R(δ)``, is followed until the object is free; the holding force is ``max R(δ) − W``, the
largest pull beyond the object's weight in water ``W`` the grasp resists (zero if it cannot
even hold ``W``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import DEFAULT_ACTUATOR, Actuator
from ..model.equilibrium import Condition
from .body import ContactEquilibrium, PathPoint, _runs, advance, check_mu, equilibrium, start_point
from .objects import Disc, HalfPlane

LAYOUTS = ("radial", "opposed")
PULL_STEP = 2e-3  # m: the largest step of the object in the pull test with friction (its slip's resolution)
PULL_STEP_FRICTIONLESS = 6e-3  # m: without friction the state does not depend on the path, only on δ
PEAK_TOL = 2e-5  # m: the pull's largest resistance is located to this travel
RELEASE_STEP = 1e-3  # m: the smallest pull step once the fingers no longer carry the object
# Nodes per finger in a grasp: with contact between the nodes the holding force is within 1e-5 of
# the exact one at 60 (docs/grasping.md); every function takes n_nodes to refine.
GRASP_NODES = 60  # = the CLI's --nodes default
PRESSURE_STEP = 2e3  # Pa: the inverse's first pressure, and its step while nothing holds
HOLD_TOL = 5e-3  # the inverse's answer holds at most this fraction above its target (its pressure ~half that)


@dataclass(frozen=True)
class Sphere:
    """A sphere of radius ``r`` [m] centred on the axis, its centre ``depth`` [m] below the base
    plane (default ``r``: its top touches the base plane)."""

    r: float
    depth: float | None = None
    kind = "sphere"

    def __post_init__(self) -> None:
        _check_round(self)


@dataclass(frozen=True)
class Cylinder:
    """A cylinder of radius ``r`` [m] whose axis is normal to the fingers' plane (an opposed
    pair), crossing the gripper's axis ``depth`` [m] below the base plane (default ``r``)."""

    r: float
    depth: float | None = None
    kind = "cylinder"

    def __post_init__(self) -> None:
        _check_round(self)


GraspObject = Sphere | Cylinder


def _check_round(obj) -> None:
    if not (isinstance(obj.r, (int, float)) and math.isfinite(obj.r) and obj.r > 0):
        raise UsageError(f"the {obj.kind}'s radius must be a positive number, got {obj.r!r}")
    if obj.depth is not None:
        if not (isinstance(obj.depth, (int, float)) and math.isfinite(obj.depth)):
            raise UsageError(f"the {obj.kind}'s depth must be a finite number, got {obj.depth!r}")
        if obj.depth < obj.r:
            raise UsageError(f"the {obj.kind} ({obj.r * 1e3:g} mm radius, centre {obj.depth * 1e3:g} mm deep) "
                             "overlaps the base plane")


def centre_depth(obj: GraspObject) -> float:
    """The depth of the object's centre below the base plane [m]."""
    return obj.r if obj.depth is None else obj.depth


@dataclass(frozen=True)
class Gripper:
    """``fingers`` copies of ``actuator`` at ``base_radius`` [m] around the axis, ``layout``
    ``"radial"`` or ``"opposed"`` (two fingers in one plane). With ``finger_contact`` (default)
    neighbouring fingers meet near the axis (:attr:`wall`); without it they pass each other
    (interleaved fingers)."""

    fingers: int = 3
    base_radius: float = 0.1
    layout: str = "radial"
    actuator: Actuator = DEFAULT_ACTUATOR
    finger_contact: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.fingers, int) or isinstance(self.fingers, bool) or self.fingers < 2:
            raise UsageError(f"a gripper needs at least 2 fingers, got {self.fingers!r}")
        if not (isinstance(self.base_radius, (int, float)) and math.isfinite(self.base_radius) and self.base_radius > 0):
            raise UsageError(f"the base radius must be a positive number, got {self.base_radius!r}")
        if self.layout not in LAYOUTS:
            raise UsageError(f"unknown layout {self.layout!r} (choose from {', '.join(LAYOUTS)})")
        if self.layout == "opposed" and self.fingers != 2:
            raise UsageError("an opposed pair has 2 fingers")
        a = self.actuator.half_thickness
        if self.finger_contact and self.fingers > 2 and self.base_radius * math.sin(math.pi / self.fingers) <= a:
            fit = max(2, int(math.pi / math.asin(min(1.0, a / self.base_radius)))) if a < self.base_radius else 2
            raise UsageError(f"{self.fingers} fingers {2 * a * 1e3:g} mm wide do not fit side by side on a "
                             f"{self.base_radius * 1e3:g} mm radius (at most {fit})")

    @property
    def wall(self) -> float | None:
        """Where a finger meets its neighbours, as the wall ``y`` [m] of its own frame (``None``
        without finger contact): ``B − max(c, a/sin(π/N))``, ``B − c`` for two fingers."""
        if not self.finger_contact:
            return None
        c, a = self.actuator.grip_face, self.actuator.half_thickness
        reach = c if self.fingers == 2 else max(c, a / math.sin(math.pi / self.fingers))
        return self.base_radius - reach


@dataclass(frozen=True)
class PullPoint:
    """One step of the pull test: the object's travel ``delta`` [m], the axial force ``resistance``
    [N] all fingers exert on it (positive up the axis, against the pull), the touching nodes of a
    finger and its largest contact force [N] (a run of touching nodes, normal and tangential), and
    whether the finger's tip is among them."""

    delta: float
    resistance: float
    contacts: int
    max_force: float = 0.0
    at_tip: bool = False


@dataclass(frozen=True)
class Grasp:
    """A grasp at one pressure (SI): one finger's state (all share it), the holding force and the
    pull test behind it.

    ``holding_force`` is the largest pull beyond the weight the grasp resists (≥ 0);
    ``max_resistance`` the largest axial force of the fingers on the object during the pull;
    ``max_contact_force`` the largest contact force (normal and tangential together) while the
    grasp carries the object's weight (:meth:`contact_force_at`);
    ``crosses_axis`` whether a finger reaches past the gripper's axis (possible only without
    finger contact, where the fingers pass each other). The finger's contacts are with the
    objects of :func:`finger_objects`: the object, the wall between fingers, the palm.
    """

    gripper: Gripper
    obj: GraspObject
    pressure: float
    mu: float
    weight: float
    finger: ContactEquilibrium
    holding_force: float
    max_resistance: float
    max_contact_force: float
    pull: tuple[PullPoint, ...]
    crosses_axis: bool
    escaped: bool
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def holds_weight(self) -> bool:
        return self.max_resistance >= self.weight

    @property
    def held_by(self) -> str:
        """What holds the object at the pull's peak: ``"tip"``, ``"body"`` or ``"nothing"``."""
        peak = max(self.pull, key=lambda p: p.resistance)
        return "nothing" if peak.contacts == 0 else ("tip" if peak.at_tip else "body")

    @property
    def fingers_pressed(self) -> bool:
        """Whether neighbouring fingers press on each other at rest (the wall of :func:`finger_objects`)."""
        return any(ct.obj == 1 for ct in self.finger.contacts)

    def contact_force_at(self, load: float) -> float:
        """The largest contact force [N] on the way to carrying ``load`` [N] down the axis: over the
        pull until the fingers' resistance first reaches ``load`` (all of it if it never does)."""
        worst = 0.0
        for p in self.pull:
            worst = max(worst, p.max_force)
            if p.resistance >= load:
                break
        return worst

    def summary(self) -> dict[str, object]:
        """The ``grasp --json`` keys (mm, N, kPa)."""
        return {
            "pressure_kpa": self.pressure / 1e3,
            "holding_force_n": self.holding_force,
            "max_contact_force_n": self.max_contact_force,
            "max_resistance_n": self.max_resistance,
            "holds_weight": self.holds_weight,
            "mu": self.mu,
            "object_weight_n": self.weight,
            "crosses_axis": self.crosses_axis,
            "held_by": self.held_by,
            "fingers_pressed": self.fingers_pressed,
            "fingers": [{"finger": i, "angle_deg": 360.0 * i / self.gripper.fingers,
                         "tip_x_mm": self.finger.tip_x * 1e3, "tip_y_mm": self.finger.tip_y * 1e3,
                         "contacts": [{**ct.as_dict(), "with": WITH[ct.obj]} for ct in self.finger.contacts]}
                        for i in range(self.gripper.fingers)],
            "notes": list(self.notes),
        }


def finger_disc(gripper: Gripper, obj: GraspObject, delta: float = 0.0) -> Disc:
    """The object's section in a finger's frame, moved ``delta`` [m] down the axis, grown by the
    gripping face's offset (what the neutral axis cannot enter)."""
    return Disc(centre_depth(obj) + delta, gripper.base_radius, obj.r + gripper.actuator.grip_face)


WITH = ("object", "finger", "palm")  # what each of finger_objects' objects is


def finger_objects(gripper: Gripper, obj: GraspObject) -> tuple[Disc, HalfPlane, HalfPlane]:
    """A finger's contact objects: the object's disc (:func:`finger_disc`), the wall where it
    meets its neighbours (a plane far beyond the axis without finger contact, so that the
    unknowns keep their layout) and the palm."""
    wall = gripper.wall if gripper.wall is not None else gripper.base_radius + 10 * gripper.actuator.l0
    return (finger_disc(gripper, obj), HalfPlane(0.0, wall, 0.0), HalfPlane(0.0, 0.0, math.pi / 2, facing=(1.0, 0.0)))


def finger_mu(mu: float) -> tuple[float, float, float]:
    """Friction at the object, the wall between fingers (none: mirror-image points do not slide on
    each other) and the palm."""
    return (mu, 0.0, mu)


def check(gripper: Gripper, obj: GraspObject, mu: float, weight: float) -> None:
    """Raise :class:`UsageError` for a grasp that cannot be set up."""
    if not isinstance(obj, (Sphere, Cylinder)):
        raise UsageError("the object must be a Sphere or a Cylinder")
    if isinstance(obj, Cylinder) and gripper.layout != "opposed" and gripper.fingers != 2:
        raise UsageError("a cylinder is grasped by an opposed pair (2 fingers): its section in a radial "
                         "gripper's other planes is not a disc")
    gap = gripper.base_radius - gripper.actuator.grip_face
    if obj.r >= gap:
        raise UsageError(f"the {obj.kind} ({2 * obj.r * 1e3:g} mm across) is wider than the gap between the fingers "
                         f"({2 * gap * 1e3:g} mm between their gripping faces)")
    check_mu(mu)
    if not (isinstance(weight, (int, float)) and math.isfinite(weight)):
        raise UsageError(f"the object's weight must be a finite number, got {weight!r}")


def check_pressure(gripper: Gripper, pressure: float) -> None:
    """Raise :class:`UsageError` unless ``pressure`` [Pa] is finite, ≥ 0 and within the actuator's
    working ceiling (``p_max``, 30 kPa by default)."""
    if not (isinstance(pressure, (int, float)) and math.isfinite(pressure) and pressure >= 0):
        raise UsageError(f"the pressure must be a finite number ≥ 0, got {pressure!r}")
    ceiling = gripper.actuator.p_max_or_default
    if pressure > ceiling:
        raise UsageError(f"{pressure / 1e3:.4g} kPa is above the actuator's working ceiling of {ceiling / 1e3:.4g} kPa "
                         "(p_max_kpa of its actuator file)")


def _condition(pressure: float) -> Condition:
    return Condition(pressure, 0.0, -math.pi / 2, None, 0.0)  # gravity down the axis: the finger's +x


def _axial_force(gripper: Gripper, p: PathPoint) -> tuple[float, int, float, bool]:
    """The axial force all fingers exert on the object (up the axis, the finger frame's −x: the
    object feels −f of each node force f), the touching nodes of a finger and its largest contact
    force (a run of neighbouring touching nodes, as the reported contacts)."""
    m = (p.u.size - 3) // (p.xy.shape[1] * len(WITH))
    lam = p.u[3:].reshape(p.xy.shape[1], len(WITH), m)[:, 0, :]  # the object's forces alone
    ln = np.where(lam[:, 0] > 0, lam[:, 0], 0.0)
    lt = np.where(ln > 0, lam[:, 1], 0.0) if m == 2 else np.zeros_like(ln)
    at = p.where[:, 0, 1:].T if p.where is not None else p.xy  # where the object's forces act
    d = at - p.op[:2, None]
    nx, ny = d / np.hypot(d[0], d[1])
    worst = max((math.hypot(float(ln[r].sum()), float(lt[r].sum())) for r in _runs(np.nonzero(ln)[0])), default=0.0)
    return float(gripper.fingers * np.sum(ln * nx - lt * ny)), int(np.count_nonzero(ln)), worst, bool(ln[-1] > 0)


def grasp_path(gripper: Gripper, obj: GraspObject, pressures: Sequence[float], *, mu: float = 0.0,
               n_nodes: int = GRASP_NODES) -> list[tuple[float, PathPoint]]:
    """The fingers' loading path closing on the object held at its depth: ``(pressure, point)``
    at each of ``pressures`` (increasing)."""
    act = gripper.actuator
    objs = finger_objects(gripper, obj)
    point = start_point(act, _condition(0.0), objs, mu=finger_mu(mu), n_nodes=n_nodes)
    out = []
    for p in pressures:
        point = advance(act, _condition(p), objs, point, float(p), mu=finger_mu(mu), n_nodes=n_nodes)
        out.append((float(p), point))
    return out


def pull_test(gripper: Gripper, obj: GraspObject, pressure: float, point: PathPoint, *, mu: float = 0.0,
              weight: float = 0.0, step: float | None = None, max_travel: float | None = None, refine: bool = True
              ) -> tuple[list[PullPoint], bool, str | None]:
    """Pull the object down the axis from the grasp ``point`` until it is free.

    While nothing touches, the fingers do not move: the object is carried straight to its next
    contact, and it is free once no node of the finger lies below it. The pull goes in steps of
    at most ``step`` (:data:`PULL_STEP` with friction, :data:`PULL_STEP_FRICTIONLESS` without); with
    ``refine`` its largest resistance is then located to :data:`PEAK_TOL`
    (:func:`_refine_peak`). Returns the pull points (in order of travel), whether the object
    escaped (past every finger, or released by a snap once the fingers no longer carry its weight
    ``weight``), and a note if the path ended otherwise (a snap while the fingers still carry the
    object that cannot be followed, or the travel limit, by default the finger's length plus the
    object's diameter).
    """
    act = gripper.actuator
    cond = _condition(pressure)
    objs = finger_objects(gripper, obj)
    n_nodes = point.xy.shape[1]
    d0 = centre_depth(obj)
    limit = max_travel if max_travel is not None else act.l0 + 2 * obj.r
    step = step if step is not None else (PULL_STEP if mu > 0 else PULL_STEP_FRICTIONLESS)
    pts = [PullPoint(0.0, *_axial_force(gripper, point))]
    states = [point]

    def to_touch(p: PathPoint) -> PathPoint | None:
        """The state carried (fingers unmoved) to half a step before the object's next contact;
        ``None`` if nothing of the finger lies below the object."""
        ahead = _travel_to_touch(p.xy, p.op[0], gripper.base_radius, objs[0].r)
        if ahead is None or p.op[0] - d0 + ahead >= limit:
            return None
        jump = max(0.0, ahead - 0.5 * step)
        if jump == 0.0:
            return p
        op = p.op.copy()
        op[0] += jump
        return PathPoint(p.u, p.pressure, op, p.xy, p.iterations, p.residual)

    if pts[0].contacts == 0:  # the fingers may touch each other or the palm
        nxt = to_touch(point)
        if nxt is None:
            return pts, True, None  # nothing of the finger lies below the object
        if nxt is not point:
            point = nxt
            pts.append(PullPoint(float(point.op[0] - d0), 0.0, 0))
            states.append(point)

    free = pushed = switch = False  # pushed: the last state lets go (below), which sets the smallest step

    def lets_go() -> bool:
        """Whether the fingers no longer carry the object's weight at the last state, past the
        largest resistance."""
        last = pts[-1].resistance
        return last < weight and last < max(q.resistance for q in pts)

    def record(p: PathPoint) -> bool:
        nonlocal free, switch
        pts.append(PullPoint(float(p.op[0] - d0), *_axial_force(gripper, p)))
        states.append(p)
        if pts[-1].contacts == 0 and any(q.contacts for q in pts):
            free = _travel_to_touch(p.xy, p.op[0], gripper.base_radius, objs[0].r) is None
        switch = lets_go() != pushed
        return free or switch

    target = point.op.copy()
    target[0] = d0 + limit
    note, snap = None, False
    while True:
        # while the fingers carry the object its folds are located to PEAK_TOL; past that, where a
        # fold releases it, to RELEASE_STEP
        try:
            end = advance(act, cond, objs, states[-1], pressure, target, mu=finger_mu(mu), n_nodes=n_nodes,
                          max_move=step, min_move=RELEASE_STEP if pushed else PEAK_TOL, on_step=record, snap=snap,
                          line_search=not pushed)
        except ConvergenceError:
            if lets_go():
                free = True  # the fingers snap off an object they no longer hold: released
            elif not snap:
                snap = True  # a fold while they carry it: followed by a snap
                continue
            else:
                note = (f"the grasp snaps {pts[-1].delta * 1e3:.3g} mm into the pull while the fingers carry "
                        f"{pts[-1].resistance:.3g} N (not followed beyond)")
            break
        if free:
            break
        if switch:
            pushed, switch, snap = not pushed, False, False
            continue
        if end.op[0] - d0 >= limit * (1 - 1e-12):
            note = f"the object is still held after {limit * 1e3:.4g} mm of travel"
        break
    if refine:
        pts = _refine_peak(gripper, obj, pressure, pts, states, mu, step)
    return pts, note is None, note


def _refine_peak(gripper: Gripper, obj: GraspObject, pressure: float, pts: list[PullPoint],
                 states: list[PathPoint], mu: float, step: float) -> list[PullPoint]:
    """The pull points with the largest resistance located between its sampled neighbours to
    :data:`PEAK_TOL` (a bounded Brent search on the travel; each trial continues the pull from
    the nearest state before it), the trials inserted in order of travel."""
    i = max(range(len(pts)), key=lambda k: pts[k].resistance)
    if pts[i].contacts == 0:
        return pts
    lo, hi = pts[max(i - 1, 0)].delta, pts[min(i + 1, len(pts) - 1)].delta
    if hi - lo <= PEAK_TOL:
        return pts
    act, objs, d0 = gripper.actuator, finger_objects(gripper, obj), centre_depth(obj)
    cache = {pts[k].delta: states[k] for k in range(len(pts))}
    found: dict[float, PullPoint] = {}

    def minus_r(delta: float) -> float:
        below = max(d for d in cache if d <= delta)
        start = cache[below]
        target = start.op.copy()
        target[0] = d0 + delta
        try:
            p = advance(act, _condition(pressure), objs, start, pressure, target, mu=finger_mu(mu),
                        n_nodes=start.xy.shape[1], max_move=step, snap=False)
        except ConvergenceError:
            return math.inf  # past a fold: no state follows
        cache[delta] = p
        found[delta] = PullPoint(delta, *_axial_force(gripper, p))
        return -found[delta].resistance

    minimize_scalar(minus_r, bounds=(lo, hi), method="bounded", options={"xatol": PEAK_TOL})
    return sorted([*pts, *found.values()], key=lambda q: q.delta)


def _travel_to_touch(xy: np.ndarray, x0: float, b: float, r: float) -> float | None:
    """How far the object (its centre at ``x0`` down the axis) moves before its lower surface
    meets a node ``xy`` of the unmoved finger (``None`` if no node lies under it)."""
    x, y = xy
    under = np.abs(y - b) < r
    if not np.any(under):
        return None
    surface = x0 + np.sqrt(r * r - (y[under] - b) ** 2)
    ahead = x[under] - surface
    ahead = ahead[ahead >= 0]
    return float(np.min(ahead)) if ahead.size else None


def grasp_from_point(gripper: Gripper, obj: GraspObject, pressure: float, point: PathPoint, mu: float,
                     weight: float) -> Grasp:
    """The :class:`Grasp` of a state on the fingers' loading path (:func:`grasp_path`): its pull test and figures."""
    act = gripper.actuator
    objs = finger_objects(gripper, obj)
    eq = equilibrium(act, _condition(pressure), objs, point, mu=finger_mu(mu))
    pull, escaped, note = pull_test(gripper, obj, pressure, point, mu=mu, weight=weight)
    max_r = max(p.resistance for p in pull)
    notes = [*eq.notes, *([note] if note else [])]
    crosses = bool(np.any(eq.y > gripper.base_radius))
    if crosses:
        notes.append("a finger reaches past the gripper's axis: the fingers would meet there (finger contact off)")
    for k, what in ((1, "the fingers press on each other near the axis"), (2, "a finger rests on the palm")):
        force = sum(ct.normal_force for ct in eq.contacts if ct.obj == k)
        if force > 0:
            notes.append(f"{what} ({force:.3g} N a finger)")
    if max_r < weight:
        notes.append(f"the grasp does not hold the object's weight ({max_r:.3g} N of {weight:.3g} N at most)")
    g = Grasp(gripper, obj, pressure, mu, weight, eq, max(0.0, max_r - weight), max_r, 0.0,
              tuple(pull), crosses, escaped, tuple(notes))
    return replace(g, max_contact_force=g.contact_force_at(weight))


def grasp(pressure: float, gripper: Gripper = Gripper(), obj: GraspObject = Sphere(0.075), *, mu: float = 0.0,
          weight: float = 0.0, n_nodes: int = GRASP_NODES) -> Grasp:
    """The grasp at ``pressure`` [Pa]: every finger's state and the holding force (SI).

    Parameters
    ----------
    pressure : the fingers' pressure [Pa].
    gripper, obj : the gripper and the object (:class:`Sphere` or :class:`Cylinder`).
    mu : Coulomb friction coefficient at every contact (0: frictionless).
    weight : the object's weight in water [N], down the axis.
    """
    check(gripper, obj, mu, weight)
    check_pressure(gripper, pressure)
    ((p, point),) = grasp_path(gripper, obj, [pressure], mu=mu, n_nodes=n_nodes)
    return grasp_from_point(gripper, obj, p, point, mu, weight)


@dataclass(frozen=True)
class GraspPressure:
    """The inverse's answer: the ``grasp`` at the smallest pressure that holds ``target`` [N]
    (the asked hold times the safety factor), and the grasps it evaluated on the way."""

    grasp: Grasp
    target: float
    evaluated: tuple[Grasp, ...]


class ContactLimitError(NoSolutionError):
    """The contact-force limit is reached before the holding target (exit 3)."""


def grasp_pressure(target_hold: float, gripper: Gripper = Gripper(), obj: GraspObject = Sphere(0.075), *,
                   safety: float = 1.5, max_contact: float | None = None, mu: float = 0.0, weight: float = 0.0,
                   p_max: float | None = None, tol: float = 50.0, n_nodes: int = GRASP_NODES,
                   progress: Callable[[str], None] | None = None) -> GraspPressure:
    """The smallest pressure [Pa] whose holding force is at least ``target_hold · safety`` [N], with
    no contact force above ``max_contact`` [N].

    The holding force ``H`` grows about as the square of the pressure, so the search aims at the
    target along ``√H``: from a first grasp where ``N·M_p²/2EI`` (a frictionless body contact's
    most) reaches the target (at least :data:`PRESSURE_STEP`; on by that step while nothing holds),
    each next pressure is where the line through the last two grasps (or the law ``H ∝ p²`` from
    one) reaches the target, at most a quarter above the last, up to ``p_max`` (the actuator's, by
    default); a grasp that holds less than one below it ends the climb there (a window of
    pressures passed), and the search looks below it, as it does below a pressure whose closing
    path is lost (a fold with no state beyond; then to :data:`PRESSURE_STEP`/4). The
    first pressure that holds closes a bracket, narrowed by regula falsi (Illinois) on ``√H`` until
    it holds at most :data:`HOLD_TOL` above the target or the bracket is ``tol`` Pa wide. Every
    grasp continues the fingers' closing path from the highest pressure below it. The search
    assumes ``H`` rises with the pressure between the grasps it evaluates. Raises
    :class:`ContactLimitError` when the contact limit comes first (with the pressure where it is
    reached and the holding force there) and :class:`NoSolutionError` when no pressure up to
    ``p_max`` holds the target.
    """
    check(gripper, obj, mu, weight)
    for name, v in (("target hold", target_hold), ("safety factor", safety)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise UsageError(f"the {name} must be a positive number, got {v!r}")
    if max_contact is not None and not (math.isfinite(max_contact) and max_contact > 0):
        raise UsageError(f"the contact-force limit must be a positive number, got {max_contact!r}")
    act = gripper.actuator
    p_top = p_max if p_max is not None else act.p_max_or_default
    target = target_hold * safety
    aim = math.sqrt(target * (1 + HOLD_TOL / 2))
    say = progress or (lambda _m: None)
    objs = finger_objects(gripper, obj)
    closing = {0.0: start_point(act, _condition(0.0), objs, mu=finger_mu(mu), n_nodes=n_nodes)}
    evaluated: list[Grasp] = []

    def at(p: float) -> Grasp:
        below = max(q for q in closing if q <= p)
        closing[p] = advance(act, _condition(p), objs, closing[below], p, mu=finger_mu(mu), n_nodes=n_nodes)
        g = grasp_from_point(gripper, obj, p, closing[p], mu, weight)
        evaluated.append(g)
        say(f"{p / 1e3:.5g} kPa: holding {g.holding_force:.4g} N (target {target:.4g} N), "
            f"largest contact {g.max_contact_force:.4g} N")
        return g

    def too_hard(g: Grasp) -> float:  # the contact force carrying the object's weight, past the limit
        return g.max_contact_force - max_contact if max_contact is not None else -1.0

    def root(a: tuple[float, float], b: tuple[float, float]) -> float:
        """Where the line through ``(p, f)`` of ``a`` and ``b`` reaches 0."""
        (pa, fa), (pb, fb) = a, b
        return pb - fb * (pb - pa) / (fb - fa) if fb != fa else 0.5 * (pa + pb)

    def crossing(value, met, lo: tuple[float, float], hi: tuple[float, float, Grasp], done) -> Grasp:
        """The first pressure in ``(lo, hi]`` where ``met(grasp)`` holds, by regula falsi (Illinois)
        on ``value`` (< 0 below, a root just past the crossing); ``done(grasp)`` ends it early."""
        (pa, fa), (pb, fb, best) = lo, hi
        side = 0
        while pb - pa > tol and not done(best):
            pm = min(max(root((pa, fa), (pb, fb)), pa + 0.01 * (pb - pa)), pb - 0.01 * (pb - pa))
            gm = at(pm)
            fm = value(gm)
            if met(gm):
                pb, fb, best = pm, fm, gm
                fa, side = (fa / 2 if side == -1 else fa), -1
            else:
                pa, fa = pm, fm
                fb, side = (fb / 2 if side == 1 else fb), 1
        return best

    lows: list[tuple[float, Grasp]] = []  # the grasps below both crossings, by pressure
    # the first guess: where N·M_p²/2EI, the most a frictionless body contact of an unloaded line
    # finger holds (docs/grasping.md), reaches the target and the weight
    bound = math.sqrt(2 * act.ei * (target + max(weight, 0.0)) / gripper.fingers) / (act.a_in * act.e0)
    p = min(max(bound, PRESSURE_STEP), p_top)
    ceiling = math.inf  # a pressure that holds less than one below it (a window passed), or one whose
    lost = None          # closing path is lost (a fold with nothing beyond): look below it
    while True:
        try:
            g: Grasp | None = at(p)
        except ConvergenceError as exc:
            g, lost, ceiling = None, exc, min(ceiling, p)
        if g is not None:
            holds, over = g.holding_force >= target, too_hard(g) > 0
            if holds or over:
                break
            lows = sorted([*lows, (p, g)], key=lambda t: t[0])
            if any(q < p and e.holding_force > g.holding_force for q, e in lows):
                ceiling = min(ceiling, p)
        under = [(q, e) for q, e in lows if q < ceiling]
        top = under[-1][0] if under else 0.0
        if (g is not None and p >= p_top) or ceiling - top <= (tol if lost is None else PRESSURE_STEP / 4):
            if not evaluated and lost is not None:
                raise lost
            best = max(evaluated, key=lambda e: e.holding_force)
            beyond = f" (the fingers' closing path is lost above {top / 1e3:.4g} kPa: {lost})" if lost else ""
            raise NoSolutionError(f"no pressure up to {min(p_top, ceiling) / 1e3:.4g} kPa holds {target:.4g} N; at most "
                                  f"{best.holding_force:.4g} N, at {best.pressure / 1e3:.4g} kPa{beyond}")
        rising = [(q, math.sqrt(e.holding_force)) for q, e in under if e.holding_force > 0]
        if len(rising) >= 2 and rising[-1][1] > rising[-2][1]:
            guess = root((rising[-2][0], rising[-2][1] - aim), (rising[-1][0], rising[-1][1] - aim))
        elif rising:
            guess = rising[-1][0] * aim / rising[-1][1]  # H ∝ p²
        else:
            guess = top + PRESSURE_STEP
        # at most a quarter up at once, and below the ceiling
        p = min(max(guess, top + tol), top + max(PRESSURE_STEP, 0.25 * top), 0.5 * (top + ceiling), p_top)
    under = [(q, e) for q, e in lows if q < p]
    lo_p, lo_g = under[-1] if under else (0.0, None)
    if holds:
        best = crossing(lambda e: math.sqrt(e.holding_force) - aim, lambda e: e.holding_force >= target,
                        (lo_p, (math.sqrt(lo_g.holding_force) if lo_g else 0.0) - aim),
                        (p, math.sqrt(g.holding_force) - aim, g), lambda e: e.holding_force <= target * (1 + HOLD_TOL))
        loaded = best.contact_force_at(weight + target)
        if max_contact is None or (too_hard(best) <= 0 and loaded <= max_contact):
            return GraspPressure(best, target, tuple(evaluated))
        if too_hard(best) <= 0:
            raise ContactLimitError(
                f"holding {target:.4g} N ({target_hold:.4g} N × {safety:g}) at {best.pressure / 1e3:.4g} kPa "
                f"takes a contact force of {loaded:.4g} N, over the limit {max_contact:.4g} N; "
                f"the grasp holds {best.holding_force:.4g} N there")
    best = crossing(too_hard, lambda e: too_hard(e) > 0, (lo_p, too_hard(lo_g) if lo_g else -(max_contact or 0.0)),
                    (p, too_hard(g), g), lambda e: False)
    raise ContactLimitError(
        f"the contact-force limit {max_contact:.4g} N is reached at {best.pressure / 1e3:.4g} kPa before "
        f"the hold asked ({target:.4g} N = {target_hold:.4g} N × {safety:g}); the grasp holds "
        f"{best.holding_force:.4g} N there")


def with_friction_and_without(g: Grasp) -> tuple[float, float]:
    """The pull-out (holding) force of ``g``'s grasp with its friction and with none [N]."""
    if g.mu == 0:
        return g.holding_force, g.holding_force
    bare = grasp(g.pressure, g.gripper, g.obj, mu=0.0, weight=g.weight, n_nodes=g.finger.gaps.shape[0])
    return g.holding_force, bare.holding_force


__all__ = ["Sphere", "Cylinder", "Gripper", "Grasp", "GraspPressure", "PullPoint", "ContactLimitError",
           "grasp", "grasp_pressure", "grasp_path", "grasp_from_point", "pull_test", "finger_disc", "centre_depth",
           "with_friction_and_without"]

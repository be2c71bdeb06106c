"""Contact with rigid objects anywhere on the body (usba_ctrl.contact), checked against
independent references: the closed-form geometry of the objects, the scipy shooting solver of
tests/reference.py for the tip on a plane, a DOP853 integration of the rod equations under the
reported node forces, and statics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from reference import contact_onset as reference_onset
from reference import problem, reference_loading_path
from scipy.integrate import solve_ivp

from usba_ctrl.cli import main
from usba_ctrl.contact import Disc, HalfPlane, parse_object
from usba_ctrl.errors import UsageError
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.equilibrium import Condition

# ---------------------------------------------------------------- objects (quick)

def test_parse_objects_in_mm_and_degrees():
    d = parse_object("disc:150,200,30")
    assert d == Disc(0.15, 0.2, 0.03)
    p = parse_object("plane:0,100,0")
    assert p == HalfPlane(0.0, 0.1, 0.0)
    q = parse_object(" Plane : 10 , -20 , 45 ")
    assert q.angle == pytest.approx(math.pi / 4)


@pytest.mark.parametrize("text", ["disc:1,2", "disc:1,2,3,4", "disc:a,2,3", "disc:100,0,-5", "disc:100,0,0",
                                  "disc:10,0,30", "plane:0,0,0", "cube:1,2,3", "disc", "disc:nan,1,1",
                                  "plane:5,5,45"])
def test_bad_objects_are_usage_errors(text):
    with pytest.raises(UsageError):
        parse_object(text)


def test_gap_and_normal_against_geometry():
    d = Disc(0.1, 0.2, 0.05)
    for x, y in [(0.0, 0.0), (0.1, 0.26), (0.3, 0.2), (0.1, 0.15)]:
        g, nx, ny = Disc.gap_normal(d.params(), x, y)
        dist = math.hypot(x - 0.1, y - 0.2)
        assert g == pytest.approx(dist - 0.05, abs=1e-15)
        assert (nx, ny) == pytest.approx(((x - 0.1) / dist, (y - 0.2) / dist), abs=1e-15)
    # a disc of 1e6 m keeps the digits of a point 1 µm below its lowest point (to the 1.2e-10 m
    # resolution of its centre's height), where the textbook d − r loses all of them
    big = Disc(0.0, 0.1 + 1e6, 1e6)
    g, _, _ = Disc.gap_normal(big.params(), 0.0, 0.1 - 1e-6)
    assert g == pytest.approx(1e-6, abs=2e-10)
    # half-plane: the solid is on the side away from the base, the normal points to the base
    for pl, pt, gap in [(HalfPlane(0.0, 0.1, 0.0), (0.3, 0.04), 0.06),
                        (HalfPlane(0.0, -0.1, 0.0), (0.3, 0.04), 0.14),
                        (HalfPlane(0.2, 0.0, math.pi / 2), (0.05, 1.0), 0.15),
                        (HalfPlane(0.2, 0.0, math.radians(45)), (0.0, 0.0), 0.2 / math.sqrt(2))]:
        g, nx, ny = HalfPlane.gap_normal(pl.params(), *pt)
        assert g == pytest.approx(gap, abs=1e-15)
        g0, _, _ = HalfPlane.gap_normal(pl.params(), 0.0, 0.0)
        assert g0 > 0  # the base is outside the solid


def _run(capsys, *argv):
    try:
        rc = main(list(argv))
    except SystemExit as exc:
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("spec", ["disc:0,0,30", "disc:10,5,-3", "plane:1,2", "disc:x,1,1"])
def test_cli_bad_object_exit_2_one_line(capsys, spec):
    rc, out, err = _run(capsys, "solve", "--pressure-kpa", "10", "--object", spec)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


# ---------------------------------------------------------------- contact states (slow)

def _rod_under_node_forces(eq, obj_geometry):
    """Integrate the rod equations (docs/model.md) with DOP853 from the clamp under each
    segment's reported force magnitude, along the normal computed here from the object's
    geometry at the reported contact point, starting from the reported base reactions. Returns
    the tip state ``[θ, x, y, μ, nx, ny]``."""
    return _rod_under(eq, lambda j, x, y: sum(eq.lam[j, k] * np.asarray(geo(x, y))
                                              for k, geo in enumerate(obj_geometry)))


def _rod_under(eq, segment_force):
    """DOP853 from the clamp with the reported base reactions. Segment ``j``'s force
    ``segment_force(j, x*, y*)`` acts at its reported point ``(x*, y*)``; as in the model's
    discretisation it is moved to the segment's end node with its moment about it (statically
    the same load on everything beyond the segment)."""
    kw = problem(ACT, eq.condition)
    p = eq.condition.pressure
    fp, mp = p * ACT.a_in, p * ACT.a_in * ACT.e0
    n_nodes = eq.lam.shape[0]
    h = ACT.l0 / n_nodes

    def rhs(S, st):
        th, x, y, mu, nx, ny = st
        c, s = math.cos(th), math.sin(th)
        k = 1 + (fp + nx * c + ny * s) / ACT.ea
        return [k * (mp + mu) / ACT.ei, k * c, k * s, -k * (c * ny - s * nx), -kw["qx"], -kw["qy"]]

    st = np.array([0.0, 0.0, 0.0, -eq.base_moment, -eq.base_force[0], -eq.base_force[1]])
    for j in range(n_nodes):
        st = solve_ivp(rhs, (j * h, (j + 1) * h), st, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
        xs, ys = eq.where[j, 0, 1], eq.where[j, 0, 2]  # one object in these tests
        f = np.asarray(segment_force(j, xs, ys))
        st[4:6] -= f
        st[3] -= (xs - st[1]) * f[1] - (ys - st[2]) * f[0]
    return st


def _disc_normal(d):
    def nu(x, y):
        r = math.hypot(x - d.xc, y - d.yc)
        return ((x - d.xc) / r, (y - d.yc) / r)
    return nu


@pytest.mark.slow
def test_tip_on_plane_and_huge_disc_reproduce_todays_contact_state():
    from usba_ctrl.contact.body import solve_contact

    P, D = 15e3, 0.1
    ref = reference_loading_path(ACT, Condition(P, contact_dy=D))
    for obj in (HalfPlane(0.0, D, 0.0), Disc(0.0, D + 1e6, 1e6)):
        eq = solve_contact(P, [obj])
        assert [c.kind for c in eq.contacts] == ["tip"]
        assert eq.force == pytest.approx(ref.force, rel=1e-6)
        assert eq.contact_angle == pytest.approx(ref.theta, rel=1e-6)
        assert eq.tip_x == pytest.approx(ref.x, rel=1e-6)
        assert eq.contacts[0].tangential_force == 0.0


@pytest.mark.slow
def test_contact_onset_on_a_plane_and_a_huge_disc():
    from usba_ctrl.contact.body import contact_onset

    P, D = 6e3, 0.1
    p_ref = reference_onset(reference_loading_path(ACT, Condition(P, contact_dy=D)).notes)
    # the disc's lowest point sits where the reference's free tip is at its onset (sag-free there)
    x_on = reference_loading_path(ACT, Condition(p_ref)).x
    for obj in (HalfPlane(0.0, D, 0.0), Disc(x_on, D + 1e6, 1e6)):
        assert contact_onset(ACT, Condition(P), P, [obj]) == pytest.approx(p_ref, rel=1e-6)
    assert contact_onset(ACT, Condition(P), P, [HalfPlane(0.0, 0.3, 0.0)]) is None


@pytest.mark.slow
def test_object_out_of_reach_gives_the_free_state():
    from usba_ctrl.contact.body import solve_contact

    P = 10e3
    eq = solve_contact(P, [Disc(-0.3, -0.3, 0.05), HalfPlane(0.0, 0.6, 0.0)])
    ref = reference_loading_path(ACT, Condition(P))
    assert eq.contacts == () and eq.force is None
    assert np.all(eq.lam == 0)
    assert (eq.tip_x, eq.tip_y) == pytest.approx((ref.x, ref.y), abs=1e-8)
    assert eq.tip_angle == pytest.approx(ref.theta, abs=1e-8)


@pytest.mark.slow
def test_body_contact_with_a_disc_satisfies_rod_equations_statics_and_complementarity():
    from usba_ctrl.contact.body import dense_points, solve_contact

    disc = Disc(0.15, 0.2, 0.03)
    eq = solve_contact(20e3, [disc])
    assert [c.kind for c in eq.contacts] == ["body"]
    assert eq.force is None  # the tip is free
    n_nodes = eq.lam.shape[0]
    lam = eq.lam[:, 0]
    xs, ys = eq.where[:, 0, 1], eq.where[:, 0, 2]  # each segment's point closest to the disc
    gaps = np.hypot(xs - disc.xc, ys - disc.yc) - disc.r  # geometry, not the solver's gaps
    # complementarity where the segments come closest: forces push, no penetration, force only where touching
    assert np.all(lam >= 0)
    assert np.all(gaps >= -1e-12)
    assert np.max(lam * np.abs(gaps)) <= 1e-12
    assert lam.sum() > 0.1
    # statics: the clamp balances the contact forces (along the disc's normal) and moments
    nu = np.stack([(xs - disc.xc), (ys - disc.yc)], axis=1) / (gaps + disc.r)[:, None]
    f = lam[:, None] * nu
    assert np.array(eq.base_force) + f.sum(axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)
    moment = np.sum(xs * f[:, 1] - ys * f[:, 0])
    assert eq.base_moment + moment == pytest.approx(0.0, abs=1e-9)
    # the reported contact sums the segments' forces
    assert eq.contacts[0].normal_force == pytest.approx(lam.sum(), rel=1e-12)
    # the rod equations: the free end of the tip holds under the reported forces
    tip = _rod_under_node_forces(eq, [_disc_normal(disc)])
    assert tip[3] == pytest.approx(0.0, abs=1e-7)  # μ(l0), N·m, to the RK4 discretisation
    # (the normals follow the DOP853 positions here, 1e-7 m from the RK4 nodes)
    assert tip[4:6] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert (tip[1], tip[2]) == pytest.approx((eq.tip_x, eq.tip_y), abs=1e-7)
    # no penetration at 2,000 points along the body, within the bound of the force's move to the
    # node (docs/grasping.md): the contact force F bends the segment by at most F·h³/EI
    pts = dense_points(eq, sub=17)
    assert pts.shape[0] > 2000
    h = ACT.l0 / n_nodes
    bound = lam.sum() * h**3 / ACT.ei
    dense_gap = np.hypot(pts[:, 1] - disc.xc, pts[:, 2] - disc.yc) - disc.r
    assert dense_gap.min() >= -bound
    assert bound < 1e-4


@pytest.mark.slow
def test_cli_solve_with_object_prints_contacts(capsys):
    rc, out, err = _run(capsys, "solve", "--pressure-kpa", "15", "--object", "plane:0,100,0", "--json")
    assert rc == 0, err
    d = json.loads(out)
    ref = reference_loading_path(ACT, Condition(15e3, contact_dy=0.1))
    for key in ("tip_x_mm", "tip_y_mm", "tip_angle_deg", "length_mm", "shape_type", "contacts"):
        assert key in d
    (c,) = d["contacts"]
    assert c["kind"] == "tip" and set(c) >= {"s_mm", "x_mm", "y_mm", "normal_force_n", "tangential_force_n"}
    assert c["normal_force_n"] == pytest.approx(ref.force, rel=1e-6)
    assert c["y_mm"] == pytest.approx(100.0, abs=1e-9)


@pytest.mark.slow
def test_tip_contact_on_a_disc_does_not_depend_on_the_steps_asked_for():
    """Semismooth Newton from a 250 Pa-old state once landed on another branch (a tip force of
    1.09 N against 0.07 N followed in 20 Pa steps): the path must not jump."""
    from usba_ctrl.contact.body import contact_path

    disc = (Disc(0.25, 0.35, 0.075),)
    coarse = contact_path(ACT, Condition(8.5e3), disc, pressures=[8.25e3, 8.5e3])
    fine = contact_path(ACT, Condition(8.5e3), disc, pressures=list(np.arange(8.2e3, 8.5e3, 20.0)) + [8.5e3])
    assert coarse[-1].force == pytest.approx(fine[-1].force, rel=1e-9)
    assert coarse[-1].tip_angle == pytest.approx(fine[-1].tip_angle, rel=1e-9)
    forces = [e.force or 0.0 for e in fine]
    assert max(np.diff(forces)) < 5 * (forces[-1] - forces[-2]) + 1e-12  # no step in the force


# ---------------------------------------------------------------- friction (slow)

def _tangent_normal(d, x, y):
    r = np.hypot(x - d.xc, y - d.yc)
    nx, ny = (x - d.xc) / r, (y - d.yc) / r
    return nx, ny, -ny, nx


@pytest.mark.slow
def test_friction_state_obeys_coulomb_statics_and_the_rod_equations():
    """A body contact followed with μ = 0.5: complementarity, the friction cone, stick or slip
    against the slip measured between two states of the path (from the reported shapes), statics
    with the tangential forces, and a DOP853 integration of the rod under all reported forces."""
    from usba_ctrl.contact.body import contact_path, solve_contact

    disc, mu = Disc(0.15, 0.2, 0.03), 0.5
    a, b = contact_path(ACT, Condition(20e3), (disc,), pressures=[19.5e3, 20e3], mu=mu)
    assert [c.kind for c in b.contacts] == ["body"]
    lam, lt = b.lam[:, 0], b.lam_t[:, 0]
    xs, ys = b.where[:, 0, 1], b.where[:, 0, 2]  # where the segments' forces act
    gaps = np.hypot(xs - disc.xc, ys - disc.yc) - disc.r
    assert np.all(lam >= 0) and np.all(gaps >= -1e-12) and np.max(lam * np.abs(gaps)) <= 1e-12
    assert np.all(np.abs(lt) <= mu * lam * (1 + 1e-9) + 1e-15)
    assert np.max(np.abs(lt)) > 1e-3  # friction acts
    # Coulomb along the path: a sticking node does not slide on the disc, a slipping one is resisted
    # (the slip is measured at the segment's end node)
    for j in np.nonzero((lam > 0) & (a.lam[:, 0] > 0))[0]:
        nx, ny, tx, ty = _tangent_normal(disc, xs[j], ys[j])
        slip = (b.x[j + 1] - a.x[j + 1]) * tx + (b.y[j + 1] - a.y[j + 1]) * ty
        if abs(lt[j]) < mu * lam[j] * (1 - 1e-6):
            assert abs(slip) < 1e-9
        else:
            assert slip * lt[j] <= 0
    # statics: the clamp balances normal and tangential node forces and their moments
    nx, ny, tx, ty = _tangent_normal(disc, xs, ys)
    f = np.column_stack([lam * nx + lt * tx, lam * ny + lt * ty])
    assert np.array(b.base_force) + f.sum(axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)
    assert b.base_moment + np.sum(xs * f[:, 1] - ys * f[:, 0]) == pytest.approx(0.0, abs=1e-9)
    assert b.contacts[0].tangential_force == pytest.approx(lt.sum(), rel=1e-12)

    tip = _rod_under(b, lambda j, x, y: f[j])
    assert tip[3] == pytest.approx(0.0, abs=1e-7)
    assert tip[4:6] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert (tip[1], tip[2]) == pytest.approx((b.tip_x, b.tip_y), abs=1e-7)
    # μ = 0 is the frictionless model exactly
    bare = solve_contact(20e3, [disc])
    zero = solve_contact(20e3, [disc], mu=0.0)
    assert zero.tip_angle == bare.tip_angle and np.all(zero.lam_t == 0)


# ---------------------------------------------------------------- grippers (slow)

def test_gripper_bad_input_is_a_usage_error():
    from usba_ctrl.grasp import Cylinder, Gripper, Sphere, grasp

    for make in (lambda: Gripper(0), lambda: Gripper(1), lambda: Gripper(3, -0.1), lambda: Gripper(3, layout="opposed"),
                 lambda: Sphere(-0.01), lambda: Sphere(0.05, 0.02), lambda: grasp(10e3, Gripper(3, 0.05), Sphere(0.075)),
                 lambda: grasp(10e3, Gripper(3, 0.1), Sphere(0.05), mu=-0.1),
                 lambda: grasp(10e3, Gripper(3, 0.1), Cylinder(0.05)), lambda: grasp(31e3, Gripper(3, 0.1), Sphere(0.05))):
        with pytest.raises(UsageError):
            make()


@pytest.mark.parametrize("argv", [
    ["--object", "sphere:75,50"],                    # overlaps the base plane
    ["--object", "sphere:-5"],                       # negative radius
    ["--mu", "-0.2"],
    ["--fingers", "0"],
    ["--object", "sphere:120"],                      # wider than the gap between the fingers
    ["--object", "cube:3"],
    ["--pressure-kpa", "1e6"],                       # above the actuator's working ceiling (30 kPa)
    ["--fingers", "9"],                              # 70 mm wide fingers do not fit 9 to a 100 mm radius
])
def test_cli_grasp_bad_input_exit_2_one_line(capsys, argv):
    rc, out, err = _run(capsys, "grasp", "--pressure-kpa", "10", *argv)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_grasp_target_needs_an_object(capsys):
    rc, out, err = _run(capsys, "grasp", "--target-hold-n", "2")
    assert rc == 2 and "--object" in err and len(err.strip().splitlines()) == 1


def _short_gripper():
    """Fingers of 100 mm around a sphere whose equator lies 150 mm deep: out of their reach."""
    from dataclasses import replace

    from usba_ctrl.grasp import Gripper, Sphere

    return Gripper(3, 0.08, actuator=replace(ACT, l0=0.1)), Sphere(0.06, 0.15)


@pytest.mark.slow
def test_frictionless_grasp_above_the_equator_holds_nothing_and_friction_helps():
    from usba_ctrl.grasp import grasp

    gripper, ball = _short_gripper()
    bare = grasp(20e3, gripper, ball, mu=0.0, n_nodes=60)
    assert bare.finger.contacts, "the fingers must touch the sphere for the test to mean anything"
    assert all(ct.x < 0.15 for ct in bare.finger.contacts)  # above the equator
    assert bare.pull[0].resistance < 0  # frictionless contact above the equator pushes the sphere out
    assert bare.holding_force == 0.0
    rough = grasp(20e3, gripper, ball, mu=0.8, n_nodes=60)
    assert rough.holding_force >= bare.holding_force


@pytest.mark.slow
def test_holding_force_statics_and_friction_never_lowers_it():
    """The fingers' axial force on the object equals N times the clamp's axial reaction (the rod's
    base unknown, solved independently of the contact forces' sum), and friction never lowers the
    holding force."""
    from usba_ctrl.grasp import Gripper, Sphere, grasp

    gripper, ball = Gripper(3, 0.1), Sphere(0.075)
    holds = []
    for mu in (0.0, 0.2, 0.5):
        g = grasp(12e3, gripper, ball, mu=mu, n_nodes=60)
        n0x = g.finger.unknowns[1]  # the resultant at the clamp, x (down the axis)
        assert g.pull[0].resistance == pytest.approx(gripper.fingers * n0x, abs=1e-9)
        assert sum(ct.force[0] for ct in g.finger.contacts) == pytest.approx(n0x, abs=1e-9)
        holds.append(g.holding_force)
    assert holds[0] > 0 and holds[0] <= holds[1] <= holds[2]


@pytest.mark.slow
def test_grasp_inverse_reaches_the_target_and_reports_the_contact_limit(capsys):
    from usba_ctrl.grasp import ContactLimitError, Gripper, Sphere, grasp, grasp_pressure

    gripper, ball = Gripper(3, 0.1), Sphere(0.075)
    res = grasp_pressure(1.0, gripper, ball, safety=1.5, n_nodes=40)
    assert res.grasp.holding_force >= 1.5
    # the forward model a little below the answer does not hold the target (the smallest pressure)
    below = grasp(res.grasp.pressure - 100.0, gripper, ball, n_nodes=40)
    assert below.holding_force < 1.5
    with pytest.raises(ContactLimitError, match="contact"):
        grasp_pressure(1.0, gripper, ball, safety=1.5, max_contact=0.05, n_nodes=40)
    capsys.readouterr()  # what the calls above printed (a first compilation says so on stderr)
    rc, out, err = _run(capsys, "grasp", "--object", "sphere:75", "--target-hold-n", "1", "--max-contact-n", "0.05",
                        "--p-max-kpa", "12", "--nodes", "40", "--json")  # --json: no progress lines on stderr
    assert rc == 3 and out == "" and len(err.strip().splitlines()) == 1 and "contact" in err


@pytest.mark.slow
def test_cli_grasp_json_keys(capsys, tmp_path):
    rc, out, err = _run(capsys, "grasp", "--pressure-kpa", "12", "--mu", "0.3", "--json",
                        "--plot", str(tmp_path / "g.png"), "--log", str(tmp_path / "g.rrd"))
    assert rc == 0, err
    d = json.loads(out)
    for key in ("pressure_kpa", "holding_force_n", "max_contact_force_n", "fingers",
                "holding_force_with_friction_n", "holding_force_without_friction_n"):
        assert key in d
    assert len(d["fingers"]) == 3 and all("contacts" in f for f in d["fingers"])
    assert d["holding_force_with_friction_n"] >= d["holding_force_without_friction_n"]
    assert (tmp_path / "g.png").stat().st_size > 1000
    from usba_ctrl.output.recording import read_recording

    rec = read_recording(tmp_path / "g.rrd")
    assert {c.model for c in rec.curves} == {"finger"}  # the object is drawn as an object, not a model
    assert any(e.path.startswith("/grasp/object/") for e in rec.entities)
    assert d["recording"] == str(tmp_path / "g.rrd")


@pytest.mark.slow
def test_cli_grasp_table_has_a_row_per_size_and_pressure(capsys, tmp_path):
    out_csv = tmp_path / "grasp.csv"
    rc, out, err = _run(capsys, "grasp", "--table", str(out_csv), "--radii-mm", "60,75", "--table-step-kpa", "6",
                        "--p-max-kpa", "12", "--json")
    assert rc == 0, err
    lines = out_csv.read_text().strip().splitlines()
    header = lines[0].split(",")
    assert {"radius_mm", "pressure_kpa", "holding_force_n", "max_contact_force_n", "tip_x_mm"} <= set(header)
    rows = [dict(zip(header, ln.split(","))) for ln in lines[1:]]
    assert [(float(r["radius_mm"]), float(r["pressure_kpa"])) for r in rows] == [(60, 6), (60, 12), (75, 6), (75, 12)]
    assert json.loads(out)["rows"] == 4


@pytest.mark.slow
def test_a_contact_switching_from_the_tip_to_the_body_is_followed_without_a_jump():
    """A disc inside the finger's curl: the tip touches it first, then, as the finger curls
    tighter, the contact rolls onto the body and the tip comes free. The total contact force and
    the clamp's moment change by steps no larger than their neighbours' on the way."""
    from usba_ctrl.contact.body import contact_path

    disc = (Disc(-0.05, 0.15, 0.06),)
    pressures = list(np.arange(18.5e3, 19.85e3, 100.0))
    states = contact_path(ACT, Condition(pressures[-1]), disc, pressures=pressures)
    kinds = [tuple(c.kind for c in e.contacts) for e in states]
    assert kinds[0] == ("tip",) and kinds[-1] == ("body",)
    assert states[-1].contacts[0].nodes[-1] < states[-1].lam.shape[0] - 2  # the tip is free again
    force = np.array([np.hypot(*np.sum([c.force for c in e.contacts], axis=0)) for e in states])
    moment = np.array([e.base_moment for e in states])
    for series in (force, moment):
        steps = np.abs(np.diff(series))
        # no step a jump: each within 2.5 times the larger of its neighbours (the tip branch
        # steepens towards the switch, so a median over the whole path would flag that slope)
        neighbours = np.maximum(np.r_[steps[1], steps[:-1]], np.r_[steps[1:], steps[-2]])
        assert np.all(steps <= 2.5 * neighbours)


@pytest.mark.slow
def test_past_the_tip_on_plane_fold_the_finger_snaps_onto_the_plane():
    """Where the tip-on-plane branch folds (located by the independent reference's own loading
    path), the body-contact path snaps: past the fold the body presses on the plane, in a state
    that satisfies complementarity, statics and the rod equations."""
    from reference import ReferenceError_

    from usba_ctrl.contact.body import contact_path

    D, P = 0.25, 14.5e3
    with pytest.raises(ReferenceError_) as info:
        reference_loading_path(ACT, Condition(P, contact_dy=D))
    p_fold = float(str(info.value).split("near ")[1].split(" Pa")[0])
    before, after = contact_path(ACT, Condition(P), (HalfPlane(0.0, D, 0.0),), pressures=[p_fold - 20.0, P])
    assert [c.kind for c in before.contacts] == ["tip"]
    assert [c.kind for c in after.contacts] == ["body"] and after.force is None
    (note,) = after.notes
    p_snap = float(note.split("fold at ")[1].split(" kPa")[0]) * 1e3
    assert p_fold - 20.0 < p_snap <= p_fold + 10.0  # the fold where the reference finds it
    lam = after.lam[:, 0]
    gaps = after.where[:, 0, 2] - D  # where each segment comes closest to the plane
    assert np.all(lam >= 0) and np.all(-gaps >= -1e-12) and np.max(lam * np.abs(gaps)) <= 1e-12
    f = np.column_stack([np.zeros_like(lam), -lam])  # the plane pushes down, along its normal
    assert np.array(after.base_force) + f.sum(axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)
    tip = _rod_under(after, lambda j, x, y: f[j])
    assert tip[3] == pytest.approx(0.0, abs=1e-7) and tip[4:6] == pytest.approx([0.0, 0.0], abs=1e-6)


@pytest.mark.parametrize("mu", [0.0, 0.5], ids=["frictionless", "friction"])
def test_newton_step_matches_a_finite_difference_jacobian(mu):
    """The contact Newton step assembles only the rows of the free end and of the nodes in
    contact: it must equal −J⁻¹r with J by central differences of the residual (every row)."""
    from usba_ctrl.compiled import numeric
    from usba_ctrl.contact import body
    from usba_ctrl.contact import functions as cf
    from usba_ctrl.model.rod import param_vector

    disc = (Disc(0.15, 0.2, 0.03),)
    cond = Condition(20e3, 0.0)
    point = body.advance(ACT, cond, disc, body.start_point(ACT, cond, disc, mu=mu, n_nodes=40), 20e3,
                         mu=mu, n_nodes=40)
    st = body._Setting(("disc",), (mu,), 40)
    active = body._active(st, point.u)
    assert 0 < len(active) < 40  # some nodes in contact, most free
    c = param_vector(ACT, cond, 20e3)
    op, xprev = point.op, point.xy
    args = (c, op, xprev, np.zeros(2), np.array([mu, body._kc(c)]))
    u = point.u * (1 + 1e-4) + 1e-7  # near the root, off it: a residual to step on
    fn = numeric(cf.contact_function, ("disc",), mu > 0, 40)
    r, _, _, _, *derivs = fn(u, *args)
    step = cf.newton_step(r.ravel(), *derivs)
    h = 1e-7 * np.maximum(np.abs(u), 1e-3)
    J = np.empty((u.size, u.size))
    for k in range(u.size):
        e = np.zeros(u.size)
        e[k] = h[k]
        J[:, k] = (fn(u + e, *args)[0].ravel() - fn(u - e, *args)[0].ravel()) / (2 * h[k])
    reference = np.linalg.solve(J, -r.ravel())
    # central differences are good to about 1e-5 here (h = 1e-7 relative, the friction rows' kinks near)
    np.testing.assert_allclose(step, reference, rtol=1e-3, atol=1e-5 * np.max(np.abs(reference)))


def _node_forces(eq, objs):
    """The total force of every object on the finger and its moment about the clamp, each
    segment's force acting where it comes closest to the object (the reported points), with
    normals from the geometry (not the solver's): the disc's radial direction, the wall's and the
    palm's plane normals."""
    total, moment = np.zeros(2), 0.0
    for k in range(3):
        xs, ys = eq.where[:, k, 1], eq.where[:, k, 2]
        if k == 0:
            d = np.hypot(xs - objs[0].xc, ys - objs[0].yc)
            nu = np.stack([(xs - objs[0].xc) / d, (ys - objs[0].yc) / d], axis=1)
        else:  # the wall between fingers (solid beyond y = wall), the palm (solid behind x = 0)
            nu = np.tile([0.0, -1.0] if k == 1 else [1.0, 0.0], (xs.size, 1))
        f = eq.lam[:, k, None] * nu
        total += f.sum(axis=0)
        moment += np.sum(xs * f[:, 1] - ys * f[:, 0])
    return total, moment


@pytest.mark.slow
@pytest.mark.parametrize("fingers,radius,ball,pressure,pulled,touching", [
    (3, 0.1, (0.075, None), 14e3, True, {0, 1}),      # the object pulled onto the fingers, tips on the wall
    (3, 0.3, (0.02, 0.35), 20e3, False, {2}),          # out of reach: the finger curls onto the palm
    (2, 0.1, (0.05, None), 12e3, False, {1}),          # an opposed pair meets face to face
])
def test_fingers_meet_at_their_wall_and_rest_on_the_palm_in_balance_and_never_pass_them(
        fingers, radius, ball, pressure, pulled, touching):
    """One finger among the object, the wall where it meets its neighbours and the palm: the clamp
    balances every node force and its moment (the base unknowns against forces rebuilt from the
    geometry), and at 2,000 points along the finger none passes the wall or the palm."""
    from usba_ctrl.contact.body import advance, dense_points, equilibrium
    from usba_ctrl.contact.grasp import _condition, finger_mu, finger_objects, grasp_path
    from usba_ctrl.grasp import Gripper, Sphere, grasp

    gripper = Gripper(fingers, radius, "opposed" if fingers == 2 else "radial")
    obj = Sphere(*ball)
    objs = finger_objects(gripper, obj)
    ((_, point),) = grasp_path(gripper, obj, [pressure])
    if pulled:
        caught = next(q for q in grasp(pressure, gripper, obj).pull if q.contacts)  # the object's first contact
        op = point.op.copy()
        op[0] += caught.delta
        point = advance(ACT, _condition(pressure), objs, point, pressure, op, mu=finger_mu(0.0), n_nodes=60,
                        max_move=2e-3)
    eq = equilibrium(ACT, _condition(pressure), objs, point, mu=finger_mu(0.0))
    assert {ct.obj for ct in eq.contacts} == touching
    total, moment = _node_forces(eq, eq.objects)  # the object where the pull has moved it
    assert np.asarray(eq.unknowns[1:3]) == pytest.approx(total, abs=1e-9)  # n0, the solver's unknown
    assert eq.base_moment + moment == pytest.approx(0.0, abs=1e-9)
    pts = np.asarray(dense_points(eq, ACT, sub=34))
    assert len(pts) >= 2000
    # 10 nm: the dense points' finer RK4 steps differ from the nodes' by a few nm
    assert np.max(pts[:, 2]) <= gripper.wall + 1e-8
    assert np.min(pts[:, 1]) >= -1e-8
    assert np.all(eq.y <= gripper.base_radius)  # no finger past the axis


def test_fingers_that_do_not_fit_side_by_side_are_refused():
    """Fingers 70 mm wide (the default section) fit 8 to a 100 mm radius, not 9; with finger contact
    off (interleaved fingers) any number is accepted; the CLI says so in one line, exit 2."""
    from usba_ctrl.grasp import Gripper

    assert Gripper(8, 0.1).wall is not None
    with pytest.raises(UsageError, match="do not fit"):
        Gripper(9, 0.1)
    assert Gripper(100, 0.1, finger_contact=False).wall is None


def test_the_wall_is_where_neighbouring_fingers_meet():
    """Radial: the side faces meet on the bisecting plane, B − a/sin(π/N) from the base in a finger's
    frame; two fingers meet with their gripping faces, B − c."""
    from dataclasses import replace

    from usba_ctrl.grasp import Gripper

    act = replace(ACT, grip_face=0.01, half_thickness=0.03)
    assert Gripper(3, 0.1, actuator=act).wall == pytest.approx(0.1 - 0.03 / math.sin(math.pi / 3), abs=1e-15)
    assert Gripper(4, 0.2, actuator=act).wall == pytest.approx(0.2 - 0.03 * math.sqrt(2), abs=1e-15)
    assert Gripper(2, 0.1, "opposed", actuator=act).wall == pytest.approx(0.09, abs=1e-15)


@pytest.mark.slow
def test_no_finger_crosses_the_axis_with_finger_contact_on():
    """The default gripper from 2 to 22 kPa: the fingers meet near the axis instead of passing it.
    (At 24.4 kPa their tips, sliding up the frictionless wall, reach a fold that the path does not
    follow: docs/grasping.md.)"""
    from usba_ctrl.grasp import grasp

    for p in (2e3, 6e3, 10e3, 16e3, 22e3):
        g = grasp(p)
        assert not g.crosses_axis and np.all(g.finger.y <= g.gripper.wall + 1e-12)


@pytest.mark.slow
def test_grasp_inverse_past_the_fingers_fold_says_how_far_it_got():
    """The default fingers' closing path folds on their wall at about 24.4 kPa with nothing found
    beyond: a hold no pressure below that reaches is 'no solution' up to there, with the most it
    holds, not the fold's convergence error."""
    from usba_ctrl.errors import NoSolutionError
    from usba_ctrl.grasp import Gripper, Sphere, grasp_pressure

    with pytest.raises(NoSolutionError, match=r"no pressure up to 24\.\d+ kPa holds 150 N.*closing path is lost"):
        grasp_pressure(100.0, Gripper(3, 0.1), Sphere(0.075), safety=1.5)

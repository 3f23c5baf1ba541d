"""Full-envelope aerodynamics (perchlink.aero.post_stall, the coefficient aircraft's sigmoid): equal to the
database inside it, continuous and periodic over -180..180 deg, the flat-plate limits at 45 and 90 deg,
and a broadside plate decelerating as the closed form with gravity off."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from perchlink.aero.post_stall import read_params, tail_planform
from perchlink.errors import InputError
from perchlink.geometry.aircraft import load_aircraft, resolve_aircraft

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ({}, {"theta_b": math.radians(-60), "theta_t": math.radians(-60), "iota": math.radians(-10)},
           {"theta_t": math.radians(10), "delta_e": math.radians(15)})
CHANNELS = ("wing_body.CL", "wing_body.CD", "wing_body.Cm", "tail.CL", "tail.CD", "tail.Cm")


def cfg_of(model, extra):
    c = dict(model.aircraft.default_config())
    c.update(extra)
    return c


def table_args(c):
    return (c["iota"], c["theta_b"], c["theta_t"] - c["theta_b"], c["delta_a"], c["delta_e"])


def test_equal_to_the_database_inside_it(model):
    rng = np.random.default_rng(1)
    lo, hi = model.table.axes["alpha"][[0, -1]]
    for extra in CONFIGS:
        c = cfg_of(model, extra)
        for a in np.concatenate([rng.uniform(lo, hi, 40), [lo, hi]]):
            got = model.lookup(float(a), c)
            want = model.table.lookup(float(a), *table_args(c))
            assert np.array_equal(got, want)
            # the right-hand side's path too (the scalar look-up)
            assert model._post_row(float(a) + 2 * math.pi, *table_args(c)[:2], c["theta_t"], c["delta_a"],
                                   c["delta_e"]) == pytest.approx(list(want), rel=1e-12, abs=1e-15)


def test_continuous_and_periodic_over_the_whole_circle(model):
    alphas = np.deg2rad(np.linspace(-180.0, 180.0, 18001))  # 0.02 deg
    lo, hi = (float(v) for v in model.table.axes["alpha"][[0, -1]])
    for extra in CONFIGS:
        c = cfg_of(model, extra)
        tot = np.array([model.coefficients(float(a), c)[:3] for a in alphas])
        ch = np.array([model.lookup(float(a), c)[[model.table.names.index(n) for n in CHANNELS]] for a in alphas])
        for arr in (tot, ch):
            assert np.isfinite(arr).all()
            # no jump anywhere: steps of 0.02 deg change nothing by more than a slope of ~6 per rad would
            assert np.abs(np.diff(arr, axis=0)).max() < 6.0 * math.radians(0.02)
        # periodic: -180 deg is 180 deg, and alpha + 360 deg is alpha
        assert tot[0] == pytest.approx(tot[-1], abs=1e-12)
        for a in (-2.0, 0.3, 1.0, 2.9):
            assert model.coefficients(a + 2 * math.pi, c)[:3] == pytest.approx(model.coefficients(a, c)[:3], abs=1e-12)
        # the blend edges themselves, from both sides
        for e in (lo, hi):
            inner = model.coefficients(e - 1e-7 * np.sign(e), c)[:3]
            outer = model.coefficients(e + 1e-7 * np.sign(e), c)[:3]
            assert inner == pytest.approx(outer, abs=1e-5)
        for e in (-math.pi / 2, math.pi / 2):  # where the Viterna matching terms end
            assert model.coefficients(e - 1e-7, c)[:3] == pytest.approx(model.coefficients(e + 1e-7, c)[:3], abs=1e-5)


def test_flat_plate_limits_at_45_and_90_deg(model):
    """At 90 deg the model states CL = 0 and CD = CDmax exactly (per component); at 45 deg CL departs from
    the plate's CDmax/2 sin 2a by Viterna's matching term A2 cos^2 a / sin a, A2 from the table edge
    (computed here independently), and |A2|/sqrt(2) is the stated tolerance."""
    p = model.post_stall.params
    assert p.cd_max_wing_body == pytest.approx(1.239) and p.cd_max_tail == pytest.approx(1.164)
    ac = model.aircraft
    assert 1.11 + 0.018 * ac.reference.span ** 2 / ac.reference.area == pytest.approx(1.239, abs=5e-4)
    st, _, ar_t, _, _ = tail_planform(ac)
    assert 1.11 + 0.018 * ar_t == pytest.approx(1.164, abs=5e-4)
    ratio = st / ac.reference.area
    c = cfg_of(model, {})  # tail incidence 0: the tail's local angle is alpha
    i = model.table.names.index
    for a90 in (math.pi / 2, -math.pi / 2):
        v = model.lookup(a90, c)
        assert abs(v[i("wing_body.CL")]) < 1e-12 and abs(v[i("tail.CL")]) < 1e-12
        assert v[i("wing_body.CD")] == pytest.approx(p.cd_max_wing_body, rel=1e-12)
        assert v[i("tail.CD")] == pytest.approx(p.cd_max_tail * ratio, rel=1e-12)
        CL, CD, _, _ = model.coefficients(a90, c)
        assert abs(CL) < 1e-12
        assert CD == pytest.approx(p.cd_max_wing_body + p.cd_max_tail * ratio + model._cd_parasite, rel=1e-12)
    hi = float(model.table.axes["alpha"][-1])
    edge = model.table.lookup(hi, *table_args(c))
    a = math.radians(45.0)
    v = model.lookup(a, c)
    for name, cdmax, k in (("wing_body", p.cd_max_wing_body, 1.0), ("tail", p.cd_max_tail, ratio)):
        cl_e, cd_e = edge[i(f"{name}.CL")] / k, edge[i(f"{name}.CD")] / k
        A2 = (cl_e - cdmax * math.sin(hi) * math.cos(hi)) * math.sin(hi) / math.cos(hi) ** 2  # Viterna
        B2 = (cd_e - p.cd_min - (cdmax - p.cd_min) * math.sin(hi) ** 2) / math.cos(hi)
        cl45, cd45 = v[i(f"{name}.CL")] / k, v[i(f"{name}.CD")] / k
        assert cl45 == pytest.approx(cdmax / 2 + A2 * math.cos(a) ** 2 / math.sin(a), rel=1e-9)
        assert abs(cl45 - cdmax / 2) <= abs(A2) / math.sqrt(2) + 1e-12
        assert cd45 == pytest.approx(p.cd_min + (cdmax - p.cd_min) / 2 + B2 * math.cos(a), rel=1e-9)
    assert abs(v[i("wing_body.CL")] - p.cd_max_wing_body / 2) < 0.25  # ARES-C: the plate within 0.25 at 45 deg


def test_post_stall_parameters_come_from_the_aircraft_file(tmp_path):
    src = resolve_aircraft("ares_c").read_text()
    assert "[post_stall]" in src
    ac = load_aircraft(resolve_aircraft("ares_c"))
    assert read_params(ac).cd_max_wing_body == pytest.approx(1.239)
    # absent: defaults 1.11 + 0.018 AR
    start = src.index("[post_stall]")
    end = src.index("\n\n", start)
    f = tmp_path / "no_post_stall.toml"
    f.write_text(src[:start] + src[end:])
    (tmp_path / "airfoils").symlink_to(ROOT / "sim" / "airfoils")
    f.write_text(f.read_text().replace('airfoil_dirs = ["../airfoils"]', 'airfoil_dirs = ["airfoils"]'))
    d = read_params(load_aircraft(f))
    assert d.enabled and d.cd_max_wing_body == pytest.approx(1.11 + 0.018 * 2.0 ** 2 / 0.56)
    assert d.cd_min == 0.02 and d.cp_travel == 0.25
    # a misspelt field is a clear error naming it
    f.write_text(src.replace("cp_travel = 0.25", "cp_travle = 0.25").replace(
        'airfoil_dirs = ["../airfoils"]', 'airfoil_dirs = ["airfoils"]'))
    with pytest.raises(InputError, match="post_stall.cp_travle"):
        read_params(load_aircraft(f))


# ---------------------------------------------------------------- the aircraft given by coefficients

PLATE = """
schema = 1
name = "broadside_plate"
[aerodynamics]
model = "coefficients"
dynamic_pressure = "tas"
[aerodynamics.lift]
CL0 = 0.0
CL_alpha = 5.0
[aerodynamics.stall]
M = 50.0
alpha0_deg = 15.0
[aerodynamics.drag]
CD0 = 0.02
k = 0.05
[aerodynamics.moment]
Cm0 = 0.0
Cm_alpha = 0.0
Cm_q = 0.0
[reference]
area_m2 = {S}
span_m = 1.0
chord_m = 0.3
x_m = 0.0
z_m = 0.0
[mass]
mass_kg = {m}
x_m = 0.0
z_m = 0.0
iyy_kg_m2 = 0.05
[propulsion]
max_thrust_n = 1.0
[actuators.delta_e]
kind = "control"
min_deg = -20.0
max_deg = 20.0
rate_deg_s = 100.0
[actuators.throttle]
kind = "throttle"
min = 0.0
max = 1.0
rate_per_s = 1.0
default = 0.0
[post_stall]
enabled = true
cd_max = {cd}
cd_min = 0.0
cp_travel = 0.0
"""


@pytest.mark.parametrize("cd", [2.0, 1.25])
def test_broadside_plate_decelerates_as_the_closed_form(tmp_path, cd):
    """Gravity off, no thrust, the plate broadside (alpha = 90 deg, u = 0): m dV/dt = -0.5 rho V^2 S CD, so
    V(t) = V0 / (1 + rho S CD V0 t / (2 m)); with the issue's CD = 2 that is V0 / (1 + rho S V0 t / m).
    Integrated by the project's RK45 (perchlink.simulation.dopri) over the model's own right-hand side
    (``simulate`` itself starts from a trim, which a broadside plate has not)."""
    from perchlink.dynamics import load_model
    from perchlink.dynamics.environment import Environment
    from perchlink.simulation.dopri import dopri45

    S, m, V0, rho = 0.2, 0.5, 10.0, 1.225
    f = tmp_path / "plate.toml"
    f.write_text(PLATE.format(S=S, m=m, cd=cd))
    model = load_model(f, env=Environment(g=0.0))
    assert model.env.density(0.0) == pytest.approx(rho, rel=1e-4)
    rho = model.env.density(0.0)
    CL, CD, Cm, _ = model.coefficients(math.pi / 2, {"delta_e": 0.0})
    assert abs(CL) < 1e-12 and CD == pytest.approx(cd, rel=1e-12) and abs(Cm) < 1e-12
    act = [0.0] * 6
    t_eval = np.linspace(0.0, 3.0, 31)
    sol = dopri45(lambda t, y: model.rhs(t, y, act, act), (0.0, 3.0), [0.0, V0, 0.0, 0.0, 0.0, 0.0],
                  rtol=1e-10, atol=1e-10, first_step=1e-3, t_eval=t_eval)
    V = np.hypot(sol.y[0], sol.y[1])
    exact = V0 / (1.0 + rho * S * cd * V0 * t_eval / (2.0 * m))
    assert np.max(np.abs(V / exact - 1.0)) < 0.005  # the bound; in fact ~1e-9
    assert np.max(np.abs(V / exact - 1.0)) < 1e-6
    assert V[-1] < 0.5 * V0  # it did decelerate substantially
    assert np.max(np.abs(sol.y[0])) < 1e-9 and np.max(np.abs(sol.y[2])) < 1e-9  # stays broadside


def _ardupilot(tmp_path, enabled: bool):
    src = resolve_aircraft("ardupilot_sitl_plane").read_text()
    assert "[post_stall]\nenabled = false" in src  # shipped: ArduPilot's own lift-only form
    f = tmp_path / f"ap_{enabled}.toml"
    f.write_text(src.replace("[post_stall]\nenabled = false", f"[post_stall]\nenabled = {str(enabled).lower()}"))
    from perchlink.dynamics import load_model

    return load_model(f)


def test_coefficient_aircraft_full_envelope(tmp_path):
    ap, full = _ardupilot(tmp_path, False), _ardupilot(tmp_path, True)
    assert ap.post_stall is None and full.post_stall is not None
    c = {"delta_e": 0.0}
    # inside the linear range nothing changes (the sigmoid's weight is < 1e-6 there)
    for a in np.deg2rad(np.linspace(-10.0, 10.0, 41)):
        x, y = ap.coefficients(float(a), c)[:3], full.coefficients(float(a), c)[:3]
        assert y[0] == pytest.approx(x[0], abs=1e-12)
        assert y[1:] == pytest.approx(x[1:], abs=1e-5)
    # the flat plate's limits at 90 deg: B&M lift 2 sign(a) sin^2 a cos a = 0, CD = CDmax
    CL, CD, _, _ = full.coefficients(math.pi / 2, c)
    assert abs(CL) < 1e-9 and CD == pytest.approx(1.251, rel=1e-9)
    a = math.radians(45.0)
    # (1 - sigma) ~ e^{-M (45 deg - alpha0)} ~ 1.5e-7 of the linear lift is left at 45 deg
    assert full.coefficients(a, c)[0] == pytest.approx(2 * math.sin(a) ** 2 * math.cos(a), abs=1e-5)
    # continuous and periodic over the circle; ArduPilot's form is neither (its drag grows with alpha^2)
    alphas = np.deg2rad(np.linspace(-180.0, 180.0, 7201))
    tot = np.array([full.coefficients(float(x), c)[:3] for x in alphas])
    assert np.abs(np.diff(tot, axis=0)).max() < 0.05
    assert tot[0] == pytest.approx(tot[-1], abs=1e-9)
    assert ap.coefficients(math.pi, c)[1] > 5 * full.coefficients(math.pi, c)[1]
    # the honest range: |alpha| > alpha0 is post_stall, and says which blend
    assert full.envelope(math.radians(40), c)["alpha"]["treatment"] == "post_stall"
    assert "lift only" in ap.envelope(math.radians(40), c)["alpha"]["model"]
    assert full.envelope(math.radians(20), c) == {}

"""The perching glider's model (numpy side), against checks that do not use its own output: a ballistic
parabola with the plates removed, the flat plate's lift and drag identities, the elevator's moment sign
and arm, the elevator's velocity from its differentiated position; the file's errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from perchlink.dynamics.glider_model import (
    GliderModel,
    GliderParams,
    flat_plate_cl_cd,
    glider_path,
    load_glider,
)
from perchlink.errors import InputError


@pytest.fixture(scope="module")
def params():
    return load_glider(glider_path("perching_glider"))


def test_shipped_file_has_the_literature_parameters(params):
    p = params
    assert (p.mass, p.iyy, p.wing_area, p.elevator_area, p.l_w, p.l_h, p.l_e, p.rho) == \
        (0.08, 0.0015, 0.0885, 0.0147, 0.0, 0.27, 0.022, 1.204)
    assert p.phi_min == pytest.approx(-0.9473, abs=1e-7) and p.phi_max == pytest.approx(0.4463, abs=1e-7)
    assert p.phi_rate_max == pytest.approx(13.0, abs=1e-7)


def test_without_plates_the_glider_flies_a_ballistic_parabola(params):
    m = GliderModel(params.replace(wing_area=0.0, elevator_area=0.0))
    x0 = np.array([-3.5, 0.1, 0.2, -0.1, 7.0, 1.5, 2.0])
    u, T = 0.7, 0.9
    sol = solve_ivp(lambda t, x: m.rhs(t, x, u), (0, T), x0, rtol=1e-11, atol=1e-12)
    g = params.g
    exact = [x0[0] + x0[4] * T, x0[1] + x0[5] * T - g * T * T / 2, x0[2] + x0[6] * T, x0[3] + u * T, x0[4],
             x0[5] - g * T, x0[6]]
    np.testing.assert_allclose(sol.y[:, -1], exact, atol=1e-9)


@pytest.mark.parametrize("alpha_deg", [-150.0, -40.0, -5.0, 10.0, 45.0, 90.0, 120.0])
@pytest.mark.parametrize("gamma_deg", [0.0, -30.0])
def test_wing_alone_gives_the_flat_plate_lift_and_drag(params, alpha_deg, gamma_deg):
    """Wing only, no rotation: the aerodynamic force (m a minus gravity) projected on the air velocity's
    direction and its normal is cL = 2 sin a cos a, cD = 2 sin^2 a on q S, for any flight-path angle."""
    p = params.replace(elevator_area=0.0)
    m = GliderModel(p)
    a, gam, V = math.radians(alpha_deg), math.radians(gamma_deg), 6.0
    x = np.array([0.0, 0.0, gam + a, 0.0, V * math.cos(gam), V * math.sin(gam), 0.0])
    xdot = m.rhs(0.0, x, 0.0)
    F = p.mass * np.array([xdot[4], xdot[5] + p.g])
    ev = np.array([math.cos(gam), math.sin(gam)])
    en = np.array([-math.sin(gam), math.cos(gam)])
    qS = 0.5 * p.rho * V * V * p.wing_area
    cl, cd = flat_plate_cl_cd(a)
    assert F @ en / qS == pytest.approx(cl, abs=1e-12)
    assert -F @ ev / qS == pytest.approx(cd, abs=1e-12)
    assert cl == pytest.approx(2 * math.sin(a) * math.cos(a)) and cd == pytest.approx(2 * math.sin(a) ** 2)
    assert xdot[6] == pytest.approx(0.0, abs=1e-12)  # the wing at the cg (l_w = 0): no moment


def test_elevator_sign_and_arm(params):
    """Level flight at 7 m/s: trailing edge up (phi < 0) pitches the nose up, down pitches it down; the
    moment is the elevator's normal force times the arm l_h cos(phi) + l_e (by hand from the geometry)."""
    m = GliderModel(params)
    base = np.array([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0])
    assert m.rhs(0.0, base, 0.0)[6] == 0.0
    for phi, sign in ((-0.3, 1), (0.3, -1), (-0.9, 1), (0.4, -1)):
        x = base.copy()
        x[3] = phi
        ld = m.loads(x, 0.0)
        assert np.sign(ld["moment"]) == sign and np.sign(m.rhs(0.0, x, 0.0)[6]) == sign
        assert ld["moment"] == pytest.approx(-ld["f_e"] * (params.l_h * math.cos(phi) + params.l_e), rel=1e-12)
        assert ld["alpha_e"] == pytest.approx(phi)  # plate angle minus the (level) flight path


def test_elevator_angle_of_attack_uses_its_point_velocity(params):
    """alpha_e from the model equals the elevator chord angle minus the direction of the elevator's
    centre of pressure velocity, obtained by differentiating its position numerically."""
    m = GliderModel(params)
    x = np.array([-1.0, 0.2, 0.6, -0.4, 4.0, -1.0, 5.0])
    u = -3.0
    p = params

    def pos(dt):
        th, ph = x[2] + x[6] * dt, x[3] + u * dt
        return np.array([x[0] + x[4] * dt - p.l_h * math.cos(th) - p.l_e * math.cos(th + ph),
                         x[1] + x[5] * dt - p.l_h * math.sin(th) - p.l_e * math.sin(th + ph)])

    h = 1e-6
    v = (pos(h) - pos(-h)) / (2 * h)
    assert m.loads(x, u)["alpha_e"] == pytest.approx(x[2] + x[3] - math.atan2(v[1], v[0]), abs=1e-8)


def test_batch_equals_single_states(params):
    m = GliderModel(params)
    rng = np.random.default_rng(3)
    X = rng.normal(size=(7, 5)) + np.array([0, 0, 0, 0, 6, 0, 0])[:, None]
    U = rng.normal(size=5)
    out = m.rhs(0.0, X, U)
    for j in range(5):
        np.testing.assert_allclose(out[:, j], m.rhs(0.0, X[:, j], U[j]), rtol=1e-14)


def test_numpy_and_casadi_sides_agree(params):
    pytest.importorskip("casadi")
    m = GliderModel(params)
    f = m.casadi_function()
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = rng.normal(size=7) * [2, 1, 1, 0.5, 3, 3, 5] + [0, 0, 0, 0, 5, 0, 0]
        u = float(rng.normal() * 5)
        np.testing.assert_allclose(np.asarray(f(x, u)).ravel(), m.rhs(0.0, x, u), rtol=1e-12, atol=1e-12)


def test_glider_file_errors(tmp_path):
    good = glider_path("perching_glider").read_text()
    bad = tmp_path / "g.toml"
    bad.write_text(good.replace('model = "flat_plate_glider"', 'model = "surfaces"'))
    with pytest.raises(InputError, match="aerodynamics.model"):
        load_glider(bad)
    bad.write_text(good.replace("mass_kg = 0.08", "mass_kg = -1"))
    with pytest.raises(InputError, match="mass.mass_kg"):
        load_glider(bad)
    bad.write_text(good.replace("max_deg = 25.5711064", "max_deg = -3"))
    with pytest.raises(InputError, match="min_deg < 0 < max_deg"):
        load_glider(bad)
    with pytest.raises(InputError, match="no glider file"):
        glider_path("nope")
    assert GliderParams().mass == 0.08


def test_the_aircraft_loader_refuses_the_glider_with_the_reason():
    from perchlink.geometry.aircraft import load_aircraft

    with pytest.raises(InputError, match="optimize perch"):
        load_aircraft(glider_path("perching_glider"))

"""An aircraft given by its stability derivatives: ArduPilot's own SITL plane (sim/aircraft/ardupilot_sitl_plane.toml).

Known answers come from outside perchlink's code: a hand solution of the three balance equations
written here from SIM_Plane's formulas (scipy), the behaviour ArduPilot's plane is known to show
(REFERENCES: cruise trims nose-down, alpha about -3.4 deg at 22.8 m/s, L/D about 1.5), a numerical
Jacobian of the nonlinear right-hand side, and the textbook short-period approximation.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import brentq, fsolve

from perchlink.dynamics import load_model
from perchlink.dynamics.environment import Environment
from perchlink.dynamics.model import ACTUATORS
from perchlink.dynamics.modes import linear_modes, plant_matrix
from perchlink.dynamics.trim import trim
from perchlink.errors import InputError
from perchlink.geometry.aircraft import load_aircraft, resolve_aircraft

AC = "ardupilot_sitl_plane"
G = 9.80665
UNIT_DEG = 20.0  # the toml's elevator mapping: one unit of ArduPilot's input = 20 deg of delta_e


def rho_1976(h: float) -> float:
    """US 1976 / ISA troposphere density, written out here (not perchlink's isa())."""
    T = 288.15 - 0.0065 * h
    p = 101325.0 * (T / 288.15) ** (G / (0.0065 * 287.05287))
    return p / (287.05287 * T)


# ---- SIM_Plane's longitudinal model, written from its formulas (REFERENCES), independent of perchlink
S, B, C, MASS = 0.45, 1.88, 0.24, 2.0
CL0, CLA, M_SIG, A0 = 0.56, 6.9, 50.0, 0.4712
CM0, CMA, CMQ, CMDE = 0.045, -0.7, -20.0, 1.0
CGX, CGZ = -0.15, -0.05
THRUST_MAX = MASS * G / 0.7


def ap_lift(a: float) -> float:
    a = min(max(a, A0 - 0.8), A0 + 0.8)
    sig = ((1 + math.exp(-M_SIG * (a - A0)) + math.exp(M_SIG * (a + A0)))
           / ((1 + math.exp(-M_SIG * (a - A0))) * (1 + math.exp(M_SIG * (a + A0)))))
    return (1 - sig) * (CL0 + CLA * a) + sig * 2 * math.copysign(1, a) * math.sin(a) ** 2 * math.cos(a)


def ap_drag(a: float) -> float:
    return 0.1 + (CL0 + CLA * a) ** 2 / (math.pi * 0.9 * B * B / S)


def ap_residuals(x, V: float, h: float) -> list[float]:
    """Level flight, gamma = 0 (theta = alpha): body x and z force balances and the pitching moment."""
    a, unit, thr = x
    rho = rho_1976(h)
    eas = V * math.sqrt(rho / 1.225)
    qbar = 0.5 * rho * eas ** 2 * S
    cl, cd = ap_lift(a), ap_drag(a)
    fx = qbar * (cl * math.sin(a) - cd * math.cos(a))
    fz = qbar * (-cl * math.cos(a) - cd * math.sin(a))
    ma = qbar * C * (CM0 + CMA * a + CMDE * unit) - CGX * fz + CGZ * fx
    return [thr * THRUST_MAX + fx - MASS * G * math.sin(a), fz + MASS * G * math.cos(a), ma]


def trim_at_speed(model, V: float, gamma: float = 0.0):
    a = brentq(lambda a: trim(model, a, {}, gamma).V - V, math.radians(-4.5), math.radians(2.0), xtol=1e-12)
    return trim(model, a, {}, gamma)


@pytest.fixture(scope="module")
def plane():
    return load_model(AC, env=Environment(altitude_m=100.0))


def test_loads_as_a_coefficient_aircraft(plane):
    ac = plane.aircraft
    assert ac.is_coefficient and ac.surfaces == () and plane.db is None
    assert plane.mass({}) == pytest.approx((2.0, 0.0, 0.0, 1.0), abs=1e-12)  # unit inertia
    for n in ("iota", "theta_b", "theta_t", "delta_a"):
        assert ac.actuators[n].min == ac.actuators[n].max == 0.0
    assert set(ACTUATORS) <= set(ac.actuators)
    assert plane.ca.k_induced == pytest.approx(1 / (math.pi * 0.9 * 1.88 ** 2 / 0.45))
    assert plane._prop[0] == pytest.approx(THRUST_MAX, rel=1e-4)


@pytest.mark.parametrize("V,h", [(22.8, 100.0), (18.0, 100.0), (22.8, 600.0)])
def test_trim_equals_hand_solution(V, h):
    """perchlink's trim at V equals the three balance equations of SIM_Plane solved directly."""
    model = load_model(AC, env=Environment(altitude_m=h))
    tp = trim_at_speed(model, V)
    x, info, ok, msg = fsolve(ap_residuals, [math.radians(-3), 0.0, 0.5], args=(V, h), full_output=True, xtol=1e-13)
    assert ok == 1, msg
    a, unit, thr = x
    assert tp.trimmable
    assert tp.alpha == pytest.approx(a, abs=1e-8)
    assert tp.throttle == pytest.approx(thr, abs=1e-7)
    assert tp.delta_e == pytest.approx(-math.radians(UNIT_DEG) * unit, abs=1e-7)  # nose-up unit -> TE up


def test_known_behaviour_cruise_nose_down(plane):
    """REFERENCES: ArduPilot's plane cruises nose-down, alpha about -3.4 deg at 22.8 m/s, L/D about 1.5,
    with a heavily damped phugoid below Lanchester's frequency."""
    tp = trim_at_speed(plane, 22.8)
    assert -3.7 < math.degrees(tp.alpha) < -3.2
    assert tp.theta < 0  # nose down in level flight
    assert 1.3 < tp.CL / tp.CD < 1.7
    modes, _ = linear_modes(plane, tp)
    ph = next(m for m in modes if m.name == "phugoid")
    assert ph.zeta > 0.3
    assert ph.wn < math.sqrt(2) * G / tp.V


@pytest.mark.parametrize("alpha_deg", [-3.4, 0.0, 3.0, 6.0])
def test_modes_equal_numerical_jacobian(plane, alpha_deg):
    """Eq. (17)'s eigenvalues equal those of a numerical Jacobian of the nonlinear right-hand side
    (this caught a thrust term in X_alpha/Z_alpha that does not exist for a body-fixed thrust)."""
    tp = trim(plane, math.radians(alpha_deg), {})
    assert tp.trimmable, tp.status
    A, _, _ = plant_matrix(plane, tp)
    y0 = [tp.V * math.cos(tp.alpha), tp.V * math.sin(tp.alpha), 0.0, tp.theta, 0.0, -100.0]
    act = [tp.config[n] for n in ACTUATORS]
    assert np.allclose(plane.rhs(0.0, y0, act, [0.0] * 6)[:4], 0.0, atol=1e-9)  # the trim is an equilibrium
    J = np.zeros((4, 4))
    h = 1e-6
    for j in range(4):
        yp, ym = list(y0), list(y0)
        yp[j] += h
        ym[j] -= h
        fp, fm = plane.rhs(0.0, yp, act, [0.0] * 6), plane.rhs(0.0, ym, act, [0.0] * 6)
        J[:, j] = (np.array(fp[:4]) - np.array(fm[:4])) / (2 * h)
    ea, ej = np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.linalg.eigvals(J))
    assert np.allclose(ea, ej, rtol=1e-5, atol=1e-6), (ea, ej)


def test_short_period_with_unit_inertia(plane):
    """The short period against Nelson's approximation built by hand from the coefficients: with
    I_y = 1 the moment derivatives are angular accelerations; Cm_alpha about the cg includes the lift
    acting 0.15 m aft (about -5 /rad)."""
    V, h = 22.8, 100.0
    tp = trim_at_speed(plane, V)
    rho = rho_1976(h)
    Q = 0.5 * rho * (rho / 1.225) * V * V  # EAS dynamic pressure in TAS terms
    a = tp.alpha

    def cm_cg(a):
        cl, cd = ap_lift(a), ap_drag(a)
        cx, cz = cl * math.sin(a) - cd * math.cos(a), -cl * math.cos(a) - cd * math.sin(a)
        return CM0 + CMA * a + (-CGX * cz + CGZ * cx) / C

    d = 1e-6
    cma = (cm_cg(a + d) - cm_cg(a - d)) / (2 * d)
    assert -5.3 < cma < -4.8
    cla = (ap_lift(a + d) - ap_lift(a - d)) / (2 * d)
    m_alpha = Q * S * C * cma / 1.0
    m_q = Q * S * C * CMQ * C / (2 * V * math.sqrt(rho / 1.225)) / 1.0  # q_hat on EAS
    z_alpha = -Q * S * (cla + ap_drag(a)) / MASS
    wn = math.sqrt(z_alpha * m_q / V - m_alpha)
    zeta = -(m_q + z_alpha / V) / (2 * wn)
    sp = next(m for m in linear_modes(plane, tp)[0] if m.name == "short_period")
    assert sp.wn == pytest.approx(wn, rel=0.02)
    assert sp.zeta == pytest.approx(zeta, abs=0.02)


def test_sigmoid_blend_continuous_and_flat_plate_past_stall():
    from perchlink.aero.coefficients import flat_plate_lift, stall_blend, static_lift
    from perchlink.geometry.aircraft import CoefficientAero

    ca = CoefficientAero(CL0=0.56, CL_alpha=6.9, stall_M=50.0, stall_alpha0=0.4712)
    # the overflow-free form equals the textbook ratio where the ratio can be evaluated
    for a in np.linspace(-1.2, 1.2, 241):
        e1, e2 = math.exp(-50 * (a - 0.4712)), math.exp(50 * (a + 0.4712))
        assert stall_blend(a, 50.0, 0.4712) == pytest.approx((1 + e1 + e2) / ((1 + e1) * (1 + e2)), abs=1e-12)
    # continuous: no jump larger than the slope allows on a fine grid, through both stalls
    a = np.linspace(-math.pi / 2, math.pi / 2, 200001)
    cl = np.array([static_lift(ca, x) for x in a])
    assert np.max(np.abs(np.diff(cl))) < 60.0 * (a[1] - a[0])  # |dCL/da| of the blend stays below ~60
    # attached: the linear lift; far past stall: the flat plate (both signs)
    assert static_lift(ca, math.radians(5)) == pytest.approx(0.56 + 6.9 * math.radians(5), abs=1e-7)  # sigma ~ 5e-9
    for deg in (50, 60, 90, 120, -50, -60, -90):
        x = math.radians(deg)
        assert static_lift(ca, x) == pytest.approx(flat_plate_lift(x), abs=1e-7)
    assert flat_plate_lift(math.radians(45)) == pytest.approx(2 * 0.5 * math.sqrt(0.5))
    # no overflow at any angle
    assert all(math.isfinite(static_lift(ca, x)) for x in (-math.pi, -3.0, 3.0, math.pi))


def test_ardupilot_alpha_clamp():
    """SIM_Plane evaluates its lift at alpha clamped to alpha0 +- 0.8 rad (so below -18.8 deg it stops)."""
    from perchlink.aero.coefficients import static_lift

    ca = load_aircraft(resolve_aircraft(AC)).coefficients
    for deg in (-19, -30, -60, 75, 90):
        assert static_lift(ca, math.radians(deg)) == pytest.approx(ap_lift(math.radians(deg)), abs=1e-12)
    assert static_lift(ca, math.radians(-30)) == static_lift(ca, math.radians(-60))


def test_flightcore_and_simulate_hold_the_trim(plane):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import FlightCore, simulate

    tp = trim_at_speed(plane, 22.8)
    core = FlightCore(plane, tp, altitude=100.0, rate_hz=400.0)
    for _ in range(400):
        core.step()
    assert core.state["z"] == pytest.approx(-100.0, abs=1e-6)
    sc = load_scenario(resolve_scenario("cruise"))
    sc.duration = 5.0
    res = simulate(plane, sc)
    assert abs(res.column("z")[-1] - res.column("z")[0]) < 1e-6
    assert res.records[-1]["V"] == pytest.approx(res.records[0]["V"], abs=1e-9)


def _write(tmp_path, text: str):
    base = (resolve_aircraft(AC)).read_text()
    p = tmp_path / "variant.toml"
    p.write_text(text(base))
    return p


def test_bad_files_are_refused_with_the_field(tmp_path):
    iota = '\n[actuators.iota]\nkind = "morph"\nmin_deg = -5\nmax_deg = 0\nrate_deg_s = 1\n'
    p = _write(tmp_path, lambda s: s + iota)
    with pytest.raises(InputError, match="does not morph") as e:
        load_aircraft(p)
    assert e.value.field == "actuators.iota"
    p = _write(tmp_path, lambda s: s.replace("CL_alpha = 6.9", "CLalpha = 6.9"))
    with pytest.raises(InputError, match="unknown coefficient") as e:
        load_aircraft(p)
    assert e.value.field == "aerodynamics.lift.CLalpha"
    p = _write(tmp_path, lambda s: s.replace('induced_on = "linear"', 'induced_on = "both"'))
    with pytest.raises(InputError, match="must be one of"):
        load_aircraft(p)
    p = _write(tmp_path, lambda s: s.replace("oswald = 0.9", "oswald = 0.9\nk = 0.05"))
    with pytest.raises(InputError, match="not both"):
        load_aircraft(p)
    p = _write(tmp_path, lambda s: s + "\n[boom]\nhinge_x_m = 0.3\nlength_m = 1\n")
    with pytest.raises(InputError, match="no \\[boom\\]"):
        load_aircraft(p)
    with pytest.raises(InputError, match="no aero database"):
        load_model(AC, db_path=tmp_path / "x.npz")


def test_textbook_options_change_the_model(tmp_path):
    """dynamic_pressure = "tas" and a total-CL polar are honoured (each could silently be ignored)."""
    eas = load_model(AC, env=Environment(altitude_m=1000.0))
    p = _write(tmp_path, lambda s: s.replace('dynamic_pressure = "eas"', 'dynamic_pressure = "tas"'))
    tas = load_model(p, env=Environment(altitude_m=1000.0))
    a = math.radians(-3.0)
    r = rho_1976(1000.0) / 1.225
    assert trim(eas, a, {}).V == pytest.approx(trim(tas, a, {}).V / math.sqrt(r), rel=1e-9)
    p = _write(tmp_path, lambda s: s.replace('induced_on = "linear"', 'induced_on = "total"').replace(
        "CL_q = 0.0 ", "CL_q = 5.0 "))
    tot = load_model(p)
    cl, cd, _, _ = tot.coefficients(a, {}, qhat=0.01)
    assert cd == pytest.approx(0.1 + tot.ca.k_induced * cl * cl, rel=1e-12)


def _cli(*args) -> dict | list:
    out = subprocess.run([sys.executable, "-m", "perchlink", *args], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_cli_trim_modes_simulate(tmp_path):
    """As a user runs them: trim, modes and simulate on the shipped file, JSON checked."""
    path = str(resolve_aircraft(AC))
    rows = _cli("trim", path, "--alpha=-3.4,0", "--json")
    assert [r["trimmable"] for r in rows] == [True, True]
    assert 21.0 < rows[0]["V_m_s"] < 23.5 and rows[0]["theta_deg"] < 0
    assert rows[1]["V_m_s"] == pytest.approx(math.sqrt(2 * MASS * G / (rho_1976(0) * S * CL0)), rel=1e-6)
    assert _cli("trim", "--aircraft", path, "--alpha=-3.4", "--json") == rows[:1]  # --aircraft as elsewhere
    recs = _cli("modes", AC, "--alpha=-3.4", "--json")
    names = {m["name"]: m for m in recs[0]["modes"]}
    assert set(names) == {"short_period", "phugoid"}
    assert 13.0 < names["short_period"]["wn_rad_s"] < 17.0 and names["short_period"]["zeta"] > 0.7
    out = tmp_path / "cruise.mcap"
    s = _cli("simulate", "cruise", "--aircraft", path, "--duration", "5", "--out", str(out), "--json")
    assert out.is_file() and s["samples"] > 1000
    assert s["V_final_m_s"] == pytest.approx(s["V_initial_m_s"], abs=1e-6)
    assert abs(s["altitude_change_m"]) < 1e-6
    t = _cli("aero", "coeffs", AC, "--alpha=0,60", "--json")
    assert t["model"] == "coefficients" and t["rows"][0]["CL"] == pytest.approx(CL0)
    bad = subprocess.run([sys.executable, "-m", "perchlink", "aero", "build", AC], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode != 0 and "no aerodynamic database" in bad.stderr

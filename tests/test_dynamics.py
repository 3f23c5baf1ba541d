"""Flight dynamics against known answers, independent methods and conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perchlink.dynamics.actuators import PiecewiseLinear, advance, rate_limited_path
from perchlink.dynamics.derivatives import tail_terms, wing_terms
from perchlink.dynamics.model import ACTUATORS, FlightModel
from perchlink.dynamics.modes import (
    lanchester_period,
    linear_modes,
    phugoid_approx,
    plant_matrix,
    short_period_approx,
)
from perchlink.dynamics.trim import trim
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.simulation.simulator import FlightCore, simulate, trim_state

D = math.radians


def test_datcom_worked_vector():
    """REFERENCES.md worked vector (a generic 2 m vehicle): CL_q 7.914, Cm_q -21.32, CL_ad 1.882, Cm_ad -7.529."""
    a_t_on_S = 3.588 * 0.9 * 0.10 / 0.5
    t = tail_terms(a_t_on_S, l_t=1.0, c=0.25, deps_dalpha=0.3643)
    w = wing_terms(4.578, 2 * math.pi, aspect=2.0 ** 2 / 0.5, sweep=0.0, xbar_c=0.05)
    assert t["CL_q"] + w["CL_q"] == pytest.approx(7.914, rel=2e-3)
    assert t["Cm_q"] + w["Cm_q"] == pytest.approx(-21.32, rel=2e-3)
    assert t["CL_alphadot"] == pytest.approx(1.882, rel=2e-3)
    assert t["Cm_alphadot"] == pytest.approx(-7.529, rel=2e-3)


def test_rate_limited_path_matches_stepping():
    """The exact piecewise-linear follower equals fine stepping of the same rule."""
    cmd = PiecewiseLinear(np.array([0.0, 1.0, 1.0, 2.0, 4.0]), np.array([0.0, 0.0, 1.0, 1.0, -1.0]))
    rate = 0.7
    tk, pk = rate_limited_path(cmd, 0.2, rate, 0.0, 5.0)
    dt = 1e-4
    p, worst = 0.2, 0.0
    for k in range(int(5.0 / dt)):
        t = k * dt
        p = advance(p, cmd(t + dt), rate, dt)
        worst = max(worst, abs(p - np.interp(t + dt, tk, pk)))
    assert worst < 2 * rate * dt + 1e-9
    assert np.all(np.abs(np.diff(pk) / np.maximum(np.diff(tk), 1e-12)) <= rate + 1e-9)


@pytest.fixture(scope="module")
def trims(model):
    return {a: trim(model, D(a), {"delta_a": D(5.0)}) for a in range(0, 11)}


def test_trim_satisfies_equations_of_motion(model, trims):
    """At a trim point the nonlinear right-hand side vanishes (Eqs. 11-13).

    The residual is judged on the aircraft's own load scale: the unbalanced forces m (du/dt, dw/dt)
    against the weight W and the unbalanced moment I_y dq/dt against W c_bar (40 N, 12.6 N m), each below
    1e-10. A wrong or missing term (a sign, the thrust moment) leaves 1e-3 or more. Trim solves Eqs. 14-16
    as one root (the level balance is linear in qS and T), so all it leaves is brentq's 1e-12 rad on the
    ruddervator (~1e-14 here); the fixed-point passes it replaced left the thrust line's moment (6 cm off
    the cg) lagged by a pass, 2e-8 W c_bar."""
    for tp in trims.values():
        assert tp.trimmable, tp.status
        y = trim_state(tp)
        act = np.array([tp.config[n] for n in ACTUATORS])
        dy, _ = model.derivatives(0.0, y, act, np.zeros(6))
        m, _, _, iy = model.mass(tp.config)
        W = m * model.env.g
        force = m * np.abs(dy[:2]) / W
        moment = iy * abs(dy[2]) / (W * model.c)
        assert np.max(force) < 1e-10 and moment < 1e-10, (math.degrees(tp.alpha), force, moment)


def test_trim_trends_fig9(model, trims):
    """Fig. 9: more ruddervator (trailing edge up) to trim at higher alpha, velocity falls with alpha,
    T/W around 1/10, and minimum power at a higher alpha than minimum thrust."""
    a = sorted(trims)
    de = np.array([trims[k].delta_e for k in a])
    V = np.array([trims[k].V for k in a])
    assert np.all(np.diff(de) < 0)
    assert np.all(np.diff(V) < 0)
    tw = np.array([trims[k].thrust_to_weight for k in a])
    assert np.all((tw > 0.04) & (tw < 0.25))
    T = np.array([trims[k].thrust for k in a])
    P = np.array([trims[k].power for k in a])
    assert a[int(np.argmin(P))] > a[int(np.argmin(T))]


def test_untrimmable_point_has_status_not_nan(model):
    tp = trim(model, D(-6.0), {"delta_a": D(-20.0), "iota": D(-15.0)})
    assert tp.status in ("no_lift", "elevator_limit", "negative_thrust")
    assert not tp.trimmable
    assert tp.as_record()["reason"]


@pytest.mark.parametrize("alpha_deg", [2.0, 6.0])
def test_eq17_matches_numerical_jacobian(model, alpha_deg):
    """Eigenvalues of Eq. (17) equal those of a numerical Jacobian of the nonlinear Eqs. (5)-(10)."""
    tp = trim(model, D(alpha_deg), {"delta_a": D(5.0)})
    A, _, _ = plant_matrix(model, tp)
    y0 = trim_state(tp)
    act = np.array([tp.config[n] for n in ACTUATORS])
    J = np.zeros((4, 4))
    h = 1e-6
    for j in range(4):
        e = np.zeros(6)
        e[j] = h
        J[:, j] = (model.derivatives(0, y0 + e, act, np.zeros(6))[0][:4]
                   - model.derivatives(0, y0 - e, act, np.zeros(6))[0][:4]) / (2 * h)
    ea = np.sort_complex(np.linalg.eigvals(A))
    ej = np.sort_complex(np.linalg.eigvals(J))
    assert np.allclose(ea, ej, rtol=0.03, atol=0.02), (ea, ej)


def test_phugoid_and_short_period_approximations(model, trims):
    """Eq. (17)'s modes against the classical approximations.

    Short period: Nelson 4.3, within 5 %. Phugoid: the approximation that holds alpha quasi-static by
    the pitch balance (M_u u + M_alpha alpha + M_q q = 0) neglects the pitch inertia and alpha-dot,
    terms of first order in lambda / lambda_sp: on a lightly damped phugoid they move its frequency at
    second order in the separation r = wn_ph / wn_sp. Measured against these exact roots on both ARES-C
    airframes (ares_c.toml, ares_c_v1.toml), seven battery positions (cg 0.13..0.23 m) and alpha
    0..8 deg: |error| <= 0.25 r^2 while the short period is a pair (r 0.04..0.16). The tolerance is
    0.5 r^2 (0.2..1.3 % here). M_u matters on this aircraft: its thrust line sits 6 cm off the cg, so
    the aerodynamic Cm0 balancing it grows as V^2 against a fixed thrust moment; without it the
    approximation ran 6-12 % low. The phugoid is also longer than Lanchester's pi sqrt(2) V / g (the pitch
    coupling Z_alpha M_q / M_alpha stretches it). Lanchester's value itself is not a requirement: on a
    light aircraft with a small static margin the phugoid runs well beyond it (REFERENCES.md, "Lesson:
    Lanchester is an approximation"; issue 14).
    """
    for a in (0, 2, 4, 6, 8):
        tp = trims[a]
        modes, _ = linear_modes(model, tp)
        ph = [m for m in modes if m.name == "phugoid"]
        sp = [m for m in modes if m.name == "short_period"]
        assert ph and sp, modes
        _, _, s = plant_matrix(model, tp)
        r = ph[0].wn / sp[0].wn
        assert abs(phugoid_approx(s)[0]) == pytest.approx(ph[0].wn, rel=0.5 * r * r), (a, r)
        assert ph[0].period > lanchester_period(tp.V)  # the pitch coupling stretches it
        rs = short_period_approx(s)
        assert abs(rs[0]) == pytest.approx(sp[0].wn, rel=0.05)
        assert -rs[0].real / abs(rs[0]) == pytest.approx(sp[0].zeta, rel=0.05)


def _scenario(name):
    return load_scenario(resolve_scenario(name))


def test_trim_holds_for_60_s(model):
    res = simulate(model, _scenario("cruise"))
    V = res.column("V")
    a = res.column("alpha")
    assert res.t[-1] == pytest.approx(60.0)
    assert np.ptp(V) < 1e-3 * V[0]
    assert np.ptp(a) < D(0.01)
    assert abs(res.y[-1, 5] - res.y[0, 5]) < 0.05  # altitude held within 5 cm over 60 s


def test_energy_conserved_without_drag_and_thrust(model):
    """With drag and thrust removed, lift does no work: 1/2 m V^2 + m g h is constant."""
    free = FlightModel(model.aircraft, model.db, drag_scale=0.0)
    sc = _scenario("doublet")
    sc.duration = 20.0
    from perchlink.simulation.scenario import command_schedules

    sched, tp0 = command_schedules(free, sc, trim(model, sc.alpha0, sc.config0))
    sched["throttle"] = PiecewiseLinear.constant(0.0)
    res = simulate(free, sc, schedules=sched, y0=trim_state(tp0, 100.0))
    m, g = free.mass(tp0.config)[0], free.env.g
    V = res.column("V")
    E = 0.5 * m * V ** 2 - m * g * res.y[:, 5]
    assert np.ptp(E) / E[0] < 1e-5
    assert np.ptp(V) > 0.5  # the doublet and the lost thrust really moved the aircraft


def test_perturbation_decays_as_modes_predict(model):
    """A pitch-rate kick from trim: the simulated phugoid has the predicted period and damping."""
    tp = trim(model, D(4.0), {"delta_a": D(0.0)})
    modes, _ = linear_modes(model, tp)
    ph = next(m for m in modes if m.name == "phugoid")
    sc = _scenario("cruise")
    sc.alpha0, sc.config0, sc.duration, sc.output_rate = D(4.0), {"delta_a": 0.0}, 6 * ph.period, 20.0
    y0 = trim_state(tp, 100.0)
    y0[0] += 0.5  # speed kick: mostly phugoid
    res = simulate(model, sc, y0=y0)
    t, V = res.t, res.column("V") - tp.V
    k = t > 2.0  # after the short period has died out
    from scipy.optimize import curve_fit

    def f(t, a, s, w, p, c):
        return a * np.exp(s * t) * np.cos(w * t + p) + c

    p0 = [0.5, ph.eigenvalues[0].real, abs(ph.eigenvalues[0].imag), 0.0, 0.0]
    popt, _ = curve_fit(f, t[k], V[k], p0=p0, maxfev=20000)
    wn_fit = math.hypot(popt[1], popt[2])
    zeta_fit = -popt[1] / wn_fit
    assert wn_fit == pytest.approx(ph.wn, rel=0.05)
    assert zeta_fit == pytest.approx(ph.zeta, abs=0.02)


def test_fixed_step_core_matches_batch(model):
    """FlightCore (RK4, the SITL's integrator) and batch RK45 fly the same doublet alike."""
    sc = _scenario("doublet")
    sc.duration = 8.0
    res = simulate(model, sc)
    from perchlink.simulation.scenario import command_schedules

    sched, tp0 = command_schedules(model, sc)
    core = FlightCore(model, tp0, altitude=sc.altitude0, rate_hz=250.0)
    worst = 0.0
    for k in range(int(8.0 * 250)):
        for n in ACTUATORS:
            core.set_command(n, sched[n](core.t + 1e-9))
        core.step()
        if k % 25 == 24:
            ref = res.y[np.argmin(np.abs(res.t - core.t))]
            worst = max(worst, abs(core.y[3] - ref[3]), abs(core.y[2] - ref[2]))
    assert worst < D(0.05)


def test_perch_vs_pitch_up_trends(model):
    """Figs. 12, 14-16, simulated: both maneuvers reduce trim velocity and thrust, pitch-up more; alpha
    peaks above 5 deg and settles near 5 deg in both. The paper's "pitch-up needs a much larger steady
    ruddervator" is claim 11, which the shipped aircraft cannot meet (its small static margin makes the
    pitch-up cheap in ruddervator): a strict xfail with the reason in tests/test_paper_claims.py, and a
    test there that the first-guess ares_c_v1.toml meets it."""
    out = {}
    for name in ("perch", "pitch_up"):
        r = simulate(model, _scenario(name))
        out[name] = r
    for r in out.values():
        V, a, T = r.column("V"), r.column("alpha"), r.column("thrust")
        assert V[-1] < V[0] - 0.5
        assert T[-1] < T[0]
        assert math.degrees(a[-1]) == pytest.approx(5.0, abs=0.5)
        assert math.degrees(a.max()) > 5.0
    dV = {n: r.column("V")[0] - r.column("V")[-1] for n, r in out.items()}
    assert dV["pitch_up"] > dV["perch"]
    peak = {n: math.degrees(r.column("alpha").max()) for n, r in out.items()}
    assert peak["pitch_up"] > peak["perch"]


def test_scenario_steps_and_doublets_are_steps(model):
    """Commanded steps jump at their time (the actuator then moves at its rate limit), not ramps."""
    from perchlink.simulation.scenario import command_schedules

    sc = _scenario("doublet")
    sched, tp0 = command_schedules(model, sc)
    de = sched["delta_e"]
    v0 = tp0.delta_e
    amp = next(c.delta for c in sc.commands if c.kind == "doublet")
    assert amp > 0
    assert de(1.999) == pytest.approx(v0)
    assert de(2.0) == pytest.approx(v0 + amp)
    assert de(2.5) == pytest.approx(v0 - amp)
    assert de(9.99) == pytest.approx(v0)
    pulse = next(c.delta for c in sc.commands if c.kind == "step")
    assert pulse < 0
    assert de(10.0) == pytest.approx(v0 + pulse)
    assert de(13.0) == pytest.approx(v0)
    sc.duration = 3.0
    res = simulate(model, sc, output_rate=1000.0)
    act = res.column("delta_e")
    k = int(np.searchsorted(res.t, 2.0))
    rate = model.aircraft.actuators["delta_e"].rate
    assert act[k - 5] == pytest.approx(v0)  # held until the step
    # after the step the surface moves at exactly its rate limit until it arrives
    assert (act[k + 5] - act[k]) / (res.t[k + 5] - res.t[k]) == pytest.approx(rate, rel=1e-3)

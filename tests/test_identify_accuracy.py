"""Short-period identification on aircraft other than the shipped one: within 3 % in wn and 0.05 in zeta of
the flying aircraft's own linear prediction, with an honest 1-sigma, and a 20 % smaller tail called
inconsistent against the unchanged aircraft.

A reduced set of scripts/identify_accuracy_table.py (which makes the variants and writes the full table of
docs/compare.md, every variant on seeds 0-5): on the default ARES-C (sim/aircraft/ares_c.toml) and the
first-guess ares_c_v1.toml, the cases in ``CASES`` (the tail x0.8 with its own aero database, the runs that
missed before, combinations, variants added after the input design was chosen). Each flies the first 9 s of the
``doublet`` scenario with the accuracy flights' input (the script's ``DESIGN``: three 1 deg doublets of 0.2 s
half period from 2 s) and the typical sensor noise; the reference is the variant's own ``linear_modes`` at the
trim for the true angle of attack before the input (``/sim/state``), not compare's own estimate of the flight
condition.
"""

from __future__ import annotations

import math

import pytest

# the default (static margin 5-10 %): the small tail on two seeds, the run that missed with the single 0.4 s
# doublet (mass x1.2, seed 5: -3.17 %), a combination, and one of the variants added after the input was chosen
CASES = [("ares_c", "tail80", 1), ("ares_c", "tail80", 2), ("ares_c", "mass120", 5), ("ares_c", "mix2", 1),
         ("ares_c", "new_cgfwd_iyy120", 1)]
# the first-guess ARES-C (static margin 25-28 %): the seed that missed on every variant before (3), a
# combination, a variant added after
CASES += [("ares_c_v1", "nominal", 3), ("ares_c_v1", "mix2", 1), ("ares_c_v1", "new_mass90_iyy60", 2)]


@pytest.fixture(scope="module")
def table(accuracy_table):
    return accuracy_table


@pytest.fixture(scope="module")
def variants(model, table, tmp_path_factory):
    d = tmp_path_factory.mktemp("variants")
    return {b: table.Variants(table.aircraft_file(b), d) for b in {c[0] for c in CASES}}


@pytest.fixture(scope="module")
def flights(table, variants, tmp_path_factory):
    d = tmp_path_factory.mktemp("variant_logs")
    out = {}
    for base, name, seed in CASES:
        m = variants[base].model(name)
        out[base, name, seed] = (m, table.fly(m, d / f"{base}_{name}_{seed}.mcap", seed))
    return out


@pytest.mark.parametrize("base,name,seed", CASES)
def test_short_period_within_3_percent_of_the_flying_aircraft(table, flights, base, name, seed):
    m, log = flights[base, name, seed]
    r = table.identify_first_short_period(m, log)
    assert r["verdict"] == "consistent", r["record"]
    assert abs(r["wn_err"]) < 0.03, r
    assert abs(r["zeta_err"]) < 0.05, r
    # the 1-sigma is honest: the error is within 3 sigma
    assert abs(r["wn"] - r["wn_pred"]) < 3 * r["wn_sigma"], r
    assert abs(r["zeta_err"]) < 3 * r["zeta_sigma"] + 0.01, r
    # the ruddervator effectiveness the fit found matches the variant's own
    cp = r["control_power"]
    assert abs(cp["rel_error"]) <= cp["allowed_rel"], cp


@pytest.mark.parametrize("seed", (1, 2))
def test_smaller_tail_inconsistent_with_the_nominal_model(model, table, variants, flights, seed):
    """The 20 % smaller tail flown and compared against the shipped ARES-C: the short period says so
    (its ruddervator pitch effectiveness is well below the nominal one), not only the trim ruddervator."""
    from perchlink.analysis.compare import compare_log

    small, log = flights["ares_c", "tail80", seed]
    c = compare_log(log, model)
    assert c.verdict == "inconsistent"
    sp = next(x for x in c.modes if x["name"] == "short_period")
    assert sp["verdict"] == "inconsistent", sp
    assert sp["control_power"]["rel_error"] < -0.10
    assert any("short_period ruddervator pitch effectiveness" in d for d in c.disagreements), c.disagreements
    # its frequency is the small tail's own (the variant's prediction relative to the nominal one), not the
    # nominal aircraft's
    p_small = table.own_prediction(small, log, sp["t0_s"])
    p_nom = table.own_prediction(model, log, sp["t0_s"])
    expected = p_small.wn / p_nom.wn - 1.0
    assert expected < -0.04 and abs(sp["wn_rel_error"] - expected) < 0.03, (sp["wn_rel_error"], expected)
    # the trim ruddervator tells the smaller tail only where the tail carries a trim load: ares_c_v1.toml (-3.90
    # deg at alpha 3, the small tail's -4.44); the calibrated default trims with its tail nearly unloaded (-0.13
    # deg, the small tail's -0.22), a difference under compare's trim tolerance
    from perchlink.dynamics.trim import trim

    d_trim = trim(small, math.radians(3.0), {}).delta_e - trim(model, math.radians(3.0), {}).delta_e
    if abs(d_trim) > math.radians(0.3):
        assert any(d.startswith("trim delta_e") for d in c.disagreements)
    assert math.isfinite(sp["identified"]["zeta"])


def test_damping_ratio_through_trace_and_determinant():
    """wn and zeta from the fitted matrix's trace and determinant: the eigenvalue's for complex roots, and for
    real roots the equivalent damping ratio (lambda1 + lambda2) / (-2 sqrt(lambda1 lambda2)) > 1."""
    import numpy as np

    from perchlink.analysis import identify

    p = np.zeros(len(identify.SP_PARAMS))
    p[[0, 1, 2, 9]] = [-3.0, -120.0, -6.0, 0.9]  # Z_a, M_a, M_q, A_aq: complex roots
    assert identify._sp_wz(p) == pytest.approx(identify._wz(identify._sp_eig(p)), rel=1e-12)
    p[[0, 1, 2, 9]] = [-12.0, -10.0, -3.0, 0.9]  # real roots
    lam = np.linalg.eigvals(identify._sp_matrix(p))
    assert np.all(np.abs(lam.imag) < 1e-12) and np.all(lam.real < 0)
    wn, zeta = identify._sp_wz(p)
    assert wn == pytest.approx(math.sqrt(lam[0].real * lam[1].real), rel=1e-12)
    assert zeta == pytest.approx(-(lam[0].real + lam[1].real) / (2 * wn), rel=1e-12) and zeta > 1


def _linear_doublet_flight(seed: int = 0, A=((-2.5, 1.0), (-90.0, -6.0))):
    """A 1 deg ruddervator doublet (edges at 1.0, 1.2, 1.4 s, each starting on a 10 Hz actuator sample) through a
    known two-state short-period model (``A``: alpha, q; by default wn 10.2 rad/s), integrated at 0.1 ms; q at
    100 Hz, alpha at 50 Hz with noise; accelerometers that are noise only (not the model's: the fit must leave
    them out)."""
    import numpy as np
    from scipy.linalg import expm

    from perchlink.analysis import segments

    rng = np.random.default_rng(seed)
    A, B, rate, amp, h = np.array(A, float), np.array([-0.3, -60.0]), 5.0, math.radians(1.0), 1e-4

    def u_at(tt):
        tt = np.asarray(tt, float)
        return sum(np.sign(d) * np.clip(rate * (tt - te), 0.0, abs(d))
                   for te, d in ((1.0, amp), (1.2, -2 * amp), (1.4, amp)))

    t = np.arange(0.0, 2.6 + h / 2, h)
    u = u_at(t)
    E = expm(np.block([[A, B[:, None]], [np.zeros((1, 3))]]) * h)
    x = np.zeros((len(t), 2))
    for k in range(len(t) - 1):
        x[k + 1] = E[:2, :2] @ x[k] + E[:2, 2] * 0.5 * (u[k] + u[k + 1])
    tq, ta, ts = t[::100], t[::200], np.round(np.arange(0.0, 2.6 + 1e-9, 0.1), 10)
    edges = [segments.Edge("delta_e", te, round(te + 0.1, 10), float(u_at(te)), float(u_at(te + 0.1)))
             for te in (1.0, 1.2, 1.4)]
    args = (tq, x[::100, 1] + rng.normal(0, 1e-3, len(tq)), ta, x[::200, 0] + rng.normal(0, 5e-4, len(ta)), edges,
            (ts, u_at(ts)), 0.0, rate, (0.5, 2.6))
    kw = {"sigma_q": 1e-3, "sigma_a": 5e-4, "airspeed": (tq, 15.0 + rng.normal(0, 0.01, len(tq)))}
    accel = (tq, rng.normal(0, 1.0, len(tq)), rng.normal(-9.8, 1.0, len(tq)))
    return args, kw, accel


def test_fit_without_the_accelerometers_keeps_the_callers_settings():
    """When the accelerometers do not fit, the short-period fit is redone without them with the caller's own
    settings: an explicit edge_lead of 0 stays 0 (the refit fell back to the open-loop default of half a step)."""
    from perchlink.analysis import identify

    args, kw, accel = _linear_doublet_flight()
    r = identify.fit_short_period(*args, **kw, accel=accel, sigma_acc=0.05, edge_lead=0.0)
    assert not r.fit["accelerometers"] and "accelerometers left out" in r.note
    ref = identify.fit_short_period(*args, **kw, edge_lead=0.0)
    lead = identify.fit_short_period(*args, **kw)  # the default: half a step on this doublet
    assert lead.wn != ref.wn  # the setting matters here (the edges start on their samples)
    assert r.wn == ref.wn and r.zeta == ref.zeta


def test_real_fitted_roots_are_both_reported():
    """A short period damped beyond zeta = 1 (real roots -4.7 and -11.3 1/s) fitted: no oscillatory mode (zeta NaN,
    the note says overdamped), and the eigenvalues are the fitted matrix's two real roots (their sum its trace,
    their product its determinant), near the model's; they were one root twice."""
    import numpy as np

    from perchlink.analysis import identify

    A = ((-12.0, 1.0), (-5.0, -4.0))
    args, kw, _ = _linear_doublet_flight(A=A)
    r = identify.fit_short_period(*args, **kw)
    assert math.isnan(r.zeta) and "fitted roots are real (overdamped)" in r.note
    l1, l2 = r.eigenvalues
    assert l1.imag == l2.imag == 0.0 and l1.real > l2.real
    Af = identify._sp_matrix([r.fit["parameters"].get(k, 1.0 if k == "A_alpha_q" else 0.0) for k in identify.SP_PARAMS])
    assert l1.real + l2.real == pytest.approx(np.trace(Af), rel=1e-9)
    assert l1.real * l2.real == pytest.approx(np.linalg.det(Af), rel=1e-9)
    true = sorted(np.linalg.eigvals(np.array(A)).real, reverse=True)
    assert [l1.real, l2.real] == pytest.approx(true, rel=0.15)

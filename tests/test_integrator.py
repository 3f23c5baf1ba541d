"""The float-level Dormand-Prince 5(4) against scipy's solve_ivp RK45, and the fast look-up path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from perchlink.simulation.dopri import dopri45


def _osc(t, y):  # damped oscillator with forcing: known smooth ODE
    return [y[1], -4.0 * y[0] - 0.3 * y[1] + math.sin(1.7 * t)]


def test_dopri_takes_scipys_steps_on_a_known_ode():
    te = np.linspace(0.0, 10.0, 501)
    kw = dict(rtol=1e-6, atol=[1e-8, 1e-8], max_step=0.1, first_step=0.01, t_eval=te)
    ref = solve_ivp(lambda t, y: _osc(t, y), (0.0, 10.0), [1.0, 0.0], method="RK45", **kw)
    got = dopri45(_osc, (0.0, 10.0), [1.0, 0.0], **kw)
    assert got.success and got.nfev == ref.nfev
    np.testing.assert_allclose(got.t, ref.t)
    np.testing.assert_allclose(got.y, ref.y, rtol=0, atol=1e-12)
    # and the solution is right: y'' + 0.3 y' + 4 y = sin(1.7 t) solved to tolerance
    fine = solve_ivp(lambda t, y: _osc(t, y), (0.0, 10.0), [1.0, 0.0], method="DOP853", t_eval=te,
                     rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(got.y - fine.y)) < 1e-4


def test_dopri_without_t_eval_returns_steps():
    got = dopri45(lambda t, y: [-y[0]], (0.0, 2.0), [1.0], rtol=1e-8, atol=1e-10, first_step=0.01)
    assert got.t[0] == 0.0 and got.t[-1] == 2.0 and got.y.shape == (1, len(got.t))
    assert got.y[0, -1] == pytest.approx(math.exp(-2.0), rel=1e-7)


@pytest.mark.parametrize("name", ["perch", "doublet"])
def test_simulate_matches_solve_ivp(model, name):
    """Same scenario, same right-hand side: the two integrators fly the same trajectory."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import simulate

    sc = load_scenario(resolve_scenario(name))
    sc.duration = 20.0
    a = simulate(model, sc)
    b = simulate(model, sc, integrator="scipy")
    np.testing.assert_array_equal(a.t, b.t)
    scale = np.array([10.0, 10.0, 1.0, 0.1, 1000.0, 1000.0]) * 1e-6  # ATOL_SCALE * atol
    assert np.all(np.max(np.abs(a.y - b.y), axis=0) < 100 * scale)


def test_lookup_list_equals_lookup_and_counts_the_same(model):
    db = model.table
    rng = np.random.default_rng(3)
    lo, hi = np.array(db._lo), np.array(db._hi)
    for p in lo + (hi - lo) * rng.random((300, 6)):
        np.testing.assert_allclose(db.lookup_list(*p), db.lookup(*p), rtol=1e-13, atol=1e-15)
    db.reset_counters()
    p = [hi[0] + 0.5, *((lo[1:] + hi[1:]) / 2)]
    with pytest.warns(Warning):
        v = db.lookup_list(*p)
    assert db.out_of_table == 1 and db.out_of_table_axes["alpha"] == 1
    np.testing.assert_allclose(v, db.lookup(hi[0], *p[1:]), rtol=1e-13, atol=1e-15)
    db.reset_counters()

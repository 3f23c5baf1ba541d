"""The speed paths against the plain ones they replace: dopri's coefficients against scipy's RK45, the
vectorized /sim/state loads (FlightModel.loads_many) against the scalar right-hand side's, the CLI's
one-subcommand parser against the full one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perchlink.dynamics import load_model
from perchlink.dynamics.model import ACTUATORS
from perchlink.simulation import dopri
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.simulation.simulator import simulate


def test_dopri_coefficients_are_scipys_bit_for_bit():
    from scipy.integrate import RK45

    assert dopri._C == RK45.C.tolist()
    assert [row for row in dopri._A] == [row[:i] for i, row in enumerate(RK45.A.tolist())]
    assert dopri._B == RK45.B.tolist() and dopri._E == RK45.E.tolist()
    assert np.array_equal(dopri._P, RK45.P)


@pytest.mark.parametrize("name,duration", [("perch", 32.0), ("landing", None), ("wind_doublet", 12.0)])
def test_records_equal_the_scalar_loads(name, duration):
    """Every /sim/state record (morphing, ground contact, wind) against derivatives() at that sample."""
    sc = load_scenario(resolve_scenario(name))
    if duration:
        sc.duration = duration
    model = load_model(None, env=sc.environment)
    res = simulate(model, sc)
    recs = res.records
    m = res._model
    step = max(1, len(res.t) // 800)
    for k in range(0, len(res.t), step):
        p, r = res._paths.at(res.t[k])
        _, ld = m.derivatives(res.t[k], res.y[k], p, r)
        rec = recs[k]
        assert [rec[n] for n in ACTUATORS] == p.tolist()
        mp = m.mass(dict(zip(ACTUATORS, p)))
        assert (rec["mass"], rec["x_cg"], rec["z_cg"], rec["iy"]) == mp
        for key, want in (("V", ld.V), ("alpha", ld.alpha), ("CL", ld.CL), ("CD", ld.CD), ("Cm", ld.Cm),
                          ("fx", ld.fx), ("fz", ld.fz), ("my", ld.my), ("thrust", ld.thrust)):
            assert math.isclose(rec[key], want, rel_tol=1e-12, abs_tol=1e-12), (name, k, key, rec[key], want)


def test_cli_registers_only_the_named_subcommand():
    from perchlink.cli import SUBCOMMANDS, _wanted, build_parser

    assert _wanted(["simulate", "perch"]) == ("simulate",)
    assert _wanted(["--help"]) == SUBCOMMANDS and _wanted([]) == SUBCOMMANDS
    full = build_parser()
    one = build_parser(["trim"])
    sub = next(a for a in one._actions if a.dest == "command")  # noqa: SLF001
    assert list(sub.choices) == ["trim"]
    a1 = one.parse_args(["trim", "--alpha", "2"])
    a2 = full.parse_args(["trim", "--alpha", "2"])
    assert vars(a1) == vars(a2)


@pytest.mark.parametrize("name,duration", [("perch", 32.0), ("wind_doublet", 12.0)])
def test_vectorized_rhs_equals_the_scalar_rhs(name, duration):
    """FlightModel.rhs_many (the one vectorized coding, here through derivatives_many) against the scalar _rhs:
    on the run's samples (morphing, wind) and off them (states perturbed, boom and tail rates of both signs),
    every derivative to rounding."""
    sc = load_scenario(resolve_scenario(name))
    sc.duration = duration
    model = load_model(None, env=sc.environment)
    res = simulate(model, sc, contact=False)
    rng = np.random.default_rng(3)
    t = res.t[::5]
    P = np.array([res._paths.at(tk)[0] for tk in t])
    R = np.array([res._paths.at(tk)[1] for tk in t])
    Y = res.y[::5].copy()
    n = len(t)
    Y2 = Y + rng.normal(0.0, 1.0, (n, 6)) * [0.5, 0.3, 0.2, 0.02, 0.0, 0.0]
    R2 = R.copy()
    R2[:, 1:3] = rng.uniform(-1.0, 1.0, (n, 2))
    for Yk, Rk in ((Y, R), (Y2, R2)):
        got = model.derivatives_many(t, Yk, P, Rk)
        want = np.array([model._rhs(float(tk), y.tolist(), p.tolist(), r.tolist(), False)[0]
                         for tk, y, p, r in zip(t, Yk, P, Rk)])
        # the terms of udot, wdot, qdot are of the order of g and of the moments over I_y: 1e-12 of those
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11)
        assert np.abs(got - want).max() > 0 or name != "perch"  # not the scalar path itself


def _direct_and_path(name):
    sc = load_scenario(resolve_scenario(name))
    model = load_model(None, env=sc.environment)
    res = simulate(model, sc, path_terms=False)
    return model, sc, res


@pytest.mark.parametrize("name", ["perch", "landing"])
def test_path_terms_equal_the_direct_rhs(name):
    """FlightModel.along (the morph-dependent terms per piece of a known actuator path) against the direct
    right-hand side with paths.at_list: at random times, on the path's knots (segment ends) and a hair either
    side, on and around the slow axes' cell boundaries (the pieces' starts), before and after the path; at
    states on and off the trajectory (beyond the table's alpha range too: the direct look-up there)."""
    model, sc, res = _direct_and_path(name)
    paths = res._paths
    pt = model.along(paths)
    rng = np.random.default_rng(11)
    T = sc.duration
    starts = [s for i in range(-1, len(paths.t)) for s in pt._segment(i)[0][1:]]  # cell crossings inside segments
    assert name != "perch" or len(starts) >= 5  # the morph crosses cells of the slow axes
    ts = np.concatenate([rng.uniform(0.0, T, 400), paths.t, starts, [-1.0, T + 1.0]])
    ts = np.concatenate([ts, ts + 1e-12, ts - 1e-12, ts + 1e-7])
    rng.shuffle(ts)
    used = 0
    for t in ts.tolist():
        k = min(max(int(np.searchsorted(res.t, t)), 0), len(res.t) - 1)
        y = (res.y[k] + rng.normal(0.0, 1.0, 6) * [1.0, 1.0, 0.3, 0.05, 0.0, 0.0]).tolist()
        if rng.random() < 0.05:
            y[1] = y[0] * 0.6  # alpha ~31 deg: beyond the table (post-stall or clamped): the direct look-up
        p, r = paths.at_list(t)
        want = model.rhs(t, y, p, r)
        got = pt.rhs(t, y)
        # the terms of udot, wdot are of the order of g, those of qdot of the moments over I_y: 1e-12 of those
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11)
        used += pt._piece[3] is not None
    assert used > 0.9 * len(ts)  # the cached reduction, not the fallback
    assert pt.calls == len(ts)


def test_iy_rate_in_closed_form_equals_the_central_difference():
    from perchlink.dynamics.model import _iy_central_difference

    model = load_model(None)
    model._shape_terms(0.0, 0.0)
    mm = model.aircraft.__dict__["_mass_model"]
    rng = np.random.default_rng(5)
    for tb, tt, rb, rt in rng.uniform([-1.3, -1.6, -2.0, -2.0], [0.3, 0.5, 2.0, 2.0], (500, 4)).tolist():
        # the central difference's own rounding: ~1e-16 of I_y over the step 2e-4
        assert _iy_central_difference(mm, tb, tt, rb, rt) == pytest.approx(model._iy_rate(tb, tt, rb, rt), abs=1e-11)


def test_simulate_along_the_path_equals_the_direct_simulate():
    """The whole perch flown with the path's terms (the default) and with the direct right-hand side: the same
    flight within the integration's tolerance (rtol 1e-6: step sequences may part at rounding)."""
    model, sc, direct = _direct_and_path("perch")
    res = simulate(model, sc)
    assert np.array_equal(res.t, direct.t)
    tol = np.array([1e-3, 1e-3, 1e-3, 1e-4, 2e-3, 2e-3])  # u, w m/s, q rad/s, theta rad, x, z m
    assert (np.abs(res.y - direct.y).max(axis=0) < tol).all(), np.abs(res.y - direct.y).max(axis=0)
    assert abs(res.nfev - direct.nfev) < 0.05 * direct.nfev


def test_path_terms_beyond_the_table_take_the_direct_look_up():
    """A path whose boom angle leaves the table (clamped there, counted and warned by the direct look-up): the
    pieces outside have no reduction, the calls there are the direct ones (the same counts), inside equal."""
    import warnings

    from perchlink.dynamics.actuators import ActuatorPaths

    model = load_model(None)
    ax = model.table.axes["theta_b"]
    p0 = [0.0, float(ax[0]) + 0.05, float(ax[0]) + 0.05, 0.0, 0.0, 0.5]
    p1 = list(p0)
    p1[1] = p1[2] = float(ax[0]) - 0.2  # boom and tail together: the tail incidence stays
    paths = ActuatorPaths(ACTUATORS, [(np.array([0.0, 1.0, 2.0]), np.array([a, b, b])) for a, b in zip(p0, p1)])
    pt = model.along(paths)
    y = [18.0, 1.0, 0.05, 0.05, 0.0, -100.0]
    used = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t in np.linspace(0.0, 2.5, 101).tolist():
            before = model.table.out_of_table
            want = model.rhs(t, y, *paths.at_list(t))
            direct_count = model.table.out_of_table - before
            got = pt.rhs(t, y)
            assert model.table.out_of_table - before == 2 * direct_count  # the path's call looked up directly
            assert not direct_count or pt._piece[3] is None
            used = used + (pt._piece[3] is not None)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11)
    assert 5 < used < 15  # inside the table (t < 0.2 s): the reduction; beyond: the direct look-up

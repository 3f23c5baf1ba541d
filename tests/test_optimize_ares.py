"""The ARES-C perch optimizer: the CasADi right-hand side against the simulator's, and a coarse perch
(frozen and morphing) solved, written as a scenario and re-flown by the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

ca = pytest.importorskip("casadi")


def _random_points(model, n, seed):
    rng = np.random.default_rng(seed)
    ax = model.table.axes
    lo = {k: float(v[0]) for k, v in ax.items()}
    hi = {k: float(v[-1]) for k, v in ax.items()}
    acts = model.aircraft.actuators
    for _ in range(n):
        V = rng.uniform(4.0, 30.0)
        a = rng.uniform(lo["alpha"], hi["alpha"])
        y = [V * math.cos(a), V * math.sin(a), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-10, 10),
             -rng.uniform(10, 200)]
        tb = rng.uniform(lo["theta_b"], hi["theta_b"])
        tt = tb + rng.uniform(lo["tail_incidence"], hi["tail_incidence"])
        act = [rng.uniform(lo["iota"], hi["iota"]), tb, tt, rng.uniform(lo["delta_e"], hi["delta_e"]),
               rng.uniform(lo["delta_a"], hi["delta_a"]), rng.uniform(0, 1)]
        rate = [rng.uniform(-1, 1) * acts[n].rate for n in ("iota", "theta_b", "theta_t", "delta_e", "delta_a",
                                                              "throttle")]
        yield y, act, rate


def test_casadi_rhs_equals_the_simulators(model):
    """Inside the table the CasADi form (linear interpolant over the same arrays) is FlightModel.rhs."""
    from perchlink.optimize.ares_rhs import casadi_rhs

    f = casadi_rhs(model)
    worst = 0.0
    for y, act, rate in _random_points(model, 60, 3):
        ref = np.array(model.rhs(0.0, y, act, rate))
        got = np.asarray(f(y, act, rate)).ravel()
        worst = max(worst, float(np.max(np.abs(got - ref) / (1.0 + np.abs(ref)))))
    assert worst < 1e-9
    # the rates matter (Eq. 3's dI_y/dt): a moving boom changes qdot, in both forms alike
    y, act, _ = next(_random_points(model, 1, 5))
    y[2] = 0.8
    r0, r1 = [0.0] * 6, [0.0, 0.2, -0.3, 0, 0, 0]
    d_ref = model.rhs(0.0, y, act, r1)[2] - model.rhs(0.0, y, act, r0)[2]
    d_got = float(f(y, act, r1)[2] - f(y, act, r0)[2])
    assert abs(d_ref) > 1e-4 and d_got == pytest.approx(d_ref, rel=1e-9, abs=1e-12)


def test_smoothed_table_tends_to_the_table(model):
    """The continuation's table: weights sum to 1, and the rounded corners vanish as eps -> 0."""
    from perchlink.optimize.ares_rhs import smooth_table, table_interpolant

    exact = table_interpolant(model)
    rng = np.random.default_rng(7)
    ax = list(model.table.axes.values())
    lo = np.array([a[0] for a in ax])
    hi = np.array([a[-1] for a in ax])
    pts = lo + (hi - lo) * rng.random((200, 6))
    pts[:, 4] = 0.0  # delta_a at the smoothed table's fixed value
    ref = np.asarray(exact(pts.T))
    errs = []
    for eps in (0.05, 0.005, 0.0005):
        got = np.asarray(smooth_table(model, eps)(pts[:, [0, 1, 2, 3, 5]].T))
        errs.append(float(np.max(np.abs(got - ref))))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-4


@pytest.fixture(scope="module")
def coarse(model, tmp_path_factory):
    """A short, coarse perch (4 intervals, at most 2 s), frozen and morphing, written and re-flown."""
    from perchlink.optimize.ares import AresPerchProblem, optimize_ares

    p = AresPerchProblem(name="coarse", t_min=1.0, t_max=2.0, t_guess=1.8, intervals=4, corridor_margin=0.3,
                         alpha_margin=0.01)
    out = tmp_path_factory.mktemp("ares") / "coarse.toml"
    rec, res = optimize_ares(model, p, out=out, smoothing=(0.01,))
    return rec, res, out


def test_coarse_perch_is_feasible_and_morphing_no_worse(coarse):
    rec, res, _ = coarse
    for name in ("frozen", "morphing"):
        r = res[name]
        assert r.defect_max < 1e-6, (name, r.status, r.defect_max)  # on the exact table
        assert r.final_speed < r.V[0] - 1.0  # it slows down
        lo, hi = -math.radians(6.0), math.radians(16.0)
        assert lo - 1e-6 <= r.alpha_knots.min() and r.alpha_knots.max() <= hi + 1e-6
        assert np.all(np.abs(-r.x[:, 5] - r.altitude0) <= 3.0 + 1e-6)
    fz, mo = res["frozen"], res["morphing"]
    assert np.allclose(fz.act[:, :3], fz.act[0, :3])  # frozen: the morph does not move
    assert mo.cost <= fz.cost + 1e-9 and rec["comparison"]["morphing_no_worse"]


def test_written_schedule_reflies_to_the_optimum(coarse, model):
    """The written scenario loads, its commands are the optimum's actuator knots, and the simulator
    (RK45, rtol 1e-9) flies it to the optimum's end (the collocation's own error on this coarse mesh)."""
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.simulation.scenario import command_schedules, load_scenario

    rec, res, out = coarse
    sc = load_scenario(out)
    sched, _ = command_schedules(model, sc)
    r = res["morphing"]
    for j, n in enumerate(ACTUATORS):
        np.testing.assert_allclose([sched[n](t) for t in r.t], r.act[:, j], atol=1e-9)
    rs = rec["results"]["morphing"]["resimulated"]
    assert rs["t_end_s"] == pytest.approx(r.T)
    assert abs(rs["speed_error_m_s"]) < 0.2 and rs["position_error_m"] < 0.5

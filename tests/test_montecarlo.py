"""Monte Carlo: the batch engine against the single-flight simulator, reproducibility, flags, CLI, Dask."""

from __future__ import annotations

import copy
import json
import math
import pickle
from dataclasses import replace

import numpy as np
import pytest

from perchlink.analysis.montecarlo import parse_dispersion, run_montecarlo
from perchlink.dynamics.environment import Gust
from perchlink.dynamics.model import FlightModel
from perchlink.dynamics.turbulence import Dryden
from perchlink.errors import InputError
from perchlink.simulation.batch import disperse_aircraft, fly_batch, setup_runs, single_flight
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.simulation.simulator import simulate


@pytest.fixture(scope="module")
def fast_perch(model):
    """The first 4 s of the perch maneuver compressed into 5 s, with a 1-cos gust; and 1 s of it in Dryden
    turbulence sampled on the 250 Hz step grid (an adaptive RK45 takes short steps through the samples'
    kinks: kept short)."""
    sc = load_scenario(resolve_scenario("perch"))
    sc.duration = 4.0
    sc.maneuver = replace(sc.maneuver, t_start=0.5, t_end=5.5)
    sc.environment = replace(sc.environment, gusts=(Gust(1.0, 1.0, 0.5, 0.8),))
    m = copy.copy(model)
    m.env = sc.environment
    env_t = replace(sc.environment, gusts=(Dryden(0.6, 0.4, 60.0, 30.0, 24.0, seed=1, dt=0.004),))
    sc_t = replace(sc, duration=1.0, environment=env_t)
    m_t = copy.copy(model)
    m_t.env = env_t
    return m, sc, m_t, sc_t


PARAMS = [{}, {"mass_scale": 1.08, "cg_dx_m": 0.01, "gust_scale": 2.0},
          {"iy_scale": 1.3, "parasite_scale": 1.5, "wind_x_m_s": -2.0, "wind_z_m_s": 0.3},
          {"tail_incidence_deg": 1.0, "du0_m_s": 1.0, "alpha0_deg": 1.0, "altitude0_m": 80.0}]


def _compare(m, sc, params, seeds, tol):
    nom, setups = setup_runs(m, sc, params, seeds)
    res = fly_batch(m, sc, setups, nom, traces=tuple(range(len(params))), trace_rate_hz=250.0)
    assert res.flags == [""] * len(params), res.notes
    for i, rs in enumerate(setups):
        mi, sci, sched, y0 = single_flight(m, rs)
        r = simulate(mi, sci, schedules=sched, y0=y0, rtol=1e-9, atol=1e-9)
        tr = res.traces[i]
        assert np.array_equal(tr["t"], r.t)
        alpha = np.array([rec["alpha"] for rec in r.records])
        V = np.array([rec["V"] for rec in r.records])
        assert np.abs(tr["alpha"] - alpha).max() < tol, i
        assert np.abs(tr["V"] - V).max() < 10 * tol, i
        assert np.abs(tr["altitude"] + r.y[:, 5]).max() < 100 * tol, i
        assert np.abs(tr["theta"] - r.y[:, 3]).max() < tol, i
        assert res.outcomes["V_final_m_s"][i] == pytest.approx(V[-1], abs=10 * tol)
        assert res.outcomes["altitude_change_m"][i] == pytest.approx(r.y[0, 5] - r.y[-1, 5], abs=100 * tol)
    return res


def test_batch_engine_equals_single_flight_simulator_per_run(fast_perch):
    # RK4 at 250 Hz against RK45 at rtol 1e-9: both within ~1e-7 of the exact flight
    m, sc, m_t, sc_t = fast_perch
    res = _compare(m, sc, PARAMS, [0, 5, 6, 7], 2e-6)
    for i in range(1, len(PARAMS)):  # the runs really differ from the nominal one
        assert np.abs(res.traces[0]["alpha"] - res.traces[i]["alpha"]).max() > 1e-4
    # in Dryden turbulence, each run its own realization (seeds) and intensity
    res = _compare(m_t, sc_t, [{}, {"turbulence_scale": 2.0, "mass_scale": 0.95}], [3, 4], 2e-6)
    assert np.abs(res.traces[0]["alpha"] - res.traces[1]["alpha"]).max() > 1e-3


def test_run_model_is_the_model_of_the_dispersed_aircraft(fast_perch):
    m, sc = fast_perch[:2]
    nom, (rs,) = setup_runs(m, sc, [{"mass_scale": 1.1, "cg_dx_m": -0.01, "iy_scale": 0.8, "parasite_scale": 2.0}])
    mi = single_flight(m, rs)[0]
    fresh = FlightModel(rs.aircraft, m.table, rs.environment)
    y, act, rate = [15.0, 1.0, 0.1, 0.05, 0.0, -100.0], [-0.02, -0.3, -0.4, 0.01, 0.0, 0.2], [0, 0.1, -0.2, 0, 0, 0]
    assert mi.rhs(0.3, y, act, rate) == fresh.rhs(0.3, y, act, rate)
    m0 = m.mass({"theta_b": -0.3, "theta_t": -0.4})
    m1 = mi.mass({"theta_b": -0.3, "theta_t": -0.4})
    assert m1[0] == pytest.approx(1.1 * m0[0]) and m1[1] == pytest.approx(m0[1] - 0.01)
    assert disperse_aircraft(m.aircraft, {}) is m.aircraft


def test_batch_right_hand_side_is_the_scalar_one_per_run(fast_perch):
    """The batch engine's right-hand side (FlightModel.rhs_many over runs, its table reduction, mass sums,
    thrust and winds) against each run's scalar FlightModel._rhs: the same RK4 stages (the nominal paths'
    positions and rates at the stage times plus the run's command offsets) give the same states to
    rounding for 1 s of the dispersed morphing maneuver with a gust, step after step."""
    m, sc = fast_perch[:2]
    nom, setups = setup_runs(m, sc, PARAMS, [0, 5, 6, 7])
    sc1 = replace(sc, duration=1.0)
    res = fly_batch(m, sc1, setups, nom, traces=tuple(range(len(PARAMS))), trace_rate_hz=250.0)
    dt, hd = 1.0 / 250.0, 0.5 / 250.0
    at = nom.paths.at_list
    for i, rs in enumerate(setups):
        mi = single_flight(m, rs)[0]
        off = rs.offsets.tolist()

        def stage(t, _off=off):
            p, r = at(t)
            return [a + o for a, o in zip(p, _off)], r

        y = rs.y0.tolist()
        tr = res.traces[i]
        for k in range(250):
            t = k * dt
            (p0, r0), (pm, rm), (p1, r1) = stage(t), stage(t + hd), stage(t + dt)
            k1 = mi._rhs(t, y, p0, r0, False)[0]
            k2 = mi._rhs(t + hd, [a + hd * b for a, b in zip(y, k1)], pm, rm, False)[0]
            k3 = mi._rhs(t + hd, [a + hd * b for a, b in zip(y, k2)], pm, rm, False)[0]
            k4 = mi._rhs(t + dt, [a + dt * b for a, b in zip(y, k3)], p1, r1, False)[0]
            y = [a + (dt / 6.0) * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4)]
            assert tr["t"][k + 1] == pytest.approx(t + dt, abs=1e-12)
            assert tr["theta"][k + 1] == pytest.approx(y[3], abs=1e-12), (i, k)
            assert tr["altitude"][k + 1] == pytest.approx(-y[5], abs=1e-10), (i, k)
            assert tr["x"][k + 1] == pytest.approx(y[4], abs=1e-10), (i, k)
        wx, wz = mi.env.wind(1.0)
        ct, st = math.cos(y[3]), math.sin(y[3])
        ua, wa = y[0] - (wx * ct - wz * st), y[1] - (wx * st + wz * ct)
        assert tr["V"][-1] == pytest.approx(math.hypot(ua, wa), abs=1e-11)
        assert tr["alpha"][-1] == pytest.approx(math.atan2(wa, ua), abs=1e-12)
    assert np.abs(res.traces[0]["theta"] - res.traces[1]["theta"]).max() > 1e-4  # the runs differ


def test_batch_trim_equals_trim(fast_perch):
    from perchlink.dynamics.trim import trim
    from perchlink.simulation.batch import _prepare, _run_model, nominal, trim_many

    m, sc = fast_perch[:2]
    rng = np.random.default_rng(1)
    params = [{"mass_scale": float(rng.normal(1, 0.05)), "cg_dx_m": float(rng.normal(0, 0.01)),
               "parasite_scale": float(rng.uniform(0.5, 2)), "alpha0_deg": float(rng.uniform(-3, 10)),
               "tail_incidence_deg": float(rng.normal(0, 1))} for _ in range(40)]
    params.append({"mass_scale": 4.0, "alpha0_deg": -2.0})  # beyond the thrust: trim_many leaves it to trim
    nom = nominal(m, sc)
    runs = [_prepare(m, sc, p, nom, 0) for p in params]
    fast = trim_many(m, runs)
    for rs, tb in zip(runs, fast):
        ts = trim(_run_model(m, rs.aircraft, rs.environment), rs.scenario.alpha0, rs.scenario.config0,
                  rs.scenario.gamma0)
        if tb is None:
            assert ts.status != "ok"
            continue
        assert ts.status == "ok"
        assert tb.delta_e == pytest.approx(ts.delta_e, abs=1e-9) and tb.V == pytest.approx(ts.V, rel=1e-9)
        assert tb.throttle == pytest.approx(ts.throttle, abs=1e-9) and tb.theta == ts.theta
    assert fast[-1] is None and sum(t is None for t in fast) < 10


def test_draws_do_not_depend_on_runs_or_chunks_and_flags_are_never_quiet(fast_perch):
    m, sc = fast_perch[:2]
    sc2 = replace(sc, duration=1.0)
    d = [parse_dispersion("mass_scale=normal(1,0.02)"), parse_dispersion("wind_x_m_s=uniform(-1,1)")]
    a = run_montecarlo(m, sc2, d, 7, seed=9, chunk=3)
    b = run_montecarlo(m, sc2, d[::-1], 5, seed=9, chunk=5)
    for k in ("mass_scale", "wind_x_m_s"):
        assert np.array_equal(a.columns[k][:5], b.columns[k])
    np.testing.assert_allclose(a.columns["V_final_m_s"][:5], b.columns["V_final_m_s"], rtol=1e-12)
    c = run_montecarlo(m, sc2, d, 5, seed=10, chunk=5)
    assert not np.array_equal(a.columns["mass_scale"][:5], c.columns["mass_scale"])
    # a run that reaches the ground, one that leaves the table: flagged, no final values, failures
    runs = [{"altitude0_m": 0.3, "wind_z_m_s": 4.0}, {"alpha0_deg": 14.0, "du0_m_s": -1.0}, {}]
    nom, setups = setup_runs(m, sc2, runs)
    res = fly_batch(m, sc2, setups, nom)
    assert res.flags == ["ground", "left_table", ""], res.notes
    assert np.isnan(res.outcomes["V_final_m_s"][:2]).all() and np.isfinite(res.outcomes["V_final_m_s"][2])
    assert 0 < res.flag_time[0] < 1.0 and any("aerodynamic table" in n for n in res.notes)


def test_dispersion_parsing_errors():
    assert parse_dispersion("mass_scale=1.05").draw(0, 3) == 1.05
    d = parse_dispersion("cg_dx_m=truncnormal(0,0.01,-0.005,0.005)")
    assert all(-0.005 <= d.draw(1, i) <= 0.005 for i in range(50))
    for bad, msg in (("mass=normal(1,0.1)", "not a run parameter"), ("mass_scale", "NAME=DIST"),
                     ("mass_scale=gauss(1,2)", "not a distribution"), ("mass_scale=normal(1)", "takes 2"),
                     ("mass_scale=uniform(2,1)", "LO <= HI"), ("mass_scale=normal(1,-1)", ">= 0")):
        with pytest.raises(InputError, match=msg):
            parse_dispersion(bad)


def test_cli_writes_table_summary_and_plots(tmp_path, capsys):
    pq = pytest.importorskip("pyarrow.parquet")
    from perchlink.cli import main

    out = tmp_path / "mc"
    rc = main(["montecarlo", "doublet", "--runs", "12", "--duration", "1", "--seed", "4", "--vary",
               "mass_scale=normal(1,0.03)", "--vary", "alpha0_deg=uniform(1,3)", "--out", str(out), "--json",
               "--max-alpha", "2.5"])
    cap = capsys.readouterr()
    assert rc == 0
    s = json.loads(cap.out)
    assert s["runs"] == 12 and s["succeeded"] + s["failed"] == 12
    t = pq.read_table(out / "outcomes.parquet").to_pydict()
    assert t["run"] == list(range(12))
    peak = np.array(t["alpha_peak_deg"])
    assert s["failed"] == int(np.sum(peak > 2.5)) > 0  # --max-alpha counts as a failure
    assert s["failures"]["alpha_limit"]["count"] == s["failed"]
    assert math.isclose(s["outcomes"]["alpha_peak_deg"]["max"], float(np.max(peak[peak <= 2.5])))
    for f in ("histograms.png", "dispersion.png", "trajectories.rrd", "summary.json"):
        assert (out / f).stat().st_size > 1000 or f == "summary.json"
    assert json.loads((out / "summary.json").read_text())["runs"] == 12
    assert "montecarlo" not in cap.err  # no progress bar off a terminal
    rc = main(["montecarlo", "doublet", "--runs", "2", "--vary", "mass=normal(1,2)", "--out", str(out)])
    assert rc == 2 and "not a run parameter" in capsys.readouterr().err


def test_dask_cluster_gives_the_local_results(fast_perch):
    distributed = pytest.importorskip("distributed")
    _, _, m, sc = fast_perch
    sc2 = replace(sc, duration=1.0)
    d = [parse_dispersion("mass_scale=normal(1,0.02)"), parse_dispersion("turbulence_scale=uniform(0.5,2)")]
    from perchlink.analysis.montecarlo import Task

    pickle.loads(pickle.dumps(Task(m, sc2, d, 1)))  # what a remote worker receives
    local = run_montecarlo(m, sc2, d, 6, seed=2, chunk=4)
    cluster = distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=1, protocol="tcp",
                                       host="127.0.0.1", dashboard_address="127.0.0.1:0")
    try:
        remote = run_montecarlo(m, sc2, d, 6, seed=2, chunk=4, scheduler=cluster.scheduler_address)
    finally:
        cluster.close()
    assert remote.where.startswith("tcp://127.0.0.1")
    for k, v in local.columns.items():
        if v.dtype == object:
            assert list(v) == list(remote.columns[k]), k
        else:
            np.testing.assert_array_equal(v, remote.columns[k], err_msg=k)
    with pytest.raises(InputError, match="cannot reach"):
        run_montecarlo(m, sc2, d, 2, scheduler="tcp://127.0.0.1:9", connect_timeout_s=1.0)

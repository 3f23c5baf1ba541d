"""compare in wind: constant head/tail wind, 1-cos gusts and light turbulence must not make the true model
look inconsistent, and must not hide a wrong one (the aft-cg variant).

The flights are ``sim/scenarios/wind_doublet.toml`` (a doublet, a 1 m/s tail gust inside what would be a
trim segment, phugoid steps) with its environment replaced, simulated with the typical sensor noise and
the GPS receiver's ground velocity (``perchlink simulate --noise``'s telemetry). Logs are made once per
module.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perchlink.dynamics.environment import Environment, Gust, Turbulence

ENVS = {
    "head5": Environment(wind_x=-5.0),  # the air moves against the flight (x forward): a head wind
    "tail5": Environment(wind_x=5.0),
    "gust1": None,  # the scenario's own: a 1 m/s tail gust at 12 s, 1.5 s long
    "gust2": Environment(gusts=(Gust(12.0, 1.5, 0.0, 2.0),)),  # 2 m/s vertical (down) gust
    "turb": Environment(gusts=(Turbulence(0.15, 0.15, 0.1, seed=1),)),  # light, band-limited
}
TAIL_WIND = {"head5": -5.0, "tail5": 5.0, "gust1": 0.0, "gust2": 0.0, "turb": 0.0}
SEED = 1


@pytest.fixture(scope="module")
def model(model_v1):
    """Pinned to ares_c_v1.toml: this is about wind and compare, and needs phugoid steps whose short-period
    windows the linear prediction at the pre-step condition describes. On the shipped aircraft a held step moves
    the trim far (static margin 5-10 %; test_compare.test_step_window_short_period_on_the_shipped_aircraft,
    a strict xfail): head5's 22-s step window reads wn 14 % low against an allowed 12.5 %."""
    return model_v1


@pytest.fixture(scope="module")
def scenario():
    from perchlink.simulation.scenario import load_scenario, resolve_scenario

    return load_scenario(resolve_scenario("wind_doublet"))


@pytest.fixture(scope="module")
def aft(model, tmp_path_factory):
    from test_compare import aft_cg_aircraft

    from perchlink.dynamics.model import FlightModel
    from perchlink.geometry.aircraft import load_aircraft

    return FlightModel(load_aircraft(aft_cg_aircraft(tmp_path_factory.mktemp("aft"), "ares_c_v1.toml")), model.db,
                       model.env)


def _fly(m, sc, env_name, out):
    from perchlink.dynamics.model import FlightModel
    from perchlink.workflows import simulate_to_log

    env = ENVS[env_name] or sc.environment
    simulate_to_log(FlightModel(m.aircraft, m.db, env), dataclasses.replace(sc, environment=env), out, noise=True,
                    seed=SEED)
    return out


@pytest.fixture(scope="module")
def true_logs(model, scenario, tmp_path_factory):
    d = tmp_path_factory.mktemp("wind_true")
    return {k: _fly(model, scenario, k, d / f"{k}.mcap") for k in ENVS}


@pytest.fixture(scope="module")
def true_results(model, true_logs):
    from perchlink.analysis.compare import compare_log

    return {k: compare_log(p, model) for k, p in true_logs.items()}


@pytest.mark.parametrize("env", list(ENVS))
def test_true_model_consistent_in_wind(true_results, env):
    c = true_results[env]
    assert c.verdict == "consistent", c.disagreements
    # something was compared: a trim segment and an identified mode (the phugoid after the steps)
    assert c.trims, c.notes
    assert any(m["verdict"] == "consistent" for m in c.modes), [(m["name"], m["verdict"], m["note"]) for m in c.modes]
    w = c.as_record()["wind"]
    assert w is not None and "GPS" in w["source"]
    assert w["tail_wind_mean_m_s"] == pytest.approx(TAIL_WIND[env], abs=0.25), w
    assert abs(w["vertical_mean_m_s"]) < 0.2, w


@pytest.mark.parametrize("env", ["gust1", "gust2"])
def test_gust_found_and_kept_out_of_trims(true_results, env):
    c = true_results[env]
    d = c.wind.disturbed
    assert any(a <= 12.5 and b >= 13.0 for a, b, _ in d), d  # the gust blows 12.0-13.5 s
    spans = [(s["t0_s"], s["t1_s"]) for s in c.trims]
    assert all(not (a <= 13.5 and b >= 12.0) for a, b in spans), spans
    assert any("disturbed air" in n for n in c.notes)
    # the segment that was found before the gust is still there
    assert any(s["t0_s"] < 5.0 and s["t1_s"] > 9.0 for s in c.trims)


def test_calm_air_no_gust(true_results):
    for env in ("head5", "tail5"):
        assert true_results[env].wind.disturbed == [], (env, true_results[env].wind.disturbed)


def test_turbulence_short_period_not_held_against_the_model(true_results):
    c = true_results["turb"]
    sp = [m for m in c.modes if m["name"] == "short_period"]
    assert sp and all(m["verdict"] in ("not identified", "consistent", "inconclusive") for m in sp)
    for m in sp:
        if m["verdict"] == "not identified":
            assert "gyro noise unexplained" in m["note"] or "oscillatory" in m["note"], m["note"]


@pytest.mark.parametrize("env", list(ENVS))
def test_aft_cg_still_inconsistent_in_wind(model, aft, scenario, tmp_path, env):
    from perchlink.analysis.compare import compare_log

    c = compare_log(_fly(aft, scenario, env, tmp_path / f"aft_{env}.mcap"), model)
    assert c.verdict == "inconsistent"
    assert any(d.startswith("trim delta_e") for d in c.disagreements), c.disagreements


def test_gps_velocity_is_measured_with_noise(true_logs):
    """The GPS receiver's ground velocity in GLOBAL_POSITION_INT: truth (u, w, theta over the ground) plus
    the sensor model's 0.1 m/s noise, not the truth itself."""
    from perchlink.recording.reader import read_log

    log = read_log(true_logs["head5"])
    topic = next(t for t in log.topics if t.endswith("/GLOBAL_POSITION_INT"))
    g = log.arrays(topic)
    s = log.arrays("/sim/state")
    vn_true = np.interp(g["t"], s["t"], s["u"] * np.cos(s["theta"]) + s["w"] * np.sin(s["theta"]))
    err = g["vx"] / 100.0 - vn_true
    assert np.std(err) == pytest.approx(0.1, rel=0.2) and abs(np.mean(err)) < 0.03
    # over the ground: airspeed (~16.6 m/s) less the 5 m/s head wind
    assert np.mean(g["vx"]) / 100.0 == pytest.approx(np.mean(s["V"]) - 5.0, abs=0.3)


def test_starts_trimmed_in_wind(true_logs):
    """A run in a 5 m/s wind starts trimmed relative to the air: airspeed and alpha hold for the first second."""
    from perchlink.recording.reader import read_log

    s = read_log(true_logs["tail5"]).arrays("/sim/state")
    m = s["t"] < 1.0
    assert np.ptp(s["V"][m]) < 0.01 and np.ptp(s["alpha"][m]) < math.radians(0.01)


def test_turbulence_field():
    t = np.arange(0.0, 3000.0, 0.05)
    tb = Turbulence(0.3, 0.2, 0.1, seed=4)
    x = np.array([tb.at(float(s)) for s in t[t > 1.0]])
    assert np.std(x[:, 0]) == pytest.approx(0.3, rel=0.1) and np.std(x[:, 1]) == pytest.approx(0.2, rel=0.1)
    assert tb.at(0.0) == (0.0, 0.0) and Turbulence(0.3, 0.2, 0.1, seed=4).at(7.3) == tb.at(7.3)
    assert Turbulence(0.3, 0.2, 0.1, seed=5).at(7.3) != tb.at(7.3)
    with pytest.raises(ValueError):
        Turbulence(-1.0, 0.0)


def test_wind_estimate_known_answers():
    """Synthetic channels: 15 m/s through the air, 12 m/s over the ground (3 m/s head wind), a 1 m/s
    1-cos gust in the airspeed at 30-32 s, 0.1 m/s noise: the mean, the gust's place, nothing else; without
    GPS, the autopilot's estimate is reported instead."""
    from types import SimpleNamespace as NS

    from perchlink.analysis.wind import estimate_wind

    rng = np.random.default_rng(0)
    t = np.arange(0.0, 60.0, 0.1)
    g = np.where((t > 30.0) & (t < 32.0), 0.5 * (1 - np.cos(np.pi * (t - 30.0))), 0.0)
    z = np.zeros(len(t))
    est = NS(t=t, u=z + 15.0, w=z, theta=z, V=z + 15.0, alpha=z, biases={"alpha": 0.0})
    aw = {"t": t, "wn": z - 3.0, "we": z}
    tel = NS(gps={"t": t, "speed": 12.0 + 0.1 * rng.standard_normal(len(t)), "vd": 0.1 * rng.standard_normal(len(t))},
             airspeed={"t": t, "V": 15.0 - g + 0.1 * rng.standard_normal(len(t))}, alpha=None, attitude=None, wind=aw)
    w = estimate_wind(est, tel)
    assert w.as_record()["tail_wind_mean_m_s"] == pytest.approx(-3.0 + np.mean(g), abs=0.03)
    assert len(w.disturbed) == 1 and w.disturbed[0][0] < 30.5 and w.disturbed[0][1] > 31.5, w.disturbed
    assert w.disturbed[0][2] == pytest.approx(0.9, abs=0.2)  # the 1 m/s gust, seen through the 1 s mean
    assert any("autopilot's wind estimate" in n for n in w.notes)
    w2 = estimate_wind(est, NS(gps=None, airspeed=tel.airspeed, alpha=None, attitude=None, wind=aw))
    assert "autopilot" in w2.source and w2.as_record()["tail_wind_mean_m_s"] == pytest.approx(3.0)
    assert estimate_wind(est, NS(gps=None, airspeed=tel.airspeed, alpha=None, attitude=None, wind=None)) is None

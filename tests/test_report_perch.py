"""`perchlink report`'s section on the optimized ARES-C perch: each schedule flown by simulate, its numbers
(arrival, time, altitude change, alpha peak, the capture or the miss) equal to a direct simulate of the same
file computed here from the state vector, morphing against frozen, the figure; a line when absent."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_sitl_scenario import RAMP_T, _ramp_knots, _ramp_toml

from perchlink.reporting.ares_perch import PERCH_RTOL, perch_section, shipped_perch_paths

MORPH = ("iota", "theta_b", "theta_t")


@pytest.fixture(scope="module")
def schedules(model, tmp_path_factory):
    """A 'morphing' and a 'frozen' ramp schedule (the optimizer's form) with one perch: put where the
    morphing run's claw is at 80 % of it (captured there), which the frozen one misses."""
    from perchlink.dynamics.contact import Contact
    from perchlink.simulation.scenario import initial_trim, load_scenario
    from perchlink.simulation.simulator import simulate

    d = tmp_path_factory.mktemp("perch_report")
    probe = d / "probe.toml"
    probe.write_text(_ramp_toml({}))
    knots = _ramp_knots(model, initial_trim(model, load_scenario(probe)))
    probe.write_text(_ramp_toml(knots))
    free = simulate(model, load_scenario(probe), rtol=PERCH_RTOL, atol=PERCH_RTOL)
    k = int(np.searchsorted(free.t, 0.8 * RAMP_T))
    claw = Contact(model.aircraft, ground=0.0).states(free.y[k], free.act[k])[1]
    perch = (f"[perch]\nx_m = {claw.x!r}\naltitude_m = {-claw.z!r}\n"
             f"capture_speed_m_s = {math.hypot(claw.vx, claw.vz) + 2.0!r}\n")
    paths = {"morphing": d / "perch_m.toml", "frozen": d / "perch_m_frozen.toml"}
    paths["morphing"].write_text(_ramp_toml(knots, perch))
    paths["frozen"].write_text(_ramp_toml({n: v for n, v in knots.items() if n not in MORPH}, perch))
    return paths


def direct(model, path) -> dict:
    """The numbers from a direct simulate of ``path``, from its state vector: arrival at the perch capture
    (a sample of the run) or at the end."""
    from perchlink.dynamics.contact import Contact
    from perchlink.simulation.scenario import load_scenario
    from perchlink.simulation.simulator import simulate

    sc = load_scenario(path)
    r = simulate(model, sc, rtol=PERCH_RTOL, atol=PERCH_RTOL)
    u, w, z = r.y[:, 0], r.y[:, 1], r.y[:, 5]
    cap = [e for e in r.contact_events if e["kind"] == "perch"]
    k = int(np.flatnonzero(np.isclose(r.t, cap[0]["t"], rtol=0, atol=1e-12))[0]) if cap else len(r.t) - 1
    closest = None
    if sc.perch is not None:  # a point perch: the claw's distance to it at every sample
        assert sc.perch.kind == "point"
        c = Contact(model.aircraft, ground=0.0)
        closest = min(math.hypot(cl.x - sc.perch.x, cl.z + sc.perch.altitude)
                      for cl in (c.states(y, a)[1] for y, a in zip(r.y, r.act)))
    return {"captured": bool(cap), "t": float(r.t[k]), "V": float(math.hypot(u[k], w[k])),
            "dalt": float(z[0] - z[k]), "alpha_peak": math.degrees(float(np.arctan2(w[:k + 1], u[:k + 1]).max())),
            "closest": closest, "perch": sc.perch is not None}


def test_section_numbers_equal_a_direct_simulate(model, schedules, tmp_path):
    sec = perch_section(model, tmp_path, schedules)
    runs = sec["runs"]
    assert set(runs) == {"morphing", "frozen"}
    for label, p in schedules.items():
        ref, v = direct(model, p), runs[label]
        assert v["captured"] == ref["captured"]
        assert v["t_arrival_s"] == pytest.approx(ref["t"], abs=1e-12)
        assert v["airspeed_arrival_m_s"] == pytest.approx(ref["V"], rel=1e-12)
        assert v["altitude_change_m"] == pytest.approx(ref["dalt"], abs=1e-9)
        assert v["alpha_peak_deg"] == pytest.approx(ref["alpha_peak"], abs=1e-9)
        if not ref["captured"]:  # missed: by the perch point's closest approach
            assert v["outcome"].startswith("missed") and v["perch"]["closest"]["distance_m"] == pytest.approx(
                ref["closest"], abs=1e-9)
            assert f"{ref['closest']:.3f} m from the perch" in v["outcome"]
    m, f = runs["morphing"], runs["frozen"]
    assert m["captured"] and m["arrival"] == "perch capture"  # where its claw was put
    assert not f["captured"] and f["arrival"] == "end of the schedule" and f["t_arrival_s"] == pytest.approx(RAMP_T)
    for k in ("airspeed_arrival_m_s", "t_arrival_s", "altitude_change_m", "alpha_peak_deg"):
        assert sec["difference"][k] == pytest.approx(m[k] - f[k], abs=1e-12)
    with open(sec["figure"], "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    page = "\n".join(sec["lines"])
    assert f"| morphing | `perch_m.toml` | perch capture | {m['t_arrival_s']:.3f} | " in page
    assert f"{f['airspeed_arrival_m_s']:.3f} | {f['altitude_change_m']:+.3f} |" in page and "missed" in page
    assert f"Morphing - frozen: arrival airspeed {sec['difference']['airspeed_arrival_m_s']:+.3f} m/s" in page


def test_section_says_so_when_the_scenarios_are_absent(model, tmp_path):
    sec = perch_section(model, tmp_path, {})
    assert sec["runs"] == {} and sec["figure"] is None
    assert any("are absent: not flown" in line for line in sec["lines"])


def test_shipped_optimized_perch(model, tmp_path):
    """The shipped schedules (when they exist): the report's numbers are a direct simulate's."""
    paths = shipped_perch_paths()
    if not paths:
        pytest.skip("sim/scenarios/ares_perch*.toml not shipped yet")
    sec = perch_section(model, tmp_path)
    for label, p in paths.items():
        ref, v = direct(model, p), sec["runs"][label]
        assert (v["captured"], v["t_arrival_s"]) == (ref["captured"], pytest.approx(ref["t"], abs=1e-12))
        assert v["airspeed_arrival_m_s"] == pytest.approx(ref["V"], rel=1e-12)
        assert v["altitude_change_m"] == pytest.approx(ref["dalt"], abs=1e-9)
        assert v["alpha_peak_deg"] == pytest.approx(ref["alpha_peak"], abs=1e-9)
        if not ref["perch"]:
            assert v["outcome"] == "no perch target in the scenario"
        elif not ref["captured"]:
            assert v["perch"]["closest"]["distance_m"] == pytest.approx(ref["closest"], abs=1e-9)

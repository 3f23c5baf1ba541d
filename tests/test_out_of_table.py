"""Honest outside the table: every command that computes with aerodynamics beyond the lifting-line table
says so (status, JSON ``out_of_table`` with axes and degrees, text notes, the simulate summary and the
log's /sim/event), per command as a user runs it."""

from __future__ import annotations

import json
import math

import pytest

from perchlink.cli import main

TABLE_ALPHA = (-6.0, 16.0)  # the shipped ARES-C's [database.alpha]
TABLE_TAIL = (-15.0, 15.0)  # [database.tail_incidence]


def run_json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_trim_beyond_the_alpha_table_is_post_stall_not_ok(model, capsys):
    rows = run_json(capsys, "trim", "--alpha", "10,20", "--json")
    inside, beyond = rows
    assert inside["status"] == "ok" and inside["out_of_table"] == {} and inside["in_table"] is True
    assert beyond["status"] == "post_stall" and beyond["in_table"] is False
    a = beyond["out_of_table"]["alpha"]
    assert a["treatment"] == "post_stall"
    assert a["beyond_deg"] == pytest.approx(20.0 - TABLE_ALPHA[1], abs=1e-9)  # 4 deg above the edge
    assert a["table_deg"] == pytest.approx(list(TABLE_ALPHA), abs=1e-9)
    assert set(beyond["out_of_table"]) == {"alpha"}
    assert "post_stall" in beyond["reason"] or "post-stall" in beyond["reason"]
    # the text table says it too
    assert main(["trim", "--alpha", "20"]) == 0
    out = capsys.readouterr().out
    assert "post_stall" in out and "4 deg above the table [-6, 16] deg" in out


def test_trim_with_a_morph_axis_outside_the_table_is_clamped_and_flagged(model, capsys):
    # theta_t = -30 deg at theta_b = 0: tail incidence -30 deg, the table stops at -15 deg
    rows = run_json(capsys, "trim", "--alpha", "5", "--set", "theta_t=-30", "--json")
    r = rows[0]
    assert r["status"] == "out_of_table" and r["status"] != "ok"
    t = r["out_of_table"]["tail_incidence"]
    assert t["treatment"] == "clamped"
    assert t["beyond_deg"] == pytest.approx(-30.0 - TABLE_TAIL[0], abs=1e-9)
    assert "alpha" not in r["out_of_table"]


def test_modes_beyond_the_table_say_so(model, capsys):
    rows = run_json(capsys, "modes", "--alpha", "4,20,30", "--json")
    ok, post, far = rows
    assert ok["status"] == "ok" and ok["out_of_table"] == {} and ok["modes"]
    # 20 deg trims from the post-stall model: modes are computed, and flagged
    assert post["status"] == "post_stall" and post["trim"]["status"] == "post_stall" and post["modes"]
    assert post["out_of_table"]["alpha"]["beyond_deg"] == pytest.approx(4.0, abs=1e-9)
    # 30 deg (the example): never an [ok], and the excursion is named
    assert far["status"] != "ok"
    assert far["out_of_table"]["alpha"]["beyond_deg"] == pytest.approx(14.0, abs=1e-9)
    assert main(["modes", "--alpha", "30"]) == 0
    out = capsys.readouterr().out
    assert "[ok]" not in out and "14 deg above the table" in out


def test_aero_table_rows_carry_their_status(model, capsys):
    d = run_json(capsys, "aero", "table", "ares_c", "--alpha=-90,0,16,17,180", "--json")
    st = {r["alpha_deg"]: r["status"] for r in d["rows"]}
    assert st == {-90.0: "post_stall", 0.0: "ok", 16.0: "ok", 17.0: "post_stall", 180.0: "post_stall"}
    r17 = next(r for r in d["rows"] if r["alpha_deg"] == 17.0)
    assert r17["out_of_table"]["alpha"]["beyond_deg"] == pytest.approx(1.0, abs=1e-9)
    assert d["post_stall"]["cd_max_wing_body"] == pytest.approx(1.239)  # from the aircraft file
    d = run_json(capsys, "aero", "table", "ares_c", "--alpha", "5", "--set", "theta_t=-30", "--json")
    assert d["rows"][0]["status"] == "out_of_table"
    assert d["rows"][0]["out_of_table"]["tail_incidence"]["treatment"] == "clamped"
    # the lifting line's own coefficients beyond the database's alpha range are marked too
    d = run_json(capsys, "aero", "coeffs", "ares_c", "--alpha", "10,20", "--panels", "8", "--json")
    assert [r["in_table"] for r in d["rows"]] == [True, False]


def test_aero_coeffs_of_the_coefficient_aircraft_name_the_regime(capsys):
    d = run_json(capsys, "aero", "coeffs", "ardupilot_sitl_plane", "--alpha", "5,40", "--json")
    assert [r["regime"] for r in d["rows"]] == ["attached", "post_stall"]
    assert main(["trim", "ardupilot_sitl_plane", "--alpha", "5,35"]) == 0
    out = capsys.readouterr().out
    assert "post_stall" in out and "lift only" in out


# a tail swung past the table, then a pull past stall (the SITL tests fly it too)
STALL_PULL = """
name = "stall_pull"
duration_s = {duration}
output_rate_hz = {rate}
[initial]
alpha_deg = 8.0
altitude_m = 100.0
[[command]]
actuator = "delta_e"
kind = "step"
t_s = 1.0
delta_deg = -12.0
[[command]]
actuator = "theta_t"
kind = "step"
t_s = 0.5
value_deg = -30.0
"""
SCENARIO = STALL_PULL.format(duration=4.0, rate=50.0)


def test_simulate_summary_and_log_events(model, capsys, tmp_path):
    from perchlink.recording.reader import read_log

    sc = tmp_path / "stall_pull.toml"
    sc.write_text(SCENARIO)
    out = tmp_path / "stall.mcap"
    s = run_json(capsys, "simulate", str(sc), "--out", str(out), "--json")
    assert s["aero_status"] == "out_of_table"  # the worst met: a clamped morph axis
    oot = s["out_of_table"]
    assert set(oot) == {"alpha", "tail_incidence"}
    a = oot["alpha"]
    assert a["treatment"] == "post_stall"
    assert a["value_deg"] == pytest.approx(s["alpha_peak_deg"], abs=1e-9)
    assert a["beyond_deg"] == pytest.approx(s["alpha_peak_deg"] - TABLE_ALPHA[1], abs=1e-9) and a["beyond_deg"] > 5
    assert oot["tail_incidence"]["treatment"] == "clamped"
    assert oot["tail_incidence"]["beyond_deg"] == pytest.approx(-15.0, abs=1e-6)
    assert 0.0 < a["duration_s"] < 4.0 and a["first_t_s"] > 0.5  # the tail starts moving at 0.5 s
    # the log: /sim/event carries where each axis leaves the table (and, read back independently)
    log = read_log(out)
    ev = [e for e in log.events if e.get("kind") == "aero"]
    texts = " | ".join(e["text"] for e in ev)
    assert "alpha" in texts and "post_stall" in texts and "tail_incidence" in texts and "clamped" in texts
    t_alpha = min(e["t"] for e in ev if e["text"].startswith("leaves the aerodynamic table: alpha "))
    assert t_alpha == pytest.approx(a["first_t_s"], abs=1e-6)
    st = log.arrays("/sim/state")  # the logged truth, read back: alpha first beyond the edge there
    first = next(t for t, al in zip(st["t"], st["alpha"]) if math.degrees(al) > TABLE_ALPHA[1] + 1e-7)
    assert first == pytest.approx(t_alpha, abs=1e-6)
    assert math.degrees(max(st["alpha"])) == pytest.approx(a["value_deg"], abs=1e-6)
    # the text summary
    assert main(["simulate", str(sc), "--out", str(out)]) == 0
    txt = capsys.readouterr().out
    assert "aerodynamics: out_of_table" in txt and "post_stall: alpha up to" in txt


def test_a_run_inside_the_table_stays_ok(model, capsys, tmp_path):
    out = tmp_path / "cruise.mcap"
    s = run_json(capsys, "simulate", "cruise", "--duration", "2", "--out", str(out), "--json")
    assert s["aero_status"] == "ok" and s["out_of_table"] == {}


def test_run_envelope_counts_time_outside_and_bounds_its_events(model):
    """A synthetic run dithering about the 16 deg edge: time outside from the samples, at most
    MAX_EVENTS leave/return pairs logged per axis, then one note."""
    import numpy as np

    from perchlink.dynamics.envelope import MAX_EVENTS, run_envelope
    from perchlink.dynamics.model import ACTUATORS

    t = np.arange(0.0, 10.0, 0.01)
    alpha = np.radians(16.0 + 2.0 * np.sin(2 * np.pi * 5.0 * t + 0.1))  # 50 excursions of up to 2 deg
    act = np.zeros((len(t), len(ACTUATORS)))
    s, ev = run_envelope(model, t, alpha, act, ACTUATORS)
    a = s["out_of_table"]["alpha"]
    assert s["aero_status"] == "post_stall" and a["exits"] == 50
    assert a["beyond_deg"] == pytest.approx(2.0, abs=1e-2)
    outside = np.degrees(alpha[:-1]) > 16.0 + 1e-7  # sample-and-hold: each sample outside counts its step
    assert a["duration_s"] == pytest.approx(0.01 * outside.sum(), rel=1e-9)
    assert a["duration_s"] == pytest.approx(5.0, abs=0.3)
    assert len(ev) == 2 * MAX_EVENTS + 1 and "not logged" in ev[-1][2]

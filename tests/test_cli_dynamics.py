"""The flight-dynamics commands as a user runs them: JSON keys, files written, clear errors."""

from __future__ import annotations

import json

import pytest

from perchlink.cli import main


def run_json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_trim_json_keys_and_values(model, capsys):
    rows = run_json(capsys, "trim", "--alpha", "0:4:2", "--set", "delta_a=5", "--json")
    assert [r["alpha_deg"] for r in rows] == [0.0, 2.0, 4.0]
    for r in rows:
        assert {"alpha_deg", "delta_e_deg", "V_m_s", "thrust_N", "thrust_to_weight", "power_W", "trimmable"} <= set(r)
        assert r["trimmable"] is True
        assert r["power_W"] == pytest.approx(r["thrust_N"] * r["V_m_s"], rel=1e-9)
    assert rows[0]["V_m_s"] > rows[2]["V_m_s"]


def test_modes_json(model, capsys):
    rows = run_json(capsys, "modes", "--alpha", "4", "--json")
    names = {m["name"] for m in rows[0]["modes"]}
    assert names == {"short_period", "phugoid"}
    for m in rows[0]["modes"]:
        assert {"name", "eigenvalues", "wn_rad_s", "zeta", "period_s"} <= set(m)
        re, im = m["eigenvalues"][0]
        assert (re * re + im * im) ** 0.5 == pytest.approx(m["wn_rad_s"], rel=1e-9)
    assert rows[0]["trim"]["trimmable"]


def test_modes_plot_and_morph_path(model, capsys, tmp_path):
    png = tmp_path / "eig.png"
    rows = run_json(capsys, "modes", "--morph-path", "perch", "--plot", str(png), "--json")
    assert len(rows) == 21 and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the boom swings down along the path: the short period's frequency falls (Fig. 13)
    sp = [next(m for m in r["modes"] if m["name"] == "short_period")["wn_rad_s"] for r in rows]
    assert sp[-1] < sp[0]


def test_simulate_writes_state_topic(model, capsys, tmp_path):
    from perchlink.recording import read_log

    out = tmp_path / "d.mcap"
    s = run_json(capsys, "simulate", "doublet", "--duration", "3", "--out", str(out), "--json")
    assert s["out"] == str(out) and s["duration_s"] == pytest.approx(3.0)
    log = read_log(out)
    st = log.arrays("/sim/state")
    for k in ("t", "u", "w", "q", "theta", "x", "z", "V", "alpha", "gamma", "iota", "theta_b", "theta_t",
              "delta_e", "delta_a", "throttle", "delta_e_cmd"):
        assert k in st, k
    assert len(st["t"]) == log.topics["/sim/state"] == 751


@pytest.mark.parametrize("argv,needle", [
    (["trim", "--set", "nosuch=3"], "unknown actuator 'nosuch'"),
    (["trim", "--set", "iota=5"], "iota = 5 deg outside"),
    (["simulate", "nosuch_scenario"], "no scenario 'nosuch_scenario'"),
    (["modes", "--morph-path", "doublet"], "has no [maneuver]"),
])
def test_bad_input_is_a_clear_error(model, capsys, argv, needle):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


def test_report_writes_figures(model, capsys, tmp_path):
    res = run_json(capsys, "report", "--out", str(tmp_path / "r"), "--json")
    assert set(res["figures"]) == {"trim", "eig_alpha", "eig_maneuver", "trim_maneuver", "maneuvers"}
    for p in res["figures"].values():
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    page = open(res["page"]).read()
    assert "fig09_trim.png" in page and "| perch |" in page
    m = res["maneuvers"]
    assert m["pitch_up"]["V_final_m_s"] < m["perch"]["V_final_m_s"] < m["perch"]["V_initial_m_s"]

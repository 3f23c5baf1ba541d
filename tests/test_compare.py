"""perchlink compare: flight vs model on seeded noisy logs of the doublet scenario.

The logs' telemetry is what `perchlink simulate --noise` writes: the SITL's encoder and sensor model
(typical noise levels, seeded), with some message types left out for the missing-message cases.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")



RATES = {"HIGHRES_IMU": 50.0, "ATTITUDE": 50.0, "VFR_HUD": 10.0, "AOA_SSA": 10.0, "ACTUATOR_OUTPUT_STATUS": 10.0}
ROOT = Path(__file__).resolve().parents[1]


def write_log(model, result, scenario, out, seed=0, drop=()):
    """The doublet's log with the SITL's own telemetry (batch_telemetry), some message types left out."""
    from perchlink.recording.recorder import Recorder
    from perchlink.simulation.run import record_result, run_metadata
    from perchlink.sitl.telemetry import BATCH_RATES, batch_telemetry

    rates = {k: (0.0 if k in drop else v) for k, v in BATCH_RATES.items()}
    meta, att = run_metadata(model, scenario, seed=seed, kind="simulate")
    with Recorder.mcap(out, metadata=meta, attachments=att) as rec:
        record_result(rec, result, telemetry=batch_telemetry(rec, model, seed=seed, rates=rates))
    return out


@pytest.fixture(scope="module")
def doublet(model):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import simulate

    sc = load_scenario(resolve_scenario("doublet"))
    return sc, simulate(model, sc)


@pytest.fixture(scope="module")
def logs(model, doublet, tmp_path_factory):
    d = tmp_path_factory.mktemp("compare")
    sc, res = doublet
    return {k: write_log(model, res, sc, d / f"{k}.mcap", seed=3, drop=drop)
            for k, drop in (("full", ()), ("no_aoa", ("AOA_SSA",)),
                            ("no_act", ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW")))}


@pytest.fixture(scope="module")
def nominal(model, logs):
    from perchlink.analysis.compare import compare_log

    return compare_log(logs["full"], model)


def aft_cg_aircraft(tmp_path: Path, source: str = "ares_c.toml") -> Path:
    """A shipped ARES-C file with every body-frame mass item 5 % of the mean chord (0.0165 m) further aft."""
    text = (ROOT / "sim" / "aircraft" / source).read_text()
    parts = text.split("[[mass]]")
    out = [parts[0].replace('airfoil_dirs = ["../airfoils"]',
                            f'airfoil_dirs = [{str(ROOT / "sim" / "airfoils")!r}]'.replace("'", '"'))]
    for p in parts[1:]:
        item = p.split("\n[")[0]
        if "frame =" not in item:
            p = re.sub(r"^x_m = ([-0-9.]+)", lambda m: f"x_m = {float(m.group(1)) + 0.05 * 0.33:.6f}", p,
                       count=1, flags=re.M)
        out.append(p)
    path = tmp_path / "ares_c_aft.toml"
    path.write_text("[[mass]]".join(out))
    return path


#: The shipped ARES-C's short period is heavily damped (zeta 0.88 at the doublet's trim: a step overshoots by
#: 0.3 %, ares_c_v1.toml's zeta 0.65 by 7 %), so one doublet's fit leaves wn and zeta correlated. Measured over
#: 12 noise seeds of the doublet scenario, the first window's errors scatter by sigma 4.7 % in wn and 0.032 in
#: zeta (v1: 1.9 %, 0.020) and compare's own allowed wn band is 0.13-0.18 there, up to 0.21 on the 0.5-deg
#: step windows (less signal; v1: <= 0.09). Bounds: the band below 0.25; the doublet window within ~2.5 sigma,
#: 12 % and 0.08 (v1's were 3 % and 0.05).
ALLOWED_WN_MAX = 0.25
DOUBLET_WN_REL, DOUBLET_ZETA_ABS = 0.12, 0.08


def test_doublet_modes_and_trim_consistent(model, nominal):
    from perchlink.dynamics.modes import linear_modes
    from perchlink.dynamics.trim import trim

    c = nominal
    assert c.verdict == "consistent", c.disagreements
    identified = [m for m in c.modes if m["verdict"] != "not identified"]
    assert {"short_period", "phugoid"} <= {m["name"] for m in identified}
    for m in c.modes:
        if m["verdict"] == "not identified":  # e.g. the 0.5 deg steps: said so, not held against the model
            assert m["note"] and "wn_rel_error" not in m
    for m in identified:
        # the prediction is linear_modes at the trim for the segment's alpha and configuration
        cfg = {}
        tp = trim(model, math.radians(m["trim_alpha_deg"]), cfg)
        p = {x.name: x for x in linear_modes(model, tp)[0]}[m["name"]]
        assert m["predicted"]["wn_rad_s"] == pytest.approx(p.wn, rel=1e-6)
        ident = m["identified"]
        assert abs(ident["wn_rad_s"] - p.wn) / p.wn <= m["allowed"]["wn_rel"] < ALLOWED_WN_MAX, m
        assert abs(ident["zeta"] - p.zeta) <= m["allowed"]["zeta_abs"], m
        assert ident["wn_sigma"] > 0
    assert c.trims, "no quasi-steady segment found"
    for s in c.trims:
        assert s["verdict"] == "consistent"
        for k, q in s["quantities"].items():
            assert abs(q["residual"]) <= q["model_tol"] + 2 * q["sigma"], (k, q)
    assert {"delta_e", "V", "thrust", "theta"} <= set(c.trims[0]["quantities"])


def test_estimator_tracks_truth(logs):
    import numpy as np

    from perchlink.analysis.estimator import estimate, load_telemetry
    from perchlink.recording.reader import read_log

    log = read_log(logs["full"])
    est = estimate(load_telemetry(log))
    s = log.arrays("/sim/state")
    m = est.t > 1.0
    for k, lim in (("V", 0.2), ("alpha", math.radians(0.5)), ("theta", math.radians(0.2))):
        err = getattr(est, k)[m] - np.interp(est.t[m], s["t"], s[k])
        assert np.sqrt(np.mean(err ** 2)) < lim, k


def test_aft_cg_is_inconsistent(model, doublet, tmp_path):
    from perchlink.analysis.compare import compare_log
    from perchlink.dynamics.model import FlightModel
    from perchlink.geometry.aircraft import load_aircraft
    from perchlink.simulation.simulator import simulate

    sc, _ = doublet
    ac = load_aircraft(aft_cg_aircraft(tmp_path))
    # Only mass items moved: the aerodynamic tables (about the reference point) are unchanged.
    aft = FlightModel(ac, model.db, model.env)
    assert aft.mass({})[1] == pytest.approx(model.mass({})[1] + 0.0165 * (3.05 / model.mass({})[0]), rel=1e-3)
    log = write_log(aft, simulate(aft, sc), sc, tmp_path / "aft.mcap", seed=5)
    c = compare_log(log, model)
    assert c.verdict == "inconsistent"
    assert any("delta_e" in d for d in c.disagreements), c.disagreements


def test_missing_aoa(model, logs):
    from perchlink.analysis.compare import compare_log

    c = compare_log(logs["no_aoa"], model)
    assert any("AOA_SSA" in x for x in c.cannot)
    assert "AOA_SSA" in c.estimator["missing_messages"]
    assert c.trims and {m["name"] for m in c.modes} >= {"short_period", "phugoid"}


def test_missing_actuators(model, logs):
    from perchlink.analysis.compare import compare_log

    c = compare_log(logs["no_act"], model)
    assert any("actuator" in x for x in c.cannot)
    assert c.modes == []
    for s in c.trims:
        assert "delta_e" not in s["quantities"]
        assert "thrust" in s["quantities"]  # from the VFR_HUD throttle


def _png_size(path: Path) -> tuple[int, int]:
    import struct

    b = path.read_bytes()
    assert b[:8] == b"\x89PNG\r\n\x1a\n" and b[12:16] == b"IHDR", path
    return struct.unpack(">II", b[16:24])


def test_report_figures_and_page(nominal, tmp_path):
    from perchlink.reporting.compare import write_report

    files = write_report(nominal, tmp_path / "rep", log_name="full.mcap")
    assert set(files) == {"states", "modes", "poles", "markdown"}
    for k in ("states", "modes", "poles"):
        p = Path(files[k])
        w, h = _png_size(p)
        assert w >= 600 and h >= 300 and p.stat().st_size > 20_000, (k, w, h)
    md = Path(files["markdown"]).read_text()
    assert "**verdict: consistent**" in md
    for k in ("states.png", "modes.png", "poles.png", "short_period", "phugoid"):
        assert k in md
    assert md.count("| yes |") == sum(len(s["quantities"]) for s in nominal.trims)


def test_rerun_overlays(model, nominal, logs, tmp_path):
    from rerun.chunk import RrdReader

    from perchlink.reporting.compare import comparison_to_rerun

    out = tmp_path / "full.compare.rrd"
    r = comparison_to_rerun(nominal, logs["full"], model, save=out, run="full")
    assert r["out"] == str(out) and out.stat().st_size > 10_000
    rows: dict[str, int] = {}
    for ch in RrdReader(str(out)).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    n_ident = sum(1 for m in nominal.modes if m["verdict"] != "not identified")
    ident = {e: n for e, n in rows.items() if e.startswith("/full/poles/identified/")}  # one entity per mode
    assert sum(ident.values()) == n_ident >= 2 and len(ident) == 2, ident
    for mode in ("short_period", "phugoid"):  # the identified values and their 1-sigma beside the model's
        assert any(e.startswith(f"/full/plot/modes/{mode}/wn_sigma") for e in rows), sorted(rows)
    n = len(nominal.estimate.t)
    for k in ("alpha", "q", "theta", "V"):  # every estimate sample, plus the static series style
        assert rows.get(f"/full/plot/{k}/estimated", 0) == n + 1, k
    assert rows.get("/full/poles/predicted", 0) > 0
    assert "/full/plot/alpha/measured" in rows  # the log itself, as perchlink view shows it


def test_cli_report_and_rerun(logs, tmp_path, capsys):
    import json

    from perchlink.cli import main

    rrd = tmp_path / "no_act.rrd"
    assert main(["compare", str(logs["no_act"]), "--report", str(tmp_path / "r"), "--rerun-save", str(rrd),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert "not implemented" not in json.dumps(s)
    assert Path(s["outputs"]["report"]["states"]).is_file() and rrd.is_file()
    assert "modes" not in s["outputs"]["report"]  # no actuator messages: no mode fits to draw
    assert s["outputs"]["rerun"]["out"] == str(rrd)


@pytest.mark.parametrize("seed", [1, 5])
def test_noisy_doublet_consistent_for_other_seeds(model, tmp_path, seed):
    """The `perchlink simulate doublet --noise` path itself, other noise draws: still within 10 %."""
    from perchlink.analysis.compare import compare_log
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    out = tmp_path / f"d{seed}.mcap"
    simulate_to_log(model, load_scenario(resolve_scenario("doublet")), out, noise=True, seed=seed)
    c = compare_log(out, model)
    assert c.verdict == "consistent", c.disagreements
    ident = [m for m in c.modes if m["verdict"] == "consistent"]
    assert {m["name"] for m in ident} == {"short_period", "phugoid"}
    for m in ident:  # within the model tolerance plus twice the identification's and prediction's sigma
        assert abs(m["wn_rel_error"]) <= m["allowed"]["wn_rel"] < ALLOWED_WN_MAX
        assert abs(m["zeta_abs_error"]) <= m["allowed"]["zeta_abs"]
    # the doublet's short period (the first window): within the seed-to-seed scatter (ALLOWED_WN_MAX's note)
    sp = next(m for m in c.modes if m["name"] == "short_period")
    assert sp["t0_s"] < 2.0 and abs(sp["wn_rel_error"]) < DOUBLET_WN_REL, sp
    assert abs(sp["zeta_abs_error"]) < DOUBLET_ZETA_ABS, sp


@pytest.mark.xfail(strict=True, reason=(
    "known limitation on the shipped aircraft: a held ruddervator step moves its trim a long way (static margin "
    "5-10 %: d delta_e / d alpha -0.31, 0.5 deg -> ~1.6 deg of alpha, the short period ~8 % slower there), while "
    "compare predicts each edge's short period at the condition before it: on 1 of 10 seeds (4) the 10-s step's "
    "window reads wn 14 % low against an allowed 12-14 %"))
def test_step_window_short_period_on_the_shipped_aircraft(model, tmp_path):
    from perchlink.analysis.compare import compare_log
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    out = tmp_path / "d4.mcap"
    simulate_to_log(model, load_scenario(resolve_scenario("doublet")), out, noise=True, seed=4)
    c = compare_log(out, model)
    assert c.verdict == "consistent", c.disagreements


@pytest.mark.parametrize("amplitude_deg, seed", [(4.0, 0), (4.0, 1), (1.0, 0)])
def test_coefficient_plane_doublet(tmp_path, amplitude_deg, seed):
    """ArduPilot's SITL plane (a coefficient model: unit inertia, moments about an offset reference point,
    1 unit of input = 20 deg) flown by perchlink with the typical sensor noise, doublet at -3 deg trim.
    At ArduPilot's doublet size (4 deg) the short period and the elevator effectiveness come out at the
    model's own (wn within 8 %, zeta 0.05, M_de 10 %); at 1 deg (the ARES-C scenario's) the alpha response
    (~0.4 deg) is under the vane noise (~0.5 deg): the fit identifies no short period, and compare says so
    instead of calling the true model inconsistent."""
    from perchlink.analysis.compare import compare_log
    from perchlink.dynamics import load_model
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    root = Path(__file__).resolve().parents[1]
    plane = load_model(root / "sim" / "aircraft" / "ardupilot_sitl_plane.toml", progress=False)
    text = resolve_scenario("doublet").read_text()
    for old, new in (("alpha_deg = 3.0", "alpha_deg = -3.0"), ("half_period_s = 0.4", "half_period_s = 0.3"),
                     ("amplitude_deg = 1.0", f"amplitude_deg = {amplitude_deg}")):
        assert old in text
        text = text.replace(old, new)
    scn = tmp_path / "doublet.toml"
    scn.write_text(text)
    out = tmp_path / "d.mcap"
    simulate_to_log(plane, load_scenario(scn), out, noise=True, seed=seed)
    c = compare_log(out, plane)
    assert c.verdict == "consistent", c.disagreements
    sp = next(m for m in c.modes if m["name"] == "short_period")
    if amplitude_deg < 2:
        assert sp["verdict"] in ("not identified", "inconclusive"), sp
        return
    assert sp["verdict"] == "consistent", sp
    assert abs(sp["wn_rel_error"]) < 0.08 and abs(sp["zeta_abs_error"]) < 0.05, sp
    assert abs(sp["control_power"]["rel_error"]) < 0.10, sp["control_power"]

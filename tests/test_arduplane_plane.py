"""ArduPilot's own SITL plane (``arduplane --model plane``: ArduPilot's physics, not perchlink's) against
perchlink's model of it, sim/aircraft/ardupilot_sitl_plane.toml.

One flight per session (scripts/fly_arduplane_plane.py: FBWB cruise, then MANUAL trim, elevator
doublets and a pulse), its DataFlash log written into the session's tmp folder. The truth is
ArduPilot's own SIM/SIM2 messages, read with pymavlink here. Needs ArduPlane (``$ARDUPLANE_BIN`` or
``../shared/ardupilot/arduplane``); skipped with the reason otherwise.

``perchlink compare`` of the same log: consistent with the true model (trims held at the measured
airspeed, the doublets' short periods and the MANUAL phugoid compared), inconsistent with Cm_alpha
doubled, Cm_q halved and CL_alpha 15 % low.

Tolerances: ArduPilot integrates by semi-implicit Euler at 400 Hz (its short period runs ~1.5 % faster
than the continuous model: the same integration of perchlink's equations shows it) and adds noise to
its true rates each step (one doublet's fitted wn scatters by ~3 %, so five are averaged); the
two-state fit reads zeta ~0.02 high even on perchlink's own simulation of the same inputs.
"""

from __future__ import annotations

import importlib.util
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from shared_fixtures import ARDUPLANE, NEEDS_ARDUPLANE

from perchlink.dynamics import load_model
from perchlink.dynamics.environment import Environment
from perchlink.dynamics.modes import linear_modes

ROOT = Path(__file__).resolve().parents[1]
AC = ROOT / "sim" / "aircraft" / "ardupilot_sitl_plane.toml"

BINARY = ARDUPLANE
pytestmark = NEEDS_ARDUPLANE


def _script():
    spec = importlib.util.spec_from_file_location("fly_arduplane_plane", ROOT / "scripts" / "fly_arduplane_plane.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def flight(tmp_path_factory):
    """(script module, schedule, truth) of one flight of ArduPilot's plane; the log stays in tmp."""
    fly = _script()
    res = fly.fly(tmp_path_factory.mktemp("arduplane_plane"), speedup=4.0, doublets=5, log=lambda *_: None)
    assert res["log"] and Path(res["log"]).is_file(), res
    tr = fly.read_truth(res["log"])
    return fly, fly.retime_from_log(res, tr), tr  # the windows from the log, not the lagging stream


def _variant(tmp_path, old: str, new: str) -> Path:
    text = AC.read_text()
    assert old in text
    p = tmp_path / "variant.toml"
    p.write_text(text.replace(old, new))
    return p


def _model(path, alt):
    return load_model(path, env=Environment(altitude_m=alt))


@pytest.mark.parametrize("segment", ["cruise", "manual_trim"])
def test_trim_agrees_with_ardupilot_truth(flight, segment):
    """At the measured speed and flight-path angle, perchlink's trim gives ArduPilot's alpha, pitch,
    throttle and elevator (FBWB closed loop and MANUAL open loop alike: the trim does not care)."""
    fly, res, tr = flight
    w = fly.window_means(tr, res[segment]["t0_s"], res[segment]["t1_s"])
    assert abs(w["roll"]) < math.radians(2) and w["V_std"] < 0.3, w
    tp = fly.model_trim_at(_model(AC, w["alt"]), w["V"], w["gamma"])
    assert math.degrees(tp.alpha) == pytest.approx(math.degrees(w["alpha"]), abs=0.03)
    assert math.degrees(tp.theta) == pytest.approx(math.degrees(w["theta"]), abs=0.03)
    assert tp.throttle == pytest.approx(w["throttle"], abs=0.006)
    unit = -math.degrees(tp.delta_e) / 20.0  # the file's elevator mapping: one unit of input = 20 deg
    assert unit == pytest.approx(w["elev_unit"], abs=0.0015)
    assert -3.6 < math.degrees(w["alpha"]) < -3.0  # ArduPilot's plane cruises nose-down


def test_wrong_cm_alpha_misses_the_trim(flight, tmp_path):
    """A deliberately wrong variant (Cm_alpha doubled) misses the trim elevator by ~0.04 unit (0.8 deg)."""
    fly, res, tr = flight
    w = fly.window_means(tr, res["manual_trim"]["t0_s"], res["manual_trim"]["t1_s"])
    bad = _model(_variant(tmp_path, "Cm_alpha = -0.7", "Cm_alpha = -1.4"), w["alt"])
    tp = fly.model_trim_at(bad, w["V"], w["gamma"])
    assert abs(-math.degrees(tp.delta_e) / 20.0 - w["elev_unit"]) > 0.02


def test_short_period_agrees_with_linear_modes(flight, tmp_path):
    """The doublets' short period (a fit to ArduPilot's truth alpha and pitch) against perchlink's
    linear modes at the flight's trim; a variant with double pitch damping (Cm_q) is rejected."""
    fly, res, tr = flight
    w = fly.window_means(tr, res["manual_trim"]["t0_s"], res["manual_trim"]["t1_s"])
    model = _model(AC, w["alt"])
    tp = fly.model_trim_at(model, w["V"], w["gamma"])
    sp = next(m for m in linear_modes(model, tp)[0] if m.name == "short_period")
    fits = [fly.fit_short_period(tr, d["start_s"] - 0.5, d["end_s"] + 1.5) for d in res["doublets"]]
    assert len(fits) >= 5 and all(f["rms"] < 0.1 for f in fits), fits
    wn = sum(f["wn"] for f in fits) / len(fits)
    zeta = sum(f["zeta"] for f in fits) / len(fits)
    assert wn == pytest.approx(sp.wn, rel=0.05), (wn, sp.wn, fits)
    assert zeta == pytest.approx(sp.zeta, abs=0.07), (zeta, sp.zeta, fits)
    bad = _model(_variant(tmp_path, "Cm_q = -20.0", "Cm_q = -40.0"), w["alt"])
    sp_bad = next(m for m in linear_modes(bad, fly.model_trim_at(bad, w["V"], w["gamma"]))[0]
                  if m.name in ("short_period", "real"))
    assert not (abs(wn / sp_bad.wn - 1) < 0.05 and abs(zeta - sp_bad.zeta) < 0.07)


def test_model_flown_with_the_logs_inputs_tracks_ardupilot(flight):
    """perchlink's nonlinear model flown with RCOU's elevator and throttle from the MANUAL trim on
    follows ArduPilot's truth, and the same fits on it give the same short period and phugoid."""
    fly, res, tr = flight
    t0, t1 = res["manual_trim"]["t0_s"], res["phugoid_pulse"]["free_end_s"]
    w = fly.window_means(tr, t0, t0 + 1.0)
    sim = fly.replay_through_model(_model(AC, w["alt"]), tr, t0, t1)
    # open loop for ~60 s: alpha follows closely; the speed drifts slowly (no autopilot holds it)
    assert sim["rms"]["alpha"] < math.radians(0.2) and sim["rms"]["V"] < 1.0, sim["rms"]
    fa = [fly.fit_short_period(tr, d["start_s"] - 0.5, d["end_s"] + 1.5) for d in res["doublets"]]
    fb = [fly.fit_short_period(sim, d["start_s"] - 0.5, d["end_s"] + 1.5) for d in res["doublets"]]
    # One doublet's fit scatters by ~3 % in wn and ~0.04 in zeta (ArduPilot's noise, the short window):
    # medians over the doublets, so that one stray fit cannot carry the comparison; and every doublet
    # of the two fits paired within twice that.
    med = lambda fs, k: statistics.median(f[k] for f in fs)  # noqa: E731
    summary = [(round(a["wn"], 2), round(b["wn"], 2), round(a["zeta"], 3), round(b["zeta"], 3)) for a, b in zip(fa, fb)]
    # The ratio truth / replay over six flights measured (here, on CI, under load): 1.007, 1.018, 1.007,
    # 1.062, 1.051, 1.077: a +3.7 % offset (cause not found: RCOU's sampled elevator replayed as a hold
    # is the suspect) and ~3 % scatter; 10 % is about 2 sigma beyond the worst seen.
    assert med(fa, "wn") == pytest.approx(med(fb, "wn"), rel=0.10), summary
    assert med(fa, "zeta") == pytest.approx(med(fb, "zeta"), abs=0.05), summary
    assert sum(abs(a["wn"] / b["wn"] - 1) < 0.1 and abs(a["zeta"] - b["zeta"]) < 0.1 for a, b in zip(fa, fb)) >= 4, \
        summary
    p = res["phugoid_pulse"]
    pa, pb = fly.fit_phugoid(tr, p["end_s"] + 0.5, p["end_s"] + 15.5), fly.fit_phugoid(sim, p["end_s"] + 0.5,
                                                                                        p["end_s"] + 15.5)
    assert pa["wn"] == pytest.approx(pb["wn"], rel=0.1) and pa["zeta"] == pytest.approx(pb["zeta"], abs=0.08)


def _compare_all(log: str, aircraft: list) -> list[dict]:
    """``perchlink compare --json`` of one log against several aircraft files, run side by side."""
    procs = [subprocess.Popen([sys.executable, "-m", "perchlink", "compare", log, "--aircraft", str(a), "--json"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for a in aircraft]
    out = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=600)
            assert p.returncode in (0, 1), stderr
            out.append(json.loads(stdout))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return out


@pytest.fixture(scope="session")
def compared(flight, tmp_path_factory):
    """``perchlink compare`` of the flight with the true model, with Cm_alpha doubled, with Cm_q halved
    and with CL_alpha 15 % low."""
    _, res, _ = flight
    d = tmp_path_factory.mktemp("variant")
    files = [AC]
    for i, (old, new) in enumerate((("Cm_alpha = -0.7", "Cm_alpha = -1.4"), ("Cm_q = -20.0", "Cm_q = -10.0"),
                                    ("\nCL_alpha = 6.9", "\nCL_alpha = 5.865"))):
        (d / str(i)).mkdir()
        files.append(_variant(d / str(i), old, new))
    return _compare_all(res["log"], files)


def _de_residuals(rec: dict) -> list[float]:
    return [abs(s["quantities"]["delta_e"]["residual"]) for s in rec["trim_segments"]
            if "delta_e" in s.get("quantities", {})]


def test_compare_calls_the_true_model_consistent(compared, flight):
    """The true model: consistent, with the trims (held at the measured airspeed: ArduPlane's AOA is its
    own estimate), the doublets' short period and the MANUAL phugoid all compared, not skipped; the
    predicted trim alpha is ArduPilot's truth within 0.05 deg."""
    fly, res, tr = flight
    true = compared[0]
    assert true["verdict"] == "consistent", true["disagreements"]
    trims = true["trim_segments"]
    assert len(trims) >= 2 and all(s["verdict"] == "consistent" and s["anchor"] == "airspeed" for s in trims)
    assert all({"alpha", "theta", "delta_e", "thrust"} <= set(s["quantities"]) for s in trims)
    for s in trims:
        w = fly.window_means(tr, s["t0_s"], s["t1_s"])
        assert s["quantities"]["alpha"]["predicted"] == pytest.approx(math.degrees(w["alpha"]), abs=0.05)
    assert any("ArduPlane's own estimate" in n for n in true["notes"])
    sp = [m for m in true["modes"] if m["name"] == "short_period" and m["verdict"] == "consistent"]
    assert len(sp) >= 3, [(m["verdict"], m.get("note")) for m in true["modes"]]
    # Each doublet's identified mode scatters (over repeated flights: wn +-2 %, zeta +-0.03, control power
    # +-6 %, one sigma): each within ~3.5 sigma, and their mean within ~3 sigma of the mean, of the truth.
    errs = [(m["wn_rel_error"], m["zeta_abs_error"], m["control_power"]["rel_error"]) for m in sp]
    for e in errs:
        assert abs(e[0]) < 0.08 and abs(e[1]) < 0.11 and abs(e[2]) < 0.22, errs
    assert abs(statistics.mean(e[0] for e in errs)) < 0.035, errs
    assert abs(statistics.mean(e[1] for e in errs)) < 0.05, errs
    assert abs(statistics.mean(e[2] for e in errs)) < 0.1, errs
    ph = [m for m in true["modes"] if m["name"] == "phugoid" and m["verdict"] == "consistent"]
    assert ph, [(m["name"], m["verdict"]) for m in true["modes"]]
    manual = res["manual_trim"]["t0_s"]
    assert all(d["t1_s"] < manual for d in true["wind"]["disturbed"]), true["wind"]["disturbed"]  # no doublet a gust


def test_compare_calls_a_wrong_model_inconsistent(compared):
    """Cm_alpha doubled: trim elevator residuals several times the true model's; Cm_q halved: the phugoid
    (its damping); CL_alpha -15 %: the trim alpha at the measured airspeed."""
    true, cma, cmq, cla = compared
    assert cma["verdict"] == "inconsistent"
    assert any("delta_e" in d for d in cma["disagreements"]), cma["disagreements"]
    rt, rw = _de_residuals(true), _de_residuals(cma)
    assert rt and rw and min(rw) > 3 * max(rt), (rt, rw)
    assert cmq["verdict"] == "inconsistent" and cmq["disagreements"]
    assert cla["verdict"] == "inconsistent"
    assert any("trim alpha" in d for d in cla["disagreements"]), cla["disagreements"]


def test_two_physics_one_autopilot(flight, tmp_path):
    """The same ArduPlane and parameters fly FBWB at 22 m/s once on ArduPilot's physics (the session's
    flight) and once on perchlink's model of it through the JSON backend: ArduPlane settles on the same
    elevator and throttle outputs (a 0.1 deg descent left in the built-in flight's window is worth
    ~3 us of throttle)."""
    fly, res, _ = flight
    js = fly.fly_json(tmp_path / "json", log=lambda *_: None)
    assert js["samples"] > 100 and res["cruise"]["samples"] > 100
    assert js["servo2_us"] == pytest.approx(res["cruise"]["servo2_us"], abs=3.0), (js, res["cruise"])
    assert js["servo3_us"] == pytest.approx(res["cruise"]["servo3_us"], abs=8.0), (js, res["cruise"])

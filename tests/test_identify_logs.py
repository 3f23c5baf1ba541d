"""`perchlink identify` (and the source mapping) on third-party flight logs perchlink did not make.

The logs live outside the repository (``../shared/logs`` next to the project, or
``$PERCHLINK_SHARED_LOGS``); every test skips with the reason when they are absent. Each check is
against facts read independently with pymavlink / pyulog straight from the original file (the
simulator's truth SIM/SIM2, the autopilot's own scaled elevator AETR, its MODE records, ...).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from shared_fixtures import ROOT, shared_log

SITL = "arduplane_4.7_sitl_takeoff_guided.BIN"
ERLE = "erle_pxf_plane_2014-12-04_real.BIN"
PX4 = "px4_babyshark_vtol_hover_real.ulg"
CARBONZ = "alfa_carbonz_engine_failure_real_plane.tlog"


_log = shared_log


def _identify(path: Path, capsys, *extra: str) -> dict:
    from perchlink.cli import main

    assert main(["identify", str(path), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def _df(path: Path, types: list[str]) -> dict[str, list]:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path))
    out: dict[str, list] = {t: [] for t in types}
    while True:
        x = m.recv_match(type=types)
        if x is None:
            return out
        out[x.get_type()].append(x.to_dict())


@pytest.fixture(scope="module")
def sitl_mcap(tmp_path_factory):
    from perchlink.recording.dataflash import import_dataflash_bin

    out = tmp_path_factory.mktemp("sitl") / "sitl.mcap"
    import_dataflash_bin(_log(SITL), out)
    return out


def test_identify_on_a_perchlink_doublet_matches_the_model(model, capsys):
    """perchlink's own noisy doublet log (recordings/doublet.mcap, no shared logs needed): every short
    period identify accepts is within 10 % in wn and 0.1 in zeta of the model's linear prediction at that
    trim (taken from compare's mode records, whose predictions come from the model, not from a fit), the
    phugoid within 3 % and 0.01; the log is open loop (a perchlink simulation)."""
    from perchlink.analysis.compare import compare_log

    path = ROOT / "recordings" / "doublet.mcap"
    if not path.is_file():
        pytest.skip("recordings/doublet.mcap not in this checkout")
    r = _identify(path, capsys, "--aircraft", "ares_c")
    assert [m["closed_loop"] for m in r["flight_modes"]] == [False]
    c = compare_log(path, model)
    pred = [(m["t0_s"], m["t1_s"], m["name"], m["predicted"]) for m in c.modes if "predicted" in m]
    checked = 0
    for name, recs in (("short_period", r["short_period"]), ("phugoid", r["phugoid"])):
        for f in recs:
            if not f.get("identified"):
                continue
            mid = 0.5 * (f["t0_s"] + f["t1_s"]) if name == "short_period" else f["t0_s"] + 5.0
            p = [q for a, b, n, q in pred if n == name and a - 1.0 <= mid <= b + 1.0]
            if not p:
                continue
            tol_wn, tol_z = (0.10, 0.10) if name == "short_period" else (0.03, 0.01)
            assert abs(f["wn_rad_s"] - p[0]["wn_rad_s"]) <= tol_wn * p[0]["wn_rad_s"], (f, p[0])
            assert abs(f["zeta"] - p[0]["zeta"]) <= tol_z, (f, p[0])
            checked += 1
    assert checked >= 1 and r["summary"]["phugoid"] is not None


@pytest.mark.xfail(strict=True, reason=(
    "known limitation on the shipped aircraft's recordings/doublet.mcap: identify (no model) takes the phugoid "
    "from the doublet on (t0 2.9 s), across the 10-s ruddervator pulse, and fits zeta ~0.00 against the model's "
    "0.057 at that trim (compare's window starts after the pulse and agrees)"))
def test_identify_phugoid_of_the_shipped_doublet_recording(model, capsys):
    path = ROOT / "recordings" / "doublet.mcap"
    if not path.is_file():
        pytest.skip("recordings/doublet.mcap not in this checkout")
    r = _identify(path, capsys, "--aircraft", "ares_c")
    from perchlink.dynamics.modes import linear_modes
    from perchlink.dynamics.trim import trim

    ph = next(f for f in r["phugoid"] if f.get("identified"))
    p = next(m for m in linear_modes(model, trim(model, math.radians(3.0), {}))[0] if m.name == "phugoid")
    assert abs(ph["wn_rad_s"] - p.wn) <= 0.03 * p.wn and abs(ph["zeta"] - p.zeta) <= 0.01, (ph, p)


def test_sitl_mapping_against_simulator_truth(sitl_mcap):
    """ArduPlane SITL: the mapped pitch against SIM.Pitch (truth), the ARSP airspeed against SIM2.As and
    against |GPS velocity - XKF2 wind|, the PWM-derived elevator against AETR.Elev (the autopilot's own
    scaled elevator), all read with pymavlink."""
    from perchlink.recording.reader import read_log
    from perchlink.recording.sources import load_telemetry

    tel = load_telemetry(read_log(sitl_mcap))
    assert tel.kind == "ardupilot" and tel.missing() == []
    raw = _df(_log(SITL), ["SIM", "SIM2", "AETR"])
    ts = np.array([r["TimeUS"] for r in raw["SIM"]]) * 1e-6
    pitch_truth = np.radians([r["Pitch"] for r in raw["SIM"]])
    th = np.interp(ts, tel.attitude["t"], tel.attitude["theta"])
    fly = ts > 72.0  # after the take-off run
    assert np.sqrt(np.mean((th - pitch_truth)[fly] ** 2)) < math.radians(1.0)
    t2 = np.array([r["TimeUS"] for r in raw["SIM2"]]) * 1e-6
    as_truth = np.array([r["As"] for r in raw["SIM2"]])
    va = np.interp(t2, tel.airspeed["t"], tel.airspeed["V"])
    m2 = t2 > 75.0
    rel = np.median(np.abs(va[m2] - as_truth[m2]) / as_truth[m2])
    assert rel < 0.06  # EAS vs the simulator's airspeed (a few per cent apart, see REFERENCES)
    g = tel.gps
    wn, we = np.interp(g["t"], tel.wind["t"], tel.wind["wn"]), np.interp(g["t"], tel.wind["t"], tel.wind["we"])
    v_air = np.sqrt((g["vn"] - wn) ** 2 + (g["ve"] - we) ** 2 + g["vd"] ** 2)
    mg = g["t"] > 75.0
    arsp = np.interp(g["t"][mg], tel.airspeed["t"], tel.airspeed["V"])
    assert np.median(np.abs(arsp - v_air[mg])) < 1.5
    ta = np.array([r["TimeUS"] for r in raw["AETR"]]) * 1e-6
    e_ap = np.array([r["Elev"] for r in raw["AETR"]]) / 4500.0
    e = np.interp(ta, tel.elevator["t"], tel.elevator["e"])
    assert np.median(np.abs(e - e_ap)) < 0.01  # 1 us of PWM is 0.0025 of travel
    assert np.corrcoef(e, e_ap)[0, 1] > 0.99


def test_sitl_compare_with_the_sitl_plane_aircraft(sitl_mcap, capsys):
    """compare reads a raw DataFlash log; delta_e of ArduPilot's SITL plane as its aircraft file defines it
    (-20 deg x (PWM2 - 1500)/500), against RCOU read with pymavlink."""
    from perchlink.cli import main
    from perchlink.geometry.aircraft import load_aircraft, resolve_aircraft
    from perchlink.recording.reader import read_log
    from perchlink.recording.sources import load_telemetry

    try:
        ac = load_aircraft(resolve_aircraft("ardupilot_sitl_plane"))
    except Exception as e:  # noqa: BLE001 - the shipped file is another part of the project
        pytest.skip(f"sim/aircraft/ardupilot_sitl_plane.toml not loadable: {e}")
    tel = load_telemetry(read_log(sitl_mcap), ac)
    rc = _df(_log(SITL), ["RCOU"])["RCOU"]
    pwm2 = np.array([x["C2"] for x in rc], float)
    assert np.allclose(tel.actuators["delta_e"], -math.radians(20.0) * (pwm2 - 1500.0) / 500.0)
    assert any("SIM_SERVO_SPEED" in n for n in tel.notes)
    assert main(["compare", str(_log(SITL)), "--aircraft", "ardupilot_sitl_plane", "--json"]) == 0
    out = capsys.readouterr().out
    rec = json.loads(out[out.index("{"):])
    assert rec["estimator"]["missing_messages"] == [] and rec["estimator"]["method"].startswith("EKF")
    # a closed-loop take-off and GUIDED flight: no steady segment, no identified mode, so nothing is held
    # against the model, and the verdict says that instead of a quiet "consistent"
    judged = [r for r in rec["trim_segments"] + rec["modes"] if r["verdict"] in ("consistent", "inconsistent")]
    assert not judged and rec["verdict"] == "nothing compared", rec["verdict"]
    assert any("neither supports nor contradicts" in n for n in rec["notes"])


def test_sitl_identify(capsys):
    r = _identify(_log(SITL), capsys, "--elevator-range", "20")
    raw = _df(_log(SITL), ["MODE"])
    assert [m["name"] for m in r["flight_modes"]] == ["MANUAL", "TAKEOFF", "GUIDED"]
    assert [m["t0"] for m in r["flight_modes"]] == pytest.approx([x["TimeUS"] * 1e-6 for x in raw["MODE"]])
    # everything flown in flight is closed loop (TAKEOFF, GUIDED): the report says so
    assert r["short_period"] and all(f["closed_loop"] for f in r["short_period"])
    ok = [f for f in r["short_period"] if f.get("identified")]
    assert ok and all(f["wn_sigma"] > 0 and 0.5 < f["wn_rad_s"] < 40 for f in ok)
    # the TAKEOFF window (71.9 s) and a GUIDED one are both determined (an edge allowed to start before its
    # sample in closed loop made the TAKEOFF fit 13.4 +- 2.7 rad/s, rejected as undetermined by its window);
    # when the two disagree beyond their sigmas the summary says so instead of quietly averaging them
    assert len(ok) >= 2, [(f["t0_s"], f.get("why")) for f in r["short_period"]]
    a, b = ok[0], ok[-1]
    chi2 = (a["wn_rad_s"] - b["wn_rad_s"]) ** 2 / (a["wn_sigma"] ** 2 + b["wn_sigma"] ** 2)
    s = r["summary"]["short_period"]
    assert (chi2 >= 4.0) == ("warning" in s) == (s["fits_agree"] is False), (a, b, s)
    assert all("closed loop" in f["note"] for f in ok)
    assert r["summary"]["short_period"]["closed_loop"] is True
    assert all(not f.get("identified") or f.get("why") is None for f in r["short_period"])
    assert all(f.get("why") for f in r["short_period"] if not f.get("identified"))
    assert r["summary"]["phugoid"] is None and r["lacks"]["phugoid"]
    assert r["estimator"]["method"].startswith("EKF")


def test_erle_old_dataflash_no_airspeed_no_servos(capsys):
    r = _identify(_log(ERLE), capsys)
    assert r["source"] == "ardupilot" and "V3.1.2" in r["vehicle"]
    miss = r["estimator"]["missing_messages"]
    assert "ARSP (airspeed)" in miss and any(m.startswith("RCOU") for m in miss)
    assert any("no elevator" in x for x in r["lacks"]["short period"])
    assert r["summary"]["short_period"] is None
    assert "GPS" in r["channels"]["airspeed"]  # airspeed is GPS minus the wind estimate, said so
    assert any("no ARSP" in x for x in r["lacks"]["state estimate"])
    # the modes as pymavlink reads them (ModeNum -> ArduPlane names): MANUAL 22.6-160.7 s among them
    from pymavlink import mavutil

    raw = _df(_log(ERLE), ["MODE"])
    seq = []  # consecutive repeats of one mode are one span
    for x in raw["MODE"]:
        if not seq or seq[-1][1] != x["ModeNum"]:
            seq.append((x["TimeMS"] * 1e-3, x["ModeNum"]))
    names = [m["name"] for m in r["flight_modes"]]
    assert names == [mavutil.mode_mapping_apm[n] for _, n in seq]
    k = names.index("MANUAL", 3)
    assert r["flight_modes"][k]["t0"] == pytest.approx(seq[k][0])
    assert r["flight_modes"][k]["closed_loop"] is False and r["flight_modes"][k + 1]["name"] == "FBWA"
    # that MANUAL span was on the ground (GPS ground speed, read with pymavlink): 0 s in flight
    gps = _df(_log(ERLE), ["GPS"])["GPS"]
    tg = np.array([x["T"] for x in gps]) * 1e-3
    spd = np.array([x["Spd"] for x in gps])
    m = (tg > seq[k][0]) & (tg < r["flight_modes"][k]["t1"])
    assert np.max(spd[m]) < 2.0 and r["flight_modes"][k]["in_flight_s"] == 0.0
    assert sum(f["in_flight_s"] for f in r["flight_modes"]) > 120  # it flew later, in FBWA/FBWB


def test_px4_vtol_hover_has_no_fixed_wing_modes(capsys, tmp_path):
    r = _identify(_log(PX4), capsys)
    assert r["source"] == "px4" and "multicopter" in r["vehicle"]
    assert r["steady_segments"] == [] and r["short_period"] == [] and r["phugoid"] == []
    assert any("no fixed-wing flight" in x for x in r["lacks"]["short period"])
    assert any("multicopter" in x for x in r["notes"])
    assert all(m["closed_loop"] for m in r["flight_modes"])
    # the mapped channels (through the ULog import) against pyulog's values: the gyro as logged, the pitch
    # from vehicle_attitude's quaternion as scipy's ZYX Euler angles give it
    from pyulog import ULog
    from scipy.spatial.transform import Rotation

    from perchlink.recording.reader import read_log
    from perchlink.recording.sources import load_telemetry
    from perchlink.recording.ulog import import_ulog

    import_ulog(_log(PX4), tmp_path / "px4.mcap")
    tel = load_telemetry(read_log(tmp_path / "px4.mcap"))
    u = ULog(str(_log(PX4)), ["sensor_combined", "vehicle_attitude"])
    d = {x.name: x.data for x in u.data_list}
    assert np.array_equal(tel.imu["gyro"], d["sensor_combined"]["gyro_rad[1]"].astype(float))
    q = d["vehicle_attitude"]
    quat = np.column_stack([q["q[1]"], q["q[2]"], q["q[3]"], q["q[0]"]])  # scipy: x, y, z, w
    pitch = Rotation.from_quat(quat).as_euler("ZYX")[:, 1]
    assert np.allclose(tel.attitude["theta"], pitch, atol=1e-6)


def test_carbonz_tlog_low_rates_and_engine_failure(capsys):
    r = _identify(_log(CARBONZ), capsys)
    assert r["source"] == "mavlink" and r["input_format"] == "tlog"
    # the vehicle's HEARTBEAT says GUIDED (custom_mode 15) throughout: closed loop
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(_log(CARBONZ)))
    modes = set()
    while True:
        x = m.recv_match(type="HEARTBEAT")
        if x is None:
            break
        if x.get_srcSystem() == 1 and x.autopilot == 3:
            modes.add(x.custom_mode)
    assert modes == {15} and [f["name"] for f in r["flight_modes"]] == ["GUIDED"]
    assert any("rates too low" in x for x in r["lacks"]["short period"])
    assert r["summary"]["short_period"] is None
    assert any("DISABLE_THROTTLE" in x for x in r["notes"])  # the engine-failure switch
    assert any("defaults assumed" in x for x in r["notes"])  # no servo parameters in a tlog


@pytest.fixture(scope="module")
def sitl_with_report(tmp_path_factory):
    """``identify --json --report DIR`` of the SITL log (once: two tests read it)."""
    import contextlib
    import io

    from perchlink.cli import main

    rep = tmp_path_factory.mktemp("identify-report") / "rep"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["identify", str(_log(SITL)), "--json", "--report", str(rep)]) == 0
    return json.loads(out.getvalue()), rep


def test_identify_report_and_errors(tmp_path, capsys, sitl_with_report):
    from perchlink.cli import main

    r, rep_dir = sitl_with_report
    rep = Path(r["outputs"]["report"]["report"]).read_text()
    assert "closed loop" in rep and "## What the log lacks" in rep
    assert (rep_dir / "fits.png").stat().st_size > 1000
    bad = tmp_path / "x.bin"
    bad.write_bytes(b"not a log at all" * 10)
    assert main(["identify", str(bad)]) == 2
    assert "not a log perchlink can import" in capsys.readouterr().err
    assert main(["identify", str(_log(SITL)), "--elevator-range", "5,10"]) == 2


def test_identify_same_through_the_dataflash_text_form(tmp_path, capsys, sitl_with_report):
    """The SITL log written out in DataFlash's text form (as Mission Planner does, through pymavlink's
    DFReader) and identified from that: the same modes, channels and short-period result as from the .bin."""
    from pymavlink import DFReader

    types = {"ATT", "IMU", "ARSP", "AOA", "BARO", "GPS", "RCOU", "AETR", "MODE", "PARM", "XKF2", "MSG", "VER"}
    r = DFReader.DFReader_binary(str(_log(SITL)), zero_time_base=True)
    txt = tmp_path / "flight.log"
    with open(txt, "w", encoding="utf-8") as f:
        while (m := r.recv_msg()) is not None:
            if m.get_type() not in types | {"FMT", "FMTU", "UNIT", "MULT"}:
                continue
            vals = [repr(v) if isinstance(v, float) else str(v) for v in (getattr(m, c) for c in m.fmt.columns)]
            f.write(", ".join([m.get_type(), *vals]) + "\n")
    a = _identify(txt, capsys)
    b = sitl_with_report[0]  # the .bin's, with the same options (--report only adds files)
    assert a["input_format"] == "dataflash_text" and b["input_format"] == "dataflash_bin"
    assert a["flight_modes"] == b["flight_modes"] and a["channels"] == b["channels"]
    sa, sb = a["summary"]["short_period"], b["summary"]["short_period"]
    assert sa.keys() == sb.keys()
    for k, v in sb.items():  # numbers to rounding (the text form prints floats), labels exactly
        assert sa[k] == (pytest.approx(v, rel=1e-9) if isinstance(v, (int, float)) else v), k

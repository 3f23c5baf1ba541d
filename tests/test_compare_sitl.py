"""The real user's path: a SITL session flown from a pymavlink ground station, recorded as the tlog
the ground station received, imported with ``perchlink log import`` and compared with the model.

The SITL runs with ``--speedup`` and sensor noise on 127.0.0.1; the ground station commands a
ruddervator doublet with MAV_CMD_DO_SET_ACTUATOR, timed on the vehicle's clock (ATTITUDE
time_boot_ms). The ground-station link carries no HIGHRES_IMU, so compare has no Kalman filter and
must say so; it must still find the trim, and identify the short period if the doublet was clean.
"""

from __future__ import annotations

import json
import math
import os
import struct
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
SPEEDUP = 5.0
DURATION = 30.0  # simulated seconds
DOUBLET_T = 6.0  # s (vehicle clock): +1 deg for 0.4 s, -1 deg for 0.4 s, back to trim
AMP = math.radians(1.0)
HALF = 0.4


def normalized(value: float, lo: float, hi: float) -> float:
    """DO_SET_ACTUATOR's -1..1 over [min, max]."""
    return 2.0 * (value - lo) / (hi - lo) - 1.0


def fly_and_record(model, tlog_path) -> dict:
    from perchlink.sitl import SitlServer

    lim = model.aircraft.actuators["delta_e"]
    import inspect

    # the doublet scenario's start (trim at 3 deg); its own timed commands not played: the GCS flies
    play = {"play": False} if "play" in inspect.signature(SitlServer).parameters else {}
    srv = SitlServer(model, scenario="doublet", gcs="udpin:127.0.0.1:0", speedup=SPEEDUP, noise=True, seed=7,
                     **play)
    acks = []
    counts: dict[str, int] = {}
    with srv.background(DURATION, wall_timeout=DURATION / SPEEDUP + 15), open(tlog_path, "wb") as f:
        port = srv.addresses["gcs"][1]
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
                                          dialect="ardupilotmega")
        try:
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            de0 = None
            plan = None  # [(vehicle time, delta_e)]
            t_last_hb = time.monotonic()
            t_sim = 0.0
            end = time.monotonic() + DURATION / SPEEDUP + 12
            while time.monotonic() < end and srv.running:
                m = conn.recv_match(blocking=True, timeout=0.2)
                now = time.monotonic()
                if now - t_last_hb > 0.5:
                    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    t_last_hb = now
                if m is None or m.get_type() == "BAD_DATA":
                    continue
                # what the ground station received, as a tlog record: 8-byte big-endian us + the raw frame
                f.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(m.get_msgbuf()))
                typ = m.get_type()
                counts[typ] = counts.get(typ, 0) + 1
                if typ == "COMMAND_ACK":
                    acks.append((m.command, m.result))
                elif typ == "ACTUATOR_OUTPUT_STATUS" and de0 is None:
                    de0 = float(m.actuator[3])
                    plan = [(DOUBLET_T, de0 + AMP), (DOUBLET_T + HALF, de0 - AMP), (DOUBLET_T + 2 * HALF, de0)]
                elif typ == "ATTITUDE":
                    t_sim = m.time_boot_ms / 1000.0
                if plan and t_sim >= plan[0][0]:
                    _, de = plan.pop(0)
                    nan = math.nan
                    conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_ACTUATOR, 0, nan, nan, nan,
                                               normalized(de, lim.min, lim.max), nan, nan, 0.0)
        finally:
            conn.close()
    return {"acks": acks, "counts": counts, "de0": de0, "t_sim": t_sim, "plan_left": plan}


@pytest.fixture(scope="module")
def sitl_compare(model, tmp_path_factory):
    from perchlink.analysis.compare import compare_log
    from perchlink.cli import main

    d = tmp_path_factory.mktemp("sitl_compare")
    t0 = time.perf_counter()
    flight = fly_and_record(model, d / "flight.tlog")
    flight["wall_s"] = time.perf_counter() - t0
    assert main(["log", "import", str(d / "flight.tlog"), "-o", str(d / "flight.mcap"), "--json"]) == 0
    c = compare_log(d / "flight.mcap", model)
    return flight, c, d, time.perf_counter() - t0


def test_sitl_tlog_compare(sitl_compare, capsys):
    from perchlink.cli import main
    from perchlink.recording.reader import read_log

    flight, c, d, wall = sitl_compare
    assert flight["wall_s"] < DURATION / SPEEDUP + 10, flight["wall_s"]  # the session itself, at 5x
    # the session: every doublet command sent and ACCEPTED, the flight lasted
    assert not flight["plan_left"] and flight["de0"] is not None
    assert flight["acks"].count((M.MAV_CMD_DO_SET_ACTUATOR, M.MAV_RESULT_ACCEPTED)) == 3, flight["acks"]
    assert flight["t_sim"] > DURATION - 2
    log = read_log(d / "flight.mcap")
    assert "/sim/state" not in log.topics  # a ground station's tlog: no truth, compare never needs it
    assert any(t.endswith("/ATTITUDE") for t in log.topics)
    # what compare cannot do here, said plainly
    assert c.estimator["method"] == "raw"
    assert "HIGHRES_IMU" in c.estimator["missing_messages"]
    assert any("HIGHRES_IMU" in x and "no Kalman filter" in x for x in c.cannot), c.cannot
    assert any(x.startswith("vane bias") for x in c.cannot), c.cannot
    assert any("vehicle's clock" in n for n in c.notes), c.notes  # tlog stamped at 5x: put on boot time
    rec = c.as_record()
    for k in ("verdict", "disagreements", "trim_segments", "modes", "cannot_estimate", "notes", "estimator"):
        assert k in rec
    assert c.verdict in ("consistent", "inconsistent")
    # the trim before the doublet, on the vehicle's clock
    assert c.trims and c.trims[0]["t0_s"] < DOUBLET_T and c.trims[0]["alpha_deg"] == pytest.approx(3.0, abs=0.4)
    sp = [m for m in c.modes if m["name"] == "short_period"]
    assert sp, c.notes
    first = sp[0]
    assert first["t0_s"] == pytest.approx(DOUBLET_T - 0.5, abs=0.3)
    if first["verdict"] in ("consistent", "inconclusive", "inconsistent"):
        p = first["predicted"]
        assert abs(first["identified"]["wn_rad_s"] - p["wn_rad_s"]) / p["wn_rad_s"] < 0.2, first
    else:  # the doublet was not clean enough: said so
        assert first["verdict"] == "not identified" and first["note"], first
    # the CLI says the same in words
    assert main(["compare", str(d / "flight.mcap")]) == 0
    out = capsys.readouterr().out
    assert "cannot estimate: filtered state (no HIGHRES_IMU)" in out and "verdict:" in out
    json.dumps(rec, default=float)

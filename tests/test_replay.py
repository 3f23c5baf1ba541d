"""Replay: telemetry re-emitted over UDP with the recorded timing, and the model run on a recording."""

from __future__ import annotations

import os
import socket
import struct
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from shared_fixtures import MAVPROXY, MavProxy, free_udp_port  # noqa: E402

from perchlink.errors import InputError  # noqa: E402
from perchlink.recording import Recorder, read_log  # noqa: E402
from perchlink.replay import TelemetryReplay, load_source  # noqa: E402

EPOCH0 = 1_700_000_000.0  # wall-clock time of log time 0 in the tlogs written here


def _flight_messages(duration: float = 3.0) -> list[tuple[float, object, object, str]]:
    """A vehicle (1/1) at realistic rates, with a ground station (255/190) talking to it:
    (t, message, packer, direction), sorted by time."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    out: list[tuple[float, object, object, str]] = []
    n = int(round(duration * 50))
    for k in range(n + 1):
        t = k / 50
        if k % 50 == 0:  # 1 Hz
            out.append((t, mavlink.MAVLink_heartbeat_message(1, 3, 81, 0, 4, 3), mav, "out"))
            out.append((t, mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0),
                        mav, "out"))
            out.append((t + 0.013, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), gcs, "in"))
        out.append((t, mavlink.MAVLink_attitude_message(int(t * 1000), 0.01 * k, 0.02, 0.0, 0.0, 0.1, 0.0),
                    mav, "out"))  # 50 Hz
        if k % 5 == 0:  # 10 Hz
            out.append((t + 0.002, mavlink.MAVLink_global_position_int_message(
                int(t * 1000), 473977420, 85455940, 100000 + 10 * k, 100000, 1200, 0, 0, 0), mav, "out"))
            out.append((t + 0.002, mavlink.MAVLink_vfr_hud_message(12.0, 12.0, 0, 50, 100.0, 0.0), mav, "out"))
        if k % 10 == 0:  # 5 Hz
            out.append((t + 0.004, mavlink.MAVLink_servo_output_raw_message(
                int(t * 1e6), 0, 1500, 1500 + k, 1500, 1500, 1000, 1500, 1500, 1500), mav, "out"))
    out.append((1.5, mavlink.MAVLink_statustext_message(6, b"Perch manoeuvre complete"), mav, "out"))
    out.append((1.51, mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), gcs, "in"))
    out.sort(key=lambda e: e[0])
    for _t, m, packer, _d in out:
        m.pack(packer)
        packer.seq = (packer.seq + 1) % 256
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A ~3 s recording written with the Recorder: raw+decoded MAVLink both ways, two decoded-only
    topics (one re-packable, one of an unknown type)."""
    path = tmp_path_factory.mktemp("replay") / "flight.mcap"
    msgs = _flight_messages()
    with Recorder.mcap(path) as rec:
        for t, m, _p, d in msgs:
            rec.mavlink(t, m, d)
        for k in range(6):
            rec.message("/mavlink/1/1/NAMED_VALUE_FLOAT", 0.25 + 0.5 * k,
                        {"time_boot_ms": 250 + 500 * k, "name": "perch", "value": 0.5 * k, "_dir": "out"})
        rec.message("/mavlink/1/1/NOT_A_MESSAGE", 1.0, {"x": 1, "_dir": "out"})
    return path, msgs


_RECEIVER = r"""
import json, os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
conn = mavutil.mavlink_connection("udpin:127.0.0.1:0")
print(conn.port.getsockname()[1], flush=True)
got, last, deadline = [], None, time.monotonic() + float(sys.argv[1])
while time.monotonic() < deadline:
    m = conn.recv_match(blocking=True, timeout=0.05)
    now = time.perf_counter()
    if m is not None:
        got.append([now, bytes(m.get_msgbuf()).hex(), m.get_srcSystem(), m.get_srcComponent(), m.get_type()])
        last = now
    elif last is not None and now - last > 0.5:
        break
print(json.dumps(got), flush=True)
"""


class _Receiver:
    """A pymavlink UDP receiver on 127.0.0.1 in its own process (so that it does not share the
    replay's interpreter lock): arrivals (s), frames, and (sysid, compid, type) per message."""

    def __init__(self, timeout: float = 15.0):
        import subprocess
        import sys

        self.proc = subprocess.Popen([sys.executable, "-c", _RECEIVER, str(timeout)], stdout=subprocess.PIPE,
                                     text=True, env={**os.environ, "MAVLINK20": "1"})
        self.port = int(self.proc.stdout.readline())

    def result(self):
        import json

        try:
            out, _ = self.proc.communicate(timeout=20)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        got = json.loads(out.strip().splitlines()[-1])
        return [(a, bytes.fromhex(h), (s, c, n)) for a, h, s, c, n in got]


def _replay_to_receiver(source, speed):
    rx = _Receiver()
    try:
        r = TelemetryReplay(source, out=f"udpout:127.0.0.1:{rx.port}", speed=speed)
        expected = list(r.frames())
        time.sleep(0.05)
        stats = r.run()
    finally:
        got = rx.result()
    return expected, got, stats


def _timing_errors(arrivals, t_log, speed):
    """Arrival time minus scheduled time (s), offset removed; and inter-arrival errors (s)."""
    a = np.asarray(arrivals)
    t = np.asarray(t_log)
    err = (a - a[0]) - (t - t[0]) / speed
    err -= np.median(err)
    di = np.diff(a) - np.diff(t) / speed
    return np.abs(err), np.abs(di)


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_replay_timing_and_content(flight, speed):
    path, msgs = flight
    expected, got, stats = _replay_to_receiver(path, speed)
    recorded_out = [bytes(m.get_msgbuf()) for _t, m, _p, d in msgs if d == "out"]
    # every outgoing message once, in order: recorded frames byte for byte, plus the 6 re-packed
    # decoded-only NAMED_VALUE_FLOATs; nothing the ground station sent; no heartbeat needed adding
    frames = [g[1] for g in got]
    assert frames == [f.data for f in expected]
    assert [f.data for f in expected if not f.repacked] == recorded_out
    assert sum(f.repacked for f in expected) == 6 and stats.synthesized == 0
    assert stats.sent == len(recorded_out) + 6 == len(got)
    assert all(g[2][:2] == (1, 1) for g in got)
    assert all(f[0] == 0xFD for f in frames)  # MAVLink 2
    nvf = [mavlink.MAVLink(None).decode(bytearray(g[1])) for g in got if g[2][2] == "NAMED_VALUE_FLOAT"]
    assert [m.value for m in nvf] == pytest.approx([0.5 * k for k in range(6)])
    assert nvf[0].name == "perch"
    # the unknown decoded-only type is reported, not silently dropped
    assert stats.not_resendable["NOT_A_MESSAGE"][0] == 1
    assert stats.excluded == {"received messages (direction 'in')": 5}
    # timing: the recorded schedule, scaled by the speed
    err, di = _timing_errors([g[0] for g in got], [f.t for f in expected], speed)
    duration = expected[-1].t - expected[0].t
    assert got[-1][0] - got[0][0] == pytest.approx(duration / speed, abs=0.015)
    # (bounds allow for a loaded 2-core machine; unloaded, the errors are a fraction of a millisecond; at a
    # load of 9 one sender stall of 56 ms was seen: the tail is bounded by percentile, gross errors by the max)
    assert np.median(di) < 0.001 and np.percentile(di, 90) < 0.005, (np.median(di), np.percentile(di, 90))
    assert np.median(err) < 0.002 and np.percentile(err, 95) < 0.030 and err.max() < 0.25, \
        (np.median(err), np.percentile(err, 95), err.max())


def test_frames_window_and_synthesized_heartbeats(tmp_path):
    """A heartbeat only at t = 0 and a 3.4 s stream: heartbeats are added at 1, 2 and 3 s with the
    vehicle's ids and recorded content; --start/--end select log seconds."""
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    path = tmp_path / "gap.mcap"
    with Recorder.mcap(path) as rec:
        m = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                              89, 10, 4, 3)
        m.pack(mav)
        rec.mavlink(0.0, m)
        for k in range(1, 35):
            mav.seq = k
            a = mavlink.MAVLink_attitude_message(k * 100, 0, 0, 0, 0, 0, 0)
            a.pack(mav)
            rec.mavlink(k * 0.1, a)
    frames = list(TelemetryReplay(path, out=None).frames())
    syn = [f for f in frames if f.synthesized]
    assert [f.t for f in syn] == pytest.approx([1.0, 2.0, 3.0])
    for f in syn:
        hb = mavlink.MAVLink(None).decode(bytearray(f.data))
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (7, 1)
        assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (1, 3, 89, 10)
    assert [f.t for f in frames] == sorted(f.t for f in frames)
    # a window that does not start on a heartbeat starts with a synthesized one
    w = list(TelemetryReplay(path, out=None, start=1.25, end=2.05).frames())
    assert w[0].synthesized and w[0].t == pytest.approx(1.25)
    assert [round(f.t, 3) for f in w if not f.synthesized] == [1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0]
    assert [f.t for f in w if f.synthesized] == pytest.approx([1.25])
    assert not [f for f in TelemetryReplay(path, out=None, heartbeat=False).frames() if f.synthesized]


def _write_tlog(path, msgs, *, ts0=EPOCH0):
    """MAVProxy/QGroundControl tlog: 8-byte big-endian microseconds since the epoch + raw frame."""
    with open(path, "wb") as f:
        for t, m, _p, _d in msgs:
            f.write(struct.pack(">Q", int(round((ts0 + t) * 1e6))) + bytes(m.get_msgbuf()))


def test_tlog_replay(flight, tmp_path):
    _path, msgs = flight
    tlog = tmp_path / "flight.tlog"
    _write_tlog(tlog, msgs)
    src = load_source(tlog)
    assert src.kind == "tlog" and src.epoch0 == pytest.approx(EPOCH0)
    expected, got, stats = _replay_to_receiver(src, 4.0)
    vehicle = [bytes(m.get_msgbuf()) for _t, m, p, _d in msgs if m.get_srcSystem() == 1]
    assert [g[1] for g in got] == vehicle  # the ground station's own frames are not re-sent
    assert stats.excluded == {"frames from ground station 255/190": 5}
    err, di = _timing_errors([g[0] for g in got], [f.t for f in expected], 4.0)
    assert np.median(di) < 0.001 and np.percentile(err, 95) < 0.030 and err.max() < 0.25
    # all sources on request; a damaged stretch in the middle is skipped with a warning
    assert len(load_source(tlog, all_sources=True)) == len(msgs)
    data = bytearray(tlog.read_bytes())
    cut = len(data) // 2
    data[cut:cut + 40] = b"\x00" * 40
    bad = tmp_path / "damaged.tlog"
    bad.write_bytes(bytes(data))
    d = load_source(bad)
    assert d.warnings and "skipped" in d.warnings[0]
    assert len(vehicle) - 3 <= len(d) < len(vehicle)


@pytest.mark.parametrize("content", [b"", b"hello, this is a text file\n" * 20, bytes(range(256)) * 8,
                                     b"\x89MCAP0\r\n" + b"\x00" * 5],
                         ids=["empty", "text", "binary", "cut-mcap"])
def test_bad_files_give_clear_errors(tmp_path, content):
    p = tmp_path / "flight.tlog"
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        TelemetryReplay(p, out=None)
    assert str(p) in str(e.value)


def test_bad_arguments(flight, tmp_path):
    path, _ = flight
    with pytest.raises(InputError, match="after the last message"):
        TelemetryReplay(path, out=None, start=100)
    with pytest.raises(InputError, match="not after start"):
        TelemetryReplay(path, out=None, start=2, end=1)
    with pytest.raises(InputError, match="speed"):
        TelemetryReplay(path, out=None, speed=-1)
    with pytest.raises(InputError, match="not a MAVLink connection"):
        TelemetryReplay(path, out="127.0.0.1:14550")
    with pytest.raises(InputError, match="no such file"):
        TelemetryReplay(tmp_path / "missing.mcap", out=None)
    # a log without MAVLink (a batch simulation) says what to do instead
    empty = tmp_path / "batch.mcap"
    with Recorder.mcap(empty) as rec:
        rec.state(0.0, {"t": 0.0, "u": 12.0})
    with pytest.raises(InputError, match="through-model"):
        TelemetryReplay(empty, out=None)


def test_speed_max_and_interactive_commands(flight):
    path, _ = flight
    r = TelemetryReplay(path, out=None, speed="max")
    st = r.run()
    assert st.sent == len(list(r.frames())) and st.wall_s < 1.0
    # seek near the end, then quit: driven through the command interface the terminal uses
    sent: list[float] = []
    r = TelemetryReplay(path, out=None, speed=1.0, on_frame=lambda f, w: sent.append(f.t))
    assert r.command("s 2.5") is None and r.command("bogus")
    t0 = time.perf_counter()
    st = r.run()
    assert time.perf_counter() - t0 < 1.0 and min(sent) >= 2.5 - 1e-9
    r = TelemetryReplay(path, out=None, speed=1.0)
    r.command("q")
    assert r.run().quit


def test_cli_replay(flight, tmp_path, capsys):
    from perchlink.cli import main

    path, _ = flight
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        rc = main(["replay", str(path), "--out", f"udpout:127.0.0.1:{port}", "--speed", "max", "--json"])
    finally:
        s.close()
    assert rc == 0
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["sent"] == len(list(TelemetryReplay(path, out=None).frames()))
    assert out["not_resendable"]["NOT_A_MESSAGE"]["count"] == 1
    bad = tmp_path / "x.tlog"
    bad.write_bytes(b"not a log at all" * 10)
    assert main(["replay", str(bad), "--out", "udpout:127.0.0.1:9"]) == 2
    assert "not a recording perchlink can replay" in capsys.readouterr().err
    assert len(read_log(path).topics) > 5


# ---------------------------------------------------------------------------- model replay

_ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _small_tail_aircraft(tmp_path):
    """A copy of the shipped ARES-C with 20 % smaller tail chords. Its database grid keeps the alpha and
    delta_e axes and reduces the morphing and aileron axes to a few nodes that include the doublet's
    configuration (all zero), so the look-ups on that flight are unchanged and the build takes
    seconds: the difference to the shipped aircraft is the tail."""
    import re

    text = (_ROOT / "sim" / "aircraft" / "ares_c.toml").read_text()
    head, tail = text.split('name = "tail"', 1)
    tail_sec, rest = tail.split("[boom]", 1)
    tail_sec, n = re.subn(r"chord_m = ([0-9.]+)", lambda m: f"chord_m = {float(m.group(1)) * 0.8:.4f}", tail_sec)
    assert n == 2
    text = head + 'name = "tail"' + tail_sec + "[boom]" + rest
    airfoils = (_ROOT / "sim" / "airfoils").as_posix()
    text = text.replace('airfoil_dirs = ["../airfoils"]', f'airfoil_dirs = ["{airfoils}"]')
    for ax, (lo, hi, st) in {"iota": (-5, 0, 5), "theta_b": (-15, 0, 15), "tail_incidence": (-5, 5, 5),
                             "delta_a": (0, 10, 10)}.items():
        text, n = re.subn(rf"\[database\.{ax}\]\nmin = [-0-9.]+\nmax = [-0-9.]+\nstep = [0-9.]+",
                          f"[database.{ax}]\nmin = {lo}\nmax = {hi}\nstep = {st}", text)
        assert n == 1, ax
    p = tmp_path / "ares_c_small_tail.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def doublet_log(model, tmp_path_factory):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario("doublet"))
    sc.duration = 10.0
    path = tmp_path_factory.mktemp("model_replay") / "doublet.mcap"
    simulate_to_log(model, sc, path)
    return path


def test_model_replay_reproduces_its_own_log(model, doublet_log, tmp_path):
    from perchlink.replay.model import model_replay

    out = tmp_path / "pred.mcap"
    res = model_replay(doublet_log, model=model, out=out)
    assert res.actuator_source.startswith("/sim/state") and not res.missing
    assert res.duration == pytest.approx(10.0) and res.samples == 2501
    s = res.summary
    # RK4 at the log's 250 Hz, actuator positions interpolated between samples, against the RK45 truth
    assert s["alpha"]["max_abs"] < 0.01 and s["theta"]["max_abs"] < 0.01  # deg
    assert s["q"]["max_abs"] < 0.1 and s["V"]["max_abs"] < 1e-3 and s["altitude"]["max_abs"] < 1e-2
    assert all(v["t_exceeds"] is None for v in s.values())
    # the doublet really moved the aircraft: the errors are small relative to a real motion
    alpha = res.measured["alpha"]
    assert np.degrees(alpha.max() - alpha.min()) > 1.0
    log = read_log(out)
    for topic in ("/replay/predicted", "/replay/measured", "/replay/error", "/sim/state", "/sim/command"):
        assert log.topics[topic] >= 2
    pred = log.arrays("/replay/predicted")
    assert np.allclose(pred["alpha"], res.predicted["alpha"])
    assert "perchlink.replay" in log.metadata and log.attachments


def test_model_replay_modified_aircraft_diverges(model, doublet_log, tmp_path, capsys):
    import json

    from perchlink.cli import main

    ac = _small_tail_aircraft(tmp_path)
    rc = main(["replay", "--through-model", str(doublet_log), "--aircraft", str(ac), "--json",
               "--threshold", "theta=0.5"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    s = d["summary"]
    assert s["theta"]["threshold"] == 0.5 and s["theta"]["t_exceeds"] is not None
    assert s["theta"]["max_abs"] > 2.0 and s["alpha"]["max_abs"] > 0.3 and s["V"]["max_abs"] > 0.5
    assert s["theta"]["t_exceeds"] < s["theta"]["t_max"]
    # it grows from nothing (same initial state): the first 50 ms are still close, the worst comes later
    from perchlink.dynamics import load_model
    from perchlink.replay.model import model_replay

    res = model_replay(doublet_log, model=load_model(ac))
    e = np.abs(np.degrees(res.error["theta"]))
    assert e[0] == 0.0 and e[res.t < 0.05].max() < 0.05 * e.max() and res.t[np.argmax(e)] > 2.0
    assert res.summary["theta"]["max_abs"] == pytest.approx(s["theta"]["max_abs"])


def test_model_replay_bad_input(model, tmp_path, flight):
    from perchlink.cli import main
    from perchlink.replay.model import model_replay

    path, _ = flight  # MAVLink without the state topics the model needs
    with pytest.raises(InputError, match="no measured state"):
        model_replay(path, model=model)
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"garbage" * 10)
    assert main(["replay", "--through-model", str(bad)]) == 2


# ---------------------------------------------------------------------------- a real ground station


@pytest.fixture(scope="module")
def sitl_log(model, tmp_path_factory):
    """3 s of a real SITL run (4x real time), logged by its Recorder."""
    from perchlink.sitl import SitlServer

    path = tmp_path_factory.mktemp("sitl") / "sitl.mcap"
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port nobody reads: the SITL's own telemetry goes nowhere
    try:
        SitlServer(model, gcs=f"udpout:127.0.0.1:{s.getsockname()[1]}", log=path, speedup=4.0).run(duration=3.0)
    finally:
        s.close()
    return path


def test_mavproxy_sees_the_replayed_vehicle(sitl_log, tmp_path):
    if MAVPROXY is None:
        pytest.skip("mavproxy.py is not installed")
    frames = list(TelemetryReplay(sitl_log, out=None).frames())
    names = {f.name for f in frames}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= names
    port = free_udp_port()
    mp = MavProxy(port, tmp_path)
    r = TelemetryReplay(sitl_log, out=f"udpout:127.0.0.1:{port}", speed=1.0, loop=True)
    player = threading.Thread(target=r.run, daemon=True)
    try:
        player.start()
        mp.expect("online system 1", timeout=30)
    finally:
        r.stop()
        player.join(5)
        mp.close()
    assert not player.is_alive()


def test_rerun_overlay_and_live_sink(model, doublet_log, flight, tmp_path, monkeypatch):
    rerun = pytest.importorskip("rerun")
    from perchlink.replay.model import model_replay
    from perchlink.viz.rerun_sink import RerunSink

    rrd = tmp_path / "overlay.rrd"
    monkeypatch.setenv("PERCHLINK_RERUN_SAVE", str(rrd))
    res = model_replay(doublet_log, model=model, rerun=True)
    assert res.rerun_target == str(rrd) and res.out is None
    runs = {ch.entity_path.split("/")[1] for ch in rerun.chunk.RrdReader(str(rrd)).stream()}
    assert {"measured", "predicted"} <= runs
    # telemetry replay into a Recorder-style sink, in step with the frames sent
    path, _ = flight
    rrd2 = tmp_path / "telemetry.rrd"
    st = TelemetryReplay(path, out=None, speed="max", sinks=[RerunSink.save(rrd2, name="replay")]).run()
    rows = {}
    for ch in rerun.chunk.RrdReader(str(rrd2)).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    assert rows["/replay/topics/mavlink/1/1/ATTITUDE/pitch"] == st.by_name["ATTITUDE"] == 151

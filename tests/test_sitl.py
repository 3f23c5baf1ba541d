"""SITL over UDP: identity, stream rates, commands and ACKs, parameters, lockstep against FlightCore,
signing, a hostile-packet flood, the CLI's clean shutdown and its log. Real sockets on 127.0.0.1."""

from __future__ import annotations

import copy
import hashlib
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import time
from collections import defaultdict

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from shared_fixtures import free_udp_port  # noqa: E402

from perchlink.errors import InputError  # noqa: E402
from perchlink.sitl import SitlServer  # noqa: E402
from perchlink.sitl.adapter import (  # noqa: E402
    GCS_STREAMS,
    load_signing_key,
    parse_link,
    split_frames,
)

M = mavutil.mavlink
NAN = math.nan
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def model():
    from perchlink.dynamics import load_model

    return load_model()


class Client:
    """A pymavlink ground station talking to a udpin link of the server."""

    def __init__(self, port: int, key: bytes | None = None, sysid: int = 255, compid: int = 190):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.seen: list = []

    def hello(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, timeout: float = 0.2):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_type() != "BAD_DATA":
            self.seen.append((time.monotonic(), m))
            return m
        return None

    def wait(self, mtype, cond=None, timeout: float = 3.0):
        end = time.monotonic() + timeout
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        while time.monotonic() < end:
            m = self.recv(min(0.2, max(end - time.monotonic(), 0.01)))
            if m is not None and m.get_type() in types and (cond is None or cond(m)):
                return m
        return None

    def command(self, cmd: int, *params: float, timeout: float = 3.0):
        """COMMAND_LONG -> (COMMAND_ACK or None, STATUSTEXTs seen meanwhile)."""
        p = list(params) + [0.0] * (7 - len(params))
        n0 = len(self.seen)
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout)
        # the STATUSTEXT explaining a refusal goes out just before the ACK (in 50-byte chunks)
        texts = "".join(m.text for _, m in self.seen[n0:] if m.get_type() == "STATUSTEXT")
        return ack, texts

    def collect(self, seconds: float) -> dict[str, list]:
        out = defaultdict(list)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.recv(0.05)
            if m is not None:
                out[m.get_type()].append((time.monotonic(), m))
        return out

    def close(self) -> None:
        self.conn.close()


def stamp(m) -> float:
    """Simulation time of a telemetry message (s)."""
    if hasattr(m, "time_boot_ms"):
        return m.time_boot_ms / 1000.0
    return m.time_usec / 1e6


def last_aos(client: Client, timeout: float = 2.0):
    return client.wait("ACTUATOR_OUTPUT_STATUS", timeout=timeout)


# ------------------------------------------------------------------ units


def test_split_frames_counts_junk_and_truncation():
    mav = M.MAVLink(None, 1, 1)
    a = M.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3).pack(mav)
    b = M.MAVLink_attitude_message(1, 0, 0.1, 0, 0, 0, 0).pack(mav)
    frames, junk, trunc = split_frames(b"\x01\x02" + a + b"zz" + b)
    assert frames == [a, b] and junk == 2 and trunc == 0
    frames, junk, trunc = split_frames(a + b[:-3])
    assert frames == [a] and trunc == 1
    assert split_frames(b"") == ([], 0, 0)


def test_link_specs_and_key_files(tmp_path):
    assert parse_link("udpout:127.0.0.1:14550") == ("udpout", "127.0.0.1", 14550)
    assert parse_link("udp:127.0.0.1:0") == ("udpin", "127.0.0.1", 0)
    for bad in ("tcp:127.0.0.1:1", "udpout:127.0.0.1", "udpin:127.0.0.1:x", "udpout:127.0.0.1:0"):
        with pytest.raises(InputError):
            parse_link(bad)
    f = tmp_path / "pass.txt"
    f.write_text("correct horse\n")
    assert load_signing_key(f) == hashlib.sha256(b"correct horse").digest()
    key = bytes(range(32))
    f.write_text(key.hex().upper() + "\n")
    assert load_signing_key(f) == key
    f.write_text("  \n")
    with pytest.raises(InputError):
        load_signing_key(f)


# ------------------------------------------------------------------ identity and rates


def test_heartbeat_identity_and_stream_rates(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0")
    with srv.background():
        c = Client(srv.addresses["gcs"][1])
        c.hello()
        hb = c.wait("HEARTBEAT", timeout=3)
        assert hb is not None
        assert hb.type == M.MAV_TYPE_FIXED_WING and hb.autopilot == M.MAV_AUTOPILOT_GENERIC
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
        got = c.collect(3.2)
        c.close()
    assert srv.stats.halted is None
    for name, hz in GCS_STREAMS.items():
        if hz <= 0:
            assert name not in got, f"{name} is off by default"
            continue
        msgs = got[name]
        assert len(msgs) >= 3, (name, len(msgs))
        if name in ("VFR_HUD", "SYS_STATUS"):  # no time field: wall arrival times (real time here)
            ts = [w for w, _ in msgs]
        else:
            ts = [stamp(m) for _, m in msgs]
        rate = (len(ts) - 1) / (ts[-1] - ts[0])
        assert abs(rate / hz - 1) < 0.10, (name, rate, hz)
    # real time: 50 ATTITUDE per wall second, heartbeats 1 s apart on the wall clock
    w = [t for t, _ in got["ATTITUDE"]]
    assert abs((len(w) - 1) / (w[-1] - w[0]) / 50.0 - 1) < 0.10
    hbs = [t for t, _ in got["HEARTBEAT"]]
    assert len(hbs) >= 3 and abs(np.mean(np.diff(hbs)) - 1.0) < 0.1
    # telemetry is stamped with simulation time and says what the physics does
    att = got["ATTITUDE"][-1][1]
    pos = got["GLOBAL_POSITION_INT"][-1][1]
    hud = got["VFR_HUD"][-1][1]
    assert abs(hud.airspeed - srv.trim0.V) < 0.5 and abs(pos.relative_alt / 1000 - srv.altitude0) < 5
    assert abs(att.pitch - srv.trim0.theta) < 0.02
    lp = got["LOCAL_POSITION_NED"]
    a, b = lp[0][1], lp[-1][1]
    assert abs((b.x - a.x) / ((b.time_boot_ms - a.time_boot_ms) / 1000) - srv.trim0.V * math.cos(
        srv.trim0.gamma)) < 0.5  # x north at the flight speed


def test_speedup_runs_faster_than_real_time(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=2.5)
    stats = srv.run(wall_timeout=1.0)
    assert abs(stats.realtime_factor / 2.5 - 1) < 0.1, stats.summary()
    assert stats.steps == round(stats.sim_time * 250)


# ------------------------------------------------------------------ commands and parameters


def test_actuator_and_servo_commands_with_acks(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=2.0)
    core = srv.core
    lo, hi = core.lo.copy(), core.hi.copy()
    with srv.background():
        c = Client(srv.addresses["gcs"][1])
        c.hello()
        assert c.wait("HEARTBEAT") is not None
        # DO_SET_ACTUATOR: param1 = iota, normalized over [min, max]
        ack, _ = c.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.25, NAN, NAN, NAN, NAN, NAN, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert ack.target_system == 255 and ack.target_component == 190
        target = lo[0] + 0.625 * (hi[0] - lo[0])
        aos = last_aos(c)
        assert aos.actuator[6] == pytest.approx(target, abs=1e-6)  # command, SI
        # the actual position follows at the rate limit (10 deg/s), stamped with simulation time
        a1 = c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: m.time_usec > aos.time_usec + 200000)
        moved = abs(a1.actuator[0] - aos.actuator[0])
        dt = (a1.time_usec - aos.time_usec) / 1e6
        assert moved == pytest.approx(min(core.rate[0] * dt, abs(target - aos.actuator[0])), abs=2e-3)
        # DENIED: out of range, infinite, bad index; nothing changes, a STATUSTEXT says why
        before = core.cmd.copy()
        ack, texts = c.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.0, 1.5, NAN, NAN, NAN, NAN, 0)
        assert ack.result == M.MAV_RESULT_DENIED
        assert "param2 (theta_b) 1.5 not in -1..1" in texts, texts
        ack, texts = c.command(M.MAV_CMD_DO_SET_ACTUATOR, NAN, NAN, NAN, math.inf, NAN, NAN, 0)
        assert ack.result == M.MAV_RESULT_DENIED and "param4 (delta_e) inf" in texts
        ack, _ = c.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.5, NAN, NAN, NAN, NAN, NAN, 3)
        assert ack.result == M.MAV_RESULT_DENIED
        np.testing.assert_array_equal(core.cmd, before)
        aos = last_aos(c)
        assert aos.actuator[6] == pytest.approx(target, abs=1e-6) and aos.actuator[7] == pytest.approx(before[1])
        # DO_SET_SERVO (MAVProxy's `servo set`): servo 2 = delta_e, PWM 1000..2000 over [min, max]
        ack, _ = c.command(M.MAV_CMD_DO_SET_SERVO, 2, 1600)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert core.cmd[3] == pytest.approx(lo[3] + 0.6 * (hi[3] - lo[3]))
        for servo, pwm in ((2, 900), (2, 2100), (2, NAN), (5, 1500), (0, 1500), (17, 1500), (2.5, 1500)):
            ack, texts = c.command(M.MAV_CMD_DO_SET_SERVO, servo, pwm)
            assert ack.result == M.MAV_RESULT_DENIED, (servo, pwm)
            assert ("param2 (PWM)" if servo == 2 else "param1 (servo)") in texts, texts
        assert core.cmd[3] == pytest.approx(lo[3] + 0.6 * (hi[3] - lo[3]))
        sor = c.wait("SERVO_OUTPUT_RAW", lambda m: m.servo2_raw > 1590)
        assert sor is not None and sor.servo2_raw <= 1600 and sor.servo4_raw == 0
        ack, _ = c.command(M.MAV_CMD_NAV_TAKEOFF)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
        c.close()
    cnt = srv.stats.counters
    assert cnt["commands_accepted"] == 2 and cnt["commands_denied"] == 10 and cnt["commands_unsupported"] == 1


def test_parameters_list_read_set(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=2.0)
    with srv.background():
        c = Client(srv.addresses["gcs"][1])
        c.hello()
        assert c.wait("HEARTBEAT") is not None
        c.mav.param_request_list_send(1, 1)
        params = {}
        while True:
            p = c.wait("PARAM_VALUE", timeout=1.0)
            if p is None:
                break
            params[p.param_id] = p
        count = next(iter(params.values())).param_count
        assert len(params) == count and sorted(p.param_index for p in params.values()) == list(range(count))
        for name in ("IOTA_MIN", "IOTA_MAX", "IOTA_RATE", "THETA_B_RATE", "SERVO9_FUNCTION", "SIM_GYR_NOISE",
                     "SIM_WIND_X", "RC_TIMEOUT"):
            assert name in params, name
        assert params["IOTA_MIN"].param_value == pytest.approx(-15.0)
        assert params["SERVO9_FUNCTION"].param_value == 1  # iota
        # read by index
        c.mav.param_request_read_send(1, 1, b"", params["THETA_B_RATE"].param_index)
        p = c.wait("PARAM_VALUE", lambda m: m.param_id == "THETA_B_RATE")
        assert p.param_value == pytest.approx(15.0)
        # set: the rate limit changes what the boom does
        c.mav.param_set_send(1, 1, b"THETA_B_RATE", 5.0, M.MAV_PARAM_TYPE_REAL32)
        p = c.wait("PARAM_VALUE", lambda m: m.param_id == "THETA_B_RATE")
        assert p.param_value == pytest.approx(5.0)
        ack, _ = c.command(M.MAV_CMD_DO_SET_ACTUATOR, NAN, -1.0, NAN, NAN, NAN, NAN, 0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        a0 = last_aos(c)
        a1 = c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: m.time_usec >= a0.time_usec + 1000000)
        rate = abs(a1.actuator[1] - a0.actuator[1]) / ((a1.time_usec - a0.time_usec) / 1e6)
        assert math.degrees(rate) == pytest.approx(5.0, rel=0.02)
        # refused: out of range, read-only, unknown; the reply carries the unchanged value
        c.mav.param_set_send(1, 1, b"IOTA_MIN", -20.0, M.MAV_PARAM_TYPE_REAL32)
        p = c.wait("PARAM_VALUE", lambda m: m.param_id == "IOTA_MIN")
        assert p.param_value == pytest.approx(-15.0)
        c.mav.param_set_send(1, 1, b"SIM_RATE_HZ", 100.0, M.MAV_PARAM_TYPE_REAL32)
        p = c.wait("PARAM_VALUE", lambda m: m.param_id == "SIM_RATE_HZ")
        assert p.param_value == 250.0
        c.mav.param_set_send(1, 1, b"SERVO9_FUNCTION", 2.5, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "SERVO9_FUNCTION").param_value == 1
        texts = [m.text for _, m in c.seen if m.get_type() == "STATUSTEXT"]
        assert any("IOTA_MIN" in t and "outside" in t for t in texts)
        assert any("SIM_RATE_HZ" in t and "read-only" in t for t in texts)
        # narrowing a limit re-maps the normalized commands
        c.mav.param_set_send(1, 1, b"IOTA_MIN", -10.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "IOTA_MIN").param_value == pytest.approx(-10.0)
        ack, _ = c.command(M.MAV_CMD_DO_SET_ACTUATOR, -1.0, NAN, NAN, NAN, NAN, NAN, 0)
        assert math.degrees(srv.core.cmd[0]) == pytest.approx(-10.0)
        # wind as a parameter reaches the environment
        c.mav.param_set_send(1, 1, b"SIM_WIND_X", -4.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "SIM_WIND_X").param_value == pytest.approx(-4.0)
        assert srv.model.env.wind_x == pytest.approx(-4.0)
        c.close()
    assert model.env.wind_x == 0.0  # the caller's model is not touched


def test_message_intervals_requests_and_small_protocols(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=2.0)
    with srv.background():
        c = Client(srv.addresses["gcs"][1])
        c.hello()
        assert c.wait("HEARTBEAT") is not None
        ack, _ = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 50000)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        ack, _ = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_AOA_SSA, -1)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        ack, _ = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 40000)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        for mid, us in ((M.MAVLINK_MSG_ID_ATTITUDE, 100), (9999, 100000), (M.MAVLINK_MSG_ID_ATTITUDE, -5),
                        (M.MAVLINK_MSG_ID_ATTITUDE, NAN)):
            ack, _ = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, us)
            assert ack.result == M.MAV_RESULT_DENIED, (mid, us)
        c.collect(0.1)
        got = c.collect(1.5)
        ts = [stamp(m) for _, m in got["ATTITUDE"]]
        assert abs((len(ts) - 1) / (ts[-1] - ts[0]) / 20.0 - 1) < 0.1
        ts = [stamp(m) for _, m in got["HIGHRES_IMU"]]
        assert abs((len(ts) - 1) / (ts[-1] - ts[0]) / 25.0 - 1) < 0.1
        assert not got["AOA_SSA"]
        imu = got["HIGHRES_IMU"][-1][1]
        assert imu.zacc == pytest.approx(-9.8, abs=0.5)  # specific force in level flight, z down
        ack, _ = c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
        mi = c.wait("MESSAGE_INTERVAL")
        assert ack.result == M.MAV_RESULT_ACCEPTED and mi.interval_us == 50000
        ack, _ = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_AOA_SSA, 0)  # back to default
        assert c.wait("AOA_SSA", timeout=1.0) is not None
        # requests
        ack, _ = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        av = c.wait("AUTOPILOT_VERSION")
        assert ack.result == M.MAV_RESULT_ACCEPTED and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
        ack, _ = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SCALED_PRESSURE)
        sp = c.wait("SCALED_PRESSURE")
        assert ack.result == M.MAV_RESULT_ACCEPTED and 990 < sp.press_abs < 1013
        ack, _ = c.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
        assert ack.result == M.MAV_RESULT_DENIED
        ack, _ = c.command(M.MAV_CMD_GET_HOME_POSITION)
        home = c.wait("HOME_POSITION")
        assert ack.result == M.MAV_RESULT_ACCEPTED and home.latitude != 0
        c.mav.autopilot_version_request_send(1, 1)
        assert c.wait("AUTOPILOT_VERSION") is not None
        # TIMESYNC, PING
        c.mav.timesync_send(0, 123456789)
        ts = c.wait("TIMESYNC", lambda m: m.ts1 == 123456789)
        assert ts is not None and ts.tc1 > 0
        c.mav.ping_send(42, 7, 0, 0)
        pg = c.wait("PING", lambda m: m.seq == 7)
        assert pg is not None and pg.time_usec == 42 and pg.target_system == 255
        # MAVFTP is refused at once (MAVProxy then falls back to PARAM_REQUEST_LIST)
        hdr = struct.pack("<HBBBBBBI", 10, 0, 4, 0, 0, 0, 0, 0) + b"@PARAM/param.pck"
        t0 = time.monotonic()
        c.mav.file_transfer_protocol_send(0, 1, 1, list(hdr) + [0] * (251 - len(hdr)))
        ftp = c.wait("FILE_TRANSFER_PROTOCOL")
        assert ftp is not None and time.monotonic() - t0 < 0.5
        seq, _, opcode, size, req = struct.unpack_from("<HBBBB", bytes(ftp.payload))
        assert (seq, opcode, size, req, ftp.payload[12]) == (11, 129, 1, 4, 10)
        assert ftp.target_system == 255 and ftp.target_component == 190
        c.close()


def test_rc_override_and_failsafe(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=4.0)
    core = srv.core
    with srv.background():
        c = Client(srv.addresses["gcs"][1])
        c.hello()
        assert c.wait("HEARTBEAT") is not None
        c.mav.param_set_send(1, 1, b"RC_TIMEOUT", 0.5, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "RC_TIMEOUT") is not None
        base = core.cmd[0]
        ch = [65535] * 18
        ch[8] = 1200  # channel 9 = iota
        c.mav.rc_channels_override_send(1, 1, *ch)
        aos = c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: abs(m.actuator[6] - base) > 1e-4)
        assert aos is not None
        assert aos.actuator[6] == pytest.approx(core.lo[0] + 0.2 * (core.hi[0] - core.lo[0]), abs=1e-6)
        # no more overrides: after RC_TIMEOUT (simulation time) the command returns
        txt = c.wait("STATUSTEXT", lambda m: "RC override lost" in m.text, timeout=3)
        assert txt is not None
        aos = last_aos(c)
        assert aos.actuator[6] == pytest.approx(base, abs=1e-6)
        c.close()
    assert srv.stats.counters["rc_failsafes"] == 1


# ------------------------------------------------------------------ lockstep


def test_lockstep_morph_response_matches_flightcore(model):
    """A client drives the lockstep and commands a morph; ATTITUDE, VFR_HUD and
    ACTUATOR_OUTPUT_STATUS are those of an in-process FlightCore given the same commands, bit for bit,
    however irregularly the client paces the frames."""
    from perchlink.simulation.simulator import FlightCore

    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", offboard="udpin:127.0.0.1:0", lockstep=True)
    frames, k_cmd, n_cmd = 500, 100, 0.25
    rng = random.Random(1)
    with srv.background():
        gcs = Client(srv.addresses["gcs"][1])
        off = Client(srv.addresses["offboard"][1], sysid=2, compid=1)
        gcs.hello()
        assert gcs.wait("HEARTBEAT") is not None
        t_us = 0
        for k in range(frames):
            if k == k_cmd:
                ack, _ = gcs.command(M.MAV_CMD_DO_SET_ACTUATOR, n_cmd, NAN, NAN, NAN, NAN, NAN, 0)
                assert ack.result == M.MAV_RESULT_ACCEPTED
            if rng.random() < 0.02:
                time.sleep(0.02)
            off.mav.hil_actuator_controls_send(t_us, [NAN] * 16, 0, 0)
            want = round((k + 1) * 4000)
            imu = off.wait("HIGHRES_IMU", lambda m, w=want: m.time_usec == w, timeout=3)
            assert imu is not None, f"no frame for t = {want} us"
            t_us = imu.time_usec
        # a duplicate (stale) frame does not advance the simulation
        off.mav.hil_actuator_controls_send(1000, [NAN] * 16, 0, 0)
        imu = off.wait("HIGHRES_IMU", timeout=2)
        assert imu.time_usec == t_us
        # paused: heartbeats still come on the wall clock, telemetry does not move on
        n_seen = len(gcs.seen)
        paused = gcs.collect(1.3)
        assert paused["HEARTBEAT"]
        assert all(m.time_boot_ms <= t_us // 1000 for _, m in paused["ATTITUDE"])
        gcs.seen = gcs.seen[:n_seen] + [x for x in gcs.seen[n_seen:] if x[1].get_type() != "HEARTBEAT"]
        gcs.close()
        off.close()
    assert srv.core.steps == frames
    assert srv.stats.counters["lockstep_stale"] == 1
    # the reference: the same model and start, the same command before the same step
    ref_model = copy.copy(model)
    ref_model.env = srv.model.env
    core = FlightCore(ref_model, srv.trim0, altitude=srv.altitude0, rate_hz=250.0)
    lo, hi = core.lo[0], core.hi[0]
    truth = {0: (core.record(), core.act.copy(), core.cmd.copy())}
    for k in range(frames):
        if k == k_cmd:
            core.set_command("iota", lo + (n_cmd + 1) * 0.5 * (hi - lo))
        core.step()
        truth[core.steps] = (core.record(), core.act.copy(), core.cmd.copy())
    msgs = [m for _, m in gcs.seen]
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    hud = [m for m in msgs if m.get_type() == "VFR_HUD"]
    aos = [m for m in msgs if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    assert len(att) >= frames // 5 - 2 and len(aos) >= frames // 25 - 2 and len(hud) >= frames // 25 - 2
    f32 = np.float32
    for m in att:
        r = truth[round(m.time_boot_ms / 4)][0]
        assert m.pitch == float(f32(r["theta"])) and m.pitchspeed == float(f32(r["q"]))
    for m in aos:
        _, act, cmd = truth[round(m.time_usec / 4000)]
        assert m.actuator[:6] == [float(f32(v)) for v in act] and m.actuator[6:12] == [float(f32(v)) for v in cmd]
    # VFR_HUD has no time field: it goes out in the same pass as that step's ACTUATOR_OUTPUT_STATUS
    for i, m in enumerate(msgs):
        if m.get_type() == "VFR_HUD":
            nxt = next(x for x in msgs[i:] if x.get_type() == "ACTUATOR_OUTPUT_STATUS")
            r = truth[round(nxt.time_usec / 4000)][0]
            assert m.airspeed == float(f32(r["V"])) and m.climb == pytest.approx(
                r["u"] * math.sin(r["theta"]) - r["w"] * math.cos(r["theta"]), abs=1e-5)
    # and the morph did something: iota moved at its rate limit and the aircraft pitched
    assert truth[frames][1][0] < truth[k_cmd][1][0] - math.radians(3)
    assert abs(truth[frames][0]["theta"] - truth[k_cmd][0]["theta"]) > math.radians(0.5)


def test_ground_station_leaves_and_comes_back(model, monkeypatch):
    import perchlink.sitl.adapter as adapter_mod
    import perchlink.sitl.links as links_mod

    monkeypatch.setattr(links_mod, "PEER_TIMEOUT_S", 0.4)  # Link.expire_peers reads it there
    monkeypatch.setattr(adapter_mod, "PEER_TIMEOUT_S", 0.4)  # and the adapter's "peer lost" event names it
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=2.0)
    port = srv.addresses["gcs"][1]
    with srv.background():
        a = Client(port)
        a.hello()
        assert a.wait("ATTITUDE") is not None
        a_addr = a.conn.port.getsockname()
        a.close()  # gone without a word
        t_gone = srv.core.t
        time.sleep(0.8)
        b = Client(port, compid=191)  # another GCS, another port
        b.hello()
        att = b.wait("ATTITUDE")
        assert att is not None and att.time_boot_ms / 1000 > t_gone + 1.0  # the physics went on meanwhile
        ack, _ = b.command(M.MAV_CMD_DO_SET_SERVO, 3, 1800)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_component == 191
        time.sleep(1.2)  # the silent peer is forgotten at the next second tick
        peers = list(srv.adapter.links[0].peers)
        assert len(peers) == 1 and peers[0][1] != a_addr[1]
        b.close()
    texts = [text for _, kind, text in srv.adapter.log if kind == "link"]
    assert any("connected" in t for t in texts) and any("lost" in t for t in texts)


def test_noise_and_log_keep_truth_and_measurements_apart(model, tmp_path):
    from perchlink.recording import read_log

    log = tmp_path / "noisy.mcap"
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=4.0, noise=True, seed=11, log=log)
    stats = srv.run(wall_timeout=0.6)
    lg = read_log(log)
    state, sens = lg.arrays("/sim/state"), lg.arrays("/sim/sensors")
    assert len(state["t"]) == len(sens["t"]) == stats.steps + 1
    err = sens["gyro_y"] - state["q"]
    assert 0.5 * math.radians(0.3) < np.std(err) < 2 * math.radians(0.3)  # typical gyro noise
    assert np.max(np.abs(state["q"])) < 1e-6  # the truth: trimmed flight, no noise
    assert lg.metadata["sitl"]["lockstep"] == "False" and "noise" in lg.metadata["sitl"]
    assert lg.summary is not None  # closed cleanly


# ------------------------------------------------------------------ signing


def test_signing_drops_unsigned_and_wrong_packets(model, tmp_path):
    keyfile = tmp_path / "key.txt"
    keyfile.write_text("perch-secret\n")
    key = load_signing_key(keyfile)
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=2.0, signing_key=key)
    port = srv.addresses["gcs"][1]
    with srv.background():
        plain = Client(port)
        plain.hello()
        ack, _ = plain.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.0, NAN, NAN, NAN, NAN, NAN, 0, timeout=1.0)
        assert ack is None  # dropped, no reply at all
        wrong = Client(port, key=hashlib.sha256(b"guess").digest())
        wrong.hello()
        ack, _ = wrong.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.0, NAN, NAN, NAN, NAN, NAN, 0, timeout=1.0)
        assert ack is None
        assert srv.adapter.counters["unsigned"] >= 2 and srv.adapter.counters["bad_signature"] >= 2
        good = Client(port, key=key)
        sent = []
        good.conn.mav.set_send_callback(lambda m: sent.append(bytes(m.get_msgbuf())))
        good.hello()
        ack, _ = good.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.0, NAN, NAN, NAN, NAN, NAN, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert ack._signed  # the vehicle signs what it sends
        # a replay of the accepted command is rejected
        replays = srv.adapter.counters["replay"]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(sent[-1], ("127.0.0.1", port))
        s.close()
        time.sleep(0.3)
        assert srv.adapter.counters["replay"] == replays + 1
        st = good.wait("SYS_STATUS", lambda m: m.errors_count3 >= 5, timeout=3)  # signing drops
        assert st is not None
        for c in (plain, wrong, good):
            c.close()
    assert srv.stats.counters["commands_accepted"] == 1


# ------------------------------------------------------------------ CLI, hostile traffic, clean exit


def _hostile_packets(n: int, seed: int = 3) -> list[bytes]:
    rng = random.Random(seed)
    mav = M.MAVLink(None, 77, 1)
    good_cmd = [M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_SERVO, 0, 9, 1500 + k % 400, 0, 0, 0, 0, 0)
                .pack(mav) for k in range(64)]
    out = []
    for k in range(n):
        kind = k % 6
        if kind == 0:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
        elif kind == 1:
            f = rng.choice(good_cmd)
            out.append(f[:rng.randint(1, len(f) - 1)])  # truncated
        elif kind == 2:
            f = bytearray(rng.choice(good_cmd))
            f[-1] ^= 0x5A  # bad CRC
            out.append(bytes(f))
        elif kind == 3:  # an unknown message id with a plausible header
            body = bytes(rng.getrandbits(8) for _ in range(20))
            out.append(bytes([0xFD, 20, 0, 0, k % 256, 77, 1, 0x39, 0x30, 0x00]) + body + b"\x00\x00")
        elif kind == 4:
            out.append(b"\xfd\xff\x00" + bytes(rng.getrandbits(8) for _ in range(40)))  # claims 255 bytes
        else:
            out.append(rng.choice(good_cmd))  # the flood of valid commands
    return out


def test_cli_survives_hostile_flood_and_exits_cleanly(tmp_path):
    port = free_udp_port()
    log = tmp_path / "run.mcap"
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "perchlink", "sitl", "--out", f"udpin:127.0.0.1:{port}",
                             "--log", str(log), "--duration", "60"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=str(tmp_path))
    try:
        line = proc.stdout.readline()
        assert "ready" in line and f"udpin:127.0.0.1:{port}" in line, line + proc.stderr.read()
        c = Client(port)
        c.hello()
        assert c.wait("HEARTBEAT", timeout=5) is not None
        c.collect(0.5)
        st0 = c.wait("SYS_STATUS", timeout=2)
        # The same 2 s without the flood first: what this machine's load leaves of real time is the
        # yardstick (a starved core slows the SITL with or without the flood; only the flood's own cost is
        # this test's business).
        calm = [(w, m.time_boot_ms / 1000.0) for w, m in c.collect(2.0)["ATTITUDE"]]
        packets = _hostile_packets(6000)
        fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fuzz.setblocking(False)
        att = []
        t_start = time.monotonic()
        k = 0
        while k < len(packets):  # ~3000 packets per second for 2 s, while the client flies
            for p in packets[k:k + 30]:
                try:
                    fuzz.sendto(p, ("127.0.0.1", port))
                except BlockingIOError:
                    pass
            k += 30
            if k % 300 == 0:
                c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            end = t_start + k / 3000.0
            while time.monotonic() < end:
                m = c.recv(max(end - time.monotonic(), 0.001))
                if m is not None and m.get_type() == "ATTITUDE":
                    att.append((time.monotonic(), m.time_boot_ms / 1000.0))
        fuzz.close()
        wall = time.monotonic() - t_start
        # physics and telemetry went on through the flood as they did before it: the ATTITUDE rate (50 Hz
        # nominal) and the simulated seconds per wall second within 15 % / 10 % of the calm ones, at most
        # 0.25 s between two messages more than the calm stretch's longest gap
        def pace(samples):
            (w0, s0), (w1, s1) = samples[0], samples[-1]
            return len(samples) / (w1 - w0), (s1 - s0) / (w1 - w0), float(np.diff([w for w, _ in samples]).max())

        (r_calm, x_calm, g_calm), (r_att, x_att, g_att) = pace(calm), pace(att)
        assert r_calm > 0.5 * 50 and x_calm > 0.5, ("the SITL ran far from real time before any flood", r_calm, x_calm)
        assert r_att >= 0.85 * r_calm, (r_att, r_calm, len(att), wall)
        assert x_att == pytest.approx(x_calm, rel=0.1), (x_att, x_calm)
        assert g_att < g_calm + 0.25, (g_att, g_calm)
        # still responsive, and the counters say what happened
        time.sleep(0.3)
        c.collect(0.2)
        ack, _ = c.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.0, NAN, NAN, NAN, NAN, NAN, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        st = c.wait("SYS_STATUS", timeout=2)
        assert st.errors_comm > st0.errors_comm + 1000 and st.errors_count1 > st0.errors_count1 + 1000
        assert st.errors_count2 > st0.errors_count2 + 100  # unknown ids
        c.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
    assert proc.returncode == 0, err
    assert "stopped" in out and "bad CRC" in out
    from perchlink.recording import read_log

    lg = read_log(log)
    assert not lg.truncated
    topics = lg.topics
    assert topics["/sim/state"] > 250 * 2 and topics.get("/sim/command", 0) >= 1
    assert any(t.startswith("/mavlink/1/1/ATTITUDE") for t in topics)
    assert any(t.startswith("/mavlink/255/190/COMMAND_LONG") for t in topics)
    kinds = [e["kind"] for e in lg.events]
    assert "counters" in kinds and kinds[-1] == "phase"
    last_counters = [e for e in lg.events if e["kind"] == "counters"][-1]
    assert last_counters["bad_crc"] >= 900 and last_counters["unknown_id"] >= 900

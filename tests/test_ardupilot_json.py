"""ArduPilot's JSON SITL backend without ArduPilot: a fake ArduPilot peer written from the protocol
(libraries/SITL/SIM_JSON.cpp: ``<HHI16H`` servo packets, magic 18458, or ``<HHI32H`` with magic 29569;
replies "\\n" + JSON + "\\n" read by strstr + sscanf), real UDP sockets on 127.0.0.1."""

from __future__ import annotations

import math
import re
import socket
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from perchlink.dynamics.trim import trim
from perchlink.errors import InputError
from perchlink.sitl import ardupilot as ap
from perchlink.sitl.ardupilot import JsonBackend, pack_packet

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665
MAP = ROOT / "sim" / "ardupilot" / "ares_c_servos.toml"

# ArduPilot's key table (section, key, kind), in its order: the parser finds the section with strstr,
# then the key after it, then skips the key and two characters ('":') and reads the value there.
KEYTABLE = [("", "timestamp", "f"), ("imu", "gyro", "v"), ("imu", "accel_body", "v"), ("", "position", "v"),
            ("", "attitude", "v"), ("", "velocity", "v"), ("", "airspeed", "f")]
_FLOAT = r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def arducopter_style_parse(text: str) -> dict:
    """What ArduPilot's parse_sensors would read (strstr, then atof or sscanf("[%f, %f, %f]")); a
    value it could not read raises. Written from the C code's behaviour, independent of json."""
    out = {}
    for section, key, kind in KEYTABLE:
        p = text.find(section)
        assert p >= 0, f"no section {section!r}"
        p += len(section) + 1
        q = text.find(key, p)
        assert q >= 0, f"no key {section}/{key}"
        # the first occurrence after the section must be the key itself, quoted and followed by ':'
        assert text[q - 1] == '"' and text[q + len(key):q + len(key) + 2] == '":', f"{key}: a prefix match at {q}"
        p = q + len(key) + 2
        if kind == "f":
            m = re.match(_FLOAT, text[p:])
            assert m, f"{key}: atof reads nothing at {text[p:p + 20]!r}"
            out[key] = float(m.group())
        else:
            # sscanf: '[' literal right here (no whitespace skipped before a literal), each %f skips
            # leading blanks, ',' literal right after the number, ' ' in the format matches any blanks
            m = re.match(r"\[(" + _FLOAT + r"),(" + _FLOAT + r"),(" + _FLOAT + r")", text[p:])
            assert m, f"{key}: sscanf('[%f, %f, %f]') fails at {text[p:p + 30]!r}"
            out[key] = [float(m.group(i)) for i in (1, 2, 3)]
    return out


class Peer:
    """A fake ArduPilot: sends servo packets from its own socket and waits for the replies."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.addr = ("127.0.0.1", port)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def recv(self, timeout: float = 2.0) -> bytes | None:
        self.sock.settimeout(timeout)
        try:
            return self.sock.recvfrom(65536)[0]
        except TimeoutError:
            return None

    def frame(self, rate: int, count: int, pwm, channels: int = 16) -> dict:
        self.send(pack_packet(rate, count, pwm, channels))
        data = self.recv()
        assert data is not None, f"no reply to frame {count}"
        return ap.decode_reply(data)

    def close(self) -> None:
        self.sock.close()


def trim_pwm(backend) -> list[int]:
    """PWM values that hold the start trim through the backend's servo map (16 channels)."""
    pwm = [0] * 16
    tp = backend.trim0
    for c in backend.servo_map.channels:
        v = tp.config.get(c.actuator, backend.model.aircraft.actuators[c.actuator].default)
        pwm[c.channel - 1] = c.pwm(v)
    return pwm


@pytest.fixture()
def backend(model, tmp_path):
    be = JsonBackend(model, port=0, servo_map=MAP, log=tmp_path / "json.mcap")
    with be.background(wall_timeout=120):
        peer = Peer(be.address[1])
        yield be, peer
        peer.close()


def test_packet_parsing_and_reply_format():
    rate, count, pwm = ap.parse_packet(pack_packet(400, 7, [1100, 1200]))
    assert (rate, count, pwm[:3], len(pwm)) == (400, 7, (1100, 1200, 0), 16)
    rate, count, pwm = ap.parse_packet(pack_packet(1200, 2**32 - 1, list(range(1000, 1032)), 32))
    assert (rate, count, len(pwm), pwm[31]) == (1200, 2**32 - 1, 32, 1031)
    for bad, why in ((b"", "short"), (b"\x00" * 40, "wrong magic"), (pack_packet(400, 1, [])[:-1], "bytes"),
                     (pack_packet(400, 1, []) + b"\x00", "bytes"), (struct.pack("<HHI16H", 18458, 0, 1, *[0] * 16),
                                                                    "frame rate")):
        with pytest.raises(ap.BadPacket, match=why):
            ap.parse_packet(bad)
    r = ap.encode_reply(1.5, (0, 0.1, 0), (0.0, 0.0, -9.81), (1, 2, -100), (25, 0, 0.5), (0, 0.05, 0), 24.0)
    assert r.startswith(b"\n{") and r.endswith(b"}\n") and b" " not in r and r.count(b"\n") == 2
    assert arducopter_style_parse(r.decode()) == {
        "timestamp": 1.5, "gyro": [0, 0.1, 0], "accel_body": [0, 0, -9.81], "position": [1, 2, -100],
        "attitude": [0, 0.05, 0], "velocity": [25, 0, 0.5], "airspeed": 24.0}
    # tiny numbers come out in exponent form: atof and %f both read it
    r = ap.encode_reply(1e-7, (1e-12, -3e-9, 0), (0, 0, -9.81), (0, 0, 0), (0, 0, 0), (0, 0, 0), 1.0)
    assert arducopter_style_parse(r.decode())["gyro"] == [1e-12, -3e-9, 0]


def test_lockstep_one_reply_per_frame_and_the_clock(backend):
    be, peer = backend
    pwm = trim_pwm(be)
    t = [peer.frame(400, k, pwm)["timestamp"] for k in range(200)]
    assert peer.recv(0.2) is None  # exactly one reply per frame
    assert t[0] == 0.0
    steps = [b - a for a, b in zip(t, t[1:])]
    assert max(abs(s - 1 / 400) for s in steps) < 1e-12
    assert be.stats.frames == 200 and be.stats.duplicates == 0
    # the frame rate sets the step: at 100 Hz, 2 physics steps of 5 ms per frame (MIN_PHYSICS_HZ 200)
    t2 = [peer.frame(100, k, pwm)["timestamp"] for k in range(200, 210)]
    assert all(abs((b - a) - 0.01) < 1e-12 for a, b in zip(t2, t2[1:]))
    assert be._steps_per_frame == 2 and abs(be.core.dt - 0.005) < 1e-15


def test_duplicates_answered_without_stepping(backend):
    be, peer = backend
    pwm = trim_pwm(be)
    for k in range(50):
        peer.frame(400, k, pwm)
    peer.send(pack_packet(400, 49, pwm))
    first = peer.recv()
    peer.send(pack_packet(400, 49, pwm))
    again = peer.recv()
    last = ap.decode_reply(first)
    assert first == again and be.stats.duplicates == 2
    assert abs(last["timestamp"] - 49 / 400) < 1e-12
    assert abs(peer.frame(400, 50, pwm)["timestamp"] - 50 / 400) < 1e-12


def test_restart_goes_back_to_the_start_trim(backend, tmp_path):
    be, peer = backend
    pwm = trim_pwm(be)
    pwm_up = list(pwm)
    pwm_up[2] = 1700  # throttle up: live, released after LIVE_FRAMES frames, the model accelerates
    for k in range(400):
        r = peer.frame(400, k, pwm_up)
    assert not be.held and r["position"][0] > 0.9 * be.trim0.V  # 1 s flown at trim speed or faster
    assert r["velocity"][0] > be.trim0.V + 0.05
    r0 = peer.frame(400, 0, pwm)  # ArduPilot restarted: its frame count starts again
    assert be.stats.restarts == 1 and be.held
    assert r0["timestamp"] == 0.0 and r0["position"] == [0.0, 0.0, -be.altitude0]
    assert abs(r0["velocity"][0] - be.trim0.V) < 1e-7  # 9 significant digits on the wire
    r1 = peer.frame(400, 1, pwm)
    assert abs(r1["timestamp"] - 1 / 400) < 1e-12


def test_bad_packets_are_counted_and_ignored(backend):
    be, peer = backend
    pwm = trim_pwm(be)
    for k in range(20):
        good = peer.frame(400, k, pwm)
    bad = [b"", b"x", b"\xff" * 40, struct.pack("<HHI16H", 12345, 400, 20, *pwm),
           pack_packet(400, 20, pwm)[:39], pack_packet(400, 20, pwm) + b"\x00",
           struct.pack("<HHI16H", ap.MAGIC_16, 0, 20, *pwm), b"GET / HTTP/1.0\r\n\r\n",
           struct.pack("<HHI32H", ap.MAGIC_16, 400, 20, *([1500] * 32)), bytes(range(256)) * 4]
    for b in bad:
        peer.send(b)
    assert peer.recv(0.3) is None  # no reply to any of them
    after = peer.frame(400, 20, pwm)
    assert abs(after["timestamp"] - good["timestamp"] - 1 / 400) < 1e-12  # state and clock kept
    assert abs(after["position"][0] - good["position"][0] - be.trim0.V / 400) < 1e-5  # one step on
    assert be.stats.bad_packets == len(bad) - 1 or be.stats.bad_packets == len(bad)  # b"" may not arrive
    assert sum(be.stats.bad_reasons.values()) == be.stats.bad_packets
    assert {"wrong magic", "wrong length", "frame rate"} <= set(be.stats.bad_reasons)


def test_32_channels_and_the_servo_map(model, tmp_path):
    f = tmp_path / "map.toml"
    f.write_text('[[ardupilot.servo]]\nchannel = 20\nactuator = "throttle"\n'
                 '[[ardupilot.servo]]\nchannel = 2\nactuator = "delta_e"\n')
    be = JsonBackend(model, port=0, servo_map=f, start_free=True)
    with be.background(wall_timeout=60):
        peer = Peer(be.address[1])
        pwm = [1500] * 32
        pwm[19] = 1800
        peer.frame(400, 0, pwm, channels=32)
        peer.frame(400, 1, pwm, channels=32)
        k = be.core.index
        assert abs(be.core.cmd[k["throttle"]] - 0.8) < 1e-12 and abs(be.core.cmd[k["delta_e"]]) < 1e-12
        # a 16-channel packet does not reach channel 20: the throttle command stays where it was
        peer.frame(400, 2, [1500] * 16)
        assert abs(be.core.cmd[k["throttle"]] - 0.8) < 1e-12
        peer.close()
    assert be.stats.frames == 3 and be.stats.bad_packets == 0


def test_servo_map_values_and_errors(model, tmp_path):
    ac = model.aircraft
    m = ap.load_servo_map(MAP, ac)
    e2, e4 = m.for_actuator("delta_e")
    # ArduPilot's positive pitch output (PWM above trim) is nose up: trailing edge up, delta_e < 0
    assert e2.value(2000) == pytest.approx(-math.radians(20)) and e2.value(1000) == pytest.approx(math.radians(20))
    assert e2.value(1500) == 0.0 and e2.value(900) == e2.value(1000)
    assert m.throttle.value(1450) == pytest.approx(0.45)
    iota = m.for_actuator("iota")[0]
    assert iota.value(2000) == pytest.approx(0.0) and iota.value(1000) == pytest.approx(math.radians(-15))
    assert iota.value(iota.pwm(math.radians(-5))) == pytest.approx(math.radians(-5), abs=math.radians(0.02))
    # V-tail: the two ruddervators' mean is the elevator (their difference, rudder, is not modelled)
    pwm = [0] * 16
    pwm[1], pwm[3], pwm[2] = 1600, 1400, 1000
    cmd = m.commands(pwm)
    assert cmd["delta_e"] == pytest.approx(0.0, abs=1e-12) and cmd["throttle"] == 0.0
    assert "iota" not in cmd  # PWM 0: not output, the actuator stays where it is
    d = ap.default_servo_map(ac)
    assert [c.channel for c in d.for_actuator("delta_e")] == [2] and d.throttle.channel == 3
    # resolution: the shipped ARES-C gets its shipped map; an aircraft file's own [ardupilot] table wins
    assert Path(ap.resolve_servo_map(ac).source) == MAP
    from perchlink.geometry.aircraft import load_aircraft

    own = tmp_path / "own.toml"
    own.write_text(Path(ac.source).read_text().replace('airfoil_dirs = ["../airfoils"]',
                                                        f'airfoil_dirs = ["{ROOT / "sim" / "airfoils"}"]')
                   + '\n[[ardupilot.servo]]\nchannel = 5\nactuator = "delta_e"\n')
    m_own = ap.resolve_servo_map(load_aircraft(own))
    assert [c.channel for c in m_own.channels] == [5] and m_own.source == str(own)
    for text, field in (('[[ardupilot.servo]]\nchannel = 2\nactuator = "rudder"\n', "actuator"),
                        ('[[ardupilot.servo]]\nchannel = 40\nactuator = "delta_e"\n', "channel"),
                        ('[[ardupilot.servo]]\nchannel = 2\nactuator = "delta_e"\npwm_min = 2000\n', "servo[0]"),
                        ('[[ardupilot.servo]]\nchannel = 2\nactuator = "delta_e"\nat_min = 3\n', "at_min"),
                        ('[[ardupilot.servo]]\nchannel = 2\nactuator = "delta_e"\ngain = 3\n', "gain"),
                        ('[ardupilot]\nx = 1\n', "ardupilot.servo")):
        f = tmp_path / "bad.toml"
        f.write_text(text)
        with pytest.raises(InputError, match=re.escape(field)):
            ap.load_servo_map(f, ac)
    f.write_text('[[ardupilot.servo]]\nchannel = 2\nactuator = "delta_e"\n[[ardupilot.servo]]\nchannel = 2\n'
                 'actuator = "throttle"\n')
    with pytest.raises(InputError, match="channel 2 given twice"):
        ap.load_servo_map(f, ac)
    with pytest.raises(InputError, match="not found"):
        ap.load_servo_map(tmp_path / "missing.toml", ac)


def test_physics_at_trim_and_the_signs(model):
    """Specific force at a trim is -g in body axes (g sin theta, 0, -g cos theta); the trim's own PWM
    keeps it there; elevator PWM above trim pitches the nose up."""
    tp = trim(model, math.radians(4.0), {})
    be = JsonBackend(model, port=0, servo_map=MAP, start=(tp, 150.0), start_free=True)
    with be.background(wall_timeout=120):
        peer = Peer(be.address[1])
        pwm = trim_pwm(be)
        r = peer.frame(400, 0, pwm)
        th = tp.theta
        f = r["imu"]["accel_body"]
        assert r["attitude"] == [0.0, pytest.approx(th, abs=1e-9), 0.0]
        assert r["imu"]["gyro"] == [0.0, pytest.approx(0, abs=1e-9), 0.0]
        assert f[0] == pytest.approx(G * math.sin(th), abs=0.005) and f[1] == 0.0
        assert f[2] == pytest.approx(-G * math.cos(th), abs=0.005)
        assert r["velocity"][0] == pytest.approx(tp.V * math.cos(th - tp.alpha), rel=1e-8)
        assert r["airspeed"] == pytest.approx(tp.V, rel=1e-6)  # sea-level constant density: EAS = TAS
        assert r["position"][2] == -150.0
        for k in range(1, 801):  # 2 s on the trim's PWM (quantized to 1 us): still near the trim
            r = peer.frame(400, k, pwm)
        assert abs(r["position"][2] + 150.0) < 0.5 and abs(r["airspeed"] - tp.V) < 0.1
        assert abs(r["imu"]["gyro"][1]) < math.radians(0.5)
        up = list(pwm)
        up[1] = up[3] = pwm[1] + 100  # ruddervators trailing edge up by 4 deg
        for k in range(801, 841):
            r = peer.frame(400, k, up)
        assert r["imu"]["gyro"][1] > math.radians(2), "PWM above trim must pitch the nose up"
        peer.close()


def test_air_start_hold_and_release(backend, tmp_path):
    be, peer = backend
    pwm = trim_pwm(be)
    disarmed = list(pwm)
    disarmed[2] = 1000  # throttle at its minimum: ArduPlane disarmed
    disarmed[1] = disarmed[3] = 1100  # wild elevator while disarmed: ignored during the hold
    for k in range(100):
        r = peer.frame(400, k, disarmed)
    assert be.held and r["attitude"][1] == be.trim0.theta and r["position"][2] == -be.altitude0
    assert r["position"][0] == pytest.approx(be.trim0.V * 99 / 400, rel=1e-9)  # moving on at the trim
    for k in range(100, 100 + ap.LIVE_FRAMES - 1):
        peer.frame(400, k, pwm)
    assert be.held
    peer.frame(400, 100 + ap.LIVE_FRAMES - 1, pwm)
    # released on the LIVE_FRAMES-th live frame, which is already flown free (it starts at the previous
    # frame's time)
    assert not be.held and be.stats.released_at == pytest.approx((98 + ap.LIVE_FRAMES) / 400)


def test_recording(model, tmp_path):
    from perchlink.recording.reader import read_log

    path = tmp_path / "rec.mcap"
    be = JsonBackend(model, port=0, servo_map=MAP, log=path)
    with be.background(wall_timeout=60):
        peer = Peer(be.address[1])
        pwm = trim_pwm(be)
        for k in range(300):
            peer.frame(400, k, pwm)
        peer.frame(400, 0, pwm)
        peer.send(b"junk")
        peer.frame(400, 1, pwm)
        peer.close()
    log = read_log(path)
    topics = log.topics
    assert topics["/sim/state"] == pytest.approx(302 / round(400 / ap.LOG_RATE_HZ), abs=2)  # every k-th frame
    cmds = [p for _, _, p in log.iter_messages("/sim/command")]
    assert cmds and all(p["source"] == "ardupilot" for p in cmds)
    assert cmds[0]["delta_e"] == pytest.approx(be.servo_map.for_actuator("delta_e")[0].value(pwm[1]))
    kinds = [e["kind"] for e in log.events]
    assert "restart" in kinds and "bad_packet" in kinds and "rate" in kinds
    assert any("released" in e["text"] for e in log.events)
    assert "roll and yaw are held" in log.metadata["sitl"]["held"]


def test_timing_bounded(backend):
    """2,000 round trips finish in bounded wall time; the physics' own share is reported."""
    be, peer = backend
    pwm = trim_pwm(be)
    wall = []
    for k in range(2000):
        t0 = time.perf_counter()
        peer.frame(400, k, pwm)
        wall.append(time.perf_counter() - t0)
    med = statistics.median(wall)
    print(f"round trip median {med * 1e6:.0f} us, physics {be.stats.time_per_frame_us:.0f} us per frame")
    assert sum(wall) < 40.0 and med < 0.01  # generous: a loaded 2-core machine


def test_parm_file_agrees_with_the_trim(model):
    parm = ap.read_parm(ROOT / "sim" / "ardupilot" / "ares_c.parm")
    from perchlink.sitl.server import initial_point

    tp, alt, _ = initial_point(model)
    assert parm["AIRSPEED_CRUISE"] == pytest.approx(ap.eas(model, tp.V, alt), abs=0.006)
    assert parm["TRIM_THROTTLE"] == round(100 * tp.throttle)
    slow = trim(model, math.radians(ap.MIN_SPEED_ALPHA_DEG), dict(tp.config))
    assert slow.V <= parm["AIRSPEED_MIN"] < tp.V and tp.V < parm["AIRSPEED_MAX"]
    # the fastest level trim within throttle 0.8, found independently of the writer's search: 0.1-deg steps down
    fast = next(p for p in (trim(model, tp.alpha - math.radians(0.1 * k), dict(tp.config)) for k in range(1, 80))
                if not (p.trimmable and p.throttle <= 0.8))
    fast = trim(model, fast.alpha + math.radians(0.1), dict(tp.config))
    assert fast.trimmable and fast.throttle <= 0.8 and parm["AIRSPEED_MAX"] <= fast.V + 1
    m = ap.load_servo_map(MAP, model.aircraft)
    for c in m.channels:
        n = c.channel
        assert (parm[f"SERVO{n}_MIN"], parm[f"SERVO{n}_MAX"], parm[f"SERVO{n}_FUNCTION"]) == \
            (c.pwm_min, c.pwm_max, c.function)
        if c.function == 0:  # a pass-through channel idles at the actuator's start position
            assert c.value(parm[f"SERVO{n}_TRIM"]) == pytest.approx(tp.config[c.actuator], abs=math.radians(0.05))
        elif c.actuator == "delta_e":  # neutral: log readers take SERVOn_TRIM as the undeflected surface
            assert c.value(parm[f"SERVO{n}_TRIM"]) == 0.0
    for k, v in ap.SITL_PARAMS.items():
        assert parm[k] == v
    # regenerating the file gives the same parameters
    fresh = ap.format_parm(ap.arduplane_params(model, tp, alt, m), "x")
    assert {k: float(v) for k, v, _ in ap.arduplane_params(model, tp, alt, m)} == parm
    assert fresh


def test_cli_print_commands_and_misuse(tmp_path):
    env_cmd = [sys.executable, "-m", "perchlink", "sitl", "--ardupilot", "127.0.0.1:9012", "--servo-map", str(MAP),
               "--print-commands"]
    out = subprocess.run(env_cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if not ln.startswith("#")]
    assert lines[0].startswith("perchlink sitl --ardupilot 127.0.0.1:9012")
    assert "--model JSON:127.0.0.1" in lines[1] and "-I1" in lines[1] and "ares_c.parm" in lines[1]
    bad = subprocess.run([sys.executable, "-m", "perchlink", "sitl", "--ardupilot", "--lockstep"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--lockstep is not used with --ardupilot" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "perchlink", "sitl", "--ardupilot", "host:port"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "HOST:PORT" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "perchlink", "sitl", "--start-free"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "needs --ardupilot" in bad.stderr


def test_perchlinks_own_telemetry_beside_ardupilot(model):
    """``mavlink=``: perchlink's telemetry of the physics goes to a ground station as MAVLink system 2
    (ArduPlane is 1): ATTITUDE and GLOBAL_POSITION_INT carry the state the JSON replies carry at the same
    instant; it only observes: a DO_SET_SERVO to it is denied with the reason and moves nothing."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.0)
    parser = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    parser.robust_parsing = True
    got: list = []

    def drain():
        while True:
            try:
                data, addr = gcs.recvfrom(65536)
            except (BlockingIOError, TimeoutError):
                return
            got.extend(m for m in parser.parse_buffer(data) or [] if not isinstance(m, mav2.MAVLink_bad_data))

    be = JsonBackend(model, port=0, servo_map=MAP, mavlink=f"udpout:127.0.0.1:{gcs.getsockname()[1]}")
    replies = {}
    try:
        with be.background(wall_timeout=120):
            peer = Peer(be.address[1])
            pwm = trim_pwm(be)
            pwm[2] = 1700  # throttle live: released, the model accelerates and climbs
            for k in range(800):
                r = peer.frame(400, k, pwm)
                replies[round(r["timestamp"] * 1000)] = r
                drain()
            link = be.mavlink.links[0]
            cmd = parser.command_long_encode(2, 1, mav2.MAV_CMD_DO_SET_SERVO, 0, 9, 1000, 0, 0, 0, 0, 0)
            gcs.sendto(cmd.pack(parser), link.local)
            rc = parser.rc_channels_override_encode(2, 1, *([1900] * 8))
            gcs.sendto(rc.pack(parser), link.local)
            iota_before = be.core.cmd[be.core.index["iota"]]
            deadline = time.monotonic() + 10
            k = 800
            while time.monotonic() < deadline and not any(m.get_type() == "COMMAND_ACK" for m in got):
                peer.frame(400, k, pwm)  # the adapter reads its sockets between frames
                k += 1
                drain()
            deadline = time.monotonic() + 10  # the STATUSTEXT of the refused override (sockets read every 20 ms)
            while time.monotonic() < deadline and not any(
                    m.get_type() == "STATUSTEXT" and "RC_CHANNELS_OVERRIDE" in m.text for m in got):
                peer.frame(400, k, pwm)
                k += 1
                drain()
            peer.close()
    finally:
        gcs.close()
    types = {m.get_type() for m in got}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= types, types
    assert {m.get_srcSystem() for m in got} == {2}
    att = [m for m in got if m.get_type() == "ATTITUDE" and m.time_boot_ms in replies and m.time_boot_ms > 100]
    assert len(att) > 10
    for m in att:
        assert m.pitch == pytest.approx(replies[m.time_boot_ms]["attitude"][1], abs=1e-6)
    pos = [m for m in got if m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms in replies]
    assert pos and max(abs(m.relative_alt / 1000 + replies[m.time_boot_ms]["position"][2]) for m in pos) < 0.002
    climb = pos[-1].relative_alt - pos[0].relative_alt
    # throttle 1700 us: it moves off its altitude, and the telemetry shows it. Which way is the aircraft's: the
    # shipped ARES-C's thrust line runs 5 cm above the cg, 2.7 deg nose down, so more thrust pitches it down at
    # first and it sinks ~0.9 m in these 2 s (ares_c_v1.toml, thrust through the cg, climbed)
    assert abs(climb) > 200, climb
    ack = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert ack and ack[0].command == mav2.MAV_CMD_DO_SET_SERVO and ack[0].result == mav2.MAV_RESULT_DENIED
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert any("telemetry only" in t and "RC_CHANNELS_OVERRIDE" in t for t in texts), texts
    assert be.core.cmd[be.core.index["iota"]] == iota_before


def test_ground_contact_under_ardupilot(model, tmp_path):
    """The contact model of the standalone SITL is the JSON backend's too: a dive from 4 m ends as a
    crash event with its impact speed (the state frozen on the ground, not flying through it), in the log."""
    from perchlink.recording.reader import read_log

    tp = trim(model, math.radians(2.0), {})
    be = JsonBackend(model, port=0, servo_map=MAP, start=(tp, 4.0), start_free=True, log=tmp_path / "crash.mcap")
    with be.background(wall_timeout=60):
        peer = Peer(be.address[1])
        pwm = trim_pwm(be)
        for c in be.servo_map.channels:  # full nose-down ruddervator, throttle closed
            if c.actuator == "delta_e":
                pwm[c.channel - 1] = c.pwm(be.model.aircraft.actuators["delta_e"].max)
            elif c.actuator == "throttle":
                pwm[c.channel - 1] = c.pwm_min
        for k in range(1600):
            r = peer.frame(400, k, pwm)
            if be.halted:
                break
        peer.close()
    assert be.halted and "crash" in be.halted.lower(), be.halted
    assert -r["position"][2] > -0.5  # on the ground (within the gear's reach), not below it
    events = [p for _, _, p in read_log(tmp_path / "crash.mcap").iter_messages("/sim/event")]
    crash = [e for e in events if e["kind"] == "crash"]
    assert crash and crash[0]["impact_speed_m_s"] > 5.0, crash


def test_reply_is_the_state_it_reports(model):
    """Each reply, read as ArduPilot reads it, is the state after the frame's steps: the loads of the
    model's public right-hand side (``derivatives``), the mass of the configuration, EAS from the ISA
    density (constant, then varying with altitude); the servo commands follow the PWM as it changes,
    repeats and comes back (the reply path's caches)."""
    import dataclasses

    import numpy as np

    from perchlink.dynamics.environment import isa
    from perchlink.dynamics.model import ACTUATORS

    be = JsonBackend(model, port=0, servo_map=MAP, start_free=True)
    try:
        pwm = trim_pwm(be)
        up = list(pwm)
        up[1] = up[3] = pwm[1] + 60
        seq = [pwm] * 6 + [up] * 5 + [pwm] * 4 + [up] * 3
        for k, p in enumerate(seq + seq):
            if k == len(seq):  # the second half: density varying with altitude
                be.model.env = dataclasses.replace(be.model.env, constant_density=False)
            r = arducopter_style_parse(be.handle(pack_packet(200, k, p)).decode())
            core = be.core
            want = be.servo_map._commands(p) if k else {}  # the first frame only answers (no step)
            for name, v in want.items():
                i = core.index[name]
                assert core.cmd[i] == pytest.approx(min(max(v, core.lo[i]), core.hi[i]), abs=1e-12), (k, name)
            y, act = core.y, core.act
            _, loads = be.model.derivatives(core.t, y, act, np.zeros(len(ACTUATORS)))  # the backend's model
            m = be.model.mass(dict(zip(ACTUATORS, act)))[0]
            u, w, q, th, x, z = y
            env = be.model.env
            rho = isa(env.altitude_m if env.constant_density else env.altitude_m - z)[0]
            exp = {"timestamp": core.t, "gyro": [0, q, 0], "accel_body": [loads.fx / m, 0, loads.fz / m],
                   "position": [x, 0, z], "velocity": [u * math.cos(th) + w * math.sin(th), 0,
                                                       -u * math.sin(th) + w * math.cos(th)],
                   "attitude": [0, th, 0], "airspeed": loads.V * math.sqrt(rho / ap.RHO0)}
            for key, v in exp.items():
                assert r[key] == pytest.approx(v, rel=2e-8, abs=1e-9), (k, key)
    finally:
        be.close()

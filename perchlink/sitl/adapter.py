"""The MAVLink side of the SITL: links, framing, signing, telemetry encoding, commands, parameters.

No physics here: the adapter reads a :class:`~perchlink.simulation.simulator.FlightCore` (its
records and actuator arrays) and writes to it only through ``FlightCore.set_command`` and its
documented limit/rate arrays. The loop that steps the physics is :mod:`perchlink.sitl.server`.

Wire: MAVLink 2, ardupilotmega dialect, system 1 component 1 (what ground stations expect).
Every received datagram is split into frames here (one datagram never leaves a partial frame
behind for the next one), each frame is checked (framing, CRC, signature, replay) and counted; only
then is it decoded by pymavlink. See docs/sitl.md for the mapping of commands and parameters.
"""

from __future__ import annotations

import hashlib
import math
import os
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # before anything imports pymavlink.mavutil

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from .. import __version__  # noqa: E402
from ..dynamics.model import ACTUATORS  # noqa: E402
from ..errors import InputError  # noqa: E402
from .telemetry import (  # noqa: E402
    COMPONENT_ID,
    DEFAULT_HOME,
    DEFAULT_SERVOS,
    N_SERVOS,
    PWM_MAX,
    PWM_MIN,
    SYSTEM_ID,
    TelemetryEncoder,
    clamp_int,
    next_due,
    si_to_pwm,
    truth_measurement,
)

#: Parameter-name prefix of each actuator.
PARAM_PREFIX = {"iota": "IOTA", "theta_b": "THETA_B", "theta_t": "THETA_T", "delta_e": "DELTA_E",
                "delta_a": "DELTA_A", "throttle": "THROTTLE"}

#: Default stream rates (Hz) per link kind. Streams run on simulation time; HEARTBEAT on the wall clock.
GCS_STREAMS = {"ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 10.0, "LOCAL_POSITION_NED": 10.0, "VFR_HUD": 10.0,
               "SERVO_OUTPUT_RAW": 10.0, "ACTUATOR_OUTPUT_STATUS": 10.0, "AOA_SSA": 10.0,
               "SCALED_PRESSURE": 1.0, "SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0, "HIGHRES_IMU": 0.0}
OFFBOARD_STREAMS = {"HIGHRES_IMU": 50.0, "ATTITUDE": 50.0, "LOCAL_POSITION_NED": 10.0, "VFR_HUD": 10.0,
                    "ACTUATOR_OUTPUT_STATUS": 10.0, "AOA_SSA": 10.0, "SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0,
                    "GLOBAL_POSITION_INT": 0.0, "SERVO_OUTPUT_RAW": 0.0, "SCALED_PRESSURE": 0.0}
#: Messages that can be streamed or requested (MAV_CMD_REQUEST_MESSAGE), by id.
STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in GCS_STREAMS}
REQUESTABLE = dict(STREAM_IDS)
REQUESTABLE.update({mavlink.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
                    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
                    mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION"})

#: Limits on the work one poll may do: datagrams read per link, frames queued.
MAX_DATAGRAMS_PER_POLL = 64
MAX_INBOX = 512
#: A peer of a udpin link that sent nothing valid for this long is dropped (the newest one is kept).
PEER_TIMEOUT_S = 10.0
MAX_PEERS = 8
SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from here

# SYS_STATUS sensor bits: gyro, accel, absolute and differential pressure, motor outputs.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
# Health also says "geofence fine": MAVProxy announces "fence breach" when that bit is clear, even
# for a vehicle that reports no fence.
_HEALTH = _SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE

INT16_MAX = 32767
INT32_MAX = 2**31 - 1
FTP_OP_NAK = 129
FTP_ERR_FILE_NOT_FOUND = 10
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_OP_OPEN_RO, FTP_OP_LIST_DIR = 4, 3


# ------------------------------------------------------------------ link specs and keys

def parse_link(spec: str) -> tuple[str, str, int]:
    """``udpout:HOST:PORT`` (send there, accept replies), ``udpin:HOST:PORT`` (bind there, reply to
    whoever sends; ``udp:`` is a synonym, as in MAVProxy) -> (mode, host, port)."""
    parts = str(spec).split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp"):
        raise InputError(f"link '{spec}': expected udpout:HOST:PORT or udpin:HOST:PORT")
    mode = "udpin" if parts[0] == "udp" else parts[0]
    try:
        port = int(parts[2])
    except ValueError:
        raise InputError(f"link '{spec}': port '{parts[2]}' is not a number") from None
    if not (0 <= port <= 65535) or (mode == "udpout" and port == 0):
        raise InputError(f"link '{spec}': port {port} out of range")
    host = parts[1] or "127.0.0.1"
    return mode, host, port


def load_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte MAVLink 2 signing key from a key file.

    The file holds either exactly 64 hexadecimal characters (the key itself) or a passphrase; the
    key of a passphrase is ``sha256(passphrase)``, as MAVProxy's ``signing key PASSPHRASE``.
    Leading and trailing whitespace (the final newline) is ignored.
    """
    try:
        text = open(path, "rb").read()
    except OSError as e:
        raise InputError(f"cannot read the signing key: {e.strerror}", file=path) from None
    s = text.strip()
    if not s:
        raise InputError("the signing key file is empty", file=path)
    if len(s) == 64 and all(c in b"0123456789abcdefABCDEF" for c in s):
        return bytes.fromhex(s.decode())
    return hashlib.sha256(s).digest()


def signing_timestamp_now() -> int:
    """Wall clock in MAVLink signing units (10 us since 2015-01-01)."""
    return int((max(time.time(), SIGNING_EPOCH) - SIGNING_EPOCH) * 1e5)


# ------------------------------------------------------------------ framing

def split_frames(data: bytes) -> tuple[list[bytes], int, int]:
    """Whole MAVLink 1/2 frames in one datagram -> (frames, junk runs skipped, truncated frames).

    Bytes before a start marker are junk; a frame whose declared length runs past the datagram is
    truncated (and ends the scan: what follows is inside it).
    """
    frames: list[bytes] = []
    junk = trunc = 0
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == 0xFD:
            if n - i < 12:
                trunc += 1
                break
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE:
            if n - i < 8:
                trunc += 1
                break
            size = 8 + data[i + 1]
        else:
            junk += 1
            j2, j1 = data.find(b"\xfd", i), data.find(b"\xfe", i)
            cand = [j for j in (j1, j2) if j >= 0]
            i = min(cand) if cand else n
            continue
        if i + size > n:
            trunc += 1
            break
        frames.append(data[i:i + size])
        i += size
    return frames, junk, trunc


# ------------------------------------------------------------------ counters

#: Counter names, in the order of the summary line. SYS_STATUS carries them as documented in
#: docs/sitl.md (errors_comm, errors_count1..4, drop_rate_comm).
COUNTERS = ("rx_datagrams", "rx_bytes", "rx_packets", "tx_packets", "tx_errors", "junk", "truncated", "bad_crc",
            "malformed", "unknown_id", "unsigned", "bad_signature", "replay", "dropped_flood", "kernel_drops",
            "not_for_us", "commands", "commands_accepted", "commands_denied", "commands_unsupported",
            "param_sets", "param_denied", "ftp_naks", "lockstep_frames", "lockstep_stale", "rc_failsafes",
            "manual_control", "missed_deadlines", "lag_resyncs")


@dataclass
class Counters:
    values: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))

    def inc(self, name: str, n: int = 1) -> None:
        self.values[name] += n

    def __getitem__(self, name: str) -> int:
        return self.values[name]

    def snapshot(self) -> dict[str, int]:
        return dict(self.values)

    @property
    def bad_packets(self) -> int:
        v = self.values
        return v["junk"] + v["truncated"] + v["bad_crc"] + v["malformed"] + v["unknown_id"]

    @property
    def signing_drops(self) -> int:
        v = self.values
        return v["unsigned"] + v["bad_signature"] + v["replay"]


# ------------------------------------------------------------------ links

class _Writer:
    """File-like object pymavlink's MAVLink.send() writes packed frames to: sends to the link's peers."""

    def __init__(self, link: Link):
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link.send_raw(buf)


class Link:
    """One UDP endpoint with its own MAVLink channel (sequence numbers, signing link id) and streams.

    ``udpout``: binds an ephemeral port on the same host family and sends to HOST:PORT; replies are
    accepted from anyone. ``udpin``: binds HOST:PORT and sends to the peers that sent it a valid
    (and, with signing, correctly signed) packet recently.
    """

    def __init__(self, name: str, spec: str, kind: str, link_id: int, counters: Counters):
        self.name, self.spec, self.kind, self.link_id = name, spec, kind, link_id
        self.mode, host, port = parse_link(spec)
        self.counters = counters
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        except OSError:
            pass
        self._ovfl = False
        so_rxq_ovfl = getattr(socket, "SO_RXQ_OVFL", 40 if os.name == "posix" else None)
        if so_rxq_ovfl is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, so_rxq_ovfl, 1)
                self._ovfl = True
                self._ovfl_opt = so_rxq_ovfl
            except OSError:
                pass
        self._kernel_drops = 0
        self.peers: dict[tuple[str, int], float] = {}
        self.reply_to: tuple[str, int] | None = None  # set while sending a reply to one peer only
        try:
            if self.mode == "udpin":
                self.sock.bind((host, port))
                self.target = None
            else:
                self.target = (socket.gethostbyname(host), port)
                self.sock.bind(("127.0.0.1" if self.target[0].startswith("127.") else "0.0.0.0", 0))
        except OSError as e:
            self.sock.close()
            raise InputError(f"link '{spec}': cannot bind: {e.strerror}") from None
        self.local = self.sock.getsockname()
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.mav.signing.link_id = link_id
        defaults = OFFBOARD_STREAMS if kind == "offboard" else GCS_STREAMS
        self.default_hz = dict(defaults)
        self.streams: dict[str, list[float]] = {n: [1.0 / hz if hz > 0 else -1.0, 0.0] for n, hz in defaults.items()}
        self.heartbeat_interval = 1.0
        self.next_heartbeat = 0.0  # wall clock (the server's), kept by the server

    # -- addresses
    def describe(self) -> str:
        if self.mode == "udpout":
            return f"{self.spec} (from {self.local[0]}:{self.local[1]})"
        return f"udpin:{self.local[0]}:{self.local[1]}"

    def targets(self) -> list[tuple[str, int]]:
        if self.target is not None:
            return [self.target]
        return list(self.peers)

    def saw_peer(self, addr: tuple[str, int], now: float) -> bool:
        """Note a valid packet from ``addr``; True if it is a new peer."""
        if self.target is not None:
            new = addr not in self.peers
            self.peers[addr] = now
            return new
        new = addr not in self.peers
        self.peers[addr] = now
        if new and len(self.peers) > MAX_PEERS:
            oldest = min(self.peers, key=self.peers.get)
            del self.peers[oldest]
        return new

    def expire_peers(self, now: float) -> list[tuple[str, int]]:
        """Peers silent for PEER_TIMEOUT_S (the most recent one of a udpin link is kept for sending)."""
        if not self.peers:
            return []
        newest = max(self.peers, key=self.peers.get)
        gone = [a for a, t in self.peers.items() if now - t > PEER_TIMEOUT_S]
        lost = []
        for a in gone:
            if self.target is None and a == newest:
                continue
            del self.peers[a]
            lost.append(a)
        return lost

    # -- I/O
    def send_raw(self, buf: bytes) -> None:
        for addr in ([self.reply_to] if self.reply_to is not None else self.targets()):
            try:
                self.sock.sendto(buf, addr)
                self.counters.inc("tx_packets")
            except (BlockingIOError, OSError):
                self.counters.inc("tx_errors")

    def recv_some(self, limit: int) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        sock = self.sock
        for _ in range(limit):
            try:
                if self._ovfl:
                    data, anc, _flags, addr = sock.recvmsg(65535, 64)
                    for level, typ, d in anc:
                        if level == socket.SOL_SOCKET and typ == self._ovfl_opt and len(d) >= 4:
                            total = struct.unpack("=I", d[:4])[0]
                            if total > self._kernel_drops:
                                self.counters.inc("kernel_drops", total - self._kernel_drops)
                                self._kernel_drops = total
                else:
                    data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
                continue
            out.append((data, addr))
        return out

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


# ------------------------------------------------------------------ parameters

@dataclass
class Param:
    name: str
    value: float
    lo: float
    hi: float
    unit: str
    desc: str
    readonly: bool = False
    integer: bool = False
    apply: Callable[[float], str | None] | None = None  # returns a reason to refuse, or None


class ParamStore:
    """Named float parameters (PARAM_VALUE type REAL32), in a fixed order (the param_index)."""

    def __init__(self):
        self._p: dict[str, Param] = {}
        self._order: list[str] = []

    def add(self, p: Param) -> None:
        if len(p.name) > 16:
            raise ValueError(f"parameter name {p.name!r} is longer than 16 characters")
        self._p[p.name] = p
        self._order.append(p.name)

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._p

    def __getitem__(self, name: str) -> Param:
        return self._p[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, i: int) -> Param | None:
        return self._p[self._order[i]] if 0 <= i < len(self._order) else None

    def names(self) -> list[str]:
        return list(self._order)

    def values(self) -> dict[str, float]:
        return {n: self._p[n].value for n in self._order}

    def set(self, name: str, value: float) -> str | None:
        """Set a parameter; returns None on success or the reason it was refused (nothing changed)."""
        p = self._p.get(name)
        if p is None:
            return "no such parameter"
        if p.readonly:
            return "read-only"
        if not math.isfinite(value):
            return f"{value} is not finite"
        if p.integer:
            if abs(value - round(value)) > 1e-6:
                return f"{value:g} is not an integer"
            value = float(round(value))
        if value < p.lo - 1e-6 * max(1.0, abs(p.lo)) or value > p.hi + 1e-6 * max(1.0, abs(p.hi)):
            return f"{value:g} outside [{p.lo:g}, {p.hi:g}]"
        value = min(max(value, p.lo), p.hi)
        if p.apply is not None:
            why = p.apply(value)
            if why:
                return why
        p.value = value
        return None


# ------------------------------------------------------------------ the adapter

def _param_id(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


class MavlinkAdapter:
    """Everything MAVLink for one simulated vehicle.

    ``core``: the FlightCore the server steps; ``sensors``: a SensorModel (its levels are parameters);
    ``set_wind(wx, wz)``: changes the environment's constant wind; ``recorder``: optional
    :class:`perchlink.recording.Recorder`; ``signing_key``: 32 bytes, or None for no signing.
    ``lockstep``: HIL_ACTUATOR_CONTROLS on any link is then a lockstep frame (see docs/sitl.md).
    """

    def __init__(self, core, *, gcs: list[str] | tuple[str, ...] = ("udpout:127.0.0.1:14550",),
                 offboard: str | None = None, sensors=None, set_wind: Callable[[float, float], None] | None = None,
                 wind: tuple[float, float] = (0.0, 0.0), recorder=None, signing_key: bytes | None = None,
                 lockstep: bool = False, lock_steps: int = 1, home: tuple[float, float] = DEFAULT_HOME,
                 field_elevation: float = 0.0, speedup: float = 1.0):
        self.core = core
        self.sensors = sensors
        self.recorder = recorder
        self.lockstep = lockstep
        self.home = home
        self.field_elevation = field_elevation
        self.counters = Counters()
        self.key = signing_key
        if signing_key is not None and len(signing_key) != 32:
            raise InputError("a MAVLink 2 signing key is 32 bytes")
        self._stream_ts: dict[tuple[int, int, int], int] = {}
        self._set_wind = set_wind
        self.wind = list(wind)
        self.links: list[Link] = []
        try:
            for k, spec in enumerate(gcs):
                self.links.append(Link(f"gcs{k}" if len(gcs) > 1 else "gcs", spec, "gcs", k, self.counters))
            if offboard:
                self.links.append(Link("offboard", offboard, "offboard", len(gcs), self.counters))
        except Exception:
            self.close()
            raise
        self.offboard = self.links[-1] if offboard else None
        if lockstep and self.offboard is not None:
            self.offboard.streams["HIGHRES_IMU"][0] = -1.0  # the lockstep frame carries it instead
            self.offboard.default_hz["HIGHRES_IMU"] = 0.0
        for link in self.links:
            if signing_key is not None:
                link.mav.signing.secret_key = signing_key
                link.mav.signing.sign_outgoing = True
                link.mav.signing.timestamp = signing_timestamp_now()
            if recorder is not None:
                link.mav.set_send_callback(self._record_out)
        self._decoder = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._decoder.robust_parsing = True
        self._inbox: deque = deque()
        self._outbox: deque = deque()  # (link, addr-or-None, message) sent a few per poll (param lists)
        self.pending_frames = 0
        self.last_frame_time_usec: int | None = None
        self.servo_map: dict[int, str | None] = {n: DEFAULT_SERVOS.get(n) for n in range(1, N_SERVOS + 1)}
        self.rc_timeout = 1.0
        self._rc_saved: dict[str, float] = {}
        self._rc_last: float | None = None
        self.lock_steps = int(lock_steps)
        self.speedup = speedup
        self.loop_stats = {"load": 0.0, "rate_hz": 1.0 / core.dt}
        self.status = mavlink.MAV_STATE_ACTIVE
        self._statustext_id = 0
        self._record_cache: dict | None = None
        self._meas_cache: dict | None = None
        self._cache_step = -1
        self._rx_window = [0, 0]  # datagrams received, dropped, in the current second
        self.drop_rate = 0.0
        self.log: list[tuple[float, str, str]] = []  # events (also recorded) for API users
        self._unsupported_seen: set[tuple[str, int]] = set()
        #: Set by the server when it plays a scenario (a ScenarioPlayer): commands take actuators from it.
        self.player = None
        self.encoder = TelemetryEncoder(self.limits, home=home, field_elevation=field_elevation,
                                        servo_map=self.servo_map)
        self.params = ParamStore()
        self._build_params()

    # -------------------------------------------------------------- bookkeeping
    def close(self) -> None:
        for link in self.links:
            link.close()

    def describe(self) -> list[str]:
        return [f"{link.name} {link.describe()}" for link in self.links]

    def event(self, kind: str, text: str, **fields) -> None:
        t = self.core.t
        self.log.append((t, kind, text))
        if len(self.log) > 1000:
            del self.log[:500]
        if self.recorder is not None:
            try:
                self.recorder.event(t, kind, text, **fields)
            except Exception:  # noqa: BLE001 - the server notices a failing log on /sim/state
                pass

    def _record_out(self, msg, *args, **kwargs) -> None:
        try:
            self.recorder.mavlink(self.core.t, msg, "out")
        except Exception:  # noqa: BLE001 - a logging failure must never stop the vehicle
            pass

    def _record_command(self, payload: dict, source: str) -> None:
        if self.recorder is not None:
            p = dict(payload)
            p["source"] = source
            try:
                self.recorder.command(self.core.t, p)
            except Exception:  # noqa: BLE001
                pass

    # -------------------------------------------------------------- parameters
    def _build_params(self) -> None:
        core = self.core
        acts = core.model.aircraft.actuators
        self._hard = {n: (acts[n].min, acts[n].max, acts[n].rate) for n in ACTUATORS}
        for n in ACTUATORS:
            k = core.index[n]
            pre = PARAM_PREFIX[n]
            conv = (lambda v: v) if n == "throttle" else math.degrees
            unit = "" if n == "throttle" else "deg"
            lo, hi, rate = self._hard[n]
            self.params.add(Param(f"{pre}_MIN", conv(core.lo[k]), conv(lo), conv(hi), unit,
                                  f"{n}: lower command limit (within the aircraft's)",
                                  apply=self._limit_setter(n, "min")))
            self.params.add(Param(f"{pre}_MAX", conv(core.hi[k]), conv(lo), conv(hi), unit,
                                  f"{n}: upper command limit (within the aircraft's)",
                                  apply=self._limit_setter(n, "max")))
            self.params.add(Param(f"{pre}_RATE", conv(core.rate[k]), conv(rate) * 0.01, conv(rate) * 10.0,
                                  unit + "/s" if unit else "1/s", f"{n}: rate limit",
                                  apply=self._rate_setter(n)))
        fnames = {0: None, **{i + 1: a for i, a in enumerate(ACTUATORS)}}
        for s in range(1, N_SERVOS + 1):
            cur = self.servo_map[s]
            self.params.add(Param(f"SERVO{s}_FUNCTION", float(ACTUATORS.index(cur) + 1 if cur else 0), 0, 6, "",
                                  "actuator on this servo channel: 0 none, 1 iota, 2 theta_b, 3 theta_t, "
                                  "4 delta_e, 5 delta_a, 6 throttle", integer=True,
                                  apply=self._servo_setter(s, fnames)))
        lv = self.sensors.levels if self.sensors is not None else None
        for name, attr, deg, unit, desc in (
                ("SIM_GYR_NOISE", "gyro_noise", True, "deg/s", "gyro white noise, 1 sigma per sample"),
                ("SIM_GYR_BIAS", "gyro_bias", True, "deg/s", "gyro bias, 1 sigma of the run's draw"),
                ("SIM_ACC_NOISE", "accel_noise", False, "m/s/s", "accelerometer white noise"),
                ("SIM_ACC_BIAS", "accel_bias", False, "m/s/s", "accelerometer bias level"),
                ("SIM_ARSPD_NOISE", "airspeed_noise", False, "m/s", "airspeed white noise"),
                ("SIM_BARO_NOISE", "baro_noise", False, "m", "barometric altitude white noise"),
                ("SIM_BARO_BIAS", "baro_bias", False, "m", "barometric altitude bias level"),
                ("SIM_AOA_NOISE", "alpha_noise", True, "deg", "alpha vane white noise"),
                ("SIM_AOA_BIAS", "alpha_bias", True, "deg", "alpha vane bias level")):
            v = getattr(lv, attr) if lv is not None else 0.0
            self.params.add(Param(name, math.degrees(v) if deg else v, 0.0, 100.0, unit, desc,
                                  readonly=self.sensors is None,
                                  apply=(lambda a, d: lambda x: self._level_set(a, math.radians(x) if d else x))(
                                      attr, deg)))
        self.params.add(Param("SIM_WIND_X", self.wind[0], -30.0, 30.0, "m/s",
                              "constant wind, earth x (north); the air moves with this velocity",
                              readonly=self._set_wind is None, apply=lambda v: self._wind_set(0, v)))
        self.params.add(Param("SIM_WIND_Z", self.wind[1], -15.0, 15.0, "m/s", "constant wind, earth z (down)",
                              readonly=self._set_wind is None, apply=lambda v: self._wind_set(1, v)))
        self.params.add(Param("SIM_RATE_HZ", 1.0 / core.dt, 0, 1e6, "Hz", "physics rate (read-only)",
                              readonly=True))
        self.params.add(Param("SIM_SPEEDUP", float(self.speedup) if not self.lockstep else 0.0, 0, 1e6, "",
                              "real-time factor (0 = lockstep; read-only)", readonly=True))
        self.params.add(Param("SIM_LOCK_STEPS", float(self.lock_steps), 1, 10000, "",
                              "physics steps per lockstep frame", integer=True, apply=self._lock_set))
        self.params.add(Param("RC_TIMEOUT", self.rc_timeout, 0.05, 60.0, "s",
                              "RC_CHANNELS_OVERRIDE failsafe: overrides end after this long without one",
                              apply=self._rc_timeout_set))

    def _limit_setter(self, n: str, which: str):
        def apply(v: float) -> str | None:
            core = self.core
            k = core.index[n]
            si = v if n == "throttle" else math.radians(v)
            lo, hi = (si, core.hi[k]) if which == "min" else (core.lo[k], si)
            if lo >= hi:
                return "MIN must stay below MAX"
            core.lo[k], core.hi[k] = lo, hi
            c = core.cmd[k]
            if c < lo or c > hi:
                core.set_command(n, min(max(c, lo), hi))
            return None
        return apply

    def _rate_setter(self, n: str):
        def apply(v: float) -> str | None:
            self.core.rate[self.core.index[n]] = v if n == "throttle" else math.radians(v)
            return None
        return apply

    def _servo_setter(self, s: int, fnames: dict[int, str | None]):
        def apply(v: float) -> None:
            self.servo_map[s] = fnames[int(v)]
        return apply

    def _level_set(self, attr: str, v: float) -> str | None:
        try:
            self.sensors.set_levels(**{attr: v})
        except ValueError as e:
            return str(e)
        return None

    def _wind_set(self, i: int, v: float) -> None:
        self.wind[i] = v
        self._set_wind(*self.wind)

    def _lock_set(self, v: float) -> None:
        self.lock_steps = int(v)

    def _rc_timeout_set(self, v: float) -> None:
        self.rc_timeout = v

    def param_value_msg(self, name: str):
        p = self.params[name]
        return mavlink.MAVLink_param_value_message(name.encode(), float(p.value), mavlink.MAV_PARAM_TYPE_REAL32,
                                                   len(self.params), self.params.index(name))

    # -------------------------------------------------------------- receiving
    def poll(self, deadline: float, *, stop_on_frame: bool = False, clock=time.perf_counter) -> bool:
        """Read what the sockets hold and handle queued frames until ``deadline`` (``clock()`` time).

        Reads at most MAX_DATAGRAMS_PER_POLL datagrams per link and keeps at most MAX_INBOX frames
        waiting; the rest is dropped and counted (a flood cannot grow memory or stall the caller).
        Returns True when a lockstep frame was accepted (and ``stop_on_frame`` stops there).
        """
        now_wall = time.monotonic()
        for link in self.links:
            for data, addr in link.recv_some(MAX_DATAGRAMS_PER_POLL):
                c = self.counters
                c.inc("rx_datagrams")
                c.inc("rx_bytes", len(data))
                self._rx_window[0] += 1
                if len(self._inbox) >= MAX_INBOX:
                    c.inc("dropped_flood")
                    self._rx_window[1] += 1
                    continue
                frames, junk, trunc = split_frames(data)
                if junk:
                    c.inc("junk", junk)
                if trunc:
                    c.inc("truncated", trunc)
                for f in frames:
                    self._inbox.append((link, addr, f, now_wall))
        got = False
        sent = 0
        while self._outbox and sent < 10 and clock() < deadline:
            sent += 1
            link, addr, msg = self._outbox.popleft()
            self._send(link, msg, addr)
        while self._inbox:
            if clock() >= deadline:
                break
            link, addr, frame, t_rx = self._inbox.popleft()
            if self._handle_frame(link, addr, frame, t_rx):
                got = True
                if stop_on_frame:
                    break
        return got

    @property
    def backlog(self) -> int:
        return len(self._inbox) + len(self._outbox)

    def _check_signature(self, frame: bytes) -> str | None:
        if frame[0] != 0xFD or not frame[2] & 0x01:
            return "unsigned"
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        key = (frame[-13], frame[5], frame[6])  # link id, system, component
        last = self._stream_ts.get(key)
        if last is not None and ts <= last:
            return "replay"
        if last is None and ts + 60 * 100000 < signing_timestamp_now():
            return "replay"  # a new stream more than a minute old: a recording played back
        if len(self._stream_ts) > 4096:
            self._stream_ts.clear()
        self._stream_ts[key] = ts
        for link in self.links:
            if ts > link.mav.signing.timestamp:
                link.mav.signing.timestamp = ts
        return None

    def _handle_frame(self, link: Link, addr, frame: bytes, t_rx: float) -> bool:
        c = self.counters
        if frame[0] == 0xFD and frame[2] & ~0x01:
            c.inc("malformed")
            return False
        try:
            msg = self._decoder.decode(bytearray(frame))
        except mavlink.MAVError as e:
            c.inc("bad_crc" if "CRC" in str(e) else "malformed")
            return False
        except Exception:  # noqa: BLE001 - hostile input must never stop the loop
            c.inc("malformed")
            return False
        if self.key is not None:
            why = self._check_signature(frame)
            if why:
                c.inc(why)
                return False
        if isinstance(msg, mavlink.MAVLink_unknown):
            c.inc("unknown_id")
            return False
        c.inc("rx_packets")
        if link.saw_peer(addr, t_rx) and link.target is None:
            self.event("link", f"{link.name}: peer {addr[0]}:{addr[1]} connected")
        if self.recorder is not None:
            try:
                self.recorder.mavlink(self.core.t, msg, "in", raw=frame)
            except Exception:  # noqa: BLE001
                pass
        try:
            return self._dispatch(link, addr, msg)
        except InputError as e:  # a command refused by the core that slipped past validation
            self.statustext(str(e), mavlink.MAV_SEVERITY_WARNING, link)
        except Exception as e:  # noqa: BLE001 - a bug in one handler must not stop the vehicle
            c.inc("malformed")
            self.event("error", f"handling {msg.get_type()}: {type(e).__name__}: {e}")
        return False

    # -------------------------------------------------------------- sending helpers
    def _send(self, link: Link, msg, addr=None) -> None:
        if addr is None or link.target is not None:
            link.mav.send(msg)
        else:  # a reply to one peer only
            link.reply_to = addr
            try:
                link.mav.send(msg)
            finally:
                link.reply_to = None

    def send_all(self, msg) -> None:
        for link in self.links:
            link.mav.send(msg)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO, link: Link | None = None) -> None:
        """STATUSTEXT (split into 50-character chunks) to one link or all."""
        data = text.encode("utf-8", "replace")
        chunks = [data[i:i + 50] for i in range(0, max(len(data), 1), 50)]
        self._statustext_id = (self._statustext_id % 65535) + 1
        sid = self._statustext_id if len(chunks) > 1 else 0
        for k, ch in enumerate(chunks):
            msg = mavlink.MAVLink_statustext_message(severity, ch, sid, k)
            if link is None:
                self.send_all(msg)
            else:
                link.mav.send(msg)

    def _ack(self, link, addr, msg, command: int, result: int, why: str | None = None) -> None:
        c = self.counters
        c.inc({mavlink.MAV_RESULT_ACCEPTED: "commands_accepted", mavlink.MAV_RESULT_DENIED: "commands_denied",
               mavlink.MAV_RESULT_UNSUPPORTED: "commands_unsupported"}.get(result, "commands_denied"))
        if why:
            name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
            self.statustext(f"{name.replace('MAV_CMD_', '')}: {why}", mavlink.MAV_SEVERITY_WARNING, link)
        self._send(link, mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                              msg.get_srcComponent()), addr)

    # -------------------------------------------------------------- dispatch
    def _for_us(self, msg, sys_field="target_system", comp_field="target_component") -> bool:
        ts = getattr(msg, sys_field, 0)
        tc = getattr(msg, comp_field, 0)
        if ts not in (0, SYSTEM_ID) or tc not in (0, COMPONENT_ID):
            self.counters.inc("not_for_us")
            return False
        return True

    def _dispatch(self, link: Link, addr, msg) -> bool:
        t = msg.get_type()
        if t == "COMMAND_LONG":
            if self._for_us(msg):
                self.counters.inc("commands")
                self._command_long(link, addr, msg)
        elif t == "COMMAND_INT":
            if self._for_us(msg):
                self.counters.inc("commands")
                self._command_int(link, addr, msg)
        elif t == "HIL_ACTUATOR_CONTROLS":
            return self._hil_controls(link, addr, msg)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg):
                for name in self.params.names():
                    self._outbox.append((link, addr, self.param_value_msg(name)))
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                name = _param_id(msg.param_id)
                if msg.param_index >= 0 and msg.param_index != 65535:
                    p = self.params.by_index(msg.param_index)
                    name = p.name if p else ""
                if name in self.params:
                    self._send(link, self.param_value_msg(name), addr)
        elif t == "PARAM_SET":
            if self._for_us(msg):
                self._param_set(link, addr, msg)
        elif t == "FILE_TRANSFER_PROTOCOL":
            if self._for_us(msg, "target_system", "target_component") and msg.target_network in (0,):
                self._ftp_nak(link, addr, msg)
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self._send(link, mavlink.MAVLink_timesync_message(int(round(self.core.t * 1e9)), msg.ts1), addr)
        elif t == "PING":
            if msg.target_system == 0 and msg.target_component == 0:
                self._send(link, mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                              msg.get_srcComponent()), addr)
        elif t == "AUTOPILOT_VERSION_REQUEST":
            if self._for_us(msg):
                self._send(link, self.autopilot_version(), addr)
        elif t == "RC_CHANNELS_OVERRIDE":
            if self._for_us(msg):
                self._rc_override(link, addr, msg)
        elif t == "MANUAL_CONTROL":
            if msg.target in (0, SYSTEM_ID):
                self._manual_control(link, addr, msg)
            else:
                self.counters.inc("not_for_us")
        elif t == "HEARTBEAT":
            pass  # peers are tracked from every valid packet
        return False

    def _command_int(self, link, addr, msg) -> None:
        """COMMAND_INT: DO_SET_ACTUATOR and DO_SET_SERVO as in COMMAND_LONG, with param5/param6 from
        the integers x/y (INT32_MAX = unset, i.e. NaN: unchanged) and param7 = z; the frame is
        ignored. Everything else: UNSUPPORTED."""
        cmd = msg.command
        if cmd in (mavlink.MAV_CMD_DO_SET_ACTUATOR, mavlink.MAV_CMD_DO_SET_SERVO):
            p = [msg.param1, msg.param2, msg.param3, msg.param4,
                 math.nan if msg.x == INT32_MAX else float(msg.x), math.nan if msg.y == INT32_MAX else float(msg.y),
                 msg.z]
            if cmd == mavlink.MAV_CMD_DO_SET_ACTUATOR:
                self._do_set_actuator(link, addr, msg, p, "mavlink:COMMAND_INT:DO_SET_ACTUATOR")
            else:
                self._do_set_servo(link, addr, msg, p, "mavlink:COMMAND_INT:DO_SET_SERVO")
            return
        self._unsupported(link, addr, msg, cmd, "COMMAND_INT ")

    def _unsupported(self, link, addr, msg, cmd: int, how: str = "") -> None:
        C = mavlink
        if (how, cmd) not in self._unsupported_seen:
            self._unsupported_seen.add((how, cmd))
            name = C.enums["MAV_CMD"][cmd].name if cmd in C.enums["MAV_CMD"] else str(cmd)
            self.event("command", f"unsupported command {how}{name} (answered UNSUPPORTED)")
        self._ack(link, addr, msg, cmd, C.MAV_RESULT_UNSUPPORTED)

    def _command_long(self, link, addr, msg) -> None:
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        C = mavlink
        if cmd == C.MAV_CMD_DO_SET_ACTUATOR:
            self._do_set_actuator(link, addr, msg, p)
        elif cmd == C.MAV_CMD_DO_SET_SERVO:
            self._do_set_servo(link, addr, msg, p)
        elif cmd == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_interval(link, addr, msg, p)
        elif cmd == C.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = p[0]
            name = STREAM_IDS.get(int(mid)) if math.isfinite(mid) and mid == int(mid) else None
            if name is None and not (math.isfinite(mid) and int(mid) == C.MAVLINK_MSG_ID_HEARTBEAT):
                self._ack(link, addr, msg, cmd, C.MAV_RESULT_DENIED, f"message {mid:g} is not streamed")
                return
            self._ack(link, addr, msg, cmd, C.MAV_RESULT_ACCEPTED)
            if name is None:
                us = int(link.heartbeat_interval * 1e6)
            else:
                iv = link.streams[name][0]
                us = -1 if iv <= 0 else int(round(iv * 1e6))
            self._send(link, C.MAVLink_message_interval_message(int(mid), us), addr)
        elif cmd == C.MAV_CMD_REQUEST_MESSAGE:
            mid = p[0]
            name = REQUESTABLE.get(int(mid)) if math.isfinite(mid) and mid == int(mid) else None
            if name is None:
                self._ack(link, addr, msg, cmd, C.MAV_RESULT_DENIED, f"cannot send message {mid:g}")
                return
            self._ack(link, addr, msg, cmd, C.MAV_RESULT_ACCEPTED)
            self._send(link, self.encode(name, link), addr)
        elif cmd == C.MAV_CMD_GET_HOME_POSITION:
            self._ack(link, addr, msg, cmd, C.MAV_RESULT_ACCEPTED)
            self._send(link, self.encode("HOME_POSITION", link), addr)
        elif cmd == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, addr, msg, cmd, C.MAV_RESULT_ACCEPTED)
            self._send(link, self.autopilot_version(), addr)
        elif cmd == C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and p[0] == 1 and self.on_reset is not None:
            self._ack(link, addr, msg, cmd, C.MAV_RESULT_ACCEPTED)
            self.on_reset()
            self.statustext("simulation reset to the initial trim", C.MAV_SEVERITY_NOTICE)
        else:
            self._unsupported(link, addr, msg, cmd)

    #: Set by the server: called on MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN(1) to restart from the trim.
    on_reset: Callable[[], None] | None = None

    # -- actuator commands
    def normalized_to_si(self, name: str, n: float) -> float:
        k = self.core.index[name]
        lo, hi = self.core.lo[k], self.core.hi[k]
        return lo + (n + 1.0) * 0.5 * (hi - lo)

    def pwm_to_si(self, name: str, pwm: float) -> float:
        k = self.core.index[name]
        lo, hi = self.core.lo[k], self.core.hi[k]
        return lo + (pwm - PWM_MIN) / (PWM_MAX - PWM_MIN) * (hi - lo)

    def limits(self, name: str) -> tuple[float, float]:
        """Current command limits of an actuator (SI; the <ACT>_MIN/_MAX parameters)."""
        k = self.core.index[name]
        return float(self.core.lo[k]), float(self.core.hi[k])

    def si_to_pwm(self, name: str, v: float) -> int:
        return si_to_pwm(v, *self.limits(name))

    def apply_commands(self, values: dict[str, float], source: str) -> None:
        """Set validated SI commands on the core (all were checked: none raises). The actuators are
        the commander's from now on (no longer driven by a scenario being played)."""
        if values and self.player is not None:
            self.player.take(values, source.removeprefix("mavlink:"))
        for name, v in values.items():
            self.core.set_command(name, v)
            if name in self._rc_saved and not source.startswith("RC"):
                self._rc_saved[name] = v
        if values:
            self._record_command(values, source)

    def _do_set_actuator(self, link, addr, msg, p, source: str = "mavlink:DO_SET_ACTUATOR") -> None:
        cmd = mavlink.MAV_CMD_DO_SET_ACTUATOR
        idx = p[6]
        if not math.isfinite(idx) or idx != 0:
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, f"param7 (index) {idx:g}: only set 0")
            return
        out = {}
        for k, name in enumerate(ACTUATORS):
            v = p[k]
            if math.isnan(v):
                continue
            if not math.isfinite(v) or v < -1.0 or v > 1.0:
                self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED,
                          f"param{k + 1} ({name}) {v:g} not in -1..1")
                return
            out[name] = self.normalized_to_si(name, v)
        self.apply_commands(out, source)
        self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)

    def _do_set_servo(self, link, addr, msg, p, source: str = "mavlink:DO_SET_SERVO") -> None:
        cmd = mavlink.MAV_CMD_DO_SET_SERVO
        s, pwm = p[0], p[1]
        if not math.isfinite(s) or s != int(s) or not (1 <= s <= N_SERVOS) or self.servo_map.get(int(s)) is None:
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, f"param1 (servo) {s:g}: no actuator there")
            return
        if not math.isfinite(pwm) or pwm < PWM_MIN or pwm > PWM_MAX:
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED,
                      f"param2 (PWM) {pwm:g} not in {PWM_MIN}..{PWM_MAX}")
            return
        name = self.servo_map[int(s)]
        self.apply_commands({name: self.pwm_to_si(name, pwm)}, source)
        self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)

    def _set_interval(self, link, addr, msg, p) -> None:
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        mid, us = p[0], p[1]
        if not math.isfinite(mid) or mid != int(mid):
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, f"param1 (message id) {mid:g}")
            return
        mid = int(mid)
        name = STREAM_IDS.get(mid)
        is_hb = mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT
        if name is None and not is_hb:
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, f"message {mid} cannot be streamed")
            return
        if not math.isfinite(us) or (us < 0 and us != -1):
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, f"param2 (interval) {us:g} us")
            return
        fastest = self.core.dt * 1e6
        if us > 0 and us < fastest - 1e-6:
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED,
                      f"interval {us:g} us below the physics step {fastest:g} us")
            return
        if is_hb:
            if us == -1:
                self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, "the heartbeat cannot be disabled")
                return
            link.heartbeat_interval = 1.0 if us == 0 else us * 1e-6
        else:
            if us == 0:
                hz = link.default_hz.get(name, 0.0)
                iv = 1.0 / hz if hz > 0 else -1.0
            elif us == -1:
                iv = -1.0
            else:
                iv = us * 1e-6
            st = link.streams[name]
            st[0] = iv
            st[1] = self.core.t  # next one now
        self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)

    def _param_set(self, link, addr, msg) -> None:
        name = _param_id(msg.param_id)
        c = self.counters
        if name not in self.params:
            c.inc("param_denied")
            self.statustext(f"PARAM_SET {name}: no such parameter", mavlink.MAV_SEVERITY_WARNING, link)
            return
        why = self.params.set(name, float(msg.param_value))
        if why:
            c.inc("param_denied")
            self.statustext(f"PARAM_SET {name}: {why}", mavlink.MAV_SEVERITY_WARNING, link)
        else:
            c.inc("param_sets")
            self.event("param", f"{name} = {self.params[name].value:g}")
        # The answer is always the current value (changed or not), to every link.
        self.send_all(self.param_value_msg(name))

    def _ftp_nak(self, link, addr, msg) -> None:
        pl = bytes(msg.payload)
        if len(pl) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", pl, 0)
        err = FTP_ERR_FILE_NOT_FOUND if opcode in (FTP_OP_OPEN_RO, FTP_OP_LIST_DIR) else FTP_ERR_UNKNOWN_COMMAND
        hdr = struct.pack("<HBBBBBBI", (seq + 1) % 65536, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
        payload = list(hdr + bytes([err])) + [0] * (251 - 13)
        self.counters.inc("ftp_naks")
        self._send(link, mavlink.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(),
                                                                        msg.get_srcComponent(), payload), addr)

    def _hil_controls(self, link, addr, msg) -> bool:
        """HIL_ACTUATOR_CONTROLS: controls[0..5] normalized like DO_SET_ACTUATOR (NaN = unchanged).

        In lockstep it is also the frame that advances the simulation; a frame whose time_usec is
        neither 0 nor the current simulation time is stale (a duplicate): ignored, and the current
        frame is sent again.
        """
        c = self.counters
        now_us = int(round(self.core.t * 1e6))
        if self.lockstep and msg.time_usec not in (0, now_us):
            c.inc("lockstep_stale")
            self.send_frame(link)
            return False
        out, bad = {}, []
        for k, name in enumerate(ACTUATORS):
            v = msg.controls[k]
            if math.isnan(v):
                continue
            if not math.isfinite(v) or v < -1.0 or v > 1.0:
                bad.append(f"controls[{k}] ({name}) {v:g}")
                continue
            out[name] = self.normalized_to_si(name, v)
        if bad:  # a bad frame changes nothing, but still advances a lockstep run
            c.inc("commands_denied")
            self.statustext("HIL_ACTUATOR_CONTROLS: " + ", ".join(bad) + " not in -1..1",
                            mavlink.MAV_SEVERITY_WARNING, link)
            out = {}
        self.apply_commands(out, "mavlink:HIL_ACTUATOR_CONTROLS")
        if self.lockstep:
            c.inc("lockstep_frames")
            self.pending_frames += 1
            self.last_frame_time_usec = msg.time_usec
            return True
        return False

    def _rc_override(self, link, addr, msg) -> None:
        out = {}
        release = []
        for ch in range(1, 19):
            v = getattr(msg, f"chan{ch}_raw")
            name = self.servo_map.get(ch) if ch <= N_SERVOS else None
            if v == 65535 or (ch > 8 and v == 0) or name is None:
                continue
            if v == 0 or (ch > 8 and v == 65534):
                release.append(name)
                continue
            if PWM_MIN <= v <= PWM_MAX:
                out[name] = self.pwm_to_si(name, v)
        self._rc_apply(out, "RC_CHANNELS_OVERRIDE")
        self._rc_release(release)
        self._rc_last = self.core.t

    def _rc_apply(self, out: dict[str, float], source: str) -> None:
        """Override commands (RC_CHANNELS_OVERRIDE, MANUAL_CONTROL): the command from before is kept
        for the release or the failsafe; a scenario's schedule is suspended meanwhile."""
        if out and self.player is not None:
            self.player.suspend(out, source)
        for name in out:
            if name not in self._rc_saved:
                self._rc_saved[name] = float(self.core.cmd[self.core.index[name]])
        for name, v in out.items():
            self.core.set_command(name, v)
        if out:
            self._record_command(out, "mavlink:" + source)

    def _manual_control(self, link, addr, msg) -> None:
        """MANUAL_CONTROL: x (pitch stick, -1000..1000, + forward) -> delta_e normalized over
        [DELTA_E_MIN, DELTA_E_MAX] (+1000 = MAX, trailing edge down: nose down); z (0..1000) -> throttle
        over [THROTTLE_MIN, THROTTLE_MAX]; INT16_MAX = axis unused; values beyond the range are clamped.
        Same override semantics and RC_TIMEOUT failsafe as RC_CHANNELS_OVERRIDE."""
        self.counters.inc("manual_control")
        out = {}
        if msg.x != INT16_MAX:
            out["delta_e"] = self.normalized_to_si("delta_e", min(max(msg.x, -1000), 1000) / 1000.0)
        if msg.z != INT16_MAX:
            out["throttle"] = self.normalized_to_si("throttle", min(max(msg.z, 0), 1000) / 500.0 - 1.0)
        self._rc_apply(out, "MANUAL_CONTROL")
        if out:
            self._rc_last = self.core.t

    def _rc_release(self, names) -> None:
        names = [n for n in names if n in self._rc_saved]
        if self.player is not None:
            for n in self.player.resume(names):  # back on the scenario's schedule
                self._rc_saved.pop(n, None)
        back = {n: self._rc_saved.pop(n) for n in names if n in self._rc_saved}
        if back:
            for n, v in back.items():
                self.core.set_command(n, v)
        if names:
            self._record_command({n: float(self.core.cmd[self.core.index[n]]) for n in names}, "RC release")

    def check_rc_timeout(self) -> None:
        """Failsafe: overrides end RC_TIMEOUT s (simulation time) after the last RC_CHANNELS_OVERRIDE."""
        if self._rc_saved and self._rc_last is not None and self.core.t - self._rc_last > self.rc_timeout:
            names = sorted(self._rc_saved)
            self._rc_release(names)
            self.counters.inc("rc_failsafes")
            self.statustext("RC override lost: back to commanded " + ", ".join(names), mavlink.MAV_SEVERITY_WARNING)
            self.event("failsafe", "RC override timeout: " + ", ".join(names))

    # -------------------------------------------------------------- telemetry
    def set_step_data(self, record: dict | None, meas: dict | None) -> None:
        """The current step's record and measurements, if the server already computed them."""
        self._record_cache, self._meas_cache = record, meas
        self._cache_step = self.core.steps

    def _rec(self) -> tuple[dict, dict]:
        if self._cache_step != self.core.steps or self._record_cache is None:
            self._record_cache = self.core.record()
            self._meas_cache = None
            self._cache_step = self.core.steps
        if self._meas_cache is None:
            r = self._record_cache
            if self.sensors is not None:
                self._meas_cache = self.sensors.measure(r["t"], r)
            else:
                self._meas_cache = truth_measurement(r, self.field_elevation)
        return self._record_cache, self._meas_cache

    def emit_streams(self) -> int:
        """Send every stream that is due at the current simulation time; returns how many."""
        t = self.core.t
        half = 0.5 * self.core.dt
        n = 0
        for link in self.links:
            if not link.targets():
                continue
            for name, st in link.streams.items():
                iv = st[0]
                if iv <= 0 or t + half < st[1]:
                    continue
                # next one at the next multiple of the interval: the schedule sits on the
                # simulation-time grid, whenever the stream started
                st[1] = next_due(t, iv, half)
                link.mav.send(self.encode(name, link))
                n += 1
        return n

    def heartbeat(self) -> None:
        """HEARTBEAT on every link (called on the wall clock)."""
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC,
            mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            0, self.status, 3)
        self.send_all(hb)

    def send_frame(self, link: Link | None = None) -> None:
        """The lockstep frame: HIGHRES_IMU at the current simulation time, on the offboard link."""
        link = link or self.offboard
        if link is not None:
            link.mav.send(self.encode("HIGHRES_IMU", link))

    def autopilot_version(self):
        major, minor, patch = ([int(x) for x in __version__.split(".")[:3] if x.isdigit()] + [0, 0, 0])[:3]
        sw = (major << 24) | (minor << 16) | (patch << 8) | 0xFF  # FIRMWARE_VERSION_TYPE_OFFICIAL
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
               )
        return mavlink.MAVLink_autopilot_version_message(caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0,
                                                         [0] * 18)

    def sys_status(self):
        c = self.counters
        v = c.values

        def u16(x):
            return min(int(x), 65535)

        load = clamp_int(self.loop_stats.get("load", 0.0) * 1000, 0, 1000)
        return mavlink.MAVLink_sys_status_message(
            _SENSORS, _SENSORS, _HEALTH, load, 16800, -1, -1, clamp_int(self.drop_rate * 10000, 0, 10000),
            u16(c.bad_packets), u16(v["bad_crc"] + v["malformed"] + v["junk"] + v["truncated"]),
            u16(v["unknown_id"]), u16(c.signing_drops), u16(v["missed_deadlines"]), 0, 0, 0)

    def second_tick(self) -> None:
        """Once per wall second: drop-rate window, peers, and a counters event when something changed."""
        rx, dropped = self._rx_window
        self.drop_rate = dropped / rx if rx else 0.0
        self._rx_window = [0, 0]
        now = time.monotonic()
        for link in self.links:
            for a in link.expire_peers(now):
                self.event("link", f"{link.name}: peer {a[0]}:{a[1]} lost (silent for {PEER_TIMEOUT_S:g} s)")
        snap = self.counters.snapshot()
        if snap != getattr(self, "_last_snapshot", None):
            self._last_snapshot = snap
            if self.recorder is not None:
                try:
                    self.recorder.event(self.core.t, "counters", "link and loop counters", **snap)
                except Exception:  # noqa: BLE001
                    pass

    def encode(self, name: str, link: Link):
        """One telemetry message from the current step (SI -> MAVLink units)."""
        if name == "SYS_STATUS":
            return self.sys_status()
        if name == "HEARTBEAT":
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC,
                mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, self.status, 3)
        if name == "AUTOPILOT_VERSION":
            return self.autopilot_version()
        core = self.core
        t = core.t
        if name == "HOME_POSITION":
            lat0, lon0 = self.home
            return mavlink.MAVLink_home_position_message(
                clamp_int(lat0 * 1e7, -900000000, 900000000), clamp_int(lon0 * 1e7, -1800000000, 1800000000),
                clamp_int(self.field_elevation * 1000, -2**31, 2**31 - 1), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, int(round(t * 1e6)))
        r, m = self._rec()
        return self.encoder.encode(name, t, r, m)


__all__ = ["MavlinkAdapter", "Link", "ParamStore", "Param", "Counters", "COUNTERS", "parse_link", "split_frames",
           "load_signing_key", "DEFAULT_SERVOS", "DEFAULT_HOME", "GCS_STREAMS", "OFFBOARD_STREAMS", "SYSTEM_ID",
           "COMPONENT_ID", "PWM_MIN", "PWM_MAX", "N_SERVOS", "mavlink"]

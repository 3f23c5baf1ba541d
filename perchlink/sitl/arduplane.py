"""Run a real ArduPlane SITL build and talk to it over MAVLink: a small API for tests, benchmarks and
scripts. Model-agnostic: ``model="JSON:127.0.0.1"`` flies perchlink's physics through the JSON backend
(:mod:`perchlink.sitl.ardupilot`), ``model="plane"`` ArduPilot's own built-in plane.

::

    from perchlink.sitl.arduplane import ArduPlane, straight_mission

    with ArduPlane(workdir, model="plane", speedup=10, defaults=["plane.parm"]) as ap:
        ap.wait_ready()
        ap.param_set("SIM_SERVO_SPEED", 0)
        ap.upload_mission(straight_mission(ap.home, [(400, 100), (2000, 100)]))
        ap.set_mode("AUTO")
        ap.arm()
        ap.run_for(60.0)                    # 60 s of *simulated* time (ArduPlane's clock)
        print(ap.latest("VFR_HUD").airspeed, ap.statustexts[-3:])
    print(ap.newest_log())                  # workdir/logs/0000000N.BIN

The binary: ``binary=`` or ``$ARDUPLANE_BIN`` or ``../shared/ardupilot/arduplane`` from the project
root (:func:`find_arduplane`; :class:`ArduPlaneNotFound` says which were tried). MAVLink on TCP
``5760 + 10 * instance``; this client is system 255 (a ground station), MAVLink 2.

A reader thread takes every message off the link (the latest of each type, every STATUSTEXT, the
vehicle's boot time) so ArduPlane never blocks and waits see fresh data. Every ArduPlane timer runs on
simulation time, including RC_OVERRIDE_TIME: :meth:`rc_override` values are resent by that thread each
``RC_RESEND_SIM_S`` of the vehicle's time (and at least every ``RC_RESEND_WALL_S`` wall seconds), so they
hold at any ``--speedup``. :meth:`stop` (and leaving the ``with`` block) disarms, closes the link and
kills the process (SIGTERM, then SIGKILL after a grace period: ArduPlane ignores SIGTERM while it waits
for a connection) and waits until its TCP port is free again.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from ..errors import InputError  # noqa: E402
from .telemetry import DEFAULT_HOME, EARTH_RADIUS  # noqa: E402

ENV_BIN = "ARDUPLANE_BIN"
#: Where the binary is looked for when $ARDUPLANE_BIN is unset, relative to the project root.
DEFAULT_RELATIVE_BIN = Path("..") / "shared" / "ardupilot" / "arduplane"
MAVLINK_PORT = 5760
JSON_PORT = 9002
GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
#: RC override resend interval on the vehicle's (simulation) clock, and the wall-clock floor.
RC_RESEND_SIM_S = 0.2
RC_RESEND_WALL_S = 0.05
STOP_GRACE_S = 2.0
#: Default home (lat, lon, altitude AMSL m, heading deg): heading north, as the JSON physics flies.
HOME = (DEFAULT_HOME[0], DEFAULT_HOME[1], 0.0, 0.0)


class ArduPlaneNotFound(InputError):
    """No ArduPlane SITL binary where it was looked for."""


class ArduPlaneError(RuntimeError):
    """ArduPlane did not do what was asked in time (the message says what and shows its last output)."""


def project_root() -> Path:
    return Path(__file__).resolve().parents[2]


def find_arduplane(binary: str | os.PathLike | None = None) -> Path:
    """The ArduPlane SITL executable: ``binary``, else ``$ARDUPLANE_BIN``, else
    ``../shared/ardupilot/arduplane`` from the project root. Raises :class:`ArduPlaneNotFound`."""
    tried = []
    for source, cand in (("argument", binary), (f"${ENV_BIN}", os.environ.get(ENV_BIN)),
                         ("default", project_root() / DEFAULT_RELATIVE_BIN)):
        if not cand:
            continue
        p = Path(cand).expanduser()
        if p.is_file() and os.access(p, os.X_OK):
            return p.resolve()
        tried.append(f"{source}: {p} ({'not executable' if p.is_file() else 'missing'})")
        if source != "default":  # an explicit choice that is wrong is an error, not a fallback
            break
    raise ArduPlaneNotFound("no ArduPlane SITL binary: " + "; ".join(tried)
                            + f". Build one (./waf configure --board sitl && ./waf plane) and set ${ENV_BIN}.")


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_instance(first: int = 0, last: int = 40) -> int:
    """The first SITL instance number (``-I``) whose ports look free: MAVLink TCP 5760/5762/5763 + 10 I
    and the JSON physics UDP 9002 + 10 I (for several SITLs on one machine). Raises if none is."""
    for i in range(first, last + 1):
        b = 10 * i
        if all(port_free(MAVLINK_PORT + b + k) for k in (0, 2, 3)) and udp_port_free(JSON_PORT + b):
            return i
    raise ArduPlaneError(f"no free SITL instance in {first}..{last}")


def offset_position(lat: float, lon: float, north: float, east: float) -> tuple[float, float]:
    """Latitude/longitude (deg) of a point ``north``/``east`` metres from (lat, lon): flat earth, the
    same spherical radius as perchlink's telemetry."""
    dlat = math.degrees(north / EARTH_RADIUS)
    dlon = math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(lat))))
    return lat + dlat, lon + dlon


def straight_mission(home: Sequence[float], legs: Iterable[tuple[float, float]], heading_deg: float = 0.0
                     ) -> list[tuple[float, float, float]]:
    """Waypoints on a straight track from ``home`` (lat, lon, ...) along ``heading_deg`` (0 = north):
    ``legs`` = (distance from home m, altitude above the home *origin* m) pairs. Returns (lat, lon, alt
    AMSL) tuples for :meth:`ArduPlane.upload_mission` (no take-off item: an air start flies straight
    into it). AMSL, not relative: ArduPlane moves its home to where it is armed, in the air for an air start."""
    h = math.radians(heading_deg)
    out = []
    for d, alt in legs:
        lat, lon = offset_position(home[0], home[1], d * math.cos(h), d * math.sin(h))
        out.append((lat, lon, float(alt) + (home[2] if len(home) > 2 else 0.0)))
    return out


class ArduPlane:
    """One ArduPlane SITL process and a ground-station MAVLink link to it (see the module docstring).

    ``workdir``: its working directory (eeprom.bin, logs/, arduplane.out, created if absent);
    ``model``: ``JSON:127.0.0.1`` (external physics on UDP 9002 + 10 * instance) or a built-in model;
    ``defaults``: parameter files (``--defaults a.parm,b.parm``); ``wipe``: ``-w`` (fresh eeprom);
    ``home``: (lat, lon, alt AMSL, heading deg).
    """

    def __init__(self, workdir: str | os.PathLike, *, model: str = "JSON:127.0.0.1", speedup: float = 10.0,
                 instance: int = 0, home: Sequence[float] = HOME, defaults: Sequence[str | os.PathLike] = (),
                 wipe: bool = True, binary: str | os.PathLike | None = None, extra_args: Sequence[str] = (),
                 start: bool = True, connect_timeout: float = 30.0):
        self.binary = find_arduplane(binary)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.model, self.speedup, self.instance = model, float(speedup), int(instance)
        self.home = tuple(float(v) for v in home)
        if len(self.home) != 4:
            raise InputError(f"home must be (lat, lon, alt, heading), got {home!r}")
        self.defaults = [str(Path(d).resolve()) for d in defaults]
        for d in self.defaults:
            if not Path(d).is_file():
                raise InputError(f"ArduPlane defaults file not found: {d}")
        self.wipe, self.extra_args = wipe, list(extra_args)
        self.port = MAVLINK_PORT + 10 * self.instance
        self.proc: subprocess.Popen | None = None
        self.conn = None
        self.output_path = self.workdir / "arduplane.out"
        self._out = None
        self._lock = threading.Lock()        # sends
        self._cond = threading.Condition()   # received state
        self._latest: dict[str, object] = {}
        self._count: dict[str, int] = {}
        self.statustexts: list[str] = []
        self._listeners: list[Callable[[object], None]] = []
        self.boot_ms = 0
        self._reader: threading.Thread | None = None
        self._stopping = threading.Event()
        self._rc: dict[int, int] = {}
        self._rc_sent_ms = -1e9
        self._rc_sent_wall = 0.0
        self.reader_error: BaseException | None = None
        if start:
            self.start()
            self.connect(connect_timeout)

    # ------------------------------------------------------------------ process
    def command_line(self) -> list[str]:
        lat, lon, alt, hdg = self.home
        cmd = [str(self.binary), "--model", self.model, "--speedup", f"{self.speedup:g}", f"-I{self.instance}",
               "--home", f"{lat:.7f},{lon:.7f},{alt:g},{hdg:g}"]
        if self.wipe:
            cmd.insert(1, "-w")
        if self.defaults:
            cmd += ["--defaults", ",".join(self.defaults)]
        return cmd + self.extra_args

    def start(self) -> None:
        if self.proc is not None:
            raise RuntimeError("ArduPlane already started")
        deadline = time.monotonic() + 10.0
        while not port_free(self.port) and time.monotonic() < deadline:  # a previous instance's port
            time.sleep(0.2)
        self._out = open(self.output_path, "wb")
        self.proc = subprocess.Popen(self.command_line(), cwd=self.workdir, stdout=self._out,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)

    def output(self, tail: int | None = None) -> str:
        """ArduPlane's console output so far (its last ``tail`` lines)."""
        try:
            text = self.output_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-tail:]) if tail else text

    def _fail(self, what: str) -> ArduPlaneError:
        rc = None if self.proc is None else self.proc.poll()
        state = "running" if rc is None else f"exited with {rc}"
        return ArduPlaneError(f"{what} (ArduPlane {state}); last output:\n{self.output(15)}")

    def connect(self, timeout: float = 30.0) -> None:
        """Open the MAVLink TCP link (ArduPlane listens once it has started) and the reader thread."""
        deadline = time.monotonic() + timeout
        while True:
            if self.proc is not None and self.proc.poll() is not None:
                raise self._fail("ArduPlane exited before its MAVLink port opened")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1.0).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise self._fail(f"no MAVLink on tcp:127.0.0.1:{self.port} after {timeout:g} s") from None
                time.sleep(0.2)
        # The probe connection above was accepted and closed; ArduPlane accepts the next one as well.
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{self.port}", source_system=GCS_SYSTEM,
                                               source_component=GCS_COMPONENT, autoreconnect=True, retries=20)
        self.conn.target_system, self.conn.target_component = 1, 1
        self._reader = threading.Thread(target=self._read_loop, name="arduplane-mavlink", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ receiving
    def _read_loop(self) -> None:
        conn = self.conn
        try:
            while not self._stopping.is_set():
                msg = conn.recv_match(blocking=True, timeout=0.05)
                if msg is not None:
                    self._take(msg)
                    while (msg := conn.recv_match(blocking=False)) is not None:
                        self._take(msg)
                self._resend_rc()
        except Exception as e:  # noqa: BLE001 - reported by the waits
            if not self._stopping.is_set():
                self.reader_error = e
                with self._cond:
                    self._cond.notify_all()

    def _take(self, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        if msg.get_srcSystem() != 1:
            return
        with self._cond:
            self._latest[t] = msg
            self._count[t] = self._count.get(t, 0) + 1
            tb = getattr(msg, "time_boot_ms", None)
            if tb:
                self.boot_ms = max(self.boot_ms, int(tb))
            if t == "STATUSTEXT":
                self.statustexts.append(msg.text)
            for f in self._listeners:
                f(msg)
            self._cond.notify_all()

    def add_listener(self, fn: Callable[[object], None]) -> None:
        """Call ``fn(msg)`` (on the reader thread) for every message from the vehicle."""
        with self._cond:
            self._listeners.append(fn)

    def latest(self, msg_type: str):
        """The newest message of that type (None if none yet)."""
        with self._cond:
            return self._latest.get(msg_type)

    def count(self, msg_type: str) -> int:
        with self._cond:
            return self._count.get(msg_type, 0)

    @property
    def sim_time(self) -> float:
        """The vehicle's time since boot, s (its simulation clock), from time_boot_ms of its messages."""
        return self.boot_ms / 1000.0

    def wait_for(self, predicate: Callable[[], object], timeout: float, what: str = "condition"):
        """Wait (wall ``timeout`` s) until ``predicate()`` is truthy; return it. Re-checked on every message."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                v = predicate()
                if v:
                    return v
                if self.reader_error is not None:
                    raise self._fail(f"MAVLink link failed while waiting for {what}: {self.reader_error}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise self._fail(f"timed out after {timeout:g} s waiting for {what}")
                if self.proc is not None and self.proc.poll() is not None:
                    raise self._fail(f"ArduPlane exited while waiting for {what}")
                self._cond.wait(min(left, 0.2))

    def wait_message(self, msg_type: str, timeout: float, condition: Callable[[object], bool] | None = None,
                     after: int | None = None):
        """The next ``msg_type`` (newer than ``after`` receipts, default: now) for which ``condition`` holds."""
        n0 = self.count(msg_type) if after is None else after

        def pred():
            m = self._latest.get(msg_type)
            if self._count.get(msg_type, 0) > n0 and m is not None and (condition is None or condition(m)):
                return m
            return None

        return self.wait_for(pred, timeout, msg_type)

    def run_for(self, sim_seconds: float, timeout: float | None = None) -> None:
        """Let the vehicle's clock advance by ``sim_seconds`` (wall ``timeout``, default generous)."""
        t_end = self.sim_time + sim_seconds
        if timeout is None:
            timeout = 30.0 + 5.0 * sim_seconds / max(self.speedup, 1.0)
        self.wait_for(lambda: self.sim_time >= t_end, timeout, f"{sim_seconds:g} s of simulated time")

    def wait_statustext(self, contains: str, timeout: float, since: int = 0) -> str:
        """The first STATUSTEXT from index ``since`` on containing ``contains`` (case-sensitive)."""
        def pred():
            for s in self.statustexts[since:]:
                if contains in s:
                    return s
            return None

        return self.wait_for(pred, timeout, f"STATUSTEXT containing {contains!r}")

    # ------------------------------------------------------------------ sending
    def send(self, name: str, *args) -> None:
        """Send one MAVLink message by name, e.g. ``send("command_long", 1, 1, cmd, 0, ...)``."""
        with self._lock:
            getattr(self.conn.mav, name + "_send")(*args)

    def wait_heartbeat(self, timeout: float = 30.0):
        return self.wait_message("HEARTBEAT", timeout, after=0)

    def request_streams(self, rate_hz: int = 10) -> None:
        """Ask for every data stream at ``rate_hz`` (REQUEST_DATA_STREAM, MAV_DATA_STREAM_ALL)."""
        self.send("request_data_stream", 1, 1, mavlink.MAV_DATA_STREAM_ALL, int(rate_hz), 1)

    def set_message_rate(self, msg_id: int, rate_hz: float, timeout: float = 10.0) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for one message."""
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz, timeout=timeout)

    def wait_ready(self, timeout: float = 60.0, streams_hz: int = 10) -> None:
        """Heartbeat, data streams, and a usable position: a 3D GPS fix and GLOBAL_POSITION_INT with a
        non-zero latitude (with AHRS_EKF_TYPE 10 that is the simulated AHRS; with an EKF, its origin)."""
        deadline = time.monotonic() + timeout
        self.wait_heartbeat(timeout)
        self.request_streams(streams_hz)

        def ready():
            g = self._latest.get("GPS_RAW_INT")
            p = self._latest.get("GLOBAL_POSITION_INT")
            return g is not None and g.fix_type >= 3 and p is not None and p.lat != 0

        last = 0.0
        while True:
            try:
                self.wait_for(ready, min(2.0, max(0.1, deadline - time.monotonic())), "a GPS fix and a position")
                return
            except ArduPlaneError:
                if time.monotonic() >= deadline:
                    raise
                if time.monotonic() - last > 2.0:  # the stream request may have been lost at boot
                    self.request_streams(streams_hz)
                    last = time.monotonic()

    def command(self, cmd: int, *params: float, timeout: float = 10.0, retries: int = 3) -> int:
        """COMMAND_LONG with up to 7 parameters; waits for its COMMAND_ACK and returns the result
        (raises ArduPlaneError if none came)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            n0 = self.count("COMMAND_ACK")
            self.send("command_long", 1, 1, cmd, attempt, *p)
            try:
                ack = self.wait_message("COMMAND_ACK", timeout / retries, lambda m: m.command == cmd, after=n0)
                return int(ack.result)
            except ArduPlaneError:
                continue
        raise self._fail(f"no COMMAND_ACK for command {cmd}")

    def param_set(self, name: str, value: float, timeout: float = 10.0, retries: int = 3) -> float:
        """PARAM_SET and wait for the PARAM_VALUE that echoes it; returns the value ArduPlane holds.
        Raises ArduPlaneError if ArduPlane never confirmed (e.g. no such parameter)."""
        for _ in range(retries):
            n0 = self.count("PARAM_VALUE")
            self.send("param_set", 1, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)
            try:
                m = self.wait_message("PARAM_VALUE", timeout / retries, lambda m: m.param_id == name, after=n0)
                return float(m.param_value)
            except ArduPlaneError:
                continue
        raise self._fail(f"parameter {name} = {value} not confirmed (unknown parameter?)")

    def param_get(self, name: str, timeout: float = 10.0, retries: int = 3) -> float:
        for _ in range(retries):
            n0 = self.count("PARAM_VALUE")
            self.send("param_request_read", 1, 1, name.encode(), -1)
            try:
                m = self.wait_message("PARAM_VALUE", timeout / retries, lambda m: m.param_id == name, after=n0)
                return float(m.param_value)
            except ArduPlaneError:
                continue
        raise self._fail(f"parameter {name} not received (unknown parameter?)")

    def set_params(self, values: dict[str, float]) -> dict[str, float]:
        return {k: self.param_set(k, v) for k, v in values.items()}

    def mode_number(self, name: str) -> int:
        mapping = mavutil.mode_mapping_bynumber(mavlink.MAV_TYPE_FIXED_WING)
        inv = {v: k for k, v in mapping.items()}
        if name.upper() not in inv:
            raise InputError(f"unknown ArduPlane mode '{name}' (known: {', '.join(sorted(inv))})")
        return inv[name.upper()]

    @property
    def mode(self) -> str | None:
        hb = self.latest("HEARTBEAT")
        if hb is None:
            return None
        return mavutil.mode_mapping_bynumber(mavlink.MAV_TYPE_FIXED_WING).get(hb.custom_mode, str(hb.custom_mode))

    @property
    def armed(self) -> bool:
        hb = self.latest("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def set_mode(self, name: str, timeout: float = 15.0) -> None:
        """Switch to a flight mode by name (MANUAL, FBWA, FBWB, CRUISE, AUTO, ...); waits for the heartbeat."""
        num = self.mode_number(name)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num, timeout=timeout)
        self.wait_message("HEARTBEAT", timeout, lambda m: m.custom_mode == num)

    def arm(self, force: bool = True, timeout: float = 15.0) -> None:
        """Arm (``force``: skip the pre-arm checks, magic 2989) and wait for the armed heartbeat."""
        r = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989 if force else 0, timeout=timeout)
        if r != mavlink.MAV_RESULT_ACCEPTED:
            raise self._fail(f"arming refused (result {r}); STATUSTEXT: {self.statustexts[-5:]}")
        self.wait_for(lambda: self.armed, timeout, "the armed heartbeat")

    def disarm(self, force: bool = True, timeout: float = 10.0) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0, timeout=timeout)
        self.wait_for(lambda: not self.armed, timeout, "the disarmed heartbeat")

    def air_start(self, throttle_pwm: int, settle_s: float = 5.0, mode: str = "FBWA", channel: int = 3) -> None:
        """Arm in flight: ``mode`` (FBWA: wings and pitch level on the sticks' centre) with the throttle
        stick held at ``throttle_pwm`` (RC override on ``channel``), arm, then fly ``settle_s`` simulated
        seconds. An air-started JSON physics holds its trim until the throttle is live, so this lets
        ArduPlane's loops settle before a mode such as AUTO or FBWB takes over (arming straight into
        AUTO leaves the throttle suppressed for seconds while ArduPlane decides it is flying, and the
        aircraft dives). The throttle override stays on: call ``rc_override`` to change it."""
        self.set_mode(mode)
        self.rc_override({channel: int(throttle_pwm)})
        self.arm()
        self.run_for(settle_s)

    def set_servo(self, channel: int, pwm: int, timeout: float = 10.0) -> int:
        """MAV_CMD_DO_SET_SERVO (ArduPlane moves channels whose SERVOn_FUNCTION is 0 or 1)."""
        return self.command(mavlink.MAV_CMD_DO_SET_SERVO, channel, pwm, timeout=timeout)

    def set_servos(self, pwm: dict[int, int], timeout: float = 10.0) -> list[int]:
        """Several DO_SET_SERVO at once: all sent back to back, then all acknowledgements awaited (so the
        channels move together, within one of ArduPlane's loops, instead of one round trip apart).
        Returns the results in the order given."""
        cmd = mavlink.MAV_CMD_DO_SET_SERVO
        acks: list[int] = []

        def take(m):
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                acks.append(int(m.result))

        with self._cond:
            self._listeners.append(take)
        try:
            for ch, v in pwm.items():
                self.send("command_long", 1, 1, cmd, 0, ch, v, 0, 0, 0, 0, 0)
            self.wait_for(lambda: len(acks) >= len(pwm), timeout, f"{len(pwm)} DO_SET_SERVO acknowledgements")
        finally:
            with self._cond:
                self._listeners.remove(take)
        return acks[:len(pwm)]

    def rc_override(self, channels: dict[int, int] | None) -> None:
        """Hold RC channels (1..18) at these PWM values until changed; None or {} releases them. Resent
        by the reader thread on the vehicle's clock (RC_OVERRIDE_TIME runs on simulation time)."""
        with self._cond:
            self._rc = dict(channels or {})
            self._rc_sent_ms = -1e9
        self._send_rc()

    def _send_rc(self) -> None:
        # channels not held: 0 = release (1-8) or ignore (9-18); an empty override releases 1-8 at once
        vals = [int(self._rc.get(i, 0)) for i in range(1, 19)]
        self.send("rc_channels_override", 1, 1, *vals)
        self._rc_sent_ms = self.boot_ms
        self._rc_sent_wall = time.monotonic()

    def _resend_rc(self) -> None:
        if not self._rc:
            return
        if (self.boot_ms - self._rc_sent_ms >= RC_RESEND_SIM_S * 1000
                or time.monotonic() - self._rc_sent_wall >= max(RC_RESEND_WALL_S, RC_RESEND_SIM_S / self.speedup)):
            self._send_rc()

    # ------------------------------------------------------------------ missions
    def upload_mission(self, waypoints: Sequence[tuple[float, float, float]], timeout: float = 20.0,
                       relative: bool = False) -> None:
        """Replace the mission: item 0 = home (ArduPilot's convention), then NAV_WAYPOINTs at
        (lat, lon, alt AMSL m), MAV_FRAME_GLOBAL (``relative=True``: altitudes above ArduPlane's home,
        MAV_FRAME_GLOBAL_RELATIVE_ALT). Waits for MISSION_ACK accepted."""
        frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative else mavlink.MAV_FRAME_GLOBAL
        items = [(self.home[0], self.home[1], self.home[2], mavlink.MAV_FRAME_GLOBAL)]
        items += [(la, lo, al, frame) for la, lo, al in waypoints]
        n_ack = self.count("MISSION_ACK")
        self.send("mission_count", 1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        deadline = time.monotonic() + timeout
        sent_requests = 0
        while True:
            def pred(sent_requests=sent_requests):
                if self._count.get("MISSION_ACK", 0) > n_ack:
                    return ("ack", self._latest["MISSION_ACK"])
                tot = self._count.get("MISSION_REQUEST", 0) + self._count.get("MISSION_REQUEST_INT", 0)
                if tot > sent_requests:
                    r = max((self._latest.get("MISSION_REQUEST"), self._latest.get("MISSION_REQUEST_INT")),
                            key=lambda x: -1 if x is None else x._timestamp)
                    return ("req", r)
                return None

            kind, m = self.wait_for(pred, max(0.1, deadline - time.monotonic()), "mission upload")
            if kind == "ack":
                if m.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise self._fail(f"mission rejected: MISSION_ACK type {m.type}")
                return
            sent_requests = self._count.get("MISSION_REQUEST", 0) + self._count.get("MISSION_REQUEST_INT", 0)
            s = m.seq
            if not 0 <= s < len(items):
                raise self._fail(f"ArduPlane asked for mission item {s} of {len(items)}")
            la, lo, al, frame = items[s]
            self.send("mission_item_int", 1, 1, s, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                      int(round(la * 1e7)), int(round(lo * 1e7)), float(al), mavlink.MAV_MISSION_TYPE_MISSION)

    def set_current_waypoint(self, seq: int) -> None:
        self.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq)

    # ------------------------------------------------------------------ logs and lifetime
    def logs(self) -> list[Path]:
        """ArduPlane's DataFlash logs in ``workdir/logs`` (oldest first)."""
        d = self.workdir / "logs"
        return sorted(d.glob("*.BIN"), key=lambda p: (p.stat().st_mtime, p.name)) if d.is_dir() else []

    def newest_log(self) -> Path | None:
        logs = self.logs()
        return logs[-1] if logs else None

    def stop(self, disarm: bool = True) -> int | None:
        """Disarm (closes the DataFlash log), close the link, end the process and wait for its port.
        Returns its exit code (None if it never started). Idempotent."""
        if self.conn is not None and disarm and self.proc is not None and self.proc.poll() is None:
            try:
                if self.armed:
                    self.rc_override(None)
                    self.disarm(timeout=5.0)
                    # let the logger's writer finish the DataFlash file (it stops logging at disarm)
                    deadline = time.monotonic() + 1.0
                    self.run_for(1.0, timeout=5.0)
                    time.sleep(max(0.0, deadline - time.monotonic()))
            except Exception:  # noqa: BLE001 - stopping anyway
                pass
        self._stopping.set()
        if self._reader is not None:
            self._reader.join(timeout=2.0)
            self._reader = None
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:  # noqa: BLE001
                pass
            self.conn = None
        rc = None
        if self.proc is not None:
            if self.proc.poll() is None:
                try:
                    os.killpg(self.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                try:
                    self.proc.wait(STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    try:
                        os.killpg(self.proc.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    self.proc.wait(10.0)
            rc = self.proc.returncode
            deadline = time.monotonic() + 10.0
            while not port_free(self.port) and time.monotonic() < deadline:
                time.sleep(0.1)
        if self._out is not None:
            self._out.close()
            self._out = None
        return rc

    def __enter__(self) -> ArduPlane:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


__all__ = ["ArduPlane", "ArduPlaneError", "ArduPlaneNotFound", "find_arduplane", "straight_mission",
           "offset_position", "port_free", "free_instance", "HOME", "JSON_PORT"]

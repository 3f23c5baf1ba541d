"""ArduPilot's SITL JSON physics backend: a real ArduPlane (``--model JSON:127.0.0.1``) flies the
perchlink model. The physics is the same :class:`~perchlink.simulation.simulator.FlightCore` as the
standalone SITL, stepped in lockstep by ArduPilot's servo packets.

::

    from perchlink.dynamics import load_model
    from perchlink.sitl.ardupilot import JsonBackend

    JsonBackend(load_model(), port=9002, log="run.mcap").run()          # blocking
    with JsonBackend(model).background() as be: ...                     # a thread, for scripts/tests

Protocol (ArduPilot's libraries/SITL/SIM_JSON.cpp):

* ArduPilot sends, for every physics frame, a UDP packet ``<HHI16H``: magic 18458, frame_rate (Hz),
  frame_count, 16 PWM values (magic 29569 and ``<HHI32H`` with 32 values when SERVO_32_ENABLE is set).
* The physics answers each frame, to the address the packet came from, with one datagram
  ``"\\n" + compact JSON + "\\n"``: ``timestamp`` (s; the physics owns the clock, ArduPilot advances by
  its differences), ``imu.gyro`` [p, q, r] rad/s and ``imu.accel_body`` (specific force, body FRD,
  [0, 0, -9.81] level at rest), ``position`` [N, E, D] m and ``velocity`` [vN, vE, vD] m/s from
  home, ``attitude`` [roll, pitch, yaw] rad and ``airspeed`` (equivalent airspeed, m/s).
  ArduPilot's parser is strstr + sscanf: vectors are written ``[a,b,c]`` and no key is a prefix of
  an earlier one.
* A packet whose frame_count equals the last one is ArduPilot resending after a lost reply: it gets
  the last reply again and the physics does not step. A frame_count that goes back means ArduPilot
  restarted: the run starts again from the start trim at t = 0 (a ``restart`` event).
* Bad packets (wrong magic, wrong length, frame rate 0 or absurd) are counted and ignored; the state
  is kept.

Each frame advances the physics by 1/frame_rate s, in ``n`` equal FlightCore steps (``n`` = 1 unless
the frame rate is below ``min_physics_hz``).

**The loop** sends each reply before anything that need not delay it: the frame's contact and
aero-table events are checked and its MCAP messages written after the send, and then the next frame's
steps are computed ahead with the servo values as they are (ArduPlane's outputs change at its loop
rate, 50 Hz for the plane, so at SIM_RATE_HZ 200 most frames repeat the last values). A frame whose
servos give the same commands takes those steps (:meth:`FlightCore.adopt
<perchlink.simulation.simulator.FlightCore.adopt>`: the same floats as stepping then); any other frame
steps as it comes. All of it runs while ArduPlane computes its next frame, if ArduPlane runs on the
other core; if its next packet is already waiting (ArduPlane, woken by the reply, ran on this core), the
steps are not computed ahead (nothing would overlap them).

**Roll and yaw are held at 0**: the model is longitudinal (pitch plane). The aircraft flies north
from home at the altitude of the start trim. Meaningful ArduPlane modes: MANUAL, FBWA, FBWB/CRUISE
and AUTO on a straight track north; LOITER, RTL, GUIDED and turns need roll.

**Air start**: the model starts in flight at its start trim and *holds* it (attitude, speed and
altitude frozen, position moving along at the trim velocity, time running) until ArduPlane is armed
and flying it: the throttle channel above its ``pwm_min + LIVE_THROTTLE_US`` for ``LIVE_FRAMES``
frames in a row (disarmed, ArduPlane outputs the throttle minimum). Then the servo outputs drive the
actuators. ``start_free=True`` skips the hold (the servos drive the model from the first frame).

**Servo mapping** (:class:`ServoMap`, in :mod:`perchlink.geometry.servo_map`, shared with the log
reader): which output channel drives which actuator, with its PWM range, trim and sign; several
channels on one actuator are averaged (a V-tail's two ruddervators give the symmetric elevator;
their difference is rudder, and yaw is held). A channel reading PWM 0
(not output by ArduPilot) leaves its actuator where it is. Read from ``--servo-map FILE`` or from an
``[ardupilot]`` table in the aircraft file (the same format: docs/sitl.md, sim/aircraft/README.md);
else, for a shipped aircraft, ``sim/ardupilot/<stem>_servos.toml`` (the ARES-C: V-tail on 2 and 4);
else :func:`default_servo_map` (elevator 2, throttle 3, morph on 9, 10, 11).
"""

from __future__ import annotations

import copy
import json
import math
import os
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..dynamics.contact import ContactMonitor
from ..dynamics.environment import isa
from ..errors import InputError
from ..geometry.servo_map import (  # noqa: F401 (re-exported)
    DEFAULT_FUNCTIONS,
    SHIPPED_DIR,
    ServoChannel,
    ServoMap,
    aircraft_servo_map,
    default_servo_map,
    load_servo_map,
    parse_servo_map,
    resolve_servo_map,
    shipped_servo_map_path,
)
from ..simulation.scenario import Scenario
from ..simulation.simulator import FlightCore, scenario_contact, trim_state
from .events import PhysicsEvents

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 9002
MAGIC_16, MAGIC_32 = 18458, 29569
PACKET_16 = struct.Struct("<HHI16H")
PACKET_32 = struct.Struct("<HHI32H")
MAX_FRAME_RATE = 20000
#: The physics steps at least this often (more steps per frame at lower frame rates).
MIN_PHYSICS_HZ = 200.0
#: Air start: the throttle is live once above its pwm_min by this many microseconds ...
LIVE_THROTTLE_US = 20
#: ... for this many frames in a row.
LIVE_FRAMES = 10
#: Log every k-th frame so that /sim/state stays near this rate (Hz).
LOG_RATE_HZ = 100.0
#: perchlink's own MAVLink telemetry (``mavlink=``): its system id (ArduPlane is 1) and how often (wall s) its
#: sockets are read and its heartbeats checked (its streams are sent on simulation time, every frame).
MAVLINK_SYSTEM = 2
MAVLINK_POLL_S = 0.02
HELD_AXES = "roll and yaw are held at 0 (longitudinal model, flying north): meaningful ArduPlane modes are " \
            "MANUAL, FBWA, FBWB/CRUISE and AUTO on a straight track north"
RHO0 = isa(0.0)[0]


class BadPacket(ValueError):
    """A datagram that is not an ArduPilot servo packet (the reason is the message)."""


def parse_packet(data: bytes) -> tuple[int, int, tuple[int, ...]]:
    """(frame_rate, frame_count, pwm values) of a servo packet; raises :class:`BadPacket`."""
    s = _BY_SIZE.get(len(data))
    if s is not None:  # one unpack for a good packet (the checks below give the reason for a bad one)
        v = s[0].unpack(data)
        if v[0] == s[1] and 1 <= v[1] <= MAX_FRAME_RATE:
            return v[1], v[2], v[3:]
    if len(data) < 2:
        raise BadPacket(f"short packet ({len(data)} bytes)")
    magic = struct.unpack_from("<H", data)[0]
    if magic == MAGIC_16:
        s = PACKET_16
    elif magic == MAGIC_32:
        s = PACKET_32
    else:
        raise BadPacket(f"wrong magic {magic}")
    if len(data) != s.size:
        raise BadPacket(f"{len(data)} bytes for magic {magic} (expected {s.size})")
    v = s.unpack(data)
    rate, count = v[1], v[2]
    if not 1 <= rate <= MAX_FRAME_RATE:
        raise BadPacket(f"frame rate {rate} Hz outside 1..{MAX_FRAME_RATE}")
    return rate, count, v[3:]


_BY_SIZE = {PACKET_16.size: (PACKET_16, MAGIC_16), PACKET_32.size: (PACKET_32, MAGIC_32)}


def pack_packet(frame_rate: int, frame_count: int, pwm, channels: int = 16) -> bytes:
    """A servo packet as ArduPilot sends it (for tests and fake peers)."""
    vals = list(pwm) + [0] * (channels - len(pwm))
    if channels == 16:
        return PACKET_16.pack(MAGIC_16, frame_rate, frame_count, *vals)
    if channels == 32:
        return PACKET_32.pack(MAGIC_32, frame_rate, frame_count, *vals)
    raise ValueError("channels must be 16 or 32")


_REPLY = ('\n{"timestamp":%.12g,"imu":{"gyro":[%.9g,%.9g,%.9g],"accel_body":[%.9g,%.9g,%.9g]},'
          '"position":[%.12g,%.12g,%.12g],"velocity":[%.9g,%.9g,%.9g],"attitude":[%.9g,%.9g,%.9g],'
          '"airspeed":%.9g}\n')


def encode_reply(timestamp: float, gyro, accel_body, position, velocity, attitude, airspeed: float) -> bytes:
    """The reply datagram: newline, compact JSON in a fixed key order, newline. Numbers with 9
    significant digits (ArduPilot reads them into floats), 12 for the clock and the position (doubles).
    Not finite: ValueError (ArduPilot's parser would read garbage)."""
    vals = (timestamp, *gyro, *accel_body, *position, *velocity, *attitude, airspeed)
    if not all(map(math.isfinite, vals)):
        raise ValueError(f"reply values not finite: {vals}")
    return (_REPLY % vals).encode()


#: :data:`_REPLY` with the held axes (roll, yaw, east) written as the 0 that ``%.9g`` gives for 0.0.
_REPLY_LON = ('\n{"timestamp":%.12g,"imu":{"gyro":[0,%.9g,0],"accel_body":[%.9g,0,%.9g]},'
              '"position":[%.12g,0,%.12g],"velocity":[%.9g,0,%.9g],"attitude":[0,%.9g,0],'
              '"airspeed":%.9g}\n').encode()


def encode_longitudinal(timestamp: float, q: float, ax: float, az: float, north: float, down: float, vn: float,
                        vd: float, theta: float, airspeed: float) -> bytes:
    """:func:`encode_reply` of a pitch-plane state (p = r = 0, no lateral force, east = 0, roll = yaw = 0):
    the same bytes, fewer numbers to format (the backend's reply, every frame)."""
    vals = (timestamp, q, ax, az, north, down, vn, vd, theta, airspeed)
    if not math.isfinite(sum(vals)) and not all(map(math.isfinite, vals)):  # a finite sum: all finite
        raise ValueError(f"reply values not finite: {vals}")
    return _REPLY_LON % vals


# ------------------------------------------------------------------ servo mapping
# The map is plain airframe data, shared with the log reader: perchlink.geometry.servo_map.

# ------------------------------------------------------------------ the backend

@dataclass
class JsonStats:
    frames: int = 0
    duplicates: int = 0
    restarts: int = 0
    skipped_frames: int = 0
    bad_packets: int = 0
    bad_reasons: dict[str, int] = field(default_factory=dict)
    replies: int = 0
    sim_time: float = 0.0
    wall_time: float = 0.0
    physics_s: float = 0.0  # wall time from a packet in to its reply sent (the physics on the frame's path)
    free_frames: int = 0  # frames flown free (after the air-start hold), and their handling time
    free_physics_s: float = 0.0
    after_s: float = 0.0  # wall time after the replies (MCAP logging, stepping ahead), while ArduPilot computes
    lookahead_hits: int = 0  # frames whose steps were already computed while waiting (the servos held)
    lookahead_misses: int = 0
    lookahead_skipped: int = 0  # frames not stepped ahead: the next packet was already waiting
    free_reply_s: float = 0.0  # of free_physics_s: packet in -> reply ready (before the sendto)
    send_s: float = 0.0  # of physics_s: the sendto calls (the kernel's loopback delivery; the wall time can
    #                      include ArduPlane running on this core once woken)
    frame_rate: int = 0
    contact_events: int = 0  # touchdown, crash, perch capture... (the log has each)
    released_at: float | None = None
    halted: str | None = None

    @property
    def time_per_frame_us(self) -> float:
        return 1e6 * self.physics_s / self.frames if self.frames else 0.0

    @property
    def free_time_per_frame_us(self) -> float:
        return 1e6 * self.free_physics_s / self.free_frames if self.free_frames else 0.0

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items()}
        d.update(time_per_frame_us=self.time_per_frame_us, free_time_per_frame_us=self.free_time_per_frame_us,
                 send_per_frame_us=1e6 * self.send_s / self.frames if self.frames else 0.0,
                 after_per_frame_us=1e6 * self.after_s / self.frames if self.frames else 0.0,
                 free_reply_per_frame_us=1e6 * self.free_reply_s / self.free_frames if self.free_frames else 0.0,
                 realtime_factor=self.realtime_factor)
        return d

    @property
    def realtime_factor(self) -> float:
        return self.sim_time / self.wall_time if self.wall_time > 0 else 0.0

    def summary(self) -> str:
        bad = ", ".join(f"{k}: {v}" for k, v in sorted(self.bad_reasons.items()))
        return (f"{self.frames} frames at {self.frame_rate} Hz, t = {self.sim_time:.3f} s simulated in "
                f"{self.wall_time:.2f} s ({self.realtime_factor:.2f}x); physics {self.time_per_frame_us:.1f} us per "
                f"frame ({self.free_time_per_frame_us:.1f} flying free); {self.duplicates} duplicates, "
                f"{self.restarts} restarts, {self.skipped_frames} frame-count gaps, {self.bad_packets} bad packets"
                + (f" ({bad})" if bad else "")
                + ("" if self.released_at is None else f"; flown free from t = {self.released_at:.3f} s")
                + (f"; {self.lookahead_hits} frames stepped ahead" if self.lookahead_hits else "")
                + (f", {self.lookahead_skipped} not (the next packet already waiting)" if self.lookahead_skipped
                   else "")
                + ("" if self.halted is None else f"; HALTED: {self.halted}"))


class JsonBackend:
    """The physics side of ArduPilot's JSON SITL (see the module docstring).

    ``model``: a FlightModel (shallow-copied); ``scenario``: start point and environment (as the
    standalone SITL, default: the shipped cruise trim); ``servo_map``: a :class:`ServoMap` or a file
    (default: :func:`resolve_servo_map`); ``start_free``: no air-start hold; ``log``: an MCAP path
    (or ``recorder``: a Recorder) for /sim/state, /sim/command, /sim/event; ``port=0`` binds any free
    port (see :attr:`address`); ``start``: (TrimPoint, altitude m) instead of a scenario's start.
    ``mavlink``: ground-station links (``udpout:HOST:PORT`` ...) for perchlink's own telemetry of the
    physics (the truth, as the standalone SITL streams it) as MAVLink system ``mavlink_system``
    (default 2: ArduPlane is system 1): an observer, which refuses commands (ArduPlane is the vehicle).
    """

    def __init__(self, model, *, scenario: Scenario | str | Path | None = None, host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT, servo_map: ServoMap | str | Path | None = None, start_free: bool = False,
                 log: str | Path | None = None, recorder=None, min_physics_hz: float = MIN_PHYSICS_HZ,
                 log_rate_hz: float = LOG_RATE_HZ, live_frames: int = LIVE_FRAMES, start=None,
                 mavlink: list[str] | str | None = None, mavlink_system: int = MAVLINK_SYSTEM):
        from .server import initial_point

        self.model = copy.copy(model)
        if start is not None:  # (TrimPoint, altitude): an explicit start instead of a scenario's
            (self.trim0, self.altitude0), self.scenario = start, None
            if not self.trim0.trimmable:
                raise InputError(f"the start point is not trimmable: {self.trim0.status}")
        else:
            self.trim0, self.altitude0, self.scenario = initial_point(self.model, scenario)
        if self.scenario is not None:
            self.model.env = self.scenario.environment
        # the ground (the scenario's, or the field at altitude 0) and the scenario's perch, as in the
        # standalone SITL: contact loads in the one right-hand side, their events after every frame
        self.model.contact = scenario_contact(self.model, self.scenario)
        self.monitor = ContactMonitor(self.model.contact) if self.model.contact is not None else None
        self.events = PhysicsEvents(self.model, self.monitor, event=self.event, halt=self._crash,  # sitl/events.py
                                    statustext=self._statustext)
        self.servo_map = resolve_servo_map(self.model.aircraft, servo_map)
        self.start_free = bool(start_free)
        self.min_physics_hz = float(min_physics_hz)
        self.log_rate_hz = float(log_rate_hz)
        self.live_frames = max(int(live_frames), 1)
        self.stats = JsonStats()
        self._eas_env = self._eas_k = None
        self.core: FlightCore | None = None
        self._frame_rate = 0
        self._steps_per_frame = 1
        self._reset_state()
        self._own_recorder = False
        self.log_path = Path(log) if log is not None else None
        if recorder is None and log is not None:
            from ..recording import Recorder
            from ..simulation.run import run_metadata

            meta, att = run_metadata(self.model, self.scenario, kind="sitl --ardupilot",
                                     extra={"start_free": self.start_free})
            meta["sitl"] = {"backend": "ardupilot-json", "start_free": str(self.start_free),
                            "trim": json.dumps(self.trim0.as_record()), "servo_map": self.servo_map.describe(),
                            "held": HELD_AXES, "scenario": self.scenario.name if self.scenario is not None else ""}
            recorder = Recorder.mcap(log, metadata=meta, attachments=att, aircraft=self.model.aircraft)
            self._own_recorder = True
        self.recorder = recorder
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError as e:
            self.sock.close()
            if self._own_recorder:
                recorder.close()
            raise InputError(f"cannot bind UDP {host}:{port} for ArduPilot's JSON packets: {e}") from None
        _receive_timeout(self.sock, 0.05)  # stop() is seen within 50 ms
        self._stop = threading.Event()
        self.ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._closed = False
        self.peer: tuple[str, int] | None = None
        self.mavlink = None
        self._mav_next = self._mav_tick = 0.0  # wall clock: next socket read, next once-a-second tick
        if mavlink:
            from .adapter import MavlinkAdapter

            try:
                self.mavlink = MavlinkAdapter(self.core, gcs=[mavlink] if isinstance(mavlink, str) else list(mavlink),
                                              field_elevation=self.model.env.altitude_m, system_id=mavlink_system,
                                              observer=True)
            except Exception:
                self.sock.close()
                if self._own_recorder:
                    recorder.close()
                raise
        self.event("phase", "start: " + self.describe())

    # ------------------------------------------------------------------ state
    def _reset_state(self) -> None:
        """The start trim at t = 0, held (unless start_free); the frame bookkeeping cleared."""
        tp = self.trim0
        if getattr(self, "monitor", None) is not None:
            self.monitor.reset()  # lets go of a perch, back in the air
        rate = (self._frame_rate * self._steps_per_frame) or 1200.0
        self.core = FlightCore(self.model, tp, altitude=self.altitude0, rate_hz=rate)
        self._y_trim = trim_state(tp, self.altitude0)
        self._act_trim = self.core.act.copy()
        self.held = not self.start_free
        self._live_count = 0
        self.last_count: int | None = None
        self.last_reply: bytes | None = None
        self._last_cmd: dict[str, float] = {}
        self._cmds_applied = None
        self._cmd_due: tuple[float, dict] | None = None
        self._log_due = False
        self._ahead = None
        self._check_due = False
        self._frames_since_log = 0
        self._pwm_seen = None
        self.halted: str | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def describe(self) -> str:
        tp = self.trim0
        return (f"perchlink sitl --ardupilot: {self.model.aircraft.name} at V {tp.V:.2f} m/s (EAS "
                f"{tp.V * math.sqrt(self.model.env.density(-self.altitude0) / RHO0):.2f}), alpha "
                f"{math.degrees(tp.alpha):.2f} deg, {self.altitude0:g} m; "
                + ("starts free" if self.start_free else "air start: holds the trim until ArduPlane's throttle "
                   f"is live ({LIVE_THROTTLE_US} us above its minimum for {self.live_frames} frames)")
                + f"; {HELD_AXES}; {self.servo_map.describe()}"
                + (f"; perchlink's telemetry of the physics as MAVLink system {self.mavlink.system_id} on "
                   + ", ".join(self.mavlink.describe()) if self.mavlink is not None else ""))

    def event(self, kind: str, text: str, **fields) -> None:
        if self._cmd_due is not None:  # in the order things happened
            self._write_commands()
        if self.recorder is not None:
            try:
                self.recorder.event(self.core.t, kind, text, **fields)
            except Exception:  # noqa: BLE001 - never stop the physics for the log
                pass

    def _set_rate(self, frame_rate: int) -> None:
        """Frame rate from the packet: the step is 1/(frame_rate n) with n steps per frame."""
        n = max(1, math.ceil(self.min_physics_hz / frame_rate))
        core = self.core
        core.t0, core.steps = core.t, 0
        core.dt = 1.0 / (frame_rate * n)
        self._frame_rate, self._steps_per_frame = frame_rate, n
        self.stats.frame_rate = frame_rate
        self._log_every = max(1, round(frame_rate / self.log_rate_hz))
        # ArduPilot moves its frame rate toward SIM_RATE_HZ by 1 Hz per frame: one event per second at most
        last = getattr(self, "_rate_event_t", None)
        if last is None or core.t - last >= 1.0 or core.t < last:
            self._rate_event_t = core.t
            self.event("rate", f"frame rate {frame_rate} Hz: {n} physics step(s) of {core.dt * 1e3:.3f} ms per frame")

    # ------------------------------------------------------------------ one packet
    def handle(self, data: bytes, *, defer: bool = False) -> bytes | None:
        """One datagram from ArduPilot -> the reply to send back (None: a bad packet, ignored).

        ``defer``: leave the frame's MCAP messages for :meth:`after_reply` (the loop sends the reply
        first: ArduPilot computes its next frame meanwhile)."""
        try:
            rate, count, pwm = parse_packet(data)
        except BadPacket as e:
            st = self.stats
            st.bad_packets += 1
            key = str(e).split(" (")[0].split(" for ")[0]
            key = "wrong magic" if key.startswith("wrong magic") else key
            key = "frame rate" if key.startswith("frame rate") else key
            key = "wrong length" if key.endswith("bytes") else key
            st.bad_reasons[key] = st.bad_reasons.get(key, 0) + 1
            if st.bad_packets in (1, 10, 100, 1000) or st.bad_packets % 10000 == 0:
                self.event("bad_packet", f"ignored: {e} ({st.bad_packets} so far)")
            return None
        if self.last_count is not None:
            if count == self.last_count and self.last_reply is not None:
                self.stats.duplicates += 1
                return self.last_reply
            if count < self.last_count:
                self.stats.restarts += 1
                self.event("restart", f"frame count went back ({self.last_count} -> {count}): ArduPilot restarted; "
                                      "the run starts again from the start trim")
                self._reset_state()
            elif count > self.last_count + 1:
                self.stats.skipped_frames += count - self.last_count - 1
        if rate != self._frame_rate:
            self._set_rate(rate)
        first = self.last_count is None
        self.last_count = count
        self._frame(pwm, advance=not first)
        self.last_reply = self._reply()
        self.stats.frames += 1
        self.stats.sim_time = self.core.t
        if not defer:
            if self._check_due:
                self._check_events()
            self._write_log()
        return self.last_reply

    def after_reply(self, next_waiting=None) -> None:
        """The work that need not delay a reply, done once it is sent: the frame's events and MCAP messages,
        then the next frame's steps computed ahead with the servos as they are (ArduPlane's outputs change
        at its loop rate, slower than the frame rate: most frames hold them), taken by the next frame if its
        servo values give the same commands (:meth:`FlightCore.adopt`: the same floats as stepping).

        ``next_waiting``: a callable telling whether the next packet is already here (then the steps are
        not computed ahead: the frame takes them at once, and a miss would be work thrown away). That is
        the case when ArduPilot, woken by the reply, ran on this process' core: the two then take turns on
        one CPU and stepping ahead saves nothing."""
        if self._check_due:
            self._check_events()
        self._write_log()
        if self.mavlink is not None:
            self._mavlink_tick()
        core = self.core
        if self.held or self.halted is not None or self.last_count is None:
            return
        ahead = self._ahead
        if ahead is not None and ahead[0][0] is core.y_list and ahead[0][3] == core.steps:
            return  # already ahead of this state (a duplicate frame)
        if next_waiting is not None and next_waiting():
            self._ahead = None
            self.stats.lookahead_skipped += 1
            return
        self._ahead = core.lookahead(self._steps_per_frame)

    def _mavlink_tick(self) -> None:
        """perchlink's own telemetry (``mavlink``): the streams due on simulation time every frame; the
        sockets read and the heartbeats due (each link's interval) every MAVLINK_POLL_S of wall time, the
        adapter's once-a-second bookkeeping once a second (as the standalone SITL's loop)."""
        a = self.mavlink
        if a.core is not self.core:  # ArduPilot restarted: a new core from t = 0, the streams from it
            a.core = self.core
            for link in a.links:
                for st in link.streams.values():
                    st[1] = 0.0
        try:
            a.emit_streams()
            now = time.perf_counter()
            if now >= self._mav_next:
                a.poll(now + 0.001)
                a.heartbeats_due(now)
                if now >= self._mav_tick:
                    self._mav_tick = now + 1.0
                    a.second_tick()
                self._mav_next = now + MAVLINK_POLL_S
        except OSError:  # a ground station gone: the physics goes on
            pass

    def _write_commands(self) -> None:
        (t, p), self._cmd_due = self._cmd_due, None
        if self.recorder is not None:
            try:
                self.recorder.command(t, p)
            except Exception:  # noqa: BLE001
                pass

    def _write_log(self) -> None:
        if self._cmd_due is not None:
            self._write_commands()
        if self._log_due and self.recorder is not None:
            self._log_due = False
            core = self.core
            try:
                self.recorder.state(core.t, core.record())
            except Exception as e:  # noqa: BLE001 - e.g. a full disk: fly on without the log
                self.recorder = None
                self.stats.halted = self.stats.halted or None
                print(f"perchlink sitl --ardupilot: logging stopped: {type(e).__name__}: {e}")

    def _frame(self, pwm, advance: bool) -> None:
        core = self.core
        if self.held:
            thr = self.servo_map.throttle
            live = thr is not None and thr.channel <= len(pwm) and pwm[thr.channel - 1] > thr.pwm_min + LIVE_THROTTLE_US
            self._live_count = self._live_count + 1 if live else 0
            if self._live_count >= self.live_frames:
                self.held = False
                self.stats.released_at = core.t
                self.event("phase", f"released at t = {core.t:.3f} s: ArduPlane's throttle is live (PWM "
                                    f"{pwm[thr.channel - 1]} us for {self._live_count} frames); the model flies free")
        if self.halted is not None or not advance:
            if advance:
                core.steps += self._steps_per_frame
                core.t = core.t0 + core.steps * core.dt
            return
        if self.held:
            n = self._steps_per_frame
            x = core.y_list[4] + n * core.dt * (self._y_trim[0] * math.cos(self._y_trim[3])
                                                + self._y_trim[1] * math.sin(self._y_trim[3]))
            y = self._y_trim.tolist()
            y[4] = x
            core.y = y
            core.steps += n
            core.t = core.t0 + core.steps * core.dt
        else:
            if pwm == self._pwm_seen:  # the servos as in the last frame: their commands are applied (and logged)
                cmds = self._cmds_applied
            else:
                self._pwm_seen = pwm
                cmds = self.servo_map.commands(pwm)  # the same dict object for the same PWM values
            if cmds is not self._cmds_applied:  # else the commands are already applied (and logged)
                self._cmds_applied = cmds
                changed = {}
                for name, v in cmds.items():
                    k = core.index[name]
                    v = min(max(v, core.lo[k]), core.hi[k])
                    core.cmd[k] = v
                    if abs(v - self._last_cmd.get(name, math.inf)) > 1e-9:
                        changed[name] = v
                if changed and self.recorder is not None:
                    self._last_cmd.update(changed)
                    if self._cmd_due is not None:
                        self._write_commands()
                    p = dict(changed)
                    p["source"] = "ardupilot"
                    self._cmd_due = (core.t, p)  # written after the reply (_write_log)
            try:
                n = self._steps_per_frame
                if core.adopt(self._ahead, n):
                    self.stats.lookahead_hits += 1
                else:
                    if self._ahead is not None:
                        self.stats.lookahead_misses += 1
                    for _ in range(n):
                        core.step()
                self._ahead = None
                y = core.y_list
                if not math.isfinite(sum(y)) and not all(map(math.isfinite, y)):  # (a finite sum: all finite)
                    raise FloatingPointError("the state is no longer finite")
            except (FloatingPointError, ValueError, ZeroDivisionError, OverflowError) as e:
                self.halted = self.stats.halted = str(e)
                self.event("error", f"physics stopped at t = {core.t:.3f} s: {e}; the state is frozen")
                return
            self._check_due = True  # its contact and aero-table events: after the reply (_check_events)

    def _check_events(self) -> None:
        """The events of the frame's steps (contact, aero table: the standalone SITL's code, sitl/events.py),
        checked once the reply is sent (before the next frame's steps, so a crash still freezes the next
        frame on): they only log, send a STATUSTEXT or halt."""
        self._check_due = False
        self.events.check(self.core)
        self.stats.contact_events = self.events.contact_events

    def _crash(self, text: str) -> None:
        """A crash freezes the state, as the standalone SITL's does."""
        self.halted = self.stats.halted = text
        self.event("error", f"physics stopped at t = {self.core.t:.3f} s: {text}; the state is frozen")
        self._statustext(f"physics stopped: {text}", 2)  # MAV_SEVERITY_CRITICAL

    def _statustext(self, text: str, severity: int) -> None:
        if self.mavlink is not None:  # perchlink's own telemetry (--out)
            self.mavlink.statustext(text[:150], severity)

    def _reply(self) -> bytes:
        core, m = self.core, self.model
        u, w, q, theta, x, z = core.y_list
        loads = core.loads  # the end-of-step evaluation: the next step's first RK4 stage reuses it
        mass = core.mass()[0]
        ct, st = math.cos(theta), math.sin(theta)
        env = m.env
        if env.constant_density:  # EAS / TAS: one density for the run (cached per environment)
            if self._eas_env is not env:
                self._eas_env, self._eas_k = env, math.sqrt(env.density(0.0) / RHO0)
            k = self._eas_k
        else:
            k = math.sqrt(env.density(z) / RHO0)
        reply = encode_longitudinal(core.t, q, loads.fx / mass, loads.fz / mass, x, z, u * ct + w * st,
                                    -u * st + w * ct, theta, loads.V * k)
        self._frames_since_log += 1
        if self.recorder is not None and self._frames_since_log >= getattr(self, "_log_every", 1):
            self._frames_since_log = 0
            self._log_due = True  # written after the reply (_write_log)
        return reply

    # ------------------------------------------------------------------ the loop
    def run(self, duration: float | None = None, *, wall_timeout: float | None = None,
            idle_timeout: float | None = None) -> JsonStats:
        """Answer packets until ``duration`` simulated s, ``wall_timeout`` wall s, ``idle_timeout`` wall s
        without a packet (after the first), or :meth:`stop`. Closes the socket and the log at the end."""
        if self._closed:
            raise RuntimeError("this JsonBackend has already run; make a new one")
        clock = time.perf_counter
        start = last_rx = now = clock()
        wall_end = None if wall_timeout is None else start + wall_timeout
        self.ready.set()
        sock, st, stop, handle, after = self.sock, self.stats, self._stop, self.handle, self.after_reply
        waiting = _readable(sock)
        try:
            while not stop.is_set():  # four clock reads per frame: packet in, reply ready, sent, after done
                if wall_end is not None and now >= wall_end:
                    break
                if duration is not None and self.core.t >= duration - 0.5 * self.core.dt:
                    break
                if idle_timeout is not None and st.frames and now - last_rx > idle_timeout:
                    break
                try:
                    data, addr = sock.recvfrom(4096)
                except (TimeoutError, BlockingIOError):  # the receive timeout: nothing came
                    now = clock()
                    continue
                except OSError:
                    if stop.is_set():
                        break
                    now = clock()
                    continue
                t0 = last_rx = clock()
                reply = handle(data, defer=True)
                if reply is not None:
                    self.peer = addr
                    t1 = clock()
                    try:
                        sock.sendto(reply, addr)
                        st.replies += 1
                    except OSError:
                        pass
                    t2 = clock()
                    st.send_s += t2 - t1
                    if not self.held:
                        st.free_reply_s += t1 - t0
                else:
                    t2 = clock()
                dt = t2 - t0
                st.physics_s += dt
                if not self.held:
                    st.free_frames += 1
                    st.free_physics_s += dt
                after(waiting)
                now = clock()
                st.after_s += now - t2
        finally:
            st.wall_time = clock() - start
            st.sim_time = self.core.t
            self.close()
        return st

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._check_due:  # a frame handled with defer=True and no after_reply
            self._check_events()
        self._write_log()
        self.event("phase", "stop: " + self.stats.summary())
        try:
            self.sock.close()
        except OSError:
            pass
        if self.mavlink is not None:
            self.mavlink.close()
        if self._own_recorder and self.recorder is not None:
            self.recorder.close()

    def background(self, duration: float | None = None, *, wall_timeout: float | None = None):
        """Run in a daemon thread for the ``with`` block; stop, join and re-raise its error at the end."""
        from .server import run_in_background

        return run_in_background(self, "perchlink-ardupilot-json", duration, wall_timeout)


def _readable(sock):
    """A callable: is a datagram waiting on ``sock`` (a poll without waiting; select where poll is missing)."""
    if hasattr(select, "poll"):
        p = select.poll()
        p.register(sock, select.POLLIN)
        poll = p.poll
        return lambda: bool(poll(0))
    return lambda: bool(select.select([sock], [], [], 0)[0])


def _receive_timeout(sock: socket.socket, seconds: float) -> None:
    """A receive timeout the kernel keeps (SO_RCVTIMEO) on a blocking socket: one system call per receive
    and per send. (``settimeout`` makes Python poll before every recvfrom and every sendto: twice the
    system calls per frame.) Where SO_RCVTIMEO is not a timeval (Windows), ``settimeout``."""
    if os.name == "posix":
        try:
            sock.settimeout(None)
            sec = int(seconds)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                            struct.pack("ll", sec, int(round((seconds - sec) * 1e6))))
            return
        except (OSError, struct.error):
            pass
    sock.settimeout(seconds)


def parse_host_port(text: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT``, ``PORT`` or None (the default 127.0.0.1:9002)."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    try:
        p = int(port)
    except ValueError:
        raise InputError(f"--ardupilot '{text}': expected HOST:PORT (e.g. 127.0.0.1:9002)") from None
    if not 0 <= p <= 65535:
        raise InputError(f"--ardupilot '{text}': port {p} outside 0..65535")
    return host or DEFAULT_HOST, p


def decode_reply(data: bytes) -> dict:
    """A reply datagram back to a dict (for tests and tools): strict about the framing."""
    if not (data.startswith(b"\n") and data.endswith(b"\n")):
        raise ValueError("a reply is newline + JSON + newline")
    return json.loads(data[1:-1])


__all__ = ["JsonBackend", "JsonStats", "ServoMap", "ServoChannel", "BadPacket", "parse_packet", "pack_packet",
           "encode_reply", "decode_reply", "default_servo_map", "load_servo_map", "resolve_servo_map",
           "parse_host_port", "HELD_AXES", "MAGIC_16", "MAGIC_32"]


# ------------------------------------------------------------------ ArduPlane parameters

#: The SITL-only settings the pitfalls call for (docs/sitl.md): an airspeed sensor that reads the
#: physics' airspeed without a boot calibration (which would absorb the dynamic pressure of an air
#: start), the simulator's own AHRS instead of an EKF, no arming checks, no failsafes, V-tail mixing at
#: and the frame rate the physics is stepped at.
SITL_PARAMS = {"ARSPD_TYPE": 100, "ARSPD_USE": 1, "ARSPD_SKIP_CAL": 1, "ARSPD_OFFSET": 0, "ARSPD_AUTOCAL": 0,
               "AHRS_EKF_TYPE": 10, "ARMING_CHECK": 0, "THR_FAILSAFE": 0, "FS_GCS_ENABL": 0, "FS_LONG_ACTN": 0,
               "FS_SHORT_ACTN": 0, "SIM_RATE_HZ": 200, "LOG_DISARMED": 0}
#: Throttle ceiling of the fastest level trim that sets AIRSPEED_MAX.
MAX_SPEED_THROTTLE = 0.8
#: Angle of attack (deg) of the slow level trim that sets AIRSPEED_MIN (well inside the linear range).
MIN_SPEED_ALPHA_DEG = 8.0


def eas(model, V: float, altitude: float) -> float:
    """Equivalent airspeed of a true airspeed at an altitude above the model's field."""
    return V * math.sqrt(model.env.density(-altitude) / RHO0)


def arduplane_params(model, trim0, altitude: float, servo_map: ServoMap) -> list[tuple[str, float, str]]:
    """(name, value, comment) lines of an ArduPlane parameter file for this model: airspeeds and
    trim throttle from perchlink's trim, servo functions/ranges from the map, the SITL settings."""
    from ..dynamics.trim import trim

    out: list[tuple[str, float, str]] = []
    cruise = eas(model, trim0.V, altitude)
    out.append(("AIRSPEED_CRUISE", round(cruise, 2), f"EAS of the start trim (alpha {math.degrees(trim0.alpha):.2f} "
                                                     f"deg, V {trim0.V:.2f} m/s at {altitude:g} m)"))
    slow = trim(model, math.radians(MIN_SPEED_ALPHA_DEG), dict(trim0.config))
    if slow.trimmable:
        out.append(("AIRSPEED_MIN", math.ceil(eas(model, slow.V, altitude)),
                    f"level trim at alpha {MIN_SPEED_ALPHA_DEG:g} deg: V {slow.V:.2f} m/s, rounded up"))
    fast, a = None, trim0.alpha
    while a > trim0.alpha - math.radians(10):
        tp = trim(model, a, dict(trim0.config))
        if not tp.trimmable or tp.throttle > MAX_SPEED_THROTTLE:
            break
        fast, a = tp, a - math.radians(0.25)
    if fast is not None:
        out.append(("AIRSPEED_MAX", math.floor(eas(model, fast.V, altitude)),
                    f"fastest level trim with throttle <= {MAX_SPEED_THROTTLE:g}: V {fast.V:.2f} m/s, rounded down"))
    out.append(("TRIM_THROTTLE", round(100 * trim0.throttle), f"trim throttle {trim0.throttle:.3f}"))
    out += [("THR_MIN", 0, "throttle output 0..100 % = PWM min..max"), ("THR_MAX", 100, "")]
    for c in sorted(servo_map.channels, key=lambda c: c.channel):
        n = c.channel
        dflt = model.aircraft.actuators[c.actuator].default if c.actuator not in trim0.config \
            else trim0.config[c.actuator]
        # pass-through channels idle at the start position. Control surfaces keep their neutral PWM as
        # trim: log readers (perchlink compare on a DataFlash log) take SERVOn_TRIM as the undeflected
        # surface; ArduPlane's integrator finds the aircraft's trim deflection in flight
        trim_pwm = c.pwm(dflt) if c.function == 0 else c.pwm_trim
        out += [(f"SERVO{n}_FUNCTION", c.function, f"-> {c.actuator}"), (f"SERVO{n}_MIN", c.pwm_min, ""),
                (f"SERVO{n}_MAX", c.pwm_max, ""),
                (f"SERVO{n}_TRIM", trim_pwm, "PWM of the start position" if c.function == 0 else ""),
                (f"SERVO{n}_REVERSED", 0, "")]
    if {79, 80} & {c.function for c in servo_map.channels}:
        out.append(("MIXING_GAIN", 1.0, "V-tail: full elevator = full ruddervator travel (the default 0.5 halves it)"))
    if any(c.channel > 16 for c in servo_map.channels):
        out.append(("SERVO_32_ENABLE", 1, "channels above 16 in the map"))
    out += [(k, v, "SITL only") for k, v in SITL_PARAMS.items()]
    return out


def format_parm(lines: list[tuple[str, float, str]], header: str) -> str:
    text = "".join(f"# {h}\n" for h in header.splitlines())
    for name, v, comment in lines:
        val = f"{v:g}" if isinstance(v, float) else str(v)
        text += (f"{name:<20} {val:<8}" + (f" # {comment}" if comment else "")).rstrip() + "\n"
    return text


def read_parm(path: str | Path) -> dict[str, float]:
    """An ArduPilot parameter file (NAME VALUE per line, # comments, commas allowed) as a dict."""
    out = {}
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < 2:
            raise InputError(f"line {i}: expected NAME VALUE, got {line!r}", file=path)
        try:
            out[parts[0]] = float(parts[1])
        except ValueError:
            raise InputError(f"line {i}: {parts[1]!r} is not a number", file=path) from None
    return out

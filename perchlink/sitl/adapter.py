"""The MAVLink side of the SITL: one :class:`MavlinkAdapter` per simulated vehicle.

No physics here: the adapter reads a :class:`~perchlink.simulation.simulator.FlightCore` (its
records and actuator arrays) and writes to it only through ``FlightCore.set_command`` and its
documented limit/rate arrays. The loop that steps the physics is :mod:`perchlink.sitl.server`.

Wire: MAVLink 2, ardupilotmega dialect, system 1 component 1 (what ground stations expect).
Every received datagram is split into frames (one datagram never leaves a partial frame behind for
the next one), each frame is checked (framing, CRC, signature, replay) and counted; only then is it
decoded (HIL_ACTUATOR_CONTROLS by :mod:`.codec`, the rest by pymavlink) and dispatched. Everything
sent is framed by :mod:`.codec` (pymavlink's bytes in fewer steps). See docs/sitl.md for the mapping
of commands and parameters.

One module per concern; this one receives, dispatches and sends, and composes the rest:

- :mod:`.links`: UDP links and their peers, framing, counters;
- :mod:`.codec`: the MAVLink 2 framing of what is sent, the direct parse of the lockstep frame;
- :mod:`.signing`: the signing key and the check of received signatures;
- :mod:`.params`: the parameters and PARAM_SET;
- :mod:`.commands`: COMMAND_LONG/COMMAND_INT, actuator commands, lockstep frames;
- :mod:`.rc`: RC_CHANNELS_OVERRIDE, MANUAL_CONTROL and the RC failsafe;
- :mod:`.streams`: telemetry streams, HEARTBEAT, SYS_STATUS;
- :mod:`.modes`: the flight mode (HEARTBEAT custom_mode, AVAILABLE_MODES, CURRENT_MODE);
- :mod:`.telemetry`: the physics record -> MAVLink messages (shared with the batch simulator).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

from ..errors import InputError
from .codec import BadFrame, parse_hil_actuator_controls
from .commands import INT32_MAX, CommandsMixin
from .links import (
    COUNTERS,
    MAX_DATAGRAMS_PER_POLL,
    MAX_INBOX,
    MAX_PEERS,
    PEER_TIMEOUT_S,
    Counters,
    Link,
    parse_link,
    split_frames,
)
from .modes import ModesMixin
from .params import PARAM_PREFIX, Param, ParamsMixin, ParamStore, _param_id
from .rc import INT16_MAX, RcMixin
from .signing import SIGNING_EPOCH, SigningMixin, load_signing_key, signing_timestamp_now
from .streams import GCS_STREAMS, OFFBOARD_STREAMS, REQUESTABLE, STREAM_IDS, StreamsMixin
from .telemetry import (
    COMPONENT_ID,
    DEFAULT_HOME,
    DEFAULT_SERVOS,
    N_SERVOS,
    PWM_MAX,
    PWM_MIN,
    SYSTEM_ID,
    TelemetryEncoder,
    mavlink,
)


class MavlinkAdapter(ParamsMixin, CommandsMixin, RcMixin, StreamsMixin, ModesMixin, SigningMixin):
    """Everything MAVLink for one simulated vehicle.

    ``core``: the FlightCore the server steps; ``sensors``: a SensorModel (its levels are parameters);
    ``set_wind(wx, wz)``: changes the environment's constant wind; ``recorder``: optional
    :class:`perchlink.recording.Recorder`; ``signing_key``: 32 bytes, or None for no signing.
    ``lockstep``: HIL_ACTUATOR_CONTROLS on any link is then a lockstep frame (see docs/sitl.md).
    ``system_id``: the MAVLink system id it speaks as (default 1). ``observer``: telemetry only, for a
    physics another autopilot flies (``sitl --ardupilot --mavlink``): commands, RC, actuator controls
    and parameter changes are refused with the reason (queries and stream requests are answered).
    """

    def __init__(self, core, *, gcs: list[str] | tuple[str, ...] = ("udpout:127.0.0.1:14550",),
                 offboard: str | None = None, sensors=None, set_wind: Callable[[float, float], None] | None = None,
                 wind: tuple[float, float] = (0.0, 0.0), recorder=None, signing_key: bytes | None = None,
                 lockstep: bool = False, lock_steps: int = 1, home: tuple[float, float] = DEFAULT_HOME,
                 field_elevation: float = 0.0, speedup: float = 1.0, system_id: int = SYSTEM_ID,
                 observer: bool = False):
        if not 1 <= int(system_id) <= 255:
            raise InputError(f"MAVLink system id {system_id} is not in 1..255")
        self.system_id = int(system_id)
        self.observer = bool(observer)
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
                self.links.append(Link(f"gcs{k}" if len(gcs) > 1 else "gcs", spec, "gcs", k, self.counters,
                                       system_id=self.system_id))
            if offboard:
                self.links.append(Link("offboard", offboard, "offboard", len(gcs), self.counters,
                                       system_id=self.system_id))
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
        self._standard_mode_links: set[str] = set()  # links that asked for AVAILABLE_MODES / CURRENT_MODE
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

    def _handle_frame(self, link: Link, addr, frame: bytes, t_rx: float) -> bool:
        c = self.counters
        if frame[0] == 0xFD and frame[2] & ~0x01:
            c.inc("malformed")
            return False
        try:
            msg = parse_hil_actuator_controls(frame)  # the lockstep frame, read directly
            if msg is None:
                msg = self._decoder.decode(bytearray(frame))
        except BadFrame:
            c.inc("bad_crc")
            return False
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

    # -------------------------------------------------------------- dispatch
    def _for_us(self, msg, sys_field="target_system", comp_field="target_component") -> bool:
        ts = getattr(msg, sys_field, 0)
        tc = getattr(msg, comp_field, 0)
        if ts not in (0, self.system_id) or tc not in (0, COMPONENT_ID):
            self.counters.inc("not_for_us")
            return False
        return True

    def _dispatch(self, link: Link, addr, msg) -> bool:
        t = msg.get_type()
        if self.observer and self._observer_refuses(link, addr, msg, t):
            return False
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
            if msg.target in (0, self.system_id):
                self._manual_control(link, addr, msg)
            else:
                self.counters.inc("not_for_us")
        elif t == "HEARTBEAT":
            pass  # peers are tracked from every valid packet
        return False

    #: What an observer answers (queries of the telemetry); everything else would move the physics.
    OBSERVER_COMMANDS = frozenset({mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                                   mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_GET_HOME_POSITION,
                                   mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})
    OBSERVER_REFUSED = frozenset({"HIL_ACTUATOR_CONTROLS", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "PARAM_SET"})
    OBSERVER_REASON = "telemetry only: another autopilot flies this physics, send commands to it"

    def _observer_refuses(self, link: Link, addr, msg, t: str) -> bool:
        """In observer mode: refuse (and say why, once per kind) what would change the physics."""
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command in self.OBSERVER_COMMANDS or not self._for_us(msg):
                return False
            self.counters.inc("commands")
            self._ack(link, addr, msg, msg.command, mavlink.MAV_RESULT_DENIED, self.OBSERVER_REASON)
            return True
        if t not in self.OBSERVER_REFUSED:
            return False
        self.counters.inc("refused_observer")
        if (t, 0) not in self._unsupported_seen:
            self._unsupported_seen.add((t, 0))
            self.statustext(f"{t} ignored: {self.OBSERVER_REASON}"[:150], mavlink.MAV_SEVERITY_WARNING, link)
        return True

    def second_tick(self) -> None:
        """Once per wall second: drop-rate window, peers, and a counters event when something changed."""
        rx, dropped = self._rx_window
        self.drop_rate = dropped / rx if rx else 0.0
        self._rx_window = [0, 0]
        now = time.monotonic()
        for link in self.links:
            for a in link.expire_peers(now):
                self.event("link", f"{link.name}: peer {a[0]}:{a[1]} lost (silent for {PEER_TIMEOUT_S:g} s)")
        self._mode_tick()
        snap = self.counters.snapshot()
        if snap != getattr(self, "_last_snapshot", None):
            self._last_snapshot = snap
            if self.recorder is not None:
                try:
                    self.recorder.event(self.core.t, "counters", "link and loop counters", **snap)
                except Exception:  # noqa: BLE001
                    pass



__all__ = ["MavlinkAdapter", "Link", "ParamStore", "Param", "Counters", "COUNTERS", "parse_link", "split_frames",
           "load_signing_key", "DEFAULT_SERVOS", "DEFAULT_HOME", "GCS_STREAMS", "OFFBOARD_STREAMS", "SYSTEM_ID",
           "COMPONENT_ID", "PWM_MIN", "PWM_MAX", "N_SERVOS", "mavlink", "signing_timestamp_now", "SIGNING_EPOCH",
           "PARAM_PREFIX", "STREAM_IDS", "REQUESTABLE", "MAX_DATAGRAMS_PER_POLL", "MAX_INBOX", "PEER_TIMEOUT_S",
           "MAX_PEERS", "INT16_MAX", "INT32_MAX"]

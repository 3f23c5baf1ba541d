"""Commands: COMMAND_LONG/COMMAND_INT, actuator commands (DO_SET_ACTUATOR, DO_SET_SERVO,
HIL_ACTUATOR_CONTROLS), message intervals and requests, and the FTP refusal.

Every command is validated before anything changes and answered with a COMMAND_ACK (a refusal also
says why in a STATUSTEXT). The mapping is in docs/sitl.md.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from ..dynamics.model import ACTUATORS
from ..geometry.servo_map import pwm_to_si
from .modes import MSG_ID_AVAILABLE_MODES, MSG_ID_CURRENT_MODE
from .streams import REQUESTABLE, STREAM_IDS
from .telemetry import N_SERVOS, PWM_MAX, PWM_MIN, mavlink, si_to_pwm

INT32_MAX = 2**31 - 1
FTP_OP_NAK = 129
FTP_ERR_FILE_NOT_FOUND = 10
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_OP_OPEN_RO, FTP_OP_LIST_DIR = 4, 3


class CommandsMixin:
    """Commands, for :class:`~perchlink.sitl.adapter.MavlinkAdapter` (its core, counters, links,
    servo map, player, lockstep state and RC overrides)."""

    def _ack(self, link, addr, msg, command: int, result: int, why: str | None = None) -> None:
        c = self.counters
        c.inc({mavlink.MAV_RESULT_ACCEPTED: "commands_accepted", mavlink.MAV_RESULT_DENIED: "commands_denied",
               mavlink.MAV_RESULT_UNSUPPORTED: "commands_unsupported"}.get(result, "commands_denied"))
        if why:
            name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
            self.statustext(f"{name.replace('MAV_CMD_', '')}: {why}", mavlink.MAV_SEVERITY_WARNING, link)
        self._send(link, mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                              msg.get_srcComponent()), addr)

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
        elif cmd == C.MAV_CMD_REQUEST_MESSAGE and p[0] in (MSG_ID_AVAILABLE_MODES, MSG_ID_CURRENT_MODE):
            self._request_modes(link, addr, msg, int(p[0]), p[1])
        elif cmd in (C.MAV_CMD_DO_SET_MODE, C.MAV_CMD_DO_SET_STANDARD_MODE):
            self._set_mode(link, addr, msg, cmd, p)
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
        return pwm_to_si(pwm, self.core.lo[k], self.core.hi[k])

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
            self._note_mode()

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


__all__ = ["CommandsMixin", "INT32_MAX"]

"""The vehicle's flight mode as ground stations read it.

perchlink's vehicle has no control loops; its mode says who moves the actuators:

- ``MANUAL`` (``custom_mode`` 0): every actuator follows the commands the vehicle receives (a ground
  station, an offboard controller, an RC override); no scenario drives any;
- ``AUTO`` (``custom_mode`` 10): a scenario's command schedule (``perchlink sitl --scenario``) still
  drives at least one actuator.

Three ways of saying it, for ground stations old and new (docs/sitl.md, "Modes"):

- HEARTBEAT: autopilot ``MAV_AUTOPILOT_GENERIC`` (perchlink claims to be neither ArduPilot nor PX4),
  ``base_mode`` = ``CUSTOM_MODE_ENABLED | SAFETY_ARMED | MANUAL_INPUT_ENABLED`` (RC overrides are always
  accepted), plus ``AUTO_ENABLED`` in AUTO; ``custom_mode`` as above. pymavlink's
  ``mavutil.mode_string_v10`` (and so MAVProxy) names the custom mode of any non-PX4 fixed-wing
  vehicle from one table, where 0 is ``MANUAL`` and 10 ``AUTO``: the numbers are chosen so that
  it prints these names. Without ``CUSTOM_MODE_ENABLED`` it printed ``Mode(0x000000c0)``.
- MAVLink's standard-modes protocol: ``AVAILABLE_MODES`` (435, one per mode, on
  ``MAV_CMD_REQUEST_MESSAGE`` param1 435, param2 0 = all or the 1-based index) and ``CURRENT_MODE``
  (436, on request; then on every change and at 0.5 Hz to a link that asked for either). Neither mode is
  one of ``MAV_STANDARD_MODE``'s (position hold, mission, ...): both are ``NON_STANDARD`` with their
  name in ``mode_name``, and ``NOT_USER_SELECTABLE`` (who commands the actuators decides the mode).
  pymavlink 2.4.50 has these messages in its ``all`` (development) dialect only; they are encoded
  from there.
- ``MAV_CMD_DO_SET_MODE`` / ``MAV_CMD_DO_SET_STANDARD_MODE``: ACCEPTED for the current mode (nothing
  changes), else DENIED with the reason.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import all as _dev

from .telemetry import mavlink

MANUAL, AUTO = 0, 10
#: custom_mode -> name (the names pymavlink and MAVProxy print for these numbers).
MODE_NAMES = {MANUAL: "MANUAL", AUTO: "AUTO"}
MSG_ID_AVAILABLE_MODES = _dev.MAVLINK_MSG_ID_AVAILABLE_MODES
MSG_ID_CURRENT_MODE = _dev.MAVLINK_MSG_ID_CURRENT_MODE
#: Interval of CURRENT_MODE to a link that asked for the standard modes (wall clock, s).
CURRENT_MODE_INTERVAL_S = 2.0

_BASE = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
         | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)


def vehicle_mode(player) -> int:
    """The custom_mode now: AUTO while a scenario (a ScenarioPlayer, or None) drives an actuator."""
    if player is not None and any(player.owns(n) for n in player.owner):
        return AUTO
    return MANUAL


def available_modes(player) -> list[int]:
    """The modes this vehicle can be in: MANUAL, and AUTO when a scenario is played."""
    return [MANUAL] if player is None else [MANUAL, AUTO]


def base_mode(mode: int) -> int:
    return _BASE | (mavlink.MAV_MODE_FLAG_AUTO_ENABLED if mode == AUTO else 0)


def heartbeat_message(mode: int, status: int):
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC,
                                             base_mode(mode), mode, status, 3)


def available_modes_message(modes: list[int], index: int):
    """AVAILABLE_MODES for ``modes[index - 1]`` (``index`` from 1)."""
    mode = modes[index - 1]
    return _dev.MAVLink_available_modes_message(len(modes), index, _dev.MAV_STANDARD_MODE_NON_STANDARD, mode,
                                                _dev.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE,
                                                MODE_NAMES[mode].encode())


def current_mode_message(mode: int):
    # intended_custom_mode: nobody selects a mode, the current one is the intended one
    return _dev.MAVLink_current_mode_message(_dev.MAV_STANDARD_MODE_NON_STANDARD, mode, mode)


class ModesMixin:
    """The mode, for :class:`~perchlink.sitl.adapter.MavlinkAdapter`: follows its ``player`` (set by the
    server when it plays a scenario), notes every change (a ``mode`` event; CURRENT_MODE to the links
    that asked for the standard modes) and answers the mode requests and commands."""

    _player = None
    _mode_seen: int | None = None
    _mode_ticks = 0

    @property
    def player(self):
        """The ScenarioPlayer whose schedules drive actuators, or None: commands take actuators from it."""
        return self._player

    @player.setter
    def player(self, p) -> None:
        self._player = p
        self._mode_seen = vehicle_mode(p)

    @property
    def mode(self) -> int:
        """The custom_mode now (MANUAL or AUTO)."""
        return vehicle_mode(self._player)

    def _note_mode(self) -> None:
        """After commands that may take actuators from the scenario: a changed mode is said at once."""
        if self._player is None:
            return
        m = vehicle_mode(self._player)
        if m == self._mode_seen:
            return
        self._mode_seen = m
        self.event("mode", f"mode {MODE_NAMES[m]} ({m})", mode=MODE_NAMES[m], mode_number=m)
        self._send_current_mode()

    def _send_current_mode(self) -> None:
        links = [link for link in self.links if link.name in self._standard_mode_links]
        if links:
            msg = current_mode_message(self.mode)
            for link in links:
                link.mav.send(msg)

    def _mode_tick(self) -> None:
        """Once a wall second: CURRENT_MODE every CURRENT_MODE_INTERVAL_S to the links that asked."""
        self._mode_ticks += 1
        if self._mode_ticks % round(CURRENT_MODE_INTERVAL_S) == 0:
            self._send_current_mode()

    def _request_modes(self, link, addr, msg, mid: int, index: float) -> None:
        """MAV_CMD_REQUEST_MESSAGE for AVAILABLE_MODES (param2: 0 all, else the 1-based index) or CURRENT_MODE."""
        cmd = mavlink.MAV_CMD_REQUEST_MESSAGE
        modes = available_modes(self._player)
        if mid == MSG_ID_AVAILABLE_MODES and not (index == 0 or (index == int(index) and 1 <= index <= len(modes))):
            self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED,
                      f"param2 (mode index) {index:g}: 0 (all) or 1..{len(modes)}")
            return
        self._standard_mode_links.add(link.name)
        self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)
        if mid == MSG_ID_CURRENT_MODE:
            self._send(link, current_mode_message(self.mode), addr)
            return
        for k in range(1, len(modes) + 1) if index == 0 else (int(index),):
            self._send(link, available_modes_message(modes, k), addr)

    def _set_mode(self, link, addr, msg, cmd: int, p) -> None:
        """MAV_CMD_DO_SET_MODE (param1 base mode, param2 custom mode) and MAV_CMD_DO_SET_STANDARD_MODE
        (param1): the current mode is ACCEPTED (nothing changes); no other can be selected."""
        now = self.mode
        why = (f"the mode is {MODE_NAMES[now]} and follows who commands the actuators (MANUAL: the commands "
               "received; AUTO: a scenario's schedule); it cannot be selected")
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            want = p[1]
            base = int(p[0]) if math.isfinite(p[0]) and 0 <= p[0] < 256 else 0
            if base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and want == now:
                self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)
                return
        else:
            why = "no standard mode: " + why
        self._ack(link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED, why)


__all__ = ["ModesMixin", "MANUAL", "AUTO", "MODE_NAMES", "vehicle_mode", "available_modes", "base_mode",
           "heartbeat_message", "available_modes_message", "current_mode_message", "MSG_ID_AVAILABLE_MODES",
           "MSG_ID_CURRENT_MODE", "CURRENT_MODE_INTERVAL_S"]

"""Streams: the telemetry each link sends on simulation time, the wall-clock HEARTBEAT, and the
vehicle messages that are not made from the physics record (SYS_STATUS, AUTOPILOT_VERSION,
HOME_POSITION). The physics record -> message encoding itself is :mod:`perchlink.sitl.telemetry`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .. import __version__
from .modes import heartbeat_message
from .telemetry import clamp_int, mavlink, next_due, truth_measurement

if TYPE_CHECKING:
    from .links import Link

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

# SYS_STATUS sensor bits: gyro, accel, absolute and differential pressure, motor outputs.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
# Health also says "geofence fine": MAVProxy announces "fence breach" when that bit is clear, even
# for a vehicle that reports no fence.
_HEALTH = _SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE



class StreamsMixin:
    """Telemetry, for :class:`~perchlink.sitl.adapter.MavlinkAdapter` (its core, links, encoder,
    sensors, counters and loop statistics)."""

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
        self.send_all(heartbeat_message(self.mode, self.status))

    def heartbeats_due(self, now: float) -> float:
        """HEARTBEAT on each link whose own interval (1 s, or what its ground station asked) has come at
        wall-clock time ``now``; returns when the next one is due (the caller's wake-up)."""
        nxt = math.inf
        for link in self.links:
            if now >= link.next_heartbeat:
                if link.targets():
                    link.mav.send(self.encode("HEARTBEAT", link))
                link.next_heartbeat = max(link.next_heartbeat + link.heartbeat_interval, now)
            nxt = min(nxt, link.next_heartbeat)
        return nxt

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

    def encode(self, name: str, link: Link):
        """One telemetry message from the current step (SI -> MAVLink units)."""
        if name == "SYS_STATUS":
            return self.sys_status()
        if name == "HEARTBEAT":
            return heartbeat_message(self.mode, self.status)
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


__all__ = ["StreamsMixin", "GCS_STREAMS", "OFFBOARD_STREAMS", "STREAM_IDS", "REQUESTABLE"]

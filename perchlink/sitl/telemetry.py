"""Telemetry encoding shared by the SITL and the batch simulator: ``/sim/state`` record + sensor
measurements -> the MAVLink messages a ground station sees.

:class:`TelemetryEncoder` is pure (no sockets, no clock except SYSTEM_TIME's wall time);
:func:`batch_telemetry` uses it so that ``perchlink simulate --noise`` writes the same messages, at
the same simulation-time rates and with the same sensor model, as ``perchlink sitl --noise --log``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from ..dynamics.model import ACTUATORS  # noqa: E402
from ..geometry.servo_map import DEFAULT_SERVOS, PWM_MAX, PWM_MIN  # noqa: E402

SYSTEM_ID = 1
COMPONENT_ID = 1
EARTH_RADIUS = 6378137.0
#: Default home: where x = 0 (x points north), the field at earth z = 0.
DEFAULT_HOME = (47.397742, 8.545594)
#: Servo channels a SERVO_OUTPUT_RAW carries (DEFAULT_SERVOS and the PWM range: perchlink.geometry.servo_map).
N_SERVOS = 16
#: Messages made from the record and the measurements (rates in docs/sitl.md).
TELEMETRY = ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD", "SERVO_OUTPUT_RAW",
             "ACTUATOR_OUTPUT_STATUS", "AOA_SSA", "SCALED_PRESSURE", "SYSTEM_TIME", "HIGHRES_IMU")
#: What the batch simulator writes with --noise (Hz): the ground-station streams plus the IMU.
BATCH_RATES = {"ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 10.0, "LOCAL_POSITION_NED": 10.0, "VFR_HUD": 10.0,
               "SERVO_OUTPUT_RAW": 10.0, "ACTUATOR_OUTPUT_STATUS": 10.0, "AOA_SSA": 10.0,
               "SCALED_PRESSURE": 1.0, "HIGHRES_IMU": 50.0}


def clamp_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    return int(min(max(round(v), lo), hi))


def si_to_pwm(v: float, lo: float, hi: float) -> int:
    """An actuator position over [lo, hi] to PWM 1000..2000 (linear, clamped); a fixed actuator
    (lo = hi, e.g. the morph of an aircraft given by coefficients) sits at the centre, 1500."""
    if not hi > lo:
        return (PWM_MIN + PWM_MAX) // 2
    return clamp_int(PWM_MIN + (v - lo) / (hi - lo) * (PWM_MAX - PWM_MIN), PWM_MIN, PWM_MAX)


def truth_measurement(r: dict, field_elevation: float = 0.0) -> dict:
    """Measurements without a sensor model: the truth, in the shape SensorModel.measure returns."""
    from ..dynamics.environment import isa

    rho, p, temp = isa(field_elevation + r["altitude"])
    return {"t": r["t"], "gyro_y": r["q"], "accel_x": r["fx"] / r["mass"], "accel_z": r["fz"] / r["mass"],
            "airspeed": r["V"], "baro_alt": r["altitude"], "pressure": p, "temperature": temp,
            "diff_pressure": 0.5 * rho * r["V"] ** 2, "alpha": r["alpha"]}


def next_due(t: float, interval: float, half_step: float) -> float:
    """The next emission time of a stream sent at ``t``: the next multiple of ``interval``, so a
    stream's schedule sits on the simulation-time grid whenever it started."""
    return interval * (math.floor((t + half_step) / interval) + 1)


class TelemetryEncoder:
    """SI record + measurements -> one MAVLink message.

    ``limits(name) -> (lo, hi)`` maps actuator positions to PWM; ``servo_map`` is channel -> actuator
    (None: unused). Conventions (docs/sitl.md): x north, z down; ATTITUDE pitch is the true attitude
    (an ideal AHRS) and pitchspeed the gyro; VFR_HUD airspeed and alt (AMSL) are the pitot and the
    barometer; ACTUATOR_OUTPUT_STATUS actuator[0..5] = actual positions and [6..11] = commands, SI,
    in ACTUATORS order.
    """

    def __init__(self, limits: Callable[[str], tuple[float, float]], *, home: tuple[float, float] = DEFAULT_HOME,
                 field_elevation: float = 0.0, servo_map: dict[int, str | None] | None = None):
        self.limits = limits
        self.home = home
        self.field_elevation = field_elevation
        self.servo_map = servo_map if servo_map is not None else dict(DEFAULT_SERVOS)

    def encode(self, name: str, t: float, r: dict, m: dict):
        ms = int(t * 1000.0 + 1e-6) & 0xFFFFFFFF
        us = int(round(t * 1e6))
        if name == "SYSTEM_TIME":
            return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), ms)
        if name == "ACTUATOR_OUTPUT_STATUS":
            vals = [float(r[n]) for n in ACTUATORS] + [float(r[n + "_cmd"]) for n in ACTUATORS]
            return mavlink.MAVLink_actuator_output_status_message(us, (1 << len(vals)) - 1,
                                                                  vals + [0.0] * (32 - len(vals)))
        if name == "SERVO_OUTPUT_RAW":
            pwm = [0] * N_SERVOS
            for s, a in self.servo_map.items():
                if a is not None:
                    pwm[s - 1] = si_to_pwm(float(r[a]), *self.limits(a))
            return mavlink.MAVLink_servo_output_raw_message(us & 0xFFFFFFFF, 0, *pwm)
        theta = r["theta"]
        ct, st = math.cos(theta), math.sin(theta)
        vn = r["u"] * ct + r["w"] * st  # earth x (north) velocity
        vd = -r["u"] * st + r["w"] * ct  # earth z (down) velocity
        gvn, gvd = m.get("gps_vn", vn), m.get("gps_vd", vd)  # the GPS receiver's (noisy) ground velocity
        fe = self.field_elevation
        if name == "ATTITUDE":
            return mavlink.MAVLink_attitude_message(ms, 0.0, theta, 0.0, 0.0, m["gyro_y"], 0.0)
        if name == "GLOBAL_POSITION_INT":
            lat0, lon0 = self.home
            lat = lat0 + math.degrees(r["x"] / EARTH_RADIUS)
            alt = r["altitude"]
            return mavlink.MAVLink_global_position_int_message(
                ms, clamp_int(lat * 1e7, -900000000, 900000000), clamp_int(lon0 * 1e7, -1800000000, 1800000000),
                clamp_int((fe + alt) * 1000, -2**31, 2**31 - 1), clamp_int(alt * 1000, -2**31, 2**31 - 1),
                clamp_int(gvn * 100, -32768, 32767), 0, clamp_int(gvd * 100, -32768, 32767), 0)
        if name == "LOCAL_POSITION_NED":
            return mavlink.MAVLink_local_position_ned_message(ms, r["x"], 0.0, r["z"], gvn, 0.0, gvd)
        if name == "VFR_HUD":
            return mavlink.MAVLink_vfr_hud_message(m["airspeed"], abs(vn), 0 if vn >= 0 else 180,
                                                   clamp_int(r["throttle"] * 100, 0, 100), fe + m["baro_alt"], -vd)
        if name == "AOA_SSA":
            return mavlink.MAVLink_aoa_ssa_message(us, math.degrees(m["alpha"]), 0.0)
        if name == "SCALED_PRESSURE":
            return mavlink.MAVLink_scaled_pressure_message(ms, m["pressure"] / 100.0, m["diff_pressure"] / 100.0,
                                                           clamp_int((m["temperature"] - 273.15) * 100,
                                                                     -32768, 32767), 0)
        if name == "HIGHRES_IMU":
            # Earth field (north, down) of about 0.48 gauss at 64 deg inclination, in body axes.
            bn, bd = 0.21, 0.43
            return mavlink.MAVLink_highres_imu_message(
                us, m["accel_x"], 0.0, m["accel_z"], 0.0, m["gyro_y"], 0.0,
                bn * ct - bd * st, 0.0, bn * st + bd * ct, m["pressure"] / 100.0, m["diff_pressure"] / 100.0,
                fe + m["baro_alt"], m["temperature"] - 273.15, 0x1FFF, 0)
        raise KeyError(name)


def extended_sys_state(landed_state: int):
    """EXTENDED_SYS_STATE: a fixed wing (no VTOL state) and its MAV_LANDED_STATE (ON_GROUND on the ground
    or the perch, IN_AIR otherwise: perchlink.dynamics.contact.ContactMonitor.landed_state)."""
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, int(landed_state))


def batch_telemetry(recorder, model, *, seed: int = 0, levels=None, rates: dict[str, float] | None = None,
                    home: tuple[float, float] = DEFAULT_HOME) -> Callable[[float, dict], None]:
    """A ``telemetry(t, record)`` callback for batch runs: measures every record with a seeded
    :class:`~perchlink.simulation.sensors.SensorModel` (``levels``, default typical), writes the
    measurements to ``/sim/sensors`` and the MAVLink messages due (``rates`` in Hz, default
    :data:`BATCH_RATES`, on simulation time) through ``recorder.mavlink(t, msg, "out")`` as system 1
    component 1."""
    from ..simulation.sensors import SensorLevels, SensorModel

    sensors = SensorModel(levels or SensorLevels.typical(), seed, field_elevation=model.env.altitude_m)
    acts = model.aircraft.actuators
    enc = TelemetryEncoder(lambda n: (acts[n].min, acts[n].max), home=home, field_elevation=model.env.altitude_m)
    from .codec import frame

    packer = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
    sched = {n: [1.0 / hz, 0.0] for n, hz in (rates or BATCH_RATES).items() if hz > 0}
    last_t = [None]

    def telemetry(t: float, record: dict) -> None:
        m = sensors.measure(t, record)
        recorder.message("/sim/sensors", t, m)
        half = 0.5 * (t - last_t[0]) if last_t[0] is not None else 0.0
        last_t[0] = t
        for name, st in sched.items():
            if t + half < st[1]:
                continue
            st[1] = next_due(t, st[0], half)
            msg = enc.encode(name, t, record, m)
            frame(packer, msg)  # the SITL's framing (perchlink.sitl.codec)
            packer.seq = (packer.seq + 1) % 256
            recorder.mavlink(t, msg, "out")

    telemetry.sensors = sensors  # type: ignore[attr-defined]
    return telemetry


__all__ = ["TelemetryEncoder", "batch_telemetry", "extended_sys_state",
           "truth_measurement", "next_due", "si_to_pwm", "DEFAULT_SERVOS",
           "DEFAULT_HOME", "PWM_MIN", "PWM_MAX", "TELEMETRY", "BATCH_RATES"]

"""One longitudinal view of any log: the channels an analysis needs, from whichever source wrote them.

:func:`load_telemetry` reads a :class:`perchlink.recording.reader.Log` (an MCAP file) and maps its
topics to a :class:`Telemetry` in SI units (angles in rad, heights in m, times in s on the log's own
clock). Three sources are recognised by their topics:

* **MAVLink** (``/mavlink/<sys>/<comp>/<MSG>``: perchlink's SITL, ``simulate --noise``, an imported
  ground-station tlog): HIGHRES_IMU (or SCALED_IMU/RAW_IMU), ATTITUDE, VFR_HUD, AOA_SSA,
  ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW, GPS_RAW_INT / GLOBAL_POSITION_INT, WIND, HEARTBEAT;
* **ArduPilot DataFlash** (``/ardupilot/<MSG>[/<instance>]``, fields by their log names): ATT, IMU,
  ARSP, AOA, BARO, GPS, CTUN, RCOU, AETR, XKF2/NKF2 (or the old EKF2) wind, MODE, and the old layout
  (TimeMS, AHR2, EKF1-4);
* **PX4 ULog** (``/px4/<topic>/<multi_id>``, pyulog field names): vehicle_attitude, sensor_combined,
  airspeed_validated (or airspeed), vehicle_air_data, vehicle_gps_position, actuator_outputs,
  actuator_controls_0/1 (or actuator_servos), wind_estimate (or wind), vehicle_status.

The table of what comes from where is in docs/compare.md. Elevator deflection from servo PWM uses the
log's own parameters (ArduPilot ``SERVOn_FUNCTION/MIN/MAX/TRIM/REVERSED``, the older ``RCn_*`` with
``RCMAP_PITCH``; PX4 ``CA_SV_CSn_TYPE`` or the normalized pitch control when the mixer is a file the
log does not hold) and a deflection range (``elevator_range``, from the aircraft file or the command
line). V-tails and elevons are mixed back to a symmetric elevator (:func:`elevator_from_pwm`).

Sign conventions: ``delta_e`` is perchlink's (trailing edge down positive, nose down); an autopilot's
normalized elevator ``e`` is +1 for full nose-up, so ``delta_e = -e * range``. Wind is the velocity
of the air over the ground (north, east), as the autopilots log it. GPS vertical velocity is down
positive. Airspeed is the log's indicated/equivalent airspeed (ArduPilot logs EAS; PX4 the
``indicated_airspeed_m_s``), which at low altitude is within a few per cent of the true airspeed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..dynamics.model import ACTUATORS

#: ArduPilot SERVOn_FUNCTION values the longitudinal mapping uses.
AP_ELEVATOR, AP_THROTTLE = 19, 70
AP_ELEVON_LEFT, AP_ELEVON_RIGHT, AP_VTAIL_LEFT, AP_VTAIL_RIGHT = 77, 78, 79, 80
#: PX4 control-allocation servo types (CA_SV_CSn_TYPE).
PX4_ELEVATOR, PX4_ELEVON_LEFT, PX4_ELEVON_RIGHT, PX4_VTAIL_LEFT, PX4_VTAIL_RIGHT = 3, 5, 6, 7, 8

#: PX4 vehicle_status.nav_state names.
PX4_NAV_STATES = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
                  6: "AUTO_RCRECOVER", 7: "AUTO_RTGS", 8: "AUTO_LANDENGFAIL", 9: "AUTO_LANDGPSFAIL", 10: "ACRO",
                  12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD", 15: "STAB", 16: "RATTITUDE",
                  17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET", 20: "AUTO_PRECLAND", 21: "ORBIT",
                  22: "AUTO_VTOL_TAKEOFF"}
#: Modes in which the pilot (or a test script) drives the elevator directly: open loop in pitch.
OPEN_LOOP_MODES = {"MANUAL"}


@dataclass
class Telemetry:
    """The channels of one log that the analysis uses (SI; each a dict of arrays with ``t``, or None).

    ``imu``: t, ax, az, gyro (pitch rate), h (baro altitude or NaN); ``attitude``: t, theta, q;
    ``airspeed``: t, V; ``baro``: t, h; ``alpha``: t, alpha; ``actuators``: t and one array per
    :data:`ACTUATORS` name the log gives (for third-party logs ``delta_e`` and ``throttle``);
    ``throttle``: t, throttle 0..1 (when no actuator message); ``gps``: t, h (altitude above mean sea
    level), vn, ve, vd (m/s, down positive), speed (horizontal ground speed); ``wind``: t, wn, we (the
    autopilot's estimate, velocity of the air over ground); ``elevator``: t, e (the autopilot's
    normalized elevator, +1 full nose-up, mixed back from V-tail/elevons) and pwm when from a servo
    output; ``servo_pwm``: t and one array per output channel number (raw PWM, us); ``modes``: the
    flight-mode timeline, a list of ``{t0, t1, name, closed_loop}``."""

    imu: dict[str, np.ndarray] | None = None
    attitude: dict[str, np.ndarray] | None = None
    airspeed: dict[str, np.ndarray] | None = None
    baro: dict[str, np.ndarray] | None = None
    alpha: dict[str, np.ndarray] | None = None
    actuators: dict[str, np.ndarray] | None = None
    throttle: dict[str, np.ndarray] | None = None
    gps: dict[str, np.ndarray] | None = None
    wind: dict[str, np.ndarray] | None = None
    elevator: dict[str, np.ndarray] | None = None
    servo_pwm: dict[str, np.ndarray] | None = None
    modes: list[dict] = field(default_factory=list)
    parameters: dict[str, float] = field(default_factory=dict)
    kind: str = "mavlink"  # "mavlink", "ardupilot", "px4"
    vehicle: str = ""  # what the log says the vehicle is (firmware, type)
    source: str = ""  # topic of the IMU used
    channels: dict[str, str] = field(default_factory=dict)  # quantity -> where it came from
    notes: list[str] = field(default_factory=list)

    @property
    def has_actuators(self) -> bool:
        return self.actuators is not None

    #: Quantity -> the message each source would carry it in (the names :meth:`missing` reports).
    NAMES = {
        "mavlink": {"imu": "HIGHRES_IMU", "attitude": "ATTITUDE", "airspeed": "VFR_HUD", "alpha": "AOA_SSA",
                    "actuators": "ACTUATOR_OUTPUT_STATUS/SERVO_OUTPUT_RAW"},
        "ardupilot": {"imu": "IMU (pitch rate, accelerations)", "attitude": "ATT (pitch)",
                      "airspeed": "ARSP (airspeed)", "alpha": "AOA (angle of attack)",
                      "actuators": "RCOU (servo outputs) with SERVOn_FUNCTION 19/77-80 and 70",
                      "baro": "BARO (barometric altitude)", "gps": "GPS", "wind": "XKF2/NKF2 (wind estimate)",
                      "modes": "MODE"},
        "px4": {"imu": "sensor_combined", "attitude": "vehicle_attitude",
                "airspeed": "airspeed_validated (airspeed)", "alpha": "angle of attack (PX4 logs none)",
                "actuators": "actuator_outputs/actuator_controls (elevator and throttle)",
                "baro": "vehicle_air_data (barometric altitude)", "gps": "vehicle_gps_position",
                "wind": "wind_estimate", "modes": "vehicle_status"},
    }

    def name(self, attr: str) -> str:
        """The message that carries ``attr`` (imu, attitude, airspeed, alpha, ...) in this log's source."""
        names = self.NAMES.get(self.kind, self.NAMES["mavlink"])
        return names.get(attr, self.NAMES["mavlink"].get(attr, attr)).split(" (")[0]

    def missing(self) -> list[str]:
        """What the log lacks, by the names its own source uses."""
        names = self.NAMES.get(self.kind, self.NAMES["mavlink"])
        out = []
        for attr in ("imu", "attitude", "airspeed", "alpha", "actuators", "baro", "gps", "wind", "modes"):
            if attr not in names:
                continue
            v = getattr(self, attr)
            if attr == "actuators" and v is None:
                v = self.elevator  # the elevator known in the autopilot's units is still logged
            if v is None or (attr == "modes" and not v):
                out.append(names[attr])
        return out


# ------------------------------------------------------------------------ elevator from servo outputs

def normalized_from_pwm(pwm, pwm_min: float, pwm_max: float, trim: float, reversed_: bool = False) -> np.ndarray:
    """ArduPilot's angle-type servo scaling inverted: -1..+1 about ``trim`` (each side scaled to its end
    point), the sign flipped for a reversed servo (SRV_Channel::pwm_from_angle)."""
    d = np.asarray(pwm, float) - trim
    up, dn = max(pwm_max - trim, 1e-9), max(trim - pwm_min, 1e-9)
    e = np.where(d > 0, d / up, d / dn)
    return -e if reversed_ else e


def throttle_from_pwm(pwm, pwm_min: float, pwm_max: float, reversed_: bool = False) -> np.ndarray:
    """ArduPilot's range-type (throttle) scaling inverted: 0..1 from SERVOn_MIN to SERVOn_MAX."""
    x = (np.asarray(pwm, float) - pwm_min) / max(pwm_max - pwm_min, 1e-9)
    return np.clip(1.0 - x if reversed_ else x, 0.0, 1.0)


def elevator_from_pwm(pwm: dict[int, np.ndarray], params: dict[str, float]) -> tuple[np.ndarray, str] | None:
    """The symmetric elevator (normalized, +1 full nose-up) from ArduPilot servo outputs.

    ``pwm``: output channel number -> PWM samples. The channel functions come from ``SERVOn_FUNCTION``
    (19 elevator; 79/80 V-tail left/right; 77/78 elevons left/right), the scaling from
    ``SERVOn_MIN/MAX/TRIM/REVERSED``. ArduPlane mixes ``left = gain (elevator + rudder)``, ``right =
    gain (elevator - rudder)`` (MIXING_GAIN, default 0.5; a negative MIXING_OFFSET scales the elevator
    input by (100 - offset)/100), so the elevator is ``(left + right) / (2 gain)``. Logs older than the
    SERVOn parameters (ArduPlane 3.x) use ``RCn_MIN/MAX/TRIM/REV`` (REV -1 = reversed) on the channel
    ``RCMAP_PITCH``. Returns (e, description) or None when no channel is the elevator."""
    def scaled(ch: int) -> np.ndarray:
        p = f"SERVO{ch}_"
        if p + "TRIM" in params:
            return normalized_from_pwm(pwm[ch], params.get(p + "MIN", 1100.0), params.get(p + "MAX", 1900.0),
                                       params[p + "TRIM"], params.get(p + "REVERSED", 0.0) not in (0, 0.0))
        p = f"RC{ch}_"
        return normalized_from_pwm(pwm[ch], params.get(p + "MIN", 1100.0), params.get(p + "MAX", 1900.0),
                                   params.get(p + "TRIM", 1500.0), params.get(p + "REV", 1.0) < 0)

    func = {ch: int(params[f"SERVO{ch}_FUNCTION"]) for ch in pwm if f"SERVO{ch}_FUNCTION" in params}
    by = {}
    for ch, f in sorted(func.items()):
        by.setdefault(f, ch)
    if AP_ELEVATOR in by:
        ch = by[AP_ELEVATOR]
        return scaled(ch), f"SERVO{ch} (elevator, SERVO{ch}_FUNCTION 19)"
    gain = params.get("MIXING_GAIN", 0.5) or 0.5
    off = params.get("MIXING_OFFSET", 0.0)
    k_el = (100.0 - off) / 100.0 if off < 0 else 1.0
    for left, right, what in ((AP_VTAIL_LEFT, AP_VTAIL_RIGHT, "V-tail"), (AP_ELEVON_LEFT, AP_ELEVON_RIGHT, "elevons")):
        if left in by and right in by:
            cl, cr = by[left], by[right]
            e = (scaled(cl) + scaled(cr)) / (2.0 * gain * k_el)
            return np.clip(e, -1.0, 1.0), (f"SERVO{cl}+SERVO{cr} ({what} mixed back: (left + right) / "
                                            f"(2 MIXING_GAIN), MIXING_GAIN {gain:g})")
    if not func and "RCMAP_PITCH" in params:
        ch = int(params["RCMAP_PITCH"])
        if ch in pwm:
            return scaled(ch), f"RC{ch} (RCMAP_PITCH, RC{ch}_MIN/MAX/TRIM/REV)"
    return None


def deflection(e: np.ndarray, elevator_range) -> np.ndarray | None:
    """perchlink's delta_e (rad, trailing edge down positive) from the normalized elevator ``e`` (+1 full
    nose-up). ``elevator_range``: one half-range (rad) or (min, max) of delta_e; nose-up is delta_e < 0,
    so e = +1 maps to ``min`` and e = -1 to ``max``."""
    if elevator_range is None:
        return None
    if np.ndim(elevator_range) == 0:
        lo, hi = -abs(float(elevator_range)), abs(float(elevator_range))
    else:
        lo, hi = float(elevator_range[0]), float(elevator_range[1])
    e = np.asarray(e, float)
    return np.where(e >= 0, e * lo, -e * hi)


# ------------------------------------------------------------------------------------------ helpers

def _num(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def log_parameters(log) -> dict[str, float]:
    """The log's parameters: the ``perchlink.parameters`` metadata record (values as text or numbers),
    else the first value of each name in an ``/ardupilot/PARM`` topic."""
    md = getattr(log, "metadata", {}) or {}
    rec = md.get("perchlink.parameters")
    out: dict[str, float] = {}
    if rec:
        if len(rec) == 1 and isinstance(next(iter(rec.values())), str) and next(iter(rec.values())).startswith("{"):
            import json

            try:
                rec = json.loads(next(iter(rec.values())))
            except ValueError:
                pass
        for k, v in rec.items():
            x = _num(v)
            if x is not None:
                out[str(k)] = x
    if not out and "/ardupilot/PARM" in log.topics:
        a = log.arrays("/ardupilot/PARM")
        for name, val in zip(a.get("Name", []), a.get("Value", [])):
            if isinstance(name, str) and name not in out and _num(val) is not None:
                out[name] = float(val)
    return out


class _Reader:
    """Topic columns read once per load (a topic is decoded at most once)."""

    def __init__(self, log):
        self.log = log
        self.cache: dict[str, dict[str, np.ndarray]] = {}

    def has(self, topic: str | None) -> bool:
        return topic is not None and topic in self.log.topics and self.log.topics[topic] > 0

    def cols(self, topic: str) -> dict[str, np.ndarray]:
        a = self.cache.get(topic)
        if a is None:
            a = self.cache[topic] = self.log.arrays(topic)
        return a

    def instance(self, prefix: str, prefer: int | None = None) -> str | None:
        """``/x/NAME`` or ``/x/NAME/<i>``: the preferred instance, else the lowest one present."""
        if self.has(prefix):
            return prefix
        inst = sorted(int(t.rsplit("/", 1)[1]) for t in self.log.topics
                      if t.startswith(prefix + "/") and t.rsplit("/", 1)[1].isdigit() and self.log.topics[t] > 0)
        if not inst:
            return None
        i = prefer if prefer in inst else inst[0]
        return f"{prefix}/{i}"


def _ok(a: dict, *keys: str, n: int = 3) -> bool:
    return len(a.get("t", ())) > n and all(k in a for k in keys)


def _finite(a: dict, key: str) -> np.ndarray:
    return np.asarray(a[key], float)


def _mode_spans(times, names, t_end: float) -> list[dict]:
    out: list[dict] = []
    for t, n in zip(times, names):
        if out and out[-1]["name"] == n:
            continue
        if out:
            out[-1]["t1"] = float(t)
        out.append({"t0": float(t), "t1": float(t_end), "name": str(n), "closed_loop": str(n) not in OPEN_LOOP_MODES})
    return out


def _log_end(log) -> float:
    try:
        return float(log.t_end)
    except (AttributeError, TypeError, ValueError):
        return math.inf


# ------------------------------------------------------------------------------------------ MAVLink

def _mav_topics(log) -> dict[str, str]:
    """MAVLink message name -> topic, preferring the vehicle (most messages) and outgoing frames."""
    best: dict[str, tuple[int, str]] = {}
    for topic, n in log.topics.items():
        parts = topic.split("/")
        if len(parts) != 5 or parts[1] != "mavlink" or parts[2] == "raw":
            continue
        name = parts[4]
        if name not in best or n > best[name][0]:
            best[name] = (n, topic)
    return {k: v[1] for k, v in best.items()}


def _cols(log, topic: str) -> dict[str, np.ndarray]:
    cache = _COLS_CACHE.get(id(log))
    if cache is not None and cache[0] is log and topic in cache[1]:
        return cache[1][topic]
    a = _cols_read(log, topic)
    if cache is not None and cache[0] is log:
        cache[1][topic] = a
    return a


#: Topic columns already read while one load_telemetry runs (id(log) -> (log, topic -> columns)).
_COLS_CACHE: dict[int, tuple[object, dict]] = {}


def _cols_read(log, topic: str) -> dict[str, np.ndarray]:
    a = log.arrays(topic)
    if "_dir" in a and a["_dir"].dtype == object:
        keep = np.array([d != "in" for d in a["_dir"]])
        if keep.any():  # a vehicle's own log: its outgoing frames; a ground station's tlog: all "in"
            a = {k: v[keep] for k, v in a.items()}
    return a


def _load_mavlink(log, aircraft) -> Telemetry:
    """The MAVLink mapping (perchlink's SITL and batch logs, imported ground-station tlogs)."""
    _COLS_CACHE[id(log)] = (log, {})
    try:
        return _load_mavlink_inner(log, aircraft)
    finally:
        _COLS_CACHE.pop(id(log), None)


def _load_mavlink_inner(log, aircraft) -> Telemetry:
    tops = _mav_topics(log)
    tel = Telemetry()
    if "HIGHRES_IMU" in tops:
        a = _cols(log, tops["HIGHRES_IMU"])
        if len(a["t"]) > 10:
            tel.imu = {"t": a["t"], "ax": a["xacc"], "az": a["zacc"], "gyro": a["ygyro"],
                       "h": a.get("pressure_alt", np.full(len(a["t"]), np.nan))}
            tel.source = tops["HIGHRES_IMU"]
    if "ATTITUDE" in tops:
        a = _cols(log, tops["ATTITUDE"])
        if len(a["t"]) > 10:
            tel.attitude = {"t": a["t"], "theta": a["pitch"], "q": a["pitchspeed"]}
    if "VFR_HUD" in tops:
        a = _cols(log, tops["VFR_HUD"])
        if len(a["t"]) > 3:
            tel.airspeed = {"t": a["t"], "V": a["airspeed"]}
            tel.baro = {"t": a["t"], "h": a["alt"]}
            tel.throttle = {"t": a["t"], "throttle": a["throttle"] / 100.0}
    if tel.imu is not None and np.all(np.isfinite(tel.imu["h"])):
        tel.baro = {"t": tel.imu["t"], "h": tel.imu["h"]}
    if "AOA_SSA" in tops:
        a = _cols(log, tops["AOA_SSA"])
        if len(a["t"]) > 3:
            tel.alpha = {"t": a["t"], "alpha": np.radians(a["AOA"])}
    if "ACTUATOR_OUTPUT_STATUS" in tops:
        a = _cols(log, tops["ACTUATOR_OUTPUT_STATUS"])
        v = a.get("actuator")
        if v is not None and v.ndim == 2 and v.shape[1] >= len(ACTUATORS) and len(a["t"]) > 1:
            tel.actuators = {"t": a["t"], **{n: v[:, k] for k, n in enumerate(ACTUATORS)}}
    if tel.actuators is None and "SERVO_OUTPUT_RAW" in tops and aircraft is not None:
        from ..geometry.servo_map import DEFAULT_SERVOS, pwm_to_si

        a = _cols(log, tops["SERVO_OUTPUT_RAW"])
        if len(a["t"]) > 1:
            act = {"t": a["t"]}
            for ch, name in DEFAULT_SERVOS.items():
                lim = aircraft.actuators[name]
                pwm = a.get(f"servo{ch}_raw")
                if pwm is None:
                    break
                act[name] = pwm_to_si(pwm, lim.min, lim.max)
            else:
                tel.actuators = act
                tel.notes.append("actuator positions from SERVO_OUTPUT_RAW (PWM, 1 us = "
                                 f"{(aircraft.actuators['delta_e'].max - aircraft.actuators['delta_e'].min) / 1000:.2e}"
                                 " rad of ruddervator)")
    _vehicle_clock(log, tops, tel)
    return tel


#: Largest relative difference between the log's clock and the vehicle's before times are remapped.
CLOCK_TOL = 0.002


def _vehicle_clock(log, tops: dict[str, str], tel: Telemetry) -> None:
    """Put every channel on the vehicle's clock when the log's clock runs at another rate.

    A ground station stamps messages with its wall clock when they arrive (tlog), which is the
    vehicle's clock only in real time: a SITL run with ``--speedup K`` arrives K times faster. The
    vehicle's own ``time_boot_ms`` (ATTITUDE) gives the map (a least-squares line from log time to
    boot time); a channel with its own ``time_boot_ms``/``time_usec`` on that clock uses it (no link
    jitter), the others (VFR_HUD) go through the line."""
    if "ATTITUDE" not in tops:
        return
    a = _cols(log, tops["ATTITUDE"])
    tb = a.get("time_boot_ms")
    if tb is None or len(a["t"]) < 20 or np.ptp(a["t"]) <= 0:
        return
    tb = np.asarray(tb, float) / 1000.0
    slope, icpt = np.polyfit(a["t"], tb, 1)
    if not (np.isfinite(slope) and slope > 0) or abs(slope - 1.0) <= CLOCK_TOL:
        return
    t0 = icpt + slope * float(a["t"][0])  # vehicle time at the first ATTITUDE sample -> log time of that sample

    def own(name: str) -> np.ndarray | None:
        if name not in tops:
            return None
        c = _cols(log, tops[name])
        for key, f in (("time_boot_ms", 1e-3), ("time_usec", 1e-6)):
            v = c.get(key)
            if v is not None and len(v) == len(c["t"]):
                tv = np.asarray(v, float) * f
                if np.median(np.abs(tv - (icpt + slope * c["t"]))) < 1.0:  # the same clock
                    return tv - t0 + float(a["t"][0])
        return None

    def mapped(t: np.ndarray) -> np.ndarray:
        return icpt + slope * np.asarray(t, float) - t0 + float(a["t"][0])

    baro_msg = "HIGHRES_IMU" if tel.imu is not None and tel.baro is not None and tel.baro["t"] is tel.imu["t"] \
        else "VFR_HUD"
    for attr, msg in (("imu", "HIGHRES_IMU"), ("attitude", "ATTITUDE"), ("airspeed", "VFR_HUD"),
                      ("baro", None), ("alpha", "AOA_SSA"), ("throttle", "VFR_HUD"), ("actuators", None)):
        ch = getattr(tel, attr)
        if ch is None:
            continue
        if attr == "actuators":
            msg = "ACTUATOR_OUTPUT_STATUS" if "ACTUATOR_OUTPUT_STATUS" in tops else "SERVO_OUTPUT_RAW"
        if attr == "baro":
            msg = baro_msg
        tv = own(msg)
        new = dict(ch)
        new["t"] = tv if tv is not None and len(tv) == len(ch["t"]) else mapped(ch["t"])
        order = np.argsort(new["t"], kind="stable")
        if np.any(np.diff(order) != 1):
            new = {k: v[order] for k, v in new.items()}
        setattr(tel, attr, new)
    tel.notes.append(f"the log's clock runs at {1 / slope:.3g}x the vehicle's (e.g. a SITL with --speedup): "
                     "times put on the vehicle's clock (time_boot_ms/time_usec, else a fitted line)")


# ------------------------------------------------------------------------------------------ the load

def source_kind(log) -> str:
    """"ardupilot", "px4" or "mavlink" (the source with the most messages among the three)."""
    n = {"ardupilot": 0, "px4": 0, "mavlink": 0}
    for t, c in log.topics.items():
        for k in n:
            if t.startswith(f"/{k}/"):
                n[k] += c
    best = max(n, key=n.get)
    return best if n[best] > 0 else "mavlink"


def load_telemetry(log, aircraft=None, *, elevator_range=None, elevator_rate: float | None = None) -> Telemetry:
    """Telemetry channels of a :class:`perchlink.recording.reader.Log`, from whichever source wrote it.

    ``aircraft`` (optional) gives the elevator deflection range (its ``delta_e`` actuator limits) and
    the MAVLink SERVO_OUTPUT_RAW mapping of perchlink's own vehicle; ``elevator_range`` (rad: a
    half-range or (min, max)) overrides it. Without either, third-party logs still give the
    normalized elevator (``Telemetry.elevator``) but no ``delta_e`` in radians."""
    if elevator_range is None and aircraft is not None and "delta_e" in getattr(aircraft, "actuators", {}):
        lim = aircraft.actuators["delta_e"]
        elevator_range = (lim.min, lim.max)
    kind = source_kind(log)
    rd = _Reader(log)
    if kind == "ardupilot":
        tel = _load_ardupilot(rd, elevator_range)
        if aircraft is not None:
            _servo_map_actuators(rd, tel, aircraft)
    elif kind == "px4":
        tel = _load_px4(rd, elevator_range)
    else:
        tel = _load_mavlink(log, aircraft)
        _mavlink_extras(rd, tel, elevator_range)
        for attr, label in (("imu", "pitch rate, accelerations"), ("attitude", "pitch"), ("airspeed", "airspeed"),
                            ("alpha", "angle of attack"), ("actuators", "elevator"), ("throttle", "throttle")):
            if getattr(tel, attr) is not None and label not in tel.channels:
                tel.channels[label] = {"imu": "HIGHRES_IMU ygyro, xacc, zacc", "attitude": "ATTITUDE pitch",
                                       "airspeed": "VFR_HUD airspeed", "alpha": "AOA_SSA AOA",
                                       "actuators": "ACTUATOR_OUTPUT_STATUS / SERVO_OUTPUT_RAW",
                                       "throttle": "VFR_HUD throttle (%)"}[attr]
    tel.kind = kind
    if not tel.modes:
        tel.modes = _event_modes(log)
    return tel


def _event_modes(log) -> list[dict]:
    try:
        evs = [e for e in log.events if e.get("kind") == "mode"]
    except (AttributeError, TypeError):
        return []
    if not evs:
        return []
    names = [str(e.get("mode") or e.get("name") or e.get("text") or "?").split()[-1].upper() for e in evs]
    return _mode_spans([float(e["t"]) for e in evs], names, _log_end(log))


def _combine_actuators(tel: Telemetry, de_t, de, th_t, th) -> None:
    """actuators = delta_e and throttle on the elevator's time base (throttle held between its samples)."""
    if de is None:
        return
    act = {"t": np.asarray(de_t, float), "delta_e": np.asarray(de, float)}
    if th is not None and len(th_t):
        k = np.clip(np.searchsorted(th_t, act["t"], side="right") - 1, 0, len(th_t) - 1)
        act["throttle"] = np.asarray(th, float)[k]
    else:
        act["throttle"] = np.full(len(act["t"]), np.nan)
    tel.actuators = act


def _load_ardupilot(rd: _Reader, elevator_range) -> Telemetry:
    tel = Telemetry(kind="ardupilot")
    P = tel.parameters = log_parameters(rd.log)
    ch = tel.channels
    # IMU: the primary instance (INS_... has no "primary" parameter: instance 0 unless it is unhealthy).
    imu_t = rd.instance("/ardupilot/IMU", 0)
    if imu_t is not None:
        a = rd.cols(imu_t)
        if _ok(a, "GyrY", "AccX", "AccZ", n=10) and "GH" in a and np.nanmean(a["GH"]) < 0.5:
            other = [t for t in rd.log.topics if t.startswith("/ardupilot/IMU/") and t != imu_t]
            if other:
                imu_t, a = other[0], rd.cols(other[0])
        if _ok(a, "GyrY", "AccX", "AccZ", n=10):
            tel.imu = {"t": a["t"], "ax": _finite(a, "AccX"), "az": _finite(a, "AccZ"), "gyro": _finite(a, "GyrY"),
                       "h": np.full(len(a["t"]), np.nan)}
            tel.source = imu_t
            ch["pitch rate, accelerations"] = f"{imu_t.split('/', 2)[2]} GyrY, AccX, AccZ"
    att = "/ardupilot/ATT" if rd.has("/ardupilot/ATT") else ("/ardupilot/AHR2" if rd.has("/ardupilot/AHR2") else None)
    if att is not None:
        a = rd.cols(att)
        if _ok(a, "Pitch", n=10):
            th = np.radians(_finite(a, "Pitch"))
            q = np.interp(a["t"], tel.imu["t"], tel.imu["gyro"]) if tel.imu is not None else np.gradient(th, a["t"])
            tel.attitude = {"t": a["t"], "theta": th, "q": q}
            if "DesPitch" in a:
                tel.attitude["theta_cmd"] = np.radians(_finite(a, "DesPitch"))
            ch["pitch"] = f"{att.split('/')[-1]} Pitch" + (" (DesPitch: commanded)" if "DesPitch" in a else "")
    arsp = rd.instance("/ardupilot/ARSP", int(P.get("ARSPD_PRIMARY", 0)))
    if arsp is not None:
        a = rd.cols(arsp)
        if _ok(a, "Airspeed"):
            tel.airspeed = {"t": a["t"], "V": _finite(a, "Airspeed")}
            ch["airspeed"] = f"{arsp.split('/', 2)[2]} Airspeed (EAS)"
    if tel.airspeed is None:
        why = ("ARSPD_TYPE 0: no airspeed sensor" if P.get("ARSPD_TYPE", 1) == 0
               else "ARSPD_ENABLE 0: no airspeed sensor" if P.get("ARSPD_ENABLE", 1) == 0 else "no ARSP messages")
        tel.notes.append(f"no measured airspeed ({why}); CTUN.As, where logged, is the autopilot's synthetic "
                         "estimate and is not used as a measurement")
    if rd.has("/ardupilot/AOA"):
        a = rd.cols("/ardupilot/AOA")
        if _ok(a, "AOA"):
            tel.alpha = {"t": a["t"], "alpha": np.radians(_finite(a, "AOA"))}
            ch["angle of attack"] = "AOA AOA (ArduPlane's own estimate from airspeed and inertial velocity, not a vane)"
    baro = rd.instance("/ardupilot/BARO", int(P.get("BARO_PRIMARY", 0)))
    if baro is not None:
        a = rd.cols(baro)
        if _ok(a, "Alt"):
            tel.baro = {"t": a["t"], "h": _finite(a, "Alt")}
            ch["baro altitude"] = f"{baro.split('/', 2)[2]} Alt"
    gps = rd.instance("/ardupilot/GPS", 0)
    if gps is not None:
        a = rd.cols(gps)
        if _ok(a, "Alt", "Spd", "GCrs"):
            good = _finite(a, "Status") >= 3 if "Status" in a else np.ones(len(a["t"]), bool)
            if good.sum() > 3:
                crs = np.radians(_finite(a, "GCrs"))[good]
                spd = _finite(a, "Spd")[good]
                vd = _finite(a, "VZ")[good] if "VZ" in a else np.full(int(good.sum()), np.nan)
                tel.gps = {"t": a["t"][good], "h": _finite(a, "Alt")[good], "speed": spd,
                           "vn": spd * np.cos(crs), "ve": spd * np.sin(crs), "vd": vd}
                ch["GPS altitude, ground velocity"] = f"{gps.split('/', 2)[2]} Alt, Spd, GCrs, VZ (Status >= 3)"
    if tel.baro is None:
        if tel.gps is not None:
            tel.baro = {"t": tel.gps["t"], "h": tel.gps["h"] - float(tel.gps["h"][0])}
            tel.notes.append("no BARO: the altitude measurement is the GPS altitude (relative to its first fix)")
            ch["baro altitude"] = "none (GPS Alt used instead)"
    for prefix in ("/ardupilot/XKF2", "/ardupilot/NKF2", "/ardupilot/EKF2", "/ardupilot/DCM"):
        w = rd.instance(prefix, 0)
        if w is not None:
            a = rd.cols(w)
            if _ok(a, "VWN", "VWE"):
                tel.wind = {"t": a["t"], "wn": _finite(a, "VWN"), "we": _finite(a, "VWE")}
                ch["wind"] = f"{w.split('/', 2)[2]} VWN, VWE"
                break
    # Servo outputs, elevator, throttle.
    de_t = de = th_t = th = None
    if rd.has("/ardupilot/RCOU"):
        a = rd.cols("/ardupilot/RCOU")
        pwm = {int(k[1:]): _finite(a, k) for k in a if k[:1] == "C" and k[1:].isdigit()}
        if pwm and len(a["t"]) > 1:
            tel.servo_pwm = {"t": a["t"], **{str(k): v for k, v in pwm.items()}}
            el = elevator_from_pwm(pwm, P)
            if el is not None:
                e, how = el
                tel.elevator = {"t": a["t"], "e": e}
                ch["elevator"] = f"RCOU {how}"
                e_surf = e
                if how.endswith("FUNCTION 19)"):
                    c = int(how[5:how.index(" ")])
                    tel.elevator["pwm"] = pwm[c]
                    if c == 2 and any(k.startswith("SIM_") for k in P):
                        # ArduPilot's SITL plane moves its elevator by (PWM2 - 1500)/500 of full travel
                        # (SIM_Plane: SERVO2_MIN/MAX/TRIM/REVERSED are not used by the physics)
                        e_surf = (pwm[2] - 1500.0) / 500.0
                        tel.notes.append("ArduPilot SITL log (SIM_* parameters): delta_e is the simulated surface, "
                                         "(PWM2 - 1500)/500 of the deflection range, as SIM_Plane moves it; "
                                         "the normalized elevator stays the autopilot's (SERVO2_MIN/MAX/TRIM)")
                        if P.get("SIM_SERVO_SPEED", 0) > 0:
                            tel.notes.append(f"SIM_SERVO_SPEED {P['SIM_SERVO_SPEED']:g}: the simulated servo lags "
                                             "the logged PWM (not modelled by the fits)")
                de_t, de = a["t"], deflection(e_surf, elevator_range)
            thr = [c for c in pwm if P.get(f"SERVO{c}_FUNCTION") == AP_THROTTLE]
            if not thr and "RCMAP_THROTTLE" in P and not any(k.startswith("SERVO") for k in P):
                thr = [int(P["RCMAP_THROTTLE"])] if int(P["RCMAP_THROTTLE"]) in pwm else []
            if thr:
                c = thr[0]
                pre = f"SERVO{c}_" if f"SERVO{c}_MIN" in P else f"RC{c}_"
                th_t = a["t"]
                th = throttle_from_pwm(pwm[c], P.get(pre + "MIN", 1000.0), P.get(pre + "MAX", 2000.0),
                                       P.get(pre + "REVERSED", 0.0) not in (0, 0.0) or P.get(pre + "REV", 1.0) < 0)
                ch["throttle"] = f"RCOU C{c} ({pre}FUNCTION 70, {pre}MIN/MAX)"
    if tel.elevator is None and rd.has("/ardupilot/AETR"):
        a = rd.cols("/ardupilot/AETR")
        if _ok(a, "Elev"):
            e = _finite(a, "Elev") / 4500.0
            tel.elevator = {"t": a["t"], "e": e}
            de_t, de = a["t"], deflection(e, elevator_range)
            ch["elevator"] = "AETR Elev / 4500 (the commanded elevator before mixing; no elevator servo output)"
    if th is None:
        for topic, key, scale in (("/ardupilot/AETR", "Thr", 0.01), ("/ardupilot/CTUN", "ThO", 0.01),
                                  ("/ardupilot/CTUN", "ThrOut", 0.01)):
            if rd.has(topic) and key in rd.cols(topic):
                a = rd.cols(topic)
                th_t, th = a["t"], np.clip(_finite(a, key) * scale, 0.0, 1.0)
                ch["throttle"] = f"{topic.split('/')[-1]} {key} (%)"
                break
    if th is not None:
        tel.throttle = {"t": th_t, "throttle": th}
    if de is not None:
        _combine_actuators(tel, de_t, de, th_t, th)
    elif tel.elevator is not None:
        tel.notes.append("elevator known only as the autopilot's normalized output (+1 full nose-up): give a "
                         "deflection range (aircraft file or --elevator-range) for delta_e in degrees")
    if tel.elevator is None:
        tel.notes.append("no elevator: " + ("no RCOU (servo outputs) or AETR messages in the log"
                                            if not rd.has("/ardupilot/RCOU") else
                                            "no output channel has SERVOn_FUNCTION 19 (elevator), 77/78 (elevons) "
                                            "or 79/80 (V-tail)"))
    if rd.has("/ardupilot/MODE"):
        a = rd.cols("/ardupilot/MODE")
        num = a.get("ModeNum", a.get("Mode"))
        if num is not None:
            from pymavlink import mavutil

            names = [mavutil.mode_mapping_apm.get(int(n), f"mode {int(n)}") for n in np.asarray(num, float)]
            tel.modes = _mode_spans(a["t"], names, _log_end(rd.log))
    if rd.has("/ardupilot/VER"):
        a = rd.cols("/ardupilot/VER")
        if "FWS" in a and len(a["FWS"]):
            tel.vehicle = str(a["FWS"][0])
    if not tel.vehicle and rd.has("/ardupilot/MSG"):
        a = rd.cols("/ardupilot/MSG")
        for m in a.get("Message", []):
            if isinstance(m, str) and m.startswith(("ArduPlane", "ArduCopter", "ArduRover", "APM:")):
                tel.vehicle = m
                break
    if (tel.source or att) and "TimeMS" in rd.cols(tel.source or att):
        tel.notes.append("old DataFlash layout (TimeMS clock, ms resolution)")
    return tel


def _hold_valid(pwm: np.ndarray) -> tuple[np.ndarray, int] | None:
    """PWM with the samples reading 0 (channel not output) replaced by the last output value, and the
    index of the first output sample (before it the array holds that first value); None when the
    channel was never output."""
    good = np.isfinite(pwm) & (pwm > 0)
    if not good.any():
        return None
    first = int(np.argmax(good))
    idx = np.maximum.accumulate(np.where(good, np.arange(len(pwm)), -1))
    idx[idx < 0] = first
    return pwm[idx], first


def _servo_map_actuators(rd: _Reader, tel: Telemetry, aircraft) -> None:
    """The morph (and other) actuators the aircraft's ArduPilot servo map names, from RCOU, converted
    by the map's own :meth:`~perchlink.geometry.servo_map.ServoChannel.value` (the JSON backend's
    conversion), checked against the log's SERVOn_FUNCTION/MIN/MAX/TRIM/REVERSED (one note per kind
    of disagreement).

    Which wins: on a pass-through channel (SERVOn_FUNCTION 0 or 1: the PWM is the ground station's
    DO_SET_SERVO value, which ArduPilot does not scale) the map converts PWM to the actuator and the
    log's MIN/MAX/REVERSED are only checked; a channel whose logged function differs from the map's is
    not read (the log wins: the channel carries something else). ``delta_e`` and ``throttle`` stay
    read through the log's own parameters (ArduPilot scaled its output with them); a map of the
    aircraft's own that disagrees with them is noted. A channel reading PWM 0 (not output) holds the
    actuator where it was, at the aircraft's default before its first output, as the JSON backend does;
    a channel never output is left out (the configuration is the aircraft's default)."""
    from ..geometry.servo_map import PASS_THROUGH_FUNCTIONS, resolve_servo_map

    if tel.servo_pwm is None or not getattr(aircraft, "actuators", None):
        return
    try:
        smap = resolve_servo_map(aircraft)
    except Exception as e:  # noqa: BLE001 - an unusable [ardupilot] table: said, the log read without it
        tel.notes.append(f"servo map of {getattr(aircraft, 'name', 'the aircraft')} not usable ({e}): morph "
                         "actuators not read from RCOU")
        return
    P = tel.parameters
    t = np.asarray(tel.servo_pwm["t"], float)
    own = not smap.source.startswith("default")
    where = ("servo map " + (Path(smap.source).name if smap.source.endswith(".toml") else smap.source) if own
             else "default servo map (morph on 9-11; the aircraft has none of its own)")
    read: dict[str, list[np.ndarray]] = {}
    how: dict[str, list[str]] = {}
    funcs, scaled, passed, never, late = [], [], [], [], []
    for c in sorted(smap.channels, key=lambda c: c.channel):
        pre = f"SERVO{c.channel}_"
        fn = P.get(pre + "FUNCTION")
        passthrough = c.function in PASS_THROUGH_FUNCTIONS
        if fn is not None and int(fn) != c.function and not (passthrough and int(fn) in PASS_THROUGH_FUNCTIONS):
            funcs.append(f"{pre}FUNCTION {int(fn)} (map {c.function}: {c.actuator})")
            continue
        angle_type = not passthrough and c.actuator != "throttle"  # a range-type output (throttle) has no trim
        diff = [f"{k} {P[pre + k]:g} (map {v:g})" for k, v in
                (("MIN", c.pwm_min), ("MAX", c.pwm_max), ("TRIM", c.pwm_trim)) if pre + k in P and P[pre + k] != v
                and (k != "TRIM" or angle_type)]
        if pre + "REVERSED" in P and P[pre + "REVERSED"] not in (0, 0.0):
            diff.append(f"REVERSED {P[pre + 'REVERSED']:g}")
        if c.actuator in ("delta_e", "throttle"):
            if diff and own:
                scaled.append(f"{pre}{', '.join(diff)}")
            continue
        if c.actuator not in aircraft.actuators:
            continue
        raw = tel.servo_pwm.get(str(c.channel))
        held = _hold_valid(np.asarray(raw, float)) if raw is not None else None
        if held is None:
            never.append(f"C{c.channel} ({c.actuator})")
            continue
        if diff:
            passed.append(f"{pre}{', '.join(diff)}")
        pwm, first = held
        v = c.value(pwm)
        if first > 0:
            v[:first] = aircraft.actuators[c.actuator].default
            late.append(f"C{c.channel} ({c.actuator}) until t = {t[first]:.1f} s")
        read.setdefault(c.actuator, []).append(v)
        how.setdefault(c.actuator, []).append(f"C{c.channel}")
    if funcs:
        tel.notes.append(f"the log's servo functions differ from the {where}: {'; '.join(funcs)}: the log wins, those "
                         "outputs are not read as the map says")
    if scaled:
        tel.notes.append(f"the log's {'; '.join(scaled)} differ from the {where}: delta_e and throttle are read with "
                         "the log's parameters (ArduPilot scaled its output with them)")
    if passed:
        tel.notes.append(f"the log's {'; '.join(passed)} differ from the {where} on pass-through outputs: the map "
                         "wins (ArduPilot does not scale a DO_SET_SERVO PWM; the airframe's servo does)")
    if never and own:
        tel.notes.append(f"RCOU {', '.join(never)} never output (PWM 0): the aircraft's default configuration "
                         "there, where the JSON backend holds it")
    if late:
        tel.notes.append(f"RCOU {', '.join(late)} read PWM 0 (not output): the aircraft's default until then (the "
                         "JSON backend holds a channel reading 0 at its start position)")
    if not read:
        return
    if tel.actuators is None:
        tel.notes.append(f"{', '.join(read)} read from RCOU but no elevator: no actuator channels")
        return
    at = np.asarray(tel.actuators["t"], float)
    for name, vals in read.items():
        v = np.mean(vals, axis=0)
        tel.actuators[name] = v if len(at) == len(t) and np.array_equal(at, t) else np.interp(at, t, v)
        tel.channels[name] = (f"RCOU {'+'.join(how[name])} ({where}: PWM -> {name} as the JSON backend converts "
                              "it; PWM 0 holds the last output)")


def _quat_pitch(a: dict) -> np.ndarray:
    w, x, y, z = (_finite(a, f"q[{i}]") for i in range(4))
    return np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))


def _load_px4(rd: _Reader, elevator_range) -> Telemetry:
    tel = Telemetry(kind="px4")
    P = tel.parameters = log_parameters(rd.log)
    ch = tel.channels
    sc = rd.instance("/px4/sensor_combined", 0)
    if sc is not None:
        a = rd.cols(sc)
        if _ok(a, "gyro_rad[1]", "accelerometer_m_s2[0]", "accelerometer_m_s2[2]", n=10):
            tel.imu = {"t": a["t"], "ax": _finite(a, "accelerometer_m_s2[0]"),
                       "az": _finite(a, "accelerometer_m_s2[2]"), "gyro": _finite(a, "gyro_rad[1]"),
                       "h": np.full(len(a["t"]), np.nan)}
            tel.source = sc
            ch["pitch rate, accelerations"] = "sensor_combined gyro_rad[1], accelerometer_m_s2[0], [2]"
    va = rd.instance("/px4/vehicle_attitude", 0)
    if va is not None:
        a = rd.cols(va)
        if _ok(a, "q[0]", "q[1]", "q[2]", "q[3]", n=10):
            th = _quat_pitch(a)
            q = np.interp(a["t"], tel.imu["t"], tel.imu["gyro"]) if tel.imu is not None else np.gradient(th, a["t"])
            tel.attitude = {"t": a["t"], "theta": th, "q": q}
            ch["pitch"] = "vehicle_attitude q (pitch = asin 2(q0 q2 - q3 q1))"
    for prefix, key in (("/px4/airspeed_validated", "indicated_airspeed_m_s"),
                        ("/px4/airspeed", "indicated_airspeed_m_s")):
        t = rd.instance(prefix, 0)
        if t is not None and _ok(rd.cols(t), key):
            a = rd.cols(t)
            tel.airspeed = {"t": a["t"], "V": _finite(a, key)}
            ch["airspeed"] = f"{prefix.split('/')[-1]} {key}"
            break
    ad = rd.instance("/px4/vehicle_air_data", 0)
    if ad is not None and _ok(rd.cols(ad), "baro_alt_meter"):
        a = rd.cols(ad)
        tel.baro = {"t": a["t"], "h": _finite(a, "baro_alt_meter")}
        ch["baro altitude"] = "vehicle_air_data baro_alt_meter"
    gp = rd.instance("/px4/vehicle_gps_position", 0) or rd.instance("/px4/sensor_gps", 0)
    if gp is not None:
        a = rd.cols(gp)
        if _ok(a, "vel_n_m_s", "vel_e_m_s"):
            if "altitude_msl_m" in a:
                h = _finite(a, "altitude_msl_m")
            else:
                h = _finite(a, "alt") * 1e-3 if "alt" in a else np.full(len(a["t"]), np.nan)
            good = _finite(a, "fix_type") >= 3 if "fix_type" in a else np.ones(len(a["t"]), bool)
            vn, ve = _finite(a, "vel_n_m_s"), _finite(a, "vel_e_m_s")
            vd = _finite(a, "vel_d_m_s") if "vel_d_m_s" in a else np.full(len(vn), np.nan)
            if good.sum() > 3:
                tel.gps = {"t": a["t"][good], "h": h[good], "vn": vn[good], "ve": ve[good], "vd": vd[good],
                           "speed": np.hypot(vn, ve)[good]}
                ch["GPS altitude, ground velocity"] = f"{gp.split('/')[2]} alt (mm) / altitude_msl_m, vel_n/e/d_m_s"
    for prefix, kn, ke in (("/px4/wind_estimate", "windspeed_north", "windspeed_east"),
                           ("/px4/wind", "windspeed_north", "windspeed_east")):
        t = rd.instance(prefix, 0)
        if t is not None and _ok(rd.cols(t), kn, ke):
            a = rd.cols(t)
            tel.wind = {"t": a["t"], "wn": _finite(a, kn), "we": _finite(a, ke)}
            ch["wind"] = f"{prefix.split('/')[-1]} {kn}, {ke}"
            break
    vs = rd.instance("/px4/vehicle_status", 0)
    rotary = False
    if vs is not None:
        a = rd.cols(vs)
        n = len(a["t"])
        if "vehicle_type" in a:
            rot = _finite(a, "vehicle_type") == 1  # VEHICLE_TYPE_ROTARY_WING
        elif "is_rotary_wing" in a:
            rot = _finite(a, "is_rotary_wing") > 0.5
        else:
            rot = np.zeros(n, bool)
        rotary = bool(n and rot.all())
        if "nav_state" in a and n:
            # one span per (nav_state, multicopter or not): a VTOL's hover phases are attitude-stabilised
            # in every mode, so closed loop even in MANUAL
            names = [PX4_NAV_STATES.get(int(v), f"nav_state {int(v)}") + (" (multicopter)" if r else "")
                     for v, r in zip(_finite(a, "nav_state"), rot)]
            tel.modes = _mode_spans(a["t"], names, _log_end(rd.log))
            for m in tel.modes:
                if m["name"].endswith("(multicopter)"):
                    m["closed_loop"] = True
        vtol = "is_vtol" in a and n and bool(np.nanmax(_finite(a, "is_vtol")) > 0)
        if vtol:
            tel.vehicle = "VTOL in multicopter mode" if rotary else (
                "VTOL (multicopter and fixed-wing phases)" if rot.any() else "VTOL in fixed-wing mode")
        else:
            tel.vehicle = "multicopter" if rotary else "fixed-wing"
    if "SYS_AUTOSTART" in P:
        tel.vehicle = (tel.vehicle + f", SYS_AUTOSTART {int(P['SYS_AUTOSTART'])}").lstrip(", ")
    # Elevator: control allocation (actuator_servos + CA_SV_CSn_TYPE), else the fixed-wing pitch control.
    de_t = de = th_t = th = None
    types = {i: int(P[f"CA_SV_CS{i}_TYPE"]) for i in range(16) if f"CA_SV_CS{i}_TYPE" in P}
    srv = rd.instance("/px4/actuator_servos", 0)
    if types and srv is not None:
        a = rd.cols(srv)
        by = {}
        for i, ty in sorted(types.items()):
            by.setdefault(ty, i)

        def c(i):
            # A servo's control times the sign of its pitch torque (CA_SV_CSn_TRQ_P, default +1): +1 nose-up.
            return _finite(a, f"control[{i}]") * (-1.0 if P.get(f"CA_SV_CS{i}_TRQ_P", 1.0) < 0 else 1.0)

        e = how = None
        if PX4_ELEVATOR in by and f"control[{by[PX4_ELEVATOR]}]" in a:
            e, how = c(by[PX4_ELEVATOR]), f"actuator_servos control[{by[PX4_ELEVATOR]}] (CA_SV_CS TYPE 3 elevator)"
        else:
            for lt, rt, what in ((PX4_VTAIL_LEFT, PX4_VTAIL_RIGHT, "V-tail"), (PX4_ELEVON_LEFT, PX4_ELEVON_RIGHT,
                                                                                "elevons")):
                if lt in by and rt in by:
                    e = 0.5 * (c(by[lt]) + c(by[rt]))
                    how = (f"actuator_servos control[{by[lt]}], control[{by[rt]}] ({what} mixed back: mean, "
                           "each signed by its CA_SV_CSn_TRQ_P)")
                    break
        if e is not None:
            tel.elevator = {"t": a["t"], "e": e}
            ch["elevator"] = how
            de_t, de = a["t"], deflection(e, elevator_range)
    if tel.elevator is None:
        grp = "/px4/actuator_controls_1" if rd.has("/px4/actuator_controls_1/0") and "VT_TYPE" in P \
            else "/px4/actuator_controls_0"
        t = rd.instance(grp, 0)
        if t is not None and _ok(rd.cols(t), "control[1]"):
            a = rd.cols(t)
            e = _finite(a, "control[1]")
            tel.elevator = {"t": a["t"], "e": e}
            de_t, de = a["t"], deflection(e, elevator_range)
            ch["elevator"] = (f"{grp.split('/')[-1]} control[1] (the fixed-wing pitch control, -1..1, before the "
                              "mixer: PX4's mixer files are not in the log, so the PWM of actuator_outputs cannot be "
                              "mapped to a surface)")
            if rotary:
                tel.notes.append("the fixed-wing pitch control of a VTOL in multicopter mode does not fly the "
                                 "aircraft (the rotors do)")
    for grp in ("/px4/actuator_controls_0", "/px4/actuator_motors"):
        t = rd.instance(grp, 0)
        key = "control[3]" if "controls" in grp else "control[0]"
        if t is not None and _ok(rd.cols(t), key):
            a = rd.cols(t)
            th_t, th = a["t"], np.clip(_finite(a, key), 0.0, 1.0)
            ch["throttle"] = f"{grp.split('/')[-1]} {key}"
            break
    ao = rd.instance("/px4/actuator_outputs", 0)
    if ao is not None:
        a = rd.cols(ao)
        outs = sorted(int(k[7:-1]) for k in a if k.startswith("output[") and k.endswith("]"))
        n = int(np.nanmax(_finite(a, "noutputs"))) if "noutputs" in a and len(a["t"]) else len(outs)
        if outs and len(a["t"]) > 1:
            tel.servo_pwm = {"t": a["t"], **{str(i + 1): _finite(a, f"output[{i}]") for i in outs[:max(n, 1)]}}
    if th is not None:
        tel.throttle = {"t": th_t, "throttle": th}
    if de is not None:
        _combine_actuators(tel, de_t, de, th_t, th)
    if tel.airspeed is None:
        tel.notes.append("no airspeed_validated/airspeed messages: no measured airspeed")
    tel.notes.append("PX4 logs no angle of attack")
    return tel


def _mavlink_extras(rd: _Reader, tel: Telemetry, elevator_range) -> None:
    """GPS, wind, modes and servo PWM from MAVLink topics (the estimator's own mapping gives the rest)."""
    best: dict[str, tuple[int, str]] = {}
    for topic, n in rd.log.topics.items():
        parts = topic.split("/")
        if len(parts) == 5 and parts[1] == "mavlink" and parts[2] != "raw":
            if parts[4] not in best or n > best[parts[4]][0]:
                best[parts[4]] = (n, topic)
    tops = {k: v[1] for k, v in best.items()}
    ch = tel.channels
    if "PARAM_VALUE" in tops and not tel.parameters:
        a = rd.cols(tops["PARAM_VALUE"])
        seen: dict[str, float] = {}
        for t, name, val in zip(a["t"], a.get("param_id", []), a.get("param_value", [])):
            if not isinstance(name, str) or _num(val) is None:
                continue
            if name in seen and seen[name] != float(val) and not name.startswith("STAT_"):
                tel.notes.append(f"parameter {name} changed to {float(val):g} at {t:.1f} s (PARAM_VALUE)")
            elif name not in seen and not name.startswith("STAT_") and len(a["t"]) < 100:
                tel.notes.append(f"parameter {name} = {float(val):g} sent at {t:.1f} s (PARAM_VALUE)")
            seen[name] = float(val)
        tel.parameters = seen
    if tel.imu is None:
        for name in ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
            if name in tops:
                a = rd.cols(tops[name])
                if _ok(a, "xacc", "zacc", "ygyro", n=10):
                    g0 = 9.80665e-3
                    tel.imu = {"t": a["t"], "ax": _finite(a, "xacc") * g0, "az": _finite(a, "zacc") * g0,
                               "gyro": _finite(a, "ygyro") * 1e-3, "h": np.full(len(a["t"]), np.nan)}
                    tel.source = tops[name]
                    ch["pitch rate, accelerations"] = f"{name} ygyro (mrad/s), xacc, zacc (mg)"
                    tel.notes.append(f"IMU from {name} (mg, mrad/s; no HIGHRES_IMU)")
                    if tel.attitude is not None:
                        tel.attitude["q"] = np.interp(tel.attitude["t"], tel.imu["t"], tel.imu["gyro"])
                    break
    if "GPS_RAW_INT" in tops:
        a = rd.cols(tops["GPS_RAW_INT"])
        if _ok(a, "alt", "vel", "cog"):
            good = _finite(a, "fix_type") >= 3 if "fix_type" in a else np.ones(len(a["t"]), bool)
            if good.sum() > 3:
                spd = _finite(a, "vel")[good] / 100.0
                crs = np.radians(_finite(a, "cog")[good] / 100.0)
                tel.gps = {"t": a["t"][good], "h": _finite(a, "alt")[good] / 1000.0, "speed": spd,
                           "vn": spd * np.cos(crs), "ve": spd * np.sin(crs), "vd": np.full(int(good.sum()), np.nan)}
                ch["GPS altitude, ground velocity"] = "GPS_RAW_INT alt, vel, cog"
    if "GLOBAL_POSITION_INT" in tops:
        a = rd.cols(tops["GLOBAL_POSITION_INT"])
        if _ok(a, "vx", "vy", "vz", "alt"):
            vn, ve = _finite(a, "vx") / 100.0, _finite(a, "vy") / 100.0
            g = {"t": a["t"], "h": _finite(a, "alt") / 1000.0, "vn": vn, "ve": ve, "vd": _finite(a, "vz") / 100.0,
                 "speed": np.hypot(vn, ve)}
            if tel.gps is None:
                tel.gps = g
                ch["GPS altitude, ground velocity"] = "GLOBAL_POSITION_INT (the autopilot's fused position)"
            else:
                tel.gps["vd"] = np.interp(tel.gps["t"], g["t"], g["vd"])
    if "WIND" in tops:
        a = rd.cols(tops["WIND"])
        if _ok(a, "direction", "speed"):
            # MAVLink WIND.direction is where the wind comes FROM (deg); the air moves the other way.
            d = np.radians(_finite(a, "direction"))
            s = _finite(a, "speed")
            tel.wind = {"t": a["t"], "wn": -s * np.cos(d), "we": -s * np.sin(d)}
            ch["wind"] = "WIND direction (from), speed"
    if "SERVO_OUTPUT_RAW" in tops:
        a = rd.cols(tops["SERVO_OUTPUT_RAW"])
        pwm = {int(k[5:-4]): _finite(a, k) for k in a if k.startswith("servo") and k.endswith("_raw")
               and k[5:-4].isdigit()}
        if pwm and len(a["t"]) > 1:
            tel.servo_pwm = {"t": a["t"], **{str(k): v for k, v in sorted(pwm.items())}}
            P = tel.parameters or log_parameters(rd.log)
            tel.parameters = P
            ap = "HEARTBEAT" in tops and np.any(_finite(rd.cols(tops["HEARTBEAT"]), "autopilot") == 3)
            if ap and not any(k.startswith(("SERVO", "RC")) for k in P):
                # No servo parameters in the log: ArduPlane's defaults (SERVO2 elevator, SERVO3 throttle).
                P = dict(P, SERVO2_FUNCTION=AP_ELEVATOR, SERVO3_FUNCTION=AP_THROTTLE, SERVO2_MIN=1100.0,
                         SERVO2_MAX=1900.0, SERVO2_TRIM=1500.0, SERVO3_MIN=1100.0, SERVO3_MAX=1900.0)
                tel.notes.append("the log holds no SERVOn parameters: ArduPlane's defaults assumed (output 2 "
                                 "elevator, 1100/1500/1900 us, not reversed; output 3 throttle): the elevator's "
                                 "sign and scale are not known from the log")
            el = elevator_from_pwm(pwm, P) if P else None
            if el is not None and tel.actuators is None:
                e, how = el
                tel.elevator = {"t": a["t"], "e": e}
                ch["elevator"] = f"SERVO_OUTPUT_RAW {how}"
                de = deflection(e, elevator_range)
                th = None
                thr = [c for c in pwm if P.get(f"SERVO{c}_FUNCTION") == AP_THROTTLE]
                if thr:
                    c = thr[0]
                    th = throttle_from_pwm(pwm[c], P.get(f"SERVO{c}_MIN", 1000.0), P.get(f"SERVO{c}_MAX", 2000.0),
                                           P.get(f"SERVO{c}_REVERSED", 0.0) not in (0, 0.0))
                elif tel.throttle is not None:
                    th = np.interp(a["t"], tel.throttle["t"], tel.throttle["throttle"])
                if de is not None:
                    _combine_actuators(tel, a["t"], de, a["t"], th)
            elif el is None and tel.actuators is None and not P:
                tel.notes.append("SERVO_OUTPUT_RAW present but the log holds no SERVOn_FUNCTION parameters: the "
                                 "elevator channel is unknown")
    if tel.actuators is not None and tel.elevator is None and "delta_e" in tel.actuators:
        # perchlink's own vehicle: delta_e in radians already; normalized by the range (else 20 deg, said so)
        if elevator_range is not None:
            lo, hi = (-abs(elevator_range), abs(elevator_range)) if np.ndim(elevator_range) == 0 else elevator_range
            half = max(abs(float(lo)), abs(float(hi)))
        else:
            half = math.radians(20.0)
            tel.notes.append("elevator normalized by +-20 deg (no deflection range given)")
        tel.elevator = {"t": tel.actuators["t"], "e": -np.asarray(tel.actuators["delta_e"], float) / half}
        ch.setdefault("elevator", "ACTUATOR_OUTPUT_STATUS actuator[3] (delta_e, rad)")
    md = (getattr(rd.log, "metadata", {}) or {}).get("perchlink") or {}
    if not tel.modes and md.get("kind") in ("simulate", "sitl", "demo"):
        tel.vehicle = tel.vehicle or f"perchlink {md.get('kind')} ({md.get('aircraft', 'aircraft not stated')})"
        tel.modes = [{"t0": float(rd.log.t_start), "t1": _log_end(rd.log), "name": f"perchlink {md.get('kind')}",
                      "closed_loop": False}]
    if "HEARTBEAT" in tops:
        a = rd.cols(tops["HEARTBEAT"])
        if _ok(a, "custom_mode", "autopilot", n=0):
            ap = _finite(a, "autopilot")
            if np.any(ap == 3):  # MAV_AUTOPILOT_ARDUPILOTMEGA
                from pymavlink import mavutil

                k = ap == 3
                names = [mavutil.mode_mapping_apm.get(int(m), f"mode {int(m)}") for m in _finite(a, "custom_mode")[k]]
                tel.modes = _mode_spans(a["t"][k], names, _log_end(rd.log))
                tel.vehicle = tel.vehicle or "ArduPilot (MAVLink HEARTBEAT)"
            elif np.any(ap == 0):  # MAV_AUTOPILOT_GENERIC: perchlink's own vehicle flies its commands open loop
                tel.vehicle = tel.vehicle or "perchlink SITL (no autopilot)"
                tel.modes = [{"t0": float(a["t"][0]), "t1": _log_end(rd.log), "name": "perchlink (open loop)",
                              "closed_loop": False}]


__all__ = ["Telemetry", "load_telemetry", "elevator_from_pwm", "normalized_from_pwm", "throttle_from_pwm",
           "deflection", "log_parameters", "source_kind", "ACTUATORS"]

"""MAVLink telemetry made from a flight log that holds none (an imported DataFlash or ULog), so that
``perchlink replay`` lets a ground station watch it.

From the log's own channels (:func:`perchlink.recording.sources.load_telemetry` for airspeed,
baro altitude, throttle, flight modes and servo PWM; :mod:`perchlink.recording.flight` for attitude
and GPS), as the vehicle (system 1, component 1) would have sent them:

=====================  =====================================================================
HEARTBEAT (1 Hz)        vehicle type and autopilot (ArduPilot: from the firmware name; PX4),
                        ``base_mode`` custom-mode enabled, ``custom_mode`` = the flight mode
                        at that time (ArduPilot mode number; PX4 main/sub mode)
ATTITUDE                roll, pitch, yaw (rad) and body rates, at the log's attitude rate
                        (at most :data:`MAX_HZ`)
VFR_HUD                 airspeed, ground speed, heading, throttle (%), altitude, climb rate
GLOBAL_POSITION_INT     lat/lon (1e-7 deg), altitude MSL and relative to the first fix (mm),
                        NED velocity (cm/s), heading (cdeg), at the GPS rate
GPS_RAW_INT             fix type, position, satellites, at the GPS rate
SERVO_OUTPUT_RAW        servo 1..16 PWM (us), at the servo-output rate (at most :data:`MAX_HZ`)
STATUSTEXT              the log's text messages (``/sim/event`` kind ``message``)
=====================  =====================================================================

``time_boot_ms`` and ``time_usec`` are the log's own clock (time since the autopilot booted).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAX_HZ = 10.0
SYSID, COMPID = 1, 1

#: PX4 nav_state name -> (main mode, sub mode) of its MAVLink custom_mode (px4_custom_mode.h).
PX4_CUSTOM = {"MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO_MISSION": (4, 4), "AUTO_LOITER": (4, 3),
              "AUTO_RTL": (4, 5), "AUTO_TAKEOFF": (4, 2), "AUTO_LAND": (4, 6), "AUTO_FOLLOW_TARGET": (4, 8),
              "AUTO_PRECLAND": (4, 9), "ACRO": (5, 0), "OFFBOARD": (6, 0), "STAB": (7, 0), "RATTITUDE": (8, 0),
              "DESCEND": (4, 6), "AUTO_VTOL_TAKEOFF": (4, 10), "ORBIT": (3, 3)}
_AP_TYPES = (("Plane", mavlink.MAV_TYPE_FIXED_WING), ("Copter", mavlink.MAV_TYPE_QUADROTOR),
             ("Rover", mavlink.MAV_TYPE_GROUND_ROVER), ("Sub", mavlink.MAV_TYPE_SUBMARINE),
             ("Blimp", mavlink.MAV_TYPE_AIRSHIP))


def can_synthesize(log) -> bool:
    """Whether the log has DataFlash or ULog flight topics to make telemetry from."""
    return any(t.startswith(("/ardupilot/", "/px4/")) for t in log.topics)


def _decimate(t: np.ndarray, hz: float) -> np.ndarray:
    """Indices of ``t`` (sorted) at most ``hz`` apart."""
    keep, last = [], -math.inf
    step = 1.0 / hz
    for i, x in enumerate(t.tolist()):
        if x - last >= step * 0.8:
            keep.append(i)
            last = x
    return np.array(keep, dtype=np.int64)


def _at(ts: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    if ts is None or not len(ts):
        return np.full(len(t), np.nan)
    k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
    out = np.asarray(v, float)[k].copy()
    out[t < ts[0]] = np.nan
    return out


def _f(x: float, default: float = 0.0) -> float:
    return default if x is None or not math.isfinite(x) else float(x)


def _i(x: float, lo: int, hi: int, default: int = 0) -> int:
    if x is None or not math.isfinite(x):
        return default
    return int(min(max(round(x), lo), hi))


def _vehicle(log) -> tuple[int, int]:
    imp = log.metadata.get("perchlink.import") or {}
    if imp.get("source_format") == "ulog":
        vt = mavlink.MAV_TYPE_FIXED_WING
        params = log.metadata.get("perchlink.parameters") or {}
        try:
            vt = int(float(params.get("MAV_TYPE", vt)))
        except ValueError:
            pass
        return vt, mavlink.MAV_AUTOPILOT_PX4
    fw = imp.get("firmware", "")
    for word, vt in _AP_TYPES:
        if word in fw:
            return vt, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    return mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def _mode_numbers(log, px4: bool) -> list[tuple[float, int, str]]:
    """(t, custom_mode, name) at every mode change, from the /sim/event mode events."""
    out = []
    for e in log.events:
        if e.get("kind") != "mode":
            continue
        name = str(e.get("mode", "?"))
        if px4:
            main, sub = PX4_CUSTOM.get(name, (0, 0))
            cm = (main << 16) | (sub << 24)
        else:
            cm = int(e.get("mode_number", 0) or 0)
        out.append((float(e["t"]), cm, name))
    return out


def synthesize(log) -> tuple[list[tuple[float, bytes]], dict[str, int], list[str]]:
    """(log time s, MAVLink 2 frame) of the telemetry made from ``log``, in time order; the counts
    per message name; and notes on what the log lacks."""
    from ..recording.flight import attitude, position
    from ..recording.sources import load_telemetry

    tel = load_telemetry(log)
    att = attitude(log)
    pos = position(log)
    vtype, autopilot = _vehicle(log)
    px4 = autopilot == mavlink.MAV_AUTOPILOT_PX4
    modes = _mode_numbers(log, px4)
    mav = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
    out: list[tuple[float, int, object]] = []
    counts: dict[str, int] = {}
    notes: list[str] = []
    order = 0

    def emit(t: float, msg) -> None:
        nonlocal order
        out.append((t, order, msg))
        order += 1
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1

    t0, t1 = log.t_start, log.t_end
    if att is not None and len(att["t"]):
        t0, t1 = float(np.nanmin(att["t"])), float(np.nanmax(att["t"]))
    elif pos is not None and len(pos["t"]):
        t0, t1 = float(np.nanmin(pos["t"])), float(np.nanmax(pos["t"]))
    mt = np.array([m[0] for m in modes]) if modes else None
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for t in np.arange(t0, t1 + 1e-9, 1.0):
        cm = 0
        if modes:
            k = int(np.searchsorted(mt, t, side="right")) - 1
            cm = modes[max(k, 0)][1] if k >= 0 else 0
        emit(float(t), mavlink.MAVLink_heartbeat_message(vtype, autopilot, base, cm, mavlink.MAV_STATE_ACTIVE, 3))
    if att is not None:
        ta = att["t"]
        idx = _decimate(ta, MAX_HZ)
        for i in idx:
            emit(float(ta[i]), mavlink.MAVLink_attitude_message(
                _i(ta[i] * 1e3, 0, 2**32 - 1), _f(att["roll"][i]), _f(att["pitch"][i]), _f(att["yaw"][i]),
                _f(att["p"][i]), _f(att["q"][i]), _f(att["r"][i])))
    else:
        notes.append("no attitude topic: no ATTITUDE")
    # VFR_HUD on the attitude (else GPS) time base
    tb = att["t"][_decimate(att["t"], MAX_HZ)] if att is not None else \
        (pos["t"][_decimate(pos["t"], MAX_HZ)] if pos is not None else np.zeros(0))
    if len(tb):
        V = _at(tel.airspeed["t"], tel.airspeed["V"], tb) if tel.airspeed is not None else np.full(len(tb), np.nan)
        if tel.airspeed is None:
            notes.append("no airspeed in the log: VFR_HUD airspeed 0")
        gs = _at(pos["t"], np.hypot(pos["vn"], pos["ve"]), tb) if pos is not None else np.full(len(tb), np.nan)
        hdg = np.degrees(_at(att["t"], att["yaw"], tb)) if att is not None else np.full(len(tb), np.nan)
        thr_src = tel.actuators if tel.actuators is not None else tel.throttle
        thr = _at(thr_src["t"], thr_src["throttle"], tb) if thr_src is not None else np.full(len(tb), np.nan)
        if tel.baro is not None:
            alt = _at(tel.baro["t"], tel.baro["h"], tb)
            bt, bh = tel.baro["t"], tel.baro["h"]
            climb = _at(bt[1:], np.diff(bh) / np.maximum(np.diff(bt), 1e-3), tb) if len(bt) > 1 else alt * 0
        elif pos is not None:
            alt = _at(pos["t"], pos["alt"], tb)
            climb = -_at(pos["t"], pos["vd"], tb)
        else:
            alt = climb = np.full(len(tb), np.nan)
        for k, t in enumerate(tb.tolist()):
            emit(t, mavlink.MAVLink_vfr_hud_message(_f(V[k]), _f(gs[k]), _i(hdg[k] % 360 if math.isfinite(hdg[k])
                                                                            else 0, 0, 359),
                                                    _i(100 * thr[k], 0, 100), _f(alt[k]), _f(climb[k])))
    if pos is not None:
        ok = np.isfinite(pos["lat"]) & (pos["fix"] >= 2) if "fix" in pos else np.isfinite(pos["lat"])
        home = float(pos["alt"][ok][0]) if ok.any() else 0.0
        for k in range(len(pos["t"])):
            t = float(pos["t"][k])
            lat, lon = _i(pos["lat"][k] * 1e7, -2**31, 2**31 - 1), _i(pos["lon"][k] * 1e7, -2**31, 2**31 - 1)
            alt_mm = _i(pos["alt"][k] * 1e3, -2**31, 2**31 - 1)
            emit(t, mavlink.MAVLink_gps_raw_int_message(
                _i(t * 1e6, 0, 2**63 - 1), _i(pos["fix"][k], 0, 8), lat, lon, alt_mm, 65535, 65535,
                _i(100 * math.hypot(_f(pos["vn"][k]), _f(pos["ve"][k])), 0, 65534),
                _i(math.degrees(_f(pos["course"][k])) % 360 * 100, 0, 35999), _i(pos["sats"][k], 0, 254, 255)))
            emit(t, mavlink.MAVLink_global_position_int_message(
                _i(t * 1e3, 0, 2**32 - 1), lat, lon, alt_mm, _i((pos["alt"][k] - home) * 1e3, -2**31, 2**31 - 1),
                _i(100 * pos["vn"][k], -32768, 32767), _i(100 * pos["ve"][k], -32768, 32767),
                _i(100 * pos["vd"][k], -32768, 32767), _i(math.degrees(_f(pos["course"][k])) % 360 * 100, 0, 35999,
                                                        65535)))
    else:
        notes.append("no GPS topic: no GLOBAL_POSITION_INT, GPS_RAW_INT")
    if tel.servo_pwm is not None:
        sp = tel.servo_pwm
        idx = _decimate(sp["t"], MAX_HZ)
        chans = {int(k): v for k, v in sp.items() if k != "t" and str(k).isdigit()}
        for i in idx:
            vals = [_i(chans[c][i], 0, 65535) if c in chans else 0 for c in range(1, 17)]
            t = float(sp["t"][i])
            emit(t, mavlink.MAVLink_servo_output_raw_message(_i(t * 1e6, 0, 2**32 - 1), 0, *vals))
    else:
        notes.append("no servo outputs in the log: no SERVO_OUTPUT_RAW")
    for e in log.events:
        if e.get("kind") == "message":
            text = str(e.get("text", ""))[:50].encode("utf-8", "replace")[:50]
            emit(float(e["t"]), mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text, 0, 0))
    out.sort(key=lambda x: (x[0], x[1]))
    frames = []
    for t, _o, msg in out:  # packed in time order: the sequence numbers run on as a vehicle's would
        frames.append((t, bytes(msg.pack(mav))))
        mav.seq = (mav.seq + 1) % 256
    return frames, counts, notes

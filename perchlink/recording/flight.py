"""The lateral and navigation channels of any log, for showing and re-sending a flight.

:func:`perchlink.recording.sources.load_telemetry` maps the longitudinal channels (airspeed, pitch,
pitch rate, accelerations, altitude, elevator, throttle, modes, servo PWM) of MAVLink, DataFlash
(``/ardupilot/*``) and ULog (``/px4/*``) topics. This module adds what a viewer and a ground station
also want, from the same three sources, in SI units and radians:

* :func:`attitude`: roll, pitch, yaw and their rates (ArduPilot ATT + IMU gyros; PX4 vehicle_attitude
  + vehicle_angular_velocity; MAVLink ATTITUDE);
* :func:`position`: latitude, longitude (deg), altitude above mean sea level, NED ground velocity,
  course, fix type and satellites (ArduPilot GPS; PX4 vehicle_gps_position; MAVLink GPS_RAW_INT /
  GLOBAL_POSITION_INT).

Each returns a dict of equal-length arrays with ``t`` (log time, s), or None when the log has no
such topic.
"""

from __future__ import annotations

import numpy as np


def _first(log, *prefixes: str) -> str | None:
    """The busiest topic equal to or under one of ``prefixes`` (the first prefix that has one)."""
    tops = log.topics
    for p in prefixes:
        cands = [t for t in tops if t == p or t.startswith(p + "/")]
        if cands:
            return max(cands, key=lambda t: (tops[t], t.endswith("/0")))
    return None


def _at(t_src: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``v`` (sampled at ``t_src``) at times ``t``, the latest sample at or before each (NaN before)."""
    if not len(t_src):
        return np.full(len(t), np.nan)
    order = np.argsort(t_src, kind="stable")
    ts, vs = t_src[order], np.asarray(v, float)[order]
    k = np.searchsorted(ts, t, side="right") - 1
    out = vs[np.clip(k, 0, len(vs) - 1)]
    out[k < 0] = np.nan
    return out


def attitude(log) -> dict[str, np.ndarray] | None:
    """t, roll, pitch, yaw (rad, yaw 0..2pi from north) and p, q, r (rad/s; NaN when not logged)."""
    tp = _first(log, "/ardupilot/ATT")
    if tp is not None:
        a = log.arrays(tp)
        if all(k in a for k in ("Roll", "Pitch", "Yaw")):
            out = {"t": a["t"], "roll": np.radians(a["Roll"]), "pitch": np.radians(a["Pitch"]),
                   "yaw": np.radians(a["Yaw"])}
            imu = _first(log, "/ardupilot/IMU")
            g = log.arrays(imu) if imu else {}
            for k, f in (("p", "GyrX"), ("q", "GyrY"), ("r", "GyrZ")):
                out[k] = _at(g["t"], g[f], a["t"]) if f in g else np.full(len(a["t"]), np.nan)
            return out
    tp = _first(log, "/px4/vehicle_attitude")
    if tp is not None:
        a = log.arrays(tp)
        if all(f"q[{i}]" in a for i in range(4)):
            w, x, y, z = (a[f"q[{i}]"] for i in range(4))
            out = {"t": a["t"], "roll": np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                   "pitch": np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)),
                   "yaw": np.mod(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), 2 * np.pi)}
            av = _first(log, "/px4/vehicle_angular_velocity")
            g = log.arrays(av) if av else {}
            for i, k in enumerate("pqr"):
                f = f"xyz[{i}]"
                out[k] = _at(g["t"], g[f], a["t"]) if f in g else np.full(len(a["t"]), np.nan)
            return out
    mav = [t for t in log.topics if t.startswith("/mavlink/") and t.endswith("/ATTITUDE")]
    if mav:
        a = log.arrays(max(mav, key=lambda t: log.topics[t]))
        return {"t": a["t"], "roll": a["roll"], "pitch": a["pitch"], "yaw": np.mod(a["yaw"], 2 * np.pi),
                "p": a["rollspeed"], "q": a["pitchspeed"], "r": a["yawspeed"]}
    return None


def position(log) -> dict[str, np.ndarray] | None:
    """t, lat, lon (deg), alt (m MSL), vn, ve, vd (m/s), course (rad), fix (GPS fix type 0..6), sats."""
    tp = _first(log, "/ardupilot/GPS")
    if tp is not None:
        a = log.arrays(tp)
        if all(k in a for k in ("Lat", "Lng", "Alt")):
            n = len(a["t"])
            spd = a.get("Spd", np.full(n, np.nan))
            crs = np.radians(a.get("GCrs", np.full(n, np.nan)))
            vz = a.get("VZ", np.full(n, np.nan))  # ArduPilot GPS.VZ: down positive
            fix = a.get("Status", np.full(n, np.nan))
            return {"t": a["t"], "lat": a["Lat"], "lon": a["Lng"], "alt": a["Alt"],
                    "vn": spd * np.cos(crs), "ve": spd * np.sin(crs), "vd": vz, "course": crs,
                    "fix": fix, "sats": a.get("NSats", np.full(n, np.nan))}
    tp = _first(log, "/px4/vehicle_gps_position", "/px4/sensor_gps")
    if tp is not None:
        a = log.arrays(tp)
        if all(k in a for k in ("lat", "lon", "alt")):
            n = len(a["t"])
            vn, ve = a.get("vel_n_m_s", np.full(n, np.nan)), a.get("vel_e_m_s", np.full(n, np.nan))
            return {"t": a["t"], "lat": a["lat"] / 1e7, "lon": a["lon"] / 1e7, "alt": a["alt"] / 1e3,
                    "vn": vn, "ve": ve, "vd": a.get("vel_d_m_s", np.full(n, np.nan)),
                    "course": a.get("cog_rad", np.arctan2(ve, vn)), "fix": a.get("fix_type", np.full(n, np.nan)),
                    "sats": a.get("satellites_used", np.full(n, np.nan))}
    mav = [t for t in log.topics if t.startswith("/mavlink/") and t.endswith("/GPS_RAW_INT")]
    if mav:
        a = log.arrays(max(mav, key=lambda t: log.topics[t]))
        n = len(a["t"])
        vel, cog = a["vel"] / 100.0, np.radians(a["cog"] / 100.0)
        return {"t": a["t"], "lat": a["lat"] / 1e7, "lon": a["lon"] / 1e7, "alt": a["alt"] / 1e3,
                "vn": vel * np.cos(cog), "ve": vel * np.sin(cog), "vd": np.full(n, np.nan), "course": cog,
                "fix": a["fix_type"], "sats": a["satellites_visible"]}
    return None

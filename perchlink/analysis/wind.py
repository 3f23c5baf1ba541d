"""The wind a flight met, from its log: ground velocity against air velocity, or the autopilot's estimate.

Along the longitudinal plane (the aircraft's track)::

    W_x = ground speed - V cos(theta - alpha)      (tail wind positive)
    W_z = GPS down velocity + V sin(theta - alpha) (down positive)

with the measured airspeed ``V`` (pitot) and angle of attack (vane, less the estimator's vane bias; the
estimated alpha without a vane), the pitch angle, and the GPS ground velocity (``Telemetry.gps``). The
raw air-data channels, not the filter's states: the filter integrates the IMU in still air and follows a
gust in the pitot and the vane only slowly. A crosswind is not seen (the log's longitudinal channels carry
no heading); an airspeed scale error shows as a wind proportional to the airspeed.

**Disturbed air.** The wind estimate is smoothed over ``SMOOTH_S`` (1 s) and compared with its own
rolling median over ``BASE_S`` (20 s): a stretch where the deviation exceeds
``max(GUST_MIN, GUST_K * its robust scatter)`` is a gust (padded by ``PAD_S``); compare keeps trim
segments and identification windows out of it. Continuous light turbulence raises the scatter, and so
the threshold, instead of flagging the whole flight; its rms goes into the trim uncertainty.

Without GPS the autopilot's own wind estimate (``Telemetry.wind``, e.g. ArduPilot's XKF2 or PX4's
wind_estimate) is reported, horizontal only; it is too smooth to find gusts in, and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SMOOTH_S = 1.0
BASE_S = 20.0
GUST_MIN = 0.3  # m/s
GUST_K = 4.0
PAD_S = (1.0, 2.0)  # before, after


@dataclass
class WindEstimate:
    source: str
    t: np.ndarray
    wx: np.ndarray  # along track, tail wind positive (m/s)
    wz: np.ndarray  # down positive (NaN when not measured)
    disturbed: list[tuple[float, float, float]] = field(default_factory=list)  # (t0, t1, peak deviation m/s)
    threshold: float = math.nan
    scatter: float = math.nan  # robust rms of the smoothed deviation from the running median
    notes: list[str] = field(default_factory=list)
    gps_lag_s: float = 0.0  # the GPS velocity's delay behind the air data, found from the data (gps_lag)

    def intervals(self) -> list[tuple[float, float]]:
        return [(a, b) for a, b, _ in self.disturbed]

    def overlaps(self, a: float, b: float) -> tuple[float, float, float] | None:
        """The first disturbed stretch overlapping [a, b], or None."""
        return next((d for d in self.disturbed if d[0] <= b and d[1] >= a), None)

    def variability(self, a: float, b: float) -> float:
        """Rms of the along-track wind (1 s means) over [a, b]: the air's own motion plus the estimate's
        noise, the floor a response must rise above to be told from it (m/s; NaN with too few samples)."""
        m = (self.t >= a) & (self.t <= b)
        if m.sum() < 10:
            return math.nan
        return float(np.std(_moving_average(self.t[m], self.wx[m], SMOOTH_S)))

    def as_record(self) -> dict:
        """Means, and the rms of the wind smoothed over SMOOTH_S (the sensors' own noise mostly removed)."""
        fin = np.isfinite(self.wz)
        sx = _moving_average(self.t, self.wx, SMOOTH_S) if len(self.t) > 1 else self.wx
        sz = _moving_average(self.t[fin], self.wz[fin], SMOOTH_S) if fin.sum() > 1 else self.wz[fin]
        return {"source": self.source, "samples": int(len(self.t)),
                "tail_wind_mean_m_s": float(np.nanmean(self.wx)) if len(self.wx) else math.nan,
                "tail_wind_rms_m_s": float(np.nanstd(sx)) if len(self.wx) else math.nan,
                "vertical_mean_m_s": float(np.mean(self.wz[fin])) if fin.any() else math.nan,
                "vertical_rms_m_s": float(np.std(sz)) if fin.any() else math.nan,
                "gps_lag_s": self.gps_lag_s, "deviation_scatter_m_s": self.scatter,
                "gust_threshold_m_s": self.threshold,
                "disturbed": [{"t0_s": a, "t1_s": b, "peak_m_s": p} for a, b, p in self.disturbed],
                "notes": self.notes}


def _moving_average(t: np.ndarray, x: np.ndarray, width: float) -> np.ndarray:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(int(round(width / dt)), 1)
    if n <= 1 or len(x) < n:
        return x.copy()
    k = np.ones(n) / n
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, k, mode="valid")


def _rolling_median(t: np.ndarray, x: np.ndarray, width: float) -> np.ndarray:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    h = max(int(round(0.5 * width / dt)), 1)
    if len(x) <= 2 * h + 1:
        return np.full(len(x), float(np.median(x)))
    from numpy.lib.stride_tricks import sliding_window_view

    pad = np.pad(x, (h, h), mode="edge")
    return np.median(sliding_window_view(pad, 2 * h + 1), axis=1)


def estimate_wind(est, tel) -> WindEstimate | None:
    """Wind along the track from the GPS and the estimated air velocity (module docstring); the
    autopilot's estimate when the log has no GPS velocity; None when it has neither."""
    gps = getattr(tel, "gps", None)
    if gps is not None and est is not None and len(est.t) > 10:
        spd = gps.get("speed")
        if spd is None or not np.any(np.isfinite(spd)):
            spd = np.abs(gps.get("vn", np.full(len(gps["t"]), np.nan)))
        t = np.asarray(gps["t"], float)
        m = np.isfinite(spd) & (t >= est.t[0]) & (t <= est.t[-1])
        if m.sum() >= 10:
            t = t[m]
            # ArduPilot's AOA is its own estimate from the airspeed and the inertial velocity, not a vane:
            # no vane bias to take out (the filter's "vane bias" state absorbs the filter's own errors there)
            vane = tel.alpha is not None and getattr(tel, "kind", "") != "ardupilot"
            b = est.biases.get("alpha", math.nan) if (vane and isinstance(est.biases, dict)) else math.nan

            def air(tt):
                V = (np.interp(tt, tel.airspeed["t"], tel.airspeed["V"]) if tel.airspeed is not None
                     else np.interp(tt, est.t, est.V))
                if tel.alpha is not None:
                    al = np.interp(tt, tel.alpha["t"], tel.alpha["alpha"]) - (b if math.isfinite(b) else 0.0)
                else:
                    al = np.interp(tt, est.t, est.alpha)
                th = (np.interp(tt, tel.attitude["t"], tel.attitude["theta"]) if tel.attitude is not None
                      else np.interp(tt, est.t, est.theta))
                return V, th - al

            spd_m = np.asarray(spd, float)[m]
            vd = np.asarray(gps.get("vd", np.full(len(m), np.nan)), float)[m]
            lag = gps_lag(t, spd_m, vd, air)
            V, gam = air(t - lag)
            wx = spd_m - V * np.cos(gam)
            wz = vd + V * np.sin(gam)
            out = WindEstimate("GPS ground velocity - measured air velocity (pitot, vane, pitch)", t, wx, wz)
            out.gps_lag_s = lag
            if lag > 0:
                out.notes.append(f"GPS velocity {1000 * lag:.0f} ms behind the air data (the lag that leaves the "
                                 "least wind variance): the air data are taken that much earlier")
            _find_gusts(out)
            aw = getattr(tel, "wind", None)
            if aw is not None and len(aw["t"]) >= 3:  # the autopilot's own estimate, beside ours
                sp = np.hypot(aw["wn"], aw["we"])
                out.notes.append(f"the autopilot's wind estimate: {float(np.nanmean(sp)):.2f} m/s mean horizontal "
                                 f"speed (any direction; the along-track estimate sees only the head/tail part)")
            return out
    wind = getattr(tel, "wind", None)
    if wind is not None and len(wind["t"]) >= 3:
        t = np.asarray(wind["t"], float)
        sp = np.hypot(wind["wn"], wind["we"])
        out = WindEstimate("the autopilot's wind estimate (horizontal speed; no GPS velocity to check it)", t,
                           np.asarray(sp, float), np.full(len(t), np.nan))
        out.notes.append("the autopilot's wind estimate is a slow filter: gusts are not detected from it")
        return out
    return None


#: GPS velocity delays searched (s): receivers report the velocity of a moment 0.05-0.5 s back.
LAG_GRID = np.arange(0.0, 0.5001, 0.02)


def gps_lag(t, spd, vd, air) -> float:
    """The GPS velocity's delay behind the air data: the lag that leaves the least wind variance (a
    steady or slowly varying wind adds the same to every lag). A receiver's delay shows
    wherever the flight path moves faster than the wind: a doublet swings the climb rate by metres per
    second within tenths of a second, so 0.1 s of delay reads as a 1 m/s vertical "gust" at each
    doublet. 0 when no lag clearly beats none (less than 10 % less variance)."""
    fin = np.isfinite(vd)
    if len(t) < 50:
        return 0.0

    def cost(lag):
        V, gam = air(t - lag)
        c = float(np.var(spd - V * np.cos(gam)))
        if fin.all():
            c += float(np.var(vd + V * np.sin(gam)))
        return c

    costs = np.array([cost(lag) for lag in LAG_GRID])
    k = int(np.argmin(costs))
    return float(LAG_GRID[k]) if costs[k] < 0.9 * costs[0] else 0.0


def _find_gusts(w: WindEstimate) -> None:
    t = w.t
    if len(t) < 20:
        return
    fin = np.isfinite(w.wz)
    sx = _moving_average(t, w.wx, SMOOTH_S)
    dev = sx - _rolling_median(t, sx, BASE_S)
    if fin.all():
        sz = _moving_average(t, w.wz, SMOOTH_S)
        dev = np.hypot(dev, sz - _rolling_median(t, sz, BASE_S))
    else:
        dev = np.abs(dev)
    scatter = 1.4826 * float(np.median(dev))  # |dev|: half-normal median = 0.674 sigma; a robust rms
    thr = max(GUST_MIN, GUST_K * scatter)
    w.scatter, w.threshold = scatter, thr
    bad = dev > thr
    k, n = 0, len(t)
    while k < n:
        if not bad[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and bad[j + 1]:
            j += 1
        a, b = float(t[k]) - PAD_S[0], float(t[j]) + PAD_S[1]
        peak = float(np.max(dev[k:j + 1]))
        if w.disturbed and a <= w.disturbed[-1][1]:
            pa, _, pp = w.disturbed[-1]
            w.disturbed[-1] = (pa, b, max(pp, peak))
        else:
            w.disturbed.append((a, b, peak))
        k = j + 1


__all__ = ["WindEstimate", "estimate_wind", "gps_lag"]

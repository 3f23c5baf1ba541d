"""Model-free analysis of any flight log: what ``perchlink identify`` reports (no aircraft file needed).

:func:`survey_log` reads a log through :func:`perchlink.recording.sources.load_telemetry` (MAVLink,
ArduPilot DataFlash or PX4 ULog topics), estimates the longitudinal state (:mod:`.estimator`), and
reports, each with what limits it:

* **steady segments**: in flight (airspeed, or ground speed without an airspeed sensor, above
  ``V_FLY``), one flight mode, and over a ``STEADY_WINDOW_S`` rolling window the pitch rate, pitch,
  airspeed, elevator and throttle quiet (:data:`STEADY_STD`, widened by each channel's own white
  noise); at least ``MIN_STEADY_S``. A segment flown in any mode but MANUAL is flagged closed loop
  (the autopilot, not the airframe alone, holds it).
* **short period**: every elevator excitation (a change of at least ``SP_STEP_MIN`` of the
  elevator's travel, and six times its own sample-to-sample noise, within ``SP_STEP_S``) in flight
  is fitted with the output-error short-period model of
  :mod:`.identify`, driven by the *measured* elevator (in a closed loop the autopilot's elevator is
  still the airframe's input, so the airframe's mode comes out where the excitation allows); fits
  that explain less than :data:`perchlink.analysis.compare.MIN_FIT_R2` of the pitch-rate response,
  have real roots, a damping ratio with a 1-sigma above ``SP_ZETA_SIGMA_MAX``, or are not robust (the
  same fit on a window ``SP_CHECK_CUT_S`` shorter gives another mode: wn apart by more than 2 combined
  sigmas or 25 %), are reported as not identified with the reason. Needs the pitch rate at
  ``MIN_RATE_HZ`` or more and the elevator at ``MIN_ELEV_HZ``.
* **phugoid**: the damped-sinusoid fit of :mod:`.identify` on airspeed and pitch over each
  in-flight stretch of one mode with the elevator held (within ``PH_HOLD``) of at least
  ``MIN_PHUGOID_S``; in a closed-loop mode the oscillation found is the closed-loop one (the
  autopilot's speed/height loops), and is flagged so.
* **what the log lacks**, per analysis, by the names of its own source.

No aircraft model is used: the elevator rate limit (``elevator_rate``) and deflection range are
optional (without a range the elevator stays in the autopilot's normalized units, +1 full nose-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import identify, segments
from .estimator import estimate

#: Lowest speed counted as flying (m/s) when the log's parameters give no minimum airspeed.
V_FLY = 6.0
STEADY_WINDOW_S = 2.0
MIN_STEADY_S = 3.0
#: Rolling standard deviations below which a stretch is steady (SI; e normalized, throttle 0..1).
STEADY_STD = {"q": math.radians(2.0), "theta": math.radians(1.0), "V": 0.5, "e": 0.02, "throttle": 0.02}
SP_STEP_MIN = 0.03
SP_STEP_S = 0.3
SP_PRE_S, SP_POST_S = segments.PRE_S, segments.POST_S  # the input window compare uses
MAX_SP_FITS = 12
#: Cross-check of each short-period fit: the same fit on a window this much shorter must agree.
SP_CHECK_CUT_S = 0.7
#: Largest 1-sigma of a fitted short-period damping ratio that still counts as identified.
SP_ZETA_SIGMA_MAX = 0.2
MIN_RATE_HZ = 8.0
MIN_ELEV_HZ = 8.0
PH_HOLD = 0.03
MIN_PHUGOID_S = 12.0
#: Height above the start (m) below which a fast vehicle is taken to be still on the ground.
MIN_HEIGHT_M = 3.0
#: Elevator rate limit assumed for the fit's input ramps (normalized travel per s) when none is given.
DEFAULT_RATE_NORM = 8.0


@dataclass
class Survey:
    log: str
    source: str
    vehicle: str
    duration_s: float
    channels: dict
    modes: list
    steady: list
    short_period: list
    phugoid: list
    summary: dict
    lacks: dict
    notes: list
    estimator: dict
    telemetry: object = None
    estimate: object = None
    identified: list = field(default_factory=list)

    def as_record(self) -> dict:
        return {"log": self.log, "source": self.source, "vehicle": self.vehicle, "duration_s": self.duration_s,
                "channels": self.channels, "flight_modes": self.modes, "steady_segments": self.steady,
                "short_period": self.short_period, "phugoid": self.phugoid, "summary": self.summary,
                "lacks": self.lacks, "notes": self.notes, "estimator": self.estimator}


def _mode_at(modes: list[dict], t: float) -> dict | None:
    cur = None
    for m in modes:
        if m["t0"] <= t:
            cur = m
        else:
            break
    return cur


def _mode_spans_over(modes: list[dict], t0: float, t1: float) -> list[dict]:
    return [m for m in modes if m["t1"] > t0 and m["t0"] < t1]


def _rate(t: np.ndarray) -> float:
    if len(t) < 3:
        return 0.0
    dt = float(np.median(np.diff(t)))
    return 1.0 / dt if dt > 0 else 0.0


def _at(ch: dict | None, key: str, t: np.ndarray) -> np.ndarray | None:
    if ch is None or len(ch["t"]) < 2:
        return None
    return np.interp(t, ch["t"], ch[key])


def _held(ch: dict | None, key: str, t: np.ndarray) -> np.ndarray | None:
    """Sample-and-hold of a channel onto t (an actuator between its samples)."""
    if ch is None or len(ch["t"]) < 1:
        return None
    k = np.clip(np.searchsorted(ch["t"], t, side="right") - 1, 0, len(ch["t"]) - 1)
    return np.asarray(ch[key], float)[k]


def _fly_speed(tel) -> float:
    P = tel.parameters
    for k in ("ARSPD_FBW_MIN", "AIRSPEED_MIN", "FW_AIRSPD_MIN"):
        if P.get(k, 0) > 0:
            return max(0.7 * P[k], 3.0)
    return V_FLY


def _synthetic_airspeed(tel) -> str | None:
    """Airspeed from GPS ground velocity minus the autopilot's wind estimate, when no sensor logged it."""
    if tel.airspeed is not None or tel.gps is None:
        return None
    g = tel.gps
    if tel.wind is not None:
        wn, we = _at(tel.wind, "wn", g["t"]), _at(tel.wind, "we", g["t"])
        how = "GPS ground velocity minus the autopilot's wind estimate"
    else:
        wn = we = np.zeros(len(g["t"]))
        how = "GPS ground speed (no wind estimate: still air assumed)"
    vd = np.nan_to_num(g["vd"]) if "vd" in g else 0.0
    V = np.sqrt((g["vn"] - wn) ** 2 + (g["ve"] - we) ** 2 + vd ** 2)
    tel.airspeed = {"t": g["t"], "V": V}
    tel.channels["airspeed"] = f"none measured: {how} (|v_gps - v_wind|)"
    return how


def _height_above_start(tel, t: np.ndarray, fast: np.ndarray) -> np.ndarray | None:
    """Barometric (or GPS) height above where the log starts at rest: the median altitude of the slow
    samples of its first tenth (None without an altitude or without such samples)."""
    if tel.baro is None or len(tel.baro["t"]) < 5:
        return None
    h = np.interp(t, tel.baro["t"], tel.baro["h"])
    n0 = max(len(t) // 10, 5)
    rest = ~fast[:n0]
    if not rest.any():
        return None
    return h - float(np.median(h[:n0][rest]))


def survey_log(path, *, elevator_range=None, elevator_rate: float | None = None, aircraft=None) -> Survey:
    """The model-free analysis of the module docstring, for the log at ``path`` (MCAP) or an open Log."""
    from ..errors import InputError
    from ..recording.reader import read_log
    from ..recording.sources import load_telemetry

    log = read_log(path) if not hasattr(path, "topics") else path
    tel = load_telemetry(log, aircraft, elevator_range=elevator_range)
    if tel.imu is None and tel.attitude is None and tel.airspeed is None:
        raise InputError(f"no {tel.name('imu')}, {tel.name('attitude')} or {tel.name('airspeed')} in the log: "
                         "nothing to analyse", file=getattr(log, "path", path))
    lacks: dict[str, list[str]] = {"state estimate": [], "steady segments": [], "short period": [], "phugoid": []}
    notes = list(tel.notes)
    missing = tel.missing()  # before the synthetic airspeed fills in
    synth = _synthetic_airspeed(tel)
    if synth:
        lacks["state estimate"].append(f"no {tel.name('airspeed')}: airspeed is {synth}, not measured "
                                       "(gusts and wind errors go straight into it)")
    if tel.alpha is None:
        lacks["state estimate"].append(f"no {tel.name('alpha')}: angle of attack from the estimator's kinematics "
                                       "only (no vane)")
    est = estimate(tel)
    if est.method == "raw":
        lacks["state estimate"].append(f"no {tel.name('imu')}: no Kalman filter, raw states")
    t = est.t
    rotary = "multicopter" in tel.vehicle
    vfly = _fly_speed(tel)
    V = est.V if np.all(np.isfinite(est.V)) else _at(tel.airspeed, "V", t)
    gs = _at(tel.gps, "speed", t)
    speed = V if V is not None else gs
    flying = np.zeros(len(t), bool) if speed is None else speed > vfly
    if speed is not None and V is not None and gs is not None:
        flying &= gs > 0.5 * vfly  # on the ground with a head wind the airspeed alone looks like flight
    hagl = _height_above_start(tel, t, flying)
    if hagl is not None:  # a take-off run is fast but not yet flying
        flying &= hagl > MIN_HEIGHT_M
    vmax = float(np.nanmax(speed)) if speed is not None and len(speed) else math.nan
    e = _held(tel.elevator, "e", t)
    thr = _held(tel.throttle, "throttle", t)
    de = _held(tel.actuators, "delta_e", t) if tel.actuators is not None else None
    if tel.elevator is None:
        for k in ("steady segments", "short period"):
            lacks[k].append(f"no elevator ({tel.name('actuators')}): " + ("no input to drive a fit"
                            if k == "short period" else "trim elevator unknown"))
        lacks["phugoid"].append("no elevator: cannot confirm the input was held over a free-response window")
    if tel.throttle is None:
        lacks["steady segments"].append("no throttle output: trim throttle unknown")
    if not tel.modes:
        for k in ("steady segments", "short period", "phugoid"):
            lacks[k].append(f"no flight modes ({tel.name('modes')}): open or closed loop unknown")
    if rotary:
        notes.append(f"the vehicle is {tel.vehicle}: a hovering multicopter has no fixed-wing short period or "
                     "phugoid; nothing below is a fixed-wing mode")
    if not flying.any():
        gmax = float(np.nanmax(gs)) if gs is not None and len(gs) else math.nan
        fast = [f"airspeed up to {vmax:.1f} m/s" if V is not None and math.isfinite(vmax) else "",
                f"ground speed up to {gmax:.1f} m/s" if math.isfinite(gmax) else "",
                f"height above the start up to {float(np.nanmax(hagl)):.1f} m" if hagl is not None else ""]
        why = (f"never above {vfly:.1f} m/s and {MIN_HEIGHT_M:g} m up at once ("
               + ", ".join(x for x in fast if x) + ")") if math.isfinite(vmax) or math.isfinite(gmax) else \
            "no airspeed or ground speed"
        notes.append(f"no fixed-wing flight in the log: {why}")
        for k in ("steady segments", "short period", "phugoid"):
            lacks[k].append(f"no fixed-wing flight ({why})")

    # ---- steady segments
    steady, d = _steady_segments(tel, est, t, flying, V, e, thr, de)
    if flying.any() and not steady:
        unit = {"q": ("deg/s", math.degrees), "theta": ("deg", math.degrees), "V": ("m/s", float),
                "e": ("of travel", float), "throttle": ("", float)}
        parts = [f"{k} std median {unit[k][1](v[0]):.3g} {unit[k][0]} (limit {unit[k][1](v[1]):.3g}, quiet "
                 f"{100 * v[2]:.0f} % of the time)" for k, v in d.items()]
        lacks["steady segments"].append(f"no stretch of {MIN_STEADY_S:g} s in flight in one mode with everything "
                                        f"quiet over {STEADY_WINDOW_S:g} s: " + "; ".join(parts))
    # ---- short period
    sp, sp_ids = _short_periods(tel, est, t, flying, e, de, elevator_rate, elevator_range, lacks)
    # ---- phugoid
    ph, ph_ids = _phugoids(tel, est, t, flying, V, e, lacks)
    summary = {"short_period": _summarise(sp), "phugoid": _summarise(ph)}
    for k, v in summary.items():
        if v is None:
            reasons = sorted({r["why"] for r in (sp if k == "short_period" else ph) if r.get("why")})
            lacks[k.replace("_", " ")].extend(r for r in reasons[:3] if r not in lacks[k.replace("_", " ")])
    lacks = {k: v for k, v in lacks.items() if v}
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return Survey(str(getattr(log, "path", path)), tel.kind, tel.vehicle, duration, dict(tel.channels),
                  [_mode_record(m, t, flying) for m in tel.modes],
                  steady, sp, ph, summary, lacks, notes,
                  {"method": est.method, "samples": len(t), "noise": est.noise, "notes": est.notes,
                   "missing_messages": missing}, tel, est, sp_ids + ph_ids)


def _mode_record(m: dict, t: np.ndarray, flying: np.ndarray) -> dict:
    t1 = min(m["t1"], float(t[-1])) if len(t) else m["t1"]
    k = (t >= m["t0"]) & (t < t1)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return {**m, "t1": t1, "in_flight_s": float(np.sum(flying[k]) * dt)}


def _steady_segments(tel, est, t, flying, V, e, thr, de) -> tuple[list[dict], dict]:
    """The steady segments and, per criterion, (median rolling std in flight, limit, share quiet)."""
    if len(t) < 10 or not flying.any():
        return [], {}
    ok = flying.copy()
    thr_std = dict(STEADY_STD)
    diag = {}
    chans = {"q": est.q, "theta": est.theta, "V": V, "e": e, "throttle": thr}
    noise_key = {"q": "gyro", "theta": "theta", "V": "airspeed"}
    for name, x in chans.items():
        if x is None or not np.all(np.isfinite(x)):
            continue
        lim = thr_std[name]
        if name in noise_key:
            lim = float(np.hypot(lim, 2.0 * est.noise.get(noise_key[name], 0.0)))
        rs = segments._rolling_std(t, x, STEADY_WINDOW_S)
        good = rs[flying & np.isfinite(rs)]
        if len(good):
            diag[name] = (float(np.median(good)), lim, float(np.mean(good < lim)))
        ok &= rs < lim
    # one flight mode per segment
    mode_id = np.zeros(len(t), int)
    for i, m in enumerate(tel.modes):
        mode_id[t >= m["t0"]] = i
    out = []
    k, n = 0, len(t)
    while k < n:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and ok[j + 1] and mode_id[j + 1] == mode_id[k]:
            j += 1
        if t[j] - t[k] >= MIN_STEADY_S:
            out.append(_segment_record(tel, est, t, k, j, V, e, thr, de))
        k = j + 1
    return out, diag


def _segment_record(tel, est, t, k, j, V, e, thr, de) -> dict:
    m = slice(k, j + 1)
    mode = _mode_at(tel.modes, float(t[k]))
    rec = {"t0_s": float(t[k]), "t1_s": float(t[j]), "mode": mode["name"] if mode else None,
           "closed_loop": mode["closed_loop"] if mode else None,
           "airspeed_m_s": float(np.mean(V[m])) if V is not None else None,
           "airspeed_std_m_s": float(np.std(V[m])) if V is not None else None,
           "pitch_deg": math.degrees(float(np.mean(est.theta[m]))),
           "alpha_deg": math.degrees(float(np.mean(est.alpha[m]))) if np.all(np.isfinite(est.alpha[m])) else None,
           "throttle": float(np.mean(thr[m])) if thr is not None else None,
           "elevator_norm": float(np.mean(e[m])) if e is not None else None,
           "elevator_deg": math.degrees(float(np.mean(de[m]))) if de is not None and np.all(np.isfinite(de[m]))
           else None}
    if tel.baro is not None:
        mb = (tel.baro["t"] >= t[k]) & (tel.baro["t"] <= t[j])
        if mb.sum() >= 3:
            rec["altitude_m"] = float(np.mean(tel.baro["h"][mb]))
            rec["climb_rate_m_s"] = float(np.polyfit(tel.baro["t"][mb], tel.baro["h"][mb], 1)[0])
    if tel.wind is not None:
        wn, we = _at(tel.wind, "wn", t[m]), _at(tel.wind, "we", t[m])
        rec["wind_m_s"] = float(np.mean(np.hypot(wn, we)))
    if tel.elevator is not None and tel.servo_pwm is not None and "pwm" in tel.elevator:
        rec["elevator_pwm"] = float(np.mean(_held(tel.elevator, "pwm", t[m])))
    return rec


def _excitations(te: np.ndarray, ev: np.ndarray, mask_t: np.ndarray, mask: np.ndarray) -> list[float]:
    """Times of elevator changes of at least SP_STEP_MIN within SP_STEP_S, largest first (clustered)."""
    if len(te) < 4:
        return []
    lag = max(1, int(round(SP_STEP_S * _rate(te))))
    d = np.zeros(len(ev))
    d[lag:] = np.abs(ev[lag:] - ev[:-lag])
    fly = np.interp(te, mask_t, mask.astype(float)) > 0.5
    dd = np.diff(ev)
    noise = 1.4826 * float(np.median(np.abs(dd - np.median(dd)))) if len(dd) > 3 else 0.0
    cand = np.nonzero((d >= max(SP_STEP_MIN, 6.0 * noise)) & fly)[0]
    if not len(cand):
        return []
    # cluster: one excitation per 2 s, at its largest change
    groups: list[list[int]] = [[int(cand[0])]]
    for i in cand[1:]:
        if te[i] - te[groups[-1][-1]] < segments.CLUSTER_S:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    peaks = [(float(d[g].max()), float(te[g[0]] - SP_STEP_S)) for g in groups]
    peaks.sort(reverse=True)
    return [p[1] for p in peaks]


def _agree(r, r_alt) -> bool:
    """Two fits of one window agree: both oscillatory, wn within 2 combined sigmas (and 25 %)."""
    if r_alt is None or not (math.isfinite(r_alt.zeta) and math.isfinite(r_alt.wn)):
        return False
    s = math.hypot(r.wn_sigma, r_alt.wn_sigma) if math.isfinite(r_alt.wn_sigma) else math.inf
    return abs(r.wn - r_alt.wn) <= max(2.0 * s, 0.0) and abs(r.wn - r_alt.wn) <= 0.25 * r.wn


def _fit_r2(r) -> float:
    from .compare import fit_r2

    return fit_r2(r)


def _short_periods(tel, est, t, flying, e, de, elevator_rate, elevator_range, lacks) -> tuple[list[dict], list]:
    from .compare import MIN_FIT_R2

    out: list[dict] = []
    ids: list = []
    if tel.elevator is None or not flying.any():
        return out, ids
    q_t = tel.imu["t"] if tel.imu is not None else tel.attitude["t"] if tel.attitude is not None else None
    q_y = tel.imu["gyro"] if tel.imu is not None else tel.attitude["q"] if tel.attitude is not None else None
    if q_t is None:
        lacks["short period"].append("no pitch rate")
        return out, ids
    rq, re_ = _rate(q_t), _rate(tel.elevator["t"])
    if rq < MIN_RATE_HZ or re_ < MIN_ELEV_HZ:
        lacks["short period"].append(
            f"rates too low to resolve a short period: pitch rate {rq:.1f} Hz, elevator {re_:.1f} Hz "
            f"(needs {MIN_RATE_HZ:g} and {MIN_ELEV_HZ:g} Hz)")
        return out, ids
    te = tel.elevator["t"]
    use_rad = tel.actuators is not None and "delta_e" in tel.actuators and np.all(np.isfinite(tel.actuators["delta_e"]))
    x = tel.actuators["delta_e"] if use_rad else tel.elevator["e"]
    if use_rad:  # the rate limit in rad/s: the normalized default times the log's own deflection scale
        scale = float(np.nanmax(np.abs(x))) / max(float(np.nanmax(np.abs(tel.elevator["e"]))), 1e-9)
        rate = elevator_rate if elevator_rate else DEFAULT_RATE_NORM * scale
    else:
        rate = elevator_rate if elevator_rate else DEFAULT_RATE_NORM
    times = _excitations(te, tel.elevator["e"], t, flying)
    if not times:
        lacks["short period"].append(f"no elevator excitation in flight (no change of {100 * SP_STEP_MIN:.0f} % "
                                     f"of travel within {SP_STEP_S:g} s)")
        return out, ids
    sig_kw = {}
    if np.all(np.isfinite(est.V)):
        sig_kw["airspeed"] = (est.t, est.V)
    has_alpha = tel.alpha is not None or tel.kind == "mavlink"
    for t_ex in times[:MAX_SP_FITS]:
        a, b = t_ex - SP_PRE_S, t_ex + SP_STEP_S + SP_POST_S
        mode = _mode_at(tel.modes, t_ex)
        rec = {"t0_s": a, "t1_s": b, "mode": mode["name"] if mode else None,
               "closed_loop": mode["closed_loop"] if mode else None,
               "input": "delta_e (rad)" if use_rad else "elevator (normalized)",
               "airspeed_m_s": float(np.mean(est.V[(est.t >= a) & (est.t <= b)]))
               if np.any((est.t >= a) & (est.t <= b)) and np.all(np.isfinite(est.V)) else None}
        spans = _mode_spans_over(tel.modes, a, b)
        if len(spans) > 1:  # the mode changes inside the window: closed loop if any part is
            rec["mode"] = " -> ".join(sp_["name"] for sp_ in spans)
            rec["closed_loop"] = any(sp_["closed_loop"] for sp_ in spans)
        m = (te >= a - 0.2) & (te <= b + 0.2)
        act = {"t": te[m], "delta_e": x[m]}
        edges = [ed for ed in segments.fast_edges(act, ("delta_e",)) if a <= ed.t0 <= b]
        if not edges:  # a ramp over several samples: the largest single-interval change
            dv = np.diff(act["delta_e"])
            if not len(dv):
                continue
            i = int(np.argmax(np.abs(dv)))
            edges = [segments.Edge("delta_e", float(act["t"][i]), float(act["t"][i + 1]),
                                   float(act["delta_e"][i]), float(act["delta_e"][i + 1]))]
        edges = sorted(edges, key=lambda ed: -abs(ed.v1 - ed.v0))[:4]
        edges.sort(key=lambda ed: ed.t0)
        pre = act["t"] < edges[0].t0
        x0 = float(np.median(act["delta_e"][pre])) if pre.any() else float(act["delta_e"][0])
        def fit(with_alpha: bool, b_end: float, edges=edges, act=act, x0=x0, a=a, rec=rec):
            return identify.fit_short_period(
                q_t, q_y, est.t if with_alpha else None, est.alpha if with_alpha else None, edges,
                (act["t"], act["delta_e"]), x0, rate, (a, b_end),
                sigma_q=max(est.noise.get("gyro", 1e-3), 1e-4),
                sigma_a=max(est.noise.get("alpha", 0.0), 3 * float(np.median(est.sigma["alpha"])), 1e-4),
                edge_lead=0.0 if rec["closed_loop"] else None, **sig_kw)

        try:
            r = fit(has_alpha, b)
            # Cross-check: the same fit on a window 0.7 s shorter. A response the data determine gives the
            # same mode both ways; a closed-loop or weakly excited window often fits well either way with
            # quite different modes.
            r_alt = fit(has_alpha, b - SP_CHECK_CUT_S)
        except (ValueError, np.linalg.LinAlgError) as exc:
            rec.update(identified=False, why=f"fit failed ({exc})")
            out.append(rec)
            continue
        if r is None:
            rec.update(identified=False, why="too few samples in the window for a fit")
            out.append(rec)
            continue
        r2 = _fit_r2(r)
        rec.update(wn_rad_s=r.wn, zeta=r.zeta, wn_sigma=r.wn_sigma, zeta_sigma=r.zeta_sigma, fit_r2=r2,
                   fit_rms=r.rms, method=r.method)
        if not math.isfinite(r.zeta):
            rec.update(identified=False, why=r.note or "fitted roots are real: no oscillatory short period")
        elif not (math.isfinite(r2) and r2 >= MIN_FIT_R2):
            rec.update(identified=False, why=f"weak excitation or another motion: the fit explains "
                                               f"{100 * max(r2, 0):.0f} % of the pitch-rate response "
                                               f"(needs {100 * MIN_FIT_R2:.0f} %)")
        elif not (math.isfinite(r.wn_sigma) and r.wn_sigma < 0.5 * r.wn):
            rec.update(identified=False, why=f"poorly determined (wn {r.wn:.2f} +- {r.wn_sigma:.2f} rad/s)")
        elif not (math.isfinite(r.zeta_sigma) and r.zeta_sigma < SP_ZETA_SIGMA_MAX):
            rec.update(identified=False, why=f"damping poorly determined (zeta {r.zeta:.2f} +- {r.zeta_sigma:.2f})")
        elif not _agree(r, r_alt):
            alt = f"on a window {SP_CHECK_CUT_S:g} s shorter"
            rec.update(identified=False, why=(
                f"not robust: the fit {alt} gives " + (f"wn {r_alt.wn:.2f} +- {r_alt.wn_sigma:.2f} rad/s, zeta "
                                                       f"{r_alt.zeta:.2f}" if r_alt is not None and
                                                       math.isfinite(r_alt.zeta) else "no oscillatory mode")
                + f" against {r.wn:.2f} +- {r.wn_sigma:.2f}: the window does not determine the mode"))
        else:
            rec["identified"] = True
            rec["cross_check"] = {"wn_rad_s": r_alt.wn, "wn_sigma": r_alt.wn_sigma, "zeta": r_alt.zeta,
                                  "window_cut_s": SP_CHECK_CUT_S}
            if rec["closed_loop"]:
                rec["note"] = (f"flown in {rec['mode']} (closed loop): the fit uses the measured elevator as the "
                               "input, so this is the airframe's short period as far as the autopilot's own elevator "
                               "motion excites it")
            ids.append(r)
        if r.note and "note" not in rec:
            rec["fit_note"] = r.note
        out.append(rec)
    out.sort(key=lambda r: r["t0_s"])
    return out, ids


def _phugoids(tel, est, t, flying, V, e, lacks) -> tuple[list[dict], list]:
    from .compare import MIN_FIT_R2

    out: list[dict] = []
    ids: list = []
    if not flying.any() or V is None:
        if V is None:
            lacks["phugoid"].append("no airspeed or ground speed")
        return out, ids
    # Windows: in flight, one mode, the elevator within PH_HOLD of its median (when logged).
    mode_id = np.zeros(len(t), int)
    for i, m in enumerate(tel.modes):
        mode_id[t >= m["t0"]] = i
    ok = flying.copy()
    wins = []
    k, n = 0, len(t)
    while k < n:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and ok[j + 1] and mode_id[j + 1] == mode_id[k]:
            j += 1
        wins.append((k, j))
        k = j + 1
    cands = []
    for k, j in wins:
        if e is None:
            cands.append((k, j))
            continue
        # split at elevator moves larger than PH_HOLD from a running reference
        s = k
        ref = e[k]
        for i in range(k, j + 1):
            if abs(e[i] - ref) > PH_HOLD:
                cands.append((s, i - 1))
                s, ref = i, e[i]
            else:
                ref = ref + 0.02 * (e[i] - ref)  # slow drift (trim) allowed
        cands.append((s, j))
    cands = [(k, j) for k, j in cands if j > k and t[j] - t[k] >= MIN_PHUGOID_S]
    if not cands:
        longest = max((t[j] - t[k] for k, j in wins), default=0.0)
        lacks["phugoid"].append(f"no free-response window of {MIN_PHUGOID_S:g} s in flight with one mode "
                                + ("and the elevator held" if e is not None else "")
                                + f" (longest in-flight stretch {longest:.1f} s)")
        return out, ids
    sV = max(est.noise.get("airspeed", 0.05), float(np.nanmedian(est.sigma["V"])), 1e-3)
    sT = max(est.noise.get("theta", 1e-3), float(np.nanmedian(est.sigma["theta"])), 1e-4)
    cands.sort(key=lambda kj: -(t[kj[1]] - t[kj[0]]))
    for k, j in cands[:8]:
        a, b = float(t[k]), float(t[j])
        mode = _mode_at(tel.modes, a)
        rec = {"t0_s": a, "t1_s": b, "mode": mode["name"] if mode else None,
               "closed_loop": mode["closed_loop"] if mode else None, "airspeed_m_s": float(np.mean(V[k:j + 1]))}
        ser = [("V", t, V, sV), ("theta", t, est.theta, sT)]
        try:
            r = identify.fit_phugoid(ser, (a, b))
        except (ValueError, np.linalg.LinAlgError) as exc:
            rec.update(identified=False, why=f"fit failed ({exc})")
            out.append(rec)
            continue
        if r is None:
            rec.update(identified=False, why="no oscillation of 1.5 periods within the window")
            out.append(rec)
            continue
        r2 = _fit_r2(r)
        rec.update(wn_rad_s=r.wn, zeta=r.zeta, wn_sigma=r.wn_sigma, zeta_sigma=r.zeta_sigma, fit_r2=r2,
                   fit_rms=r.rms, period_s=2 * math.pi / (r.wn * math.sqrt(max(1 - r.zeta ** 2, 1e-9)))
                   if r.zeta < 1 else None, method=r.method)
        if not (math.isfinite(r2) and r2 >= MIN_FIT_R2):
            rec.update(identified=False, why=f"the damped sinusoid explains {100 * max(r2, 0):.0f} % of the "
                                               f"airspeed (needs {100 * MIN_FIT_R2:.0f} %)")
        elif not (math.isfinite(r.wn_sigma) and r.wn_sigma < 0.5 * r.wn):
            rec.update(identified=False, why=f"poorly determined (wn {r.wn:.3f} +- {r.wn_sigma:.3f} rad/s)")
        else:
            rec["identified"] = True
            if rec["closed_loop"]:
                rec["note"] = (f"flown in {rec['mode']} (closed loop): the autopilot's speed and height loops act, "
                               "so this is the closed-loop long-period mode, not the airframe's phugoid")
            elif e is None:
                rec["note"] = "the elevator is not logged: that it was held over the window is assumed"
            ids.append(r)
        out.append(rec)
    out.sort(key=lambda r: r["t0_s"])
    return out, ids


def _summarise(recs: list[dict]) -> dict | None:
    """Inverse-variance mean of the identified fits, with their spread; open-loop fits preferred."""
    good = [r for r in recs if r.get("identified")]
    if not good:
        return None
    open_ = [r for r in good if r.get("closed_loop") is False]
    use = open_ or good
    w = np.array([1.0 / max(r["wn_sigma"], 1e-6) ** 2 for r in use])
    wz = np.array([1.0 / max(r["zeta_sigma"], 1e-6) ** 2 for r in use])
    wn = np.array([r["wn_rad_s"] for r in use])
    z = np.array([r["zeta"] for r in use])
    mwn = float(np.sum(w * wn) / np.sum(w))
    chi2 = float(np.sum(w * (wn - mwn) ** 2)) / max(len(use) - 1, 1)
    return {"wn_rad_s": mwn, "wn_sigma": float(1 / math.sqrt(np.sum(w))),
            "fits_agree": bool(chi2 < 4.0) if len(use) > 1 else None,
            "zeta": float(np.sum(wz * z) / np.sum(wz)), "zeta_sigma": float(1 / math.sqrt(np.sum(wz))),
            "fits": len(use), "wn_spread": float(np.std(wn)) if len(use) > 1 else None,
            "zeta_spread": float(np.std(z)) if len(use) > 1 else None,
            "closed_loop": not open_, "from": "open-loop fits" if open_ else "closed-loop fits only",
            **({"warning": "the fits disagree beyond their sigmas (different airspeeds or configurations, or "
                           "closed-loop effects): read each fit, not the mean"} if len(use) > 1 and chi2 >= 4.0
               else {})}


__all__ = ["Survey", "survey_log"]

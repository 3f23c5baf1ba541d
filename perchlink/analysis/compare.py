"""Flight vs model: trim residuals and identified modes of a log against the model's predictions.

:func:`compare_log` reads a log's MAVLink telemetry (never its ``/sim/state`` truth), estimates the
state (:mod:`.estimator`), finds trim segments and transients (:mod:`.segments`), identifies the
short period and phugoid (:mod:`.identify`) and puts each next to ``trim``/``linear_modes`` of the
model for the logged configuration. See docs/compare.md for the criteria and tolerances.

Trim residual uncertainty (reported, 1 sigma, per quantity)::

    sigma^2 = sigma_est^2 + (sigma_noise / sqrt(n))^2 + (d pred / d alpha)^2 sigma_alpha^2

(mean estimator 1-sigma over the segment; the channel's measured noise level over the number of
samples; the estimated alpha's uncertainty carried through the prediction). A residual is
consistent when ``|residual| <= model_tol + 2 sigma``; the model tolerances are
:data:`DEFAULT_TOL` (user-settable).

When the log's alpha is the autopilot's estimate (ArduPilot's AOA, :func:`airspeed_anchor`) the trim is
held at the measured airspeed (EAS -> TAS at the GPS altitude) and climb angle instead, and the model
predicts alpha, pitch, elevator and thrust; the prediction's sigma comes through d pred / d V and
d pred / d gamma from the airspeed's (noise, phugoid, :data:`AIRSPEED_SCALE_SIGMA`) and the climb
angle's sigmas (:func:`_trim_at_airspeed`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import identify, segments
from . import wind as wind_mod
from .estimator import estimate, load_telemetry

#: Default tolerances. Modes: relative on wn; zeta relative OR absolute (whichever is larger).
#: Trim: model tolerance added to twice the residual's uncertainty (SI: rad, m/s, N).
DEFAULT_TOL = {"wn": 0.05, "zeta": 0.10, "zeta_abs": 0.02, "control": 0.05, "delta_e": math.radians(0.2),
               "V": 0.25, "thrust": 0.15, "theta": math.radians(0.3)}


@dataclass
class Tolerances:
    wn: float = DEFAULT_TOL["wn"]
    zeta: float = DEFAULT_TOL["zeta"]
    zeta_abs: float = DEFAULT_TOL["zeta_abs"]
    control: float = DEFAULT_TOL["control"]
    delta_e: float = DEFAULT_TOL["delta_e"]
    V: float = DEFAULT_TOL["V"]
    thrust: float = DEFAULT_TOL["thrust"]
    theta: float = DEFAULT_TOL["theta"]


@dataclass
class Comparison:
    verdict: str
    disagreements: list[str]
    trims: list[dict]
    modes: list[dict]
    cannot: list[str]
    notes: list[str]
    estimator: dict
    tolerances: dict
    estimate: object = None
    telemetry: object = None
    identified: list = field(default_factory=list)
    wind: object = None  # analysis.wind.WindEstimate or None
    flight_modes: list = field(default_factory=list)  # the log's flight-mode timeline

    def as_record(self) -> dict:
        return {"verdict": self.verdict, "disagreements": self.disagreements, "trim_segments": self.trims,
                "modes": self.modes, "cannot_estimate": self.cannot, "notes": self.notes,
                "estimator": self.estimator, "tolerances": self.tolerances,
                "wind": self.wind.as_record() if self.wind is not None else None, "flight_modes": self.flight_modes}


def _trim_pred(model, alpha: float, cfg: dict):
    from ..dynamics.trim import trim

    c = {k: v for k, v in cfg.items() if k in ("iota", "theta_b", "theta_t", "delta_a") and math.isfinite(v)}
    return trim(model, alpha, c)


def compare_log(path, model, tol: Tolerances | None = None, *, elevator_range=None) -> Comparison:
    from ..recording.reader import read_log

    tol = tol or Tolerances()
    log = read_log(path)
    tel = load_telemetry(log, model.aircraft, elevator_range=elevator_range)  # any source (recording.sources)
    cannot: list[str] = []
    if tel.imu is None and tel.attitude is None and tel.airspeed is None:
        from ..errors import InputError

        raise InputError("no MAVLink telemetry (HIGHRES_IMU, ATTITUDE, VFR_HUD) in the log: nothing to compare",
                         file=path)
    est = estimate(tel)
    notes = list(est.notes)
    if tel.imu is None:
        cannot.append("filtered state (no HIGHRES_IMU): no Kalman filter, alpha/q/theta/V are the raw ATTITUDE, "
                      "VFR_HUD and AOA_SSA messages without fusion; no sensor bias estimates")
    # Without the filter nothing separates the vane's bias from alpha: the trim comparison carries the
    # bias prior in the alpha uncertainty (wide, honest), and says so.
    sa_bias = 0.0
    if tel.imu is None and tel.alpha is not None:
        from .estimator import BIAS_PRIOR

        sa_bias = BIAS_PRIOR["alpha"]
        cannot.append(f"vane bias (no HIGHRES_IMU): trim residuals carry a {math.degrees(sa_bias):.1f} deg "
                      "alpha uncertainty, so they only catch large disagreements")
    if tel.alpha is None:
        cannot.append("vane angle of attack (no AOA_SSA): alpha comes from the estimator only")
    act = tel.actuators
    if act is None:
        cannot.append("trim ruddervator and configuration (no actuator messages): no delta_e trim comparison, "
                      "no mode identification from inputs; trim predicted for the default configuration")
    edges = segments.actuator_edges(act)
    wind = wind_mod.estimate_wind(est, tel)
    if wind is None:
        cannot.append("wind (no GPS ground velocity and no autopilot wind estimate): gusts cannot be told from "
                      "the aircraft's own motion; still air assumed")
    else:
        rw = wind.as_record()
        vert = (f", vertical {rw['vertical_mean_m_s']:+.2f} m/s mean" if math.isfinite(rw["vertical_mean_m_s"])
                else "")
        notes.append(f"wind from {wind.source}: tail wind {rw['tail_wind_mean_m_s']:+.2f} m/s mean, "
                     f"{rw['tail_wind_rms_m_s']:.2f} m/s rms (1 s means){vert}")
        notes.extend(wind.notes)
        for a, b, pk in wind.disturbed:
            notes.append(f"disturbed air {a:.1f}-{b:.1f} s (wind changes by up to {pk:.2f} m/s): kept out of trim "
                         "segments and mode fits")
    fm = getattr(tel, "modes", None) or []
    cl_spans = [(float(x["t0"]), float(x["t1"])) for x in fm if x.get("closed_loop")]
    # a trim segment is flown in one mode: none spans a mode change (the new mode's transient settles)
    changes = [(float(x["t0"]) - segments.SETTLE_S, float(x["t0"]) + segments.SETTLE_S) for x in fm[1:]]
    segs = segments.trim_segments(est, act, edges, exclude=(wind.intervals() if wind is not None else []) + changes,
                                  closed_loop=cl_spans)
    slow = {k: segments.slow_std(est, k) for k in ("V", "theta")}
    t_ph = 2.0 * segments.slow_window(est)
    tmax = model._prop[0]
    trims = []
    bad: list[str] = []
    by_V = airspeed_anchor(tel)
    if by_V:
        notes.append("angle of attack: the log's AOA is ArduPlane's own estimate (from the airspeed and the inertial "
                     "velocity), not a measurement; the trims are compared at the measured airspeed (EAS -> TAS at the "
                     "GPS altitude) and climb angle, the model predicting alpha, pitch, elevator and thrust")
    for si, s in enumerate(segs):
        m = (est.t >= s.t0) & (est.t <= s.t1)
        n = int(m.sum())
        if by_V:
            rec = _trim_at_airspeed(model, tel, est, s, m, tol, bad, slow, t_ph, sa_bias)
            rec["loop"] = loop_state(tel, act, est, s.t0, s.t1)
            trims.append(rec)
            continue
        a_m = float(np.mean(est.alpha[m]))
        sa = math.hypot(float(np.mean(est.sigma["alpha"][m])), sa_bias)
        cfg = dict(s.config)
        tp = _trim_pred(model, a_m, cfg)
        rec = {"t0_s": s.t0, "t1_s": s.t1, "samples": n, "alpha_deg": math.degrees(a_m),
               "loop": loop_state(tel, act, est, s.t0, s.t1),
               "alpha_sigma_deg": math.degrees(sa), "trim_status": tp.status, "config_deg":
               {k: (v if k == "throttle" else math.degrees(v)) for k, v in cfg.items()}, "quantities": {}}
        if not tp.trimmable:
            rec["verdict"] = "not trimmable in the model"
            bad.append(f"trim segment {si} ({s.t0:.1f}-{s.t1:.1f} s): the model has no trim at alpha "
                       f"{math.degrees(a_m):.2f} deg ({tp.status})")
            trims.append(rec)
            continue
        da = math.radians(0.05)
        tp2 = _trim_pred(model, a_m + da, cfg)
        sens = {"delta_e": (tp2.delta_e - tp.delta_e) / da, "V": (tp2.V - tp.V) / da,
                "thrust": (tp2.thrust - tp.thrust) / da, "theta": 1.0}
        meas: dict[str, tuple[float, float, float]] = {}  # name -> (measured, est sigma, noise/sqrt(n))
        # What is left of a phugoid (or of light turbulence) in the segment: its mean differs from the
        # trim by up to the oscillation's amplitude (sqrt(2) x its rms) when the segment is short, and by
        # that over ~(pi T / T_phugoid) when it is longer.
        avg = min(1.0, t_ph / (math.pi * max(s.duration, 1e-3)))
        unst = {k: math.sqrt(2.0) * float(np.mean(slow[k][m][np.isfinite(slow[k][m])])) * avg
                if np.isfinite(slow[k][m]).any() else 0.0 for k in slow}
        rec["unsteady_sigma"] = {"V_m_s": unst["V"], "theta_deg": math.degrees(unst["theta"])}
        meas["V"] = (float(np.mean(est.V[m])), math.hypot(float(np.mean(est.sigma["V"][m])), unst["V"]),
                     est.noise.get("airspeed", 0.0) / math.sqrt(max(n / 5, 1)))
        meas["theta"] = (float(np.mean(est.theta[m])), math.hypot(float(np.mean(est.sigma["theta"][m])), unst["theta"]),
                         est.noise.get("theta", 0.0) / math.sqrt(n))
        if act is not None:
            meas["delta_e"] = (cfg["delta_e"], 0.0, 0.0)
            meas["thrust"] = (cfg["throttle"] * tmax, 0.0, 0.0)
        elif tel.throttle is not None:
            mt = (tel.throttle["t"] >= s.t0) & (tel.throttle["t"] <= s.t1)
            if mt.any():
                meas["thrust"] = (float(np.mean(tel.throttle["throttle"][mt])) * tmax, 0.005 * tmax, 0.0)
        pred = {"delta_e": tp.delta_e, "V": tp.V, "thrust": tp.thrust, "theta": tp.theta}
        ok_seg = True
        for k, (mv, se, sn) in meas.items():
            res = mv - pred[k]
            if k == "theta":
                sig = math.sqrt(se * se + sn * sn + sa * sa)  # predicted theta = alpha (level trim)
            else:
                sig = math.sqrt(se * se + sn * sn + (sens[k] * sa) ** 2)
            mt = getattr(tol, k)
            ok = abs(res) <= mt + 2 * sig
            ang = k in ("delta_e", "theta")
            f = math.degrees if ang else (lambda x: x)
            unit = "deg" if ang else ("m/s" if k == "V" else "N")
            rec["quantities"][k] = {"measured": f(mv), "predicted": f(pred[k]), "residual": f(res),
                                    "sigma": f(sig), "model_tol": f(mt), "unit": unit, "consistent": bool(ok)}
            if not ok:
                ok_seg = False
                bad.append(f"trim {k} at {s.t0:.1f}-{s.t1:.1f} s: residual {f(res):+.3g} {unit} "
                           f"(allowed {f(mt + 2 * sig):.3g})")
        rec["verdict"] = "consistent" if ok_seg else "inconsistent"
        trims.append(rec)
    if not segs:
        notes.append("no quasi-steady segment found: no trim comparison")

    # -- modes
    # the flight condition of a mode: from the airspeed when the log's alpha is the autopilot's estimate
    sa_cond = math.hypot(sa_bias, math.radians(1.0)) if by_V else sa_bias
    modes = []
    idents = []
    env0 = model.env
    k_tas = None
    if by_V:  # modes predicted at the flight's altitude and its airspeed as TAS
        k_tas, alt = _eas2tas(tel, float(est.t[0]), float(est.t[-1]))
        if math.isfinite(alt):
            import dataclasses

            model.env = dataclasses.replace(env0, altitude_m=alt)
    try:
        trs = segments.transients(act, float(est.t[-1]), edges)
        if act is not None and not trs:
            notes.append("no ruddervator/throttle transient with the morph actuators still: no mode identification")
        rate_de = model.aircraft.actuators["delta_e"].rate
        q_t = tel.imu["t"] if tel.imu is not None else (tel.attitude["t"] if tel.attitude is not None else None)
        q_y = tel.imu["gyro"] if tel.imu is not None else (tel.attitude["q"] if tel.attitude is not None else None)
        gyro_noise = est.noise.get("gyro", 1e-3)
        if q_t is not None:
            gn = band_noise_level(q_t, q_y, gyro_noise)
            if gn > 1.5 * gyro_noise:
                notes.append(f"pitch-rate noise {math.degrees(gn):.3f} deg/s per sample (the gyro is low-pass filtered "
                             f"on board: sample-to-sample it varies by only {math.degrees(gyro_noise):.3f} deg/s); the "
                             "short-period fits are judged against the former")
            gyro_noise = gn
        for tr in trs:
            de_edges = [e for e in tr.edges if e.actuator == "delta_e"]
            pre = (est.t >= tr.t_input[0] - 1.0) & (est.t <= tr.t_input[0] + segments.PRE_S)
            cfg0 = segments.config_at(act, tr.t_input[0])
            cond = _condition(model, est, pre if pre.any() else np.ones(len(est.t), bool), cfg0, sa_cond,
                              k_tas)
            hit = wind.overlaps(*tr.t_input) if wind is not None else None
            if hit is not None and de_edges:
                modes.append(_disturbed_record("short_period", tr.t_input, hit))
            elif de_edges and q_t is not None and all(e.actuator == "delta_e" for e in tr.edges):
                loop = loop_state(tel, act, est, *tr.t_input)
                r = identify.fit_short_period(q_t, q_y, est.t, est.alpha, de_edges, (act["t"], act["delta_e"]),
                                              cfg0.get("delta_e", 0.0), rate_de,
                                              tr.t_input, sigma_q=max(gyro_noise, 1e-4),
                                              sigma_a=max(est.noise.get("alpha", 0.0),
                                                          3 * float(np.median(est.sigma["alpha"])), 1e-4),
                                              airspeed=(est.t, est.V) if np.all(np.isfinite(est.V)) else None,
                                              g=model.env.g, closed_loop=bool(loop["closed_loop"]),
                                              accel=(tel.imu["t"], tel.imu["ax"], tel.imu["az"])
                                              if tel.imu is not None else None,
                                              sigma_acc=est.noise.get("accel", 0.05))
                if r is not None:
                    modes.append(_mode_record(model, r, cond, cfg0, tol, bad, loop=loop))
                    idents.append(r)
            free = tr.t_free
            hit = wind.overlaps(*free) if wind is not None else None
            if hit is not None:  # the free response up to the disturbance
                notes.append(f"free response {free[0]:.1f}-{free[1]:.1f} s cut at {hit[0]:.1f} s (disturbed air)")
                free = (free[0], max(free[0], hit[0]))
            nxt = [float(x["t0"]) - 0.05 for x in fm[1:] if free[0] < float(x["t0"]) <= free[1] + 0.05]
            if nxt:  # a free response ends where the flight mode changes (the next mode's feedback begins)
                notes.append(f"free response {free[0]:.1f}-{free[1]:.1f} s cut at {nxt[0]:.1f} s (flight mode change)")
                free = (free[0], nxt[0])
            ser = [("V", est.t, est.V, float(np.median(est.sigma["V"])) + 1e-3),
                   ("theta", est.t, est.theta, float(np.median(est.sigma["theta"])) + 1e-4)]
            r = identify.fit_phugoid(ser, free)
            mfree = (est.t >= free[0]) & (est.t <= free[1])
            if r is not None:
                cond_f = _condition(model, est, mfree, tr.config, sa_cond, k_tas)
                rec = _mode_record(model, r, cond_f, tr.config, tol, bad,
                                   wind_rms=wind.variability(*free) if wind is not None else math.nan,
                                   loop=loop_state(tel, act, est, *free))
                modes.append(rec)
                idents.append(r)
            elif free[1] - free[0] > 1.0:
                notes.append(f"free response {free[0]:.1f}-{free[1]:.1f} s too short for a phugoid fit "
                             "(needs 1.5 periods)")
    finally:
        model.env = env0
    if act is not None and not modes:
        notes.append("no mode could be identified")
    verdict = "inconsistent" if bad else ("consistent" if compared_any(trims, modes) else NOTHING_COMPARED)
    if verdict == NOTHING_COMPARED:  # no quiet "consistent": nothing was held against the model
        notes.append("no trim segment and no identified mode was compared with the model (see the segment and "
                     "mode verdicts and the notes above): the log neither supports nor contradicts it")
    return Comparison(verdict, bad, trims, modes, cannot, notes,
                      {"method": est.method, "samples": len(est.t), "noise": est.noise, "biases": est.biases,
                       "missing_messages": tel.missing()},
                      {k: getattr(tol, k) for k in DEFAULT_TOL}, est, tel, idents, wind,
                      [{"t0_s": x["t0"], "t1_s": x["t1"], "name": x["name"], "closed_loop": bool(x.get("closed_loop"))}
                       for x in (getattr(tel, "modes", None) or [])])


#: Verdict of a comparison in which nothing was held against the model.
NOTHING_COMPARED = "nothing compared"


def compared_any(trims: list[dict], modes: list[dict]) -> bool:
    """Whether any trim segment or mode was actually compared (its verdict is a judgement)."""
    judged = ("consistent", "inconsistent")  # "inconclusive": the sigma was too wide to judge
    return any(r.get("verdict") in judged for r in [*trims, *modes])


#: Longest sample spacing (s) over which :func:`band_noise_level` looks for a filtered channel's per-sample
#: noise. ArduPilot's 400 Hz gyro (INS_GYRO_FILTER, and SITL's rate noise fed through its physics)
#: moves together over ~50 ms (autocorrelation 0.8 at 20 ms, 0.5 at 40 ms, 0.06 at 80 ms).
NOISE_SPACING_MAX_S = 0.1


def band_noise_level(t: np.ndarray, x: np.ndarray, white: float) -> float:
    """Per-sample noise sigma of a channel that may be low-pass filtered before it is logged.

    ``white`` is the channel's white-noise level from second differences (:func:`.estimator.noise_level`).
    A white channel gives the same level thinned to every other sample, and ``white`` is returned. A
    filtered one's neighbouring samples move together, so its sample-to-sample differences understate the
    noise: then the level is the largest over thinnings up to NOISE_SPACING_MAX_S apart (the median of the
    whole flight's second differences: mostly steady flight, where no mode moves the channel)."""
    from .estimator import noise_level

    t, x = np.asarray(t, float), np.asarray(x, float)
    if len(t) < 100:
        return white
    dt = float(np.median(np.diff(t)))
    if not (dt > 0) or noise_level(x[::2]) <= 1.5 * noise_level(x):  # white: the same level either way
        return white
    out, k = white, 2
    while k * dt <= NOISE_SPACING_MAX_S + 1e-9:
        out = max(out, noise_level(x[::k], white))
        k = k * 2 if k * 2 * dt <= NOISE_SPACING_MAX_S + 1e-9 or k * dt >= NOISE_SPACING_MAX_S - 1e-9 \
            else max(int(NOISE_SPACING_MAX_S / dt), k + 1)
    return out


#: 1-sigma of an airspeed sensor's scale (its pitot calibration, ArduPilot's ARSPD_RATIO): carried into the
#: trims held at the measured airspeed. ArduPilot's SITL pitot reads 0.3-0.5 % below its own EAS (SIM2.As)
#: in cruise; a real one is rarely calibrated better than 1 %.
AIRSPEED_SCALE_SIGMA = 0.01


def airspeed_anchor(tel) -> bool:
    """Whether the trims are compared at the measured airspeed rather than at the measured angle of
    attack: when the log's alpha is the autopilot's estimate (ArduPilot's AOA is computed from the
    airspeed and the inertial velocity: it adds nothing the airspeed and pitch do not carry) and an
    airspeed was measured. Near a low-drag cruise the trim airspeed changes by several m/s per degree of
    alpha (7 m/s/deg on ArduPilot's SITL plane), so holding alpha turns a 0.1 deg estimation error into
    a speed "residual"; holding the airspeed, the predicted alpha moves by ~0.15 deg per m/s."""
    return getattr(tel, "kind", "") == "ardupilot" and tel.airspeed is not None and tel.alpha is not None


def _eas2tas(tel, t0: float, t1: float) -> tuple[float, float]:
    """(TAS/EAS, altitude AMSL) over [t0, t1]: the ISA density at the log's GPS altitude (NaN, 1 without
    a GPS altitude: EAS taken for TAS)."""
    from ..dynamics.environment import isa

    gps = getattr(tel, "gps", None)
    if gps is None:
        return 1.0, math.nan
    mg = (gps["t"] >= t0) & (gps["t"] <= t1) & np.isfinite(gps["h"])
    if not mg.any():
        return 1.0, math.nan
    h = float(np.mean(gps["h"][mg]))
    return math.sqrt(isa(0.0)[0] / isa(h)[0]), h


def _trim_at_V(model, V: float, gamma: float, a0: float, cfg: dict):
    """The model's trim at true airspeed V and climb angle gamma (Newton on alpha from a0); None when it
    does not converge to a trimmable state."""
    from ..dynamics.trim import trim

    c = {k: v for k, v in cfg.items() if k in ("iota", "theta_b", "theta_t", "delta_a") and math.isfinite(v)}
    da = math.radians(0.02)
    # start from the nearest trimmable alpha to a0 (a0 may be mid-manoeuvre, beyond the thrust limit)
    a = next((a0 + math.radians(0.5 * k) for k in (0, 1, -1, 2, -2, 3, -3, 4, -4, 6, -6)
              if trim(model, a0 + math.radians(0.5 * k), c, gamma).trimmable), a0)
    for _ in range(8):
        tp, tp2 = trim(model, a, c, gamma), trim(model, a + da, c, gamma)
        if not (tp.trimmable and tp2.trimmable):
            return None
        dV = (tp2.V - tp.V) / da
        if dV == 0:
            return None
        step = (V - tp.V) / dV
        a += max(-math.radians(2.0), min(math.radians(2.0), step))
        if abs(step) < math.radians(1e-4):
            break
    tp = trim(model, a, c, gamma)
    return tp if tp.trimmable and abs(tp.V - V) < 0.01 else None


def _trim_at_airspeed(model, tel, est, s, m, tol: Tolerances, bad: list[str], slow: dict, t_ph: float,
                      sa_bias: float) -> dict:
    """One trim segment compared at its measured airspeed and climb angle (:func:`airspeed_anchor`):
    the model's alpha, pitch, elevator and thrust against the log's. Each residual's sigma is the
    measurement's (its noise over the samples, what is left of a phugoid) and the prediction's through
    the measured airspeed's and climb angle's uncertainties."""
    import dataclasses

    n = int(m.sum())
    cfg = dict(s.config)
    k_tas, alt = _eas2tas(tel, s.t0, s.t1)
    ma = (tel.airspeed["t"] >= s.t0) & (tel.airspeed["t"] <= s.t1)
    eas = float(np.mean(tel.airspeed["V"][ma]))
    V = k_tas * eas
    avg = min(1.0, t_ph / (math.pi * max(s.duration, 1e-3)))
    unst = {k: math.sqrt(2.0) * float(np.mean(slow[k][m][np.isfinite(slow[k][m])])) * avg
            if np.isfinite(slow[k][m]).any() else 0.0 for k in slow}
    sV = math.sqrt((k_tas * est.noise.get("airspeed", 0.0)) ** 2 / max(ma.sum() / 5, 1) + unst["V"] ** 2
                   + (AIRSPEED_SCALE_SIGMA * V) ** 2)
    # climb angle from the altitude's slope over the segment (the filter's baro/GPS altitude)
    tt, hh = est.t[m], est.h[m]
    gamma, sg = 0.0, math.radians(0.1)
    if len(tt) > 10 and np.all(np.isfinite(hh)) and tt[-1] > tt[0]:
        c1, c0 = np.polyfit(tt - tt[0], hh, 1)
        T = float(tt[-1] - tt[0])
        r = hh - (c0 + c1 * (tt - tt[0]))
        s_rate = float(np.std(r)) * math.sqrt(12.0) / (T * math.sqrt(max(T / 1.0, 1.0)))  # ~1 s correlation
        gamma = math.asin(max(-1.0, min(1.0, c1 / V)))
        sg = math.hypot(s_rate / V, unst["theta"])
    ml = (tel.alpha["t"] >= s.t0) & (tel.alpha["t"] <= s.t1)
    a_m = float(np.mean(tel.alpha["alpha"][ml])) if ml.any() else float(np.mean(est.alpha[m]))
    rec = {"t0_s": s.t0, "t1_s": s.t1, "samples": n, "alpha_deg": math.degrees(a_m), "anchor": "airspeed",
           "held": {"V_eas_m_s": eas, "V_tas_m_s": V, "V_sigma_m_s": sV, "tas_per_eas": k_tas, "altitude_m": alt,
                    "gamma_deg": math.degrees(gamma), "gamma_sigma_deg": math.degrees(sg)},
           "alpha_source": "the autopilot's AOA estimate (not a measurement)",
           "config_deg": {k: (v if k == "throttle" else math.degrees(v)) for k, v in cfg.items()}, "quantities": {},
           "unsteady_sigma": {"V_m_s": unst["V"], "theta_deg": math.degrees(unst["theta"])}}
    env0 = model.env
    try:
        if math.isfinite(alt):
            model.env = dataclasses.replace(env0, altitude_m=alt)
        tp = _trim_at_V(model, V, gamma, a_m, cfg)
        dV, dg = 0.2, math.radians(0.2)
        tpV = _trim_at_V(model, V + dV, gamma, a_m, cfg) if tp is not None else None
        tpg = _trim_at_V(model, V, gamma + dg, a_m, cfg) if tp is not None else None
    finally:
        model.env = env0
    if tp is None or tpV is None or tpg is None:
        rec["trim_status"] = "no trim at the measured airspeed"
        rec["verdict"] = "not trimmable in the model"
        bad.append(f"trim segment {s.t0:.1f}-{s.t1:.1f} s: the model has no trim at {V:.2f} m/s TAS, climb angle "
                   f"{math.degrees(gamma):+.2f} deg")
        return rec
    rec["trim_status"] = tp.status
    tmax = model._prop[0]
    pred = {"alpha": tp.alpha, "theta": tp.theta, "delta_e": tp.delta_e, "thrust": tp.thrust}
    sens = {k: ((getattr(tpV, k) - getattr(tp, k)) / dV, (getattr(tpg, k) - getattr(tp, k)) / dg) for k in pred}
    mt = (tel.attitude["t"] >= s.t0) & (tel.attitude["t"] <= s.t1) if tel.attitude is not None else None
    th_m = float(np.mean(tel.attitude["theta"][mt])) if mt is not None and mt.any() else float(np.mean(est.theta[m]))
    meas = {"alpha": (a_m, math.hypot(est.noise.get("alpha", 0.0) / math.sqrt(max(ml.sum() / 5, 1)),
                                      unst["theta"], sa_bias)),
            "theta": (th_m, math.hypot(est.noise.get("theta", 0.0) / math.sqrt(max(n / 5, 1)), unst["theta"]))}
    act = tel.actuators
    if act is not None:
        meas["delta_e"] = (cfg["delta_e"], 0.0)
        meas["thrust"] = (cfg["throttle"] * tmax, 0.0)
    elif tel.throttle is not None:
        mth = (tel.throttle["t"] >= s.t0) & (tel.throttle["t"] <= s.t1)
        if mth.any():
            meas["thrust"] = (float(np.mean(tel.throttle["throttle"][mth])) * tmax, 0.005 * tmax)
    tol_of = {"alpha": tol.theta, "theta": tol.theta, "delta_e": tol.delta_e, "thrust": tol.thrust}
    ok_seg = True
    for k, (mv, se) in meas.items():
        res = mv - pred[k]
        sig = math.sqrt(se * se + (sens[k][0] * sV) ** 2 + (sens[k][1] * sg) ** 2)
        mtol = tol_of[k]
        ok = abs(res) <= mtol + 2 * sig
        ang = k != "thrust"
        f = math.degrees if ang else (lambda x: x)
        unit = "deg" if ang else "N"
        rec["quantities"][k] = {"measured": f(mv), "predicted": f(pred[k]), "residual": f(res), "sigma": f(sig),
                                "model_tol": f(mtol), "unit": unit, "consistent": bool(ok)}
        if k == "alpha":
            rec["quantities"][k]["note"] = "measured = the autopilot's AOA estimate"
        if not ok:
            ok_seg = False
            bad.append(f"trim {k} at {s.t0:.1f}-{s.t1:.1f} s: residual {f(res):+.3g} {unit} "
                       f"(allowed {f(mtol + 2 * sig):.3g}) at {V:.2f} m/s TAS")
    rec["verdict"] = "consistent" if ok_seg else "inconsistent"
    return rec


def _disturbed_record(mode: str, window: tuple[float, float], hit: tuple[float, float, float]) -> dict:
    """A mode window the wind estimate found disturbed: not fitted, not held against the model."""
    return {"name": mode, "t0_s": window[0], "t1_s": window[1], "method": "", "verdict": "not identified",
            "identified": {"wn_rad_s": math.nan, "zeta": math.nan, "wn_sigma": math.nan, "zeta_sigma": math.nan,
                           "eigenvalue": None, "fit_rms": math.nan},
            "note": f"disturbed air {hit[0]:.1f}-{hit[1]:.1f} s (wind changes by up to {hit[2]:.2f} m/s) inside the "
                    "window: the fit assumes the ruddervator is the only input"}


#: Share of the measured response's variance a mode fit must explain to count as an identification.
MIN_FIT_R2 = 0.6
#: Largest pitch-rate residual of a short-period fit, in units of the gyro's measured white noise, for
#: the window to count as driven by the ruddervator alone. Calm-air fits leave 0.95-1.1 (the noise);
#: light turbulence (0.15-0.3 m/s rms) 1.5-3.5, with wn off by up to 25 %.
MAX_RESIDUAL_TO_NOISE = 1.4
#: Smallest phugoid airspeed amplitude, in units of the wind's rms over the free response.
PHUGOID_MIN_SNR = 5.0


def fit_r2(r) -> float:
    """Coefficient of determination of an identification's fit to its measured signal."""
    if not r.fit or "measured" not in r.fit or "fitted" not in r.fit:
        return math.nan
    y, f = np.asarray(r.fit["measured"], float), np.asarray(r.fit["fitted"], float)
    ss = float(np.sum((y - np.mean(y)) ** 2))
    return 1.0 - float(np.sum((y - f) ** 2)) / ss if ss > 0 else math.nan


def _condition(model, est, m: np.ndarray, cfg: dict, sa_bias: float = 0.0, k_tas: float | None = None) -> dict:
    """The flight condition a mode is predicted at: the trim whose angle of attack and airspeed best match
    the measured ones over the samples ``m``, each weighted by its uncertainty.

    A mode's frequency scales with the dynamic pressure (here wn / V changes ~1 % per degree of alpha, wn
    itself ~7 % per degree at a fixed alpha error), and the airspeed is measured directly while the
    estimated alpha carries the vane bias until the filter has separated it; so the airspeed usually
    decides. ``alpha``/``sigma_alpha``: the condition's angle of attack and its 1-sigma; the measured
    values go with it (a model whose trim cannot have both is caught by the trim comparison)."""
    a_m = float(np.mean(est.alpha[m]))
    sa = math.hypot(float(np.mean(est.sigma["alpha"][m])), sa_bias)
    out = {"alpha": a_m, "sigma_alpha": sa, "alpha_measured": a_m, "alpha_measured_sigma": sa, "V_measured": math.nan,
           "by": "alpha"}
    V = est.V[m]
    if not (np.all(np.isfinite(V)) and math.isfinite(a_m)):
        return out
    sV = math.hypot(float(np.mean(est.sigma["V"][m])), est.noise.get("airspeed", 0.0) / math.sqrt(max(m.sum() / 5, 1)))
    V_m = float(np.mean(V))
    out["V_measured"], out["V_measured_sigma"] = V_m, sV
    if k_tas is not None:  # alpha an autopilot estimate (airspeed_anchor): the level trim at the measured TAS
        tp = _trim_at_V(model, k_tas * V_m, 0.0, a_m, cfg)
        tp2 = _trim_at_V(model, k_tas * V_m + 0.2, 0.0, a_m, cfg) if tp is not None else None
        if tp is not None and tp2 is not None:
            s_a = abs(tp2.alpha - tp.alpha) / 0.2 * k_tas * sV
            out.update(alpha=tp.alpha, sigma_alpha=s_a, by="airspeed (TAS)")
            return out
    if not math.isfinite(sa) or sa <= 0:
        sa = math.radians(1.0)
    # Weighted least squares in alpha on the model's trim airspeed V(alpha), linearized; two passes.
    a, da = a_m, math.radians(0.1)
    for _ in range(2):
        tp, tp2 = _trim_pred(model, a, cfg), _trim_pred(model, a + da, cfg)
        if not (tp.trimmable and tp2.trimmable):
            return out
        dV = (tp2.V - tp.V) / da
        w_a, w_v = 1.0 / sa ** 2, (dV / sV) ** 2
        # minimize ((x - a_m)/sa)^2 + ((V(a) + dV (x - a) - V_m)/sV)^2
        a = (w_a * a_m + w_v * (a + (V_m - tp.V) / dV)) / (w_a + w_v)
    out.update(alpha=a, sigma_alpha=1.0 / math.sqrt(w_a + w_v), by="alpha and airspeed")
    return out


def _model_control_power(model, tp, de0: float, de_range: tuple[float, float]) -> float:
    """The model's q-equation ruddervator effectiveness (the short-period model's M_de, 1/s^2 per rad) over
    the deflections flown, ``de0 + de_range``: the tangent of Eq. (17)'s B at the trim scaled by the secant
    of Cm over those deflections (the real-airfoil ruddervator is not linear over a few degrees)."""
    from ..dynamics.modes import plant_matrix

    _, B, _ = plant_matrix(model, tp)
    lo, hi = de_range
    if hi - lo < 1e-6 or not math.isfinite(de0):
        return float(B[2, 0])
    mp = model.mass(tp.config)

    def cm(de):
        return model.coefficients(tp.alpha, dict(tp.config, delta_e=de), mass=mp)[2]

    h = 1e-3
    tangent = (cm(tp.delta_e + h) - cm(tp.delta_e - h)) / (2 * h)
    secant = (cm(de0 + hi) - cm(de0 + lo)) / (hi - lo)
    return float(B[2, 0]) * (secant / tangent if tangent else 1.0)


#: Elevator activity that marks a window as flown closed loop although the log's mode says otherwise (a
#: pilot or an autopilot in a mode the log does not name): the share of elevator samples that move, and
#: how much of the elevator's motion besides its step inputs the pitch attitude and rate explain (R^2 of
#: a linear fit: a feedback law's signature).
LOOP_MOVING_MIN = 0.5
LOOP_R2_MIN = 0.6


def loop_state(tel, act, est, a: float, b: float) -> dict:
    """Whether [a, b] was flown closed loop: the log's flight modes over it, and the elevator's own
    behaviour (it moves nearly every sample, with the pitch attitude). ``closed_loop`` is None when the
    log names no mode and the elevator shows no feedback."""
    spans = [x for x in (getattr(tel, "modes", None) or []) if x["t0"] <= b and x["t1"] >= a]
    names = [str(x["name"]) for x in spans]
    out: dict = {"flight_mode": ", ".join(dict.fromkeys(names)) if names else None,
                 "closed_loop": (any(x.get("closed_loop") for x in spans) if spans else None), "evidence": []}
    if spans and out["closed_loop"]:
        out["evidence"].append("flight mode " + ", ".join(n for n, x in zip(names, spans) if x.get("closed_loop")))
    if act is not None and "delta_e" in act:
        m = (act["t"] >= a) & (act["t"] <= b)
        t, de = act["t"][m], np.asarray(act["delta_e"], float)[m].copy()
        if len(de) >= 10 and np.all(np.isfinite(de)):
            moving = float(np.mean(np.abs(np.diff(de)) > segments.ACT_TOL))
            for e in segments.fast_edges({"t": t, "delta_e": de}, ("delta_e",)):  # the step inputs out
                de[t >= e.t1 - 1e-9] -= e.v1 - e.v0
            X = np.column_stack([np.ones(len(t)), np.interp(t, est.t, est.theta), np.interp(t, est.t, est.q)])
            r2 = 0.0
            if np.std(de) > segments.ACT_TOL and np.all(np.isfinite(X)):
                c, *_ = np.linalg.lstsq(X, de, rcond=None)
                r2 = 1.0 - float(np.sum((X @ c - de) ** 2)) / float(np.sum((de - de.mean()) ** 2))
            out["elevator_moving_share"], out["elevator_feedback_r2"] = moving, r2
            if moving >= LOOP_MOVING_MIN and r2 >= LOOP_R2_MIN:
                out["closed_loop"] = True
                out["evidence"].append(f"the elevator moves on {100 * moving:.0f} % of its samples and the pitch "
                                       f"attitude and rate explain {100 * r2:.0f} % of that motion (feedback)")
    return out


def _mode_record(model, r, cond: dict, cfg, tol: Tolerances, bad: list[str], wind_rms: float = math.nan,
                 loop: dict | None = None) -> dict:
    """One identified mode against the model's prediction. Closed loop (``loop``): an input-driven fit
    (the short period, driven by the measured elevator) is the airframe's open-loop mode and is compared;
    a free-response fit (the phugoid) is the closed-loop mode, reported and not compared."""
    held: list[str] = []
    rec = _mode_compare(model, r, cond, cfg, tol, held, wind_rms)
    loop = loop or {}
    rec["loop"] = loop
    if loop.get("closed_loop"):
        why = "; ".join(loop.get("evidence", [])) or "closed loop"
        if r.mode == "phugoid" and rec["verdict"] not in ("not identified", "no prediction (model not trimmable)"):
            rec["verdict"] = "closed loop: not compared"
            rec["note"] = (f"closed loop ({why}): a free response under the autopilot's feedback is the closed-loop "
                           "phugoid; the model's prediction is the airframe's open-loop one")
            held = []
        elif r.mode == "short_period":
            extra = (f"closed loop ({why}): fitted with the measured elevator as the input, so the fitted model is "
                     "the airframe's open-loop short period (the feedback is in the input)")
            rec["note"] = f"{rec['note']}; {extra}" if rec.get("note") else extra
    bad.extend(held)
    return rec


def _mode_compare(model, r, cond: dict, cfg, tol: Tolerances, bad: list[str], wind_rms: float = math.nan) -> dict:
    from ..dynamics.modes import linear_modes

    alpha_ref = cond["alpha"]
    tp = _trim_pred(model, alpha_ref, cfg)
    rec = {"name": r.mode, "t0_s": r.t0, "t1_s": r.t1, "method": r.method, "trim_alpha_deg": math.degrees(alpha_ref),
           "condition": {"by": cond["by"], "alpha_deg": math.degrees(alpha_ref),
                         "alpha_sigma_deg": math.degrees(cond["sigma_alpha"]),
                         "alpha_measured_deg": math.degrees(cond["alpha_measured"]),
                         "V_measured_m_s": cond["V_measured"], "V_trim_m_s": tp.V},
           "identified": {"wn_rad_s": r.wn, "zeta": r.zeta, "wn_sigma": r.wn_sigma, "zeta_sigma": r.zeta_sigma,
                          "eigenvalue": [r.eigenvalues[0].real, r.eigenvalues[0].imag] if r.eigenvalues else None,
                          "fit_rms": r.rms},
           "note": r.note}
    if not tp.trimmable:
        rec["verdict"] = "no prediction (model not trimmable)"
        return rec
    # A fit that does not explain the response identifies nothing: a weakly excited window (a small
    # step on top of another mode's motion), or real fitted roots. Reported, never held against the model.
    r2 = fit_r2(r)
    rec["identified"]["fit_r2"] = r2
    rn = (r.fit or {}).get("residual_to_noise", math.nan)
    if math.isfinite(rn):
        rec["identified"]["residual_to_noise"] = rn
    disturbed = r.mode == "short_period" and math.isfinite(rn) and rn > MAX_RESIDUAL_TO_NOISE
    why_d = (f"the fit leaves {rn:.1f} x the gyro noise unexplained (limit {MAX_RESIDUAL_TO_NOISE}): the aircraft "
             "moved by more than the ruddervator (turbulence, an unlogged input); not compared")
    # The phugoid's free response must stand out of the air's own motion (the wind's rms over the window,
    # which light turbulence drives the phugoid with): a weakly excited one is turbulence's response.
    fit = r.fit or {}
    if r.mode == "phugoid" and math.isfinite(wind_rms) and "fitted" in fit:
        amp = math.sqrt(2.0) * float(np.std(fit["fitted"]))
        rec["identified"]["V_amplitude_m_s"] = amp
        if fit.get("signal") == "V" and amp < PHUGOID_MIN_SNR * wind_rms:
            disturbed = True
            why_d = (f"weak excitation: airspeed amplitude {amp:.2f} m/s, below {PHUGOID_MIN_SNR:g} x the wind's "
                     f"{wind_rms:.2f} m/s rms over the window (turbulence would drive a phugoid this size)")
    if not math.isfinite(r.zeta) or (math.isfinite(r2) and r2 < MIN_FIT_R2) or disturbed:
        why = ("no oscillatory mode in the window" if not math.isfinite(r.zeta)
               else f"weak excitation, the fit explains {100 * max(r2, 0):.0f} % of the response"
               if not disturbed else why_d)
        if disturbed:
            rec["note"] = ""
        rec["verdict"] = "not identified"
        if not rec["note"]:  # the fit's own note, when it has one, already says why
            rec["note"] = why
        return rec
    pm = {m.name: m for m in linear_modes(model, tp)[0]}
    p = pm.get(r.mode)
    if p is None:
        rec["verdict"] = "model predicts no such mode"
        bad.append(f"{r.mode}: identified in flight but the model has no {r.mode} at this trim")
        return rec
    # The prediction's own uncertainty: the flight condition's alpha sigma through d(wn, zeta)/d alpha.
    da = math.radians(0.1)
    tp2 = _trim_pred(model, alpha_ref + da, cfg)
    p2 = {m.name: m for m in linear_modes(model, tp2)[0]}.get(r.mode) if tp2.trimmable else None
    s_wn_p = abs(p2.wn - p.wn) / da * cond["sigma_alpha"] if p2 else 0.0
    s_z_p = abs(p2.zeta - p.zeta) / da * cond["sigma_alpha"] if p2 else 0.0
    e_wn = (r.wn - p.wn) / p.wn
    e_z = (r.zeta - p.zeta) / p.zeta if p.zeta else math.nan
    s_wn = math.hypot(r.wn_sigma, s_wn_p)
    s_z = math.hypot(r.zeta_sigma, s_z_p)
    allow_wn = tol.wn + 2 * s_wn / p.wn
    allow_z = max(tol.zeta * abs(p.zeta), tol.zeta_abs) + 2 * s_z
    rec["predicted"] = {"wn_rad_s": p.wn, "zeta": p.zeta, "eigenvalue": [p.eigenvalues[0].real, p.eigenvalues[0].imag],
                        "wn_sigma": s_wn_p, "zeta_sigma": s_z_p}
    rec["wn_rel_error"] = e_wn
    rec["zeta_rel_error"] = e_z
    rec["zeta_abs_error"] = r.zeta - p.zeta
    rec["allowed"] = {"wn_rel": allow_wn, "zeta_abs": allow_z}
    problems = []
    if not math.isfinite(r.wn) or abs(e_wn) > allow_wn:
        problems.append(f"{r.mode} wn {r.wn:.3f} vs predicted {p.wn:.3f} rad/s ({100 * e_wn:+.1f} %, allowed "
                        f"{100 * allow_wn:.1f} %)")
    if not math.isfinite(r.zeta) or abs(r.zeta - p.zeta) > allow_z:
        problems.append(f"{r.mode} zeta {r.zeta:.3f} vs predicted {p.zeta:.3f} ({r.zeta - p.zeta:+.3f}, allowed "
                        f"{allow_z:.3f})")
    # Short period: the ruddervator's pitch effectiveness the fit found, against the model's over the same
    # deflections (a changed tail or tail arm shows here first: the frequency moves with its square root).
    # Only from an input that goes both ways and returns (a doublet): a sustained step drives the speed
    # coupling as long as it lasts, and the fit cannot tell the ruddervator's moment from the speed's.
    fit = r.fit or {}
    if r.mode == "short_period" and "M_de" in fit.get("parameters", {}) and not fit.get("two_sided"):
        rec["note"] = (rec["note"] + "; " if rec["note"] else "") + ("one-sided input: ruddervator effectiveness "
                                                                     "not compared (needs a doublet)")
    elif r.mode == "short_period" and "M_de" in fit.get("parameters", {}):
        md, smd = fit["parameters"]["M_de"], fit.get("M_de_sigma", math.nan)
        md_p = _model_control_power(model, tp, fit.get("de0", math.nan), fit.get("M_de_range", (0.0, 0.0)))
        e_md = (md - md_p) / md_p if md_p else math.nan
        allow_md = tol.control + 2 * (smd / abs(md_p) if math.isfinite(smd) and md_p else 0.0)
        rec["control_power"] = {"identified_1_s2": md, "sigma_1_s2": smd, "predicted_1_s2": md_p,
                                "rel_error": e_md, "allowed_rel": allow_md,
                                "deflection_range_deg": [math.degrees(x) for x in fit.get("M_de_range", (0, 0))]}
        if math.isfinite(e_md) and abs(e_md) > allow_md:
            problems.append(f"{r.mode} ruddervator pitch effectiveness M_de {md:.1f} vs predicted {md_p:.1f} 1/s^2 "
                            f"({100 * e_md:+.1f} %, allowed {100 * allow_md:.1f} %)")
    inconclusive = (r.wn_sigma > tol.wn * p.wn) or (r.zeta_sigma > max(tol.zeta * abs(p.zeta), tol.zeta_abs))
    rec["verdict"] = "inconsistent" if problems else ("inconclusive" if inconclusive else "consistent")
    bad.extend(problems)
    return rec


__all__ = ["compare_log", "Comparison", "Tolerances", "DEFAULT_TOL"]

"""State estimation from the telemetry of a log (never /sim/state).

:func:`load_telemetry` (defined in :mod:`perchlink.recording.sources`, re-exported here) pulls the
channels a longitudinal analysis needs out of any source (MAVLink, ArduPilot DataFlash, PX4 ULog), in
SI units, and says which ones are missing. :func:`estimate` runs an extended Kalman filter (filterpy
``ExtendedKalmanFilter``, hand-written Jacobians) over them.

Filter (still air assumed; body axes x forward, z down):

* state ``(u, w, theta, h, b_g, b_a)``: body velocities, pitch angle, altitude, gyro bias, vane bias;
* prediction, at each IMU sample, from the kinematics driven by the measured specific force
  ``(a_x, a_z)`` and pitch rate ``q = gyro - b_g``::

      u' = a_x - q w - g sin(theta)       w' = a_z + q u + g cos(theta)
      theta' = q                          h' = u sin(theta) - w cos(theta)

  process noise from the accelerometer and gyro white-noise levels, a slow random walk on biases;
* updates: airspeed ``sqrt(u^2 + w^2)`` (VFR_HUD), vane ``atan2(w, u) + b_a`` (AOA_SSA), baro
  altitude ``h`` (HIGHRES_IMU or VFR_HUD), AHRS pitch ``theta`` (ATTITUDE).

Noise levels are measured from the data itself: the robust scatter of each channel's second
differences, ``1.4826 MAD(d2) / sqrt(6)`` (white noise of sigma s gives second differences of sigma
s sqrt(6); the smooth flight signal contributes almost nothing at the message rates used), with a
floor per channel. Outputs carry the filter's 1-sigma uncertainty for u, w, q, theta, alpha, V, h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..recording.sources import CLOCK_TOL, Telemetry, load_telemetry  # noqa: F401  (moved there; re-exported)

G = 9.80665

#: Smallest noise level (1 sigma) assumed per channel, SI: a perfect-looking channel is still quantized.
NOISE_FLOOR = {"gyro": math.radians(0.02), "accel": 0.005, "airspeed": 0.02, "baro": 0.02,
               "alpha": math.radians(0.02), "theta": math.radians(0.05)}
#: Prior 1-sigma of the bias states and their random-walk densities (per sqrt(s)).
BIAS_PRIOR = {"gyro": math.radians(0.5), "alpha": math.radians(1.0)}
BIAS_WALK = {"gyro": math.radians(0.002), "alpha": math.radians(0.001)}


def noise_level(x: np.ndarray, floor: float = 0.0) -> float:
    """White-noise sigma of a sampled channel from the MAD of its second differences."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if len(x) < 8:
        return floor
    d2 = x[2:] - 2 * x[1:-1] + x[:-2]
    s = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)
    return max(s, floor)


@dataclass
class Estimate:
    """Filtered states on the estimator's time grid, with 1-sigma uncertainties (SI)."""

    t: np.ndarray
    u: np.ndarray
    w: np.ndarray
    q: np.ndarray
    theta: np.ndarray
    alpha: np.ndarray
    V: np.ndarray
    h: np.ndarray
    sigma: dict[str, np.ndarray]
    biases: dict[str, float]
    noise: dict[str, float]  # measured white-noise levels of the channels used
    method: str
    notes: list[str] = field(default_factory=list)

    def at(self, t: np.ndarray, name: str) -> np.ndarray:
        return np.interp(t, self.t, getattr(self, name))


def _interp(src: dict | None, key: str, t: np.ndarray) -> np.ndarray | None:
    if src is None:
        return None
    return np.interp(t, src["t"], src[key])


def estimate(tel: Telemetry, *, filterpy: bool = True) -> Estimate:
    """Run the EKF over the telemetry (see the module docstring). Without an IMU the states are the
    raw measurements (interpolated to the ATTITUDE times), said in ``notes``."""
    if tel.imu is None:
        return _raw_states(tel)
    imu = tel.imu
    t = imu["t"]
    noise = {"gyro": noise_level(imu["gyro"], NOISE_FLOOR["gyro"]),
             "accel": max(noise_level(imu["ax"], NOISE_FLOOR["accel"]), noise_level(imu["az"], NOISE_FLOOR["accel"]))}
    # Measurement streams merged onto the IMU grid: each sample is used at the first IMU step at or after it.
    streams = []  # (name, times, values, sigma)
    if tel.airspeed is not None:
        noise["airspeed"] = noise_level(tel.airspeed["V"], NOISE_FLOOR["airspeed"])
        streams.append(("V", tel.airspeed["t"], tel.airspeed["V"], noise["airspeed"]))
    if tel.alpha is not None:
        noise["alpha"] = noise_level(tel.alpha["alpha"], NOISE_FLOOR["alpha"])
        streams.append(("alpha", tel.alpha["t"], tel.alpha["alpha"], noise["alpha"]))
    if tel.baro is not None:
        noise["baro"] = noise_level(tel.baro["h"], NOISE_FLOOR["baro"])
        streams.append(("h", tel.baro["t"], tel.baro["h"], noise["baro"]))
    if tel.attitude is not None:
        noise["theta"] = noise_level(tel.attitude["theta"], NOISE_FLOOR["theta"])
        streams.append(("theta", tel.attitude["t"], tel.attitude["theta"], noise["theta"]))
    sched = _schedule(t, streams)
    # Initial state from the first measurements.
    V0 = float(tel.airspeed["V"][0]) if tel.airspeed is not None else 12.0
    a0 = float(np.median(tel.alpha["alpha"][:5])) if tel.alpha is not None else 0.0
    th0 = float(tel.attitude["theta"][0]) if tel.attitude is not None else a0
    h0 = float(tel.baro["h"][0]) if tel.baro is not None else 0.0
    x0 = np.array([V0 * math.cos(a0), V0 * math.sin(a0), th0, h0, 0.0, 0.0])
    P0 = np.diag([1.0, 1.0, math.radians(3.0) ** 2, 4.0, BIAS_PRIOR["gyro"] ** 2, BIAS_PRIOR["alpha"] ** 2])
    run = _run_filterpy if filterpy else _run_numpy
    X, Ps = run(t, imu["ax"], imu["az"], imu["gyro"], sched, x0, P0, noise)
    u, w, th, h, bg = X[:, 0], X[:, 1], X[:, 2], X[:, 3], X[:, 4]
    V = np.hypot(u, w)
    alpha = np.arctan2(w, u)
    q = imu["gyro"] - bg
    # 1-sigma of the derived quantities: gradients of V and alpha in (u, w) through P.
    Puu, Pww, Puw = Ps[:, 0, 0], Ps[:, 1, 1], Ps[:, 0, 1]
    dVu, dVw = u / V, w / V
    dau, daw = -w / V**2, u / V**2
    sig = {"u": np.sqrt(Puu), "w": np.sqrt(Pww), "theta": np.sqrt(Ps[:, 2, 2]), "h": np.sqrt(Ps[:, 3, 3]),
           "V": np.sqrt(dVu**2 * Puu + dVw**2 * Pww + 2 * dVu * dVw * Puw),
           "alpha": np.sqrt(dau**2 * Puu + daw**2 * Pww + 2 * dau * daw * Puw),
           "q": np.sqrt(noise["gyro"] ** 2 + Ps[:, 4, 4])}
    notes = list(tel.notes)
    if tel.alpha is None:
        notes.append(f"no {tel.name('alpha')}: angle of attack from the estimator only (kinematics, airspeed, "
                     "baro, pitch); "
                     "no vane bias estimate")
    if tel.attitude is None:
        notes.append("no ATTITUDE: pitch angle from the integrated gyro and the accelerometers")
    if tel.airspeed is None:
        notes.append(f"no {tel.name('airspeed')}: airspeed from the integrated accelerometers only (drifts)")
    return Estimate(t, u, w, q, th, alpha, V, h, sig,
                    {"gyro": float(X[-1, 4]), "alpha": float(X[-1, 5]) if tel.alpha is not None else math.nan},
                    noise, "EKF (filterpy)" if filterpy else "EKF (numpy)", notes)


def _raw_states(tel: Telemetry) -> Estimate:
    src = tel.attitude or tel.airspeed
    if src is None:
        from ..errors import InputError

        raise InputError(f"the log has no {tel.name('imu')}, {tel.name('attitude')} or {tel.name('airspeed')} "
                         "messages: nothing to estimate from")
    t = src["t"]
    nan = np.full(len(t), np.nan)
    theta = _interp(tel.attitude, "theta", t)
    q = _interp(tel.attitude, "q", t)
    V = _interp(tel.airspeed, "V", t)
    alpha = _interp(tel.alpha, "alpha", t)
    theta = nan if theta is None else theta
    q = nan if q is None else q
    V = nan if V is None else V
    alpha = nan if alpha is None else alpha
    h = _interp(tel.baro, "h", t)
    noise = {}
    # each channel's noise from its own samples (interpolated onto the ATTITUDE grid, a 10 Hz channel
    # would look smooth)
    raw = {"theta": tel.attitude and tel.attitude["theta"], "gyro": tel.attitude and tel.attitude["q"],
           "airspeed": tel.airspeed and tel.airspeed["V"], "alpha": tel.alpha and tel.alpha["alpha"]}
    for name, arr in (("theta", theta), ("gyro", q), ("airspeed", V), ("alpha", alpha)):
        src_arr = raw[name] if raw[name] is not None else arr
        noise[name] = noise_level(src_arr, NOISE_FLOOR.get(name, 0.0))
    sig = {"V": np.full(len(t), noise["airspeed"]), "alpha": np.full(len(t), noise["alpha"]),
           "q": np.full(len(t), noise["gyro"]), "theta": np.full(len(t), noise["theta"])}
    sig["u"], sig["w"], sig["h"] = sig["V"], sig["V"], np.full(len(t), np.nan)
    notes = list(tel.notes) + [f"no {tel.name('imu')}: no Kalman filter; states are the raw messages "
                               f"({tel.name('attitude')}, {tel.name('airspeed')}, {tel.name('alpha')}) without fusion"]
    if tel.alpha is None:
        notes.append(f"no {tel.name('alpha')} and no IMU: angle of attack cannot be estimated")
    return Estimate(t, V * np.cos(alpha), V * np.sin(alpha), q, theta, alpha, V, nan if h is None else h, sig,
                    {}, noise, "raw", notes)


#: Measurement kinds, in the order of their codes in a schedule.
KINDS = ("V", "alpha", "h", "theta")


@dataclass
class Schedule:
    """The measurements merged onto the IMU grid, as flat arrays: step k uses ``z[start[k]:end[k]]`` of
    kinds ``code[...]`` (indices into :data:`KINDS`); ``R`` holds one noise matrix per kind combination."""

    start: np.ndarray
    end: np.ndarray
    z: np.ndarray
    code: np.ndarray
    key: list  # per step: the kind combination (bytes) or None
    R: dict
    sigma: np.ndarray  # per kind


def _schedule(t: np.ndarray, streams) -> Schedule:
    """Each sample is used at the first IMU step at or after it (vectorized merge of the streams)."""
    n = len(t)
    idx, code, val = [], [], []
    sigma = np.full(len(KINDS), np.nan)
    for name, ts, vs, s in streams:
        c = KINDS.index(name)
        sigma[c] = s
        i = np.searchsorted(t, np.asarray(ts) - 1e-9, side="left")
        ok = (i < n) & np.isfinite(vs)
        idx.append(i[ok])
        code.append(np.full(int(ok.sum()), c, np.int8))
        val.append(np.asarray(vs, float)[ok])
    idx = np.concatenate(idx) if idx else np.zeros(0, int)
    code = np.concatenate(code) if code else np.zeros(0, np.int8)
    val = np.concatenate(val) if val else np.zeros(0)
    order = np.lexsort((code, idx))  # by step, then kind (the order the updates are stacked in)
    idx, code, val = idx[order], code[order], val[order]
    start = np.searchsorted(idx, np.arange(n), side="left")
    end = np.searchsorted(idx, np.arange(n), side="right")
    key: list = [None] * n
    R: dict = {}
    cb = code.tobytes()
    for k in np.nonzero(end > start)[0]:
        kk = cb[start[k]:end[k]]
        key[k] = kk
        if kk not in R:
            R[kk] = np.diag(sigma[np.frombuffer(kk, np.int8)] ** 2)
    return Schedule(start, end, val, code, key, R, sigma)


def _model(x, ax, az, gm, dt, qn, F, Q):
    """One Euler step of the kinematic model; its Jacobian and process noise written into F and Q
    (whose constant entries the caller set up: identity F, zero Q)."""
    u, w, th, h, bg, ba = x
    q = gm - bg
    s, c = math.sin(th), math.cos(th)
    xn = np.array([u + dt * (ax - q * w - G * s), w + dt * (az + q * u + G * c), th + dt * q,
                   h + dt * (u * s - w * c), bg, ba])
    F[0, 1], F[0, 2], F[0, 4] = -dt * q, -dt * G * c, dt * w
    F[1, 0], F[1, 2], F[1, 4] = dt * q, -dt * G * s, -dt * u
    F[2, 4] = -dt
    F[3, 0], F[3, 1], F[3, 2] = dt * s, -dt * c, dt * (u * c + w * s)
    sa, sg, wg, wa = qn
    # Per-sample white noise on the accelerometers and the gyro enters through the Euler step.
    ga = (dt * sa) ** 2
    gg = (dt * sg) ** 2
    Q[0, 0], Q[1, 1], Q[2, 2], Q[4, 4], Q[5, 5] = ga + gg * w * w, ga + gg * u * u, gg, wg * wg * dt, wa * wa * dt
    Q[0, 1] = Q[1, 0] = -gg * u * w
    Q[0, 2] = Q[2, 0] = gg * w
    Q[1, 2] = Q[2, 1] = -gg * u
    return xn


def _meas_all(x, H4):
    """All four predicted measurements (V, vane alpha, h, theta); their Jacobian rows into H4 (whose
    constant rows for h and theta the caller set up)."""
    u, w = x[0], x[1]
    V2 = u * u + w * w
    V = math.sqrt(V2)
    H4[0, 0], H4[0, 1] = u / V, w / V
    H4[1, 0], H4[1, 1] = -w / V2, u / V2
    return np.array([V, math.atan2(w, u) + x[5], x[3], x[2]])


def _buffers():
    F = np.eye(6)
    Q = np.zeros((6, 6))
    H4 = np.zeros((4, 6))
    H4[1, 5] = H4[2, 3] = H4[3, 2] = 1.0
    return F, Q, H4


def _steps(t, noise):
    qn = (noise["accel"], noise["gyro"], BIAS_WALK["gyro"], BIAS_WALK["alpha"])
    dts = np.diff(t, prepend=t[0])
    return qn, dts


def _run_filterpy(t, ax, az, gyro, sched: Schedule, x0, P0, noise):
    from filterpy.kalman import ExtendedKalmanFilter

    n = len(t)
    ekf = ExtendedKalmanFilter(dim_x=6, dim_z=1)
    ekf.x = x0.copy()
    ekf.P = P0.copy()
    qn, dts = _steps(t, noise)
    X = np.empty((n, 6))
    Ps = np.empty((n, 6, 6))
    F, Q, H4 = _buffers()
    cache: dict = {}
    ekf.F, ekf.Q = F, Q
    ax, az, gyro, dts = ax.tolist(), az.tolist(), gyro.tolist(), dts.tolist()

    def hj(x):
        return cache["H"]

    def hx(x):
        return cache["hx"]

    start, end, z_all, code_all, keys, Rs = sched.start, sched.end, sched.z, sched.code, sched.key, sched.R
    for k in range(n):
        if k > 0:
            xn = _model(ekf.x, ax[k - 1], az[k - 1], gyro[k - 1], dts[k], qn, F, Q)
            ekf.P = F @ ekf.P @ F.T + Q  # predict with the nonlinear state step (predict_x is linear)
            ekf.x = xn
        kk = keys[k]
        if kk is not None:
            a, b = start[k], end[k]
            codes = code_all[a:b]
            h4 = _meas_all(ekf.x, H4)
            cache["hx"], cache["H"] = h4[codes], H4[codes]
            ekf.dim_z = b - a
            ekf.update(z_all[a:b], hj, hx, R=Rs[kk])
        X[k] = ekf.x
        Ps[k] = ekf.P
    return X, Ps


def _run_numpy(t, ax, az, gyro, sched: Schedule, x0, P0, noise):
    """The same filter as a plain numpy loop (the benchmark's baseline)."""
    n = len(t)
    x, P = x0.copy(), P0.copy()
    qn, dts = _steps(t, noise)
    X = np.empty((n, 6))
    Ps = np.empty((n, 6, 6))
    eye = np.eye(6)
    F, Q, H4 = _buffers()
    ax, az, gyro, dts = ax.tolist(), az.tolist(), gyro.tolist(), dts.tolist()
    start, end, z_all, code_all, keys, Rs = sched.start, sched.end, sched.z, sched.code, sched.key, sched.R
    for k in range(n):
        if k > 0:
            x = _model(x, ax[k - 1], az[k - 1], gyro[k - 1], dts[k], qn, F, Q)
            P = F @ P @ F.T + Q
        kk = keys[k]
        if kk is not None:
            a, b = start[k], end[k]
            codes = code_all[a:b]
            R = Rs[kk]
            h4 = _meas_all(x, H4)
            hx, H = h4[codes], H4[codes]
            PHT = P @ H.T
            K = PHT @ np.linalg.inv(H @ PHT + R)
            x = x + K @ (z_all[a:b] - hx)
            IKH = eye - K @ H
            P = IKH @ P @ IKH.T + K @ R @ K.T
        X[k] = x
        Ps[k] = P
    return X, Ps


__all__ = ["Telemetry", "Estimate", "load_telemetry", "estimate", "noise_level"]

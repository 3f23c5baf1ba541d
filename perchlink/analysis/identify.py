"""Mode identification from flight data (telemetry only).

**Short period** — output-error fit of the short-period model to the input window of a transient
(ruddervator doublet or step)::

    d/dt [alpha, q] = [[Z_a, A_aq], [M_a, M_q]] [alpha, q] + [Z_d, M_d] u + [Z_u, M_u] (V/V0 - 1)

driven by the logged ruddervator ``u`` and the measured relative airspeed change, fitted (scipy
``least_squares``) to the measured pitch rate (gyro) and the estimated angle of attack, with output
offsets and a fitted initial state (the window need not start at rest). Three terms the classical
two-state model leaves out matter on a light aircraft with a long tail, and each biased wn by several
percent when it was left out (measured on ARES-C variants; docs/compare.md):

* ``A_aq = (V + Z_q) / (V - Z_alphadot)`` is not 1: the tail's lift from pitch rate and alpha-dot
  (~0.91 on the ARES-C); it is fitted;
* the speed coupling: a 1 deg doublet changes the airspeed by ~1.5 %, which moves alpha and q through
  ``Z_u`` (lift = weight in trim: ``Z_u = -2 g / V``, fixed) and ``M_u`` (fitted);
* the ruddervator is not linear across its trim (real-airfoil sections; the aero table's 5 deg cells):
  when the input goes both ways, the deflections below the trim get their own effectiveness
  ``k_neg * M_d`` (and ``k_neg * Z_d``).

The actuator messages come at ~10 Hz while a ruddervator edge lasts a few ms, so the time of each edge
inside its sample interval is a fitted parameter too (the edge is a ramp at the actuator's rate
limit). The model is discretized exactly (matrix exponential), each step's inputs held from its start
(a half-step lag: +0.015 in zeta on the exact response of a linear model when fitted to q and alpha
alone; taking them at the midpoint broke the fits to ArduPilot's SITL plane, whose servo reaches its
physics later than logged); in open loop, on an input that goes both ways (a doublet), a fitted edge may
start half a step before the sample that still shows the old value (``EDGE_LEAD``), which is where the held
inputs need a ramp that starts on it.

From a doublet flown open loop, the accelerometers are a third output: the normal specific force
``a_n = a_z cos(alpha0) - a_x sin(alpha0)`` changes by ``V0 (Z_a alpha + (A_aq - 1) q + Z_d u + Z_u u/V)``
in level flight, the alpha row's lift measured at the IMU's rate. On the ARES-C variants it narrows
the seed-to-seed spread of wn (sd 0.9-1.4 % against 0.8-2.0 %) and removes the +0.01-0.02 zeta bias
(but wn comes out +1.5..+2.5 % high there, +0.2..+1.1 % noise-free);
on the calibrated ARES-C, whose heavily damped short period (zeta ~0.9) the q and alpha fit could not
pin down (sd 3.4-7.7 % in wn), it cuts the spread to 0.9-1.4 % (docs/compare.md). With it the
airspeed input's slow error (the filter's airspeed drifts: a quadratic over the window) is fitted too.
Not from a step (it moves the aircraft to a new trim, beyond the linear model), not in closed
loop (the elevator moves between its logged samples), and not when they do not fit (the fit is redone
without them when it leaves more than ``ACCEL_MAX_RESIDUAL`` x the gyro noise in q).

Several starting points (natural frequency 3/8/20 rad/s, damping 0.3/0.8) are tried; the best
fit wins. wn and zeta are those of the fitted matrix (sqrt(det) and -trace / (2 sqrt(det)): the eigenvalue's
for complex roots; real roots are no oscillatory mode, their equivalent damping ratio in the fit); their
1-sigma (and that of ``M_d``) comes from the parameter covariance ``s^2 (J^T J)^-1`` propagated by finite
differences (with the accelerometers, each signal with its own scatter and correlation: ``_cov_sigma``).

**Phugoid** — the free response after the input ends: a damped sinusoid with a common decay rate
sigma and frequency omega_d, fitted jointly to the measured airspeed and pitch angle (each with its own
offset, linear drift and amplitudes; variable projection: the linear parameters are solved for each
(sigma, omega_d)). wn = sqrt(sigma^2 + omega_d^2), zeta = sigma / wn; confidence as above. The
starting frequency is the peak of the airspeed spectrum, not the model's prediction. A window shorter
than 1.5 periods of the oscillation found is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


@dataclass
class Identified:
    mode: str
    wn: float
    zeta: float
    wn_sigma: float
    zeta_sigma: float
    t0: float
    t1: float
    method: str
    rms: float
    note: str = ""
    eigenvalues: tuple[complex, complex] | None = None
    fit: dict | None = None  # time histories for plots: t, measured, fitted


def _wz(lam1: complex) -> tuple[float, float]:
    wn = abs(lam1)
    return wn, (-lam1.real / wn if wn > 0 else math.nan)


def _cov_sigma(res, f, p, blocks: list[slice] | None = None) -> tuple[float, ...]:
    """1-sigma of the scalars f(p) (e.g. wn, zeta) from the least-squares Jacobian.

    ``blocks``: the residual vector's parts, one per measured signal, when they differ in kind (the white
    gyro and accelerometer beside a filtered, smooth alpha): each then enters with its own scatter and
    sample-to-sample correlation, a sandwich ``H^-1 (sum_b k_b s2_b J_b^T J_b) H^-1`` with ``H = J^T J``.
    One correlation for the whole vector let the accelerometer fit's 1-sigma fall 20 % below the
    seed-to-seed scatter of wn (docs/compare.md)."""
    J = res.jac
    r = res.fun
    dof_f = max(len(r) - len(p), 1) / max(len(r), 1)
    try:
        Hi = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        return (math.nan,) * len(f(p))
    mid = np.zeros((len(p), len(p)))
    for sl in blocks or [slice(0, len(r))]:
        rb, Jb = r[sl], J[sl]
        if len(rb) == 0:
            continue
        s2 = float(rb @ rb) / (len(rb) * dof_f)
        # Residuals of smooth (filtered, or model-error) signals are correlated sample to sample; the
        # white-noise covariance would then be far too confident. Inflate by N / N_eff from the lag-1
        # autocorrelation (N_eff = N (1 - rho) / (1 + rho)).
        if len(rb) > 3 and float(rb @ rb) > 0:
            rho = float(np.clip(np.dot(rb[1:], rb[:-1]) / float(rb @ rb), 0.0, 0.99))
            s2 *= (1.0 + rho) / (1.0 - rho)
        mid += s2 * (Jb.T @ Jb)
    cov = Hi @ mid @ Hi
    f0 = np.array(f(p))
    G = np.zeros((len(f0), len(p)))
    for i in range(len(p)):
        h = 1e-6 * max(abs(p[i]), 1e-3)
        pp = p.copy()
        pp[i] += h
        G[:, i] = (np.array(f(pp)) - f0) / h
    C = G @ cov @ G.T
    return tuple(float(math.sqrt(max(C[i, i], 0))) for i in range(len(f0)))


def _expm3(A: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """exp(A) of a small matrix: Taylor series to order 12 with scaling and squaring (|A| <= 0.25 after
    scaling: truncation below 1e-16). About 20x cheaper than scipy.linalg.expm for 3x3."""
    nrm = float(np.max(np.sum(np.abs(A), axis=1)))
    k = max(0, int(math.ceil(math.log2(nrm / 0.25)))) if nrm > 0.25 else 0
    B = A / (2.0 ** k)
    E = eye + B
    term = B
    for j in range(2, 13):
        term = term @ B / j
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


#: Short-period multi-start: evaluations per starting point before the screening.
SCREEN_NFEV = 8
#: Parameter layout of the short-period fit (before the fitted edge times).
SP_PARAMS = ("Z_alpha", "M_alpha", "M_q", "Z_de", "M_de", "q_offset", "alpha_offset", "alpha_0", "q_0",
             "A_alpha_q", "Z_u", "M_u", "k_neg", "a_n_offset", "uV_drift_1", "uV_drift_2")
#: Whether the short-period fit uses the accelerometers when given (``accel``); off: the q and alpha fit alone
#: (scripts/identify_accuracy_table.py --no-accel compares the two).
USE_ACCEL = True
#: Pitch-rate residual (x the gyro noise), or a_n residual (x the accelerometers' noise), above which a fit with
#: the accelerometers is redone without them.
ACCEL_MAX_RESIDUAL = 1.25
#: Whether the airspeed input's slow error (a quadratic over the window) is fitted along with the accelerometers.
DRIFT = True
#: Smallest share of the input's peak a doublet's other side must reach before its own effectiveness
#: (``k_neg``) is fitted: a one-sided step says nothing about the other side.
TWO_SIDED_MIN = 0.3
#: How far (in model steps ``dt``) a fitted ruddervator edge may start before the logged sample that still shows
#: the old value. The discrete model holds each step's input from the step's start, so a ramp that begins at the
#: sample time ``t0`` is best represented by the held values of a ramp starting half a step earlier (the held
#: value then equals the ramp's mean over the step). With the edge bounded at ``t0`` a doublet commanded on a
#: logged sample (as the simulator's and most scripted inputs are) pinned the edge at the bound and left the
#: half-step lag in the fit: +0.5..+0.9 % in wn on ares_c_v1's 1 deg doublet (docs/compare.md). Open loop only:
#: under a pitch hold (tests/test_compare_closed_loop.py) the fit, which reads the airframe's wn low there (within
#: the test's 6 %: the feedback leaves little independent excitation), went to -8.5 % with it; in closed loop the
#: edge keeps its bound at the sample. Two-sided inputs only (``TWO_SIDED_MIN``): a step has no opposite edge to
#: pin its timing, and the lead moved one on ArduPilot's SITL plane by +29 % (fit_short_period).
EDGE_LEAD = 0.5


def _sp_matrix(p) -> np.ndarray:
    return np.array([[p[0], p[9]], [p[1], p[2]]])


def _sp_eig(p) -> complex:
    lam = np.linalg.eigvals(_sp_matrix(p))
    return complex(lam[np.argmax(lam.imag)])


def _sp_wz(p) -> tuple[float, float]:
    """wn = sqrt(det A) and zeta = -trace A / (2 wn) of the fitted matrix: for complex roots the same as
    ``_wz`` of the eigenvalue, and smooth through zeta = 1, where a heavily damped mode's fit may fall with
    noise (the roots then real, zeta > 1: the equivalent damping ratio of the two real roots)."""
    A = _sp_matrix(p)
    det = float(np.linalg.det(A))
    wn = math.sqrt(abs(det))  # det < 0: a saddle (one root unstable), wn as reported, no damping ratio
    return wn, (-float(np.trace(A)) / (2.0 * wn) if det > 0 else math.nan)


def fit_short_period(t_q: np.ndarray, q: np.ndarray, t_a: np.ndarray | None, alpha: np.ndarray | None,
                     edges, de_samples: tuple[np.ndarray, np.ndarray], de0: float, rate: float,
                     window: tuple[float, float], *, dt: float = 0.002,
                     sigma_q: float = 1.0, sigma_a: float = 1.0,
                     airspeed: tuple[np.ndarray, np.ndarray] | None = None, g: float = 9.80665,
                     closed_loop: bool = False,
                     accel: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, sigma_acc: float = 0.05,
                     edge_lead: float | None = None) -> Identified | None:
    """Output-error short-period fit (module docstring); ``edges`` are ruddervator edges.

    ``airspeed`` (t, V): the measured (estimated) airspeed, whose relative change u/V drives the model
    as a second input (the speed coupling of the short period); without it that coupling is left out
    and the note says so. ``closed_loop``: an autopilot's feedback moves the ruddervator back within
    the sample interval of each edge, so the logged change across the interval is less than the step
    the edge made: each edge's own amplitude is fitted too (its ramp, then a straight line to the
    next logged sample). ``edge_lead``: how far (in model steps) a fitted edge may start before its
    sample; default ``EDGE_LEAD`` in open loop on a two-sided input, else 0."""
    a, b = window
    mq = (t_q >= a) & (t_q <= b) & np.isfinite(q)
    if mq.sum() < 20 or not edges:
        return None
    edges_given = edges
    tq, yq = t_q[mq], q[mq]
    use_a = t_a is not None and alpha is not None
    if use_a:
        ma = (t_a >= a) & (t_a <= b) & np.isfinite(alpha)
        ta, ya = t_a[ma], alpha[ma]
        use_a = len(ta) >= 10
    tg = np.arange(a, b + dt, dt)
    # The inputs are held over each step of the discrete model (x_{k+1} = Ad x_k + Bd u_k) from the step's start,
    # i.e. they lag by half a step (1 ms). Taken at the step's midpoint instead, the fit to the exact response of
    # a linear model lost its +0.015 zeta bias, but on ArduPilot's SITL plane (whose servo output reaches its
    # physics later than RCOU logs it) every doublet's fit then left 1.5-2 x the gyro noise unexplained against
    # 1.0 (tests/test_arduplane_plane.py), and a closed-loop fit moved by 3 % (tests/test_compare_closed_loop.py):
    # kept at the start. The accelerometers' output (below) removed that zeta bias anyway. What the hold's lag
    # left on an edge logged right at its start (the edge's time pinned at its earliest) is undone by letting
    # the fitted edge start up to half a step before that sample (``EDGE_LEAD``).
    tu = tg
    # Input: linear interpolation of the logged samples, except on the fast edges, which are ramps at
    # the rate limit starting at a fitted time inside their sample interval. In open loop an edge whose
    # motion the samples resolve (logged values inside it: a fast log, or an actuator slower than its rate
    # limit) is the interpolated samples themselves (in closed loop such an edge is the input's step plus
    # the feedback's motion after it, and keeps its fitted ramp and step, below).
    ts, vs = de_samples
    t_first = min(e.t0 for e in edges)
    if not closed_loop:
        edges = [e for e in edges if int(np.sum((ts > e.t0 + 1e-9) & (ts < e.t1 - 1e-9))) == 0]
    vs_lin = vs.copy()
    for e in edges:  # remove the edge's jump from the interpolated series
        k = int(np.searchsorted(ts, e.t1 - 1e-9))
        vs_lin[k:] -= e.v1 - e.v0
    if closed_loop and len(ts) >= 4:
        # an autopilot's ruddervator moves smoothly between its samples: a monotone cubic through them
        # follows it (linear interpolation cuts the corners of its few-hertz motion)
        from scipy.interpolate import PchipInterpolator

        base = PchipInterpolator(ts, vs_lin, extrapolate=False)(np.clip(tu, ts[0], ts[-1])) - de0
    else:
        base = np.interp(tu, ts, vs_lin) - de0
    ne = len(edges)
    steps = np.array([e.v1 - e.v0 for e in edges])
    t0s = np.array([e.t0 for e in edges])
    hi_t = np.array([max(e.t1 - abs(e.v1 - e.v0) / rate, e.t0 + 1e-4) for e in edges])
    n_fixed = len(SP_PARAMS)

    t1s = np.array([e.t1 for e in edges])
    n_amp = ne if closed_loop else 0
    if closed_loop:  # (the lead is the caller's here, or 0: known before the input's sides are)
        hi_t = np.maximum(np.minimum(hi_t, t1s - 3 * np.abs(steps) / rate), t0s - (edge_lead or 0.0) * dt + 1e-4)

    def edge_term(k, tau, A=None):
        """Edge k's part of the input from its fitted time ``tau`` (and, in closed loop, its own step ``A``): its
        values on the grid from index i0 on, and the level it holds after them (the same at every later point),
        as (i0, values, level); only the few points of the ramp (and the line to the next sample) are computed."""
        s = steps[k]
        if A is None:
            t_end, level = tau + abs(s) / rate, s
        else:
            tp = tau + abs(A) / rate
            t_end, level = (t1s[k], s) if tp < t1s[k] else (tp, np.sign(A) * abs(A))
        i0 = max(int(np.searchsorted(tu, tau)) - 1, 0)  # a step either side: the ramp's formula gives 0 before i0
        i1 = min(max(int(np.searchsorted(tu, t_end)) + 2, i0), len(tu))  # and its level from i1 on
        tt = tu[i0:i1]
        if A is None:
            return i0, np.sign(s) * np.clip(rate * (tt - tau), 0.0, abs(s)), level
        d = np.sign(A) * np.clip(rate * (tt - tau), 0.0, abs(A))
        if tp < t1s[k]:  # from the ramp's plateau straight to the next logged sample
            m = (tt >= tp) & (tt < t1s[k])
            d[m] = A + (s - A) * (tt[m] - tp) / (t1s[k] - tp)
            d[tt >= t1s[k]] = s
        return i0, d, level

    def add_edge(arr, k, tau, A=None, sign=1.0):  # edge k (edge_term) added into the grid series arr, times sign
        i0, d, level = edge_term(k, tau, A)
        arr[i0:i0 + len(d)] += sign * d
        arr[i0 + len(d):] += sign * level

    def u_of(taus, amps=None):
        u = base.copy()
        for k, tau in enumerate(taus):
            add_edge(u, k, tau, None if amps is None else amps[k])
        return u

    # Which of the optional parameters the data can determine: the speed coupling needs the airspeed,
    # the second side's effectiveness an input that goes both ways (its amplitudes: the input with every edge
    # inside its sample interval; where in it does not change the levels reached).
    u_mid = u_of(0.5 * (t0s + hi_t))
    u_pk = float(np.max(np.abs(u_mid))) if len(u_mid) else 0.0
    two_sided = u_pk > 0 and min(float(np.max(u_mid)), float(-np.min(u_mid))) >= TWO_SIDED_MIN * u_pk
    if edge_lead is None:
        # open loop on a two-sided input only. A one-sided input (a step) has no opposite edge to pin the timing:
        # on ArduPilot's SITL plane (whose servo reaches the physics after RCOU logs it) the lead moved a step's
        # fit 14.1 -> 19.1 rad/s (its doublets' fits did not move); the edge keeps its bound at the sample
        edge_lead = EDGE_LEAD if two_sided and not closed_loop else 0.0
    lo_t = t0s - edge_lead * dt
    uv = None
    V0 = math.nan
    if airspeed is not None:
        tv, vv = airspeed
        mv = (tv >= a) & (tv <= b) & np.isfinite(vv)
        if mv.sum() >= 10:
            pre = mv & (tv < t_first)
            V0 = float(np.mean(vv[pre])) if pre.any() else float(np.mean(vv[mv]))
            uv = np.interp(tu, tv[mv], vv[mv]) / V0 - 1.0
    free = np.ones(n_fixed + ne + n_amp, bool)
    if uv is None:
        free[[10, 11]] = False
    else:
        free[10] = False  # Z_u from the trim's lift balance (below), not fitted
    if not two_sided:
        free[12] = False
    # The accelerometers: the normal specific force in wind axes a_n = a_z cos(alpha0) - a_x sin(alpha0) is
    # V (alpha' - q) - g cos(gamma), so its change is V0 (Z_a alpha + (A_aq - 1) q + Z_d u + Z_u u/V) in level
    # flight: the lift the short period's alpha row stands for, measured at 50 Hz and more (a vane at 10 Hz,
    # or alpha from the filter, only sees it through alpha itself). A third output with its own offset.
    # Only from an input that goes both ways and returns (a doublet): a sustained step moves the aircraft to a
    # new trim, and on a low-static-margin aircraft far (1 deg of ruddervator: 3.4 deg of alpha and the
    # phugoid under way within the window), where a_n carries more than the linear model's lift (measured:
    # wn -24 % with it, -10 % without, on the calibrated ARES-C); the step's fit keeps q and alpha. Nor in
    # closed loop: the feedback moves the elevator between its logged samples, and a_n, which follows the
    # elevator at once (Z_d), carries the reconstruction's error (a pitch hold: wn -7.6 % with it).
    an = None
    if USE_ACCEL and accel is not None and uv is not None and two_sided and not closed_loop:
        tc, acx, acz = accel
        mc = (tc >= a) & (tc <= b) & np.isfinite(acx) & np.isfinite(acz)
        if mc.sum() >= 20:
            al0 = float(np.median(ya[ta < t_first])) if use_a and np.any(ta < t_first) else 0.0
            tn = tc[mc]
            an = acz[mc] * math.cos(al0) - acx[mc] * math.sin(al0)
            sig_n = max(sigma_acc, 1e-4)
    if an is None:
        free[13] = False
    if not (DRIFT and uv is not None and an is not None):
        free[[14, 15]] = False

    from scipy.signal import lfilter

    eye = np.eye(4)
    drive = np.zeros((len(tg), 3))  # columns: the ruddervator input, u/V, a unit impulse (free response)
    drive[0, 2] = 1.0
    tau = (tu - a) / max(b - a, 1e-9)
    if uv is not None:
        drive[:, 1] = uv
    full0 = np.zeros(n_fixed + ne + n_amp)
    full0[9], full0[12] = 1.0, 1.0
    if uv is not None:
        # Lift = weight in the trim and the lift coefficient held at constant alpha: a speed change
        # u changes the lift by 2 u / V, so Z_u = -2 g / V (per unit u/V); known, not fitted.
        full0[10] = -2 * g / V0

    def full(x):
        pp = full0.copy()
        pp[free] = x
        return pp

    def inputs(pp):  # the drive's input columns at pp; returns the ruddervator input before k_neg
        u = u_of(pp[n_fixed:n_fixed + ne], pp[n_fixed + ne:] if n_amp else None)
        drive[:, 0] = np.where(u >= 0.0, u, pp[12] * u)
        if uv is not None:  # the measured u/V plus its fitted slow error (the filter's airspeed drifts)
            drive[:, 1] = uv + tau * (pp[14] + pp[15] * tau)
        return u

    def system(pp, B=None):  # exp of the augmented matrix over a step: Ad and Bd (B: the input matrix, else pp's)
        M = np.zeros((4, 4))
        M[:2, :2] = _sp_matrix(pp)
        M[:2, 2:] = [[pp[3], pp[10]], [pp[4], pp[11]]] if B is None else B
        E = _expm3(M * dt, eye)
        return E[:2, :2], E[:2, 2:4]

    def respond(pp):
        """The states on the grid from the drive as it is: X, and what the Jacobian reuses (W, den, Ad, adj, Bx, Cx)."""
        Ad, Bd = system(pp)
        # x_{k+1} = Ad x_k + Bd u_k: each output is C (zI - A)^-1 B u = (b1 z^-1 + b2 z^-2) / den(z^-1) u;
        # one IIR pass 1/den over the inputs and the impulse, then the two-tap numerators per state.
        den = np.array([1.0, -np.trace(Ad), np.linalg.det(Ad)])
        W = lfilter([1.0], den, drive, axis=0)
        W1 = np.zeros_like(W)
        W2 = np.zeros_like(W)
        W1[1:], W2[2:] = W[:-1], W[:-2]
        adj = np.array([[Ad[1, 1], -Ad[0, 1]], [-Ad[1, 0], Ad[0, 0]]])
        # Free response from the fitted initial state x0 = (pp[7], pp[8]) (the window need not start at
        # rest): x_k = Ad^k x0, an impulse through Ad x0 plus x0 itself at k = 0.
        b0 = Ad @ np.array([pp[7], pp[8]])
        Bx = np.column_stack([Bd, b0])  # 2 x 3: one column per drive column
        Cx = -(adj @ Bx)
        X = W1 @ Bx.T + W2 @ Cx.T
        X[0] += [pp[7], pp[8]]
        return X, (W, den, Ad, adj, Bx, Cx)

    def simulate(pp):
        inputs(pp)
        return respond(pp)[0]

    def outputs(pp, X):  # the weighted residuals of the states X (and the drive as it is)
        r = (np.interp(tq, tg, X[:, 1]) + pp[5] - yq) / sigma_q
        if use_a:
            r = np.concatenate([r, (np.interp(ta, tg, X[:, 0]) + pp[6] - ya) / sigma_a])
        if an is not None:
            r = np.concatenate([r, (np.interp(tn, tg, normal_accel(pp, X)) + pp[13] - an) / sig_n])
        return r

    last = {}  # the latest residual evaluation, which the Jacobian at the same point reuses

    def resid(x):
        pp = full(x)
        u = inputs(pp)
        X, lin = respond(pp)
        r = outputs(pp, X)
        last.update(x=x.copy(), pp=pp, u=u, lin=lin, r=r)
        return r

    def normal_accel(pp, X):
        # at the grid points: the held inputs either side averaged (they are the step midpoints' values)
        ue = drive[:, 0].copy()
        ue[1:] = 0.5 * (ue[1:] + drive[:-1, 0])
        return V0 * (pp[0] * X[:, 0] + (pp[9] - 1.0) * X[:, 1] + pp[3] * ue + pp[10] * drive[:, 1])

    def interp_at(t):  # np.interp onto t of every column at once: the grid's indices and weights
        i = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, len(tg) - 2)
        return i, ((t - tg[i]) / (tg[i + 1] - tg[i]))[:, None]

    at = [interp_at(tq)] + ([interp_at(ta)] if use_a else []) + ([interp_at(tn)] if an is not None else [])
    sigmas = [sigma_q] + ([sigma_a] if use_a else []) + ([sig_n] if an is not None else [])
    col = np.cumsum(free) - 1  # a free parameter's column in the Jacobian

    def jac(x):
        """d resid / dx for least_squares in place of its '2-point' differences (a residual evaluation per
        parameter: ~93 % of the fit's evaluations), through the model's structure. Exact where the parameters
        enter linearly: the output offsets, the initial state, and M_de, Z_de, M_u through the input matrix (the
        filtered drive reused); k_neg and the airspeed drift through the drive alone, the model being linear in
        its inputs. The edges (and in closed loop their own steps) as scipy's forward difference finds them (its
        step sqrt(eps) max(1, |x|), turned where a bound is in the way: the ramps have corners), as the drive's
        change; these columns go through one filter pass together. Only the system matrix's entries (Z_alpha,
        M_alpha, M_q, A_alpha_q) are simulated again (with the drive kept), at scipy's steps: their columns are
        scipy's own, bit for bit. Exact sensitivities there (the filter's rounding noise through a 1e-8 step
        leaves scipy's ~1e-4 off) moved closed-loop fits on ArduPilot's SITL plane, whose multi-start lands on
        other minima after changes at the rounding level, to another minimum (tests/test_identify_logs.py's
        test_sitl_identify failed). tests/test_identify_jacobian.py: against central differences."""
        if "x" not in last or not np.array_equal(last["x"], x):
            resid(x)
        pp, u, r0 = last["pp"], last["u"], last["r"]
        h = math.sqrt(np.finfo(float).eps) * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))
        lower, upper = x - lo, hi - x
        fits = np.abs(h) <= np.maximum(lower, upper)
        h[((x + h < lo) | (x + h > hi)) & fits] *= -1
        h = np.where(fits, h, np.where(upper >= lower, upper, -lower))
        xh = x + h
        dx = xh - x
        J = np.zeros((len(r0), len(x)))
        for i in (0, 1, 2, 9):  # the system matrix: simulated again (the drive is that of x)
            if free[i]:
                xx = x.copy()
                xx[col[i]] = xh[col[i]]
                p1 = full(xx)
                J[:, col[i]] = (outputs(p1, respond(p1)[0]) - r0) / dx[col[i]]
        # The rest through the states' linear response. Per column: a series S through 1/den, the two-tap
        # numerators' coefficients per state (b on z^-1, c on z^-2, as in respond), and what enters a_n directly
        # (its held-input term e0 before the averaging, its u/V term e1).
        W, den, Ad, adj, Bx, Cx = last["lin"]
        n = len(tu)
        cols, S, bc, cc, e0, e1 = [], [], [], [], [], []
        G = system(pp, np.eye(2))[1]  # Bd per unit entry of the input matrix
        for i, ch, g in ((3, 0, G[:, 0]), (4, 0, G[:, 1]), (11, 1, G[:, 1])):
            if free[i]:
                cols.append(i), S.append(W[:, ch]), bc.append(g), cc.append(-(adj @ g))
                e0.append(drive[:, 0] if i == 3 else None), e1.append(None)
        for i in (7, 8):  # the initial state: the impulse's response through Ad x0, and x0 itself at k = 0
            if free[i]:
                cols.append(i), S.append(W[:, 2]), bc.append(Ad[:, i - 7]), cc.append(-(adj @ Ad[:, i - 7]))
                e0.append(None), e1.append(None)
        D = []  # the drive's change per unit of each input parameter, and its column (0: ruddervator, 1: u/V)
        for k in range(ne):  # the edges (and their own steps in closed loop): scipy's forward step, in the input
            for i in [n_fixed + k] + ([n_fixed + ne + k] if n_amp else []):
                if not free[i]:
                    continue
                A0 = pp[n_fixed + ne + k] if n_amp else None
                tau1 = xh[col[i]] if i < n_fixed + ne else pp[n_fixed + k]
                A1 = None if A0 is None else (xh[col[i]] if i >= n_fixed + ne else A0)
                du = np.zeros(n)
                add_edge(du, k, pp[n_fixed + k], A0, -1.0)
                add_edge(du, k, tau1, A1)
                v = u + du
                cols.append(i), D.append((0, (np.where(v >= 0.0, v, pp[12] * v) - drive[:, 0]) / dx[col[i]]))
        if free[12]:
            cols.append(12), D.append((0, np.where(u >= 0.0, 0.0, u)))
        for i, v in ((14, tau), (15, tau * tau)):
            if free[i]:
                cols.append(i), D.append((1, v))
        if D:
            Sd = lfilter([1.0], den, np.column_stack([v for _, v in D]), axis=0)
            for j, (ch, v) in enumerate(D):
                S.append(Sd[:, j]), bc.append(Bx[:, ch]), cc.append(Cx[:, ch])
                e0.append(pp[3] * v if ch == 0 else None), e1.append(pp[10] * v if ch == 1 else None)
        if cols:
            S = np.column_stack(S)
            bc, cc = np.array(bc).T, np.array(cc).T
            dX = np.zeros((2, n, len(cols)))
            for st in range(2):
                dX[st, 1:] += S[:-1] * bc[st]
                dX[st, 2:] += S[:-2] * cc[st]
            for i in (7, 8):
                if free[i]:
                    dX[i - 7, 0, cols.index(i)] += 1.0
            parts = [dX[1]] + ([dX[0]] if use_a else [])
            if an is not None:
                E0, E1 = np.zeros((n, len(cols))), np.zeros((n, len(cols)))
                for j in range(len(cols)):
                    if e0[j] is not None:
                        E0[:, j] = e0[j]
                    if e1[j] is not None:
                        E1[:, j] = e1[j]
                E0[1:] = 0.5 * (E0[1:] + E0[:-1])
                parts.append(V0 * (pp[0] * dX[0] + (pp[9] - 1.0) * dX[1] + E0 + E1))
            J[:, col[cols]] = np.concatenate([yi[ix] + w * (yi[ix + 1] - yi[ix])
                                              for yi, (ix, w) in zip(parts, at)], axis=0) / np.repeat(
                sigmas, [len(ix) for ix, _ in at])[:, None]
        # the output offsets
        r0_at = np.cumsum([0] + [len(ix) for ix, _ in at])
        for blk, i in enumerate([5] + ([6] if use_a else []) + ([13] if an is not None else [])):
            if free[i]:
                J[r0_at[blk]:r0_at[blk + 1], col[i]] = 1.0 / sigmas[blk]
        return J

    q0 = float(np.median(yq[tq < t_first])) if np.any(tq < t_first) else 0.0
    a0 = float(np.median(ya[ta < t_first])) if use_a and np.any(ta < t_first) else 0.0
    n0 = (float(np.median(an[tn < t_first])) if np.any(tn < t_first) else float(np.median(an))) if an is not None \
        else 0.0
    # Multi-start in two stages: a few iterations from every starting point, then the best screened fit
    # runs to convergence, and any other only while its screened cost is below the converged best's.
    a_lo = np.where(steps > 0, 0.3 * steps, 3.0 * steps)[:n_amp]  # the edge's own step, same sign as the
    a_hi = np.where(steps > 0, 3.0 * steps, 0.3 * steps)[:n_amp]  # logged change, 0.3-3 times it
    lo = np.concatenate([[-200, -5000, -200, -200, -5000, -1, -1, -0.5, -2, 0.3, -20, -500, 0.2, -50, -0.05, -0.05],
                         lo_t, a_lo])[free]
    hi = np.concatenate([[50, 500, 50, 200, 5000, 1, 1, 0.5, 2, 1.5, 20, 500, 5.0, 50, 0.05, 0.05],
                         hi_t + 1e-9, a_hi])[free]
    trials = []
    for wn0 in (3.0, 8.0, 20.0):
        for z0 in (0.3, 0.8):
            Za0 = -2.0
            Mq0 = -2 * z0 * wn0 - Za0
            Ma0 = -(wn0 ** 2) + Za0 * Mq0
            p0 = np.concatenate([[Za0, Ma0, Mq0, 0.0, -wn0 ** 2], [q0, a0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, n0, 0.0, 0.0],
                                 0.5 * (lo_t + hi_t), steps[:n_amp]])[free]
            p0 = np.clip(p0, lo + 1e-9, hi - 1e-9)
            try:
                trials.append(least_squares(resid, p0, jac=jac, bounds=(lo, hi), x_scale="jac",
                                           max_nfev=SCREEN_NFEV))
            except (ValueError, np.linalg.LinAlgError):
                continue
    best = None
    if trials:
        for r0 in sorted(trials, key=lambda r: r.cost):
            if best is not None and r0.cost >= best.cost:
                break  # already worse than the converged best (costs only go down)
            try:
                r = r0 if r0.status != 0 else least_squares(resid, np.clip(r0.x, lo + 1e-12, hi - 1e-12), jac=jac,
                                                            bounds=(lo, hi), x_scale="jac", max_nfev=300)
            except (ValueError, np.linalg.LinAlgError):
                continue
            if best is None or r.cost < best.cost:
                best = r
    if best is None:
        return None
    p = full(best.x)
    lam = _sp_eig(p)
    eig = (lam, lam.conjugate())
    notes = []
    if abs(lam.imag) < 1e-9:
        A = _sp_matrix(p)
        det = float(np.linalg.det(A))
        wn, zeta = math.sqrt(abs(det)), math.nan
        eig = tuple(sorted((complex(v.real, 0.0) for v in np.linalg.eigvals(A)), key=lambda v: -v.real))  # both roots
        kind = "overdamped" if det > 0 and np.trace(A) < 0 else "unstable: " + (
            "one positive, a divergence" if det < 0 else "both positive")
        notes.append(f"fitted roots are real ({kind}): no oscillatory short period")
    else:
        wn, zeta = _wz(lam)
    if uv is None:
        notes.append("no airspeed: the speed coupling (Z_u, M_u) is left out of the fit")
    blocks = None
    if an is not None:  # q, alpha and a_n each with its own scatter and correlation (_cov_sigma)
        nb = [len(tq), len(ta) if use_a else 0, len(tn)]
        cuts = np.cumsum([0, *nb])
        blocks = [slice(int(cuts[i]), int(cuts[i + 1])) for i in range(3) if nb[i]]
    # through the trace and determinant (``_sp_wz``): the same as through the eigenvalue for complex roots, and
    # defined for real ones (the equivalent damping ratio, fit["zeta_equivalent"])
    ws, zs, ms = _cov_sigma(best, lambda xx: (*_sp_wz(full(xx)), full(xx)[4]), best.x, blocks)
    z_eq = _sp_wz(p)[1]
    X = simulate(p)
    rms = float(np.sqrt(np.mean((np.interp(tq, tg, X[:, 1]) + p[5] - yq) ** 2)))
    method = "output-error fit, 2-state short-period model (alpha, q"
    method += "; u/V from the airspeed as an input" if uv is not None else ""
    method += "; the accelerometers' normal specific force as a third output" if an is not None else ""
    method += "; own ruddervator effectiveness each side of trim)" if two_sided else ")"
    params = {k: float(v) for k, v, f in zip(SP_PARAMS, p, free) if f}
    # M_de is the pitch effectiveness over the positive side of the input (both sides when k_neg is not
    # fitted): the range of deflections it was measured over goes with it.
    u_side = (0.0, float(np.max(u_mid))) if two_sided or np.max(u_mid) >= -np.min(u_mid) \
        else (float(np.min(u_mid)), 0.0)
    rn = rms / sigma_q if sigma_q > 0 else math.nan
    rn_n = (float(np.sqrt(np.mean((np.interp(tn, tg, normal_accel(p, X)) + p[13] - an) ** 2))) / sig_n
            if an is not None else math.nan)
    if an is not None and (rn > ACCEL_MAX_RESIDUAL or rn_n > ACCEL_MAX_RESIDUAL):
        # The accelerometers do not fit the model (an IMU away from the cg, vibration, filtering; ArduPilot's
        # SITL plane left up to 3.7 x the gyro noise with them, cause not investigated): without them, if that
        # explains the pitch rate better, and always when a_n itself is not explained.
        r0 = fit_short_period(t_q, q, t_a, alpha, edges_given, de_samples, de0, rate, window, dt=dt, sigma_q=sigma_q,
                              sigma_a=sigma_a, airspeed=airspeed, g=g, closed_loop=closed_loop, edge_lead=edge_lead)
        if r0 is not None and (rn_n > ACCEL_MAX_RESIDUAL or r0.rms < 0.9 * rms):
            why = (f"accelerometers left out: with them the fit left {rn:.1f} x the gyro noise in the pitch rate and "
                   f"{rn_n:.1f} x the accelerometers' in a_n (they do not fit the short-period model)")
            r0.note = "; ".join(x for x in (r0.note, why) if x)
            return r0
    return Identified("short_period", wn, zeta, ws, zs, a, b, method, rms, "; ".join(notes), eig,
                      {"t": tq, "measured": yq, "fitted": np.interp(tq, tg, X[:, 1]) + p[5], "signal": "q",
                       "parameters": params, "M_de_sigma": ms, "M_de_range": u_side, "de0": de0, "two_sided": two_sided,
                       "V0": V0, "residual_to_noise": rms / sigma_q if sigma_q > 0 else math.nan,
                       "accelerometers": an is not None, "accel_residual_to_noise": rn_n,
                       "zeta_equivalent": z_eq, "zeta_equivalent_sigma": zs})


def fit_phugoid(series: list[tuple[str, np.ndarray, np.ndarray, float]], window: tuple[float, float]
                ) -> Identified | None:
    """Joint damped-sinusoid fit (module docstring). ``series``: (name, t, y, sigma) tuples."""
    a, b = window
    data = []
    for name, t, y, s in series:
        m = (t >= a) & (t <= b) & np.isfinite(y)
        if m.sum() >= 20:
            data.append((name, t[m] - a, y[m], max(s, 1e-9)))
    if not data or b - a < 5.0:
        return None
    # Starting frequency: the peak of the first series' spectrum (detrended), zero-padded.
    _, t0, y0, _ = data[0]
    dt0 = float(np.median(np.diff(t0)))
    yy = np.interp(np.arange(0, t0[-1], dt0), t0, y0)
    yy = yy - np.polyval(np.polyfit(np.arange(len(yy)), yy, 1), np.arange(len(yy)))
    nf = 8 * len(yy)
    F = np.abs(np.fft.rfft(yy * np.hanning(len(yy)), nf))
    fr = np.fft.rfftfreq(nf, dt0) * 2 * math.pi
    band = (fr > 2 * math.pi / (b - a)) & (fr < 3.0)
    if not band.any():
        return None
    wd0 = float(fr[band][np.argmax(F[band])])

    def basis(tt, sig, wd):
        e = np.exp(-sig * tt)
        return np.column_stack([np.ones_like(tt), tt, e * np.cos(wd * tt), e * np.sin(wd * tt)])

    def resid(p, keep=None):
        sig, wd = p
        out = []
        for _, tt, y, s in data:
            B = basis(tt, sig, wd)
            c, *_ = np.linalg.lstsq(B, y, rcond=None)
            out.append((B @ c - y) / s)
        return np.concatenate(out)

    best = None
    for s0 in (0.01, 0.05, 0.2):
        try:
            r = least_squares(resid, [s0, wd0], bounds=([-1.0, 0.3 * wd0], [5.0, 3.0 * wd0]), x_scale="jac")
        except (ValueError, np.linalg.LinAlgError):
            continue
        if best is None or r.cost < best.cost:
            best = r
    if best is None:
        return None
    sig, wd = best.x
    note = ""
    if (b - a) < 1.5 * 2 * math.pi / wd:
        return None
    wn = math.hypot(sig, wd)
    ws, zs = _cov_sigma(best, lambda pp: (math.hypot(pp[0], pp[1]), pp[0] / math.hypot(pp[0], pp[1])), best.x)
    _, tt, y, s = data[0]
    B = basis(tt, sig, wd)
    c, *_ = np.linalg.lstsq(B, y, rcond=None)
    rms = float(np.sqrt(np.mean((B @ c - y) ** 2)))
    lam = complex(-sig, wd)
    return Identified("phugoid", wn, sig / wn, ws, zs, a, b,
                      "damped-sinusoid fit to the free response of " + " and ".join(d[0] for d in data), rms, note,
                      (lam, lam.conjugate()), {"t": tt + a, "measured": y, "fitted": B @ c, "signal": data[0][0]})


__all__ = ["Identified", "fit_short_period", "fit_phugoid"]

"""A compact Dormand-Prince 5(4) integrator on Python floats, for small systems (the 6-state model).

It is scipy's ``solve_ivp(method="RK45")`` step for step: the same Butcher tableau, error estimate
(RMS norm of the embedded error over ``atol + rtol * max(|y|, |y_new|)``), step-size control
(safety 0.9, factors 0.2..10, no growth right after a rejection, the first step and ``max_step``
as given) and the same quartic dense output for ``t_eval``. Only the bookkeeping differs: the
stages are written out on lists of floats instead of small numpy arrays, whose per-call overhead
dominates a 6-state step; the dense output is evaluated once, vectorized, at the end. Results agree
with scipy's to rounding (~1e-15 relative per step); a step whose error norm sits within rounding of
1 can be accepted by one and rejected by the other, which moves the trajectory by less than the
tolerance (tests/test_integrator.py checks both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

# Scipy's own RK45 coefficients (``scipy.integrate.RK45.C, A, B, E, P``) as exact float literals (repr
# round-trips): importing scipy.integrate costs a command ~0.5 s of CPU (it loads scipy.optimize), and
# tests/test_integrator.py checks these against scipy's, bit for bit, so the two cannot drift apart.
_C = [0.0, 0.2, 0.3, 0.8, 0.8888888888888888, 1.0]
_A = [[], [0.2], [0.075, 0.225], [0.9777777777777777, -3.7333333333333334, 3.5555555555555554],
      [2.9525986892242035, -11.595793324188385, 9.822892851699436, -0.2908093278463649],
      [2.8462752525252526, -10.757575757575758, 8.906422717743473, 0.2784090909090909, -0.2735313036020583]]
_B = [0.09114583333333333, 0.0, 0.44923629829290207, 0.6510416666666666, -0.322376179245283, 0.13095238095238096]
_E = [-0.0012326388888888888, 0.0, 0.0042527702905061394, -0.03697916666666667, 0.05086379716981132,
      -0.0419047619047619, 0.025]
_P = np.array([  # (7, 4): dense output
    [1.0, -2.8535800653862835, 3.0717434641059005, -1.1270175653862835], [0.0, 0.0, 0.0, 0.0],
    [0.0, 4.023133379230305, -6.249321565289, 2.675424484351598],
    [0.0, -3.7324019615885042, 10.068970589843675, -5.685526961588504],
    [0.0, 2.5548038301849423, -6.399112377351017, 3.5219323679207912],
    [0.0, -1.3744241142186024, 3.272657752246729, -1.7672812570757455],
    [0.0, 1.3824689317781436, -3.764937863556287, 2.382468931778144]])
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
_EXP = -1.0 / 5.0  # -1 / (error estimator order + 1)


@dataclass
class DopriResult:
    """Like scipy's ``OdeResult``: ``t`` (n_t,), ``y`` (n, n_t), counts, ``status`` (0 ok, -1 failed)."""

    t: np.ndarray
    y: np.ndarray
    nfev: int
    naccept: int
    nreject: int
    status: int
    message: str
    success: bool


def dopri45(fun: Callable[[float, list[float]], Sequence[float]], t_span: tuple[float, float],
            y0: Sequence[float], *, rtol: float, atol: Sequence[float] | float, max_step: float = math.inf,
            first_step: float | None = None, t_eval: np.ndarray | None = None) -> DopriResult:
    """Integrate ``y' = fun(t, y)`` forward over ``t_span``; ``fun`` takes and returns float sequences.

    ``first_step`` is required in spirit (scipy's automatic first-step selection is not reproduced;
    without it the first step is 1% of the span, capped by ``max_step``). Without ``t_eval`` the
    accepted step points are returned.
    """
    t0, t1 = float(t_span[0]), float(t_span[1])
    if not t1 > t0:
        raise ValueError("dopri45 integrates forward only (t_span[1] > t_span[0])")
    y = [float(v) for v in y0]
    n = len(y)
    atol_l = [float(a) for a in np.broadcast_to(np.asarray(atol, dtype=float), (n,))]
    if max_step <= 0:
        raise ValueError("max_step must be positive")
    h_abs = first_step if first_step is not None else min(0.01 * (t1 - t0), max_step)
    if not 0 < h_abs <= t1 - t0:
        raise ValueError("first_step must be in (0, t_span[1] - t_span[0]]")
    a2, a3, a4, a5, a6 = _A[1], _A[2], _A[3], _A[4], _A[5]
    c2, c3, c4, c5 = _C[1], _C[2], _C[3], _C[4]
    b1, _, b3, b4, b5, b6 = _B
    e1, _, e3, e4, e5, e6, e7 = _E
    inv_n = 1.0 / n
    rng = range(n)

    t = t0
    f = list(fun(t, y))
    nfev, naccept, nreject = 1, 0, 0
    # Per accepted step: (t_old, h, y_old, K rows) for the dense output.
    steps_t: list[float] = [t0]
    steps_h: list[float] = []
    steps_y: list[list[float]] = []
    steps_k: list[list[list[float]]] = []
    status, message = 0, "The solver successfully reached the end of the integration interval."
    while t < t1:
        min_step = 10.0 * abs(math.nextafter(t, math.inf) - t)
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        rejected = False
        while True:
            if h_abs < min_step:
                status, message = -1, "Required step size is less than spacing between numbers."
                break
            t_new = t + h_abs
            if t_new > t1:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            k1 = f
            k2 = fun(t + c2 * h, [y[i] + h * (a2[0] * k1[i]) for i in rng])
            k3 = fun(t + c3 * h, [y[i] + h * (a3[0] * k1[i] + a3[1] * k2[i]) for i in rng])
            k4 = fun(t + c4 * h, [y[i] + h * (a4[0] * k1[i] + a4[1] * k2[i] + a4[2] * k3[i]) for i in rng])
            k5 = fun(t + c5 * h, [y[i] + h * (a5[0] * k1[i] + a5[1] * k2[i] + a5[2] * k3[i] + a5[3] * k4[i])
                                  for i in rng])
            k6 = fun(t + h, [y[i] + h * (a6[0] * k1[i] + a6[1] * k2[i] + a6[2] * k3[i] + a6[3] * k4[i]
                                         + a6[4] * k5[i]) for i in rng])
            y_new = [y[i] + h * (b1 * k1[i] + b3 * k3[i] + b4 * k4[i] + b5 * k5[i] + b6 * k6[i]) for i in rng]
            k7 = fun(t + h, y_new)
            nfev += 6
            s = 0.0
            for i in rng:
                err = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i])
                yi, yn = y[i], y_new[i]
                sc = atol_l[i] + max(abs(yi), abs(yn)) * rtol
                r = err / sc
                s += r * r
            error_norm = math.sqrt(s * inv_n)
            if error_norm < 1.0:
                factor = MAX_FACTOR if error_norm == 0.0 else min(MAX_FACTOR, SAFETY * error_norm ** _EXP)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            h_abs *= max(MIN_FACTOR, SAFETY * error_norm ** _EXP)  # NaN norm: max() gives MIN_FACTOR
            rejected = True
            nreject += 1
        if status:
            break
        steps_h.append(h)
        steps_y.append(y)
        steps_k.append([k1, k2, k3, k4, k5, k6, list(k7)])
        t, y, f = t_new, y_new, list(k7)
        steps_t.append(t)
        naccept += 1

    t_end = np.array(steps_t)
    if t_eval is None:
        Y = np.array(steps_y + [y]).T
        return DopriResult(t_end, Y, nfev, naccept, nreject, status, message, status == 0)
    te = np.asarray(t_eval, dtype=float)
    if status:
        te = te[te <= t]  # what was reached
    if not steps_h:
        return DopriResult(te, np.tile(np.array(y)[:, None], len(te)), nfev, naccept, nreject, status, message,
                           status == 0)
    # Step of each output time: t_old < te <= t_new (the first step also takes te = t0), as solve_ivp.
    idx = np.clip(np.searchsorted(t_end[1:], te, side="left"), 0, len(steps_h) - 1)
    K = np.array(steps_k)  # (n_steps, 7, n)
    Q = np.einsum("skn,kp->snp", K, _P)  # (n_steps, n, 4)
    H = np.array(steps_h)[idx]
    x = (te - t_end[idx]) / H
    p = np.cumprod(np.repeat(x[:, None], 4, axis=1), axis=1)  # x, x^2, x^3, x^4
    Y = np.array(steps_y)[idx] + H[:, None] * np.einsum("snp,sp->sn", Q[idx], p)
    return DopriResult(te, Y.T, nfev, naccept, nreject, status, message, status == 0)

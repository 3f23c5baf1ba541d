"""The short-period fit's Jacobian (identify.fit_short_period's ``jac``: exact columns where the parameters enter
linearly, the drive's change filtered for the input parameters, scipy's forward differences for the system
matrix) against central differences of the fit's own residual, on a synthetic doublet: open loop with the
airspeed and accelerometers (every optional parameter free) and closed loop (each edge's own step)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize._numdiff import approx_derivative

from perchlink.analysis import identify
from perchlink.analysis.segments import Edge

RATE = 3.0  # rad/s, the actuator's rate limit
DE0 = 0.02


def _doublet():
    """A 1 deg doublet (edges inside the 10 Hz actuator log's intervals) through a short-period model."""
    dt = 0.0005
    t = np.arange(0.0, 4.0, dt)
    amp = np.radians(1.0)
    u = np.zeros_like(t)
    for t_e, jump in ((1.03, amp), (1.34, -2 * amp), (1.66, amp)):
        u += np.sign(jump) * np.clip(RATE * (t - t_e), 0.0, abs(jump))
    V = 20.0 * (1.0 + 0.01 * np.sin(1.3 * t))
    A = np.array([[-2.0, 0.93], [-70.0, -4.5]])
    B = np.array([[-0.3, -0.98], [-45.0, 0.6]])
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:] = A, B
    E = expm(M * dt)
    x = np.zeros((len(t), 2))
    for k in range(len(t) - 1):
        x[k + 1] = E[:2, :2] @ x[k] + E[:2, 2:] @ [u[k], V[k] / 20.0 - 1.0]
    rng = np.random.default_rng(3)
    ts = np.arange(0.0, 4.0, 0.1)
    vs = DE0 + np.interp(ts, t, u)
    vs[np.abs(vs - DE0) < 1e-4] = DE0
    edges = [Edge("delta_e", float(ts[k]), float(ts[k + 1]), float(vs[k]), float(vs[k + 1]))
             for k in range(len(ts) - 1) if abs(vs[k + 1] - vs[k]) > 0.5 * amp]
    iq, ia = slice(None, None, 10), slice(None, None, 40)  # gyro and accelerometers at 200 Hz, alpha at 50 Hz
    q = x[iq, 1] + 0.002 * rng.standard_normal(len(t[iq]))
    alpha = x[ia, 0] + 0.001 * rng.standard_normal(len(t[ia]))
    a_n = 20.0 * (-2.0 * x[iq, 0] - 0.07 * x[iq, 1] - 0.3 * u[iq]) + 0.05 * rng.standard_normal(len(t[iq]))
    acx = 0.1 + 0.02 * rng.standard_normal(len(t[iq]))
    return dict(t_q=t[iq], q=q, t_a=t[ia], alpha=alpha, edges=edges, de=(ts, vs), t=t, V=V,
                acc=(t[iq], acx, -9.8 + a_n))


def _problems(monkeypatch, closed_loop: bool):
    """The (residual, Jacobian, starting point, bounds) of each of the fit's starts, captured at least_squares."""
    d = _doublet()
    seen = []

    def capture(fun, x0, jac=None, bounds=None, **_):
        seen.append((fun, np.asarray(x0, float), jac, bounds))
        raise ValueError("captured")  # the fit skips this start (no fit is run)

    monkeypatch.setattr(identify, "least_squares", capture)
    r = identify.fit_short_period(d["t_q"], d["q"], d["t_a"], d["alpha"], d["edges"], d["de"], DE0, RATE, (0.5, 3.5),
                                  sigma_q=0.002, sigma_a=0.001, airspeed=(d["t"], d["V"]), closed_loop=closed_loop,
                                  accel=None if closed_loop else d["acc"], sigma_acc=0.05)
    assert r is None and len(seen) == 6
    return seen


@pytest.mark.parametrize("closed_loop", [False, True])
def test_jacobian_matches_central_differences(monkeypatch, closed_loop):
    seen = _problems(monkeypatch, closed_loop)
    n_free = len(seen[0][1])
    # open loop: every parameter but Z_u, and the three edges; closed loop: no a_n offset or drift, but the edges'
    # own steps
    assert n_free == (15 + 3 if not closed_loop else 12 + 6)
    for fun, x0, jac, (lo, hi) in seen[:1]:
        # and with the last parameters (the edges, or in closed loop their own steps) 2e-9 below their upper bounds,
        # the three before just above their lower ones: a step up would cross the upper bound, and an edge's ramp
        # then ends 1e-9 before the logged sample after it, a corner of the input on the grid; scipy's rule steps
        # down, which gives the slope on the corner's left
        xb = x0.copy()
        xb[-3:], xb[-6:-3] = hi[-3:] - 2e-9, lo[-6:-3] + 2e-9
        for x, central in ((x0, True), (xb, False)):
            J = jac(x)
            Jc = np.empty_like(J)
            f0 = fun(x)
            for i in range(len(x)):
                xp, xm = x.copy(), x.copy()
                if central or i < len(x) - 6:
                    h = 1e-5 * max(1.0, abs(x[i]))
                    xp[i] += h
                    xm[i] -= h
                    Jc[:, i] = (fun(xp) - fun(xm)) / (2 * h)
                else:  # one-sided, away from the bound
                    h = 1e-7 * max(1.0, abs(x[i]))
                    h = -h if x[i] + h > hi[i] else h
                    xp[i] += h
                    Jc[:, i] = (fun(xp) - f0) / h
            scale = np.abs(Jc).max(axis=0)
            assert np.all(scale > 0)
            err = np.abs(J - Jc).max(axis=0) / scale
            sm = np.isin(np.arange(len(x)), [0, 1, 2, 9])  # Z_alpha, M_alpha, M_q, A_alpha_q (all before are free)
            # all but the system matrix's: exact, or the input's forward difference of a piecewise-linear ramp
            assert err[~sm].max() < 1e-5, (closed_loop, central, np.argmax(np.where(sm, 0, err)), err[~sm].max())
            # the system matrix's columns are scipy's own 2-point differences (its steps, turned at the bounds),
            # whose rounding noise (the filter's coefficients' rounding through a step of ~1e-8) is up to ~6e-4 of
            # the column here
            J2 = approx_derivative(fun, x, method="2-point", bounds=(lo, hi))
            np.testing.assert_allclose(J[:, sm], J2[:, sm], rtol=1e-12, atol=0)
            assert err[sm].max() < 3e-3

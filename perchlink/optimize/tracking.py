"""Flying the optimum: open-loop re-simulation with scipy's RK45, a time-varying LQR tracker along it,
and the Monte Carlo of launch dispersions the perching literature reports (Moore, Cory & Tedrake 2014).

Everything here integrates the numpy right-hand side (:func:`perchlink.dynamics.glider_model.glider_rhs`),
independently of the collocation that produced the schedule.

TVLQR: with A(t), B(t) the Jacobians along the nominal (central differences of the numpy right-hand
side), S(t) solves -dS/dt = Q + S A + A' S - S B R^-1 B' S backwards from S(T) = Qf (the problem's
``[tracker] qf``, default Q); the feedback is u = u_nom(t) - R^-1 B' S(t) (x - x_nom(t)), saturated at
the servo's rate limit and stopped at the elevator's limits (the same saturation in the single-run and
the batch simulations).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from ..dynamics.glider_model import GliderModel
from .collocation import CollocationResult
from .problem import PerchProblem


@dataclass
class Arrival:
    """Where a run ends (at the nominal final time) against the perch."""

    x_final: np.ndarray
    position_error: float  # m, distance from the perch point
    speed_error: float  # m/s, |(xd, zd)| minus the nominal final velocity
    in_box: bool  # inside the problem's perch box (positions within its tolerance, speeds and pitch in limits)
    reached: bool  # the acceptance test: within 5 cm of the perch, both speed components within the limits

    def as_record(self) -> dict:
        return {"final_state": self.x_final.tolist(), "position_error_m": self.position_error,
                "speed_error_m_s": self.speed_error, "in_perch_box": bool(self.in_box),
                "reached_perch": bool(self.reached)}


def arrival(problem: PerchProblem, nominal: CollocationResult, xf: np.ndarray) -> Arrival:
    xf = np.asarray(xf, dtype=float)
    pos = float(np.hypot(xf[0] - problem.x_final, xf[1] - problem.z_final))
    dv = float(np.hypot(*(xf[4:6] - nominal.final_state[4:6])))
    fast = abs(xf[4]) > problem.xd_final_max + 1e-5 or abs(xf[5]) > problem.zd_final_max + 1e-5
    return Arrival(xf, pos, dv, bool(problem.in_perch_box(xf)), pos <= 0.05 and not fast)


def _saturate(model: GliderModel, x, u):
    p = model.p
    u = np.clip(u, -p.phi_rate_max, p.phi_rate_max)
    return np.where(((x[3] >= p.phi_max) & (u > 0)) | ((x[3] <= p.phi_min) & (u < 0)), 0.0, u)


def open_loop(problem: PerchProblem, nominal: CollocationResult, x0=None, *, rtol: float = 1e-9,
              atol: float = 1e-12, model: GliderModel | None = None):
    """The schedule flown open loop with RK45 from ``x0`` (default the problem's); returns (solution, Arrival).
    Integrated interval by interval (the input has a kink at every knot)."""
    model = model or GliderModel(problem.glider)
    x = np.array(problem.x0 if x0 is None else x0, dtype=float)
    ts, xs = [0.0], [x.copy()]
    for k in range(nominal.intervals):
        t0, t1 = nominal.t[k], nominal.t[k + 1]
        sol = solve_ivp(lambda t, y: model.rhs(t, y, nominal.u_at(t)), (t0, t1), x, method="RK45", rtol=rtol,
                        atol=atol)
        x = sol.y[:, -1]
        ts.append(t1)
        xs.append(x.copy())
    return (np.array(ts), np.array(xs)), arrival(problem, nominal, x)


def tvlqr_gains(jacobians, T: float, Q: np.ndarray, R: np.ndarray, Qf: np.ndarray, samples: int = 401
                ) -> tuple[np.ndarray, np.ndarray, int]:
    """Time-varying LQR along a nominal, for any system: ``jacobians(t) -> (A (n, n), B (n, m))`` along it;
    S(t) solves -dS/dt = Q + S A + A' S - S B R^-1 B' S backwards from S(T) = Qf (RK45, rtol 1e-8);
    returns (sample times (samples,), gains K(t) = R^-1 B' S (samples, m, n), Riccati evaluations)."""
    Q, R, Qf = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (Q, R, Qf))
    n = Q.shape[0]
    Rinv = np.linalg.inv(R)

    def riccati(t, s):
        S = s.reshape(n, n)
        A, B = jacobians(t)
        SB = S @ B
        return (-(Q + S @ A + A.T @ S - SB @ Rinv @ SB.T)).ravel()

    sol = solve_ivp(riccati, (T, 0.0), Qf.ravel(), method="RK45", rtol=1e-8, atol=1e-10, dense_output=True)
    ts = np.linspace(0.0, T, samples)
    K = np.empty((samples, R.shape[0], n))
    for i, t in enumerate(ts):
        S = sol.sol(t).reshape(n, n)
        _, B = jacobians(t)
        K[i] = Rinv @ (B.T @ S)
    return ts, K, int(sol.nfev)


def gain_at(ts: np.ndarray, K: np.ndarray, t: float) -> np.ndarray:
    """K(t) linear between the sample times ``ts`` (held beyond them, as ``np.interp``), for a gain array of
    any shape (samples, ...): one search for the whole matrix."""
    i = min(max(int(np.searchsorted(ts, t, side="right")) - 1, 0), len(ts) - 2)
    s = min(max((t - ts[i]) / (ts[i + 1] - ts[i]), 0.0), 1.0)
    return K[i] + s * (K[i + 1] - K[i])


class TVLQR:
    """Time-varying LQR gains along a collocation optimum (the glider; :func:`tvlqr_gains` is the
    tracker itself, shared with the ARES-C's, :mod:`perchlink.optimize.ares_tracking`)."""

    def __init__(self, problem: PerchProblem, nominal: CollocationResult, *, model: GliderModel | None = None,
                 samples: int = 401):
        self.model = model or GliderModel(problem.glider)
        self.nominal = nominal
        Qf = np.diag(problem.qf_tracker if problem.qf_tracker is not None else problem.q_tracker)
        self.t, K, self.riccati_evaluations = tvlqr_gains(
            lambda t: self.model.jacobians(nominal.x_at(t), float(nominal.u_at(t))), nominal.T,
            np.diag(problem.q_tracker), np.array([[problem.r_tracker]]), Qf, samples)
        self.K = K[:, 0, :]

    def gain(self, t) -> np.ndarray:
        """K(t): (7,) for a scalar t (linear between samples)."""
        return gain_at(self.t, self.K, t)

    def control(self, t: float, x):
        """The tracker's input at (t, x); x may be (7,) or (7, n)."""
        n = self.nominal
        K = self.gain(t)
        dx = np.asarray(x) - (n.x_at(t) if np.ndim(x) == 1 else n.x_at(t)[:, None])
        return _saturate(self.model, x, float(n.u_at(t)) - K @ dx)

    def fly(self, problem: PerchProblem, x0, *, rtol: float = 1e-9, atol: float = 1e-12):
        """One closed-loop run with RK45 (tight tolerance) to the nominal final time; (t, x), Arrival."""
        sol = solve_ivp(lambda t, y: self.model.rhs(t, y, self.control(t, y)), (0.0, self.nominal.T),
                        np.asarray(x0, dtype=float), method="RK45", rtol=rtol, atol=atol)
        return (sol.t, sol.y.T), arrival(problem, self.nominal, sol.y[:, -1])

    def fly_batch(self, x0s: np.ndarray, steps: int = 800) -> np.ndarray:
        """Closed-loop runs from each column of ``x0s`` (7, n), fixed-step RK4 over the nominal time; the
        final states (7, n)."""
        x = np.array(x0s, dtype=float)
        dt = self.nominal.T / steps

        def f(t, y):
            return self.model.rhs(t, y, self.control(t, y))

        t = 0.0
        for _ in range(steps):
            k1 = f(t, x)
            k2 = f(t + dt / 2, x + dt / 2 * k1)
            k3 = f(t + dt / 2, x + dt / 2 * k2)
            k4 = f(t + dt, x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += dt
        return x


def monte_carlo(problem: PerchProblem, nominal: CollocationResult, tracker: TVLQR | None = None, *,
                runs: int | None = None, seed: int | None = None, steps: int = 800) -> dict:
    """Launch dispersions (speed and height, Gaussian, the problem's sigmas) flown by the TVLQR tracker:
    how many runs end inside the perch box. Run i's draws depend on the seed and i only."""
    tracker = tracker or TVLQR(problem, nominal)
    runs = problem.mc_runs if runs is None else int(runs)
    seed = problem.mc_seed if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    x0s = np.repeat(problem.x0[:, None], runs, axis=1)
    draws = rng.standard_normal((runs, 2))  # row i: run i's (height, speed), whatever the number of runs
    dz = problem.mc_height_sigma * draws[:, 0]
    dv = problem.mc_speed_sigma * draws[:, 1]
    x0s[1] += dz
    x0s[4] += dv
    xf = tracker.fly_batch(x0s, steps)
    inside = problem.in_perch_box(xf)
    pos = np.hypot(xf[0] - problem.x_final, xf[1] - problem.z_final)
    return {"runs": runs, "seed": seed, "inside": int(inside.sum()), "fraction": float(inside.mean()),
            "position_error_max_m": float(pos.max()), "position_error_median_m": float(np.median(pos)),
            "speed_max_m_s": float(np.max(np.hypot(xf[4], xf[5]))),
            "integrator": f"RK4, {steps} steps", "launch_speed_sigma_m_s": problem.mc_speed_sigma,
            "launch_height_sigma_m": problem.mc_height_sigma, "position_tolerance_m": problem.position_tolerance,
            "dz0": dz.tolist(), "dv0": dv.tolist(), "final_states": xf.T.tolist(), "inside_mask": inside.tolist()}

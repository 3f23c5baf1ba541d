"""A time-varying LQR tracker along the ARES-C's optimal perch (the glider's tracker,
:func:`perchlink.optimize.tracking.tvlqr_gains`, on the ARES-C's dynamics).

The system the tracker sees: the rigid-body state ``y = (u, w, q, theta, x, z)`` augmented with the
positions of the actuators the optimum moves (``delta_e`` and ``throttle``; with morphing also ``iota``,
``theta_b``, ``theta_t``), the input their rates (as the simulator's rate-limited actuators move them):
``d/dt [y, a] = [FlightModel.rhs(t, y, act(a), rate(v)), v]``. A(t), B(t) by central differences of the
numpy right-hand side along the nominal (its states the collocation's cubic Hermite, the rates the
intervals' constant ones). The feedback ``v = v_nom(t) - K(t) (z - z_nom(t))`` is saturated at the
rate limits and stopped at the position limits. Runs are integrated with RK45 (free flight: no contact)
to the nominal's T, where the claw's miss of the perch and its speed are measured with the contact
model's claw (:meth:`perchlink.dynamics.contact.Contact.states`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from ..dynamics.model import ACTUATORS, FlightModel
from .tracking import gain_at, tvlqr_gains

#: Default weights: state (u, w, q, theta, x, z) and the actuator positions; rates over their limits.
Q_STATE = (1.0, 1.0, 1.0, 10.0, 100.0, 100.0)
Q_ACT = 1.0
R_RATE = 1.0
QF_STATE = (10.0, 10.0, 10.0, 100.0, 1e4, 1e4)


class AresTracker:
    """TVLQR along an :class:`perchlink.optimize.ares.AresResult` (see the module docstring)."""

    def __init__(self, model: FlightModel, nominal, *, samples: int = 301, q_state=Q_STATE, q_act=Q_ACT,
                 r_rate=R_RATE, qf_state=QF_STATE):
        self.model, self.nom = model, nominal
        moving = [n for n in ("delta_e", "throttle", "iota", "theta_b", "theta_t")
                  if not np.allclose(nominal.act[:, ACTUATORS.index(n)], nominal.act[0, ACTUATORS.index(n)])
                  or n in ("delta_e", "throttle")]
        self.names = moving
        self.idx = [ACTUATORS.index(n) for n in moving]
        acts = model.aircraft.actuators
        self.rate_max = np.array([acts[n].rate for n in moving])
        self.lo = np.array([acts[n].min for n in moving])
        self.hi = np.array([acts[n].max for n in moving])
        N, T = nominal.intervals, nominal.T
        self.h = T / N
        self.rates = (nominal.act[1:] - nominal.act[:-1]) / self.h  # (N, 6)
        # f at both ends of each interval (the interval's rates), for the Hermite state
        self.f0 = np.array([model.rhs(0.0, nominal.x[k], nominal.act[k], self.rates[k]) for k in range(N)])
        self.f1 = np.array([model.rhs(0.0, nominal.x[k + 1], nominal.act[k + 1], self.rates[k]) for k in range(N)])
        n = 6 + len(moving)
        nr = 1.0 / self.rate_max
        Q = np.diag([*q_state, *([q_act] * len(moving))])
        Qf = np.diag([*qf_state, *([q_act] * len(moving))])
        R = np.diag(r_rate * nr * nr)
        self.t, self.K, self.riccati_evaluations = tvlqr_gains(self.jacobians, T, Q, R, Qf, samples)
        self.n = n

    # ------------------------------------------------------------------ the nominal
    def _k(self, t: float) -> tuple[int, float]:
        k = int(min(max(math.floor(t / self.h), 0), self.nom.intervals - 1))
        return k, min(max((t - k * self.h) / self.h, 0.0), 1.0)

    def nominal(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y, act (6,), act rates (6,)) of the nominal at t."""
        k, s = self._k(t)
        h, x = self.h, self.nom.x
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        y = h00 * x[k] + h10 * h * self.f0[k] + h01 * x[k + 1] + h11 * h * self.f1[k]
        a = self.nom.act[k] + s * (self.nom.act[k + 1] - self.nom.act[k])
        return y, a, self.rates[k]

    def _f(self, t, z, v):
        _, a_nom, r_nom = self.nominal(t)
        act, rate = a_nom.copy(), r_nom.copy()
        act[self.idx] = z[6:]
        rate[self.idx] = v
        return np.concatenate([self.model.rhs(t, z[:6], act, rate), v])

    def jacobians(self, t: float, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        y, a, r = self.nominal(t)
        z = np.concatenate([y, a[self.idx]])
        v = r[self.idx]
        n, m = len(z), len(v)
        A, B = np.empty((n, n)), np.empty((n, m))
        for i in range(n):
            d = np.zeros(n)
            d[i] = eps * max(1.0, abs(z[i]))
            A[:, i] = (self._f(t, z + d, v) - self._f(t, z - d, v)) / (2 * d[i])
        for j in range(m):
            d = np.zeros(m)
            d[j] = eps * max(1.0, abs(v[j]))
            B[:, j] = (self._f(t, z, v + d) - self._f(t, z, v - d)) / (2 * d[j])
        return A, B

    # ------------------------------------------------------------------ flying it
    def control(self, t: float, z: np.ndarray) -> np.ndarray:
        y, a, r = self.nominal(t)
        zn = np.concatenate([y, a[self.idx]])
        K = gain_at(self.t, self.K, t)
        v = np.clip(r[self.idx] - K @ (z - zn), -self.rate_max, self.rate_max)
        pos = z[6:]
        return np.where(((pos >= self.hi) & (v > 0)) | ((pos <= self.lo) & (v < 0)), 0.0, v)

    def fly(self, y0=None, *, rtol: float = 1e-9, closed_loop: bool = True) -> dict:
        """One run from ``y0`` (default the nominal's start) to T with RK45; the claw's arrival."""
        from ..dynamics.contact import Contact

        y0 = self.nom.x[0] if y0 is None else np.asarray(y0, float)
        z0 = np.concatenate([y0, self.nom.act[0, self.idx]])

        def rhs(t, z):
            v = self.control(t, z) if closed_loop else self.nominal(t)[2][self.idx]
            return self._f(t, z, v)

        atol = rtol * np.concatenate([[10.0, 10.0, 1.0, 0.1, 1000.0, 1000.0], np.ones(len(self.idx))])
        sol = solve_ivp(rhs, (0.0, self.nom.T), z0, method="RK45", rtol=rtol, atol=atol, max_step=self.h / 4)
        zf = sol.y[:, -1]
        _, a, _ = self.nominal(self.nom.T)
        act = a.copy()
        act[self.idx] = zf[6:]
        _, claw = Contact(self.model.aircraft, ground=None).states(zf[:6], act)
        perch = self.nom.stats["perch"]
        miss = math.hypot(claw.x - perch[0], claw.z - perch[1])
        speed = math.hypot(claw.vx, claw.vz)
        return {"closed_loop": closed_loop, "claw_miss_m": miss, "claw_speed_m_s": speed,
                "reached_perch": bool(miss <= 0.05 and speed <= 2.0), "final_state": zf[:6].tolist(),
                "integrator": f"RK45 rtol {rtol:g}", "nfev": int(sol.nfev)}


__all__ = ["AresTracker"]

"""Direct collocation (Hermite-Simpson, compressed form) of a perch problem, in CasADi with IPOPT.

Decision variables: the final time T, the state at N + 1 equally spaced knots and the input at the
knots (first-order hold: the input is linear between knots, so the midpoint input is the knots' mean).
On each interval of length h = T/N the defect

    x[k+1] - x[k] - h/6 (f[k] + 4 f_c + f[k+1]),   x_c = (x[k] + x[k+1])/2 + h/8 (f[k] - f[k+1])

must vanish (a cubic Hermite state through both knots satisfies the dynamics at the knots and at the
midpoint; local error O(h^5)). The running cost ``w integral(u^2) dt`` is integrated exactly (Simpson
on a quadratic). The right-hand side is :func:`perchlink.dynamics.glider_model.glider_rhs`, the very
function the simulator integrates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..dynamics.glider_model import GliderModel
from . import require_casadi
from .problem import PerchProblem


@dataclass
class CollocationResult:
    status: str  # IPOPT's return status
    success: bool
    cost: float
    T: float
    t: np.ndarray  # (N+1,) knot times
    x: np.ndarray  # (N+1, 7) knot states
    u: np.ndarray  # (N+1,) knot inputs (linear between knots)
    defect_max: float  # max |defect| over all intervals and states (the dynamics' residual)
    intervals: int
    stats: dict = field(default_factory=dict)
    xdot: np.ndarray | None = None  # (N+1, 7) f at the knots (for the Hermite interpolant)

    @property
    def final_state(self) -> np.ndarray:
        return self.x[-1]

    def u_at(self, t):
        """The input schedule (linear between knots, held past the ends)."""
        return np.interp(t, self.t, self.u)

    def x_at(self, t) -> np.ndarray:
        """The state along the optimum: the cubic Hermite interpolant of the collocation (7,) or (7, n)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        h = self.t[1] - self.t[0]
        k = np.clip(((t - self.t[0]) / h).astype(int), 0, self.intervals - 1)
        s = np.clip((t - self.t[k]) / h, 0.0, 1.0)
        x0, x1, f0, f1 = self.x[k].T, self.x[k + 1].T, self.xdot[k].T, self.xdot[k + 1].T
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        out = h00 * x0 + h10 * h * f0 + h01 * x1 + h11 * h * f1
        return out[:, 0] if out.shape[1] == 1 else out


def solve_perch(problem: PerchProblem, intervals: int = 40, *, model: GliderModel | None = None,
                print_level: int = 0, max_iter: int = 3000, tol: float = 1e-10) -> CollocationResult:
    """Solve the glider's perch problem by Hermite-Simpson direct collocation on ``intervals`` intervals."""
    ca = require_casadi()
    if intervals < 2:
        raise ValueError("need at least 2 collocation intervals")
    model = model or GliderModel(problem.glider)
    p = problem.glider
    f = model.casadi_function()
    N = intervals
    opti = ca.Opti()
    X = opti.variable(7, N + 1)
    U = opti.variable(1, N + 1)
    T = opti.variable()
    h = T / N

    F = f.map(N + 1)(X, U)  # (7, N+1)
    Xc = 0.5 * (X[:, :-1] + X[:, 1:]) + h / 8 * (F[:, :-1] - F[:, 1:])
    Uc = 0.5 * (U[:, :-1] + U[:, 1:])
    Fc = f.map(N)(Xc, Uc)
    defects = X[:, 1:] - X[:, :-1] - h / 6 * (F[:, :-1] + 4 * Fc + F[:, 1:])
    opti.subject_to(ca.vec(defects) == 0)

    opti.subject_to(X[:, 0] == problem.x0)
    lo, hi = problem.path_lo, problem.path_hi
    for i in range(7):
        if np.isfinite(lo[i]):
            opti.subject_to(opti.bounded(lo[i], X[i, :], hi[i]))
    opti.subject_to(opti.bounded(-p.phi_rate_max, U, p.phi_rate_max))
    flo, fhi = problem.final_bounds()
    for i in range(7):
        if flo[i] == fhi[i]:
            opti.subject_to(X[i, N] == flo[i])
        elif np.isfinite(flo[i]):
            opti.subject_to(opti.bounded(flo[i], X[i, N], fhi[i]))
    opti.subject_to(opti.bounded(problem.t_min, T, problem.t_max))

    # integral of u^2 over a linear segment: h/3 (a^2 + a b + b^2)
    ua, ub = U[0, :-1], U[0, 1:]
    running = problem.input_weight * h / 3 * ca.sum2(ua * ua + ua * ub + ub * ub)
    e = X[:, N] - problem.target
    final = ca.sum1(problem.final_weights * e * e)
    opti.minimize(running + final)

    # Initial guess: the straight line from x0 to the target at constant velocity over the guessed time,
    # no input (never a zero airspeed: the angle of attack's derivative is singular there).
    s = np.linspace(0.0, 1.0, N + 1)
    guess = np.outer(problem.x0, 1 - s) + np.outer(problem.target, s)
    guess[4:6] = ((problem.target[:2] - problem.x0[:2]) / problem.t_guess)[:, None]
    opti.set_initial(X, guess)
    opti.set_initial(U, np.zeros((1, N + 1)))
    opti.set_initial(T, problem.t_guess)

    opts = {"print_time": False, "ipopt.print_level": print_level, "ipopt.sb": "yes", "ipopt.tol": tol,
            "ipopt.constr_viol_tol": 1e-10, "ipopt.max_iter": max_iter}
    opti.solver("ipopt", opts)
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        val = sol.value
    except RuntimeError:  # not converged: report the last iterate with its status
        val = opti.debug.value
    wall = time.perf_counter() - t0
    st = opti.stats()
    Tv = float(val(T))
    xv = np.asarray(val(X)).reshape(7, N + 1)
    uv = np.asarray(val(U)).reshape(N + 1)
    dv = np.asarray(val(defects)).reshape(7, N)
    Fv = np.asarray(f.map(N + 1)(xv, uv.reshape(1, -1))).reshape(7, N + 1)
    status = str(st.get("return_status", "unknown"))
    return CollocationResult(
        status=status, success=bool(st.get("success", False)), cost=float(val(running + final)), T=Tv,
        t=np.linspace(0.0, Tv, N + 1), x=xv.T.copy(), u=uv.copy(), defect_max=float(np.max(np.abs(dv))),
        intervals=N, xdot=Fv.T.copy(),
        stats={"solver": "ipopt", "return_status": status, "iterations": int(st.get("iter_count", -1)),
               "wall_s": wall, "running_cost": float(val(running)), "final_cost": float(val(final)),
               "method": "hermite-simpson", "intervals": N, "knots": N + 1})

"""The ARES-C's perch: from a scenario's cruise trim to the slowest arrival inside an altitude corridor,
by Hermite-Simpson direct collocation (CasADi + IPOPT) over :func:`perchlink.optimize.ares_rhs.casadi_rhs`
(the simulator's own right-hand side, the table's own multilinear interpolation).

Controls: the actuator positions ``iota, theta_b, theta_t, delta_e, throttle`` at the knots, linear in
time between them (first-order hold), so each actuator moves at a constant rate on each interval. That
is exactly what the simulator's rate-limited actuators do with a piecewise-linear command inside their
rate limits, so the schedule is written as a scenario of absolute ``ramp`` commands and flown as it is.
``delta_a`` (the flaperons) stays at the trim's value. With ``fixed_config`` the morph degrees of
freedom (iota, theta_b, theta_t) are held at the trim's.

Per interval the right-hand side is evaluated at both knots and at the Hermite midpoint with that
interval's actuator rates (Eq. 3's dI_y/dt uses the boom's and the tail's; the rates jump at the knots,
so the knot values are not shared between intervals: 3 evaluations per interval). Defect:
``x[k+1] - x[k] - h/6 (f0 + 4 fc + f1)``, ``xc = (x[k] + x[k+1])/2 + h/8 (f0 - f1)``.

Constraints: the start is the trim (state and actuators); actuator limits and rates (the aircraft
file's, rates times ``rate_margin``); the table's validity: alpha at every knot and midpoint within the
table's alpha range (the post-stall blend is not used: the optimum stays inside the table), the wing
incidence, boom angle, tail incidence (theta_t - theta_b) and ruddervator within the table's axes;
u > 0 and V >= ``v_min``; the altitude within ``corridor_m`` of the start at every knot (and so above
the ground); the time within [t_min, t_max].

Cost: the speed at the end, plus ``rate_weight`` times the integral of the squared actuator rates, each
over its rate limit (a small regularization; the speed alone leaves the schedule under-determined
where the table's interpolation is flat).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..dynamics.model import ACTUATORS, FlightModel
from ..errors import InputError
from ..geometry.aircraft import _Fields, read_toml
from . import require_casadi
from .ares_rhs import casadi_rhs, table_bounds

#: The optimizer's controls (actuator positions at the knots), in this order.
CONTROLS = ("iota", "theta_b", "theta_t", "delta_e", "throttle")
MORPH = ("iota", "theta_b", "theta_t")
#: The cost options (``[cost] kind``, ``--cost``).
COST_KINDS = ("speed", "stall-distance")
#: State scales (u, w, q, theta, x, z) for the NLP's variables and defects.
_XSCALE = np.array([20.0, 5.0, 1.0, 0.5, 100.0, 5.0])


@dataclass
class AresPerchProblem:
    name: str = "ares"
    description: str = ""
    start_scenario: str = "cruise"  # the scenario whose initial trim is the start (name or path)
    aircraft: str | None = None  # None: the start scenario's aircraft (the shipped ARES-C)
    corridor_m: float | None = 3.0  # None: no altitude corridor (the ground clearance only)
    t_min: float = 2.0
    t_max: float = 20.0
    t_guess: float = 8.0
    v_min: float = 2.0
    rate_margin: float = 0.999
    alpha_margin: float = 0.0035  # rad (0.2 deg) inside the table's alpha edges (room for the projection)
    corridor_margin: float = 0.1  # m inside the corridor, for the same reason
    rate_weight: float = 1e-3
    intervals: int = 60
    coarse_intervals: int | None = None  # first smoothed stage on this coarser mesh (coarse to fine)
    chain_intervals: tuple[int, ...] = ()  # then the next stage on each of these meshes in turn (eps the last)
    objective_scale: float = 1.0  # IPOPT's obj_scaling_factor (a [solver] table): the cost brought to O(1)
    smoothing: tuple[float, ...] | None = None  # the continuation's eps ([solver] smoothing; None: SMOOTHING)
    source: str = ""
    # --- the perch (a [perch] table): the claw point at (start x + perch_dx, start altitude + perch_dh) at T
    perch_dx: float | None = None  # None: no perch (the old problem: slowest arrival in the corridor)
    perch_dh: float = 0.0
    claw_speed_max: float = 1.5  # m/s, the claw point's speed at T (the grasp's capture speed less a margin)
    capture_radius: float = 0.1  # m, written into the scenario's [perch]
    hold_s: float = 3.0  # the written scenario flies this long past T (capture, coming to rest)
    # --- the path (a [path] table): the angle of attack's range (None: the table's, no post-stall blend)
    alpha_min: float | None = None
    alpha_max: float | None = None
    ground_clearance: float = 2.0  # m above the start scenario's ground (cg) at every knot
    # --- the cost: "speed" (the arrival speed: the claw's with a perch, the cg's without) or
    # "stall-distance" (the distance flown beyond stall_alpha, smoothed over stall_width)
    cost: str = "speed"
    stall_alpha: float | None = None  # None: the table's upper alpha edge
    stall_width: float = math.radians(1.0)

    @property
    def post_stall(self) -> bool:
        """Whether the optimizer may use the post-stall blend (an alpha range beyond the table's)."""
        return self.alpha_min is not None or self.alpha_max is not None


def load_ares_problem(path: str | Path) -> AresPerchProblem:
    """An ARES-C perch problem file (``sim/optimize/ares.toml``); errors name the file and the field."""
    path = Path(path)
    top, _ = read_toml(path, "perch problem")
    p = AresPerchProblem(name=top.text("name", path.stem), description=top.text("description", ""),
                         start_scenario=top.text("start_scenario"), source=str(path))
    if top.has("aircraft"):
        p.aircraft = top.text("aircraft")
    tt: _Fields = top.table("time", required=False)
    p.t_min, p.t_max = tt.num("min_s", p.t_min, positive=True), tt.num("max_s", p.t_max, positive=True)
    p.t_guess = tt.num("guess_s", p.t_guess, positive=True)
    if not p.t_min <= p.t_guess <= p.t_max:
        raise InputError("need min_s <= guess_s <= max_s", file=path, field="time")
    f = top.table("final", required=False)
    p.corridor_m = f.num("corridor_m", positive=True) if f.has("corridor_m") else None
    p.v_min = f.num("v_min_m_s", p.v_min, positive=True)
    if top.has("perch"):
        pt = top.table("perch")
        p.perch_dx = pt.num("dx_m", positive=True)
        p.perch_dh = pt.num("dh_m", 0.0)
        p.claw_speed_max = pt.num("claw_speed_max_m_s", p.claw_speed_max, positive=True)
        p.capture_radius = pt.num("capture_radius_m", p.capture_radius, positive=True)
        p.hold_s = pt.num("hold_s", p.hold_s, nonneg=True)
    pa = top.table("path", required=False)
    if pa.has("alpha_min_deg"):
        p.alpha_min = math.radians(pa.num("alpha_min_deg"))
    if pa.has("alpha_max_deg"):
        p.alpha_max = math.radians(pa.num("alpha_max_deg"))
    for v, name in ((p.alpha_min, "alpha_min_deg"), (p.alpha_max, "alpha_max_deg")):
        if v is not None and not -0.5 * math.pi < v < 0.5 * math.pi:
            raise InputError("must be within (-90, 90) deg (the blend's kink at 90 deg)", file=path,
                             field=f"path.{name}")
    p.ground_clearance = pa.num("ground_clearance_m", p.ground_clearance, nonneg=True)
    c = top.table("cost", required=False)
    p.rate_weight = c.num("rate_weight", p.rate_weight, nonneg=True)
    p.cost = c.text("kind", p.cost, COST_KINDS)
    if c.has("stall_alpha_deg"):
        p.stall_alpha = math.radians(c.num("stall_alpha_deg"))
    p.stall_width = math.radians(c.num("stall_width_deg", math.degrees(p.stall_width), positive=True))
    sv = top.table("solver", required=False)
    p.objective_scale = sv.num("objective_scale", p.objective_scale, positive=True)
    if sv.has("smoothing"):
        sm = sv.d["smoothing"]
        if not isinstance(sm, list) or not sm or not all(isinstance(e, (int, float)) and 0 < e < 1 for e in sm):
            raise InputError("must be a list of eps in (0, 1) (cells), coarse to fine", file=path,
                             field="solver.smoothing")
        p.smoothing = tuple(float(e) for e in sm)
    m = top.table("mesh", required=False)
    n = m.num("intervals", p.intervals, positive=True)
    if n != int(n) or n < 2:
        raise InputError("must be a whole number >= 2", file=path, field="mesh.intervals")
    p.intervals = int(n)
    if m.has("coarse_intervals"):
        c = m.num("coarse_intervals", positive=True)
        if c != int(c) or c < 2:
            raise InputError("must be a whole number >= 2", file=path, field="mesh.coarse_intervals")
        p.coarse_intervals = int(c)
    if m.has("chain_intervals"):
        ch = m.d["chain_intervals"]
        if not isinstance(ch, list) or not all(isinstance(e, int) and e >= 2 for e in ch):
            raise InputError("must be a list of whole numbers >= 2 (meshes, coarse to fine)", file=path,
                             field="mesh.chain_intervals")
        p.chain_intervals = tuple(ch)
    return p


def is_ares_problem(path: str | Path) -> bool:
    """Whether a problem file is an ARES-C perch problem (it names a ``start_scenario``)."""
    top, _ = read_toml(Path(path), "perch problem")
    return top.has("start_scenario")


@dataclass
class AresResult:
    status: str
    success: bool
    cost: float
    T: float
    t: np.ndarray  # (N+1,)
    x: np.ndarray  # (N+1, 6) u, w, q, theta, x, z
    act: np.ndarray  # (N+1, 6) actuator positions in ACTUATORS order
    defect_max: float
    alpha_knots: np.ndarray
    alpha_mid: np.ndarray
    V: np.ndarray
    fixed_config: bool
    intervals: int
    altitude0: float
    trim: object = None
    stats: dict = field(default_factory=dict)

    @property
    def final_speed(self) -> float:
        return float(self.V[-1])

    def record(self) -> dict:
        a = np.degrees
        alt = -self.x[:, 5]
        return {"status": self.status, "success": self.success, "cost": self.cost,
                "fixed_config": self.fixed_config, "T_s": self.T, "final_speed_m_s": self.final_speed,
                "initial_speed_m_s": float(self.V[0]), "altitude_change_m": float(alt[-1] - alt[0]),
                "altitude_range_m": [float(alt.min() - alt[0]), float(alt.max() - alt[0])],
                "distance_m": float(self.x[-1, 4] - self.x[0, 4]),
                "alpha_peak_deg": float(a(max(self.alpha_knots.max(), self.alpha_mid.max()))),
                "final_alpha_deg": float(a(self.alpha_knots[-1])), "final_pitch_deg": float(a(self.x[-1, 3])),
                "final_flight_path_deg": float(a(self.x[-1, 3] - self.alpha_knots[-1])),
                "final_actuators": {n: (float(v) if n == "throttle" else float(a(v)))
                                    for n, v in zip(ACTUATORS, self.act[-1])},
                "defect_max": self.defect_max, "intervals": self.intervals,
                "arrival_speed_m_s": self.stats.get("arrival_speed_m_s", self.final_speed),
                "stall_distance_m": self.stats.get("stall_distance_m"), "perch": self.stats.get("perch"),
                "iterations_total": self.stats.get("iterations_total", self.stats.get("iterations")),
                "wall_s_total": self.stats.get("wall_s_total", self.stats.get("wall_s")), "solver": self.stats}


def _guess_from(res: AresResult, N: int) -> tuple[np.ndarray, np.ndarray, float]:
    s = np.linspace(0.0, 1.0, N + 1)
    so = res.t / res.T
    X = np.stack([np.interp(s, so, res.x[:, i]) for i in range(6)])
    U = np.stack([np.interp(s, so, res.act[:, ACTUATORS.index(n)]) for n in CONTROLS])
    return X, U, res.T


def claw_point(model: FlightModel):
    """The aircraft's perch point (its claw, :class:`perchlink.dynamics.contact.Claw`); refuses an aircraft
    without one and a claw outside the body frame (the CasADi form places body-frame points only)."""
    from ..dynamics.contact import Contact

    claw = Contact(model.aircraft, ground=None).claw
    if claw is None:
        raise InputError(f"aircraft '{model.aircraft.name}' has no [perch] point (its claw): no perch to reach",
                         file=model.aircraft.source, field="perch")
    if claw.frame != "body":
        raise InputError(f"the optimizer places a body-frame perch point only, not '{claw.frame}'",
                         file=model.aircraft.source, field="perch.frame")
    return claw


def claw_state(k, claw, y, tb, tt, cos, sin):
    """(x, z, vx, vz) of the claw in earth axes (z down) for the state y = (u, w, q, theta, x, z) and the
    boom and tail angles: :meth:`perchlink.dynamics.contact.Contact.states`'s arithmetic over any trig."""
    from .ares_rhs import _mass

    _, xc, zc, _, _ = _mass(k, tb, tt, cos, sin)
    rx, rz = xc - claw.x, zc - claw.z
    u, w, q, th = y[0], y[1], y[2], y[3]
    ct, st = cos(th), sin(th)
    vbx, vbz = u + q * rz, w - q * rx
    return y[4] + rx * ct + rz * st, y[5] - rx * st + rz * ct, vbx * ct + vbz * st, -vbx * st + vbz * ct


def _sigmoid(ca, z):
    return 0.5 * (1.0 + ca.tanh(0.5 * z))


def _past_stall(xp, V, alpha, a_s: float, ws: float):
    """The speed where alpha is past stall ``a_s`` (a smooth step over the width ``ws``): the integrand of the
    distance flown past stall, in CasADi (``xp = casadi``, the cost) or numpy (``xp = numpy``, its re-evaluations)."""
    return V * _sigmoid(xp, (alpha - a_s) / ws)


def solve_ares_perch(model: FlightModel, problem: AresPerchProblem, *, fixed_config: bool = False,
                     intervals: int | None = None, warm: AresResult | None = None, print_level: int = 0,
                     max_iter: int = 3000, tol: float = 1e-9, ipopt_options: dict | None = None,
                     smooth_eps: float = 0.0, anchor: AresResult | None = None) -> AresResult:
    """Solve the perch from the start scenario's trim (see the module docstring). ``warm``: an earlier
    solution to start from (e.g. the frozen configuration's optimum for the morphing problem: it is
    feasible there, so the morphing optimum found from it is no worse). ``anchor``: instead of the
    problem's cost, the squared distance of the schedule (actuator knots, T) from ``anchor``'s (the
    polish of a smoothed optimum onto the exact table with every constraint held)."""
    from ..simulation.scenario import initial_trim, load_scenario, resolve_scenario
    from ..simulation.simulator import trim_state
    from .ares_rhs import model_constants

    ca = require_casadi()
    N = int(intervals or problem.intervals)
    if N < 2:
        raise InputError(f"need at least 2 intervals, got {N}")
    sc = load_scenario(resolve_scenario(problem.start_scenario))
    tp0 = initial_trim(model, sc)
    y0 = trim_state(tp0, sc.altitude0)
    a0 = np.array([tp0.config[n] for n in ACTUATORS])
    ps = problem.post_stall
    f = casadi_rhs(model, with_outputs=True, smooth_eps=smooth_eps, delta_a=float(a0[4]), post_stall=ps)
    acts = model.aircraft.actuators
    tbl = table_bounds(model)

    opti = ca.Opti()
    Xs = opti.variable(6, N + 1)
    X = Xs * _XSCALE[:, None]
    U = opti.variable(len(CONTROLS), N + 1)
    T = opti.variable()
    h = T / N
    A = ca.vertcat(U[0:4, :], a0[4] * ca.DM.ones(1, N + 1), U[4, :])  # ACTUATORS order
    R = (A[:, 1:] - A[:, :-1]) / h
    F0, al0, V0 = f.map(N)(X[:, :-1], A[:, :-1], R)
    F1, al1, V1 = f.map(N)(X[:, 1:], A[:, 1:], R)
    Xc = 0.5 * (X[:, :-1] + X[:, 1:]) + h / 8 * (F0 - F1)
    Fc, alc, Vc = f.map(N)(Xc, 0.5 * (A[:, :-1] + A[:, 1:]), R)
    defects = (X[:, 1:] - X[:, :-1] - h / 6 * (F0 + 4 * Fc + F1)) / _XSCALE[:, None]
    opti.subject_to(ca.vec(defects) == 0)

    opti.subject_to(Xs[:, 0] == y0 / _XSCALE)
    for j, n in enumerate(CONTROLS):
        a = acts[n]
        lo, hi = a.min, a.max
        if n in ("iota", "theta_b", "delta_e"):  # also within the table's axis
            lo, hi = max(lo, tbl[n][0]), min(hi, tbl[n][1])
        opti.subject_to(U[j, 0] == a0[ACTUATORS.index(n)])
        if fixed_config and n in MORPH:
            opti.subject_to(U[j, 1:] == a0[ACTUATORS.index(n)])
            continue
        opti.subject_to(opti.bounded(lo, U[j, 1:], hi))
        dmax = a.rate * problem.rate_margin * h
        dU = U[j, 1:] - U[j, :-1]
        opti.subject_to(opti.bounded(-dmax, dU, dmax))
    if not fixed_config:
        ti_lo, ti_hi = tbl["tail_incidence"]
        opti.subject_to(opti.bounded(ti_lo, U[2, 1:] - U[1, 1:], ti_hi))
    alo, ahi = tbl["alpha"][0] + problem.alpha_margin, tbl["alpha"][1] - problem.alpha_margin
    if problem.alpha_min is not None:
        alo = problem.alpha_min
    if problem.alpha_max is not None:
        ahi = problem.alpha_max
    opti.subject_to(opti.bounded(alo, al1, ahi))
    opti.subject_to(opti.bounded(alo, alc, ahi))
    opti.subject_to(X[0, 1:] >= (0.0 if ps else 1.0))
    opti.subject_to(V1 >= problem.v_min)
    h0 = sc.altitude0
    if problem.corridor_m is not None:
        cor = problem.corridor_m - problem.corridor_margin
        lo_alt = h0 - problem.corridor_m
        if sc.ground is not None and lo_alt <= sc.ground:
            raise InputError(f"the altitude corridor reaches the ground ({sc.ground:g} m)", file=problem.source,
                             field="final.corridor_m")
        opti.subject_to(opti.bounded(-(h0 + cor), X[5, 1:], -(h0 - cor)))
    if sc.ground is not None:
        opti.subject_to(-X[5, 1:] >= sc.ground + problem.ground_clearance)
    opti.subject_to(opti.bounded(problem.t_min, T, problem.t_max))

    perch = None
    if problem.perch_dx is not None:
        claw = claw_point(model)
        k = model_constants(model)
        xe = X[:, N]
        cx, cz, cvx, cvz = claw_state(k, claw, [xe[i] for i in range(6)], A[1, N], A[2, N], ca.cos, ca.sin)
        perch = (float(y0[4] + problem.perch_dx), float(-(h0 + problem.perch_dh)))
        if sc.ground is not None and h0 + problem.perch_dh <= sc.ground + problem.ground_clearance:
            raise InputError("the perch is within the ground clearance", file=problem.source, field="perch.dh_m")
        opti.subject_to(cx == perch[0])
        opti.subject_to(cz == perch[1])
        claw_speed = ca.sqrt(cvx * cvx + cvz * cvz + 1e-12)
        opti.subject_to(claw_speed <= problem.claw_speed_max)
        speed = claw_speed
    else:
        speed = V1[-1]

    rates = np.array([acts[n].rate for n in CONTROLS])
    dUn = (U[:, 1:] - U[:, :-1]) / rates[:, None]
    reg = problem.rate_weight * ca.sum1(ca.sum2(dUn * dUn)) / h  # integral of (rate / rate limit)^2 dt
    a_s = problem.stall_alpha if problem.stall_alpha is not None else tbl["alpha"][1]
    ws = problem.stall_width

    def post(al, V):
        return _past_stall(ca, V, al, a_s, ws)

    stall_dist = ca.sum2(h / 6 * (post(al0, V0) + 4 * post(alc, Vc) + post(al1, V1)))  # Simpson
    main = stall_dist if problem.cost == "stall-distance" else speed
    if anchor is not None:
        Ua = np.stack([np.interp(np.linspace(0, 1, N + 1), anchor.t / anchor.T, anchor.act[:, ACTUATORS.index(n)])
                       for n in CONTROLS])
        dn = (U - Ua) / rates[:, None]
        opti.minimize(ca.sum1(ca.sum2(dn * dn)) + (T - anchor.T) ** 2)
    else:
        opti.minimize(main + reg)

    if warm is not None:
        Xg, Ug, Tg = _guess_from(warm, N)
    else:
        Tg = problem.t_guess
        s = np.linspace(0.0, 1.0, N + 1)
        Xg = np.repeat(y0[:, None], N + 1, axis=1)
        if perch is not None:  # straight to the perch, the speed falling to the claw's limit
            Xg[4] = y0[4] + (perch[0] - y0[4]) * s
            Xg[5] = y0[5] + (perch[1] - y0[5]) * s
            Xg[0] = y0[0] + (problem.claw_speed_max - y0[0]) * s
        else:
            Xg[4] = y0[0] * math.cos(y0[3]) * Tg * s
        Ug = np.repeat(np.array([a0[ACTUATORS.index(n)] for n in CONTROLS])[:, None], N + 1, axis=1)
    opti.set_initial(Xs, Xg / _XSCALE[:, None])
    opti.set_initial(U, Ug)
    opti.set_initial(T, Tg)
    wopts = {"mu_init": 1e-4, "bound_push": 1e-8, "bound_frac": 1e-8} if warm is not None else {}
    if anchor is None and problem.objective_scale != 1.0:
        wopts["obj_scaling_factor"] = problem.objective_scale
    opti.solver("ipopt", {**{f"ipopt.{k}": v for k, v in wopts.items()}, "print_time": False,
                          "ipopt.print_level": print_level, "ipopt.sb": "yes",
                          "ipopt.tol": tol, "ipopt.constr_viol_tol": 1e-10, "ipopt.max_iter": max_iter,
                          **{f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()}})
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        val = opti.solve().value
    except RuntimeError:
        val = opti.debug.value
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = opti.stats()
    Tv = float(val(T))
    xv = np.asarray(val(X)).reshape(6, N + 1).T.copy()
    Av = np.asarray(val(A)).reshape(6, N + 1).T.copy()
    status = str(st.get("return_status", "unknown"))
    al0v = np.asarray(val(al0)).ravel()
    regv, mainv = float(val(reg)), float(val(main))
    return AresResult(
        status=status, success=bool(st.get("success", False)), cost=mainv + regv, T=Tv,
        t=np.linspace(0.0, Tv, N + 1), x=xv, act=Av,
        defect_max=float(np.max(np.abs(np.asarray(val(defects)) * _XSCALE[:, None]))),
        alpha_knots=np.concatenate([al0v[:1], np.asarray(val(al1)).ravel()]),
        alpha_mid=np.asarray(val(alc)).ravel(),
        V=np.hypot(xv[:, 0], xv[:, 1]), fixed_config=fixed_config, intervals=N, altitude0=h0, trim=tp0,
        stats={"solver": "ipopt", "return_status": status, "iterations": int(st.get("iter_count", -1)),
               "wall_s": wall, "cpu_s": cpu, "final_speed_m_s": float(np.hypot(xv[-1, 0], xv[-1, 1])),
               "arrival_speed_m_s": float(val(speed)), "stall_distance_m": float(val(stall_dist)),
               "cost_kind": problem.cost, "main_cost": mainv, "rate_regularization": regv,
               "method": "hermite-simpson, first-order-hold actuator positions", "intervals": N,
               "knots": N + 1, "warm_start": warm is not None, "polish": anchor is not None,
               "post_stall": ps, "perch": perch, "stall": (a_s, ws), "aircraft": model.aircraft.name,
               "table": f"smoothed (eps {smooth_eps:g} cells)" if smooth_eps > 0 else "exact (multilinear)"})


def solve_both(model: FlightModel, problem: AresPerchProblem, intervals: int | None = None, **kw
               ) -> tuple[AresResult, AresResult]:
    """(frozen, morphing): the frozen configuration's optimum, then the morphing problem warm-started
    from it (the frozen optimum is a feasible point of the morphing problem, so IPOPT, a descent method
    from a feasible start, ends no worse than it in practice; the report checks it)."""
    frozen = solve_ares_perch(model, problem, fixed_config=True, intervals=intervals, **kw)
    morph = solve_ares_perch(model, problem, fixed_config=False, intervals=intervals, warm=frozen, **kw)
    return frozen, morph


# ------------------------------------------------------------------ the schedule as a scenario

def schedule_toml(res: AresResult, problem: AresPerchProblem, *, tol: float = 1e-12) -> str:
    """The optimum as a scenario: the start scenario's initial state and environment, one absolute
    ``ramp`` command per interval and actuator that moves (degrees / throttle fraction, full precision),
    the duration the manoeuvre's time."""
    from ..simulation.scenario import load_scenario, resolve_scenario

    src = load_scenario(resolve_scenario(problem.start_scenario))
    kind = "frozen configuration" if res.fixed_config else "morphing"
    lines = [f"# Optimized ARES-C perch ({kind}) written by `perchlink optimize perch {problem.name}`:",
             f"# from the '{src.name}' trim, {res.intervals} intervals, T = {res.T:.4f} s, final speed "
             f"{res.final_speed:.4f} m/s ({'flown, corrected' if res.stats.get('shooting') else 'collocation'}).",
             "# Each actuator's schedule is piecewise linear within its rate limit (absolute ramps).",
             f"# Optimized for the aircraft '{res.stats.get('aircraft', '?')}': fly it with that one.",
             f'name = "{problem.name}{"" if problem.name.endswith("perch") else "_perch"}_'
             f'{"frozen" if res.fixed_config else "morphing"}"',
             f'description = "Optimized perch ({kind}) from the {src.name} trim"',
             f"duration_s = {res.T + (problem.hold_s if problem.perch_dx is not None else 0.0)!r}",
             f"output_rate_hz = {src.output_rate!r}", "",
             "[initial]", f"alpha_deg = {math.degrees(src.alpha0)!r}", f"gamma_deg = {math.degrees(src.gamma0)!r}",
             f"altitude_m = {src.altitude0!r}", "[initial.config]"]
    for k, v in src.config0.items():
        lines.append(f"{k} = {v!r}" if k == "throttle" else f"{k}_deg = {math.degrees(v)!r}")
    env = src.environment
    lines += ["", "[environment]", f"altitude_m = {env.altitude_m!r}"]
    if src.ground is not None:
        lines += ["", "[ground]", f"altitude_m = {src.ground!r}"]
    pp = res.stats.get("perch")
    if res.stats.get("shooting"):
        sh = res.stats["shooting"]
        lines[2:2] = [f"# Shooting-corrected onto RK45 flights (the claw {100 * sh['claw_miss_before_m']:.1f} -> "
                      f"{100 * sh['claw_miss_after_m']:.1f} cm from the perch; ruddervator moved at most "
                      f"{sh['max_change']['delta_e']:.2f} deg, T by {1000 * sh['T_change_s']:+.1f} ms)."]
    if pp is not None:  # the perch the claw reaches at T (the optimum's final constraint)
        lines[2:2] = [f"# The claw reaches the perch at T (speed {res.stats['arrival_speed_m_s']:.4f} m/s, the grasp "
                      f"captures under its capture speed); the run goes on {problem.hold_s:g} s past T."]
        lines += ["", "[perch]", 'kind = "point"', f"x_m = {pp[0]!r}", f"altitude_m = {-pp[1]!r}",
                  f"capture_radius_m = {problem.capture_radius!r}"]
    for n in CONTROLS:
        j = ACTUATORS.index(n)
        v = res.act[:, j]
        if np.all(np.abs(v - v[0]) <= tol):
            continue
        for k in range(res.intervals):
            if abs(v[k + 1] - v[k]) <= tol:
                continue
            val = f"value = {float(v[k + 1])!r}" if n == "throttle" else f"value_deg = {math.degrees(v[k + 1])!r}"
            lines += ["", "[[command]]", f'actuator = "{n}"', 'kind = "ramp"', f"t_start_s = {float(res.t[k])!r}",
                      f"t_end_s = {float(res.t[k + 1])!r}", val]
    return "\n".join(lines) + "\n"


def write_schedule_toml(path: str | Path, res: AresResult, problem: AresPerchProblem) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".toml":
        raise InputError(f"the ARES-C schedule is a scenario: --out must end in .toml, got '{path.name}'",
                         field="--out")
    path.write_text(schedule_toml(res, problem))
    return path


def resimulate(model: FlightModel, scenario_path: str | Path, res: AresResult, *, rtol: float = 1e-9) -> dict:
    """Fly a written schedule with ``perchlink simulate``'s simulator (RK45, ``rtol``, atol scaled as
    the simulator's) and compare its end with the optimum's. With a perch: first free flight (no contact)
    to the optimum's T, where the claw's miss and speed are measured (the issue's 5 cm / 2 m/s), then the
    scenario as written (ground and perch contact, to T + hold): its perch capture or miss events."""
    from ..dynamics.contact import Contact
    from ..simulation.scenario import load_scenario
    from ..simulation.simulator import simulate

    sc = load_scenario(scenario_path)
    perch = res.stats.get("perch")
    if perch is not None:
        from dataclasses import replace

        sc_free = replace(sc, duration=res.T)
        r = simulate(model, sc_free, rtol=rtol, atol=rtol, contact=False)
    else:
        r = simulate(model, sc, rtol=rtol, atol=rtol)
    Y = r.y
    V = np.hypot(Y[:, 0], Y[:, 1])
    alpha = np.arctan2(Y[:, 1], Y[:, 0])
    alt = -Y[:, 5]
    yf, xf = Y[-1], res.x[-1]
    out = {"integrator": f"RK45 (perchlink.simulation.simulate), rtol {rtol:g}", "t_end_s": float(r.t[-1]),
           "final_speed_m_s": float(V[-1]), "altitude_change_m": float(alt[-1] - alt[0]),
           "alpha_peak_deg": float(np.degrees(alpha.max())), "distance_m": float(Y[-1, 4] - Y[0, 4]),
           "position_error_m": float(math.hypot(yf[4] - xf[4], yf[5] - xf[5])),
           "speed_error_m_s": float(V[-1] - res.final_speed),
           "velocity_error_m_s": float(math.hypot(yf[0] - xf[0], yf[1] - xf[1])),
           "pitch_error_deg": float(math.degrees(yf[3] - xf[3])), "stopped": r.stopped,
           "final_state": [float(v) for v in yf]}
    if perch is not None:
        _, claw = Contact(model.aircraft, ground=None).states(yf, r.act[-1])
        miss = math.hypot(claw.x - perch[0], claw.z - perch[1])
        cs = math.hypot(claw.vx, claw.vz)
        if res.stats.get("stall") is not None:  # the distance past stall as flown (the smooth step, trapezoid)
            a_s, ws = res.stats["stall"]
            out["stall_distance_m"] = float(np.trapezoid(_past_stall(np, V, alpha, a_s, ws), r.t))
        out.update({"claw_miss_m": miss, "claw_speed_m_s": cs,
                    "reached_perch": bool(miss <= 0.05 and cs <= 2.0),
                    "reached_by": "open loop" if miss <= 0.05 and cs <= 2.0 else None})
        full = simulate(model, sc, rtol=rtol, atol=rtol)
        ev = [e for e in full.contact_events if e.get("kind") in ("perch", "perch_miss", "touchdown", "crash")]
        summ = full.contact_summary().get("perch", {})
        out["scenario_flight"] = {"t_end_s": float(full.t[-1]), "captured": bool(summ.get("captured")),
                                  "closest": summ.get("closest"), "events": ev}
    return out


def fly_knots(model: FlightModel, res: AresResult, act: np.ndarray | None = None, t: np.ndarray | None = None, *,
              rtol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The schedule of ``res`` (or the actuator knots ``act`` at the knot times ``t``) flown open loop by RK45
    over ``FlightModel.rhs`` from ``res``'s start, interval by interval (the ramps' rates jump at the knots),
    free flight: (the states at the knots (N+1, 6), the actuators at the end (6,))."""
    from scipy.integrate import solve_ivp

    act = res.act if act is None else act
    t = res.t if t is None else t
    R = (act[1:] - act[:-1]) / np.diff(t)[:, None]
    y = np.array(res.x[0], float)
    out = [y]
    for k in range(res.intervals):
        s = solve_ivp(lambda tt, yy, k=k: model.rhs(tt, yy, act[k] + (tt - t[k]) * R[k], R[k]), (t[k], t[k + 1]),
                      y, method="RK45", rtol=rtol, atol=rtol * _XSCALE)
        y = s.y[:, -1]
        out.append(y)
    return np.array(out), act[-1]


def shoot_to_perch(model: FlightModel, res: AresResult, problem: AresPerchProblem, *, tail: float = 0.4,
                   rtol: float = 1e-9, iterations: int = 8, tol_m: float = 0.005) -> tuple[AresResult, dict]:
    """The optimum's schedule corrected onto the simulator's dynamics: the collocation's cubic leaves a
    local error on every interval (largest in the push-over and the pull-up into the stall), which the
    flight past stall amplifies into centimetres at the perch. Newton steps of a shooting on RK45 flights
    (:func:`fly_knots`): the claw's position at the end by forward differences (steps 1e-4 rad / 1e-4 s)
    over the ruddervator's and the throttle's knots in the last ``tail`` of the manoeuvre and the last
    interval's length (T; the earlier knots keep their times), then the step that minimizes the linearized
    miss (cm) squared plus 0.01 times the change (over 1 deg, 0.01 throttle, 10 ms) squared, within the
    actuators' and the table's limits and the rate limits and within 10 of those scales (SLSQP), repeated
    until the claw flown is within ``tol_m`` of the perch (or ``iterations``). The morph is left as
    optimized. Returns (the corrected result: its states
    the flown ones at the knots, the record: the changes, the miss before and after)."""
    from scipy.optimize import minimize

    from ..dynamics.contact import Contact

    perch = np.asarray(res.stats["perch"], float)
    contact = Contact(model.aircraft, ground=None)
    tbl = table_bounds(model)
    acts = model.aircraft.actuators
    N = res.intervals
    names = ["delta_e", "throttle"]
    cols = [ACTUATORS.index(n) for n in names]
    k0 = max(1, int(math.floor((1.0 - tail) * N)))
    nk = N + 1 - k0
    scale = np.concatenate([[0.01], *[np.full(nk, 0.01 if n == "throttle" else math.radians(1.0)) for n in names]])
    lims = []
    for n in names:
        amin, amax = acts[n].min, acts[n].max
        if n in tbl:
            amin, amax = max(amin, tbl[n][0]), min(amax, tbl[n][1])
        lims.append((amin, amax))
    rates = np.array([acts[n].rate * problem.rate_margin for n in names])

    def unpack(p):
        act = res.act.copy()
        d = p[1:].reshape(len(names), nk)
        for i, j in enumerate(cols):
            act[k0:, j] += d[i]
        t = res.t.copy()
        t[-1] += p[0]
        return act, t

    def claw_at(p):
        act, t = unpack(p)
        x, af = fly_knots(model, res, act, t, rtol=rtol)
        _, c = contact.states(x[-1], af)
        return x, c, np.array([c.x, c.z])

    p = np.zeros(len(scale))
    _, c, cz = claw_at(p)
    miss0 = float(np.hypot(*(cz - perch)))
    hist, flights = [miss0], 1
    for _ in range(iterations):
        if hist[-1] <= tol_m:
            break
        J = np.empty((2, len(p)))
        for i in range(len(p)):
            q = p.copy()
            q[i] += 1e-4
            J[:, i] = (claw_at(q)[2] - cz) / 1e-4
        flights += len(p)

        # the step in units of the scales (SLSQP wants O(1) variables): d = scale * z
        def rate_cons(z, p0=p):  # >= 0: each moved actuator's rate within its limit on every interval
            a, t = unpack(p0 + scale * z)
            dU = np.diff(a[:, cols], axis=0)[k0 - 1:] / np.diff(t)[k0 - 1:, None]
            return np.concatenate([(rates[None, :] - dU).ravel(), (rates[None, :] + dU).ravel()]) + 1e-9

        def pos_cons(z, p0=p):
            a, _ = unpack(p0 + scale * z)
            return np.concatenate([np.concatenate([a[k0:, j] - lo, hi - a[k0:, j]])
                                   for j, (lo, hi) in zip(cols, lims)])

        cons = [{"type": "ineq", "fun": rate_cons}, {"type": "ineq", "fun": pos_cons},
                {"type": "ineq", "fun": lambda z, p0=p: scale[0] * z[0] + p0[0] + 0.5 * (res.t[-1] - res.t[-2])}]
        Js = J * scale[None, :] / 0.01  # the claw's move in cm per unit step

        def obj(z, Js=Js, r0=(cz - perch) / 0.01):  # the linearized miss (cm) squared + 0.01 the step squared
            e = Js @ z + r0
            return float(e @ e + 0.01 * z @ z), 2.0 * (Js.T @ e) + 0.02 * z

        st = minimize(obj, np.zeros(len(p)), jac=True, constraints=cons, method="SLSQP",
                      bounds=[(-10.0, 10.0)] * len(p),  # a trust region: the linearization's reach
                      options={"maxiter": 300, "ftol": 1e-10})
        if not st.success:
            hist.append(f"SLSQP: {st.message}")
            break
        p = p + scale * st.x
        x, c, cz = claw_at(p)
        flights += 1
        hist.append(float(np.hypot(*(cz - perch))))
    act, t = unpack(p)
    act[:, cols] = np.clip(act[:, cols], [lo for lo, _ in lims], [hi for _, hi in lims])  # SLSQP's round-off
    x, af = fly_knots(model, res, act, t, rtol=rtol)
    _, c = contact.states(x[-1], af)
    miss = float(math.hypot(c.x - perch[0], c.z - perch[1]))
    d = p[1:].reshape(len(names), nk)
    al = np.arctan2(x[:, 1], x[:, 0])
    T = float(t[-1])
    out = AresResult(status=res.status, success=res.success, cost=res.cost, T=T, t=t, x=x,
                     act=act, defect_max=math.nan, alpha_knots=al, alpha_mid=0.5 * (al[:-1] + al[1:]),
                     V=np.hypot(x[:, 0], x[:, 1]), fixed_config=res.fixed_config, intervals=N,
                     altitude0=res.altitude0, trim=res.trim, stats=dict(res.stats))
    rec = {"method": "Newton steps of a shooting on RK45 flights (the claw's position by forward differences; "
           "the damped least-squares step by SLSQP within the limits and rates): the ruddervator's and the "
           f"throttle's knots from {res.t[k0]:.3f} s and the last interval's length", "claw_miss_before_m": miss0,
           "claw_miss_after_m": miss, "claw_speed_after_m_s": float(math.hypot(c.vx, c.vz)),
           "miss_per_iteration_m": hist, "flights": flights, "T_change_s": float(p[0]),
           "max_change": {n: float(np.max(np.abs(d[i])) * (1.0 if n == "throttle" else 180.0 / math.pi))
                          for i, n in enumerate(names)},
           "max_change_units": "deg (throttle: fraction)"}
    out.stats["shooting"] = rec
    return out, rec


def warm_from_scenario(model: FlightModel, scenario_path: str | Path, intervals: int, *,
                       fixed_config: bool = True) -> AresResult:
    """A starting point from a written schedule (e.g. a shipped perch): its actuator positions at
    ``intervals`` + 1 equally spaced knots over the schedule's time (the last ramp's end) and the states
    the simulator flies with them (free flight). For warm starts, e.g. on another mesh."""
    from ..simulation.scenario import command_schedules, load_scenario
    from ..simulation.simulator import simulate

    sc = load_scenario(scenario_path)
    sched, tp0 = command_schedules(model, sc)
    T = max(c.t_end for c in sc.commands)
    t = np.linspace(0.0, T, intervals + 1)
    from dataclasses import replace

    r = simulate(model, replace(sc, duration=T), rtol=1e-8, atol=1e-8, contact=False, output_rate=200.0)
    x = np.stack([np.interp(t, r.t, r.y[:, i]) for i in range(6)], axis=1)
    act = np.stack([np.interp(t, r.t, r.act[:, j]) for j in range(6)], axis=1)
    V = np.hypot(x[:, 0], x[:, 1])
    al = np.arctan2(x[:, 1], x[:, 0])
    return AresResult(status="from a scenario", success=False, cost=math.nan, T=T, t=t, x=x, act=act,
                      defect_max=math.nan, alpha_knots=al, alpha_mid=0.5 * (al[:-1] + al[1:]), V=V,
                      fixed_config=fixed_config, intervals=intervals, altitude0=sc.altitude0,
                      trim=tp0, stats={"source": str(scenario_path)})


def write_knots(path: str | Path, res: AresResult) -> Path:
    """The collocation's knots of ``res`` (T, states, actuator positions, full precision) and its headline
    numbers as JSON: a stored optimum to start from later (:func:`read_knots`), states included (a written
    schedule re-flown gives the exact table's states, not the smoothed problem's)."""
    import json

    path = Path(path)
    d = {"intervals": res.intervals, "fixed_config": res.fixed_config, "T_s": res.T, "cost": res.cost,
         "status": res.status, "table": res.stats.get("table"), "altitude0_m": res.altitude0,
         "arrival_speed_m_s": res.stats.get("arrival_speed_m_s"),
         "rate_regularization": res.stats.get("rate_regularization"), "perch": res.stats.get("perch"),
         "stall": res.stats.get("stall"), "cost_kind": res.stats.get("cost_kind"),
         "x": res.x.tolist(), "act": res.act.tolist(),
         "t_s": None if np.allclose(res.t, np.linspace(0.0, res.T, res.intervals + 1), rtol=0, atol=1e-12)
         else res.t.tolist()}
    path.write_text(json.dumps(d, indent=None) + "\n")
    return path


def read_knots(path: str | Path) -> AresResult:
    """A stored optimum (:func:`write_knots`) as an AresResult to warm-start from or to project onto the exact
    table (:func:`project_exact`); ``stats['stored']``: the file's headline numbers."""
    import json

    d = json.loads(Path(path).read_text())
    x, act = np.asarray(d["x"], float), np.asarray(d["act"], float)
    N, T = int(d["intervals"]), float(d["T_s"])
    al = np.arctan2(x[:, 1], x[:, 0])
    t = np.linspace(0.0, T, N + 1) if d.get("t_s") is None else np.asarray(d["t_s"], float)  # a corrected schedule's
    return AresResult(status=f"stored ({d['status']})", success=False, cost=float(d["cost"]), T=T,
                      t=t, x=x, act=act, defect_max=math.nan, alpha_knots=al,
                      alpha_mid=0.5 * (al[:-1] + al[1:]), V=np.hypot(x[:, 0], x[:, 1]),
                      fixed_config=bool(d["fixed_config"]), intervals=N, altitude0=float(d["altitude0_m"]),
                      stats={"source": str(path), "stored": {k: v for k, v in d.items() if k not in ("x", "act")},
                             "perch": None if d["perch"] is None else tuple(d["perch"]),
                             "stall": None if d.get("stall") is None else tuple(d["stall"]),  # none from a re-flight
                             "cost_kind": d["cost_kind"], "rate_regularization": d["rate_regularization"],
                             "table": d["table"]})


def dense(res: AresResult) -> dict:
    """The knots as series for figures (degrees for angles)."""
    return {"t": res.t, "x": res.x[:, 4], "altitude": -res.x[:, 5], "V": res.V,
            "alpha_deg": np.degrees(res.alpha_knots), "theta_deg": np.degrees(res.x[:, 3]),
            "act": {n: (res.act[:, j] if n == "throttle" else np.degrees(res.act[:, j]))
                    for j, n in enumerate(ACTUATORS)}}


__all__ = ["AresPerchProblem", "AresResult", "CONTROLS", "dense", "fly_knots", "is_ares_problem",
           "load_ares_problem", "read_knots", "resimulate", "schedule_toml", "shoot_to_perch", "solve_ares_perch",
           "solve_both", "write_knots", "write_schedule_toml"]


# ------------------------------------------------------------------ the pipeline

#: Continuation: the table's corners rounded over these fractions of a cell, then the exact table.
SMOOTHING = (0.05, 0.01, 0.002)


def exact_defect(model: FlightModel, res: AresResult, post_stall: bool = False) -> float:
    """The largest collocation defect of ``res`` recomputed on the EXACT table (the simulator's; with
    ``post_stall`` its blend beyond the table)."""
    f = casadi_rhs(model, post_stall=post_stall)
    N, h = res.intervals, np.diff(res.t)
    X, A = res.x.T, res.act.T
    R = (A[:, 1:] - A[:, :-1]) / h
    F0 = np.asarray(f.map(N)(X[:, :-1], A[:, :-1], R))
    F1 = np.asarray(f.map(N)(X[:, 1:], A[:, 1:], R))
    Xc = 0.5 * (X[:, :-1] + X[:, 1:]) + h / 8 * (F0 - F1)
    Fc = np.asarray(f.map(N)(Xc, 0.5 * (A[:, :-1] + A[:, 1:]), R))
    return float(np.max(np.abs(X[:, 1:] - X[:, :-1] - h / 6 * (F0 + 4 * Fc + F1))))


def project_exact(model: FlightModel, res: AresResult, *, tol: float = 1e-12, post_stall: bool = False) -> AresResult:
    """The schedule of ``res`` (actuator knots and T, held) with the states re-solved on the EXACT table:
    the square system "defects = 0, start = the trim" (Newton steps by IPOPT, no objective), so the
    trajectory satisfies the simulator's dynamics to the collocation's accuracy. The path constraints are
    not re-imposed: :meth:`AresResult.record` reports where the projected path lies (alpha, altitude)."""
    ca = require_casadi()
    f = casadi_rhs(model, with_outputs=True, post_stall=post_stall)
    N, T = res.intervals, res.T
    h = np.diff(res.t)
    h6 = ca.DM(np.tile(h, (6, 1)))
    A = ca.DM(res.act.T)
    R = (A[:, 1:] - A[:, :-1]) / h6
    opti = ca.Opti()
    Xs = opti.variable(6, N + 1)
    X = Xs * _XSCALE[:, None]
    F0, al0, Vk0 = f.map(N)(X[:, :-1], A[:, :-1], R)
    F1, al1, Vk1 = f.map(N)(X[:, 1:], A[:, 1:], R)
    Xc = 0.5 * (X[:, :-1] + X[:, 1:]) + h6 / 8 * (F0 - F1)
    Fc, alc, Vc_sym = f.map(N)(Xc, 0.5 * (A[:, :-1] + A[:, 1:]), R)
    Vk_sym = ca.horzcat(Vk0[:, :1], Vk1)
    defects = (X[:, 1:] - X[:, :-1] - h6 / 6 * (F0 + 4 * Fc + F1)) / _XSCALE[:, None]
    opti.subject_to(ca.vec(defects) == 0)
    opti.subject_to(Xs[:, 0] == res.x[0] / _XSCALE)
    opti.minimize(0)
    opti.set_initial(Xs, res.x.T / _XSCALE[:, None])
    opti.solver("ipopt", {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": tol,
                          "ipopt.constr_viol_tol": tol, "ipopt.max_iter": 200})
    try:
        val = opti.solve().value
    except RuntimeError:
        val = opti.debug.value
    st = opti.stats()
    xv = np.asarray(val(X)).reshape(6, N + 1).T.copy()
    V = np.hypot(xv[:, 0], xv[:, 1])
    out = AresResult(
        status=res.status, success=res.success,
        cost=math.nan, T=T,
        t=res.t.copy(), x=xv, act=res.act.copy(), defect_max=0.0,
        alpha_knots=np.concatenate([np.asarray(val(al0)).ravel()[:1], np.asarray(val(al1)).ravel()]),
        alpha_mid=np.asarray(val(alc)).ravel(), V=V, fixed_config=res.fixed_config, intervals=N,
        altitude0=res.altitude0, trim=res.trim,
        stats={**res.stats, "final_speed_m_s": float(V[-1]), "table": "exact (multilinear): the smoothed "
               f"optimum's schedule with the states re-solved ({st.get('return_status', 'unknown')}, "
               f"{int(st.get('iter_count', -1))} iterations)", "smoothed_final_speed_m_s": res.final_speed,
               "smoothed_cost": res.cost, "smoothed_table": res.stats["table"]})
    out.defect_max = exact_defect(model, out, post_stall)
    # the cost on the projected states: the arrival speed (the claw's at a perch) or the stall distance
    speed = float(V[-1])
    if res.stats.get("perch") is not None:
        from .ares_rhs import model_constants

        cx, cz, cvx, cvz = claw_state(model_constants(model), claw_point(model), xv[-1], res.act[-1, 1],
                                      res.act[-1, 2], math.cos, math.sin)
        speed = math.hypot(cvx, cvz)
        out.stats["claw_miss_m"] = math.hypot(cx - res.stats["perch"][0], cz - res.stats["perch"][1])
    a_s, ws = res.stats["stall"]
    Vk = np.asarray(val(Vk_sym)).ravel()
    Vm = np.asarray(val(Vc_sym)).ravel()
    g = _past_stall(np, Vk, out.alpha_knots, a_s, ws)
    gm = _past_stall(np, Vm, out.alpha_mid, a_s, ws)
    sd = float(np.sum(h / 6 * (g[:-1] + 4 * gm + g[1:])))
    out.stats.update({"arrival_speed_m_s": speed, "stall_distance_m": sd})
    out.cost = (sd if res.stats.get("cost_kind") == "stall-distance" else speed) + res.stats["rate_regularization"]
    return out


def solve_continued(model: FlightModel, problem: AresPerchProblem, *, fixed_config: bool,
                    intervals: int | None = None, warm: AresResult | None = None, smoothing=SMOOTHING,
                    max_iter: int = 1000, polish: bool = True) -> tuple[AresResult, list]:
    """Solve on the smoothed tables of ``smoothing`` in turn (each warm-started from the last), then move
    the last optimum onto the exact table. IPOPT on the exact table itself stalls at its kinks
    (Error_In_Step_Computation or the iteration limit, tried), hence the continuation. The move: with a
    perch (final equality constraints) a **polish**, every constraint of the problem on the exact table
    and the schedule's squared distance from the smoothed optimum's as the objective (so the perch is
    reached on the simulator's dynamics); if that fails, or without a perch, the **projection**
    (:func:`project_exact`: the schedule held, the states re-solved). Returns (result, the stages' records)."""
    stages, res = [], warm
    for e in smoothing:
        res = solve_ares_perch(model, problem, fixed_config=fixed_config, intervals=intervals, warm=res,
                               smooth_eps=e, max_iter=max_iter, tol=1e-8)
        stages.append({"table": res.stats["table"], "status": res.status, "iterations": res.stats["iterations"],
                       "cost": res.cost, "wall_s": res.stats["wall_s"], "cpu_s": res.stats["cpu_s"]})
    ex = None
    if problem.perch_dx is not None and polish:
        pol = solve_ares_perch(model, problem, fixed_config=fixed_config, intervals=intervals, warm=res,
                               anchor=res, max_iter=60, tol=1e-10)
        pol.defect_max = exact_defect(model, pol, problem.post_stall)
        stages.append({"table": "exact (polish)", "status": pol.status, "iterations": pol.stats["iterations"],
                       "cost": pol.cost, "wall_s": pol.stats["wall_s"], "cpu_s": pol.stats["cpu_s"],
                       "defect_max": pol.defect_max})
        if pol.success or pol.defect_max < 1e-8:
            pol.status, pol.success = res.status, res.success and (pol.success or pol.defect_max < 1e-8)
            pol.stats.update({"table": f"exact (multilinear{', post-stall blend' if problem.post_stall else ''}): "
                              f"the smoothed optimum polished ({stages[-1]['status']}, {stages[-1]['iterations']} "
                              "iterations)", "smoothed_cost": res.cost, "smoothed_table": res.stats["table"],
                              "iterations": res.stats["iterations"]})
            ex = pol
    if ex is None:
        ex = project_exact(model, res, post_stall=problem.post_stall)
        stages.append({"table": "exact", "projection": ex.stats["table"], "cost": ex.cost,
                       "defect_max": ex.defect_max})
    ex.stats["stages"] = stages
    ex.stats["iterations_total"] = int(sum(s.get("iterations", 0) for s in stages))
    ex.stats["wall_s_total"] = float(sum(s.get("wall_s", 0.0) for s in stages))
    return ex, stages


def optimize_ares(model: FlightModel, problem: AresPerchProblem, *, intervals: int | None = None,
                  fixed_only: bool = False, out: str | Path | None = None, smoothing=None,
                  resim: bool = True, polish: bool = True, tracker: bool = True, shoot: bool = True
                  ) -> tuple[dict, dict]:
    """``perchlink optimize perch ares``: the frozen configuration's perch, then (unless ``fixed_only``)
    the morphing perch warm-started from it; each written as a scenario (``out``: the morphing one, or
    the frozen one with ``fixed_only``; the other beside it as ``<stem>_frozen.toml``; without ``out``
    in a temporary folder) and re-flown by the simulator. With a perch, a schedule whose claw misses it open
    loop (5 cm, 2 m/s at T) is corrected onto the RK45 flights (``shoot``: :func:`shoot_to_perch`), written
    again and flown again (``reached_by`` says so); if it still misses, the TVLQR tracker flies the optimum.
    ``chain_intervals``: the frozen solve goes coarse to fine over these meshes before the problem's.
    Returns (record, {name: AresResult})."""
    import tempfile

    from ..simulation.scenario import load_scenario, resolve_scenario

    smoothing = smoothing or problem.smoothing or SMOOTHING
    sc = load_scenario(resolve_scenario(problem.start_scenario))
    rec = {"problem": problem.name, "method": "direct collocation (Hermite-Simpson, first-order-hold actuator "
           "positions), CasADi + IPOPT over the simulator's right-hand side; continuation on the table's "
           f"corners ({', '.join(f'{e:g}' for e in smoothing)} cells) then the exact table",
           "start": f"'{sc.name}' trim at {sc.altitude0:g} m", "corridor_m": problem.corridor_m,
           "cost_kind": problem.cost, "results": {}, "notes": []}
    if problem.perch_dx is not None:
        rec["perch"] = {"dx_m": problem.perch_dx, "dh_m": problem.perch_dh,
                        "claw_speed_max_m_s": problem.claw_speed_max,
                        "alpha_range_deg": [None if v is None else math.degrees(v)
                                            for v in (problem.alpha_min, problem.alpha_max)]}
    results = {}
    N = int(intervals or problem.intervals)
    warm, stages = None, smoothing
    if problem.coarse_intervals and problem.coarse_intervals < N and len(smoothing) > 1:
        # coarse to fine: the first smoothed stage on the coarse mesh, the rest on the fine one from it
        warm = solve_ares_perch(model, problem, fixed_config=True, intervals=problem.coarse_intervals,
                                smooth_eps=smoothing[0], max_iter=1000, tol=1e-8)
        stages = smoothing[1:]
    chain = [warm] if warm is not None else []
    for c in (problem.chain_intervals if warm is not None else ()):  # then each finer mesh in turn, to N
        if c < N:
            chain.append(solve_ares_perch(model, problem, fixed_config=True, intervals=c, warm=chain[-1],
                                          smooth_eps=smoothing[-1], max_iter=1000, tol=1e-8))
    warm = chain[-1] if chain else None
    frozen, _ = solve_continued(model, problem, fixed_config=True, intervals=N, smoothing=stages, warm=warm,
                                polish=polish)
    for w in reversed(chain):
        frozen.stats["stages"].insert(0, {"table": w.stats["table"], "intervals": w.intervals,
                                          "status": w.status, "iterations": w.stats["iterations"],
                                          "cost": w.cost, "wall_s": w.stats["wall_s"], "cpu_s": w.stats["cpu_s"]})
        frozen.stats["iterations_total"] += w.stats["iterations"]
        frozen.stats["wall_s_total"] += w.stats["wall_s"]
    results["frozen"] = frozen
    if not fixed_only:
        morph, _ = solve_continued(model, problem, fixed_config=False, intervals=N, warm=frozen,
                                   smoothing=smoothing[-1:], polish=polish)
        results["morphing"] = morph
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory()
        base = Path(tmp.name) / f"{problem.name}_perch.toml"
    else:
        base = Path(out)
    for name, r in results.items():
        d = r.record()
        d["success_or_feasible"] = bool(r.success or r.defect_max < 1e-6)
        tb = table_bounds(model)["alpha"]
        amax = max(r.alpha_knots.max(), r.alpha_mid.max())
        if problem.post_stall:
            rec["notes"].append(f"{name}: alpha {math.degrees(min(r.alpha_knots.min(), r.alpha_mid.min())):.1f} .. "
                                f"{math.degrees(amax):.1f} deg (knots and midpoints; the table: "
                                f"{math.degrees(tb[0]):.0f} .. {math.degrees(tb[1]):.0f} deg, the post-stall blend "
                                "beyond it)")
        elif amax > tb[1] + 1e-9 or min(r.alpha_knots.min(), r.alpha_mid.min()) < tb[0] - 1e-9:
            rec["notes"].append(f"{name}: the angle of attack leaves the table (peak {math.degrees(amax):.3f} deg): "
                                "the post-stall blend is in use there")
        alt = -r.x[:, 5] - r.altitude0
        if problem.corridor_m is not None and np.max(np.abs(alt)) > problem.corridor_m + 1e-9:
            rec["notes"].append(f"{name}: the exact-table path leaves the +-{problem.corridor_m:g} m corridor "
                                f"({alt.min():+.3f} .. {alt.max():+.3f} m)")
        if not r.success:
            rec["notes"].append(f"{name}: IPOPT ended with {r.status} on the {r.stats['table']} table; max defect on "
                                f"the exact table {r.defect_max:.1e}")
        main = (name == "morphing") or fixed_only
        p = base if main else base.with_name(base.stem + "_frozen.toml")
        write_schedule_toml(p, r, problem)
        if out is not None:
            d["schedule_file"] = str(p)
        if resim:
            d["resimulated"] = rs = resimulate(model, p, r)
            if r.stats.get("perch") is not None:
                d["reached_by"] = "open loop" if rs["reached_perch"] else None
                if not rs["reached_perch"] and shoot:  # correct the schedule onto RK45 flights, write, fly it again
                    sr, d["shooting"] = shoot_to_perch(model, r, problem)
                    write_schedule_toml(p, sr, problem)
                    d["resimulated_uncorrected"] = rs
                    d["resimulated"] = rs = resimulate(model, p, sr)
                    if rs["reached_perch"]:
                        d["reached_by"] = "open loop (the schedule shooting-corrected)"
                if not rs["reached_perch"] and tracker:  # the open loop misses 5 cm / 2 m/s: track the optimum
                    from .ares_tracking import AresTracker

                    trk = AresTracker(model, r)
                    d["tracker"] = trk.fly()
                    d["tracker"]["riccati_evaluations"] = trk.riccati_evaluations
                    d["reached_by"] = "TVLQR tracker" if d["tracker"]["reached_perch"] else "neither"
        rec["results"][name] = d
    if "morphing" in results:
        mc, fc = results["morphing"].cost, results["frozen"].cost
        # the claim "no worse" is about the problem IPOPT solved (the smoothed table's: the frozen optimum is
        # feasible there); the exact-table costs come from a polish or a projection, which move the final state
        # by more than the optima differ when the cost is flat (docs/optimize.md), so they are reported beside
        ms, fs = (results[k].stats.get("smoothed_cost", results[k].cost) for k in ("morphing", "frozen"))
        rec["comparison"] = {"morphing_cost": ms, "frozen_cost": fs, "morphing_no_worse": bool(ms <= fs + 1e-9),
                             "cost_table": "smoothed (the optimization's own)",
                             "morphing_cost_exact": mc, "frozen_cost_exact": fc,
                             "exact_how": {k: results[k].stats.get("table") for k in ("morphing", "frozen")},
                             "gain_m_s": results["frozen"].final_speed - results["morphing"].final_speed,
                             "arrival_gain_m_s": (rec["results"]["frozen"]["arrival_speed_m_s"]
                                                  - rec["results"]["morphing"]["arrival_speed_m_s"])}
    if tmp is not None:
        tmp.cleanup()
    return rec, results

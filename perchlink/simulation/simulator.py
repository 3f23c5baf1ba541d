"""The nonlinear 3-DOF simulator: one right-hand side (``FlightModel.derivatives``), two integrators.

* :func:`simulate` — batch: RK45 (Dormand-Prince 5(4), dense output; :mod:`.dopri`, or scipy's
  ``solve_ivp`` on request) with the actuators' exact rate-limited paths as functions of time.
* :class:`FlightCore` — fixed-step RK4 for the real-time loop (SITL, lockstep, model replay):
  commands change between steps, actuators advance by the same rate-limit rule.

Both produce the same ``/sim/state`` records (:func:`state_record`).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from ..dynamics.actuators import ActuatorPaths, PiecewiseLinear, advance, rate_limited_path
from ..dynamics.contact import Contact, ContactMonitor
from ..dynamics.model import ACTUATORS, STATE, FlightModel, Loads
from ..dynamics.trim import TrimPoint
from ..errors import InputError
from .dopri import dopri45
from .scenario import Scenario, command_schedules


def trim_state(tp: TrimPoint, altitude: float = 100.0, wind: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Rigid-body state (u, w, q, theta, x, z) of a trim point; z down, so z = -altitude. ``u, w`` are
    the body components of the velocity over the ground: the trim's airspeed plus the ``wind`` (earth x,
    z; the air's velocity), so that the aircraft starts trimmed relative to the air it flies in."""
    ct, st = math.cos(tp.theta), math.sin(tp.theta)
    wx, wz = wind
    return np.array([tp.V * math.cos(tp.alpha) + wx * ct - wz * st, tp.V * math.sin(tp.alpha) + wx * st + wz * ct,
                     0.0, tp.theta, 0.0, -altitude])


_CMD_KEYS = tuple(n + "_cmd" for n in ACTUATORS)


def state_record(t: float, y, act, cmd, loads: Loads, mass: tuple[float, float, float, float]) -> dict:
    """The ``/sim/state`` payload: truth state, actuators (commanded and actual), loads, mass."""
    u, w, q, theta, x, z = map(float, y)
    rec = {"t": float(t), "u": u, "w": w, "q": q, "theta": theta, "x": x, "z": z, "altitude": -z,
           "V": loads.V, "alpha": loads.alpha, "gamma": theta - loads.alpha}
    for n, nc, a, c in zip(ACTUATORS, _CMD_KEYS, act, cmd):
        rec[n] = float(a)
        rec[nc] = float(c)
    rec.update({"CL": loads.CL, "CD": loads.CD, "Cm": loads.Cm, "fx": loads.fx, "fz": loads.fz,
                "my": loads.my, "thrust": loads.thrust, "mass": mass[0], "x_cg": mass[1], "z_cg": mass[2],
                "iy": mass[3]})
    return rec


class SimResult:
    """A batch run sampled at the scenario's output rate. ``records`` (the ``/sim/state`` payloads,
    with loads) are computed on first use: integration alone is what the hot path pays for."""

    def __init__(self, t, y, act, cmd, trim0, scenario, events, nfev, model, paths, monitor=None, stopped=None):
        self.t, self.y, self.act, self.cmd = t, y, act, cmd
        self.trim0, self.scenario, self.events, self.nfev = trim0, scenario, events, nfev
        self._model, self._paths, self._records = model, paths, None
        #: The run's ContactMonitor (None without ground and perch); why the run ended early (or None).
        self.monitor, self.stopped = monitor, stopped

    @property
    def contact_events(self) -> list[dict]:
        """Touchdown, lift-off, perch capture or miss, crash and rest events (dicts, SI, pitch in degrees)."""
        return [] if self.monitor is None else list(self.monitor.events)

    def contact_summary(self) -> dict:
        """What the simulate summary says about the ground and the perch."""
        mon = self.monitor
        if mon is None:
            return {"ground_altitude_m": None, "contact_events": [], "landed": None, "stopped": self.stopped}
        c = mon.contact
        out = {"ground_altitude_m": c.ground, "contact_events": self.contact_events, "landed": mon.state,
               "stopped": self.stopped}
        if c.perch is not None:
            captured = c.grasp is not None
            # a miss: the closest approach over every sample (the monitor only looks within reach)
            closest = mon.closest if captured else c.closest_approach(self.t, self.y, self.act)
            out["perch"] = {"x_m": c.perch.x, "altitude_m": c.perch.altitude, "kind": c.perch.kind,
                            "captured": captured, "closest": closest}
        return out

    @property
    def records(self) -> list[dict]:
        if self._records is None:
            # All samples at once: the actuators as paths.at() gives them (the same floats) and the loads of
            # FlightModel.loads_many (the scalar loads to ~1e-15), the mass of the model's shape cache.
            m, out = self._model, []
            # loads_many is FlightModel._rhs on arrays: another model class (coefficients), or one with its own
            # right-hand side, gets its derivatives() per sample
            if not (isinstance(m, FlightModel) and type(m)._rhs is FlightModel._rhs):
                for k, tk in enumerate(self.t):
                    p, r = self._paths.at(tk)
                    _, loads = m.derivatives(tk, self.y[k], p, r)
                    out.append(state_record(tk, self.y[k], p, self.cmd[k], loads, m.mass(dict(zip(ACTUATORS, p)))))
                self._records = out
                return out
            P, Rt = _paths_at_many(self._paths, self.t)
            shapes: dict = {}
            loads = m.loads_many(self.t, self.y, P, Rt, shapes)
            for tk, yk, pk, ck, lk in zip(self.t.tolist(), self.y.tolist(), P.tolist(), self.cmd.tolist(), loads):
                sv = shapes.get((pk[1], pk[2])) or shapes.setdefault((pk[1], pk[2]), m._shape_terms(pk[1], pk[2]))
                out.append(state_record(tk, yk, pk, ck, lk, sv[5]))
            self._records = out
        return self._records

    def column(self, name: str) -> np.ndarray:
        if name in STATE:
            return self.y[:, STATE.index(name)]
        if name in ACTUATORS:
            return self.act[:, ACTUATORS.index(name)]
        return np.array([r[name] for r in self.records])


def _paths_at_many(paths: ActuatorPaths, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`ActuatorPaths.at` at every time of ``t`` (same knot choice, same arithmetic): (n, 6) each."""
    t = np.asarray(t, dtype=float)
    last = len(paths.t) - 1
    i = np.searchsorted(paths.t, t, side="right") - 1
    inside = (i >= 0) & (i < last)
    j = np.clip(i, 0, max(last - 1, 0))
    if last == 0:
        return np.repeat(paths.p[:1], len(t), axis=0), np.zeros((len(t), paths.p.shape[1]))
    S = np.where(inside[:, None], paths.slope[j], 0.0)
    P = np.where(inside[:, None], paths.p[j] + S * (t - paths.t[j])[:, None],
                 np.where((i < 0)[:, None], paths.p[0], paths.p[-1]))
    return P, S


#: Longest RK45 step, s: |h lambda| stays inside RK45's stability region for the short period.
MAX_STEP = 0.1
#: Absolute tolerances per state (u, w, q, theta, x, z) for ``atol = 1``: SI units, scaled by ``atol``.
ATOL_SCALE = np.array([10.0, 10.0, 1.0, 0.1, 1000.0, 1000.0])


def scenario_contact(model: FlightModel, scenario: Scenario | None) -> Contact | None:
    """The ground and perch of a scenario for this aircraft (None: neither). Without a scenario: the
    ground at altitude 0 (the field)."""
    ground = 0.0 if scenario is None else scenario.ground
    perch = None if scenario is None else scenario.perch
    if ground is None and perch is None:
        return None
    return Contact(model.aircraft, ground=ground, perch=perch)


def with_contact(model: FlightModel, contact: Contact | None) -> FlightModel:
    """A shallow copy of ``model`` whose right-hand side includes ``contact`` (the model itself if None)."""
    if contact is None:
        return model
    m = copy.copy(model)
    m.contact = contact
    return m


def simulate(model: FlightModel, scenario: Scenario, *, rtol: float = 1e-6, atol: float = 1e-6,
             output_rate: float | None = None, y0: np.ndarray | None = None,
             schedules: dict[str, PiecewiseLinear] | None = None, integrator: str = "dopri",
             contact: Contact | None | bool = True, act0: dict[str, float] | None = None,
             path_terms: bool = True) -> SimResult:
    """Fly a scenario open-loop: Eqs. (5)-(10) integrated by RK45 from its initial trim.

    ``integrator``: ``"dopri"`` (default), the float-level Dormand-Prince 5(4) of
    :mod:`perchlink.simulation.dopri`, which takes scipy's RK45 steps without its per-step numpy
    overhead; ``"scipy"``: ``solve_ivp(method="RK45")`` itself (same tolerances, same right-hand side).

    ``contact``: True (default): the scenario's ground and perch (:func:`scenario_contact`); a
    :class:`~perchlink.dynamics.contact.Contact`; or False/None for free flight. With contact a
    :class:`~perchlink.dynamics.contact.ContactMonitor` checks every output sample (a run that stays
    clear of the ground and the perch is the free run, to the bit): a perch capture restarts the
    integration there with the grasp closed, and a crash ends the run at the impact (the last sample is
    the state at the crossing) unless ``scenario.stop_at_crash`` is false. The model passed in is not
    changed (a copy carries the contact).

    ``act0``: actuator positions at t = 0 (SI) that differ from the initial trim's (e.g. the throttle
    of an aircraft started on the ground with ``y0``); from there they follow the schedules at their rates.

    ``path_terms``: the actuator paths are known before the flight, so the right-hand side's morph-dependent
    terms are computed per piece of them (``FlightModel.along``: the same right-hand side to ~1e-15, faster
    while morphing); False: the direct right-hand side at every call.
    """
    sched, tp0 = command_schedules(model, scenario) if schedules is None else (schedules, None)
    if tp0 is None:
        from .scenario import initial_trim

        tp0 = initial_trim(model, scenario)
    y0 = trim_state(tp0, scenario.altitude0, model.env.wind(0.0)) if y0 is None else np.asarray(y0, float)
    T = scenario.duration
    acts = model.aircraft.actuators
    start = {n: tp0.config[n] if n in tp0.config else sched[n](0.0) for n in ACTUATORS}
    start.update(act0 or {})
    paths = ActuatorPaths(ACTUATORS, [rate_limited_path(sched[n], start[n], acts[n].rate, 0.0, T)
                                      for n in ACTUATORS])

    if contact is True:
        contact = scenario_contact(model, scenario)
    contact = contact or None
    model = with_contact(model, contact)
    rhs, at = model.rhs, paths.at_list

    def f(t, y):
        p, r = at(t)
        return rhs(t, y, p, r)

    if path_terms and isinstance(model, FlightModel) and type(model)._rhs is FlightModel._rhs:
        f = model.along(paths).rhs

    rate = output_rate or scenario.output_rate
    t_eval = np.linspace(0.0, T, int(round(T * rate)) + 1)
    if integrator not in ("dopri", "scipy"):
        raise InputError(f"unknown integrator '{integrator}' (dopri, scipy)")

    def solve(t0: float, t1: float, ya: list[float], te: np.ndarray):
        # The actuator corners are kinks, not jumps, in the right-hand side, and the step is bounded by the
        # short period's stability limit anyway (|h lambda| < ~3): longer trial steps only get rejected,
        # after evaluating wild stage states (and counting spurious out-of-table look-ups).
        first = min(0.01, (t1 - t0) / 100, T / 100)
        if integrator == "dopri":
            sol = dopri45(f, (t0, t1), ya, t_eval=te, rtol=rtol, atol=(atol * ATOL_SCALE).tolist(),
                          first_step=first, max_step=MAX_STEP)
        else:
            from scipy.integrate import solve_ivp  # imported when asked for: ~0.5 s of a command's start-up

            sol = solve_ivp(lambda t, y: f(t, y.tolist()), (t0, t1), np.array(ya), method="RK45", t_eval=te,
                            rtol=rtol, atol=atol * ATOL_SCALE, first_step=first, max_step=MAX_STEP)
        if sol.status < 0:
            raise InputError(f"integration failed at t = {sol.t[-1]:.3f} s: {sol.message}", file=scenario.source)
        return sol

    monitor, stopped = None, None
    if contact is None:  # one solve over the whole run
        sol = solve(0.0, T, y0.tolist(), t_eval)
        nfev = sol.nfev
        t, Y = sol.t, sol.y.T
    else:
        def propagate(t0: float, ya: list[float], t1: float) -> list[float]:
            return ya if t1 <= t0 else solve(t0, t1, ya, np.array([t1])).y[:, -1].tolist()

        monitor = ContactMonitor(contact, propagate)
        t, Y, nfev, stopped = _solve_with_contact(solve, monitor, at, t_eval, y0.tolist(), T,
                                                  scenario.stop_at_crash)
    A = np.stack([np.interp(t, paths.t, paths.p[:, k]) for k in range(len(ACTUATORS))], axis=1)
    C = np.stack([np.interp(t, sched[n].t, sched[n].v) if len(sched[n].t) > 1 else np.full(len(t), sched[n].v[0])
                  for n in ACTUATORS], axis=1)
    events = [(0.0, "phase", f"start: trim at alpha {math.degrees(tp0.alpha):.2f} deg, V {tp0.V:.2f} m/s")]
    if scenario.maneuver:
        events += [(scenario.maneuver.t_start, "phase", "maneuver start"),
                   (scenario.maneuver.t_end, "phase", "maneuver end")]
    for c in scenario.commands:
        events.append((c.t_start, "command", f"{c.kind} on {c.actuator}"))
    if monitor is not None:
        events += [(e["t"], e["kind"], e["text"], {k: v for k, v in e.items() if k not in ("t", "kind", "text")})
                   for e in monitor.events]
    if stopped:
        events.append((float(t[-1]), "phase", f"run stopped: {stopped}"))
    events.sort(key=lambda e: e[0])
    return SimResult(t, Y, A, C, tp0, scenario, events, nfev, model, paths, monitor, stopped)


def _solve_with_contact(solve, monitor: ContactMonitor, at, t_eval: np.ndarray, y0: list[float], T: float,
                        stop_at_crash: bool):
    """Integrate to the end, the monitor watching every output sample (the samples far from the ground
    and the perch found so at once, vectorized); a perch capture restarts the integration there, a crash
    ends it: (t, Y, nfev, why it stopped)."""
    ts, ys = [np.array([0.0])], [np.array([y0], float)]
    monitor.observe(0.0, y0, at(0.0)[0])
    nfev, stopped = 0, None
    k = 0  # index into t_eval of the last sample taken
    ta, ya = 0.0, list(y0)
    n = len(t_eval)
    while k < n - 1 and stopped is None:
        kb = n - 1  # to the end, or to the next capture (a run that stays clear is the free run's solve)
        sol = solve(ta, float(t_eval[kb]), ya, t_eval[k + 1:kb + 1])
        nfev += sol.nfev
        tp, Yp = sol.t, sol.y.T
        far = monitor.far_mask(Yp)
        j0 = len(tp) if far.all() else int(np.argmin(far))  # the samples before j0 are far from everything
        if j0 > 0:
            monitor.skip(float(tp[j0 - 1]), Yp[j0 - 1], at(float(tp[j0 - 1]))[0])
        taken, restart = j0, False
        for j in range(j0, len(tp)):
            tj, yj = float(tp[j]), Yp[j].tolist()
            evs = monitor.observe(tj, yj, at(tj)[0])
            crash = next((e for e in evs if e["kind"] == "crash"), None)
            if crash is not None and stop_at_crash:
                # the run ends at the impact: the state at the crossing is the last sample
                tc, yc = monitor.crash_state
                ts.append(tp[:taken])
                ys.append(Yp[:taken])
                if tc > (tp[taken - 1] if taken else ta):
                    ts.append(np.array([tc]))
                    ys.append(np.array([yc]))
                stopped = (f"crash at t = {crash['t']:.3f} s ({crash['point']}, impact "
                           f"{crash['impact_speed_m_s']:.2f} m/s)")
                break
            taken = j + 1
            if any(e["kind"] == "perch" for e in evs):  # the grasp closed: the dynamics change here
                restart = True
                break
        if stopped is not None:
            break
        ts.append(tp[:taken])
        ys.append(Yp[:taken])
        k += taken
        ta, ya = float(ts[-1][-1]) if taken else ta, (Yp[taken - 1].tolist() if taken else ya)
        if not restart and k < kb:  # the solver stopped short of the piece
            break
    return np.concatenate(ts), np.concatenate(ys), nfev, stopped


#: Actuator rates of a step in which nothing moves (shared, never changed in place).
_ZEROS = [0.0] * len(ACTUATORS)


class FlightCore:
    """Fixed-step RK4 around the same right-hand side, for real-time and lockstep loops.

    Commands are held between steps; actuators move toward them at their rate limits. ``step()``
    advances one physics step of ``dt`` seconds.

    The state, actuator positions and rates are kept as lists of floats inside (``y``, ``act`` and
    ``_rate`` give read-only arrays, built when asked; assigning them replaces the state). ``cmd``,
    ``rate``, ``lo`` and ``hi`` are plain arrays that callers may change in place.

    :attr:`loads` (and :meth:`record`) evaluate the right-hand side at the end of the step; the next
    step's first RK4 stage is that same evaluation (same time, state, actuators, and the same values
    of the actuator rates the model reads: ``model.act_rate_used``), so it is reused rather than
    repeated: an RK4 step costs four evaluations whether or not the loads are asked for.

    :meth:`lookahead` computes the next steps without taking them; :meth:`adopt` takes them when they
    are due and their inputs have not changed (a lockstep loop steps ahead while it waits).
    """

    def __init__(self, model: FlightModel, tp: TrimPoint, *, altitude: float = 100.0, rate_hz: float = 250.0,
                 y0: np.ndarray | None = None, t0: float = 0.0):
        self.model = model
        self.dt = 1.0 / rate_hz
        self.t0 = self.t = t0
        self._rate = np.zeros(len(ACTUATORS))
        self.y = trim_state(tp, altitude, model.env.wind(t0)) if y0 is None else y0
        self.act = [tp.config[n] for n in ACTUATORS]
        self.cmd = self.act.copy()
        acts = model.aircraft.actuators
        self.rate = np.array([acts[n].rate for n in ACTUATORS])
        self.lo = np.array([acts[n].min for n in ACTUATORS])
        self.hi = np.array([acts[n].max for n in ACTUATORS])
        self.index = {n: k for k, n in enumerate(ACTUATORS)}
        self.steps = 0
        used = getattr(model, "act_rate_used", None)
        self._rates_read = tuple(range(len(ACTUATORS))) if used is None else tuple(used)
        # a subclass that moves the actuators its own way (``_act_at``) bypasses the inline rate limit
        self._own_actuators = type(self)._act_at is FlightCore._act_at
        #: The last end-of-step evaluation: (t, y list, act list, rate list, dy, loads or None).
        self._end = None
        self._mass_act, self._mass_val = None, None
        self.evaluations = 0  # right-hand-side evaluations so far (reused ones not counted)

    # ------------------------------------------------------------------ state as arrays, lists inside
    @staticmethod
    def _frozen(v: list[float]) -> np.ndarray:
        a = np.array(v)
        a.flags.writeable = False  # a write into a copy would be lost: assign the whole vector instead
        return a

    @property
    def y(self) -> np.ndarray:
        """The rigid-body state (u, w, q, theta, x, z), read-only; assign a new vector to change it."""
        a = self._y_arr
        if a is None:
            a = self._y_arr = self._frozen(self._y)
        return a

    @y.setter
    def y(self, v) -> None:
        self._y = [float(x) for x in v]
        self._y_arr = None

    @property
    def y_list(self) -> list[float]:
        """The state as a list of floats (no array built; do not change it in place)."""
        return self._y

    @property
    def act(self) -> np.ndarray:
        """Actuator positions (ACTUATORS order), read-only; assign a new vector to change them."""
        a = self._act_arr
        if a is None:
            a = self._act_arr = self._frozen(self._act)
        return a

    @act.setter
    def act(self, v) -> None:
        self._act = [float(x) for x in v]
        self._act_arr = None

    @property
    def act_list(self) -> list[float]:
        return self._act

    @property
    def _rate(self) -> np.ndarray:
        """Actuator rates over the last half step (rad/s, 1/s), read-only."""
        return self._frozen(self._rate_l1)

    @_rate.setter
    def _rate(self, v) -> None:
        self._rate_l1 = [float(x) for x in v]

    def set_command(self, name: str, value: float) -> None:
        """Command one actuator (SI: rad, throttle 0..1). Out of range or not finite: InputError, no change."""
        if name not in self.index:
            raise InputError(f"unknown actuator '{name}' (known: {', '.join(ACTUATORS)})")
        k = self.index[name]
        if not math.isfinite(value):
            raise InputError(f"{name}: command is not finite ({value})")
        if value < self.lo[k] - 1e-9 or value > self.hi[k] + 1e-9:
            raise InputError(f"{name}: command {value:.4g} outside [{self.lo[k]:.4g}, {self.hi[k]:.4g}]")
        self.cmd[k] = value

    def _act_at(self, h: float) -> list[float]:
        return [advance(p, c, r, h) for p, c, r in zip(self._act_l, self._cmd_l, self._rate_l)]

    # ------------------------------------------------------------------ the end-of-step evaluation
    def _end_eval(self, want_loads: bool):
        """(dy, loads) of the right-hand side at the current time, state, actuators and rates, cached."""
        e = self._end
        y, a, r = self._y, self._act, self._rate_l1
        if e is None or e[0] != self.t or e[1] is not y or e[2] is not a or e[3] != r \
                or (want_loads and e[5] is None):
            dy, loads = self.model._rhs(self.t, y, a, r, want_loads)
            self.evaluations += 1
            self._end = e = (self.t, y, a, r, dy, loads)
        return e[4], e[5]

    @property
    def loads(self) -> Loads:
        """Loads at the end of the last step (the current state, actuators and rates)."""
        return self._end_eval(True)[1]

    def step(self) -> None:
        dt, t = self.dt, self.t
        y = self._y
        self._act_l = a0 = self._act
        self._cmd_l = cmd = self.cmd.tolist()
        self._rate_l = rate = self.rate.tolist()  # the SITL sets rate limits at run time
        hd = 0.5 * dt
        if not self._own_actuators:  # a subclass's actuator paths
            am, a1 = [float(v) for v in self._act_at(hd)], [float(v) for v in self._act_at(dt)]
            r0 = [(m - a) / hd for m, a in zip(am, a0)]
            r1 = [(b - m) / hd for b, m in zip(a1, am)]
        elif a0 == cmd:  # every actuator at its command: advance() keeps it there, rates 0
            am = a1 = cmd
            r0 = r1 = _ZEROS
        else:  # advance() inline; an actuator at its command stays (rate 0)
            am, a1, r0, r1 = [], [], [], []
            for p, c, rt in zip(a0, cmd, rate):
                if p == c:  # advance() returns the command
                    am.append(c)
                    a1.append(c)
                    r0.append(0.0)
                    r1.append(0.0)
                    continue
                m, b = advance(p, c, rt, hd), advance(p, c, rt, dt)
                am.append(m)
                a1.append(b)
                r0.append((m - p) / hd)
                r1.append((b - m) / hd)
        f = self.model._rhs
        e = self._end
        if e is not None and e[0] == t and e[1] is y and e[2] is a0 and all(e[3][i] == r0[i] for i in self._rates_read):
            k1 = e[4]  # the end-of-step evaluation of the previous step: same arguments as far as the model reads
        else:
            k1 = f(t, y, a0, r0, False)[0]
            self.evaluations += 1
        # the RK4 stages written out for the six states (the same sums as zip comprehensions, fewer calls)
        y0, y1, y2, y3, y4, y5 = y
        d0, d1, d2, d3, d4, d5 = k1
        k2 = f(t + hd, [y0 + hd * d0, y1 + hd * d1, y2 + hd * d2, y3 + hd * d3, y4 + hd * d4, y5 + hd * d5],
               am, r0, False)[0]
        e0, e1, e2, e3, e4, e5 = k2
        k3 = f(t + hd, [y0 + hd * e0, y1 + hd * e1, y2 + hd * e2, y3 + hd * e3, y4 + hd * e4, y5 + hd * e5],
               am, r1, False)[0]
        g0, g1, g2, g3, g4, g5 = k3
        h0, h1, h2, h3, h4, h5 = f(t + dt, [y0 + dt * g0, y1 + dt * g1, y2 + dt * g2, y3 + dt * g3, y4 + dt * g4,
                                            y5 + dt * g5], a1, r1, False)[0]
        self.evaluations += 3
        d6 = dt / 6.0
        self._y = [y0 + d6 * (d0 + 2 * e0 + 2 * g0 + h0), y1 + d6 * (d1 + 2 * e1 + 2 * g1 + h1),
                   y2 + d6 * (d2 + 2 * e2 + 2 * g2 + h2), y3 + d6 * (d3 + 2 * e3 + 2 * g3 + h3),
                   y4 + d6 * (d4 + 2 * e4 + 2 * g4 + h4), y5 + d6 * (d5 + 2 * e5 + 2 * g5 + h5)]
        self._act = a1
        self._y_arr = self._act_arr = None
        self._rate_l1 = r1
        self.steps += 1
        self.t = self.t0 + self.steps * dt  # on the step grid, no accumulated rounding

    # ------------------------------------------------------------------ stepping ahead
    def lookahead(self, n: int = 1):
        """The next ``n`` steps (and their end-of-step loads) with the commands and rate limits as they are
        now, computed without changing this core: a loop waiting for its next input (a lockstep peer's
        frame) steps ahead in the wait, and if that input leaves the commands as they were, :meth:`adopt`
        takes the steps instead of computing them again. None if stepping fails (the steps, when due, fail
        the same way). The table's out-of-range counters and warnings see these evaluations even if the
        steps are not taken."""
        before = self._snapshot()
        cmd, rate = self.cmd.tolist(), self.rate.tolist()
        after = None
        try:
            for _ in range(n):
                self.step()
            self._end_eval(True)
            after = self._snapshot()
        except Exception:  # noqa: BLE001 - whatever it is, the due step raises it again
            pass
        finally:
            self._restore(before)
        return None if after is None else (before, cmd, rate, self.dt, n, after, self.model.env, self._grasp_rev())

    def adopt(self, ahead, n: int = 1) -> bool:
        """Take the steps of a :meth:`lookahead` if they are the ones due now: ``n`` steps from the same
        state and time, with the same step, commands, rate limits and environment (so the same floats as
        stepping). Returns whether they were taken."""
        if ahead is None:
            return False
        before, cmd, rate, dt, k, after, env, rev = ahead
        if (k != n or dt != self.dt or env is not self.model.env or rev != self._grasp_rev() or self._y is not before[0]
                or self._act is not before[1] or self._rate_l1 is not before[2] or self.steps != before[3]
                or self.t != before[4] or self.t0 != before[5] or self.cmd.tolist() != cmd
                or self.rate.tolist() != rate):
            return False
        self._restore(after)
        return True

    # ------------------------------------------------------------------ contact
    def _grasp_rev(self) -> int:
        c = getattr(self.model, "contact", None)
        return -1 if c is None else c.revision

    def contact_events(self, monitor: ContactMonitor) -> list[dict]:
        """The contact events of the step just taken (``monitor.observe`` on the current state). A perch
        capture changes the right-hand side from now on: the cached end-of-step evaluation is dropped."""
        rev = self._grasp_rev()
        events = monitor.observe(self.t, self._y, self._act)
        if self._grasp_rev() != rev:
            self._end = None
        return events

    def _snapshot(self) -> tuple:
        return self._y, self._act, self._rate_l1, self.steps, self.t, self.t0, self._end, self.evaluations

    def _restore(self, s: tuple) -> None:
        self._y, self._act, self._rate_l1, self.steps, self.t, self.t0, self._end, self.evaluations = s
        self._y_arr = self._act_arr = None

    def record(self) -> dict:
        """The ``/sim/state`` payload of the current step (loads evaluated at the step's end)."""
        return state_record(self.t, self._y, self._act, self.cmd, self.loads, self.mass())

    def mass(self) -> tuple[float, float, float, float]:
        """(m, x_cg, z_cg, I_y) of the current actuator positions (cached while they stay the same)."""
        a = self._act
        if self._mass_act != a:
            self._mass_val = self.model.mass(dict(zip(ACTUATORS, a)))
            self._mass_act = a
        return self._mass_val

    @property
    def state(self) -> dict[str, float]:
        return dict(zip(STATE, self._y))

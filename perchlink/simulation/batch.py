"""Many flights at once: the batch form of ``FlightModel._rhs`` over arrays of runs, fixed-step RK4.

What a run is (:func:`setup_run`): the scenario flown by an aircraft and an environment changed by a
few named parameters (:data:`PARAMETERS`), from its own initial trim, with the scenario's *nominal*
command schedule shifted by the difference between its trim and the nominal one (the same maneuver
commanded open-loop, as a pilot or an autopilot flying the nominal schedule would; an off-nominal
aircraft does not get its own maneuver trims). :func:`single_flight` gives the same run as arguments of
:func:`perchlink.simulation.simulator.simulate`: the reference the batch engine is tested against.

The engine (:func:`fly_batch`) keeps the states of all runs in arrays (6, n) and evaluates
Eqs. (5)-(10) with ``FlightModel.rhs_many`` (the one vectorized coding of ``FlightModel._rhs``, equal to
it to rounding), with the same table data and constants: the aero table (``FlightModel.rhs_values``: its
channels summed wing-body + tail before the interpolation, a ~1e-16 difference), the Datcom rotary
terms, the mass model's sums (per run), the propulsion, the air-relative velocity with each run's wind.
The table look-up is multilinear and separable: the axes that all runs share at an instant (the morph
shape and the flaperon, following the common schedule) are reduced once per stage time, the per-run
ones (angle of attack, ruddervator, and the tail incidence when runs differ in it) interpolated over
the runs.

Scope, refused or flagged, never quietly extended: the batch right-hand side covers free flight inside
the aerodynamic table. A run whose angle of attack or control deflection leaves the table (where
the single-flight model clamps, or blends into its post-stall model), that comes within reach of the
scenario's ground (its cg lower than the ground + the aircraft's contact reach: where the single-flight
model's contact loads may start; they are not here), or whose airspeed falls to zero
or state stops being finite, is flagged with the reason and the time, and frozen from then on (its
outcome is a failure, not a number). Coefficient aircraft (no table), altitude-dependent density
and scenarios with a perch are refused.
"""

from __future__ import annotations

import copy
import math
import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from ..dynamics.actuators import ActuatorPaths, PiecewiseLinear, rate_limited_path
from ..dynamics.environment import Environment, Gust, Turbulence
from ..dynamics.model import ACTUATORS, FlightModel, air_relative
from ..dynamics.trim import TrimPoint, level_balance, trim
from ..dynamics.turbulence import Dryden
from ..errors import InputError
from ..geometry.aircraft import MassItem, _MassModel, mass_properties
from .scenario import Scenario, command_schedules
from .simulator import trim_state

#: Run parameters: name -> (nominal value, meaning). Angles in degrees at this edge, SI otherwise.
PARAMETERS = {
    "mass_scale": (1.0, "factor on every mass item's mass and own I_yy (cg unchanged, mass and I_y scaled)"),
    "cg_dx_m": (0.0, "cg moved aft by this (body-frame items shifted aft by dx m / m_body)"),
    "iy_scale": (1.0, "factor on I_y about the cg at the initial configuration (a massless inertia added)"),
    "tail_incidence_deg": (0.0, "tail rigging error: added to theta_t (trim and every command)"),
    "parasite_scale": (1.0, "factor on the parasite drag area"),
    "wind_x_m_s": (None, "constant wind, earth x (replaces the scenario's)"),
    "wind_z_m_s": (None, "constant wind, earth z down (replaces the scenario's)"),
    "gust_scale": (1.0, "factor on the amplitude of every [[environment.gust]]"),
    "turbulence_scale": (1.0, "factor on the sigmas of the scenario's Dryden turbulence (each run has its own "
                              "realization, seeded per run)"),
    "alpha0_deg": (None, "initial trim angle of attack (replaces the scenario's; sets the initial speed)"),
    "du0_m_s": (0.0, "initial airspeed perturbation along body x (an off-trim start)"),
    "altitude0_m": (None, "initial altitude (replaces the scenario's)"),
}
#: Flags of a run the engine stopped: reason -> meaning.
FLAGS = {
    "setup": "the run could not be set up (untrimmable, or commands outside the actuator limits)",
    "left_table": "left the aerodynamic table (angle of attack or a control outside it): outside the batch model",
    "ground": "came within reach of the ground (a contact point may touch it): contact is not modelled in the "
              "batch engine",
    "diverged": "airspeed fell to zero or the state stopped being finite",
}


def parameter_seed(seed: int, run: int, name: str) -> np.random.SeedSequence:
    """The random stream of one parameter of one run: from the seed, the run index and the name only
    (independent of the number of runs, of the chunking and of the other parameters)."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(run), zlib.crc32(name.encode())))


def check_parameters(params: dict) -> None:
    unknown = sorted(set(params) - set(PARAMETERS))
    if unknown:
        raise InputError(f"unknown run parameter(s) {', '.join(unknown)} (known: {', '.join(PARAMETERS)})")
    for k, v in params.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise InputError(f"run parameter {k} = {v!r} is not a finite number")
    for k in ("mass_scale", "iy_scale"):
        if params.get(k, 1.0) <= 0:
            raise InputError(f"run parameter {k} must be > 0 (got {params[k]})")
    for k in ("parasite_scale", "gust_scale", "turbulence_scale"):
        if params.get(k, 1.0) < 0:
            raise InputError(f"run parameter {k} must be >= 0 (got {params[k]})")


# ------------------------------------------------------------------ one run's set-up

def disperse_aircraft(aircraft, p: dict):
    """The aircraft with ``mass_scale``, ``cg_dx_m``, ``iy_scale`` and ``parasite_scale`` applied."""
    ks, dx, ki, kp = (p.get("mass_scale", 1.0), p.get("cg_dx_m", 0.0), p.get("iy_scale", 1.0),
                      p.get("parasite_scale", 1.0))
    if ks == 1.0 and dx == 0.0 and ki == 1.0 and kp == 1.0:
        return aircraft
    items = [replace(it, mass=it.mass * ks, iyy=it.iyy * ks) for it in aircraft.masses]
    if dx != 0.0:
        m = sum(it.mass for it in items)
        mb = sum(it.mass for it in items if it.frame == "body")
        if mb <= 0:
            raise InputError("cg_dx_m needs body-frame mass items to move")
        items = [replace(it, x=it.x + dx * m / mb) if it.frame == "body" else it for it in items]
    ac = replace(aircraft, masses=tuple(items), parasite_drag_area=aircraft.parasite_drag_area * kp)
    if ki != 1.0:
        iy0 = mass_properties(ac, aircraft.default_config())[3]
        ac = replace(ac, masses=ac.masses + (MassItem("iy_dispersion", 0.0, 0.0, 0.0, (ki - 1.0) * iy0, "body"),))
    ac.__dict__.pop("_mass_model", None)  # replace() copies the cache of the original: rebuild it
    return ac


def disperse_environment(env: Environment, p: dict, turbulence_seed: int) -> Environment:
    kg, kt = p.get("gust_scale", 1.0), p.get("turbulence_scale", 1.0)
    gusts = []
    for g in env.gusts:
        if isinstance(g, Gust):
            gusts.append(replace(g, wx=g.wx * kg, wz=g.wz * kg))
        elif isinstance(g, Dryden):
            gusts.append(replace(g, sigma_u=g.sigma_u * kt, sigma_w=g.sigma_w * kt, seed=int(turbulence_seed)))
        elif isinstance(g, Turbulence):
            gusts.append(g)
        else:
            raise InputError(f"the batch engine does not know the gust model {type(g).__name__}")
    wx = p.get("wind_x_m_s")
    wz = p.get("wind_z_m_s")
    return replace(env, wind_x=env.wind_x if wx is None else float(wx), wind_z=env.wind_z if wz is None else float(wz),
                   gusts=tuple(gusts))


@dataclass
class Nominal:
    """The nominal run: schedules, initial trim and actuator paths, computed once per batch."""

    schedules: dict[str, PiecewiseLinear]
    trim: object
    paths: ActuatorPaths


def nominal(model: FlightModel, scenario: Scenario) -> Nominal:
    sched, tp0 = command_schedules(model, scenario)
    acts = model.aircraft.actuators
    T = scenario.duration
    paths = ActuatorPaths(ACTUATORS, [rate_limited_path(sched[n], tp0.config[n], acts[n].rate, 0.0, T)
                                      for n in ACTUATORS])
    return Nominal(sched, tp0, paths)


@dataclass
class RunSetup:
    """One run: its parameters, aircraft, environment, scenario, initial trim and state, and the
    per-actuator offset of its commands from the nominal schedule (None: the run failed to set up)."""

    params: dict
    aircraft: object
    environment: Environment
    scenario: Scenario
    trim: object = None
    y0: np.ndarray | None = None
    offsets: np.ndarray | None = None
    error: str = ""
    turbulence_seed: int = 0
    nominal_schedules: dict | None = None


def setup_run(model: FlightModel, scenario: Scenario, params: dict, nom: Nominal, turbulence_seed: int = 0,
              trims: dict | None = None) -> RunSetup:
    """A run's set-up (module docstring), trimmed alone. ``trims``: a cache of initial trims shared by runs
    whose aircraft and initial point agree."""
    rs = _prepare(model, scenario, params, nom, turbulence_seed)
    key = _trim_key(rs)
    tp = trims.get(key) if trims is not None else None
    if tp is None:
        tp = trim(_run_model(model, rs.aircraft, rs.environment), rs.scenario.alpha0, rs.scenario.config0,
                  rs.scenario.gamma0)
        if trims is not None:
            trims[key] = tp
    return _finish(rs, tp, nom)


def _trim_key(rs: RunSetup) -> tuple:
    sc, ac = rs.scenario, rs.aircraft
    return (ac.masses, ac.parasite_drag_area, sc.alpha0, tuple(sorted(sc.config0.items())), sc.gamma0)


def _prepare(model: FlightModel, scenario: Scenario, params: dict, nom: Nominal, turbulence_seed: int) -> RunSetup:
    """A run's aircraft, environment and scenario (no trim yet)."""
    check_parameters(params)
    ac = disperse_aircraft(model.aircraft, params)
    env = disperse_environment(model.env, params, turbulence_seed)
    dti = math.radians(params.get("tail_incidence_deg", 0.0))
    cfg0 = dict(scenario.config0)
    if dti:
        cfg0["theta_t"] = nom.trim.config["theta_t"] + dti
    a0 = params.get("alpha0_deg")
    h0 = params.get("altitude0_m")
    sc = replace(scenario, alpha0=scenario.alpha0 if a0 is None else math.radians(a0),
                 altitude0=scenario.altitude0 if h0 is None else float(h0), config0=cfg0, environment=env)
    return RunSetup(dict(params), ac, env, sc, turbulence_seed=int(turbulence_seed))


def _finish(rs: RunSetup, tp, nom: Nominal) -> RunSetup:
    """The run's offsets from the nominal commands and its initial state, from its trim."""
    if not tp.trimmable:
        rs.error = f"initial point not trimmable: {tp.status}"
        return rs
    off = np.array([tp.config[n] - nom.trim.config[n] for n in ACTUATORS])
    if off[0] or off[1] or off[4]:  # the shared axes of the batch look-up follow the nominal schedule
        rs.error = "the run's trim moved iota, theta_b or delta_a from the nominal (not supported in a batch)"
        return rs
    ac = rs.aircraft
    for k, n in enumerate(ACTUATORS):
        a = ac.actuators[n]
        lo, hi = float(nom.schedules[n].v.min()) + off[k], float(nom.schedules[n].v.max()) + off[k]
        if lo < a.min - 1e-9 or hi > a.max + 1e-9:
            rs.error = f"commanded {n} leaves its limits ({math.degrees(lo):.2f}..{math.degrees(hi):.2f} deg)"
            return rs
    y0 = trim_state(tp, rs.scenario.altitude0, rs.environment.wind(0.0))
    du = rs.params.get("du0_m_s", 0.0)
    if du:
        y0[0] += du
    rs.trim, rs.y0, rs.offsets = tp, y0, off
    return rs


def trim_many(model: FlightModel, setups: list[RunSetup], table: "BatchTable | None" = None) -> list:
    """Initial trims of many runs at once: :func:`perchlink.dynamics.trim.trim`'s sequence (Eq. 14 for the
    ruddervator, Eqs. 15-16 the airspeed and thrust at that ruddervator's level balance) over arrays of runs.

    At a fixed angle of attack and shape, the static Cm about the cg is piecewise linear in delta_e
    (multilinear table, linear cg transfer), so Eq. 14's root is found exactly on the bracketing grid
    segment (trim's brentq finds the same root to its 1e-10 tolerance). A run this cannot settle the
    way trim would (no root or several inside the ruddervator's limits, no lift, a thrust outside
    0..max, a point outside the table, limits other than the table's delta_e range) gets None: trim it
    with ``trim`` itself, which gives the status."""
    n = len(setups)
    out: list = [None] * n
    if n == 0:
        return out
    table = table or BatchTable(model)
    ac0 = model.aircraft
    de_lo, de_hi = ac0.actuators["delta_e"].min, ac0.actuators["delta_e"].max
    grid = model.table.axes["delta_e"]
    if len(grid) < 2 or abs(grid[0] - de_lo) > 1e-12 or abs(grid[-1] - de_hi) > 1e-12:
        return out
    base = dict(ac0.default_config())
    cfgs = []
    for rs in setups:
        c = dict(base)
        c.update(rs.scenario.config0)
        cfgs.append(c)
    shared = {k: cfgs[0].get(k, 0.0) for k in ("iota", "theta_b", "delta_a")}
    if any(any(c.get(k, 0.0) != v for k, v in shared.items()) for c in cfgs):
        return out
    tail = np.array([c.get("theta_t", 0.0) - c.get("theta_b", 0.0) for c in cfgs])
    lo, hi = table.lo, table.hi
    alpha = np.array([rs.scenario.alpha0 for rs in setups])
    gamma = np.array([rs.scenario.gamma0 for rs in setups])
    ok = (alpha >= lo[0] - 1e-9) & (alpha <= hi[0] + 1e-9) & (tail >= lo[3] - 1e-9) & (tail <= hi[3] + 1e-9)
    for k, v in ((1, shared["iota"]), (2, shared["theta_b"]), (4, shared["delta_a"])):
        if not lo[k] - 1e-9 <= v <= hi[k] + 1e-9:
            return out
    mp = np.array([mass_properties(rs.aircraft, c) for rs, c in zip(setups, cfgs)])  # (n, 4)
    m, x_cg, z_cg = mp[:, 0], mp[:, 1], mp[:, 2]
    cdp = np.array([rs.aircraft.parasite_drag_area for rs in setups]) / model.S
    env = model.env
    W = m * env.g
    rho = model.aero_density(0.0)
    S, c = model.S, model.c
    tmax, xp, zp, eps_t = model.thrust_line
    rpx, rpz = -(xp - x_cg), -(zp - z_cg)
    arm = rpz * math.cos(eps_t) + rpx * math.sin(eps_t)
    dx, dz = -(model.x_ref - x_cg) / c, -(model.z_ref - z_cg) / c
    ca, sa = np.cos(alpha), np.sin(alpha)
    theta = alpha + gamma
    varied = bool(np.ptp(tail) > 0)
    red = table.reduce(shared["iota"], shared["theta_b"], shared["delta_a"], None if varied else float(tail[0]))

    def coeffs(de):
        v = table.interp(red, np.clip(alpha, lo[0], hi[0]), de, np.clip(tail, lo[3], hi[3]) if varied else None)
        CL = v[0]
        CD = (v[1] + cdp) * model.drag_scale
        cx, cz = CL * sa - CD * ca, -CL * ca - CD * sa
        return CL, CD, v[2] + dz * cx - dx * cz

    trig = (ca, sa, np.cos(theta), np.sin(theta), math.cos(eps_t), math.sin(eps_t))

    def cm_total(de):
        """trim's Eq. (14): the static Cm about the cg plus the thrust's at the level balance (Eqs. 15-16)."""
        CL, CD, cm = coeffs(de)
        qs_w, t_w = level_balance(CL, CD, *trig)
        return cm + np.where(qs_w > 0, t_w / np.where(qs_w > 0, qs_w, 1.0) * arm / c, 0.0)

    # linear in delta_e on each grid segment (CL, CD and Cm are, and the thrust term is linear in CL, CD)
    F = np.array([cm_total(np.full(n, g)) for g in grid])  # (grid, n)
    cols = np.arange(n)
    sgn = F[:-1] * F[1:] <= 0
    ok &= sgn.sum(axis=0) == 1
    j = np.argmax(sgn, axis=0)
    fj, fk = F[j, cols], F[j + 1, cols]
    ok &= fj != fk
    de = grid[j] - fj * (grid[j + 1] - grid[j]) / np.where(fj != fk, fk - fj, 1.0)
    CL, CD, _ = coeffs(de)
    qs_w, t_w = level_balance(CL, CD, *trig)
    ok &= qs_w > 0
    V = np.sqrt(2.0 * np.where(ok, qs_w, 1.0) * W / (rho * S))
    T = t_w * W
    ok &= (T >= 0) & (T <= tmax * (1 + 1e-9))
    cm_res = coeffs(de)[2]
    for i in np.flatnonzero(ok):
        cfg = dict(cfgs[i])
        cfg["delta_e"] = float(de[i])
        cfg["throttle"] = min(max(float(T[i]) / tmax, 0.0), 1.0)
        Ti, Vi = float(T[i]), float(V[i])
        out[i] = TrimPoint(float(alpha[i]), float(de[i]), Vi, Ti, Ti / tmax, Ti / float(W[i]), Ti * Vi,
                           float(theta[i]), float(gamma[i]), cfg, "ok", float(CL[i]), float(CD[i]), float(cm_res[i]))
    return out


def _run_model(model: FlightModel, aircraft, env: Environment) -> FlightModel:
    """The single-flight model of a run: the nominal model with the run's aircraft and environment.

    A shallow copy with what ``FlightModel.__init__`` derives from the fields :func:`disperse_aircraft`
    changes (masses: no derived state but the shape cache; the parasite drag coefficient) set again,
    instead of a new model per run (which re-derives the geometry and the table: ~10 ms).
    tests/test_montecarlo.py checks it against a freshly built model."""
    m = copy.copy(model)
    m.env = env
    if aircraft is not model.aircraft:
        m.aircraft = aircraft
        m._cd_parasite = aircraft.parasite_drag_area / aircraft.reference.area
        m._shape_key, m._shape_val = None, None
    m._env_seen = None
    return m


def single_flight(model: FlightModel, rs: RunSetup) -> tuple[FlightModel, Scenario, dict, np.ndarray]:
    """(model, scenario, schedules, y0) of one run for :func:`perchlink.simulation.simulator.simulate`:
    ``simulate(m, sc, schedules=sched, y0=y0)`` flies the run the batch engine flies."""
    nom_sched = rs.nominal_schedules
    if nom_sched is None or rs.error:
        raise InputError(f"no single flight for this run: {rs.error or 'not made by setup_runs'}")
    sched = {n: PiecewiseLinear(nom_sched[n].t, nom_sched[n].v + rs.offsets[k]) for k, n in enumerate(ACTUATORS)}
    return _run_model(model, rs.aircraft, rs.environment), rs.scenario, sched, rs.y0.copy()


def setup_runs(model: FlightModel, scenario: Scenario, params: list[dict], seeds: list[int] | None = None,
               nom: Nominal | None = None) -> tuple[Nominal, list[RunSetup]]:
    _check_scope(model, scenario)
    nom = nom or nominal(model, scenario)
    seeds = seeds or [0] * len(params)
    prepared = [_prepare(model, scenario, p, nom, s) for p, s in zip(params, seeds)]
    tps = trim_many(model, prepared)
    trims: dict = {}
    out = []
    for rs, tp in zip(prepared, tps):
        if tp is None:  # trim it alone: the scalar trim also says why not
            key = _trim_key(rs)
            tp = trims.get(key)
            if tp is None:
                tp = trims[key] = trim(_run_model(model, rs.aircraft, rs.environment), rs.scenario.alpha0,
                                       rs.scenario.config0, rs.scenario.gamma0)
        rs = _finish(rs, tp, nom)
        rs.nominal_schedules = nom.schedules
        out.append(rs)
    return nom, out


def _check_scope(model, scenario: Scenario) -> None:
    if getattr(model, "table", None) is None or not isinstance(model, FlightModel):
        raise InputError("the batch engine needs a lifting-surface aircraft with an aero table (a coefficient "
                         "aircraft is not supported: fly it with `perchlink simulate`)")
    if not model.env.constant_density:
        raise InputError("the batch engine assumes a constant density (Environment.constant_density)")
    if getattr(model, "contact", None) is not None:
        raise InputError("the batch engine covers free flight: ground and perch contact are not modelled")
    if getattr(scenario, "perch", None) is not None or scenario.extras.get("perch"):
        raise InputError("the scenario has a perch: the batch engine covers free flight only (contact is not "
                         "modelled); fly it with `perchlink simulate`")


def _ground_threshold(model, scenario: Scenario, setups: list[RunSetup]):
    """Per-run cg altitude at or below which a contact point may touch the scenario's ground (None: no
    ground): the ground + the nominal aircraft's contact reach (``Contact.reach``: its farthest contact
    point from the cg over the morph range, + 5 cm) + the run's cg shift from the nominal one."""
    ground = getattr(scenario, "ground", 0.0)
    if ground is None:
        return None
    reach = 0.0
    try:
        from ..dynamics.contact import Contact

        reach = Contact(model.aircraft, ground=ground).reach
    except ImportError:  # no contact model: the cg itself
        pass
    cfg = model.aircraft.default_config()
    _, x0, z0, _ = mass_properties(model.aircraft, cfg)
    shift = np.array([abs(mass_properties(rs.aircraft, cfg)[1] - x0) + abs(mass_properties(rs.aircraft, cfg)[2] - z0)
                      for rs in setups])
    return ground + reach + shift


# ------------------------------------------------------------------ the vectorized table

class BatchTable:
    """The right-hand side's table channels (``FlightModel.rhs_values``) for array look-ups over runs."""

    def __init__(self, model: FlightModel):
        table = model.table
        self.data = model.rhs_values()  # read-only, shared by the look-ups of one table
        self.lo = np.array([a[0] for a in table.axes.values()])
        self.hi = np.array([a[-1] for a in table.axes.values()])
        self.n = [len(a) for a in table.axes.values()]
        self.inv = [1.0 / float(a[1] - a[0]) if len(a) > 1 else 1.0 for a in table.axes.values()]
        self._key = None
        self._red = None

    def cell(self, k: int, v):
        """(index, fraction) along axis k of in-range values (scalars or arrays); the index is kept on the
        grid (values outside it are flagged by the engine, their runs frozen)."""
        n = self.n[k]
        if n == 1:
            return (np.zeros(np.shape(v), dtype=np.intp) if np.ndim(v) else 0), v * 0.0
        x = (v - self.lo[k]) * self.inv[k]
        if np.ndim(x):
            i = x.astype(np.intp)
            np.minimum(i, n - 2, out=i)
            np.maximum(i, 0, out=i)
        else:
            i = min(max(int(x), 0), n - 2)
        return i, x - i

    def reduce(self, iota: float, theta_b: float, delta_a: float, tail: float | None):
        """The table with the shared axes interpolated out, then per cell of the per-run axes what the gather
        over runs needs side by side: alpha and delta_e per run (``tail`` given): the bilinear form's
        A, B, C, D (r00, r01 - r00, r10 - r00, r11 - r10 - r01 + r00); the tail incidence per run too
        (``tail`` None): the cell's 8 corners. Rows (cells, coefficients), cached for the last shared values."""
        key = (iota, theta_b, delta_a, tail)
        if key == self._key:
            return self._red
        sl = [slice(None)] * 7
        ts = {}
        for k, v in ((1, iota), (2, theta_b), (3, tail), (4, delta_a)):
            if v is None:
                continue
            if self.n[k] == 1:
                sl[k] = slice(0, 1)
                ts[k] = None
            else:
                i, t = self.cell(k, v)
                sl[k] = slice(i, i + 2)
                ts[k] = t
        d = self.data[tuple(sl)]  # a view: the 2-point blocks of the shared axes
        for k in sorted(ts, reverse=True):  # from the last axis down: the lower axes keep their numbers
            t = ts[k]
            a = d.take(0, axis=k)
            d = a if t is None else a + t * (d.take(1, axis=k) - a)  # the lerp of both look-ups
        axes = tuple(range(d.ndim - 1))  # (alpha, [tail,] delta_e)
        pad = d
        for ax in axes:  # one more point at the top of each axis (the last cell's far corner)
            pad = np.concatenate([pad, pad.take([-1], axis=ax)], axis=ax)

        def corner(bits):
            return pad[tuple(slice(b, b + d.shape[ax]) for ax, b in zip(axes, bits))]

        if tail is not None:
            r00, r01, r10, r11 = corner((0, 0)), corner((0, 1)), corner((1, 0)), corner((1, 1))
            c = np.concatenate([r00, r01 - r00, r10 - r00, r11 - r10 - r01 + r00], axis=-1)
        else:
            c = np.concatenate([corner((a, t, e)) for a in (0, 1) for t in (0, 1) for e in (0, 1)], axis=-1)
        self._red = np.ascontiguousarray(c).reshape(-1, c.shape[-1])
        self._key = key
        return self._red

    def interp(self, red, alpha, delta_e, tail=None):
        """Channels (7, n) at per-run alpha, delta_e (and tail incidence) from a reduced table."""
        ia, ta = self.cell(0, alpha)
        ie, te = self.cell(5, delta_e)
        ne = self.n[5]
        if tail is None:  # r00 + te (r01 - r00) + ta ((r10 - r00) + te (r11 - r10 - r01 + r00))
            g = red.take(ia * ne + ie, axis=0)
            n = len(g)
            w = np.empty((n, 4))
            w[:, 0] = 1.0
            w[:, 1] = te
            w[:, 2] = ta
            np.multiply(ta, te, out=w[:, 3])
            return np.einsum("nk,nkc->cn", w, g.reshape(n, 4, -1))
        it, tt = self.cell(3, tail)
        nt = self.n[3]
        g = red.take((ia * nt + it) * ne + ie, axis=0)
        n = len(g)
        ua, ut, ue = 1.0 - ta, 1.0 - tt, 1.0 - te
        w = np.empty((n, 8))
        k = 0
        for wa in (ua, ta):
            for wt in (ut, tt):
                wat = wa * wt
                np.multiply(wat, ue, out=w[:, k])
                np.multiply(wat, te, out=w[:, k + 1])
                k += 2
        return np.einsum("nk,nkc->cn", w, g.reshape(n, 8, -1))


# ------------------------------------------------------------------ the engine

@dataclass
class BatchResult:
    """Per-run outcomes of :func:`fly_batch` (arrays over runs) and a few sampled trajectories."""

    outcomes: dict[str, np.ndarray]
    flags: list[str]  # "" for a run that flew to the end inside the model, else a FLAGS key
    flag_time: np.ndarray  # s, when the flag was raised (nan: none)
    notes: list[str]
    traces: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    steps: int = 0
    evaluations: int = 0


class _Runs:
    """Per-run constants of the right-hand side, as arrays (the nominal model's scalars elsewhere)."""

    def __init__(self, model: FlightModel, setups: list[RunSetup]):
        mms = [_MassModel(rs.aircraft) for rs in setups]
        f = np.array([mm.fixed for mm in mms]).T  # (4, n): m, m x, m z, m r^2 of the fixed frames
        sb = np.array([mm.boom_s for mm in mms]).T
        st = np.array([mm.tail_s for mm in mms]).T
        self.total = np.array([mm.total for mm in mms])
        self.cdp = np.array([rs.aircraft.parasite_drag_area for rs in setups]) / model.S
        self.off = np.array([rs.offsets for rs in setups]).T  # (6, n)
        b = model.aircraft.boom
        self.hinge = (b.hinge_x, b.hinge_z, b.length)
        # _MassModel.at is linear in the per-frame sums for given angles. With the tail's angle
        # phi = phi0 - off (off: the run's theta_t offset), cos and sin of phi expand in phi0:
        # the tail's rotated first moments are C a + S b and S a - C b with C, S of phi0 and the per-run
        # a = s1 cos(off) + s2 sin(off), b = s1 sin(off) - s2 cos(off).
        co, so = np.cos(self.off[2]), np.sin(self.off[2])
        a_, b_ = st[1] * co + st[2] * so, st[1] * so - st[2] * co
        own = np.array([mm.own for mm in mms])
        self.K = np.stack([f[1], f[2], own + f[3], sb[0], sb[1], sb[2], sb[3], st[0], st[3], a_, b_])  # (11, n)

    def mass(self, tb: float, tt0: float):
        """_MassModel.at over runs: m, x_cg, z_cg, I_y (and the pivot's x), the boom angle shared, the
        tail angle tt0 + the run's offset (the same sums, collected as one product)."""
        hx, hz, L = self.hinge
        cb, sb = math.cos(tb), math.sin(tb)
        px, pz = hx + L * cb, hz + L * sb
        phi0 = tb - tt0
        C, S = math.cos(phi0), math.sin(phi0)
        coef = np.array([
            [1.0, 0.0, 0.0, hx, cb, -sb, 0.0, px, 0.0, C, S],
            [0.0, 1.0, 0.0, hz, sb, cb, 0.0, pz, 0.0, S, -C],
            [0.0, 0.0, 1.0, hx * hx + hz * hz, 2.0 * (hx * cb + hz * sb), 2.0 * (hz * cb - hx * sb), 1.0,
             px * px + pz * pz, 1.0, 2.0 * (px * C + pz * S), 2.0 * (px * S - pz * C)]])
        mx, mz, mr2 = coef @ self.K
        m = self.total
        xc, zc = mx / m, mz / m
        iy = mr2 - m * (xc * xc + zc * zc)
        return m, xc, zc, iy, px


class _Wind:
    """Each run's wind at a time, vectorized: its constant wind + its gust_scale times the scenario's 1-cos
    gusts + the scenario's band-limited Turbulence (shared) + the run's own Dryden field (sampled on its
    grid and interpolated as Dryden.at does)."""

    def __init__(self, setups: list[RunSetup], base: Environment, T: float, rate_hz: float):
        self.note = ""
        envs = [rs.environment for rs in setups]
        self.wx = np.array([e.wind_x for e in envs])
        self.wz = np.array([e.wind_z for e in envs])
        self.gusts = [g for g in base.gusts if isinstance(g, Gust)]  # unscaled shapes
        self.turb = [g for g in base.gusts if isinstance(g, Turbulence)]
        self.kg = np.array([rs.params.get("gust_scale", 1.0) for rs in setups])
        dry = [[g for g in e.gusts if isinstance(g, Dryden)] for e in envs]
        self.dryden = None
        if dry[0]:
            if any(len(d) != 1 for d in dry):
                raise InputError("the batch engine takes at most one Dryden field per scenario")
            ds = [d[0] for d in dry]
            d0 = ds[0]
            n = int(math.ceil((min(T, d0.t_end) - d0.t_start) / d0.dt)) + 2
            U = np.empty((n, len(ds)))
            W = np.empty((n, len(ds)))
            for j, d in enumerate(ds):
                u, w = d.samples(n)
                U[:, j], W[:, j] = u, w
            self.dryden = (d0.t_start, d0.t_end, d0.dt, U, W)
            k, k0 = d0.dt * rate_hz, d0.t_start * rate_hz
            if abs(k - round(k)) > 1e-9 or round(k) < 1 or abs(k0 - round(k0)) > 1e-9:
                self.note = (f"the Dryden samples ({1 / d0.dt:g} Hz from t = {d0.t_start:g} s) are not on the "
                             f"{rate_hz:g} Hz step grid: their interpolation kinks fall inside RK4 steps (a larger "
                             "integration error)")
        self.still = (not self.wx.any() and not self.wz.any() and not self.gusts and not self.turb
                      and self.dryden is None)

    def at(self, t: float):
        wx, wz = self.wx, self.wz
        gx = gz = 0.0
        for g in self.gusts:
            a, b = g.at(t)
            gx += a
            gz += b
        if gx or gz:
            wx, wz = wx + self.kg * gx, wz + self.kg * gz
        for g in self.turb:
            a, b = g.at(t)
            wx, wz = wx + a, wz + b
        if self.dryden is not None:
            t0, t1, dt, U, W = self.dryden
            if t0 <= t <= t1:
                x = (t - t0) / dt
                i = int(x)
                s = x - i
                u0, w0 = U[i], W[i]
                wx = wx + (u0 + s * (U[i + 1] - u0))
                wz = wz + (w0 + s * (W[i + 1] - w0))
        return wx, wz


def fly_batch(model: FlightModel, scenario: Scenario, setups: list[RunSetup], nom: Nominal, *,
              rate_hz: float = 250.0, traces: tuple[int, ...] = (), trace_rate_hz: float = 25.0,
              progress=None) -> BatchResult:
    """Fly runs together: fixed-step RK4 at ``rate_hz`` over the scenario's duration (module docstring).

    ``traces``: indices (into ``setups``) whose time histories are kept at ``trace_rate_hz``;
    ``progress``: called with the fraction done (0..1) now and then.
    """
    with np.errstate(all="ignore"):  # a run going bad is flagged (diverged), not a numpy warning
        return _fly(model, scenario, setups, nom, rate_hz, traces, trace_rate_hz, progress)


def _fly(model, scenario, setups, nom, rate_hz, traces, trace_rate_hz, progress) -> BatchResult:
    _check_scope(model, scenario)
    n_all = len(setups)
    flags = ["setup" if rs.error else "" for rs in setups]
    flag_t = np.full(n_all, np.nan)
    flag_t[[i for i, f in enumerate(flags) if f]] = 0.0
    live_idx = [i for i, rs in enumerate(setups) if not rs.error]
    notes = [f"run {i}: {setups[i].error}" for i in range(n_all) if setups[i].error]
    out = {k: np.full(n_all, np.nan) for k in ("alpha_peak_deg", "alpha_min_deg", "alpha_final_deg", "V_initial_m_s",
                                                "V_final_m_s", "V_min_m_s", "altitude_change_m",
                                                "altitude_min_m", "q_peak_deg_s")}
    res = BatchResult(out, flags, flag_t, notes)
    if not live_idx:
        return res
    S = [setups[i] for i in live_idx]
    n = len(S)
    R = _Runs(model, S)
    wind = _Wind(S, model.env, scenario.duration, rate_hz)
    if wind.note:
        notes.append(wind.note)
    table = BatchTable(model)
    varied_tail = bool(np.ptp(R.off[2] - R.off[1]) > 0)
    paths = nom.paths
    rho = model.env.density(0.0)
    tmax = model.thrust_line[0]
    lo_a, hi_a = float(table.lo[0]) - 1e-9, float(table.hi[0]) + 1e-9
    lo_e, hi_e = float(table.lo[5]) - 1e-9, float(table.hi[5]) + 1e-9
    lo_t, hi_t = float(table.lo[3]) - 1e-9, float(table.hi[3]) + 1e-9
    mid_a, half_a = 0.5 * (lo_a + hi_a), 0.5 * (hi_a - lo_a)
    mid_e, half_e = 0.5 * (lo_e + hi_e), 0.5 * (hi_e - lo_e)
    mid_t, half_t = 0.5 * (lo_t + hi_t), 0.5 * (hi_t - lo_t)
    lims = [(float(table.lo[k]) - 1e-9, float(table.hi[k]) + 1e-9) for k in (1, 2, 4)]

    def shared_ok(iota, tb, da):
        return all(lo <= v <= hi for v, (lo, hi) in zip((iota, tb, da), lims))

    alive = np.ones(n, dtype=bool)
    why = [""] * n
    when = np.full(n, np.nan)
    counter = [0]

    frozen = [False]

    def flag(mask, reason, t):
        new = mask & alive
        if new.any():
            frozen[0] = True
            for j in np.flatnonzero(new):
                why[j] = reason
                when[j] = t
            alive[new] = False

    def act_at(t):
        p, r = paths.at_list(t)
        return p, r

    shape_cache: dict = {}

    def shape(tb, tt0):
        """Mass properties and lever arms of the runs at the shared boom and tail angles (cached per
        pair: a step's two mid-stages share them, and its last stage is the next step's first)."""
        key = (tb, tt0)
        v = shape_cache.get(key)
        if v is None:
            if len(shape_cache) > 8:
                shape_cache.clear()
            tt = tt0 + R.off[2] if varied_tail else tt0 + float(R.off[2][0])
            v = shape_cache[key] = (model.shape_arrays(*R.mass(tb, tt0)), tt)
        return v

    iy_cache: dict = {}

    def iy_rate(tb, tt0, rb, rt):
        """dI_y/dt of FlightModel._iy_rate (the same central difference) over runs, cached."""
        key = (tb, tt0, rb, rt)
        v = iy_cache.get(key)
        if v is None:
            if len(iy_cache) > 8:
                iy_cache.clear()
            hh = 1e-4
            v = iy_cache[key] = ((R.mass(tb + hh * rb, tt0 + hh * rt)[3] - R.mass(tb - hh * rb, tt0 - hh * rt)[3])
                                 / (2 * hh))
        return v

    thrust_cache: dict = {}

    def thrust(thr0, tb, tt0):
        """(tx, tz, pitching moment) of the runs' thrust (None where zero), cached per throttle and shape."""
        key = (thr0, tb, tt0)
        v = thrust_cache.get(key)
        if v is None:
            if len(thrust_cache) > 8:
                thrust_cache.clear()
            sh = shape(tb, tt0)[0]
            v = thrust_cache[key] = model.thrust_arrays((thr0 + off_thr) * tmax, sh[6], sh[7])
        return v

    off_de, off_thr = R.off[3], R.off[5]
    cdp = R.cdp

    def rhs(t, Y, p, r, check=False):
        # FlightModel.rhs_many over runs, with the runs' winds, table look-up, mass terms and thrust
        counter[0] += 1
        u, w, q, theta, _, _ = Y
        iota, tb, tt0, de0, da, thr0 = p
        de = de0 + off_de
        st, ct = np.sin(theta), np.cos(theta)
        if wind.still:
            ua, wa = u, w
        else:
            ua, wa = air_relative(u, w, st, ct, *wind.at(t))
        V2 = ua * ua + wa * wa
        V = np.sqrt(V2)
        alpha = np.arctan2(wa, ua)
        sh, tt = shape(tb, tt0)
        ti = tt - tb
        if check:  # the model's scope, at every step's state: flag and freeze, never extrapolate quietly
            bad = ~(V >= 1e-3)
            out_t = (np.abs(alpha - mid_a) > half_a) | (np.abs(de - mid_e) > half_e) | bad
            if varied_tail:
                out_t |= np.abs(ti - mid_t) > half_t
            if out_t.any():
                flag(bad, "diverged", t)
                flag(out_t, "left_table", t)
            if not (shared_ok(iota, tb, da) and (varied_tail or lo_t <= ti <= hi_t)):
                flag(alive, "left_table", t)  # a shared axis (the common schedule) is outside the table
        if frozen[0]:
            V = np.where(alive, V, 1.0)  # frozen runs: any finite numbers (their derivatives are zeroed)
            V2 = V * V
        red = table.reduce(iota, tb, da, None if varied_tail else ti)
        v = table.interp(red, alpha, de, ti if varied_tail else None)
        rb, rt = r[1], r[2]
        idot = None if rb == 0.0 and rt == 0.0 else iy_rate(tb, tt0, rb, rt)
        dY = model.rhs_many(Y, st, ct, ua, wa, V, V2, v, sh, cdp, thrust(thr0, tb, tt0), idot, rho,
                            out=np.empty_like(Y))
        if frozen[0]:
            dY[:, ~alive] = 0.0  # frozen runs
        return dY, alpha, V

    ground_h = _ground_threshold(model, scenario, S)
    dt = 1.0 / rate_hz
    T = scenario.duration
    nsteps = int(round(T * rate_hz))
    if abs(nsteps * dt - T) > 1e-9 * max(1.0, T):
        raise InputError(f"the duration {T:g} s is not a whole number of steps at {rate_hz:g} Hz")
    Y = np.array([rs.y0 for rs in S]).T.copy()  # (6, n)
    h0 = -Y[5].copy()
    every = max(1, int(round(rate_hz / trace_rate_hz)))
    tr_local = {k: live_idx.index(k) for k in traces if k in live_idx}
    trace_buf = {k: [] for k in tr_local}
    a_pk = np.full(n, -np.inf)
    a_mn = np.full(n, np.inf)
    v_mn = np.full(n, np.inf)
    h_mn = h0.copy()
    q_pk = np.zeros(n)
    V0 = None
    p0, r0 = act_at(0.0)
    for k in range(nsteps):
        t = k * dt
        hd = 0.5 * dt
        pm, rm = act_at(t + hd)
        p1, r1 = act_at(t + dt) if k + 1 < nsteps else paths.at_list(t + dt)
        # stage rates as the batch simulator's f(t, y): the path's slope at each stage time
        k1, alpha, V = rhs(t, Y, p0, r0, True)
        if V0 is None:
            V0 = V.copy()
        a_pk = np.maximum(a_pk, np.where(alive, alpha, -np.inf))
        a_mn = np.minimum(a_mn, np.where(alive, alpha, np.inf))
        v_mn = np.minimum(v_mn, np.where(alive, V, np.inf))
        if k % every == 0 and tr_local:
            for gi, li in tr_local.items():
                trace_buf[gi].append((t, float(alpha[li]), float(V[li]), float(-Y[5, li]), float(Y[4, li]),
                                      float(Y[3, li])))
        k2 = rhs(t + hd, Y + hd * k1, pm, rm)[0]
        k3 = rhs(t + hd, Y + hd * k2, pm, rm)[0]
        k4 = rhs(t + dt, Y + dt * k3, p1, r1)[0]
        Y = Y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        fin = np.isfinite(Y).all(axis=0)
        if not fin.all():
            flag(~fin, "diverged", t + dt)
            Y[:, ~fin] = 0.0
        h = -Y[5]
        h_mn = np.minimum(h_mn, np.where(alive, h, np.inf))
        q_pk = np.maximum(q_pk, np.where(alive, np.abs(Y[2]), 0.0))
        if ground_h is not None:
            grd = h <= ground_h
            if grd.any():
                flag(grd, "ground", t + dt)
        p0, r0 = p1, r1
        if progress is not None and (k % 250 == 0 or k + 1 == nsteps):
            progress((k + 1) / nsteps)
        if not alive.any():
            break
    _, alpha, V = rhs(T, Y, p0, r0, True)
    a_pk = np.maximum(a_pk, np.where(alive, alpha, -np.inf))
    a_mn = np.minimum(a_mn, np.where(alive, alpha, np.inf))
    for gi, li in tr_local.items():
        trace_buf[gi].append((T, float(alpha[li]), float(V[li]), float(-Y[5, li]), float(Y[4, li]), float(Y[3, li])))
    ok = alive
    li = np.array(live_idx)
    vals = {"alpha_peak_deg": np.degrees(a_pk), "alpha_min_deg": np.degrees(a_mn), "alpha_final_deg": np.degrees(alpha),
            "V_initial_m_s": V0, "V_final_m_s": V, "V_min_m_s": v_mn, "altitude_change_m": -Y[5] - h0,
            "altitude_min_m": h_mn, "q_peak_deg_s": np.degrees(q_pk)}
    for kname, arr in vals.items():
        a = np.array(arr, dtype=float)
        a[~np.isfinite(a)] = np.nan  # a run flagged at its first evaluation has no extremes either
        if kname in ("alpha_final_deg", "V_final_m_s", "altitude_change_m"):
            a = np.where(ok, a, np.nan)  # a flagged run has no final state inside the model
        out[kname][li] = a
    for j, gi in enumerate(live_idx):
        if why[j]:
            flags[gi] = why[j]
            flag_t[gi] = when[j]
            notes.append(f"run {gi}: {FLAGS[why[j]]} at t = {when[j]:.3f} s")
    res.traces = {gi: {name: np.array([row[c] for row in buf]) for c, name in
                       enumerate(("t", "alpha", "V", "altitude", "x", "theta"))} for gi, buf in trace_buf.items()}
    res.steps = nsteps
    res.evaluations = counter[0]
    return res

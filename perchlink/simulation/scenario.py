"""Scenarios as data: ``sim/scenarios/*.toml`` (schema in ``sim/scenarios/README.md``).

A scenario starts from a trim point, schedules commands (steps, ramps, doublets, and the paper's
quasi-static maneuvers, whose trim solutions along the morph path become the commanded inputs),
and sets the environment. :func:`command_schedules` turns it into one piecewise-linear command per
actuator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..dynamics.actuators import PiecewiseLinear
from ..dynamics.contact import PERCH_KINDS, Perch
from ..dynamics.environment import Environment, Gust, Turbulence
from ..dynamics.model import ACTUATORS, FlightModel
from ..dynamics.trim import TrimPoint, trim
from ..dynamics.turbulence import dryden_from_table
from ..errors import InputError
from ..geometry.aircraft import _Fields, read_toml

COMMAND_KINDS = ("step", "ramp", "doublet")


@dataclass(frozen=True)
class Command:
    actuator: str
    kind: str
    t_start: float
    t_end: float  # ramp end; doublet: end of the second half
    value: float | None  # absolute target (SI), or None when relative
    delta: float | None  # change relative to the schedule at t_start (SI)


@dataclass(frozen=True)
class Maneuver:
    """The paper's quasi-static maneuver: trims along a morph path fed as commanded inputs."""

    t_start: float
    t_end: float
    alpha_start: float
    alpha_end: float
    config_end: dict[str, float]
    steps: int = 21


@dataclass
class Scenario:
    name: str
    description: str
    duration: float
    alpha0: float
    gamma0: float
    altitude0: float
    config0: dict[str, float]
    environment: Environment
    commands: tuple[Command, ...] = ()
    maneuver: Maneuver | None = None
    output_rate: float = 250.0
    source: str = ""
    text: str = ""
    extras: dict = field(default_factory=dict)
    #: Ground altitude (m, the frame of ``altitude0``: -z), None: no ground; a perch target; whether a
    #: batch run ends at a crash (perchlink.dynamics.contact).
    ground: float | None = 0.0
    perch: Perch | None = None
    stop_at_crash: bool = True


def _angle_or_throttle(name: str, v: float) -> float:
    return v if name == "throttle" else math.radians(v)


def _config_table(t: _Fields) -> dict[str, float]:
    out = {}
    for k in t.d:
        name = k[:-4] if k.endswith("_deg") else k
        if name not in ACTUATORS:
            raise InputError(f"unknown actuator '{name}' (known: {', '.join(ACTUATORS)})", file=t.file,
                             field=t.path(k))
        out[name] = _angle_or_throttle(name, t.num(k))
    return out


def _flag(t: _Fields, key: str, default: bool) -> bool:
    v = t.d.get(key, default)
    if not isinstance(v, bool):
        raise InputError("must be true or false", file=t.file, field=t.path(key))
    return v


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; errors name the file, the field and the reason."""
    path = Path(path)
    top, raw = read_toml(path, "scenario")
    data, text = top.d, raw.decode("utf-8")
    ini = top.table("initial", required=False)
    envt = top.table("environment", required=False)
    gusts = tuple(Gust(g.num("t_start_s"), g.num("duration_s", positive=True), g.num("wx_m_s", 0.0),
                       g.num("wz_m_s", 0.0)) for g in envt.tables("gust", required=False))
    if envt.has("turbulence"):
        tt = envt.table("turbulence")
        gusts += (Turbulence(tt.num("sigma_x_m_s", 0.0, nonneg=True), tt.num("sigma_z_m_s", 0.0, nonneg=True),
                             tt.num("corner_hz", 0.1, positive=True), int(tt.num("seed", 0.0, nonneg=True)),
                             tt.num("t_start_s", 0.0), tt.num("t_end_s", math.inf)),)
    if envt.has("dryden"):
        gusts += (dryden_from_table(envt.table("dryden"), ini.num("altitude_m", 100.0)),)
    env = Environment(envt.num("altitude_m", 0.0), envt.num("wind_x_m_s", 0.0), envt.num("wind_z_m_s", 0.0),
                      gusts)
    duration = top.num("duration_s", positive=True)
    cmds = []
    for c in top.tables("command", required=False):
        name = c.text("actuator", choices=ACTUATORS)
        kind = c.text("kind", choices=COMMAND_KINDS)
        unit = "" if name == "throttle" else "_deg"
        has_v, has_d = c.has("value" + unit), c.has("delta" + unit)
        if kind == "doublet":
            t0 = c.num("t_start_s", nonneg=True)
            cmds.append(Command(name, kind, t0, t0 + 2 * c.num("half_period_s", positive=True), None,
                                _angle_or_throttle(name, c.num("amplitude" + unit))))
            continue
        if has_v == has_d:
            raise InputError(f"give exactly one of value{unit} (absolute) or delta{unit} (relative)",
                             file=path, field=c.prefix)
        key = ("value" if has_v else "delta") + unit
        v = _angle_or_throttle(name, c.num(key))
        if kind == "step":
            t0 = c.num("t_s", nonneg=True)
            t1 = t0
        else:
            t0, t1 = c.num("t_start_s", nonneg=True), c.num("t_end_s")
            if t1 <= t0:
                raise InputError("t_end_s must be after t_start_s", file=path, field=c.path("t_end_s"))
        cmds.append(Command(name, kind, t0, t1, v if has_v else None, None if has_v else v))
    man = None
    if "maneuver" in data:
        mt = top.table("maneuver")
        t0, t1 = mt.num("t_start_s", nonneg=True), mt.num("t_end_s")
        if t1 <= t0:
            raise InputError("t_end_s must be after t_start_s", file=path, field="maneuver.t_end_s")
        man = Maneuver(t0, t1, math.radians(mt.num("alpha_start_deg", ini.num("alpha_deg", 0.0))),
                       math.radians(mt.num("alpha_end_deg")), _config_table(mt.table("config_end", False)),
                       int(mt.num("steps", 21, positive=True)))
    gt = top.table("ground", required=False)
    ground = gt.num("altitude_m", 0.0) if _flag(gt, "enabled", True) else None
    perch = None
    if top.has("perch"):
        pt = top.table("perch")
        kind = pt.text("kind", "point", PERCH_KINDS)
        perch = Perch(pt.num("x_m"), pt.num("altitude_m"), kind,
                      pt.num("length_m", positive=True) if kind == "bar" else 0.0,
                      pt.num("capture_radius_m", 0.1, positive=True),
                      pt.num("capture_speed_m_s", positive=True) if pt.has("capture_speed_m_s") else None)
        if ground is not None and perch.altitude <= ground:
            raise InputError(f"the perch ({perch.altitude:g} m) must be above the ground ({ground:g} m)",
                             file=path, field="perch.altitude_m")
    return Scenario(top.text("name", path.stem), top.text("description", ""), duration,
                    math.radians(ini.num("alpha_deg", 0.0)), math.radians(ini.num("gamma_deg", 0.0)),
                    ini.num("altitude_m", 100.0), _config_table(ini.table("config", False)), env,
                    tuple(cmds), man, top.num("output_rate_hz", 250.0, positive=True), str(path), text,
                    ground=ground, perch=perch, stop_at_crash=_flag(gt, "stop_at_crash", True))


def resolve_scenario(arg: str | Path) -> Path:
    """A scenario path, or the name of a shipped one (cruise, perch, pitch_up, doublet)."""
    from .. import shipped_file

    return shipped_file(arg, "scenarios", "scenario")


# ------------------------------------------------------------------ schedules

def _limits(f: PiecewiseLinear, t: float) -> tuple[float, float]:
    """Left and right limits of a schedule at t (before its first knot a schedule holds its first value)."""
    return f.left(t), f(t)


def add_schedules(a: PiecewiseLinear, b: PiecewiseLinear) -> PiecewiseLinear:
    """Sum of two piecewise-linear schedules (steps kept as repeated knots)."""
    ts, vs = [], []
    for t in np.unique(np.concatenate([a.t, b.t])):
        la, ra = _limits(a, t)
        lb, rb = _limits(b, t)
        if abs((la + lb) - (ra + rb)) > 1e-15 and ts:
            ts.append(t)
            vs.append(la + lb)
        ts.append(t)
        vs.append(ra + rb)
    return PiecewiseLinear(np.array(ts), np.array(vs))


def initial_trim(model: FlightModel, sc: Scenario) -> TrimPoint:
    tp = trim(model, sc.alpha0, sc.config0, sc.gamma0)
    if not tp.trimmable:
        raise InputError(f"the initial point (alpha {math.degrees(sc.alpha0):g} deg) is not trimmable: "
                         f"{tp.status}", file=sc.source, field="initial")
    return tp


def maneuver_trims(model: FlightModel, sc: Scenario, tp0: TrimPoint) -> list[tuple[float, TrimPoint]]:
    """Trim points along a quasi-static maneuver's path (linear in time between start and end)."""
    man = sc.maneuver
    out = []
    for s in np.linspace(0.0, 1.0, man.steps):
        t = man.t_start + s * (man.t_end - man.t_start)
        cfg = {k: tp0.config[k] + s * (man.config_end.get(k, tp0.config[k]) - tp0.config[k])
               for k in ("iota", "theta_b", "theta_t", "delta_a")}
        alpha = man.alpha_start + s * (man.alpha_end - man.alpha_start)
        tp = trim(model, alpha, cfg, sc.gamma0)
        if not tp.trimmable:
            raise InputError(f"maneuver point at t = {t:g} s (alpha {math.degrees(alpha):.2f} deg) is not "
                             f"trimmable: {tp.status}", file=sc.source, field="maneuver")
        out.append((t, tp))
    return out


def command_schedules(model: FlightModel, sc: Scenario, tp0: TrimPoint | None = None
                      ) -> tuple[dict[str, PiecewiseLinear], TrimPoint]:
    """One command schedule per actuator (SI), starting from the scenario's initial trim."""
    tp0 = tp0 or initial_trim(model, sc)
    knots = {n: ([0.0], [tp0.config[n]]) for n in ACTUATORS}
    if sc.maneuver:
        for t, tp in maneuver_trims(model, sc, tp0):
            for n in ACTUATORS:
                knots[n][0].append(t)
                knots[n][1].append(tp.config[n])
    sched = {n: PiecewiseLinear(np.array(t), np.array(v)) for n, (t, v) in knots.items()}
    for c in sorted(sc.commands, key=lambda c: c.t_start):
        f = sched[c.actuator]
        if c.kind == "doublet":
            a, t0, t1 = c.delta, c.t_start, c.t_end
            tm = 0.5 * (t0 + t1)
            d = PiecewiseLinear(np.array([t0, t0, tm, tm, t1, t1]), np.array([0.0, a, a, -a, -a, 0.0]))
            sched[c.actuator] = add_schedules(f, d)
            continue
        base = f(c.t_start)
        target = c.value if c.value is not None else base + c.delta
        step = target - base
        if c.kind == "step":
            d = PiecewiseLinear(np.array([c.t_start, c.t_start]), np.array([0.0, step]))
        else:
            d = PiecewiseLinear(np.array([c.t_start, c.t_end]), np.array([0.0, step]))
        sched[c.actuator] = add_schedules(f, d)
    # Commands beyond an actuator's limits are errors in the scenario, not silent clamps.
    for n, f in sched.items():
        a = model.aircraft.actuators[n]
        lo, hi = float(f.v.min()), float(f.v.max())
        if lo < a.min - 1e-9 or hi > a.max + 1e-9:
            unit = (lambda v: f"{v:g}") if n == "throttle" else (lambda v: f"{math.degrees(v):g} deg")
            raise InputError(f"commanded {n} reaches {unit(lo if lo < a.min else hi)}, outside its limits "
                             f"[{unit(a.min)}, {unit(a.max)}]", file=sc.source, field="command")
    return sched, tp0

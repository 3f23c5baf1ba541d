"""The aircraft as plain data, read from a TOML file (schema: ``sim/aircraft/README.md``).

Geometry frame (the frame of the file, as in AVL and AeroSandbox): x aft from the nose, y to the
right, z up, metres. Flight-dynamics code uses body axes (x forward, z down) about the cg; the
conversion lives in :func:`geometry_to_body`.

Morphing follows the paper's Fig. 2 / Fig. 6:

* ``iota``    wing incidence of the outer wing sections (leading edge up positive);
* ``theta_b`` tail-boom angle about the boom hinge (negative swings the boom and tail down);
* ``theta_t`` tail angle with respect to the boom (leading edge up positive).

A boom swung down by ``theta_b`` tilts the tail leading edge up by ``-theta_b``, so the tail's incidence
with respect to the fuselage is ``theta_t - theta_b`` (:func:`tail_incidence`). In the lifting-line
model, rotations enter the boundary condition (small-angle theory); only the boom moves the tail.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError
from .airfoil import THIN, Polar, load_polar

COMPONENTS = ("wing_body", "tail")
SURFACE_FRAMES = ("body", "outer_wing", "tail")
MASS_FRAMES = ("body", "outer_wing", "boom", "tail")
ACTUATOR_KINDS = ("morph", "control", "throttle")
#: Actuators every aircraft must define (the longitudinal model's inputs).
REQUIRED_ACTUATORS = ("iota", "theta_b", "theta_t", "delta_e", "delta_a", "throttle")


@dataclass(frozen=True)
class Station:
    """One spanwise station of a lifting surface (surface-local coordinates, geometry frame)."""

    y: float
    x_qc: float
    z: float
    chord: float
    twist: float  # rad, leading edge up positive
    airfoil: str


@dataclass(frozen=True)
class ControlSurface:
    """A trailing-edge flap driven by one actuator over a span range of its surface."""

    actuator: str
    y_start: float
    y_end: float
    chord_fraction: float
    gain: float = 1.0


@dataclass(frozen=True)
class Surface:
    name: str
    component: str  # which load bucket: "wing_body" or "tail"
    frame: str  # "body", "outer_wing" (rotates by iota) or "tail" (carried by the boom)
    stations: tuple[Station, ...]
    controls: tuple[ControlSurface, ...] = ()
    symmetric: bool = True


@dataclass(frozen=True)
class Actuator:
    """A morphing or control degree of freedom. Angles in rad, rates in rad/s (throttle: 1, 1/s)."""

    name: str
    kind: str
    min: float
    max: float
    rate: float
    default: float
    description: str = ""


@dataclass(frozen=True)
class MassItem:
    name: str
    mass: float
    x: float
    z: float
    iyy: float  # about the item's own cg, kg m^2
    frame: str  # "body", "outer_wing", "boom" (about the hinge) or "tail" (about the pivot)


@dataclass(frozen=True)
class Reference:
    area: float
    span: float
    chord: float  # mean aerodynamic chord c_bar
    x: float  # moment reference point, geometry frame
    z: float
    speed: float  # speed used for section Reynolds numbers


@dataclass(frozen=True)
class Boom:
    hinge_x: float
    hinge_z: float
    length: float  # hinge to tail pivot along the boom


@dataclass(frozen=True)
class Propulsion:
    max_thrust: float
    x: float
    z: float
    angle: float  # thrust-line incidence, rad, positive nose-up


AERO_MODELS = ("surfaces", "coefficients")
DYNAMIC_PRESSURES = ("tas", "eas")
INDUCED_ON = ("linear", "total")
#: Morphing actuators: a coefficient aircraft holds them at 0 (min = max = 0).
MORPH_ACTUATORS = ("iota", "theta_b", "theta_t")


@dataclass(frozen=True)
class CoefficientAero:
    """Aerodynamics given as stability derivatives (per rad, on S and c_bar), read from
    ``[aerodynamics] model = "coefficients"``. Formulas: :mod:`perchlink.aero.coefficients`.

    Lift ``CL = blend(alpha) + CL_q q_hat + CL_alphadot alphadot_hat + CL_delta_e delta_e + CL_delta_a delta_a``,
    drag ``CD = CD0 + CD_alpha alpha + k CLx^2 + CD_q q_hat + CD_delta_e |delta_e| + CD_delta_a |delta_a|``
    with ``CLx`` the linear ``CL0 + CL_alpha alpha`` (``induced_on = "linear"``, ArduPilot) or the whole
    CL (``"total"``, the textbook polar), moment about the reference point
    ``Cm = Cm0 + Cm_alpha alpha + Cm_q q_hat + Cm_alphadot alphadot_hat + Cm_delta_e delta_e + Cm_delta_a delta_a``.
    """

    CL0: float = 0.0
    CL_alpha: float = 0.0
    CL_q: float = 0.0
    CL_alphadot: float = 0.0
    CL_delta_e: float = 0.0
    CL_delta_a: float = 0.0
    stall_M: float | None = None  # Beard-McLain sigmoid sharpness (None: linear lift everywhere)
    stall_alpha0: float = 0.0  # rad, blend centre
    alpha_clamp: float | None = None  # rad: ArduPilot clamps alpha to alpha0 +- this in its lift only
    CD0: float = 0.0
    CD_alpha: float = 0.0
    k_induced: float = 0.0  # CD = ... + k CLx^2
    induced_on: str = "linear"
    CD_q: float = 0.0
    CD_delta_e: float = 0.0
    CD_delta_a: float = 0.0
    Cm0: float = 0.0
    Cm_alpha: float = 0.0
    Cm_q: float = 0.0
    Cm_alphadot: float = 0.0
    Cm_delta_e: float = 0.0
    Cm_delta_a: float = 0.0
    dynamic_pressure: str = "tas"  # "tas": 0.5 rho V^2, q c/(2V); "eas": ArduPilot's 0.5 rho EAS^2, q c/(2 EAS)
    source_note: str = ""


@dataclass(frozen=True)
class Aircraft:
    name: str
    reference: Reference
    surfaces: tuple[Surface, ...]
    actuators: dict[str, Actuator]
    masses: tuple[MassItem, ...]
    boom: Boom
    propulsion: Propulsion
    airfoil_dirs: tuple[Path, ...] = ()
    parasite_drag_area: float = 0.0  # m^2, drag the lifting surfaces do not see (pod, boom, interference)
    database: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # axis -> (min, max, step)
    source: str = ""  # file it came from
    sha256: str = ""  # of that file's bytes
    text: str = ""  # the file's text, kept so logs can attach it
    kind: str = "surfaces"  # "surfaces" (lifting line + aero database) or "coefficients" (stability derivatives)
    coefficients: "CoefficientAero | None" = None  # the derivative table of a "coefficients" aircraft

    @property
    def is_coefficient(self) -> bool:
        """True for an aircraft given by stability derivatives (no surfaces, no aero database)."""
        return self.kind == "coefficients"

    @property
    def mass(self) -> float:
        return float(sum(m.mass for m in self.masses))

    def default_config(self) -> dict[str, float]:
        return {n: a.default for n, a in self.actuators.items()}

    def polar(self, name: str) -> Polar:
        return load_polar(name, self.airfoil_dirs)

    def check_config(self, config: dict[str, float], *, where: str = "configuration") -> None:
        """Raise InputError if a configuration names an unknown actuator or leaves its limits."""
        for k, v in config.items():
            if k not in self.actuators:
                raise InputError(f"unknown actuator '{k}' (known: {', '.join(self.actuators)})", field=k)
            a = self.actuators[k]
            if not math.isfinite(v) or v < a.min - 1e-9 or v > a.max + 1e-9:
                raise InputError(f"{where}: {k} = {_fmt(a, v)} outside [{_fmt(a, a.min)}, {_fmt(a, a.max)}]",
                                 field=k)


def _fmt(a: Actuator, v: float) -> str:
    return f"{v:g}" if a.kind == "throttle" else f"{math.degrees(v):g} deg"


# ---------------------------------------------------------------- configuration-dependent placement

def tail_incidence(config: dict[str, float]) -> float:
    """Tail incidence with respect to the fuselage x-axis (rad, leading edge up)."""
    return config.get("theta_t", 0.0) - config.get("theta_b", 0.0)


def _rot(dx: float, dz: float, phi: float) -> tuple[float, float]:
    """Rotate (dx, dz) in the geometry x-z plane; positive phi turns the aft direction upward."""
    c, s = math.cos(phi), math.sin(phi)
    return dx * c - dz * s, dx * s + dz * c


def tail_pivot(aircraft: Aircraft, config: dict[str, float]) -> tuple[float, float]:
    """Geometry-frame (x, z) of the tail pivot at the boom tip for this configuration."""
    b = aircraft.boom
    dx, dz = _rot(b.length, 0.0, config.get("theta_b", 0.0))
    return b.hinge_x + dx, b.hinge_z + dz


def surface_placement(aircraft: Aircraft, surface: Surface, config: dict[str, float]) -> tuple[float, float, float]:
    """(dx, dz, incidence): translation of the surface's stations and the incidence added to them."""
    if surface.frame == "body":
        return 0.0, 0.0, 0.0
    if surface.frame == "outer_wing":
        return 0.0, 0.0, config.get("iota", 0.0)
    px, pz = tail_pivot(aircraft, config)
    return px, pz, tail_incidence(config)


def carried_mass(hx, hz, length, boom_s, tail_s, fixed, total, own, theta_b, theta_t, cos, sin):
    """Mass, cg (x, z), I_y about the cg and the tail pivot's x of a configuration, from :class:`_MassModel`'s
    per-frame sums (``fixed``: body and outer wings; ``boom_s``, ``tail_s``: the carried frames), the boom
    hinge (hx, hz) and length, over any ``cos``/``sin`` (math's in the right-hand side, CasADi's in the
    optimizer's). ``_MassModel._rot`` and ``_carried`` written out (same operations, same order): this runs in
    the ODE right-hand side."""
    cb, sb = cos(theta_b), sin(theta_b)
    px, pz = hx + length * cb, hz + length * sb  # _rot(length, 0, theta_b): dz * s and dz * c vanish
    s = boom_s
    mx, mz = s[1] * cb - s[2] * sb, s[1] * sb + s[2] * cb
    bx, bz, b2 = s[0] * hx + mx, s[0] * hz + mz, s[0] * (hx * hx + hz * hz) + 2.0 * (hx * mx + hz * mz) + s[3]
    phi = theta_b - theta_t
    c, sn = cos(phi), sin(phi)
    s = tail_s
    mx, mz = s[1] * c - s[2] * sn, s[1] * sn + s[2] * c
    tx, tz, t2 = s[0] * px + mx, s[0] * pz + mz, s[0] * (px * px + pz * pz) + 2.0 * (px * mx + pz * mz) + s[3]
    f = fixed
    xc, zc = (f[1] + bx + tx) / total, (f[2] + bz + tz) / total
    iy = own + f[3] + b2 + t2 - total * (xc * xc + zc * zc)
    return total, xc, zc, iy, px


class _MassModel:
    """Per-frame mass sums of an aircraft, so cg and I_y of any configuration cost a few trig ops.

    For items carried by a frame rotated by R about a point h: sum m p = m_f h + R sum m r and
    sum m |p|^2 = m_f |h|^2 + 2 h . R sum m r + sum m |r|^2 (r: item position in the frame).
    """

    def __init__(self, aircraft: Aircraft):
        self.boom = aircraft.boom
        self.aircraft = aircraft
        sums = {f: [0.0, 0.0, 0.0, 0.0] for f in MASS_FRAMES}  # m, m x, m z, m |r|^2
        own = 0.0
        for it in aircraft.masses:
            a = sums[it.frame]
            a[0] += it.mass
            a[1] += it.mass * it.x
            a[2] += it.mass * it.z
            a[3] += it.mass * (it.x * it.x + it.z * it.z)
            own += it.iyy
        fixed = [sums["body"][k] + sums["outer_wing"][k] for k in range(4)]
        self.fixed, self.boom_s, self.tail_s, self.own = fixed, sums["boom"], sums["tail"], own
        self.total = fixed[0] + sums["boom"][0] + sums["tail"][0]

    @staticmethod
    def _carried(s: list[float], hx: float, hz: float, phi: float) -> tuple[float, float, float]:
        mx, mz = _rot(s[1], s[2], phi)
        return s[0] * hx + mx, s[0] * hz + mz, s[0] * (hx * hx + hz * hz) + 2.0 * (hx * mx + hz * mz) + s[3]

    def at(self, theta_b: float, theta_t: float) -> tuple[float, float, float, float]:
        b = self.boom
        m, xc, zc, iy, _ = carried_mass(b.hinge_x, b.hinge_z, b.length, self.boom_s, self.tail_s, self.fixed,
                                        self.total, self.own, theta_b, theta_t, math.cos, math.sin)
        return m, xc, zc, iy


def mass_properties(aircraft: Aircraft, config: dict[str, float]) -> tuple[float, float, float, float]:
    """(mass, x_cg, z_cg, I_y about the cg) for a configuration, geometry frame.

    Boom items rotate with the boom about the hinge; tail items ride on the boom and rotate with the
    tail's attitude about the pivot; outer-wing items rotate about their own quarter-chord line
    (a negligible cg shift, neglected). Runs inside the ODE right-hand side, hence the precomputed sums.
    """
    mm = aircraft.__dict__.get("_mass_model")
    if mm is None:
        mm = _MassModel(aircraft)
        object.__setattr__(aircraft, "_mass_model", mm)  # a cache, not state: the aircraft stays plain data
    return mm.at(config.get("theta_b", 0.0), config.get("theta_t", 0.0))


def geometry_to_body(x: float, z: float, x_ref: float, z_ref: float) -> tuple[float, float]:
    """Geometry-frame point to body axes (x forward, z down) with origin at (x_ref, z_ref)."""
    return -(x - x_ref), -(z - z_ref)


# ---------------------------------------------------------------- loading and validation

class _Fields:
    """Typed access to one TOML table, with errors that name the file and the field path."""

    def __init__(self, data: dict, file: Path, prefix: str):
        self.d, self.file, self.prefix = data, file, prefix

    def path(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def has(self, key: str) -> bool:
        return key in self.d

    def num(self, key: str, default: float | None = None, *, positive: bool = False,
            nonneg: bool = False) -> float:
        if key not in self.d:
            if default is None:
                raise InputError("missing required field", file=self.file, field=self.path(key))
            return float(default)
        v = self.d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"must be a finite number, got {v!r}", file=self.file, field=self.path(key))
        if positive and v <= 0:
            raise InputError(f"must be > 0, got {v!r}", file=self.file, field=self.path(key))
        if nonneg and v < 0:
            raise InputError(f"must be >= 0, got {v!r}", file=self.file, field=self.path(key))
        return float(v)

    def text(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        if key not in self.d:
            if default is None:
                raise InputError("missing required field", file=self.file, field=self.path(key))
            return default
        v = self.d[key]
        if not isinstance(v, str):
            raise InputError(f"must be a string, got {v!r}", file=self.file, field=self.path(key))
        if choices and v not in choices:
            raise InputError(f"must be one of {', '.join(choices)}; got '{v}'", file=self.file,
                             field=self.path(key))
        return v

    def table(self, key: str, required: bool = True) -> "_Fields":
        v = self.d.get(key)
        if v is None:
            if required:
                raise InputError("missing required table", file=self.file, field=self.path(key))
            v = {}
        if not isinstance(v, dict):
            raise InputError("must be a table", file=self.file, field=self.path(key))
        return _Fields(v, self.file, self.path(key))

    def tables(self, key: str, required: bool = True) -> list["_Fields"]:
        v = self.d.get(key)
        if v is None:
            if required:
                raise InputError("missing required array of tables", file=self.file, field=self.path(key))
            return []
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            raise InputError("must be an array of tables ([[...]])", file=self.file, field=self.path(key))
        return [_Fields(t, self.file, f"{self.path(key)}[{i}]") for i, t in enumerate(v)]


def read_toml(path: str | Path, what: str) -> tuple[_Fields, bytes]:
    """A TOML input file as typed fields (and its bytes); a missing or malformed file is an InputError."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} file not found", file=path)
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"not valid TOML: {e}", file=path) from None
    return _Fields(data, path, ""), raw


def _read_actuators(top: _Fields, path: Path, *, fixed: tuple[str, ...] = ()) -> dict[str, Actuator]:
    """The ``[actuators.NAME]`` tables. Names in ``fixed`` (a coefficient aircraft's morph degrees of
    freedom and its flaperon) may be omitted, and are then held at 0 (min = max = 0); a morph actuator
    given anyway must be min = max = 0."""
    acts: dict[str, Actuator] = {}
    at = top.table("actuators")
    for name in at.d:
        a = at.table(name)
        kind = a.text("kind", choices=ACTUATOR_KINDS)
        if kind == "throttle":
            lo, hi, rate, dflt = a.num("min", 0.0), a.num("max", 1.0), a.num("rate_per_s", positive=True), \
                a.num("default", 0.0)
        else:
            rad = math.radians
            lo, hi = rad(a.num("min_deg")), rad(a.num("max_deg"))
            rate, dflt = rad(a.num("rate_deg_s", positive=True)), rad(a.num("default_deg", 0.0))
        if name in fixed and name in MORPH_ACTUATORS:
            if lo != 0.0 or hi != 0.0 or dflt != 0.0:
                raise InputError(f"a coefficient aircraft does not morph: '{name}' must have min_deg = max_deg = "
                                 "default_deg = 0 (or be left out)", file=path, field=a.prefix)
        elif not lo < hi:
            raise InputError("min must be below max", file=path, field=a.prefix)
        if not lo <= dflt <= hi:
            raise InputError("default outside [min, max]", file=path, field=a.prefix)
        acts[name] = Actuator(name, kind, lo, hi, rate, dflt, a.text("description", ""))
    for name in fixed:
        if name not in acts:
            kind = "morph" if name in MORPH_ACTUATORS else "control"
            acts[name] = Actuator(name, kind, 0.0, 0.0, 1.0, 0.0, "held at 0: not in this aircraft's file")
    for name in REQUIRED_ACTUATORS:
        if name not in acts:
            raise InputError(f"missing actuator '{name}' (required: {', '.join(REQUIRED_ACTUATORS)})",
                             file=path, field=f"actuators.{name}")
    return acts


def load_aircraft(path: str | Path) -> Aircraft:
    """Read and validate an aircraft file. Every error names the file, the field and the reason."""
    path = Path(path)
    top, raw = read_toml(path, "aircraft")
    data = top.d
    if top.table("aerodynamics", required=False).d.get("model") == "flat_plate_glider":
        raise InputError("a flat-plate perching glider (perchlink.dynamics.glider_model): `perchlink optimize perch` "
                         "flies it; trim, modes, simulate and the SITL need a lifting-surface or coefficient "
                         "aircraft", file=path, field="aerodynamics.model")
    if top.table("aerodynamics", required=False).text("model", "surfaces", AERO_MODELS) == "coefficients":
        return _load_coefficient_aircraft(top, raw, path)

    r = top.table("reference")
    ref = Reference(r.num("area_m2", positive=True), r.num("span_m", positive=True),
                    r.num("chord_m", positive=True), r.num("x_m"), r.num("z_m", 0.0),
                    r.num("speed_m_s", 15.0, positive=True))

    dirs_raw = data.get("airfoil_dirs", ["../airfoils"])
    if not isinstance(dirs_raw, list) or not all(isinstance(d, str) for d in dirs_raw):
        raise InputError("must be a list of folder names", file=path, field="airfoil_dirs")
    airfoil_dirs = tuple((path.parent / d).resolve() for d in dirs_raw)

    surfaces = []
    for s in top.tables("surface"):
        name = s.text("name")
        stations = []
        for st in s.tables("station"):
            stations.append(Station(st.num("y_m"), st.num("x_qc_m"), st.num("z_m", 0.0),
                                    st.num("chord_m", positive=True), math.radians(st.num("twist_deg", 0.0)),
                                    st.text("airfoil")))
        if len(stations) < 2:
            raise InputError("a surface needs at least 2 stations", file=path, field=f"{s.prefix}.station")
        ys = [st.y for st in stations]
        if any(b <= a for a, b in zip(ys, ys[1:])):
            raise InputError(f"station y_m must increase strictly from root to tip, got {ys}",
                             file=path, field=f"{s.prefix}.station.y_m")
        symmetric = bool(s.d.get("symmetric", True))
        if symmetric and ys[0] < 0:
            raise InputError("a symmetric surface is given from y_m >= 0 outward", file=path,
                             field=f"{s.prefix}.station[0].y_m")
        controls = []
        for c in s.tables("control", required=False):
            cs = ControlSurface(c.text("actuator"), c.num("y_start_m"), c.num("y_end_m"),
                                c.num("chord_fraction", positive=True), c.num("gain", 1.0))
            if not (ys[0] - 1e-9 <= cs.y_start < cs.y_end <= ys[-1] + 1e-9):
                raise InputError(f"span range {cs.y_start}..{cs.y_end} must lie inside the surface "
                                 f"({ys[0]}..{ys[-1]}) and increase", file=path, field=c.prefix)
            if cs.chord_fraction >= 1.0:
                raise InputError("chord_fraction must be < 1", file=path, field=c.path("chord_fraction"))
            controls.append(cs)
        surfaces.append(Surface(name, s.text("component", choices=COMPONENTS),
                                s.text("frame", "body", SURFACE_FRAMES), tuple(stations), tuple(controls),
                                symmetric))
    if not surfaces:
        raise InputError("needs at least one [[surface]]", file=path, field="surface")

    acts = _read_actuators(top, path)
    for s in surfaces:
        for c in s.controls:
            if c.actuator not in acts:
                raise InputError(f"control on surface '{s.name}' names unknown actuator '{c.actuator}'",
                                 file=path, field="surface.control.actuator")

    masses = []
    for m in top.tables("mass"):
        masses.append(MassItem(m.text("name"), m.num("mass_kg", positive=True), m.num("x_m"), m.num("z_m", 0.0),
                               m.num("iyy_kg_m2", 0.0, nonneg=True), m.text("frame", "body", MASS_FRAMES)))
    bt = top.table("boom")
    boom = Boom(bt.num("hinge_x_m"), bt.num("hinge_z_m", 0.0), bt.num("length_m", positive=True))
    pt = top.table("propulsion")
    prop = Propulsion(pt.num("max_thrust_n", positive=True), pt.num("x_m", 0.0), pt.num("z_m", 0.0),
                      math.radians(pt.num("angle_deg", 0.0)))

    parasite = top.table("parasite", required=False).num("drag_area_m2", 0.0, nonneg=True)
    db: dict[str, tuple[float, float, float]] = {}
    for axis in top.table("database", required=False).d:
        ax = top.table("database").table(axis)
        lo, hi, step = ax.num("min"), ax.num("max"), ax.num("step", positive=True)
        if not lo < hi:
            raise InputError("min must be below max", file=path, field=ax.prefix)
        db[axis] = (lo, hi, step)

    ac = Aircraft(top.text("name"), ref, tuple(surfaces), acts, tuple(masses), boom, prop, airfoil_dirs, parasite, db,
                  str(path), hashlib.sha256(raw).hexdigest(), raw.decode("utf-8"))
    # Every airfoil named must exist now, not halfway through a database build.
    for s in surfaces:
        for i, st in enumerate(s.stations):
            if st.airfoil != THIN:
                try:
                    ac.polar(st.airfoil)
                except InputError as e:
                    raise InputError(e.reason, file=path, field=f"surface '{s.name}' station[{i}].airfoil") from None
    return ac


#: Keys of the ``[aerodynamics.*]`` tables of a coefficient aircraft (per rad, on S and c_bar).
_COEFF_KEYS = {
    "lift": ("CL0", "CL_alpha", "CL_q", "CL_alphadot", "CL_delta_e", "CL_delta_a"),
    "stall": ("M", "alpha0_rad", "alpha0_deg", "alpha_clamp_rad", "alpha_clamp_deg"),
    "drag": ("CD0", "CD_alpha", "k", "oswald", "induced_on", "CD_q", "CD_delta_e", "CD_delta_a"),
    "moment": ("Cm0", "Cm_alpha", "Cm_q", "Cm_alphadot", "Cm_delta_e", "Cm_delta_a"),
}


def _angle(t: _Fields, stem: str, default: float | None = None, *, positive: bool = False) -> float | None:
    """An angle given as ``STEM_rad`` or ``STEM_deg`` (exactly one), in rad."""
    has_r, has_d = t.has(stem + "_rad"), t.has(stem + "_deg")
    if has_r and has_d:
        raise InputError(f"give {stem}_rad or {stem}_deg, not both", file=t.file, field=t.path(stem))
    if has_r:
        return t.num(stem + "_rad", positive=positive)
    if has_d:
        return math.radians(t.num(stem + "_deg", positive=positive))
    if default is None:
        return None
    return default


def _read_coefficients(top: _Fields, path: Path, ref: Reference) -> CoefficientAero:
    aero = top.table("aerodynamics")
    for k in aero.d:
        if k not in ("model", "dynamic_pressure", "note", *_COEFF_KEYS):
            raise InputError(f"unknown field (known: model, dynamic_pressure, note, "
                             f"{', '.join(_COEFF_KEYS)})", file=path, field=aero.path(k))
    tabs = {}
    for name, keys in _COEFF_KEYS.items():
        t = aero.table(name, required=name == "lift")
        for k in t.d:
            if k not in keys:
                raise InputError(f"unknown coefficient (known here: {', '.join(keys)})", file=path, field=t.path(k))
        tabs[name] = t
    lift, stall, drag, mom = tabs["lift"], tabs["stall"], tabs["drag"], tabs["moment"]
    vals = {k: lift.num(k, 0.0) for k in _COEFF_KEYS["lift"]}
    vals |= {k: mom.num(k, 0.0) for k in _COEFF_KEYS["moment"]}
    vals |= {k: drag.num(k, 0.0) for k in ("CD0", "CD_alpha", "CD_q", "CD_delta_e", "CD_delta_a")}
    if drag.has("k") and drag.has("oswald"):
        raise InputError("give k (CD = CD0 + k CL^2) or oswald (k = 1/(pi e A)), not both", file=path,
                         field=drag.prefix)
    if drag.has("oswald"):
        k = 1.0 / (math.pi * drag.num("oswald", positive=True) * ref.span ** 2 / ref.area)
    else:
        k = drag.num("k", 0.0, nonneg=True)
    M = None
    alpha0 = 0.0
    clamp = None
    if stall.d:
        M = stall.num("M", positive=True)
        alpha0 = _angle(stall, "alpha0", positive=True)
        if alpha0 is None:
            raise InputError("missing required field (alpha0_rad or alpha0_deg)", file=path, field=stall.path("alpha0"))
        clamp = _angle(stall, "alpha_clamp", positive=True)
    return CoefficientAero(**vals, stall_M=M, stall_alpha0=alpha0, alpha_clamp=clamp, k_induced=k,
                           induced_on=drag.text("induced_on", "linear", INDUCED_ON),
                           dynamic_pressure=aero.text("dynamic_pressure", "tas", DYNAMIC_PRESSURES),
                           source_note=aero.text("note", ""))


def _load_coefficient_aircraft(top: _Fields, raw: bytes, path: Path) -> Aircraft:
    """An aircraft given by its stability derivatives: ``[aerodynamics] model = "coefficients"``.

    No surfaces and no aero database: ``[reference]`` (x_m, z_m: the point the moment coefficients
    are about), one ``[mass]`` (mass, cg, I_y about the cg), ``[propulsion]`` and ``[actuators]``; the
    morph actuators are held at 0. Schema: ``sim/aircraft/README.md``.
    """
    for k in ("surface", "boom", "database", "parasite"):
        if k in top.d:
            raise InputError(f"a coefficient aircraft has no [{k}] (its aerodynamics are the "
                             "[aerodynamics] derivatives)", file=path, field=k)
    r = top.table("reference")
    ref = Reference(r.num("area_m2", positive=True), r.num("span_m", positive=True),
                    r.num("chord_m", positive=True), r.num("x_m"), r.num("z_m", 0.0),
                    r.num("speed_m_s", 15.0, positive=True))
    coeffs = _read_coefficients(top, path, ref)
    mass_raw = top.d.get("mass")
    if isinstance(mass_raw, dict):
        mts = [top.table("mass")]
    else:
        mts = top.tables("mass")
    masses = tuple(MassItem(m.text("name", "aircraft"), m.num("mass_kg", positive=True), m.num("x_m"),
                            m.num("z_m", 0.0), m.num("iyy_kg_m2", positive=True if len(mts) == 1 else False,
                                                     nonneg=True), "body") for m in mts)
    if not masses:
        raise InputError("needs a [mass] table (mass_kg, x_m, z_m, iyy_kg_m2)", file=path, field="mass")
    for m in mts:
        if m.text("frame", "body") != "body":
            raise InputError("a coefficient aircraft carries its masses in the body frame only", file=path,
                             field=m.path("frame"))
    pt = top.table("propulsion")
    prop = Propulsion(pt.num("max_thrust_n", positive=True), pt.num("x_m", 0.0), pt.num("z_m", 0.0),
                      math.radians(pt.num("angle_deg", 0.0)))
    acts = _read_actuators(top, path, fixed=(*MORPH_ACTUATORS, "delta_a"))
    return Aircraft(top.text("name"), ref, (), acts, masses, Boom(0.0, 0.0, 0.0), prop, (), 0.0, {},
                    str(path), hashlib.sha256(raw).hexdigest(), raw.decode("utf-8"), "coefficients", coeffs)


def default_aircraft_path() -> Path:
    from .. import SIM_DIR

    return SIM_DIR / "aircraft" / "ares_c.toml"


def resolve_aircraft(arg: str | Path | None) -> Path:
    """A path or the name of a shipped aircraft (``ares_c``) to the aircraft file's path."""
    from .. import shipped_file

    return default_aircraft_path() if arg is None else shipped_file(arg, "aircraft", "aircraft file")


_SHIPPED_BY_SHA: dict[str, Path] = {}


def shipped_aircraft_by_sha() -> dict[str, Path]:
    """sha256 of each shipped aircraft file (``sim/aircraft/*.toml``) -> its path: how a log's attached
    aircraft file is recognised as a shipped one (read once per process)."""
    from .. import SIM_DIR

    if not _SHIPPED_BY_SHA:
        for p in sorted((SIM_DIR / "aircraft").glob("*.toml")):
            _SHIPPED_BY_SHA[hashlib.sha256(p.read_bytes()).hexdigest()] = p
    return _SHIPPED_BY_SHA


def config_from_args(aircraft: Aircraft, sets: list[str] | None, base: dict[str, float] | None = None
                     ) -> dict[str, float]:
    """Parse CLI ``--set name=value`` (angles in degrees, throttle 0..1) into an SI configuration."""
    cfg = dict(base if base is not None else aircraft.default_config())
    for s in sets or []:
        if "=" not in s:
            raise InputError(f"--set expects NAME=VALUE, got '{s}'")
        k, v = (t.strip() for t in s.split("=", 1))
        if k.endswith("_deg"):
            k = k[:-4]
        if k not in aircraft.actuators:
            raise InputError(f"--set: unknown actuator '{k}' (known: {', '.join(aircraft.actuators)})")
        try:
            val = float(v)
        except ValueError:
            raise InputError(f"--set {k}: '{v}' is not a number") from None
        cfg[k] = val if aircraft.actuators[k].kind == "throttle" else math.radians(val)
    aircraft.check_config(cfg, where="--set")
    return cfg


def as_dict(obj: Any) -> Any:
    """Plain-data view (for JSON) of the dataclasses above."""
    from dataclasses import asdict, is_dataclass

    return asdict(obj) if is_dataclass(obj) else obj

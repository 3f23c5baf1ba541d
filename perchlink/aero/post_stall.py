"""Full-envelope aerodynamics: the lifting-line table blended into a flat-plate / Viterna post-stall model.

The aerodynamic database covers the angles of attack its ``[database.alpha]`` axis spans (ARES-C:
-6..16 deg); the lifting line knows nothing of stall beyond its section data. Outside that range the
flight model uses, for each component (wing-body, tail) and each channel X in (CL, CD, Cm):

    X(alpha) = X_plate(alpha) + [X_table(alpha_e) - X_plate(alpha_e)] * g_X(alpha) / g_X(alpha_e)
                                                    for alpha between the table edge alpha_e and +-90 deg
    X(alpha) = X_plate(alpha)                       beyond +-90 deg (flow from the trailing edge)

with alpha_e the table edge on that side (16 deg above, -6 deg below), g_CL = cos^2(a) / sin(a) and
g_CD = g_Cm = cos(a): exactly Viterna & Corrigan's extrapolation (NASA CP-2230, 1982) for CL and CD,
matched to the table at its edge, so the curves are continuous there (not their slopes), and equal to
the flat plate from 90 deg on. The plate (normal-force model, CN = CDmax sin a):

    CL_plate = CDmax sin(a) cos(a) = CDmax/2 sin(2a)
    CD_plate = CDmin + (CDmax - CDmin) sin^2(a)
    CDmax    = 1.11 + 0.018 AR      (Viterna's fit; AR the component's aspect ratio)

Everything is periodic in alpha with period 2 pi (the plate has period pi), so -180 deg = 180 deg.
Limits stated for the tests: at 90 deg CL = 0 and CD = CDmax exactly (the matching terms vanish); at
45 deg CL = CDmax/2 + A2/sqrt(2), A2 = (CL_e - CDmax sin a_e cos a_e) sin a_e / cos^2 a_e Viterna's
matching coefficient (|A2| / sqrt(2) is the model's departure from the plate there).

Pitching moment of a plate: its force acts at the centre of pressure, which travels from the quarter
chord (0 deg) to ``quarter + cp_travel * c`` at 90 deg (mid-chord for cp_travel = 0.25) and to the
three-quarter chord at 180 deg: x_cp = x_qc + cp_travel c (1 - cos a_local). The moment about the
table's reference point is that of the force (CL, CD) applied there.

Tail: the plate is evaluated at the tail's local angle a + i_t (i_t its incidence to the fuselage x
axis, downwash neglected: past stall the wing's wake no longer follows a lifting line), on its
projected planform area S_t (coefficients on S: times S_t / S), about its own quarter chord at the
boom tip. The downwash channels (eps, d eps / d alpha) fade out with the cos(a) weight; the other
slope channels of the Datcom rotary derivatives are held at their table-edge values.

Only alpha is extended: the morph and control axes (iota, theta_b, tail incidence, delta_a, delta_e)
outside their table stay clamped to the edge and flagged (:mod:`perchlink.aero.database`).

Parameters, from the aircraft file's optional ``[post_stall]`` table (defaults when absent)::

    [post_stall]
    enabled = true             # false: the table's clamped edge values (flagged) beyond the table
    cd_max_wing_body = 1.239   # default 1.11 + 0.018 * b^2 / S
    cd_max_tail = 1.164        # default 1.11 + 0.018 * AR of the tail's projected planform
    cd_min = 0.02              # plate friction floor at 0 and 180 deg (on the component's own area)
    cp_travel = 0.25           # chord fraction the centre of pressure moves aft by 90 deg

The aircraft given by coefficients uses the Beard-McLain sigmoid for the same purpose
(:mod:`perchlink.aero.coefficients`); its ``[post_stall]`` takes ``enabled``, ``cd_max``, ``cd_min`` and
``cp_travel`` (absent: ArduPilot's own form, lift blend only).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

from ..errors import InputError

#: Keys of ``[post_stall]`` for a lifting-surface aircraft and for one given by coefficients.
KEYS_SURFACES = ("enabled", "cd_max_wing_body", "cd_max_tail", "cd_min", "cp_travel")
KEYS_COEFFICIENTS = ("enabled", "cd_max", "cd_min", "cp_travel")
HALF_PI = 0.5 * math.pi


def viterna_cd_max(aspect: float) -> float:
    """Viterna's CDmax = 1.11 + 0.018 AR (plate drag at 90 deg of a finite wing)."""
    return 1.11 + 0.018 * aspect


def plate(alpha: float, cd_max: float, cd_min: float, sin=math.sin, cos=math.cos) -> tuple[float, float]:
    """Flat-plate (CL, CD) on the plate's own area: CDmax sin a cos a, CDmin + (CDmax - CDmin) sin^2 a
    (over any ``sin``/``cos``: math's here, CasADi's in the optimizer's right-hand side)."""
    s, c = sin(alpha), cos(alpha)
    return cd_max * s * c, cd_min + (cd_max - cd_min) * s * s


def force_moment(CL: float, CD: float, alpha: float, rx: float, rz: float, sin=math.sin, cos=math.cos) -> float:
    """Moment coefficient (nose-up +, per unit chord) of the force (CL, CD) applied at (rx, rz) from the
    moment point (geometry frame: x aft, z up; lengths already divided by the reference chord), over any
    ``sin``/``cos``."""
    s, c = sin(alpha), cos(alpha)
    fx = -CL * s + CD * c  # aft
    fz = CL * c + CD * s  # up
    return rz * fx - rx * fz


def matching_weights(alpha: float, edge: float) -> tuple[float, float]:
    """(w_L, w_D): Viterna's matching weights g(a)/g(a_e) for CL (cos^2/sin) and for CD, Cm (cos);
    1 at the table edge, 0 from +-90 deg on (and outside the edge's side)."""
    if (edge > 0.0 and not edge <= alpha <= HALF_PI) or (edge <= 0.0 and not -HALF_PI <= alpha <= edge):
        return 0.0, 0.0
    ce = math.cos(edge)
    wd = math.cos(alpha) / ce
    se = math.sin(edge)
    if abs(se) < 1e-3:  # an edge at 0 deg: the cos^2/sin form is singular there, use cos
        return wd, wd
    s = math.sin(alpha)
    return (math.cos(alpha) ** 2 / s) * (se / (ce * ce)), wd


def wrap(alpha: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.remainder(alpha, 2.0 * math.pi)
    return math.pi if a == -math.pi else a


@dataclass(frozen=True)
class PostStallParams:
    enabled: bool = True
    cd_max_wing_body: float = math.nan
    cd_max_tail: float = math.nan
    cd_min: float = 0.02
    cp_travel: float = 0.25


def _read_table(aircraft, keys: tuple[str, ...]) -> dict | None:
    try:
        data = tomllib.loads(aircraft.text) if aircraft.text else {}
    except tomllib.TOMLDecodeError:
        return None
    t = data.get("post_stall")
    if t is None:
        return None
    src = aircraft.source or None
    if not isinstance(t, dict):
        raise InputError("[post_stall] must be a table", file=src, field="post_stall")
    for k, v in t.items():
        if k not in keys:
            raise InputError(f"unknown field (known: {', '.join(keys)})", file=src, field=f"post_stall.{k}")
        if k == "enabled":
            if not isinstance(v, bool):
                raise InputError("must be true or false", file=src, field="post_stall.enabled")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError("must be a number", file=src, field=f"post_stall.{k}")
        elif k.startswith("cd_max") and not 0.1 <= v <= 3.0:
            raise InputError(f"{v:g} is not a plausible plate drag at 90 deg (0.1..3)", file=src,
                             field=f"post_stall.{k}")
        elif k == "cd_min" and not 0.0 <= v <= 0.5:
            raise InputError(f"{v:g} must be in 0..0.5", file=src, field="post_stall.cd_min")
        elif k == "cp_travel" and not 0.0 <= v <= 0.5:
            raise InputError(f"{v:g} must be in 0..0.5 (a chord fraction)", file=src, field="post_stall.cp_travel")
    return t


def tail_planform(aircraft) -> tuple[float, float, float, float, float]:
    """(projected area S_t both sides, mean chord, aspect ratio, mean x_qc, mean z) of the tail surfaces
    (stations relative to the tail pivot), from the trapezoids between stations."""
    area = span = 0.0
    xs = zs = 0.0
    for s in aircraft.surfaces:
        if s.component != "tail":
            continue
        st = s.stations
        for a, b in zip(st, st[1:]):
            dy = abs(b.y - a.y)
            da = 0.5 * (a.chord + b.chord) * dy
            area += 2.0 * da
            span += 2.0 * dy
            xs += 2.0 * da * 0.5 * (a.x_qc + b.x_qc)
            zs += 2.0 * da * 0.5 * (a.z + b.z)
    if area <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    return area, area / span, span * span / area, xs / area, zs / area


def wing_body_qc(aircraft) -> float:
    """Area-weighted quarter-chord x of the wing-body surfaces (geometry frame)."""
    area = xs = 0.0
    for s in aircraft.surfaces:
        if s.component != "wing_body":
            continue
        st = s.stations
        for a, b in zip(st, st[1:]):
            da = 0.5 * (a.chord + b.chord) * abs(b.y - a.y)
            area += da
            xs += da * 0.5 * (a.x_qc + b.x_qc)
    return xs / area if area > 0 else aircraft.reference.x


def read_params(aircraft) -> PostStallParams:
    """The ``[post_stall]`` parameters of a lifting-surface aircraft, defaults filled in."""
    t = _read_table(aircraft, KEYS_SURFACES) or {}
    ref = aircraft.reference
    _, _, ar_t, _, _ = tail_planform(aircraft)
    return PostStallParams(bool(t.get("enabled", True)),
                           float(t.get("cd_max_wing_body", viterna_cd_max(ref.span ** 2 / ref.area))),
                           float(t.get("cd_max_tail", viterna_cd_max(ar_t))), float(t.get("cd_min", 0.02)),
                           float(t.get("cp_travel", 0.25)))


def read_coefficient_params(aircraft) -> PostStallParams | None:
    """``[post_stall]`` of an aircraft given by coefficients: None when absent or disabled (ArduPilot's form)."""
    t = _read_table(aircraft, KEYS_COEFFICIENTS)
    if t is None or not t.get("enabled", True):
        return None
    ref = aircraft.reference
    cd = float(t.get("cd_max", viterna_cd_max(ref.span ** 2 / ref.area)))
    return PostStallParams(True, cd, cd, float(t.get("cd_min", 0.02)), float(t.get("cp_travel", 0.25)))


class FullEnvelope:
    """The post-stall extension of one aircraft's table (module docstring): :meth:`row` turns the table
    row looked up at the alpha edge into the row at any alpha beyond it. Plain Python floats."""

    def __init__(self, aircraft, names: tuple[str, ...], alpha_range: tuple[float, float],
                 params: PostStallParams | None = None):
        self.params = p = params or read_params(aircraft)
        ref = aircraft.reference
        self.lo, self.hi = alpha_range
        self.c = ref.chord
        self.x_ref, self.z_ref = ref.x, ref.z
        st, ct, _, xqt, zqt = tail_planform(aircraft)
        self.tail_ratio = st / ref.area
        self.tail_chord = ct
        self.tail_qc = (xqt, zqt)
        self.wb_qc = wing_body_qc(aircraft)
        self.cdmax_wb, self.cdmax_t, self.cdmin, self.cpt = p.cd_max_wing_body, p.cd_max_tail, p.cd_min, p.cp_travel
        i = {n: k for k, n in enumerate(names)}
        self._wb = (i["wing_body.CL"], i["wing_body.CD"], i["wing_body.Cm"], i.get("wing_body.CDi"))
        self._t = (i["tail.CL"], i["tail.CD"], i["tail.Cm"], i.get("tail.CDi"))
        self._fade = tuple(i[n] for n in ("eps", "deps_dalpha") if n in i)

    def plate_wing_body(self, alpha: float) -> tuple[float, float, float]:
        """(CL, CD, Cm about the reference point) of the wing-body plate, on S and c_bar."""
        CL, CD = plate(alpha, self.cdmax_wb, self.cdmin)
        c = self.c
        rx = (self.wb_qc + self.cpt * c * (1.0 - math.cos(alpha)) - self.x_ref) / c
        return CL, CD, force_moment(CL, CD, alpha, rx, 0.0 - self.z_ref / c)

    def plate_tail(self, alpha: float, incidence: float, pivot: tuple[float, float]) -> tuple[float, float, float]:
        """(CL, CD, Cm about the reference point) of the tail plate at local angle alpha + incidence,
        on S and c_bar (its own area times S_t / S), for the tail pivot at ``pivot`` (geometry frame)."""
        at = alpha + incidence
        CL, CD = plate(at, self.cdmax_t, self.cdmin)
        k = self.tail_ratio
        CL, CD = CL * k, CD * k
        c = self.c
        x = pivot[0] + self.tail_qc[0] + self.cpt * self.tail_chord * (1.0 - math.cos(at))
        z = pivot[1] + self.tail_qc[1]
        return CL, CD, force_moment(CL, CD, alpha, (x - self.x_ref) / c, (z - self.z_ref) / c)

    def row(self, v: list[float], alpha: float, edge: float, incidence: float, pivot: tuple[float, float]
            ) -> list[float]:
        """The table row ``v`` (looked up at alpha = ``edge``) extended to ``alpha`` (in place; returned)."""
        wl, wd = matching_weights(alpha, edge)
        for (iL, iD, iM, iDi), pl, pe in (
                (self._wb, self.plate_wing_body(alpha), self.plate_wing_body(edge) if wd else None),
                (self._t, self.plate_tail(alpha, incidence, pivot),
                 self.plate_tail(edge, incidence, pivot) if wd else None)):
            if pe is None:
                v[iL], v[iD], v[iM] = pl
            else:
                v[iL] = pl[0] + (v[iL] - pe[0]) * wl
                v[iD] = pl[1] + (v[iD] - pe[1]) * wd
                v[iM] = pl[2] + (v[iM] - pe[2]) * wd
            if iDi is not None:
                v[iDi] *= wd
        for k in self._fade:
            v[k] *= wd
        return v


__all__ = ["FullEnvelope", "PostStallParams", "read_params", "read_coefficient_params", "plate", "viterna_cd_max",
           "matching_weights", "force_moment", "wrap", "tail_planform"]

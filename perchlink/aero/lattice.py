"""Geometry to strips: the horseshoe-vortex lattice of the modified Weissinger method.

Every :class:`~perchlink.geometry.aircraft.Surface` is cut into spanwise strips (both sides when the
surface is symmetric). Each strip carries one horseshoe vortex: the bound leg on the quarter-chord
line, trailing legs to +x infinity (geometry frame: x aft, y right, z up), and one control point
``kappa * c / 2`` behind the bound-leg midpoint, where ``kappa = a0 / (2 pi)`` is the DeYoung-Harper
chord-distortion factor of the strip's real section (DeYoung & Harper, NACA TR-921; kappa = 1 puts the
control point on the three-quarter-chord line of Weissinger's method, NACA TM-1120).

Panel distribution: ``panels`` strips per semispan of the reference span, shared among the surfaces in
proportion to their length along the quarter-chord line (in the y-z plane), at least
:data:`MIN_STRIPS` per surface. Inside a surface the strip edges follow cosine spacing in y: a
symmetric surface that starts on the centreline uses the cosine over its full (mirrored) span, so the
strips cluster at its tip only; any other surface clusters at both ends (junctions, tips).

Placement uses :func:`~perchlink.geometry.aircraft.surface_placement`: the tail is translated to the
boom pivot, while rotations (wing incidence, tail incidence) enter only the boundary condition
(small-angle lifting line). So the strips' positions depend only on the boom angle theta_b.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.aircraft import (
    COMPONENTS,
    Aircraft,
    Boom,
    Propulsion,
    Reference,
    Surface,
    surface_placement,
)
from ..geometry.airfoil import ALPHA_GRID, THIN, Polar, blend

#: Sea-level ISA density (kg/m^3) and dynamic viscosity (Pa s) for section Reynolds numbers.
RHO = 1.225
MU = 1.789e-5
#: Fewest strips any surface gets.
MIN_STRIPS = 4


def flap_effectiveness(cf: np.ndarray | float) -> np.ndarray:
    """Thin-airfoil flap effectiveness tau = d(alpha_0)/d(delta) = 1 - (theta_f - sin theta_f)/pi.

    theta_f = arccos(2 cf - 1) is the hinge position in Glauert's angle (Abbott & von Doenhoff 4.4).
    cf = 0 gives 0 (no flap), cf = 1 gives 1 (the whole section rotates).
    """
    cf = np.asarray(cf, dtype=float)
    th = np.arccos(np.clip(2 * cf - 1, -1, 1))
    return np.where(cf > 0, 1 - (th - np.sin(th)) / np.pi, 0.0)


def flap_moment(cf: np.ndarray | float) -> np.ndarray:
    """Thin-airfoil quarter-chord moment per radian of flap, d(cm_c/4)/d(delta) = -sin(th)(1 - cos(th))/2.

    From cm_c/4 = pi/4 (A2 - A1) with A_n = 2 sin(n theta_f)/(n pi) per unit deflection.
    """
    cf = np.asarray(cf, dtype=float)
    th = np.arccos(np.clip(2 * cf - 1, -1, 1))
    return np.where(cf > 0, -0.5 * np.sin(th) * (1 - np.cos(th)), 0.0)


@dataclass(frozen=True)
class Lattice:
    """Strips of one aircraft geometry (n strips; arrays indexed by strip, geometry frame, SI, rad).

    ``a``/``b`` are the bound-leg endpoints (``a`` has the smaller y, so positive circulation lifts),
    ``mid`` their midpoint, ``cp`` the control point, ``normal`` the unit normal of the untwisted
    planform (includes dihedral/anhedral), ``width`` the strip length in the y-z plane and ``ly`` its
    y-extent (lift = rho V Gamma ly). Section tables ``cl``/``cd``/``cm`` are on ``ALPHA_GRID`` at the
    strip's Reynolds number ``re``; ``a0``/``alpha0`` their linear fit, ``kappa = a0 / 2 pi``.
    ``incidence`` is the strip's geometric section angle for ``config`` (station twist plus the surface
    incidence projected on the strip: ``normal_z * incidence``, a rotation about the y axis).
    ``mirror[i]`` is the index of the strip's mirror image (-1 if none).
    """

    a: np.ndarray
    b: np.ndarray
    mid: np.ndarray
    cp: np.ndarray
    normal: np.ndarray
    chord: np.ndarray
    width: np.ndarray
    ly: np.ndarray
    component: np.ndarray  # index into COMPONENTS
    surface: np.ndarray  # index into surface_names
    twist: np.ndarray
    incidence: np.ndarray
    re: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray
    a0: np.ndarray
    alpha0: np.ndarray
    kappa: np.ndarray
    flap_cf: np.ndarray
    flap_gain: np.ndarray
    flap_actuator: tuple[str, ...]
    mirror: np.ndarray
    surface_names: tuple[str, ...]
    reference: Reference
    config: dict[str, float] = field(default_factory=dict)
    panels: int = 0

    @property
    def n(self) -> int:
        return len(self.chord)

    @property
    def tau(self) -> np.ndarray:
        """Flap effectiveness per strip (0 where there is no flap)."""
        return flap_effectiveness(self.flap_cf) * self.flap_gain

    @property
    def dcm_flap(self) -> np.ndarray:
        """Section quarter-chord moment per radian of flap per strip."""
        return flap_moment(self.flap_cf) * self.flap_gain


def _edges(y0: float, y1: float, n: int, centre_root: bool) -> np.ndarray:
    """Cosine-spaced strip edges on [y0, y1]; clustered at the tip only if the root is the centreline."""
    k = np.arange(n + 1) / n
    s = np.sin(0.5 * np.pi * k) if centre_root else 0.5 * (1 - np.cos(np.pi * k))
    return y0 + (y1 - y0) * s


def _surface_length(s: Surface) -> float:
    y = np.array([st.y for st in s.stations])
    z = np.array([st.z for st in s.stations])
    return float(np.sum(np.hypot(np.diff(y), np.diff(z))))


def _strip_sections(aircraft: Aircraft, s: Surface, y: np.ndarray, chord: np.ndarray, speed: float):
    """Section tables lofted linearly between the stations' airfoils at each strip's Reynolds number."""
    ys = np.array([st.y for st in s.stations])
    out = np.empty((3, len(y), len(ALPHA_GRID)))
    re = RHO * speed * chord / MU
    a0 = np.empty(len(y))
    al0 = np.empty(len(y))
    for i, (yy, r) in enumerate(zip(y, re)):
        k = int(np.clip(np.searchsorted(ys, yy) - 1, 0, len(ys) - 2))
        t = float(np.clip((yy - ys[k]) / (ys[k + 1] - ys[k]), 0.0, 1.0))
        names = (s.stations[k].airfoil, s.stations[k + 1].airfoil)
        pa, pb = (aircraft.polar(n) for n in names)  # file polars are cached by load_polar
        out[:, i] = blend(pa, pb, t, r)
        if pa.name == THIN and pb.name == THIN:
            a0[i], al0[i] = 2 * np.pi, 0.0  # exact for the ideal section (avoid a fit's round-off)
        else:
            # The linear range of the lofted section itself (lofting is not linear in alpha_0).
            strip = Polar("strip", np.array([r]), out[0, i][None], out[1, i][None], out[2, i][None])
            a0[i], al0[i] = strip.linear_fit(r)
    return re, out[0], out[1], out[2], a0, al0


def build_lattice(aircraft: Aircraft, config: dict[str, float] | None = None, *, panels: int = 40) -> Lattice:
    """Discretize every surface of ``aircraft`` in ``config`` (default: the aircraft's defaults) into strips.

    ``panels`` strips per semispan of the reference span (see the module docstring for how they are
    shared). Returns a :class:`Lattice`; its geometry depends on the configuration only through
    ``surface_placement``'s translation (the boom angle theta_b for the ARES-C).
    """
    if panels < 2:
        raise ValueError("panels must be >= 2")
    cfg = dict(aircraft.default_config())
    cfg.update(config or {})
    ref = aircraft.reference
    half = 0.5 * ref.span
    cols: dict[str, list] = {k: [] for k in (
        "a", "b", "chord", "twist", "inc", "comp", "surf", "re", "cl", "cd", "cm", "a0", "al0",
        "cf", "gain", "act", "side")}
    for si, s in enumerate(aircraft.surfaces):
        dx, dz, inc = surface_placement(aircraft, s, cfg)
        st = s.stations
        ys = np.array([q.y for q in st])
        n = max(MIN_STRIPS, int(round(panels * _surface_length(s) / half)))
        centre_root = s.symmetric and abs(ys[0]) < 1e-12
        e = _edges(ys[0], ys[-1], n, centre_root)
        ex = np.interp(e, ys, [q.x_qc for q in st]) + dx
        ez = np.interp(e, ys, [q.z for q in st]) + dz
        ym = 0.5 * (e[:-1] + e[1:])
        # Strip chord and twist at the strip's mid-span (where its control point is).
        chord = np.interp(ym, ys, [q.chord for q in st])
        twist = np.interp(ym, ys, [q.twist for q in st])
        re, cl, cd, cm, a0, al0 = _strip_sections(aircraft, s, ym, chord, ref.speed)
        cf = np.zeros(n)
        gain = np.zeros(n)
        act = [""] * n
        for c in s.controls:
            on = (ym >= c.y_start) & (ym <= c.y_end)
            cf[on], gain[on] = c.chord_fraction, c.gain
            for i in np.flatnonzero(on):
                act[i] = c.actuator
        pa = np.stack([ex[:-1], e[:-1], ez[:-1]], axis=1)
        pb = np.stack([ex[1:], e[1:], ez[1:]], axis=1)
        sides = [(pa, pb, +1)]
        if s.symmetric:
            m = np.array([1.0, -1.0, 1.0])
            sides.append((pb[::-1] * m, pa[::-1] * m, -1))  # mirror, keeping a at the smaller y
        for qa, qb, side in sides:
            order = slice(None) if side > 0 else slice(None, None, -1)
            cols["a"].append(qa)
            cols["b"].append(qb)
            for key, v in (("chord", chord), ("twist", twist), ("re", re), ("cl", cl), ("cd", cd),
                           ("cm", cm), ("a0", a0), ("al0", al0), ("cf", cf), ("gain", gain)):
                cols[key].append(v[order])
            cols["act"] += act[order]
            cols["inc"].append(np.full(n, inc))
            cols["comp"].append(np.full(n, COMPONENTS.index(s.component)))
            cols["surf"].append(np.full(n, si))
            cols["side"].append(np.full(n, side))
    a = np.concatenate(cols["a"])
    b = np.concatenate(cols["b"])
    cat = {k: np.concatenate(cols[k]) for k in cols if k not in ("a", "b", "act")}
    d = b - a
    width = np.hypot(d[:, 1], d[:, 2])
    normal = np.stack([np.zeros(len(width)), -d[:, 2] / width, d[:, 1] / width], axis=1)  # x-hat x span
    mid = 0.5 * (a + b)
    kappa = cat["a0"] / (2 * np.pi)
    cp = mid + np.stack([kappa * cat["chord"] / 2, np.zeros_like(kappa), np.zeros_like(kappa)], axis=1)
    mirror = _mirror_index(mid, cat["surf"], cat["side"])
    return Lattice(
        a=a, b=b, mid=mid, cp=cp, normal=normal, chord=cat["chord"], width=width, ly=d[:, 1],
        component=cat["comp"].astype(int), surface=cat["surf"].astype(int), twist=cat["twist"],
        incidence=strip_incidence(cat["twist"], normal[:, 2], cat["inc"]), re=cat["re"], cl=cat["cl"],
        cd=cat["cd"], cm=cat["cm"], a0=cat["a0"], alpha0=cat["al0"], kappa=kappa, flap_cf=cat["cf"],
        flap_gain=cat["gain"], flap_actuator=tuple(cols["act"]), mirror=mirror,
        surface_names=tuple(s.name for s in aircraft.surfaces), reference=ref, config=cfg, panels=panels)


def strip_incidence(twist: np.ndarray, normal_z: np.ndarray, surface_incidence: np.ndarray) -> np.ndarray:
    """Geometric section angle of strips: twist about the strip's own span axis plus the surface's
    incidence, a rotation about the y axis, which a strip with dihedral Gamma sees as cos(Gamma) times it.

    Broadcasts: ``surface_incidence`` may carry a trailing case axis (n, m) with twist/normal_z (n, 1).
    """
    return twist + normal_z * surface_incidence


def _mirror_index(mid: np.ndarray, surf: np.ndarray, side: np.ndarray) -> np.ndarray:
    """Index of each strip's mirror image in the x-z plane (same surface, other side), -1 if none."""
    out = np.full(len(mid), -1)
    for s in np.unique(surf):
        r = np.flatnonzero((surf == s) & (side > 0))
        l = np.flatnonzero((surf == s) & (side < 0))
        if len(l) == len(r):
            # The mirrored side was written in reverse order: strip k of the right is strip -1-k on the left.
            lr = l[::-1]
            out[r], out[lr] = lr, r
    return out


# ---------------------------------------------------------------- horseshoe-vortex influence

def _core_factor(h2: np.ndarray, core: np.ndarray) -> np.ndarray:
    """(1 - exp(-h2/core^2)) / h2, finite at h2 = 0: a Lamb-Oseen core replacing 1/h2."""
    x = h2 / core**2
    safe = np.where(x > 1e-12, x, 1.0)
    f = np.where(x > 1e-12, -np.expm1(-safe) / safe, 1.0 - 0.5 * x)
    return f / core**2


def horseshoe_velocity(points: np.ndarray, a: np.ndarray, b: np.ndarray, core: np.ndarray) -> np.ndarray:
    """Velocity (P, N, 3) at ``points`` (P, 3) of N unit horseshoe vortices a -> b, legs to +x infinity.

    Biot-Savart for the bound segment a -> b (Katz & Plotkin eq. 10.115) and for the two semi-infinite
    trailing legs (+inf -> a, b -> +inf). ``core`` (N,) or (P, N) is a Lamb-Oseen core radius per
    vortex so a point on (or next to) a vortex line gets a finite velocity.
    """
    p = points[:, None, :]
    r1 = p - a[None]
    r2 = p - b[None]
    r0 = (b - a)[None]
    n1 = np.maximum(np.linalg.norm(r1, axis=2), 1e-300)
    n2 = np.maximum(np.linalg.norm(r2, axis=2), 1e-300)
    core = np.broadcast_to(core, r1.shape[:2])
    # Bound leg.
    c = np.cross(r1, r2)
    l2 = np.sum(r0 * r0, axis=2)
    h2 = np.sum(c * c, axis=2) / l2  # squared distance from the line
    k = np.sum(r0 * (r1 / n1[..., None] - r2 / n2[..., None]), axis=2) * _core_factor(h2, core) / l2
    v = c * k[..., None]
    # Semi-infinite legs along +x: v = (x-hat x r) (1 + r_x/|r|) / h^2, h the distance from the leg.
    for r, n, sign in ((r1, n1, -1.0), (r2, n2, 1.0)):
        h2 = r[..., 1] ** 2 + r[..., 2] ** 2
        g = sign * (1 + r[..., 0] / n) * _core_factor(h2, core)
        v[..., 1] += -r[..., 2] * g
        v[..., 2] += r[..., 1] * g
    return v / (4 * np.pi)


def trefftz_velocity(points_yz: np.ndarray, a: np.ndarray, b: np.ndarray, core: np.ndarray) -> np.ndarray:
    """Velocity (P, N, 2) in the Trefftz plane (y, z) at ``points_yz`` (P, 2) of N wakes' 2-D vortex pairs.

    Each horseshoe's far wake is a pair of infinite line vortices along +x: -1 at ``a``, +1 at ``b``.
    """
    v = np.zeros((len(points_yz), len(a), 2))
    for e, sign in ((a, -1.0), (b, 1.0)):
        r = points_yz[:, None, :] - e[None, :, 1:]
        g = sign * _core_factor(r[..., 0] ** 2 + r[..., 1] ** 2, core) / (2 * np.pi)
        v[..., 0] += -r[..., 1] * g
        v[..., 1] += r[..., 0] * g
    return v


#: Core radius as a fraction of the emitting strip's width: small within a component (only keeps the
#: kernel finite), about one strip width for another component's points (smears the discrete trailing
#: legs of a wake sheet into a sheet, so a tail sitting in the wing's wake sees no spikes).
CORE_SAME = 0.05
CORE_OTHER = 1.0


def core_radii(lat: Lattice, point_component: np.ndarray) -> np.ndarray:
    """(P, N) core radii for points belonging to ``point_component`` (-1: belongs to none)."""
    same = point_component[:, None] == lat.component[None, :]
    return np.where(same, CORE_SAME, CORE_OTHER) * lat.width[None, :]


def single_surface_aircraft(surface: Surface, *, area: float | None = None, span: float | None = None,
                            chord: float | None = None, speed: float = 15.0, airfoil_dirs=(),
                            name: str = "wing") -> Aircraft:
    """An :class:`Aircraft` made of one surface (a wing or tail alone), for verification and studies.

    The reference area, span and chord default to the surface's own (projected, both sides if
    symmetric); the moment reference is the root quarter chord.
    """
    st = surface.stations
    y = np.array([q.y for q in st])
    c = np.array([q.chord for q in st])
    f = 2.0 if surface.symmetric else 1.0
    s_ = float(f * np.trapezoid(c, y)) if area is None else area
    b_ = float(f * (y[-1] - (0.0 if surface.symmetric else y[0]))) if span is None else span
    cbar = float(f * np.trapezoid(c**2, y) / s_) if chord is None else chord
    ref = Reference(area=s_, span=b_, chord=cbar, x=st[0].x_qc, z=st[0].z, speed=speed)
    return Aircraft(name, ref, (surface,), {}, (), Boom(0.0, 0.0, 1.0), Propulsion(1.0, 0.0, 0.0, 0.0),
                    tuple(airfoil_dirs))


def wing_surface(y: np.ndarray, chord: np.ndarray, *, x_qc: np.ndarray | None = None,
                 z: np.ndarray | None = None, airfoil: str = THIN, component: str = "wing_body",
                 name: str = "wing") -> Surface:
    """A symmetric surface from arrays of stations (root at y[0]), twist 0, one airfoil."""
    from ..geometry.aircraft import Station

    n = len(y)
    xq = np.zeros(n) if x_qc is None else x_qc
    zz = np.zeros(n) if z is None else z
    return Surface(name, component, "body",
                   tuple(Station(float(y[i]), float(xq[i]), float(zz[i]), float(chord[i]), 0.0, airfoil)
                         for i in range(n)))


__all__ = ["Lattice", "build_lattice", "horseshoe_velocity", "trefftz_velocity", "core_radii",
           "flap_effectiveness", "flap_moment", "single_surface_aircraft", "wing_surface", "strip_incidence",
           "RHO", "MU"]

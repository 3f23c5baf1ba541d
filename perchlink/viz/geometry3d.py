"""The aircraft as triangle meshes for a configuration, built from the aircraft file's geometry.

Everything here is in the **geometry frame** of the aircraft file (x aft from the nose, y right,
z up, metres), and placed with the same functions the physics uses
(:func:`~perchlink.geometry.aircraft.surface_placement`, :func:`~perchlink.geometry.aircraft.tail_pivot`):

* each station is a chord line through its quarter-chord point, pitched by its twist, plus the wing
  incidence ``iota`` for ``outer_wing`` surfaces (rotation about the station's quarter chord, as the
  file says);
* ``tail`` surfaces are given relative to the tail pivot: they are rotated rigidly about the pivot by
  the tail incidence (``theta_t - theta_b``, leading edge up; the rotation
  :func:`~perchlink.geometry.aircraft.mass_properties` applies to tail masses) and translated to the
  pivot at the boom tip;
* control surfaces (flaperons, ruddervators) are separate meshes hinged at ``1 - chord_fraction`` of
  the chord and deflected trailing edge down by ``gain * deflection``;
* symmetric surfaces are mirrored to the left side; the boom is a line from the hinge to the pivot.

:func:`to_body` turns geometry-frame points into body axes (x forward, y right, z down) about a
point (the configuration's cg), the frame the logged pose (x, z, theta) places.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.aircraft import Aircraft, Surface, surface_placement, tail_pivot

#: RGBA colours of the parts, by surface frame and for controls / the boom.
COLORS = {
    "body": (150, 160, 175, 255),
    "outer_wing": (90, 140, 220, 255),
    "tail": (235, 150, 60, 255),
    "control": (220, 60, 60, 255),
    "boom": (40, 40, 40, 255),
}


@dataclass
class MeshPart:
    """One mesh: ``vertices`` (n, 3) in the geometry frame, ``triangles`` (m, 3) indices."""

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    color: tuple[int, int, int, int]
    moving: bool  # whether its vertices depend on the configuration


def _station_rows(surface: Surface) -> list[tuple[float, float, float, float, float]]:
    """Stations as (y, x_qc, z, chord, twist), split at every control's span ends."""
    st = surface.stations
    ys = np.array([s.y for s in st])
    cols = [np.array([getattr(s, k) for s in st]) for k in ("x_qc", "z", "chord", "twist")]
    cuts = set(float(y) for y in ys)
    for c in surface.controls:
        cuts.update((c.y_start, c.y_end))
    out = []
    for y in sorted(cuts):
        if y < ys[0] - 1e-12 or y > ys[-1] + 1e-12:
            continue
        out.append((y, *(float(np.interp(y, ys, col)) for col in cols)))
    return out


def _point(xq: float, zq: float, d: float, phi: float) -> tuple[float, float]:
    """The point ``d`` aft of (xq, zq) along a chord pitched leading edge up by ``phi``."""
    return xq + d * math.cos(phi), zq - d * math.sin(phi)


def _control_at(surface: Surface, y_mid: float):
    for c in surface.controls:
        if c.y_start - 1e-12 <= y_mid <= c.y_end + 1e-12:
            return c
    return None


def surface_parts(aircraft: Aircraft, surface: Surface, config: dict[str, float]) -> list[MeshPart]:
    """The surface (and one part per control on it) for ``config``, both sides if symmetric."""
    dx, dz, inc = surface_placement(aircraft, surface, config)
    rows = _station_rows(surface)
    # Per station: leading edge, hinge (or trailing edge) and trailing edge, in surface coordinates.
    local_inc = inc if surface.frame == "outer_wing" else 0.0
    main_q, flap_q = [], {}
    for (y0, *a), (y1, *b) in zip(rows, rows[1:]):
        ctl = _control_at(surface, 0.5 * (y0 + y1))
        quad_main, quad_flap = [], []
        for y, (xq, z, c, tw) in ((y0, a), (y1, b)):
            phi = tw + local_inc
            le = _point(xq, z, -0.25 * c, phi)
            if ctl is None:
                te = _point(xq, z, 0.75 * c, phi)
                quad_main.append((y, le, te))
            else:
                h = _point(xq, z, (0.75 - ctl.chord_fraction) * c, phi)
                delta = ctl.gain * config.get(ctl.actuator, 0.0)
                te = (h[0] + ctl.chord_fraction * c * math.cos(phi + delta),
                      h[1] - ctl.chord_fraction * c * math.sin(phi + delta))
                quad_main.append((y, le, h))
                quad_flap.append((y, h, te))
        main_q.append(quad_main)
        if ctl is not None:
            flap_q.setdefault(ctl.actuator, []).append(quad_flap)

    def place(quads: list) -> np.ndarray:
        v = []
        for (ya, fa, aa), (yb, fb, ab) in quads:
            v += [(fa[0], ya, fa[1]), (fb[0], yb, fb[1]), (ab[0], yb, ab[1]), (aa[0], ya, aa[1])]
        v = np.array(v, float).reshape(-1, 3)
        if surface.frame == "tail":  # rigid rotation about the pivot by the tail incidence (LE up)
            c, s = math.cos(-inc), math.sin(-inc)
            x, z = v[:, 0].copy(), v[:, 2].copy()
            v[:, 0], v[:, 2] = x * c - z * s, x * s + z * c
        v[:, 0] += dx
        v[:, 2] += dz
        return v

    def mesh(name: str, quads: list, color, moving: bool) -> MeshPart:
        v = place(quads)
        n = len(v) // 4
        tri = []
        for k in range(n):
            i = 4 * k
            tri += [(i, i + 1, i + 2), (i, i + 2, i + 3)]
        tri = np.array(tri, np.uint32).reshape(-1, 3)
        if surface.symmetric:
            m = v.copy()
            m[:, 1] *= -1.0
            tri = np.concatenate([tri, tri[:, ::-1] + len(v)])
            v = np.concatenate([v, m])
        return MeshPart(name, v, tri, color, moving)

    moving = surface.frame != "body"
    parts = [mesh(surface.name, main_q, COLORS.get(surface.frame, COLORS["body"]), moving)]
    for act, quads in flap_q.items():
        parts.append(mesh(f"{surface.name}_{act}", quads, COLORS["control"], True))
    return parts


def aircraft_parts(aircraft: Aircraft, config: dict[str, float] | None = None) -> dict[str, MeshPart]:
    """Every surface and control surface of the aircraft as meshes, by part name."""
    cfg = dict(aircraft.default_config())
    cfg.update(config or {})
    out: dict[str, MeshPart] = {}
    for s in aircraft.surfaces:
        for p in surface_parts(aircraft, s, cfg):
            out[p.name] = p
    return out


def boom_points(aircraft: Aircraft, config: dict[str, float] | None = None) -> np.ndarray:
    """(2, 3): the boom from its hinge to the tail pivot, geometry frame."""
    cfg = dict(aircraft.default_config())
    cfg.update(config or {})
    b = aircraft.boom
    px, pz = tail_pivot(aircraft, cfg)
    return np.array([[b.hinge_x, 0.0, b.hinge_z], [px, 0.0, pz]])


def to_body(points: np.ndarray, x_ref: float, z_ref: float) -> np.ndarray:
    """Geometry-frame points to body axes (x forward, y right, z down) with origin (x_ref, z_ref).

    The point-wise form of :func:`perchlink.geometry.aircraft.geometry_to_body` (y is unchanged: the
    two flips keep the frame right-handed)."""
    p = np.array(points, float, copy=True)
    p[..., 0] = -(p[..., 0] - x_ref)
    p[..., 2] = -(p[..., 2] - z_ref)
    return p


#: The 3x3 matrix of :func:`to_body` (a half turn about y); with translation (x_ref, 0, z_ref).
GEOMETRY_TO_BODY = np.diag([-1.0, 1.0, -1.0])


def mesh_actuators(aircraft: Aircraft) -> tuple[str, ...]:
    """Actuators that move some part of the mesh (morphing angles and the controls on surfaces)."""
    names = ["iota", "theta_b", "theta_t"]
    for s in aircraft.surfaces:
        names += [c.actuator for c in s.controls]
    return tuple(n for n in dict.fromkeys(names) if n in aircraft.actuators)

"""The aircraft as triangle meshes for a configuration, built from the aircraft file's geometry.

Used by the rerun view (:mod:`perchlink.viz.entities`) and by the Foxglove layer of the recordings
(:mod:`perchlink.recording.foxglove`).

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

from .aircraft import Aircraft, Surface, surface_placement, tail_pivot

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


class _SurfaceMesh:
    """The configuration-independent layout of one surface's mesh: strips between stations (split
    at control span ends), which control each strip carries, and the triangles."""

    def __init__(self, aircraft: Aircraft, surface: Surface):
        self.surface = surface
        rows = _station_rows(surface)
        a = np.array(rows[:-1], float)  # strip inboard ends
        b = np.array(rows[1:], float)  # strip outboard ends
        mids = 0.5 * (a[:, 0] + b[:, 0])
        ctls = [_control_at(surface, y) for y in mids]
        # per strip end (inboard, outboard interleaved): y, x_qc, z, chord, twist
        self.ends = np.stack([a, b], axis=1).reshape(-1, 5)
        cf = np.array([c.chord_fraction if c else 0.0 for c in ctls])
        self.cf = np.repeat(cf, 2)
        self.d_back = (0.75 - self.cf) * self.ends[:, 3]
        self.groups: dict[str, np.ndarray] = {}
        self.gain: dict[str, np.ndarray] = {}
        for act in dict.fromkeys(c.actuator for c in ctls if c):
            idx = np.array([k for k, c in enumerate(ctls) if c and c.actuator == act])
            self.groups[act] = idx
            self.gain[act] = np.repeat(np.array([ctls[k].gain for k in idx]), 2)
        self.n_strips = len(ctls)
        self.tri = {None: self._triangles(self.n_strips)}
        for act, idx in self.groups.items():
            self.tri[act] = self._triangles(len(idx))

    def _triangles(self, n: int) -> np.ndarray:
        i = 4 * np.arange(n, dtype=np.uint32)[:, None]
        t = np.concatenate([i + np.array([0, 1, 2], np.uint32), i + np.array([0, 2, 3], np.uint32)], axis=1)
        t = t.reshape(-1, 3)
        if self.surface.symmetric:
            t = np.concatenate([t, t[:, ::-1] + 4 * n])
        return t

    @staticmethod
    def _quads(y: np.ndarray, px, pz, qx, qz) -> np.ndarray:
        """(m, 4 n, 3) strips from front (px, pz) and back (qx, qz) points per strip end, (m, 2 n)."""
        m, e = px.shape
        n = e // 2
        v = np.empty((m, n, 4, 3))
        ya, yb = y[0::2], y[1::2]
        for k, (x_, z_, yy, sl) in enumerate(((px, pz, ya, 0), (px, pz, yb, 1), (qx, qz, yb, 1), (qx, qz, ya, 0))):
            v[:, :, k, 0] = x_[:, sl::2]
            v[:, :, k, 1] = yy
            v[:, :, k, 2] = z_[:, sl::2]
        return v.reshape(m, -1, 3)

    def vertices_many(self, aircraft: Aircraft, configs: list[dict[str, float]]) -> dict[str | None, np.ndarray]:
        """Vertices (m, n, 3) of the surface (key None) and of each control (key: actuator) for m
        configurations at once."""
        s = self.surface
        place = np.array([surface_placement(aircraft, s, c) for c in configs], float).reshape(-1, 3)
        dx, dz, inc = place[:, 0:1], place[:, 1:2], place[:, 2:3]
        y, xq, z, c, tw = self.ends.T
        phi = tw[None, :] + (inc if s.frame == "outer_wing" else np.zeros_like(inc))
        cp, sp = np.cos(phi), np.sin(phi)
        lex, lez = xq - 0.25 * c * cp, z + 0.25 * c * sp
        bx, bz = xq + self.d_back * cp, z - self.d_back * sp
        out = {None: self._quads(y, lex, lez, bx, bz)}
        for act, idx in self.groups.items():
            e = np.stack([2 * idx, 2 * idx + 1], axis=1).reshape(-1)
            defl = np.array([cf.get(act, 0.0) for cf in configs], float)[:, None]
            ang = phi[:, e] + self.gain[act][None, :] * defl
            fl = self.cf[e] * c[e]
            tex, tez = bx[:, e] + fl * np.cos(ang), bz[:, e] - fl * np.sin(ang)
            out[act] = self._quads(y[e], bx[:, e], bz[:, e], tex, tez)
        for k, v in out.items():
            if s.frame == "tail":  # rigid rotation about the pivot by the tail incidence (LE up)
                cr, sr = np.cos(-inc), np.sin(-inc)
                x0, z0 = v[..., 0].copy(), v[..., 2].copy()
                v[..., 0], v[..., 2] = x0 * cr - z0 * sr, x0 * sr + z0 * cr
            v[..., 0] += dx
            v[..., 2] += dz
            if s.symmetric:
                mirror = v.copy()
                mirror[..., 1] *= -1.0
                v = np.concatenate([v, mirror], axis=1)
            out[k] = v
        return out

    def vertices(self, aircraft: Aircraft, config: dict[str, float]) -> dict[str | None, np.ndarray]:
        return {k: v[0] for k, v in self.vertices_many(aircraft, [config]).items()}


class MeshBuilder:
    """Meshes of one aircraft for many configurations (the layout is worked out once)."""

    def __init__(self, aircraft: Aircraft):
        self.aircraft = aircraft
        self.surfaces = [_SurfaceMesh(aircraft, s) for s in aircraft.surfaces]
        self.names: dict[tuple[int, str | None], str] = {}
        for i, sm in enumerate(self.surfaces):
            self.names[(i, None)] = sm.surface.name
            for act in sm.groups:
                self.names[(i, act)] = f"{sm.surface.name}_{act}"

    def parts(self, config: dict[str, float] | None = None) -> dict[str, MeshPart]:
        cfg = dict(self.aircraft.default_config())
        cfg.update(config or {})
        out = {}
        for i, sm in enumerate(self.surfaces):
            frame = sm.surface.frame
            for act, v in sm.vertices(self.aircraft, cfg).items():
                color = COLORS["control"] if act else COLORS.get(frame, COLORS["body"])
                out[self.names[(i, act)]] = MeshPart(self.names[(i, act)], v, sm.tri[act], color,
                                                     bool(act) or frame != "body")
        return out

    def vertices_many(self, configs: list[dict[str, float]]) -> dict[str, np.ndarray]:
        """Vertices (m, n, 3) of every part for m configurations (vectorized over configurations)."""
        base = self.aircraft.default_config()
        cfgs = [{**base, **c} for c in configs]
        out = {}
        for i, sm in enumerate(self.surfaces):
            for act, v in sm.vertices_many(self.aircraft, cfgs).items():
                out[self.names[(i, act)]] = v
        return out


def surface_parts(aircraft: Aircraft, surface: Surface, config: dict[str, float]) -> list[MeshPart]:
    """The surface (and one part per control on it) for ``config``, both sides if symmetric."""
    sm = _SurfaceMesh(aircraft, surface)
    out = []
    for act, v in sm.vertices(aircraft, config).items():
        name = surface.name if act is None else f"{surface.name}_{act}"
        color = COLORS["control"] if act else COLORS.get(surface.frame, COLORS["body"])
        out.append(MeshPart(name, v, sm.tri[act], color, bool(act) or surface.frame != "body"))
    return out


def aircraft_parts(aircraft: Aircraft, config: dict[str, float] | None = None) -> dict[str, MeshPart]:
    """Every surface and control surface of the aircraft as meshes, by part name."""
    return MeshBuilder(aircraft).parts(config)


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

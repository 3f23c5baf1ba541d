"""Foxglove topics derived from the state records: the aircraft in Foxglove's 3-D panel.

A :class:`FoxgloveLayer` turns the records a run already writes (``/sim/state``; for imported flight
logs the attitude and GPS position of :mod:`perchlink.recording.flight`) and its events into
messages of Foxglove's well-known schemas, JSON-encoded with Foxglove's own JSON Schemas (vendored
verbatim in :mod:`perchlink.recording.foxglove_schemas` from the ``@foxglove/schemas`` npm package):

=============================== ============================ ==========================================
topic                           schema                       what
=============================== ============================ ==========================================
``/foxglove/transforms``        ``foxglove.FrameTransforms`` world -> body (the cg), at ``rate_hz``
``/foxglove/transforms/parts``  ``foxglove.FrameTransforms`` body -> airframe -> boom -> tail, airframe
                                                             -> outer wings, surfaces -> control
                                                             surfaces; when the morph, a control or the
                                                             cg moves (at most at ``rate_hz``)
``/foxglove/aircraft``          ``foxglove.SceneUpdate``     the aircraft's meshes, once, one entity per
                                                             part in its own frame (frame-locked)
``/foxglove/cg``                ``foxglove.PoseInFrame``     the cg pose in ``world``, at ``rate_hz``
``/foxglove/log``               ``foxglove.Log``             one message per event
=============================== ============================ ==========================================

Frames (all right-handed, metres):

* ``world``: x north (the simulation's x), y west, z up -- the NED earth frame turned half a turn
  about north, so that Foxglove's grid is the ground and up is up;
* ``body``: body axes at the cg (x forward, y right, z down), placed by x, y, z and roll, pitch, yaw;
* ``airframe``: the aircraft file's geometry frame (x aft from the nose, y right, z up), placed in
  ``body`` by the configuration's cg (:func:`perchlink.geometry.mesh.to_body`); without an aircraft,
  one ``body -> airframe`` at the cg (the half turn only), so that a viewer can follow a z-up frame
  (following ``body``, z down, shows the scene upside down);
* ``boom`` (origin at the hinge, turned by ``theta_b``), ``tail`` (at the tail pivot, turned by
  ``theta_t`` with respect to the boom, so the tail incidence is ``theta_t - theta_b``);
* ``<outer wing surface>_right`` / ``_left``: origin at the root quarter chord, turned by ``iota``
  about the quarter-chord line;
* ``<surface>_<actuator>_right`` / ``_left``: a control surface, turned by ``gain * deflection``
  about its hinge line (trailing edge down positive).

The meshes are those of :class:`perchlink.geometry.mesh.MeshBuilder` (the rerun view's), built at the
zero configuration and expressed in their part's frame; the transforms then move them. Body, boom and
tail parts land exactly where the mesh builder puts them for any configuration. The mesh builder
turns every chord of an outer wing or a control surface about the y axis through that chord's own
hinge point (a sheared, not a rigid, panel); a rigid panel turning about its hinge line is what
Foxglove can draw, and the two differ off the hinge line by at most ``2 sin(angle/2) x chord x
sin(hinge line to y)`` (sweep, dihedral, V-tail anhedral). The hinge lines themselves coincide.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import foxglove_schemas as _fs

TRANSFORMS_TOPIC = "/foxglove/transforms"
PART_TRANSFORMS_TOPIC = "/foxglove/transforms/parts"
SCENE_TOPIC = "/foxglove/aircraft"
POSE_TOPIC = "/foxglove/cg"
LOG_TOPIC = "/foxglove/log"
TOPICS = (TRANSFORMS_TOPIC, PART_TRANSFORMS_TOPIC, SCENE_TOPIC, POSE_TOPIC, LOG_TOPIC)

SCHEMA_TRANSFORMS = "foxglove.FrameTransforms"
SCHEMA_SCENE = "foxglove.SceneUpdate"
SCHEMA_POSE = "foxglove.PoseInFrame"
SCHEMA_LOG = "foxglove.Log"
SCHEMA_OF_TOPIC = {TRANSFORMS_TOPIC: SCHEMA_TRANSFORMS, PART_TRANSFORMS_TOPIC: SCHEMA_TRANSFORMS,
                   SCENE_TOPIC: SCHEMA_SCENE, POSE_TOPIC: SCHEMA_POSE, LOG_TOPIC: SCHEMA_LOG}

#: Transforms per second of log time (the state is usually recorded faster; Foxglove interpolates
#: between transforms, so the 3-D motion stays smooth) and cg poses per second: what keeps the topics
#: within 10 % of a batch run's time and size (benchmarks/bench_foxglove.py).
DEFAULT_RATE_HZ = 20.0
DEFAULT_POSE_RATE_HZ = 5.0
#: Foxglove's Log levels.
LEVEL_INFO, LEVEL_WARNING, LEVEL_ERROR = 2, 3, 4
_LEVELS = {"error": LEVEL_ERROR, "warning": LEVEL_WARNING, "dropout": LEVEL_WARNING}

_SCHEMAS: dict[str, dict] | None = None
_DEFAULT_ENABLED = True


def schemas() -> dict[str, dict]:
    """Foxglove's JSON Schemas by name (``foxglove.FrameTransforms``, ...), as the npm package has them."""
    global _SCHEMAS
    if _SCHEMAS is None:
        _SCHEMAS = json.loads(_fs.SCHEMAS_JSON)
    return _SCHEMAS


def set_default_enabled(enabled: bool) -> None:
    """Whether recordings that are not told otherwise carry the Foxglove topics (the CLI's
    ``--no-foxglove`` sets False for its process)."""
    global _DEFAULT_ENABLED
    _DEFAULT_ENABLED = bool(enabled)


def default_enabled() -> bool:
    return _DEFAULT_ENABLED


# ---------------------------------------------------------------- small math

def stamp(t: float) -> dict[str, int]:
    """Foxglove ``time`` ({sec, nsec}) of ``t`` seconds (>= 0)."""
    ns = max(int(round(t * 1e9)), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quat_mul(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    """Hamilton product of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def quat_axis(axis: tuple[float, float, float], angle: float) -> tuple[float, float, float, float]:
    """The rotation by ``angle`` (right hand) about the unit vector ``axis``, (x, y, z, w)."""
    s = math.sin(0.5 * angle)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle))


def quat_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """NED <- body for aerospace Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quat_matrix(q: tuple) -> np.ndarray:
    """The 3x3 rotation matrix of a unit (x, y, z, w) quaternion."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


#: world <- NED: half a turn about north.
WORLD_FROM_NED = (1.0, 0.0, 0.0, 0.0)
#: body <- airframe: half a turn about y (x aft -> x forward, z up -> z down).
BODY_FROM_AIRFRAME = (0.0, 1.0, 0.0, 0.0)
_Y = (0.0, 1.0, 0.0)
_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


# Values are rounded to 1e-6 (a micrometre, a microradian): a viewer needs no more, and the 17 digits
# of a double would make the Foxglove topics a third of the log.
def _v(p) -> dict[str, float]:
    return {"x": round(float(p[0]), 6), "y": round(float(p[1]), 6), "z": round(float(p[2]), 6)}


def _q(q) -> dict[str, float]:
    return {"x": round(float(q[0]), 6), "y": round(float(q[1]), 6), "z": round(float(q[2]), 6),
            "w": round(float(q[3]), 6)}


def _color(rgba) -> dict[str, float]:
    return {"r": rgba[0] / 255.0, "g": rgba[1] / 255.0, "b": rgba[2] / 255.0, "a": rgba[3] / 255.0}


def transform(st: dict, parent: str, child: str, translation, rotation) -> dict:
    """One ``foxglove.FrameTransform`` (``st`` from :func:`stamp`)."""
    return {"timestamp": st, "parent_frame_id": parent, "child_frame_id": child,
            "translation": _v(translation), "rotation": _q(rotation)}


def entity(st: dict, frame: str, eid: str, **prims: list) -> dict:
    """One ``foxglove.SceneEntity`` that never expires and follows its frame."""
    e = {"timestamp": st, "frame_id": frame, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": True, "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[k] = prims.get(k, [])
    return e


def log_message(t: float, kind: str, text: str) -> dict:
    """A ``foxglove.Log`` for one perchlink event."""
    return {"timestamp": stamp(t), "level": _LEVELS.get(str(kind), LEVEL_INFO),
            "message": f"{kind}: {text}" if text else str(kind), "name": f"perchlink/{kind}", "file": "",
            "line": 0}


# ---------------------------------------------------------------- the aircraft's frame tree

def _unit(v) -> tuple[float, float, float]:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        return _Y
    v = v / n
    if v[1] < 0:  # turn in the sense of +y (leading edge up / trailing edge down positive)
        v = -v
    return (float(v[0]), float(v[1]), float(v[2]))


def _mirror_axis(a: tuple[float, float, float]) -> tuple[float, float, float]:
    """The left side's axis: the mirror image of a rotation about a is the rotation about -M a."""
    return (-a[0], a[1], -a[2])


@dataclass
class Frame:
    """One part frame: its parent, its origin in the parent at the zero configuration, and how it turns
    (``kind`` = ``"y"``: about y by ``sign`` x the actuator; ``"axis"``: about ``axis`` by ``gain`` x it;
    ``"cg"``: the body -> airframe transform)."""

    name: str
    parent: str
    origin: tuple[float, float, float]
    kind: str
    actuator: str = ""
    sign: float = 1.0
    axis: tuple[float, float, float] = _Y
    gain: float = 1.0
    #: the frame's origin in the airframe at the zero configuration
    origin_abs: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class Piece:
    """A mesh (or the boom line) in its part frame."""

    name: str
    frame: str
    points: np.ndarray  # (n, 3) in the frame
    indices: np.ndarray | None  # (m, 3) triangles, None for a line strip
    color: tuple[int, int, int, int]


@dataclass
class AircraftFrames:
    """The frame tree and the meshes of one aircraft (see the module docstring)."""

    aircraft: Any
    frames: list[Frame] = field(default_factory=list)
    pieces: list[Piece] = field(default_factory=list)
    actuators: tuple[str, ...] = ()

    @classmethod
    def build(cls, aircraft) -> AircraftFrames:
        from ..geometry.mesh import COLORS, MeshBuilder, mesh_actuators

        self = cls(aircraft)
        self.actuators = mesh_actuators(aircraft)
        b = aircraft.boom
        zero = {**aircraft.default_config(), **{a: 0.0 for a in self.actuators}}
        hinge = (b.hinge_x, 0.0, b.hinge_z)
        pivot = (b.hinge_x + b.length, 0.0, b.hinge_z)
        fr = self.frames
        fr.append(Frame("airframe", "body", (0.0, 0.0, 0.0), "cg"))
        fr.append(Frame("boom", "airframe", hinge, "y", "theta_b", -1.0, origin_abs=hinge))
        fr.append(Frame("tail", "boom", (b.length, 0.0, 0.0), "y", "theta_t", 1.0, origin_abs=pivot))
        origin_of = {"airframe": (0.0, 0.0, 0.0), "boom": hinge, "tail": pivot}
        mb = MeshBuilder(aircraft)
        parts = mb.parts(zero)
        for sm in mb.surfaces:
            s = sm.surface
            sides = ("_right", "_left") if s.symmetric else ("",)
            if s.frame == "outer_wing":
                r0, r1 = s.stations[0], s.stations[-1]
                root = (r0.x_qc, r0.y, r0.z)
                axis = _unit((r1.x_qc - r0.x_qc, r1.y - r0.y, r1.z - r0.z))
                parents = []
                for k, side in enumerate(sides):
                    o = root if k == 0 else (root[0], -root[1], root[2])
                    ax = axis if k == 0 else _mirror_axis(axis)
                    name = s.name + side
                    fr.append(Frame(name, "airframe", o, "axis", "iota", axis=ax, origin_abs=o))
                    origin_of[name] = o
                    parents.append(name)
            elif s.frame == "tail":
                parents = ["tail"] * len(sides)
            else:
                parents = ["airframe"] * len(sides)
            for act in [None, *sm.groups]:
                part = parts[mb.names[(mb.surfaces.index(sm), act)]]
                v, tri = part.vertices, part.triangles
                halves = [(v, tri)]
                if s.symmetric:  # the mesh builder appends the mirror image: split it into its sides
                    n = len(v) // 2
                    m = len(tri) // 2
                    halves = [(v[:n], tri[:m]), (v[n:], tri[m:] - n)]
                for k, (vv, tt) in enumerate(halves):
                    parent = parents[k]
                    if act is None:
                        o = np.asarray(origin_of[parent])
                        self.pieces.append(Piece(s.name + sides[k], parent, vv - o, tt, part.color))
                        continue
                    # hinge line: the front edge of the control's first and last strips
                    n_strips = len(vv) // 4
                    h0, h1 = vv[0], vv[4 * (n_strips - 1) + 1]
                    ax = _unit(h1 - h0)  # on the left side: the mirrored axis (see _mirror_axis)
                    po = np.asarray(origin_of[parent])
                    name = f"{s.name}_{act}{sides[k]}"
                    gain = float(sm.gain[act][0])
                    fr.append(Frame(name, parent, tuple(h0 - po), "axis", act, axis=ax, gain=gain,
                                    origin_abs=tuple(h0)))
                    self.pieces.append(Piece(name, name, vv - h0, tt, COLORS["control"]))
        if b.length > 0:
            self.pieces.append(Piece("boom", "boom", np.array([[0.0, 0, 0], [b.length, 0, 0]]), None,
                                     COLORS["boom"]))
        return self

    def local(self, config: dict[str, float], x_cg: float, z_cg: float) -> list[tuple[Frame, tuple, tuple]]:
        """(frame, translation, rotation) of every part frame in its parent for a configuration."""
        out = []
        for f in self.frames:
            if f.kind == "cg":
                out.append((f, (x_cg, 0.0, z_cg), BODY_FROM_AIRFRAME))
            elif f.kind == "y":
                out.append((f, f.origin, quat_axis(_Y, f.sign * config.get(f.actuator, 0.0))))
            else:
                out.append((f, f.origin, quat_axis(f.axis, f.gain * config.get(f.actuator, 0.0))))
        return out

    def transforms(self, st: dict, config: dict[str, float], x_cg: float, z_cg: float) -> list[dict]:
        """The part frames' ``foxglove.FrameTransform`` dicts for a configuration."""
        return [transform(st, f.parent, f.name, tr, rot) for f, tr, rot in self.local(config, x_cg, z_cg)]

    def encode(self, sec: int, nsec: int, config: dict[str, float], x_cg: float, z_cg: float) -> bytes:
        """The ``foxglove.FrameTransforms`` of :meth:`transforms`, JSON-encoded with one template."""
        tpl = self.__dict__.get("_template")
        if tpl is None:
            tpl = self._template = ('{"transforms":[' + ",".join(_tf_template(f.parent, f.name) for f in self.frames)
                                    + "]}")
        vals: list = []
        for _f, tr, rot in self.local(config, x_cg, z_cg):
            vals += (sec, nsec, *tr, *rot)
        return (tpl % tuple(vals)).encode()

    def scene(self, st: dict) -> dict:
        """The ``foxglove.SceneUpdate`` that draws the aircraft (and a small sphere at the cg)."""
        ents = []
        for p in self.pieces:
            pts = [_v(q) for q in np.round(p.points, 6)]
            if p.indices is None:
                prim = {"type": 0, "pose": _IDENTITY_POSE, "thickness": 0.012, "scale_invariant": False,
                        "points": pts, "color": _color(p.color), "colors": [], "indices": []}
                ents.append(entity(st, p.frame, p.name, lines=[prim]))
            else:
                prim = {"pose": _IDENTITY_POSE, "points": pts, "color": _color(p.color), "colors": [],
                        "indices": [int(i) for i in p.indices.reshape(-1)]}
                ents.append(entity(st, p.frame, p.name, triangles=[prim]))
        cg = {"pose": _IDENTITY_POSE, "size": {"x": 0.04, "y": 0.04, "z": 0.04},
              "color": {"r": 1.0, "g": 0.85, "b": 0.1, "a": 1.0}}
        ents.append(entity(st, "body", "cg", spheres=[cg]))
        return {"deletions": [], "entities": ents}


def aircraft_frames(aircraft) -> AircraftFrames | None:
    """The frame tree of an aircraft that has surfaces (None for a coefficient-only aircraft)."""
    if aircraft is None or not getattr(aircraft, "surfaces", ()):
        return None
    return AircraftFrames.build(aircraft)


# ---------------------------------------------------------------- the layer

class FoxgloveLayer:
    """Derives the Foxglove topics of one recording from its state records (one layer per recording).

    ``aircraft``: draws it and moves its parts (None: only the body pose, the cg and the events);
    ``rate_hz``: transforms and poses per second of log time.
    """

    def __init__(self, aircraft=None, rate_hz: float = DEFAULT_RATE_HZ, pose_rate_hz: float = DEFAULT_POSE_RATE_HZ):
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"Foxglove rate must be a positive number of Hz, got {rate_hz!r}")
        self.aircraft = aircraft
        self.rate_hz = float(rate_hz)
        self.frames = aircraft_frames(aircraft)
        self._period = 1.0 / self.rate_hz
        self.pose_rate_hz = min(float(pose_rate_hz), self.rate_hz)
        self._pose_period = 1.0 / self.pose_rate_hz
        self._next_pose = -math.inf
        self._next: float | None = None
        #: the log time from which the next state record gives a sample
        self.next_t = -math.inf
        self._scene_sent = False
        self._last_key: tuple | None = None
        self._last_parts: list[dict] | None = None
        self._last_parts_t: float | None = None
        self._prev_t: float | None = None

    def metadata(self) -> dict[str, str]:
        """The ``perchlink.foxglove`` metadata record."""
        return {"schemas": f"@foxglove/schemas {_fs.VERSION}", "rate_hz": repr(self.rate_hz),
                "pose_rate_hz": repr(self.pose_rate_hz),
                "topics": json.dumps({t: SCHEMA_OF_TOPIC[t] for t in TOPICS}),
                "world_frame": ("world: x north (simulation x), y west, z up; "
                                "body: x forward, y right, z down at the cg"),
                "aircraft": getattr(self.aircraft, "name", "") if self.frames is not None else ""}

    def _config(self, rec: dict) -> tuple[dict[str, float], float, float]:
        ac = self.aircraft
        cfg = self.__dict__.get("_default")
        if cfg is None:
            cfg = self._default = dict(ac.default_config())
        cfg = dict(cfg)
        for a in self.frames.actuators:
            v = rec.get(a)
            if v is not None and v == v:
                cfg[a] = float(v)
        xc, zc = rec.get("x_cg"), rec.get("z_cg")
        if xc is None or zc is None or xc != xc or zc != zc:
            from ..geometry.aircraft import mass_properties

            _m, xc, zc, _iy = mass_properties(ac, cfg)
        return cfg, float(xc), float(zc)

    def from_state(self, t: float, rec: dict) -> list[tuple[str, str, dict]]:
        """Messages (topic, schema name, payload) for one ``/sim/state`` record (often none: the rate)."""
        if t < self.next_t:
            return []
        g = rec.get
        cfg = None
        if self.frames is not None:
            cfg = self._config(rec)
        return self.sample(t, (_f(g("x")), _f(g("y")), _f(g("z"))), (_f(g("phi")), _f(g("theta")), _f(g("psi"))),
                           cfg)

    def sample(self, t: float, ned: tuple[float, float, float], euler: tuple[float, float, float],
               config: tuple[dict[str, float], float, float] | None = None, *, force: bool = False
               ) -> list[tuple[str, str, bytes]]:
        """JSON-encoded messages (topic, schema name, bytes) for the aircraft at NED position ``ned``
        (m) with Euler angles ``euler`` (roll, pitch, yaw; rad) and ``config`` = (actuator positions,
        x_cg, z_cg) at log time ``t`` s, if a sample is due (``force``: always)."""
        if not force and self._next is not None and t < self._next - 1e-9:
            return []
        self._next = t + self._period if self._next is None or t >= self._next + self._period else \
            self._next + self._period
        self.next_t = self._next - 1e-9
        ns = max(int(round(t * 1e9)), 0)
        sec, nsec = divmod(ns, 1_000_000_000)
        q = quat_mul(WORLD_FROM_NED, quat_euler(*euler))
        vals = (sec, nsec, _fin(ned[0]), -_fin(ned[1]), -_fin(ned[2]), *q)
        out = [(TRANSFORMS_TOPIC, SCHEMA_TRANSFORMS, (_TF_BODY % vals).encode())]
        if t >= self._next_pose - 1e-9 or force:
            out.append((POSE_TOPIC, SCHEMA_POSE, (_POSE % vals).encode()))
            self._next_pose = t + self._pose_period if t >= self._next_pose + self._pose_period else \
                self._next_pose + self._pose_period
        fr = self.frames
        if fr is not None and config is not None:
            cfg, xc, zc = config
            key = (xc, zc, *(cfg.get(a, 0.0) for a in fr.actuators))
            last = self._last_key
            if last is None or max(abs(a - b) for a, b in zip(key, last)) > 1e-7:
                if (last is not None and self._prev_t is not None and self._last_parts_t is not None
                        and self._last_parts_t < self._prev_t):
                    # still since the last message: repeat it at the previous sample, so that a viewer
                    # interpolating between transforms starts the motion where it starts
                    ps, pn = divmod(max(int(round(self._prev_t * 1e9)), 0), 1_000_000_000)
                    out.append((PART_TRANSFORMS_TOPIC, SCHEMA_TRANSFORMS, fr.encode(ps, pn, *self._last_parts)))
                parts = (cfg, xc, zc)
                out.append((PART_TRANSFORMS_TOPIC, SCHEMA_TRANSFORMS, fr.encode(sec, nsec, *parts)))
                self._last_key, self._last_parts, self._last_parts_t = key, parts, t
            if not self._scene_sent:
                out.append((SCENE_TOPIC, SCHEMA_SCENE, _dumps(fr.scene({"sec": sec, "nsec": nsec}))))
                self._scene_sent = True
        elif not self._scene_sent:
            # no aircraft drawn: still one body -> airframe (the half turn, at the cg), so that a layout
            # can follow a z-up frame at the aircraft (a viewer following ``body``, z down, is upside down)
            tf = {"transforms": [transform({"sec": sec, "nsec": nsec}, "body", "airframe", (0.0, 0.0, 0.0),
                                           BODY_FROM_AIRFRAME)]}
            out.append((PART_TRANSFORMS_TOPIC, SCHEMA_TRANSFORMS, _dumps(tf)))
            self._scene_sent = True
        self._prev_t = t
        return out

    def due(self, times: Iterable[float]) -> list[int]:
        """Indices of the ``times`` (increasing) at which :meth:`sample` would write, called in turn at
        each: a call that is not due changes nothing, so calling it only at these gives the same messages."""
        out = []
        nxt, period = self._next, self._period
        for k, t in enumerate(times):
            if nxt is None or t >= nxt - 1e-9:
                out.append(k)
                nxt = t + period if nxt is None or t >= nxt + period else nxt + period
        return out

    def event(self, t: float, kind: str, text: str) -> tuple[str, str, bytes]:
        return LOG_TOPIC, SCHEMA_LOG, _dumps(log_message(t, kind, text))


def _dumps(obj: dict) -> bytes:
    from .schemas import dumps

    return dumps(obj)


def _fin(v: float) -> float:
    """A finite float for the %-templates (JSON has no NaN or infinity)."""
    v = float(v)
    return v if math.isfinite(v) else 0.0


_TS = '"timestamp":{"sec":%d,"nsec":%d}'
_XYZ = '{"x":%.6f,"y":%.6f,"z":%.6f}'
_XYZW = '{"x":%.6f,"y":%.6f,"z":%.6f,"w":%.6f}'


_XYZ3 = '{"x":%.3f,"y":%.3f,"z":%.3f}'


def _tf_template(parent: str, child: str, xyz: str = _XYZ) -> str:
    """A ``foxglove.FrameTransform`` as a %-template of (sec, nsec, x, y, z, qx, qy, qz, qw)."""
    names = (json.dumps(parent) + ',"child_frame_id":' + json.dumps(child)).replace("%", "%%")
    return '{' + _TS + ',"parent_frame_id":' + names + ',"translation":' + xyz + ',"rotation":' + _XYZW + '}'


#: world -> body and the cg pose, as %-templates of (sec, nsec, x, y, z, qx, qy, qz, qw): one string
#: formatting per message. The position to 1 mm (its last digits are what does not compress), the
#: rotation to 1e-6 (a microradian); the part frames to a micrometre.
_TF_BODY = '{"transforms":[' + _tf_template("world", "body", _XYZ3) + ']}'
_POSE = '{' + _TS + ',"frame_id":"world","pose":{"position":' + _XYZ3 + ',"orientation":' + _XYZW + '}}'


def _f(v: Any) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return 0.0
    return v if v == v else 0.0


def make_layer(foxglove: Any, aircraft=None, attachments: dict | None = None) -> FoxgloveLayer | None:
    """The layer a recording gets: ``foxglove`` = a :class:`FoxgloveLayer` (used as is), True / False,
    or None (the process default, :func:`set_default_enabled`). Without ``aircraft``, a shipped aircraft
    file among ``attachments`` (same bytes) is drawn."""
    if isinstance(foxglove, FoxgloveLayer):
        return foxglove
    if foxglove is None:
        foxglove = _DEFAULT_ENABLED
    if not foxglove:
        return None
    if aircraft is None and attachments:
        aircraft = shipped_aircraft_in(attachments)
    return FoxgloveLayer(aircraft)


def shipped_aircraft_in(attachments: dict) -> Any:
    """The shipped aircraft (``sim/aircraft/*.toml``) whose file is byte for byte one of the ``.toml``
    attachments, loaded; None if there is none. (The viewer's ``aircraft_from_log`` also loads
    attachments that differ from the shipped files.)"""
    import hashlib

    from ..geometry.aircraft import load_aircraft, shipped_aircraft_by_sha

    shipped = shipped_aircraft_by_sha()
    for name, data in attachments.items():
        if not str(name).endswith(".toml"):
            continue
        blob = data.encode() if isinstance(data, str) else bytes(data)
        path = shipped.get(hashlib.sha256(blob).hexdigest())
        if path is not None:
            return load_aircraft(path)
    return None


# ---------------------------------------------------------------- imported flight logs

_EARTH_RADIUS = 6_378_137.0


def flight_messages(log, layer: FoxgloveLayer) -> tuple[list[tuple[str, str, float, bytes]], dict[str, str]]:
    """Foxglove messages (topic, schema, t, JSON bytes) for an imported log with a known attitude (and,
    where logged, GPS position: flat-earth north/east/down from the first fix), plus what was used."""
    from .flight import attitude, position

    out: list[tuple[str, str, float, bytes]] = []
    info = {"attitude": "none", "position": "none"}
    att = attitude(log)
    if att is not None and len(att["t"]):
        t = np.asarray(att["t"], float)
        ok = np.isfinite(att["roll"]) & np.isfinite(att["pitch"]) & np.isfinite(att["yaw"])
        t, roll, pitch, yaw = t[ok], att["roll"][ok], att["pitch"][ok], att["yaw"][ok]
        info["attitude"] = "logged"
        ned = np.zeros((len(t), 3))
        pos = position(log)
        if pos is not None and len(pos.get("t", ())):
            lat, lon, alt = (np.asarray(pos[k], float) for k in ("lat", "lon", "alt"))
            good = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & ((lat != 0) | (lon != 0))
            if "fix" in pos:
                good &= np.nan_to_num(np.asarray(pos["fix"], float), nan=3.0) >= 3
            if good.sum() >= 1:
                tp, lat, lon, alt = np.asarray(pos["t"], float)[good], lat[good], lon[good], alt[good]
                lat0, lon0, alt0 = lat[0], lon[0], alt[0]
                n = np.radians(lat - lat0) * _EARTH_RADIUS
                e = np.radians(lon - lon0) * _EARTH_RADIUS * math.cos(math.radians(lat0))
                d = -(alt - alt0)
                ned = np.stack([np.interp(t, tp, n), np.interp(t, tp, e), np.interp(t, tp, d)], axis=1)
                info["position"] = (f"GPS, flat earth about the first 3-D fix ({lat0:.7f}, {lon0:.7f}, "
                                    f"{alt0:.2f} m)")
        cfg = None
        if layer.frames is not None:
            ac = layer.aircraft
            d = ac.default_config()
            from ..geometry.aircraft import mass_properties

            _m, xc, zc, _iy = mass_properties(ac, d)
            cfg = (d, xc, zc)
        for k in layer.due(t.tolist()):  # (the samples the layer's rate keeps)
            for topic, schema, p in layer.sample(float(t[k]), tuple(ned[k]), (roll[k], pitch[k], yaw[k]), cfg):
                out.append((topic, schema, float(t[k]), p))
    for ev in log.events:
        topic, schema, p = layer.event(float(ev.get("t", 0.0)), ev.get("kind", ""), ev.get("text", ""))
        out.append((topic, schema, float(ev.get("t", 0.0)), p))
    return out, info


def write_flight_topics(sink, layer: FoxgloveLayer | None) -> dict[str, str] | None:
    """For an import: read back what ``sink`` (a :class:`~perchlink.recording.mcap_sink.McapSink`)
    wrote so far (or take the importer's in-memory view of it, ``sink.written``) and add the Foxglove
    topics derived from its attitude, position and events."""
    if layer is None:
        return None
    log = getattr(sink, "written", None)
    if log is None:
        from .reader import read_log

        sink.flush()
        log = read_log(sink.path)
    msgs, info = flight_messages(log, layer)
    if msgs:
        msgs.sort(key=lambda m: m[2])
        chans = list(dict.fromkeys((m[0], m[1]) for m in msgs))
        idx = {c: i for i, c in enumerate(chans)}
        which = np.array([idx[(m[0], m[1])] for m in msgs], np.int64)
        seqs = np.zeros(len(msgs), np.int64)
        for i in range(len(chans)):
            sel = which == i
            seqs[sel] = np.arange(int(sel.sum()))
        ns = np.array([max(int(round(m[2] * 1e9)), 0) for m in msgs], np.uint64)
        sink.write_encoded(chans, which, seqs, ns, [m[3] for m in msgs])
    meta = {**layer.metadata(), **info}
    sink.add_metadata("perchlink.foxglove", meta)
    return meta


def iter_validation_pairs(log) -> Iterable[tuple[str, str, dict]]:
    """(topic, schema name, payload) of every message on the Foxglove topics of a read log."""
    for topic, _t, p in log.iter_messages([t for t in TOPICS if t in log.topics]):
        yield topic, SCHEMA_OF_TOPIC[topic], p

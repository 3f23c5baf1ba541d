"""What perchlink puts in a rerun recording, and the column-wise logging shared by the MCAP
converter (:mod:`perchlink.viz.view`) and the live sink (:mod:`perchlink.viz.rerun_sink`).

Timeline ``sim_time`` (a duration: the log time of each message). Entity paths, all under the run
name ``RUN`` (so several runs share one recording and one view):

==========================================  =====================================================
``/RUN/world``                              earth frame, x forward, y right, z down (FRD)
``/RUN/world/path/NNNN``                    the flight path, one line strip per second of flight
``/RUN/world/pos``                          translation (x, 0, z) of the cg, and the display scale
``/RUN/world/pos/aircraft``                 pitch attitude theta (rotation about y)
``/RUN/world/pos/aircraft/velocity``        velocity arrow (body axes, ``VELOCITY_SCALE`` m per m/s)
``/RUN/world/pos/aircraft/lift``            lift arrow (``LIFT_SCALE`` m per N)
``/RUN/world/pos/aircraft/geometry``        geometry frame to body axes about the cg
``/RUN/world/pos/aircraft/geometry/PART``   meshes (``center_body``, ``outer_wing``, ``tail``,
                                            ``outer_wing_delta_a``, ``tail_delta_e``) and ``boom``
``/RUN/plot/alpha/measured`` ``.../trim``   scalars (deg); likewise ``V`` (m/s), ``q`` (deg/s),
                                            ``theta`` (deg), ``altitude`` (m), ``thrust`` (N)
``/RUN/plot/actuators/NAME/cmd|actual``     each actuator commanded and actual (deg; throttle 0..1)
``/RUN/plot/actuators/throttle/trim``       trim throttle
``/RUN/plot/modes/MODE/wn|zeta``            predicted natural frequency (rad/s) and damping
``/RUN/command/NAME``                       ``/sim/command`` messages (points)
``/RUN/events``                             ``/sim/event`` messages (text log)
``/RUN/notes``                              what the converter itself has to say (text log)
``/RUN/poles/predicted`` ``.../identified`` poles in the complex plane (2-D points, labelled)
``/RUN/topics/TOPIC/FIELD``                 numeric fields of every other JSON topic
==========================================  =====================================================

Angles are plotted in degrees, everything else in SI. The scalar entities of ``/sim/state`` carry
exactly one row per message; meshes are re-sent only when the configuration moved (at most
``MESH_HZ`` per second of log time), predictions at a few hertz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import rerun as rr

from .geometry3d import GEOMETRY_TO_BODY, aircraft_parts, boom_points, mesh_actuators

TIMELINE = "sim_time"
VELOCITY_SCALE = 0.1  # m of arrow per m/s
LIFT_SCALE = 0.05  # m of arrow per N
MESH_HZ = 25.0  # most mesh updates per second of log time
MESH_TOL = 1e-4  # rad: configuration change that re-sends the meshes
PATH_SEGMENT_S = 1.0
ACTUATORS = ("iota", "theta_b", "theta_t", "delta_e", "delta_a", "throttle")
ANGLES = ("alpha", "theta", "gamma", "iota", "theta_b", "theta_t", "delta_e", "delta_a")
#: (state key, plot name, to display units) of the measured time series.
SERIES = (("alpha", "alpha", math.degrees), ("V", "V", None), ("q", "q", math.degrees),
          ("theta", "theta", math.degrees), ("altitude", "altitude", None), ("thrust", "thrust", None))
RUN_COLORS = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207))
MODE_COLORS = {"short_period": (220, 50, 50), "phugoid": (40, 100, 220), "real": (120, 120, 120),
               "oscillatory": (150, 80, 160)}
MODE_LABELS = {"short_period": "short period", "phugoid": "phugoid", "real": "real", "oscillatory": "oscillatory"}


def run_color(index: int, alpha: int = 255) -> tuple[int, int, int, int]:
    return (*RUN_COLORS[index % len(RUN_COLORS)], alpha)


def entity_name(name: str) -> str:
    """A run name usable as one entity-path part (letters, digits, '_', '-', '.')."""
    out = "".join(c if (c.isalnum() or c in "_-.") else "_" for c in str(name)).strip("_")
    return out or "run"


def _deg(a: np.ndarray) -> np.ndarray:
    return np.degrees(a)


def time_column(t_s: np.ndarray) -> rr.TimeColumn:
    """The sim_time index of rows at ``t_s`` seconds (stored as integer nanoseconds)."""
    ns = np.round(np.asarray(t_s, float) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


def _scalars(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray) -> None:
    rec.send_columns(path, indexes=[time_column(t)], columns=rr.Scalars.columns(scalars=np.asarray(values, float)))


def _quat_y(theta: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations by ``theta`` about +y (nose up in FRD axes)."""
    h = 0.5 * np.asarray(theta, float)
    q = np.zeros((len(h), 4))
    q[:, 1] = np.sin(h)
    q[:, 3] = np.cos(h)
    return q


@dataclass
class RunLogger:
    """Logs one run into a recording stream, batch by batch (the whole log at once, or the live
    sink's buffers). Keeps what must carry across batches: last mesh configuration, path tail,
    prediction times."""

    rec: rr.RecordingStream
    run: str
    aircraft: object = None  # perchlink.geometry.aircraft.Aircraft (None: no meshes)
    index: int = 0  # the run's place among several (colour)
    predictor: object = None  # perchlink.viz.predict.Predictor or None
    scale: float = 10.0  # display scale of the aircraft in the flight-path view
    label: str = ""  # the run's name as shown (legend)
    _mesh_last: np.ndarray | None = None
    _mesh_t: float = -math.inf
    _mesh_parts: tuple[str, ...] = ()
    _path_pts: list = field(default_factory=list)  # [t, positions] not yet in a segment
    _path_k: int = 0
    _pred_t: float | None = None
    _pred_status: str = "ok"
    _static_done: bool = False
    _builder: object = None
    rows: dict = field(default_factory=dict)  # entity path -> rows sent

    def __post_init__(self) -> None:
        self.run = entity_name(self.run)
        self.label = self.label or self.run

    def p(self, sub: str) -> str:
        return f"/{self.run}/{sub}"

    def _count(self, path: str, n: int) -> None:
        self.rows[path] = self.rows.get(path, 0) + int(n)

    # ------------------------------------------------------------ static parts

    def log_static(self) -> None:
        """View coordinates, series styles, the fixed meshes and the triangles of the moving ones."""
        if self._static_done:
            return
        self._static_done = True
        rec = self.rec
        rec.log("/", rr.ViewCoordinates.FRD, static=True)
        rec.log(self.p("world"), rr.ViewCoordinates.FRD, static=True)
        col, light = run_color(self.index), run_color(self.index, 130)
        lab = self.label
        for key, _, _ in SERIES:
            rec.log(self.p(f"plot/{key}/measured"), rr.SeriesLines(colors=[col], names=[f"{lab} {key}"], widths=[1.5]),
                    static=True)
        for key in ("alpha", "V", "theta", "thrust"):
            rec.log(self.p(f"plot/{key}/trim"),
                    rr.SeriesLines(colors=[light], names=[f"{lab} {key} trim"], widths=[3.0]), static=True)
        rec.log(self.p("plot/actuators/throttle/trim"),
                rr.SeriesLines(colors=[(120, 120, 120, 200)], names=[f"{lab} throttle trim"], widths=[3.0]),
                static=True)
        palette = {"iota": (31, 119, 180), "theta_b": (214, 39, 40), "theta_t": (44, 160, 44),
                   "delta_e": (255, 127, 14), "delta_a": (148, 103, 189), "throttle": (23, 150, 160)}
        for n in ACTUATORS:
            c = palette[n] if self.index == 0 else run_color(self.index)[:3]
            rec.log(self.p(f"plot/actuators/{n}/actual"), rr.SeriesLines(colors=[(*c, 255)], names=[f"{lab} {n}"],
                                                                         widths=[1.5]), static=True)
            rec.log(self.p(f"plot/actuators/{n}/cmd"),
                    rr.SeriesLines(colors=[(*c, 110)], names=[f"{lab} {n} cmd"], widths=[3.0]), static=True)
            rec.log(self.p(f"command/{n}"), rr.SeriesPoints(colors=[(*c, 255)], names=[f"{lab} {n} command msg"],
                                                            marker_sizes=[3.0]), static=True)
        for mname, c in MODE_COLORS.items():
            rec.log(self.p(f"plot/modes/{mname}/wn"), rr.SeriesLines(colors=[(*c, 255)],
                                                                     names=[f"{lab} {MODE_LABELS[mname]} wn"]),
                    static=True)
            rec.log(self.p(f"plot/modes/{mname}/zeta"), rr.SeriesLines(colors=[(*c, 140)],
                                                                       names=[f"{lab} {MODE_LABELS[mname]} zeta"]),
                    static=True)
        if self.aircraft is not None:
            parts = aircraft_parts(self.aircraft, self.aircraft.default_config())
            self._mesh_parts = tuple(n for n, p in parts.items() if p.moving)
            base = self.p("world/pos/aircraft/geometry")
            for name, part in parts.items():
                if part.moving:
                    rec.log(f"{base}/{name}", rr.Mesh3D.from_fields(triangle_indices=part.triangles,
                                                                    albedo_factor=part.color), static=True)
                else:
                    rec.log(f"{base}/{name}", rr.Mesh3D(vertex_positions=part.vertices,
                                                        triangle_indices=part.triangles,
                                                        albedo_factor=part.color), static=True)
            rec.log(f"{base}/boom", rr.LineStrips3D.from_fields(colors=[(40, 40, 40, 255)], radii=[0.012]),
                    static=True)
        rec.log(self.p("world/pos/aircraft/velocity"), rr.Arrows3D.from_fields(colors=[(40, 170, 60, 255)],
                                                                              labels=["V"]), static=True)
        rec.log(self.p("world/pos/aircraft/lift"), rr.Arrows3D.from_fields(colors=[(60, 90, 230, 255)],
                                                                          labels=["L"]), static=True)
        log_pole_axes(rec)

    # ------------------------------------------------------------ /sim/state

    def log_state(self, cols: dict[str, np.ndarray]) -> None:
        """One batch of ``/sim/state`` as columns (``t`` = log time, s, and the payload fields)."""
        self.log_static()
        t = np.asarray(cols["t"], float)
        n = len(t)
        if not n:
            return
        rec = self.rec
        idx = [time_column(t)]
        x, z = cols.get("x"), cols.get("z")
        theta = cols.get("theta")
        if x is not None and z is not None:
            pos = np.column_stack([x, np.zeros(n), z])
            rec.send_columns(self.p("world/pos"), indexes=idx,
                             columns=rr.Transform3D.columns(translation=pos, scale=np.full((n, 3), self.scale)))
            self._count(self.p("world/pos"), n)
            self._path(t, pos)
        if theta is not None:
            rec.send_columns(self.p("world/pos/aircraft"), indexes=idx,
                             columns=rr.Transform3D.columns(quaternion=_quat_y(theta)))
            self._count(self.p("world/pos/aircraft"), n)
        if "u" in cols and "w" in cols:
            vel = np.column_stack([cols["u"], np.zeros(n), cols["w"]]) * VELOCITY_SCALE
            rec.send_columns(self.p("world/pos/aircraft/velocity"), indexes=idx,
                             columns=rr.Arrows3D.columns(vectors=vel, origins=np.zeros((n, 3))))
            self._count(self.p("world/pos/aircraft/velocity"), n)
        lift = lift_vectors(cols, self.aircraft)
        if lift is not None:
            rec.send_columns(self.p("world/pos/aircraft/lift"), indexes=idx,
                             columns=rr.Arrows3D.columns(vectors=lift * LIFT_SCALE, origins=np.zeros((n, 3))))
            self._count(self.p("world/pos/aircraft/lift"), n)
        for key, _, conv in SERIES:
            if key in cols:
                v = np.asarray(cols[key], float)
                path = self.p(f"plot/{key}/measured")
                _scalars(rec, path, t, _deg(v) if conv is math.degrees else v)
                self._count(path, n)
        for a in ACTUATORS:
            for suffix, key in (("actual", a), ("cmd", a + "_cmd")):
                if key in cols:
                    v = np.asarray(cols[key], float)
                    path = self.p(f"plot/actuators/{a}/{suffix}")
                    _scalars(rec, path, t, v if a == "throttle" else _deg(v))
                    self._count(path, n)
        if self.aircraft is not None:
            self._meshes(t, cols)
        if self.predictor is not None:
            self._predictions(cols)

    def _path(self, t: np.ndarray, pos: np.ndarray) -> None:
        """Line strips of PATH_SEGMENT_S seconds, each logged at its last sample: the path grows with
        the time cursor. The last point of a segment starts the next one."""
        if self._path_pts:
            pt, pp = self._path_pts
            t, pos = np.concatenate([pt, t]), np.concatenate([pp, pos])
        start = 0
        while True:
            k = int(np.searchsorted(t, t[start] + PATH_SEGMENT_S - 1e-9, side="left"))
            if k >= len(t):
                break
            self._log_path(t[start:k + 1], pos[start:k + 1])
            start = k
        self._path_pts = [t[start:], pos[start:]]

    def _log_path(self, t: np.ndarray, pos: np.ndarray) -> None:
        if len(t) < 2:
            return
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(t[-1] * 1e9)), "ns"))
        self.rec.log(self.p(f"world/path/{self._path_k:04d}"),
                     rr.LineStrips3D([pos], colors=[run_color(self.index)], radii=[0.25]))
        self._path_k += 1

    def _mesh_rows(self, t: np.ndarray, C: np.ndarray) -> list[int]:
        """Rows at which to re-send the meshes: the configuration moved more than MESH_TOL since the
        last mesh sent, and MESH_HZ allows it, or the configuration comes to rest there (so the
        final position is always drawn), or the batch ends."""
        n = len(t)
        if n == 0:
            return []
        step = np.zeros(n, bool)
        step[1:] = np.any(C[1:] != C[:-1], axis=1)
        if self._mesh_last is None:
            step[0] = True
        elif np.any(np.abs(C[0] - self._mesh_last) > MESH_TOL):
            step[0] = True
        rest = np.zeros(n, bool)  # the next row equals this one
        rest[:-1] = ~np.any(C[1:] != C[:-1], axis=1)
        sel: list[int] = []
        last, t_last = self._mesh_last, self._mesh_t
        dt = 1.0 / MESH_HZ - 1e-9
        for i in np.flatnonzero(step | np.r_[False, step[:-1]]):  # rows where it moves, and the one after
            i = int(i)
            if last is not None and not np.any(np.abs(C[i] - last) > MESH_TOL):
                continue
            if last is None or t[i] - t_last >= dt or rest[i] or i == n - 1:
                sel.append(i)
                last, t_last = C[i], t[i]
        self._mesh_last, self._mesh_t = last, t_last
        return sel

    def _meshes(self, t: np.ndarray, cols: dict[str, np.ndarray]) -> None:
        from .geometry3d import MeshBuilder

        ac = self.aircraft
        names = [n for n in mesh_actuators(ac) if n in cols]
        if not names:
            return
        C = np.column_stack([np.asarray(cols[n], float) for n in names])
        sel = self._mesh_rows(t, C)
        if not sel:
            return
        if self._builder is None:
            self._builder = MeshBuilder(ac)
        sel = np.array(sel)
        m = len(sel)
        xc = np.asarray(cols["x_cg"], float)[sel] if "x_cg" in cols else np.full(m, ac.reference.x)
        zc = np.asarray(cols["z_cg"], float)[sel] if "z_cg" in cols else np.full(m, ac.reference.z)
        cfgs = [{k: float(C[i, j]) for j, k in enumerate(names)} for i in sel]
        verts = self._builder.vertices_many(cfgs)
        booms = np.array([boom_points(ac, c) for c in cfgs])
        base = self.p("world/pos/aircraft/geometry")
        idx = [time_column(t[sel])]
        tr = np.column_stack([xc, np.zeros(m), zc])
        self.rec.send_columns(base, indexes=idx, columns=rr.Transform3D.columns(
            translation=tr, mat3x3=np.repeat(GEOMETRY_TO_BODY.reshape(1, 9), m, axis=0)))
        self._count(base, m)
        for p in self._mesh_parts:
            v = verts[p]
            self.rec.send_columns(f"{base}/{p}", indexes=idx, columns=rr.Mesh3D.columns(
                vertex_positions=v.reshape(-1, 3)).partition([v.shape[1]] * m))
            self._count(f"{base}/{p}", m)
        self.rec.send_columns(f"{base}/boom", indexes=idx, columns=rr.LineStrips3D.columns(strips=booms))
        self._count(f"{base}/boom", m)

    def _predictions(self, cols: dict[str, np.ndarray]) -> None:
        preds = self.predictor.predict_columns(cols, self._pred_t)
        if not preds:
            return
        self._pred_t = preds[-1].t
        for pr in preds:
            if pr.status != self._pred_status:
                level = "INFO" if pr.ok else "WARN"
                text = ("trim found again" if pr.ok else
                        f"no trim prediction for this configuration ({pr.status})")
                self.log_note(pr.t, text, level)
                self._pred_status = pr.status
        ok = [pr for pr in preds if pr.ok]
        if not ok:
            return
        t = np.array([pr.t for pr in ok])
        for key, conv in (("alpha", True), ("V", False), ("theta", True), ("thrust", False)):
            v = np.array([getattr(pr, key) for pr in ok])
            _scalars(self.rec, self.p(f"plot/{key}/trim"), t, _deg(v) if conv else v)
            self._count(self.p(f"plot/{key}/trim"), len(t))
        _scalars(self.rec, self.p("plot/actuators/throttle/trim"), t, np.array([pr.throttle for pr in ok]))
        self._count(self.p("plot/actuators/throttle/trim"), len(t))
        with_modes = [pr for pr in ok if pr.modes]
        if with_modes:
            log_poles(self.rec, self.p("poles/predicted"), [pr.t for pr in with_modes],
                      [pr.modes for pr in with_modes], radius=0.06)
            self._count(self.p("poles/predicted"), len(with_modes))
            for mname in ("short_period", "phugoid"):
                rows = [(pr.t, m) for pr in with_modes for m in pr.modes if m.name == mname]
                if rows:
                    tt = np.array([r[0] for r in rows])
                    _scalars(self.rec, self.p(f"plot/modes/{mname}/wn"), tt, np.array([r[1].wn for r in rows]))
                    _scalars(self.rec, self.p(f"plot/modes/{mname}/zeta"), tt, np.array([r[1].zeta for r in rows]))

    # ------------------------------------------------------------ other topics

    def log_events(self, t: np.ndarray, kinds, texts) -> None:
        self.log_static()
        if not len(t):
            return
        levels = [_LEVELS.get(str(k), "INFO") for k in kinds]
        lines = [f"[{k}] {x}" for k, x in zip(kinds, texts)]
        self.rec.send_columns(self.p("events"), indexes=[time_column(t)],
                              columns=rr.TextLog.columns(text=lines, level=levels))
        self._count(self.p("events"), len(t))

    def log_note(self, t: float, text: str, level: str = "INFO") -> None:
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(t * 1e9)), "ns"))
        self.rec.log(self.p("notes"), rr.TextLog(text, level=level))
        self._count(self.p("notes"), 1)

    def log_commands(self, cols: dict[str, np.ndarray]) -> None:
        self.log_static()
        t = np.asarray(cols["t"], float)
        for a in ACTUATORS:
            if a in cols and len(t):
                v = np.asarray(cols[a], float)
                _scalars(self.rec, self.p(f"command/{a}"), t, v if a == "throttle" else _deg(v))
                self._count(self.p(f"command/{a}"), len(t))

    def log_topic(self, topic: str, cols: dict[str, np.ndarray]) -> int:
        """Numeric fields of any other JSON topic as scalars; returns how many fields were logged."""
        t = np.asarray(cols["t"], float)
        base = self.p("topics/" + "/".join(entity_name(s) for s in topic.strip("/").split("/")))
        k = 0
        for name, v in cols.items():
            if name in ("t", "_seq") or not isinstance(v, np.ndarray) or v.dtype.kind not in "fiub" or v.ndim != 1:
                continue
            _scalars(self.rec, f"{base}/{entity_name(name)}", t, v.astype(float))
            self._count(f"{base}/{entity_name(name)}", len(t))
            k += 1
        return k

    def finish(self) -> None:
        """Flush what is held back between batches (the last piece of the flight path)."""
        if self._path_pts:
            self._log_path(*self._path_pts)
            self._path_pts = []


_LEVELS = {"phase": "INFO", "command": "DEBUG", "error": "ERROR", "warning": "WARN", "fault": "WARN"}


def lift_vectors(cols: dict[str, np.ndarray], aircraft=None) -> np.ndarray | None:
    """Lift in body axes (x forward, z down), N, from the logged loads: the aerodynamic force
    (fx, fz less the thrust along its line) resolved normal to the air velocity (alpha)."""
    if not all(k in cols for k in ("fx", "fz", "alpha")):
        return None
    a = np.asarray(cols["alpha"], float)
    T = np.asarray(cols.get("thrust", np.zeros(len(a))), float)
    eps = aircraft.propulsion.angle if aircraft is not None else 0.0
    ax = np.asarray(cols["fx"], float) - T * math.cos(eps)
    az = np.asarray(cols["fz"], float) + T * math.sin(eps)
    L = ax * np.sin(a) - az * np.cos(a)
    return np.column_stack([L * np.sin(a), np.zeros(len(a)), -L * np.cos(a)])


def log_pole_axes(rec: rr.RecordingStream) -> None:
    """The real and imaginary axes of the complex plane (shared by every run)."""
    rec.log("/poles/axes", rr.LineStrips2D([[(-12.0, 0.0), (1.0, 0.0)], [(0.0, -10.0), (0.0, 10.0)]],
                                           colors=[(160, 160, 160, 255)], radii=[0.01]), static=True)


def _pole_rows(modes) -> tuple[list, list, list]:
    """Positions, labels and colours of the eigenvalues of named modes (Mode objects, or
    (name, eigenvalues) pairs, or a dict name -> eigenvalues)."""
    if isinstance(modes, dict):
        modes = list(modes.items())
    pos, lab, col = [], [], []
    for m in modes:
        name, eig = (m.name, m.eigenvalues) if hasattr(m, "eigenvalues") else (m[0], m[1])
        for e in np.atleast_1d(np.asarray(eig, complex)):
            pos.append((float(e.real), float(e.imag)))
            lab.append(MODE_LABELS.get(name, str(name)))
            col.append((*MODE_COLORS.get(name, (120, 120, 120)), 255))
    return pos, lab, col


def log_poles(rec: rr.RecordingStream, path: str, times, modes_per_time, *, radius: float = 0.06,
              suffix: str = "") -> None:
    """Poles as labelled 2-D points (real, imaginary), one row per time."""
    P, L, C, lengths = [], [], [], []
    for modes in modes_per_time:
        pos, lab, col = _pole_rows(modes)
        P += pos
        L += [x + suffix for x in lab]
        C += col
        lengths.append(len(pos))
    if not P:
        return
    rec.send_columns(path, indexes=[time_column(np.asarray(times, float))],
                     columns=rr.Points2D.columns(positions=np.array(P), labels=L, colors=np.array(C, np.uint8),
                                                 radii=np.full(len(P), radius, np.float32)).partition(lengths))


def log_identified_poles(rec: rr.RecordingStream, t: float, modes, *, run: str = "run") -> None:
    """Hook for the poles identified from a log (the compare tool): drawn beside the predicted ones.

    ``rec`` is a ``rerun.RecordingStream`` (or a :class:`~perchlink.viz.rerun_sink.RerunSink`, whose
    stream is used); ``t`` the log time (s) they belong to; ``modes`` named modes: a list of
    :class:`~perchlink.dynamics.modes.Mode`, of ``(name, eigenvalues)`` pairs, or a dict
    ``name -> eigenvalues``. They go to ``/RUN/poles/identified`` as larger, hollow-looking points
    labelled "short period (identified)" etc.
    """
    logger = getattr(rec, "run_logger", None)
    if logger is not None:  # a RerunSink: its stream and run name
        rec, run = logger.rec, logger.run
    log_poles(rec, f"/{entity_name(run)}/poles/identified", [t], [modes], radius=0.12, suffix=" (identified)")

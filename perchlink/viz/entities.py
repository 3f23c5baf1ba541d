"""What perchlink puts in a rerun recording, and the column-wise logging shared by the MCAP
converter (:mod:`perchlink.viz.view`) and the live sink (:mod:`perchlink.viz.rerun_sink`).

Timeline ``sim_time`` (a duration: the log time of each message). Entity paths, all under the run
name ``RUN`` (so several runs share one recording and one view):

==========================================  =====================================================
``/RUN/world``                              earth frame, x forward, y right, z down (FRD)
``/RUN/world/path/NNNN``                    the flight path, one line strip per second of flight
``/RUN/world/pos``                          translation (x, 0, z) of the cg, and the display scale
``/RUN/world/pos/aircraft``                 pitch attitude theta (rotation about y)
``/RUN/world/pos/perch``                    the scenario's perch (a bar or a point on a post, its capture
                                            radius), placed where it is relative to the cg; ``/RUN/side/perch``
``/RUN/world/pos/ground``                   the scenario's ground: a patch with a 1 m grid (``.../surface``),
                                            placed each sample at the ground's altitude under the cg, its lines
                                            at fixed earth x; ``/RUN/side/ground`` (a line, or a label when far)
``/RUN/world/pos/aircraft/velocity``        velocity arrow (body axes, ``VELOCITY_SCALE`` m per m/s)
``/RUN/world/pos/aircraft/lift``            aerodynamic lift arrow, CL q S (``LIFT_SCALE`` m per N)
``/RUN/world/pos/aircraft/geometry``        geometry frame to body axes about the cg
``/RUN/world/pos/aircraft/geometry/PART``   meshes (``center_body``, ``outer_wing``, ``tail``,
                                            ``outer_wing_delta_a``, ``tail_delta_e``) and ``boom``
``/RUN/plot/alpha/measured`` ``.../trim``   scalars (deg); likewise ``V`` (m/s), ``q`` (deg/s),
                                            ``theta`` (deg), ``altitude`` (m), ``thrust`` (N); alpha is NaN (a gap)
                                            below ``V_AERO_MIN`` (1 m/s, at rest), with a note in ``notes``
``/RUN/plot/actuators/NAME/cmd|actual``     each actuator commanded and actual (deg; throttle 0..1)
``/RUN/plot/actuators/throttle/trim``       trim throttle
``/RUN/plot/modes/MODE/wn|zeta``            predicted natural frequency (rad/s) and damping
``/RUN/command/NAME``                       ``/sim/command`` messages (points)
``/RUN/events``                             ``/sim/event`` messages (text log)
``/RUN/notes``                              what the converter itself has to say (text log)
``/RUN/poles/predicted``                    predicted poles, (real, -imag): imaginary up on screen
``/RUN/poles/trail/MODE``                   the predicted poles' migration so far (line strips)
``/RUN/poles/identified/MODE``              identified poles, one entity per mode (compare tool)
``/RUN/plot/modes/MODE/wn_identified`` ...  identified wn, zeta (``..._identified``, ``..._sigma``)
``/RUN/readout``                            iota, theta_b, theta_t, alpha, theta, V, altitude (text)
``/RUN/side/...``                           altitude vs distance (path, marker, grid; altitude x the
                                            recording's exaggeration, :func:`side_exaggeration`, stored as -z)
``/poles/axes``, ``/poles/{wide,zoom}``     the complex plane: axes, grids, tick labels, units
``/RUN/topics/TOPIC/FIELD``                 numeric fields of every other JSON topic
==========================================  =====================================================

Colours: one hue per run (``RUN_COLORS``) in every view, quantities of a run in shades of it
(:func:`run_shade`). Angles are plotted in degrees, everything else in SI. The scalar entities of ``/sim/state`` carry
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
VELOCITY_SCALE = 0.03  # m of arrow per m/s (25 m/s: 0.75 m, about half the span)
LIFT_SCALE = 0.015  # m of arrow per N (the weight, ~25 N: 0.4 m)
MESH_HZ = 25.0  # most mesh updates per second of log time
MESH_TOL = 1e-4  # rad: configuration change that re-sends the meshes
READOUT_HZ = 10.0  # rows per second of log time of the readout, the side-view marker and the trail
PATH_SEGMENT_S = 1.0
#: Largest vertical exaggeration of the altitude-vs-distance view (a 20 m climb over 1.2 km must be readable);
#: a recording takes the largest of SIDE_FACTORS that keeps its flight's box no taller than 1 : SIDE_ASPECT
#: (:func:`side_exaggeration`: a 40 m perch that dives 13 m is drawn x1, not a x25 sliver).
SIDE_EXAGGERATION = 25.0
SIDE_FACTORS = (1.0, 2.0, 5.0, 10.0, 25.0)
SIDE_ASPECT = 2.0
#: The ground is drawn in the altitude-vs-distance view when it is at most this far below the flight's
#: lowest point (or the flight's own height range, if larger); further down it would squash the view, and
#: a label says where it is instead.
GROUND_NEAR_M = 5.0
#: The ground in the close-up: a patch of GROUND_HALF (x, y half extents, m) with lines every GROUND_STEP,
#: its lines fixed in the earth (the patch moves under the cg in whole steps).
GROUND_STEP = 1.0
GROUND_HALF = (25.0, 15.0)
GROUND_COLOR = (120, 95, 60, 255)
ACTUATORS = ("iota", "theta_b", "theta_t", "delta_e", "delta_a", "throttle")
#: Measured series that mean nothing below V_AERO_MIN (:mod:`perchlink.dynamics.envelope`): gaps in the plot
#: and a dash in the readout there, with a note in the events (at most REST_NOTES).
UNDEFINED_AT_REST = ("alpha",)
REST_NOTES = 10
ANGLES = ("alpha", "theta", "gamma", "iota", "theta_b", "theta_t", "delta_e", "delta_a")
#: (state key, plot name, to display units) of the measured time series.
SERIES = (("alpha", "alpha", math.degrees), ("V", "V", None), ("q", "q", math.degrees),
          ("theta", "theta", math.degrees), ("altitude", "altitude", None), ("thrust", "thrust", None))
#: One hue per run, in every view (plots, 3-D, poles); quantities of a run differ by shade (:func:`run_shade`).
RUN_COLORS = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207))
#: Shade (see :func:`run_shade`) of each actuator's line, and of each mode, within its run's hue.
ACTUATOR_SHADES = {"iota": 0, "theta_b": 1, "theta_t": 2, "delta_e": 0, "delta_a": 2, "throttle": 0}
MODE_SHADES = {"short_period": 0, "phugoid": 1, "real": 2, "oscillatory": 2}
MODE_LABELS = {"short_period": "short period", "phugoid": "phugoid", "real": "real", "oscillatory": "oscillatory"}
#: Pole markers in UI points (a negative radius is in points on screen, whatever the zoom).
POLE_RADIUS_PREDICTED = -4.0
POLE_RADIUS_IDENTIFIED = -7.0
#: Fixed bounds of the two complex-plane views (real, imaginary; 1/s and rad/s) and their grid steps.
POLES_BOUNDS = ((-16.0, 2.0), (-2.0, 18.0))
POLES_GRID = 2.0
PHUGOID_BOUNDS = ((-1.8, 0.6), (-0.1, 1.2))
PHUGOID_GRID = 0.1


def run_color(index: int, alpha: int = 255) -> tuple[int, int, int, int]:
    return (*RUN_COLORS[index % len(RUN_COLORS)], alpha)


def run_shade(index: int, shade: int = 0, alpha: int = 255) -> tuple[int, int, int, int]:
    """The run's hue in one of four shades: 0 the hue itself, 1 darker, 2 lighter, 3 lightest."""
    c = np.array(RUN_COLORS[index % len(RUN_COLORS)], float)
    c = {0: c, 1: 0.6 * c, 2: c + 0.45 * (255 - c), 3: c + 0.7 * (255 - c)}[shade]
    return (*(int(round(v)) for v in c), alpha)


#: The control surfaces' colour in every run (the surfaces themselves take the run's hue).
CONTROL_COLOR = (240, 200, 40, 255)


def part_color(part, index: int) -> tuple[int, int, int, int]:
    """A mesh part's colour in run ``index``: the centre body lightest, the outer wings the run's hue,
    the tail darker, the control surfaces yellow in every run."""
    from .geometry3d import COLORS

    if part.color == COLORS["control"]:
        return CONTROL_COLOR
    shade = {COLORS["outer_wing"]: 0, COLORS["tail"]: 1}.get(tuple(part.color), 3)
    return run_shade(index, shade)


def nice_step(span: float, lines: int = 5) -> float:
    """A round grid step (1, 2 or 5 times a power of ten) giving about ``lines`` lines over ``span``."""
    if not (span > 0 and math.isfinite(span)):
        return 1.0
    raw = span / lines
    p = 10.0 ** math.floor(math.log10(raw))
    return next(m * p for m in (1.0, 2.0, 5.0, 10.0) if m * p >= raw)


def side_box(x: np.ndarray, h: np.ndarray, ground: float | None = None) -> tuple[np.ndarray, np.ndarray, bool]:
    """(lo, hi, ground shown) of the altitude-vs-distance view: the flight's range of distance ``x`` and
    altitude ``h`` (m), extended down to the ground when it is near (:data:`GROUND_NEAR_M`)."""
    ok = np.isfinite(x) & np.isfinite(h)
    lo = np.array([x[ok].min(), h[ok].min()])
    hi = np.array([x[ok].max(), h[ok].max()])
    near = ground is not None and ground >= lo[1] - max(GROUND_NEAR_M, hi[1] - lo[1])
    if near:
        lo[1], hi[1] = min(lo[1], ground), max(hi[1], ground)
    return lo, hi, near


def side_exaggeration(boxes) -> float:
    """The vertical exaggeration for runs whose side-view boxes are ``boxes`` ((lo, hi) pairs, see
    :func:`side_box`): the largest of SIDE_FACTORS with the union box's height x factor at most its
    width / SIDE_ASPECT (at least 1)."""
    boxes = list(boxes)
    if not boxes:
        return SIDE_EXAGGERATION
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    dx, dh = hi - lo
    if not dh > 0:
        return SIDE_EXAGGERATION
    fit = [f for f in SIDE_FACTORS if f * dh * SIDE_ASPECT <= dx]
    return max(fit) if fit else SIDE_FACTORS[0]


def entity_name(name: str) -> str:
    """A run name usable as one entity-path part (letters, digits, '_', '-', '.')."""
    out = "".join(c if (c.isalnum() or c in "_-.") else "_" for c in str(name)).strip("_")
    return out or "run"


def _tenths(v: float) -> float:
    """``v`` rounded to 0.1, without a negative zero (a readout of -0.0 looks like a reading)."""
    return round(float(v), 1) + 0.0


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
    perch: object = None  # perchlink.dynamics.contact.Perch of the run's scenario (None: no perch drawn)
    ground: float | None = None  # the scenario's ground altitude, m (the frame of altitude: -z); None: no ground
    environment: object = None  # perchlink.dynamics.environment.Environment (air density for the lift arrow)
    side_exaggeration: float = SIDE_EXAGGERATION  # vertical exaggeration of the altitude-vs-distance view
    side_extent: tuple | None = None  # (lo, hi) the side view's grid covers from the start (all runs': one grid)
    _mesh_last: np.ndarray | None = None
    _mesh_t: float = -math.inf
    _mesh_parts: tuple[str, ...] = ()
    _path_pts: list = field(default_factory=list)  # [t, positions] not yet in a segment
    _path_k: int = 0
    _pred_t: float | None = None
    _pred_status: str = "ok"
    _readout_t: float | None = None
    _side_range: tuple | None = None
    _trail: dict = field(default_factory=dict)  # mode -> [list of upper poles so far]
    _at_rest: bool = False  # the last sample's airspeed was below V_AERO_MIN (alpha not shown)
    _pred_rest: bool = False  # likewise at the last prediction (no trim, no poles)
    _rest_notes: int = 0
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
        col, lab = run_color(self.index), self.label
        pale = run_shade(self.index, 2, 150)
        for key, _, _ in SERIES:  # legends: the run's name (the view's title names the quantity)
            rec.log(self.p(f"plot/{key}/measured"), rr.SeriesLines(colors=[col], names=[lab], widths=[1.5]),
                    static=True)
        for key in ("alpha", "V", "theta", "thrust"):
            # the same name as the measured line: one legend entry per run (the wide pale line is the trim)
            rec.log(self.p(f"plot/{key}/trim"), rr.SeriesLines(colors=[pale], names=[lab], widths=[4.0]), static=True)
        rec.log(self.p("plot/actuators/throttle/trim"),
                rr.SeriesLines(colors=[run_shade(self.index, 3, 200)], names=[f"{lab} throttle"], widths=[4.0]),
                static=True)
        for n in ACTUATORS:
            c = run_shade(self.index, ACTUATOR_SHADES[n])
            rec.log(self.p(f"plot/actuators/{n}/actual"), rr.SeriesLines(colors=[c], names=[f"{lab} {n}"],
                                                                         widths=[1.5]), static=True)
            rec.log(self.p(f"plot/actuators/{n}/cmd"),
                    rr.SeriesLines(colors=[(*c[:3], 90)], names=[f"{lab} {n}"], widths=[4.0]), static=True)
            rec.log(self.p(f"command/{n}"), rr.SeriesPoints(colors=[c], names=[f"{lab} {n}"],
                                                            marker_sizes=[3.0]), static=True)
        for mname in ("short_period", "phugoid"):
            c = run_shade(self.index, MODE_SHADES[mname])
            for q in ("wn", "zeta"):
                rec.log(self.p(f"plot/modes/{mname}/{q}"),
                        rr.SeriesLines(colors=[c], names=[f"{lab} {MODE_LABELS[mname]}"], widths=[1.5]), static=True)
        rec.log(self.p("readout"), rr.TextDocument.from_fields(media_type="text/markdown"), static=True)
        if self.aircraft is not None:
            parts = aircraft_parts(self.aircraft, self.aircraft.default_config())
            self._mesh_parts = tuple(n for n, p in parts.items() if p.moving)
            base = self.p("world/pos/aircraft/geometry")
            for name, part in parts.items():
                color = part_color(part, self.index)
                if part.moving:
                    rec.log(f"{base}/{name}", rr.Mesh3D.from_fields(triangle_indices=part.triangles,
                                                                    albedo_factor=color), static=True)
                else:
                    rec.log(f"{base}/{name}", rr.Mesh3D(vertex_positions=part.vertices,
                                                        triangle_indices=part.triangles,
                                                        albedo_factor=color), static=True)
            rec.log(f"{base}/boom", rr.LineStrips3D.from_fields(colors=[run_shade(self.index, 1)], radii=[0.015]),
                    static=True)
        rec.log(self.p("world/pos/aircraft/velocity"), rr.Arrows3D.from_fields(colors=[(40, 190, 70, 255)],
                                                                              labels=["V"]), static=True)
        rec.log(self.p("world/pos/aircraft/lift"), rr.Arrows3D.from_fields(colors=[(235, 235, 235, 255)],
                                                                          labels=["L"]), static=True)
        rec.log(self.p("side/aircraft"), rr.Points2D.from_fields(colors=[col], radii=[-5.0], show_labels=True),
                static=True)
        if self.perch is not None:
            self._perch_static()
        if self.ground is not None:
            self._ground_static()
        log_pole_axes(rec)

    def _ground_static(self) -> None:
        """The ground in the close-up: a patch with a grid of GROUND_STEP lines, in its own frame at the
        ground (placed each sample by :meth:`log_state`: under the cg, in whole grid steps)."""
        gx, gy = GROUND_HALF
        xs = np.arange(-gx, gx + 1e-9, GROUND_STEP)
        ys = np.arange(-gy, gy + 1e-9, GROUND_STEP)
        lines = [[(v, -gy, 0.0), (v, gy, 0.0)] for v in xs] + [[(-gx, v, 0.0), (gx, v, 0.0)] for v in ys]
        path = self.p("world/pos/ground")
        self.rec.log(path, rr.LineStrips3D(lines, colors=[(*(min(255, c + 60) for c in GROUND_COLOR[:3]), 255)],
                                           radii=[0.006]), static=True)
        quad = np.array([(-gx, -gy, 0.003), (gx, -gy, 0.003), (gx, gy, 0.003), (-gx, gy, 0.003)])  # just below
        self.rec.log(f"{path}/surface", rr.Mesh3D(vertex_positions=quad, triangle_indices=[(0, 1, 2), (0, 2, 3)],
                                                  vertex_normals=np.tile((0.0, 0.0, -1.0), (4, 1)),
                                                  albedo_factor=GROUND_COLOR), static=True)

    def ground_offsets(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Translation of the close-up's ground patch from the cg at earth (x, z): down to the ground, and
        along x to the grid line nearest the cg, so every line stays at a fixed earth x (a multiple of
        GROUND_STEP)."""
        x, z = np.asarray(x, float), np.asarray(z, float)
        snap = np.round(x / GROUND_STEP) * GROUND_STEP
        return np.column_stack([snap - x, np.zeros(len(x)), -self.ground - z])

    def _perch_static(self) -> None:
        """The scenario's perch: in the altitude-vs-distance view where it stands, and in the 3-D view a post
        (point perch) or a bar at true size, placed each sample (:meth:`log_state`) so it stays put in the earth
        frame while the camera follows the cg."""
        pc, rec = self.perch, self.rec
        col = (240, 200, 40, 255)
        k = -self.side_exaggeration
        if pc.kind == "bar":
            ends = [(pc.x, k * pc.altitude), (pc.x + pc.length, k * pc.altitude)]
            rec.log(self.p("side/perch"), rr.LineStrips2D([ends], colors=[col], radii=[-3.0], labels=["perch"],
                                                          show_labels=True), static=True)
            bar = [[(0.0, y, 0.0), (pc.length, y, 0.0)] for y in (-0.02, 0.02)]
        else:
            rec.log(self.p("side/perch"), rr.Points2D([(pc.x, k * pc.altitude)], colors=[col], radii=[-6.0],
                                                      labels=["perch"], show_labels=True), static=True)
            bar = [[(0.0, -0.15, 0.0), (0.0, 0.15, 0.0)]]  # a short rod across, at the perch point
        # a post from the perch down 1 m, so that it reads as a perch, and its capture radius
        post = [[(0.0, 0.0, 0.0), (0.0, 0.0, 1.0)]]
        rec.log(self.p("world/pos/perch"), rr.LineStrips3D(bar + post, colors=[col], radii=[0.012],
                                                           labels=["perch"] + [""] * len(bar)), static=True)
        rec.log(self.p("world/pos/perch/capture"), rr.Points3D([(0.0, 0.0, 0.0)], radii=[pc.capture_radius],
                                                               colors=[(240, 200, 40, 60)]), static=True)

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
            if self.perch is not None:
                # under world/pos (the close-up's frame, the aircraft at true size): the perch where it is
                # relative to the cg, in metres, so it stands still on the earth as the camera follows
                rel = np.column_stack([self.perch.x - x, np.zeros(n), -self.perch.altitude - z])
                rec.send_columns(self.p("world/pos/perch"), indexes=idx,
                                 columns=rr.Transform3D.columns(translation=rel))
                self._count(self.p("world/pos/perch"), n)
            if self.ground is not None:
                rec.send_columns(self.p("world/pos/ground"), indexes=idx,
                                 columns=rr.Transform3D.columns(translation=self.ground_offsets(x, z)))
                self._count(self.p("world/pos/ground"), n)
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
        lift = lift_vectors(cols, self.aircraft, self.environment)
        if lift is not None:
            rec.send_columns(self.p("world/pos/aircraft/lift"), indexes=idx,
                             columns=rr.Arrows3D.columns(vectors=lift * LIFT_SCALE, origins=np.zeros((n, 3))))
            self._count(self.p("world/pos/aircraft/lift"), n)
        rest = self._rest_spans(t, cols)
        for key, _, conv in SERIES:
            if key in cols:
                v = np.asarray(cols[key], float)
                if key in UNDEFINED_AT_REST and rest is not None:
                    v = np.where(rest, np.nan, v)  # a gap: the reason is in the events (see _rest_spans)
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
        self._readout(t, cols)
        if self.predictor is not None:
            self._predictions(cols)

    def _rest_spans(self, t: np.ndarray, cols: dict[str, np.ndarray]) -> np.ndarray | None:
        """Rows whose airspeed is below V_AERO_MIN (at rest on the ground or the perch, or nearly), where
        the angle of attack is undefined (atan2 of a creep; the simulate summary and the aero-table watch
        skip them too). A note in the events marks each start and end of such a span (at most
        REST_NOTES, then one saying so)."""
        from ..dynamics.envelope import V_AERO_MIN

        if "V" not in cols:
            return None
        rest = ~(np.asarray(cols["V"], float) >= V_AERO_MIN)
        prev = np.r_[self._at_rest, rest[:-1]]
        for i in np.flatnonzero(rest != prev):
            if self._rest_notes == REST_NOTES:
                self.log_note(t[i], f"airspeed crosses {V_AERO_MIN:g} m/s again; not noted further")
            if self._rest_notes < REST_NOTES:
                self.log_note(t[i], f"airspeed below {V_AERO_MIN:g} m/s: alpha undefined, not plotted (a gap), "
                              "nor the level-flight trim and poles" if rest[i] else
                              f"airspeed above {V_AERO_MIN:g} m/s: alpha (and the trim) plotted again")
            self._rest_notes += 1
        if len(rest):
            self._at_rest = bool(rest[-1])
        return rest

    def _readout(self, t: np.ndarray, cols: dict[str, np.ndarray]) -> None:
        """The numbers beside the 3-D view (iota, theta_b, theta_t, alpha, theta, V, altitude) and the
        aircraft's marker in the altitude-vs-distance view, READOUT_HZ rows per second of log time
        (and the batch's last row, so the end of the flight is shown)."""
        from .predict import sample_indices

        sel = sample_indices(t, READOUT_HZ, self._readout_t)
        if len(t) and (not len(sel) or sel[-1] != len(t) - 1):
            sel = np.r_[sel, len(t) - 1].astype(int)
        if not len(sel):
            return
        self._readout_t = float(t[sel[-1]])
        rows = [("iota", "iota", True), ("theta_b", "theta_b", True), ("theta_t", "theta_t", True),
                ("alpha", "alpha", True), ("theta", "theta", True), ("V", "V m/s", False), ("altitude", "h m", False)]
        have = [r for r in rows if r[0] in cols]
        if have:
            from ..dynamics.envelope import V_AERO_MIN

            vals = {k: np.asarray(cols[k], float)[sel] for k, _, _ in have}
            rest = ~(vals["V"] >= V_AERO_MIN) if "V" in vals else np.zeros(len(sel), bool)
            texts = []
            for j, i in enumerate(sel):
                lines = [f"{key:<7}{'—':>6}" if k in UNDEFINED_AT_REST and rest[j] else
                         f"{key:<7}{_tenths(math.degrees(vals[k][j]) if deg else vals[k][j]):6.1f}{'°' if deg else ''}"
                         for k, key, deg in have]
                why = f"\n\n— undefined: airspeed under {V_AERO_MIN:g} m/s" if rest[j] else ""
                texts.append(f"**{self.label}** {t[i]:.1f} s\n\n```\n" + "\n".join(lines) + "\n```" + why)
            self.rec.send_columns(self.p("readout"), indexes=[time_column(t[sel])],
                                  columns=rr.TextDocument.columns(text=texts))
            self._count(self.p("readout"), len(sel))
        if "x" in cols and "z" in cols:
            x, z = np.asarray(cols["x"], float), np.asarray(cols["z"], float)
            pos = np.column_stack([x[sel], z[sel] * self.side_exaggeration])
            labels = [f"{self.label} {-zz:.1f} m" for zz in z[sel]]
            self.rec.send_columns(self.p("side/aircraft"), indexes=[time_column(t[sel])],
                                  columns=rr.Points2D.columns(positions=pos, labels=labels))
            self._count(self.p("side/aircraft"), len(sel))
            self._side_grid(x, -z)

    def _side_grid(self, x: np.ndarray, h: np.ndarray) -> None:
        """Grid lines and their labels (distance, altitude in m) under the altitude-vs-distance view, and
        the ground (a line where it is near, else a label saying how far below it is: :func:`side_box`),
        re-sent (static) when the flight leaves the range drawn so far."""
        ok = np.isfinite(x) & np.isfinite(h)
        if not ok.any():
            return
        lo, hi, _ = side_box(x[ok], h[ok])
        prev = self._side_range if self._side_range is not None else self.side_extent
        if prev is not None:
            lo, hi = np.minimum(lo, prev[0]), np.maximum(hi, prev[1])
            if self._side_range is not None and np.array_equal(lo, prev[0]) and np.array_equal(hi, prev[1]):
                return
        self._side_range = (lo, hi)
        lo, hi, ground_near = side_box(np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]]), self.ground)
        # as many distance and altitude lines as the box's drawn width and height leave room for their labels
        e, dx, dh = self.side_exaggeration, hi[0] - lo[0], hi[1] - lo[1]
        aspect = dx / (e * dh) if dh > 0 else 10.0
        sx = nice_step(dx, int(np.clip(round(2.5 * aspect), 2, 6)))
        sh = nice_step(dh, int(np.clip(round(5 * SIDE_ASPECT / max(aspect, SIDE_ASPECT)), 2, 5)))  # a wide box is low
        xs = np.arange(math.floor(lo[0] / sx), math.ceil(hi[0] / sx) + 1) * sx
        hs = np.arange(math.floor(lo[1] / sh), math.ceil(hi[1] / sh) + 1) * sh
        k = -e
        strips = [[(xs[0], k * v), (xs[-1], k * v)] for v in hs] + [[(v, k * hs[0]), (v, k * hs[-1])] for v in xs]
        self.rec.log(self.p("side/grid"), rr.LineStrips2D(strips, colors=[(90, 90, 90, 255)], radii=[-0.5]),
                     static=True)
        # labels are drawn centred below their point: the altitudes left of the grid, the distances under it
        w, hgt = xs[-1] - xs[0], -k * (hs[-1] - hs[0])
        pts = [(xs[0] - 0.1 * w, k * v - 0.08 * hgt) for v in hs] + [(v, k * hs[0] + 0.02 * hgt) for v in xs]
        labels = [f"{v:g} m" for v in hs] + [f"{v:g} m" for v in xs]
        self.rec.log(self.p("side/ticks"), rr.Points2D(pts, labels=labels, radii=[-1.0], colors=[(150, 150, 150, 255)],
                                                       show_labels=True), static=True)
        if self.ground is None:
            return
        if ground_near:
            g = [[(xs[0], k * self.ground), (xs[-1], k * self.ground)]]
            self.rec.log(self.p("side/ground"), rr.LineStrips2D(g, colors=[GROUND_COLOR], radii=[-2.5]), static=True)
        else:  # a line hundreds of metres below would squash the flight: say where it is
            below = float(lo[1] - self.ground)
            xm, y = 0.5 * (xs[0] + xs[-1]), k * hs[0] + 0.3 * hgt
            self.rec.log(self.p("side/ground"), rr.Points2D(  # and a clear point under it: the view fits points,
                [(xm, y), (xm, y + 0.15 * hgt)], radii=[-1.0], colors=[GROUND_COLOR, (0, 0, 0, 0)],  # not labels
                labels=[f"ground {below:.0f} m below (altitude {self.ground:g} m), off scale", ""], show_labels=True),
                static=True)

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
        self.rec.log(self.p(f"side/path/{self._path_k:04d}"),
                     rr.LineStrips2D([pos[:, [0, 2]] * (1.0, self.side_exaggeration)], colors=[run_color(self.index)],
                                     radii=[-1.5]))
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
        t = np.array([pr.t for pr in preds])
        good = np.array([pr.ok for pr in preds])
        # at rest (below V_AERO_MIN, see _rest_spans) a level-flight trim is not where the aircraft goes: gaps
        # in the trim lines, no poles (cleared), as for alpha. Where there is no trim (outside the table, not
        # trimmable: the note above says why) a gap too, not a line drawn across from the last trim to the next.
        from ..dynamics.envelope import V_AERO_MIN

        rest = (np.interp(t, cols["t"], cols["V"]) < V_AERO_MIN) if "V" in cols else np.zeros(len(t), bool)
        gap = rest | ~good
        for key, conv in (("alpha", True), ("V", False), ("theta", True), ("thrust", False)):
            v = np.where(gap, np.nan, [getattr(pr, key) for pr in preds])
            _scalars(self.rec, self.p(f"plot/{key}/trim"), t, _deg(v) if conv else v)
            self._count(self.p(f"plot/{key}/trim"), len(t))
        thr = np.where(gap, np.nan, [pr.throttle for pr in preds])
        _scalars(self.rec, self.p("plot/actuators/throttle/trim"), t, thr)
        self._count(self.p("plot/actuators/throttle/trim"), len(t))
        for i in np.flatnonzero(rest & ~np.r_[self._pred_rest, rest[:-1]]):
            self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(t[i] * 1e9)), "ns"))
            self.rec.log(self.p("poles/predicted"), rr.Clear(recursive=True))
        self._pred_rest = bool(rest[-1])
        with_modes = [pr for pr, g in zip(preds, gap) if not g and pr.modes]
        if with_modes:
            log_poles(self.rec, self.p("poles/predicted"), [pr.t for pr in with_modes],
                      [pr.modes for pr in with_modes], run=self.label, index=self.index)
            self._count(self.p("poles/predicted"), len(with_modes))
            self._trails(with_modes)
        for mname in ("short_period", "phugoid"):
            # a row at every prediction sample, NaN where the mode is not predicted (no trim, at rest, or
            # no such pair of poles), so the line breaks there instead of joining the spans either side
            found = [None if g else next((m for m in pr.modes if m.name == mname), None)
                     for pr, g in zip(preds, gap)]
            if all(m is None for m in found) and not self.rows.get(self.p(f"plot/modes/{mname}/wn")):
                continue  # (no series for a mode never predicted)
            for q in ("wn", "zeta"):
                v = np.array([math.nan if m is None else getattr(m, q) for m in found])
                _scalars(self.rec, self.p(f"plot/modes/{mname}/{q}"), t, v)
                self._count(self.p(f"plot/modes/{mname}/{q}"), len(t))

    def _trails(self, preds) -> None:
        """The migration of each predicted mode: a line through every pole so far (upper and lower
        half plane), a row each time it moved, so the trail grows with the time cursor."""
        for pr in preds:
            for m in pr.modes:
                if m.name not in ("short_period", "phugoid"):
                    continue
                e = max(np.atleast_1d(np.asarray(m.eigenvalues, complex)), key=lambda v: v.imag)
                pts = self._trail.setdefault(m.name, [])
                p = (float(e.real), -abs(float(e.imag)))
                if pts and math.hypot(p[0] - pts[-1][0], p[1] - pts[-1][1]) < 1e-3 * max(1.0, abs(e)):
                    continue
                pts.append(p)
                if len(pts) < 2:
                    continue
                upper = np.array(pts)
                lower = upper * (1.0, -1.0)
                path = self.p(f"poles/trail/{m.name}")
                self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(pr.t * 1e9)), "ns"))
                self.rec.log(path, rr.LineStrips2D([upper, lower], radii=[-1.0],
                                                   colors=[run_shade(self.index, MODE_SHADES[m.name], 160)]))
                self._count(path, 1)

    # ------------------------------------------------------------ other topics

    def log_events(self, t: np.ndarray, kinds, texts) -> None:
        self.log_static()
        if not len(t):
            return
        levels = [_LEVELS.get(str(k), "INFO") for k in kinds]
        lines = [f"{self.label} [{k}] {x}" for k, x in zip(kinds, texts)]  # the run: the view hides the path
        self.rec.send_columns(self.p("events"), indexes=[time_column(t)],
                              columns=rr.TextLog.columns(text=lines, level=levels))
        self._count(self.p("events"), len(t))

    def log_note(self, t: float, text: str, level: str = "INFO") -> None:
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(t * 1e9)), "ns"))
        self.rec.log(self.p("notes"), rr.TextLog(f"{self.label}: {text}", level=level))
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


def lift_vectors(cols: dict[str, np.ndarray], aircraft=None, environment=None) -> np.ndarray | None:
    """Lift in body axes (x forward, z down), N, normal to the air velocity (alpha). With the aircraft
    and the logged CL and V: CL q S (the density of ``environment``, else of the default one), the
    aerodynamic lift alone: on the gear or the perch the logged forces ``fx, fz`` also hold the contact's,
    which is not lift. Else from ``fx, fz`` less the thrust along its line (flight without contact)."""
    if "alpha" not in cols:
        return None
    a = np.asarray(cols["alpha"], float)
    if aircraft is not None and "CL" in cols and "V" in cols:
        from ..dynamics.environment import Environment

        env = environment if environment is not None else Environment()
        z = np.asarray(cols.get("z", np.zeros(len(a))), float)
        rho = (np.full(len(a), env.density(0.0)) if env.constant_density
               else np.array([env.density(float(v)) for v in z]))
        V = np.asarray(cols["V"], float)
        L = np.asarray(cols["CL"], float) * 0.5 * rho * V * V * aircraft.reference.area
    elif all(k in cols for k in ("fx", "fz")):
        T = np.asarray(cols.get("thrust", np.zeros(len(a))), float)
        eps = aircraft.propulsion.angle if aircraft is not None else 0.0
        ax = np.asarray(cols["fx"], float) - T * math.cos(eps)
        az = np.asarray(cols["fz"], float) + T * math.sin(eps)
        L = ax * np.sin(a) - az * np.cos(a)
    else:
        return None
    return np.column_stack([L * np.sin(a), np.zeros(len(a)), -L * np.cos(a)])


def _grid_2d(rec: rr.RecordingStream, path: str, bounds, step: float, label_every: int) -> None:
    """Grid lines every ``step`` over ``bounds`` ((x0, x1), (y0, y1) in the complex plane), labelled
    along the left and bottom edges; the view draws imaginary up (positions are (real, -imag))."""
    (x0, x1), (y0, y1) = bounds
    xs = np.arange(math.ceil(x0 / step - 1e-9), math.floor(x1 / step + 1e-9) + 1) * step
    ys = np.arange(math.ceil(y0 / step - 1e-9), math.floor(y1 / step + 1e-9) + 1) * step
    strips = [[(v, -y0), (v, -y1)] for v in xs] + [[(x0, -v), (x1, -v)] for v in ys]
    rec.log(f"{path}/grid", rr.LineStrips2D(strips, colors=[(70, 70, 70, 255)], radii=[-0.5]), static=True)
    k = np.round(xs / step).astype(int)
    tx = [v for v, j in zip(xs, k) if j % label_every == 0]
    k = np.round(ys / step).astype(int)
    ty = [v for v, j in zip(ys, k) if j % label_every == 0 and abs(v) > 1e-12]
    ix, iy = x0 + 0.03 * (x1 - x0), y0 + 0.13 * (y1 - y0)  # labels inside the bounds (drawn under their point)
    pts = [(v, -iy) for v in tx] + [(ix, -v) for v in ty]
    pts += [(x1 - 0.08 * (x1 - x0), 0.0), (0.0, -(y1 - 0.03 * (y1 - y0)))]
    labels = [f"{v:g}" for v in tx] + [f"{v:g}j" for v in ty] + ["Re [1/s]", "Im [rad/s]"]
    rec.log(f"{path}/ticks", rr.Points2D(pts, labels=labels, radii=[-1.0], colors=[(170, 170, 170, 255)],
                                         show_labels=True), static=True)


def log_pole_axes(rec: rr.RecordingStream) -> None:
    """The complex plane shared by every run: axes, and a grid with ticks and units for each of the
    two pole views (``/poles/wide`` at POLES_BOUNDS, ``/poles/zoom`` at PHUGOID_BOUNDS)."""
    (x0, x1), (y0, y1) = POLES_BOUNDS
    rec.log("/poles/axes", rr.LineStrips2D([[(x0, 0.0), (x1, 0.0)], [(0.0, -y0), (0.0, -y1)]],
                                           colors=[(170, 170, 170, 255)], radii=[-1.0]), static=True)
    _grid_2d(rec, "/poles/wide", POLES_BOUNDS, POLES_GRID, 2)
    _grid_2d(rec, "/poles/zoom", PHUGOID_BOUNDS, PHUGOID_GRID, 4)  # 0.4 apart: 0.2 printed over each other


def _mode_items(modes) -> list[tuple[str, np.ndarray, dict]]:
    """(name, eigenvalues, extras) of named modes given as Mode objects (``name``, ``eigenvalues``),
    identification results (``mode``, ``eigenvalues``, and ``wn``, ``zeta``, ``wn_sigma``,
    ``zeta_sigma``, ``t0``), ``(name, eigenvalues[, extras])`` tuples or a dict name -> eigenvalues."""
    if isinstance(modes, dict):
        modes = list(modes.items())
    out = []
    for m in modes:
        if hasattr(m, "eigenvalues"):
            name = getattr(m, "name", None) or getattr(m, "mode", "mode")
            extra = {k: getattr(m, k) for k in ("wn", "zeta", "wn_sigma", "zeta_sigma", "t0") if hasattr(m, k)}
            eig = m.eigenvalues
        else:
            name, eig = m[0], m[1]
            extra = dict(m[2]) if len(m) > 2 else {}
        if eig is None:
            continue
        out.append((str(name), np.atleast_1d(np.asarray(eig, complex)), extra))
    return out


def _pole_rows(modes, *, run: str = "", index: int = 0, suffix: str = "",
               shade: int | None = None) -> tuple[list, list, list]:
    """Positions (real, -imag: imaginary up on screen), labels and colours of the eigenvalues of named
    modes (see :func:`_mode_items`). One label per conjugate pair, on the upper pole: "RUN MODE"."""
    pos, lab, col = [], [], []
    for name, eig, _ in _mode_items(modes):
        labelled = False
        c = run_shade(index, MODE_SHADES.get(name, 2) if shade is None else shade)
        for e in sorted(eig, key=lambda e: -e.imag):
            pos.append((float(e.real), -float(e.imag)))
            text = ""
            if not labelled and e.imag >= -1e-12:
                text = " ".join(x for x in (run, MODE_LABELS.get(name, name)) if x) + suffix
                labelled = True
            lab.append(text)
            col.append(c)
    return pos, lab, col


def log_poles(rec: rr.RecordingStream, path: str, times, modes_per_time, *, radius: float = POLE_RADIUS_PREDICTED,
              suffix: str = "", run: str = "", index: int = 0, shade: int | None = None) -> None:
    """Poles as labelled 2-D points (real, -imaginary), one row per time; ``radius`` < 0 is in UI points."""
    P, L, C, lengths = [], [], [], []
    for modes in modes_per_time:
        pos, lab, col = _pole_rows(modes, run=run, index=index, suffix=suffix, shade=shade)
        P += pos
        L += lab
        C += col
        lengths.append(len(pos))
    if not P:
        return
    rec.send_columns(path, indexes=[time_column(np.asarray(times, float))],
                     columns=rr.Points2D.columns(positions=np.array(P), labels=L, colors=np.array(C, np.uint8),
                                                 radii=np.full(len(P), radius, np.float32)).partition(lengths))


def identified_pole_path(run: str, mode: str) -> str:
    """Entity of one identified mode's poles: each mode has its own, so all stay shown together."""
    return f"/{entity_name(run)}/poles/identified/{entity_name(mode)}"


def log_identified_poles(rec: rr.RecordingStream, t: float, modes, *, run: str = "run", index: int = 0) -> list[str]:
    """Hook for the poles identified from a log (the compare tool): drawn beside the predicted ones.

    ``rec`` is a ``rerun.RecordingStream`` (or a :class:`~perchlink.viz.rerun_sink.RerunSink`, whose
    stream and run are used); ``t`` the log time (s) they belong to (the end of the identified
    segment); ``modes`` named modes: :class:`~perchlink.analysis.identify.Identified` results,
    :class:`~perchlink.dynamics.modes.Mode` objects, ``(name, eigenvalues[, extras])`` tuples or a
    dict ``name -> eigenvalues``. Each mode goes to its own entity ``/RUN/poles/identified/MODE``
    (larger points, labelled "RUN MODE (identified)"), so the short period and the phugoid are shown
    together, and its wn and zeta to ``/RUN/plot/modes/MODE/{wn,zeta}_identified`` (a bar over the
    segment, from ``t0`` when known) with their 1-sigma (``wn_sigma``, ``zeta_sigma``, when known) as
    an error bar ``.../{wn,zeta}_sigma``. Returns the entity paths written.
    """
    logger = getattr(rec, "run_logger", None)
    if logger is not None:  # a RerunSink: its stream, run name and colour
        rec, run, index = logger.rec, logger.run, logger.index
    run = entity_name(run)
    paths = []
    for name, eig, extra in _mode_items(modes):
        path = identified_pole_path(run, name)
        log_poles(rec, path, [t], [[(name, eig)]], radius=POLE_RADIUS_IDENTIFIED, suffix=" (identified)",
                  run=run, index=index, shade=3)
        paths.append(path)
        up = max(eig, key=lambda e: e.imag)
        wn = float(extra.get("wn", abs(up)))
        zeta = float(extra.get("zeta", -up.real / abs(up) if abs(up) > 0 else math.nan))
        t0 = float(extra.get("t0", t))
        c = run_shade(index, 3)
        for q, v in (("wn", wn), ("zeta", zeta)):
            if not math.isfinite(v):
                continue
            base = f"/{run}/plot/modes/{entity_name(name)}/{q}"
            rec.log(f"{base}_identified", rr.SeriesLines(colors=[c], widths=[5.0],
                                                         names=[f"{run} {MODE_LABELS.get(name, name)} identified"]),
                    static=True)
            _scalars(rec, f"{base}_identified", np.array([t0, t, t]), np.array([v, v, np.nan]))
            paths.append(f"{base}_identified")
            s = float(extra.get(f"{q}_sigma", math.nan))
            if math.isfinite(s) and s > 0:
                rec.log(f"{base}_sigma", rr.SeriesLines(colors=[c], widths=[2.0],
                                                        names=[f"{run} {MODE_LABELS.get(name, name)} ±1 sigma"]),
                        static=True)
                _scalars(rec, f"{base}_sigma", np.array([t, t, t]), np.array([v - s, v + s, np.nan]))
                paths.append(f"{base}_sigma")
    return paths

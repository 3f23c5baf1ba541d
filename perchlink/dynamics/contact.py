"""Contact with the ground and with a perch: landing gear, the perch point's grasp, and their events.

Pure physics and bookkeeping, no I/O: the simulation layer builds a :class:`Contact` for a scenario
and sets it as ``FlightModel.contact``; the model's one right-hand side then adds :meth:`Contact.loads`
to the aerodynamic and propulsive loads (so batch ``simulate``, the SITL's FlightCore and everything
else that integrates the model share it). :class:`ContactMonitor` watches the state between steps and
reports touchdown, lift-off, perch capture, a missed perch, a crash and coming to rest.

Aircraft file (schema in ``sim/aircraft/README.md``), geometry frame (x aft, z up, m):

* ``[[contact]]``: a point that can touch the ground. ``kind = "gear"`` (wheels, skids, a tail skid:
  a spring-damper with friction) or ``"structure"`` (a part that must not touch: touching is a
  crash; no force). ``frame``: ``body``, ``boom`` (from the boom hinge along the boom, turning with
  ``theta_b``) or ``tail`` (from the tail pivot, turning with the tail's attitude).
* ``[perch]``: the aircraft's perch point (a claw or hook) and its grasp: stiffness and damping of
  the hold, a grip torque (stiffness and damping about the pitch at capture), the largest speed at
  which it can grasp, and the time the claw takes to close on the perch.

Ground (earth z down, the plane z = -altitude): per gear point of penetration ``d`` and penetration
rate ``v_n``, normal force ``N = max(0, k d + c s(d) v_n)`` with ``s = min(d / d_s, 1)`` (the damping
fades in over the first ``d_s`` = 5 mm, so the force is continuous at first contact, and it never
pulls the point into the ground); friction ``-mu N tanh(v_t / v_s)`` opposite the sliding speed
``v_t`` (Coulomb's law smoothed over ``v_s`` = 2 cm/s, which the integrators need: a thrust below the
friction limit makes the aircraft creep at ``v_s atanh(T / mu N)``, e.g. 2 mm/s at the default
throttle). The spring stores, the damper and the friction only take energy out.

Perch (from the scenario): a point (in the longitudinal plane also a bar, rope or branch across the
flight path) or a horizontal bar along it (``length``), with a capture radius. When the perch point
comes within the radius at less than the capture speed the grasp closes: the hold's anchor moves from
where the claw was to the perch (a smoothstep over the closing time, so there is no jolt), then a
spring-damper holds the claw there and the grip torque holds the pitch.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..geometry.aircraft import Aircraft, _Fields, mass_properties

CONTACT_KINDS = ("gear", "structure")
CONTACT_FRAMES = ("body", "boom", "tail")
PERCH_KINDS = ("point", "bar")
#: Penetration over which the damping fades in (m).
DAMPING_FADE_M = 0.005
#: Sliding speed over which Coulomb friction is smoothed (m/s).
FRICTION_SPEED_M_S = 0.02
#: At rest: speed (m/s) and pitch rate (rad/s) below these for REST_HOLD_S.
REST_SPEED_M_S, REST_RATE_RAD_S, REST_HOLD_S = 0.05, 0.05, 0.5
#: Moving again after rest: speed above this (m/s).
MOVE_SPEED_M_S = 0.2
#: No gear point on the ground for this long: lift-off (s).
LIFTOFF_HOLD_S = 0.1
#: Landed states, as MAVLink's MAV_LANDED_STATE numbers.
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR = 0, 1, 2


@dataclass(frozen=True)
class ContactPoint:
    name: str
    kind: str  # "gear" or "structure"
    frame: str  # "body", "boom", "tail"
    x: float  # geometry frame of ``frame`` (x aft, z up), m
    z: float
    stiffness: float = 0.0  # N/m
    damping: float = 0.0  # N s/m
    friction: float = 0.0  # Coulomb coefficient
    max_sink_rate: float = math.inf  # m/s: a touchdown faster than this on this point is a crash
    y: float = 0.0  # spanwise position, for views only (the longitudinal model does not use it)


@dataclass(frozen=True)
class Claw:
    """The aircraft's perch point and its grasp."""

    x: float
    z: float
    frame: str = "body"
    stiffness: float = 4000.0  # N/m
    damping: float = 150.0  # N s/m
    angular_stiffness: float = 200.0  # N m/rad, about the pitch at capture
    angular_damping: float = 10.0  # N m s/rad
    capture_speed: float = 2.0  # m/s
    close_time: float = 0.1  # s


@dataclass(frozen=True)
class Perch:
    """A perch target: a point at (x, altitude), or a horizontal bar from x to x + length."""

    x: float
    altitude: float
    kind: str = "point"
    length: float = 0.0
    capture_radius: float = 0.1
    capture_speed: float | None = None  # None: the claw's

    def nearest(self, px: float, pz: float) -> tuple[float, float]:
        """Earth (x, z) of the perch point nearest to the earth point (px, pz)."""
        x = self.x if self.kind == "point" else min(max(px, self.x), self.x + self.length)
        return x, -self.altitude


@dataclass(frozen=True)
class Grasp:
    t0: float
    x0: float  # claw (earth) at capture
    z0: float
    xp: float  # where it holds (earth)
    zp: float
    theta0: float
    claw: Claw


def _read_points(aircraft: Aircraft) -> tuple[tuple[ContactPoint, ...], Claw | None]:
    """The ``[[contact]]`` points and the ``[perch]`` claw of an aircraft file (from its kept text)."""
    if not aircraft.text:
        return (), None
    top = _Fields(tomllib.loads(aircraft.text), aircraft.source, "")
    pts = []
    for c in top.tables("contact", required=False):
        kind = c.text("kind", "gear", CONTACT_KINDS)
        gear = kind == "gear"
        p = ContactPoint(c.text("name"), kind, c.text("frame", "body", CONTACT_FRAMES), c.num("x_m"), c.num("z_m"),
                         c.num("stiffness_n_m", positive=True) if gear else 0.0,
                         c.num("damping_n_s_m", 0.0, nonneg=True) if gear else 0.0,
                         c.num("friction", 0.0, nonneg=True) if gear else 0.0,
                         c.num("max_sink_rate_m_s", math.inf, positive=True), c.num("y_m", 0.0))
        pts.append(p)
    claw = None
    if top.has("perch"):
        t = top.table("perch")
        claw = Claw(t.num("x_m"), t.num("z_m"), t.text("frame", "body", CONTACT_FRAMES),
                    t.num("stiffness_n_m", 4000.0, positive=True), t.num("damping_n_s_m", 150.0, nonneg=True),
                    t.num("angular_stiffness_n_m_rad", 200.0, nonneg=True),
                    t.num("angular_damping_n_m_s_rad", 10.0, nonneg=True),
                    t.num("capture_speed_m_s", 2.0, positive=True), t.num("close_time_s", 0.1, positive=True))
    return tuple(pts), claw


def _place(aircraft: Aircraft, frame: str, x: float, z: float, tb: float, tt: float) -> tuple[float, float]:
    """Geometry-frame (x, z) of a point given in ``frame`` for the boom angle tb and tail angle tt."""
    if frame == "body":
        return x, z
    b = aircraft.boom
    cb, sb = math.cos(tb), math.sin(tb)
    if frame == "boom":
        return b.hinge_x + x * cb - z * sb, b.hinge_z + x * sb + z * cb
    px, pz = b.hinge_x + b.length * cb, b.hinge_z + b.length * sb  # the tail pivot
    phi = tb - tt  # the tail's attitude (geometry.aircraft._MassModel)
    c, s = math.cos(phi), math.sin(phi)
    return px + x * c - z * s, pz + x * s + z * c


@dataclass
class PointState:
    name: str
    kind: str
    x: float  # earth
    z: float
    vx: float
    vz: float
    depth: float  # below the ground (m, > 0 in contact)
    max_sink_rate: float = math.inf


class Contact:
    """Ground and perch loads of one aircraft in one scenario (see the module docstring).

    ``ground``: the ground's altitude (m, the scenario's altitude frame: -z), or None for no ground;
    ``perch``: a :class:`Perch` or None; ``points``, ``claw``: override the aircraft file's.
    The right-hand side pays one comparison while the aircraft is higher than :attr:`reach` above the
    ground and nothing is grasped.
    """

    def __init__(self, aircraft: Aircraft, *, ground: float | None = 0.0, perch: Perch | None = None,
                 points: tuple[ContactPoint, ...] | None = None, claw: Claw | None = None):
        cache = aircraft.__dict__.get("_contact_cache")
        if cache is None:  # a cache, not state (as geometry.aircraft's mass model): the aircraft stays plain data
            cache = {"file": _read_points(aircraft)}
            object.__setattr__(aircraft, "_contact_cache", cache)
        file_points, file_claw = cache["file"]
        self.aircraft = aircraft
        self.points = tuple(file_points if points is None else points)
        self.claw = file_claw if claw is None else claw
        self.ground = ground
        self.perch = perch
        if perch is not None and self.claw is None:
            raise InputError(f"the scenario has a perch but aircraft '{aircraft.name}' has no [perch] point "
                             "(its claw or hook)", file=aircraft.source, field="perch")
        self.gear = tuple(p for p in self.points if p.kind == "gear")
        self.grasp: Grasp | None = None
        self.revision = 0  # changes whenever the grasp does (cached evaluations are then stale)
        self._geo_key: tuple[float, float] | None = None
        self._geo: list = []
        key = (self.points, self.claw)
        if key not in cache:
            cache[key] = self._reach()
        self.reach = cache[key]
        # the fast test of loads(): ground altitude + reach (an impossible height when there is no ground)
        self._h_near = -math.inf if ground is None else ground + self.reach
        #: The right-hand side calls loads() only when earth z >= this: within reach of the ground, or always
        #: while something is grasped.
        self.z_active = -self._h_near

    def _reach(self) -> float:
        """Largest distance from the cg of any contact point or the claw over the morph range, + 5 cm."""
        ac = self.aircraft
        acts = ac.actuators
        r = 0.0
        for tb in np.linspace(acts["theta_b"].min, acts["theta_b"].max, 9):
            for tt in np.linspace(acts["theta_t"].min, acts["theta_t"].max, 9):
                _, xc, zc, _ = mass_properties(ac, {"theta_b": tb, "theta_t": tt})
                pts = [(p.frame, p.x, p.z) for p in self.points]
                if self.claw is not None:
                    pts.append((self.claw.frame, self.claw.x, self.claw.z))
                for f, x, z in pts:
                    gx, gz = _place(ac, f, x, z, tb, tt)
                    r = max(r, math.hypot(gx - xc, gz - zc))
        return r + 0.05

    # ------------------------------------------------------------------ geometry
    def _gear_geometry(self, tb: float, tt: float) -> list:
        if (tb, tt) != self._geo_key:
            ac = self.aircraft
            self._geo = [(*_place(ac, p.frame, p.x, p.z, tb, tt), p.stiffness, p.damping, p.friction)
                         for p in self.gear]
            self._geo_key = (tb, tt)
        return self._geo

    def states(self, y, act) -> tuple[list[PointState], PointState | None]:
        """Earth positions, velocities and ground depths of every contact point and of the claw."""
        u, w, q, th, x, z = (float(v) for v in y)
        tb, tt = float(act[1]), float(act[2])
        _, xc, zc, _ = mass_properties(self.aircraft, {"theta_b": tb, "theta_t": tt})
        ct, st = math.cos(th), math.sin(th)
        zg = math.inf if self.ground is None else -self.ground

        def state(name, kind, frame, px, pz, smax=math.inf):
            gx, gz = _place(self.aircraft, frame, px, pz, tb, tt)
            rx, rz = xc - gx, zc - gz  # body axes (x forward, z down) from the cg
            vbx, vbz = u + q * rz, w - q * rx
            ez = z - rx * st + rz * ct
            return PointState(name, kind, x + rx * ct + rz * st, ez, vbx * ct + vbz * st, -vbx * st + vbz * ct,
                              ez - zg, smax)

        pts = [state(p.name, p.kind, p.frame, p.x, p.z, p.max_sink_rate) for p in self.points]
        cl = self.claw
        return pts, (None if cl is None else state("perch point", "claw", cl.frame, cl.x, cl.z))

    def closest_approach(self, t, Y, A) -> dict | None:
        """The claw's closest approach to the perch over the samples (t, states Y, actuators A): t, distance,
        the claw's speed there, pitch (deg). None without a perch or a claw. The monitor looks only within
        reach of the perch; this is the whole run's, for a summary of a miss."""
        if self.perch is None or self.claw is None or len(t) == 0:
            return None
        best = None
        for k in range(len(t)):
            cl = self.states(Y[k], A[k])[1]
            px, pz = self.perch.nearest(cl.x, cl.z)
            d = math.hypot(cl.x - px, cl.z - pz)
            if best is None or d < best[0]:
                best = (d, k, math.hypot(cl.vx, cl.vz))
        d, k, v = best
        return {"t": float(t[k]), "distance_m": d, "speed_m_s": v, "pitch_deg": math.degrees(float(Y[k][3]))}

    # ------------------------------------------------------------------ the grasp
    def close_grasp(self, t: float, claw: PointState, theta: float) -> Grasp:
        xp, zp = self.perch.nearest(claw.x, claw.z)
        self.grasp = Grasp(t, claw.x, claw.z, xp, zp, theta, self.claw)
        self.revision += 1
        self.z_active = -math.inf
        return self.grasp

    def release(self) -> None:
        if self.grasp is not None:
            self.grasp = None
            self.revision += 1
            self.z_active = -self._h_near

    # ------------------------------------------------------------------ the loads (right-hand side)
    def loads(self, t: float, y, tb: float, tt: float, sv, fx: float, fz: float, my: float
              ) -> tuple[float, float, float]:
        """Body-axis force and pitching moment about the cg added to (fx, fz, my). ``sv``: the model's
        shape terms (mass, x_cg, z_cg, ...). Called from ``FlightModel._rhs`` when the earth z is at or
        below :attr:`z_active`."""
        g = self.grasp
        near = -y[5] <= self._h_near
        if not near and (g is None or t < g.t0):
            return fx, fz, my
        u, w, q, th, x, z = y
        ct, st = math.cos(th), math.sin(th)
        xc, zc = sv[1], sv[2]
        if near:
            zg = -self.ground
            for gx, gz, k, c, mu in self._gear_geometry(tb, tt):
                rx, rz = xc - gx, zc - gz
                d = z - rx * st + rz * ct - zg
                if d <= 0.0:
                    continue
                vbx, vbz = u + q * rz, w - q * rx
                vz = -vbx * st + vbz * ct
                N = k * d + c * (d / DAMPING_FADE_M if d < DAMPING_FADE_M else 1.0) * vz
                if N <= 0.0:
                    continue
                Fx = -mu * N * math.tanh((vbx * ct + vbz * st) / FRICTION_SPEED_M_S)
                bx, bz = Fx * ct + N * st, Fx * st - N * ct  # earth (Fx, -N) to body axes
                fx += bx
                fz += bz
                my += rz * bx - rx * bz
        if g is not None and t >= g.t0:
            cl = g.claw
            gx, gz = _place(self.aircraft, cl.frame, cl.x, cl.z, tb, tt)
            rx, rz = xc - gx, zc - gz
            px, pz = x + rx * ct + rz * st, z - rx * st + rz * ct
            vbx, vbz = u + q * rz, w - q * rx
            vx, vz = vbx * ct + vbz * st, -vbx * st + vbz * ct
            s = (t - g.t0) / cl.close_time
            if s < 1.0:  # the claw closing: the anchor slides from the capture point to the perch
                k, ds = s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / cl.close_time
                ax, az = g.x0 + k * (g.xp - g.x0), g.z0 + k * (g.zp - g.z0)
                avx, avz = ds * (g.xp - g.x0), ds * (g.zp - g.z0)
            else:
                ax, az, avx, avz = g.xp, g.zp, 0.0, 0.0
            Fx = -cl.stiffness * (px - ax) - cl.damping * (vx - avx)
            Fz = -cl.stiffness * (pz - az) - cl.damping * (vz - avz)
            bx, bz = Fx * ct - Fz * st, Fx * st + Fz * ct
            fx += bx
            fz += bz
            my += rz * bx - rx * bz - cl.angular_stiffness * (th - g.theta0) - cl.angular_damping * q
        return fx, fz, my

    def spring_energy(self, y, act) -> float:
        """Energy stored in the gear springs (J): with the kinetic and potential energy, what the
        contact can only take away (damping, friction)."""
        pts, _ = self.states(y, act)
        k = {p.name: p.stiffness for p in self.gear}
        return sum(0.5 * k[p.name] * p.depth ** 2 for p in pts if p.kind == "gear" and p.depth > 0)


def _event(kind: str, t: float, y, text: str, **fields) -> dict:
    u, w, q, th, x, z = (float(v) for v in y)
    ct, st = math.cos(th), math.sin(th)
    sink = -u * st + w * ct  # descent rate of the cg (earth z is down)
    d = {"t": float(t), "kind": kind, "speed_m_s": math.hypot(u, w), "sink_rate_m_s": sink,
         "pitch_deg": math.degrees(th), "x_m": x, "altitude_m": -z}
    d.update(fields)
    d["text"] = (f"{text}: speed {d['speed_m_s']:.2f} m/s, sink {sink:.2f} m/s, pitch {d['pitch_deg']:.1f} deg, "
                 f"x {x:.2f} m, altitude {-z:.2f} m")
    return d


@dataclass
class ContactMonitor:
    """Contact events from successive states (the same rules for the batch run and the SITL).

    :meth:`observe` takes each new (t, y, act) and returns the events that happened since the previous
    one (dicts: ``t``, ``kind``, ``text``, ``speed_m_s``, ``sink_rate_m_s``, ``pitch_deg``, ``x_m``,
    ``altitude_m``, and per kind ``point``, ``impact_speed_m_s``...). Kinds: ``touchdown``, ``liftoff``,
    ``crash`` (a gear point touching down faster than its rated sink rate, a structure point or the cg
    reaching the ground), ``perch`` (capture: closes the grasp on the contact), ``perch_miss`` (within
    the capture radius, too fast), ``rest``.

    A touchdown or a crash between two states is placed where the first point crossed the ground:
    with ``propagate(t0, y0, t1) -> y1`` (the batch run's integrator) found by a secant search on the
    trajectory from the previous state, which is free of contact up to the crossing, so the impact
    speed is the one of the flight before contact; without it (the SITL, 250 Hz) interpolated linearly.
    """

    contact: Contact
    propagate: Callable | None = None
    state: str = "air"  # "air", "ground", "perched", "crashed"
    events: list = field(default_factory=list)
    closest: dict | None = None  # the perch point's closest approach to the perch
    crash_state: tuple | None = None  # (t, y) at the crash's crossing
    _prev: tuple | None = None
    _clear_since: float | None = None
    _still_since: float | None = None
    _at_rest: bool = False
    _missed: bool = False

    @property
    def landed_state(self) -> int:
        return LANDED_IN_AIR if self.state == "air" else LANDED_ON_GROUND

    def reset(self) -> None:
        self.contact.release()
        self.state, self._prev, self._clear_since, self._still_since = "air", None, None, None
        self.crash_state = None
        self._at_rest = self._missed = False

    def observe(self, t: float, y, act) -> list[dict]:
        if self.state == "crashed":
            return []
        c = self.contact
        if self.state == "air" and self._prev is not None and self._far(y):  # nothing within reach
            self._prev = (t, y, act, None)
            self._missed = False
            return []
        y = [float(v) for v in y]
        act = [float(v) for v in act]
        pts, claw = c.states(y, act)
        out: list[dict] = []
        prev = self._prev
        self._prev = (t, y, act, pts)
        gear_in = [p for p in pts if p.kind == "gear" and p.depth > 0]
        if prev is None and gear_in:
            self.state = "ground"  # starts on the ground
        if c.ground is not None:
            hit = [p for p in pts if p.depth > 0 and (p.kind == "structure" or (p.kind == "gear"
                                                                                   and self.state == "air"))]
            if hit or y[5] + c.ground > 0:
                ev = self._impact(t, y, act, prev, hit)
                if ev is not None:
                    out.append(ev)
                    if ev["kind"] == "crash":
                        self.events += out
                        return out
                    self.state, self._clear_since = "ground", None
        if self.state == "ground" and not out:
            if gear_in:
                self._clear_since = None
            else:
                self._clear_since = t if self._clear_since is None else self._clear_since
                if t - self._clear_since >= LIFTOFF_HOLD_S:
                    self.state = "air"
                    out.append(_event("liftoff", t, y, "lift-off"))
        if c.perch is not None and claw is not None and self.state != "perched":
            out += self._perch(t, y, claw)
        speed = math.hypot(y[0], y[1])
        if self.state in ("ground", "perched"):
            if speed < REST_SPEED_M_S and abs(y[2]) < REST_RATE_RAD_S:
                self._still_since = t if self._still_since is None else self._still_since
                if not self._at_rest and t - self._still_since >= REST_HOLD_S:
                    self._at_rest = True
                    out.append(_event("rest", t, y, "at rest " + ("on the perch" if self.state == "perched"
                                                                  else "on the ground")))
            else:
                self._still_since = None
                if speed > MOVE_SPEED_M_S:
                    self._at_rest = False
        self.events += out
        return out

    def _far(self, y) -> bool:
        """No contact point within reach of the ground, the cg further than reach + 2 capture radii from
        the perch: the cheap test that spares the points' geometry on most steps."""
        c = self.contact
        if c.ground is not None and -y[5] - c.reach <= c.ground:
            return False
        if c.perch is None:
            return True
        px, pz = c.perch.nearest(y[4], y[5])
        return math.hypot(y[4] - px, y[5] - pz) > c.reach + 2.0 * c.perch.capture_radius

    def far_mask(self, Y: np.ndarray) -> np.ndarray:
        """:meth:`_far` for the rows (states) of ``Y``, vectorized; all False unless in the air."""
        c = self.contact
        if self.state != "air":
            return np.zeros(len(Y), bool)
        far = np.ones(len(Y), bool) if c.ground is None else -Y[:, 5] - c.reach > c.ground
        if c.perch is not None:
            p = c.perch
            px = np.full(len(Y), p.x) if p.kind == "point" else np.clip(Y[:, 4], p.x, p.x + p.length)
            far &= np.hypot(Y[:, 4] - px, Y[:, 5] + p.altitude) > c.reach + 2.0 * p.capture_radius
        return far

    def skip(self, t: float, y, act) -> None:
        """Take a state that :meth:`far_mask` found far from everything without looking at it."""
        self._prev = (t, list(y), list(act), None)
        self._missed = False

    def _depth(self, y, act, name: str) -> float:
        if name == "the cg":
            return y[5] + self.contact.ground
        return next(p.depth for p in self.contact.states(y, act)[0] if p.name == name)

    def _cross(self, t, y, act, prev, name: str) -> tuple[float, list[float]]:
        """(t, y) where ``name`` (a point, or "the cg") reached the ground after the previous state."""
        if prev is None:
            return t, y
        tp, yp, ap, _ = prev
        dp, dn = self._depth(yp, ap, name), self._depth(y, act, name)
        if dp > 0 or dn <= dp:
            return t, y
        f = -dp / (dn - dp)
        tc, yc = tp + f * (t - tp), [a + f * (b - a) for a, b in zip(yp, y)]
        if self.propagate is None:
            return tc, yc
        lo, dlo, hi, dhi = tp, dp, t, dn  # the depth brackets zero: secant steps kept inside the bracket
        for _ in range(8):
            yc = self.propagate(tp, yp, tc)
            d = self._depth(yc, act, name)
            if abs(d) < 1e-6:
                break
            if d > 0:
                hi, dhi = tc, d
            else:
                lo, dlo = tc, d
            tc = lo + (hi - lo) * (-dlo / (dhi - dlo))
        return tc, yc

    def _impact(self, t, y, act, prev, hit: list[PointState]) -> dict | None:
        """The first point to reach the ground: a touchdown, or a crash (see the class docstring)."""
        cands = [(self._cross(t, y, act, prev, p.name), p) for p in hit]
        if y[5] + self.contact.ground > 0:
            cands.append((self._cross(t, y, act, prev, "the cg"), None))
        (tc, yc), p = min(cands, key=lambda c: c[0][0])
        speed = math.hypot(yc[0], yc[1])
        self.crash_state = (tc, list(yc))  # kept only if this is a crash
        if p is None or p.kind == "structure":
            self.state = "crashed"
            what = "the cg" if p is None else p.name
            return _event("crash", tc, yc, f"crash: {what} hit the ground", point=what, impact_speed_m_s=speed,
                          cause="a part that is not landing gear hit the ground")
        sink = next(q for q in self.contact.states(yc, act)[0] if q.name == p.name).vz  # into the ground
        if sink > p.max_sink_rate:
            self.state = "crashed"
            return _event("crash", tc, yc, f"crash: {p.name} touched down at {sink:.2f} m/s, over its rated "
                          f"{p.max_sink_rate:g} m/s", point=p.name, point_sink_m_s=sink, impact_speed_m_s=speed,
                          cause="sink rate over the gear's rating")
        return _event("touchdown", tc, yc, f"touchdown on {p.name}", point=p.name, point_sink_m_s=sink,
                      impact_speed_m_s=speed)

    def _perch(self, t, y, claw: PointState) -> list[dict]:
        c = self.contact
        px, pz = c.perch.nearest(claw.x, claw.z)
        dist = math.hypot(claw.x - px, claw.z - pz)
        v = math.hypot(claw.vx, claw.vz)
        if self.closest is None or dist < self.closest["distance_m"]:
            self.closest = {"t": float(t), "distance_m": dist, "speed_m_s": v, "pitch_deg": math.degrees(y[3])}
        r = c.perch.capture_radius
        vmax = c.perch.capture_speed if c.perch.capture_speed is not None else c.claw.capture_speed
        if dist > 2.0 * r:
            self._missed = False
        if dist > r:
            return []
        if v <= vmax:
            c.close_grasp(t, claw, y[3])
            self.state = "perched"
            return [_event("perch", t, y, f"perch capture ({c.perch.kind}, {dist * 100:.1f} cm off)",
                           perch_point_speed_m_s=v, distance_m=dist)]
        if self._missed:
            return []
        self._missed = True
        return [_event("perch_miss", t, y, f"perch reached at {v:.2f} m/s, over the capture speed {vmax:g} m/s: "
                       "no capture", perch_point_speed_m_s=v, distance_m=dist)]


__all__ = ["Contact", "ContactMonitor", "ContactPoint", "Claw", "Perch", "Grasp", "PointState", "CONTACT_KINDS",
           "CONTACT_FRAMES", "PERCH_KINDS", "LANDED_ON_GROUND", "LANDED_IN_AIR", "LANDED_UNDEFINED"]

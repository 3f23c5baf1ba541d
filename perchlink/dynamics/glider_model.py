"""The perching glider of Cory & Tedrake (2008): a flat-plate wing and an all-moving flat-plate elevator.

The anchor of the perching literature (Drake's Glider example, the Underactuated Robotics perching
chapter), shipped as data in ``sim/aircraft/perching_glider.toml`` and flown by ``perchlink optimize
perch``. Its right-hand side is written ONCE, in :func:`glider_loads`, over a small table of math
operations (:data:`NUMPY` or :func:`casadi_ops`), so the simulator (numpy, scipy's RK45) and the
trajectory optimizer (CasADi, IPOPT) integrate the same equations.

Frame and state (the literature's): world x forward (towards the perch), z up, origin at the perch;
pitch ``theta`` nose up; the elevator angle ``phi`` is relative to the body, positive trailing edge
down (it raises the elevator's angle of attack: a nose-DOWN moment; nose up is ``phi < 0``).

    x = [x, z, theta, phi, xd, zd, thetad],   u = phi_dot (the elevator servo's rate)

Model (each plate: the normal force of a flat plate, ``f = rho S sin(alpha) |v|^2`` along the plate's
normal, which is ``cN = 2 sin(alpha)``, hence ``cL = 2 sin(alpha) cos(alpha)``, ``cD = 2 sin^2(alpha)``;
no skin friction, no pitching moment of its own, no added mass):

* the wing's centre of pressure sits ``l_w`` behind the centre of gravity along the body axis;
* the elevator hinge ``l_h`` behind the centre of gravity, its centre of pressure ``l_e`` behind the
  hinge along the elevator chord (angle ``theta + phi``); its velocity includes ``phi_dot``;
* each plate's angle of attack is its chord angle minus the direction of its point's velocity relative
  to the air (a constant wind can be given); moments are ``r x F`` about the centre of gravity.

Validity: the flat plate is the whole model at every angle (it is the post-stall limit, not a fit of
attached flow); no ground, no contact, no unsteady aerodynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..errors import InputError

STATE_NAMES = ("x", "z", "theta", "phi", "xd", "zd", "thetad")
INPUT_NAMES = ("phi_dot",)
AERO_MODEL = "flat_plate_glider"


def _stack_numpy(*rows):
    return np.stack(np.broadcast_arrays(*rows))


#: numpy operations (the state may be a (7,) vector or a (7, n) batch of n states).
NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, atan2=np.arctan2, stack=_stack_numpy)


def casadi_ops():
    """The same operations for CasADi symbols (SX or MX column vectors)."""
    import casadi as ca

    return SimpleNamespace(sin=ca.sin, cos=ca.cos, atan2=ca.atan2, stack=ca.vertcat)


@dataclass(frozen=True)
class GliderParams:
    """The glider as numbers (SI, radians). Arms are positive aft of the point they are measured from."""

    name: str = "perching_glider"
    mass: float = 0.08  # kg
    iyy: float = 0.0015  # kg m^2, about the centre of gravity
    wing_area: float = 0.0885  # m^2 (wing, fuselage and tail lumped, as in the literature)
    elevator_area: float = 0.0147  # m^2
    l_w: float = 0.0  # m, wing centre of pressure behind the centre of gravity
    l_h: float = 0.27  # m, elevator hinge behind the centre of gravity
    l_e: float = 0.022  # m, elevator centre of pressure behind the hinge
    rho: float = 1.204  # kg/m^3
    g: float = 9.81  # m/s^2
    phi_min: float = -0.9473  # rad, elevator limits
    phi_max: float = 0.4463
    phi_rate_max: float = 13.0  # rad/s, servo rate limit (|u|)
    source: str = ""

    def replace(self, **kw) -> "GliderParams":
        from dataclasses import replace

        return replace(self, **kw)


def glider_loads(x, u, p: GliderParams, ops=NUMPY, wind=(0.0, 0.0)) -> dict:
    """The plates' angles of attack, normal forces (N), the moment about the cg (N m) and the state
    derivative, for numpy arrays or CasADi symbols alike (``ops``: :data:`NUMPY` or :func:`casadi_ops`).

    ``wind``: a constant air velocity (wx, wz) in m/s (world frame)."""
    sin, cos, atan2 = ops.sin, ops.cos, ops.atan2
    th, phi, xd, zd, thd = x[2], x[3], x[4], x[5], x[6]
    wx, wz = wind
    s, c = sin(th), cos(th)
    se, ce = sin(th + phi), cos(th + phi)
    # Plate points relative to the cg (world frame) and their velocities relative to the air.
    rwx, rwz = -p.l_w * c, -p.l_w * s
    rex, rez = -p.l_h * c - p.l_e * ce, -p.l_h * s - p.l_e * se
    vwx, vwz = xd - wx - thd * rwz, zd - wz + thd * rwx  # v_cg + d(r)/dt, r turning with theta
    omega_e = thd + u
    vex = xd - wx + p.l_h * thd * s + p.l_e * omega_e * se
    vez = zd - wz - p.l_h * thd * c - p.l_e * omega_e * ce
    alpha_w = th - atan2(vwz, vwx)
    alpha_e = th + phi - atan2(vez, vex)
    fw = p.rho * p.wing_area * sin(alpha_w) * (vwx * vwx + vwz * vwz)
    fe = p.rho * p.elevator_area * sin(alpha_e) * (vex * vex + vez * vez)
    # Forces along each plate's normal (-sin, cos) of its chord angle.
    fwx, fwz = -fw * s, fw * c
    fex, fez = -fe * se, fe * ce
    moment = (rwx * fwz - rwz * fwx) + (rex * fez - rez * fex)  # nose up positive
    xdot = ops.stack(xd, zd, thd, u + 0.0 * thd, (fwx + fex) / p.mass, (fwz + fez) / p.mass - p.g,
                     moment / p.iyy)
    return {"alpha_w": alpha_w, "alpha_e": alpha_e, "f_w": fw, "f_e": fe, "moment": moment, "xdot": xdot}


def glider_rhs(x, u, p: GliderParams, ops=NUMPY, wind=(0.0, 0.0)):
    """dx/dt of the glider (see :func:`glider_loads`)."""
    return glider_loads(x, u, p, ops, wind)["xdot"]


def flat_plate_cl_cd(alpha):
    """The flat plate's lift and drag coefficients (on its area) at angle of attack ``alpha`` (rad)."""
    return 2.0 * np.sin(alpha) * np.cos(alpha), 2.0 * np.sin(alpha) ** 2


class GliderModel:
    """The glider: numpy right-hand side for the simulator, CasADi function for the optimizer."""

    n_x = 7
    n_u = 1

    def __init__(self, params: GliderParams | None = None, wind=(0.0, 0.0)):
        self.p = params or GliderParams()
        self.wind = (float(wind[0]), float(wind[1]))

    def rhs(self, t: float, x, u) -> np.ndarray:
        return glider_rhs(np.asarray(x, dtype=float), u, self.p, NUMPY, self.wind)

    def loads(self, x, u) -> dict:
        return glider_loads(np.asarray(x, dtype=float), u, self.p, NUMPY, self.wind)

    def casadi_function(self):
        """``f(x, u) -> xdot`` as a CasADi Function (SX inside)."""
        import casadi as ca

        xs, us = ca.SX.sym("x", 7), ca.SX.sym("u", 1)
        return ca.Function("glider_rhs", [xs, us], [glider_rhs(xs, us[0], self.p, casadi_ops(), self.wind)],
                           ["x", "u"], ["xdot"])

    def jacobians(self, x, u, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """A = df/dx, B = df/du by central differences of the numpy right-hand side."""
        x = np.asarray(x, dtype=float)
        A = np.empty((7, 7))
        for i in range(7):
            dx = np.zeros(7)
            dx[i] = eps
            A[:, i] = (self.rhs(0.0, x + dx, u) - self.rhs(0.0, x - dx, u)) / (2 * eps)
        B = ((self.rhs(0.0, x, u + eps) - self.rhs(0.0, x, u - eps)) / (2 * eps)).reshape(7, 1)
        return A, B


def load_glider(path: str | Path) -> GliderParams:
    """Read a flat-plate glider file (``[aerodynamics] model = "flat_plate_glider"``; schema in
    ``sim/aircraft/README.md``). Every error names the file and the field."""
    from ..geometry.aircraft import read_toml

    path = Path(path)
    top, _raw = read_toml(path, "aircraft")
    model = top.table("aerodynamics", required=False).text("model", "surfaces")
    if model != AERO_MODEL:
        raise InputError(f"not a flat-plate glider (aerodynamics.model = '{model}'; the perch optimizer's glider "
                         f"problem needs '{AERO_MODEL}')", file=path, field="aerodynamics.model")
    env, mass, wing, elev = top.table("environment", required=False), top.table("mass"), top.table("wing"), \
        top.table("elevator")
    lo, hi = math.radians(elev.num("min_deg")), math.radians(elev.num("max_deg"))
    if not lo < 0.0 < hi:
        raise InputError("need min_deg < 0 < max_deg", file=path, field="elevator")
    return GliderParams(
        name=top.text("name"), mass=mass.num("mass_kg", positive=True), iyy=mass.num("iyy_kg_m2", positive=True),
        wing_area=wing.num("area_m2", nonneg=True), elevator_area=elev.num("area_m2", nonneg=True),
        l_w=wing.num("arm_m", 0.0), l_h=elev.num("hinge_arm_m"), l_e=elev.num("ac_arm_m", nonneg=True),
        rho=env.num("rho_kg_m3", 1.204, positive=True), g=env.num("g_m_s2", 9.81, nonneg=True),
        phi_min=lo, phi_max=hi, phi_rate_max=math.radians(elev.num("rate_deg_s", positive=True)), source=str(path))


def glider_path(name: str | Path = "perching_glider") -> Path:
    """A path, or the name of a shipped aircraft file."""
    from .. import shipped_file

    return shipped_file(name, "aircraft", "glider file")

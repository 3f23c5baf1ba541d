"""The ARES-C's right-hand side in CasADi: :meth:`perchlink.dynamics.model.FlightModel._rhs`, the same
operations, differentiable, for the trajectory optimizer.

What is the same as the simulator's right-hand side (Eqs. 5-10):

* the aerodynamic table: a ``casadi.interpolant(..., "linear", ...)`` over the SAME grid and channel
  values as ``model.table`` (the database with the Datcom slope channels): the table's own multilinear
  interpolation, equal to ``FlightModel.rhs`` to rounding (~1e-13) inside the table. Its Jacobian is
  exact (piecewise constant across the grid lines, kinks at them); its second derivatives are zero.
  (CasADi's ``"bspline"`` over this 6-axis, 10-channel table did not fit in 20 GB of memory: not offered);
* the mass properties (:class:`perchlink.geometry.aircraft._MassModel`'s sums, written out here over
  casadi's trig), the tail arm, the cg transfers of the moment and of the thrust line;
* the Datcom rotary terms (q and alpha-dot; the alpha-dot equation solved exactly, as the model does);
* Eq. 3's dI_y/dt term, by the model's own central difference (step 1e-4 along the rates).

* with ``post_stall=True``, the aircraft's post-stall blend beyond the table's alpha range
  (:class:`perchlink.aero.post_stall.FullEnvelope`, the same formulas: Viterna's matching of the flat
  plate to the table's edge row, the tail plate at its local angle about its own quarter chord at the
  boom tip, the downwash slope faded with cos(alpha), the other slope channels held at the edge), written
  as ``X = table(clamp(alpha)) + D(max(alpha, edge))`` with ``D(edge) = 0`` (so one table look-up serves
  both sides; see :func:`_post_stall_terms`). Equal to ``FlightModel.rhs`` beyond the table to ~1e-13.
  Without it the optimizer must keep alpha inside the table.

What it does not cover (refused or left to constraints): clamping of the other axes (kept inside by
constraints: the interpolant would extrapolate), wind and gusts, a density varying with altitude,
ground and perch contact (the optimizer keeps the aircraft above the ground; the claw's arrival is a
final constraint), angles of attack beyond +-90 deg where the blend has a kink (the flat plate alone).

State ``y = (u, w, q, theta, x, z)`` and actuators in :data:`perchlink.dynamics.model.ACTUATORS` order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..aero.post_stall import force_moment, plate
from ..dynamics.model import FlightModel
from ..geometry.aircraft import carried_mass, mass_properties
from . import require_casadi

#: Table channels the right-hand side reads, in this order.
CHANNELS = ("wing_body.CL", "tail.CL", "wing_body.CD", "tail.CD", "wing_body.Cm", "tail.Cm",
            "a_t", "deps_dalpha", "CLa_wb", "xac_wb")
#: The central-difference step of FlightModel.iy_rate / _iy_rate.
IY_RATE_STEP = 1e-4


@dataclass(frozen=True)
class ModelConstants:
    """Every number the right-hand side needs from a FlightModel (read once, through its attributes)."""

    S: float
    c: float
    x_ref: float
    z_ref: float
    cd_parasite: float
    drag_scale: float
    max_thrust: float
    x_prop: float
    z_prop: float
    cos_eps: float
    sin_eps: float
    wing: tuple[float, float, float, float]  # Datcom 7.1.1.2's factors (k1, A, A + 2 cos L, k3)
    tail_ac_x: float  # tail quarter-chord centre from the pivot (geometry x)
    g: float
    rho: float
    # mass model: per-frame sums (m, m x, m z, m |r|^2) and the boom
    fixed: tuple[float, float, float, float]
    boom_s: tuple[float, float, float, float]
    tail_s: tuple[float, float, float, float]
    own_iyy: float
    total_mass: float
    hinge_x: float
    hinge_z: float
    boom_length: float
    # post-stall blend (perchlink.aero.post_stall.FullEnvelope): None when the aircraft disables it
    post_stall: PostStallConstants | None = None


@dataclass(frozen=True)
class PostStallConstants:
    """FullEnvelope's numbers: the table's alpha edges, the plates' CDmax / CDmin / cp travel, the
    wing-body quarter chord, the tail planform (area ratio, chord, quarter-chord offset from the pivot)."""

    lo: float
    hi: float
    cdmax_wb: float
    cdmax_t: float
    cdmin: float
    cpt: float
    wb_qc: float
    tail_ratio: float
    tail_chord: float
    tail_qc_x: float
    tail_qc_z: float


def post_stall_constants(model: FlightModel) -> PostStallConstants | None:
    """The post-stall blend's constants of ``model`` (None: the aircraft file disables the blend)."""
    fe = model.post_stall
    if fe is None:
        return None
    if min(abs(math.sin(fe.lo)), abs(math.sin(fe.hi))) < 1e-3:
        raise ValueError("a table alpha edge at 0 deg: the blend's cos^2/sin weight is singular there")
    return PostStallConstants(fe.lo, fe.hi, fe.cdmax_wb, fe.cdmax_t, fe.cdmin, fe.cpt, fe.wb_qc, fe.tail_ratio,
                              fe.tail_chord, fe.tail_qc[0], fe.tail_qc[1])


def model_constants(model: FlightModel) -> ModelConstants:
    """The constants of ``model``'s right-hand side; refuses what the CasADi form does not model."""
    env = model.env
    if env.wind_x != 0.0 or env.wind_z != 0.0 or env.gusts:
        raise ValueError("the CasADi right-hand side models still air only (no wind, no gusts)")
    if not env.constant_density:
        raise ValueError("the CasADi right-hand side models a constant density only")
    if model._tail_ac is None:
        raise ValueError("the aircraft has no tail surface")
    missing = [n for n in CHANNELS if n not in model.table.names]
    if missing:
        raise ValueError(f"the table lacks the channels {', '.join(missing)}")
    mass_properties(model.aircraft, {})  # builds the aircraft's mass model (a cache on the aircraft)
    mm = model.aircraft.__dict__["_mass_model"]
    b = mm.boom
    max_thrust, xp, zp, _ = model._prop
    return ModelConstants(
        S=model.S, c=model.c, x_ref=model.x_ref, z_ref=model.z_ref, cd_parasite=model._cd_parasite,
        drag_scale=model.drag_scale, max_thrust=max_thrust, x_prop=xp, z_prop=zp, cos_eps=model._cos_eps,
        sin_eps=model._sin_eps, wing=tuple(model._wing_k), tail_ac_x=model._tail_ac[0], g=env.g,
        rho=env.density(0.0), fixed=tuple(mm.fixed), boom_s=tuple(mm.boom_s), tail_s=tuple(mm.tail_s),
        own_iyy=mm.own, total_mass=mm.total, hinge_x=b.hinge_x, hinge_z=b.hinge_z, boom_length=b.length,
        post_stall=post_stall_constants(model))


def table_arrays(model: FlightModel) -> tuple[list[np.ndarray], np.ndarray]:
    """(grid per axis, values (n_alpha, ..., n_delta_e, len(CHANNELS))): the model's table, the channels
    the right-hand side reads."""
    t = model.table
    idx = [t.names.index(n) for n in CHANNELS]
    return [np.asarray(a, float) for a in t.axes.values()], t.values[..., idx]


def table_bounds(model: FlightModel) -> dict[str, tuple[float, float]]:
    """The table's range per axis (rad)."""
    return {k: (float(a[0]), float(a[-1])) for k, a in model.table.axes.items()}


def table_interpolant(model: FlightModel, kind: str = "linear"):
    """``casadi.interpolant`` over the model's table: 6 inputs (alpha, iota, theta_b, tail incidence,
    delta_a, delta_e) -> the CHANNELS. Axes with a single grid point are not supported (CasADi needs 2)."""
    ca = require_casadi()
    if kind != "linear":
        raise ValueError(f"unknown interpolant kind '{kind}' (linear: the table's own interpolation)")
    grid, vals = table_arrays(model)
    if any(len(g) < 2 for g in grid):
        raise ValueError("every table axis needs at least 2 grid points for the CasADi interpolant")
    # CasADi: column-major over the grid, the output index fastest.
    data = np.transpose(vals, (vals.ndim - 1, *range(vals.ndim - 1))).ravel(order="F")
    return ca.interpolant(f"ares_table_{kind}", kind, [g.tolist() for g in grid], data.tolist())


def _ramp(ca, t, eps: float):
    """clamp(t, 0, 1) with its corners rounded over ``eps`` (softplus): smooth, increasing, 0 at -inf, 1 at +inf."""
    def sp(z):  # log(1 + exp(z)), overflow-free
        return ca.fmax(z, 0) + ca.log1p(ca.exp(-ca.fabs(z)))

    return eps * (sp(t / eps) - sp((t - 1.0) / eps))


def _axis_weights(ca, x, grid: np.ndarray, eps: float, clamp: bool = True):
    """Interpolation weights over one uniform axis: the hat functions of linear interpolation written as
    differences of a ramp, w_i = r(s - i + 1) - r(s - i) (first: 1 - r(s), last: r(s - n + 2)), with the
    ramp's corners rounded over ``eps`` cells. They sum to 1 exactly; with eps -> 0 they are the hats.
    ``clamp``: held at the edge values beyond the axis (the table's clamping, with its corners at the two
    edges rounded too); else linear on through the edges (the first ramp without its lower corner, the last
    without its upper one): for the axes that constraints keep inside the table, where the optimum often
    sits ON an edge (a morph or control limit), which a rounded corner would put inside a region of
    curvature ~1 / (eps cell) (IPOPT's Hessian there is indefinite and huge)."""
    n = len(grid)
    s = (x - float(grid[0])) / float(grid[1] - grid[0])
    r = [_ramp(ca, s - i, eps) for i in range(n - 1)]
    if not clamp:
        def sp(z):
            return ca.fmax(z, 0) + ca.log1p(ca.exp(-ca.fabs(z)))

        if n == 2:
            r[0] = s
        else:
            r[0] = s - eps * sp((s - 1.0) / eps)  # min(s, 1), rounded at 1
            r[n - 2] = eps * sp((s - (n - 2)) / eps)  # max(s - n + 2, 0), rounded at n - 2
    return ca.vertcat(1 - r[0], *[r[i - 1] - r[i] for i in range(1, n - 1)], r[n - 2])


def smooth_table(model: FlightModel, eps: float, delta_a: float = 0.0):
    """A smooth stand-in for the table look-up at a FIXED ``delta_a`` (the table's own linear
    interpolation along delta_a, exactly): ``f(alpha, iota, theta_b, tail incidence, delta_e) ->
    CHANNELS``, the multilinear interpolation with every axis's hat functions rounded over ``eps`` cells
    (:func:`_axis_weights`): alpha held at the edge rows beyond its range (the table's clamping; the
    post-stall blend adds to that), the other axes (kept inside by constraints) linear through their edges,
    with no rounded corner there. Equal to the table inside it at eps -> 0; used to get IPOPT going where the table's
    kinks stall it (the result is then polished on the exact table, see :mod:`perchlink.optimize.ares`)."""
    ca = require_casadi()
    grid, vals = table_arrays(model)
    ga = grid[4]
    j = int(np.clip(np.searchsorted(ga, delta_a, side="right") - 1, 0, len(ga) - 2))
    t = (delta_a - ga[j]) / (ga[j + 1] - ga[j])
    v5 = (1 - t) * vals[:, :, :, :, j, :, :] + t * vals[:, :, :, :, j + 1, :, :]  # (a, i, b, ti, de, ch)
    g5 = [grid[0], grid[1], grid[2], grid[3], grid[5]]
    x = ca.MX.sym("x", 5)
    M = ca.DM(v5.reshape(len(g5[0]), -1, order="F"))
    acc = M
    for k, g in enumerate(g5):
        w = _axis_weights(ca, x[k], g, eps, clamp=(k == 0))  # alpha clamped (the blend goes on past it)
        acc = ca.mtimes(w.T, acc)  # (1, rest)
        if k < len(g5) - 1:
            acc = ca.reshape(acc, len(g5[k + 1]), -1)
    return ca.Function("ares_table_smooth", [x], [ca.reshape(acc, -1, 1)])


def _mass(k: ModelConstants, tb, tt, cos, sin):
    """_MassModel.at over any trig: :func:`perchlink.geometry.aircraft.carried_mass` (m, x_cg, z_cg, I_y, px)."""
    return carried_mass(k.hinge_x, k.hinge_z, k.boom_length, k.boom_s, k.tail_s, k.fixed, k.total_mass, k.own_iyy,
                        tb, tt, cos, sin)


def _softplus(ca, z):
    """log(1 + exp(z)), overflow-free."""
    return ca.fmax(z, 0) + ca.log1p(ca.exp(-ca.fabs(z)))


def _plates(ca, k: ModelConstants, a, ti, px, pz):
    """((CL, CD, Cm) of the wing-body plate, (CL, CD, Cm) of the tail plate) at alpha ``a``, tail incidence
    ``ti``, tail pivot (px, pz): FullEnvelope.plate_wing_body and plate_tail, the same operations."""
    ps = k.post_stall
    c = k.c
    CL, CD = plate(a, ps.cdmax_wb, ps.cdmin, ca.sin, ca.cos)
    rx = (ps.wb_qc + ps.cpt * c * (1.0 - ca.cos(a)) - k.x_ref) / c
    wb = (CL, CD, force_moment(CL, CD, a, rx, 0.0 - k.z_ref / c, ca.sin, ca.cos))
    at = a + ti
    tl, td = plate(at, ps.cdmax_t, ps.cdmin, ca.sin, ca.cos)
    tl, td = tl * ps.tail_ratio, td * ps.tail_ratio
    x = px + ps.tail_qc_x + ps.cpt * ps.tail_chord * (1.0 - ca.cos(at))
    z = pz + ps.tail_qc_z
    return wb, (tl, td, force_moment(tl, td, a, (x - k.x_ref) / c, (z - k.z_ref) / c, ca.sin, ca.cos))


def _post_stall_terms(ca, k: ModelConstants, v, alpha, ti, px, pz, smooth_rad: float):
    """The post-stall blend as corrections to the table row ``v`` looked up at alpha clamped to the table
    (the edge row beyond it): ``v + D_hi(max(alpha, hi)) + D_lo(min(alpha, lo))``, with, per component
    and channel, ``D(a) = X_plate(a) - X_plate(e) + (v - X_plate(e)) (w(a) - 1)`` (so D(e) = 0 and, past
    the edge, ``v + D`` is FullEnvelope.row's ``X_plate(a) + (v_e - X_plate(e)) w(a)``), w Viterna's
    matching weight (cos^2/sin for CL, cos for CD and Cm, 0 beyond +-90 deg); the downwash slope times
    w_D. ``smooth_rad`` > 0: max/min rounded by a softplus over that many radians (the continuation's
    smooth stand-in; 0 is the exact blend). Returns the corrected list of channels."""
    ps = k.post_stall
    out = [v[i] for i in range(len(CHANNELS))]
    for e, side in ((ps.hi, 1.0), (ps.lo, -1.0)):
        if smooth_rad > 0:
            a = e + side * smooth_rad * _softplus(ca, side * (alpha - e) / smooth_rad)
        else:
            a = ca.fmax(alpha, e) if side > 0 else ca.fmin(alpha, e)
        se, ce = math.sin(e), math.cos(e)
        inside90 = (a <= 0.5 * math.pi) if side > 0 else (a >= -0.5 * math.pi)
        ca_ = ca.cos(a)
        wl = ca.if_else(inside90, (ca_ * ca_ / ca.sin(a)) * (se / (ce * ce)), 0.0)
        wd = ca.if_else(inside90, ca_ / ce, 0.0)
        pa = _plates(ca, k, a, ti, px, pz)
        pe = _plates(ca, k, e, ti, px, pz)
        for comp, (iL, iD, iM) in enumerate(((0, 2, 4), (1, 3, 5))):
            for j, (i, w) in enumerate(((iL, wl), (iD, wd), (iM, wd))):
                out[i] = out[i] + pa[comp][j] - pe[comp][j] + (v[i] - pe[comp][j]) * (w - 1.0)
        out[7] = out[7] + v[7] * (wd - 1.0)
    return out


def casadi_rhs(model: FlightModel, kind: str = "linear", *, with_outputs: bool = False, smooth_eps: float = 0.0,
               delta_a: float = 0.0, post_stall: bool = False):
    """A ``casadi.Function`` ``f(y[6], act[6], act_rate[6]) -> dy[6]`` equal to ``model.rhs(t, y, act,
    act_rate)`` (still air, inside the table; with ``post_stall`` also beyond the table's alpha range, up
    to +-90 deg: the aircraft's blend). ``with_outputs``: also ``alpha`` and ``V`` (second and third
    outputs). ``smooth_eps`` > 0: the table's corners rounded (:func:`smooth_table`, at the fixed
    ``delta_a``; act[4] is then ignored) instead of the exact interpolant, and the blend's corners at the
    table's alpha edges rounded over ``smooth_eps`` alpha cells."""
    ca = require_casadi()
    k = model_constants(model)
    if post_stall and k.post_stall is None:
        raise ValueError("the aircraft file disables the post-stall blend ([post_stall] enabled = false)")
    if smooth_eps > 0:
        st5 = smooth_table(model, smooth_eps, delta_a)

        def tab(p):
            return st5(ca.vertcat(p[0], p[1], p[2], p[3], p[5]))
    else:
        tab = table_interpolant(model, kind)
    y = ca.SX.sym("y", 6)
    act = ca.SX.sym("act", 6)
    rate = ca.SX.sym("act_rate", 6)
    u, w, q, theta, _, _ = (y[i] for i in range(6))
    iota, tb, tt, de, da, throttle = (act[i] for i in range(6))
    st, ct = ca.sin(theta), ca.cos(theta)
    V = ca.sqrt(u * u + w * w)
    alpha = ca.atan2(w, u)
    qbar = 0.5 * k.rho * V * V
    m, x_cg, z_cg, iy, px = _mass(k, tb, tt, ca.cos, ca.sin)
    c = k.c
    lc = (px + k.tail_ac_x - x_cg) / c
    dx, dz = -(k.x_ref - x_cg) / c, -(k.z_ref - z_cg) / c
    rpx, rpz = -(k.x_prop - x_cg), -(k.z_prop - z_cg)
    qhat = q * c / (2 * V)
    # The table is evaluated on an MX graph: interpolants are not SX-expandable, so the look-up is a
    # separate function called on the SX inputs.
    v_sym = ca.SX.sym("v", len(CHANNELS))
    if post_stall:
        ps = k.post_stall
        cell = (ps.hi - ps.lo) / (len(model.table.axes["alpha"]) - 1)
        v_sym_in = v_sym
        pz = k.hinge_z + k.boom_length * ca.sin(tb)
        v_sym = ca.vertcat(*_post_stall_terms(ca, k, v_sym_in, alpha, tt - tb, px, pz, smooth_eps * cell))
    else:
        v_sym_in = v_sym
    CL = v_sym[0] + v_sym[1]
    CD = (v_sym[2] + v_sym[3] + k.cd_parasite) * k.drag_scale
    cm_ref = v_sym[4] + v_sym[5]
    sa, ca_ = ca.sin(alpha), ca.cos(alpha)
    cx, cz = CL * sa - CD * ca_, -CL * ca_ - CD * sa
    Cm = cm_ref + dz * cx - dx * cz
    deps = v_sym[7]
    xbar_c = (v_sym[9] - x_cg) / c
    k1, A, wd, k3 = k.wing
    clq_t = 2.0 * v_sym[6] * lc
    cmq_t = -clq_t * lc
    CL_q = clq_t + (0.5 + 2.0 * xbar_c) * v_sym[8]
    Cm_q = cmq_t + k1 * (A * (2.0 * xbar_c * xbar_c + 0.5 * xbar_c) / wd + k3)
    CL_ad, Cm_ad = clq_t * deps, cmq_t * deps
    CL = CL + CL_q * qhat
    Cm = Cm + Cm_q * qhat
    qS = qbar * k.S
    L, D = qS * CL, qS * CD
    T = throttle * k.max_thrust
    tx, tz = T * k.cos_eps, -T * k.sin_eps
    fx = tx + L * sa - D * ca_
    fz = tz - L * ca_ - D * sa
    my = qS * c * Cm + rpz * tx - rpx * tz
    udot0 = fx / m - w * q - k.g * st
    wdot0 = fz / m + u * q + k.g * ct
    kad = qS * CL_ad * c / (2 * V)
    adot = ((u * wdot0 - w * udot0) / (V * V)) / (1.0 + kad / (m * V))
    dl = kad * adot
    udot, wdot = udot0 + dl * sa / m, wdot0 - dl * ca_ / m
    my = my + qS * c * Cm_ad * adot * c / (2 * V)
    h = IY_RATE_STEP
    rb, rt = rate[1], rate[2]
    iy_p = _mass(k, tb + h * rb, tt + h * rt, ca.cos, ca.sin)[3]
    iy_m = _mass(k, tb - h * rb, tt - h * rt, ca.cos, ca.sin)[3]
    qdot = (my - (iy_p - iy_m) / (2 * h) * q) / iy
    dy = ca.vertcat(udot, wdot, qdot, q, u * ct + w * st, -u * st + w * ct)
    core = ca.Function("ares_core", [y, act, rate, v_sym_in], [dy, alpha, V])
    ys, acts, rates = ca.MX.sym("y", 6), ca.MX.sym("act", 6), ca.MX.sym("act_rate", 6)
    alpha_mx = ca.atan2(ys[1], ys[0])
    if post_stall and smooth_eps <= 0:  # the edge row beyond the table (the smoothed table saturates there)
        alpha_mx = ca.fmin(ca.fmax(alpha_mx, k.post_stall.lo), k.post_stall.hi)
    ti = acts[2] - acts[1]
    v = tab(ca.vertcat(alpha_mx, acts[0], acts[1], ti, acts[4], acts[3]))
    dy_mx, a_mx, V_mx = core(ys, acts, rates, v)
    outs = [dy_mx, a_mx, V_mx] if with_outputs else [dy_mx]
    names = ["dy", "alpha", "V"] if with_outputs else ["dy"]
    return ca.Function(f"ares_rhs_{kind}", [ys, acts, rates], outs, ["y", "act", "act_rate"], names)



"""Trim: Eqs. (11)-(16) solved sequentially (the system is triangular).

Given the angle of attack, the flaperon and the morph configuration: M = 0 gives the ruddervator
(Eq. 14), the z-balance the airspeed (Eq. 15), the x-balance the thrust (Eq. 16). A thrust line that
misses the cg or is inclined couples the moment to the thrust. For a given ruddervator, Eqs. (15)-(16)
are linear in the dynamic pressure and the thrust, so the thrust's moment coefficient is a function of
the ruddervator alone (:func:`thrust_cm_factor`), and one root of the total Cm settles all three
exactly (no fixed-point passes).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from .brent import brentq  # scipy.optimize.brentq, without importing scipy.optimize
from .envelope import describe, envelope_status, point_envelope
from .model import FlightModel

STATUSES = {
    "ok": "trimmed within the actuator limits",
    "post_stall": "trimmed, but beyond the lifting-line table in alpha: from the post-stall blend model "
                  "(see out_of_table)",
    "out_of_table": "trimmed, but with aerodynamics clamped at the table's edge on a morph or control axis "
                    "(see out_of_table)",
    "elevator_limit": "no ruddervator deflection within its limits gives zero pitching moment",
    "no_lift": "lift cannot carry the weight at this angle of attack",
    "thrust_limit": "the thrust needed exceeds the propulsion's maximum",
    "negative_thrust": "the point needs negative thrust (a descent, not level flight)",
}


@dataclass
class TrimPoint:
    alpha: float
    delta_e: float
    V: float
    thrust: float
    throttle: float
    thrust_to_weight: float
    power: float
    theta: float
    gamma: float
    config: dict[str, float]
    status: str
    CL: float = math.nan
    CD: float = math.nan
    cm_residual: float = math.nan
    datcom: dict[str, float] = field(default_factory=dict)
    #: Axes outside the aerodynamic table at this point (``model.envelope``; {} inside).
    out_of_table: dict[str, dict] = field(default_factory=dict)

    @property
    def trimmable(self) -> bool:
        """A trim exists (possibly from aerodynamics outside the table: see :attr:`in_table`)."""
        return self.status in ("ok", "post_stall", "out_of_table")

    @property
    def in_table(self) -> bool:
        return not self.out_of_table

    def as_record(self) -> dict:
        """The CLI/JSON view: degrees at the edge, SI otherwise."""
        d = {"alpha_deg": math.degrees(self.alpha), "delta_e_deg": math.degrees(self.delta_e),
             "V_m_s": self.V, "thrust_N": self.thrust, "thrust_to_weight": self.thrust_to_weight,
             "power_W": self.power, "theta_deg": math.degrees(self.theta), "throttle": self.throttle,
             "CL": self.CL, "CD": self.CD, "trimmable": self.trimmable, "status": self.status,
             "reason": STATUSES[self.status], "in_table": self.in_table, "out_of_table": self.out_of_table,
             "aero_status": envelope_status(self.out_of_table)}
        if self.out_of_table:
            d["reason"] += "; " + "; ".join(describe(k, r) for k, r in self.out_of_table.items())
        d["config_deg"] = {k: (v if k == "throttle" else math.degrees(v)) for k, v in self.config.items()}
        return d

    def to_dict(self) -> dict:
        return asdict(self)


def level_balance(CL, CD, ca, sa, cth, sth, ce, se):
    """Eqs. (15)-(16) solved for the dynamic pressure times area and the thrust, per newton of weight.

    0 = -D sin(a) - L cos(a) + W cos(theta) - T sin(eps_t) and 0 = -D cos(a) + L sin(a) - W sin(theta)
    + T cos(eps_t) are linear in qS and T: qS/W = cos(theta + eps_t)/det, T/W = (a1 sin(theta) +
    b1 cos(theta))/det, with a1 = CL cos(a) + CD sin(a), b1 = CD cos(a) - CL sin(a),
    det = a1 cos(eps_t) + b1 sin(eps_t). The cosines and sines of alpha, theta and eps_t (``ca, sa, cth,
    sth, ce, se``) are the caller's: they stay fixed while a root search varies the ruddervator. Floats
    and numpy arrays alike."""
    a1 = CL * ca + CD * sa
    b1 = CD * ca - CL * sa
    det = a1 * ce + b1 * se
    return (cth * ce - sth * se) / det, (a1 * sth + b1 * cth) / det


def trim(model: FlightModel, alpha: float, config: dict[str, float], gamma: float = 0.0) -> TrimPoint:
    """Trim at angle of attack ``alpha`` (rad), flight-path angle ``gamma`` and the given morph and
    flaperon settings. ``config['delta_e']`` and ``config['throttle']`` are outputs (ignored on input).

    Returns a :class:`TrimPoint` whose ``status`` says whether (and why not) the point is trimmable;
    values that do not exist are NaN in the point but never silently used.
    """
    ac = model.aircraft
    cfg = dict(ac.default_config())
    cfg.update(config)
    theta = alpha + gamma
    m, x_cg, z_cg, _ = model.mass(cfg)
    W = m * model.env.g
    rho = model.aero_density(0.0)
    S, c = model.S, model.c
    tmax, xp, zp, eps_t = model._prop
    de_lo, de_hi = ac.actuators["delta_e"].min, ac.actuators["delta_e"].max
    mp = (m, x_cg, z_cg, 0.0)
    # Thrust moment arm about the cg (body axes): M = r_z T_x - r_x T_z per newton of thrust.
    rpx, rpz = -(xp - x_cg), -(zp - z_cg)
    arm = rpz * math.cos(eps_t) + rpx * math.sin(eps_t)
    T, V = math.nan, math.nan
    delta_e = math.nan
    status = "ok"
    CL = CD = math.nan
    d: dict[str, float] = {}
    trig = (math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta), math.cos(eps_t), math.sin(eps_t))

    def cm(de: float) -> float:
        """Eq. (14) with the thrust's moment at the level balance this ruddervator gives."""
        cfg["delta_e"] = de
        CL, CD, cm_aero, _ = model.coefficients(alpha, cfg, mass=mp)
        qs_w, t_w = level_balance(CL, CD, *trig)
        # no level balance (lift cannot carry the weight): the thrust's moment is left out; no_lift follows
        return cm_aero + (t_w / qs_w * arm / c if qs_w > 0 else 0.0)

    f_lo, f_hi = cm(de_lo), cm(de_hi)
    if f_lo * f_hi > 0:  # Eq. (14) has no root within the limits
        status = "elevator_limit"
        delta_e = de_lo if abs(f_lo) < abs(f_hi) else de_hi
    else:
        delta_e = brentq(cm, de_lo, de_hi, xtol=1e-12)
        cfg["delta_e"] = delta_e
        CL, CD, _, d = model.coefficients(alpha, cfg, mass=mp)
        qs_w, t_w = level_balance(CL, CD, *trig)
        if not qs_w > 0:  # Eq. (15): lift cannot carry the weight here
            status = "no_lift"
        else:
            V = math.sqrt(2.0 * qs_w * W / (rho * S))
            T = t_w * W
    if status == "ok":
        if T < 0:
            status = "negative_thrust"
        elif T > tmax * (1 + 1e-9):
            status = "thrust_limit"
    cfg["throttle"] = min(max(T / tmax, 0.0), 1.0) if math.isfinite(T) else 0.0
    cm_res = model.coefficients(alpha, cfg, mass=mp)[2] if math.isfinite(delta_e) else math.nan
    if status in ("elevator_limit", "no_lift"):
        V = T = math.nan
    env = point_envelope(model, alpha, cfg)
    if status == "ok":  # a trim from aerodynamics outside the table is never a quiet "ok"
        status = envelope_status(env)
    return TrimPoint(alpha, delta_e, V, T, T / tmax if math.isfinite(T) else math.nan,
                     T / W if math.isfinite(T) else math.nan, T * V if math.isfinite(T) else math.nan,
                     theta, gamma, dict(cfg), status, CL, CD, cm_res, d, env)

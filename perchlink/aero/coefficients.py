"""Aerodynamics given by stability derivatives: the ``[aerodynamics] model = "coefficients"`` aircraft.

Plain functions of a :class:`~perchlink.geometry.aircraft.CoefficientAero` table (per rad, on the
reference area S and chord c_bar, moments about the table's reference point). Python floats only:
they run in the ODE right-hand side.

Lift, with the Beard-McLain post-stall blend (Beard & McLain, *Small Unmanned Aircraft*, 2012,
Eqs. 4.9-4.10; ArduPilot's SIM_Plane ``liftCoeff``, from last_letter)::

    sigma(a) = [1 + e^{-M (a - a0)} + e^{M (a + a0)}] / ([1 + e^{-M (a - a0)}] [1 + e^{M (a + a0)}])
             = 1 - s(M (a0 - a)) s(M (a0 + a)),      s(x) = 1 / (1 + e^{-x})   (the same, overflow-free)
    CL_static(a) = (1 - sigma) (CL0 + CL_alpha a) + sigma 2 sign(a) sin^2(a) cos(a)
    CL = CL_static + CL_q q_hat + CL_alphadot alphadot_hat + CL_delta_e delta_e + CL_delta_a delta_a

sigma is ~0 for |a| < a0 and ~1 beyond, so far past stall the lift is the flat plate's
(Cory & Tedrake's normal-force model: cL = 2 sin a cos a times sin a). ``alpha_clamp`` (ArduPilot only)
evaluates CL_static at alpha clamped to [a0 - clamp, a0 + clamp].

Drag, a parabolic polar::

    CD = CD0 + CD_alpha a + k CLx^2 + CD_q q_hat + CD_delta_e |delta_e| + CD_delta_a |delta_a|

with ``CLx = CL0 + CL_alpha a`` (``induced_on = "linear"``: ArduPilot's ``dragCoeff``, k = 1/(pi e A))
or the whole CL (``"total"``: the textbook polar CD = CD0 + k CL^2).

Pitching moment about the reference point::

    Cm = Cm0 + Cm_alpha a + Cm_q q_hat + Cm_alphadot alphadot_hat + Cm_delta_e delta_e + Cm_delta_a delta_a

q_hat = q c/(2V), alphadot_hat = alphadot c/(2V) (V the speed the table's dynamic pressure uses).

Full envelope (the aircraft file's ``[post_stall]``, :func:`perchlink.aero.post_stall.read_coefficient_params`;
absent or ``enabled = false``: ArduPilot's own form above, lift blend only). The same sigmoid then blends
drag and moment too, into the plate of :mod:`perchlink.aero.post_stall`, and ``alpha_clamp`` is not
applied (it would break the periodicity)::

    CD_static = (1 - sigma) (CD0 + CD_alpha a + k CLx^2) + sigma [CDmin + (CDmax - CDmin) sin^2 a]
    Cm_static = (1 - sigma) (Cm0 + Cm_alpha a) + sigma Cm_plate(a)

Cm_plate is the moment about the reference point of the plate force (2 sign(a) sin^2 a cos a, CD_plate)
at the centre of pressure x_cp = x_np + cp_travel c (1 - cos a), x_np - x_ref = -c Cm_alpha / CL_alpha
(the linear model's neutral point). sigma is ~1 far past stall and (1 - sigma) ~ e^{-M (pi - a0)} at
180 deg, so every coefficient is periodic (-180 deg = 180 deg); inside the attached range
(|a| < a0 - 5/M) the change is below 1e-2 of sigma's weight, i.e. the linear model is unchanged there.
Rate and control terms are added unchanged.
"""

from __future__ import annotations

import math

from ..geometry.aircraft import CoefficientAero
from .post_stall import PostStallParams, force_moment


def _logistic(x: float) -> float:
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def stall_blend(alpha: float, M: float, alpha0: float) -> float:
    """Beard-McLain sigmoid sigma(alpha) in [0, 1]: 0 in the attached range |alpha| < alpha0, 1 past stall.

    Written as 1 - s(M (alpha0 - alpha)) s(M (alpha0 + alpha)), algebraically equal to the textbook
    ratio (its numerator is the denominator minus e^{-M(a-a0)} e^{M(a+a0)}) but free of overflow.
    """
    return 1.0 - _logistic(M * (alpha0 - alpha)) * _logistic(M * (alpha0 + alpha))


def flat_plate_lift(alpha: float) -> float:
    """Flat-plate lift coefficient 2 sign(a) sin^2(a) cos(a) (the post-stall limit of the blend)."""
    s = math.sin(alpha)
    return math.copysign(2.0, alpha) * s * s * math.cos(alpha)


def linear_lift(ca: CoefficientAero, alpha: float) -> float:
    return ca.CL0 + ca.CL_alpha * alpha


def static_lift(ca: CoefficientAero, alpha: float) -> float:
    """CL of alpha alone: the linear lift blended into the flat plate (no blend without ``stall_M``)."""
    if ca.stall_M is None:
        return linear_lift(ca, alpha)
    a0 = ca.stall_alpha0
    if ca.alpha_clamp is not None:
        alpha = min(max(alpha, a0 - ca.alpha_clamp), a0 + ca.alpha_clamp)
    sig = stall_blend(alpha, ca.stall_M, a0)
    return (1.0 - sig) * linear_lift(ca, alpha) + sig * flat_plate_lift(alpha)


def coefficients(ca: CoefficientAero, alpha: float, qhat: float = 0.0, adhat: float = 0.0, delta_e: float = 0.0,
                 delta_a: float = 0.0, post: PostStallParams | None = None) -> tuple[float, float, float]:
    """(CL, CD, Cm about the reference point) at angle of attack ``alpha`` (rad), normalized pitch rate
    ``qhat`` and alpha-dot ``adhat``, elevator and flaperon (rad); ``post``: the full-envelope blend of
    drag and moment (``[post_stall]``). Formulas: module docstring."""
    if post is not None:
        return full_envelope(ca, post, alpha, qhat, adhat, delta_e, delta_a)
    CL = (static_lift(ca, alpha) + ca.CL_q * qhat + ca.CL_alphadot * adhat + ca.CL_delta_e * delta_e
          + ca.CL_delta_a * delta_a)
    clx = linear_lift(ca, alpha) if ca.induced_on == "linear" else CL
    CD = (ca.CD0 + ca.CD_alpha * alpha + ca.k_induced * clx * clx + ca.CD_q * qhat + ca.CD_delta_e * abs(delta_e)
          + ca.CD_delta_a * abs(delta_a))
    Cm = (ca.Cm0 + ca.Cm_alpha * alpha + ca.Cm_q * qhat + ca.Cm_alphadot * adhat + ca.Cm_delta_e * delta_e
          + ca.Cm_delta_a * delta_a)
    return CL, CD, Cm


def full_envelope(ca: CoefficientAero, post: PostStallParams, alpha: float, qhat: float = 0.0, adhat: float = 0.0,
                  delta_e: float = 0.0, delta_a: float = 0.0) -> tuple[float, float, float]:
    """:func:`coefficients` with drag and moment blended by the same sigmoid (module docstring)."""
    if ca.stall_M is None:
        from ..errors import InputError

        raise InputError("[post_stall] needs the sigmoid of [aerodynamics.stall] (M, alpha0)")
    sig = stall_blend(alpha, ca.stall_M, ca.stall_alpha0)
    lin = linear_lift(ca, alpha)
    clp = flat_plate_lift(alpha)
    s = math.sin(alpha)
    cdp = post.cd_min + (post.cd_max_wing_body - post.cd_min) * s * s
    x_np = -ca.Cm_alpha / ca.CL_alpha if ca.CL_alpha else 0.0
    cmp_ = force_moment(clp, cdp, alpha, x_np + post.cp_travel * (1.0 - math.cos(alpha)), 0.0)
    u = 1.0 - sig
    CL = (u * lin + sig * clp + ca.CL_q * qhat + ca.CL_alphadot * adhat + ca.CL_delta_e * delta_e
          + ca.CL_delta_a * delta_a)
    clx = lin if ca.induced_on == "linear" else u * lin + sig * clp
    CD = (u * (ca.CD0 + ca.CD_alpha * alpha + ca.k_induced * clx * clx) + sig * cdp + ca.CD_q * qhat
          + ca.CD_delta_e * abs(delta_e) + ca.CD_delta_a * abs(delta_a))
    Cm = (u * (ca.Cm0 + ca.Cm_alpha * alpha) + sig * cmp_ + ca.Cm_q * qhat + ca.Cm_alphadot * adhat
          + ca.Cm_delta_e * delta_e + ca.Cm_delta_a * delta_a)
    return CL, CD, Cm


def attached_range(ca: CoefficientAero) -> float | None:
    """|alpha| (rad) up to which the derivative model is its linear, attached-flow self: the sigmoid's
    alpha0 (None without a stall blend: a linear model everywhere, no stated range)."""
    return ca.stall_alpha0 if ca.stall_M is not None else None


def regime(ca: CoefficientAero, alpha: float) -> str:
    """"attached" inside :func:`attached_range`, "post_stall" beyond (the sigmoid's side), "linear" without one."""
    r = attached_range(ca)
    if r is None:
        return "linear"
    return "attached" if abs(alpha) <= r else "post_stall"


def table_rows(ca: CoefficientAero, alphas, post: PostStallParams | None = None) -> list[dict[str, float]]:
    """Static coefficients over a list of angles of attack (rad), for ``perchlink aero coeffs``."""
    out = []
    for a in alphas:
        CL, CD, Cm = coefficients(ca, float(a), post=post)
        sig = stall_blend(float(a), ca.stall_M, ca.stall_alpha0) if ca.stall_M is not None else 0.0
        out.append({"alpha_deg": math.degrees(a), "CL": CL, "CD": CD, "Cm": Cm, "L_over_D": CL / CD if CD else math.nan,
                    "stall_blend": sig, "CL_linear": linear_lift(ca, float(a)), "regime": regime(ca, float(a))})
    return out

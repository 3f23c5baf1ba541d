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
"""

from __future__ import annotations

import math

from ..geometry.aircraft import CoefficientAero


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
                 delta_a: float = 0.0) -> tuple[float, float, float]:
    """(CL, CD, Cm about the reference point) at angle of attack ``alpha`` (rad), normalized pitch rate
    ``qhat`` and alpha-dot ``adhat``, elevator and flaperon (rad). Formulas: module docstring."""
    CL = (static_lift(ca, alpha) + ca.CL_q * qhat + ca.CL_alphadot * adhat + ca.CL_delta_e * delta_e
          + ca.CL_delta_a * delta_a)
    clx = linear_lift(ca, alpha) if ca.induced_on == "linear" else CL
    CD = (ca.CD0 + ca.CD_alpha * alpha + ca.k_induced * clx * clx + ca.CD_q * qhat + ca.CD_delta_e * abs(delta_e)
          + ca.CD_delta_a * abs(delta_a))
    Cm = (ca.Cm0 + ca.Cm_alpha * alpha + ca.Cm_q * qhat + ca.Cm_alphadot * adhat + ca.Cm_delta_e * delta_e
          + ca.Cm_delta_a * delta_a)
    return CL, CD, Cm


def table_rows(ca: CoefficientAero, alphas) -> list[dict[str, float]]:
    """Static coefficients over a list of angles of attack (rad), for ``perchlink aero coeffs``."""
    out = []
    for a in alphas:
        CL, CD, Cm = coefficients(ca, float(a))
        sig = stall_blend(float(a), ca.stall_M, ca.stall_alpha0) if ca.stall_M is not None else 0.0
        out.append({"alpha_deg": math.degrees(a), "CL": CL, "CD": CD, "Cm": Cm, "L_over_D": CL / CD if CD else math.nan,
                    "stall_blend": sig, "CL_linear": linear_lift(ca, float(a))})
    return out

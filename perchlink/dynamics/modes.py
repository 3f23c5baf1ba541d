"""Linear longitudinal modes: the plant matrix of Eq. (17), its eigenvalues, and the named modes.

Eq. (17) is written here in stability axes (x along the trim velocity), where its small-perturbation
form holds exactly; Theta_0 is then the flight-path angle (0 in level trim). State (u/V, alpha, q,
theta), input delta_e. Dimensional derivatives are per unit mass (X, Z) or per unit I_y (M), built
from the table's coefficient slopes and the Datcom rotary derivatives (Nelson, Flight Stability and
Automatic Control, 2nd ed., Table 3.5).

The paper's Eq. (17) prints the (3, 2) entry as M_a + V Z_u M_ad/(V - Z_ad); substituting the alpha
row into q' = ... + M_ad alpha' gives M_a + Z_a M_ad/(V - Z_ad), which is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import FlightModel
from .trim import TrimPoint

H_ALPHA = 1e-3  # rad, finite-difference step on the table (multilinear: any step inside a cell is exact)
H_DE = 1e-3


@dataclass(frozen=True)
class Mode:
    name: str  # "short_period", "phugoid", or "real" (an aperiodic root)
    eigenvalues: tuple[complex, ...]
    wn: float  # rad/s (|lambda| for a real root)
    zeta: float  # damping ratio (1 or -1 for a real root)
    period: float  # s, NaN for a real root
    t_half: float  # time to half amplitude (NaN if unstable)
    t_double: float  # time to double amplitude (NaN if stable)

    def as_record(self) -> dict:
        return {"name": self.name, "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
                "wn_rad_s": self.wn, "zeta": self.zeta, "period_s": self.period, "t_half_s": self.t_half,
                "t_double_s": self.t_double}


def stability_derivatives(model: FlightModel, tp: TrimPoint) -> dict[str, float]:
    """Dimensional stability derivatives at a trim point (stability axes; per unit mass / I_y)."""
    cfg = dict(tp.config)
    m, x_cg, z_cg, iy = model.mass(cfg)
    mp = (m, x_cg, z_cg, iy)
    V, a0 = tp.V, tp.alpha
    rho = model.aero_density(0.0)
    S, c = model.S, model.c
    Q = 0.5 * rho * V * V

    def coef(alpha, de):
        k = dict(cfg, delta_e=de)
        return np.array(model.coefficients(alpha, k, mass=mp)[:3])

    c0 = coef(a0, tp.delta_e)
    ca = (coef(a0 + H_ALPHA, tp.delta_e) - coef(a0 - H_ALPHA, tp.delta_e)) / (2 * H_ALPHA)
    cd = (coef(a0, tp.delta_e + H_DE) - coef(a0, tp.delta_e - H_DE)) / (2 * H_DE)
    CL0, CD0, Cm0 = c0
    CLa, CDa, Cma = ca
    CLd, CDd, Cmd = cd
    d = tp.datcom or model.coefficients(a0, cfg, mass=mp)[3]
    k = c / (2 * V)
    return {
        # u: coefficients independent of airspeed, thrust constant with airspeed
        "X_u": -rho * V * S * CD0 / m,
        "Z_u": -rho * V * S * CL0 / m,
        "M_u": rho * V * S * c * Cm0 / iy,  # Cm0: aerodynamic part, balancing the thrust moment
        # alpha: lift and drag rotate with the wind axes relative to the (body-fixed) stability axes;
        # the thrust is fixed in the body, so it has no alpha derivative there (it enters the trim only)
        "X_alpha": Q * S * (CL0 - CDa) / m,
        "Z_alpha": -Q * S * (CLa + CD0) / m,
        "M_alpha": Q * S * c * Cma / iy,
        "Z_alphadot": -Q * S * d["CL_alphadot"] * k / m,
        "M_alphadot": Q * S * c * d["Cm_alphadot"] * k / iy,
        "Z_q": -Q * S * d["CL_q"] * k / m,
        "M_q": Q * S * c * d["Cm_q"] * k / iy,
        "X_delta_e": -Q * S * CDd / m,
        "Z_delta_e": -Q * S * CLd / m,
        "M_delta_e": Q * S * c * Cmd / iy,
        "CL_alpha": CLa, "Cm_alpha": Cma, "CL_q": d["CL_q"], "Cm_q": d["Cm_q"],
        "CL_alphadot": d["CL_alphadot"], "Cm_alphadot": d["Cm_alphadot"], "V": V, "m": m, "iy": iy,
    }


def plant_matrix(model: FlightModel, tp: TrimPoint) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """(A, B, derivatives) of Eq. (17) at a trim point; state (u/V, alpha, q, theta)."""
    s = stability_derivatives(model, tp)
    g = model.env.g
    V = tp.V
    th0 = tp.gamma  # Theta_0 in stability axes
    den = V - s["Z_alphadot"]
    Mad = s["M_alphadot"]
    A = np.array([
        [s["X_u"], s["X_alpha"] / V, 0.0, -g * math.cos(th0) / V],
        [V * s["Z_u"] / den, s["Z_alpha"] / den, (V + s["Z_q"]) / den, -g * math.sin(th0) / den],
        [V * s["M_u"] + V * s["Z_u"] * Mad / den, s["M_alpha"] + s["Z_alpha"] * Mad / den,
         s["M_q"] + (V + s["Z_q"]) * Mad / den, -Mad * g * math.sin(th0) / den],
        [0.0, 0.0, 1.0, 0.0],
    ])
    B = np.array([[s["X_delta_e"] / V], [s["Z_delta_e"] / den],
                  [s["M_delta_e"] + s["Z_delta_e"] * Mad / den], [0.0]])
    return A, B, s


def _mode(name: str, eig: tuple[complex, ...]) -> Mode:
    lam = eig[0]
    if abs(lam.imag) > 1e-9:
        wn = abs(lam)
        zeta = -lam.real / wn
        period = 2 * math.pi / abs(lam.imag)
    else:
        wn = abs(lam.real)
        zeta = math.copysign(1.0, -lam.real) if lam.real != 0 else 0.0
        period = math.nan
    sigma = lam.real
    t_half = math.log(2) / -sigma if sigma < 0 else math.nan
    t_double = math.log(2) / sigma if sigma > 0 else math.nan
    return Mode(name, eig, wn, zeta, period, t_half, t_double)


def name_modes(eigenvalues: np.ndarray, V: float, g: float = 9.80665) -> list[Mode]:
    """Group eigenvalues into modes and name them.

    Complex pairs: the faster pair is the short period, the slower the phugoid (with one pair only,
    it is the phugoid if its frequency is within a factor 3 of Lanchester's sqrt(2) g/V). Real roots
    are reported as 'real' modes (overdamped), fastest first.
    """
    lams = [complex(e) for e in eigenvalues]
    pairs = sorted({(round(e.real, 12), round(abs(e.imag), 12)) for e in lams if abs(e.imag) > 1e-9},
                   key=lambda p: -math.hypot(*p))
    reals = sorted([e for e in lams if abs(e.imag) <= 1e-9], key=lambda e: -abs(e.real))
    out = []
    w_lanchester = math.sqrt(2) * g / V
    for k, (re, im) in enumerate(pairs):
        eig = (complex(re, im), complex(re, -im))
        if len(pairs) >= 2:
            name = "short_period" if k == 0 else "phugoid" if k == 1 else "oscillatory"
        else:
            name = "phugoid" if math.hypot(re, im) < 3 * w_lanchester else "short_period"
        out.append(_mode(name, eig))
    for e in reals:
        out.append(_mode("real", (complex(e.real, 0.0),)))
    return out


def linear_modes(model: FlightModel, tp: TrimPoint) -> tuple[list[Mode], np.ndarray]:
    """The named modes at a trim point and the plant matrix they came from."""
    A, _, _ = plant_matrix(model, tp)
    return name_modes(np.linalg.eigvals(A), tp.V, model.env.g), A


def mode_records(model: FlightModel, points, with_matrix: bool = False) -> list[dict]:
    """One record per trim point (``perchlink modes --json``, the report's eigenvalue figures): the
    trim alpha (deg), the trim record, the named modes (none for an untrimmable point) and, with
    ``with_matrix``, the plant matrix."""
    out = []
    for tp in points:
        tr = tp.as_record()
        # status and out_of_table repeated at the top: modes from aerodynamics outside the table say so
        rec = {"alpha_deg": math.degrees(tp.alpha), "status": tr["status"], "out_of_table": tr["out_of_table"],
               "trim": tr, "modes": []}
        if tp.trimmable:
            modes, A = linear_modes(model, tp)
            rec["modes"] = [m.as_record() for m in modes]
            if with_matrix:
                rec["plant_matrix"] = A.tolist()
        out.append(rec)
    return out


def lanchester_period(V: float, g: float = 9.80665) -> float:
    """Phugoid period estimate pi sqrt(2) V / g (Lanchester)."""
    return math.pi * math.sqrt(2) * V / g


def phugoid_approx(s: dict[str, float], g: float = 9.80665) -> np.ndarray:
    """Phugoid roots with alpha held quasi-static by the pitch balance (M_u u + M_alpha alpha + M_q q = 0).

    Lanchester's pi sqrt(2) V/g assumes alpha constant. With alpha = -(M_u u + M_q q)/M_alpha, the alpha
    row gives q = -Z_u' u / V_eff with Z_u' = Z_u - Z_alpha M_u / M_alpha and V_eff = V + Z_q -
    Z_alpha M_q / M_alpha, and the (u, theta) pair lambda^2 - X_u lambda - g Z_u' / V_eff = 0. On light
    aircraft with long tail arms the term Z_alpha M_q / M_alpha is comparable to V and stretches the period
    well beyond Lanchester's. M_u (speed stability) is not zero when the aerodynamic Cm0 balances a thrust
    line off the cg: the thrust moment stays fixed while the aerodynamic one grows as V^2.

    What it neglects (the pitch inertia and alpha-dot in the fast rows) changes the frequency at second
    order in the separation r = wn_phugoid / wn_short_period: measured against Eq. (17)'s exact roots on
    two ARES-C airframes, seven cg positions and alpha 0..8 deg, |error| <= 0.25 r^2 while the short
    period is a complex pair (tests/test_dynamics.py); it grows as the short period splits.
    """
    v_eff = s["V"] + s["Z_q"] - s["Z_alpha"] * s["M_q"] / s["M_alpha"]
    z_u = s["Z_u"] - s["Z_alpha"] * s["M_u"] / s["M_alpha"]
    return np.roots([1.0, -s["X_u"], -g * z_u / v_eff])


def short_period_approx(s: dict[str, float]) -> np.ndarray:
    """Roots of lambda^2 - (M_q + M_ad + Z_a/V) lambda + (Z_a M_q / V - M_a) = 0 (Nelson 4.3)."""
    V = s["V"]
    b = -(s["M_q"] + s["M_alphadot"] + s["Z_alpha"] / V)
    c = s["Z_alpha"] * s["M_q"] / V - s["M_alpha"]
    return np.roots([1.0, b, c])

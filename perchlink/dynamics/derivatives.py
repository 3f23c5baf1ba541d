"""Dynamic derivatives by the USAF Datcom methods, from the static lifting-line table.

Per-radian derivatives on S and c_bar, q_hat = q c/(2V), moments about the cg. The configuration
enters through the table's slopes (tail lift slope, downwash gradient, wing lift slope and
aerodynamic centre, all read off the lifting-line solution) and through the tail arm, which the
boom angle shortens; the paper attributes the perch maneuver's lower damping to that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Slope channels added to the database grid by :func:`derived_channels`.
SLOPES = ("a_t", "deps_dalpha", "CLa_wb", "xac_wb")
#: Datcom's empirical correction on the wing's pitch damping (Datcom 7.1.1.2).
K_WING_CMQ = 0.7


@dataclass(frozen=True)
class DatcomGeometry:
    """Planform constants the Datcom wing formulas need."""

    c: float  # c_bar
    x_ref: float  # table moment reference (geometry frame, x aft)
    aspect: float  # A = b^2/S of the wing-body
    sweep_qc: float  # quarter-chord sweep of the outer wing, rad
    cl_alpha_section: float  # mean section lift slope, per rad

    @property
    def wing(self) -> tuple[float, float, float, float]:
        return wing_constants(self.cl_alpha_section, self.aspect, self.sweep_qc)

    @staticmethod
    def from_aircraft(aircraft) -> "DatcomGeometry":
        ref = aircraft.reference
        wings = [s for s in aircraft.surfaces if s.component == "wing_body"]
        outer = max(wings, key=lambda s: s.stations[-1].y - s.stations[0].y)
        r, t = outer.stations[0], outer.stations[-1]
        sweep = math.atan2(t.x_qc - r.x_qc, t.y - r.y)
        slopes = []
        for s in wings:
            for st in s.stations:
                slopes.append(aircraft.polar(st.airfoil).linear_fit(ref.speed * st.chord / 1.46e-5)[0])
        return DatcomGeometry(ref.chord, ref.x, ref.span ** 2 / ref.area, sweep, float(np.mean(slopes)))


def derived_channels(db, x_ref: float, c: float):
    """The database with the Datcom input slopes added as channels on the same grid.

    a_t         d(tail CL)/d(tail incidence), on S: a_t * eta_t * S_t / S of the textbooks
    deps_dalpha d(epsilon)/d(alpha) at the tail, from the lifting-line downwash channel
    CLa_wb      wing-body lift slope
    xac_wb      wing-body aerodynamic centre, geometry frame x (from dCm/dCL about the reference)
    Slopes are central differences along the grid axes (one-sided at the edges).
    """
    if all(n in db.names for n in SLOPES):
        return db
    names = list(db.names)
    v = db.values
    ax = list(db.axes)
    ia, it = ax.index("alpha"), ax.index("tail_incidence")
    grid_a, grid_t = db.axes["alpha"], db.axes["tail_incidence"]

    def ch(n):
        return v[..., names.index(n)]

    a_t = np.gradient(ch("tail.CL"), grid_t, axis=it)
    deps = np.gradient(ch("eps"), grid_a, axis=ia)
    cla = np.gradient(ch("wing_body.CL"), grid_a, axis=ia)
    cma = np.gradient(ch("wing_body.Cm"), grid_a, axis=ia)
    with np.errstate(divide="ignore", invalid="ignore"):
        xac = x_ref - c * np.where(np.abs(cla) > 1e-6, cma / cla, 0.0)
    extra = np.stack([a_t, deps, cla, xac], axis=-1)
    return db.with_channels(list(SLOPES), extra)


def wing_constants(cl_alpha_section: float, aspect: float, sweep: float) -> tuple[float, float, float, float]:
    """Configuration-independent factors of Datcom 7.1.1.2's wing Cm_q (see :func:`rotary_terms`)."""
    cL = math.cos(sweep)
    return (-K_WING_CMQ * cl_alpha_section * cL, aspect, aspect + 2.0 * cL,
            aspect ** 3 * math.tan(sweep) ** 2 / (24.0 * (aspect + 6.0 * cL)) + 0.125)


def rotary_terms(a_t: float, cla_w: float, xbar_c: float, lc: float, wing: tuple[float, float, float, float]
                 ) -> tuple[float, float, float, float]:
    """(CL_q tail, Cm_q tail, CL_q wing, Cm_q wing), per rad, about the cg; plain floats (this runs in
    the ODE right-hand side).

    Tail (Datcom 7.4.4.1; Roskam Part VI 10.2.4-10.2.7), ``a_t`` the tail lift slope referred to the
    wing area S (a_t,own eta_t S_t / S, so that V_H a_t,own eta_t = (l_t/c) a_t), ``lc = l_t / c``:
        CL_q = 2 a_t (l_t/c),  Cm_q = -2 a_t (l_t/c)^2.
    Wing at M ~ 0, ``xbar_c`` = x_bar / c from the cg to the wing ac, positive aft:
        Datcom 7.1.1.1  CL_q = (1/2 + 2 x_bar/c) CL_alpha,w
        Datcom 7.1.1.2  Cm_q = -K cl_alpha cos(L) { A [2 (x_bar/c)^2 + x_bar/(2c)] / (A + 2 cos L)
                                                  + A^3 tan^2(L) / [24 (A + 6 cos L)] + 1/8 }
    with the bracket's configuration-independent factors from :func:`wing_constants`.
    The alpha-dot terms (Datcom 7.4.4.3) are the tail's q terms times d(epsilon)/d(alpha).
    """
    clq_t = 2.0 * a_t * lc
    k1, A, wd, k3 = wing
    return (clq_t, -clq_t * lc, (0.5 + 2.0 * xbar_c) * cla_w,
            k1 * (A * (2.0 * xbar_c * xbar_c + 0.5 * xbar_c) / wd + k3))


def tail_terms(a_t: float, l_t: float, c: float, deps_dalpha: float) -> dict[str, float]:
    """Tail contributions as a dict (textbook form of :func:`rotary_terms`' tail part)."""
    clq, cmq, _, _ = rotary_terms(a_t, 0.0, 0.0, l_t / c, (0.0, 1.0, 1.0, 0.0))
    return {"CL_q": clq, "Cm_q": cmq, "CL_alphadot": clq * deps_dalpha, "Cm_alphadot": cmq * deps_dalpha}


def wing_terms(cla_w: float, cl_alpha_section: float, aspect: float, sweep: float, xbar_c: float
               ) -> dict[str, float]:
    """Wing contributions as a dict (textbook form of :func:`rotary_terms`' wing part)."""
    _, _, clq, cmq = rotary_terms(0.0, cla_w, xbar_c, 0.0, wing_constants(cl_alpha_section, aspect, sweep))
    return {"CL_q": clq, "Cm_q": cmq}


def datcom_derivatives(v, i: dict[str, int], g: DatcomGeometry, x_cg: float, l_t: float) -> dict[str, float]:
    """Whole-aircraft CL_q, Cm_q, CL_alphadot, Cm_alphadot (per rad, about the cg) for one looked-up
    table row ``v`` (channel indices ``i``), cg ``x_cg`` and tail arm ``l_t`` (geometry frame)."""
    deps = float(v[i["deps_dalpha"]])
    cla = float(v[i["CLa_wb"]])
    a_t = float(v[i["a_t"]])
    xbar_c = (float(v[i["xac_wb"]]) - x_cg) / g.c
    clq_t, cmq_t, clq_w, cmq_w = rotary_terms(a_t, cla, xbar_c, l_t / g.c, g.wing)
    return {"CL_q": clq_t + clq_w, "Cm_q": cmq_t + cmq_w, "CL_alphadot": clq_t * deps, "Cm_alphadot": cmq_t * deps,
            "CL_q_tail": clq_t, "Cm_q_tail": cmq_t, "CL_q_wing": clq_w, "Cm_q_wing": cmq_w,
            "deps_dalpha": deps, "a_t": a_t, "l_t": l_t, "x_bar": xbar_c * g.c, "CL_alpha_wb": cla}

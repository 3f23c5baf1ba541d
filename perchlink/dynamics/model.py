"""The aerodynamic and mass model of one aircraft: table look-ups plus Datcom dynamic derivatives.

This is the single force model that trim, the linear modes, the batch simulator, the SITL and the
log comparison all use. Coefficients are on the reference area S and chord c_bar; moments are
transferred from the table's reference point to the configuration's cg.

Coefficients do not depend on airspeed (low Mach, one Reynolds number per strip); thrust is
``throttle * max_thrust`` along the thrust line, independent of airspeed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.aircraft import Aircraft, mass_properties, tail_incidence, tail_pivot
from .derivatives import DatcomGeometry, datcom_derivatives, derived_channels
from .environment import Environment

#: Actuator order used in state vectors and actuator arrays.
ACTUATORS = ("iota", "theta_b", "theta_t", "delta_e", "delta_a", "throttle")
#: Rigid-body state order (Eqs. 5-10): body velocities, pitch rate, pitch angle, earth position.
STATE = ("u", "w", "q", "theta", "x", "z")


@dataclass(frozen=True)
class Loads:
    """Aerodynamic and propulsive loads at one instant (body axes about the cg, SI)."""

    V: float
    alpha: float
    CL: float
    CD: float
    Cm: float  # about the cg, aerodynamic only
    fx: float  # total body-axis force without gravity
    fz: float
    my: float  # total pitching moment about the cg
    thrust: float
    qbar: float


class FlightModel:
    """Aircraft + aerodynamic database + environment, evaluated as plain functions of the state.

    ``db`` is a :class:`perchlink.aero.database.AeroDatabase`; the Datcom slopes are derived from it
    once, here, and looked up together with the static coefficients in one call.
    """

    def __init__(self, aircraft: Aircraft, db, env: Environment | None = None, *, drag_scale: float = 1.0):
        self.aircraft = aircraft
        self.drag_scale = drag_scale  # what-if knob (and the energy check): 0 removes all drag
        self.db = db
        self.env = env or Environment()
        ref = aircraft.reference
        self.S, self.c, self.b = ref.area, ref.chord, ref.span
        self.x_ref, self.z_ref = ref.x, ref.z
        self.geom = DatcomGeometry.from_aircraft(aircraft)
        self._cd_parasite = aircraft.parasite_drag_area / ref.area
        self.table = derived_channels(db, ref.x, ref.chord)  # static + Datcom slope channels on the database grid
        names = list(self.table.names)
        self._i = {n: names.index(n) for n in names}
        self._k = [self._i[n] for n in ("wing_body.CL", "tail.CL", "wing_body.CD", "tail.CD", "wing_body.Cm",
                                        "tail.Cm")]
        tail = [s for s in aircraft.surfaces if s.component == "tail"]
        if tail:
            st = tail[0].stations
            self._tail_ac = (float(np.mean([s.x_qc for s in st])), float(np.mean([s.z for s in st])))
        else:
            self._tail_ac = None
        p = aircraft.propulsion
        self._prop = (p.max_thrust, p.x, p.z, p.angle)

    # ------------------------------------------------------------------ pieces
    def mass(self, config: dict[str, float]) -> tuple[float, float, float, float]:
        return mass_properties(self.aircraft, config)

    def iy_rate(self, config: dict[str, float], rates: dict[str, float]) -> float:
        """dI_y/dt from the configuration's rate of change (Eq. 3's dI/dt term)."""
        rb, rt = rates.get("theta_b", 0.0), rates.get("theta_t", 0.0)
        if rb == 0.0 and rt == 0.0:  # only the boom and the tail move mass
            return 0.0
        h = 1e-4
        tb, tt = config.get("theta_b", 0.0), config.get("theta_t", 0.0)
        ip = self.mass({"theta_b": tb + h * rb, "theta_t": tt + h * rt})[3]
        im = self.mass({"theta_b": tb - h * rb, "theta_t": tt - h * rt})[3]
        return (ip - im) / (2 * h)

    def tail_arm(self, config: dict[str, float], x_cg: float) -> float:
        """Horizontal distance from the cg to the tail's quarter-chord centre (m, tail aft positive)."""
        if self._tail_ac is None:
            return 0.0
        px, _ = tail_pivot(self.aircraft, config)
        return px + self._tail_ac[0] - x_cg

    def lookup(self, alpha: float, config: dict[str, float]) -> np.ndarray:
        return self.table.lookup(alpha, config.get("iota", 0.0), config.get("theta_b", 0.0),
                                 tail_incidence(config), config.get("delta_a", 0.0), config.get("delta_e", 0.0))

    def coefficients(self, alpha: float, config: dict[str, float], qhat: float = 0.0, adhat: float = 0.0,
                     mass: tuple[float, float, float, float] | None = None) -> tuple[float, float, float, dict]:
        """(CL, CD, Cm about the cg, aux) at angle of attack ``alpha`` and the normalized rates
        ``qhat = q c/(2V)``, ``adhat = alphadot c/(2V)``. ``aux`` carries the Datcom derivatives."""
        mp = mass or self.mass(config)
        CL, CD, cm_cg, d = self._coefficients(alpha, config, mp)
        CL += d["CL_q"] * qhat + d["CL_alphadot"] * adhat
        cm_cg += d["Cm_q"] * qhat + d["Cm_alphadot"] * adhat
        return CL, CD, cm_cg, d

    def _coefficients(self, alpha: float, config: dict[str, float], mp) -> tuple[float, float, float, dict]:
        """Static CL, CD, Cm about the cg and the Datcom derivatives: one table look-up, floats only."""
        _, x_cg, z_cg, _ = mp
        v = self.lookup(alpha, config).tolist()
        k = self._k
        CL = v[k[0]] + v[k[1]]
        CD = (v[k[2]] + v[k[3]] + self._cd_parasite) * self.drag_scale
        cm_ref = v[k[4]] + v[k[5]]
        # Transfer from the table's reference point to the cg (body axes, x forward, z down).
        ca, sa = math.cos(alpha), math.sin(alpha)
        cx, cz = CL * sa - CD * ca, -CL * ca - CD * sa
        dx, dz = -(self.x_ref - x_cg) / self.c, -(self.z_ref - z_cg) / self.c
        cm_cg = cm_ref + dz * cx - dx * cz
        d = datcom_derivatives(v, self._i, self.geom, x_cg, self.tail_arm(config, x_cg))
        return CL, CD, cm_cg, d

    # ------------------------------------------------------------------ Eqs. (5)-(10)
    def derivatives(self, t: float, y, act: np.ndarray, act_rate: np.ndarray) -> tuple[np.ndarray, Loads]:
        """Right-hand side of Eqs. (5)-(10) with time-varying I_y and configuration-dependent cg.

        ``y`` = (u, w, q, theta, x, z); ``act`` and ``act_rate`` follow :data:`ACTUATORS`.
        The alpha-dot terms make the equations implicit in alpha-dot; they are linear in it, so it is
        solved for exactly rather than lagged.
        """
        u, w, q, theta, _, z = y.tolist() if isinstance(y, np.ndarray) else (float(v) for v in y)
        config = dict(zip(ACTUATORS, act.tolist() if isinstance(act, np.ndarray) else act))
        rates = dict(zip(ACTUATORS, act_rate.tolist() if isinstance(act_rate, np.ndarray) else act_rate))
        env = self.env
        g = env.g
        st, ct = math.sin(theta), math.cos(theta)
        wx, wz = env.wind(t)
        ua = u - (wx * ct - wz * st)
        wa = w - (wx * st + wz * ct)
        V = math.hypot(ua, wa)
        if V < 1e-3:
            raise FloatingPointError("airspeed fell to zero: the model is not valid at rest")
        alpha = math.atan2(wa, ua)
        rho = env.density(z)
        qbar = 0.5 * rho * V * V
        mp = self.mass(config)
        m, x_cg, z_cg, iy = mp
        qhat = q * self.c / (2 * V)
        CL, CD, Cm, d = self._coefficients(alpha, config, mp)
        CL += d["CL_q"] * qhat
        Cm += d["Cm_q"] * qhat
        sa, ca = math.sin(alpha), math.cos(alpha)
        L, D = qbar * self.S * CL, qbar * self.S * CD
        tmax, xp, zp, eps_t = self._prop
        T = config["throttle"] * tmax
        tx, tz = T * math.cos(eps_t), -T * math.sin(eps_t)
        fx = tx + L * sa - D * ca
        fz = tz - L * ca - D * sa
        rpx, rpz = -(xp - x_cg), -(zp - z_cg)
        my = qbar * self.S * self.c * Cm + rpz * tx - rpx * tz
        udot0 = fx / m - w * q - g * st  # Eq. (5), dm/dt = 0 (electric)
        wdot0 = fz / m + u * q + g * ct  # Eq. (6)
        # Alpha-dot lift and moment (Datcom), solved implicitly.
        k = qbar * self.S * d["CL_alphadot"] * self.c / (2 * V)
        adot = ((ua * wdot0 - wa * udot0) / (V * V)) / (1.0 + k / (m * V))
        dl = k * adot
        udot, wdot = udot0 + dl * sa / m, wdot0 - dl * ca / m
        fx += dl * sa
        fz -= dl * ca
        my += qbar * self.S * self.c * d["Cm_alphadot"] * adot * self.c / (2 * V)
        qdot = (my - self.iy_rate(config, rates) * q) / iy  # Eq. (9)
        dy = np.array([udot, wdot, qdot, q,  # Eq. (10): theta_dot = q
                       u * ct + w * st,  # Eq. (7)
                       -u * st + w * ct])  # Eq. (8)
        return dy, Loads(V, alpha, CL + d["CL_alphadot"] * adot * self.c / (2 * V), CD, Cm, fx, fz, my, T, qbar)

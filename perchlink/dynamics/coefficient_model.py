"""The flight model of an aircraft given by stability derivatives (``[aerodynamics] model = "coefficients"``).

:class:`CoefficientFlightModel` has the interface of :class:`~perchlink.dynamics.model.FlightModel`
(``coefficients``, ``rhs``, ``_rhs``, ``derivatives``, ``mass``, ``S``, ``c``, ``_prop``,
``aircraft.actuators``, ``env``, ``aero_density``), so trim, the linear modes, the batch simulator,
FlightCore (SITL, replay) and compare use it unchanged. The aerodynamics are
:func:`perchlink.aero.coefficients.coefficients`; there is no aero database (``db`` is None).

Rigid body: the same longitudinal Eqs. (5)-(10) as ``FlightModel._rhs`` (body axes about the cg,
alpha-dot terms solved implicitly, moments transferred from the table's reference point to the cg),
with a constant mass, cg and I_y (the morph actuators are held at 0).

Dynamic pressure (``CoefficientAero.dynamic_pressure``):

* ``"tas"`` (textbook): qbar = 0.5 rho V^2, q_hat = q c/(2V), V the true airspeed;
* ``"eas"`` (ArduPilot's SIM_Plane): qbar = 0.5 rho EAS^2 and q_hat = q c/(2 EAS) with
  EAS = V sqrt(rho/rho0), rho0 = 1.225 kg/m^3: the density enters twice. :meth:`aero_density` is the
  density that multiplies 0.5 V^2 (rho^2/rho0), :meth:`rate_scale` the factor on q c/(2V) (rho0/rho)^0.5.
"""

from __future__ import annotations

import math

import numpy as np

from ..aero.coefficients import attached_range
from ..aero.coefficients import coefficients as aero_coefficients
from ..aero.post_stall import read_coefficient_params
from ..errors import InputError
from ..geometry.aircraft import Aircraft, mass_properties
from .environment import RHO0, Environment
from .model import Loads, _floats


class CoefficientFlightModel:
    """Aircraft given by derivatives + environment, evaluated as plain functions of the state."""

    #: The entries of ``act_rate`` the right-hand side reads: none (nothing moves mass).
    act_rate_used = ()
    #: Ground and perch contact (perchlink.dynamics.contact), as FlightModel.contact; None: free flight.
    #: Its moments act on this model's I_y (ArduPilot's planes: 1, its convention for the aerodynamics).
    contact = None

    def __init__(self, aircraft: Aircraft, env: Environment | None = None, *, drag_scale: float = 1.0):
        if not aircraft.is_coefficient or aircraft.coefficients is None:
            raise InputError("not a coefficient aircraft ([aerodynamics] model = \"coefficients\")",
                             file=aircraft.source)
        self.aircraft = aircraft
        self.ca = aircraft.coefficients
        self.drag_scale = drag_scale
        self.db = None  # no aero database: the derivatives are the model
        self.env = env or Environment()
        ref = aircraft.reference
        self.S, self.c, self.b = ref.area, ref.chord, ref.span
        self.x_ref, self.z_ref = ref.x, ref.z
        p = aircraft.propulsion
        self._prop = (p.max_thrust, p.x, p.z, p.angle)
        self._cos_eps, self._sin_eps = math.cos(p.angle), math.sin(p.angle)
        self._mp = mass_properties(aircraft, {})  # constant: nothing moves mass
        self._eas = self.ca.dynamic_pressure == "eas"
        self._env_seen = None
        self._rho = None
        self.post_stall = read_coefficient_params(aircraft)  # [post_stall]: None = ArduPilot's lift-only blend
        if self.post_stall is not None and self.ca.stall_M is None:
            raise InputError("[post_stall] needs the sigmoid of [aerodynamics.stall] (M, alpha0_rad)",
                             file=aircraft.source, field="post_stall")

    def envelope(self, alpha: float, config: dict[str, float]) -> dict[str, dict]:
        """As :meth:`FlightModel.envelope`: {} inside the attached range |alpha| <= alpha0 of the sigmoid,
        else the alpha record (``table_deg`` is that attached range; treatment ``"post_stall"``)."""
        r = attached_range(self.ca)
        if r is None or abs(alpha) <= r + 1e-9:
            return {}
        edge = r if alpha > 0 else -r
        full = self.post_stall is not None
        return {"alpha": {"value_deg": math.degrees(alpha), "table_deg": [-math.degrees(r), math.degrees(r)],
                          "beyond_deg": math.degrees(alpha - edge), "treatment": "post_stall",
                          "model": ("Beard-McLain sigmoid blend of lift, drag and moment into the flat plate" if full
                                    else "Beard-McLain sigmoid on the lift only (ArduPilot's form): drag and "
                                         "moment are the linear model extrapolated")}}

    # ------------------------------------------------------------------ pieces
    def mass(self, config: dict[str, float]) -> tuple[float, float, float, float]:
        return self._mp

    def iy_rate(self, config: dict[str, float], rates: dict[str, float]) -> float:
        return 0.0

    def tail_arm(self, config: dict[str, float], x_cg: float) -> float:
        return 0.0

    def aero_density(self, z: float = 0.0) -> float:
        """The density that multiplies 0.5 V^2 S (V true airspeed) in the aerodynamic forces."""
        rho = self.env.density(z)
        return rho * rho / RHO0 if self._eas else rho

    def rate_scale(self, z: float = 0.0) -> float:
        """Factor from q c/(2V) (V true airspeed) to the table's q_hat: sqrt(rho0/rho) for EAS, else 1."""
        return math.sqrt(RHO0 / self.env.density(z)) if self._eas else 1.0

    def _static(self, CL: float, CD: float, cm_ref: float, alpha: float, x_cg: float, z_cg: float) -> float:
        """Cm about the cg from the reference point's: the aerodynamic force acting at the reference point
        (body axes x forward, z down; the transfer of ``FlightModel._static``)."""
        ca, sa = math.cos(alpha), math.sin(alpha)
        cx, cz = CL * sa - CD * ca, -CL * ca - CD * sa
        dx, dz = -(self.x_ref - x_cg) / self.c, -(self.z_ref - z_cg) / self.c
        return cm_ref + dz * cx - dx * cz

    def coefficients(self, alpha: float, config: dict[str, float], qhat: float = 0.0, adhat: float = 0.0,
                     mass: tuple[float, float, float, float] | None = None) -> tuple[float, float, float, dict]:
        """(CL, CD, Cm about the cg, aux) at ``alpha`` and ``qhat = q c/(2V)``, ``adhat = alphadot c/(2V)``
        (V the true airspeed; the EAS convention's factor is applied at the environment's altitude).
        ``aux`` carries the rotary derivatives per q c/(2V), as the Datcom ones of ``FlightModel``."""
        _, x_cg, z_cg, _ = mass or self._mp
        k = self.rate_scale(0.0)
        de, da = config.get("delta_e", 0.0), config.get("delta_a", 0.0)
        CL, CD, cm_ref = aero_coefficients(self.ca, alpha, qhat * k, adhat * k, de, da, self.post_stall)
        CD *= self.drag_scale
        cm_cg = self._static(CL, CD, cm_ref, alpha, x_cg, z_cg)
        ca = self.ca
        d = {"CL_q": ca.CL_q * k, "Cm_q": ca.Cm_q * k, "CL_alphadot": ca.CL_alphadot * k,
             "Cm_alphadot": ca.Cm_alphadot * k, "rate_scale": k}
        return CL, CD, cm_cg, d

    # ------------------------------------------------------------------ Eqs. (5)-(10)
    def derivatives(self, t: float, y, act: np.ndarray, act_rate: np.ndarray) -> tuple[np.ndarray, Loads]:
        """Right-hand side of Eqs. (5)-(10); ``y`` = (u, w, q, theta, x, z), ``act`` per ACTUATORS."""
        dy, loads = self._rhs(t, _floats(y), _floats(act), _floats(act_rate), True)
        return np.array(dy), loads

    def rhs(self, t: float, y, act, act_rate) -> list[float]:
        """:meth:`derivatives` without the loads, on plain floats (what the integrators call)."""
        return self._rhs(t, y, act, act_rate, False)[0]

    def _rhs(self, t: float, y, act, act_rate, want_loads: bool) -> tuple[list[float], Loads | None]:
        u, w, q, theta, _, z = y
        _, _, _, de, da, throttle = act
        # The air-relative preamble is FlightModel._rhs's, written out again on purpose: shared through a
        # helper it cost 7 % per evaluation (measured), on the path every integrator and the SITL run.
        env = self.env
        if env is not self._env_seen:
            self._env_seen = env
            self._still = env.wind_x == 0.0 and env.wind_z == 0.0 and not env.gusts
            self._rho = env.density(0.0) if env.constant_density else None
        g = env.g
        st, ct = math.sin(theta), math.cos(theta)
        if self._still:
            ua, wa = u, w
        else:
            wx, wz = env.wind(t)
            ua = u - (wx * ct - wz * st)
            wa = w - (wx * st + wz * ct)
        V = math.hypot(ua, wa)
        if V < 1e-3:
            if self.contact is None:
                raise FloatingPointError("airspeed fell to zero: the model is not valid at rest")
            V = 1e-3  # at rest on the gear or the perch (FlightModel._rhs)
        alpha = math.atan2(wa, ua)
        rho = self._rho if self._rho is not None else env.density(z)
        if self._eas:
            sig = rho / RHO0
            qbar, Vq = 0.5 * rho * sig * V * V, V * math.sqrt(sig)  # 0.5 rho EAS^2; q_hat on EAS
        else:
            qbar, Vq = 0.5 * rho * V * V, V
        m, x_cg, z_cg, iy = self._mp
        c = self.c
        ca = self.ca
        qhat = q * c / (2 * Vq)
        CL, CD, cm_ref = aero_coefficients(ca, alpha, qhat, 0.0, de, da, self.post_stall)
        CD *= self.drag_scale
        Cm = self._static(CL, CD, cm_ref, alpha, x_cg, z_cg)
        sa, ca_ = math.sin(alpha), math.cos(alpha)
        qS = qbar * self.S
        L, D = qS * CL, qS * CD
        tmax, xp, zp, _ = self._prop
        T = throttle * tmax
        tx, tz = T * self._cos_eps, -T * self._sin_eps
        fx = tx + L * sa - D * ca_
        fz = tz - L * ca_ - D * sa
        rpx, rpz = -(xp - x_cg), -(zp - z_cg)
        my = qS * c * Cm + rpz * tx - rpx * tz
        if self.contact is not None and z >= self.contact.z_active:  # ground, perch: as FlightModel._rhs
            fx, fz, my = self.contact.loads(t, y, 0.0, 0.0, self._mp, fx, fz, my)
        udot0 = fx / m - w * q - g * st  # Eq. (5)
        wdot0 = fz / m + u * q + g * ct  # Eq. (6)
        # Alpha-dot lift and moment, linear in alpha-dot: solved exactly (as FlightModel).
        kad = qS * ca.CL_alphadot * c / (2 * Vq)
        adot = ((ua * wdot0 - wa * udot0) / (V * V)) / (1.0 + kad / (m * V))
        dl = kad * adot
        udot, wdot = udot0 + dl * sa / m, wdot0 - dl * ca_ / m
        my += qS * c * ca.Cm_alphadot * adot * c / (2 * Vq)
        qdot = my / iy  # Eq. (9); ArduPilot: I_y = 1, the moment is the angular acceleration
        dy = [udot, wdot, qdot, q, u * ct + w * st, -u * st + w * ct]
        if not want_loads:
            return dy, None
        fx += dl * sa
        fz -= dl * ca_
        cm_tot = Cm + ca.Cm_alphadot * adot * c / (2 * Vq)
        return dy, Loads(V, alpha, CL + ca.CL_alphadot * adot * c / (2 * Vq), CD, cm_tot, fx, fz, my, T, qbar)

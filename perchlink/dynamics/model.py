"""The aerodynamic and mass model of one aircraft: table look-ups plus Datcom dynamic derivatives.

This is the single force model that trim, the linear modes, the batch simulator, the SITL and the
log comparison all use. Coefficients are on the reference area S and chord c_bar; moments are
transferred from the table's reference point to the configuration's cg.

Coefficients do not depend on airspeed (low Mach, one Reynolds number per strip); thrust is
``throttle * max_thrust`` along the thrust line, independent of airspeed.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from ..aero.post_stall import FullEnvelope, read_params, wrap
from ..geometry.aircraft import Aircraft, mass_properties, tail_incidence, tail_pivot
from .derivatives import DatcomGeometry, datcom_derivatives, derived_channels
from .environment import Environment

#: Actuator order used in state vectors and actuator arrays.
ACTUATORS = ("iota", "theta_b", "theta_t", "delta_e", "delta_a", "throttle")
#: Rigid-body state order (Eqs. 5-10): body velocities, pitch rate, pitch angle, earth position.
STATE = ("u", "w", "q", "theta", "x", "z")
#: The table channels the right-hand side reads, each group summed (:meth:`FlightModel.rhs_values`): CL, CD,
#: Cm about the table's reference point (wing-body + tail), a_t, deps/dalpha, CLa_wb, xac_wb.
RHS_CHANNELS = (("wing_body.CL", "tail.CL"), ("wing_body.CD", "tail.CD"), ("wing_body.Cm", "tail.Cm"), ("a_t",),
                ("deps_dalpha",), ("CLa_wb",), ("xac_wb",))
_RHS_VALUES: dict = {}  # id(table) -> (table, rhs_values array)
#: How many of its last evaluations FlightModel.coefficients remembers (a trim's repeats are ~12 calls apart).
_COEF_MEMO = 16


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

    #: The entries of ``act_rate`` the right-hand side reads (theta_b, theta_t: the actuators that move
    #: mass, Eq. 3's dI_y/dt). Two evaluations whose other arguments agree and whose rates agree here are
    #: the same evaluation (FlightCore reuses its end-of-step one as the next step's first stage).
    act_rate_used = (1, 2)
    #: Ground and perch contact (a :class:`perchlink.dynamics.contact.Contact`), set by the simulation layer
    #: for a scenario; None: free flight, and the right-hand side pays one attribute test for it.
    contact = None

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
        self._cos_eps, self._sin_eps = math.cos(p.angle), math.sin(p.angle)
        self._kd = [self._i[n] for n in ("a_t", "deps_dalpha", "CLa_wb", "xac_wb")]
        self._wing_k = self.geom.wing  # Datcom 7.1.1.2's configuration-independent factors
        k1, A, wd, k3 = self._wing_k
        self._kq, self._k1k3 = k1 * A / wd, k1 * k3  # the wing's Cm_q, collected (rhs_many)
        self._shape_key: tuple[float, float] | None = None
        self._shape_val = None
        self._env_seen = None
        self._still, self._rho = False, None
        # Full envelope (perchlink.aero.post_stall): beyond the table's alpha edges the flight model uses
        # the post-stall blend; [post_stall] enabled = false keeps the table's clamped (flagged) edge.
        ax = self.table.axes["alpha"]
        self._alpha_edges = (float(ax[0]), float(ax[-1]))
        ps = read_params(aircraft)
        self.post_stall = (FullEnvelope(aircraft, self.table.names, self._alpha_edges, ps)
                           if ps.enabled and len(ax) > 1 else None)
        if self.post_stall is None:
            self._a_lo, self._a_hi = -math.inf, math.inf  # the table clamps, counts and warns
        else:
            self._a_lo, self._a_hi = self._alpha_edges[0] - 1e-9, self._alpha_edges[1] + 1e-9
        self.post_stall_calls = 0  # look-ups answered by the post-stall model (trial stages included)
        self._pivot_key, self._pivot = None, (0.0, 0.0)
        self._arm_key, self._arm_px = None, 0.0  # tail_arm's pivot x of the last boom angle
        self._coef_memo = None  # coefficients(): (owner id, aircraft, table, {key: result})
        self._mass_model = None  # the aircraft's (perchlink.geometry.aircraft._MassModel), on first use

    # ------------------------------------------------------------------ pieces
    def mass(self, config: dict[str, float]) -> tuple[float, float, float, float]:
        return mass_properties(self.aircraft, config)

    def aero_density(self, z: float = 0.0) -> float:
        """The density in the dynamic pressure 0.5 rho V^2 (trim and the modes use this one)."""
        return self.env.density(z)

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
        key = (config.get("theta_b", 0.0), self.aircraft)
        if key != self._arm_key:  # the pivot depends on the boom angle only (trim's iterations keep it)
            self._arm_key, self._arm_px = key, tail_pivot(self.aircraft, config)[0]
        return self._arm_px + self._tail_ac[0] - x_cg

    def lookup(self, alpha: float, config: dict[str, float]) -> np.ndarray:
        """Table channels at ``alpha`` and the configuration; beyond the table's alpha range the
        post-stall blend (:mod:`perchlink.aero.post_stall`), every angle of attack (period 2 pi)."""
        if not self._a_lo <= alpha <= self._a_hi:
            tb = config.get("theta_b", 0.0)
            return np.array(self._post_row(alpha, config.get("iota", 0.0), tb, config.get("theta_t", 0.0),
                                           config.get("delta_a", 0.0), config.get("delta_e", 0.0)))
        tb = config.get("theta_b", 0.0)
        return self.table.lookup(alpha, config.get("iota", 0.0), tb, config.get("theta_t", 0.0) - tb,
                                 config.get("delta_a", 0.0), config.get("delta_e", 0.0))  # tail_incidence

    def _post_row(self, alpha: float, iota: float, tb: float, tt: float, da: float, de: float) -> list[float]:
        """The row of :meth:`lookup` for an alpha outside the table: the table at its alpha edge (the
        other axes clamped and flagged as always) extended by the post-stall model."""
        a = wrap(alpha)
        ti = tt - tb
        if self._a_lo <= a <= self._a_hi:  # alpha + 2 pi k
            return self.table.lookup_list(a, iota, tb, ti, da, de)
        lo, hi = self._alpha_edges
        edge = hi if a > hi else lo
        v = self.table.lookup_list(edge, iota, tb, ti, da, de)
        self.post_stall_calls += 1
        if tb != self._pivot_key:
            self._pivot_key, self._pivot = tb, tail_pivot(self.aircraft, {"theta_b": tb})
        return self.post_stall.row(v, a, edge, ti, self._pivot)

    def envelope(self, alpha: float, config: dict[str, float]) -> dict[str, dict]:
        """Where (alpha, configuration) lies against the aerodynamic table: {} inside; otherwise, per
        axis outside, its value, the table's range and how far beyond (degrees, signed), and the
        treatment: ``"post_stall"`` (alpha, the blend model) or ``"clamped"`` (the table's edge value)."""
        t = self.table
        vals = (alpha, config.get("iota", 0.0), config.get("theta_b", 0.0), tail_incidence(config),
                config.get("delta_a", 0.0), config.get("delta_e", 0.0))
        out = {}
        for k, (name, v) in enumerate(zip(t._axis_names, vals)):
            lo, hi = t._lo[k], t._hi[k]
            if lo - 1e-9 <= v <= hi + 1e-9:
                continue
            beyond = v - (hi if v > hi else lo)
            post = name == "alpha" and self.post_stall is not None
            out[name] = {"value_deg": math.degrees(v), "table_deg": [math.degrees(lo), math.degrees(hi)],
                         "beyond_deg": math.degrees(beyond), "treatment": "post_stall" if post else "clamped",
                         "model": ("flat-plate / Viterna blend matched at the table edge" if post
                                   else "table edge value (clamped)")}
        return out

    def inside_mask(self, alpha, act, actuators=ACTUATORS) -> np.ndarray:
        """Per sample (``alpha`` (n,), actuator rows ``act`` (n, len(actuators))): whether :meth:`envelope`
        is {} there (every axis inside the table: the same comparisons on the same floats, vectorized;
        NaN is outside). Lets a run's envelope check skip its samples inside the table."""
        alpha = np.asarray(alpha, dtype=float)
        act = np.asarray(act, dtype=float).reshape(len(alpha), -1)
        cols = {n: act[:, k] for k, n in enumerate(actuators)}
        zero = np.zeros(len(alpha))
        c = {n: cols.get(n, zero) for n in ("iota", "theta_b", "theta_t", "delta_a", "delta_e")}
        vals = (alpha, c["iota"], c["theta_b"], c["theta_t"] - c["theta_b"], c["delta_a"], c["delta_e"])
        ok = np.ones(len(alpha), dtype=bool)
        t = self.table
        for k, v in enumerate(vals):
            ok &= (t._lo[k] - 1e-9 <= v) & (v <= t._hi[k] + 1e-9)
        return ok

    def coefficients(self, alpha: float, config: dict[str, float], qhat: float = 0.0, adhat: float = 0.0,
                     mass: tuple[float, float, float, float] | None = None) -> tuple[float, float, float, dict]:
        """(CL, CD, Cm about the cg, aux) at angle of attack ``alpha`` and the normalized rates
        ``qhat = q c/(2V)``, ``adhat = alphadot c/(2V)``. ``aux`` carries the Datcom derivatives.

        The last :data:`_COEF_MEMO` evaluations are remembered: trim's root finder asks for the same points
        again (the ruddervator's limits every pass, the root after the search: ~40 % of a trim's calls).
        A repeat returns the same floats (a copy of ``aux``); evaluations that touched the table's
        out-of-table counters or the post-stall model are not remembered (a repeat counts them again)."""
        memo = self._coef_memo
        if memo is None or memo[0] != id(self) or memo[1] is not self.aircraft or memo[2] is not self.table:
            memo = self._coef_memo = (id(self), self.aircraft, self.table, {})  # a copy gets its own
        seen = memo[3]
        key = (alpha, qhat, adhat, mass, self.drag_scale, self._cd_parasite, tuple(config.items()))
        got = seen.pop(key, None)
        if got is not None:
            seen[key] = got  # the most recent last
            return got[0], got[1], got[2], dict(got[3])
        counts = (self.table.out_of_table, self.post_stall_calls)
        mp = mass or self.mass(config)
        CL, CD, cm_cg, d = self._coefficients(alpha, config, mp)
        CL += d["CL_q"] * qhat + d["CL_alphadot"] * adhat
        cm_cg += d["Cm_q"] * qhat + d["Cm_alphadot"] * adhat
        if counts == (self.table.out_of_table, self.post_stall_calls):
            if len(seen) >= _COEF_MEMO:
                del seen[next(iter(seen))]
            seen[key] = (CL, CD, cm_cg, dict(d))
        return CL, CD, cm_cg, d

    def _static(self, v, alpha: float, x_cg: float, z_cg: float) -> tuple[float, float, float]:
        """Static (CL, CD, Cm about the cg) from one looked-up table row ``v`` (a list of floats)."""
        k = self._k
        CL = v[k[0]] + v[k[1]]
        CD = (v[k[2]] + v[k[3]] + self._cd_parasite) * self.drag_scale
        cm_ref = v[k[4]] + v[k[5]]
        # Transfer from the table's reference point to the cg (body axes, x forward, z down).
        ca, sa = math.cos(alpha), math.sin(alpha)
        cx, cz = CL * sa - CD * ca, -CL * ca - CD * sa
        dx, dz = -(self.x_ref - x_cg) / self.c, -(self.z_ref - z_cg) / self.c
        return CL, CD, cm_ref + dz * cx - dx * cz

    def _coefficients(self, alpha: float, config: dict[str, float], mp) -> tuple[float, float, float, dict]:
        """Static CL, CD, Cm about the cg and the Datcom derivatives: one table look-up, floats only."""
        _, x_cg, z_cg, _ = mp
        v = self.lookup(alpha, config).tolist()
        CL, CD, cm_cg = self._static(v, alpha, x_cg, z_cg)
        d = datcom_derivatives(v, self._i, self.geom, x_cg, self.tail_arm(config, x_cg))
        return CL, CD, cm_cg, d

    # ------------------------------------------------------------------ Eqs. (5)-(10)
    def derivatives(self, t: float, y, act: np.ndarray, act_rate: np.ndarray) -> tuple[np.ndarray, Loads]:
        """Right-hand side of Eqs. (5)-(10) with time-varying I_y and configuration-dependent cg.

        ``y`` = (u, w, q, theta, x, z); ``act`` and ``act_rate`` follow :data:`ACTUATORS`.
        The alpha-dot terms make the equations implicit in alpha-dot; they are linear in it, so it is
        solved for exactly rather than lagged.
        """
        dy, loads = self._rhs(t, _floats(y), _floats(act), _floats(act_rate), True)
        return np.array(dy), loads

    def along(self, paths) -> "PathTerms":
        """This model's right-hand side along a known actuator path (:class:`PathTerms`: ``.rhs(t, y)``)."""
        return PathTerms(self, paths)

    def rhs(self, t: float, y, act, act_rate) -> list[float]:
        """:meth:`derivatives` without the loads, on and to plain floats (sequences of 6): what the
        integrators call. Same arithmetic: both are :meth:`_rhs`."""
        return self._rhs(t, y, act, act_rate, False)[0]

    def _shape_terms(self, tb: float, tt: float) -> tuple:
        """(m, x_cg, z_cg, I_y, tail arm, mass tuple, dx, dz, l_t/c, rpx, rpz) of the boom and tail angles,
        cached for the last pair: the mass properties and the lever arms that depend only on them (dx, dz:
        table reference point to cg over c, as in :meth:`_static`; rpx, rpz: cg to the thrust line)."""
        key = (tb, tt)
        if key != self._shape_key:
            mm = self._mass_model
            if mm is None or mm.aircraft is not self.aircraft:  # a copy may carry another aircraft (batch runs)
                self.mass({"theta_b": tb, "theta_t": tt})  # builds the aircraft's mass model
                mm = self._mass_model = self.aircraft.__dict__["_mass_model"]
            # mass() and tail_arm() written out (mass_properties, tail_pivot: the same operations)
            m, x_cg, z_cg, iy = mp = mm.at(tb, tt)
            if self._tail_ac is None:
                l_t = 0.0
            else:
                b = self.aircraft.boom
                px = b.hinge_x + b.length * math.cos(tb)  # _rot(length, 0, tb)[0]: minus 0 * sin, exactly
                l_t = px + self._tail_ac[0] - x_cg
            _, xp, zp, _ = self._prop
            self._shape_val = (m, x_cg, z_cg, iy, l_t, mp, -(self.x_ref - x_cg) / self.c,
                               -(self.z_ref - z_cg) / self.c, l_t / self.c, -(xp - x_cg), -(zp - z_cg))
            self._shape_key = key
        return self._shape_val

    def _rhs(self, t: float, y, act, act_rate, want_loads: bool, path: "PathTerms | None" = None
             ) -> tuple[list[float], Loads | None]:
        # The hot path of every integrator: _static and rotary_terms are written out here (the same
        # operations in the same order, so the same floats), sin/cos of alpha taken once. ``path``: the
        # morph-dependent terms (table reduction, mass terms, dI_y/dt) of a known actuator path at t
        # (PathTerms.rhs); None: computed here from act and act_rate (the direct path).
        u, w, q, theta, _, z = y
        iota, tb, tt, de, da, throttle = act
        env = self.env
        if env is not self._env_seen:  # constants of the environment, refreshed if it is replaced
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
            V = 1e-3  # at rest on the gear or the perch: aerodynamic loads ~1e-7 N, the rate terms finite
        alpha = math.atan2(wa, ua)
        rho = self._rho if self._rho is not None else env.density(z)
        qbar = 0.5 * rho * V * V
        if path is None:
            sv = self._shape_val if (tb, tt) == self._shape_key else self._shape_terms(tb, tt)
            cv = None
        else:
            sv = path.sv
            cv = path.table(alpha, de)  # None where the path has no reduction (outside the table: clamped, post-stall)
        m, x_cg, _, iy, _, _, dx, dz, lc, rpx, rpz = sv
        c = self.c
        qhat = q * c / (2 * V)
        if cv is not None:  # RHS_CHANNELS, summed
            CL, CD, cm_ref, v_at, deps, v_cla, v_xac = cv
        else:
            if self._a_lo <= alpha <= self._a_hi:
                v = self.table.lookup_list(alpha, iota, tb, tt - tb, da, de)
            else:  # beyond the table's alpha range: the post-stall blend
                v = self._post_row(alpha, iota, tb, tt, da, de)
            k = self._k
            CL, CD, cm_ref = v[k[0]] + v[k[1]], v[k[2]] + v[k[3]], v[k[4]] + v[k[5]]
            i_at, i_deps, i_cla, i_xac = self._kd
            v_at, deps, v_cla, v_xac = v[i_at], v[i_deps], v[i_cla], v[i_xac]
        # _static: static CL, CD, Cm transferred from the table's reference point to the cg
        CD = (CD + self._cd_parasite) * self.drag_scale
        sa, ca = math.sin(alpha), math.cos(alpha)
        cx, cz = CL * sa - CD * ca, -CL * ca - CD * sa
        Cm = cm_ref + dz * cx - dx * cz
        # rotary_terms: Datcom q and alpha-dot derivatives about the cg
        xbar_c = (v_xac - x_cg) / c
        k1, A, wd, k3 = self._wing_k
        clq_t = 2.0 * v_at * lc
        cmq_t = -clq_t * lc
        CL_q = clq_t + (0.5 + 2.0 * xbar_c) * v_cla
        Cm_q = cmq_t + k1 * (A * (2.0 * xbar_c * xbar_c + 0.5 * xbar_c) / wd + k3)
        CL_ad, Cm_ad = clq_t * deps, cmq_t * deps
        CL += CL_q * qhat
        Cm += Cm_q * qhat
        qS = qbar * self.S
        L, D = qS * CL, qS * CD
        T = throttle * self._prop[0]
        tx, tz = T * self._cos_eps, -T * self._sin_eps
        fx = tx + L * sa - D * ca
        fz = tz - L * ca - D * sa
        my = qS * c * Cm + rpz * tx - rpx * tz
        if self.contact is not None and z >= self.contact.z_active:  # ground, perch: before the alpha-dot solve
            fx, fz, my = self.contact.loads(t, y, tb, tt, sv, fx, fz, my)
        udot0 = fx / m - w * q - g * st  # Eq. (5), dm/dt = 0 (electric)
        wdot0 = fz / m + u * q + g * ct  # Eq. (6)
        # Alpha-dot lift and moment (Datcom), solved implicitly.
        kad = qS * CL_ad * c / (2 * V)
        adot = ((ua * wdot0 - wa * udot0) / (V * V)) / (1.0 + kad / (m * V))
        dl = kad * adot
        udot, wdot = udot0 + dl * sa / m, wdot0 - dl * ca / m
        my += qS * c * Cm_ad * adot * c / (2 * V)
        rb, rt = act_rate[1], act_rate[2]  # (act_rate_used)
        if rb == 0.0 and rt == 0.0:  # only the boom and the tail move mass (iy_rate)
            qdot = my / iy  # Eq. (9)
        else:
            qdot = (my - (self._iy_rate(tb, tt, rb, rt) if path is None else path.idot) * q) / iy
        dy = [udot, wdot, qdot, q,  # Eq. (10): theta_dot = q
              u * ct + w * st,  # Eq. (7)
              -u * st + w * ct]  # Eq. (8)
        if not want_loads:
            return dy, None
        fx += dl * sa
        fz -= dl * ca
        return dy, Loads(V, alpha, CL + CL_ad * adot * c / (2 * V), CD, Cm, fx, fz, my, T, qbar)

    # ------------------------------------------------------------------ Eqs. (5)-(10) on arrays
    @property
    def thrust_line(self) -> tuple[float, float, float, float]:
        """(max thrust N, x, z of the thrust line's point, its angle rad) of the aircraft's propulsion."""
        return self._prop

    def rhs_values(self) -> np.ndarray:
        """The table's channels the right-hand side reads, summed as it sums them (:data:`RHS_CHANNELS`:
        CL, CD, Cm about the table's reference point, a_t, deps/dalpha, CLa_wb, xac_wb) on the table's grid:
        ``values[..., 7]``. Interpolating these is interpolating the channels and summing after (the same
        multilinear value, ~1e-16 apart). Built once per table (read-only, shared)."""
        key = id(self.table)
        got = _RHS_VALUES.get(key)
        if got is None or got[0] is not self.table:
            names = list(self.table.names)
            v = self.table.values
            arr = np.stack([sum(v[..., names.index(n)] for n in group) for group in RHS_CHANNELS], axis=-1)
            arr.flags.writeable = False
            if len(_RHS_VALUES) > 4:
                _RHS_VALUES.clear()
            got = _RHS_VALUES[key] = (self.table, arr)
        return got[1]

    def shape_arrays(self, m, x_cg, z_cg, iy, px) -> tuple:
        """The mass and lever-arm terms :meth:`rhs_many` reads, from the mass properties and the tail pivot's
        x (arrays over runs or samples, or floats): (m, x_cg, I_y, dx, dz, l_t/c, rpx, rpz, 2 l_t/c, -x_cg/c,
        1/m), the same operations as :meth:`_shape_terms`."""
        c = self.c
        lc = (px + self._tail_ac[0] - x_cg) / c if self._tail_ac is not None else 0.0 * x_cg
        _, xp, zp, _ = self._prop
        return (m, x_cg, iy, -(self.x_ref - x_cg) / c, -(self.z_ref - z_cg) / c, lc, -(xp - x_cg), -(zp - z_cg),
                2.0 * lc, -x_cg / c, 1.0 / m)

    def thrust_arrays(self, T, rpx, rpz) -> tuple:
        """(tx, tz, pitching moment about the cg) of thrust ``T`` (arrays; None for a part that is zero):
        the :meth:`rhs_many` argument ``thrust``."""
        if not (T.any() if isinstance(T, np.ndarray) else T):
            return None, None, None
        tx, tz = T * self._cos_eps, -T * self._sin_eps
        return tx, (tz if self._sin_eps != 0.0 else None), rpz * tx - rpx * tz

    def rhs_many(self, Y, st, ct, ua, wa, V, V2, v, shape, cdp, thrust=(None, None, None), idot=None, rho=None,
                 loads: bool = False, out: np.ndarray | None = None):
        """Eqs. (5)-(10) of :meth:`_rhs` on arrays: the one vectorized coding of the equations (the batch
        engine's right-hand side over runs, the ``/sim/state`` loads over samples).

        ``Y``: the state rows (u, w, q, ...); ``st, ct``: sin and cos of theta; ``ua, wa``: the air-relative
        body velocity, ``V`` its norm and ``V2`` its square; ``v``: the :data:`RHS_CHANNELS` rows at each
        (alpha, configuration) (:meth:`rhs_values` interpolated); ``shape``: :meth:`shape_arrays`; ``cdp``:
        the parasite drag coefficient; ``thrust``: :meth:`thrust_arrays`; ``idot``: dI_y/dt (None: 0);
        ``rho``: the density (default: the environment's at altitude 0). Every argument an array over the
        same points or a float. The same terms as :meth:`_rhs` (the Datcom rotary terms, the alpha-dot solve,
        the cg transfer), with sin and cos of alpha as wa / V and ua / V and the lift and drag forces
        collected per coefficient: equal to the scalar right-hand side to rounding (~1e-15 relative).

        Returns dY (6, n) (into ``out`` if given); with ``loads``: (dY, dict of the :class:`Loads` fields CL,
        CD, Cm, fx, fz, my, qbar as arrays)."""
        u, w, q = Y[0], Y[1], Y[2]
        m, x_cg, iy, dx, dz, lc, rpx, rpz, lc2, xb0, inv_m = shape
        c, c2, g = self.c, 0.5 * self.c, self.env.g
        inv_V = 1.0 / V
        sa, ca = wa * inv_V, ua * inv_V
        CL = v[0]
        CD = v[1] + cdp
        if self.drag_scale != 1.0:
            CD = CD * self.drag_scale
        cx, cz = CL * sa - CD * ca, -CL * ca - CD * sa
        xbar_c = v[6] * (1.0 / c) + xb0  # (xac - x_cg) / c
        clq_t = lc2 * v[3]
        # Cm = Cm_static + Cm_q q_hat with Cm_q = cmq_t + the wing's term, cmq_t = -clq_t l_t/c
        qhat = q * (c2 * inv_V)
        dCL = (clq_t + (0.5 + 2.0 * xbar_c) * v[5]) * qhat  # CL_q q_hat
        Cm = v[2] + dz * cx - dx * cz + ((self._kq * ((2.0 * xbar_c + 0.5) * xbar_c) + self._k1k3) - clq_t * lc) * qhat
        rho = self.env.density(0.0) if rho is None else rho
        qS = (0.5 * rho * self.S) * V2
        tx, tz, my_t = thrust
        # L sin(a) - D cos(a) = qS (cx + dCL sin(a)); -L cos(a) - D sin(a) = qS (cz - dCL cos(a))
        fx = qS * (cx + dCL * sa)
        fz = qS * (cz - dCL * ca)
        if tx is not None:
            fx += tx
            if tz is not None:
                fz += tz
        udot0 = fx * inv_m - w * q - g * st  # Eq. (5)
        wdot0 = fz * inv_m + u * q + g * ct  # Eq. (6)
        kd = qS * (c2 * inv_V) * v[4]  # times clq_t: CL_ad's, times cmq_t: Cm_ad's
        kad = kd * clq_t
        adot = ((ua * wdot0 - wa * udot0) / V2) / (1.0 + kad * inv_m * inv_V)
        dl = kad * adot * inv_m
        my = qS * c * Cm - (kd * clq_t * lc * c) * adot  # + qS c Cm_ad alpha_dot c / (2V)
        if my_t is not None:
            my = my + my_t
        dY = np.empty((6,) + np.shape(u)) if out is None else out
        if dY.ndim > 1:  # the last operations written into the rows (the same floats, no temporaries)
            np.add(udot0, dl * sa, out=dY[0])
            np.subtract(wdot0, dl * ca, out=dY[1])
            np.divide(my if idot is None else my - idot * q, iy, out=dY[2])  # Eq. (9)
            dY[3] = q  # Eq. (10)
            np.add(u * ct, w * st, out=dY[4])  # Eq. (7)
            np.subtract(w * ct, u * st, out=dY[5])  # Eq. (8)
        else:
            dY[:] = (udot0 + dl * sa, wdot0 - dl * ca, my / iy if idot is None else (my - idot * q) / iy, q,
                     u * ct + w * st, w * ct - u * st)
        if not loads:
            return dY
        return dY, {"CL": CL + dCL + (clq_t * v[4]) * adot * (c2 * inv_V), "CD": CD, "Cm": Cm,
                    "fx": fx + kad * adot * sa, "fz": fz - kad * adot * ca, "my": my, "qbar": (0.5 * rho) * V2}

    def loads_many(self, t, Y, A, R, shapes: dict | None = None) -> list[Loads]:
        """The :class:`Loads` of :meth:`derivatives` at many samples at once: times ``t`` (n,), states ``Y``
        (n, 6), actuators ``A`` and their rates ``R`` (n, 6, :data:`ACTUATORS` order): what a batch run's
        ``/sim/state`` records need at every output sample.

        :meth:`rhs_many` over the samples, with the table's vectorized look-up (``lookup_many``: the same
        multilinear value, another summation order) and the mass terms of each distinct (theta_b, theta_t)
        from :meth:`_shape_terms`: equal to the scalar loads to ~1e-15 relative. Samples the array form
        does not cover go through :meth:`_rhs` itself: beyond the table's alpha range (the post-stall
        blend), in reach of the ground or the perch (contact), or at rest (V < 1e-3). ``shapes``: a dict
        that collects the :meth:`_shape_terms` of each (theta_b, theta_t) met (the mass tuple is item 5)."""
        return self._many(t, Y, A, R, shapes, False)[0]

    def derivatives_many(self, t, Y, A, R) -> np.ndarray:
        """:meth:`derivatives` (dy only) at many samples at once, as :meth:`loads_many` evaluates them: (n, 6)."""
        return self._many(t, Y, A, R, None, True)[1]

    def _many(self, t, Y, A, R, shapes, dy_too: bool) -> tuple[list[Loads], np.ndarray]:
        """(loads, dY (n, 6)) of :meth:`loads_many` and :meth:`derivatives_many` (dY's dI_y/dt terms only
        with ``dy_too``)."""
        t = np.asarray(t, dtype=float)
        Y = np.asarray(Y, dtype=float)
        A = np.asarray(A, dtype=float)
        R = np.asarray(R, dtype=float)
        n = len(t)
        dY = np.empty((n, 6))
        if n == 0:
            return [], dY
        env = self.env
        u, w, theta, z = Y[:, 0], Y[:, 1], Y[:, 3], Y[:, 5]
        iota, tb, tt, de, da, throttle = (A[:, k] for k in range(6))
        st, ct = np.sin(theta), np.cos(theta)
        if env.wind_x == 0.0 and env.wind_z == 0.0 and not env.gusts:
            ua, wa = u, w
        else:
            wxz = np.array([env.wind(tk) for tk in t.tolist()])
            ua, wa = air_relative(u, w, st, ct, wxz[:, 0], wxz[:, 1])
        V = np.hypot(ua, wa)
        alpha = np.arctan2(wa, ua)
        rho = (np.full(n, env.density(0.0)) if env.constant_density
               else np.array([env.density(zk) for zk in z.tolist()]))
        scalar = (V < 1e-3) | ~((self._a_lo <= alpha) & (alpha <= self._a_hi))
        if self.contact is not None:
            scalar |= z >= self.contact.z_active
        k = np.flatnonzero(~scalar)
        out: list[Loads | None] = [None] * n
        if len(k):
            # mass terms per distinct shape (the scalar path's cache, in order of first appearance)
            shapes = {} if shapes is None else shapes
            sv = [shapes.get(key) or shapes.setdefault(key, self._shape_terms(*key))
                  for key in zip(tb[k].tolist(), tt[k].tolist())]
            m, x_cg, iy, dx, dz, lc, rpx, rpz = np.array([(x[0], x[1], x[3], x[6], x[7], x[8], x[9], x[10])
                                                          for x in sv]).T
            c = self.c
            v = []
            for j in range(0, len(k), 2048):  # lookup_many gathers 64 corners per point: in chunks
                kk = k[j:j + 2048]
                v.append(self.table.lookup_many(np.stack([alpha[kk], iota[kk], tb[kk], tt[kk] - tb[kk], da[kk],
                                                          de[kk]], axis=1)))
            v = np.concatenate(v).T
            names = list(self.table.names)
            v = [sum(v[names.index(nm)] for nm in group) for group in RHS_CHANNELS]
            Vk = V[k]
            T = throttle[k] * self._prop[0]
            idot = None
            if dy_too:  # Eq. (3)'s dI_y/dt per sample, as the scalar path computes it
                idot = np.array([0.0 if rb == 0.0 and rt == 0.0 else self._iy_rate(b_, t_, rb, rt)
                                 for b_, t_, rb, rt in zip(tb[k].tolist(), tt[k].tolist(), R[k, 1].tolist(),
                                                           R[k, 2].tolist())])
            dy, ld = self.rhs_many(Y[k].T, st[k], ct[k], ua[k], wa[k], Vk, Vk * Vk, v,
                                   (m, x_cg, iy, dx, dz, lc, rpx, rpz, 2.0 * lc, -x_cg / c, 1.0 / m),
                                   self._cd_parasite, self.thrust_arrays(T, rpx, rpz), idot, rho[k], loads=True)
            for j, row in zip(k.tolist(), zip(Vk.tolist(), alpha[k].tolist(), ld["CL"].tolist(), ld["CD"].tolist(),
                                              ld["Cm"].tolist(), ld["fx"].tolist(), ld["fz"].tolist(),
                                              ld["my"].tolist(), T.tolist(), ld["qbar"].tolist())):
                out[j] = Loads(*row)
            dY[k] = dy.T
        for j in np.flatnonzero(scalar).tolist():
            d, out[j] = self._rhs(float(t[j]), Y[j].tolist(), A[j].tolist(), R[j].tolist(), True)
            dY[j] = d
        return out, dY

    def _iy_rate(self, tb: float, tt: float, rb: float, rt: float) -> float:
        """:meth:`iy_rate` on floats (same central difference)."""
        h = 1e-4
        at = self.aircraft.__dict__["_mass_model"].at  # built by the mass() call of _shape_terms
        return (at(tb + h * rb, tt + h * rt)[3] - at(tb - h * rb, tt - h * rt)[3]) / (2 * h)


class PathTerms:
    """The right-hand side along an actuator path known in advance (a scenario's scripted commands): the
    terms of :meth:`FlightModel._rhs` that depend on the morph and flaperon positions only, hence on time
    only, computed once per piece of the path instead of at every call. ``rhs(t, y)`` is
    ``model.rhs(t, y, *paths.at_list(t))`` to rounding (~1e-15 relative); the rest of the right-hand side
    is :meth:`FlightModel._rhs` itself. A loop whose commands arrive live (the SITL) uses the direct path.

    * The table: on one segment of the path (actuators linear in t) inside one cell of the four slow axes
      (iota, theta_b, tail incidence, delta_a), the slow axes' multilinear weights are a polynomial in t
      of the degree of the number of them moving. Per piece (segment x slow cell) and (alpha, delta_e)
      cell, the :data:`RHS_CHANNELS` of the cell's 4 fast corners are polynomial coefficients; a call is
      one dot of the 4 bilinear weights times the powers of t with them. Where a slow axis leaves the
      table on a piece, or alpha or delta_e are outside it (clamped, post-stall), the direct look-up.
    * The mass terms: :meth:`FlightModel._shape_terms` at the positions (cached while the shape holds);
      dI_y/dt (:meth:`FlightModel._iy_rate`'s central difference, the rates the segment's) in closed form
      (:func:`_iy_central_difference`: the difference of the two rotated mass sums, not two evaluations).
    """

    def __init__(self, model: "FlightModel", paths):
        self.model = model
        self.paths = paths
        self._tl, self._pl, self._sl, self._zero = paths._tl, paths._pl, paths._sl, paths._zero
        tab = model.table
        self._flat = model.rhs_values().reshape(-1, len(RHS_CHANNELS))
        self._off = tab._off2.T  # (16 slow corners, 4 fast corners): row offsets from a cell's base
        lo, hi = tab._lo, tab._hi
        self._alim = (max(model._a_lo, lo[0] - 1e-9), min(model._a_hi, hi[0] + 1e-9))
        self._elim = (lo[5] - 1e-9, hi[5] + 1e-9)
        self._segments: dict[int, tuple] = {}
        self._piece = None
        self._s = 0.0
        self.sv = None
        self.idot = 0.0
        self.calls = 0
        self._t, self._p, self._r = None, None, None
        self._idot_key = None
        self._last = len(self._tl) - 1
        if tab._n[0] < 2 or tab._n[5] < 2:  # a single-point alpha or delta_e axis: the direct look-up
            self._alim = (math.inf, -math.inf)
        self._fast = (tab._lo[0], tab._inv[0], tab._n[0] - 2, tab._lo[5], tab._inv[5], tab._n[5] - 2, tab._strides[0],
                      tab._strides[5])

    def at(self, t: float) -> tuple[list[float], list[float], int]:
        """:meth:`ActuatorPaths.at_list` (the same floats) and the segment's index (-1: before the path)."""
        tl = self._tl
        i = bisect_right(tl, t) - 1
        if i < 0:
            return self._pl[0], self._zero, -1
        if i >= len(tl) - 1:
            return self._pl[-1], self._zero, len(tl) - 1
        r = self._sl[i]
        dt = t - tl[i]
        return [a + b * dt for a, b in zip(self._pl[i], r)], r, i

    def rhs(self, t: float, y) -> list[float]:
        """dy/dt at (t, y) along the path: :meth:`FlightModel.rhs` with the path's actuators at t."""
        m = self.model
        self.calls += 1
        if t == self._t:  # the terms are functions of time: an integrator's stages share times (RK45's last two)
            return m._rhs(t, y, self._p, self._r, False, self)[0]
        self._t = t
        tl = self._tl  # at() written out
        i = bisect_right(tl, t) - 1
        if 0 <= i < self._last:
            r = self._sl[i]
            dt = t - tl[i]
            p = [a + b * dt for a, b in zip(self._pl[i], r)]
        else:
            i = -1 if i < 0 else self._last
            p, r = self._pl[0 if i < 0 else i], self._zero
        self._p, self._r = p, r
        seg = self._segments.get(i)
        if seg is None:
            seg = self._segment(i)
        starts, pieces, _ = seg
        pc = pieces[bisect_right(starts, t) - 1] if len(pieces) > 1 else pieces[0]
        self._piece = pc
        self._s = t - pc[0]
        tb, tt = p[1], p[2]
        self.sv = m._shape_val if (tb, tt) == m._shape_key else m._shape_terms(tb, tt)
        rb, rt = r[1], r[2]
        if rb != 0.0 or rt != 0.0:
            key = (tb, tt, rb, rt)
            if key != self._idot_key:
                self._idot_key = key
                self.idot = _iy_central_difference(m.aircraft.__dict__["_mass_model"], tb, tt, rb, rt, seg[2])
        return m._rhs(t, y, p, r, False, self)[0]

    def table(self, alpha: float, de: float) -> list[float] | None:
        """The :data:`RHS_CHANNELS` at (alpha, delta_e) and the slow axes at the current time (None: not here)."""
        pc = self._piece
        W = pc[3]
        a_lo, a_hi = self._alim
        e_lo, e_hi = self._elim
        if W is None or not (a_lo <= alpha <= a_hi and e_lo <= de <= e_hi):
            return None
        # the (alpha, delta_e) cell: AeroDatabase._cell_of written out (the same operations)
        lo0, inv0, na, lo5, inv5, ne, st0, st5 = self._fast
        x = (alpha - lo0) * inv0
        ia = int(x)
        ia = na if ia > na else 0 if ia < 0 else ia
        ta = x - ia
        x = (de - lo5) * inv5
        ie = int(x)
        ie = ne if ie > ne else 0 if ie < 0 else ie
        te = x - ie
        blocks = pc[4]
        P = blocks.get((ia, ie))
        if P is None:  # (channels, 4 fast corners x powers): the slow weights' polynomial times the corner rows
            rows = self._flat.take(self._off + (pc[2] + ia * st0 + ie * st5), axis=0)
            P = blocks[(ia, ie)] = np.ascontiguousarray(np.einsum("cd,cfh->hfd", W, rows).reshape(rows.shape[2], -1))
        ua, ue = 1.0 - ta, 1.0 - te
        w0, w1, w2, w3 = ua * ue, ua * te, ta * ue, ta * te
        d = pc[1]
        if d == 0:
            return P.dot(np.array((w0, w1, w2, w3))).tolist()
        s = self._s
        if d == 3:  # three moving slow axes (the morph): written out
            s2 = s * s
            s3 = s2 * s
            return P.dot(np.array((w0, w0 * s, w0 * s2, w0 * s3, w1, w1 * s, w1 * s2, w1 * s3, w2, w2 * s, w2 * s2,
                                   w2 * s3, w3, w3 * s, w3 * s2, w3 * s3))).tolist()
        pw = [s ** k for k in range(d + 1)]
        return P.dot(np.array([a * b for a in (w0, w1, w2, w3) for b in pw])).tolist()

    def _segment(self, i: int) -> tuple:
        """The pieces of segment ``i`` (between two knots of the path; -1 and the last index: before and after
        it, constant): (start times, pieces (t_ref, degree, slow cell base, weights (16, degree + 1) or None,
        blocks)). A piece: the part of the segment inside one cell of the slow axes."""
        tab = self.model.table
        tl = self._tl
        if 0 <= i < len(tl) - 1:
            t0, t1, p0, r = tl[i], tl[i + 1], self._pl[i], self._sl[i]
        else:
            t0, t1, p0, r = -math.inf, math.inf, self._pl[0 if i < 0 else -1], self._zero
        # the slow axes (table axes 1-4) as x0 + rate (t - t0)
        x0 = (p0[0], p0[1], p0[2] - p0[1], p0[4])
        xr = (r[0], r[1], r[2] - r[1], r[4])
        cuts = []
        for j, k in enumerate((1, 2, 3, 4)):
            if xr[j] == 0.0 or tab._n[k] == 1 or not math.isfinite(t1):
                continue
            for g in range(tab._n[k]):
                tc = t0 + (tab._lo[k] + g * tab._step[k] - x0[j]) / xr[j]
                if t0 < tc < t1:
                    cuts.append(tc)
        starts = [t0] + sorted(cuts)
        ends = starts[1:] + [t1]
        pieces = []
        for a, b in zip(starts, ends):  # both finite, or (-inf, inf) on a constant segment
            tm = 0.5 * (a + b) if math.isfinite(a) and math.isfinite(b) else 0.0
            pieces.append(self._piece_at(tm, a, b, x0, xr, t0 if math.isfinite(t0) else 0.0))
        h = 1e-4  # FlightModel._iy_rate's step; sin and cos of its angle steps, per segment
        db, dp = h * r[1], h * (r[1] - r[2])
        out = self._segments[i] = (starts, pieces, (math.sin(db), math.cos(db), math.sin(dp), math.cos(dp)))
        return out

    def _piece_at(self, tm: float, a: float, b: float, x0, xr, t0: float) -> list:
        """One piece: [t_ref, degree, slow cell base, weights (16, degree + 1) in s = t - t_ref (None: the
        direct look-up), blocks by (alpha, delta_e) cell]."""
        tab = self.model.table
        base = 0
        W = np.ones((16, 1))
        side = (np.arange(16)[:, None] >> np.arange(4)[None, :]) & 1  # corner bit j: side along axis 1 + j
        inside = True
        for j, k in enumerate((1, 2, 3, 4)):
            for te in ([a, b] if math.isfinite(a) else [tm]):  # inside the table over the piece (else: clamped,
                xv = x0[j] + xr[j] * (te - t0)                  # counted, warned: the direct look-up)
                inside &= tab._lo[k] - 1e-9 <= xv <= tab._hi[k] + 1e-9
            if tab._n[k] == 1:
                f0, f1 = 0.0, 0.0
            else:
                xm = x0[j] + xr[j] * (tm - t0)
                ic = tab._cell_of(k, xm)[0]
                f0 = (xm - tab._lo[k]) * tab._inv[k] - ic  # the fraction at t_ref ...
                f1 = xr[j] * tab._inv[k]  # ... and its rate
                base += ic * tab._strides[k]
            s1 = side[:, j:j + 1].astype(float)
            c0 = s1 * f0 + (1.0 - s1) * (1.0 - f0)  # the corner's weight along this axis: c0 + c1 s
            c1 = s1 * f1 - (1.0 - s1) * f1
            if f1 == 0.0:
                W = W * c0
            else:
                Wn = np.zeros((16, W.shape[1] + 1))
                Wn[:, :-1] += W * c0
                Wn[:, 1:] += W * c1
                W = Wn
        return [tm, W.shape[1] - 1, base, W if inside else None, {}]


def _iy_central_difference(mm, tb: float, tt: float, rb: float, rt: float, trig=None, h: float = 1e-4) -> float:
    """:meth:`FlightModel._iy_rate` (the central difference of I_y along the rates, step ``h`` in time) in
    closed form: the mass model's sums at (theta_b +- h rb, phi +- h (rb - rt)) differenced term by term
    (``cos(x + d) - cos(x - d) = -2 sin x sin d``, products as ``D(fg) = (D f S g + S f D g) / 2`` with
    the sums S): one set of sin and cos instead of two evaluations, equal to them to rounding. ``trig``: the
    sin and cos of h rb and h (rb - rt), if known."""
    b = mm.boom
    hx, hz, L = b.hinge_x, b.hinge_z, b.length
    if trig is None:
        db, dp = h * rb, h * (rb - rt)
        trig = math.sin(db), math.cos(db), math.sin(dp), math.cos(dp)
    sdb, cdb, sdp, cdp = trig
    cb, sb = math.cos(tb), math.sin(tb)
    phi = tb - tt
    C, S = math.cos(phi), math.sin(phi)
    # D: (f(+) - f(-)), S: (f(+) + f(-)) of cos and sin of the two angles
    Dcb, Scb, Dsb, Ssb = -2.0 * sb * sdb, 2.0 * cb * cdb, 2.0 * cb * sdb, 2.0 * sb * cdb
    DC, SC, DS, SS = -2.0 * S * sdp, 2.0 * C * cdp, 2.0 * C * sdp, 2.0 * S * cdp
    s0, s1, s2, _ = mm.boom_s
    t0, t1, t2, _ = mm.tail_s
    f = mm.fixed
    m = mm.total
    # boom: mx, mz linear in (cb, sb); bx, bz, b2 (at()'s names)
    Dmxb, Dmzb = s1 * Dcb - s2 * Dsb, s1 * Dsb + s2 * Dcb
    Smxb, Smzb = s1 * Scb - s2 * Ssb, s1 * Ssb + s2 * Scb
    Db2 = 2.0 * (hx * Dmxb + hz * Dmzb)
    # tail pivot px, pz; the tail's mx, mz linear in (C, S)
    Dpx, Dpz, Spx, Spz = L * Dcb, L * Dsb, 2.0 * hx + L * Scb, 2.0 * hz + L * Ssb
    Dmxt, Dmzt = t1 * DC - t2 * DS, t1 * DS + t2 * DC
    Smxt, Smzt = t1 * SC - t2 * SS, t1 * SS + t2 * SC
    # t2 = t0 (px^2 + pz^2) + 2 (px mx + pz mz) + s3
    Dt2 = t0 * (Dpx * Spx + Dpz * Spz) + (Dpx * Smxt + Spx * Dmxt) + (Dpz * Smzt + Spz * Dmzt)
    # xc, zc: (f1 + bx + tx) / m, (f2 + bz + tz) / m
    Dxc, Dzc = (Dmxb + t0 * Dpx + Dmxt) / m, (Dmzb + t0 * Dpz + Dmzt) / m
    Sxc = (2.0 * (f[1] + s0 * hx) + Smxb + t0 * Spx + Smxt) / m
    Szc = (2.0 * (f[2] + s0 * hz) + Smzb + t0 * Spz + Smzt) / m
    # iy = own + f3 + b2 + t2 - m (xc^2 + zc^2)
    return (Db2 + Dt2 - m * (Dxc * Sxc + Dzc * Szc)) / (2.0 * h)


def air_relative(u, w, st, ct, wx, wz):
    """Body-axis velocity relative to the air (ua, wa) of the body velocities over the ground ``u, w`` in a
    wind (``wx``, ``wz``: earth x and z down), ``st, ct``: sin and cos of theta (arrays or floats)."""
    return u - (wx * ct - wz * st), w - (wx * st + wz * ct)


def _floats(v) -> list[float]:
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]

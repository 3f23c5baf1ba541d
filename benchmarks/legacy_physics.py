"""The physics hot path as it was before the FlightCore speed-up, kept as the benchmarks' baseline.

Benchmarks run it in the same process as the current code and print ratios (the machine is shared:
absolute numbers drift, ratios measured side by side do not). Nothing in ``perchlink`` imports this.

* :func:`legacy_rhs`: ``FlightModel._rhs`` as it was: ``_static`` and ``rotary_terms`` as calls,
  sin/cos of alpha taken twice. (The current one is the same arithmetic written out: same floats.)
* :class:`LegacyFlightCore`: the previous ``FlightCore``: numpy arrays for the state, actuators and
  rates, converted to lists and back every step; ``loads`` evaluated at the last RK4 stage; every
  evaluation paid for (the reply's end-of-step loads and the next step's first stage both).
* :class:`LegacyBackend`: ``JsonBackend`` with that core, its previous ``_frame`` (commands applied and
  compared on every frame) and ``_reply`` (``model.derivatives`` for the loads, the 17-number reply).
"""

from __future__ import annotations

import math

import numpy as np

from perchlink.dynamics.actuators import advance
from perchlink.dynamics.derivatives import rotary_terms
from perchlink.dynamics.model import ACTUATORS, Loads, _floats
from perchlink.simulation.simulator import state_record, trim_state
from perchlink.sitl.ardupilot import RHO0, JsonBackend, encode_reply


def legacy_rhs(self, t: float, y, act, act_rate, want_loads: bool):
    """The previous ``FlightModel._rhs`` (``self``: a FlightModel)."""
    u, w, q, theta, _, z = y
    iota, tb, tt, de, da, throttle = act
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
        raise FloatingPointError("airspeed fell to zero: the model is not valid at rest")
    alpha = math.atan2(wa, ua)
    rho = self._rho if self._rho is not None else env.density(z)
    qbar = 0.5 * rho * V * V
    m, x_cg, z_cg, iy, l_t, _ = self._shape_terms(tb, tt)[:6]
    c = self.c
    qhat = q * c / (2 * V)
    v = self.table.lookup_list(alpha, iota, tb, tt - tb, da, de)
    CL, CD, Cm = self._static(v, alpha, x_cg, z_cg)
    i_at, i_deps, i_cla, i_xac = self._kd
    deps = v[i_deps]
    clq_t, cmq_t, clq_w, cmq_w = rotary_terms(v[i_at], v[i_cla], (v[i_xac] - x_cg) / c, l_t / c, self._wing_k)
    CL_q, Cm_q = clq_t + clq_w, cmq_t + cmq_w
    CL_ad, Cm_ad = clq_t * deps, cmq_t * deps
    sa, ca = math.sin(alpha), math.cos(alpha)
    CL += CL_q * qhat
    Cm += Cm_q * qhat
    qS = qbar * self.S
    L, D = qS * CL, qS * CD
    tmax, xp, zp, eps_t = self._prop
    T = throttle * tmax
    tx, tz = T * self._cos_eps, -T * self._sin_eps
    fx = tx + L * sa - D * ca
    fz = tz - L * ca - D * sa
    rpx, rpz = -(xp - x_cg), -(zp - z_cg)
    my = qS * c * Cm + rpz * tx - rpx * tz
    udot0 = fx / m - w * q - g * st
    wdot0 = fz / m + u * q + g * ct
    kad = qS * CL_ad * c / (2 * V)
    adot = ((ua * wdot0 - wa * udot0) / (V * V)) / (1.0 + kad / (m * V))
    dl = kad * adot
    udot, wdot = udot0 + dl * sa / m, wdot0 - dl * ca / m
    my += qS * c * Cm_ad * adot * c / (2 * V)
    rb, rt = act_rate[1], act_rate[2]
    if rb == 0.0 and rt == 0.0:
        qdot = my / iy
    else:
        qdot = (my - self._iy_rate(tb, tt, rb, rt) * q) / iy
    dy = [udot, wdot, qdot, q, u * ct + w * st, -u * st + w * ct]
    if not want_loads:
        return dy, None
    fx += dl * sa
    fz -= dl * ca
    return dy, Loads(V, alpha, CL + CL_ad * adot * c / (2 * V), CD, Cm, fx, fz, my, T, qbar)


def _legacy_eval(model, t, y, act, rate, want_loads):
    if type(model).__name__ == "FlightModel":
        return legacy_rhs(model, t, y, act, rate, want_loads)
    return model._rhs(t, y, act, rate, want_loads)


def legacy_derivatives(model, t, y, act, act_rate):
    dy, loads = _legacy_eval(model, t, _floats(y), _floats(act), _floats(act_rate), True)
    return np.array(dy), loads


class LegacyFlightCore:
    """The previous FlightCore (state, actuators, rates as arrays; five evaluations per frame with a reply)."""

    def __init__(self, model, tp, *, altitude: float = 100.0, rate_hz: float = 250.0, y0=None, t0: float = 0.0):
        self.model = model
        self.dt = 1.0 / rate_hz
        self.t0 = self.t = t0
        self._rate = np.zeros(len(ACTUATORS))
        self.y = trim_state(tp, altitude, model.env.wind(t0)) if y0 is None else np.array(y0, float)
        self.act = np.array([tp.config[n] for n in ACTUATORS], float)
        self.cmd = self.act.copy()
        acts = model.aircraft.actuators
        self.rate = np.array([acts[n].rate for n in ACTUATORS])
        self.lo = np.array([acts[n].min for n in ACTUATORS])
        self.hi = np.array([acts[n].max for n in ACTUATORS])
        self.index = {n: k for k, n in enumerate(ACTUATORS)}
        self.steps = 0
        self.evaluations = 1
        self.loads = legacy_derivatives(model, self.t, self.y, self.act, np.zeros(len(ACTUATORS)))[1]

    def set_command(self, name: str, value: float) -> None:
        self.cmd[self.index[name]] = value

    def _act_at(self, h: float) -> list[float]:
        return [advance(p, c, r, h) for p, c, r in zip(self._act_l, self._cmd_l, self._rate_l)]

    def step(self) -> None:
        dt, t = self.dt, self.t
        y = self.y.tolist()
        self._act_l = a0 = self.act.tolist()
        self._cmd_l = self.cmd.tolist()
        self._rate_l = self.rate.tolist()
        hd = 0.5 * dt
        am, a1 = self._act_at(hd), self._act_at(dt)
        r0 = [(m - a) / hd for m, a in zip(am, a0)]
        r1 = [(b - m) / hd for b, m in zip(a1, am)]
        model = self.model

        def f(tt, yy, aa, rr):
            return _legacy_eval(model, tt, yy, aa, rr, False)[0]

        k1 = f(t, y, a0, r0)
        k2 = f(t + hd, [a + hd * b for a, b in zip(y, k1)], am, r0)
        k3 = f(t + hd, [a + hd * b for a, b in zip(y, k2)], am, r1)
        y4 = [a + dt * b for a, b in zip(y, k3)]
        k4, self.loads = _legacy_eval(model, t + dt, y4, a1, r1, True)
        self.evaluations += 4
        d6 = dt / 6.0
        self.y = np.array([a + d6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(y, k1, k2, k3, k4)])
        self.act = np.array(a1)
        self.steps += 1
        self.t = self.t0 + self.steps * dt
        self._rate = np.array(r1)

    def record(self) -> dict:
        self.evaluations += 1
        loads = legacy_derivatives(self.model, self.t, self.y, self.act, self._rate)[1]
        return state_record(self.t, self.y, self.act, self.cmd, loads, self.model.mass(dict(zip(ACTUATORS, self.act))))


class LegacyBackend(JsonBackend):
    """JsonBackend with the previous core, frame and reply code (same protocol, same replies)."""

    def _reset_state(self) -> None:
        super()._reset_state()
        tp = self.trim0
        self.core = LegacyFlightCore(self.model, tp, altitude=self.altitude0, rate_hz=1.0 / self.core.dt)

    def _frame(self, pwm, advance: bool) -> None:
        core = self.core
        if self.held or self.halted is not None:
            raise RuntimeError("the legacy baseline flies free only (start_free=True)")
        if not advance:  # the first frame
            return
        cmds = self.servo_map.commands(pwm)
        changed = {}
        for name, v in cmds.items():
            k = core.index[name]
            v = min(max(v, core.lo[k]), core.hi[k])
            core.cmd[k] = v
            if abs(v - self._last_cmd.get(name, math.inf)) > 1e-9:
                changed[name] = v
        if changed and self.recorder is not None:
            self._last_cmd.update(changed)
            p = dict(changed)
            p["source"] = "ardupilot"
            self.recorder.command(core.t, p)
        for _ in range(self._steps_per_frame):
            core.step()
        if not all(math.isfinite(v) for v in core.y.tolist()):
            raise FloatingPointError("the state is no longer finite")

    def _reply(self) -> bytes:
        core, m = self.core, self.model
        y = core.y.tolist()
        u, w, q, theta, x, z = y
        core.evaluations += 1
        loads = legacy_derivatives(m, core.t, y, core.act, core._rate)[1]
        mass = m.mass(dict(zip(ACTUATORS, core.act.tolist())))
        ct, st = math.cos(theta), math.sin(theta)
        eas = loads.V * math.sqrt(m.env.density(z) / RHO0)
        reply = encode_reply(core.t, (0.0, q, 0.0), (loads.fx / mass[0], 0.0, loads.fz / mass[0]), (x, 0.0, z),
                             (u * ct + w * st, 0.0, -u * st + w * ct), (0.0, theta, 0.0), eas)
        self._frames_since_log += 1
        if self.recorder is not None and self._frames_since_log >= getattr(self, "_log_every", 1):
            self._frames_since_log = 0
            self.recorder.state(core.t, state_record(core.t, core.y, core.act, core.cmd, loads, mass))
        return reply

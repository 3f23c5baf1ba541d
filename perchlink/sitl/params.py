"""Parameters: the named values a ground station reads and sets (PARAM_* messages).

:class:`ParamStore` holds :class:`Param` in a fixed order (the param_index); :class:`ParamsMixin`
builds the vehicle's parameters (actuator limits and rates, servo functions, sensor levels, wind,
lockstep, RC timeout) and answers PARAM_SET. The list is in docs/sitl.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from ..dynamics.model import ACTUATORS
from .telemetry import N_SERVOS, mavlink

#: Parameter-name prefix of each actuator.
PARAM_PREFIX = {"iota": "IOTA", "theta_b": "THETA_B", "theta_t": "THETA_T", "delta_e": "DELTA_E",
                "delta_a": "DELTA_A", "throttle": "THROTTLE"}


@dataclass
class Param:
    name: str
    value: float
    lo: float
    hi: float
    unit: str
    desc: str
    readonly: bool = False
    integer: bool = False
    apply: Callable[[float], str | None] | None = None  # returns a reason to refuse, or None


class ParamStore:
    """Named float parameters (PARAM_VALUE type REAL32), in a fixed order (the param_index)."""

    def __init__(self):
        self._p: dict[str, Param] = {}
        self._order: list[str] = []

    def add(self, p: Param) -> None:
        if len(p.name) > 16:
            raise ValueError(f"parameter name {p.name!r} is longer than 16 characters")
        self._p[p.name] = p
        self._order.append(p.name)

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._p

    def __getitem__(self, name: str) -> Param:
        return self._p[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, i: int) -> Param | None:
        return self._p[self._order[i]] if 0 <= i < len(self._order) else None

    def names(self) -> list[str]:
        return list(self._order)

    def values(self) -> dict[str, float]:
        return {n: self._p[n].value for n in self._order}

    def set(self, name: str, value: float) -> str | None:
        """Set a parameter; returns None on success or the reason it was refused (nothing changed)."""
        p = self._p.get(name)
        if p is None:
            return "no such parameter"
        if p.readonly:
            return "read-only"
        if not math.isfinite(value):
            return f"{value} is not finite"
        if p.integer:
            if abs(value - round(value)) > 1e-6:
                return f"{value:g} is not an integer"
            value = float(round(value))
        if value < p.lo - 1e-6 * max(1.0, abs(p.lo)) or value > p.hi + 1e-6 * max(1.0, abs(p.hi)):
            return f"{value:g} outside [{p.lo:g}, {p.hi:g}]"
        value = min(max(value, p.lo), p.hi)
        if p.apply is not None:
            why = p.apply(value)
            if why:
                return why
        p.value = value
        return None


def _param_id(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


class ParamsMixin:
    """The vehicle's parameters, for :class:`~perchlink.sitl.adapter.MavlinkAdapter`: builds
    ``params`` from the adapter's core, sensors, wind, servo map and lockstep settings, and applies
    what a ground station sets."""

    def _build_params(self) -> None:
        core = self.core
        acts = core.model.aircraft.actuators
        self._hard = {n: (acts[n].min, acts[n].max, acts[n].rate) for n in ACTUATORS}
        for n in ACTUATORS:
            k = core.index[n]
            pre = PARAM_PREFIX[n]
            conv = (lambda v: v) if n == "throttle" else math.degrees
            unit = "" if n == "throttle" else "deg"
            lo, hi, rate = self._hard[n]
            self.params.add(Param(f"{pre}_MIN", conv(core.lo[k]), conv(lo), conv(hi), unit,
                                  f"{n}: lower command limit (within the aircraft's)",
                                  apply=self._limit_setter(n, "min")))
            self.params.add(Param(f"{pre}_MAX", conv(core.hi[k]), conv(lo), conv(hi), unit,
                                  f"{n}: upper command limit (within the aircraft's)",
                                  apply=self._limit_setter(n, "max")))
            self.params.add(Param(f"{pre}_RATE", conv(core.rate[k]), conv(rate) * 0.01, conv(rate) * 10.0,
                                  unit + "/s" if unit else "1/s", f"{n}: rate limit",
                                  apply=self._rate_setter(n)))
        fnames = {0: None, **{i + 1: a for i, a in enumerate(ACTUATORS)}}
        for s in range(1, N_SERVOS + 1):
            cur = self.servo_map[s]
            self.params.add(Param(f"SERVO{s}_FUNCTION", float(ACTUATORS.index(cur) + 1 if cur else 0), 0, 6, "",
                                  "actuator on this servo channel: 0 none, 1 iota, 2 theta_b, 3 theta_t, "
                                  "4 delta_e, 5 delta_a, 6 throttle", integer=True,
                                  apply=self._servo_setter(s, fnames)))
        lv = self.sensors.levels if self.sensors is not None else None
        for name, attr, deg, unit, desc in (
                ("SIM_GYR_NOISE", "gyro_noise", True, "deg/s", "gyro white noise, 1 sigma per sample"),
                ("SIM_GYR_BIAS", "gyro_bias", True, "deg/s", "gyro bias, 1 sigma of the run's draw"),
                ("SIM_ACC_NOISE", "accel_noise", False, "m/s/s", "accelerometer white noise"),
                ("SIM_ACC_BIAS", "accel_bias", False, "m/s/s", "accelerometer bias level"),
                ("SIM_ARSPD_NOISE", "airspeed_noise", False, "m/s", "airspeed white noise"),
                ("SIM_BARO_NOISE", "baro_noise", False, "m", "barometric altitude white noise"),
                ("SIM_BARO_BIAS", "baro_bias", False, "m", "barometric altitude bias level"),
                ("SIM_AOA_NOISE", "alpha_noise", True, "deg", "alpha vane white noise"),
                ("SIM_AOA_BIAS", "alpha_bias", True, "deg", "alpha vane bias level")):
            v = getattr(lv, attr) if lv is not None else 0.0
            self.params.add(Param(name, math.degrees(v) if deg else v, 0.0, 100.0, unit, desc,
                                  readonly=self.sensors is None,
                                  apply=(lambda a, d: lambda x: self._level_set(a, math.radians(x) if d else x))(
                                      attr, deg)))
        self.params.add(Param("SIM_WIND_X", self.wind[0], -30.0, 30.0, "m/s",
                              "constant wind, earth x (north); the air moves with this velocity",
                              readonly=self._set_wind is None, apply=lambda v: self._wind_set(0, v)))
        self.params.add(Param("SIM_WIND_Z", self.wind[1], -15.0, 15.0, "m/s", "constant wind, earth z (down)",
                              readonly=self._set_wind is None, apply=lambda v: self._wind_set(1, v)))
        self.params.add(Param("SIM_RATE_HZ", 1.0 / core.dt, 0, 1e6, "Hz", "physics rate (read-only)",
                              readonly=True))
        self.params.add(Param("SIM_SPEEDUP", float(self.speedup) if not self.lockstep else 0.0, 0, 1e6, "",
                              "real-time factor (0 = lockstep; read-only)", readonly=True))
        self.params.add(Param("SIM_LOCK_STEPS", float(self.lock_steps), 1, 10000, "",
                              "physics steps per lockstep frame", integer=True, apply=self._lock_set))
        self.params.add(Param("RC_TIMEOUT", self.rc_timeout, 0.05, 60.0, "s",
                              "RC_CHANNELS_OVERRIDE failsafe: overrides end after this long without one",
                              apply=self._rc_timeout_set))

    def _limit_setter(self, n: str, which: str):
        def apply(v: float) -> str | None:
            core = self.core
            k = core.index[n]
            si = v if n == "throttle" else math.radians(v)
            lo, hi = (si, core.hi[k]) if which == "min" else (core.lo[k], si)
            if lo >= hi:
                return "MIN must stay below MAX"
            core.lo[k], core.hi[k] = lo, hi
            c = core.cmd[k]
            if c < lo or c > hi:
                core.set_command(n, min(max(c, lo), hi))
            return None
        return apply

    def _rate_setter(self, n: str):
        def apply(v: float) -> str | None:
            self.core.rate[self.core.index[n]] = v if n == "throttle" else math.radians(v)
            return None
        return apply

    def _servo_setter(self, s: int, fnames: dict[int, str | None]):
        def apply(v: float) -> None:
            self.servo_map[s] = fnames[int(v)]
        return apply

    def _level_set(self, attr: str, v: float) -> str | None:
        try:
            self.sensors.set_levels(**{attr: v})
        except ValueError as e:
            return str(e)
        return None

    def _wind_set(self, i: int, v: float) -> None:
        self.wind[i] = v
        self._set_wind(*self.wind)

    def _lock_set(self, v: float) -> None:
        self.lock_steps = int(v)

    def _rc_timeout_set(self, v: float) -> None:
        self.rc_timeout = v

    def param_value_msg(self, name: str):
        p = self.params[name]
        return mavlink.MAVLink_param_value_message(name.encode(), float(p.value), mavlink.MAV_PARAM_TYPE_REAL32,
                                                   len(self.params), self.params.index(name))

    def _param_set(self, link, addr, msg) -> None:
        name = _param_id(msg.param_id)
        c = self.counters
        if name not in self.params:
            c.inc("param_denied")
            self.statustext(f"PARAM_SET {name}: no such parameter", mavlink.MAV_SEVERITY_WARNING, link)
            return
        why = self.params.set(name, float(msg.param_value))
        if why:
            c.inc("param_denied")
            self.statustext(f"PARAM_SET {name}: {why}", mavlink.MAV_SEVERITY_WARNING, link)
        else:
            c.inc("param_sets")
            self.event("param", f"{name} = {self.params[name].value:g}")
        # The answer is always the current value (changed or not), to every link.
        self.send_all(self.param_value_msg(name))


__all__ = ["Param", "ParamStore", "ParamsMixin", "PARAM_PREFIX"]

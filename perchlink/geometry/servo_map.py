"""ArduPilot servo maps: which output channel drives which perchlink actuator, and how PWM becomes SI.

Plain data about an airframe, read by both sides of the loop: the JSON backend
(:mod:`perchlink.sitl.ardupilot`) converts each servo packet with :meth:`ServoChannel.value`, and the
log reader (:func:`perchlink.recording.sources.load_telemetry`) converts a DataFlash log's RCOU
columns with the same method, so a recorded PWM means the same actuator position on both sides.

A map is read from ``--servo-map FILE`` or from an ``[ardupilot]`` table in the aircraft file (the
same format: docs/sitl.md, sim/aircraft/README.md); else, for a shipped aircraft,
``sim/ardupilot/<stem>_servos.toml`` (the ARES-C: V-tail on 2 and 4, morph on 9, 10, 11); else
:func:`default_servo_map` (elevator 2, throttle 3, morph on 9, 10, 11). :func:`resolve_servo_map`
applies that order.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

SHIPPED_DIR = Path(__file__).resolve().parents[2] / "sim" / "ardupilot"
#: ArduPilot SERVOn_FUNCTION values under which the output PWM is the commanded PWM itself (0 disabled:
#: MAV_CMD_DO_SET_SERVO drives it; 1 RCPassThru): SERVOn_MIN/MAX/TRIM do not scale it.
PASS_THROUGH_FUNCTIONS = (0, 1)
#: The PWM range of a servo output, us (what a servo channel spans unless its map says otherwise).
PWM_MIN, PWM_MAX = 1000, 2000
#: Servo channel -> actuator of perchlink's own SITL and of its logs read without a map: the default of
#: the SITL's SERVOn_FUNCTION parameters (MAV_CMD_DO_SET_SERVO, SERVO_OUTPUT_RAW, RC_CHANNELS_OVERRIDE), the
#: channels model replay and the log reader map SERVO_OUTPUT_RAW through. (ArduPilot's defaults, without
#: the aileron on 1, are :func:`default_servo_map`.)
DEFAULT_SERVOS = {1: "delta_a", 2: "delta_e", 3: "throttle", 9: "iota", 10: "theta_b", 11: "theta_t"}


def pwm_to_si(pwm, lo: float, hi: float):
    """PWM over [PWM_MIN, PWM_MAX] to an actuator position over [lo, hi] (linear, not clamped): one
    value or an array. The inverse of :func:`perchlink.sitl.telemetry.si_to_pwm` inside the range."""
    return lo + (pwm - PWM_MIN) / (PWM_MAX - PWM_MIN) * (hi - lo)


@dataclass(frozen=True)
class ServoChannel:
    """One output channel: PWM ``pwm_min``/``pwm_trim``/``pwm_max`` -> actuator ``at_min``/``at_trim``/
    ``at_max`` (SI: rad, throttle 0..1), piecewise linear through the trim, clamped to the PWM range."""

    channel: int
    actuator: str
    pwm_min: int = PWM_MIN
    pwm_trim: int = (PWM_MIN + PWM_MAX) // 2
    pwm_max: int = PWM_MAX
    at_min: float = 0.0
    at_trim: float = 0.0
    at_max: float = 0.0
    #: ArduPilot's SERVOn_FUNCTION this channel expects (written to generated parameter files).
    function: int = 0

    def value(self, pwm):
        """The actuator position (SI) for ``pwm``: one value (the JSON backend, per packet) or an array
        (the log reader, a whole RCOU column); the same formula for both."""
        if np.ndim(pwm):
            p = np.clip(np.asarray(pwm, float), self.pwm_min, self.pwm_max)
            return np.where(p >= self.pwm_trim, self._above(p), self._below(p))
        p = min(max(pwm, self.pwm_min), self.pwm_max)
        return self._above(p) if p >= self.pwm_trim else self._below(p)

    def _above(self, p):
        span = self.pwm_max - self.pwm_trim
        return self.at_trim + (p - self.pwm_trim) / span * (self.at_max - self.at_trim) if span \
            else self.at_trim + 0 * p

    def _below(self, p):
        span = self.pwm_trim - self.pwm_min
        return self.at_trim + (self.pwm_trim - p) / span * (self.at_min - self.at_trim) if span \
            else self.at_trim + 0 * p

    def pwm(self, value: float) -> int:
        """The PWM that gives ``value`` (the inverse of :meth:`value`, clamped)."""
        for (p0, v0), (p1, v1) in (((self.pwm_min, self.at_min), (self.pwm_trim, self.at_trim)),
                                   ((self.pwm_trim, self.at_trim), (self.pwm_max, self.at_max))):
            lo, hi = min(v0, v1), max(v0, v1)
            if lo - 1e-12 <= value <= hi + 1e-12 and v1 != v0:
                return int(round(p0 + (value - v0) / (v1 - v0) * (p1 - p0)))
        ends = [(abs(value - self.at_min), self.pwm_min), (abs(value - self.at_max), self.pwm_max)]
        return min(ends)[1]


@dataclass(frozen=True)
class ServoMap:
    channels: tuple[ServoChannel, ...]
    source: str = "default"

    def __post_init__(self):
        seen = set()
        for c in self.channels:
            if c.channel in seen:
                raise InputError(f"servo map ({self.source}): channel {c.channel} given twice")
            seen.add(c.channel)

    @property
    def throttle(self) -> ServoChannel | None:
        return next((c for c in self.channels if c.actuator == "throttle"), None)

    def for_actuator(self, name: str) -> list[ServoChannel]:
        return [c for c in self.channels if c.actuator == name]

    def commands(self, pwm) -> dict[str, float]:
        """Actuator commands from one packet's PWM values (channel 1 = pwm[0]); channels reading 0 or
        beyond the packet are skipped; several channels on one actuator are averaged."""
        key = tuple(pwm[c.channel - 1] if c.channel <= len(pwm) else -1 for c in self.channels)
        cache = self.__dict__.setdefault("_cache", {})
        hit = cache.get(key)
        if hit is not None:
            return hit
        if len(cache) > 4096:
            cache.clear()
        cache[key] = out = self._commands(pwm)
        return out

    def _commands(self, pwm) -> dict[str, float]:
        acc: dict[str, list[float]] = {}
        n = len(pwm)
        for c in self.channels:
            if c.channel > n:
                continue
            p = pwm[c.channel - 1]
            if p == 0:
                continue
            acc.setdefault(c.actuator, []).append(c.value(p))
        return {k: sum(v) / len(v) for k, v in acc.items()}

    def describe(self) -> str:
        parts = []
        for c in sorted(self.channels, key=lambda c: c.channel):
            unit = (lambda v: f"{v:g}") if c.actuator == "throttle" else (lambda v: f"{math.degrees(v):g} deg")
            parts.append(f"{c.channel}->{c.actuator} ({c.pwm_min}/{c.pwm_trim}/{c.pwm_max} us = "
                         f"{unit(c.at_min)}/{unit(c.at_trim)}/{unit(c.at_max)})")
        return f"servo map ({self.source}): " + ", ".join(parts)


#: ArduPilot output functions (SERVOn_FUNCTION) by actuator: elevator 19, throttle 70, flap 3 (symmetric
#: flaperons), the morph degrees of freedom 0 (disabled: ArduPlane's DO_SET_SERVO then drives them).
DEFAULT_FUNCTIONS = {"delta_e": 19, "throttle": 70, "delta_a": 3, "iota": 0, "theta_b": 0, "theta_t": 0}


def _channel(aircraft, ch: int, actuator: str, *, reverse: bool = False, pwm_min: int = PWM_MIN, pwm_max: int = PWM_MAX,
             pwm_trim: int | None = None, at_min: float | None = None, at_max: float | None = None,
             at_trim: float | None = None, function: int | None = None) -> ServoChannel:
    a = aircraft.actuators[actuator]
    if function is None:
        function = DEFAULT_FUNCTIONS.get(actuator, 0)
    if at_min is None or at_max is None:
        if a.kind == "control":
            # ArduPilot's positive output (PWM above trim) is nose up / flap down: a perchlink elevator
            # (trailing edge down positive) runs the other way, a flap (flaperon, delta_a) the same way.
            lim = min(abs(a.min), abs(a.max))
            lo, hi = (lim, -lim) if actuator == "delta_e" else (-lim, lim)
        else:  # throttle, morph: the actuator's range, like the standalone SITL's servo commands
            lo, hi = a.min, a.max
        at_min = lo if at_min is None else at_min
        at_max = hi if at_max is None else at_max
    if reverse:
        at_min, at_max = at_max, at_min
    if pwm_trim is None:
        pwm_trim = (pwm_min + pwm_max) // 2
    if at_trim is None:
        at_trim = at_min + (pwm_trim - pwm_min) / (pwm_max - pwm_min) * (at_max - at_min)
    return ServoChannel(ch, actuator, pwm_min, pwm_trim, pwm_max, at_min, at_trim, at_max, function)


def default_servo_map(aircraft) -> ServoMap:
    """A conventional setup: elevator on 2 and throttle on 3 (ArduPlane's defaults; aileron 1 and
    rudder 4 unused: roll and yaw are held), the morph degrees of freedom iota, theta_b, theta_t on
    9, 10, 11 (give them SERVOn_FUNCTION 0 so a ground station's DO_SET_SERVO moves them)."""
    chans = [_channel(aircraft, 2, "delta_e"), _channel(aircraft, 3, "throttle")]
    chans += [_channel(aircraft, n, a) for n, a in ((9, "iota"), (10, "theta_b"), (11, "theta_t"))]
    return ServoMap(tuple(chans), "default: elevator 2, throttle 3, morph 9-11")


def parse_servo_map(data: dict, aircraft, source: str) -> ServoMap:
    """An ``[ardupilot]`` table (``[[ardupilot.servo]]`` entries) as a ServoMap; errors name the field."""
    ap = data.get("ardupilot")
    if not isinstance(ap, dict):
        raise InputError("no [ardupilot] table", file=source)
    entries = ap.get("servo")
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        raise InputError("expected [[ardupilot.servo]] entries", file=source, field="ardupilot.servo")
    known = {"channel", "actuator", "pwm_min", "pwm_trim", "pwm_max", "reversed", "at_min_deg", "at_max_deg",
             "at_trim_deg", "at_min", "at_max", "at_trim", "function"}
    chans = []
    for i, e in enumerate(entries):
        where = f"ardupilot.servo[{i}]"
        bad = sorted(set(e) - known)
        if bad:
            raise InputError(f"unknown field(s) {', '.join(bad)} (known: {', '.join(sorted(known))})", file=source,
                             field=where)

        def integer(k, default=None, lo=0, hi=65535, e=e, where=where):
            v = e.get(k, default)
            if v is None:
                raise InputError("missing required field", file=source, field=f"{where}.{k}")
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise InputError(f"must be an integer in {lo}..{hi}, got {v!r}", file=source, field=f"{where}.{k}")
            return v

        ch = integer("channel", lo=1, hi=32)
        act = e.get("actuator")
        if act not in aircraft.actuators:
            raise InputError(f"unknown actuator {act!r} (known: {', '.join(aircraft.actuators)})", file=source,
                             field=f"{where}.actuator")
        thr = aircraft.actuators[act].kind == "throttle"
        vals = {}
        for k in ("at_min", "at_max", "at_trim"):
            kk = k if thr else k + "_deg"
            other = k + "_deg" if thr else k
            if other in e:
                raise InputError(f"use {kk} for a {'throttle' if thr else 'angle'} actuator", file=source,
                                 field=f"{where}.{other}")
            if kk in e:
                v = e[kk]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise InputError(f"must be a finite number, got {v!r}", file=source, field=f"{where}.{kk}")
                vals[k] = float(v) if thr else math.radians(v)
        pmin, pmax = integer("pwm_min", PWM_MIN), integer("pwm_max", PWM_MAX)
        if not pmin < pmax:
            raise InputError(f"pwm_min {pmin} must be below pwm_max {pmax}", file=source, field=where)
        ptrim = integer("pwm_trim", (pmin + pmax) // 2)
        if not pmin <= ptrim <= pmax:
            raise InputError(f"pwm_trim {ptrim} outside [{pmin}, {pmax}]", file=source, field=f"{where}.pwm_trim")
        rev = e.get("reversed", False)
        if not isinstance(rev, bool):
            raise InputError(f"must be true or false, got {rev!r}", file=source, field=f"{where}.reversed")
        fn = integer("function", DEFAULT_FUNCTIONS.get(act, 0), hi=255)
        chans.append(_channel(aircraft, ch, act, reverse=rev, pwm_min=pmin, pwm_max=pmax, pwm_trim=ptrim,
                              function=fn, **vals))
    return ServoMap(tuple(chans), str(source))


def load_servo_map(path: str | Path, aircraft) -> ServoMap:
    """A servo-map TOML file (``[[ardupilot.servo]]`` entries, as in an aircraft file)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("servo map file not found", file=p)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"not valid TOML: {e}", file=p) from None
    return parse_servo_map(data, aircraft, str(p))


def aircraft_servo_map(aircraft) -> ServoMap | None:
    """The ``[ardupilot]`` table of the aircraft file, if it has one."""
    if not aircraft.text:
        return None
    data = tomllib.loads(aircraft.text)
    if "ardupilot" not in data:
        return None
    return parse_servo_map(data, aircraft, aircraft.source or aircraft.name)


def shipped_servo_map_path(aircraft) -> Path | None:
    """``sim/ardupilot/<stem>_servos.toml`` for a shipped aircraft file ``sim/aircraft/<stem>.toml``."""
    if not aircraft.source:
        return None
    src = Path(aircraft.source).resolve()
    if src.parent != SHIPPED_DIR.parent / "aircraft":
        return None
    p = SHIPPED_DIR / f"{src.stem}_servos.toml"
    return p if p.is_file() else None


def resolve_servo_map(aircraft, servo_map: ServoMap | str | Path | None = None) -> ServoMap:
    """``servo_map`` (a map or a file), else the aircraft file's ``[ardupilot]`` table, else the shipped
    map of a shipped aircraft (``sim/ardupilot/<stem>_servos.toml``: the ARES-C's V-tail and morph
    channels, matching ``sim/ardupilot/ares_c.parm``), else :func:`default_servo_map`."""
    if isinstance(servo_map, ServoMap):
        return servo_map
    if servo_map is not None:
        return load_servo_map(servo_map, aircraft)
    own = aircraft_servo_map(aircraft)
    if own is not None:
        return own
    shipped = shipped_servo_map_path(aircraft)
    if shipped is not None:
        return load_servo_map(shipped, aircraft)
    return default_servo_map(aircraft)


__all__ = ["ServoChannel", "ServoMap", "DEFAULT_FUNCTIONS", "PASS_THROUGH_FUNCTIONS", "SHIPPED_DIR", "PWM_MIN",
           "PWM_MAX", "DEFAULT_SERVOS", "pwm_to_si",
           "default_servo_map", "parse_servo_map", "load_servo_map", "aircraft_servo_map", "shipped_servo_map_path",
           "resolve_servo_map"]

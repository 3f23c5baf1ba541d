"""Environment: ISA atmosphere, gravity, constant wind, discrete (1 - cos) gusts and light turbulence.

Earth frame of the longitudinal plane: x forward (along the initial heading), z down.

:class:`Turbulence` is a simple band-limited random gust field for robustness tests, not a
turbulence model of any standard (no Dryden/von Karman filters, no dependence on airspeed or
altitude): a sum of sinusoids with seeded random phases whose amplitudes follow a first-order
spectrum ``S(f) ~ 1 / (1 + (f / f_c)^2)`` between ``f_c / 50`` and ``50 f_c``, scaled to the given
rms. The frequencies are drawn at random inside equal log-spaced bands (400 of them), so the field is
broadband, not a set of tones an identification could take for a mode. Being a fixed function of time,
it is the same at every integrator stage and step size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G0 = 9.80665  # m/s^2
RHO0 = 1.225  # kg/m^3, ISA sea level
T0 = 288.15  # K
P0 = 101325.0  # Pa
LAPSE = 0.0065  # K/m
R_AIR = 287.05287  # J/(kg K)
MU0 = 1.789e-5  # Pa s


def isa(altitude_m: float) -> tuple[float, float, float]:
    """(density kg/m^3, pressure Pa, temperature K) of the ISA troposphere at a geometric altitude."""
    h = min(max(altitude_m, -500.0), 11000.0)
    t = T0 - LAPSE * h
    p = P0 * (t / T0) ** (G0 / (LAPSE * R_AIR))
    return p / (R_AIR * t), p, t


@dataclass(frozen=True)
class Gust:
    """A discrete 1-cos gust in earth axes: velocity (wx, wz) reached at mid-duration."""

    t_start: float
    duration: float
    wx: float = 0.0
    wz: float = 0.0

    def at(self, t: float) -> tuple[float, float]:
        s = (t - self.t_start) / self.duration
        if s <= 0.0 or s >= 1.0:
            return 0.0, 0.0
        k = 0.5 * (1.0 - math.cos(2.0 * math.pi * s))
        return k * self.wx, k * self.wz


@dataclass(frozen=True)
class Turbulence:
    """Band-limited random gusts in earth axes (module docstring): rms ``sigma_x``, ``sigma_z`` (m/s),
    corner frequency ``corner_hz``, active from ``t_start`` to ``t_end`` with 1 s cosine ramps at both
    ends; ``seed`` fixes the phases. Goes into :attr:`Environment.gusts` (anything with ``at(t)``)."""

    sigma_x: float
    sigma_z: float
    corner_hz: float = 0.1
    seed: int = 0
    t_start: float = 0.0
    t_end: float = math.inf
    components: int = 400

    def __post_init__(self):
        for k in ("sigma_x", "sigma_z"):
            if not (math.isfinite(getattr(self, k)) and getattr(self, k) >= 0):
                raise ValueError(f"turbulence {k} must be finite and >= 0")
        if not (self.corner_hz > 0 and math.isfinite(self.corner_hz)):
            raise ValueError("turbulence corner_hz must be > 0")
        fc = self.corner_hz
        rng = np.random.default_rng(np.random.SeedSequence(int(self.seed)))
        edges = np.geomspace(fc / 50.0, 50.0 * fc, self.components + 1)
        f = edges[:-1] * (edges[1:] / edges[:-1]) ** rng.uniform(0.0, 1.0, self.components)
        amp = np.sqrt(2.0 * np.diff(edges) / (1.0 + (f / fc) ** 2))
        amp /= math.sqrt(float(np.sum(amp ** 2)) / 2.0)  # unit rms over the band
        ph = rng.uniform(0.0, 2 * math.pi, (2, len(f)))
        object.__setattr__(self, "_w", 2 * math.pi * f)
        object.__setattr__(self, "_amp", amp)
        object.__setattr__(self, "_ph", ph)

    def at(self, t: float) -> tuple[float, float]:
        if t <= self.t_start or t >= self.t_end:
            return 0.0, 0.0
        ramp = min(1.0, t - self.t_start, self.t_end - t)
        k = 0.5 * (1.0 - math.cos(math.pi * ramp)) if ramp < 1.0 else 1.0
        arg = self._w * t
        ux = float(self._amp @ np.cos(arg + self._ph[0]))
        uz = float(self._amp @ np.cos(arg + self._ph[1]))
        return k * self.sigma_x * ux, k * self.sigma_z * uz


@dataclass(frozen=True)
class Environment:
    """Atmosphere and wind. ``altitude_m`` is the altitude of earth z = 0 (z down)."""

    altitude_m: float = 0.0
    wind_x: float = 0.0  # constant wind, earth axes, m/s (the air moves with this velocity)
    wind_z: float = 0.0
    gusts: tuple = field(default_factory=tuple)  # Gust and Turbulence: anything with at(t) -> (wx, wz)
    g: float = G0
    constant_density: bool = True  # density of altitude_m throughout (the paper's flights stay low)

    def density(self, z: float) -> float:
        return isa(self.altitude_m if self.constant_density else self.altitude_m - z)[0]

    def wind(self, t: float) -> tuple[float, float]:
        wx, wz = self.wind_x, self.wind_z
        for g in self.gusts:
            gx, gz = g.at(t)
            wx += gx
            wz += gz
        return wx, wz

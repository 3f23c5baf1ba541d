"""Environment: ISA atmosphere, gravity, constant wind and discrete (1 - cos) gusts.

Earth frame of the longitudinal plane: x forward (along the initial heading), z down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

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
class Environment:
    """Atmosphere and wind. ``altitude_m`` is the altitude of earth z = 0 (z down)."""

    altitude_m: float = 0.0
    wind_x: float = 0.0  # constant wind, earth axes, m/s (the air moves with this velocity)
    wind_z: float = 0.0
    gusts: tuple[Gust, ...] = field(default_factory=tuple)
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

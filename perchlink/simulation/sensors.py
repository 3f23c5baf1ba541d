"""A seeded sensor model: what an autopilot's IMU, pitot, barometer and alpha vane would read.

:class:`SensorModel` turns one ``/sim/state`` record (:func:`perchlink.simulation.simulator.state_record`)
into one set of measurements. It is pure in the sense that matters for reuse: no I/O, no clock,
no global random state; the same levels, seed and sequence of calls give the same numbers, so the
SITL (``perchlink sitl --noise``) and the batch simulator (``perchlink simulate --noise``) can share
it and a lockstep run is reproducible. Truth stays in the record; the measurements are a new dict.

Per channel: ``measured = truth + bias + noise``. ``noise`` is white (one independent Gaussian draw
per call, standard deviation ``<channel>_noise``); ``bias`` is constant over a run, ``<channel>_bias``
times one standard-normal draw made from the seed when the model is built (so changing a bias level
rescales the same draw and does not disturb the noise sequence). Levels of zero give truth exactly.

The GPS receiver measures the ground (inertial) velocity, north and down: ``gps_vn``, ``gps_vd`` =
truth + white noise (``gps_vel_noise`` horizontal, ``gps_vz_noise`` vertical; a u-blox class receiver
reads ~0.1 and ~0.2 m/s). In wind it differs from the air-relative velocity the pitot and vane see,
which is what lets an analysis estimate the wind. Its noise comes from a third random stream spawned
from the seed, so adding it left every other channel's draws as they were.

Axes and units: body axes x forward, z down (FRD, as MAVLink's HIGHRES_IMU); SI (rad, rad/s, m/s^2,
m/s, m, Pa, K). The accelerometer reads specific force, ``(fx, fz) / m`` (all non-gravitational
forces over the mass), so level flight reads about ``accel_z = -g``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from functools import cached_property

import numpy as np

from ..dynamics.environment import isa

#: Measurement channels that carry noise, in the order of the random draws.
CHANNELS = ("gyro", "accel_x", "accel_z", "airspeed", "baro", "alpha")


@dataclass(frozen=True)
class SensorLevels:
    """Standard deviations of white noise (per sample) and of the constant bias draw, SI units."""

    gyro_noise: float = 0.0  # rad/s
    gyro_bias: float = 0.0  # rad/s
    accel_noise: float = 0.0  # m/s^2 (each axis)
    accel_bias: float = 0.0  # m/s^2 (each axis)
    airspeed_noise: float = 0.0  # m/s
    baro_noise: float = 0.0  # m of altitude
    baro_bias: float = 0.0  # m of altitude
    alpha_noise: float = 0.0  # rad
    alpha_bias: float = 0.0  # rad
    gps_vel_noise: float = 0.0  # m/s, GPS ground velocity, horizontal
    gps_vz_noise: float = 0.0  # m/s, GPS ground velocity, vertical

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"sensor level {f.name} must be a finite number >= 0, got {v!r}")

    @staticmethod
    def typical() -> SensorLevels:
        """Levels of a small-UAV MEMS IMU, a pitot tube, a MEMS barometer and an alpha vane."""
        return SensorLevels(gyro_noise=math.radians(0.3), gyro_bias=math.radians(0.1), accel_noise=0.05,
                            accel_bias=0.02, airspeed_noise=0.3, baro_noise=0.3, baro_bias=0.5,
                            alpha_noise=math.radians(0.5), alpha_bias=math.radians(0.3), gps_vel_noise=0.1,
                            gps_vz_noise=0.2)

    @cached_property
    def any(self) -> bool:
        """Whether any level is above zero (frozen: computed once; the SITL asks on every step)."""
        return any(getattr(self, f.name) > 0 for f in fields(self))

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


class SensorModel:
    """``SensorModel(levels, seed).measure(t, record) -> dict`` (see the module docstring).

    ``field_elevation`` is the altitude (m, ISA) of earth z = 0, i.e. ``Environment.altitude_m``:
    static pressure and temperature are the ISA values at ``field_elevation + altitude``.
    """

    def __init__(self, levels: SensorLevels | None = None, seed: int = 0, *, field_elevation: float = 0.0):
        self.levels = levels or SensorLevels()
        self.seed = int(seed)
        self.field_elevation = float(field_elevation)
        ss = np.random.SeedSequence(self.seed)
        bias_ss, noise_ss = ss.spawn(2)
        # One unit bias draw per biased channel (gyro, accel x, accel z, baro, alpha), fixed for the run.
        self._unit_bias = np.random.default_rng(bias_ss).standard_normal(5)
        self._rng = np.random.default_rng(noise_ss)
        self._gps_rng = np.random.default_rng(ss.spawn(1)[0])  # the third child: GPS, added later
        self.samples = 0

    def set_levels(self, **changes: float) -> None:
        """Change some levels (keyword names of :class:`SensorLevels`); raises ValueError if invalid."""
        self.levels = replace(self.levels, **changes)

    @property
    def biases(self) -> dict[str, float]:
        """The constant biases currently applied (level times the run's unit draw), SI."""
        L, b = self.levels, self._unit_bias
        return {"gyro": L.gyro_bias * b[0], "accel_x": L.accel_bias * b[1], "accel_z": L.accel_bias * b[2],
                "baro": L.baro_bias * b[3], "alpha": L.alpha_bias * b[4]}

    def measure(self, t: float, record: dict) -> dict:
        """Measurements for one ``/sim/state`` record; keys:

        ``t``; ``gyro_y`` (pitch rate, rad/s); ``accel_x``, ``accel_z`` (specific force, body FRD,
        m/s^2); ``airspeed`` (m/s, >= 0); ``baro_alt`` (m above earth z = 0); ``pressure`` (static,
        Pa, ISA at the measured altitude); ``temperature`` (K); ``diff_pressure`` (Pa, pitot
        dynamic pressure at the measured airspeed); ``alpha`` (vane, rad); ``gps_vn``, ``gps_vd``
        (GPS ground velocity north and down, m/s; from the record's inertial u, w, theta).
        """
        L = self.levels
        n = self._rng.standard_normal(len(CHANNELS))
        self.samples += 1
        ub = self._unit_bias
        m = record["mass"]
        alt_true = record["altitude"] if "altitude" in record else -record["z"]
        baro_alt = alt_true + L.baro_bias * ub[3] + L.baro_noise * n[4]
        rho, p, temp = isa(self.field_elevation + baro_alt)
        _, _, t_true = isa(self.field_elevation + alt_true)
        airspeed = max(record["V"] + L.airspeed_noise * n[3], 0.0)
        ng = self._gps_rng.standard_normal(2)
        ct, st = math.cos(record["theta"]), math.sin(record["theta"])
        vn = record["u"] * ct + record["w"] * st
        vd = -record["u"] * st + record["w"] * ct
        return {
            "t": float(t),
            "gyro_y": record["q"] + L.gyro_bias * ub[0] + L.gyro_noise * n[0],
            "accel_x": record["fx"] / m + L.accel_bias * ub[1] + L.accel_noise * n[1],
            "accel_z": record["fz"] / m + L.accel_bias * ub[2] + L.accel_noise * n[2],
            "airspeed": airspeed,
            "baro_alt": baro_alt,
            "pressure": p,
            "temperature": t_true,
            "diff_pressure": 0.5 * rho * airspeed * airspeed,
            "alpha": record["alpha"] + L.alpha_bias * ub[4] + L.alpha_noise * n[5],
            "gps_vn": vn + L.gps_vel_noise * ng[0],
            "gps_vd": vd + L.gps_vz_noise * ng[1],
        }


__all__ = ["SensorLevels", "SensorModel", "CHANNELS"]

"""The seeded sensor model (perchlink.simulation.sensors) and the shared telemetry encoding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perchlink.dynamics.environment import G0, isa
from perchlink.simulation.sensors import SensorLevels, SensorModel


def record(**over) -> dict:
    r = {"t": 1.0, "u": 22.0, "w": 1.5, "q": 0.02, "theta": 0.07, "x": 10.0, "z": -100.0, "altitude": 100.0,
         "V": math.hypot(22.0, 1.5), "alpha": math.atan2(1.5, 22.0), "gamma": 0.0, "fx": 1.2, "fz": -40.0,
         "mass": 4.08, "throttle": 0.4, "throttle_cmd": 0.4}
    for n in ("iota", "theta_b", "theta_t", "delta_e", "delta_a"):
        r[n] = r[n + "_cmd"] = 0.0
    r.update(over)
    return r


def test_zero_levels_give_the_truth():
    r = record()
    m = SensorModel().measure(r["t"], r)
    assert m["gyro_y"] == r["q"] and m["alpha"] == r["alpha"] and m["airspeed"] == r["V"]
    assert m["accel_x"] == pytest.approx(1.2 / 4.08) and m["accel_z"] == pytest.approx(-40.0 / 4.08)
    rho, p, temp = isa(100.0)
    assert m["baro_alt"] == 100.0 and m["pressure"] == pytest.approx(p) and m["temperature"] == pytest.approx(temp)
    assert m["diff_pressure"] == pytest.approx(0.5 * rho * r["V"] ** 2)
    # field elevation shifts the atmosphere, not the altitude above the field
    m2 = SensorModel(field_elevation=1500.0).measure(r["t"], r)
    assert m2["baro_alt"] == 100.0 and m2["pressure"] == pytest.approx(isa(1600.0)[1])


def test_same_seed_same_numbers_other_seed_other_numbers():
    L = SensorLevels.typical()
    r = record()
    first = SensorModel(L, 7).measure(0.0, r)
    s1, s2, s3 = SensorModel(L, 7), SensorModel(L, 7), SensorModel(L, 8)
    seq1 = [s1.measure(k * 0.004, r)["gyro_y"] for k in range(50)]
    seq2 = [s2.measure(k * 0.004, r)["gyro_y"] for k in range(50)]
    seq3 = [s3.measure(k * 0.004, r)["gyro_y"] for k in range(50)]
    assert seq1 == seq2 and seq1 != seq3
    assert first["gyro_y"] == seq1[0]
    # the record (truth) is not modified
    assert r["q"] == 0.02 and "gyro_y" not in r


def test_noise_statistics_and_constant_bias():
    L = SensorLevels(gyro_noise=0.01, gyro_bias=0.005, accel_noise=0.2, airspeed_noise=0.5, baro_noise=1.0,
                     baro_bias=2.0, alpha_noise=math.radians(1.0))
    s = SensorModel(L, seed=3)
    r = record()
    ms = [s.measure(k * 0.004, r) for k in range(6000)]
    g = np.array([m["gyro_y"] for m in ms]) - r["q"]
    b = s.biases
    assert b["gyro"] != 0 and abs(b["gyro"]) < 4 * 0.005
    assert np.mean(g) == pytest.approx(b["gyro"], abs=4 * 0.01 / math.sqrt(6000))
    assert np.std(g) == pytest.approx(0.01, rel=0.05)
    az = np.array([m["accel_z"] for m in ms]) - r["fz"] / r["mass"]
    assert np.std(az) == pytest.approx(0.2, rel=0.05) and b["accel_z"] == 0.0  # accel bias level 0
    h = np.array([m["baro_alt"] for m in ms]) - 100.0
    assert np.std(h) == pytest.approx(1.0, rel=0.05) and np.mean(h) == pytest.approx(b["baro"], abs=0.06)
    al = np.array([m["alpha"] for m in ms]) - r["alpha"]
    assert np.std(al) == pytest.approx(math.radians(1.0), rel=0.05)
    # pressure follows the measured altitude
    m = ms[0]
    assert m["pressure"] == pytest.approx(isa(m["baro_alt"])[1])


def test_levels_change_at_run_time_without_disturbing_the_bias_draw():
    s = SensorModel(SensorLevels(gyro_bias=0.01), seed=5)
    b1 = s.biases["gyro"]
    s.set_levels(gyro_bias=0.02, gyro_noise=0.0)
    assert s.biases["gyro"] == pytest.approx(2 * b1)
    with pytest.raises(ValueError):
        s.set_levels(gyro_noise=-1.0)
    with pytest.raises(ValueError):
        SensorLevels(alpha_noise=math.nan)
    assert s.levels.gyro_bias == 0.02


def test_airspeed_never_negative_and_level_flight_reads_minus_g():
    s = SensorModel(SensorLevels(airspeed_noise=5.0), seed=1)
    r = record(V=0.5)
    assert min(s.measure(0.0, r)["airspeed"] for _ in range(500)) >= 0.0
    r = record(fx=0.0, fz=-4.08 * G0)
    assert SensorModel().measure(0.0, r)["accel_z"] == pytest.approx(-G0)


def test_encoder_units_and_batch_telemetry_rates():
    from perchlink.sitl.telemetry import BATCH_RATES, DEFAULT_SERVOS, TelemetryEncoder, batch_telemetry

    lim = {"iota": (-0.26, 0.0), "theta_b": (-1.05, 0.0), "theta_t": (-1.3, 0.26), "delta_e": (-0.35, 0.35),
           "delta_a": (-0.35, 0.35), "throttle": (0.0, 1.0)}
    enc = TelemetryEncoder(lambda n: lim[n])
    r = record(delta_e=0.175, iota=-0.13)
    m = SensorModel().measure(1.0, r)
    sor = enc.encode("SERVO_OUTPUT_RAW", 1.0, r, m)
    assert sor.servo2_raw == 1750 and sor.servo9_raw == 1500 and sor.servo3_raw == 1400 and sor.servo4_raw == 0
    assert set(DEFAULT_SERVOS) == {1, 2, 3, 9, 10, 11}
    hud = enc.encode("VFR_HUD", 1.0, r, m)
    vd = -22.0 * math.sin(0.07) + 1.5 * math.cos(0.07)
    assert hud.climb == pytest.approx(-vd, rel=1e-6) and hud.throttle == 40
    aoa = enc.encode("AOA_SSA", 1.0, r, m)
    assert aoa.AOA == pytest.approx(math.degrees(r["alpha"])) and aoa.time_usec == 1000000

    class Rec:
        def __init__(self):
            self.mav, self.msgs = [], []

        def mavlink(self, t, msg, direction):
            self.mav.append((t, msg.get_type(), msg.get_srcSystem(), bytes(msg.get_msgbuf())))

        def message(self, topic, t, payload):
            self.msgs.append(topic)

    class Model:
        class env:
            altitude_m = 0.0

        class aircraft:
            actuators = {n: type("A", (), {"min": lo, "max": hi}) for n, (lo, hi) in lim.items()}

    rec = Rec()
    tel = batch_telemetry(rec, Model, seed=1)
    for k in range(501):  # 2 s at 250 Hz
        tel(k * 0.004, record(t=k * 0.004))
    counts = {}
    for _, name, sysid, _raw in rec.mav:
        counts[name] = counts.get(name, 0) + 1
        assert sysid == 1
    for name, hz in BATCH_RATES.items():
        assert counts[name] == round(2 * hz) + 1, name
    assert rec.msgs == ["/sim/sensors"] * 501
    seqs = [raw[4] for *_, raw in rec.mav]
    assert seqs[:3] == [0, 1, 2]

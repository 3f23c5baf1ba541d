"""The servo PWM -> elevator mapping of perchlink.recording.sources against ArduPilot's own scaling rules
(SRV_Channel::pwm_from_angle and Plane::channel_function_mixer, written out here independently)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perchlink.recording.sources import deflection, elevator_from_pwm, normalized_from_pwm, throttle_from_pwm


def ap_pwm_from_angle(scaled: float, mn: float, mx: float, trim: float, rev: bool) -> float:
    """ArduPilot: scaled -4500..4500 -> PWM (reversal first, each side to its own end point)."""
    if rev:
        scaled = -scaled
    return trim + scaled * ((mx - trim) if scaled > 0 else (trim - mn)) / 4500.0


def test_single_elevator_reversed_and_asymmetric_end_points():
    mn, mx, trim = 1000.0, 1900.0, 1600.0  # 600 us below trim, 300 above
    params = {"SERVO2_FUNCTION": 19, "SERVO2_MIN": mn, "SERVO2_MAX": mx, "SERVO2_TRIM": trim, "SERVO2_REVERSED": 1}
    e_true = np.array([-1.0, -0.5, -0.1, 0.0, 0.2, 0.7, 1.0])
    pwm = np.array([ap_pwm_from_angle(4500 * x, mn, mx, trim, True) for x in e_true])
    # reversed: full nose-up (+1) is the low end
    assert pwm[-1] == pytest.approx(mn) and pwm[0] == pytest.approx(mx)
    e, how = elevator_from_pwm({1: np.full(7, 1500.0), 2: pwm}, params)
    assert "SERVO2" in how
    assert np.allclose(e, e_true, atol=1e-12)
    # not reversed: the same PWM reads the other way
    e2, _ = elevator_from_pwm({2: pwm}, {**params, "SERVO2_REVERSED": 0})
    assert np.allclose(e2, -e_true)


def test_vtail_mixed_back_to_symmetric_elevator():
    gain = 0.5
    params = {"SERVO5_FUNCTION": 79, "SERVO6_FUNCTION": 80, "MIXING_GAIN": gain,
              "SERVO5_MIN": 1100, "SERVO5_MAX": 1900, "SERVO5_TRIM": 1500, "SERVO5_REVERSED": 0,
              "SERVO6_MIN": 1050, "SERVO6_MAX": 1950, "SERVO6_TRIM": 1520, "SERVO6_REVERSED": 1}
    rng = np.random.default_rng(3)
    elev = rng.uniform(-1, 1, 50) * 4500 * 0.9
    rud = rng.uniform(-1, 1, 50) * 4500 * 0.9
    # Plane::channel_function_mixer(k_rudder, k_elevator, k_vtail_right, k_vtail_left)
    right = np.clip((elev - rud) * gain, -4500, 4500)
    left = np.clip((elev + rud) * gain, -4500, 4500)
    pwm_l = np.array([ap_pwm_from_angle(v, 1100, 1900, 1500, False) for v in left])
    pwm_r = np.array([ap_pwm_from_angle(v, 1050, 1950, 1520, True) for v in right])
    e, how = elevator_from_pwm({5: pwm_l, 6: pwm_r}, params)
    assert "V-tail" in how
    assert np.allclose(e, elev / 4500, atol=1e-9)  # the rudder cancels
    # elevons: the same mixer with the aileron
    p2 = dict(params, SERVO5_FUNCTION=77, SERVO6_FUNCTION=78)
    e3, how3 = elevator_from_pwm({5: pwm_l, 6: pwm_r}, p2)
    assert "elevons" in how3 and np.allclose(e3, elev / 4500, atol=1e-9)


def test_old_rc_layout_and_no_elevator():
    # ArduPlane 3.x: RCn_* with REV -1 = reversed, the channel from RCMAP_PITCH
    params = {"RCMAP_PITCH": 2, "RC2_MIN": 1075, "RC2_MAX": 1911, "RC2_TRIM": 1497, "RC2_REV": -1}
    pwm = np.array([1075.0, 1497.0, 1911.0])
    e, how = elevator_from_pwm({2: pwm}, params)
    assert "RCMAP_PITCH" in how and np.allclose(e, [1.0, 0.0, -1.0])
    assert elevator_from_pwm({1: pwm}, {"SERVO1_FUNCTION": 4}) is None


def test_throttle_and_deflection():
    assert np.allclose(throttle_from_pwm([1000, 1500, 2000, 2100], 1000, 2000), [0, 0.5, 1, 1])
    assert np.allclose(throttle_from_pwm([1000, 2000], 1000, 2000, True), [1, 0])
    # perchlink's delta_e is trailing edge down positive: full nose-up (+1) is the negative end
    r = math.radians(20)
    assert np.allclose(deflection(np.array([1.0, -1.0, 0.5]), r), [-r, r, -0.5 * r])
    assert np.allclose(deflection(np.array([1.0, -1.0]), (math.radians(-25), math.radians(15))),
                       [math.radians(-25), math.radians(15)])
    assert deflection(np.array([1.0]), None) is None
    assert np.allclose(normalized_from_pwm([1100, 1500, 1900], 1100, 1900, 1500), [-1, 0, 1])


class _FakeLog:
    """The part of recording.reader.Log that load_telemetry uses: topics, arrays(), metadata, events."""

    def __init__(self, cols: dict[str, dict[str, np.ndarray]], params: dict[str, float]):
        self._cols = cols
        self.topics = {k: len(v["t"]) for k, v in cols.items()}
        self.metadata = {"perchlink.parameters": {k: str(v) for k, v in params.items()}}
        self.events = []
        self.t_end = max(float(v["t"][-1]) for v in cols.values())

    def arrays(self, topic):
        return self._cols[topic]


def test_load_telemetry_ardupilot_vtail_and_px4_elevons():
    from perchlink.recording.sources import load_telemetry

    t = np.linspace(0.0, 2.0, 41)
    elev = 0.5 * np.sin(3 * t)  # normalized, +1 nose-up
    rud = 0.3 * np.cos(2 * t)
    pl = np.array([ap_pwm_from_angle(4500 * 0.5 * (a + b), 1100, 1900, 1500, False) for a, b in zip(elev, rud)])
    pr = np.array([ap_pwm_from_angle(4500 * 0.5 * (a - b), 1100, 1900, 1500, False) for a, b in zip(elev, rud)])
    params = {"SERVO1_FUNCTION": 79, "SERVO2_FUNCTION": 80, "SERVO3_FUNCTION": 70, "MIXING_GAIN": 0.5}
    for ch in (1, 2, 3):
        params.update({f"SERVO{ch}_MIN": 1100 if ch < 3 else 1000, f"SERVO{ch}_MAX": 1900 if ch < 3 else 2000,
                       f"SERVO{ch}_TRIM": 1500 if ch < 3 else 1000, f"SERVO{ch}_REVERSED": 0})
    rcou = {"t": t, "TimeUS": t * 1e6, "C1": pl, "C2": pr, "C3": np.full(len(t), 1600.0)}
    tel = load_telemetry(_FakeLog({"/ardupilot/RCOU": rcou}, params), elevator_range=math.radians(25))
    assert tel.kind == "ardupilot" and "V-tail" in tel.channels["elevator"]
    assert np.allclose(tel.elevator["e"], elev, atol=2e-9)
    assert np.allclose(tel.actuators["delta_e"], -elev * math.radians(25), atol=1e-9)
    assert np.allclose(tel.actuators["throttle"], 0.6)
    assert "ARSP (airspeed)" in tel.missing() and "ATT (pitch)" in tel.missing()
    # PX4 control allocation: elevons (CA_SV_CS types 5/6), the right one with a negative pitch torque
    servos = {"t": t, "timestamp": t * 1e6, "control[0]": elev + rud, "control[1]": -(elev - rud)}
    p4 = {"CA_SV_CS0_TYPE": 5, "CA_SV_CS1_TYPE": 6, "CA_SV_CS0_TRQ_P": 0.5, "CA_SV_CS1_TRQ_P": -0.5}
    tel4 = load_telemetry(_FakeLog({"/px4/actuator_servos/0": servos}, p4))
    assert tel4.kind == "px4" and "elevons" in tel4.channels["elevator"]
    assert np.allclose(tel4.elevator["e"], elev)
    assert tel4.actuators is None  # no deflection range: the elevator stays normalized
    assert "sensor_combined" in tel4.missing()


def test_px4_vtol_transition_splits_the_modes():
    """vehicle_status: the hover phases of a VTOL are closed loop even in MANUAL; its fixed-wing MANUAL is not."""
    from perchlink.recording.sources import load_telemetry

    t = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    vs = {"t": t, "timestamp": t * 1e6, "nav_state": np.array([0, 0, 0, 3, 0.0]),
          "vehicle_type": np.array([1, 1, 2, 2, 1.0]), "is_vtol": np.ones(5)}
    tel = load_telemetry(_FakeLog({"/px4/vehicle_status/0": vs}, {}))
    assert [(m["name"], m["closed_loop"]) for m in tel.modes] == [
        ("MANUAL (multicopter)", True), ("MANUAL", False), ("AUTO_MISSION", True), ("MANUAL (multicopter)", True)]
    assert [m["t0"] for m in tel.modes] == [0.0, 20.0, 30.0, 40.0]
    assert tel.vehicle == "VTOL (multicopter and fixed-wing phases)"

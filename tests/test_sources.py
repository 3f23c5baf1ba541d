"""The servo PWM -> elevator mapping of perchlink.recording.sources against ArduPilot's own scaling rules
(SRV_Channel::pwm_from_angle and Plane::channel_function_mixer, written out here independently)."""

from __future__ import annotations

import math
from pathlib import Path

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


# ------------------------------------------------------- the aircraft's ArduPilot servo map on a DataFlash log

ROOT = Path(__file__).resolve().parents[1]
ARES_C = ROOT / "sim" / "aircraft" / "ares_c.toml"
#: The ARES-C's outputs as sim/ardupilot/ares_c.parm sets them (V-tail 2/4, throttle 3, morph 9-11 pass-through).
ARES_PARAMS = {"MIXING_GAIN": 1.0,
               **{f"SERVO{c}_{k}": v for c, f in ((2, 79), (3, 70), (4, 80), (9, 0), (10, 0), (11, 0))
                  for k, v in (("FUNCTION", f), ("MIN", 1000), ("MAX", 2000), ("TRIM", 1500), ("REVERSED", 0))}}


def _rcou(t, **ch) -> dict:
    return {"t": t, "TimeUS": t * 1e6, **{k: np.asarray(v, float) for k, v in ch.items()}}


def test_morph_read_from_rcou_through_the_servo_map():
    """Synthetic RCOU: the morph channels read 0 (not output) until a ground station's first DO_SET_SERVO,
    then ramp. The map (sim/ardupilot/ares_c_servos.toml) says PWM 1000..2000 = iota -15..0, theta_b
    -60..0, theta_t -75..15 deg: written out here from the file's numbers, not from its code."""
    from perchlink.geometry.aircraft import load_aircraft
    from perchlink.recording.sources import load_telemetry

    ac = load_aircraft(ARES_C)
    t = np.linspace(0.0, 10.0, 101)
    ramp = np.where(t < 3.0, 0.0, np.clip(2000 - (t - 3.0) * 100, 1000, 2000))  # 2000 -> 1300 us over 3..10 s
    rcou = _rcou(t, C2=np.full(len(t), 1450.0), C3=np.full(len(t), 1400.0), C4=np.full(len(t), 1470.0),
                 C9=ramp, C10=ramp, C11=ramp)
    tel = load_telemetry(_FakeLog({"/ardupilot/RCOU": rcou}, ARES_PARAMS), ac)
    act = tel.actuators
    on = t >= 3.0
    x = (ramp[on] - 1000.0) / 1000.0
    for name, lo, hi in (("iota", -15.0, 0.0), ("theta_b", -60.0, 0.0), ("theta_t", -75.0, 15.0)):
        np.testing.assert_allclose(np.degrees(act[name][on]), lo + x * (hi - lo), atol=1e-9)
        assert np.all(act[name][~on] == ac.actuators[name].default)  # before the first output: the start position
        assert "C9" in tel.channels["iota"] and "servo map ares_c_servos.toml" in tel.channels["iota"]
    assert math.degrees(act["iota"][-1]) == pytest.approx(-15.0 + 0.3 * 15.0)
    assert any("C9 (iota) until t = 3.0 s" in n and "read PWM 0 (not output)" in n for n in tel.notes)
    # ruddervators (V-tail mixed back with the log's MIXING_GAIN 1) and throttle as before
    assert np.allclose(np.degrees(act["delta_e"]), -20.0 * (-0.1 - 0.06) / 2) and np.allclose(act["throttle"], 0.4)
    # the log alone does not say what output 9 moves: without the aircraft (its servo map) no morph
    bare = load_telemetry(_FakeLog({"/ardupilot/RCOU": rcou}, ARES_PARAMS), elevator_range=math.radians(20))
    assert "iota" not in bare.actuators and np.allclose(bare.actuators["delta_e"], act["delta_e"])


def test_servo_map_and_log_parameters_disagree():
    """The log's SERVOn_* against the map: a channel the log gives another function is not read (the log
    wins); a pass-through channel's MIN/MAX differing is noted and the map converts (ArduPilot does not
    scale a DO_SET_SERVO PWM); a ruddervator's end points differing are noted, the log's scaling used."""
    from perchlink.geometry.aircraft import load_aircraft
    from perchlink.recording.sources import load_telemetry

    t = np.linspace(0.0, 2.0, 21)
    rcou = _rcou(t, C2=np.full(len(t), 1600.0), C3=np.full(len(t), 1500.0), C4=np.full(len(t), 1600.0),
                 C9=np.full(len(t), 1500.0), C10=np.full(len(t), 1500.0), C11=np.full(len(t), 1500.0))
    P = dict(ARES_PARAMS, SERVO10_FUNCTION=33, SERVO11_MIN=1100, SERVO2_MAX=1900, SERVO4_MAX=1900)
    tel = load_telemetry(_FakeLog({"/ardupilot/RCOU": rcou}, P), load_aircraft(ARES_C))
    assert "theta_b" not in tel.actuators
    assert any("SERVO10_FUNCTION 33 (map 0: theta_b)" in n and "the log wins" in n for n in tel.notes)
    assert any("SERVO11_MIN 1100 (map 1000)" in n and "the map wins" in n for n in tel.notes)
    assert math.degrees(tel.actuators["theta_t"][0]) == pytest.approx(-30.0)  # the map's 1500 us, not the log's
    assert any("SERVO2_MAX 1900 (map 2000)" in n and "log's parameters" in n for n in tel.notes)
    assert math.degrees(tel.actuators["delta_e"][0]) == pytest.approx(-20.0 * 100 / 400)  # the log's 1500..1900


def test_json_backend_and_log_mapping_agree_on_the_same_pwm():
    """The PWM a DataFlash log records means the same actuator positions to the log reader as to the
    JSON backend that flew them (ServoMap.commands: the backend's per-packet conversion)."""
    from perchlink.geometry.aircraft import load_aircraft
    from perchlink.recording.sources import load_telemetry
    from perchlink.sitl.ardupilot import resolve_servo_map

    ac = load_aircraft(ARES_C)
    smap = resolve_servo_map(ac)  # what `perchlink sitl --ardupilot --aircraft ares_c` flies with
    rng = np.random.default_rng(3)
    n = 200
    pwm = rng.integers(1000, 2001, size=(n, 16)).astype(float)
    pwm[:5, 8:11] = 1700.0
    t = np.arange(n) * 0.02
    tel = load_telemetry(_FakeLog({"/ardupilot/RCOU": _rcou(t, **{f"C{c + 1}": pwm[:, c] for c in range(16)})},
                                  ARES_PARAMS), ac)
    backend = [smap.commands(tuple(int(v) for v in row)) for row in pwm]
    for name in ("delta_e", "throttle", "iota", "theta_b", "theta_t"):
        np.testing.assert_allclose(tel.actuators[name], [b[name] for b in backend], rtol=0, atol=1e-12, err_msg=name)
    # ServoChannel.value: one PWM (the backend) and an array (the log reader) give the same numbers
    c = smap.for_actuator("theta_t")[0]
    assert np.array_equal(c.value(pwm[:, 10]), [c.value(p) for p in pwm[:, 10]])

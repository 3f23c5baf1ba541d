"""compare on a flight flown partly by an autopilot: the report says which segments are closed loop, and the
short period fitted with the measured elevator as the input is the airframe's open-loop one.

The flight (made here with FlightCore, the SITL's fixed-step core, and the SITL's telemetry encoder and
sensor model): 15 s in MANUAL (trim, a 1 deg ruddervator doublet at 2 s), then 25 s in a pitch-attitude
hold (``delta_e = trim + K_theta (theta - theta_trim) + K_q q_gyro``, a stiff loop: it raises the
aircraft's short-period damping well above the airframe's) with a 1 deg doublet added to its output at
22 s. The log's flight modes are ``/sim/event`` mode events (MANUAL, then FBWA), as an imported log's
mode changes are.
"""

from __future__ import annotations

import math

import pytest

K_THETA, K_Q = 0.2, 0.05  # rad per rad, rad per rad/s


@pytest.fixture(scope="module")
def model(model_v1):
    """Pinned to ares_c_v1.toml: the gains, the 1 deg doublets and the damping figures quoted below were set
    on its classical short period (zeta 0.66, overshoot 7 %). The shipped aircraft's (zeta 0.88, overshoot
    0.3 %) leaves a fit under a stiff loop little independent excitation: there the held window's wn reads
    11 % low against this test's 6 %."""
    return model_v1
T_HOLD, T_END = 15.0, 40.0
AMP, HALF = math.radians(1.0), 0.4


def doublet(t: float, t0: float) -> float:
    return AMP if t0 <= t < t0 + HALF else (-AMP if t0 + HALF <= t < t0 + 2 * HALF else 0.0)


@pytest.fixture(scope="module")
def flight(model, tmp_path_factory):
    from perchlink.dynamics.trim import trim
    from perchlink.recording.recorder import Recorder
    from perchlink.simulation.run import run_metadata
    from perchlink.simulation.sensors import SensorLevels, SensorModel
    from perchlink.simulation.simulator import FlightCore
    from perchlink.sitl.telemetry import batch_telemetry

    tp = trim(model, math.radians(3.0), {})
    core = FlightCore(model, tp, rate_hz=250.0)
    gyro = SensorModel(SensorLevels.typical(), seed=11)  # the autopilot's own gyro
    out = tmp_path_factory.mktemp("closed_loop") / "flight.mcap"
    meta, att = run_metadata(model, None, seed=4, kind="test flight")
    with Recorder.mcap(out, metadata=meta, attachments=att) as rec:
        tel = batch_telemetry(rec, model, seed=4)
        rec.event(0.0, "mode", "mode MANUAL")
        r = core.record()
        while core.t < T_END - 1e-9:
            t = core.t
            if t >= T_HOLD - 1e-9:
                if abs(t - T_HOLD) < 1e-9:
                    rec.event(t, "mode", "mode FBWA")
                q = gyro.measure(t, r)["gyro_y"]
                de = tp.delta_e + K_THETA * (r["theta"] - tp.theta) + K_Q * q + doublet(t, 22.0)
            else:
                de = tp.delta_e + doublet(t, 2.0)
            core.set_command("delta_e", de)
            core.step()
            r = core.record()
            rec.state(core.t, r)
            tel(core.t, r)
    return out, tp


@pytest.fixture(scope="module")
def result(model, flight):
    from perchlink.analysis.compare import compare_log

    return compare_log(flight[0], model)


def test_flight_modes_and_closed_loop_flags(result):
    c = result
    rec = c.as_record()
    assert [m["name"] for m in rec["flight_modes"]] == ["MANUAL", "FBWA"]
    assert [m["closed_loop"] for m in rec["flight_modes"]] == [False, True]
    sps = [m for m in c.modes if m["name"] == "short_period"]
    manual = next(m for m in sps if m["t0_s"] < T_HOLD)
    held = next(m for m in sps if 21.0 < m["t0_s"] < 22.0)  # the doublet at 22 s
    assert manual["loop"]["closed_loop"] is False and manual["loop"]["flight_mode"] == "MANUAL"
    assert held["loop"]["closed_loop"] is True and "FBWA" in held["loop"]["flight_mode"]
    assert "closed loop" in held["note"] and "open-loop" in held["note"]
    # trim segments carry their loop state too; one is found under the autopilot (its elevator keeps moving)
    loops = {bool(s["loop"]["closed_loop"]) for s in c.trims}
    assert loops == {False, True}, [(s["t0_s"], s["t1_s"], s["loop"]) for s in c.trims]


def test_measured_elevator_gives_the_airframe_short_period(model, result, flight):
    """Under the pitch hold the fit driven by the measured elevator (each edge's own step fitted: the feedback
    pulls the elevator back inside the 10 Hz sample interval) finds the airframe's ruddervator effectiveness
    and frequency; its damping only partly (the feedback leaves less independent excitation: measured here
    zeta 0.77 against the airframe's 0.66 and the closed loop's 0.83, with a 1-sigma of 0.03)."""
    from perchlink.dynamics.modes import plant_matrix

    c = result
    assert c.verdict == "consistent", c.disagreements
    held = next(m for m in c.modes if m["name"] == "short_period" and 21.0 < m["t0_s"] < 22.0)
    assert held["verdict"] == "consistent", held
    assert abs(held["wn_rel_error"]) < 0.06 and abs(held["zeta_abs_error"]) < 0.15, held
    assert abs(held["control_power"]["rel_error"]) < 0.10, held["control_power"]
    # without the per-edge step the same window reads the closed loop's input as smaller steps and the
    # ruddervator as 70 % more effective than it is: the closed-loop handling is what makes it usable
    _, tp = flight
    A, B, _ = plant_matrix(model, tp)
    assert held["control_power"]["predicted_1_s2"] == pytest.approx(B[2, 0], rel=0.05)


def test_elevator_feedback_is_evidence_without_mode_names(model, result):
    """A log that names no flight mode: the elevator moving with the pitch attitude says closed loop."""
    from perchlink.analysis.compare import loop_state

    c = result
    tel = c.telemetry
    saved = tel.modes
    try:
        tel.modes = []
        held = next(m for m in c.modes if m["name"] == "short_period" and 21.0 < m["t0_s"] < 22.0)
        st = loop_state(tel, tel.actuators, c.estimate, held["t0_s"], held["t1_s"])
        manual = next(m for m in c.modes if m["name"] == "short_period" and m["t0_s"] < T_HOLD)
        so = loop_state(tel, tel.actuators, c.estimate, manual["t0_s"], manual["t1_s"])
    finally:
        tel.modes = saved
    assert st["closed_loop"] is True and st["flight_mode"] is None and "elevator moves" in st["evidence"][0], st
    assert so["closed_loop"] is None and so["evidence"] == [], so

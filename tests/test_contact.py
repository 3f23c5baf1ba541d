"""Ground and perch contact (perchlink.dynamics.contact) in the one right-hand side: statics against
the spring law, energy never gained, the Coulomb stopping distance, a dive ending in a crash at the
free-flight speed, a perch capture that holds, the events in the MCAP log and on MAVLink."""

from __future__ import annotations

import dataclasses
import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.optimize import fsolve  # noqa: E402

from perchlink.dynamics.actuators import PiecewiseLinear  # noqa: E402
from perchlink.dynamics.contact import Contact, ContactMonitor, Perch  # noqa: E402
from perchlink.dynamics.model import ACTUATORS  # noqa: E402
from perchlink.geometry.aircraft import mass_properties  # noqa: E402
from perchlink.simulation.scenario import command_schedules, load_scenario, resolve_scenario  # noqa: E402
from perchlink.simulation.simulator import simulate  # noqa: E402

G = 9.80665


def _rest_run(model, y0, duration, contact=None, perch=None):
    """Fly from the state y0 with the cruise configuration, throttle closed."""
    sc = load_scenario(resolve_scenario("cruise"))
    sc.duration, sc.perch = duration, perch
    sched, tp0 = command_schedules(model, sc)
    sched["throttle"] = PiecewiseLinear(np.array([0.0]), np.array([0.0]))
    sc.output_rate = 100.0
    return simulate(model, sc, y0=np.asarray(y0, float), schedules=sched, act0={"throttle": 0.0},
                    contact=True if contact is None else contact), tp0


def _equilibrium(model, config):
    """Cg height and pitch at which the gear springs carry the weight with no moment: sum k d = m g and
    sum k d X = 0 (X: each point's horizontal lead on the cg), solved here from the aircraft's geometry."""
    ac = model.aircraft
    m, xc, zc, _ = mass_properties(ac, config)
    b = ac.boom
    pivot = (b.hinge_x + b.length, b.hinge_z)  # boom and tail at 0
    pts = []
    for p in Contact(ac).gear:
        gx, gz = (p.x, p.z) if p.frame == "body" else (pivot[0] + p.x, pivot[1] + p.z)
        pts.append((xc - gx, zc - gz, p.stiffness))  # body axes from the cg

    def depths(h, th):
        return [(-h - rx * math.sin(th) + rz * math.cos(th), rx * math.cos(th) + rz * math.sin(th), k)
                for rx, rz, k in pts]

    def eqs(v):
        h, th = v
        d = depths(h, th)
        return [sum(k * z for z, _, k in d) - m * G, sum(k * z * X for z, X, k in d)]  # all in contact

    h, th = fsolve(eqs, [0.28, 0.07], xtol=1e-12)
    return h, th, [z for z, _, _ in depths(h, th)], m


def _energy(model, res, contact):
    """Kinetic + potential + gear-spring energy per sample (J)."""
    m, _, _, iy = model.mass({"theta_b": 0.0, "theta_t": 0.0})
    y, act = res.y, res.act
    return np.array([0.5 * m * (u * u + w * w) + 0.5 * iy * q * q + m * G * (-z) + contact.spring_energy(yk, ak)
                     for yk, ak, (u, w, q, _, _, z) in zip(y, act, y)])


def test_drop_from_rest_settles_at_the_spring_deflection_and_never_gains_energy(model):
    h, th, d, m = _equilibrium(model, {})
    assert all(di > 0.002 for di in d)  # every gear point carries load
    contact = Contact(model.aircraft)
    res, _ = _rest_run(model, [0, 0, 0, th + 0.02, 0, -(h + 0.15)], 4.0, contact)
    kinds = [e["kind"] for e in res.contact_events]
    assert kinds[0] == "touchdown" and "rest" in kinds and "crash" not in kinds
    u, w, q, theta, x, z = res.y[-1]
    assert abs(-z - h) < 5e-4 and abs(theta - th) < math.radians(0.05), (-z, h, theta, th)
    pts, _ = contact.states(res.y[-1], res.act[-1])
    for p, di in zip([p for p in pts if p.kind == "gear"], d):
        assert abs(p.depth - di) < 5e-4, (p.name, p.depth, di)  # m g / k shared by the lever rule
    assert -res.y[:, 5].max() > h - 0.05  # never fell through
    E = _energy(model, res, contact)
    assert np.diff(E).max() < 1e-6, np.diff(E).max()  # nothing gained (integration error aside)
    assert E[0] - E[-1] > 0.9 * m * G * 0.15  # the drop's energy went into the dampers


def test_rolling_aircraft_stops_in_the_coulomb_distance(model):
    h, th, _, _ = _equilibrium(model, {})
    mu = 0.3
    contact = Contact(model.aircraft, points=tuple(dataclasses.replace(p, friction=mu) if p.kind == "gear" else p
                                                   for p in Contact(model.aircraft).points))
    v0 = 2.0
    res, _ = _rest_run(model, [v0 * math.cos(th), v0 * math.sin(th), 0, th, 0, -h], 3.0, contact)
    dist = res.y[-1, 4] - res.y[0, 4]
    assert abs(dist / (v0 * v0 / (2 * mu * G)) - 1) < 0.02, dist  # v0^2 / (2 mu g); lift at 2 m/s ~0.5 %
    assert math.hypot(*res.y[-1, :2]) < 0.01
    assert "rest" in [e["kind"] for e in res.contact_events]
    E = _energy(model, res, contact)
    assert np.diff(E).max() < 1e-6


def test_dive_ends_in_a_crash_at_the_free_flight_speed(model):
    sc = load_scenario(resolve_scenario("dive"))
    res = simulate(model, sc)
    crash = [e for e in res.contact_events if e["kind"] == "crash"]
    assert len(crash) == 1 and res.stopped and "crash" in res.stopped
    c = crash[0]
    assert res.t[-1] == pytest.approx(c["t"]) and res.t[-1] < sc.duration
    assert -res.y[:, 5].min() > 0.0  # the run ends at the impact, not below the ground
    free = simulate(model, sc, contact=False)  # the same flight knowing nothing of the ground
    V_free = np.interp(c["t"], free.t, np.hypot(free.y[:, 0], free.y[:, 1]))
    assert c["impact_speed_m_s"] > 20 and abs(c["impact_speed_m_s"] / V_free - 1) < 1e-4
    summ = res.contact_summary()
    assert summ["landed"] == "crashed" and summ["contact_events"][0]["kind"] == "crash"


def test_perch_capture_holds_the_aircraft_at_the_perch(model):
    contact0 = Contact(model.aircraft)
    th = math.radians(20)
    ve = (1.0, -1.0)  # earth velocity (x, z down): climbing at 1 m/s, near the top of its arc at capture
    y0 = [ve[0] * math.cos(th) - ve[1] * math.sin(th), ve[0] * math.sin(th) + ve[1] * math.cos(th), 0, th, 0, -10.0]
    act0 = [0.0] * len(ACTUATORS)
    _, claw = contact0.states(y0, act0)
    t1 = 0.25  # where the claw would be at t1 flying ballistically
    perch = Perch(claw.x + ve[0] * t1, -(claw.z + ve[1] * t1 + 0.5 * G * t1 * t1), "point", capture_radius=0.1)
    res, _ = _rest_run(model, y0, 3.0, perch=perch)
    ev = {e["kind"]: e for e in res.contact_events}
    assert "perch" in ev and "crash" not in ev and ev["perch"]["t"] < 0.3
    assert ev["perch"]["perch_point_speed_m_s"] < 2.0
    _, claw = res.monitor.contact.states(res.y[-1], res.act[-1])
    off = math.hypot(claw.x - perch.x, claw.z + perch.altitude)
    assert off < 0.03, off  # held within a few cm (static sag m g / k = 1 cm)
    assert math.hypot(*res.y[-1, :2]) < 0.05 and "rest" in ev
    assert res.contact_summary()["perch"]["captured"]


def test_a_far_miss_reports_its_closest_approach(model):
    """A perch 2 m ahead of where the claw falls past at t1: the summary's closest approach is the whole run's
    (against the claw's ballistic arc), not the first sample's, the only
    one the monitor looked at (it looks within reach of the perch only)."""
    contact0 = Contact(model.aircraft)
    th = math.radians(20)
    ve = (1.0, -1.0)
    y0 = [ve[0] * math.cos(th) - ve[1] * math.sin(th), ve[0] * math.sin(th) + ve[1] * math.cos(th), 0, th, 0, -10.0]
    _, claw = contact0.states(y0, [0.0] * len(ACTUATORS))
    t1 = 0.5
    perch = Perch(claw.x + ve[0] * t1 + 2.0, -(claw.z + ve[1] * t1 + 0.5 * G * t1 * t1), "point", capture_radius=0.1)
    res, _ = _rest_run(model, y0, 0.8, perch=perch)
    p = res.contact_summary()["perch"]
    assert not p["captured"]
    c = p["closest"]
    tt = np.linspace(0.0, 0.8, 8001)  # the ballistic claw
    d = np.hypot(claw.x + ve[0] * tt - perch.x, claw.z + ve[1] * tt + 0.5 * G * tt**2 + perch.altitude)
    d0 = math.hypot(claw.x - perch.x, claw.z + perch.altitude)
    assert c["distance_m"] < d0 - 0.3  # not the first sample
    # within 10 cm of the ballistic arc's (by then the nose has dropped 12 deg and lift is 10 % of the weight)
    assert abs(c["distance_m"] - d.min()) < 0.1 and abs(c["t"] - tt[d.argmin()]) < 0.1, (c, d.min())


def test_contact_events_in_the_mcap_log(model, tmp_path):
    from perchlink.recording.reader import Log as McapLog
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario("dive"))
    out = tmp_path / "dive.mcap"
    s = simulate_to_log(model, sc, out)
    assert s["stopped"] and s["contact_events"][0]["kind"] == "crash"
    evs = [e for e in McapLog(out).events if e["kind"] == "crash"]
    assert len(evs) == 1
    e = evs[0]
    for k in ("speed_m_s", "sink_rate_m_s", "pitch_deg", "x_m", "altitude_m", "impact_speed_m_s"):
        assert k in e and math.isfinite(e[k])
    assert e["impact_speed_m_s"] == pytest.approx(s["contact_events"][0]["impact_speed_m_s"])


def test_monitor_liftoff_hard_touchdown_and_a_missed_perch():
    """The monitor alone, on made-up states: a soft touchdown then 0.1 s clear is a lift-off, a hard
    touchdown a crash, a fast pass by the perch a miss."""
    from perchlink.dynamics import load_model  # noqa: F401 - the aircraft file only, no database
    from perchlink.geometry.aircraft import default_aircraft_path, load_aircraft

    ac = load_aircraft(default_aircraft_path())
    act = [0.0] * len(ACTUATORS)
    mon = ContactMonitor(Contact(ac))
    mon.observe(0.0, [10.0, 0.5, 0, 0.07, 0, -0.35], act)
    assert [e["kind"] for e in mon.observe(0.01, [10.0, 0.5, 0, 0.07, 0.1, -0.25], act)] == ["touchdown"]
    assert mon.landed_state == 1
    kinds = [e["kind"] for k in range(2, 20) for e in mon.observe(0.01 * k, [10.0, -1.0, 0, 0.07, 0.1 * k, -0.6], act)]
    assert kinds == ["liftoff"] and mon.landed_state == 2
    mon = ContactMonitor(Contact(ac))
    assert mon.observe(0.0, [0, 0, 0, 0.07, 0, -1.0], act) == [] and mon.landed_state == 2
    ev = mon.observe(0.1, [0, 4.0, 0, 0.07, 0, -0.25], act)  # 4 m/s straight down onto the legs
    assert ev[0]["kind"] == "crash" and ev[0]["point_sink_m_s"] == pytest.approx(4.0, rel=0.05)
    assert mon.landed_state == 1
    c = Contact(ac, perch=Perch(1.0, 5.0, "bar", length=2.0))
    mon = ContactMonitor(c)
    _, claw = c.states([5.0, 0, 0, 0, 2.0, -5.0], act)
    ev = mon.observe(0.0, [5.0, 0, 0, 0, 2.0, -5.0 - (claw.z + 5.0)], act)  # claw on the bar at 5 m/s
    assert [e["kind"] for e in ev] == ["perch_miss"] and c.grasp is None


def test_sitl_touchdown_statustext_and_landed_state(model, tmp_path):
    from pymavlink import mavutil

    from perchlink.recording.reader import Log as McapLog
    from perchlink.sitl import SitlServer

    M = mavutil.mavlink
    path = tmp_path / "low_glide.toml"
    path.write_text('name = "low_glide"\nduration_s = 30.0\n[initial]\nalpha_deg = 8.0\ngamma_deg = -3.0\n'
                    'altitude_m = 1.3\n[ground]\naltitude_m = 0.0\n')
    log = tmp_path / "sitl.mcap"
    srv = SitlServer(model, scenario=str(path), gcs="udpin:127.0.0.1:0", speedup=2.0, log=log)
    texts, landed = [], []
    with srv.background(wall_timeout=20):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{srv.addresses['gcs'][1]}", source_system=255,
                                          source_component=190, dialect="ardupilotmega")
        try:
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            end = time.monotonic() + 8.0
            while time.monotonic() < end and not (landed and landed[-1] == M.MAV_LANDED_STATE_ON_GROUND
                                                   and any("touchdown" in t for t in texts)):
                m = conn.recv_match(type=["STATUSTEXT", "EXTENDED_SYS_STATE"], blocking=True, timeout=0.2)
                if m is None:
                    continue
                if m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
                elif not landed or landed[-1] != m.landed_state:
                    landed.append(m.landed_state)
        finally:
            conn.close()
    assert landed[:2] == [M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_ON_GROUND], landed
    assert any(t.startswith("touchdown") for t in texts), texts
    assert srv.stats.halted is None
    evs = [e for e in McapLog(log).events if e["kind"] == "touchdown"]
    assert len(evs) == 1 and 0.3 < evs[0]["sink_rate_m_s"] < 1.0 and evs[0]["speed_m_s"] > 10


def test_bad_contact_input_names_the_field(tmp_path):
    from perchlink.errors import InputError
    from perchlink.geometry.aircraft import default_aircraft_path, load_aircraft

    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration_s = 5.0\n[perch]\nx_m = 10.0\naltitude_m = 5.0\nkind = "rope"\n')
    with pytest.raises(InputError, match="kind"):
        load_scenario(bad)
    bad.write_text('name = "bad"\nduration_s = 5.0\n[ground]\naltitude_m = 2.0\n[perch]\nx_m = 1.0\n'
                   'altitude_m = 1.0\n')
    with pytest.raises(InputError, match="above the ground"):
        load_scenario(bad)
    bad.write_text('name = "bad"\nduration_s = 5.0\n[ground]\nenabled = "no"\n')
    with pytest.raises(InputError, match="true or false"):
        load_scenario(bad)
    ac = load_aircraft(default_aircraft_path())
    text = ac.text.replace('stiffness_n_m = 1200.0\n', '', 1)  # the left leg loses its stiffness
    with pytest.raises(InputError, match=r"contact\[0\]\.stiffness_n_m"):
        Contact(dataclasses.replace(ac, text=text))

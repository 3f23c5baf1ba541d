"""SITL flying a scenario (against the batch simulator), ground-station overrides of single actuators,
MANUAL_CONTROL, COMMAND_INT, and live rerun streaming from the CLI. Real sockets on 127.0.0.1."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import sys

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from test_sitl import NAN, ROOT, Client, M, free_udp_port  # noqa: E402

from perchlink.sitl import SitlServer  # noqa: E402

DE, THR = 3, 5  # ACTUATORS order: iota, theta_b, theta_t, delta_e, delta_a, throttle


@pytest.fixture(scope="module")
def model():
    from perchlink.dynamics import load_model

    return load_model()


class Lockstep:
    """An offboard client stepping a lockstep server frame by frame (NaN controls: commands nothing)."""

    def __init__(self, srv: SitlServer, gcs: Client | None = None):
        self.off = Client(srv.addresses["offboard"][1], sysid=2, compid=1)
        self.gcs = gcs  # read on the way, so that its socket buffer never overflows
        self.dt_us = round(srv.core.dt * srv.adapter.lock_steps * 1e6)
        self.t_us = 0

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.off.mav.hil_actuator_controls_send(self.t_us, [NAN] * 16, 0, 0)
            want = self.t_us + self.dt_us
            imu = self.off.wait("HIGHRES_IMU", lambda m, w=want: m.time_usec == w, timeout=3)
            assert imu is not None, f"no frame for t = {want} us"
            self.t_us = imu.time_usec
            while self.gcs is not None:
                m = self.gcs.conn.recv_match(blocking=False)
                if m is None:
                    break
                if m.get_type() != "BAD_DATA":
                    self.gcs.seen.append((0.0, m))

    def until(self, t: float) -> None:
        self.step(max(0, round((t * 1e6 - self.t_us) / self.dt_us)))


def msgs_of(client: Client, mtype: str) -> list:
    return [m for _, m in client.seen if m.get_type() == mtype]


def texts(client: Client) -> str:
    """Every STATUSTEXT seen, chunks joined (a long text comes in 50-character chunks)."""
    return "".join(m.text for m in msgs_of(client, "STATUSTEXT"))


def sync(client: Client) -> None:
    """PING round trip on the client's socket: everything it sent before has been handled."""
    client.mav.ping_send(123, 7, 0, 0)
    assert client.wait("PING", lambda m: m.seq == 7) is not None


def test_doublet_scenario_in_lockstep_matches_batch_simulate(model):
    """The SITL flies the doublet scenario's schedule (RK4, 250 Hz, 5 steps a frame) as the batch
    simulator does (RK45): pitch angle and airspeed agree over the first 5 s, through the doublet."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import simulate

    sc = dataclasses.replace(load_scenario(resolve_scenario("doublet")), duration=5.0)
    batch = simulate(model, sc)
    srv = SitlServer(model, scenario=sc, gcs="udpin:127.0.0.1:0", offboard="udpin:127.0.0.1:0", lockstep=True,
                     lock_steps=5)
    assert srv.player is not None and "flying the doublet scenario" in srv.describe()
    with srv.background():
        gcs = Client(srv.addresses["gcs"][1])
        gcs.hello()
        assert gcs.wait("HEARTBEAT") is not None
        ls = Lockstep(srv, gcs)
        ls.until(5.0)
        gcs.collect(0.3)
        gcs.close()
        ls.off.close()
    assert srv.core.t == pytest.approx(5.0)
    att = msgs_of(gcs, "ATTITUDE")
    assert len(att) >= 240
    t = np.array([m.time_boot_ms / 1000.0 for m in att])
    pitch = np.array([m.pitch for m in att])
    ref = np.interp(t, batch.t, batch.column("theta"))
    # the doublet moved the pitch angle by degrees, and the SITL followed it to a few thousandths
    assert np.ptp(ref) > math.radians(2.0)
    np.testing.assert_allclose(pitch, ref, atol=math.radians(0.02))
    # airspeed: VFR_HUD goes out in the same pass as that step's ACTUATOR_OUTPUT_STATUS
    msgs = [m for _, m in gcs.seen]
    pairs = []
    for i, m in enumerate(msgs):
        if m.get_type() == "VFR_HUD":
            nxt = next((x for x in msgs[i:] if x.get_type() == "ACTUATOR_OUTPUT_STATUS"), None)
            if nxt is not None:
                pairs.append((nxt.time_usec / 1e6, m.airspeed, nxt))
    assert len(pairs) >= 45
    tv = np.array([p[0] for p in pairs])
    np.testing.assert_allclose([p[1] for p in pairs], np.interp(tv, batch.t, batch.column("V")), atol=2e-3)
    # the commanded ruddervator is the schedule's: trim + 1 deg in the first half, trim - 1 deg in the
    # second (a record at t carries the command held over the step that ended at t)
    de0 = srv.trim0.config["delta_e"]
    for tt, _, aos in pairs:
        want = de0 + math.radians(1.0) * (1 if 2.0 < tt <= 2.4 else -1 if 2.4 < tt <= 2.8 else 0)
        assert aos.actuator[6 + DE] == pytest.approx(want, abs=1e-6), tt
    # phases announced to the ground station and logged
    txt = texts(gcs)
    assert "doublet t=2s: delta_e doublet 1 deg" in txt and "delta_e doublet end" in txt
    assert [e for e in srv.adapter.log if e[1] == "phase" and "doublet t=2s" in e[2]][0][0] == pytest.approx(2.0)


SCENARIO = """
name = "two_inputs"
duration_s = 3.0
[initial]
alpha_deg = 3.0
altitude_m = 100.0
[[command]]
actuator = "throttle"
kind = "step"
t_s = 1.0
value = 0.6
[[command]]
actuator = "delta_e"
kind = "doublet"
t_start_s = 1.0
half_period_s = 0.2
amplitude_deg = 2.0
"""


def test_gcs_command_takes_one_actuator_from_the_scenario(model, tmp_path):
    """DO_SET_SERVO on the ruddervator takes it from the schedule (the doublet is not flown) while the
    throttle step still comes; a MANUAL_CONTROL throttle override suspends the schedule only until its
    failsafe, then the throttle is back on the schedule."""
    path = tmp_path / "two_inputs.toml"
    path.write_text(SCENARIO)
    srv = SitlServer(model, scenario=str(path), gcs="udpin:127.0.0.1:0", offboard="udpin:127.0.0.1:0",
                     lockstep=True, lock_steps=5)
    core = srv.core
    lo, hi = core.lo[DE], core.hi[DE]
    thr0 = srv.trim0.config["throttle"]
    assert abs(thr0 - 0.6) > 0.05
    with srv.background():
        gcs = Client(srv.addresses["gcs"][1])
        gcs.hello()
        assert gcs.wait("HEARTBEAT") is not None
        gcs.mav.param_set_send(1, 1, b"RC_TIMEOUT", 0.2, M.MAV_PARAM_TYPE_REAL32)
        assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "RC_TIMEOUT") is not None
        ls = Lockstep(srv, gcs)
        ls.until(0.5)
        ack, _ = gcs.command(M.MAV_CMD_DO_SET_SERVO, 2, 1420)  # near the trim (-3.9 deg), not the doublet
        assert ack.result == M.MAV_RESULT_ACCEPTED
        de_gcs = lo + 0.42 * (hi - lo)
        ls.until(1.5)
        assert core.cmd[DE] == pytest.approx(de_gcs) and core.cmd[THR] == pytest.approx(0.6)
        gcs.mav.manual_control_send(1, 32767, 0, 200, 0, 0)  # x unused, z = 20 % throttle
        sync(gcs)
        ls.until(1.54)
        assert core.cmd[THR] == pytest.approx(0.2) and core.cmd[DE] == pytest.approx(de_gcs)
        ls.until(2.0)  # no more MANUAL_CONTROL: after RC_TIMEOUT the schedule has the throttle again
        assert core.cmd[THR] == pytest.approx(0.6)
        gcs.collect(0.3)
        gcs.close()
        ls.off.close()
    aos = msgs_of(gcs, "ACTUATOR_OUTPUT_STATUS")
    during = [m for m in aos if 1.0 < m.time_usec / 1e6 <= 1.4]
    assert during and all(m.actuator[6 + DE] == pytest.approx(de_gcs, abs=1e-6) for m in during)
    assert all(m.actuator[6 + THR] == pytest.approx(0.6, abs=1e-6) for m in during)
    before = [m for m in aos if m.time_usec / 1e6 <= 1.0]
    assert before and all(m.actuator[6 + THR] == pytest.approx(thr0, abs=1e-6) for m in before)
    txt = texts(gcs)
    assert "DO_SET_SERVO has delta_e:" in txt
    assert [e[2] for e in srv.adapter.log if e[1] == "override"][0].startswith("DO_SET_SERVO has delta_e:")
    assert "MANUAL_CONTROL overrides throttle" in txt and "throttle back on the two_inputs schedule" in txt
    assert "RC override lost" in txt
    assert srv.stats.counters["rc_failsafes"] == 1 and srv.stats.counters["manual_control"] == 1


def test_manual_control_and_command_int(model):
    srv = SitlServer(model, gcs="udpin:127.0.0.1:0", speedup=4.0)
    core = srv.core
    assert srv.player is None  # the default start (cruise) is not played
    with srv.background():
        c = Client(srv.addresses["gcs"][1])
        c.hello()
        assert c.wait("HEARTBEAT") is not None
        c.mav.param_set_send(1, 1, b"RC_TIMEOUT", 2.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "RC_TIMEOUT") is not None
        de0, thr0 = float(core.cmd[DE]), float(core.cmd[THR])
        # MANUAL_CONTROL: x = -100 (stick a little back) -> delta_e at 45 % of its range; z = 750 -> throttle 0.75
        c.mav.manual_control_send(1, -100, 0, 750, 0, 0)
        aos = c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: abs(m.actuator[6 + THR] - 0.75) < 1e-6)
        assert aos is not None
        lo, hi = core.lo[DE], core.hi[DE]
        de_mc = lo + 0.45 * (hi - lo)
        assert aos.actuator[6 + DE] == pytest.approx(de_mc, abs=1e-6)
        # clamped beyond the range, INT16_MAX leaves an axis alone
        c.mav.manual_control_send(1, 32767, 0, 5000, 0, 0)
        aos = c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: abs(m.actuator[6 + THR] - 1.0) < 1e-6)
        assert aos is not None and aos.actuator[6 + DE] == pytest.approx(de_mc, abs=1e-6)
        # addressed to another system: ignored
        c.mav.manual_control_send(7, 0, 0, 0, 0, 0)
        # failsafe: without MANUAL_CONTROL for RC_TIMEOUT both go back to the commands from before
        txt = c.wait("STATUSTEXT", lambda m: "RC override lost" in m.text, timeout=3)
        assert txt is not None
        aos = c.wait("ACTUATOR_OUTPUT_STATUS")
        assert aos.actuator[6 + DE] == pytest.approx(de0, abs=1e-6)
        assert aos.actuator[6 + THR] == pytest.approx(thr0, abs=1e-6)

        def command_int(cmd, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0):
            c.mav.command_int_send(1, 1, 0, cmd, 0, 0, p1, p2, p3, p4, x, y, z)
            return c.wait("COMMAND_ACK", lambda m: m.command == cmd)

        # DO_SET_ACTUATOR as COMMAND_INT: param4 delta_e, x/y (param5/6) INT32_MAX = unchanged
        i32 = 2**31 - 1
        ack = command_int(M.MAV_CMD_DO_SET_ACTUATOR, NAN, NAN, NAN, -0.1, i32, i32, 0.0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        aos = c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: abs(m.actuator[6 + DE] - de_mc) < 1e-6)
        assert aos is not None and aos.actuator[6 + THR] == pytest.approx(thr0, abs=1e-6)
        # y = param6 = throttle: +1 = full
        assert command_int(M.MAV_CMD_DO_SET_ACTUATOR, NAN, NAN, NAN, NAN, i32, 1, 0.0).result == M.MAV_RESULT_ACCEPTED
        assert c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: abs(m.actuator[6 + THR] - 1.0) < 1e-6) is not None
        # the same checks as COMMAND_LONG: index (z) must be 0, values in -1..1
        assert command_int(M.MAV_CMD_DO_SET_ACTUATOR, NAN, NAN, NAN, 0.0, i32, i32, 1.0).result == M.MAV_RESULT_DENIED
        assert command_int(M.MAV_CMD_DO_SET_ACTUATOR, NAN, NAN, NAN, NAN, 2, i32, 0.0).result == M.MAV_RESULT_DENIED
        # DO_SET_SERVO as COMMAND_INT
        assert command_int(M.MAV_CMD_DO_SET_SERVO, 3, 1250).result == M.MAV_RESULT_ACCEPTED
        assert c.wait("ACTUATOR_OUTPUT_STATUS", lambda m: abs(m.actuator[6 + THR] - 0.25) < 1e-6) is not None
        assert command_int(M.MAV_CMD_DO_SET_SERVO, 4, 1500).result == M.MAV_RESULT_DENIED  # unmapped
        # everything else is UNSUPPORTED in COMMAND_INT, even what COMMAND_LONG does
        assert command_int(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 473977420, 85455940, 120.0).result == \
            M.MAV_RESULT_UNSUPPORTED
        assert command_int(M.MAV_CMD_GET_HOME_POSITION).result == M.MAV_RESULT_UNSUPPORTED
        c.close()
    cnt = srv.stats.counters
    assert cnt["manual_control"] == 2 and cnt["not_for_us"] >= 1 and cnt["rc_failsafes"] == 1
    assert cnt["commands_unsupported"] == 2 and cnt["commands_denied"] == 3


def _rerun_exe() -> list[str]:
    exe = shutil.which("rerun")
    return [exe] if exe else [sys.executable, "-m", "rerun"]


def test_cli_rerun_without_display_saves_a_verified_rrd(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from perchlink.recording import read_log

    port = free_udp_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PERCHLINK_RERUN_SAVE")}
    env["PYTHONPATH"] = ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-m", "perchlink", "sitl", "--scenario", "doublet", "--rerun", "--speedup", "8",
                        "--duration", "2.5", "--out", f"udpin:127.0.0.1:{port}", "--log", "run.mcap"],
                       capture_output=True, text=True, env=env, cwd=str(tmp_path), timeout=60)
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "doublet.rrd"
    assert rrd.is_file() and "doublet.rrd" in r.stderr, r.stderr
    v = subprocess.run(_rerun_exe() + ["rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr
    rows: dict[str, int] = {}
    for ch in RrdReader(str(rrd)).stream():
        if "sim_time" in ch.to_record_batch().schema.names:
            rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    log = read_log(tmp_path / "run.mcap")
    n_state = log.topics["/sim/state"]
    assert n_state == 626  # the start and 625 steps
    # the CLI flew the scenario: the doublet's first half was commanded and announced
    de = log.arrays("/sim/state")["delta_e_cmd"]
    assert math.degrees(de.max() - de.min()) == pytest.approx(2.0, abs=1e-6)
    assert any(e["kind"] == "phase" and "delta_e doublet 1 deg" in e["text"] for e in log.events)
    assert "flying the doublet scenario" in r.stdout
    for ent in ("/doublet/plot/theta/measured", "/doublet/plot/V/measured", "/doublet/world/pos",
                "/doublet/plot/actuators/delta_e/cmd"):
        assert rows.get(ent) == n_state, (ent, rows.get(ent))
    assert rows.get("/doublet/events", 0) >= 2  # start and stop at least


# ------------------------------------------------------------------ an optimizer-style schedule and its perch

RAMP_T = 6.123456789012345  # s: 12 intervals of an irrational-looking length, as a collocation mesh has
RAMP_N = 12


def _ramp_knots(model, tp0) -> dict[str, list[float]]:
    """Knot values (SI) per moving actuator: throttle closed, a ruddervator pull-up with a wobble, the boom
    swung down and the tail, iota a swing; every interval within 60 % of the rate limit."""
    acts = model.aircraft.actuators
    h = RAMP_T / RAMP_N
    k = np.arange(RAMP_N + 1)
    de0, thr0 = tp0.config["delta_e"], tp0.config["throttle"]
    tb = -math.radians(1.1) * k
    knots = {"throttle": np.maximum(thr0 * (1.0 - k / 2.0), 0.0),
             "delta_e": de0 - math.radians(0.5) * k + math.radians(1.5) * np.sin(1.7 * k),
             "iota": -math.radians(1.2) * (1.0 - np.cos(0.9 * k)), "theta_b": tb,
             "theta_t": tb + math.radians(2.0) * np.sin(1.3 * k)}
    for n, v in knots.items():
        a = acts[n]
        assert a.min <= v.min() and v.max() <= a.max and np.abs(np.diff(v)).max() <= 0.6 * a.rate * h, n
    return {n: v.tolist() for n, v in knots.items()}


def _ramp_toml(knots: dict, perch: str = "") -> str:
    """The scenario as `perchlink optimize perch ares --out` writes one: absolute ramps, full precision."""
    lines = ['name = "ramp_perch"', f"duration_s = {RAMP_T!r}", "output_rate_hz = 250.0", "", "[initial]",
             "alpha_deg = 2.0", "altitude_m = 30.0", "", "[ground]", "altitude_m = 0.0", perch]
    for n, v in knots.items():
        for j in range(RAMP_N):
            val = f"value = {v[j + 1]!r}" if n == "throttle" else f"value_deg = {math.degrees(v[j + 1])!r}"
            lines += ["", "[[command]]", f'actuator = "{n}"', 'kind = "ramp"',
                      f"t_start_s = {RAMP_T * j / RAMP_N!r}", f"t_end_s = {RAMP_T * (j + 1) / RAMP_N!r}", val]
    return "\n".join(lines) + "\n"


def _read_ramps(path, start: dict[str, float]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The file's ramps read independently of perchlink (tomllib): per actuator the knots (t, SI value)
    from ``start`` (the initial trim's positions), holding between ramps."""
    import tomllib

    doc = tomllib.loads(path.read_text())
    out = {}
    for n, v0 in start.items():
        ts, vs = [0.0], [v0]
        for c in sorted((c for c in doc["command"] if c["actuator"] == n), key=lambda c: c["t_start_s"]):
            assert c["kind"] == "ramp"
            v = c["value"] if n == "throttle" else math.radians(c["value_deg"])
            ts += [c["t_start_s"], c["t_end_s"]]
            vs += [vs[-1], v]
        out[n] = (np.array(ts), np.array(vs))
    return out


@pytest.fixture(scope="module")
def ramp_perch(model, tmp_path_factory):
    """The schedule flown once by simulate without a perch; the perch is put where the claw is at 80 % of
    the run, grasped at up to 2 m/s more than the claw's speed there; then the scenario with it."""
    from perchlink.dynamics.contact import Contact
    from perchlink.simulation.scenario import initial_trim, load_scenario
    from perchlink.simulation.simulator import simulate

    d = tmp_path_factory.mktemp("ramp_perch")
    path = d / "ramp_perch.toml"
    probe = d / "probe.toml"
    probe.write_text(_ramp_toml({}))
    knots = _ramp_knots(model, initial_trim(model, load_scenario(probe)))
    path.write_text(_ramp_toml(knots))
    free = simulate(model, load_scenario(path), rtol=1e-9, atol=1e-9)
    k = int(np.searchsorted(free.t, 0.8 * RAMP_T))
    claw = Contact(model.aircraft, ground=0.0).states(free.y[k], free.act[k])[1]
    perch = (f"[perch]\nx_m = {claw.x!r}\naltitude_m = {-claw.z!r}\n"
             f"capture_speed_m_s = {math.hypot(claw.vx, claw.vz) + 2.0!r}\n")
    path.write_text(_ramp_toml(knots, perch))
    batch = simulate(model, load_scenario(path), rtol=1e-9, atol=1e-9)
    return path, knots, batch


def test_optimizer_style_ramps_flown_knot_for_knot_to_the_perch(model, ramp_perch, tmp_path):
    """sitl --scenario on a schedule of many absolute ramps (as the perch optimizer writes): the logged actuator
    positions are the file's knots (read independently) at every step, and the perch capture comes as in
    simulate: an event in the MCAP, a STATUSTEXT, EXTENDED_SYS_STATE from in the air to on the ground."""
    from perchlink.recording import read_log

    path, knots, batch = ramp_perch
    cap = [e for e in batch.contact_events if e["kind"] == "perch"]
    assert cap, batch.contact_events  # simulate grasps it
    log = tmp_path / "ramp.mcap"
    srv = SitlServer(model, scenario=str(path), gcs="udpin:127.0.0.1:0", offboard="udpin:127.0.0.1:0",
                     lockstep=True, lock_steps=10, log=log)
    with srv.background(wall_timeout=60):
        gcs = Client(srv.addresses["gcs"][1])
        gcs.hello()
        assert gcs.wait("HEARTBEAT") is not None
        ls = Lockstep(srv, gcs)
        ls.until(RAMP_T + 0.2)
        gcs.collect(0.3)
        gcs.close()
        ls.off.close()
    assert srv.halted is None
    st = read_log(log).arrays("/sim/state")
    ramps = _read_ramps(path, {n: srv.trim0.config[n] for n in knots})
    t = st["t_payload"]
    for n, (tk, vk) in ramps.items():
        assert len(tk) == 2 * RAMP_N + 1 and np.ptp(vk) > 0
        # exactly the schedule perchlink builds from the file (command_schedules, as simulate flies it) ...
        np.testing.assert_allclose(st[n], [srv.schedules[n](x) for x in t], rtol=0, atol=1e-12, err_msg=n)
        # ... which is the file's knots, linear in between, to 1e-7 (its left limits at t - 1 ns add up over
        # the ramps: scenario._limits)
        np.testing.assert_allclose(st[n], np.interp(t, tk, vk), rtol=0, atol=1e-7, err_msg=n)
    ev = read_log(log).events
    perch = [e for e in ev if e["kind"] == "perch"]
    assert len(perch) == 1 and perch[0]["t"] == pytest.approx(cap[0]["t"], abs=0.02)
    assert perch[0]["speed_m_s"] == pytest.approx(cap[0]["speed_m_s"], abs=0.05)
    assert "perch capture" in texts(gcs)
    landed = [m.landed_state for m in msgs_of(gcs, "EXTENDED_SYS_STATE")]
    assert landed[0] == M.MAV_LANDED_STATE_IN_AIR and landed[-1] == M.MAV_LANDED_STATE_ON_GROUND


def test_player_rates_give_way_to_the_limit_and_come_back(model, ramp_perch):
    """The per-step rates the player writes never exceed the actuator's limit, a limit set meanwhile (as
    PARAM_SET *_RATE does) is the new one (the ramp is then followed at it, behind the schedule), and the
    limit is back in the core when a ground station takes the actuator."""
    path, knots, _ = ramp_perch
    srv = SitlServer(model, scenario=str(path), gcs="udpin:127.0.0.1:0", offboard="udpin:127.0.0.1:0", lockstep=True)
    try:
        core, pl = srv.core, srv.player
        k = core.index["theta_b"]
        limit = model.aircraft.actuators["theta_b"].rate
        for _ in range(50):
            srv._step()
            assert 0.0 < core.rate[k] <= limit
        slow = 0.25 * abs(knots["theta_b"][1] - knots["theta_b"][0]) / (RAMP_T / RAMP_N)  # a quarter of the ramp's
        core.rate[k] = slow
        p0 = core.act_list[k]
        for _ in range(50):
            srv._step()
        assert abs(core.act_list[k] - p0) == pytest.approx(50 * core.dt * slow, rel=1e-9)  # at the new limit
        assert abs(core.act_list[k] - srv.schedules["theta_b"](core.t)) > 1e-4  # behind the schedule
        pl.take(["theta_b"], "DO_SET_ACTUATOR")
        assert core.rate[k] == slow and pl.owner["theta_b"] == "gcs"
    finally:
        srv.close()


@pytest.mark.parametrize("name", ["ares_perch.toml", "ares_perch_frozen.toml"])
def test_shipped_optimized_perch_in_the_sitl(model, name):
    """The shipped optimized perch (when it exists): stepped in the SITL its actuators are the schedule's at
    every step, and it ends as simulate's run does (a perch capture at the same time, or none)."""
    from perchlink.reporting.ares_perch import PERCH_RTOL
    from perchlink.simulation.scenario import load_scenario
    from perchlink.simulation.simulator import simulate

    path = os.path.join(ROOT, "sim", "scenarios", name)
    if not os.path.isfile(path):
        pytest.skip(f"sim/scenarios/{name} not shipped yet")
    sc = load_scenario(path)
    batch = simulate(model, sc, rtol=PERCH_RTOL, atol=PERCH_RTOL)
    srv = SitlServer(model, scenario=path, gcs="udpin:127.0.0.1:0", offboard="udpin:127.0.0.1:0", lockstep=True)
    worst = 0.0
    try:
        while srv.core.t < sc.duration - 1e-9 and srv.halted is None:
            srv._step()
            t, act = srv.core.t, srv.core.act_list
            worst = max(worst, max(abs(act[srv.core.index[n]] - f(t)) for n, f in srv.schedules.items()))
    finally:
        srv.close()
    assert worst < 1e-12
    cap_b = [e["t"] for e in batch.contact_events if e["kind"] == "perch"]
    cap_s = [e[0] for e in srv.adapter.log if e[1] == "perch"]
    assert len(cap_s) == len(cap_b) and all(abs(a - b) < 0.02 for a, b in zip(cap_s, cap_b))

"""The float-level Dormand-Prince 5(4) against scipy's solve_ivp RK45, and the fast look-up path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from perchlink.simulation.dopri import dopri45


def _osc(t, y):  # damped oscillator with forcing: known smooth ODE
    return [y[1], -4.0 * y[0] - 0.3 * y[1] + math.sin(1.7 * t)]


def test_dopri_takes_scipys_steps_on_a_known_ode():
    te = np.linspace(0.0, 10.0, 501)
    kw = dict(rtol=1e-6, atol=[1e-8, 1e-8], max_step=0.1, first_step=0.01, t_eval=te)
    ref = solve_ivp(lambda t, y: _osc(t, y), (0.0, 10.0), [1.0, 0.0], method="RK45", **kw)
    got = dopri45(_osc, (0.0, 10.0), [1.0, 0.0], **kw)
    assert got.success and got.nfev == ref.nfev
    np.testing.assert_allclose(got.t, ref.t)
    np.testing.assert_allclose(got.y, ref.y, rtol=0, atol=1e-12)
    # and the solution is right: y'' + 0.3 y' + 4 y = sin(1.7 t) solved to tolerance
    fine = solve_ivp(lambda t, y: _osc(t, y), (0.0, 10.0), [1.0, 0.0], method="DOP853", t_eval=te,
                     rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(got.y - fine.y)) < 1e-4


def test_dopri_without_t_eval_returns_steps():
    got = dopri45(lambda t, y: [-y[0]], (0.0, 2.0), [1.0], rtol=1e-8, atol=1e-10, first_step=0.01)
    assert got.t[0] == 0.0 and got.t[-1] == 2.0 and got.y.shape == (1, len(got.t))
    assert got.y[0, -1] == pytest.approx(math.exp(-2.0), rel=1e-7)


@pytest.mark.parametrize("name", ["perch", "doublet"])
def test_simulate_matches_solve_ivp(model, name):
    """Same scenario, same right-hand side: the two integrators fly the same trajectory, each as close
    to the true one (a 1e-10 run) as RK45 at rtol = atol = 1e-6 gets.

    Both step the same way until an actuator corner (a kink in the right-hand side) where a step's
    accept/reject sits at the tolerance: there roundoff can flip the decision and the step sequences part
    (on the shipped ARES-C's doublet after the 10-s pulse: 1663 vs 1687 evaluations). From there they
    differ by up to their own global error, which on a 20-s run with a lightly damped phugoid (errors
    do not decay) is a few hundred times the per-step tolerance: measured 430 x atol in q on the doublet
    (ares_c_v1.toml: 190 x). Bound: 1000 x atol per state, against the reference and between the two."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import simulate

    sc = load_scenario(resolve_scenario(name))
    sc.duration = 20.0
    a = simulate(model, sc)
    b = simulate(model, sc, integrator="scipy")
    ref = simulate(model, sc, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(a.t, b.t)
    scale = np.array([10.0, 10.0, 1.0, 0.1, 1000.0, 1000.0]) * 1e-6  # ATOL_SCALE * atol
    for x, y in ((a, ref), (b, ref), (a, b)):
        worst = np.max(np.abs(x.y - y.y), axis=0) / scale
        assert np.all(worst < 1000), worst


def test_lookup_list_equals_lookup_and_counts_the_same(model):
    db = model.table
    rng = np.random.default_rng(3)
    lo, hi = np.array(db._lo), np.array(db._hi)
    for p in lo + (hi - lo) * rng.random((300, 6)):
        np.testing.assert_allclose(db.lookup_list(*p), db.lookup(*p), rtol=1e-13, atol=1e-15)
    db.reset_counters()
    p = [hi[0] + 0.5, *((lo[1:] + hi[1:]) / 2)]
    with pytest.warns(Warning):
        v = db.lookup_list(*p)
    assert db.out_of_table == 1 and db.out_of_table_axes["alpha"] == 1
    np.testing.assert_allclose(v, db.lookup(hi[0], *p[1:]), rtol=1e-13, atol=1e-15)
    db.reset_counters()


# ---------------------------------------------------------------- FlightCore: the reused evaluation

def _plain_rk4(model, y, act, cmd, rate, dt, t):
    """One textbook RK4 step of FlightCore's system, every stage evaluated (no reuse), numpy-free:
    actuators by ``advance`` at the half and full step, their rates as the half-step differences."""
    from perchlink.dynamics.actuators import advance

    hd = dt / 2
    am = [advance(p, c, r, hd) for p, c, r in zip(act, cmd, rate)]
    a1 = [advance(p, c, r, dt) for p, c, r in zip(act, cmd, rate)]
    r0 = [(m - a) / hd for m, a in zip(am, act)]
    r1 = [(b - m) / hd for b, m in zip(a1, am)]
    k1 = model.rhs(t, y, act, r0)
    k2 = model.rhs(t + hd, [a + hd * b for a, b in zip(y, k1)], am, r0)
    k3 = model.rhs(t + hd, [a + hd * b for a, b in zip(y, k2)], am, r1)
    k4 = model.rhs(t + dt, [a + dt * b for a, b in zip(y, k3)], a1, r1)
    return [a + dt / 6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(y, k1, k2, k3, k4)], a1, r1


def test_flightcore_reused_evaluation_equals_plain_rk4(model):
    """With the loads asked for after every step (as the JSON backend's reply does), the next step's
    first stage is the end-of-step evaluation reused: four evaluations per step, and the trajectory is
    the plain RK4 one (every stage evaluated) to rounding, through an elevator step, a throttle change
    and a rate-limited boom and tail motion (nonzero actuator rates, corners inside steps)."""
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.simulation.scenario import initial_trim, load_scenario, resolve_scenario
    from perchlink.simulation.simulator import FlightCore

    tp = initial_trim(model, load_scenario(resolve_scenario("perch")))
    core = FlightCore(model, tp, rate_hz=200.0)
    y, act = core.y.tolist(), core.act.tolist()
    cmd, rate = core.cmd.tolist(), core.rate.tolist()
    ix = core.index
    plan = {20: ("delta_e", cmd[ix["delta_e"]] - 0.03), 60: ("throttle", 0.8),
            100: ("theta_b", cmd[ix["theta_b"]] - 0.3), 101: ("theta_t", cmd[ix["theta_t"]] - 0.4)}
    evals0, worst = core.evaluations, 0.0
    for k in range(400):
        if k == 100:
            evals100 = core.evaluations
        if k in plan:
            name, v = plan[k]
            core.set_command(name, v)
            cmd[ix[name]] = v
        y_ref, act, rate_end = _plain_rk4(model, y, act, cmd, rate, core.dt, core.t)
        core.step()
        loads = core.loads  # the end-of-step evaluation, reused by the next step
        ref_loads = model.derivatives(core.t, y_ref, act, rate_end)[1]
        y = y_ref
        scale = np.array([10.0, 10.0, 1.0, 0.1, 1000.0, 1000.0])
        worst = max(worst, float(np.max(np.abs(core.y - np.array(y_ref)) / scale)))
        assert core.act.tolist() == act
        assert loads.fx == pytest.approx(ref_loads.fx, rel=1e-12, abs=1e-12)
        assert loads.fz == pytest.approx(ref_loads.fz, rel=1e-12, abs=1e-12)
    assert worst < 1e-12  # to rounding (in fact the same floats: the same operations in the same order)
    # four evaluations per step, loads included, while no mass moves; while the boom and tail move
    # (dI_y/dt), the next step's half-step rates differ from the last ones in the last bits, so its first
    # stage is evaluated anew (never reused with different arguments): at most five
    assert evals100 - evals0 == 4 * 100 + 1  # + the first step's first stage (no loads asked before it)
    assert 4 * 300 < core.evaluations - evals100 <= 5 * 300
    theta_b = core.act[ACTUATORS.index("theta_b")]
    assert theta_b == pytest.approx(cmd[ix["theta_b"]])  # the boom got there


def test_flightcore_without_loads_costs_four_evaluations_and_state_is_read_only(model):
    from perchlink.simulation.scenario import initial_trim, load_scenario, resolve_scenario
    from perchlink.simulation.simulator import FlightCore

    tp = initial_trim(model, load_scenario(resolve_scenario("cruise")))
    core = FlightCore(model, tp, rate_hz=250.0)
    for _ in range(10):
        core.step()
    assert core.evaluations == 40
    with pytest.raises(ValueError):
        core.y[4] = 1.0  # a write into a copy would be lost: refused
    with pytest.raises(ValueError):
        core.act[0] = 0.0
    # assigning replaces the state, and the cached end-of-step evaluation with it
    V0 = core.loads.V
    y = core.y.copy()
    y[0] += 1.0
    core.y = y
    assert core.y[0] == y[0] and core.loads.V > V0 + 0.9
    core.cmd[core.index["throttle"]] = 0.7  # cmd stays a plain array, changed in place by the SITL
    core.step()
    assert core.act[core.index["throttle"]] > tp.config["throttle"]


def test_rhs_reads_only_the_declared_actuator_rates(model):
    """FlightModel.act_rate_used: rates of the other actuators do not change the right-hand side (what
    lets FlightCore reuse an evaluation made with the previous step's rates)."""
    from perchlink.dynamics.model import ACTUATORS

    rng = np.random.default_rng(5)
    acts = model.aircraft.actuators
    used = model.act_rate_used
    for _ in range(50):
        y = [rng.uniform(20, 28), rng.uniform(-1, 3), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.3), 0.0, -100.0]
        a = [acts[n].default + float(rng.uniform(-0.05, 0.05 if n in ("delta_e", "delta_a") else 0.0))
             for n in ACTUATORS]  # inside the table (the morph defaults sit on its edges)
        r = [float(v) for v in rng.uniform(-1, 1, len(ACTUATORS))]
        r2 = [r[i] if i in used else float(rng.uniform(-5, 5)) for i in range(len(ACTUATORS))]
        assert model.rhs(0.0, y, a, r) == model.rhs(0.0, y, a, r2)
    r = [0.0] * len(ACTUATORS)
    r3 = list(r)
    r3[used[0]] = 0.5  # and the declared ones do matter (dI_y/dt)
    y = [24.0, 0.5, 0.2, 0.02, 0.0, -100.0]
    a = [acts[n].default for n in ACTUATORS]
    assert model.rhs(0.0, y, a, r) != model.rhs(0.0, y, a, r3)


def test_longitudinal_reply_is_the_general_reply():
    """The JSON backend's 10-number reply template gives the bytes of encode_reply with the held axes 0."""
    from perchlink.sitl.ardupilot import decode_reply, encode_longitudinal, encode_reply

    rng = np.random.default_rng(7)
    for _ in range(200):
        t, q, ax, az, x, z, vn, vd, th, eas = (float(v) for v in rng.normal(0, 10.0 ** rng.integers(-6, 5), 10))
        a = encode_longitudinal(t, q, ax, az, x, z, vn, vd, th, eas)
        assert a == encode_reply(t, (0.0, q, 0.0), (ax, 0.0, az), (x, 0.0, z), (vn, 0.0, vd), (0.0, th, 0.0), eas)
        assert decode_reply(a)["imu"]["gyro"][1] == pytest.approx(q, rel=1e-8)
    with pytest.raises(ValueError):
        encode_longitudinal(0.0, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0)
    big = encode_longitudinal(1.0, 1e308, 1e308, 0, 0, 0, 0, 0, 0, 0)  # finite, though the sum overflows
    assert decode_reply(big)["imu"]["accel_body"][0] == 1e308


def test_json_backend_stepping_ahead_changes_nothing(model, tmp_path):
    """The JSON backend's loop sends each reply first, then writes the frame's log and steps ahead with
    the servos as they are (FlightCore.lookahead/adopt). Frames whose servos hold (most: ArduPlane's
    outputs change at its loop rate) take those steps. Replies and logs are those of stepping each
    frame as it comes: a servo change every 4th frame, a morph command, a duplicate and a restart."""
    from pathlib import Path

    from perchlink.recording.reader import read_log
    from perchlink.sitl.ardupilot import JsonBackend, pack_packet

    servo_map = Path(__file__).resolve().parents[1] / "sim" / "ardupilot" / "ares_c_servos.toml"
    packets = []
    for k in range(400):
        j = k // 4  # ArduPlane at 50 Hz, frames at 200 Hz
        e = 1542 + (j % 9 - 4) * 4
        boom, tail = (2000, 1833) if k < 200 else (1950, 1800)  # a morph command half way
        packets.append(pack_packet(200, k, [1500, e, 1450 + 10 * (j % 3), e, 0, 0, 0, 0, 2000, boom, tail]))
    packets.insert(150, packets[149])  # a duplicate (a lost reply resent)
    packets += [pack_packet(200, k, [1500, 1542, 1450, 1542, 0, 0, 0, 0, 2000, 2000, 1833]) for k in range(30)]

    def fly(ahead: bool, path):
        be = JsonBackend(model, port=0, servo_map=servo_map, start_free=True, log=path)
        out = []
        for p in packets:
            if ahead:
                out.append(be.handle(p, defer=True))
                be.after_reply()
            else:
                out.append(be.handle(p))
        stats = be.stats
        be.close()
        return out, stats

    plain, _ = fly(False, tmp_path / "plain.mcap")
    ahead, st = fly(True, tmp_path / "ahead.mcap")
    assert ahead == plain and st.restarts == 1 and st.duplicates == 1
    assert st.lookahead_hits > 0.7 * len(packets) and st.lookahead_misses > 0.1 * len(packets) / 4
    a, b = read_log(tmp_path / "plain.mcap"), read_log(tmp_path / "ahead.mcap")
    for topic in ("/sim/state", "/sim/command"):
        pa = [(t, p) for t, _, p in a.iter_messages(topic)]
        pb = [(t, p) for t, _, p in b.iter_messages(topic)]
        assert pa == pb and len(pa) > 20, topic

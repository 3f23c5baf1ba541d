"""The ARES-C perch optimizer: the CasADi right-hand side against the simulator's, and a coarse perch
(frozen and morphing) solved, written as a scenario and re-flown by the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

ca = pytest.importorskip("casadi")


def _random_points(model, n, seed):
    rng = np.random.default_rng(seed)
    ax = model.table.axes
    lo = {k: float(v[0]) for k, v in ax.items()}
    hi = {k: float(v[-1]) for k, v in ax.items()}
    acts = model.aircraft.actuators
    for _ in range(n):
        V = rng.uniform(4.0, 30.0)
        a = rng.uniform(lo["alpha"], hi["alpha"])
        y = [V * math.cos(a), V * math.sin(a), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-10, 10),
             -rng.uniform(10, 200)]
        tb = rng.uniform(lo["theta_b"], hi["theta_b"])
        tt = tb + rng.uniform(lo["tail_incidence"], hi["tail_incidence"])
        act = [rng.uniform(lo["iota"], hi["iota"]), tb, tt, rng.uniform(lo["delta_e"], hi["delta_e"]),
               rng.uniform(lo["delta_a"], hi["delta_a"]), rng.uniform(0, 1)]
        rate = [rng.uniform(-1, 1) * acts[n].rate for n in ("iota", "theta_b", "theta_t", "delta_e", "delta_a",
                                                              "throttle")]
        yield y, act, rate


def test_casadi_rhs_equals_the_simulators(model):
    """Inside the table the CasADi form (linear interpolant over the same arrays) is FlightModel.rhs."""
    from perchlink.optimize.ares_rhs import casadi_rhs

    f = casadi_rhs(model)
    worst = 0.0
    for y, act, rate in _random_points(model, 60, 3):
        ref = np.array(model.rhs(0.0, y, act, rate))
        got = np.asarray(f(y, act, rate)).ravel()
        worst = max(worst, float(np.max(np.abs(got - ref) / (1.0 + np.abs(ref)))))
    assert worst < 1e-9
    # the rates matter (Eq. 3's dI_y/dt): a moving boom changes qdot, in both forms alike
    y, act, _ = next(_random_points(model, 1, 5))
    y[2] = 0.8
    r0, r1 = [0.0] * 6, [0.0, 0.2, -0.3, 0, 0, 0]
    d_ref = model.rhs(0.0, y, act, r1)[2] - model.rhs(0.0, y, act, r0)[2]
    d_got = float(f(y, act, r1)[2] - f(y, act, r0)[2])
    assert abs(d_ref) > 1e-4 and d_got == pytest.approx(d_ref, rel=1e-9, abs=1e-12)


def test_smoothed_table_tends_to_the_table(model):
    """The continuation's table: weights sum to 1, and the rounded corners vanish as eps -> 0."""
    from perchlink.optimize.ares_rhs import smooth_table, table_interpolant

    exact = table_interpolant(model)
    rng = np.random.default_rng(7)
    ax = list(model.table.axes.values())
    lo = np.array([a[0] for a in ax])
    hi = np.array([a[-1] for a in ax])
    pts = lo + (hi - lo) * rng.random((200, 6))
    pts[:, 4] = 0.0  # delta_a at the smoothed table's fixed value
    ref = np.asarray(exact(pts.T))
    errs = []
    for eps in (0.05, 0.005, 0.0005):
        got = np.asarray(smooth_table(model, eps)(pts[:, [0, 1, 2, 3, 5]].T))
        errs.append(float(np.max(np.abs(got - ref))))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-4


@pytest.fixture(scope="module")
def coarse(model, tmp_path_factory):
    """A short, coarse perch (4 intervals, at most 2 s), frozen and morphing, written and re-flown."""
    from perchlink.optimize.ares import AresPerchProblem, optimize_ares

    p = AresPerchProblem(name="coarse", t_min=1.0, t_max=2.0, t_guess=1.8, intervals=4, corridor_margin=0.3,
                         alpha_margin=0.01)
    out = tmp_path_factory.mktemp("ares") / "coarse.toml"
    rec, res = optimize_ares(model, p, out=out, smoothing=(0.01,))
    return rec, res, out


def test_coarse_perch_is_feasible_and_morphing_no_worse(coarse):
    rec, res, _ = coarse
    for name in ("frozen", "morphing"):
        r = res[name]
        assert r.defect_max < 1e-6, (name, r.status, r.defect_max)  # on the exact table
        assert r.final_speed < r.V[0] - 1.0  # it slows down
        lo, hi = -math.radians(6.0), math.radians(16.0)
        assert lo - 1e-6 <= r.alpha_knots.min() and r.alpha_knots.max() <= hi + 1e-6
        assert np.all(np.abs(-r.x[:, 5] - r.altitude0) <= 3.0 + 1e-6)
    fz, mo = res["frozen"], res["morphing"]
    assert np.allclose(fz.act[:, :3], fz.act[0, :3])  # frozen: the morph does not move
    assert mo.cost <= fz.cost + 1e-9 and rec["comparison"]["morphing_no_worse"]


def test_written_schedule_reflies_to_the_optimum(coarse, model):
    """The written scenario loads, its commands are the optimum's actuator knots, and the simulator
    (RK45, rtol 1e-9) flies it to the optimum's end (the collocation's own error on this coarse mesh)."""
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.simulation.scenario import command_schedules, load_scenario

    rec, res, out = coarse
    sc = load_scenario(out)
    sched, _ = command_schedules(model, sc)
    r = res["morphing"]
    for j, n in enumerate(ACTUATORS):
        np.testing.assert_allclose([sched[n](t) for t in r.t], r.act[:, j], atol=1e-9)
    rs = rec["results"]["morphing"]["resimulated"]
    assert rs["t_end_s"] == pytest.approx(r.T)
    assert abs(rs["speed_error_m_s"]) < 0.2 and rs["position_error_m"] < 0.5


# ------------------------------------------------------------------ the perch with the post-stall blend

def test_casadi_post_stall_rhs_equals_the_simulators(model):
    """Beyond the table's alpha range (up to 89 deg nose up, -60 deg down) the CasADi form with the
    post-stall blend is FlightModel.rhs (whose look-ups there go through the blend: counted)."""
    from perchlink.optimize.ares_rhs import casadi_rhs

    f = casadi_rhs(model, post_stall=True)
    lo, hi = (float(model.table.axes["alpha"][i]) for i in (0, -1))
    rng = np.random.default_rng(11)
    calls0 = model.post_stall_calls
    worst, n_out = 0.0, 0
    for k, (y, act, rate) in enumerate(_random_points(model, 80, 13)):
        V = math.hypot(y[0], y[1])
        a = rng.uniform(math.radians(-60), lo) if k % 3 == 0 else rng.uniform(hi, math.radians(89))
        y[0], y[1] = V * math.cos(a), V * math.sin(a)
        n_out += 1
        ref = np.array(model.rhs(0.0, y, act, rate))
        got = np.asarray(f(y, act, rate)).ravel()
        worst = max(worst, float(np.max(np.abs(got - ref) / (1.0 + np.abs(ref)))))
    assert model.post_stall_calls - calls0 >= n_out  # the simulator answered from the blend
    assert worst < 1e-9
    # inside the table the blend's corrections vanish: the same as without it
    g = casadi_rhs(model)
    for y, act, rate in _random_points(model, 10, 17):
        np.testing.assert_allclose(np.asarray(f(y, act, rate)).ravel(), np.asarray(g(y, act, rate)).ravel(),
                                   rtol=1e-12, atol=1e-12)


def test_claw_state_matches_the_contact_model(model):
    """The optimizer's claw position and velocity (any trig) are the contact model's."""
    from perchlink.dynamics.contact import Contact
    from perchlink.optimize.ares import claw_point, claw_state
    from perchlink.optimize.ares_rhs import model_constants

    k, claw = model_constants(model), claw_point(model)
    c = Contact(model.aircraft, ground=None)
    for y, act, _ in _random_points(model, 5, 19):
        _, ref = c.states(y, act)
        got = claw_state(k, claw, y, act[1], act[2], math.cos, math.sin)
        np.testing.assert_allclose(got, (ref.x, ref.z, ref.vx, ref.vz), rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def perch_aircraft(model):
    """The aircraft the shipped perches were optimized for: the default ARES-C (sim/aircraft/ares_c.toml)."""
    return model


def _coarse_perch():
    """The shipped perch problem on a coarse mesh (8 intervals), with the solver settings its stored start
    was made with (rate weight 1e-3, the objective unscaled: tests/data/ares_perch_frozen_8.toml; from that
    start the shipped settings' solve took 258 s wall against 128 s with these, at load ~8)."""
    from perchlink import SIM_DIR
    from perchlink.optimize.ares import load_ares_problem

    p = load_ares_problem(SIM_DIR / "optimize" / "ares_perch.toml")
    p.intervals, p.coarse_intervals = 8, None
    p.rate_weight, p.objective_scale = 1e-3, 1.0
    return p


@pytest.fixture(scope="module")
def coarse_perch(perch_aircraft):
    """The coarse perch (frozen), started from a coarse optimum's schedule re-flown on the coarse knots.

    tests/data/ares_perch_frozen_8.toml is this problem's 8-interval frozen optimum as ``write_schedule_toml``
    writes it (solved from the shipped 25-interval frozen schedule, 328 iterations, 53 s). Re-flown, its states
    are the exact table's, not the smoothed one's, so IPOPT still works its way back (116 iterations, 47 s CPU):
    what is checked is where it ends, from a start that is not the smoothed problem's optimum."""
    from pathlib import Path

    from perchlink.optimize.ares import solve_continued, warm_from_scenario

    p = _coarse_perch()
    warm = warm_from_scenario(perch_aircraft, Path(__file__).parent / "data" / "ares_perch_frozen_8.toml", p.intervals)
    res, _ = solve_continued(perch_aircraft, p, fixed_config=True, smoothing=(0.01,), warm=warm, polish=False)
    return p, res


def test_coarse_perch_reaches_the_perch(perch_aircraft, coarse_perch):
    """On the exact table with the blend: defects < 1e-6, the claw at the perch at T under its speed
    limit (checked with the contact model's claw, not the optimizer's), alpha beyond the table's edge."""
    from perchlink.dynamics.contact import Contact

    p, r = coarse_perch
    assert r.defect_max < 1e-6, (r.status, r.stats["stages"])
    _, claw = Contact(perch_aircraft.aircraft, ground=None).states(r.x[-1], r.act[-1])
    px, pz = r.x[0, 4] + p.perch_dx, -(r.altitude0 + p.perch_dh)
    assert math.hypot(claw.x - px, claw.z - pz) < 0.05
    assert math.hypot(claw.vx, claw.vz) <= p.claw_speed_max + 0.05
    assert max(r.alpha_knots.max(), r.alpha_mid.max()) > float(perch_aircraft.table.axes["alpha"][-1])  # past stall
    assert np.allclose(r.act[:, :3], r.act[0, :3])  # frozen


def test_stall_distance_cost_shortens_the_post_stall_flight(perch_aircraft, coarse_perch):
    """The stall-distance optimum (warm-started from the speed optimum) flies a shorter distance past
    stall than the speed optimum, and arrives no slower (the speed optimum is the slowest arrival)."""
    from dataclasses import replace

    from perchlink.optimize.ares import solve_ares_perch

    p, r_speed_s = coarse_perch
    r_stall = solve_ares_perch(perch_aircraft, replace(p, cost="stall-distance"), warm=r_speed_s, fixed_config=True,
                               smooth_eps=0.01, max_iter=300, tol=1e-8)
    assert r_stall.success
    d_speed, d_stall = r_speed_s.stats["stall_distance_m"], r_stall.stats["stall_distance_m"]
    assert d_stall < 0.95 * d_speed, (d_stall, d_speed)
    assert r_stall.stats["arrival_speed_m_s"] >= r_speed_s.stats["arrival_speed_m_s"] - 1e-6


@pytest.mark.parametrize("name", ["ares_perch", "ares_perch_frozen", "ares_perch_low", "ares_perch_low_frozen"])
def test_shipped_perch_scenarios_end_on_the_perch(perch_aircraft, name):
    """The shipped optimized perches, flown by simulate (the scenario's ground and perch): a perch
    capture event, the aircraft held on the perch at the end."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import simulate

    sc = load_scenario(resolve_scenario(name))
    assert sc.perch is not None
    r = simulate(perch_aircraft, sc)
    kinds = [e["kind"] for e in r.contact_events]
    assert "perch" in kinds and "crash" not in kinds and "perch_miss" not in kinds, kinds
    s = r.contact_summary()["perch"]
    assert s["captured"]
    assert r.monitor.state == "perched"


def test_tracker_pulls_a_perturbed_start_back_toward_the_perch(perch_aircraft, coarse_perch):
    """The TVLQR tracker along the coarse frozen optimum (exact table): from a start 0.3 m/s fast and 5 cm
    low, open loop misses the perch by ~24 cm; the tracker brings the claw at least 3x closer (measured:
    7.4 cm; from the nominal start it also ends 7.4 cm off, with the ruddervator at its limit at the end,
    so it does not yet meet the 5 cm a capture needs)."""
    from perchlink.optimize.ares_tracking import AresTracker

    _, r = coarse_perch
    trk = AresTracker(perch_aircraft, r, samples=151)
    y0 = np.array(r.x[0], float)
    y0[0] += 0.3
    y0[5] += 0.05  # earth z down: 5 cm low
    ol, cl = trk.fly(y0, closed_loop=False), trk.fly(y0)
    assert ol["claw_miss_m"] > 0.15, ol
    assert cl["claw_miss_m"] < ol["claw_miss_m"] / 3.0, (ol, cl)
    assert cl["claw_speed_m_s"] < 2.0, cl


@pytest.mark.parametrize("mesh", [25])
def test_fine_mesh_optima_on_the_exact_table(perch_aircraft, mesh):
    """The stored fine-mesh optima (tests/data/ares_perch_knots_<N>.json, frozen and morphing: the shipped
    schedules' knots, from scripts/ares_perch_mesh.py) projected onto the exact table (their schedules held,
    the states re-solved by Newton steps; no smoothed table, so seconds): defects < 1e-6, the claw of the
    contact model within 5 cm of the perch under its speed limit, frozen held and morphing moving. (Morphing
    no worse than frozen holds on the optimization's own, smoothed cost, as scripts/ares_perch_mesh.py
    reports; the claw speed recomputed after the projection scatters by ~0.005 m/s with the 0.3-0.9 cm the
    projection leaves the claw off the perch, more than the two optima differ: not compared here.)"""
    from pathlib import Path

    from perchlink.dynamics.contact import Contact
    from perchlink.optimize.ares import project_exact, read_knots

    data = Path(__file__).parent / "data"
    out = {}
    for name in ("frozen", "morphing"):
        stored = read_knots(data / f"ares_perch_knots_{name}_{mesh}.json")
        assert stored.intervals == mesh and stored.fixed_config == (name == "frozen")
        r = project_exact(perch_aircraft, stored, post_stall=True)
        assert r.defect_max < 1e-6, (name, r.defect_max)
        _, claw = Contact(perch_aircraft.aircraft, ground=None).states(r.x[-1], r.act[-1])
        px, pz = r.stats["perch"]
        assert math.hypot(claw.x - px, claw.z - pz) < 0.05, name
        assert math.hypot(claw.vx, claw.vz) == pytest.approx(r.stats["arrival_speed_m_s"], rel=1e-9)
        assert r.stats["arrival_speed_m_s"] <= 1.5
        out[name] = r
    assert np.allclose(out["frozen"].act[:, :3], out["frozen"].act[0, :3])
    assert not np.allclose(out["morphing"].act[:, :3], out["morphing"].act[0, :3])  # it morphs


def test_bounded_drop_perch_morphing_flies_less_past_stall(perch_aircraft):
    """The bounded-drop perch (sim/optimize/ares_perch_low.toml: the altitude within +-10 m, the distance
    past stall as the cost): its stored 25-interval optima (tests/data/ares_perch_low_knots_*_25.json,
    docs/optimize.md "Where morphing pays") projected onto the exact table (schedules held, Newton steps
    only): defects < 1e-6, the contact model's claw within 5 cm of the perch under its speed limit, the
    corridor and the alpha floor held, both past stall (the bounds force it), and the morphing schedule
    (it moves the morph by more than 5 deg) flies at least 5 % less distance past stall than the frozen one
    on the exact table."""
    from pathlib import Path

    from perchlink import SIM_DIR
    from perchlink.dynamics.contact import Contact
    from perchlink.optimize.ares import load_ares_problem, project_exact, read_knots

    p = load_ares_problem(SIM_DIR / "optimize" / "ares_perch_low.toml")
    assert p.cost == "stall-distance" and p.corridor_m is not None
    data = Path(__file__).parent / "data"
    out = {}
    for name in ("frozen", "morphing"):
        stored = read_knots(data / f"ares_perch_low_knots_{name}_25.json")
        assert stored.stats["cost_kind"] == p.cost and stored.fixed_config == (name == "frozen")
        r = project_exact(perch_aircraft, stored, post_stall=True)
        assert r.defect_max < 1e-6, (name, r.defect_max)
        _, claw = Contact(perch_aircraft.aircraft, ground=None).states(r.x[-1], r.act[-1])
        px, pz = r.x[0, 4] + p.perch_dx, -(r.altitude0 + p.perch_dh)
        assert math.hypot(claw.x - px, claw.z - pz) < 0.05, name
        assert math.hypot(claw.vx, claw.vz) <= p.claw_speed_max + 0.02, name
        assert np.all(np.abs(-r.x[:, 5] - r.altitude0) <= p.corridor_m), name
        assert max(r.alpha_knots.max(), r.alpha_mid.max()) > p.stall_alpha + math.radians(5.0), name
        assert min(r.alpha_knots.min(), r.alpha_mid.min()) > p.alpha_min - math.radians(0.5), name
        out[name] = r
    fz, mo = out["frozen"], out["morphing"]
    assert np.allclose(fz.act[:, :3], fz.act[0, :3])
    assert np.ptp(np.degrees(mo.act[:, :3]), axis=0).max() > 5.0  # it morphs (the outer wing's incidence)
    assert mo.stats["stall_distance_m"] < 0.95 * fz.stats["stall_distance_m"], (
        mo.stats["stall_distance_m"], fz.stats["stall_distance_m"])


def test_stored_knots_round_trip_without_a_stall_record(tmp_path):
    """write_knots -> read_knots keeps the knots bit for bit, also for a result without a stall record (a
    schedule re-flown by warm_from_scenario has none; reading such a file failed on tuple(None))."""
    from pathlib import Path

    from perchlink.optimize.ares import read_knots, write_knots

    stored = read_knots(Path(__file__).parent / "data" / "ares_perch_knots_frozen_25.json")
    stored.stats["stall"] = None
    back = read_knots(write_knots(tmp_path / "k.json", stored))
    assert back.stats["stall"] is None and back.intervals == stored.intervals and back.T == stored.T
    np.testing.assert_array_equal(back.x, stored.x)
    np.testing.assert_array_equal(back.act, stored.act)


def test_shooting_correction_puts_the_flown_claw_on_the_perch(perch_aircraft, tmp_path):
    """The bounded-drop perch's stored 25-interval frozen optimum, projected onto the exact table, misses the
    perch when flown open loop (the collocation's local error, amplified past stall). One Newton step of
    shoot_to_perch (the ruddervator's and throttle's last knots and T, by forward differences on RK45 flights)
    moves the claw at least 3x closer; the corrected schedule keeps the actuators within their limits and rates,
    and the simulator itself (the written scenario flown by ``simulate``, not shoot_to_perch's own flights)
    ends the claw where shoot_to_perch says (1 mm)."""
    from pathlib import Path

    from perchlink import SIM_DIR
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.optimize.ares import (
        load_ares_problem,
        project_exact,
        read_knots,
        resimulate,
        shoot_to_perch,
        write_schedule_toml,
    )

    p = load_ares_problem(SIM_DIR / "optimize" / "ares_perch_low.toml")
    knots = Path(__file__).parent / "data" / "ares_perch_low_knots_frozen_25.json"
    r = project_exact(perch_aircraft, read_knots(knots), post_stall=True)
    sr, rec = shoot_to_perch(perch_aircraft, r, p, iterations=1)
    assert rec["claw_miss_before_m"] > 0.05, rec
    assert rec["claw_miss_after_m"] < rec["claw_miss_before_m"] / 3.0, rec
    acts = perch_aircraft.aircraft.actuators
    h = np.diff(sr.t)
    for n in ("delta_e", "throttle"):
        v = sr.act[:, ACTUATORS.index(n)]
        assert acts[n].min - 1e-12 <= v.min() and v.max() <= acts[n].max + 1e-12, n
        assert np.all(np.abs(np.diff(v)) / h <= acts[n].rate * (1 + 1e-6)), n
    np.testing.assert_array_equal(sr.act[:, :3], r.act[:, :3])  # the morph untouched (frozen here)
    rs = resimulate(perch_aircraft, write_schedule_toml(tmp_path / "shot.toml", sr, p), sr)
    assert abs(rs["claw_miss_m"] - rec["claw_miss_after_m"]) < 1e-3, (rs["claw_miss_m"], rec)

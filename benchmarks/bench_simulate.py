"""Batch simulation speed: simulated seconds per wall second (RK45 + table look-ups), perch and doublet.

In the same process, as a baseline: the previous path (scipy ``solve_ivp`` RK45 around the same
right-hand side, same tolerances); the cost of one right-hand-side call; the scalar look-up of the
right-hand side (``lookup_list``, cached slow axes) against the previous one (``lookup``); and
FlightCore (fixed-step RK4 of the SITL) steps per second, with and without the loads asked after each
step, against the FlightCore before its speed-up (``benchmarks/legacy_physics.py``: arrays per step,
the end-of-step loads evaluated on top of the four stages). Best of several runs (shared machine).
First, the same simulate() calls in the landed version (``--baseline REF``, default the commit before the
issue-15 speed work; ``benchmarks/landed.py``), CPU time, rounds alternating between the two trees, both
flying this tree's default aircraft file (named in the output); and this tree's direct right-hand side
(``simulate(..., path_terms=False)``: no per-piece morph terms) in the same rounds.
Run: python benchmarks/bench_simulate.py [--landed-only]
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from legacy_physics import LegacyFlightCore, legacy_rhs

from perchlink.dynamics import load_model
from perchlink.dynamics.model import ACTUATORS
from perchlink.simulation.scenario import command_schedules, load_scenario, resolve_scenario
from perchlink.simulation.simulator import FlightCore, simulate, trim_state


def best(fn, repeat: int = 5) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


#: Run in the landed tree (benchmarks/landed.py): CPU seconds of simulate() per scenario, best of N.
LANDED = r"""
import os, sys, time
os.environ["PERCHLINK_CACHE"] = sys.argv[4]  # its own aero-database cache (its format version may differ)
from perchlink.dynamics import load_model
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.simulation.simulator import simulate
m = load_model(sys.argv[3])
for name in sys.argv[1].split(","):
    sc = load_scenario(resolve_scenario(name))
    simulate(m, sc)
    out = []
    for _ in range(int(sys.argv[2])):
        t0 = time.process_time(); simulate(m, sc); out.append(time.process_time() - t0)
    print(name, min(out))
"""


def cpu_best(fn, repeat: int = 5) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return min(out)


def against_landed(model, ref: str, aircraft: str, rounds: int = 4, repeat: int = 5) -> None:
    """simulate() of the perch and the doublet here (with and without the path's terms) and in the landed
    version ``ref`` (the same aircraft file), CPU time, rounds alternating between the trees (same load),
    best over all."""
    import tempfile

    from landed import landed_tree, run_in

    names = ("perch", "doublet")
    scs = {n: load_scenario(resolve_scenario(n)) for n in names}
    for sc in scs.values():
        simulate(model, sc)
    new = {n: math.inf for n in names}
    old, direct = dict(new), dict(new)
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        tree = landed_tree(ref, tmp)
        cache = os.path.join(tmp, "cache")
        for _ in range(rounds):
            for line in run_in(tree, LANDED, [",".join(names), str(repeat), aircraft, cache]).split("\n"):
                if line.strip():
                    n, v = line.split()
                    old[n] = min(old[n], float(v))
            for n in names:
                new[n] = min(new[n], cpu_best(lambda sc=scs[n]: simulate(model, sc), repeat))
                direct[n] = min(direct[n], cpu_best(lambda sc=scs[n]: simulate(model, sc, path_terms=False), repeat))
    for n in names:
        T = scs[n].duration
        print(f"batch RK45 {n} {T:g} s, CPU time: {T / new[n]:.0f} simulated s per CPU s; landed version ({ref}) "
              f"{T / old[n]:.0f}; ratio {old[n] / new[n]:.2f}; this tree's direct right-hand side (path_terms=False) "
              f"{T / direct[n]:.0f}, ratio {direct[n] / new[n]:.2f}")


def main() -> None:
    import argparse

    from landed import BASELINE

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref of the landed version (default {BASELINE})")
    ap.add_argument("--landed-only", action="store_true", help="only the comparison with the landed version")
    ap.add_argument("--aircraft", default=None, help="aircraft file or shipped name (default: the default aircraft)")
    args = ap.parse_args()
    from perchlink.geometry.aircraft import resolve_aircraft

    aircraft = str(resolve_aircraft(args.aircraft))
    model = load_model(aircraft, progress=True)
    ac = model.aircraft
    print(f"aircraft: {'the default, ' if args.aircraft is None else ''}{os.path.basename(aircraft)} ({ac.name}, "
          f"sha256 {ac.sha256[:12]})")
    against_landed(model, args.baseline, aircraft)
    if args.landed_only:
        return
    for name in ("perch", "doublet"):
        sc = load_scenario(resolve_scenario(name))
        res = simulate(model, sc)  # warm caches
        w_new = best(lambda sc=sc: simulate(model, sc))
        w_old = best(lambda sc=sc: simulate(model, sc, integrator="scipy"))
        print(f"batch RK45 {name} {sc.duration:g} s: {sc.duration / w_new:.0f} simulated s per wall s "
              f"(dopri45, {res.nfev} RHS calls, {w_new / res.nfev * 1e6:.1f} us per call); "
              f"solve_ivp baseline {sc.duration / w_old:.0f} s/s; ratio {w_old / w_new:.2f}")
    sc = load_scenario(resolve_scenario("perch"))
    sched, tp0 = command_schedules(model, sc)
    w_trim = w_path = w_direct = math.inf
    for _ in range(3):  # rounds alternating between the two (a shared machine's load)
        w_trim = min(w_trim, cpu_best(lambda: command_schedules(model, sc)))
        w_path = min(w_path, cpu_best(lambda: simulate(model, sc, schedules=sched)))
        w_direct = min(w_direct, cpu_best(lambda: simulate(model, sc, schedules=sched, path_terms=False)))
    res = simulate(model, sc, schedules=sched)
    print(f"perch, where the CPU goes: the scenario's trims (command_schedules) {w_trim * 1e3:.1f} ms; the "
          f"integration alone {w_path * 1e3:.1f} ms with the path's terms ({w_path / res.nfev * 1e6:.1f} us per RHS "
          f"call), {w_direct * 1e3:.1f} ms with the direct right-hand side: ratio {w_direct / w_path:.2f}")
    pt = model.along(res._paths)
    ts = np.linspace(10.5, 29.5, 2000).tolist()  # morphing
    yl = res.y[len(res.t) // 3].tolist()
    at = res._paths.at_list
    c_path = c_direct = math.inf
    for _ in range(3):
        c_path = min(c_path, cpu_best(lambda: [pt.rhs(t, yl) for t in ts]) / len(ts))
        c_direct = min(c_direct, cpu_best(lambda: [model.rhs(t, yl, *at(t)) for t in ts]) / len(ts))
    print(f"one morphing RHS call (t = 10.5..29.5 s): along the path {c_path * 1e6:.1f} us, direct (at_list + rhs) "
          f"{c_direct * 1e6:.1f} us: ratio {c_direct / c_path:.2f}")
    n_steps = 2500
    cmds = [[(n, sched[n](k / 250.0)) for n in ACTUATORS] for k in range(n_steps)]

    def fly(cls, loads: bool):
        core = cls(model, tp0, rate_hz=250.0)

        def run():
            for c in cmds:
                for n, v in c:
                    core.set_command(n, v)
                core.step()
                if loads:
                    core.record()
        return run

    for loads in (False, True):
        what = "a /sim/state record (loads) after every step" if loads else "no loads asked"
        wf = best(fly(FlightCore, loads), 3)
        wl = best(fly(LegacyFlightCore, loads), 3)
        print(f"FlightCore RK4 250 Hz, perch commands, {what}: {n_steps / wf:.0f} steps/s ({wf / n_steps * 1e6:.1f} us "
              f"per step), {n_steps / 250 / wf:.0f} simulated s per wall s; previous FlightCore "
              f"(benchmarks/legacy_physics.py) {wl / n_steps * 1e6:.1f} us per step: ratio {wl / wf:.2f}")
    y = trim_state(tp0)
    act = np.array([tp0.config[n] for n in ACTUATORS])
    z = np.zeros(6)
    n = 3000
    yl, al, zl = y.tolist(), act.tolist(), z.tolist()
    rhs = best(lambda: [model.rhs(0.0, yl, al, zl) for _ in range(n)]) / n
    old_rhs = best(lambda: [legacy_rhs(model, 0.0, yl, al, zl, False) for _ in range(n)]) / n
    der = best(lambda: [model.derivatives(0.0, y, act, z) for _ in range(n)]) / n
    print(f"one RHS call: rhs() {rhs * 1e6:.1f} us (previous _rhs {old_rhs * 1e6:.1f} us: ratio {old_rhs / rhs:.2f}), "
          f"derivatives() (arrays + loads) {der * 1e6:.1f} us")
    db, c = model.table, tp0.config
    pt = (0.05, c["iota"], c["theta_b"], c["theta_t"] - c["theta_b"], c["delta_a"], c["delta_e"])
    old = best(lambda: [db.lookup(*pt) for _ in range(n)]) / n
    hit = best(lambda: [db.lookup_list(*pt) for _ in range(n)]) / n
    morph = [(0.05, c["iota"], c["theta_b"] - 1e-5 * k, pt[3], pt[4], pt[5]) for k in range(n)]
    miss = best(lambda: [db.lookup_list(*p) for p in morph]) / n
    print(f"table look-up: previous lookup() {old * 1e6:.1f} us; lookup_list {hit * 1e6:.1f} us (shape unchanged), "
          f"{miss * 1e6:.1f} us (morphing: new slow-axis weights every call)")


if __name__ == "__main__":
    main()

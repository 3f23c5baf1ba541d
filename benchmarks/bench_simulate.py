"""Batch simulation speed: simulated seconds per wall second for a 60 s perch (RK45 + table look-ups).

Baseline in the same process: the same right-hand side integrated with fixed-step RK4 at 250 Hz
(the SITL core), and the cost of one right-hand-side call next to one bare table look-up.
Run: python benchmarks/bench_simulate.py
"""

from __future__ import annotations

import time

import numpy as np

from perchlink.dynamics import load_model
from perchlink.dynamics.model import ACTUATORS
from perchlink.simulation.scenario import command_schedules, load_scenario, resolve_scenario
from perchlink.simulation.simulator import FlightCore, simulate, trim_state


def main() -> None:
    model = load_model(progress=True)
    sc = load_scenario(resolve_scenario("perch"))
    simulate(model, sc)  # warm caches
    t0 = time.perf_counter()
    res = simulate(model, sc)
    w = time.perf_counter() - t0
    print(f"batch RK45 perch 60 s: {w:.3f} s wall, {sc.duration / w:.0f} simulated s per wall s, "
          f"{res.nfev} RHS calls, {w / res.nfev * 1e6:.1f} us per call")
    sched, tp0 = command_schedules(model, sc)
    core = FlightCore(model, tp0, rate_hz=250.0)
    t0 = time.perf_counter()
    for _ in range(int(10 * 250)):
        for n in ACTUATORS:
            core.set_command(n, sched[n](core.t))
        core.step()
    wf = time.perf_counter() - t0
    print(f"fixed-step RK4 250 Hz: {10 / wf:.0f} simulated s per wall s; "
          f"batch/fixed ratio {(sc.duration / w) / (10 / wf):.2f}")
    y = trim_state(tp0)
    act = np.array([tp0.config[n] for n in ACTUATORS])
    z = np.zeros(6)
    n = 3000
    t0 = time.perf_counter()
    for _ in range(n):
        model.derivatives(0.0, y, act, z)
    rhs = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        model.lookup(0.05, tp0.config)
    lk = (time.perf_counter() - t0) / n
    print(f"one RHS call {rhs * 1e6:.1f} us, one table look-up {lk * 1e6:.1f} us (ratio {rhs / lk:.1f})")


if __name__ == "__main__":
    main()

"""Monte Carlo speed: 1,000 perch flights of 10 s at 250 Hz, batch engine against the single-flight simulator.

The flight: the perch maneuver (wing incidence -5 deg, boom -60 deg, tail -68 deg on the boom, alpha
0 -> 5 deg) compressed into t = 1..9 s of a 10 s run; dispersed mass, cg, I_y, parasite drag, wind
and initial speed. Goal (issue 15): the 1,000 flights in at most 5 s on a 2-core machine (measured
floor for a batched numpy RK4 there: ~4,800 aircraft-seconds per wall second).

Printed, in the same process: the set-up (draws and one trim per run), the batch integration, the
whole Monte Carlo, and the baseline: the single-flight simulator (``simulate``, RK45 dense output at
250 Hz, the landed path) on a sample of the same runs, scaled to 1,000; the ratio of the two. Best of
``--repeat`` runs (a shared machine). With ``--baseline REF`` first the same batch in the landed version REF
(``benchmarks/landed.py``; default: the last commit before the batch engine's right-hand side became
``FlightModel.rhs_many``), same aircraft file, rounds alternating between the two trees, wall time.
Run: python benchmarks/bench_montecarlo.py [--runs 1000] [--repeat 3] [--baseline [REF]]
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from perchlink.analysis.montecarlo import draw_runs, parse_dispersion  # noqa: E402
from perchlink.dynamics import load_model  # noqa: E402
from perchlink.simulation.batch import fly_batch, setup_runs, single_flight  # noqa: E402
from perchlink.simulation.scenario import load_scenario, resolve_scenario  # noqa: E402
from perchlink.simulation.simulator import simulate  # noqa: E402

VARY = ("mass_scale=normal(1,0.03)", "cg_dx_m=normal(0,0.004)", "iy_scale=normal(1,0.05)",
        "parasite_scale=uniform(0.8,1.2)", "wind_x_m_s=normal(0,1.5)", "du0_m_s=normal(0,0.5)")
#: The last commit before the batch engine's right-hand side became FlightModel.rhs_many (one coding with the
#: /sim/state loads).
BEFORE = "9ae6e5e"


def flight(aircraft: str | None, tail: bool, runs: int):
    """The benchmark's (model, scenario, params, seeds)."""
    model = load_model(aircraft, progress=True)
    sc = load_scenario(resolve_scenario("perch"))
    sc.duration = 10.0
    sc.maneuver = replace(sc.maneuver, t_start=1.0, t_end=9.0)
    m = copy.copy(model)
    m.env = sc.environment
    disp = [parse_dispersion(v) for v in VARY + (("tail_incidence_deg=normal(0,0.5)",) if tail else ())]
    params, seeds = draw_runs(disp, 0, range(runs))
    return m, sc, params, seeds


def timed(m, sc, params, seeds, repeat: int):
    """Best (set-up, integration, whole) wall times over ``repeat`` runs, the best CPU times of the integration
    and the whole, and the last result."""
    best_setup = best_fly = best_total = cpu_fly = cpu_total = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        nom, setups = setup_runs(m, sc, params, seeds)
        t1, c1 = time.perf_counter(), time.process_time()
        res = fly_batch(m, sc, setups, nom)
        t2, c2 = time.perf_counter(), time.process_time()
        best_setup, best_fly, best_total = min(best_setup, t1 - t0), min(best_fly, t2 - t1), min(best_total, t2 - t0)
        cpu_fly, cpu_total = min(cpu_fly, c2 - c1), min(cpu_total, c2 - c0)
    return best_setup, best_fly, best_total, cpu_fly, cpu_total, setups, res


#: Run in the landed tree: this file's flight() and timed() (their source), printing the best times.
LANDED = """
import sys, os
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import copy, time
from dataclasses import replace
from perchlink.analysis.montecarlo import draw_runs, parse_dispersion
from perchlink.dynamics import load_model
from perchlink.simulation.batch import fly_batch, setup_runs
from perchlink.simulation.scenario import load_scenario, resolve_scenario
VARY = {vary!r}
{src}
m, sc, params, seeds = flight(sys.argv[1], sys.argv[2] == "1", int(sys.argv[3]))
print(*timed(m, sc, params, seeds, int(sys.argv[4]))[:5])
"""


def against_landed(ref: str, aircraft: str, tail: bool, runs: int, repeat: int, rounds: int = 3) -> None:
    """The batch here and in the landed version ``ref`` (same aircraft file), rounds alternating."""
    import inspect
    import tempfile

    from landed import landed_tree, run_in

    code = LANDED.format(vary=VARY, src=inspect.getsource(flight) + "\n" + inspect.getsource(timed))
    m, sc, params, seeds = flight(aircraft, tail, runs)
    new = [float("inf")] * 5
    old = list(new)
    with tempfile.TemporaryDirectory(prefix="bench_mc_") as tmp:
        tree = landed_tree(ref, tmp)
        for _ in range(rounds):
            args = [aircraft, "1" if tail else "0", str(runs), str(repeat)]
            got = [float(x) for x in run_in(tree, code, args).split()]
            old = [min(a, b) for a, b in zip(old, got)]
            new = [min(a, b) for a, b in zip(new, timed(m, sc, params, seeds, repeat)[:5])]
    for what, k in (("batch integration", 1), ("whole Monte Carlo", 2)):
        print(f"{what}: wall {new[k]:.2f} s here, {old[k]:.2f} s in the landed version ({ref}), ratio "
              f"{old[k] / new[k]:.2f}; CPU {new[k + 2]:.2f} s here, {old[k + 2]:.2f} s landed, ratio "
              f"{old[k + 2] / new[k + 2]:.2f} (same run, {rounds} alternating rounds)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-runs", type=int, default=8)
    ap.add_argument("--tail", action="store_true",
                    help="also disperse the tail incidence (the per-run tail axis of the table look-up)")
    ap.add_argument("--baseline", nargs="?", const=BEFORE, default=None,
                    help=f"first compare with the landed version REF in the same run (default {BEFORE})")
    ap.add_argument("--aircraft", default=None, help="aircraft file or shipped name (default: the default aircraft)")
    a = ap.parse_args()
    from perchlink.geometry.aircraft import load_aircraft, resolve_aircraft

    aircraft = str(resolve_aircraft(a.aircraft))
    ac = load_aircraft(aircraft)
    print(f"aircraft: {'the default, ' if a.aircraft is None else ''}{os.path.basename(aircraft)} ({ac.name}, "
          f"sha256 {ac.sha256[:12]})")
    if a.baseline:
        against_landed(a.baseline, aircraft, a.tail, a.runs, a.repeat)
    m, sc, params, seeds = flight(aircraft, a.tail, a.runs)
    best_setup, best_fly, best_total, _, _, setups, res = timed(m, sc, params, seeds, a.repeat)
    failed = sum(1 for f in res.flags if f)
    k = max(1, min(a.baseline_runs, a.runs))
    t0 = time.perf_counter()
    for rs in setups[:k]:
        mi, sci, sched, y0 = single_flight(m, rs)
        simulate(mi, sci, schedules=sched, y0=y0)
    per_flight = (time.perf_counter() - t0) / k
    single = per_flight * a.runs
    ac_s = a.runs * sc.duration
    print(f"{a.runs} perch flights of {sc.duration:g} s at 250 Hz ({res.steps} RK4 steps, {res.evaluations} "
          f"batched right-hand sides; {failed} flagged){'; tail incidence dispersed' if a.tail else ''}")
    print(f"  batch integration {best_fly:.2f} s = {ac_s / best_fly:.0f} aircraft-s per wall s "
          f"(goal 5 s; measured numpy floor ~4800 aircraft-s/s)")
    print(f"  set-up (draws, one trim per run) {best_setup:.2f} s; whole Monte Carlo {best_total:.2f} s = "
          f"{ac_s / best_total:.0f} aircraft-s per wall s")
    print(f"  single-flight simulator (simulate, RK45): {per_flight * 1e3:.1f} ms per flight, {single:.1f} s for "
          f"{a.runs}; ratio batch/single: integration {single / best_fly:.1f}x, whole {single / best_total:.1f}x")


if __name__ == "__main__":
    main()

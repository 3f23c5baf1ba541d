"""Aerodynamics speed: database build rate, one Weissinger solve against its floor, batched columns,
and the table look-up.

* full ARES-C database build (combinations per second), local process pool and in-process;
* one solve = one LU factorization + one right-hand side, next to plain ``numpy.linalg.solve`` of the
  same system (the floor), and the ratio;
* batched cost per right-hand side when a geometry's cases go in as the columns of one matrix
  (the linear solve alone, and the full DeYoung-Harper iteration);
* scalar ``AeroDatabase.lookup`` and vectorized ``lookup_many``.

Run: python benchmarks/bench_aero.py   (the machine's load shows in the calibration line)
"""

from __future__ import annotations

import os
import time

import numpy as np
import scipy.linalg

from perchlink.aero.database import _InProcess, build_database
from perchlink.aero.lattice import build_lattice
from perchlink.aero.weissinger import assemble, solve, strip_inputs
from perchlink.geometry.aircraft import default_aircraft_path, load_aircraft


def best(fn, n: int, repeat: int = 5) -> float:
    """Best-of-``repeat`` mean seconds per call over ``n`` calls."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t0) / n)
    return min(out)


def main() -> None:
    ac = load_aircraft(default_aircraft_path())
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}; "
          f"calibration np.zeros(10): {best(lambda: np.zeros(10), 20000) * 1e6:.2f} us")

    build_database(ac, progress=False, axes={"theta_b": (0.0, 0.0, 15.0)})  # warm imports and polar caches
    t0 = time.perf_counter()
    db = build_database(ac, progress=False)
    w = time.perf_counter() - t0
    print(f"database build (local pool): {db.combinations} combinations in {w:.2f} s = "
          f"{db.combinations / w:,.0f} per s; {100 * db.meta['converged_fraction']:.2f} % converged, "
          f"mean {db.meta['mean_iterations']:.1f} iterations")
    t0 = time.perf_counter()
    build_database(ac, progress=False, executor=_InProcess())
    w1 = time.perf_counter() - t0
    print(f"database build (in-process):  {w1:.2f} s = {db.combinations / w1:,.0f} per s")

    lat = build_lattice(ac, {}, panels=40)
    t0 = time.perf_counter()
    system = assemble(lat)
    t_asm = time.perf_counter() - t0
    a = system.aic
    n = a.shape[0]
    rhs = -np.deg2rad(4.0) * lat.normal[system.rows, 2]
    t_floor = best(lambda: np.linalg.solve(a, rhs), 2000)
    t_one = best(lambda: scipy.linalg.lu_solve(scipy.linalg.lu_factor(a), rhs), 2000)
    print(f"one solve, n = {n} (folded half of {lat.n} strips): lu_factor + lu_solve {t_one * 1e6:.1f} us; "
          f"numpy.linalg.solve {t_floor * 1e6:.1f} us (floor); ratio {t_one / t_floor:.2f}")
    print(f"assembling the influence matrices (numpy): {t_asm * 1e3:.1f} ms")

    m = 9500
    cols = np.repeat(rhs[:, None], m, axis=1) * np.linspace(0.5, 1.5, m)[None, :]
    lu = scipy.linalg.lu_factor(a)
    t_lu = best(lambda: scipy.linalg.lu_solve(lu, cols), 3, repeat=3)
    t_mm = best(lambda: system.cl_gain @ cols, 3, repeat=3)
    print(f"batched linear solve, {m} columns: lu_solve {t_lu / m * 1e6:.2f} us per column; "
          f"precomputed gain matrix product {t_mm / m * 1e6:.2f} us per column")
    rng = np.random.default_rng(0)
    alpha = rng.uniform(-0.1, 0.28, m)
    inc = np.zeros((len(ac.surfaces), m))
    defl = {"delta_a": rng.uniform(-0.35, 0.35, m), "delta_e": rng.uniform(-0.35, 0.35, m)}
    geo, flap = strip_inputs(system, alpha, inc, defl)
    t0 = time.perf_counter()
    sol = solve(system, geo, flap)
    t_dh = time.perf_counter() - t0
    print(f"batched DeYoung-Harper iteration, {m} random cases: {t_dh / m * 1e6:.1f} us per case "
          f"(mean {sol.iterations.mean():.1f} iterations, {100 * sol.converged.mean():.2f} % converged)")

    p = [0.05, -0.03, -0.1, 0.02, 0.01, -0.02]
    t_lk = best(lambda: db.lookup(*p), 20000)
    pts = rng.uniform([v[0] for v in db.axes.values()], [v[-1] for v in db.axes.values()], (10000, 6))
    t_many = best(lambda: db.lookup_many(pts), 3, repeat=3)
    print(f"table look-up: scalar {t_lk * 1e6:.2f} us per call; lookup_many {t_many / len(pts) * 1e6:.2f} us "
          "per point")


if __name__ == "__main__":
    main()

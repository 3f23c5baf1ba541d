"""perchlink compare speed: seconds to compare a 10-minute noisy log, and the per-sample cost of the
state estimator (filterpy ExtendedKalmanFilter) against a plain numpy loop of the same predict/update.

The log is the doublet scenario flown for 600 s (output 50 Hz) with the SITL's sensor telemetry
(``simulate_to_log(..., noise=True)``): one doublet, two steps and a long free phugoid. Best of a few
runs (shared machine). Run: python benchmarks/bench_compare.py [--profile]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from perchlink.analysis.compare import compare_log
from perchlink.analysis.estimator import estimate, load_telemetry
from perchlink.dynamics import load_model
from perchlink.recording.reader import read_log
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.workflows import simulate_to_log

DURATION = 600.0


def best(fn, repeat: int = 3):
    out, r = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = fn()
        out.append(time.perf_counter() - t0)
    return min(out), r


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", action="store_true", help="print a cProfile of one compare")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    model = load_model(progress=True)
    sc = load_scenario(resolve_scenario("doublet"))
    sc.duration = DURATION
    sc.output_rate = 50.0
    with tempfile.TemporaryDirectory(prefix="perchlink-bench-") as d:
        path = Path(d) / "doublet_10min.mcap"
        t0 = time.perf_counter()
        s = simulate_to_log(model, sc, path, noise=True, seed=3)
        print(f"log: {DURATION:.0f} s doublet, {s['messages']} messages, written in {time.perf_counter() - t0:.1f} s")
        w, c = best(lambda: compare_log(path, model), args.repeat)
        print(f"compare: {w:.2f} s for a {DURATION / 60:.0f}-minute log (verdict {c.verdict}; "
              f"{len(c.trims)} trim segments, modes " + ", ".join(f"{m['name']} [{m['verdict']}]" for m in c.modes)
              + ")")
        t0 = time.perf_counter()
        log = read_log(path)
        tel = load_telemetry(log, model.aircraft)
        t_read = time.perf_counter() - t0
        n = len(tel.imu["t"])
        w_f, _ = best(lambda: estimate(tel), args.repeat)
        w_n, _ = best(lambda: estimate(tel, filterpy=False), args.repeat)
        print(f"  read + telemetry {t_read:.2f} s; estimator over {n} IMU samples: filterpy {w_f:.2f} s "
              f"({w_f / n * 1e6:.1f} us/sample), numpy loop {w_n:.2f} s ({w_n / n * 1e6:.1f} us/sample), "
              f"ratio filterpy/numpy {w_f / w_n:.2f}")
        if args.profile:
            import cProfile
            import pstats

            pr = cProfile.Profile()
            pr.enable()
            compare_log(path, model)
            pr.disable()
            pstats.Stats(pr).sort_stats("cumtime").print_stats(30)


if __name__ == "__main__":
    main()

"""What the Foxglove topics cost a batch run: wall time and log size against ``--no-foxglove``.

    python benchmarks/bench_foxglove.py [--repeats N] [--scenario NAME ...] [--rate HZ]

For each scenario, ``perchlink.workflows.simulate_to_log`` (simulation + recording, what
``perchlink simulate`` runs) is timed with the Foxglove topics on and off, interleaved (alternating
which goes first), in this one process; the best of ``--repeats`` runs of each is compared (the
machine may be shared: the best run is the least disturbed one), and so are the file sizes. The
process CPU time (all threads) is compared too: on a shared machine it is less disturbed by other jobs
than the wall time. The goal: the wall-time and size ratios <= 1.10.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from perchlink.dynamics import load_model  # noqa: E402
from perchlink.recording.foxglove import DEFAULT_RATE_HZ, FoxgloveLayer  # noqa: E402
from perchlink.simulation.scenario import load_scenario, resolve_scenario  # noqa: E402
from perchlink.workflows import simulate_to_log  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="Foxglove rate (Hz)")
    args = ap.parse_args()
    scenarios = args.scenario or ["perch", "doublet", "cruise"]
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        print(f"Foxglove topics at {args.rate:g} Hz; best of {args.repeats} runs each, interleaved; "
              f"load average {os.getloadavg()[0]:.1f}")
        print(f"{'scenario':10} {'off s':>8} {'on s':>8} {'wall':>6} {'cpu':>6} {'off MB':>8} {'on MB':>8} "
              f"{'size':>6}")
        for name in scenarios:
            sc = load_scenario(resolve_scenario(name))
            model = load_model(None, env=sc.environment)
            off, on = Path(tmp) / "off.mcap", Path(tmp) / "on.mcap"
            simulate_to_log(model, sc, off, foxglove=False)  # warm caches
            w_off, w_on, c_off, c_on = [], [], [], []
            for k in range(args.repeats):
                # alternate the order, and collect the previous run's garbage outside the timing
                for fox in ((False, True) if k % 2 == 0 else (True, False)):
                    gc.collect()
                    t0, c0 = time.perf_counter(), time.process_time()
                    simulate_to_log(model, sc, on if fox else off,
                                    foxglove=FoxgloveLayer(model.aircraft, args.rate) if fox else False)
                    (w_on if fox else w_off).append(time.perf_counter() - t0)
                    (c_on if fox else c_off).append(time.process_time() - c0)
            a, b = min(w_off), min(w_on)
            ca, cb = min(c_off), min(c_on)
            sa, sb = off.stat().st_size, on.stat().st_size
            worst = max(worst, b / a, sb / sa)
            print(f"{name:10} {a:8.3f} {b:8.3f} {b / a:6.3f} {cb / ca:6.3f} {sa / 1e6:8.3f} {sb / 1e6:8.3f} "
                  f"{sb / sa:6.3f}")
    print(f"worst ratio {worst:.3f} (goal <= 1.10)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

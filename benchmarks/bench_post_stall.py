"""Cost of the full envelope on the right-hand side: ``FlightModel.rhs`` now against the same class at a
base revision (default: the commit before the post-stall blend), both in this process, interleaved,
best of many rounds of CPU time (shared machine); plus the cost of a right-hand side past stall.

Inside the table the only new work is one comparison of alpha with the table's edges.
Run: python benchmarks/bench_post_stall.py [--base REV]   (needs git and the project's history)
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASE = "73abb71~1"  # the last commit before perchlink.aero.post_stall


def base_module(rev: str):
    src = subprocess.run(["git", "show", f"{rev}:perchlink/dynamics/model.py"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "model_base.py"
    path.write_text(src)
    name = "perchlink.dynamics._model_base"  # a sibling of perchlink.dynamics.model: its relative imports work
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def per_call(f, y, acts, rates, n: int = 4000) -> float:
    """CPU seconds per call (process time: a loaded machine's preemption does not count)."""
    t0 = time.process_time()
    for _ in range(n):
        f(0.0, y, acts, rates)
    return (time.process_time() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=BASE, help=f"git revision of the baseline model.py (default {BASE})")
    ap.add_argument("--rounds", type=int, default=30)
    args = ap.parse_args()
    import perchlink.dynamics.model as now
    from perchlink.dynamics import load_model
    from perchlink.dynamics.trim import trim

    base = base_module(args.base)
    m = load_model(progress=True)
    new, old = now.FlightModel(m.aircraft, m.db, m.env), base.FlightModel(m.aircraft, m.db, m.env)
    tp = trim(new, math.radians(5.0), {})
    acts = [tp.config[k] for k in now.ACTUATORS]
    rates = [0.0] * 6
    for a_deg in (5.0, 12.0):
        a = math.radians(a_deg)
        y = [tp.V * math.cos(a), tp.V * math.sin(a), 0.01, a, 0.0, -100.0]
        assert new.rhs(0.0, y, acts, rates) == old.rhs(0.0, y, acts, rates), "inside the table: same floats"
        tn, to = [], []
        for _ in range(args.rounds):
            to.append(per_call(old.rhs, y, acts, rates))
            tn.append(per_call(new.rhs, y, acts, rates))
        print(f"rhs inside the table (alpha {a_deg:g} deg): base {min(to) * 1e6:.2f} us, now {min(tn) * 1e6:.2f} us "
              f"per call: now/base {min(tn) / min(to):.3f}")
    a = math.radians(40.0)
    y = [tp.V * math.cos(a), tp.V * math.sin(a), 0.01, a, 0.0, -100.0]
    t_post = min(per_call(new.rhs, y, acts, rates) for _ in range(args.rounds))
    print(f"rhs past stall (alpha 40 deg, the post-stall blend): {t_post * 1e6:.2f} us per call")


if __name__ == "__main__":
    main()

"""Whole-command start-up: ``perchlink simulate perch --out X.mcap`` as a user runs it, end to end.

    python benchmarks/bench_cli.py [--runs 7] [--baseline REF] [--command "simulate perch"]

Repeated subprocess runs (hyperfine-like: a warm-up, then the best of N), wall and CPU time (user +
sys of the child, from ``os.wait4``: on a shared machine the CPU time is the stable number), for

* ``python -c pass`` (the interpreter's own floor),
* ``python -c "import perchlink.cli"``,
* the command in this tree,
* the same command in the landed version ``--baseline`` (default: the commit before the start-up
  work), unpacked from git into a temporary folder and run from there in the same benchmark run,
  with the same aero-database cache.

Ratios are baseline / this tree. Also the modules the command imports that the baseline also
imported or not (scipy.optimize, scipy.integrate, scipy.linalg: the start-up's largest parts).
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: The landed version before lazy imports (the baseline the targets were measured on).
BASELINE = "dabc5fd"
HEAVY = ("scipy.optimize", "scipy.integrate", "scipy.linalg", "scipy.signal", "matplotlib", "pandas", "pyarrow")


def run_once(argv: list[str], env: dict, cwd: str) -> tuple[float, float]:
    """(wall s, CPU s of the child) of one run; fails loudly if the command fails."""
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{shlex.join(argv)} failed ({p.returncode}):\n{err}")
    return wall, ru.ru_utime + ru.ru_stime


def best(argv: list[str], env: dict, cwd: str, runs: int) -> tuple[float, float]:
    run_once(argv, env, cwd)  # warm-up: file cache, the aero-database cache, .pyc files
    rows = [run_once(argv, env, cwd) for _ in range(runs)]
    return min(r[0] for r in rows), min(r[1] for r in rows)


def heavy_imports(python_path: str, cmd: list[str], env: dict, cwd: str) -> list[str]:
    """Which of HEAVY the command imports (run in-process with sys.argv set, modules listed at exit)."""
    code = ("import atexit, sys\n"
            f"atexit.register(lambda: print('MODULES', *[m for m in {HEAVY!r} if m in sys.modules], "
            "file=sys.stderr))\n"
            f"sys.argv = ['perchlink'] + {cmd!r}\n"
            "from perchlink.cli import main\n"
            "main()\n")
    e = dict(env, PYTHONPATH=python_path)
    p = subprocess.run([sys.executable, "-c", code], env=e, cwd=cwd, capture_output=True, text=True)
    line = [ln for ln in p.stderr.splitlines() if ln.startswith("MODULES")]
    return line[-1].split()[1:] if line else ["?"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=7, help="timed runs per command (best of N; default 7)")
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref of the landed version (default {BASELINE})")
    ap.add_argument("--command", default="simulate perch", help="perchlink arguments (default: 'simulate perch')")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_cli_") as tmp:
        base = os.path.join(tmp, "baseline")
        os.makedirs(base)
        arch = subprocess.run(["git", "-C", ROOT, "archive", args.baseline, "perchlink", "sim"], check=True,
                              capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", base], input=arch, check=True)
        out = os.path.join(tmp, "x.mcap")
        cmd = shlex.split(args.command) + ["--out", out]
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        py = sys.executable
        rows = []
        for label, argv_, pp in (
                ("python -c pass", [py, "-c", "pass"], None),
                ("import perchlink.cli (this tree)", [py, "-c", "import perchlink.cli"], ROOT),
                (f"perchlink {args.command} --out X.mcap (baseline {args.baseline})", [py, "-m", "perchlink"] + cmd,
                 base),
                (f"perchlink {args.command} --out X.mcap (this tree)", [py, "-m", "perchlink"] + cmd, ROOT)):
            e = dict(env, PYTHONPATH=pp) if pp else env
            if pp:  # the tree the command runs from (PYTHONPATH wins over the editable install's finder)
                where = subprocess.run([py, "-c", "import perchlink; print(perchlink.__file__)"], env=e, cwd=tmp,
                                       capture_output=True, text=True).stdout.strip()
                if not where.startswith(pp):
                    raise SystemExit(f"{label}: perchlink imported from {where}, not {pp}")
            rows.append((label, *best(argv_, e, tmp, args.runs)))
        for label, wall, cpu in rows:
            print(f"{label:62s} wall {wall:6.3f} s  CPU {cpu:6.3f} s")
        (_, _, pc), (_, bw, bc), (_, nw, nc) = rows[0], rows[2], rows[3]
        print(f"ratio baseline / this tree: wall {bw / nw:.2f}, CPU {bc / nc:.2f}; above `python -c pass`: "
              f"CPU {bc - pc:.3f} s -> {nc - pc:.3f} s")
        print(f"heavy modules imported: baseline {heavy_imports(base, cmd, env, tmp) or 'none'}; "
              f"this tree {heavy_imports(ROOT, cmd, env, tmp) or 'none'}")
        print(f"(best of {args.runs} after a warm-up; load average {', '.join(f'{x:.1f}' for x in os.getloadavg())})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

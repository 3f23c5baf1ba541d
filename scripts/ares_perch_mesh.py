"""The ARES-C perch on two meshes (issue #13's mesh check): frozen and morphing, 25 and 41 intervals.

The shipped problem (``sim/optimize/ares_perch.toml``) solved as ``perchlink optimize perch ares_perch``
does it on the first mesh (the frozen configuration: a first smoothed stage on the coarse mesh, the rest of
the continuation on this one, the exact table last: by the projection, or with ``--polish`` by the polish the
pipeline uses for a perch; the morphing problem warm-started from the frozen optimum), then on each further
mesh warm-started from the previous mesh's optimum interpolated onto it
(frozen from frozen, then morphing from that mesh's frozen optimum). Each optimum is written as a scenario,
re-flown open loop (RK45, rtol 1e-9, free flight to T: the claw's miss and speed) and flown by ``simulate``
(ground and perch contact: the capture). Prints one table and the changes between the meshes; ``--json``
writes every record; ``--out DIR`` keeps the scenarios (``ares_perch_<N>.toml``, ``ares_perch_frozen_<N>.toml``)
and the knots beside them (``.json``, :func:`perchlink.optimize.ares.write_knots`).

    python scripts/ares_perch_mesh.py --meshes 25 41 --out perch_mesh --json perch_mesh/mesh.json

One IPOPT solve at a time; on a loaded 2-core machine the two meshes take ~15-25 min (docs/optimize.md).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

#: The record's numbers compared between meshes: (key, label); each change printed absolute and relative.
COMPARED = (("cost", "cost (claw speed + regularization)"), ("arrival_speed_m_s", "claw speed at the perch"),
            ("rate_regularization", "rate regularization"), ("T_s", "T"), ("alpha_peak_deg", "alpha peak"),
            ("altitude_change_m", "altitude change"), ("altitude_min_m", "lowest point"),
            ("stall_distance_m", "distance past stall"), ("distance_m", "distance"))


def _record(model, r, problem, path: Path) -> dict:
    from perchlink.optimize.ares import resimulate, write_knots, write_schedule_toml

    write_schedule_toml(path, r, problem)
    write_knots(path.with_suffix(".json"), r)
    d = r.record()
    d["rate_regularization"] = d["solver"]["rate_regularization"]
    d["altitude_min_m"] = d["altitude_range_m"][0]
    d["cpu_s_total"] = float(sum(s.get("cpu_s", 0.0) for s in d["solver"].get("stages", [])))
    d["resimulated"] = resimulate(model, path, r)
    d["schedule_file"] = str(path)
    return d


def solve_mesh(model, problem, N: int, *, warm_frozen=None, polish: bool = False):
    """(frozen, morphing) AresResults on N intervals: from scratch as optimize_ares (warm_frozen None), or
    warm-started from an optimum on another mesh (the last continuation stage only)."""
    from perchlink.optimize import ares
    from perchlink.optimize.ares import SMOOTHING, solve_continued

    smoothing = problem.smoothing or SMOOTHING
    if warm_frozen is None:
        c = problem.coarse_intervals
        warm = ares.solve_ares_perch(model, problem, fixed_config=True, intervals=c, smooth_eps=smoothing[0],
                                     max_iter=1000, tol=1e-8)
        frozen, _ = solve_continued(model, problem, fixed_config=True, intervals=N, warm=warm,
                                    smoothing=smoothing[1:], polish=polish)
        frozen.stats["stages"].insert(0, {"table": warm.stats["table"], "intervals": c, "status": warm.status,
                                          "iterations": warm.stats["iterations"], "cost": warm.cost,
                                          "wall_s": warm.stats["wall_s"], "cpu_s": warm.stats["cpu_s"]})
        frozen.stats["iterations_total"] += warm.stats["iterations"]
        frozen.stats["wall_s_total"] += warm.stats["wall_s"]
    else:
        frozen, _ = solve_continued(model, problem, fixed_config=True, intervals=N, warm=warm_frozen,
                                    smoothing=smoothing[-1:], polish=polish)
    morph, _ = solve_continued(model, problem, fixed_config=False, intervals=N, warm=frozen,
                               smoothing=smoothing[-1:], polish=polish)
    return frozen, morph


def _fmt(v, key):
    if v is None:
        return "-"
    if key in ("cost", "arrival_speed_m_s"):
        return f"{v:.5f}"
    if key == "rate_regularization":
        return f"{v:.2e}"
    return f"{v:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=None, help="the problem file (default: sim/optimize/ares_perch.toml)")
    ap.add_argument("--meshes", type=int, nargs="+", default=[25, 41])
    ap.add_argument("--out", default=None, help="folder for the scenarios (default: a temporary folder)")
    ap.add_argument("--json", default=None, help="write every record here")
    ap.add_argument("--polish", action="store_true", help="try the polish on the exact table (else the projection)")
    ap.add_argument("--warm", default=None, help="start the first mesh from this frozen schedule (a scenario, e.g. "
                    "sim/scenarios/ares_perch_frozen.toml) re-flown on its knots, the last continuation stage only "
                    "(default: from scratch, as optimize_ares)")
    ap.add_argument("--print-level", type=int, default=0, help="IPOPT's print level (5: every iteration)")
    a = ap.parse_args(argv)

    import tempfile

    from perchlink import SIM_DIR
    from perchlink.dynamics import load_model
    from perchlink.optimize import ares
    from perchlink.optimize.ares import load_ares_problem, warm_from_scenario

    if a.print_level:  # every solve of the pipeline prints its iterations
        solve = ares.solve_ares_perch

        def loud(*args, **kw):
            kw["print_level"] = a.print_level
            return solve(*args, **kw)

        ares.solve_ares_perch = loud

    problem = load_ares_problem(a.problem or SIM_DIR / "optimize" / "ares_perch.toml")
    model = load_model(problem.aircraft) if problem.aircraft else load_model()
    tmp = None
    if a.out is None:
        tmp = tempfile.TemporaryDirectory()
        out = Path(tmp.name)
    else:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
    recs = {}
    warm = None if a.warm is None else warm_from_scenario(model, a.warm, a.meshes[0])
    for N in a.meshes:
        t0, c0 = time.perf_counter(), time.process_time()
        frozen, morph = solve_mesh(model, problem, N, warm_frozen=warm, polish=a.polish)
        print(f"{N} intervals solved: {time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} s CPU",
              flush=True)
        recs[N] = {"frozen": _record(model, frozen, problem, out / f"ares_perch_frozen_{N}.toml"),
                   "morphing": _record(model, morph, problem, out / f"ares_perch_{N}.toml")}
        warm = frozen
    # the table
    cols = [(N, k) for N in a.meshes for k in ("frozen", "morphing")]
    print("| | " + " | ".join(f"{k}, {N}" for N, k in cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for key, label in COMPARED:
        print(f"| {label} | " + " | ".join(_fmt(recs[N][k].get(key), key) for N, k in cols) + " |")
    rows = {"max defect (exact table)": lambda d: f"{d['defect_max']:.1e}",
            "IPOPT iterations (all stages)": lambda d: str(d["iterations_total"]),
            "IPOPT wall / CPU (s)": lambda d: f"{d['wall_s_total']:.0f} / {d['cpu_s_total']:.0f}",
            "IPOPT status (last smoothed stage)": lambda d: d["status"],
            "open loop at T: claw miss, speed": lambda d: (f"{d['resimulated']['claw_miss_m'] * 100:.1f} cm, "
                                                           f"{d['resimulated']['claw_speed_m_s']:.3f} m/s"),
            "simulate": lambda d: ("capture " + ", ".join(
                f"t {e['t']:.3f} s at {e.get('speed_m_s', math.nan):.2f} m/s" for e in
                d["resimulated"]["scenario_flight"]["events"] if e["kind"] == "perch")
                if d["resimulated"]["scenario_flight"]["captured"] else "NO capture")}
    for label, f in rows.items():
        print(f"| {label} | " + " | ".join(f(recs[N][k]) for N, k in cols) + " |")
    if len(a.meshes) > 1:
        n0, n1 = a.meshes[0], a.meshes[-1]
        print(f"\nchange {n0} -> {n1} intervals:")
        for k in ("frozen", "morphing"):
            parts = []
            for key, label in COMPARED:
                v0, v1 = recs[n0][k].get(key), recs[n1][k].get(key)
                if v0 is None or v1 is None:
                    continue
                rel = f" ({(v1 - v0) / abs(v0) * 100:+.2f} %)" if abs(v0) > 1e-12 else ""
                parts.append(f"{label} {v1 - v0:+.4g}{rel}")
            print(f"  {k}: " + "; ".join(parts))
        for N in a.meshes:
            # as optimize_ares compares them: on the problem IPOPT solved (the smoothed table's costs, where the
            # frozen optimum is feasible for the morphing problem), the exact-table costs beside (a projection or
            # a polish each moves the final state by more than the optima differ on this flat cost)
            sm = {k: recs[N][k]["solver"].get("smoothed_cost", recs[N][k]["cost"]) for k in ("frozen", "morphing")}
            f, m = sm["frozen"], sm["morphing"]
            print(f"  {N} intervals: morphing {m:.6f} vs frozen {f:.6f} on the smoothed table: "
                  f"{'no worse' if m <= f + 1e-9 else 'WORSE'} ({m - f:+.2e}); on the exact table "
                  f"{recs[N]['morphing']['cost']:.6f} vs {recs[N]['frozen']['cost']:.6f}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({str(k): v for k, v in recs.items()}, indent=1, default=str))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""perchlink montecarlo: N flights of a scenario with dispersed parameters, flown together, summarized."""

from __future__ import annotations

import argparse
import sys

from ._common import _plain, add_aircraft_arg, add_json_arg, number, print_json


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"'{text}' must be >= 1")
    return v


def register(sub) -> None:
    from ..simulation.batch import PARAMETERS

    names = "; ".join(f"{k}: {v[1]}" for k, v in PARAMETERS.items())
    p = sub.add_parser(
        "montecarlo", help="fly a scenario N times with dispersed parameters (batch engine, optional Dask)",
        description="Monte Carlo over a scenario: N flights with parameters drawn per run (reproducible per run "
                    "from --seed), stepped together by the vectorized batch engine (fixed-step RK4, free flight "
                    "inside the aero table: runs that leave it, reach the ground or diverge are flagged as "
                    "failures, not extrapolated). Writes a per-run table (Parquet), a summary (JSON), "
                    "histograms and a dispersion plot (PNG), and a rerun recording overlaying the first --traces "
                    "trajectories to --out.",
        epilog=f"Run parameters (--vary NAME=DIST): {names}. DIST: normal(MEAN,SD), uniform(LO,HI), "
               "triangular(LO,MODE,HI), truncnormal(MEAN,SD,LO,HI) or a number.")
    p.add_argument("scenario", help="scenario name (cruise, perch, pitch_up, doublet) or TOML file")
    add_aircraft_arg(p)
    p.add_argument("--runs", "-n", type=_count, required=True, metavar="N", help="number of flights")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=DIST",
                   help="a dispersed parameter (repeat for several), e.g. mass_scale=normal(1,0.03)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws and turbulence (default 0)")
    p.add_argument("--out", "-o", default=None, metavar="DIR",
                   help="output directory (default: montecarlo_SCENARIO)")
    p.add_argument("--duration", type=number(positive=True, what="a number of seconds"), default=None, metavar="S",
                   help="override the scenario's duration")
    p.add_argument("--rate", type=number(positive=True, what="a rate in Hz"), default=250.0, metavar="HZ",
                   help="RK4 step rate (default 250)")
    p.add_argument("--chunk", type=_count, default=None, metavar="RUNS",
                   help="runs per chunk (default 1000: wide arrays run faster; smaller chunks spread over more "
                        "Dask workers)")
    p.add_argument("--max-alpha", type=number(what="an angle in degrees"), default=None, metavar="DEG",
                   help="count a run whose peak angle of attack exceeds this as a failure")
    p.add_argument("--min-altitude", type=number(what="an altitude in m"), default=None, metavar="M",
                   help="count a run that goes below this altitude as a failure")
    p.add_argument("--traces", type=int, default=20, metavar="K", help="trajectories kept for the plot (default 20)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the chunks on this Dask distributed scheduler (the perchlink[dask] extra)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-rerun", action="store_true", help="skip the rerun recording of the traced trajectories")
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from ..analysis import montecarlo as mc
    from ..dynamics import load_model
    from ..errors import InputError
    from ..simulation.scenario import load_scenario, resolve_scenario

    disp = [mc.parse_dispersion(t) for t in args.vary]
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise InputError(f"--scheduler '{args.scheduler}': give an address such as tcp://127.0.0.1:8786")
    sc = load_scenario(resolve_scenario(args.scenario))
    if args.duration is not None:
        sc.duration = args.duration
    model = load_model(args.aircraft, env=sc.environment, progress=not args.json)
    out = Path(args.out or f"montecarlo_{sc.name}")
    out.mkdir(parents=True, exist_ok=True)
    bar = None
    if not args.json and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=args.runs, unit="run", file=sys.stderr, desc=f"montecarlo {sc.name}", disable=False)
    try:
        res = mc.run_montecarlo(model, sc, disp, args.runs, seed=args.seed, rate_hz=args.rate,
                             chunk=args.chunk or mc.CHUNK, scheduler=args.scheduler, n_traces=max(0, args.traces),
                             max_alpha_deg=args.max_alpha, min_altitude_m=args.min_altitude,
                             progress=bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    s = mc.summary(res)
    table, note = mc.write_table(res, out / "outcomes")
    files = [table]
    notes = [note] if note else []
    if not args.no_plots:
        files += mc.plot(res, out)
    if res.traces and not args.no_rerun:
        try:
            files.append(mc.write_rerun(res, out / "trajectories.rrd"))
        except ImportError:
            notes.append("rerun-sdk is not installed: no trajectories.rrd")
    s.update({"scenario": sc.name, "duration_s": sc.duration, "rate_hz": args.rate, "files": files,
              "notes": notes + res.notes[:50] + ([f"... {len(res.notes) - 50} more"] if len(res.notes) > 50 else []),
              "model": "batch RK4, free flight inside the aero table (perchlink.simulation.batch)"})
    import json

    (out / "summary.json").write_text(json.dumps(_plain(s), indent=2))
    files.append(str(out / "summary.json"))
    if args.json:
        print_json(s)
        return 0
    print(f"{sc.name}: {res.runs} runs of {sc.duration:g} s in {res.wall_s:.2f} s ({res.where}); "
          f"{s['succeeded']} succeeded, {s['failed']} failed")
    for r, v in s["failures"].items():
        print(f"  {v['count']:6d} {r}: {v['meaning']}")
    print(f"  {'outcome':20s} {'p5':>9s} {'p50':>9s} {'p95':>9s} {'min':>9s} {'max':>9s}")
    for k, v in s["outcomes"].items():
        if v is None:
            print(f"  {k:20s} (no successful run)")
            continue
        print(f"  {k:20s} {v['p5']:9.3f} {v['p50']:9.3f} {v['p95']:9.3f} {v['min']:9.3f} {v['max']:9.3f}")
    for n in notes + res.notes[:5]:
        print(f"  note: {n}")
    if len(res.notes) > 5:
        print(f"  ... {len(res.notes) - 5} more notes in summary.json")
    print("  files: " + ", ".join(files))
    return 0


"""perchlink demo: the whole toolkit in one command (simulate, log, view, compare)."""

from __future__ import annotations

import sys

from ._common import add_foxglove_arg, add_json_arg, check_output_dir, foxglove_arg, print_json


def register(sub) -> None:
    p = sub.add_parser("demo", help="fly the perch, pitch-up and a noisy doublet; log, view and compare them",
                       description="Builds the aerodynamic database if missing, simulates the perch and "
                                   "pitch_up scenarios and a noisy doublet (fixed seed), writes their MCAP logs "
                                   "and rerun recordings (a viewer where there is a display, .rrd files "
                                   "otherwise), compares the doublet with the model's trim and modes "
                                   "(figures + Markdown) and prints the verdicts and where every file went.")
    p.add_argument("--out", default="perchlink-demo", metavar="DIR",
                   help="output folder (default: perchlink-demo/ in the current folder)")
    p.add_argument("--aircraft", default=None, help="aircraft file (TOML) or shipped name (default: ares_c)")
    p.add_argument("--no-viewer", action="store_true", help="save .rrd files even where a viewer could open")
    add_foxglove_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..workflows import run_demo

    check_output_dir(args.out)
    foxglove_arg(args)

    def progress(msg: str) -> None:  # with --json, progress goes to stderr and stdout stays JSON
        print(msg, file=sys.stderr if args.json else sys.stdout, flush=True)

    s = run_demo(args.out, progress=progress, viewer=False if args.no_viewer else None, aircraft=args.aircraft)
    if args.json:
        print_json({k: s[k] for k in ("out_dir", "files", "verdict", "disagreements", "modes", "trim_segments",
                                      "viewer", "timings_s")})
    return 0

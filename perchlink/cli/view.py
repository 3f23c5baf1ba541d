"""perchlink view: look at flights in the rerun viewer (or write a .rrd recording of them)."""

from __future__ import annotations

import math

from ._common import add_json_arg, check_output, print_json, require_file


def register(sub) -> None:
    p = sub.add_parser("view", help="show MCAP logs in the rerun viewer, or save them as a .rrd recording",
                       description="Converts one or more MCAP logs (perchlink simulate / sitl) to a rerun "
                                   "recording: the morphing aircraft in 3-D along its path, time series "
                                   "with the predicted trim beside them, the predicted poles, and the events, "
                                   "laid out by a default blueprint. Several logs overlay as runs. Without "
                                   "--save a viewer is spawned; with no display the recording is saved next "
                                   "to the first log.")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="MCAP log(s) to show")
    p.add_argument("--aircraft", default=None,
                   help="aircraft file (TOML) or shipped name (default: the log's own aircraft.toml)")
    p.add_argument("--save", default=None, metavar="OUT.rrd", help="write the recording to this file instead")
    p.add_argument("--no-predict", action="store_true",
                   help="leave out the predicted trims and poles (no flight model needed)")
    p.add_argument("--predict-hz", type=float, default=2.0, metavar="HZ",
                   help="how often (per second of log time) to evaluate the predictions (default 2)")
    p.add_argument("--scale", type=float, default=10.0,
                   help="display scale of the aircraft in the flight-path view (default 10)")
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..errors import InputError
    from ..viz.view import log_to_rerun

    for f in args.logs:
        require_file(f, "log")
    if args.save:
        check_output(args.save, "recording")
    if not (args.predict_hz > 0 and math.isfinite(args.predict_hz)):
        raise InputError(f"--predict-hz must be a positive number, got {args.predict_hz}")
    if not (args.scale > 0 and math.isfinite(args.scale)):
        raise InputError(f"--scale must be a positive number, got {args.scale}")
    s = log_to_rerun(args.logs, aircraft=args.aircraft, save=args.save, predict=not args.no_predict,
                     predict_hz=args.predict_hz, scale=args.scale, quiet=args.json)
    if args.json:
        print_json(s)
        return 0
    for r in s["runs"]:
        n = sum(r["topics"].values())
        print(f"{r['run']}: {r['log']} ({n} messages, {len(r['entities'])} entities, "
              f"converted in {r['convert_s']:.2f} s)")
        for note in r["notes"] + r["warnings"]:
            print(f"  note: {note}")
    where = "a rerun viewer" if s["out"] == "viewer" else s["out"]
    print(f"-> {where} ({s['wall_s']:.2f} s)")
    return 0

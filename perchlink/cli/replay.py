"""perchlink replay: play a recording back as live MAVLink telemetry, or run it through the model."""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys

from ..errors import InputError
from ._common import add_foxglove_arg, add_json_arg, foxglove_arg, number, print_json, print_table

_HELP_KEYS = "p = pause/resume, s T = seek to log second T, + / - = faster / slower, x K = speed K, q = quit"


def _rerun_available() -> bool:
    try:
        return importlib.util.find_spec("perchlink.viz.rerun_sink") is not None
    except (ImportError, ValueError):
        return False


_seconds = number(what="a number of log seconds")


def register(sub) -> None:
    p = sub.add_parser(
        "replay", help="replay a log: MAVLink telemetry over UDP, or through the flight model",
        description="Telemetry replay (default): re-emit the recorded MAVLink stream of a perchlink MCAP "
                    "log or a MAVProxy/QGroundControl .tlog over UDP with the recorded timing, for ground "
                    "stations and tools. Model replay (--through-model): run the recorded actuator "
                    "positions through the simulator and report the divergence from the measured state. "
                    "See docs/replay.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"Terminal commands (stdin is a TTY, or --interactive), one per line: {_HELP_KEYS}.")
    p.add_argument("log", help="FLIGHT.mcap (perchlink) or FLIGHT.tlog")
    p.add_argument("--out", "-o", action="append", default=None, metavar="URL|MCAP",
                   help="telemetry: MAVLink output, repeatable (default udpout:127.0.0.1:14550; also udpin:, "
                        "tcp:, tcpin:); with --through-model: the MCAP file to write (predicted + measured)")
    p.add_argument("--speed", default="1", metavar="K",
                   help="replay speed: 1 = real time, 4 = four times faster, 0.5 = half, 0 or max = as fast "
                        "as possible (default 1)")
    p.add_argument("--start", type=_seconds, default=None, metavar="T", help="begin at log second T")
    p.add_argument("--end", type=_seconds, default=None, metavar="T", help="stop at log second T")
    p.add_argument("--loop", action="store_true", help="start over at the end, until q or Ctrl-C")
    p.add_argument("--interactive", action="store_true",
                   help="read terminal commands from stdin even when it is not a TTY")
    p.add_argument("--no-interactive", action="store_true", help="never read stdin")
    p.add_argument("--all-sources", action="store_true",
                   help="tlog: also re-send the frames of ground stations (sources whose HEARTBEAT says GCS)")
    p.add_argument("--no-heartbeat", action="store_true",
                   help="do not synthesize heartbeats across gaps of more than 1 s")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line")
    if _rerun_available():
        p.add_argument("--rerun", action="store_true", help="also stream the replay into a rerun viewer")
    p.add_argument("--through-model", action="store_true",
                   help="model replay: run the recorded actuator positions through the simulator")
    p.add_argument("--aircraft", default=None,
                   help="model replay: aircraft file (default: the one attached to the log, else ares_c)")
    p.add_argument("--threshold", action="append", default=[], metavar="NAME=VALUE",
                   help="model replay: divergence threshold (alpha/q/theta in deg or deg/s, V in m/s, "
                        "altitude in m), repeatable")
    add_foxglove_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    foxglove_arg(args)
    if args.through_model:
        return _run_model(args)
    return _run_telemetry(args)


def _run_telemetry(args) -> int:
    from ..replay.telemetry import DEFAULT_OUT, TelemetryReplay

    sinks = []
    if getattr(args, "rerun", False):
        from pathlib import Path

        from ..viz.rerun_sink import RerunSink

        sinks.append(RerunSink.live(None, name=f"replay-{Path(args.log).stem}", quiet=args.json))
    interactive = not args.no_interactive and (args.interactive or sys.stdin.isatty())
    outs = args.out or [DEFAULT_OUT]
    r = TelemetryReplay(args.log, out=outs, speed=args.speed, start=args.start, end=args.end, loop=args.loop,
                        interactive=interactive, progress=not args.quiet and not args.json,
                        heartbeat=not args.no_heartbeat, all_sources=args.all_sources, sinks=sinks)
    src = r.src
    if not args.json and not args.quiet:
        v = src.vehicle
        who = f"system {v.sysid} component {v.compid}" if v else "?"
        print(f"replaying {src.path} ({src.kind}, {len(src)} frames, log {r.start:.2f}..{r.end:.2f} s, vehicle "
              f"{who}) -> {', '.join(outs)}", file=sys.stderr)
        if interactive:
            print(f"commands: {_HELP_KEYS}", file=sys.stderr)
        if src.synthesized:
            print("  no MAVLink in this log: sending telemetry made from its flight data: "
                  + ", ".join(f"{k} x{n}" for k, n in src.synthesized.items()), file=sys.stderr)
        _print_notes(src.not_resendable, src.excluded, src.warnings)
    st = r.run()
    if args.json:
        d = st.as_dict()
        d.update({"log": str(src.path), "kind": src.kind, "outputs": outs, "made_from_flight_data": src.synthesized,
                  "vehicle": {"sysid": src.vehicle.sysid, "compid": src.vehicle.compid, "type": src.vehicle.type,
                              "recorded_heartbeat": src.vehicle.recorded} if src.vehicle else None})
        print_json(d)
    elif not args.quiet:
        print(f"sent {st.sent} frames ({st.synthesized} synthesized heartbeats) in {st.wall_s:.2f} s; "
              f"latest send {st.max_late_s * 1e3:.1f} ms after schedule (mean {st.mean_late_s * 1e3:.2f} ms)",
              file=sys.stderr)
    return 0


def _print_notes(not_resendable, excluded, warnings) -> None:
    for name, (n, why) in sorted(not_resendable.items()):
        print(f"  not re-sent: {name} x{n}: {why}", file=sys.stderr)
    for what, n in sorted(excluded.items()):
        print(f"  left out: {n} {what}", file=sys.stderr)
    for w in warnings:
        print(f"  warning: {w}", file=sys.stderr)


def _thresholds(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items:
        name, sep, val = it.partition("=")
        try:
            v = float(val)
        except ValueError:
            v = math.nan
        if not sep or not math.isfinite(v) or v <= 0:
            raise InputError(f"--threshold '{it}': use NAME=VALUE with a positive value")
        out[name.strip()] = v
    return out


def _run_model(args) -> int:
    from ..replay.model import QUANTITIES, model_replay

    if args.out and len(args.out) > 1:
        raise InputError("--through-model writes one MCAP file: give --out once")
    out = args.out[0] if args.out else None
    if out is not None and "://" in out or (out and out.startswith(("udp", "tcp"))):
        raise InputError(f"--through-model --out takes an MCAP file name, not '{out}'")
    res = model_replay(args.log, aircraft=args.aircraft, out=out, thresholds=_thresholds(args.threshold),
                       rerun=getattr(args, "rerun", False), progress=not args.json)
    if args.json:
        print_json(res.as_dict())
        return 0
    print(f"model replay of {res.log}: {res.duration:.2f} s, {res.samples} samples, actuators from "
          f"{res.actuator_source}, aircraft {res.aircraft}")
    if res.missing:
        print(f"  not in the log (held at the initial trim value): {', '.join(res.missing)}")
    rows = []
    for q in QUANTITIES:
        s = res.summary[q]
        rows.append({"q": q, "unit": s["unit"], "rms": s["rms"], "max": s["max_abs"], "thr": s["threshold"],
                     "first": s["t_exceeds"]})
    print_table(rows, [("q", "quantity", "{}"), ("unit", "unit", "{}"), ("rms", "RMS error", "{:.4g}"),
                       ("max", "max |error|", "{:.4g}"), ("thr", "threshold", "{:g}"),
                       ("first", "first exceeds at [s]", "{:.2f}")])
    if out:
        print(f"  predicted and measured trajectories -> {out} (/replay/predicted, /replay/measured, "
              "/replay/error)")
    if res.rerun_target:
        print(f"  rerun overlay (runs 'measured' and 'predicted') -> {res.rerun_target}")
    for w in res.warnings:
        print(f"  warning: {w}")
    return 0

"""perchlink identify: model-free analysis of any flight log (steady segments, short period, phugoid)."""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from ..errors import InputError
from ._common import add_json_arg, print_json


def register(sub) -> None:
    p = sub.add_parser("identify", help="model-free analysis of any log: steady segments, short period, phugoid",
                       description="Read a flight log of any source (perchlink MCAP, an imported or raw ArduPilot "
                                   "DataFlash .bin/.log, PX4 .ulg or ground-station .tlog), estimate the "
                                   "longitudinal state, find its steady segments and identify the short period "
                                   "and phugoid (wn, zeta, sigma, fit quality), saying which segments were flown "
                                   "closed loop and what the log lacks. No aircraft file needed. "
                                   "See docs/compare.md.")
    p.add_argument("log", metavar="FLIGHT", help="log file: .mcap, or a raw .bin/.log/.ulg/.tlog (imported first)")
    p.add_argument("--elevator-range", metavar="DEG", default=None,
                   help="elevator deflection at full servo travel, deg: one half-range (20) or MIN,MAX (-25,15); "
                        "without it (or --aircraft) the elevator stays in the autopilot's normalized units")
    p.add_argument("--elevator-rate", metavar="DEG/S", type=float, default=None,
                   help="elevator rate limit for the fit's input ramps, deg/s (normalized travel per s without "
                        "a range); default: full travel in 1/8 s")
    p.add_argument("--aircraft", default=None,
                   help="optional aircraft file: its delta_e limits give the deflection range (the analysis "
                        "itself uses no model)")
    p.add_argument("--report", metavar="DIR", help="write report.md and the fit figures into DIR")
    add_json_arg(p)
    p.set_defaults(func=run)


def parse_range(text: str | None):
    """``"20"`` -> 20 deg half-range (rad); ``"-25,15"`` -> (min, max) in rad."""
    if text is None:
        return None
    try:
        parts = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise InputError(f"--elevator-range {text!r}: give degrees, one number (20) or MIN,MAX (-25,15)") from None
    if not all(math.isfinite(x) for x in parts) or len(parts) not in (1, 2):
        raise InputError(f"--elevator-range {text!r}: give one number or MIN,MAX (finite degrees)")
    if len(parts) == 1:
        if parts[0] <= 0:
            raise InputError(f"--elevator-range {text!r}: the half-range must be positive")
        return math.radians(parts[0])
    lo, hi = parts
    if not lo < 0 < hi:
        raise InputError(f"--elevator-range {text!r}: MIN must be negative and MAX positive (deg)")
    return (math.radians(lo), math.radians(hi))


def import_any(path: str, tmpdir: str) -> tuple[str, str]:
    """An MCAP path for ``path``: itself if it is one, else a temporary import. Returns (mcap, format)."""
    from ..recording.formats import detect_format

    fmt = detect_format(path)
    if fmt == "mcap":
        return path, fmt
    out = os.path.join(tmpdir, Path(path).stem + ".mcap")
    if fmt == "tlog":
        from ..recording.convert import import_tlog

        import_tlog(path, out)
    elif fmt == "dataflash_bin":
        from ..recording.dataflash import import_dataflash_bin

        import_dataflash_bin(path, out)
    elif fmt == "dataflash_text":
        from ..recording.dataflash import import_dataflash_text

        import_dataflash_text(path, out)
    elif fmt == "ulog":
        try:
            from ..recording.ulog import import_ulog
        except ImportError:
            raise InputError("ULog import is not available in this installation (perchlink.recording.ulog)",
                             file=path) from None
        import_ulog(path, out)
    else:  # pragma: no cover - detect_format knows no other
        raise InputError(f"cannot import {fmt}", file=path)
    return out, fmt


def _f(x, fmt=".3f"):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def run(args) -> int:
    from ..analysis.survey import survey_log

    rng = parse_range(args.elevator_range)
    aircraft = None
    if args.aircraft:
        from ..geometry.aircraft import load_aircraft, resolve_aircraft

        aircraft = load_aircraft(resolve_aircraft(args.aircraft))
    rate = None
    if args.elevator_rate is not None:
        if not (math.isfinite(args.elevator_rate) and args.elevator_rate > 0):
            raise InputError(f"--elevator-rate {args.elevator_rate}: must be a positive number")
        rate = math.radians(args.elevator_rate) if (rng is not None or aircraft is not None) else args.elevator_rate
    with tempfile.TemporaryDirectory(prefix="perchlink-identify-") as tmp:
        mcap, fmt = import_any(args.log, tmp)
        s = survey_log(mcap, elevator_range=rng, elevator_rate=rate, aircraft=aircraft)
    s.log = args.log
    rec = s.as_record()
    rec["input_format"] = fmt
    if args.report:
        from ..reporting.survey import write_report

        rec["outputs"] = {"report": write_report(s, args.report)}
    if args.json:
        print_json(rec)
        return 0
    print(f"{args.log}: {s.source} log ({fmt}), {s.vehicle or 'vehicle not stated'}, {s.duration_s:.1f} s; "
          f"estimator {s.estimator['method']}")
    if s.modes:
        print("flight modes: " + ", ".join(f"{m['name']} {m['t0']:.1f}-{m['t1']:.1f} s ("
                                           + ("closed" if m.get("closed_loop") else "open")
                                           + f" loop, {m.get('in_flight_s', 0):.0f} s in flight)" for m in s.modes))
    for k, v in s.channels.items():
        print(f"  {k:<30} {v}")
    print(f"steady segments: {len(s.steady)}")
    for g in s.steady:
        loop = "closed loop" if g["closed_loop"] else ("open loop" if g["closed_loop"] is False else "loop unknown")
        el = (f"elevator {_f(g['elevator_deg'], '.2f')} deg" if g.get("elevator_deg") is not None else
              f"elevator {_f(g['elevator_norm'], '+.3f')} (normalized)" if g.get("elevator_norm") is not None
              else "elevator n/a")
        print(f"  {g['t0_s']:7.1f}-{g['t1_s']:7.1f} s  {g['mode'] or '?':<9} [{loop}]  "
              f"V {_f(g['airspeed_m_s'], '.2f')} m/s  pitch {_f(g['pitch_deg'], '.2f')} deg  "
              f"throttle {_f(g['throttle'], '.2f')}  {el}"
              + (f"  climb {g['climb_rate_m_s']:+.2f} m/s" if g.get("climb_rate_m_s") is not None else ""))
    for name, recs in (("short period", s.short_period), ("phugoid", s.phugoid)):
        summ = s.summary[name.replace(" ", "_")]
        if summ:
            print(f"{name}: wn {summ['wn_rad_s']:.3f} +- {summ['wn_sigma']:.3f} rad/s, zeta {summ['zeta']:.3f} +- "
                  f"{summ['zeta_sigma']:.3f} from {summ['fits']} fit(s) ({summ['from']})"
                  + (f"  WARNING: {summ['warning']}" if summ.get("warning") else ""))
        else:
            print(f"{name}: not identified")
        for r in recs:
            loop = " closed loop" if r.get("closed_loop") else ""
            head = f"  {r['t0_s']:7.1f}-{r['t1_s']:7.1f} s  {r.get('mode') or '?'}{loop}: "
            if r.get("identified"):
                at = f"  at {r['airspeed_m_s']:.1f} m/s" if r.get("airspeed_m_s") is not None else ""
                print(head + f"wn {r['wn_rad_s']:.3f} +- {r['wn_sigma']:.3f} rad/s  zeta {r['zeta']:.3f} +- "
                      f"{r['zeta_sigma']:.3f}  fit R^2 {r['fit_r2']:.2f}{at}")
            else:
                print(head + f"not identified ({r.get('why', '')})")
    for k, v in s.lacks.items():
        for x in v:
            print(f"lacks ({k}): {x}")
    for x in s.notes:
        print(f"note: {x}")
    for k, v in (rec.get("outputs", {}).get("report") or {}).items():
        print(f"report {k}: {v}")
    return 0

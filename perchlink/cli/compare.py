"""perchlink compare: does what flew match what the model predicts (trim residuals, identified modes)?"""

from __future__ import annotations

import math
from pathlib import Path

from ._common import add_json_arg, print_json


def register(sub) -> None:
    p = sub.add_parser("compare", help="flight log vs model: trim residuals and identified modes",
                       description="Estimate the state from a log's MAVLink telemetry (EKF), find its trim "
                                   "segments and transients, identify short period and phugoid, and compare "
                                   "them with the model's trim and linear modes. See docs/compare.md.")
    p.add_argument("log", metavar="FLIGHT", help="log of any source: MCAP (SITL, simulate --noise, an imported "
                                                 "tlog/DataFlash/ULog) or a raw .tlog/.bin/.log/.ulg (imported first)")
    p.add_argument("--aircraft", default=None, help="aircraft file (TOML) or shipped name (default: ares_c)")
    from ..analysis.compare import DEFAULT_TOL

    p.add_argument("--tol-wn", type=float, default=DEFAULT_TOL["wn"],
                   help="relative model tolerance on wn (0.05), added to twice the combined sigma")
    p.add_argument("--tol-control", type=float, default=DEFAULT_TOL["control"],
                   help="relative model tolerance on the short period's ruddervator effectiveness M_de (0.05)")
    p.add_argument("--tol-zeta", type=float, default=DEFAULT_TOL["zeta"],
                   help="relative tolerance on zeta (0.1); the absolute --tol-zeta-abs applies if larger")
    p.add_argument("--tol-zeta-abs", type=float, default=DEFAULT_TOL["zeta_abs"], help="absolute zeta tolerance (0.02)")
    p.add_argument("--tol-delta-e", type=float, default=math.degrees(DEFAULT_TOL["delta_e"]),
                   help="trim ruddervator model tolerance, deg (0.2)")
    p.add_argument("--tol-v", type=float, default=DEFAULT_TOL["V"], help="trim airspeed model tolerance, m/s (0.25)")
    p.add_argument("--tol-thrust", type=float, default=DEFAULT_TOL["thrust"], help="trim thrust model tolerance, N")
    p.add_argument("--tol-theta", type=float, default=math.degrees(DEFAULT_TOL["theta"]),
                   help="trim pitch angle model tolerance, deg (0.3)")
    p.add_argument("--elevator-range", metavar="DEG", default=None,
                   help="elevator deflection at full servo travel, deg: 20 or MIN,MAX (default: the aircraft "
                        "file's delta_e limits)")
    p.add_argument("--report", metavar="DIR",
                   help="write figures (states.png, modes.png, poles.png) and report.md into DIR")
    p.add_argument("--rerun", action="store_true",
                   help="the log plus estimated states and identified poles in rerun (a viewer where there "
                        "is a display, else FLIGHT.compare.rrd next to the log or --rerun-save)")
    p.add_argument("--rerun-save", metavar="OUT.rrd", default=None, help="with --rerun: save the recording here")
    add_json_arg(p)
    p.set_defaults(func=run)


def _loop_tag(rec: dict) -> str:
    """' [closed loop: MODE]' / ' [MODE]' for a trim or mode record with a flight-mode/loop state."""
    lp = rec.get("loop") or {}
    if lp.get("closed_loop"):
        return f"  [closed loop: {lp.get('flight_mode') or 'elevator feedback'}]"
    return f"  [{lp['flight_mode']}]" if lp.get("flight_mode") else ""


def run(args) -> int:
    from ..analysis.compare import Tolerances, compare_log
    from ..dynamics import load_model

    model = load_model(args.aircraft, progress=not args.json)
    tol = Tolerances(wn=args.tol_wn, zeta=args.tol_zeta, zeta_abs=args.tol_zeta_abs, control=args.tol_control,
                     delta_e=math.radians(args.tol_delta_e), V=args.tol_v, thrust=args.tol_thrust,
                     theta=math.radians(args.tol_theta))
    import tempfile

    from .identify import import_any, parse_range

    rng = parse_range(args.elevator_range)
    with tempfile.TemporaryDirectory(prefix="perchlink-compare-") as tmp:
        mcap, _fmt = import_any(args.log, tmp)
        c = compare_log(mcap, model, tol, elevator_range=rng)
        if args.rerun or args.rerun_save:
            from ..reporting.compare import comparison_to_rerun

            save = args.rerun_save or (None if mcap == args.log else str(Path(args.log).with_suffix(".compare.rrd")))
            rerun_out = comparison_to_rerun(c, mcap, model, save=save, quiet=args.json)
    outputs: dict[str, object] = {}
    if args.report:
        from ..reporting.compare import write_report

        outputs["report"] = write_report(c, args.report, log_name=Path(args.log).name)
    if args.rerun or args.rerun_save:
        outputs["rerun"] = rerun_out
    if args.json:
        print_json({**c.as_record(), **({"outputs": outputs} if outputs else {})})
        return 0
    print(f"estimator: {c.estimator['method']}, {c.estimator['samples']} samples")
    for s in c.trims:
        held = s.get("held")
        at = (f"  at {held['V_tas_m_s']:.2f} m/s TAS (EAS {held['V_eas_m_s']:.2f}), climb {held['gamma_deg']:+.2f} deg"
              if held else "")
        print(f"trim {s['t0_s']:6.1f}-{s['t1_s']:6.1f} s  alpha {s['alpha_deg']:.2f} deg{at}  [{s['verdict']}]"
              + _loop_tag(s))
        for k, q in s["quantities"].items():
            print(f"    {k:<8} measured {q['measured']:9.3f}  predicted {q['predicted']:9.3f}  residual "
                  f"{q['residual']:+8.3f} +- {q['sigma']:.3f} {q['unit']}  {'ok' if q['consistent'] else 'DISAGREES'}"
                  + (f"  ({q['note']})" if q.get("note") else ""))
    for m in c.modes:
        i, p = m["identified"], m.get("predicted", {})
        print(f"{m['name']:<13} {m['t0_s']:6.1f}-{m['t1_s']:6.1f} s  wn {i['wn_rad_s']:.3f} +- {i['wn_sigma']:.3f} "
              f"(model {p.get('wn_rad_s', float('nan')):.3f}) rad/s  zeta {i['zeta']:.3f} +- {i['zeta_sigma']:.3f} "
              f"(model {p.get('zeta', float('nan')):.3f})  [{m['verdict']}]" + _loop_tag(m)
              + (f"  ({m['note']})" if m.get("note") and (m["verdict"] == "not identified"
                                                         or (m.get("loop") or {}).get("closed_loop")) else ""))
        if "control_power" in m:
            cp = m["control_power"]
            print(f"{'':<13} ruddervator M_de {cp['identified_1_s2']:.1f} +- {cp['sigma_1_s2']:.1f} "
                  f"(model {cp['predicted_1_s2']:.1f}) 1/s^2  ({100 * cp['rel_error']:+.1f} %)")
    for x in c.cannot:
        print(f"cannot estimate: {x}")
    for x in c.notes:
        print(f"note: {x}")
    print(f"verdict: {c.verdict}")
    for d in c.disagreements:
        print(f"    {d}")
    for k, v in (outputs.get("report") or {}).items():
        print(f"report {k}: {v}")
    if "rerun" in outputs:
        r = outputs["rerun"]
        where = "a rerun viewer" if r["out"] == "viewer" else r["out"]
        print(f"rerun: {where} ({len(r['entities'])} overlay entities)")
    return 0

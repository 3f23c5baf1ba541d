"""perchlink simulate: fly a scenario with the nonlinear 3-DOF model and log it as MCAP."""

from __future__ import annotations

import math
import time

from ._common import add_aircraft_arg, add_foxglove_arg, add_json_arg, check_output, foxglove_arg, number, print_json


def register(sub) -> None:
    p = sub.add_parser("simulate", help="fly a scenario (batch RK45) and write an MCAP log",
                       description="Batch simulation of a scenario (sim/scenarios/NAME.toml or a file) with "
                                   "Eqs. (5)-(10); writes truth on /sim/state and, with --noise, sensor "
                                   "telemetry as MAVLink messages.")
    p.add_argument("scenario", help="scenario name (cruise, perch, pitch_up, doublet) or TOML file")
    add_aircraft_arg(p)
    p.add_argument("--out", "-o", default=None, metavar="MCAP", help="log file to write (default: SCENARIO.mcap)")
    p.add_argument("--noise", action="store_true", help="add seeded sensor noise and bias to the telemetry")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--duration", type=number(positive=True, what="a number of seconds"), default=None, metavar="S",
                   help="override the scenario's duration")
    p.add_argument("--rerun", action="store_true", help="also stream the run to a rerun viewer")
    add_foxglove_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dynamics import load_model
    from ..simulation.scenario import load_scenario, resolve_scenario
    from ..workflows import simulate_to_log

    sc = load_scenario(resolve_scenario(args.scenario))
    check_output(args.out or f"{sc.name}.mcap", "log")
    if args.duration is not None:
        sc.duration = args.duration
    model = load_model(args.aircraft, env=sc.environment, progress=True)
    out = args.out or f"{sc.name}.mcap"
    t0 = time.perf_counter()
    summary = simulate_to_log(model, sc, out, noise=args.noise, seed=args.seed, rerun=args.rerun,
                              foxglove=foxglove_arg(args))
    summary["wall_s"] = time.perf_counter() - t0
    if args.json:
        print_json(summary)
    else:
        print(f"{sc.name}: {summary['duration_s']:.1f} s simulated in {summary['sim_wall_s']:.3f} s "
              f"({summary['realtime_factor']:.0f}x real time), {summary['messages']} messages -> {out}")
        from ..dynamics.envelope import V_AERO_MIN

        a_end = summary["alpha_final_deg"]
        a_end = f"{a_end:.2f} deg" if math.isfinite(a_end) else f"undefined (at rest, V < {V_AERO_MIN:g} m/s)"
        print(f"  alpha peak {summary['alpha_peak_deg']:.2f} deg, final alpha {a_end},"
              f" V {summary['V_initial_m_s']:.2f} -> {summary['V_final_m_s']:.2f} m/s, altitude change "
              f"{summary['altitude_change_m']:+.2f} m")
        for e in summary.get("contact_events", []):  # touchdown, perch, crash, rest (perchlink.dynamics.contact)
            print(f"  t = {e['t']:.3f} s {e['text']}")
        if summary.get("stopped"):
            print(f"  run stopped: {summary['stopped']}")
        if summary.get("aero_status", "ok") != "ok":
            from ..dynamics.envelope import summary_lines

            print(f"  aerodynamics: {summary['aero_status']} (outside the aerodynamic table; events in /sim/event)")
            for line in summary_lines(summary):
                print(line)
    return 0

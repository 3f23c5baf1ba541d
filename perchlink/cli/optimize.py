"""perchlink optimize perch: a perch trajectory by direct collocation (CasADi + IPOPT), checked by re-simulation."""

from __future__ import annotations

import argparse

from ._common import _plain, add_json_arg, check_output, check_output_dir, print_json


def _count(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"'{text}' must be >= {lo}")
        return v

    return parse


def register(sub) -> None:
    p = sub.add_parser("optimize", help="trajectory optimization (a perch by direct collocation; the "
                                        "perchlink[optimize] extra)",
                       description="Trajectory optimization over the same right-hand side the simulator integrates.")
    osub = p.add_subparsers(dest="problem_kind", metavar="PROBLEM")
    q = osub.add_parser(
        "perch", help="an optimal perch: direct collocation, re-simulation, TVLQR tracker, Monte Carlo",
        description="Solve a perch problem (sim/optimize/*.toml; default glider_perch, Tedrake's perching glider; "
                    "'ares_perch': the ARES-C from its cruise trim to a perch, frozen and morphing; "
                    "'ares_perch_low': the same with the drop bounded to +-10 m and the least distance flown past "
                    "stall, where the morph pays; 'ares': its slowest arrival in a +-3 m corridor) "
                    "by Hermite-Simpson direct collocation in CasADi + IPOPT, re-simulate the optimal schedule "
                    "open loop with scipy's RK45 (rtol 1e-9), build a time-varying LQR tracker along it and fly "
                    "the launch-dispersion Monte Carlo. Docs: docs/optimize.md.")
    q.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO",
                   help="perch problem: a TOML file or the name of a shipped one (default glider_perch)")
    q.add_argument("--knots", type=_count(3), default=None, metavar="N",
                   help="collocation knots (N - 1 intervals; default 41, the ARES-C problem: its [mesh])")
    q.add_argument("--runs", type=_count(0), default=None, metavar="N",
                   help="Monte Carlo runs with the tracker (default: the problem's, 100; 0 skips)")
    q.add_argument("--seed", type=int, default=None, help="Monte Carlo seed (default: the problem's)")
    q.add_argument("--fixed-config", action="store_true",
                   help="ARES-C problems (e.g. 'ares'): solve only the frozen configuration (by default both the "
                        "frozen and the morphing perch are solved and compared); the glider has no morph")
    q.add_argument("--cost", choices=("speed", "stall-distance"), default=None,
                   help="ARES-C problems: the cost (default: the problem's [cost] kind): 'speed' the arrival speed "
                        "(the claw's at a perch), 'stall-distance' the distance flown past the stall angle")
    q.add_argument("--out", "-o", default=None, metavar="FILE",
                   help="write the optimal schedule (glider: .csv or .json; knots: t, state, input; ARES-C: a "
                        "scenario .toml that `perchlink simulate` flies, the frozen one beside it as *_frozen.toml)")
    q.add_argument("--plot", default=None, metavar="DIR",
                   help="write figures: trajectory.png, states.png, monte_carlo.png (ARES-C: ares_perch.png)")
    add_json_arg(q)
    q.set_defaults(func=run)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run(args) -> int:
    from ..errors import InputError
    from ..optimize import require_casadi
    from ..optimize.perch import optimize_perch, write_schedule
    from ..optimize.problem import load_problem, resolve_problem

    path = resolve_problem(args.scenario)
    from ..optimize.ares import is_ares_problem

    if is_ares_problem(path):
        from .optimize_ares import run_ares

        return run_ares(args, path)
    problem = load_problem(path)
    if args.cost:
        raise InputError(f"'{problem.name}' has the literature's fixed cost: --cost is for an ARES-C perch problem")
    if args.fixed_config:
        raise InputError(f"'{problem.name}' flies the flat-plate glider, which has no morph degrees of freedom: "
                         "--fixed-config is for an ARES-C perch problem (not implemented yet)")
    out = check_output(args.out, "schedule") if args.out else None
    if out is not None and out.suffix.lower() not in (".csv", ".json"):
        raise InputError("the glider's schedule is not a perchlink scenario (scenarios drive the ARES-C's "
                         f"actuators from a trim): write it as .csv or .json, not '{out.name}'", field="--out")
    plot_dir = check_output_dir(args.plot, "figure folder") if args.plot else None
    require_casadi()
    rec, res, detail = optimize_perch(problem, args.knots or 41, runs=args.runs, seed=args.seed)
    if out is not None:
        write_schedule(out, res, _plain(rec))
        rec["schedule_file"] = str(out)
    if plot_dir is not None:
        from ..optimize.perch import dense_series
        from ..reporting.perch import perch_figures

        figs = perch_figures(plot_dir, dense_series(problem, res), problem, detail["monte_carlo"],
                             dense_series(problem, detail["nominal"]))
        rec["figures"] = [str(f) for f in figs]
    if args.json:
        print_json(rec)
    else:
        _print_report(rec)
    return 0 if res.success else 1


def _fmt_state(s: dict) -> str:
    return (f"x {s['x']:+.4f} m, z {s['z']:+.4f} m, pitch {s['theta_deg']:.2f} deg, elevator {s['phi_deg']:.2f} deg, "
            f"xd {s['xd']:+.3f} m/s, zd {s['zd']:+.3f} m/s, pitch rate {s['thetad_deg_s']:+.1f} deg/s")


def _print_report(rec: dict) -> None:
    st = "ok" if rec["success"] else "NOT CONVERGED"
    print(f"{rec['problem']} ({rec['aircraft']}): {rec['method']}, {rec['knots']} knots")
    print(f"  [{st}] IPOPT {rec['status']} after {rec['solver']['iterations']} iterations "
          f"({rec['solver']['wall_s']:.2f} s); max collocation defect {rec['defect_max']:.1e}")
    print(f"  cost {rec['cost']:.4f} (input {rec['solver']['running_cost']:.4f} + final "
          f"{rec['solver']['final_cost']:.4f}); manoeuvre time T = {rec['T_s']:.4f} s")
    print(f"  final state: {_fmt_state(rec['final_state'])}")
    ol = rec["open_loop"]
    print(f"  open loop ({ol['integrator']}): misses the perch by {ol['position_error_m'] * 100:.2g} cm, "
          f"final speed {ol['final_state']['speed_m_s']:.3f} m/s -> "
          f"{'reaches the perch' if ol['reached_perch'] else 'does NOT reach the perch'} (5 cm, speed limits)")
    tr = rec["tracker"]
    nom = tr["nominal"]
    print(f"  TVLQR tracker (Q diag{tuple(tr['q'])}, R {tr['r']}, Qf diag{tuple(tr['qf'])}) along the nominal with "
          f"the final limits backed off by {tr['back_off_speed_m_s']} m/s and {tr['back_off_pitch_deg']:.1f} deg: "
          f"cost {nom['cost']:.4f}, T = {nom['T_s']:.4f} s; from x0 it misses by "
          f"{tr['from_x0']['position_error_m'] * 100:.2g} cm")
    print(f"  reached by: {rec['reached_by']}")
    mc = rec.get("monte_carlo")
    if mc:
        print(f"  Monte Carlo ({mc['runs']} runs, seed {mc['seed']}, launch speed sigma {mc['launch_speed_sigma_m_s']} "
              f"m/s, height sigma {mc['launch_height_sigma_m'] * 100:g} cm, {mc['integrator']}): "
              f"{mc['inside']}/{mc['runs']} inside the perch box (|x|, |z| <= {mc['position_tolerance_m'] * 100:g} cm, "
              f"speed and pitch limits); miss median {mc['position_error_median_m'] * 100:.2f} cm, "
              f"max {mc['position_error_max_m'] * 100:.2f} cm")
    for n in rec.get("notes", []):
        print(f"  note: {n}")
    if "schedule_file" in rec:
        print(f"  schedule written to {rec['schedule_file']}")
    for f in rec.get("figures", []):
        print(f"  figure: {f}")

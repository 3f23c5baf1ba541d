"""``perchlink optimize perch ares``: the ARES-C's perch, frozen and morphing, written as scenarios and
re-flown by the simulator (the glider's problem is :mod:`perchlink.cli.optimize`)."""

from __future__ import annotations

from pathlib import Path

from ._common import _plain, check_output, check_output_dir, print_json


def run_ares(args, path: Path) -> int:
    from ..dynamics import load_model
    from ..errors import InputError
    from ..optimize import require_casadi
    from ..optimize.ares import load_ares_problem, optimize_ares

    problem = load_ares_problem(path)
    if args.cost:
        problem.cost = args.cost
    if args.runs:
        raise InputError("--runs (the Monte Carlo) is for the glider's problem; the ARES-C perch has none yet")
    out = check_output(args.out, "schedule") if args.out else None
    if out is not None and out.suffix.lower() != ".toml":
        raise InputError(f"the ARES-C schedule is a scenario: --out must end in .toml, got '{out.name}'",
                         field="--out")
    plot_dir = check_output_dir(args.plot, "figure folder") if args.plot else None
    require_casadi()
    model = load_model(problem.aircraft) if problem.aircraft else load_model()
    intervals = args.knots - 1 if args.knots else None
    rec, results = optimize_ares(model, problem, intervals=intervals, fixed_only=args.fixed_config, out=out)
    if plot_dir is not None:
        from ..reporting.ares_perch import ares_perch_figures

        rec["figures"] = [str(f) for f in ares_perch_figures(plot_dir, results)]
    if args.json:
        print_json(_plain(rec))
    else:
        _print(rec)
    return 0 if all(r["success_or_feasible"] for r in rec["results"].values()) else 1


def _print(rec: dict) -> None:
    print(f"{rec['problem']} (ARES-C): {rec['method']}")
    print(f"  start: {rec['start']}")
    for name, r in rec["results"].items():
        ok = "ok" if r["success"] else ("feasible, not converged" if r["success_or_feasible"] else "NOT CONVERGED")
        print(f"  {name}: [{ok}] IPOPT {r['status']}; {r['intervals']} intervals; max defect (exact table) "
              f"{r['defect_max']:.1e}; table: {r['solver']['table']}")
        if rec.get("cost_kind") == "stall-distance":
            main = f"distance past stall {r['stall_distance_m']:.3f} m"
        else:
            what = "claw speed at the perch" if r.get("perch") else "final speed"
            main = f"{what} {r['arrival_speed_m_s']:.3f} m/s"
        print(f"    cost {r['cost']:.4f} ({main} + rate regularization "
              f"{r['solver']['rate_regularization']:.4f}); T {r['T_s']:.3f} s; altitude change "
              f"{r['altitude_change_m']:+.2f} m; distance {r['distance_m']:.1f} m; alpha peak "
              f"{r['alpha_peak_deg']:.2f} deg;\n    final pitch {r['final_pitch_deg']:.1f} deg, flight path "
              f"{r['final_flight_path_deg']:.1f} deg")
        fa = r["final_actuators"]
        print(f"    final: iota {fa['iota']:.1f} deg, theta_b {fa['theta_b']:.1f} deg, theta_t {fa['theta_t']:.1f} "
              f"deg, ruddervator {fa['delta_e']:.1f} deg, throttle {fa['throttle']:.3f}")
        rs = r.get("resimulated")
        if rs:
            print(f"    re-simulated ({rs['integrator']}): final speed {rs['final_speed_m_s']:.3f} m/s "
                  f"({rs['speed_error_m_s']:+.3f}), misses the optimum's end by {rs['position_error_m']:.3f} m, "
                  f"altitude change {rs['altitude_change_m']:+.2f} m, alpha peak {rs['alpha_peak_deg']:.2f} deg")
        if rs and rs.get("claw_miss_m") is not None:
            print(f"    open loop at T: the claw {rs['claw_miss_m'] * 100:.1f} cm from the perch at "
                  f"{rs['claw_speed_m_s']:.2f} m/s ({'reaches' if rs['reached_perch'] else 'MISSES'} the perch: "
                  "5 cm, 2 m/s)")
            sf = rs["scenario_flight"]
            for e in sf["events"]:
                print(f"    simulate: {e['text']}")
            if not sf["captured"]:
                cl = sf.get("closest") or {}
                print(f"    simulate: NO perch capture (closest {cl.get('distance_m', float('nan')):.3f} m at "
                      f"{cl.get('speed_m_s', float('nan')):.2f} m/s)")
        if r.get("shooting"):
            sh, ru = r["shooting"], r["resimulated_uncorrected"]
            print(f"    the optimum's own schedule open loop: the claw {ru['claw_miss_m'] * 100:.1f} cm from the perch "
                  f"at {ru['claw_speed_m_s']:.2f} m/s; shooting-corrected ({sh['flights']} RK45 flights): "
                  f"{sh['claw_miss_after_m'] * 100:.1f} cm (ruddervator moved at most "
                  f"{sh['max_change']['delta_e']:.2f} deg, throttle {sh['max_change']['throttle']:.4f}, "
                  f"T {sh['T_change_s'] * 1000:+.1f} ms); the "
                  "schedule written and flown above is the corrected one")
        if rs and rs.get("stall_distance_m") is not None:
            print(f"    distance past stall as flown: {rs['stall_distance_m']:.3f} m")
        if r.get("tracker"):
            tk = r["tracker"]
            print(f"    TVLQR tracker ({tk['integrator']}): the claw {tk['claw_miss_m'] * 100:.1f} cm from the perch "
                  f"at {tk['claw_speed_m_s']:.2f} m/s")
        if r.get("reached_by") is not None:
            print(f"    reaches the perch (5 cm, 2 m/s): {r['reached_by']}")
        if r.get("schedule_file"):
            print(f"    schedule: {r['schedule_file']}  (perchlink simulate {r['schedule_file']})")
    cmp_ = rec.get("comparison")
    if cmp_:
        print(f"  morphing vs frozen: cost {cmp_['morphing_cost']:.6f} vs {cmp_['frozen_cost']:.6f} on the "
              f"{cmp_.get('cost_table', 'same')} table "
              f"({'no worse' if cmp_['morphing_no_worse'] else 'WORSE: the solve did not find the frozen optimum'})"
              + (f"; on the exact table {cmp_['morphing_cost_exact']:.6f} vs {cmp_['frozen_cost_exact']:.6f} "
                 "(after a polish or a projection each)" if "morphing_cost_exact" in cmp_ else ""))
    if rec.get("perch"):
        pp = rec["perch"]
        print(f"  perch: {pp['dx_m']:g} m ahead, {pp['dh_m']:+g} m; the claw under {pp['claw_speed_max_m_s']:g} m/s; "
              f"alpha {pp['alpha_range_deg'][0]:g} .. {pp['alpha_range_deg'][1]:g} deg (post-stall blend); cost: "
              f"{rec['cost_kind']}")
    for n in rec.get("notes", []):
        print(f"  note: {n}")
    for f in rec.get("figures", []):
        print(f"  figure: {f}")

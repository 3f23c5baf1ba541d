"""perchlink modes: Eq. (17) plant matrices, eigenvalues and named modes at trim points."""

from __future__ import annotations

import math

from ._common import add_aircraft_arg, add_json_arg, add_set_arg, angle_list, print_json, typed_values


def register(sub) -> None:
    p = sub.add_parser("modes", help="linear longitudinal modes at trim points (Eq. 17)",
                       description="Short period and phugoid at each trim point: eigenvalues of the Eq. (17) "
                                   "plant matrix, natural frequency, damping ratio, period, time to half/double.")
    add_aircraft_arg(p, positional=True)
    p.add_argument("--alpha", type=angle_list, default=angle_list("2:8:2"), metavar="DEG",
                   help="trim angles of attack in degrees (default 2:8:2)")
    add_set_arg(p)
    p.add_argument("--morph-path", metavar="SCENARIO",
                   help="instead of --alpha: the trim points along a scenario's quasi-static maneuver (Fig. 13)")
    p.add_argument("--plot", metavar="PNG", help="write the eigenvalue migration as a figure")
    p.add_argument("--matrix", action="store_true", help="include the plant matrix in --json output")
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dynamics import load_model
    from ..dynamics.envelope import describe
    from ..dynamics.modes import mode_records
    from ..dynamics.trim import trim
    from ..geometry.aircraft import config_from_args

    model = load_model(args.aircraft, progress=True)
    if args.morph_path:
        from ..simulation.scenario import initial_trim, load_scenario, maneuver_trims, resolve_scenario

        sc = load_scenario(resolve_scenario(args.morph_path))
        if sc.maneuver is None:
            from ..errors import InputError

            raise InputError("scenario has no [maneuver] to follow", file=sc.source)
        pts = [tp for _, tp in maneuver_trims(model, sc, initial_trim(model, sc))]
    else:
        cfg = config_from_args(model.aircraft, args.set)
        pts = [trim(model, math.radians(a), cfg) for a in args.alpha]
    recs = mode_records(model, pts, args.matrix)
    if args.plot:
        from ..reporting.paper import plot_eigen_migration

        label = (f"along {args.morph_path}" if args.morph_path
                 else "trim alpha " + ", ".join(f"{a:g}" for a in args.alpha) + " deg")
        plot_eigen_migration({label: recs}, args.plot,
                             "Eigenvalue migration along the maneuver (Fig. 13)" if args.morph_path
                             else "Eigenvalue migration as trim alpha varies (Fig. 10)")
    if args.json:
        print_json(recs, typed=typed_values(args))
        return 0
    for r in recs:
        t = r["trim"]
        print(f"alpha {r['alpha_deg']:6.2f} deg  V {t['V_m_s']:.2f} m/s  delta_e {t['delta_e_deg']:.2f} deg  "
              f"[{t['status']}]")
        for name, e in r["out_of_table"].items():
            print(f"    note: {describe(name, e)}")
        for m in r["modes"]:
            e = m["eigenvalues"][0]
            print(f"    {m['name']:<13} {e[0]:9.4f} {e[1]:+9.4f}j  wn {m['wn_rad_s']:7.3f} rad/s  "
                  f"zeta {m['zeta']:6.3f}  period {m['period_s']:7.2f} s")
    return 0

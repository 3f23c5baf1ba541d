"""perchlink report: the paper's trim, stability and maneuver study as figures and a page."""

from __future__ import annotations

from ._common import add_aircraft_arg, add_json_arg, print_json


def register(sub) -> None:
    p = sub.add_parser("report", help="write the paper's study (Figs. 9-16) as PNG figures and a Markdown "
                       "page, with the paper's claims (pass/fail) and the shipped optimized ARES-C perch "
                       "(morphing and frozen) flown by simulate")
    add_aircraft_arg(p)
    p.add_argument("--out", "-o", default="perchlink-report", metavar="DIR", help="output folder")
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dynamics import load_model
    from ..reporting.paper import write_report

    res = write_report(load_model(args.aircraft, progress=True), args.out)
    if args.json:
        print_json(res)
    else:
        print(f"report: {res['page']}")
        n_ok = sum(c["passed"] for c in res["claims"])
        print(f"  the paper's claims: {res['claims_page']} ({n_ok} of {len(res['claims'])} hold)")
        for k, v in res["figures"].items():
            print(f"  {k}: {v}")
        perch = res["ares_perch"]
        if not perch["runs"]:
            print("  optimized ARES-C perch: the scenarios (sim/scenarios/ares_perch*.toml) are absent: not flown")
        for label, v in perch["runs"].items():
            print(f"  optimized perch, {label}: {v['arrival']} at t = {v['t_arrival_s']:.2f} s, "
                  f"{v['airspeed_arrival_m_s']:.2f} m/s, altitude {v['altitude_change_m']:+.2f} m, alpha peak "
                  f"{v['alpha_peak_deg']:.1f} deg; {v['outcome']}")
        if perch["figure"]:
            print(f"  ares_perch: {perch['figure']}")
    return 0

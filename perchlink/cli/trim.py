"""perchlink trim: Eqs. (11)-(16) at a list of angles of attack."""

from __future__ import annotations

import math

from ._common import add_aircraft_arg, add_json_arg, add_set_arg, angle_list, print_json, print_table, typed_values

COLUMNS = [("alpha_deg", "alpha_deg", "{:.2f}"), ("delta_e_deg", "delta_e_deg", "{:.3f}"), ("V_m_s", "V_m_s", "{:.3f}"),
           ("thrust_N", "thrust_N", "{:.3f}"), ("thrust_to_weight", "T/W", "{:.4f}"), ("power_W", "power_W", "{:.2f}"),
           ("trimmable", "trimmable", "{}"), ("status", "status", "{}")]


def register(sub) -> None:
    p = sub.add_parser("trim", help="trim the aircraft at given angles of attack (Eqs. 11-16)",
                       description="Trim (level flight): M = 0 for delta_e, z-balance for V, x-balance for "
                                   "thrust, at each angle of attack, for the given morph and flaperon settings.")
    add_aircraft_arg(p, positional=True)
    p.add_argument("--alpha", type=angle_list, default=angle_list("0:10:1"), metavar="DEG",
                   help="angles of attack in degrees: A, A,B,C or START:STOP:STEP (default 0:10:1)")
    p.add_argument("--gamma", type=float, default=0.0, metavar="DEG", help="flight-path angle (default 0)")
    add_set_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run)


def trim_points(args):
    from ..dynamics import load_model
    from ..dynamics.trim import trim
    from ..geometry.aircraft import config_from_args

    model = load_model(args.aircraft, progress=True)
    cfg = config_from_args(model.aircraft, args.set)
    return model, [trim(model, math.radians(a), cfg, math.radians(args.gamma)) for a in args.alpha]


def run(args) -> int:
    _, pts = trim_points(args)
    rows = [p.as_record() for p in pts]
    if args.json:
        print_json(rows, typed=typed_values(args))
    else:
        print_table(rows, COLUMNS)
        print_envelope_notes(rows)
    return 0


def print_envelope_notes(rows) -> None:
    """Below a table of trim records: one line per point computed outside the aerodynamic table."""
    from ..dynamics.envelope import describe

    for r in rows:
        for name, e in r.get("out_of_table", {}).items():
            print(f"note: alpha {r['alpha_deg']:.2f} deg [{r['status']}]: {describe(name, e)}")

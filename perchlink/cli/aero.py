"""``perchlink aero``: lifting-line coefficients for one configuration, and the aerodynamic database."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..errors import InputError
from ._common import add_aircraft_arg, add_json_arg, add_set_arg, angle_list, print_json, print_table


def register(subparsers) -> None:
    p = subparsers.add_parser("aero", help="modified Weissinger lifting line: coefficients and database",
                              description="Aerodynamics of the aircraft by the modified Weissinger method "
                                          "with the DeYoung-Harper real-airfoil correction (docs/aero.md).")
    sub = p.add_subparsers(dest="aero_command", metavar="ACTION")

    c = sub.add_parser("coeffs", help="CL, CD, CDi, Cm (total and per component) at angles of attack")
    add_aircraft_arg(c, positional=True)
    c.add_argument("--alpha", type=angle_list, default=[0.0, 2.0, 4.0, 6.0, 8.0], metavar="DEG",
                   help="angles of attack in degrees: A, A,B,C or START:STOP:STEP (default 0:8:2)")
    add_set_arg(c)
    c.add_argument("--panels", type=int, default=40, help="strips per semispan (default 40)")
    add_json_arg(c)
    c.set_defaults(func=_coeffs)

    t = sub.add_parser("table", help="the flight model's coefficients (database + post-stall blend), any alpha",
                       description="CL, CD, Cm about the cg, per component, as the flight model uses them: the "
                                   "aerodynamic database inside its range, the post-stall blend beyond it in alpha "
                                   "(-180..180 deg), clamped and flagged on the other axes (docs/aero.md).")
    add_aircraft_arg(t, positional=True)
    t.add_argument("--alpha", type=angle_list, default=angle_list("-180:180:15"), metavar="DEG",
                   help="angles of attack in degrees: A, A,B,C or START:STOP:STEP (default -180:180:15)")
    add_set_arg(t)
    add_json_arg(t)
    t.set_defaults(func=_table)

    b = sub.add_parser("build", help="build the aerodynamic database (.npz) over the aircraft's [database] grid")
    add_aircraft_arg(b, positional=True)
    b.add_argument("--out", default=None, help="output file (default: the cache file load_or_build uses)")
    b.add_argument("--panels", type=int, default=40, help="strips per semispan (default 40)")
    b.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on a Dask cluster (pip install 'perchlink[dask]')")
    add_json_arg(b)
    b.set_defaults(func=_build)
    p.set_defaults(func=lambda a: _usage(p))


def _usage(p: argparse.ArgumentParser) -> int:
    p.print_help()
    return 2


def _panels(n: int) -> int:
    if not 2 <= n <= 400:
        raise InputError(f"--panels must be between 2 and 400, got {n}")
    return n


def _load(arg):
    from ..geometry.aircraft import load_aircraft, resolve_aircraft

    return load_aircraft(resolve_aircraft(arg))


def _coeffs(args) -> int:
    import numpy as np

    from ..aero.weissinger import Weissinger
    from ..geometry.aircraft import config_from_args

    ac = _load(args.aircraft)
    cfg = config_from_args(ac, args.set)
    alpha_deg = args.alpha
    if ac.is_coefficient:
        return _coefficient_table(ac, alpha_deg, args.json)
    r = Weissinger(ac, cfg, panels=_panels(args.panels)).run(np.deg2rad(alpha_deg))
    lo, hi = (float(v) for v in ac.database["alpha"][:2]) if "alpha" in ac.database else (-math.inf, math.inf)
    rows = []
    for k, a in enumerate(alpha_deg):
        row = {"alpha_deg": a, "CL": r.CL[k], "CD": r.CD[k], "CDi": r.CDi[k], "Cm": r.Cm[k],
               "CL_alpha_per_rad": r.CL_alpha[k], "e": r.e[k], "eps_deg": math.degrees(r.eps[k]),
               "iterations": int(r.iterations[k]), "converged": bool(r.converged[k])}
        for comp, p in r.parts.items():
            for q in ("CL", "CD", "CDi", "Cm"):
                row[f"{comp}.{q}"] = getattr(p, q)[k]
        row["in_table"] = lo <= a <= hi
        rows.append(row)
    if args.json:
        ref = ac.reference
        print_json({"aircraft": ac.name, "aircraft_sha256": ac.sha256, "panels": args.panels,
                    "config_deg": {k: (v if ac.actuators[k].kind == "throttle" else math.degrees(v))
                                   for k, v in cfg.items()},
                    "reference": {"area_m2": ref.area, "chord_m": ref.chord, "span_m": ref.span,
                                  "x_m": ref.x, "z_m": ref.z},
                    "rows": rows})
        return 0
    print(f"{ac.name}: modified Weissinger, {args.panels} panels/semispan; Cm about x = {ac.reference.x:g} m, "
          f"z = {ac.reference.z:g} m (nose-up +); coefficients on S = {ac.reference.area:g} m^2")
    print_table(rows, [("alpha_deg", "alpha", "{:.2f}"), ("CL", "CL", "{:.4f}"), ("CD", "CD", "{:.4f}"),
                       ("CDi", "CDi", "{:.4f}"), ("Cm", "Cm", "{:.4f}"), ("wing_body.CL", "CL_wb", "{:.4f}"),
                       ("tail.CL", "CL_tail", "{:.4f}"), ("wing_body.Cm", "Cm_wb", "{:.4f}"),
                       ("tail.Cm", "Cm_tail", "{:.4f}"), ("CL_alpha_per_rad", "CL_a/rad", "{:.3f}"),
                       ("eps_deg", "eps_deg", "{:.2f}"), ("iterations", "iter", "{:d}")])
    if not all(r["converged"] for r in rows):
        print("note: some cases did not meet the iteration tolerance (sections past stall)")
    out = [r["alpha_deg"] for r in rows if not r["in_table"]]
    if out:
        print(f"note: alpha {', '.join(f'{a:g}' for a in out)} deg outside the database's alpha range "
              f"[{lo:g}, {hi:g}] deg: the lifting line here is beyond its section data; the flight model uses "
              "the post-stall blend there ('perchlink aero table')")
    return 0


def _coefficient_table(ac, alpha_deg, as_json: bool) -> int:
    """``aero coeffs`` of an aircraft given by derivatives: its static table (no lifting line)."""
    from ..aero.coefficients import table_rows
    from ..aero.post_stall import read_coefficient_params

    rows = table_rows(ac.coefficients, [math.radians(a) for a in alpha_deg], read_coefficient_params(ac))
    if as_json:
        ref = ac.reference
        print_json({"aircraft": ac.name, "aircraft_sha256": ac.sha256, "model": "coefficients",
                    "reference": {"area_m2": ref.area, "chord_m": ref.chord, "span_m": ref.span,
                                  "x_m": ref.x, "z_m": ref.z}, "rows": rows})
        return 0
    print(f"{ac.name}: given by coefficients (no lifting line); Cm about x = {ac.reference.x:g} m, "
          f"z = {ac.reference.z:g} m (the table's reference point), elevator and rates at 0")
    print_table(rows, [("alpha_deg", "alpha", "{:.2f}"), ("CL", "CL", "{:.4f}"), ("CD", "CD", "{:.4f}"),
                       ("Cm", "Cm_ref", "{:.4f}"), ("L_over_D", "L/D", "{:.3f}"),
                       ("stall_blend", "sigma", "{:.4f}"), ("regime", "regime", "{}")])
    if any(r["regime"] == "post_stall" for r in rows):
        full = read_coefficient_params(ac) is not None
        print("note: post_stall rows are past the sigmoid's alpha0 = "
              f"{math.degrees(ac.coefficients.stall_alpha0):.4g} deg: "
              + ("lift, drag and moment blended into the flat plate ([post_stall])" if full else
                 "the lift is blended into the flat plate, drag and moment are the linear model extrapolated "
                 "(ArduPilot's form; [post_stall] enabled = true blends them too)"))
    return 0


def _table(args) -> int:
    """``aero table``: the flight model's own coefficients at each alpha, with where they come from."""
    from ..dynamics import load_model
    from ..dynamics.envelope import describe, envelope_status
    from ..geometry.aircraft import config_from_args

    model = load_model(args.aircraft, progress=True)
    ac = model.aircraft
    cfg = dict(ac.default_config())
    cfg.update(config_from_args(ac, args.set))
    rows = []
    for a in args.alpha:
        ar = math.radians(a)
        CL, CD, Cm, _ = model.coefficients(ar, cfg)
        env = model.envelope(ar, cfg)
        row = {"alpha_deg": a, "CL": CL, "CD": CD, "Cm": Cm, "status": envelope_status(env), "out_of_table": env}
        if model.db is not None:
            v = model.lookup(ar, cfg)
            i = model.table.names.index
            for n in ("wing_body.CL", "wing_body.CD", "wing_body.Cm", "tail.CL", "tail.CD", "tail.Cm"):
                row[n] = float(v[i(n)])
        rows.append(row)
    if args.json:
        print_json({"aircraft": ac.name, "aircraft_sha256": ac.sha256,
                    "config_deg": {k: (v if ac.actuators[k].kind == "throttle" else math.degrees(v))
                                   for k, v in cfg.items()},
                    "post_stall": _post_stall_info(model), "rows": rows})
        return 0
    print(f"{ac.name}: the flight model's coefficients (Cm about the cg; component Cm about the reference point)")
    cols = [("alpha_deg", "alpha", "{:.2f}"), ("CL", "CL", "{:.4f}"), ("CD", "CD", "{:.4f}"), ("Cm", "Cm_cg", "{:.4f}")]
    if model.db is not None:
        cols += [("wing_body.CL", "CL_wb", "{:.4f}"), ("tail.CL", "CL_tail", "{:.4f}"),
                 ("wing_body.CD", "CD_wb", "{:.4f}"), ("tail.CD", "CD_tail", "{:.4f}")]
    print_table(rows, cols + [("status", "status", "{}")])
    seen = set()
    for r in rows:  # one note per axis, treatment and side: the first row met
        for name, e in r["out_of_table"].items():
            if (name, e["treatment"], e["beyond_deg"] > 0) not in seen:
                seen.add((name, e["treatment"], e["beyond_deg"] > 0))
                print(f"note: {describe(name, e)}")
    return 0


def _post_stall_info(model) -> dict | None:
    p = model.post_stall
    if p is None:
        return None
    q = getattr(p, "params", p)
    return {"cd_max_wing_body": q.cd_max_wing_body, "cd_max_tail": q.cd_max_tail, "cd_min": q.cd_min,
            "cp_travel": q.cp_travel}


def _build(args) -> int:
    from ..aero.database import build_database, cache_path

    ac = _load(args.aircraft)
    if ac.is_coefficient:
        raise InputError("this aircraft is given by coefficients ([aerodynamics] model = \"coefficients\"): "
                         "it has no aerodynamic database to build", file=ac.source)
    out = Path(args.out) if args.out else cache_path(ac)
    if out.suffix != ".npz":
        raise InputError(f"--out must end in .npz, got '{out}'")
    db = build_database(ac, panels=_panels(args.panels), scheduler=args.scheduler)  # bar only on a TTY
    db.save(out)
    m = db.meta
    info = {"out": str(out), "aircraft": ac.name, "aircraft_sha256": ac.sha256, "combinations": db.combinations,
            "seconds": m["seconds"], "cases_per_second": db.combinations / max(m["seconds"], 1e-9),
            "panels": m["panels"], "converged_fraction": m["converged_fraction"],
            "axes_deg": {k: [math.degrees(v[0]), math.degrees(v[-1]), len(v)] for k, v in db.axes.items()},
            "channels": list(db.names), "sha256": m["sha256"]}
    if args.json:
        print_json(info)
    else:
        print(f"{info['combinations']} combinations in {info['seconds']:.2f} s "
              f"({info['cases_per_second']:.0f}/s), {100 * info['converged_fraction']:.2f} % converged -> {out}")
    return 0

"""Calibrate the ARES-C's unknown parameters against the paper's claims (issue 14).

The paper gives span (~2 m) and weight (~40 N) only; everything else in the first-guess ARES-C
(sim/aircraft/ares_c_v1.toml, the template edited here) is a designer's guess. This script varies those
guesses within ranges a designer of a 2 m, 40 N aircraft would accept (RANGES below), evaluates the 17
claims (perchlink.reporting.claims) on each candidate and keeps the best (score: failed claims plus
distances to the numeric bands).

The aerodynamic database depends on the geometry only (airfoils, twist, tail size, boom length,
flaperon chord): it is built once per geometry with the claims' reduced axes (a few seconds). The mass
layout, inertia, parasite drag and propulsion line are varied on that database at ~1 s per candidate
(trim and modes); the best candidates are then simulated (Figs. 14-16, ~2 s each) and refined by a
(1+1) evolution strategy. With --place-cg the cg is not sampled: the battery is placed by bisection
where the short period splits into real roots at alpha -2 deg (Fig. 10's small static margin).

    python scripts/calibrate_ares_c.py --place-cg --geometries 10 --inner 8 --refine 30 --out DIR

writes DIR/best.toml (the best aircraft file, with its provenance header: the shipped default
sim/aircraft/ares_c.toml is such a file, its comments' cg-dependent numbers, e.g. the legs' lead on the
cg, then updated by hand), DIR/log.jsonl (every candidate) and prints the claims of
the best set. Reproducible: --seed.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "sim" / "aircraft" / "ares_c_v1.toml"
AIRFOILS = ROOT / "sim" / "airfoils"

#: Unknowns and the range a designer of a 2 m, 40 N aircraft would accept.
RANGES = {
    # geometry (needs a database build)
    # sections at the centreline / centre-body edge / outer-wing root / tip (the shipped UIUC files); the
    # outer wing is its own folding panel, so its root section may differ from the centre body's edge
    "airfoils": ["s8036/sd7062/sd7062/sd7037", "sd7062/sd7062/sd7062/sd7037", "s8036/s8036/s8036/sd7062",
                 "sd7062/sd7037/sd7037/sd7037", "sd7037/sd7037/sd7062/sd7037"],
    "root_twist_deg": (-2.0, 3.0),     # centre-body incidence relative to the fuselage datum
    "washout_deg": (-4.0, 0.0),        # outer-wing tip twist
    "tail_scale": (0.8, 1.3),          # tail panel length and chords (tail volume ~0.25..0.6)
    "boom_m": (0.30, 0.60),            # hinge to tail pivot
    "flaperon_chord": (0.15, 0.30),    # flaperon chord fraction (span 0.45..0.95 of the semispan kept)
    # on the same database
    "battery_x_m": (-0.15, 0.25),      # nose pod to the centre-body spar: cg ~0.10..0.23 m
    "structure_iyy": (0.01, 0.06),     # distributed structure's own pitch inertia (kg m^2)
    "parasite_m2": (0.002, 0.012),     # CD0 +0.004..+0.021 on S
    "prop_z_m": (-0.05, 0.05),         # thrust line above/below the datum
    "prop_angle_deg": (-4.0, 4.0),     # thrust line inclination
}
GEOMETRY_KEYS = ("airfoils", "root_twist_deg", "washout_deg", "tail_scale", "boom_m", "flaperon_chord")
#: With --place-cg the battery (the cg) is not sampled but placed by bisection where the short period
#: splits into real roots at this trim alpha (flaperon 5 deg): the small static margin of Fig. 10.
SPLIT_ALPHA_DEG = -2.0


def _sub(text: str, pattern: str, repl: str, count: int = 1) -> str:
    new, n = re.subn(pattern, repl, text, count=count, flags=re.M)
    if n != count:
        raise RuntimeError(f"template edit {pattern!r}: {n} matches, expected {count}")
    return new


def aircraft_text(p: dict, template: str | None = None, airfoil_dir: str | None = None) -> str:
    """The aircraft file for parameter set ``p`` (edits of the shipped ARES-C file); ``airfoil_dir``
    replaces the relative airfoil folder for a file written outside sim/aircraft."""
    t = template or TEMPLATE.read_text()
    if airfoil_dir:
        t = _sub(t, r'^airfoil_dirs = \["\.\./airfoils"\]$', f"airfoil_dirs = [{json.dumps(str(airfoil_dir))}]")
    cl, edge, root, tip = p["airfoils"].split("/")
    # via placeholders: a section named like a landed one must not be renamed again
    t = _sub(t, r'^  airfoil = "s8036"$', '  airfoil = "@CL@"')
    t = _sub(t, r'^  airfoil = "sd7062"$', '  airfoil = "@EDGE@"')
    t = _sub(t, r'^  airfoil = "sd7062"$', '  airfoil = "@ROOT@"')
    t = _sub(t, r'^  airfoil = "sd7037"$', '  airfoil = "@TIP@"')
    t = t.replace("@CL@", cl).replace("@EDGE@", edge).replace("@ROOT@", root).replace("@TIP@", tip)
    # the centre body's two stations and the outer wing's root: twist 0.0 -> root twist
    t = _sub(t, r"^  twist_deg = 0\.0$", f"  twist_deg = {p['root_twist_deg']:.3f}", count=3)
    t = _sub(t, r"^  twist_deg = -2\.0    # washout$", f"  twist_deg = {p['root_twist_deg'] + p['washout_deg']:.3f}"
             "    # washout")
    t = _sub(t, r"^  chord_fraction = 0\.25$", f"  chord_fraction = {p['flaperon_chord']:.3f}")
    k = p["tail_scale"]
    t = _sub(t, r"^  chord_m = 0\.20$", f"  chord_m = {0.20 * k:.4f}")
    t = _sub(t, r"^  chord_m = 0\.16$", f"  chord_m = {0.16 * k:.4f}")
    t = _sub(t, r"0\.268\b", f"{0.268 * k:.4f}", count=4)
    t = _sub(t, r"-0\.225\b", f"{-0.225 * k:.4f}", count=3)
    L = p["boom_m"]
    t = _sub(t, r"^length_m = 0\.40 ", f"length_m = {L:.4f} ")
    t = _sub(t, r"^x_m = 0\.20          # mid-boom", f"x_m = {L / 2:.4f}          # mid-boom")
    t = _sub(t, r"^iyy_kg_m2 = 0\.0013 ", f"iyy_kg_m2 = {0.10 * L * L / 12:.5f} ")
    t = _sub(t, r"^x_m = 0\.40\nz_m = -0\.02$", f"x_m = {L:.4f}\nz_m = -0.02")
    t = _sub(t, r"^x_m = -0\.06         # nose pod", f"x_m = {p['battery_x_m']:.4f}         # nose pod")
    t = _sub(t, r"^iyy_kg_m2 = 0\.02$", f"iyy_kg_m2 = {p['structure_iyy']:.4f}")
    t = _sub(t, r"^drag_area_m2 = 0\.006$", f"drag_area_m2 = {p['parasite_m2']:.5f}")
    t = _sub(t, r"^x_m = 0\.0\nz_m = 0\.0\nangle_deg = 0\.0$",
             f"x_m = 0.0\nz_m = {p['prop_z_m']:.4f}\nangle_deg = {p['prop_angle_deg']:.3f}")
    return t


def shipped_text(p: dict, score_line: str = "") -> str:
    """``aircraft_text`` with the provenance header of sim/aircraft/ares_c.toml (the shipped default)."""
    t = aircraft_text(p)
    head = t[:t.index("schema = 1")]
    vals = "\n".join(f"#    {k} = {v:.4g}" if isinstance(v, float) else f"#    {k} = {v}" for k, v in p.items())
    new_head = f"""\
# ARES-C: the morphing, perching derivative of the ARES Mars scout (paper: "Longitudinal Dynamics of a
# Perching Aircraft"), perchlink's default aircraft. Span ~2 m and weight ~40 N are the paper's; the rest
# is the first-guess airframe (ares_c_v1.toml: its "where the numbers come from") with its
# unknowns (cg and mass layout, inertia, tail size, boom length, incidences, airfoils, flaperon chord,
# parasite drag, propulsion line) searched by scripts/calibrate_ares_c.py within a designer's ranges for
# a 2 m, 40 N aircraft (RANGES there) against the claims of perchlink.reporting.claims.
# Geometry frame: x aft from the nose, y right, z up, metres; angles in degrees. Schema: README.md here.
#
# The parameters found{score_line}.
# airfoils: centreline / centre-body edge / outer-wing root / tip; battery and structure: the mass items
# below; prop: the thrust line; twist: centre body (tip = root + washout):
{vals}
# The decisive one is the cg: the battery sits in the centre body so that the static margin is ~5-10 %
# of c_bar (v1: ~25-28 %), where the short period splits into real roots below alpha -2 deg (Fig. 10).
# Everything else (structure, contact points, perch grasp, actuators, database axes) is v1's; comments
# below that quote v1's cg (e.g. the legs' lead on the cg) refer to it until edited.
"""
    t = new_head + "\n" + t[len(head):]
    t = _sub(t, r'^name = "ARES-C v1"$', 'name = "ARES-C"')
    t = _sub(t, r"         # nose pod ahead of the centre-body leading edge$",
             "         # calibrated: in the centre body")
    return t


def landed() -> dict:
    """The first-guess ares_c_v1.toml's values of the parameters."""
    return {"airfoils": "s8036/sd7062/sd7062/sd7037", "root_twist_deg": 0.0, "washout_deg": -2.0, "tail_scale": 1.0,
            "boom_m": 0.40, "flaperon_chord": 0.25,
            "battery_x_m": -0.06, "structure_iyy": 0.02, "parasite_m2": 0.006, "prop_z_m": 0.0,
            "prop_angle_deg": 0.0}


def sample(rng, keys, base: dict) -> dict:
    p = dict(base)
    for k in keys:
        r = RANGES[k]
        p[k] = r[rng.integers(len(r))] if isinstance(r, list) else float(rng.uniform(*r))
    return p


def clip(p: dict) -> dict:
    return {k: (v if isinstance(RANGES[k], list) else float(np.clip(v, *RANGES[k]))) for k, v in p.items()}


def penalty(meas: dict, claims) -> float:
    """Failed claims, plus a continuous distance for the numeric ones (so the search has a slope)."""
    s = float(sum(not c.passed for c in claims))

    def band(x, lo, hi):
        return 0.0 if not math.isfinite(x) else max(lo - x, 0.0, x - hi)

    s += 0.2 * sum(band(meas["alpha_min_thrust_deg"][d], 2.5, 4.5) if math.isfinite(meas["alpha_min_thrust_deg"][d])
                   else 3.0 for d in (5.0, 10.0))
    s += 0.2 * sum(band(v, 6.5, 9.5) if math.isfinite(v) else 3.0 for v in meas["alpha_min_power_deg"].values())
    tw = [r[3] for rows in meas["fig9"].values() for r in rows]
    s += 5.0 * (band(min(tw), 0.067, 0.15) + band(max(tw), 0.067, 0.15)) if tw else 3.0
    neg = [r for r in meas["fig10"] if r["alpha_deg"] < 0 and r["trimmable"]]
    if neg:  # claim 8: push the negative-alpha short period toward critical damping
        z = [r["sp_zeta"] for r in neg if math.isfinite(r["sp_zeta"])]
        s += 0.5 * max(0.0, 1.0 - max(z)) if z else 0.0
    s += 0.1 * sum(not r["trimmable"] for r in meas["fig10"])
    pe = meas["maneuvers"]["perch"]
    pu = meas["maneuvers"]["pitch_up"]
    dde_pe = pe["delta_e_deg"][1] - pe["delta_e_deg"][0]  # claim 11: the perch holds its ruddervator
    s += 0.3 * max(0.0, abs(dde_pe) - 0.3)
    if "alpha_peak_deg" in pe:
        s += 0.3 * (band(pe["alpha_peak_deg"], 5.0, 6.0) + band(pu["alpha_peak_deg"], 7.0, 9.0))
    return s


def evaluate(model, sim: bool):
    from perchlink.reporting.claims import evaluate as ev
    from perchlink.reporting.claims import measure

    try:
        meas = measure(model, simulate_maneuvers=sim)
    except Exception as e:  # an untrimmable maneuver, a crash: the candidate is out
        return None, None, 1e3, f"{type(e).__name__}: {e}"
    claims = ev(meas)
    return meas, claims, penalty(meas, claims), ""


def split_at(model, alpha_deg: float) -> bool | None:
    """True when the short period is split into real roots at this trim alpha (flaperon 5 deg),
    None when the point does not trim."""
    from perchlink.dynamics.modes import linear_modes
    from perchlink.dynamics.trim import trim

    tp = trim(model, math.radians(alpha_deg), {"delta_a": math.radians(5.0)})
    if not tp.trimmable:
        return None
    return not any(m.name == "short_period" for m in linear_modes(model, tp)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--geometries", type=int, default=8, help="random geometries (plus the landed one)")
    ap.add_argument("--inner", type=int, default=12, help="mass/propulsion/drag samples per geometry")
    ap.add_argument("--finalists", type=int, default=5, help="candidates simulated after the coarse stage")
    ap.add_argument("--refine", type=int, default=16, help="(1+1) evolution steps on the best (simulated)")
    ap.add_argument("--place-cg", action="store_true",
                    help=f"place the battery where the short period splits at alpha {SPLIT_ALPHA_DEG} deg")
    ap.add_argument("--start", default=None, help="JSON file with a parameter set to add to the geometries")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--out", default="calibration", help="output folder")
    args = ap.parse_args(argv)

    from perchlink.aero.database import build_database
    from perchlink.dynamics.model import FlightModel
    from perchlink.geometry.aircraft import load_aircraft
    from perchlink.reporting.claims import CLAIM_AXES

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "log.jsonl").open("w")
    rng = np.random.default_rng(args.seed)
    template = TEMPLATE.read_text()
    dbs: dict[str, object] = {}
    t0 = time.perf_counter()
    n_eval = [0]
    n_build = [0]

    def model_for(p):
        key = json.dumps({k: p[k] for k in GEOMETRY_KEYS}, sort_keys=True)
        path = out / "candidate.toml"
        path.write_text(aircraft_text(p, template, AIRFOILS))
        ac = load_aircraft(path)
        if key not in dbs:
            if len(dbs) > 16:
                dbs.pop(next(iter(dbs)))
            dbs[key] = build_database(ac, axes=CLAIM_AXES)
            n_build[0] += 1
        return FlightModel(ac, dbs[key])

    def place(p):
        """Bisection on the battery position for the short-period split at SPLIT_ALPHA_DEG."""
        if not args.place_cg:
            return p
        lo, hi = RANGES["battery_x_m"]
        if split_at(model_for(dict(p, battery_x_m=lo)), SPLIT_ALPHA_DEG) is not False or \
                not split_at(model_for(dict(p, battery_x_m=hi)), SPLIT_ALPHA_DEG):
            return p  # no split within the range: keep the sampled battery
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            r = split_at(model_for(dict(p, battery_x_m=mid)), SPLIT_ALPHA_DEG)
            if r is None:
                return p
            lo, hi = (lo, mid) if r else (mid, hi)
        return dict(p, battery_x_m=hi)

    def run(p, sim):
        n_eval[0] += 1
        try:
            p = place(p)
            model = model_for(p)
        except Exception as e:
            return p, None, None, 1e3, f"{type(e).__name__}: {e}"
        meas, claims, s, err = evaluate(model, sim)
        rec = {"params": p, "sim": sim, "score": s, "error": err,
               "failed": [c.number for c in claims if not c.passed] if claims else None,
               "t": round(time.perf_counter() - t0, 1)}
        log.write(json.dumps(rec) + "\n")
        log.flush()
        return p, meas, claims, s, err

    coarse = []
    geoms = [landed()] + [sample(rng, GEOMETRY_KEYS, landed()) for _ in range(args.geometries)]
    if args.start:
        geoms.insert(0, dict(landed(), **json.loads(Path(args.start).read_text())["params"]))
    inner_keys = [k for k in RANGES if k not in GEOMETRY_KEYS]
    for gi, g in enumerate(geoms):
        cands = [g] + [sample(rng, inner_keys, g) for _ in range(args.inner)]
        for p in cands:
            p, _, claims, s, err = run(p, sim=False)
            coarse.append((s, p))
        best = min(coarse, key=lambda x: x[0])
        print(f"geometry {gi + 1}/{len(geoms)}: best score so far {best[0]:.2f} ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr)
    coarse.sort(key=lambda x: x[0])
    final = []
    for s, p in coarse[:args.finalists]:
        p, _, claims, s2, _ = run(p, sim=True)
        final.append((s2, p))
        print(f"finalist {s:.2f} -> {s2:.2f}", file=sys.stderr)
    final.sort(key=lambda x: x[0])
    best_s, best_p = final[0]
    sigma = 0.12
    cont = [k for k in RANGES if not isinstance(RANGES[k], list)]
    for i in range(args.refine):  # (1+1)-ES with the 1/5th rule; geometry moves half the time
        move_geom = rng.random() < 0.5
        keys = [k for k in cont if (k in GEOMETRY_KEYS) == move_geom]
        p = dict(best_p)
        for k in keys:
            p[k] = p[k] + sigma * (RANGES[k][1] - RANGES[k][0]) * rng.standard_normal()
        p = clip(p)
        p, _, _, s, _ = run(p, sim=True)
        if s < best_s - 1e-9:
            best_s, best_p = s, p
            sigma = min(sigma * 1.5, 0.3)
        else:
            sigma = max(sigma * 0.85, 0.01)
        print(f"refine {i + 1}/{args.refine}: best {best_s:.2f}, sigma {sigma:.3f}", file=sys.stderr)
    (out / "best.toml").write_text(shipped_text(best_p, f" (score {best_s:.2f}, seed {args.seed})"))
    (out / "best.json").write_text(json.dumps({"params": best_p, "score": best_s}, indent=1))
    model = model_for(best_p)
    meas, claims, s, _ = evaluate(model, True)
    print(json.dumps(best_p, indent=1))
    for c in claims:
        print(f"{c.number:2d} {'pass' if c.passed else 'FAIL'}  {c.value}")
    print(f"evaluations {n_eval[0]}, database builds {n_build[0]}, {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

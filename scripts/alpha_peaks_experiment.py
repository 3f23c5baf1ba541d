"""How the flying of the paper's maneuvers moves the angle-of-attack peaks (issue 14, claim 15).

The paper feeds the trim solutions along the path as commanded inputs over t = 10..30 s and reports
alpha peaks of 5.5 deg (perch) and 8 deg (pitch-up). perchlink's scenarios do the same (21 trims,
commands linear in time between them, each actuator following its command at its rate limit). This
script flies variants and prints the peak, the overshoot after the maneuver and the settled value:

- ``shipped``: the scenario as shipped (21 trims over 20 s);
- ``2 knots``: the start and end trims only (commands linear end to end);
- ``over 10 s`` / ``over 5 s`` / ``over 1 s``: the same trims compressed into 10, 5 or 1 s;
- ``staircase``: each of the 21 trims commanded as a step when it is reached (held until the next);
- ``step``: the end trim commanded at t = 10 s (the actuators' rate limits shape it);
- ``throttle held``: the trims' surfaces, but the throttle left at its cruise value;
- ``morph first`` / ``elevator first`` (perch only): the morph (iota, theta_b, theta_t) over 10..20 s and
  the ruddervator/throttle over 20..30 s, or the reverse.

    python scripts/alpha_peaks_experiment.py [--aircraft FILE]
"""

from __future__ import annotations

import argparse

import numpy as np

MORPH = ("iota", "theta_b", "theta_t", "delta_a")


def _schedules(model, sc, variant: str):
    from perchlink.dynamics.actuators import PiecewiseLinear
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.simulation.scenario import initial_trim, maneuver_trims

    tp0 = initial_trim(model, sc)
    path = maneuver_trims(model, sc, tp0)
    t0, t1 = sc.maneuver.t_start, sc.maneuver.t_end
    s = np.array([(t - t0) / (t1 - t0) for t, _ in path])
    if variant == "2 knots":
        path, s = [path[0], path[-1]], np.array([0.0, 1.0])
    times = {"over 10 s": 10.0, "over 5 s": 5.0, "over 1 s": 1.0}.get(variant, t1 - t0)
    out = {}
    for n in ACTUATORS:
        v = np.array([tp.config[n] for _, tp in path])
        if variant == "step":
            tt, vv = [0.0, t0, t0], [v[0], v[0], v[-1]]
        elif variant == "staircase":
            ts = t0 + s * (t1 - t0)
            tt, vv = [0.0], [v[0]]
            for k in range(1, len(v)):
                tt += [ts[k], ts[k]]
                vv += [v[k - 1], v[k]]
        elif variant == "throttle held" and n == "throttle":
            tt, vv = [0.0], [v[0]]
        elif variant in ("morph first", "elevator first"):
            first = (n in MORPH) == (variant == "morph first")
            a, b = (t0, 0.5 * (t0 + t1)) if first else (0.5 * (t0 + t1), t1)
            tt, vv = [0.0] + list(a + s * (b - a)), [v[0]] + list(v)
        else:
            tt, vv = [0.0] + list(t0 + s * times), [v[0]] + list(v)
        out[n] = PiecewiseLinear(np.array(tt, float), np.array(vv, float))
    return out


def run(model, variants=None) -> list[dict]:
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.simulator import simulate

    rows = []
    for name in ("perch", "pitch_up"):
        sc = load_scenario(resolve_scenario(name))
        vs = variants or (["shipped", "2 knots", "staircase", "over 10 s", "over 5 s", "over 1 s", "step",
                           "throttle held"]
                          + (["morph first", "elevator first"] if name == "perch" else []))
        for v in vs:
            r = simulate(model, sc, output_rate=20.0, schedules=_schedules(model, sc, v))
            a = np.degrees(r.column("alpha"))
            after = r.t >= sc.maneuver.t_start
            rows.append({"maneuver": name, "variant": v, "alpha_peak_deg": float(a[after].max()),
                         "alpha_min_deg": float(a[after].min()),
                         "t_peak_s": float(r.t[after][np.argmax(a[after])]),
                         "alpha_settled_deg": float(np.mean(a[r.t >= r.t[-1] - 10.0])),
                         "V_end_m_s": float(r.column("V")[-1]), "t_end_s": float(r.t[-1]),
                         "dh_m": float(-r.y[-1, 5] + r.y[0, 5])})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--aircraft", default=None, help="aircraft file or shipped name (default: the default)")
    args = ap.parse_args(argv)
    from perchlink.reporting.claims import claims_model

    model = claims_model(args.aircraft)
    print(f"aircraft {model.aircraft.name} ({model.aircraft.source})")
    print("| maneuver | variant | alpha peak (deg) | at t (s) | alpha min (deg) | settled (deg) | V end (m/s) |"
          " dh (m) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in run(model):
        flag = "" if r["t_end_s"] >= 59.99 else f" (ended at {r['t_end_s']:.1f} s)"
        print(f"| {r['maneuver']} | {r['variant']} | {r['alpha_peak_deg']:.2f} | {r['t_peak_s']:.1f} | "
              f"{r['alpha_min_deg']:.2f} | {r['alpha_settled_deg']:.2f} | {r['V_end_m_s']:.2f} | "
              f"{r['dh_m']:.1f}{flag} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Short-period identification accuracy on aircraft variants: bias and spread over noise seeds.

Each variant of an aircraft file flies the first 9 s of the ``doublet`` scenario from its trim at 3 deg, with
the scenario's ruddervator doublet replaced by the accuracy flights' own input (``--input``, default
``DESIGN``: three 1 deg doublets of 0.2 s half period, 1 s apart, from 2 s), with the typical sensor noise
(``perchlink simulate --noise``'s telemetry), once per seed; ``compare`` identifies the short period from the
log, and the reference is the variant's own ``linear_modes`` at the trim for the true angle of attack before
the input (``/sim/state``). Seed 0 is the same flight with noise-free telemetry
(identified with the typical noise's weights, ``typical_weights``): what is left there is not noise.
``--input doublet:1:0.4`` flies the scenario's own doublet (1 deg, 0.4 s half period), as the table before.

Variants (made from the aircraft file, never written into the repository):

* ``tail80`` / ``tail120``: the tail's chords x0.8 / x1.2 (its own aero database, built in seconds);
* ``cgaft`` / ``cgfwd``: every body and outer-wing mass item 8 mm aft / 16 mm forward (2.5 / 5 % of the
  ARES-C's c_bar; the calibrated ARES-C, static margin 5-10 %, has no oscillatory short period 16 mm aft);
* ``mass80`` / ``mass120``: every mass item's mass and own inertia x0.8 / x1.2 (cg unchanged, I_y scaled);
* ``iyy70`` / ``iyy130``: I_y about the cg x0.7 / x1.3 at the same mass and cg (a massless item at the cg
  carrying the difference);
* ``mix``: tail x0.85, cg 5 mm aft, mass x1.1, I_y x0.8; ``mix2``: tail x1.1, cg 8 mm forward, mass x0.9,
  I_y x1.2 (combinations the fit was not tuned on);
* ``new_*`` (``NEW_VARIANTS``, not in the table before the input design and the edge lead were chosen on the
  nominal aircraft only): ``new_cgfwd_iyy120`` cg 10 mm forward with I_y x1.2, ``new_tail90_mass110`` tail x0.9
  with mass x1.1, ``new_tail115_cgaft_iyy85`` tail x1.15, cg 4 mm aft, mass x0.95, I_y x0.85,
  ``new_mass90_iyy60`` mass x0.9 with I_y x0.6.

    python scripts/identify_accuracy_table.py --aircraft ares_c ares_c_v1 --seeds 0 1 2 3 4 5 \
        --json out.json > table.md

Prints a Markdown table per aircraft (docs/compare.md). About 1 s per flight and fit, plus a few seconds
per tail variant for its aero database.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
SIM_AIRCRAFT = ROOT / "sim" / "aircraft"

#: name -> (tail chord scale, cg shift aft in m, mass scale, I_y scale)
VARIANTS = {
    "nominal": (1.0, 0.0, 1.0, 1.0),
    "tail80": (0.8, 0.0, 1.0, 1.0),
    "tail120": (1.2, 0.0, 1.0, 1.0),
    "cgaft": (1.0, 0.008, 1.0, 1.0),
    "cgfwd": (1.0, -0.016, 1.0, 1.0),
    "mass80": (1.0, 0.0, 0.8, 1.0),
    "mass120": (1.0, 0.0, 1.2, 1.0),
    "iyy70": (1.0, 0.0, 1.0, 0.7),
    "iyy130": (1.0, 0.0, 1.0, 1.3),
    "mix": (0.85, 0.005, 1.1, 0.8),
    "mix2": (1.1, -0.008, 0.9, 1.2),
}
#: Variants neither aircraft's table had when the input design was chosen (on the nominal aircraft alone).
NEW_VARIANTS = {
    "new_cgfwd_iyy120": (1.0, -0.010, 1.0, 1.2),
    "new_tail90_mass110": (0.9, 0.0, 1.1, 1.0),
    "new_tail115_cgaft_iyy85": (1.15, 0.004, 0.95, 0.85),
    "new_mass90_iyy60": (1.0, 0.0, 0.9, 0.6),
}
VARIANTS.update(NEW_VARIANTS)
#: The accuracy flights' input (``input_commands``): three 1 deg doublets of 0.2 s half period, 1 s apart. The
#: scenario's single 0.4 s doublet puts its energy near 6 rad/s, below the ARES-C's short period (8-16 rad/s),
#: and its alpha excursion (1.8 deg on the default) crosses the aero table's alpha knot at 2 deg and the
#: ruddervator knot at 0 deg, where the calibrated aircraft's Cm_alpha changes from -0.525 to -0.45: its own
#: nonlinearity then biased wn by -3 % noise-free. Shorter doublets centre the input's spectrum on the mode
#: (the peak of a doublet's is near 2.3 / half period = 12 rad/s) and move alpha less; three of them give the
#: fit three times the data in one input window (CLUSTER_S: edges under 2 s apart are one transient).
DESIGN = "doublet:1:0.2:3:1.0"
#: Frames whose mass items move with the cg and inertia changes (boom and tail items stay on the boom).
FIXED_FRAMES = ("body", "outer_wing")


def aircraft_file(name: str) -> Path:
    p = Path(name)
    if p.is_file():
        return p
    p = SIM_AIRCRAFT / (name if name.endswith(".toml") else f"{name}.toml")
    if not p.is_file():
        raise SystemExit(f"no aircraft file {name!r} (looked for {p})")
    return p


def tail_variant_file(base: Path, scale: float, workdir: Path) -> Path:
    """A copy of ``base`` with the tail's chords scaled (and its airfoil folder made absolute)."""
    text = base.read_text()
    airfoils = (base.parent / "../airfoils").resolve().as_posix()
    text = re.sub(r'^airfoil_dirs = \["\.\./airfoils"\]', f'airfoil_dirs = ["{airfoils}"]', text, count=1, flags=re.M)
    tag = f"tail{round(scale * 100)}"
    text = re.sub(r'^name = "([^"]*)"', lambda m: f'name = "{m.group(1)} {tag}"', text, count=1, flags=re.M)
    if scale != 1.0:
        pre, rest = text.split('name = "tail"', 1)
        tail, post = rest.split("[boom]", 1)
        tail, n = re.subn(r"chord_m = ([0-9.]+)", lambda m: f"chord_m = {float(m.group(1)) * scale:.5f}", tail)
        if n == 0:
            raise SystemExit(f"{base}: no tail chords found to scale")
        text = pre + 'name = "tail"' + tail + "[boom]" + post
    out = workdir / f"{base.stem}_{tag}.toml"
    out.write_text(text)
    return out


def mass_variant(aircraft, *, cg_shift: float = 0.0, mass: float = 1.0, inertia: float = 1.0):
    """The aircraft with its mass items changed (module docstring); the aero database is unchanged."""
    from perchlink.geometry.aircraft import MassItem, mass_properties

    items = list(aircraft.masses)
    if mass != 1.0:
        items = [dataclasses.replace(it, mass=it.mass * mass, iyy=it.iyy * mass) for it in items]
    if cg_shift:
        items = [dataclasses.replace(it, x=it.x + cg_shift) if it.frame in FIXED_FRAMES else it for it in items]
    if inertia != 1.0:
        _, xc, zc, i0 = mass_properties(dataclasses.replace(aircraft, masses=tuple(items)), {})
        items.append(MassItem("inertia change", 0.0, xc, zc, (inertia - 1.0) * i0, "body"))
    return dataclasses.replace(aircraft, masses=tuple(items), name=f"{aircraft.name} (mass items changed)")


class Variants:
    """Flight models of the variants of one aircraft file (tail variants' databases built once)."""

    def __init__(self, base: Path, workdir: Path):
        self.base, self.workdir, self._tails = base, workdir, {}

    def model(self, name: str):
        from perchlink.dynamics import load_model
        from perchlink.dynamics.model import FlightModel

        tail, cg, mass, inertia = VARIANTS[name]
        if tail not in self._tails:
            self._tails[tail] = load_model(tail_variant_file(self.base, tail, self.workdir))
        m0 = self._tails[tail]
        if (cg, mass, inertia) == (0.0, 1.0, 1.0):
            return m0
        return FlightModel(mass_variant(m0.aircraft, cg_shift=cg, mass=mass, inertia=inertia), m0.db, m0.env)


def input_commands(design: str, t0: float = 2.0):
    """Ruddervator commands of an excitation design: ``doublet:AMP_DEG:HALF_S[:N:GAP_S]`` (N doublets GAP_S
    apart; the scenario's is ``doublet:1:0.4``) or ``3211:AMP_DEG:DT_S`` (the 3-2-1-1 multistep, +A for 3 dt,
    -A 2 dt, +A dt, -A dt). Every pulse must span two samples of the 10 Hz actuator log at least: the edge
    finder (``segments.fast_edges``) takes a change for an edge only when both neighbouring sample intervals
    change less than a third of it, so pulses of 0.15 s are not found and the fit, given them as 0.1 s ramps,
    is off by +17..+42 % in wn (measured on the nominal aircraft)."""
    from perchlink.simulation.scenario import Command

    kind, amp, dt, *rep = design.split(":")
    a, dt = math.radians(float(amp)), float(dt)
    if kind == "doublet":
        n, gap = (int(rep[0]), float(rep[1])) if rep else (1, 0.0)
        return [Command("delta_e", "doublet", t0 + k * (2 * dt + gap), t0 + k * (2 * dt + gap) + 2 * dt, None, a)
                for k in range(n)]
    if kind == "3211":
        steps = [(0, a), (3, -2 * a), (5, 2 * a), (6, -2 * a), (7, a)]
        return [Command("delta_e", "step", t0 + k * dt, t0 + k * dt, None, d) for k, d in steps]
    raise SystemExit(f"unknown input design {design!r}")


def fly(model, out: Path, seed: int, *, duration: float = 9.0, design: str | None = DESIGN) -> Path:
    """The doublet scenario's first ``duration`` s with noisy telemetry (seed 0: noise-free telemetry);
    ``design`` (``input_commands``) replaces its ruddervator doublet (None: the scenario's own)."""
    from perchlink.recording.recorder import Recorder
    from perchlink.simulation.run import record_result
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.simulation.sensors import SensorLevels
    from perchlink.simulation.simulator import simulate
    from perchlink.sitl.telemetry import batch_telemetry

    sc = dataclasses.replace(load_scenario(resolve_scenario("doublet")), duration=duration)
    if design is not None:
        d0 = next(c for c in sc.commands if c.kind == "doublet")
        sc = dataclasses.replace(sc, commands=tuple(input_commands(design, d0.t_start)) +
                                 tuple(c for c in sc.commands if c is not d0 and c.t_start >= duration))
    result = simulate(model, sc)
    levels = SensorLevels() if seed == 0 else SensorLevels.typical()
    with Recorder.mcap(out, aircraft=model.aircraft, foxglove=False) as rec:
        record_result(rec, result, telemetry=batch_telemetry(rec, model, seed=seed, levels=levels))
    return out


def own_prediction(model, log_path: Path, t0: float):
    """The short period of ``linear_modes`` at the trim for the true alpha over the second before ``t0``."""
    from perchlink.dynamics.modes import linear_modes
    from perchlink.dynamics.trim import trim
    from perchlink.recording.reader import read_log

    s = read_log(log_path).arrays("/sim/state")
    pre = (s["t"] >= t0 - 1.0) & (s["t"] <= t0 + 0.5)
    tp = trim(model, float(np.mean(s["alpha"][pre])), {})
    return {x.name: x for x in linear_modes(model, tp)[0]}.get("short_period")


@contextlib.contextmanager
def typical_weights():
    """The short-period fit weighted by the typical sensor noise (``SensorLevels.typical``) at least: on
    noise-free telemetry compare's noise levels are ~0, every model error is then many times the "noise", and
    the fit leaves the accelerometers out (``identify.ACCEL_MAX_RESIDUAL``): not the fit the noisy flights get.
    Seed 0 is identified so, to show what the fit itself leaves without noise."""
    from perchlink.analysis import identify
    from perchlink.simulation.sensors import SensorLevels

    lv, fit = SensorLevels.typical(), identify.fit_short_period

    def weighted(*a, **k):
        k["sigma_q"] = max(k.get("sigma_q", 0.0), lv.gyro_noise)
        k["sigma_a"] = max(k.get("sigma_a", 0.0), lv.alpha_noise)
        k["sigma_acc"] = max(k.get("sigma_acc", 0.0), lv.accel_noise)
        return fit(*a, **k)

    identify.fit_short_period = weighted
    try:
        yield
    finally:
        identify.fit_short_period = fit


def identify_first_short_period(model, log_path: Path, *, noise_free: bool = False) -> dict:
    """compare's first short-period record against the variant's own prediction (``noise_free``: weighted as
    ``typical_weights``)."""
    from perchlink.analysis.compare import compare_log

    with typical_weights() if noise_free else contextlib.nullcontext():
        c = compare_log(log_path, model)
    sp = next(x for x in c.modes if x["name"] == "short_period")
    p = own_prediction(model, log_path, sp["t0_s"])
    if p is None or not math.isfinite(p.zeta):
        raise LookupError("the variant's own linear model has no oscillatory short period")
    i = sp["identified"]
    zeta, note = i["zeta"], ""
    if not math.isfinite(zeta):  # real fitted roots: the equivalent damping ratio -trace / (2 sqrt det) > 1
        fit = next(r for r in c.identified if r.mode == "short_period").fit or {}
        zeta, note = fit.get("zeta_equivalent", math.nan), "real roots: zeta is the equivalent damping ratio"
    return {"verdict": sp["verdict"], "wn": i["wn_rad_s"], "zeta": zeta, "wn_sigma": i["wn_sigma"],
            "zeta_sigma": i["zeta_sigma"], "wn_pred": p.wn, "zeta_pred": p.zeta,
            "wn_err": i["wn_rad_s"] / p.wn - 1.0, "zeta_err": zeta - p.zeta, "note": note,
            "control_power": sp.get("control_power"), "record": sp}


def _stats(rows: list[dict]) -> dict:
    e = np.array([r["wn_err"] for r in rows])
    z = np.array([r["zeta_err"] for r in rows])

    def sd(x):
        return float(np.std(x, ddof=1)) if len(x) > 1 else math.nan

    return {"n": len(rows), "wn_mean": float(np.mean(e)), "wn_sd": sd(e), "wn_max": float(np.max(np.abs(e))),
            "z_mean": float(np.mean(z)), "z_sd": sd(z), "z_max": float(np.max(np.abs(z))),
            "wn_sigma": float(np.mean([r["wn_sigma"] / r["wn_pred"] for r in rows])),
            "z_sigma": float(np.mean([r["zeta_sigma"] for r in rows])),
            "wn_ok": int(np.sum(np.abs(e) < 0.03)), "z_ok": int(np.sum(np.abs(z) < 0.05))}


def markdown(base: str, table: dict[str, dict]) -> str:
    out = [f"**{base}** (seeds with noise; seed 0 noise-free):", "",
           "| variant | predicted wn, zeta | noise-free wn, zeta error | wn error mean (sd), max | 1-sigma wn | "
           "zeta error mean (sd), max | 1-sigma zeta | within 3 % / 0.05 |", "|---|---|---|---|---|---|---|---|"]
    for name, t in table.items():
        s, z0 = t["stats"], t.get("noise_free")
        if s is None:
            out.append(f"| {name} | {t.get('note', '')} | | | | | | |")
            continue
        nf = f"{100 * z0['wn_err']:+.2f} %, {z0['zeta_err']:+.3f}" if z0 else ""
        out.append(f"| {name} | {t['wn_pred']:.2f}, {t['zeta_pred']:.3f} | {nf} | {100 * s['wn_mean']:+.2f} % "
                   f"({100 * s['wn_sd']:.2f}), {100 * s['wn_max']:.2f} % | {100 * s['wn_sigma']:.2f} % | "
                   f"{s['z_mean']:+.3f} ({s['z_sd']:.3f}), {s['z_max']:.3f} | {s['z_sigma']:.3f} | "
                   f"{s['wn_ok']}/{s['n']}, {s['z_ok']}/{s['n']} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aircraft", nargs="+", default=["ares_c"], help="aircraft files or names in sim/aircraft")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4, 5])
    ap.add_argument("--json", type=Path, help="write every run's numbers here")
    ap.add_argument("--input", default=DESIGN, help=f"the ruddervator input (input_commands; default {DESIGN})")
    ap.add_argument("--edge-lead", type=float, help="identify.EDGE_LEAD (0: the fitted edge bounded at its sample)")
    ap.add_argument("--no-accel", action="store_true", help="fit q and alpha only (identify.USE_ACCEL off)")
    args = ap.parse_args(argv)
    if args.no_accel:
        from perchlink.analysis import identify

        identify.USE_ACCEL = False
    if args.edge_lead is not None:
        from perchlink.analysis import identify

        identify.EDGE_LEAD = args.edge_lead
    everything = {}
    with tempfile.TemporaryDirectory() as td:
        work = Path(td)
        for base_name in args.aircraft:
            base = aircraft_file(base_name)
            vs = Variants(base, work)
            table = {}
            for name in args.variants:
                m = vs.model(name)
                runs = {}
                for seed in args.seeds:
                    try:
                        runs[seed] = identify_first_short_period(m, fly(m, work / f"{name}_{seed}.mcap", seed,
                                                                                design=args.input),
                                                                 noise_free=seed == 0)
                    except (StopIteration, LookupError) as exc:
                        runs[seed] = {"error": repr(exc)}
                    r = runs[seed]
                    if "error" not in r:
                        print(f"{base.stem} {name} seed {seed}: wn {r['wn']:.3f} vs {r['wn_pred']:.3f} "
                              f"({100 * r['wn_err']:+.2f} %, 1-sigma {100 * r['wn_sigma'] / r['wn_pred']:.2f} %), "
                              f"zeta {r['zeta']:.3f} vs {r['zeta_pred']:.3f} ({r['zeta_err']:+.3f}, "
                              f"1-sigma {r['zeta_sigma']:.3f}) {r['verdict']} {r['note']}", file=sys.stderr, flush=True)
                    else:
                        print(f"{base.stem} {name} seed {seed}: {r['error']}", file=sys.stderr, flush=True)
                noisy = [r for s, r in runs.items() if s != 0 and "error" not in r]
                ok = [r for r in runs.values() if "error" not in r]
                table[name] = {"stats": _stats(noisy) if noisy else None,
                               "noise_free": runs.get(0) if runs.get(0) and "error" not in runs[0] else None,
                               "wn_pred": ok[0]["wn_pred"] if ok else math.nan,
                               "zeta_pred": ok[0]["zeta_pred"] if ok else math.nan,
                               "note": "; ".join(r["error"] for r in runs.values() if "error" in r)}
                everything.setdefault(base.stem, {})[name] = {
                    str(s): {k: v for k, v in r.items() if k != "record"} for s, r in runs.items()}
            print(markdown(base.stem, table))
            print()
    if args.json:
        args.json.write_text(json.dumps(everything, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Workflows that compose the layers below (simulation, recording, SITL telemetry, rerun): the
scriptable API behind ``perchlink simulate`` and ``perchlink demo``."""

from __future__ import annotations

import math
import time

from .dynamics.envelope import V_AERO_MIN, run_envelope
from .dynamics.model import ACTUATORS
from .simulation.run import record_result, run_metadata
from .simulation.simulator import simulate


def summarize(result) -> dict:
    a = result.column("alpha")
    V = result.column("V")
    z = result.column("z")
    flying = V >= V_AERO_MIN  # at rest (ground, perch) alpha is atan2 of a creep: not a peak
    return {"scenario": result.scenario.name if result.scenario else "", "duration_s": float(result.t[-1]),
            "samples": len(result.t),
            "alpha_peak_deg": math.degrees(float(a[flying].max())) if flying.any() else math.nan,
            "alpha_final_deg": math.degrees(float(a[-1])) if flying[-1] else math.nan,  # at rest: undefined
            "V_initial_m_s": float(V[0]), "V_final_m_s": float(V[-1]),
            "altitude_change_m": float(-(z[-1] - z[0])), "x_final_m": float(result.y[-1, 4]),
            "delta_e_final_deg": math.degrees(float(result.column("delta_e")[-1])),
            "thrust_final_N": float(result.column("thrust")[-1]), "rhs_evaluations": result.nfev,
            **result.contact_summary()}  # ground, perch, contact events, why a run ended early


def simulate_to_log(model, scenario, out, *, noise: bool = False, seed: int = 0, rerun: bool = False,
                    extra_sinks=(), foxglove=None) -> dict:
    """Simulate and write one MCAP log (truth, commands, events; sensor telemetry with ``noise``;
    the Foxglove topics unless ``foxglove`` is False, see :meth:`perchlink.recording.Recorder.mcap`)."""
    from .recording.recorder import Recorder

    t0 = time.perf_counter()
    result = simulate(model, scenario)
    sim_wall = time.perf_counter() - t0
    aero, aero_events = run_envelope(model, result.t, result.column("alpha"), result.act, ACTUATORS,
                                     V=result.column("V"))
    result.events = sorted(result.events + aero_events, key=lambda e: e[0])  # /sim/event: table excursions
    meta, att = run_metadata(model, scenario, seed=seed if noise else None, kind="simulate",
                             extra={"noise": noise})
    sinks = list(extra_sinks)
    if rerun:
        from .viz.rerun_sink import RerunSink

        sinks.append(RerunSink.live(model.aircraft, name=scenario.name, model=model, scenario=scenario))
    telemetry = None
    with Recorder.mcap(out, metadata=meta, attachments=att, extra_sinks=sinks, aircraft=model.aircraft,
                       foxglove=foxglove) as rec:
        if noise:
            from .sitl.telemetry import batch_telemetry

            telemetry = batch_telemetry(rec, model, seed=seed)
        record_result(rec, result, telemetry=telemetry)
        n = sum(rec.counts().values())
    s = summarize(result)
    s.update(aero)  # aero_status, out_of_table (perchlink.dynamics.envelope)
    s.update({"out": str(out), "messages": int(n), "sim_wall_s": sim_wall,
              "realtime_factor": float(result.t[-1] / max(sim_wall, 1e-9)), "noise": noise,
              "seed": seed if noise else None})
    return s



#: What ``perchlink demo`` flies: (scenario, sensor noise). The doublet's noise seed is fixed.
DEMO_FLIGHTS = (("perch", False), ("pitch_up", False), ("doublet", True))
DEMO_SEED = 3


def run_demo(out_dir="perchlink-demo", *, progress=print, viewer: bool | None = None, aircraft=None) -> dict:
    """``perchlink demo``: build the aero database if missing, fly the perch, the pitch-up and a noisy
    doublet, write their MCAP logs and rerun recordings (a viewer where there is a display, ``.rrd``
    files otherwise; ``viewer`` forces either), compare the doublet with the model (figures and a
    Markdown page too) and return a summary: every file written, the verdicts, timings."""
    from pathlib import Path

    from .aero.database import cache_path
    from .analysis.compare import compare_log
    from .dynamics import load_model
    from .geometry.aircraft import load_aircraft, resolve_aircraft
    from .reporting.compare import comparison_to_rerun, write_report
    from .simulation.scenario import load_scenario, resolve_scenario
    from .viz.view import log_to_rerun, viewer_available

    say = progress or (lambda *a, **k: None)
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    show = viewer_available() if viewer is None else bool(viewer)
    files: dict[str, str] = {}
    timings: dict[str, float] = {}

    ac = load_aircraft(resolve_aircraft(aircraft))
    db = cache_path(ac)
    t = time.perf_counter()
    if db.is_file():
        say(f"[1/5] aero database: cached ({db})")
    else:
        say(f"[1/5] aero database: not found, building it once (lifting line over the morph grid) -> {db}")
    built = not db.is_file()
    model = load_model(aircraft, progress=built)
    timings["database_s"] = time.perf_counter() - t
    if built:
        say(f"      aero database built in {timings['database_s']:.1f} s (cached for the next runs)")

    flights = {}
    for i, (name, noise) in enumerate(DEMO_FLIGHTS):
        t = time.perf_counter()
        sc = load_scenario(resolve_scenario(name))
        path = out / f"{name}.mcap"
        say(f"[2/5] simulate {name}{' (sensor noise, seed %d)' % DEMO_SEED if noise else ''} "
            f"({i + 1}/{len(DEMO_FLIGHTS)}) ...")
        s = simulate_to_log(model, sc, path, noise=noise, seed=DEMO_SEED)
        flights[name] = s
        files[f"{name}.mcap"] = str(path)
        timings[f"simulate_{name}_s"] = time.perf_counter() - t
        say(f"      {name}: {s['duration_s']:.0f} s flown, alpha peak {s['alpha_peak_deg']:.1f} deg, "
            f"{s['messages']} messages -> {path}")

    t = time.perf_counter()
    say("[3/5] compare the doublet with the model (EKF, segments, mode fits) ...")
    c = compare_log(out / "doublet.mcap", model)
    timings["compare_s"] = time.perf_counter() - t
    rep = write_report(c, out / "compare", log_name="doublet.mcap")
    for v in rep.values():
        files[f"compare/{Path(v).name}"] = v

    t = time.perf_counter()
    where = "a rerun viewer" if show else ".rrd files"
    say(f"[4/5] rerun recordings ({where}) ...")
    pair = [out / "perch.mcap", out / "pitch_up.mcap"]
    if show:
        log_to_rerun(pair, model=model, spawn=True, quiet=True)
        comparison_to_rerun(c, out / "doublet.mcap", model, spawn=True, quiet=True)
        files["rerun"] = "viewer"
    else:
        r1 = log_to_rerun(pair, model=model, save=out / "perch+pitch_up.rrd", quiet=True)
        r2 = comparison_to_rerun(c, out / "doublet.mcap", model, save=out / "doublet.rrd", quiet=True)
        files["perch+pitch_up.rrd"] = r1["out"]
        files["doublet.rrd"] = r2["out"]
    timings["rerun_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t_start

    say("[5/5] results")
    for m in c.modes:
        i_, p = m["identified"], m.get("predicted") or {}
        pred = (f" (model {p['wn_rad_s']:.2f} rad/s, zeta {p['zeta']:.2f})" if p else "")
        if m["verdict"] == "not identified":
            say(f"      {m['name']:<13} {m['t0_s']:5.1f}-{m['t1_s']:5.1f} s: not identified ({m['note']})")
            continue
        say(f"      {m['name']:<13} {m['t0_s']:5.1f}-{m['t1_s']:5.1f} s: wn {i_['wn_rad_s']:.2f} rad/s, "
            f"zeta {i_['zeta']:.2f}{pred} [{m['verdict']}]")
    for s in c.trims:
        say(f"      trim {s['t0_s']:5.1f}-{s['t1_s']:5.1f} s at alpha {s['alpha_deg']:.2f} deg [{s['verdict']}]")
    say(f"      doublet vs model: {c.verdict}" + ("" if not c.disagreements else ": " + "; ".join(c.disagreements)))
    say("      files:")
    for k, v in files.items():
        say(f"        {k:<22} {v}")
    if not show:
        say(f"      open the recordings with: rerun {out / 'perch+pitch_up.rrd'} {out / 'doublet.rrd'}")
    say(f"done in {timings['total_s']:.1f} s")
    return {"out_dir": str(out), "files": files, "verdict": c.verdict, "disagreements": c.disagreements,
            "modes": [{k: m[k] for k in ("name", "t0_s", "t1_s", "verdict")} for m in c.modes],
            "trim_segments": [{k: s[k] for k in ("t0_s", "t1_s", "verdict")} for s in c.trims],
            "flights": flights, "viewer": show, "timings_s": timings}

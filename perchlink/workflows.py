"""Workflows that compose the layers below (simulation, recording, SITL telemetry, rerun): the
scriptable API behind ``perchlink simulate`` and ``perchlink demo``."""

from __future__ import annotations

import math
import time

from .simulation.run import record_result, run_metadata
from .simulation.simulator import simulate


def summarize(result) -> dict:
    a = result.column("alpha")
    V = result.column("V")
    z = result.column("z")
    return {"scenario": result.scenario.name if result.scenario else "", "duration_s": float(result.t[-1]),
            "samples": len(result.t), "alpha_peak_deg": math.degrees(float(a.max())),
            "alpha_final_deg": math.degrees(float(a[-1])), "V_initial_m_s": float(V[0]), "V_final_m_s": float(V[-1]),
            "altitude_change_m": float(-(z[-1] - z[0])), "x_final_m": float(result.y[-1, 4]),
            "delta_e_final_deg": math.degrees(float(result.column("delta_e")[-1])),
            "thrust_final_N": float(result.column("thrust")[-1]), "rhs_evaluations": result.nfev}


def simulate_to_log(model, scenario, out, *, noise: bool = False, seed: int = 0, rerun: bool = False,
                    extra_sinks=()) -> dict:
    """Simulate and write one MCAP log (truth, commands, events; sensor telemetry with ``noise``)."""
    from .recording.recorder import Recorder

    t0 = time.perf_counter()
    result = simulate(model, scenario)
    sim_wall = time.perf_counter() - t0
    meta, att = run_metadata(model, scenario, seed=seed if noise else None, kind="simulate",
                             extra={"noise": noise})
    sinks = list(extra_sinks)
    if rerun:
        from .viz.rerun_sink import RerunSink

        sinks.append(RerunSink.live(model.aircraft, name=scenario.name, model=model))
    telemetry = None
    with Recorder.mcap(out, metadata=meta, attachments=att, extra_sinks=sinks) as rec:
        if noise:
            from .sitl.telemetry import batch_telemetry

            telemetry = batch_telemetry(rec, model, seed=seed)
        record_result(rec, result, telemetry=telemetry)
        n = sum(rec.counts().values())
    s = summarize(result)
    s.update({"out": str(out), "messages": int(n), "sim_wall_s": sim_wall,
              "realtime_factor": float(result.t[-1] / max(sim_wall, 1e-9)), "noise": noise,
              "seed": seed if noise else None})
    return s


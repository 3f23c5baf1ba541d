"""Rerun conversion and live-sink benchmark.

    python benchmarks/bench_viz.py [--duration 60] [--rate 250] [--json]

1. Simulates ``perch`` (60 s at 250 Hz by default) into an MCAP log (not timed).
2. Converts it with ``perchlink.viz.view.log_to_rerun`` (send_columns): total wall time, and the
   send part alone (``RunLogger.log_state`` on the read columns), with and without the predicted
   trims/poles.
3. Baseline in the same process: the same /sim/state entities logged row by row with
   ``set_time`` + ``rr.log`` (what a naive converter does); reports the ratio to send_columns.
4. Live sink: the /sim/state payloads fed through ``RerunSink.write`` as the Recorder does, plus
   ``close``; reports the cost per message on the caller's thread (what the loop pays; the worst
   single write too), and including the sender's drain at close, threaded and not.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np


def per_row_baseline(rec, run: str, cols: dict[str, np.ndarray]) -> None:
    """The same state entities as RunLogger.log_state, one rr.log call per entity and row."""
    import rerun as rr

    from perchlink.viz.entities import ACTUATORS, SERIES, TIMELINE, lift_vectors

    t = cols["t"]
    lift = lift_vectors(cols)
    for i in range(len(t)):
        rec.set_time(TIMELINE, duration=np.timedelta64(int(round(t[i] * 1e9)), "ns"))
        th = float(cols["theta"][i])
        rec.log(f"/{run}/world/pos", rr.Transform3D(translation=[cols["x"][i], 0.0, cols["z"][i]], scale=10.0))
        rec.log(f"/{run}/world/pos/aircraft",
                rr.Transform3D(quaternion=[0.0, math.sin(th / 2), 0.0, math.cos(th / 2)]))
        rec.log(f"/{run}/world/pos/aircraft/velocity",
                rr.Arrows3D(vectors=[[cols["u"][i] * 0.1, 0.0, cols["w"][i] * 0.1]], origins=[[0, 0, 0]]))
        rec.log(f"/{run}/world/pos/aircraft/lift", rr.Arrows3D(vectors=[lift[i] * 0.05], origins=[[0, 0, 0]]))
        for key, _, conv in SERIES:
            v = float(cols[key][i])
            rec.log(f"/{run}/plot/{key}/measured", rr.Scalars(math.degrees(v) if conv else v))
        for a in ACTUATORS:
            for suffix, key in (("actual", a), ("cmd", a + "_cmd")):
                v = float(cols[key][i])
                rec.log(f"/{run}/plot/actuators/{a}/{suffix}", rr.Scalars(v if a == "throttle" else math.degrees(v)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import rerun as rr

    from perchlink.dynamics import load_model
    from perchlink.recording.reader import read_log
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.viz.entities import RunLogger
    from perchlink.viz.predict import Predictor
    from perchlink.viz.rerun_sink import RerunSink
    from perchlink.viz.view import log_to_rerun
    from perchlink.workflows import simulate_to_log

    out: dict = {"duration_s": args.duration, "rate_hz": args.rate}
    with tempfile.TemporaryDirectory(prefix="bench-viz-") as d:
        d = Path(d)
        sc = load_scenario(resolve_scenario("perch"))
        sc.duration = args.duration
        sc.output_rate = args.rate
        model = load_model(env=sc.environment)
        log_path = d / "perch.mcap"
        simulate_to_log(model, sc, log_path)
        log = read_log(log_path)
        n = log.topics["/sim/state"]
        out["state_messages"] = n
        out["log_messages"] = log.message_count

        t0 = time.perf_counter()
        s = log_to_rerun(log_path, save=d / "a.rrd", predict=False, quiet=True)
        out["view_total_s"] = time.perf_counter() - t0
        out["view_read_s"] = s["read_s"]
        t0 = time.perf_counter()
        s = log_to_rerun(log_path, save=d / "b.rrd", model=model, quiet=True)
        out["view_total_with_predictions_s"] = time.perf_counter() - t0
        out["trim_evaluations"] = s["runs"][0]["trim_evaluations"]
        out["rrd_bytes"] = (d / "b.rrd").stat().st_size

        t0 = time.perf_counter()
        cols = read_log(log_path).arrays("/sim/state")
        out["read_state_arrays_s"] = time.perf_counter() - t0

        def stream(name):
            rec = rr.RecordingStream("perchlink-bench", recording_id=str(uuid.uuid4()))
            rec.save(str(d / name))
            return rec

        rec = stream("cols.rrd")
        lg = RunLogger(rec, "perch", None)  # no meshes: the same entities as the baseline
        lg.log_static()
        t0 = time.perf_counter()
        lg.log_state(cols)
        rec.flush()
        out["send_columns_s"] = time.perf_counter() - t0
        rec.disconnect()

        rec = stream("cols_full.rrd")
        lg = RunLogger(rec, "perch", model.aircraft, predictor=Predictor(model))
        lg.log_static()
        t0 = time.perf_counter()
        lg.log_state(cols)
        rec.flush()
        out["send_columns_with_mesh_and_predictions_s"] = time.perf_counter() - t0
        rec.disconnect()

        rec = stream("rows.rrd")
        t0 = time.perf_counter()
        per_row_baseline(rec, "perch", cols)
        rec.flush()
        out["per_row_log_s"] = time.perf_counter() - t0
        rec.disconnect()
        out["speedup_send_columns_vs_per_row"] = out["per_row_log_s"] / out["send_columns_s"]

        # live sink: payloads as the Recorder hands them over
        keys = [k for k in cols if k not in ("t",)]
        payloads = []
        for i in range(n):
            p = {k: float(cols[k][i]) for k in keys if cols[k].dtype.kind == "f"}
            p["t"] = p.pop("t_payload", float(cols["t"][i]))
            p["_seq"] = i
            payloads.append(p)
        for label, model_arg, threaded in (("live_sink", None, True), ("live_sink_unthreaded", None, False),
                                           ("live_sink_with_predictions", model, True)):
            sink = RerunSink.save(d / f"{label}.rrd", model.aircraft, name="perch", model=model_arg,
                                  threaded=threaded)
            worst = 0.0
            t0 = time.perf_counter()
            for i, p in enumerate(payloads):
                a = time.perf_counter()
                sink.write("/sim/state", float(cols["t"][i]), p, "perchlink.SimState")
                worst = max(worst, time.perf_counter() - a)
            t_loop = time.perf_counter() - t0
            sink.close()
            t_all = time.perf_counter() - t0
            out[f"{label}_caller_us_per_message"] = t_loop / n * 1e6
            out[f"{label}_worst_write_ms"] = worst * 1e3
            out[f"{label}_total_us_per_message"] = t_all / n * 1e6
            out[f"{label}_flushes"] = sink.flushes
        out["live_sink_caller_fraction_of_250Hz_step"] = out["live_sink_caller_us_per_message"] * 1e-6 * 250.0

    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"log: {out['state_messages']} /sim/state messages ({args.duration:g} s at {args.rate:g} Hz)")
        print(f"perchlink view total: {out['view_total_s']:.2f} s (reading {out['view_read_s']:.2f} s); "
              f"with predictions {out['view_total_with_predictions_s']:.2f} s "
              f"({out['trim_evaluations']} trim evaluations)")
        print(f"send_columns: {out['send_columns_s']:.3f} s   per-row rr.log: {out['per_row_log_s']:.2f} s   "
              f"ratio {out['speedup_send_columns_vs_per_row']:.0f}x")
        print(f"send_columns with meshes and predictions: {out['send_columns_with_mesh_and_predictions_s']:.3f} s")
        for label in ("live_sink", "live_sink_unthreaded", "live_sink_with_predictions"):
            print(f"{label}: caller {out[label + '_caller_us_per_message']:.1f} us/message (worst write "
                  f"{out[label + '_worst_write_ms']:.2f} ms), including the drain at close "
                  f"{out[label + '_total_us_per_message']:.1f} us/message, {out[label + '_flushes']} batches")
        print(f"live sink on the caller: {100 * out['live_sink_caller_fraction_of_250Hz_step']:.2f} % "
              "of a 250 Hz step")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

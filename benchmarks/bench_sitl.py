"""SITL loop benchmark: how fast the real-time loop can go with telemetry and logging on.

    python benchmarks/bench_sitl.py [--seconds 2] [--json]

1. Highest physics rate sustained in real time (speedup 1): the loop runs at each rate for a few
   wall seconds with the default ground-station streams going out over UDP and every step logged to
   MCAP; a rate is sustained when the simulation keeps up (>= 99 % of real time) with fewer than
   1 % of the steps started late.
2. Flat-out speedup at 250 Hz (simulated s per wall s), telemetry and logging on.
3. Lockstep: an offboard client in another process sends HIL_ACTUATOR_CONTROLS and waits for each
   HIGHRES_IMU frame; simulated s per wall s for 1 and 5 physics steps per frame.
4. Live rerun streaming (``--rerun``): the loop's step cost without and with a RerunSink among the
   recorder's sinks (saving a .rrd, as without a display; a viewer costs the loop the same, the
   sink only buffers and hands batches to its sender thread): wall time per physics step flat out
   at 250 Hz, and loop busy time and late steps in real time at 250 Hz, each with MCAP logging on.
   ``--rerun-only`` runs just this part.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

CLIENT = r"""
import math, os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
port, frames, dt_us = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=2, source_component=1)
nan = [math.nan] * 16
t_us = 0
c.mav.hil_actuator_controls_send(0, nan, 0, 0)
t0 = None
for k in range(frames):
    want = (k + 1) * dt_us
    while True:
        m = c.recv_match(type="HIGHRES_IMU", blocking=True, timeout=2)
        if m is None:
            c.mav.hil_actuator_controls_send(t_us, nan, 0, 0)
            continue
        if m.time_usec == want:
            break
    if t0 is None:
        t0, c0 = time.perf_counter(), time.process_time()
    t_us = m.time_usec
    c.mav.hil_actuator_controls_send(t_us, nan, 0, 0)
print(time.perf_counter() - t0, time.process_time() - c0, flush=True)
"""

#: The floor of the lockstep transport: a server that only parses each HIL_ACTUATOR_CONTROLS (pymavlink)
#: and answers the next HIGHRES_IMU (pymavlink framing), no physics, no telemetry, no log.
ECHO = r"""
import os, socket, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
frames, dt_us = int(sys.argv[1]), int(sys.argv[2])
mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
data, peer = s.recvfrom(512)
t_us, cpu0, n = 0, None, 0
s.settimeout(5)
while n < frames:
    for m in mav.parse_buffer(data) or []:
        if m.get_type() == "HIL_ACTUATOR_CONTROLS":
            if cpu0 is None:
                cpu0 = time.process_time()
            t_us += dt_us
            n += 1
            s.sendto(mav.highres_imu_encode(t_us, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 1013, 0, 0, 20, 0xFFFF).pack(mav), peer)
    if n >= frames:
        break
    data, peer = s.recvfrom(512)
print(time.process_time() - cpu0, flush=True)
"""


def sink_socket() -> tuple[socket.socket, int]:
    """A bound UDP socket nobody reads (the kernel drops what overflows): a GCS that costs nothing."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


def run_realtime(model, rate: float, seconds: float, speedup: float, tmp: str) -> dict:
    from perchlink.sitl import SitlServer

    s, port = sink_socket()
    try:
        srv = SitlServer(model, gcs=f"udpout:127.0.0.1:{port}", rate_hz=rate, speedup=speedup,
                         log=os.path.join(tmp, f"rt_{rate:g}_{speedup:g}.mcap"))
        st = srv.run(wall_timeout=seconds)
    finally:
        s.close()
    late = st.counters["missed_deadlines"] / max(st.steps, 1)
    return {"rate_hz": rate, "speedup": speedup, "realtime_factor": st.realtime_factor, "steps": st.steps,
            "late_fraction": late, "busy": st.busy_fraction, "tx": st.counters["tx_packets"],
            "max_lateness_ms": st.max_lateness_s * 1e3}


def run_with_rerun(model, rerun: bool, seconds: float, speedup: float, tmp: str, k: int) -> dict:
    from perchlink.sitl import SitlServer

    s, port = sink_socket()
    try:
        srv = SitlServer(model, gcs=f"udpout:127.0.0.1:{port}", speedup=speedup,
                         log=os.path.join(tmp, f"rr_{k}_{int(rerun)}.mcap"),
                         rerun=os.path.join(tmp, f"rr_{k}.rrd") if rerun else None)
        costs: list[float] = []
        step = srv._step
        clock = time.perf_counter

        def timed_step():  # one physics step as the loop does it: physics, record (all sinks), streams
            t0 = clock()
            step()
            costs.append(clock() - t0)

        srv._step = timed_step
        st = srv.run(wall_timeout=seconds)
    finally:
        s.close()
    sink = srv.rerun_sink
    c = np.array(costs) * 1e6
    return {"rerun": rerun, "speedup": speedup, "steps": st.steps, "wall_s": st.wall_time,
            "step_mean_us": float(c.mean()), "step_p50_us": float(np.percentile(c, 50)),
            "step_p99_us": float(np.percentile(c, 99)), "step_max_us": float(c.max()),
            "us_per_step": 1e6 * st.wall_time / max(st.steps, 1), "busy": st.busy_fraction,
            "realtime_factor": st.realtime_factor, "late_fraction": st.counters["missed_deadlines"] / max(st.steps, 1),
            "sender_s": sink.flush_seconds if sink is not None else 0.0,
            "flushes": sink.flushes if sink is not None else 0}


def rerun_comparison(model, seconds: float, tmp: str, repeats: int = 2) -> dict:
    """Step cost without/with --rerun, alternating (repeats of each), flat out and in real time."""
    out: dict = {"flat_out": [], "realtime": []}
    k = 0
    for _ in range(repeats):
        for rerun in (False, True):
            out["flat_out"].append(run_with_rerun(model, rerun, seconds, 1000.0, tmp, k))
            k += 1
    for _ in range(repeats):
        for rerun in (False, True):
            out["realtime"].append(run_with_rerun(model, rerun, seconds, 1.0, tmp, k))
            k += 1

    def best(rows, rerun):
        return min(r["us_per_step"] for r in rows if r["rerun"] == rerun)

    out["us_per_step_without"] = best(out["flat_out"], False)
    out["us_per_step_with"] = best(out["flat_out"], True)
    for key in ("step_mean_us", "step_p99_us"):
        for rerun in (False, True):
            out[f"realtime_{key}_{'with' if rerun else 'without'}"] = min(r[key] for r in out["realtime"]
                                                                          if r["rerun"] == rerun)
    return out


def run_lockstep(model, lock_steps: int, sim_seconds: float, tmp: str) -> dict:
    from perchlink.sitl import SitlServer

    s, port = sink_socket()
    srv = SitlServer(model, gcs=f"udpout:127.0.0.1:{port}", offboard="udpin:127.0.0.1:0", lockstep=True,
                     lock_steps=lock_steps, log=os.path.join(tmp, f"lock_{lock_steps}.mcap"))
    off = srv.addresses["offboard"][1]
    frames = int(round(sim_seconds / (srv.core.dt * lock_steps)))
    dt_us = int(round(srv.core.dt * lock_steps * 1e6))
    env = dict(os.environ, PYTHONPATH=ROOT)
    proc = subprocess.Popen([sys.executable, "-c", CLIENT, str(off), str(frames), str(dt_us)],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        c0 = _cpu()
        st = srv.run(duration=frames * lock_steps * srv.core.dt, wall_timeout=120)
        server_cpu = _cpu() - c0
        out, _ = proc.communicate(timeout=30)
    finally:
        s.close()
        if proc.poll() is None:
            proc.kill()
    last = out.strip().splitlines()[-1].split() if out.strip() else ["nan", "nan"]
    client_wall, client_cpu = float(last[0]), float(last[1])
    sim = frames * lock_steps * srv.core.dt
    return {"lock_steps": lock_steps, "frames": frames, "sim_s": sim, "server_wall_s": st.wall_time,
            "sim_s_per_wall_s": sim / client_wall, "frames_per_s": frames / client_wall,
            "server_cpu_us_per_frame": server_cpu / frames * 1e6, "client_cpu_us_per_frame": client_cpu / frames * 1e6}


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run_echo_floor(frames: int = 4000, dt_us: int = 4000) -> dict:
    """The benchmark's client against :data:`ECHO` (pymavlink framing both ways, no simulation)."""
    env = dict(os.environ, PYTHONPATH=ROOT)
    echo = subprocess.Popen([sys.executable, "-c", ECHO, str(frames), str(dt_us)], stdout=subprocess.PIPE,
                            text=True, env=env)
    try:
        port = int(echo.stdout.readline())
        out = subprocess.run([sys.executable, "-c", CLIENT, str(port), str(frames), str(dt_us)], capture_output=True,
                             text=True, env=env, timeout=120).stdout
        echo_cpu = float(echo.communicate(timeout=30)[0].strip().splitlines()[-1])
    finally:
        if echo.poll() is None:
            echo.kill()
    wall, client_cpu = (float(x) for x in out.strip().splitlines()[-1].split())
    sim = frames * dt_us * 1e-6
    return {"frames": frames, "sim_s_per_wall_s": sim / wall, "frames_per_s": frames / wall,
            "echo_cpu_us_per_frame": echo_cpu / frames * 1e6, "client_cpu_us_per_frame": client_cpu / frames * 1e6}


def lockstep_part(model, tmp: str, out: dict, quiet: bool) -> None:
    out["lockstep_floor"] = floor = run_echo_floor()
    if not quiet:
        print(f"lockstep floor (the same client against a pymavlink echo: no physics, telemetry or log): "
              f"{floor['sim_s_per_wall_s']:.1f} simulated s per wall s ({floor['frames_per_s']:.0f} frames/s; CPU per "
              f"frame: echo {floor['echo_cpu_us_per_frame']:.0f} us, client {floor['client_cpu_us_per_frame']:.0f} us)",
              flush=True)
    out["lockstep"] = []
    for n in (1, 5):
        res = run_lockstep(model, n, 4.0 if n == 1 else 10.0, tmp)
        out["lockstep"].append(res)
        if not quiet:
            print(f"lockstep, {n} step(s) per frame: {res['sim_s_per_wall_s']:.2f} simulated s per wall s "
                  f"({res['frames_per_s']:.0f} frames/s; CPU per frame: server {res['server_cpu_us_per_frame']:.0f} "
                  f"us, client {res['client_cpu_us_per_frame']:.0f} us)", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0, help="wall seconds per real-time trial")
    ap.add_argument("--rates", default="250,500,750,1000,1500,2000,3000", help="physics rates to try (Hz)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--rerun-only", action="store_true", help="only the --rerun step-cost comparison")
    ap.add_argument("--lockstep-only", action="store_true", help="only the lockstep part (3) and its floor")
    args = ap.parse_args(argv)
    from perchlink.dynamics import load_model

    model = load_model()
    out: dict = {"cpu_count": os.cpu_count(), "load_avg": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
        if args.lockstep_only:
            lockstep_part(model, tmp, out, args.json)
            if args.json:
                json.dump(out, sys.stdout, indent=2)
                print()
            return 0
        try:
            import rerun  # noqa: F401
        except ImportError:
            rr = None
        else:
            rr = rerun_comparison(model, args.seconds, tmp)
        out["rerun"] = rr
        if not args.json:
            if rr is None:
                print("rerun not installed: no --rerun comparison")
            else:
                for r in rr["flat_out"]:
                    print(f"flat out at 250 Hz, {'with' if r['rerun'] else 'without'} --rerun: "
                          f"{r['us_per_step']:.0f} us per step ({r['steps']} steps; rerun sender "
                          f"{r['sender_s']:.2f} s in {r['flushes']} batches)", flush=True)
                for r in rr["realtime"]:
                    print(f"real time at 250 Hz, {'with' if r['rerun'] else 'without'} --rerun: step "
                          f"{r['step_mean_us']:.0f} us mean, {r['step_p50_us']:.0f} median, {r['step_p99_us']:.0f} "
                          f"p99, {r['step_max_us'] / 1e3:.1f} ms max; loop busy {100 * r['busy']:.1f} %, "
                          f"{100 * r['late_fraction']:.2f} % late steps, {r['realtime_factor']:.3f}x", flush=True)
                print(f"step cost in real time at 250 Hz (best run): {rr['realtime_step_mean_us_without']:.0f} us "
                      f"mean / {rr['realtime_step_p99_us_without']:.0f} us p99 without --rerun, "
                      f"{rr['realtime_step_mean_us_with']:.0f} / {rr['realtime_step_p99_us_with']:.0f} us with; "
                      f"flat out: {rr['us_per_step_without']:.0f} us per step without, "
                      f"{rr['us_per_step_with']:.0f} us with (the sender thread then has 25x the data per "
                      f"wall second to convert)", flush=True)
        if args.rerun_only:
            if args.json:
                json.dump(out, sys.stdout, indent=2)
                print()
            return 0
        trials = []
        for r in (float(x) for x in args.rates.split(",")):
            res = run_realtime(model, r, args.seconds, 1.0, tmp)
            trials.append(res)
            if not args.json:
                print(f"real time at {r:6.0f} Hz: {res['realtime_factor']:.3f}x, {100 * res['late_fraction']:5.1f} % "
                      f"late steps, loop busy {100 * res['busy']:5.1f} %, max lateness "
                      f"{res['max_lateness_ms']:.1f} ms", flush=True)
            if res["realtime_factor"] < 0.9:
                break
        ok = [t["rate_hz"] for t in trials if t["realtime_factor"] >= 0.99 and t["late_fraction"] < 0.01]
        out["realtime"] = trials
        out["max_sustained_rate_hz"] = max(ok) if ok else None
        keep = [t["rate_hz"] for t in trials if t["realtime_factor"] >= 0.99]
        out["max_rate_keeping_up_hz"] = max(keep) if keep else None
        fast = run_realtime(model, 250.0, args.seconds, 1000.0, tmp)
        out["flat_out_250hz"] = fast
        if not args.json:
            print(f"highest physics rate sustained in real time (< 1 % late steps): {out['max_sustained_rate_hz']} Hz; "
                  f"keeping up on average (>= 99 % of real time): {out['max_rate_keeping_up_hz']} Hz")
            print(f"flat out at 250 Hz (speedup limit): {fast['realtime_factor']:.2f} simulated s per wall s "
                  f"({fast['realtime_factor'] * 250:.0f} steps/s)", flush=True)
        lockstep_part(model, tmp, out, args.json)
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
    else:
        print(f"(load average during the run: {', '.join(f'{x:.1f}' for x in os.getloadavg())}; "
              f"{os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

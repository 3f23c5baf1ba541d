"""SITL loop benchmark: how fast the real-time loop can go with telemetry and logging on.

    python benchmarks/bench_sitl.py [--seconds 2] [--json]

1. Highest physics rate sustained in real time (speedup 1): the loop runs at each rate for a few
   wall seconds with the default ground-station streams going out over UDP and every step logged to
   MCAP; a rate is sustained when the simulation keeps up (>= 99 % of real time) with fewer than
   1 % of the steps started late.
2. Flat-out speedup at 250 Hz (simulated s per wall s), telemetry and logging on.
3. Lockstep: an offboard client in another process sends HIL_ACTUATOR_CONTROLS and waits for each
   HIGHRES_IMU frame; simulated s per wall s for 1 and 5 physics steps per frame.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile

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
        t0 = time.perf_counter()
    t_us = m.time_usec
    c.mav.hil_actuator_controls_send(t_us, nan, 0, 0)
print(time.perf_counter() - t0, flush=True)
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
        st = srv.run(duration=frames * lock_steps * srv.core.dt, wall_timeout=120)
        out, _ = proc.communicate(timeout=30)
    finally:
        s.close()
        if proc.poll() is None:
            proc.kill()
    client_wall = float(out.strip().splitlines()[-1]) if out.strip() else float("nan")
    sim = frames * lock_steps * srv.core.dt
    return {"lock_steps": lock_steps, "frames": frames, "sim_s": sim, "server_wall_s": st.wall_time,
            "sim_s_per_wall_s": sim / client_wall, "frames_per_s": frames / client_wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0, help="wall seconds per real-time trial")
    ap.add_argument("--rates", default="250,500,750,1000,1500,2000,3000", help="physics rates to try (Hz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from perchlink.dynamics import load_model

    model = load_model()
    out: dict = {"cpu_count": os.cpu_count(), "load_avg": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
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
        out["lockstep"] = []
        for n in (1, 5):
            res = run_lockstep(model, n, 4.0 if n == 1 else 10.0, tmp)
            out["lockstep"].append(res)
            if not args.json:
                print(f"lockstep, {n} step(s) per frame: {res['sim_s_per_wall_s']:.2f} simulated s per wall s "
                      f"({res['frames_per_s']:.0f} frames/s)", flush=True)
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
    else:
        print(f"(load average during the run: {', '.join(f'{x:.1f}' for x in os.getloadavg())}; "
              f"{os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

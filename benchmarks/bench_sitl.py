"""SITL loop benchmark: how fast the real-time loop can go with telemetry and logging on.

    python benchmarks/bench_sitl.py [--seconds 2] [--lockstep-only] [--baseline REF] [--rounds 2]
                                    [--instructions N] [--json]

1. Highest physics rate sustained in real time (speedup 1): the loop runs at each rate for a few
   wall seconds with the default ground-station streams going out over UDP and every step logged to
   MCAP; a rate is sustained when the simulation keeps up (>= 99 % of real time) with fewer than
   1 % of the steps started late.
2. Flat-out speedup at 250 Hz (simulated s per wall s), telemetry and logging on.
3. Lockstep: an offboard client in another process sends HIL_ACTUATOR_CONTROLS and waits for each
   HIGHRES_IMU frame; simulated s per wall s for 1 and 5 physics steps per frame, the server in its own
   process, with the pymavlink client and with a lean one (struct and fastcrc: a test harness that costs
   the frame less, to measure the server), this tree and the landed one (``--baseline``, code from
   ``benchmarks/landed.py``) in alternating rounds (``--rounds``), medians and ratios; the floor (the
   pymavlink client against a pymavlink echo); with ``--instructions N`` the server's instructions per
   frame under callgrind in both trees (the frame driven in one process: a count the load does not move).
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
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from landed import env_for, landed_tree  # noqa: E402

#: The landed version the lockstep ratios are taken against: the last landing before the lockstep codec and
#: the block-encoded MCAP log.
BASELINE = "e07a3e2"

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

#: The same client without pymavlink (a test harness, to measure the server): HIL_ACTUATOR_CONTROLS framed with
#: struct and fastcrc (MAVLink 2, CRC_EXTRA 47, all controls NaN: no command), HIGHRES_IMU (id 105) found by its
#: message id and its time_usec read from the payload's first 8 bytes.
LEAN_CLIENT = r"""
import socket, struct, sys, time
from fastcrc.crc16 import mcrf4xx
port, frames, dt_us = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.connect(("127.0.0.1", port))
s.settimeout(2)
body = struct.Struct("<BBBBBBBHB")
payload = struct.Struct("<QQ16fB")
nan = [float("nan")] * 16
seq = 0
def send(t_us):
    global seq
    pl = payload.pack(t_us, 0, *nan, 0).rstrip(b"\0") or b"\0"
    b = body.pack(0xFD, len(pl), 0, 0, seq, 2, 1, 93, 0) + pl
    s.send(b + struct.pack("<H", mcrf4xx(b[1:] + b"\x2f", 0xFFFF)))
    seq = (seq + 1) & 255
send(0)
t0, t_us = None, 0
for k in range(frames):
    want = (k + 1) * dt_us
    while True:
        try:
            d = s.recv(2048)
        except socket.timeout:
            send(t_us)
            continue
        if d[0] == 0xFD and d[7] == 105 and d[8] == 0 and d[9] == 0:
            t = struct.unpack_from("<Q", (d[10:10 + d[1]] + bytes(8))[:8])[0]
            if t == want:
                break
    if t0 is None:
        t0, c0 = time.perf_counter(), time.process_time()
    t_us = t
    send(t_us)
print(time.perf_counter() - t0, time.process_time() - c0, flush=True)
"""

#: The lockstep server in its own process (this tree, or the landed one first on PYTHONPATH), as run_lockstep
#: builds it; prints its offboard port, then its CPU seconds. Argv: lock_steps, frames, log path.
SERVER = r"""
import os, resource, socket, sys
from perchlink.dynamics import load_model
from perchlink.sitl import SitlServer
n, frames, log = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sink.bind(("127.0.0.1", 0))
srv = SitlServer(load_model(), gcs=f"udpout:127.0.0.1:{sink.getsockname()[1]}", offboard="udpin:127.0.0.1:0",
                 lockstep=True, lock_steps=n, log=log)
print(srv.addresses["offboard"][1], round(srv.core.dt * n * 1e6), flush=True)
r0 = resource.getrusage(resource.RUSAGE_SELF)
srv.run(duration=frames * n * srv.core.dt, wall_timeout=300)
r1 = resource.getrusage(resource.RUSAGE_SELF)
print(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime, flush=True)
"""

#: The server's frame driven in one process for an instruction count: a raw socket sends HIL_ACTUATOR_CONTROLS
#: (time_usec 0: always accepted), the server polls, steps, sends its frame (HIGHRES_IMU) and telemetry, logs;
#: the socket drains. Argv: frames (0: start-up only).
HARNESS = r"""
import os, socket, sys, tempfile, time
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mv
from perchlink.dynamics import load_model
from perchlink.sitl import SitlServer
n = int(sys.argv[1])
sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sink.bind(("127.0.0.1", 0))
with tempfile.TemporaryDirectory() as d:
    srv = SitlServer(load_model(), gcs=f"udpout:127.0.0.1:{sink.getsockname()[1]}", offboard="udpin:127.0.0.1:0",
                     lockstep=True, log=os.path.join(d, "h.mcap"))
    cl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    off = ("127.0.0.1", srv.addresses["offboard"][1])
    pkt = bytes(mv.MAVLink_hil_actuator_controls_message(0, [float("nan")] * 16, 0, 0).pack(mv.MAVLink(None, 2, 1)))
    a = srv.adapter
    srv._init_timers(time.perf_counter())
    srv._record()
    a.emit_streams()
    for _ in range(n):
        cl.sendto(pkt, off)
        while not a.poll(time.perf_counter() + 0.05, stop_on_frame=True):
            pass
        a.pending_frames = 0
        srv._step()
        a.send_frame()
        cl.recv(512)
    srv._close()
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


def run_lockstep(lock_steps: int, sim_seconds: float, tmp: str, *, tree: str | None = None, lean: bool = False,
                 tag: str = "") -> dict:
    """One lockstep run: the server (:data:`SERVER`, this tree or the landed ``tree``) and a client process
    (:data:`CLIENT` with pymavlink, or :data:`LEAN_CLIENT`), simulated s per wall s over ``sim_seconds``."""
    frames = int(round(sim_seconds * 250 / lock_steps))
    log = os.path.join(tmp, f"lock_{lock_steps}_{'landed' if tree else 'current'}_{int(lean)}{tag}.mcap")
    srv = subprocess.Popen([sys.executable, "-c", SERVER, str(lock_steps), str(frames), log], stdout=subprocess.PIPE,
                           text=True, env=env_for(tree), cwd=tree or ROOT)
    try:
        port, dt_us = (int(x) for x in srv.stdout.readline().split())
        out = subprocess.run([sys.executable, "-c", LEAN_CLIENT if lean else CLIENT, str(port), str(frames),
                              str(dt_us)], capture_output=True, text=True, env=env_for(None), timeout=300).stdout
        server_cpu = float(srv.communicate(timeout=60)[0].strip().splitlines()[-1])
    finally:
        if srv.poll() is None:
            srv.kill()
            srv.wait()
    last = out.strip().splitlines()[-1].split() if out.strip() else ["nan", "nan"]
    client_wall, client_cpu = float(last[0]), float(last[1])
    sim = frames * dt_us * 1e-6
    return {"lock_steps": lock_steps, "code": "landed" if tree else "current",
            "client": "lean" if lean else "pymavlink", "frames": frames, "sim_s": sim,
            "sim_s_per_wall_s": sim / client_wall, "frames_per_s": frames / client_wall,
            "server_cpu_us_per_frame": server_cpu / frames * 1e6, "client_cpu_us_per_frame": client_cpu / frames * 1e6}


def instructions_per_frame(tree: str | None, frames: int, workdir: str) -> float | None:
    """The server's instructions per lockstep frame under callgrind (:data:`HARNESS`, ``frames`` frames less
    none): a count the machine's load does not move. None without valgrind."""
    if shutil.which("valgrind") is None:
        return None
    counts = []
    for n in (0, frames):
        out = os.path.join(workdir, f"cg_{'landed' if tree else 'current'}_{n}.out")
        p = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-c",
                            HARNESS, str(n)], env=env_for(tree), cwd=tree or ROOT, capture_output=True, text=True)
        tot = [ln for ln in p.stderr.splitlines() if "Collected :" in ln]
        if p.returncode != 0 or not tot:
            raise SystemExit(f"callgrind failed ({'landed' if tree else 'current'} tree):\n{p.stderr[-2000:]}")
        counts.append(int(tot[-1].split(":")[-1]))
    return (counts[1] - counts[0]) / frames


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


def lockstep_part(tmp: str, out: dict, quiet: bool, *, baseline: str | None = BASELINE, rounds: int = 2,
                  instructions: int = 0) -> None:
    """Part 3: the echo floor, then lockstep at 1 and 5 steps per frame with the pymavlink and the lean client,
    this tree and the landed one (``baseline``; None: this tree only) in alternating rounds; medians and ratios."""
    out["lockstep_floor"] = floor = run_echo_floor()
    if not quiet:
        print(f"lockstep floor (the pymavlink client against a pymavlink echo: no physics, telemetry or log): "
              f"{floor['sim_s_per_wall_s']:.1f} simulated s per wall s ({floor['frames_per_s']:.0f} frames/s; CPU per "
              f"frame: echo {floor['echo_cpu_us_per_frame']:.0f} us, client {floor['client_cpu_us_per_frame']:.0f} us)",
              flush=True)
    tree = landed_tree(baseline, tmp) if baseline else None
    rows = out["lockstep"] = []
    for k in range(rounds):
        for n in (1, 5):
            for lean in (True, False):
                for t in ((None, tree) if k % 2 == 0 else (tree, None)) if tree else (None,):
                    r = run_lockstep(n, 4.0 if n == 1 else 10.0, tmp, tree=t, lean=lean, tag=str(k))
                    rows.append(r)
                    if not quiet:
                        print(f"lockstep, {n} step(s) per frame, {r['client']} client, "
                              f"{'landed ' + baseline if t else 'current'}, round {k + 1}: "
                              f"{r['sim_s_per_wall_s']:.2f} simulated s per wall s ({r['frames_per_s']:.0f} frames/s; "
                              f"CPU per frame: server {r['server_cpu_us_per_frame']:.0f} us, client "
                              f"{r['client_cpu_us_per_frame']:.0f} us)", flush=True)
    summary = out["lockstep_summary"] = []
    for n in (1, 5):
        for client in ("lean", "pymavlink"):
            def med(code, key, n=n, client=client):
                v = [r[key] for r in rows if r["lock_steps"] == n and r["client"] == client and r["code"] == code]
                return statistics.median(v) if v else float("nan")
            row = {"lock_steps": n, "client": client, **{f"{key}_{code}": med(code, key)
                                                          for code in ("current", "landed")
                                                          for key in ("sim_s_per_wall_s", "server_cpu_us_per_frame")}}
            summary.append(row)
            if not quiet:
                c, o = row["sim_s_per_wall_s_current"], row["sim_s_per_wall_s_landed"]
                sc, so = row["server_cpu_us_per_frame_current"], row["server_cpu_us_per_frame_landed"]
                print(f"lockstep at 250 Hz, {n} step(s) per frame, {client} client (medians of {rounds}): "
                      f"{c:.2f}x real time" + (f" vs landed {o:.2f}x (ratio {c / o:.2f}); server CPU {sc:.0f} vs "
                                               f"{so:.0f} us per frame (ratio landed/current {so / sc:.2f})"
                                               if tree else "")
                      + (f"; goal 50x: {'met' if c >= 50 else 'NOT met'}" if n == 1 else ""), flush=True)
    if instructions:
        ic = instructions_per_frame(None, instructions, tmp)
        il = instructions_per_frame(tree, instructions, tmp) if tree else None
        out["instructions_per_frame"] = {"current": ic, "landed": il}
        if not quiet:
            if ic is None:
                print("instructions: valgrind not found")
            else:
                print(f"lockstep server, instructions per frame (callgrind, {instructions} frames, 1 step per frame, "
                      f"telemetry and log on): {ic / 1e3:.0f} k" + (f" vs landed {il / 1e3:.0f} k (ratio "
                                                                   f"{il / ic:.2f})" if il else ""), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0, help="wall seconds per real-time trial")
    ap.add_argument("--rates", default="250,500,750,1000,1500,2000,3000", help="physics rates to try (Hz)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--rerun-only", action="store_true", help="only the --rerun step-cost comparison")
    ap.add_argument("--lockstep-only", action="store_true", help="only the lockstep part (3) and its floor")
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref of the landed version for part 3 (default "
                    f"{BASELINE}; 'none': this tree only)")
    ap.add_argument("--rounds", type=int, default=2, help="lockstep rounds of current and landed, alternating")
    ap.add_argument("--instructions", type=int, default=0, metavar="N",
                    help="also the lockstep server's instructions per frame over N frames under callgrind, both trees")
    args = ap.parse_args(argv)
    from perchlink.dynamics import load_model

    model = load_model()
    base = None if args.baseline in ("", "none") else args.baseline
    out: dict = {"cpu_count": os.cpu_count(), "load_avg": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
        if args.lockstep_only:
            lockstep_part(tmp, out, args.json, baseline=base, rounds=args.rounds, instructions=args.instructions)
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
        lockstep_part(tmp, out, args.json, baseline=base, rounds=args.rounds, instructions=args.instructions)
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
    else:
        print(f"(load average during the run: {', '.join(f'{x:.1f}' for x in os.getloadavg())}; "
              f"{os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

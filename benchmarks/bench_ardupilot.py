"""The coupled pair's speed: a real ArduPlane SITL flying perchlink's physics through the JSON backend.

    python benchmarks/bench_ardupilot.py [--rate 200] [--physics-hz 200] [--speedups 1,10,1000] [--baseline REF]
                                         [--rounds 2] [--placements free,split,same] [--instructions N] [--legacy]
                                         [--json]

The physics runs in its own process as ``perchlink sitl --ardupilot`` runs it (this process is the ground
station, streams at 2 Hz), air-started in FBWA, switched to AUTO on a straight track and measured over a
window of simulated time. Printed, in one run:

* the pair's simulated s per wall s at each ``--speedup`` (1000 = flat out: ArduPlane never sleeps);
* flat out, per frame (ArduPlane's SIM_RATE_HZ: one UDP round trip each), from a probe around the
  physics' socket (``SocketProbe``: its thread's CPU clock and its scheduler statistics,
  /proc/self/task/TID/schedstat, and the kernel's arrival time of each servo packet, SO_TIMESTAMPNS):
  - the physics' CPU per frame (its main thread: every piece of work per frame, before or after the reply);
  - its wall time from packet in to reply sent, *including* the time it was descheduled (runnable but
    another process ran: the woken ArduPlane on its core), and *excluding* it;
  - its time on the frame's critical path: the reply path excluding descheduled time, plus the work after
    the previous reply that the packet had to wait for (it arrived before the physics called recv);
  - ArduPlane's CPU per frame (all its threads, /proc/PID/task/*/schedstat, over the window);
  - the share of the frame under each definition (the goal, flat out: under 25 %), the times the physics
    was preempted per frame, and the pair's speed (goal: at least 10x);
* the landed version (``--baseline``, default the commit before the reply-path work; its code from
  ``benchmarks/landed.py``, flying this tree's aircraft files) measured the same way in the same run,
  rounds alternating with the current code, and the ratios;
* controlled placements (``--placements``): ``free`` (the scheduler's choice), ``split`` (physics on CPU
  0, ArduPlane on CPU 1), ``same`` (both on CPU 0), all current code, flat out;
* the physics alone: ArduPlane's packets captured in the flat-out run replayed through
  ``JsonBackend.handle`` + ``after_reply`` (no sockets, MCAP logging on) in this tree and in the landed
  tree (CPU per frame, alternating, best of several); with ``--instructions N`` the same replay's
  instructions per frame under callgrind in both trees (a count the machine's load does not move);
  with ``--legacy`` also against the code before the FlightCore speed-up (``benchmarks/legacy_physics.py``,
  same reply bytes checked), with where the time goes.

Needs ArduPlane ($ARDUPLANE_BIN or ../shared/ardupilot/arduplane); without it, the physics alone on
synthetic packets.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from landed import env_for, landed_tree  # noqa: E402
from legacy_physics import LegacyBackend  # noqa: E402

from perchlink.dynamics import load_model  # noqa: E402
from perchlink.sitl import ardupilot as ap_mod  # noqa: E402
from perchlink.sitl.ardupilot import JsonBackend, pack_packet  # noqa: E402
from perchlink.sitl.arduplane import ArduPlane, find_arduplane, free_instance, straight_mission  # noqa: E402

MAP = ROOT / "sim" / "ardupilot" / "ares_c_servos.toml"
PARM = ROOT / "sim" / "ardupilot" / "ares_c.parm"
#: The landed version the ratios are taken against: the last commit before the issue-12 reply-path work
#: (events checked after the reply, the packet parse, the servo and EAS caches, the loop's clock reads).
BASELINE = "c13b29e"


def synthetic_packets(rate: int, frames: int) -> list[bytes]:
    """Free-flight packets without ArduPlane: trim PWM, the V-tail and throttle moving at 50 Hz."""
    out = []
    for k in range(frames):
        j = k * 50 // rate
        e = 1542 + (j % 7 - 3) * 3
        out.append(pack_packet(rate, k, [1500, e, 1450 + j % 3, e, 0, 0, 0, 0, 2000, 2000, 1833]))
    return out


def _replay(cls, model, packets: list[bytes], log_dir: Path, timers: dict | None = None
            ) -> tuple[float, list, float, float]:
    """(us per frame, replies, evaluations per step, us per frame after the replies) of ``cls`` (a
    JsonBackend) answering ``packets``. The current backend as its loop runs it: ``handle(defer=True)``
    (the reply's path) then ``after_reply()`` (log, stepping ahead), each timed; the previous one has
    no after-reply work."""
    be = cls(model, port=0, servo_map=MAP, start_free=True, log=log_dir / f"{cls.__name__}.mcap")
    saved = {k: getattr(ap_mod, k) for k in ("encode_longitudinal", "parse_packet")}
    try:
        be.handle(packets[0])
        if timers is not None:
            _time_parts(be, timers)
        handle, out, pc = be.handle, [], time.perf_counter
        after = getattr(be, "after_reply", None) if cls is not LegacyBackend else None
        dt = da = 0.0
        if after is None:
            t0 = pc()
            for p in packets[1:]:
                out.append(handle(p))
            dt = pc() - t0
        else:
            for p in packets[1:]:
                t0 = pc()
                out.append(handle(p, defer=True))
                t1 = pc()
                after()
                dt += t1 - t0
                da += pc() - t1
        evals = be.core.evaluations / max(be.core.steps, 1)
        hits = be.stats.lookahead_hits
    finally:
        be.close()
        for k, v in saved.items():  # the module-level timers off again
            setattr(ap_mod, k, v)
    n = len(packets) - 1
    return 1e6 * dt / n, out, evals, 1e6 * da / n, hits / n


def _time_parts(be, acc: dict) -> None:
    """Wrap the pieces of one frame with timers (for the breakdown; the wrappers cost ~0.2 us each)."""
    pc = time.perf_counter

    def wrap(obj, name, key):
        f = getattr(obj, name)

        def g(*a, **k):
            t0 = pc()
            r = f(*a, **k)
            acc[key] += pc() - t0
            return r
        try:
            setattr(obj, name, g)
        except AttributeError:  # a frozen dataclass (the servo map): on this instance only
            object.__setattr__(obj, name, g)

    core = be.core
    wrap(core, "step", "RK4 step (4 evaluations, one of them the end loads)")
    wrap(core, "_end_eval", "end-of-step loads (right-hand side with loads)")
    wrap(be.recorder, "state", "MCAP /sim/state (every k-th frame)")
    wrap(be.recorder, "command", "MCAP /sim/command (when the servos moved)")
    wrap(ap_mod, "encode_longitudinal", "reply JSON encoding")
    wrap(core, "record", "state record (dict of the logged frame)")
    wrap(core, "lookahead", "stepping ahead (after the reply; RK4 steps + end loads)")
    wrap(be.servo_map, "commands", "servo map")
    ev = getattr(be, "events", None)
    if ev is not None:
        wrap(ev, "check", "contact and aero-table events (sitl/events.py)")
        wrap(ev.watch, "sample", "of the events: the aero-table check (EnvelopeWatch.sample)")
    wrap(ap_mod, "parse_packet", "packet parsing")


def physics_alone(model, packets: list[bytes], rounds: int = 5) -> dict:
    """The captured (or synthetic) packets through the current and the previous code, alternating."""
    with tempfile.TemporaryDirectory() as d:
        new, old = [], []
        for _ in range(rounds):
            t_new, r_new, e_new, t_after, hit = _replay(JsonBackend, model, packets, Path(d))
            t_old, r_old, e_old, _, _ = _replay(LegacyBackend, model, packets, Path(d))
            new.append((t_new + t_after, t_new, t_after))
            old.append(t_old)
        same = r_new == r_old
        acc: dict = defaultdict(float)
        t_timed, _, _, t_timed_after, _ = _replay(JsonBackend, model, packets, Path(d), acc)
    n = len(packets) - 1
    parts = {k: 1e6 * v / n for k, v in acc.items()}
    tot, crit, aft = min(new)
    return {"frames": n, "us_per_frame": tot, "reply_path_us": crit, "after_reply_us": aft,
            "legacy_us_per_frame": min(old), "speedup": min(old) / tot, "reply_path_speedup": min(old) / crit,
            "lookahead_hit_rate": hit, "evaluations_per_step": e_new, "legacy_evaluations_per_step": e_old,
            "same_replies": same, "timed_us_per_frame": t_timed + t_timed_after, "parts_us": parts}


#: The physics process (run with the landed tree or this one first on PYTHONPATH): the backend as the CLI
#: runs it, its socket wrapped by a probe. Argv: port, servo map, log, capture file, probe (0/1).
CHILD = r'''
import json, os, pickle, resource, socket, struct, sys, threading, time
from perchlink.dynamics import load_model
from perchlink.sitl.ardupilot import JsonBackend

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; the arrival time of each datagram (ns)
KEYS = ("frames", "path_wall", "path_desched", "path_cpu", "path_switches", "send_wall",
        "after_wall", "after_cpu", "after_desched", "recv_wall", "recv_desched", "late_frames", "late",
        "late_desched", "lat_wake", "cycles", "cycle_wall", "cycle_cpu", "cycle_desched", "first", "last")


class SocketProbe:
    """The backend's socket, timed: perf_counter, this thread's CPU clock and its scheduler statistics
    (run_delay: time runnable but not running; pcount: times switched in) at recv entry/return and at
    sendto entry/return, and the kernel's arrival time of each packet. Counts free-flight frames only."""

    def __init__(self, sock, be):
        self.s, self.be = sock, be
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.fd = os.open(f"/proc/self/task/{threading.get_native_id()}/schedstat", os.O_RDONLY)
        self.n = dict.fromkeys(KEYS, 0.0)
        self.n["first"] = None
        self.prev = None  # (wall, cpu, run_delay) at the last reply's sendto return and at its packet's recv return
        self.rx = None
        self.rt_off = time.time_ns() * 1e-9 - time.perf_counter()  # realtime = perf_counter + rt_off

    def _ss(self):
        v = os.pread(self.fd, 96, 0).split()
        return int(v[1]) * 1e-9, int(v[2])

    def recvfrom(self, size):
        pc, tt = time.perf_counter, time.thread_time
        w0, c0 = pc(), tt()
        d0 = self._ss()[0]
        try:
            data, anc, _f, addr = self.s.recvmsg(size, 64)
        except OSError:
            self.prev = self.rx = None
            raise
        wa, ca = pc(), tt()
        self.rx = (wa, ca) + self._ss() + (w0, c0, d0, anc)  # the accounting after the reply (off its path)
        return data, addr

    def sendto(self, data, addr):
        pc, tt = time.perf_counter, time.thread_time
        wb = pc()
        r = self.s.sendto(data, addr)
        wc, cc = pc(), tt()
        dc, pcn = self._ss()
        rx, p, n = self.rx, self.prev, self.n
        self.rx, self.prev = None, None
        if rx is None or self.be.held:
            return r
        wa, ca, da, pa, w0, c0, d0, anc = rx
        n["frames"] += 1
        n["path_wall"] += wc - wa
        n["path_cpu"] += cc - ca
        n["path_desched"] += dc - da
        n["path_switches"] += pcn - pa
        n["send_wall"] += wc - wb
        if n["first"] is None:
            n["first"] = wa
        n["last"] = wa
        if p is not None:  # the previous frame's reply sent -> this packet's recv: after-reply work, the wait
            n["after_wall"] += w0 - p[0]
            n["after_cpu"] += c0 - p[1]
            n["after_desched"] += d0 - p[2]
            n["recv_wall"] += wa - w0
            n["recv_desched"] += da - d0
            arr = None
            for lvl, typ, raw in anc:
                if lvl == socket.SOL_SOCKET and typ == SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = struct.unpack_from("qq", raw)
                    arr = sec + nsec * 1e-9 - self.rt_off  # on the perf_counter clock
            if arr is not None:
                if arr < w0:  # the packet waited for the physics to finish its after-reply work
                    n["late_frames"] += 1
                    late = w0 - max(arr, p[0])
                    n["late"] += late
                    n["late_desched"] += (d0 - p[2]) * min(1.0, late / max(w0 - p[0], 1e-9))
                else:  # it came while the physics slept in recv: the wake-up (the transport's)
                    n["lat_wake"] += wa - arr
            n["cycles"] += 1
            n["cycle_wall"] += wa - p[3]
            n["cycle_cpu"] += ca - p[4]
            n["cycle_desched"] += da - p[5]
        self.prev = (wc, cc, dc, wa, ca, da)
        if not int(n["frames"]) % 1000:  # the realtime/monotonic offset again (NTP may slew the realtime clock)
            self.rt_off = time.time_ns() * 1e-9 - pc()
        return r

    def close(self):
        os.close(self.fd)
        self.s.close()

    def fileno(self):
        return self.s.fileno()

    def getsockname(self):
        return self.s.getsockname()


port, smap, log, cap, probe = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5] == "1"
be = JsonBackend(load_model(), port=port, servo_map=smap, log=log, min_physics_hz=float(sys.argv[6]))
if probe:
    be.sock = SocketProbe(be.sock, be)
captured, handle = [], be.handle
def capture(data, **kw):
    if not be.held and len(captured) < 12000:
        captured.append(data)
    return handle(data, **kw)
be.handle = capture
print("ready", flush=True)
c0, r0 = os.times(), resource.getrusage(resource.RUSAGE_SELF)
st = be.run(idle_timeout=1.5, wall_timeout=900)
c1, r1 = os.times(), resource.getrusage(resource.RUSAGE_SELF)
with open(cap, "wb") as f:
    pickle.dump(captured, f)
d = st.as_dict()
d["cpu_s"] = (c1.user - c0.user) + (c1.system - c0.system)
d["involuntary_switches"] = r1.ru_nivcsw - r0.ru_nivcsw
d["probe"] = be.sock.n if probe else None
print(json.dumps(d), flush=True)
'''


def _proc_sched_s(pid: int) -> tuple[float, float]:
    """(CPU s, s runnable but waiting for a CPU) of a process, all its threads (/proc/PID/task/*/schedstat)."""
    cpu = wait = 0.0
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                v = Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()
                cpu, wait = cpu + int(v[0]) * 1e-9, wait + int(v[1]) * 1e-9
            except (OSError, IndexError, ValueError):
                pass
    except OSError:
        return float("nan"), float("nan")
    return cpu, wait


def _pin(pid: int, cpus: set[int]) -> None:
    """Every thread of a process onto these CPUs (Linux)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:
            pass


#: Where the two processes run: (physics CPUs, ArduPlane CPUs); None = the scheduler's choice.
PLACEMENTS = {"free": None, "split": ({0}, {1}), "same": ({0}, {0})}


def pair(plane_parm: Path, rate: int, speedup: float, window_s: float, workdir: Path, *, tree: str | None = None,
         placement: str = "free", probe: bool = True, tag: str = "", physics_hz: float = 200.0) -> dict:
    """One coupled run. ``tree``: the landed tree for the physics process (None: this one); ``physics_hz``: the
    backend's lowest physics rate (``min_physics_hz``: steps per frame = ceil(physics_hz / rate))."""
    inst = free_instance(1)
    rate_parm = workdir / f"rate{rate}.parm"
    rate_parm.write_text(f"SIM_RATE_HZ {rate}\n")
    name = f"{rate}_{speedup:g}_{placement}_{'landed' if tree else 'current'}{tag}"
    cap = workdir / f"packets_{name}.pkl"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(9002 + 10 * inst), str(MAP),
                              str(workdir / f"pair_{name}.mcap"), str(cap), "1" if probe else "0",
                              str(physics_hz)],
                             stdout=subprocess.PIPE, text=True, cwd=tree or ROOT, env=env_for(tree))
    try:
        line = child.stdout.readline().strip()
        if line != "ready":
            raise SystemExit(f"the physics process did not start ({line!r})")
        with ArduPlane(workdir / f"ap_{name}", speedup=speedup, instance=inst,
                       defaults=[plane_parm, PARM, rate_parm]) as ap:
            ap.wait_ready(120, streams_hz=2)
            where = PLACEMENTS[placement]
            if where is not None:
                _pin(child.pid, where[0])
                _pin(ap.proc.pid, where[1])
            ap.upload_mission(straight_mission(ap.home, [(300, 100), (60000, 100)]))
            ap.air_start(1450, settle_s=3.0)
            ap.set_mode("AUTO")
            ap.rc_override(None)
            s0, w0, a0 = ap.sim_time, time.perf_counter(), _proc_sched_s(ap.proc.pid)
            ap.run_for(window_s, timeout=60 + 3 * window_s / min(speedup, 5))
            s1, w1, a1 = ap.sim_time, time.perf_counter(), _proc_sched_s(ap.proc.pid)
        out, _ = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    st = json.loads(out.strip().splitlines()[-1])
    frames = (s1 - s0) * st["frame_rate"]
    r = {"rate_hz": rate, "speedup": speedup, "placement": placement, "code": "landed" if tree else "current",
         "sim_s": s1 - s0, "wall_s": w1 - w0, "realtime_factor": (s1 - s0) / (w1 - w0),
         "frame_us": 1e6 * (w1 - w0) / frames, "arduplane_cpu_us": 1e6 * (a1[0] - a0[0]) / frames,
         "arduplane_wait_us": 1e6 * (a1[1] - a0[1]) / frames,
         "process_cpu_us": 1e6 * st["cpu_s"] / st["frames"], "duplicates": st["duplicates"],
         "bad_packets": st["bad_packets"], "lookahead_hit_rate": st["lookahead_hits"] / max(st["free_frames"], 1),
         "lookahead_skip_rate": st.get("lookahead_skipped", 0) / max(st["free_frames"], 1)}
    n = st.get("probe")
    if n and n["frames"] > 100 and n["cycles"] > 100:
        f, c = n["frames"], n["cycles"]
        us = 1e6
        r.update({
            "probe_frames": f,
            "probe_frame_us": us * n["cycle_wall"] / c,  # recv return to recv return, free frames
            "physics_cpu_us": us * n["cycle_cpu"] / c,  # the physics thread's CPU per frame, all of it
            "path_incl_us": us * n["path_wall"] / f,  # packet in -> reply sent, wall, including descheduled
            "path_excl_us": us * (n["path_wall"] - n["path_desched"]) / f,
            "path_cpu_us": us * n["path_cpu"] / f,
            "path_desched_us": us * n["path_desched"] / f,
            "preempted_per_frame": (n["path_switches"]) / f,  # switched back in during the reply path
            "send_wall_us": us * n["send_wall"] / f,
            "after_cpu_us": us * n["after_cpu"] / c, "after_wall_us": us * n["after_wall"] / c,
            "after_desched_us": us * n["after_desched"] / c,
            "late_fraction": n["late_frames"] / c,
            "late_us": us * (n["late"] - n["late_desched"]) / c,  # after-reply work the next packet waited for
            "wake_us": us * n["lat_wake"] / max(c - n["late_frames"], 1),
            "recv_wall_us": us * n["recv_wall"] / c,
        })
        r["critical_us"] = r["path_excl_us"] + r["late_us"]
        fr = r["probe_frame_us"]
        r["share"] = {"physics CPU per frame": r["physics_cpu_us"] / fr,
                      "on the critical path (reply path + waited-for work, excl. descheduled)": r["critical_us"] / fr,
                      "the same + all of ArduPlane's waits for a CPU": (r["critical_us"] + r["arduplane_wait_us"]) / fr,
                      "reply path, wall excl. descheduled": r["path_excl_us"] / fr,
                      "reply path, wall incl. descheduled": r["path_incl_us"] / fr,
                      "ArduPlane CPU per frame": r["arduplane_cpu_us"] / r["frame_us"],
                      # of the two processes' own work: what the other jobs on the machine do not pad
                      "physics CPU of both processes' CPU": r["physics_cpu_us"] / (r["physics_cpu_us"]
                                                                                    + r["arduplane_cpu_us"])}
    with open(cap, "rb") as fh:
        r["packets"] = pickle.load(fh)
    return r


def _print_pair(r: dict, label: str) -> None:
    print(f"  {label}: {r['realtime_factor']:.2f}x real time ({r['sim_s']:.1f} s in {r['wall_s']:.2f} s), "
          f"frame {r['frame_us']:.0f} us, ArduPlane CPU {r['arduplane_cpu_us']:.0f} us per frame (and "
          f"{r['arduplane_wait_us']:.0f} us runnable waiting for a CPU)", flush=True)
    if "share" not in r:
        return
    print(f"    physics per frame: CPU {r['physics_cpu_us']:.1f} us (its thread; the whole process over the whole "
          f"run, its log threads and the held frames too, {r['process_cpu_us']:.1f}); reply path "
          f"{r['path_cpu_us']:.1f} us CPU, wall {r['path_excl_us']:.1f} us "
          f"excluding / {r['path_incl_us']:.1f} us including {r['path_desched_us']:.1f} us descheduled (sendto "
          f"{r['send_wall_us']:.1f} us wall), switched out {r['preempted_per_frame']:.2f} "
          f"times per frame on it; after the reply {r['after_cpu_us']:.1f} us CPU ({r['after_desched_us']:.1f} us "
          f"descheduled); the next packet waited for the physics in {100 * r['late_fraction']:.0f} % of frames, "
          f"{r['late_us']:.1f} us per frame; critical path {r['critical_us']:.1f} us; "
          f"{100 * r['lookahead_hit_rate']:.0f} % of frames took steps computed ahead "
          f"({100 * r['lookahead_skip_rate']:.0f} % not stepped ahead: the packet was already waiting)", flush=True)
    print("    share of the frame (" + f"{r['probe_frame_us']:.0f} us seen by the physics): "
          + "; ".join(f"{k} {100 * v:.0f} %" for k, v in r["share"].items()), flush=True)
def _print_alone(tag: str, b: dict) -> None:
    print(f"{tag}: {b['frames']} frames through JsonBackend.handle (no sockets, logging on): "
          f"{b['us_per_frame']:.1f} us per frame of CPU, previous code {b['legacy_us_per_frame']:.1f} us: "
          f"{b['speedup']:.2f}x less; on the reply's path {b['reply_path_us']:.1f} us "
          f"({b['reply_path_speedup']:.2f}x less than the previous code), after the reply (log, stepping ahead) "
          f"{b['after_reply_us']:.1f} us; frames stepped ahead {100 * b['lookahead_hit_rate']:.0f} %; "
          f"right-hand-side evaluations per RK4 step taken {b['evaluations_per_step']:.2f} "
          f"(previously {b['legacy_evaluations_per_step']:.2f}); same reply bytes: {b['same_replies']}", flush=True)
    print(f"  where the time goes (a run with timers around the pieces, {b['timed_us_per_frame']:.1f} us per frame "
          "with the timers; nested: stepping ahead contains RK4 steps and end-of-step loads):")
    for k, v in b["parts_us"].items():
        print(f"    {k}: {v:.1f} us per frame")




#: The physics alone in a tree (this one or the landed one): the captured packets through handle(defer=True)
#: + after_reply(), as the loop runs them, CPU per frame, best of N. Argv: packets pickle, servo map, N, physics Hz.
REPLAY = r'''
import pickle, sys, tempfile, time
from perchlink.dynamics import load_model
from perchlink.sitl.ardupilot import JsonBackend
packets = pickle.load(open(sys.argv[1], "rb"))
m, best, pc = load_model(), (float("inf"),) * 3, time.perf_counter
with tempfile.TemporaryDirectory() as d:
    for k in range(int(sys.argv[3])):
        be = JsonBackend(m, port=0, servo_map=sys.argv[2], start_free=True, log=f"{d}/r{k}.mcap",
                         min_physics_hz=float(sys.argv[4]))
        be.handle(packets[0])
        h, a, tp = be.handle, be.after_reply, 0.0
        c0 = time.process_time()
        for p in packets[1:]:
            t0 = pc()
            h(p, defer=True)
            tp += pc() - t0
            a()
        c = time.process_time() - c0
        best = min(best, (c, tp, c - tp))
        be.close()
print(*(1e6 * v / (len(packets) - 1) for v in best))
'''


def replay_in(tree: str | None, packets_file: Path, repeat: int = 3, physics_hz: float = 200.0
              ) -> tuple[float, float, float]:
    """(CPU us per frame, of it the reply path (handle, wall), the rest (after_reply)), best of ``repeat``."""
    p = subprocess.run([sys.executable, "-c", REPLAY, str(packets_file), str(MAP), str(repeat), str(physics_hz)],
                       env=env_for(tree),
                       cwd=tree or ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"replay failed ({'landed' if tree else 'current'} tree):\n{p.stderr}")
    return tuple(float(v) for v in p.stdout.split()[-3:])


#: The replay as one pass over the first N packets (N = argv[3]; 0 = start-up only; argv[4] the physics Hz), for an
#: instruction count.
REPLAY_ONCE = r'''
import pickle, sys, tempfile
from perchlink.dynamics import load_model
from perchlink.sitl.ardupilot import JsonBackend
packets = pickle.load(open(sys.argv[1], "rb"))[: int(sys.argv[3]) + 1]
m = load_model()
with tempfile.TemporaryDirectory() as d:
    be = JsonBackend(m, port=0, servo_map=sys.argv[2], start_free=True, log=f"{d}/r.mcap",
                     min_physics_hz=float(sys.argv[4]))
    be.handle(packets[0])
    for p in packets[1:]:
        be.handle(p, defer=True)
        be.after_reply()
    be.close()
'''


def instructions_per_frame(tree: str | None, packets_file: Path, frames: int, workdir: Path,
                           physics_hz: float = 200.0) -> float | None:
    """Instructions per frame of the replay under callgrind (the difference of ``frames`` packets and none):
    a count the machine's load does not change. None without valgrind."""
    if shutil.which("valgrind") is None:
        return None
    counts = []
    for n in (0, frames):
        out = workdir / f"cg_{'landed' if tree else 'current'}_{n}.out"
        p = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-c",
                            REPLAY_ONCE, str(packets_file), str(MAP), str(n), str(physics_hz)], env=env_for(tree),
                           cwd=tree or ROOT, capture_output=True, text=True)
        tot = [ln for ln in p.stderr.splitlines() if "Collected :" in ln]
        if p.returncode != 0 or not tot:
            raise SystemExit(f"callgrind failed ({'landed' if tree else 'current'} tree):\n{p.stderr[-2000:]}")
        counts.append(int(tot[-1].split(":")[-1]))
    return (counts[1] - counts[0]) / frames


def probe_cost_us(n: int = 20000) -> tuple[float, float]:
    """(CPU per frame the probe itself adds: a recv + a sendto through it less the bare socket calls; of it,
    the wall time it adds to the reply path it measures: its packet-in to reply-sent less a bare sendto)."""
    import socket

    ns: dict = {}
    exec(CHILD.split("port, smap")[0], ns)  # the probe class, without running the child

    class Held:
        held = False

    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    pa, pb = a.getsockname(), b.getsockname()
    probe = ns["SocketProbe"](a, Held())
    out, send, pc = [], [], time.perf_counter
    for sock in (a, probe, a, probe):
        t0, ts = time.process_time(), 0.0
        for _ in range(n):
            b.sendto(b"x" * 40, pa)
            sock.recvfrom(4096)
            t1 = pc()
            sock.sendto(b"y" * 200, pb)
            ts += pc() - t1
            b.recvfrom(4096)
        out.append(time.process_time() - t0)
        send.append(ts)
    path = probe.n["path_wall"] / 2  # two rounds through the probe
    probe.close()
    b.close()
    return 1e6 * (min(out[1], out[3]) - min(out[0], out[2])) / n, 1e6 * (path - min(send[0], send[2])) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=int, default=200, help="ArduPlane's SIM_RATE_HZ (default 200)")
    ap.add_argument("--speedups", default="1,10,1000")
    ap.add_argument("--physics-hz", type=float, default=200.0,
                    help="the backend's lowest physics rate (min_physics_hz, default 200: one 5-ms step per frame at "
                         "SIM_RATE_HZ 200, four at 50; 50 at --rate 50: one 20-ms step per frame)")
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref of the landed version (default {BASELINE})")
    ap.add_argument("--rounds", type=int, default=2, help="flat-out rounds of current and landed, alternating")
    ap.add_argument("--placements", default="free,split,same", help="flat-out placements to run (current code)")
    ap.add_argument("--legacy", action="store_true", help="also the pre-FlightCore-speed-up comparison")
    ap.add_argument("--instructions", type=int, default=0, metavar="N",
                    help="also count the replay's instructions per frame over N packets under callgrind, both trees "
                         "(a few minutes; independent of the machine's load)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    model = load_model()
    try:
        binary = find_arduplane()
    except Exception as e:  # noqa: BLE001
        print(f"ArduPlane not found ({e}): the physics alone on synthetic packets only")
        _print_alone("SIM_RATE_HZ 200 (synthetic packets)", physics_alone(model, synthetic_packets(200, 4000)))
        return 0
    plane_parm = binary.with_name("plane.parm")
    rate, rows = args.rate, []
    flat = max(float(s) for s in args.speedups.split(","))
    can_pin = hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) >= 2
    from perchlink.sitl.server import initial_point

    tp0, alt0, _ = initial_point(model, None)
    print(f"SIM_RATE_HZ {rate}, physics at least {args.physics_hz:g} Hz, aircraft: {model.aircraft.name} (start trim "
          f"V {tp0.V:.2f} m/s at {alt0:g} m); "
          f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())}; landed version {args.baseline}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_ap_") as d:
        d = Path(d)
        tree = landed_tree(args.baseline, str(d))
        # the landed code flies this tree's aircraft files (sim/): a comparison of the code on the same aircraft
        shutil.copytree(ROOT / "sim", Path(tree) / "sim", dirs_exist_ok=True)
        pcost = probe_cost_us()
        print(f"probe cost: {pcost[0]:.1f} us CPU per frame, {pcost[1]:.1f} us of it on the reply path (in the "
              "physics numbers below, both versions)", flush=True)
        for sp in sorted(float(s) for s in args.speedups.split(",")):
            if sp >= flat:
                continue
            r = pair(plane_parm, rate, sp, 5.0 if sp <= 1 else 30.0, d, physics_hz=args.physics_hz)
            r.pop("packets")
            rows.append(r)
            _print_pair(r, f"--speedup {sp:g}")
        cur, old, captured = [], [], None
        for k in range(args.rounds):
            for t in (None, tree) if k % 2 == 0 else (tree, None):
                r = pair(plane_parm, rate, flat, 60.0, d, tree=t, tag=str(k), physics_hz=args.physics_hz)
                pk = r.pop("packets")
                if t is None and len(pk) > 100:
                    captured = pk
                (old if t else cur).append(r)
                rows.append(r)
                _print_pair(r, f"--speedup {flat:g} (flat out), {'landed ' + args.baseline if t else 'current'}, "
                               f"round {k + 1}")
        for pl in [p for p in args.placements.split(",") if p and p != "free"]:
            if not can_pin:
                print(f"  placement {pl}: skipped (no sched_setaffinity or fewer than 2 CPUs)")
                continue
            r = pair(plane_parm, rate, flat, 60.0, d, placement=pl, physics_hz=args.physics_hz)
            r.pop("packets")
            rows.append(r)
            where = PLACEMENTS[pl]
            _print_pair(r, f"--speedup {flat:g}, placement {pl} (physics on CPU {sorted(where[0])}, ArduPlane on "
                           f"{sorted(where[1])})")

        def med(rs, k):
            vals = [x[k] for x in rs if k in x]
            return statistics.median(vals) if vals else float("nan")

        print(f"flat out, current vs landed {args.baseline} (medians of {args.rounds} rounds each, alternating):")
        for k, what in (("realtime_factor", "pair speed, x real time"), ("frame_us", "frame, us"),
                        ("physics_cpu_us", "physics CPU per frame, us"),
                        ("critical_us", "physics on the critical path, us"),
                        ("path_excl_us", "reply path wall excl. descheduled, us"),
                        ("path_incl_us", "reply path wall incl. descheduled, us"),
                        ("arduplane_cpu_us", "ArduPlane CPU per frame, us")):
            c, o = med(cur, k), med(old, k)
            print(f"  {what}: {c:.1f} vs {o:.1f} (ratio landed/current {o / c:.2f})")
        pkfile = d / "captured.pkl"
        packets = captured if captured else synthetic_packets(rate, 4000)
        pkfile.write_bytes(pickle.dumps(packets))
        new_t, old_t = [], []
        for k in range(3):
            for t in (None, tree) if k % 2 == 0 else (tree, None):
                (old_t if t else new_t).append(replay_in(t, pkfile, physics_hz=args.physics_hz))
        nb, ob = min(new_t), min(old_t)
        print(f"  physics alone ({len(packets) - 1} of ArduPlane's packets, handle + after_reply as the loop calls "
              f"them, logging on, best of 9): CPU {nb[0]:.1f} us per frame vs landed {ob[0]:.1f} (ratio "
              f"{ob[0] / nb[0]:.2f}); on the reply's path (handle) {min(x[1] for x in new_t):.1f} vs "
              f"{min(x[1] for x in old_t):.1f} us (ratio {min(x[1] for x in old_t) / min(x[1] for x in new_t):.2f})")
        if args.instructions:
            n = min(args.instructions, len(packets) - 1)
            ic = instructions_per_frame(None, pkfile, n, d, args.physics_hz)
            il = instructions_per_frame(tree, pkfile, n, d, args.physics_hz)
            if ic is None:
                print("  instructions: valgrind not found")
            else:
                print(f"  physics alone, instructions per frame (callgrind, {n} packets, handle + after_reply): "
                      f"{ic / 1e3:.0f} k vs landed {il / 1e3:.0f} k (ratio {il / ic:.2f})")
        if args.legacy:
            b = physics_alone(model, packets)
            b["rate_hz"] = rate
            rows.append({"physics_alone": b})
            _print_alone("  physics alone, against the code before the FlightCore speed-up", b)
    for r in [min(cur, key=lambda x: x.get("probe_frame_us", 1e9))] if cur else []:
        if "share" not in r:
            continue
        print(f"goal check (SIM_RATE_HZ {rate}, flat out, current code, the fastest round: the least padded by "
              f"other jobs): pair {r['realtime_factor']:.1f}x ({'>=' if r['realtime_factor'] >= 10 else 'NOT >='} "
              "10x); physics share (judged on the first: the pair takes turns on one core, see docs/performance.md):")
        for k, v in r["share"].items():
            if k.startswith("ArduPlane"):
                continue
            print(f"  {k}: {100 * v:.0f} % ({'<' if v < 0.25 else 'NOT <'} 25 %)")
    print(f"load average at the end {' '.join(f'{x:.1f}' for x in os.getloadavg())} (2 cores, shared)")
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

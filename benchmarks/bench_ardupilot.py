"""The coupled pair's speed: a real ArduPlane SITL flying perchlink's physics through the JSON backend.

    python benchmarks/bench_ardupilot.py [--rates 200] [--speedups 1,10,1000] [--pin] [--json]

For each frame rate (ArduPlane's SIM_RATE_HZ: one UDP round trip and one physics frame each) and
each ``--speedup`` (1000 = flat out: ArduPlane never sleeps), the pair is started (the physics in
its own process, as the CLI runs it; this process is the ground station), air-started in FBWA,
switched to AUTO on a straight track, and measured over a window of simulated time:

* simulated s per wall s of the pair;
* the physics side's wall time per frame (packet in -> reply sent: servo map, RK4 steps, reply, MCAP
  logging, the sendto), split into the handling (packet -> reply bytes) and the send, and the rest
  of each frame (ArduPlane's side and the UDP hops);
* the CPU time per frame of each process (the physics from ``os.times``, ArduPlane from
  /proc/PID/stat): the frame is physics CPU + ArduPlane CPU + time neither runs (wake-ups);
* the physics' share of each frame (goal flat out: under 25 %) and the pair's speed (goal: at
  least 10x real time).

Baseline, in the same process: the free-flight packets the physics received from ArduPlane in the
flat-out run (captured by the physics process) are replayed through ``JsonBackend.handle`` (no
sockets, MCAP logging on) by the current code and by the code before the FlightCore speed-up
(``benchmarks/legacy_physics.py``: the previous FlightCore, frame and reply), alternating, best of
several rounds; both must give the same reply bytes. Printed: us per frame of each, their ratio, the
RK4 right-hand-side evaluations per step, and where the current code's time per frame goes.
Needs ArduPlane ($ARDUPLANE_BIN or ../shared/ardupilot/arduplane).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from legacy_physics import LegacyBackend  # noqa: E402

from perchlink.dynamics import load_model  # noqa: E402
from perchlink.sitl import ardupilot as ap_mod  # noqa: E402
from perchlink.sitl.ardupilot import JsonBackend, pack_packet  # noqa: E402
from perchlink.sitl.arduplane import ArduPlane, find_arduplane, free_instance, straight_mission  # noqa: E402

MAP = ROOT / "sim" / "ardupilot" / "ares_c_servos.toml"
PARM = ROOT / "sim" / "ardupilot" / "ares_c.parm"
CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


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


CHILD = r"""
import json, os, pickle, sys
from perchlink.dynamics import load_model
from perchlink.sitl.ardupilot import JsonBackend
be = JsonBackend(load_model(), port=int(sys.argv[1]), servo_map=sys.argv[2], log=sys.argv[3])
captured, handle = [], be.handle
def capture(data, **kw):
    if not be.held and len(captured) < 12000:
        captured.append(data)
    return handle(data, **kw)
be.handle = capture
print("ready", flush=True)
import resource
c0, r0 = os.times(), resource.getrusage(resource.RUSAGE_SELF)
st = be.run(idle_timeout=1.5, wall_timeout=900)
c1, r1 = os.times(), resource.getrusage(resource.RUSAGE_SELF)
with open(sys.argv[4], "wb") as f:
    pickle.dump(captured, f)
d = st.as_dict()
d["cpu_s"] = (c1.user - c0.user) + (c1.system - c0.system)
d["involuntary_switches"] = r1.ru_nivcsw - r0.ru_nivcsw  # preempted (e.g. by ArduPlane, once woken)
print(json.dumps(d), flush=True)
"""


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads), from /proc/PID/stat."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return float("nan")


def _pin(pid: int, cpu: int) -> None:
    """Every thread of a process onto one CPU (Linux)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except OSError:
            pass


def pair(plane_parm: Path, rate: int, speedup: float, window_s: float, workdir: Path, pin: bool = False) -> dict:
    """The physics in its own process (as ``perchlink sitl --ardupilot`` runs), ArduPlane, and this
    process as the ground station (streams at 2 Hz). ``pin``: the physics on CPU 0 and ArduPlane on
    CPU 1 (``taskset``), so that neither runs on the other's core once woken by its packet."""
    inst = free_instance(1)
    rate_parm = workdir / f"rate{rate}.parm"
    rate_parm.write_text(f"SIM_RATE_HZ {rate}\n")
    cap = workdir / f"packets_{rate}_{speedup:g}.pkl"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(9002 + 10 * inst), str(MAP),
                              str(workdir / f"pair_{rate}_{speedup:g}.mcap"), str(cap)], stdout=subprocess.PIPE,
                             text=True, cwd=ROOT)
    try:
        assert child.stdout.readline().strip() == "ready"
        with ArduPlane(workdir / f"ap_{rate}_{speedup:g}", speedup=speedup, instance=inst,
                       defaults=[plane_parm, PARM, rate_parm]) as ap:
            ap.wait_ready(120, streams_hz=2)
            if pin:
                _pin(child.pid, 0)
                _pin(ap.proc.pid, 1)
            ap.upload_mission(straight_mission(ap.home, [(300, 100), (60000, 100)]))
            ap.air_start(1450, settle_s=3.0)
            ap.set_mode("AUTO")
            ap.rc_override(None)
            s0, w0, a0 = ap.sim_time, time.perf_counter(), _proc_cpu_s(ap.proc.pid)
            ap.run_for(window_s, timeout=60 + 3 * window_s / min(speedup, 5))
            s1, w1, a1 = ap.sim_time, time.perf_counter(), _proc_cpu_s(ap.proc.pid)
        out, _ = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    st = json.loads(out.strip().splitlines()[-1])
    frames = (s1 - s0) * st["frame_rate"]
    period = (w1 - w0) / frames
    phys = st["free_time_per_frame_us"] * 1e-6
    send = st["send_s"] / st["frames"]
    with open(cap, "rb") as f:
        packets = pickle.load(f)
    return {"rate_hz": rate, "speedup": speedup, "sim_s": s1 - s0, "wall_s": w1 - w0, "frames": frames,
            "realtime_factor": (s1 - s0) / (w1 - w0), "frame_us": 1e6 * period, "physics_us": 1e6 * phys,
            "physics_handle_us": st["free_reply_per_frame_us"], "physics_send_us": 1e6 * send,
            "physics_send_cpu_us": st["send_cpu_per_frame_us"],
            "physics_cpu_path_share": 1e-6 * (st["free_reply_per_frame_us"] + st["send_cpu_per_frame_us"]) / period,
            "physics_after_us": st["after_per_frame_us"],
            "lookahead_hit_rate": st["lookahead_hits"] / max(st["free_frames"], 1),
            "rest_us": 1e6 * (period - phys), "physics_share": phys / period,
            "physics_cpu_us": 1e6 * st["cpu_s"] / st["frames"],
            "physics_preempted_per_frame": st["involuntary_switches"] / st["frames"],
            "arduplane_cpu_us": 1e6 * (a1 - a0) / frames,
            "frame_rate_seen": st["frame_rate"], "bad_packets": st["bad_packets"], "duplicates": st["duplicates"],
            "packets": packets}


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", default="200")
    ap.add_argument("--speedups", default="1,10,1000")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--pin", action="store_true", help="also run flat out with the physics on CPU 0, ArduPlane on 1")
    args = ap.parse_args()
    model = load_model()
    try:
        binary = find_arduplane()
    except Exception as e:  # noqa: BLE001
        print(f"ArduPlane not found ({e}): the physics alone on synthetic packets only")
        _print_alone("SIM_RATE_HZ 200 (synthetic packets)", physics_alone(model, synthetic_packets(200, 4000)))
        return 0
    plane_parm = binary.with_name("plane.parm")
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for rate in [int(r) for r in args.rates.split(",")]:
            print(f"SIM_RATE_HZ {rate}:", flush=True)
            captured = None
            runs = [(sp, False) for sp in sorted(float(s) for s in args.speedups.split(","))]
            can_pin = hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) >= 2
            if args.pin and can_pin:
                runs.append((max(sp for sp, _ in runs), True))
            for sp, pin in runs:
                window = 5.0 if sp <= 1 else 30.0 if sp <= 10 else 60.0
                r = pair(plane_parm, rate, sp, window, Path(d), pin)
                r["pinned"] = pin
                captured = r.pop("packets") or captured
                rows.append(r)
                print(f"  --speedup {sp:g}{' (pinned: physics CPU 0, ArduPlane CPU 1)' if pin else ''}: "
                      f"{r['realtime_factor']:.2f}x real time ({r['sim_s']:.1f} s in "
                      f"{r['wall_s']:.2f} s), frame {r['frame_us']:.0f} us = physics {r['physics_us']:.0f} us "
                      f"({100 * r['physics_share']:.0f} %: handling {r['physics_handle_us']:.0f} + sendto "
                      f"{r['physics_send_us']:.0f} of which CPU {r['physics_send_cpu_us']:.0f}: handling + sendto CPU "
                      f"= {100 * r['physics_cpu_path_share']:.0f} % of the frame; "
                      f"after the reply, in ArduPlane's time: {r['physics_after_us']:.0f}, "
                      f"{100 * r['lookahead_hit_rate']:.0f} % of free frames stepped ahead) + ArduPlane and UDP "
                      f"{r['rest_us']:.0f} us; CPU per frame: "
                      f"physics {r['physics_cpu_us']:.0f} us, ArduPlane {r['arduplane_cpu_us']:.0f} us; "
                      f"physics preempted {r['physics_preempted_per_frame']:.2f} times per frame; "
                      f"{r['duplicates']} duplicates", flush=True)
            packets = captured if captured and len(captured) > 100 else synthetic_packets(rate, 4000)
            b = physics_alone(model, packets)
            b["rate_hz"] = rate
            rows.append({"physics_alone": b})
            _print_alone(f"  physics alone, SIM_RATE_HZ {rate} (ArduPlane's packets of the fastest run)", b)
    for r in rows:
        if r.get("speedup", 0) >= 100:
            need = r["rest_us"] / 3
            tag = " pinned" if r["pinned"] else ""
            print(f"goal check SIM_RATE_HZ {r['rate_hz']}{tag}: physics share {100 * r['physics_share']:.0f} % "
                  f"({'<' if r['physics_share'] < 0.25 else 'NOT <'} 25 %; under 25 % needs the physics side "
                  f"<= {need:.0f} us per frame against this ArduPlane + UDP {r['rest_us']:.0f} us), pair "
                  f"{r['realtime_factor']:.1f}x ({'>=' if r['realtime_factor'] >= 10 else 'NOT >='} 10x); counting "
                  f"only the physics' CPU on the reply's path (the sendto's wall time is mostly ArduPlane running "
                  f"once woken): {100 * r['physics_cpu_path_share']:.0f} %")
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

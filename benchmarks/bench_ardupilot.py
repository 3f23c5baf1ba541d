"""The coupled pair's speed: a real ArduPlane SITL flying perchlink's physics through the JSON backend.

    python benchmarks/bench_ardupilot.py [--rates 400,1200] [--speedups 1,10,1000] [--json]

For each frame rate (ArduPlane's SIM_RATE_HZ: one UDP round trip and one physics frame each) and
each ``--speedup`` (1000 = flat out: ArduPlane never sleeps), the pair is started (the physics in
its own process, as the CLI runs it; this process is the ground station), air-started in FBWA,
switched to AUTO on a straight track, and measured over a window of simulated time:

* simulated s per wall s of the pair;
* the physics side's wall time per frame (packet in -> reply out: servo map, RK4 steps, reply,
  MCAP logging), and the rest of each frame (ArduPlane's side and the two UDP hops);
* the physics' share of each frame (goal flat out: under 25 %) and the pair's speed (goal: at
  least 10x real time).

Baseline, in the same process: the physics side alone (``JsonBackend.handle`` on prepared packets,
no sockets), its time per frame; the pair's flat-out frame time is printed as a ratio to it.
Needs ArduPlane ($ARDUPLANE_BIN or ../shared/ardupilot/arduplane).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from perchlink.dynamics import load_model  # noqa: E402
from perchlink.sitl.ardupilot import JsonBackend, pack_packet  # noqa: E402
from perchlink.sitl.arduplane import ArduPlane, find_arduplane, free_instance, straight_mission  # noqa: E402

MAP = ROOT / "sim" / "ardupilot" / "ares_c_servos.toml"
PARM = ROOT / "sim" / "ardupilot" / "ares_c.parm"


def physics_alone(model, rate: int, frames: int = 4000) -> float:
    """us per frame of JsonBackend.handle without sockets (free flight on trim-ish PWM, logging on)."""
    with tempfile.TemporaryDirectory() as d:
        be = JsonBackend(model, port=0, servo_map=MAP, start_free=True, log=Path(d) / "b.mcap")
        pwm = [1500, 1542, 1450, 1542, 0, 0, 0, 0, 2000, 2000, 1833]
        pk = [pack_packet(rate, k, pwm) for k in range(frames)]
        be.handle(pk[0])
        t0 = time.perf_counter()
        for p in pk[1:]:
            be.handle(p)
        dt = time.perf_counter() - t0
        be.close()
    return 1e6 * dt / (frames - 1)


CHILD = r"""
import json, sys
from perchlink.dynamics import load_model
from perchlink.sitl.ardupilot import JsonBackend
be = JsonBackend(load_model(), port=int(sys.argv[1]), servo_map=sys.argv[2], log=sys.argv[3])
print("ready", flush=True)
st = be.run(idle_timeout=1.5, wall_timeout=900)
print(json.dumps(st.as_dict()), flush=True)
"""


def pair(plane_parm: Path, rate: int, speedup: float, window_s: float, workdir: Path) -> dict:
    """The physics in its own process (as ``perchlink sitl --ardupilot`` runs), ArduPlane, and this
    process as the ground station (streams at 2 Hz)."""
    inst = free_instance(1)
    rate_parm = workdir / f"rate{rate}.parm"
    rate_parm.write_text(f"SIM_RATE_HZ {rate}\n")
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(9002 + 10 * inst), str(MAP),
                              str(workdir / f"pair_{rate}_{speedup:g}.mcap")], stdout=subprocess.PIPE, text=True,
                             cwd=ROOT)
    try:
        assert child.stdout.readline().strip() == "ready"
        with ArduPlane(workdir / f"ap_{rate}_{speedup:g}", speedup=speedup, instance=inst,
                       defaults=[plane_parm, PARM, rate_parm]) as ap:
            ap.wait_ready(120, streams_hz=2)
            ap.upload_mission(straight_mission(ap.home, [(300, 100), (60000, 100)]))
            ap.air_start(1450, settle_s=3.0)
            ap.set_mode("AUTO")
            ap.rc_override(None)
            s0, w0 = ap.sim_time, time.perf_counter()
            ap.run_for(window_s, timeout=60 + 3 * window_s / min(speedup, 5))
            s1, w1 = ap.sim_time, time.perf_counter()
        out, _ = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    st = json.loads(out.strip().splitlines()[-1])
    frames = (s1 - s0) * st["frame_rate"]
    period = (w1 - w0) / frames
    phys = st["free_time_per_frame_us"] * 1e-6
    return {"rate_hz": rate, "speedup": speedup, "sim_s": s1 - s0, "wall_s": w1 - w0, "frames": frames,
            "realtime_factor": (s1 - s0) / (w1 - w0), "frame_us": 1e6 * period, "physics_us": 1e6 * phys,
            "rest_us": 1e6 * (period - phys), "physics_share": phys / period,
            "frame_rate_seen": st["frame_rate"], "bad_packets": st["bad_packets"], "duplicates": st["duplicates"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", default="400,1200")
    ap.add_argument("--speedups", default="1,10,1000")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    try:
        binary = find_arduplane()
    except Exception as e:  # noqa: BLE001
        print(f"skipped: {e}")
        return 0
    plane_parm = binary.with_name("plane.parm")
    model = load_model()
    rows, base = [], {}
    with tempfile.TemporaryDirectory() as d:
        for rate in [int(r) for r in args.rates.split(",")]:
            base[rate] = physics_alone(model, rate)
            print(f"SIM_RATE_HZ {rate}: physics alone (baseline, no sockets) {base[rate]:.1f} us per frame", flush=True)
            for sp in [float(s) for s in args.speedups.split(",")]:
                window = 5.0 if sp <= 1 else 30.0 if sp <= 10 else 60.0
                r = pair(plane_parm, rate, sp, window, Path(d))
                r["baseline_physics_us"] = base[rate]
                r["frame_over_baseline"] = r["frame_us"] / base[rate]
                rows.append(r)
                print(f"  --speedup {sp:g}: {r['realtime_factor']:.2f}x real time ({r['sim_s']:.1f} s in "
                      f"{r['wall_s']:.2f} s), frame {r['frame_us']:.0f} us = physics {r['physics_us']:.0f} us "
                      f"({100 * r['physics_share']:.0f} %) + ArduPlane and UDP {r['rest_us']:.0f} us; frame "
                      f"{r['frame_over_baseline']:.1f}x the physics baseline; {r['duplicates']} duplicates",
                      flush=True)
    flat = [r for r in rows if r["speedup"] >= 100]
    for r in flat:
        print(f"goal check SIM_RATE_HZ {r['rate_hz']}: physics share {100 * r['physics_share']:.0f} % "
              f"({'<' if r['physics_share'] < 0.25 else 'NOT <'} 25 %), pair {r['realtime_factor']:.1f}x "
              f"({'>=' if r['realtime_factor'] >= 10 else 'NOT >='} 10x)")
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

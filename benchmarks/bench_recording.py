"""Recording layer benchmark: write cost per message and log read speed.

    python benchmarks/bench_recording.py [--quick]

Prints messages/s and microseconds per call for state-sized JSON dicts and for MAVLink messages
(each MAVLink call writes a decoded JSON message and the raw frame), the wall time a SITL second
(250 Hz state + 150 MAVLink msg/s) costs, and the read speed of a 1-hour 50 Hz one-topic log
through ``read_log(...).arrays(topic)`` against the mcap library's own iteration.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mcap.reader import make_reader  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from perchlink.recording import McapSink, Recorder, read_log  # noqa: E402
from perchlink.recording import schemas as S  # noqa: E402

KEYS = ["t", "u", "w", "q", "theta", "x", "z", "V", "alpha", "gamma", "iota_cmd", "iota", "theta_b_cmd",
        "theta_b", "theta_t_cmd", "theta_t", "delta_e_cmd", "delta_e", "throttle_cmd", "throttle", "fx",
        "fz", "my", "mass", "x_cg", "z_cg", "iy"]


def state(i: int, t: float) -> dict:
    d = {k: 0.1 * j + 1e-3 * i for j, k in enumerate(KEYS)}
    d["t"] = t
    return d


def mav_messages(mav):
    out = [
        mav.attitude_encode(1000, 0.1, -0.2, 0.3, 0.01, 0.02, -0.03),
        mav.global_position_int_encode(5000, -353621474, 1491651746, 584000, 10000, 12, -34, 5, 9000),
        mav.vfr_hud_encode(12.1, 12.0, 90, 55, 1.2, 0.3),
        mav.servo_output_raw_encode(123456, 0, *range(1000, 1016)),
        mav.heartbeat_encode(1, 3, 81, 0, 4),
        mav.sys_status_encode(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0),
    ]
    for m in out:
        m.pack(mav)
    return out


def bench_state(path: Path, n: int) -> float:
    rows = [state(i, i / 250) for i in range(1000)]
    with Recorder.mcap(path) as rec:
        t0 = time.perf_counter()
        for i in range(n):
            rec.state(i / 250, rows[i % 1000])
        dt = time.perf_counter() - t0
    return dt


def bench_mavlink(path: Path, n: int) -> float:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = mav_messages(mav)
    with Recorder.mcap(path) as rec:
        t0 = time.perf_counter()
        for i in range(n):
            rec.mavlink(i / 150, msgs[i % len(msgs)], "out")
        dt = time.perf_counter() - t0
    return dt


def bench_sitl_second(path: Path, seconds: int) -> float:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = mav_messages(mav)
    rows = [state(i, i / 250) for i in range(250)]
    with Recorder.mcap(path) as rec:
        t0 = time.perf_counter()
        k = 0
        for s in range(seconds):
            for i in range(250):
                t = s + i / 250
                rec.state(t, rows[i])
                if i % 5 < 3:  # 150 MAVLink messages per second
                    rec.mavlink(t, msgs[k % len(msgs)], "out")
                    k += 1
        dt = time.perf_counter() - t0
    return dt / seconds


def make_read_log(path: Path, n: int) -> None:
    sink = McapSink(path, flush_interval_s=1.0, flush_thread=False)
    rec = Recorder(sink)
    rows = [state(i, 0.0) for i in range(1000)]
    for i in range(n):
        rec.state(i / 50, rows[i % 1000])
    rec.close()


def bench_read(path: Path, topic: str) -> dict[str, float]:
    res = {}
    t0 = time.perf_counter()
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages(topics=[topic]))
    res["mcap_iter"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    with open(path, "rb") as f:
        for _s, _c, m in make_reader(f).iter_messages(topics=[topic]):
            json.loads(m.data)
    res["mcap_iter_json"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log = read_log(path)
    t_scan = time.perf_counter() - t0
    a = log.arrays(topic)
    res["read_log_arrays"] = time.perf_counter() - t0
    res["read_log_scan"] = t_scan
    assert len(a["t"]) == n, (len(a["t"]), n)
    res["n"] = n
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a few seconds in all)")
    args = ap.parse_args()
    n_state = 20_000 if args.quick else 100_000
    n_mav = 10_000 if args.quick else 50_000
    n_read = 30_000 if args.quick else 180_000  # 180,000 = 1 hour at 50 Hz
    json_lib = "orjson" if S._orjson is not None else "json (stdlib)"
    print(f"perchlink recording benchmark (JSON encoder: {json_lib}; python {sys.version.split()[0]})")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        dt = bench_state(d / "state.mcap", n_state)
        print(f"write /sim/state ({len(KEYS)} floats):  {n_state / dt:10,.0f} msg/s  "
              f"{dt / n_state * 1e6:6.2f} us/write")
        row = state(1, 0.1)
        m = 20000
        t0 = time.perf_counter()
        for _ in range(m):
            S._stdlib_dumps(row)
        t_std = (time.perf_counter() - t0) / m
        t0 = time.perf_counter()
        for _ in range(m):
            S.dumps(row)
        t_fast = (time.perf_counter() - t0) / m
        print(f"  of which JSON encoding: {t_fast * 1e6:.2f} us ({json_lib}); stdlib json would be "
              f"{t_std * 1e6:.2f} us")
        dt = bench_mavlink(d / "mav.mcap", n_mav)
        print(f"write MAVLink (decoded + raw frame):  {n_mav / dt:10,.0f} msg/s  {dt / n_mav * 1e6:6.2f} us/message")
        secs = 10 if args.quick else 60
        per = bench_sitl_second(d / "sitl.mcap", secs)
        print(f"SITL load, 250 Hz state + 150 MAVLink msg/s: {per * 1e3:.2f} ms of wall time per second "
              f"({per * 100:.2f} % of real time)")
        path = d / "hour.mcap"
        make_read_log(path, n_read)
        size = path.stat().st_size
        r = bench_read(path, "/sim/state")
        n = r["n"]
        print(f"read {n:,} /sim/state messages ({n / 50 / 3600:.2f} h at 50 Hz, {size / 1e6:.1f} MB):")
        print(f"  mcap reader, iterate only:     {r['mcap_iter']:6.2f} s  {n / r['mcap_iter']:10,.0f} msg/s")
        print(f"  mcap reader + json.loads:      {r['mcap_iter_json']:6.2f} s  {n / r['mcap_iter_json']:10,.0f} msg/s")
        print(f"  read_log().arrays(topic):      {r['read_log_arrays']:6.2f} s  "
              f"{n / r['read_log_arrays']:10,.0f} msg/s  (scan {r['read_log_scan']:.2f} s)")
        print(f"  ratio read_log.arrays / mcap iterate: {r['read_log_arrays'] / r['mcap_iter']:.2f}x "
              f"(target <= 2x)")


if __name__ == "__main__":
    main()

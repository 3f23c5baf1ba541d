"""The recording layer: Recorder -> McapSink -> MCAP file -> read_log, crash safety, damaged files."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from perchlink.errors import PerchlinkError  # noqa: E402
from perchlink.recording import LogError, McapSink, Recorder, read_log  # noqa: E402
from perchlink.recording import schemas as S  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _mav(sysid=1, compid=1):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _sample_messages(mav):
    """A spread of real messages: scalars, char[], uint8/int16/float arrays, NaN, extensions."""
    return [
        mav.heartbeat_encode(1, 3, 81, 0, 4),
        mav.param_value_encode(b"RLL2SRV_P", 1.25, 9, 812, 17),
        mav.gps_status_encode(7, bytes(range(20)), bytes([1] * 20), bytes(range(20, 40)),
                              bytes(range(40, 60)), bytes([9] * 20)),
        mav.servo_output_raw_encode(123456, 0, *range(1000, 1016)),
        mav.command_long_encode(1, 1, 3000, 0, 0.25, math.nan, math.nan, math.nan, math.nan, math.nan, 0),
        mav.attitude_encode(1000, 0.1, -0.2, 0.3, 0.01, 0.02, -0.03),
        mav.statustext_encode(6, b"Perch manoeuvre complete", 7, 2),
        mav.global_position_int_encode(5000, -353621474, 1491651746, 584000, 10000, 12, -34, 5, 9000),
        mav.gps_raw_int_encode(2 ** 50 + 3, 3, 1, 2, 3, 4, 5, 6, 7, 8),
    ]


def _state(i, t):
    return {"t": t, "u": 12.0 + 0.001 * i, "w": 0.4, "q": -0.01 * i, "theta": 0.05, "x": 12.0 * t,
            "z": -30.0, "V": 12.01, "alpha": 0.033, "gamma": 0.017, "iota_cmd": 0.1, "iota": 0.09,
            "fx": 1.5, "fz": -40.0, "my": 0.02, "mass": 4.1, "x_cg": 0.31, "z_cg": 0.0, "iy": 0.42}


@pytest.fixture
def rec_path(tmp_path):
    return tmp_path / "run.mcap"


def test_round_trip_state_command_event_metadata(rec_path):
    meta = {"perchlink": {"seed": 42, "aircraft_sha256": "ab" * 32}, "scenario": {"name": "perch"}}
    att = {"aircraft.toml": "name = 'ares_c'\n", "scenario.toml": b"[run]\nt_end = 4\n"}
    # perchlink's own topics only (the Foxglove topics: tests/test_foxglove.py)
    with Recorder.mcap(rec_path, metadata=meta, attachments=att, foxglove=False) as rec:
        for i in range(600):
            t = i / 250
            s = _state(i, t)
            if i == 7:
                s["w"] = math.nan
                s["q"] = math.inf
            s["extra_np"] = np.float64(0.5) if i % 2 else np.float32(0.25)
            rec.state(t, s)
            if i % 50 == 0:
                rec.command(t, {"iota": 0.1 * i, "throttle": 0.6, "source": "scenario"})
        rec.event(1.0, "phase", "pitch-up starts", phase="pitch_up", n=3)
        rec.event(2.0, "warning", "tail stalls", alpha=0.3)
    log = read_log(rec_path)
    assert not log.truncated and log.warnings == []
    assert log.topics == {"/sim/state": 600, "/sim/command": 12, "/sim/event": 2}
    a = log.arrays("/sim/state")
    assert len(a["t"]) == 600
    np.testing.assert_array_equal(a["t"], np.arange(600) / 250)
    np.testing.assert_array_equal(a["t_payload"], np.arange(600) / 250)
    expect_u = np.array([12.0 + 0.001 * i for i in range(600)])
    np.testing.assert_array_equal(a["u"], expect_u)  # floats survive exactly
    assert math.isnan(a["w"][7]) and math.isnan(a["q"][7]) and a["w"][8] == 0.4
    np.testing.assert_array_equal(a["_seq"], np.arange(600))
    assert a["extra_np"][0] == 0.25 and a["extra_np"][1] == 0.5
    c = log.arrays("/sim/command")
    np.testing.assert_allclose(c["iota"], 0.1 * np.arange(0, 600, 50))
    assert list(c["source"]) == ["scenario"] * 12 and c["source"].dtype == object
    assert log.metadata["perchlink"]["seed"] == "42"
    assert log.metadata["perchlink"]["aircraft_sha256"] == "ab" * 32
    assert log.metadata["perchlink"]["version"]
    assert log.metadata["scenario"] == {"name": "perch"}
    assert log.attachments == {"aircraft.toml": b"name = 'ares_c'\n", "scenario.toml": b"[run]\nt_end = 4\n"}
    assert log.attachment_media_types["aircraft.toml"] == "application/toml"
    assert log.events == [
        {"t": 1.0, "kind": "phase", "text": "pitch-up starts", "phase": "pitch_up", "n": 3},
        {"t": 2.0, "kind": "warning", "text": "tail stalls", "alpha": 0.3},
    ]
    summ = log.summary
    assert summ["message_counts"] == {"/sim/state": 600, "/sim/command": 12, "/sim/event": 2}
    assert summ["events"] == log.events
    assert log.duration == pytest.approx(599 / 250)
    assert log.gaps == {}


def test_mavlink_round_trip_decoded_and_raw(rec_path):
    mav = _mav()
    gcs = _mav(255, 190)
    sent = []
    with Recorder.mcap(rec_path) as rec:
        for k in range(3):
            for m in _sample_messages(mav):
                buf = m.pack(mav)
                rec.mavlink(0.1 * k, m, "out")
                sent.append(("out", buf, m))
            m = gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            buf = m.pack(gcs)
            got = mav.decode(bytearray(buf))  # what a receiver would hand us
            rec.mavlink(0.1 * k + 0.05, got, "in")
            sent.append(("in", buf, got))
    log = read_log(rec_path)
    names = {m.get_type() for _, _, m in sent if m.get_srcSystem() == 1}
    for n in names:
        assert log.topics[f"/mavlink/1/1/{n}"] == 3
    assert log.topics["/mavlink/255/190/COMMAND_LONG"] == 3
    # decoded values equal what pymavlink decodes from the wire frame (float fields of messages we
    # sent hold the sender's double, the wire a float32 of it)
    for direction, buf, m in sent:
        ref = mav.decode(bytearray(buf))
        topic = f"/mavlink/{ref.get_srcSystem()}/{ref.get_srcComponent()}/{ref.get_type()}"
        a = log.arrays(topic)
        for f in ref.fieldnames:
            v = getattr(ref, f)
            col = a[f]
            if isinstance(v, str):
                assert col[0] == v and col.dtype == object
            elif isinstance(v, list):
                assert col.shape == (3, len(v))
                np.testing.assert_array_equal(col[0], np.array(v, dtype=float))
            elif isinstance(v, float) and math.isnan(v):
                assert math.isnan(col[0])
            elif isinstance(v, float):
                assert col[0] == pytest.approx(v, rel=1e-7), (topic, f)
                assert col[0] == float(getattr(m, f)), (topic, f)  # exactly what was recorded
            else:
                assert col[0] == v, (topic, f)
        assert list(a["_dir"]) == [direction] * 3
        np.testing.assert_array_equal(a["_seq"], [0, 1, 2])
    gps = log.arrays("/mavlink/1/1/GPS_STATUS")
    np.testing.assert_array_equal(gps["satellite_prn"][0], np.arange(20))
    assert log.arrays("/mavlink/1/1/GPS_RAW_INT")["time_usec"][0] == float(2 ** 50 + 3)
    assert log.arrays("/mavlink/1/1/STATUSTEXT")["text"][0] == "Perch manoeuvre complete"
    # raw frames: all of them, byte for byte, in order, with their direction
    raw = [(d, f) for _t, _pt, d, f in log.iter_raw()]
    assert raw == [(d, b) for d, b, _ in sent]
    assert log.topics["/mavlink/raw/out"] == sum(d == "out" for d, _, _ in sent)


def test_schemas_are_valid_json_schema_and_match_payloads(rec_path):
    mav = _mav()
    msgs = [m for m in _sample_messages(mav) if m.get_type() != "COMMAND_LONG"]  # NaN is null
    with Recorder.mcap(rec_path) as rec:
        rec.state(0.0, _state(0, 0.0))
        rec.command(0.0, {"iota": 0.1, "source": "test"})
        rec.event(0.0, "phase", "start")
        rec.message("/custom/thing", 0.0, {"a": 1, "b": [1.0, 2.0], "c": "x", "d": True})
        for m in msgs:
            m.pack(mav)
            rec.mavlink(0.0, m)
    with open(rec_path, "rb") as f:
        reader = make_reader(f)
        seen = set()
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json":
                assert channel.message_encoding == "mavlink" and schema.name == "mavlink.frame"
                continue
            assert schema.encoding == "jsonschema"
            js = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(js)
            assert js["type"] == "object"
            payload = json.loads(message.data)
            jsonschema.validate(payload, js, cls=jsonschema.Draft202012Validator)
            if channel.topic.startswith("/mavlink/"):
                assert set(js["properties"]) == set(payload)  # a property for every field
                assert set(js["required"]) == set(payload)
            seen.add(channel.topic)
    assert {"/sim/state", "/sim/command", "/sim/event", "/custom/thing", "/mavlink/1/1/GPS_STATUS"} <= seen
    st = S.get(S.SCHEMA_STATE)
    assert "[m/s]" in st["properties"]["u"]["description"]
    assert st["additionalProperties"]["type"] == "number"
    gps = S.mavlink_schema(mavlink.MAVLink_gps_raw_int_message)
    assert "units: degE7" in gps["properties"]["lat"]["description"]
    assert gps["properties"]["time_usec"]["maximum"] == 2 ** 64 - 1
    pv = S.mavlink_schema(mavlink.MAVLink_param_value_message)
    assert pv["properties"]["param_id"] == {"type": "string", "maxLength": 16, "description": "char[16]"}
    assert pv["properties"]["param_value"]["type"] == "number"
    assert "enum: MAV_PARAM_TYPE" in pv["properties"]["param_type"]["description"]
    sv = S.mavlink_schema(mavlink.MAVLink_gps_status_message)["properties"]["satellite_prn"]
    assert sv["type"] == "array" and sv["maxItems"] == 20 and sv["items"]["maximum"] == 255
    # the whole dialect converts
    for cls in mavlink.mavlink_map.values():
        jsonschema.Draft202012Validator.check_schema(S.mavlink_schema(cls))


def test_reader_agrees_with_mcap_library(rec_path):
    mav = _mav()
    with Recorder.mcap(rec_path) as rec:
        for i in range(3000):
            t = i / 250
            rec.state(t, _state(i, t))
            if i % 5 == 0:
                m = mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0)
                m.pack(mav)
                rec.mavlink(t, m)
    log = read_log(rec_path)
    ours = [(tp, t, p) for tp, t, p in log.iter_messages()]
    with open(rec_path, "rb") as f:
        theirs = []
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            p = json.loads(m.data) if ch.message_encoding == "json" else {"data": m.data}
            theirs.append((ch.topic, m.log_time / 1e9, p))
    assert ours == theirs
    with open(rec_path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    fox = sum(n for k, n in log.topics.items() if k.startswith("/foxglove/"))  # tests/test_foxglove.py
    assert log.message_count == stats.message_count == 3000 + 600 + 600 + fox
    assert stats.chunk_count >= 12  # flushed at least once per second of log time (12 s)


class _Dropper:
    """A sink wrapper that loses chosen messages of one topic (what a damaged link or file would)."""

    def __init__(self, sink, topic, drop):
        self.sink, self.topic, self.drop, self.n = sink, topic, set(drop), 0

    def write(self, topic, t, payload, schema_name):
        if topic == self.topic:
            self.n += 1
            if self.n - 1 in self.drop:
                return
        self.sink.write(topic, t, payload, schema_name)

    def write_raw(self, topic, t, data):
        self.sink.write_raw(topic, t, data)

    def close(self):
        self.sink.close()


def test_sequence_gaps_are_reported(rec_path):
    with Recorder(_Dropper(McapSink(rec_path), "/sim/state", drop=[0, 17, 40, 41, 42])) as rec:
        for i in range(100):
            rec.state(i * 0.01, {"u": float(i)})
            rec.command(i * 0.01, {"iota": 0.0})
        assert rec.counts() == {"/sim/state": 100, "/sim/command": 100}  # what the recorder was handed
    log = read_log(rec_path)
    assert log.gaps == {"/sim/state": [(0, 0), (17, 17), (40, 42)]}
    assert log.missing("/sim/state") == 5 and log.missing("/sim/command") == 0
    assert log.topics["/sim/state"] == 95
    assert 17 not in read_log(rec_path).arrays("/sim/state")["_seq"]


def test_recorder_is_thread_safe(rec_path):
    with Recorder.mcap(rec_path) as rec:
        def work(k):
            for i in range(2000):
                rec.message("/shared", i * 1e-3, {"k": k, "i": i})
        th = [threading.Thread(target=work, args=(k,)) for k in range(3)]
        for x in th:
            x.start()
        for x in th:
            x.join()
    log = read_log(rec_path)
    a = log.arrays("/shared")
    assert log.topics["/shared"] == 6000 and log.gaps == {}
    assert sorted(a["_seq"]) == list(range(6000))


def test_bad_times_and_arguments(rec_path):
    with Recorder.mcap(rec_path) as rec:
        with pytest.raises(ValueError, match=">= 0"):
            rec.state(-0.1, {"u": 1.0})
        with pytest.raises(ValueError, match="direction"):
            rec.mavlink(0.0, mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3), "sideways")
        with pytest.raises(ValueError, match="packed"):
            rec.mavlink(0.0, mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3), "out")
    with pytest.raises(ValueError, match="closed"):
        rec.sinks[0].write("/x", 0.0, {"a": 1})


def test_stdlib_json_fallback_matches_orjson():
    p = {"a": 1.5, "b": math.nan, "c": [1, math.inf, 2.0], "d": "é", "e": np.float32(0.25), "f": np.int64(3),
         "g": True, "h": None, "i": np.array([1.0, 2.0])}
    want = {"a": 1.5, "b": None, "c": [1, None, 2.0], "d": "é", "e": 0.25, "f": 3, "g": True, "h": None,
            "i": [1.0, 2.0]}
    assert json.loads(S._stdlib_dumps(p)) == want
    assert json.loads(S.dumps(p)) == want
    assert b"NaN" not in S._stdlib_dumps(p) and b" " not in S._stdlib_dumps({"a": 1, "b": [1, 2]})


# ------------------------------------------------------------------------- crash safety

CHILD = textwrap.dedent("""
    import os, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    from perchlink.recording import Recorder
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rec = Recorder.mcap(sys.argv[1], metadata={"perchlink": {"seed": "7"}})
    t0 = time.monotonic()
    print(repr(time.time()), flush=True)
    i = 0
    while True:
        t = time.monotonic() - t0
        rec.state(t, {"u": 12.0, "i": i})
        if i % 2 == 0:
            m = mav.attitude_encode(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
            m.pack(mav)
            rec.mavlink(t, m, "out")
        i += 1
        time.sleep(max(0.0, (i / 250.0) - (time.monotonic() - t0)))
""")


def _child_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                            env=_child_env(), text=True)
    try:
        start_wall = float(proc.stdout.readline())
        time.sleep(2.6)
        elapsed = time.time() - start_wall
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    log = read_log(path)
    assert log.truncated and any("footer" in w or "truncated" in w for w in log.warnings)
    assert log.metadata["perchlink"]["seed"] == "7"
    a = log.arrays("/sim/state")
    # at least (elapsed - 1 s) of data, contiguous, with no loss inside what was read
    assert a["t"][-1] >= elapsed - 1.0 - 0.1, (a["t"][-1], elapsed)
    assert len(a["t"]) >= (elapsed - 1.1) * 250 * 0.9
    np.testing.assert_array_equal(a["i"], np.arange(len(a["i"])))
    assert log.gaps == {}
    assert log.topics["/mavlink/1/1/ATTITUDE"] >= (elapsed - 1.1) * 125 * 0.9


def test_idle_writer_is_flushed_by_wall_time(rec_path):
    sink = McapSink(rec_path, flush_interval_s=0.3)
    rec = Recorder(sink)
    try:
        for i in range(5):
            rec.state(i * 1e-3, {"u": float(i)})  # 5 ms of log time: no log-time flush
        time.sleep(0.9)
        log = read_log(rec_path)  # the file is still open and unfinished
        assert log.truncated
        assert log.topics == {"/sim/state": 5}
    finally:
        rec.close()
    assert not read_log(rec_path).truncated


# ------------------------------------------------------------------------- damaged files


def _good_file(path, n=2000):
    mav = _mav()
    with Recorder.mcap(path, attachments={"a.txt": "hello"}) as rec:
        for i in range(n):
            t = i / 250
            rec.state(t, {"u": float(i)})
            if i % 10 == 0:
                m = mav.heartbeat_encode(1, 3, 0, 0, 4)
                m.pack(mav)
                rec.mavlink(t, m)
    return path.read_bytes()


def test_truncated_files_are_salvaged_never_crash(tmp_path):
    data = _good_file(tmp_path / "good.mcap")
    cut = tmp_path / "cut.mcap"
    counts = []
    step = max(1, len(data) // 60)
    sizes = sorted(set([9, 20, 100, 500] + list(range(600, len(data), step)) + [len(data) - 1]))
    for size in sizes:
        cut.write_bytes(data[:size])
        log = read_log(cut)
        assert log.truncated and log.warnings, size
        n = log.topics.get("/sim/state", 0)
        if n:
            a = log.arrays("/sim/state")
            np.testing.assert_array_equal(a["u"], np.arange(n))  # a clean prefix
        counts.append(n)
    assert counts == sorted(counts)  # more file, never fewer messages
    assert counts[-1] == 2000  # only the summary was missing
    assert max(counts[:-1]) >= 1500


def test_corrupt_chunk_is_skipped_and_shows_as_gap(tmp_path):
    data = bytearray(_good_file(tmp_path / "good.mcap"))
    log = read_log(tmp_path / "good.mcap")
    seg = log._segments[3]
    mid = (seg.start + seg.end) // 2
    data[mid:mid + 8] = b"\xde\xad\xbe\xef" * 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    assert any("damaged chunk" in w for w in log.warnings)
    assert 0 < log.topics["/sim/state"] < 2000
    assert "/sim/state" in log.gaps and log.missing("/sim/state") == 2000 - log.topics["/sim/state"]
    assert log.attachments == {"a.txt": b"hello"}


def test_garbage_record_length_resyncs_to_next_chunk(tmp_path):
    data = bytearray(_good_file(tmp_path / "good.mcap"))
    seg = read_log(tmp_path / "good.mcap")._segments[2]
    # the chunk record header is 9 + 32 + len('zstd') + 8 bytes before its records
    rec_start = seg.start - (9 + 28 + 4 + 4 + 8)
    assert data[rec_start] == 0x06
    data[rec_start + 1:rec_start + 9] = (2 ** 62).to_bytes(8, "little")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    assert any("skipped" in w for w in log.warnings)
    assert 1000 < log.topics["/sim/state"] < 2000 and log.gaps["/sim/state"]


@pytest.mark.parametrize("content, match", [
    (b"", "empty"),
    (b"hello world, not a log at all", "not an MCAP"),
    (b"\x89MCA", "cut off"),
    (bytes(range(256)) * 10, "not an MCAP"),
])
def test_bad_files_raise_log_error(tmp_path, content, match):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(LogError, match=match) as e:
        read_log(p)
    assert str(p) in str(e.value) and isinstance(e.value, PerchlinkError)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(LogError, match="not found"):
        read_log(tmp_path / "nope.mcap")
    with pytest.raises(LogError, match="directory"):
        read_log(tmp_path)


def test_magic_only_and_unknown_topic(tmp_path):
    p = tmp_path / "m.mcap"
    p.write_bytes(b"\x89MCAP0\r\n")
    log = read_log(p)
    assert log.truncated and log.topics == {} and log.duration == 0
    data = _good_file(tmp_path / "good.mcap", n=10)
    assert data
    with pytest.raises(LogError, match="no topic /nope"):
        read_log(tmp_path / "good.mcap").arrays("/nope")
    with pytest.raises(LogError, match="not JSON"):
        read_log(tmp_path / "good.mcap").arrays("/mavlink/raw/out")


def test_random_corruption_never_raises_anything_but_log_error(tmp_path):
    data = _good_file(tmp_path / "good.mcap", n=800)
    rng = np.random.default_rng(1)
    p = tmp_path / "r.mcap"
    for _ in range(40):
        b = bytearray(data)
        for pos in rng.integers(0, len(b), size=rng.integers(1, 6)):
            b[pos] = int(rng.integers(0, 256))
        p.write_bytes(bytes(b))
        try:
            log = read_log(p)
            for topic in log.topics:
                list(log.iter_messages(topic)) if "raw" in topic else log.arrays(topic)
            _ = (log.gaps, log.events, log.duration)
        except LogError:
            pass

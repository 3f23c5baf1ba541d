"""`perchlink log` tools: info, export (CSV, Parquet, tlog), import (tlog), recover."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from shared_fixtures import free_udp_port

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from perchlink.cli import main  # noqa: E402
from perchlink.recording import Recorder, read_log  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
T0_US = 1_700_000_000_123_456


def _run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def _sitl_recording(path: Path, n=500):
    """A recording like a SITL run writes: state at 250 Hz, MAVLink out and in, events."""
    veh = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(io.BytesIO(), srcSystem=255, srcComponent=190)
    frames = []
    with Recorder.mcap(path, metadata={"perchlink": {"seed": "3"}},
                       attachments={"aircraft.toml": "name='ares_c'"}) as rec:
        veh.set_send_callback(rec.mavlink_send_hook(lambda: t))
        for i in range(n):
            t = i / 250
            rec.state(t, {"t": t, "u": 12.0 + i, "theta": 0.01 * i, "alpha": 0.05})
            if i % 5 == 0:
                veh.attitude_send(i * 4, 0.1, 0.01 * i, 0.0, 0.0, 0.0, 0.0)
                frames.append(_last_frame(veh))
            if i % 50 == 0:
                veh.heartbeat_send(1, 3, 81, 0, 4)
                frames.append(_last_frame(veh))
                m = gcs.command_long_encode(1, 1, 183, 0, 9, 1700, 0, 0, 0, 0, 0)
                buf = m.pack(gcs)
                gcs.seq = (gcs.seq + 1) % 256
                rec.mavlink(t + 0.001, veh.decode(bytearray(buf)), "in")
                frames.append(bytes(buf))
        rec.event(1.0, "phase", "pitch-up")
    return frames


def _last_frame(mav):
    # the frame most recently written to a MAVLink object's BytesIO file
    data = mav.file.getvalue()
    pos, last = 0, b""
    while pos < len(data):
        n = (12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)) if data[pos] == 0xFD else 8 + data[pos + 1]
        last = data[pos:pos + n]
        pos += n
    return bytes(last)


@pytest.fixture
def sitl_file(tmp_path):
    p = tmp_path / "sitl.mcap"
    frames = _sitl_recording(p)
    return p, frames


def test_info_text_and_json(sitl_file, capsys):
    path, _ = sitl_file
    rc, out, err = _run(["log", "info", str(path)], capsys)
    assert rc == 0 and err == ""
    assert "complete" in out and "/sim/state" in out and "250.0" in out and "aircraft.toml" in out
    assert "seed = 3" in out
    rc, out, _ = _run(["log", "info", str(path), "--json"], capsys)
    d = json.loads(out)
    topics = {t["topic"]: t for t in d["topics"]}
    assert topics["/sim/state"]["messages"] == 500
    assert topics["/sim/state"]["rate_hz"] == pytest.approx(250.0)
    assert topics["/mavlink/1/1/ATTITUDE"]["messages"] == 100
    assert topics["/mavlink/1/1/ATTITUDE"]["rate_hz"] == pytest.approx(50.0)
    assert topics["/mavlink/255/190/COMMAND_LONG"]["messages"] == 10
    assert topics["/mavlink/raw/out"]["messages"] == 110 and topics["/mavlink/raw/in"]["messages"] == 10
    assert d["complete"] and not d["truncated"] and d["gaps"] == {} and d["warnings"] == []
    assert d["duration"] == pytest.approx(499 / 250)
    assert d["attachments"]["aircraft.toml"]["bytes"] == len("name='ares_c'")
    assert d["metadata"]["perchlink"]["seed"] == "3" and d["events"] == 1


def test_info_on_truncated_file_reports_it(sitl_file, tmp_path, capsys):
    path, _ = sitl_file
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.7)])
    rc, out, _ = _run(["log", "info", str(cut), "--json"], capsys)
    d = json.loads(out)
    assert rc == 0 and d["truncated"] and d["warnings"]
    rc, out, _ = _run(["log", "info", str(cut)], capsys)
    assert "TRUNCATED" in out and "warnings:" in out


@pytest.mark.parametrize("content, what", [(b"", "empty"), (b"PK\x03\x04 zip file", "not an MCAP")])
def test_bad_input_is_a_clear_error(tmp_path, capsys, content, what):
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    for argv in (["log", "info", str(p)], ["log", "export", str(p), "--topic", "/sim/state"],
                 ["log", "recover", str(p), "-o", str(tmp_path / "o.mcap")],
                 ["log", "export", str(p), "--tlog", str(tmp_path / "o.tlog")]):
        rc, out, err = _run(argv, capsys)
        assert rc == 2, argv
        assert str(p) in err and what in err and "Traceback" not in err


def test_missing_files_and_bad_arguments(sitl_file, tmp_path, capsys):
    path, _ = sitl_file
    rc, _, err = _run(["log", "info", str(tmp_path / "none.mcap")], capsys)
    assert rc == 2 and "none.mcap" in err and "not found" in err
    rc, _, err = _run(["log", "import", str(tmp_path / "none.tlog"), "-o", str(tmp_path / "x.mcap")], capsys)
    assert rc == 2 and "none.tlog" in err
    rc, _, err = _run(["log", "export", str(path), "--topic", "/nope"], capsys)
    assert rc == 2 and "no topic /nope" in err and "/sim/state" in err
    rc, _, err = _run(["log", "export", str(path)], capsys)
    assert rc == 2 and "--topic" in err
    rc, _, err = _run(["log", "export", str(path), "--topic", "/sim/state", "--csv",
                       str(tmp_path / "nodir" / "x.csv")], capsys)
    assert rc == 2 and "does not exist" in err
    rc, _, err = _run(["log", "recover", str(path), "-o", str(path)], capsys)
    assert rc == 2 and "overwrite" in err
    notlog = tmp_path / "notes.tlog"
    notlog.write_bytes(b"just some text that is not telemetry\n" * 3)
    rc, _, err = _run(["log", "import", str(notlog), "-o", str(tmp_path / "n.mcap")], capsys)
    assert rc == 2 and "not a tlog" in err


def test_export_csv_matches_arrays(sitl_file, tmp_path, capsys):
    path, _ = sitl_file
    out = tmp_path / "state.csv"
    rc, _, err = _run(["log", "export", str(path), "--topic", "/sim/state", "--csv", str(out)], capsys)
    assert rc == 0 and "500 rows" in err
    rows = list(csv.DictReader(out.open()))
    a = read_log(path).arrays("/sim/state")
    assert len(rows) == 500
    assert [float(r["t"]) for r in rows] == a["t"].tolist()
    assert [float(r["u"]) for r in rows] == a["u"].tolist()
    assert rows[3]["_seq"] == "3"
    # arrays become one column per element; strings stay strings
    rc, outtxt, _ = _run(["log", "export", str(path), "--topic", "/mavlink/1/1/ATTITUDE"], capsys)
    lines = outtxt.splitlines()
    assert lines[0].split(",")[:3] == ["t", "time_boot_ms", "roll"] and len(lines) == 101
    assert lines[1].split(",")[-1] == "out"


def test_export_parquet_and_missing_pyarrow(sitl_file, tmp_path, capsys, monkeypatch):
    pq = pytest.importorskip("pyarrow.parquet")
    path, _ = sitl_file
    out = tmp_path / "state.parquet"
    rc, _, _ = _run(["log", "export", str(path), "--topic", "/sim/state", "--parquet", str(out)], capsys)
    assert rc == 0
    tab = pq.read_table(out)
    assert tab.num_rows == 500
    np.testing.assert_array_equal(tab.column("u").to_numpy(), 12.0 + np.arange(500))
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    rc, _, err = _run(["log", "export", str(path), "--topic", "/sim/state", "--parquet",
                       str(tmp_path / "x.parquet")], capsys)
    assert rc == 2 and "pyarrow" in err and "not installed" in err


def test_recording_to_tlog_byte_for_byte(sitl_file, tmp_path, capsys):
    path, frames = sitl_file
    out = tmp_path / "sitl.tlog"
    rc, outtxt, _ = _run(["log", "export", str(path), "--tlog", str(out), "--json"], capsys)
    assert rc == 0 and json.loads(outtxt)["frames"] == len(frames)
    data = out.read_bytes()
    got, pos = [], 0
    while pos < len(data):
        (us,) = struct.unpack_from(">Q", data, pos)
        assert abs(us / 1e6 - time.time()) < 600  # wall-clock stamps
        n = (12 + data[pos + 9] + (13 if data[pos + 10] & 1 else 0)) if data[pos + 8] == 0xFD else 8 + data[pos + 9]
        got.append(data[pos + 8:pos + 8 + n])
        pos += 8 + n
    assert got == frames
    # pymavlink reads the rebuilt tlog as a tlog
    conn = mavutil.mavlink_connection(str(out), dialect="ardupilotmega")
    types = []
    while (m := conn.recv_match()) is not None:
        types.append(m.get_type())
    conn.close()
    assert types.count("ATTITUDE") == 100 and types.count("COMMAND_LONG") == 10
    out_only = tmp_path / "out.tlog"
    rc, outtxt, _ = _run(["log", "export", str(path), "--tlog", str(out_only), "--direction", "out",
                          "--json"], capsys)
    assert json.loads(outtxt)["frames"] == 110


# ---------------------------------------------------------------- tlog import


def _tlog_fixture():
    """A tlog as real ground stations write them, with every kind of dirt: MAVLink 1 and 2 frames,
    a signed frame, an unknown message id, a bad CRC, junk bytes, and a cut-off last record.
    Returns (bytes, the records a clean import must keep, expected counts)."""
    veh = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(io.BytesIO(), srcSystem=255, srcComponent=190)
    signer = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=2)
    signer.signing.secret_key = hashlib.sha256(b"perch").digest()
    signer.signing.sign_outgoing = True
    signer.signing.link_id = 0
    signer.signing.timestamp = 1
    keep, blob = [], bytearray()
    ts = T0_US

    def rec(frame, good=True):
        nonlocal ts
        blob.extend(struct.pack(">Q", ts) + frame)
        if good:
            keep.append((ts, bytes(frame)))
        ts += 20_000

    for i in range(60):
        veh.attitude_send(i * 20, 0.01 * i, -0.02, 0.3, 0.0, 0.0, 0.0, force_mavlink1=(i % 3 == 0))
        rec(_last_frame(veh))
        if i % 10 == 0:
            veh.param_value_send(b"SERVO9_MIN", 1000.0 + i, 9, 900, i, force_mavlink1=(i % 20 == 0))
            rec(_last_frame(veh))
            gcs.heartbeat_send(6, 8, 0, 0, 0)
            rec(_last_frame(gcs))
    signer.statustext_send(4, b"signed hello")
    rec(_last_frame(signer))
    # unknown message id 42424 (MAVLink 2), CRC unknowable so kept raw
    unk = bytes([0xFD, 4, 0, 0, 7, 1, 1]) + (42424).to_bytes(3, "little") + b"\x01\x02\x03\x04" + b"\xaa\xbb"
    rec(unk)
    rec(unk)
    veh.heartbeat_send(1, 3, 81, 0, 4)
    bad = bytearray(_last_frame(veh))
    bad[-1] ^= 0xFF
    rec(bytes(bad), good=False)
    blob.extend(b"\x00" * 13)  # junk between records
    veh.attitude_send(9999, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0)
    rec(_last_frame(veh))
    veh.attitude_send(10000, 0.6, 0.6, 0.6, 0.0, 0.0, 0.0)
    last = struct.pack(">Q", ts) + _last_frame(veh)
    blob.extend(last[:20])  # the ground station died mid-record
    return bytes(blob), keep


def test_tlog_import_counts_and_values(tmp_path, capsys):
    data, keep = _tlog_fixture()
    src = tmp_path / "flight.tlog"
    src.write_bytes(data)
    dst = tmp_path / "flight.mcap"
    rc, out, _ = _run(["log", "import", str(src), "-o", str(dst), "--json"], capsys)
    assert rc == 0
    r = json.loads(out)
    assert r["records"] == len(keep) + 1  # + the bad-CRC frame
    assert r["bad_crc"] == 1 and r["unknown"] == {"42424": 2} and r["unknown_total"] == 2
    assert r["decoded"] == len(keep) - 2
    assert r["skipped_bytes"] == 13 and r["truncated_tail"] == 20
    assert r["mavlink1"] == 20 + 3 and r["signed"] == 1 and r["first_us"] == T0_US
    log = read_log(dst)
    assert not log.truncated
    assert log.topics["/mavlink/raw/in"] == len(keep)
    assert log.topics["/mavlink/1/1/ATTITUDE"] == 61
    assert log.topics["/mavlink/255/190/HEARTBEAT"] == 6
    assert log.topics["/mavlink/1/2/STATUSTEXT"] == 1
    assert log.metadata["perchlink.import"]["first_epoch_us"] == str(T0_US)
    assert log.metadata["perchlink.import"]["bad_crc"] == "1"
    att = log.arrays("/mavlink/1/1/ATTITUDE")
    # log time = tlog time relative to the first record; values as pymavlink decodes them
    ref_conn = mavutil.mavlink_connection(str(src), dialect="ardupilotmega")
    ref = []
    while (m := ref_conn.recv_match(type="ATTITUDE")) is not None:
        ref.append((m._timestamp, m.time_boot_ms, m.roll))
    ref_conn.close()
    assert len(ref) == 61
    np.testing.assert_allclose(att["t"], [x[0] - T0_US / 1e6 for x in ref], atol=1e-6)
    np.testing.assert_array_equal(att["time_boot_ms"], [x[1] for x in ref])
    np.testing.assert_array_equal(att["roll"], [x[2] for x in ref])
    pv = log.arrays("/mavlink/1/1/PARAM_VALUE")
    assert list(pv["param_id"]) == ["SERVO9_MIN"] * 6
    assert list(pv["_dir"]) == ["in"] * 6


def test_tlog_mcap_tlog_byte_for_byte(tmp_path, capsys):
    data, keep = _tlog_fixture()
    src = tmp_path / "flight.tlog"
    src.write_bytes(data)
    assert main(["log", "import", str(src), "-o", str(tmp_path / "f.mcap")]) == 0
    assert main(["log", "export", str(tmp_path / "f.mcap"), "--tlog", str(tmp_path / "back.tlog")]) == 0
    capsys.readouterr()
    expect = b"".join(struct.pack(">Q", ts) + fr for ts, fr in keep)
    assert (tmp_path / "back.tlog").read_bytes() == expect
    # a clean tlog round-trips to the identical file
    assert main(["log", "import", str(tmp_path / "back.tlog"), "-o", str(tmp_path / "g.mcap")]) == 0
    assert main(["log", "export", str(tmp_path / "g.mcap"), "--tlog", str(tmp_path / "again.tlog")]) == 0
    assert (tmp_path / "again.tlog").read_bytes() == expect


VEHICLE = """
import os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
m = mavutil.mavlink_connection("udpout:127.0.0.1:" + sys.argv[1], source_system=1, source_component=1)
i = 0
while True:
    m.mav.heartbeat_send(1, 3, 81, 0, 4)
    m.mav.attitude_send(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    i += 1
    time.sleep(0.05)
"""


@pytest.mark.skipif(shutil.which("mavproxy.py") is None, reason="MAVProxy not installed")
def test_real_mavproxy_tlog_round_trip(tmp_path, capsys):
    port = free_udp_port()
    tlog = tmp_path / "mavproxy.tlog"
    veh = subprocess.Popen([sys.executable, "-c", VEHICLE, str(port)], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    mpx = subprocess.Popen(["mavproxy.py", f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={tmp_path}",
                            f"--logfile={tlog}", "--cmd=set param_ftp 0"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 20
        for line in mpx.stdout:
            if "online system 1" in line or time.monotonic() > deadline:
                break
        time.sleep(1.5)
        # MAVProxy buffers its tlog (flushed every 10 s); flushlogs writes it out on every packet
        mpx.stdin.write("set flushlogs 1\n")
        mpx.stdin.flush()
        time.sleep(0.5)
        mpx.stdin.close()
        mpx.terminate()
        try:
            mpx.wait(timeout=5)
        except subprocess.TimeoutExpired:  # flushed on every packet: a kill loses nothing
            mpx.kill()
            mpx.wait()
    finally:
        for p in (mpx, veh):
            if p.poll() is None:
                p.kill()
            p.wait()
        mpx.stdout.close()
    assert tlog.stat().st_size > 1000
    assert main(["log", "import", str(tlog), "-o", str(tmp_path / "m.mcap"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["bad_crc"] == 0 and r["skipped_bytes"] == 0 and r["decoded"] == r["records"]
    log = read_log(tmp_path / "m.mcap")
    assert log.topics["/mavlink/1/1/ATTITUDE"] >= 10
    assert any(t.startswith("/mavlink/255/") for t in log.topics)  # MAVProxy's own messages
    assert main(["log", "export", str(tmp_path / "m.mcap"), "--tlog", str(tmp_path / "back.tlog")]) == 0
    data = tlog.read_bytes()
    assert (tmp_path / "back.tlog").read_bytes() == data[: len(data) - r["truncated_tail"]]


# ---------------------------------------------------------------- recover

KILLED = """
import sys, time
from perchlink.recording import Recorder
rec = Recorder.mcap(sys.argv[1], metadata={"perchlink": {"seed": "11"}}, attachments={"s.toml": "a=1"})
t = 0.0
while True:
    rec.state(t, {"u": t})
    if int(t * 250) % 250 == 0:
        rec.event(t, "tick", "one second")
    t += 0.004
    time.sleep(0.0005)
"""


def test_recover_killed_recording(tmp_path, capsys):
    broken = tmp_path / "broken.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-c", KILLED, str(broken)], env=env)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if broken.exists() and broken.stat().st_size > 20000:
                break
        time.sleep(0.3)
    finally:
        p.kill()
        p.wait()
    before = read_log(broken)
    assert before.truncated and before.topics["/sim/state"] > 100
    fixed = tmp_path / "fixed.mcap"
    rc, out, _ = _run(["log", "recover", str(broken), "-o", str(fixed), "--json"], capsys)
    assert rc == 0
    r = json.loads(out)
    assert r["truncated"] and r["messages"] == before.message_count
    # the indexed (seeking) reader of the mcap library reads the recovered file in full
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert summary.statistics.message_count == before.message_count
        msgs = list(reader.iter_messages())
        assert len(msgs) == before.message_count
        names = [m.name for m in reader.iter_metadata()]
        atts = {a.name: a.data for a in reader.iter_attachments()}
    assert "perchlink.recovered" in names and "perchlink.summary" in names and "perchlink" in names
    assert atts == {"s.toml": b"a=1"}
    after = read_log(fixed)
    assert not after.truncated and after.warnings == []
    np.testing.assert_array_equal(after.arrays("/sim/state")["u"], before.arrays("/sim/state")["u"])
    assert after.summary["closed_cleanly"] == "false"
    assert after.summary["message_counts"] == before.topics
    assert len(after.events) == len(before.events) >= 1
    rc, out, _ = _run(["log", "recover", str(broken), "-o", str(tmp_path / "f2.mcap")], capsys)
    assert rc == 0 and "messages" in out and "warning" in out


def test_cli_subprocess_exit_codes(sitl_file, tmp_path):
    path, _ = sitl_file
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    ok = subprocess.run([sys.executable, "-m", "perchlink", "log", "info", str(path)], capture_output=True,
                        text=True, env=env, timeout=60)
    assert ok.returncode == 0 and "/sim/state" in ok.stdout
    bad = tmp_path / "x.mcap"
    bad.write_text("nope")
    r = subprocess.run([sys.executable, "-m", "perchlink", "log", "info", str(bad)], capture_output=True,
                       text=True, env=env, timeout=60)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr

"""`perchlink log import` of flight logs perchlink did not make: ArduPilot DataFlash (binary and text),
PX4 ULog, tlogs. Every value is checked against what pymavlink (DFReader) and pyulog read directly.

The third-party logs live outside the repository (``../shared/logs`` next to the project, or
``$PERCHLINK_SHARED_LOGS``); the tests that need them skip when they are absent.
"""

from __future__ import annotations

import base64
import collections
import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shared_fixtures import LOGS, MAVPROXY, ROOT, MavProxy, free_udp_port, shared_log

from perchlink.cli import main
from perchlink.errors import InputError
from perchlink.recording import EVENT_TOPIC, convert, read_log
from perchlink.recording.formats import check_format, detect_format

SITL_BIN = "arduplane_4.7_sitl_takeoff_guided.BIN"
ERLE_BIN = "erle_pxf_plane_2014-12-04_real.BIN"
PX4_ULG = "px4_babyshark_vtol_hover_real.ulg"
ALFA_TLOG = "alfa_carbonz_engine_failure_real_plane.tlog"


_log = shared_log


def _run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


# ---------------------------------------------------------------- references (read once per module)


def _df_reference(path: Path) -> dict:
    """What pymavlink's DFReader reads: topic -> {"t": [...], "cols": [...], "rows": [[...], ...]}."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path), zero_time_base=True)
    out: dict = {}
    timed = False
    while (m := r.recv_msg()) is not None:
        f = m.fmt.instance_field
        tp = f"/ardupilot/{m.get_type()}" + (f"/{getattr(m, f)}" if f else "")
        d = out.get(tp)
        if d is None:
            d = out[tp] = {"t": [], "cols": list(m.fmt.columns), "rows": [], "timed": []}
        timed = timed or "TimeUS" in m.fmt.columns or "TimeMS" in m.fmt.columns
        d["t"].append(m._timestamp)
        d["timed"].append(timed)  # DFReader stamps the records before the first timed one 0
        d["rows"].append([getattr(m, c) for c in m.fmt.columns])
    modes = r.flightmode_list()
    r.close()
    return {"topics": out, "modes": modes}


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Each shared log imported once: name -> (result dict, Log)."""
    out = {}
    d = tmp_path_factory.mktemp("imported")
    for name in (SITL_BIN, ERLE_BIN, PX4_ULG, ALFA_TLOG):
        src = LOGS / name
        if src.is_file():
            dst = d / (name + ".mcap")
            res = convert.import_log(src, dst)
            out[name] = (res, read_log(dst))
    return out


def _imp(imported, name):
    _log(name)
    return imported[name]


@pytest.fixture(scope="module")
def df_refs():
    return {}


def _ref(df_refs, name):
    if name not in df_refs:
        df_refs[name] = _df_reference(_log(name))
    return df_refs[name]


def _same(mine, ref) -> bool:
    if isinstance(ref, bytes):  # FILE data: base64 in the JSON
        ref = base64.b64encode(ref).decode()
    if hasattr(ref, "tolist"):
        ref = ref.tolist()
    if isinstance(ref, float) and math.isnan(ref):
        return mine is None or (isinstance(mine, float) and math.isnan(mine))
    if isinstance(mine, np.ndarray):
        mine = mine.tolist()
    return mine == ref and type(mine) in (type(ref), float) if not isinstance(ref, list) else mine == ref


# ---------------------------------------------------------------- format detection


def test_detect_format_by_content_not_extension(tmp_path):
    for name, fmt in ((SITL_BIN, "dataflash_bin"), (ERLE_BIN, "dataflash_bin"), (PX4_ULG, "ulog"),
                      (ALFA_TLOG, "tlog")):
        src = _log(name)
        assert detect_format(src) == fmt
        disguised = tmp_path / ("x.tlog" if fmt != "tlog" else "x.bin")
        disguised.write_bytes(src.read_bytes()[:200_000])
        assert detect_format(disguised) == fmt, name
    junk_first = tmp_path / "j.tlog"  # a tlog whose first bytes are damaged is still a tlog
    junk_first.write_bytes(b"\x00" * 5 + _log(ALFA_TLOG).read_bytes()[:100_000])
    assert detect_format(junk_first) == "tlog"
    txt = tmp_path / "a.bin"
    txt.write_text("FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\nFMT, 129, 23, ATT, Iccc, "
                   "TimeMS,Roll,Pitch,Yaw\nATT, 1000, 1.5, -2.25, 90\n")
    assert detect_format(txt) == "dataflash_text"
    for content, what in ((b"", "empty"), (b"hello world, this is not a log\n" * 5, "text 'hello world"),
                          (bytes(range(256)) * 4, "not a log perchlink can import")):
        bad = tmp_path / "bad.ulg"
        bad.write_bytes(content)
        with pytest.raises(InputError, match=what):
            detect_format(bad)


def test_bin_is_never_taken_for_a_tlog(tmp_path, capsys):
    """Regression: a DataFlash .bin given to the tlog importer wrote 4 garbage frames and exited 0."""
    src = _log(SITL_BIN)
    as_tlog = tmp_path / "flight.tlog"
    as_tlog.write_bytes(src.read_bytes())
    out = tmp_path / "o.mcap"
    with pytest.raises(InputError, match="not a tlog: its content is an ArduPilot DataFlash binary log"):
        convert.import_tlog(as_tlog, out)
    rc, _, err = _run(["log", "import", str(as_tlog), "-o", str(out), "--format", "tlog"], capsys)
    assert rc == 2 and "not a MAVLink telemetry log (tlog)" in err and "DataFlash" in err
    assert "Traceback" not in err
    with pytest.raises(InputError, match="not a PX4 ULog"):
        check_format(as_tlog, "ulog")
    # auto: imported as what it is, whatever its name
    rc, text, _ = _run(["log", "import", str(as_tlog), "-o", str(out)], capsys)
    assert rc == 0 and "DataFlash binary" in text
    assert "/ardupilot/ATT" in read_log(out).topics
    # and a tlog is not taken for anything else
    with pytest.raises(InputError, match="not an ArduPilot DataFlash"):
        check_format(_log(ALFA_TLOG), "dataflash")


# ---------------------------------------------------------------- DataFlash binary vs DFReader


@pytest.mark.parametrize("name", [SITL_BIN, ERLE_BIN])
def test_dataflash_every_value_equals_dfreader(imported, df_refs, name):
    res, log = _imp(imported, name)
    ref = _ref(df_refs, name)["topics"]
    mine = {k: v for k, v in log.topics.items() if k.startswith("/ardupilot/")}
    assert mine == {k: len(v["rows"]) for k, v in ref.items()}
    assert res["messages"] == sum(mine.values())
    for tp, d in ref.items():
        a = log.arrays(tp)
        timed = np.array(d["timed"])
        np.testing.assert_allclose(a["t"][timed], np.array(d["t"])[timed], rtol=0, atol=1e-9, err_msg=tp)
        assert np.all(a["t"][~timed] == a["t"][timed][0] if timed.any() else True)
        for j, col in enumerate(d["cols"]):
            key = "t_payload" if col == "t" else col
            got = a[key].tolist()
            for i, (x, y) in enumerate(zip(got, (r[j] for r in d["rows"]))):
                assert _same(x, y), f"{tp}.{col}[{i}]: {x!r} != {y!r}"
        assert list(a["_seq"]) == list(range(len(d["rows"])))


def test_dataflash_modes_identity_parameters(imported, df_refs):
    for name, firmware, n_modes in ((SITL_BIN, "ArduPlane V4.7.0-dev (1a102416)", 3),
                                    (ERLE_BIN, "ArduPlane V3.1.2beta1 (834f90e8)", 10)):
        res, log = _imp(imported, name)
        ref = _ref(df_refs, name)
        md = log.metadata["perchlink.import"]
        assert md["source_format"] == "dataflash_bin" and md["firmware"] == firmware
        assert md["vehicle"] == "ArduPlane (FIXED_WING)" and md["source_file"] == name
        modes = [e for e in log.events if e["kind"] == "mode"]
        assert len(modes) == n_modes == len(res["modes"])
        # DFReader's flight-mode list merges repeated modes; its times are its own (0 before the clock)
        ours = []
        for e in modes:
            if not ours or ours[-1][0] != e["mode"]:
                ours.append((e["mode"], e["t"]))
        refm = list(ref["modes"])
        while refm and refm[0][0] == "UNKNOWN":  # DFReader's list starts with the time before any MODE
            refm.pop(0)
        assert [m for m, _t in ours] == [m for m, _a, _b in refm]
        np.testing.assert_allclose([t for _m, t in ours], [a for _m, a, _b in refm], atol=1e-6)
        assert all(isinstance(e["mode_number"], int) for e in modes)
        # parameters: first value of every PARM; a later different value is an in-flight change event
        parm = ref["topics"]["/ardupilot/PARM"]
        ic, iv = parm["cols"].index("Name"), parm["cols"].index("Value")
        first, last = {}, {}
        for r in parm["rows"]:
            first.setdefault(r[ic], r[iv])
            last[r[ic]] = r[iv]
        params = log.metadata["perchlink.parameters"]
        assert set(params) == set(first) and all(float(params[k]) == v for k, v in first.items())
        changes = [e for e in log.events if e["kind"] == "parameter"]
        assert {e["name"] for e in changes} == {k for k in first if first[k] != last[k]}
        texts = [e["text"] for e in log.events if e["kind"] == "message"]
        assert texts == [r[-1] for r in ref["topics"]["/ardupilot/MSG"]["rows"]]
    res, log = imported[SITL_BIN]
    assert [m for _t, m in res["modes"]] == ["MANUAL", "TAKEOFF", "GUIDED"]
    assert "dataflash/@SYS/uarts.txt" in log.attachments


def test_dataflash_schema_from_fmt_fmtu(imported):
    import jsonschema

    _res, log = _imp(imported, SITL_BIN)
    ch = {c.topic: c for c in log.channels.values()}
    assert {"/ardupilot/IMU/0", "/ardupilot/IMU/1"} <= set(ch) and "/ardupilot/IMU" not in ch
    sc = json.loads(log.schemas[ch["/ardupilot/IMU/0"].schema_id].data)
    assert sc["properties"]["GyrX"]["unit"] == "rad/s" and "rad/s" in sc["properties"]["GyrX"]["description"]
    assert sc["properties"]["AccZ"]["unit"] == "m/s/s"
    assert "instance" in sc["properties"]["I"]["description"]
    att = json.loads(log.schemas[ch["/ardupilot/ATT"].schema_id].data)
    assert att["properties"]["Roll"]["unit"] == "deg"
    gps = json.loads(log.schemas[ch["/ardupilot/GPS/0"].schema_id].data)
    assert "x 1e-07 (applied" in gps["properties"]["Lat"]["description"]
    for tp in ("/ardupilot/IMU/1", "/ardupilot/GPS/0", "/ardupilot/PARM", "/ardupilot/MODE", "/ardupilot/FILE"):
        schema = json.loads(log.schemas[ch[tp].schema_id].data)
        for _t, _tt, p in zip(range(50), range(50), (p for _x, _y, p in log.iter_messages([tp]))):
            jsonschema.validate(p, schema)
    _res, old = _imp(imported, ERLE_BIN)
    assert "/ardupilot/IMU" in old.topics  # no FMTU in 2014: no instances
    assert old.metadata["perchlink.import"]["clock"].startswith("TimeMS")


# ---------------------------------------------------------------- DataFlash text form


def _write_text_log(src: Path, dst: Path, types: set[str]) -> int:
    """The text form Mission Planner writes and DFReader_text reads: 'NAME, v1, v2, ...' lines, FMT first."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(src), zero_time_base=True)
    n = 0
    with open(dst, "w", encoding="utf-8") as f:
        while (m := r.recv_msg()) is not None:
            name = m.get_type()
            if name not in types and name not in ("FMT", "FMTU", "UNIT", "MULT"):
                continue
            vals = []
            for c in m.fmt.columns:
                v = getattr(m, c)
                vals.append(repr(v) if isinstance(v, float) else str(v))
            f.write(", ".join([name, *vals]) + "\n")
            n += 1
    r.close()
    return n


def test_dataflash_text_imports_to_the_same_values(imported, tmp_path, capsys):
    _res, binlog = _imp(imported, SITL_BIN)
    types = {"ATT", "IMU", "GPS", "MODE", "PARM", "ARSP", "BARO", "CTUN", "RCOU", "AOA", "VER"}
    txt = tmp_path / "flight.log"
    n = _write_text_log(_log(SITL_BIN), txt, types)
    assert n > 10_000
    out = tmp_path / "text.mcap"
    rc, text, _ = _run(["log", "import", str(txt), "-o", str(out), "--format", "dataflash"], capsys)
    assert rc == 0 and "DataFlash text" in text
    tlog = read_log(out)
    assert tlog.metadata["perchlink.import"]["source_format"] == "dataflash_text"
    for tp in sorted(binlog.topics):
        base = tp.split("/")[2]
        if base not in types:
            continue
        assert tlog.topics.get(tp) == binlog.topics[tp], tp
        a, b = tlog.arrays(tp), binlog.arrays(tp)
        np.testing.assert_allclose(a["t"], b["t"], rtol=0, atol=1e-9, err_msg=tp)
        for k in b:
            assert a[k].tolist() == b[k].tolist() or np.array_equal(a[k], b[k], equal_nan=True), f"{tp}.{k}"
    assert [e["mode"] for e in tlog.events if e["kind"] == "mode"] == ["MANUAL", "TAKEOFF", "GUIDED"]
    assert tlog.metadata["perchlink.parameters"] == binlog.metadata["perchlink.parameters"]
    sc = json.loads(next(tlog.schemas[c.schema_id].data for c in tlog.channels.values()
                         if c.topic == "/ardupilot/IMU/0"))
    assert sc["properties"]["GyrX"]["unit"] == "rad/s"
    # and record for record what pymavlink's own text reader reads (its M fields stay strings)
    from pymavlink import DFReader

    r = DFReader.DFReader_text(str(txt), zero_time_base=True)
    ref = collections.defaultdict(list)
    while (m := r.recv_msg()) is not None:
        f = m.fmt.instance_field
        ref[f"/ardupilot/{m.get_type()}" + (f"/{getattr(m, f)}" if f else "")].append(m)
    r.close()
    assert {k: len(v) for k, v in ref.items()} == {k: n for k, n in tlog.topics.items() if k.startswith("/ard")}
    for tp, ms in ref.items():
        a = tlog.arrays(tp)
        for col in ms[0].fmt.columns:
            want = [getattr(m, col) for m in ms]
            if ms[0].fmt.format[ms[0].fmt.colhash[col]] == "M":
                want = [int(v) for v in want]
            assert all(_same(x, y) for x, y in zip(a[col].tolist(), want)), (tp, col)


# ---------------------------------------------------------------- damaged DataFlash


def _stats(mcap: Path) -> dict:
    """What the import reported (the CLI prints it; the MCAP file keeps it)."""
    return json.loads(read_log(mcap).metadata["perchlink.import"]["stats"])


def _counts(ref: dict) -> dict:
    return {k: len(v["rows"]) for k, v in ref["topics"].items()}


def test_truncated_and_corrupt_bin(tmp_path, capsys):
    data = bytearray(_log(SITL_BIN).read_bytes())
    cut = tmp_path / "cut.bin"
    cut_at = int(len(data) * 0.6) + 7
    cut.write_bytes(data[:cut_at])
    out = tmp_path / "cut.mcap"
    rc, text, err = _run(["log", "import", str(cut), "-o", str(out)], capsys)
    assert rc == 0 and "Traceback" not in err
    assert "INCOMPLETE" in text and "stopped at byte" in text and "last good log time" in text
    res = _stats(out)
    stop = res["stopped_at"]
    assert res["complete"] is False and stop["offset"] <= cut_at and cut_at - stop["offset"] < 256
    assert res["bytes_read"] == stop["offset"] and res["truncated_tail"] == cut_at - stop["offset"]
    log = read_log(out)
    ref = _df_reference(cut)
    assert {k: v for k, v in log.topics.items() if k.startswith("/ardupilot/")} == _counts(ref)
    assert stop["time"] == pytest.approx(log.t_end)

    flipped = bytearray(data)
    spots = [int(len(data) * f) for f in (0.25, 0.5, 0.75)]
    for p in spots:
        for i in range(p, p + 50):
            flipped[i] ^= 0xFF
    bad = tmp_path / "flipped.bin"
    bad.write_bytes(flipped)
    rc, text, err = _run(["log", "import", str(bad), "-o", str(out)], capsys)
    assert rc == 0 and "DAMAGED" in text and "Traceback" not in err
    res = _stats(out)
    assert res["skipped_bytes"] >= 50 and res["complete"] is False
    starts = [o for o, _n in res["skipped_regions"]]
    for p in spots:  # each damaged stretch is reported where it is (from the record it broke)
        assert any(p - 300 <= o <= p + 50 for o in starts), (p, starts)
    log = read_log(out)
    assert {k: v for k, v in log.topics.items() if k.startswith("/ardupilot/")} == _counts(_df_reference(bad))


# ---------------------------------------------------------------- ULog vs pyulog


def test_ulog_every_value_equals_pyulog(imported):
    from pyulog import ULog

    res, log = _imp(imported, PX4_ULG)
    u = ULog(str(_log(PX4_ULG)))
    assert res["messages"] == sum(len(d.data["timestamp"]) for d in u.data_list) == 14604
    for d in u.data_list:
        tp = f"/px4/{d.name}/{d.multi_id}"
        a = log.arrays(tp)
        assert log.topics[tp] == len(d.data["timestamp"])
        order = np.argsort(d.data["timestamp"], kind="stable")  # arrays() sorts by log time
        np.testing.assert_array_equal(a["t"], d.data["timestamp"][order] / 1e6)
        for f in d.field_data:
            ref = d.data[f.field_name][order].astype(float)
            ref[np.isinf(ref)] = np.nan  # JSON has no infinity: null, like NaN (counted by the import)
            got = a["t_payload" if f.field_name == "t" else f.field_name]
            np.testing.assert_array_equal(got, ref, err_msg=f"{tp}.{f.field_name}")
    assert log.metadata["perchlink.parameters"]["SYS_AUTOSTART"] == "13014"
    assert {k: float(v) for k, v in log.metadata["perchlink.parameters"].items()} == \
        {k: float(v) for k, v in u.initial_parameters.items()}
    info = log.metadata["perchlink.ulog_info"]
    assert info["ver_hw"] == "CUBEPILOT_CUBEORANGE" and info["sys_name"] == "PX4"
    md = log.metadata["perchlink.import"]
    assert md["source_format"] == "ulog" and "CUBEORANGE" in md["vehicle"] and "v1.11.2" in md["firmware"]
    msgs = [e["text"] for e in log.events if e["kind"] == "message"]
    assert msgs == [m.message for m in u.logged_messages]
    assert [e["duration_ms"] for e in log.events if e["kind"] == "dropout"] == [x.duration for x in u.dropouts]
    assert [e["mode"] for e in log.events if e["kind"] == "mode"] == ["MANUAL"]
    assert "ulog/boot_console_output.txt" in log.attachments
    # the latched messages stamped long before / after the flight are kept and named
    assert "/px4/mission/0" in {tp for tp, _t in res["time_outliers"]}
    assert res["infinite_values"]["/px4/vehicle_land_detected/0.alt_max"] == 11


def test_truncated_and_corrupt_ulog(tmp_path, capsys):
    from pyulog import ULog

    data = bytearray(_log(PX4_ULG).read_bytes())
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "u.mcap"
    rc, text, err = _run(["log", "import", str(cut), "-o", str(out)], capsys)
    assert rc == 0 and "INCOMPLETE" in text and "Traceback" not in err
    res = _stats(out)
    assert res["stopped_at"]["offset"] <= len(data) // 2 and "file ends inside" in res["stopped_at"]["reason"]
    assert 20 < res["stopped_at"]["time"] < 30
    u = ULog(str(cut))
    got = read_log(out)
    fox = sum(n for k, n in got.topics.items() if k.startswith("/foxglove/"))  # tests/test_foxglove.py
    assert (got.message_count - got.topics.get(EVENT_TOPIC, 0) - fox
            == sum(len(d.data["timestamp"]) for d in u.data_list))
    # ULog has no checksums: damage is seen only where it breaks the framing, so hit a message header
    heads, p = [], 16
    while p + 3 <= len(data):
        heads.append(p)
        p += 3 + int.from_bytes(data[p:p + 2], "little")
    spot = next(h for h in heads if h > len(data) * 2 // 5)
    flipped = bytearray(data)
    for i in range(spot, spot + 40):
        flipped[i] ^= 0xFF
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(flipped)
    rc, text, err = _run(["log", "import", str(bad), "-o", str(out)], capsys)
    assert rc == 0 and "Traceback" not in err
    res = _stats(out)
    assert res["complete"] is False and res["file_corruption"] and res["skipped_regions"][0][0] == spot
    assert "DAMAGED" in text
    assert res["messages"] == sum(len(d.data["timestamp"]) for d in ULog(str(bad)).data_list)



def test_ulog_numpy_data_reader_equals_pyulog_whole_cut_and_damaged():
    """read_ulog (pyulog for the definitions, one numpy gather per subscription for the data) is
    pyulog's ULog(path) attribute for attribute (pyulog's own __eq__: every topic, field name, dtype and
    value, parameter changes and dropouts with their stamps, logged messages, info, corruption flag,
    last timestamp), on the whole log, cut anywhere, and with bytes flipped or overwritten at random
    places (headers, payloads, definitions); where the import takes the framing from it (an undamaged
    walk), that equals walk_framing's."""
    import contextlib
    import io

    from pyulog import ULog

    from perchlink.recording.ulog import _read, walk_framing

    data = _log(PX4_ULG).read_bytes()
    rng = np.random.default_rng(11)
    cases = {"whole": data, "half": data[: len(data) // 2], "cut+1": data[: len(data) // 2 + 1],
             "header only": data[:16]}
    for s in range(14):
        b = bytearray(data)
        at, ln = int(rng.integers(16, len(data) - 100)), int(rng.integers(1, 60))
        b[at:at + ln] = rng.integers(0, 256, ln, dtype=np.uint8).tobytes() if s % 2 else bytes(x ^ 0xFF for x in
                                                                                                b[at:at + ln])
        cases[f"damaged at {at} ({ln} bytes)"] = bytes(b)
    fast = 0
    for name, d in cases.items():
        with contextlib.redirect_stdout(io.StringIO()):  # pyulog prints its warnings
            ref = ULog(io.BytesIO(d))
        got, frame = _read(d)
        assert got == ref, name
        assert sum(len(x.data["timestamp"]) for x in got.data_list) == sum(len(x.data["timestamp"])
                                                                          for x in ref.data_list)
        if frame is not None:
            fast += 1
            wf = walk_framing(d)
            assert (frame["end"], frame["reason"], frame["damaged"]) == (wf["end"], wf["reason"], wf["damaged"]), name
    assert fast >= 3  # the undamaged ones at least
    whole = _read(data)[0]
    assert len(whole.data_list) == 70 and not whole.file_corruption
    a = {(x.name, x.multi_id): x for x in whole.data_list}[("vehicle_attitude", 0)]
    assert a.data["q[0]"].dtype == np.float32 and a.data["timestamp"].dtype == np.uint64


def test_ulog_import_in_memory_view_reads_like_the_written_file(tmp_path):
    """The Foxglove hook of a ULog import takes the import's in-memory view (sink.written) instead of
    reading the file back: for every topic it equals what the reader reads from the file (fields, dtypes,
    values with NaN for +-inf, log-time order), its events too, and the Foxglove messages derived from
    it are those derived from the file."""
    from perchlink.recording.foxglove import flight_messages, make_layer
    from perchlink.recording.ulog import import_ulog

    seen = {}
    out = tmp_path / "u.mcap"
    import_ulog(_log(PX4_ULG), out, on_close=[lambda sink: seen.update(w=sink.written)])
    w, log = seen["w"], read_log(out)
    assert w.topics == log.topics
    for tp in w.topics:
        if tp == EVENT_TOPIC:
            continue
        a, b = w.arrays(tp), log.arrays(tp)
        assert list(a) == list(b), tp
        for k in a:
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k], equal_nan=True), f"{tp}.{k}"
    assert w.events == log.events and len(w.events) > 3
    mine, info = flight_messages(w, make_layer(True))
    assert (mine, info) == flight_messages(log, make_layer(True)) and info["attitude"] == "logged"

# ---------------------------------------------------------------- export and info of imported logs


def test_export_of_imported_logs_equals_source_readers(imported, df_refs, tmp_path, capsys):
    pq = pytest.importorskip("pyarrow.parquet")
    from pyulog import ULog

    _res, log = _imp(imported, SITL_BIN)
    ref = _ref(df_refs, SITL_BIN)["topics"]
    for tp in ("/ardupilot/ATT", "/ardupilot/IMU/1", "/ardupilot/GPS/0", "/ardupilot/RCOU"):
        out = tmp_path / "x.csv"
        rc, _, _ = _run(["log", "export", str(log.path), "--topic", tp, "--csv", str(out)], capsys)
        assert rc == 0
        with open(out, newline="") as f:
            rows = list(csv.DictReader(f))
        d = ref[tp]
        assert len(rows) == len(d["rows"])
        for j, col in enumerate(d["cols"]):
            for row, r in zip(rows, d["rows"]):
                v = r[j]
                assert (float(row[col]) == v if isinstance(v, float) else int(row[col]) == v), (tp, col)
        pout = tmp_path / "x.parquet"
        rc, _, _ = _run(["log", "export", str(log.path), "--topic", tp, "--parquet", str(pout)], capsys)
        tab = pq.read_table(pout)
        for j, col in enumerate(d["cols"]):
            assert tab.column(col).to_pylist() == [r[j] for r in d["rows"]], (tp, col)
    _res, ulog = _imp(imported, PX4_ULG)
    u = ULog(str(_log(PX4_ULG)))
    sc = next(d for d in u.data_list if d.name == "sensor_combined")
    pout = tmp_path / "s.parquet"
    rc, _, _ = _run(["log", "export", str(ulog.path), "--topic", "/px4/sensor_combined/0", "--parquet",
                     str(pout)], capsys)
    assert rc == 0
    tab = pq.read_table(pout)
    for f in sc.field_data:
        np.testing.assert_array_equal(np.array(tab.column(f.field_name).to_pylist(), float),
                                      sc.data[f.field_name].astype(float), err_msg=f.field_name)


def test_info_of_imported_logs(imported, capsys):
    res, log = _imp(imported, SITL_BIN)
    rc, out, _ = _run(["log", "info", str(log.path)], capsys)
    assert rc == 0
    for s in ("DataFlash binary", "ArduPlane V4.7.0-dev", "flight modes:", "TAKEOFF", "GUIDED", "/ardupilot/IMU/1",
              "INCOMPLETE", "perchlink.parameters: 1434 entries"):
        assert s in out, s
    rc, out, _ = _run(["log", "info", str(log.path), "--json"], capsys)
    d = json.loads(out)
    assert d["source"]["source_format"] == "dataflash_bin" and d["source"]["firmware"].startswith("ArduPlane")
    assert [m["mode"] for m in d["modes"]] == ["MANUAL", "TAKEOFF", "GUIDED"]
    assert d["events_by_kind"]["mode"] == 3 and d["duration"] == pytest.approx(112.664916 - 68.246024)
    imu = next(t for t in d["topics"] if t["topic"] == "/ardupilot/IMU/0")
    assert imu["rate_hz"] == pytest.approx(50, rel=0.1)
    _res, ulog = _imp(imported, PX4_ULG)
    rc, out, _ = _run(["log", "info", str(ulog.path)], capsys)
    assert rc == 0 and "PX4 ULog" in out and "CUBEPILOT_CUBEORANGE" in out and "stamped far outside" in out
    _res, tl = _imp(imported, ALFA_TLOG)
    rc, out, _ = _run(["log", "info", str(tl.path), "--json"], capsys)
    assert json.loads(out)["source"]["source_format"] == "tlog"
    assert EVENT_TOPIC in log.topics


def test_cli_subprocess_exit_codes(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))

    def run(*args):
        return subprocess.run([sys.executable, "-m", "perchlink", "log", "import", *map(str, args)],
                              capture_output=True, text=True, env=env, timeout=120)

    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\xa3\x95\x80" + bytes(200))
    r = run(junk, "-o", tmp_path / "o.mcap")
    assert r.returncode == 2 and "junk.bin" in r.stderr and "Traceback" not in r.stderr
    r = run(tmp_path / "missing.ulg", "-o", tmp_path / "o.mcap")
    assert r.returncode == 2 and "missing.ulg" in r.stderr
    src = _log(ERLE_BIN)
    r = run(src, "-o", tmp_path / "o.mcap", "--format", "ulog")
    assert r.returncode == 2 and "not a PX4 ULog" in r.stderr and "DataFlash binary" in r.stderr
    r = run(src, "-o", tmp_path / "o.mcap", "--json")
    assert r.returncode == 0
    d = json.loads(r.stdout)
    assert d["source_format"] == "dataflash_bin" and d["message_types"]["ATT"] == 6145
    assert collections.Counter(d["message_types"])["IMU"] == 6144


# ---------------------------------------------------------------- view and replay of imported logs


def _rrd_entities(path) -> dict[str, list[float]]:
    """entity path -> scalar values in time order, from a saved rerun recording."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for ch in RrdReader(str(path)).stream():
        b = ch.to_record_batch()
        if "sim_time" not in b.schema.names:
            continue
        t = b.column("sim_time").cast(pa.int64()).to_pylist()
        for name in b.schema.names:
            if name == "Scalars:scalars":
                out.setdefault(ch.entity_path, []).extend(zip(t, (v[0] for v in b.column(name).to_pylist())))
            elif name == "TextLog:text":
                out.setdefault(ch.entity_path, []).extend(zip(t, (v[0] for v in b.column(name).to_pylist())))
    return {k: [v for _t, v in sorted(x, key=lambda p: p[0])] for k, x in out.items()}


def test_view_of_an_imported_flight_needs_no_aircraft(imported, tmp_path, capsys):
    pytest.importorskip("rerun")
    _res, log = _imp(imported, SITL_BIN)
    out = tmp_path / "flight.rrd"
    rc, text, _ = _run(["view", str(log.path), "--save", str(out)], capsys)
    assert rc == 0 and "without an aircraft" in text
    ents = _rrd_entities(out)
    run = "/" + log.path.stem.replace(".", ".")
    att = log.arrays("/ardupilot/ATT")
    np.testing.assert_allclose(ents[f"{run}/plot/attitude/pitch"], att["Pitch"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ents[f"{run}/plot/attitude/roll"], att["Roll"], rtol=1e-12, atol=1e-12)
    arsp = log.arrays("/ardupilot/ARSP/0")
    np.testing.assert_allclose(ents[f"{run}/plot/V/measured"], arsp["Airspeed"], rtol=1e-12)
    rcou = log.arrays("/ardupilot/RCOU")
    np.testing.assert_array_equal(ents[f"{run}/plot/servo/3"], rcou["C3"])
    assert len(ents[f"{run}/plot/altitude/measured"]) == log.topics["/ardupilot/BARO/0"]
    np.testing.assert_allclose(ents[f"{run}/plot/heading/yaw"], np.mod(att["Yaw"], 360.0), atol=1e-9)
    gps = log.arrays("/ardupilot/GPS/0")
    h_gps = np.asarray(ents[f"{run}/plot/altitude/gps"])  # on the baro's datum (above the first fix), not MSL
    assert abs(h_gps[0]) < 1e-9 and np.max(np.abs(h_gps)) < 100.0 < float(np.nanmax(gps["Alt"]))
    for m in ("MANUAL", "TAKEOFF", "GUIDED"):  # the mode timeline: one bar per mode
        assert f"{run}/plot/flight_mode/{m}" in ents
    assert any("[mode] mode GUIDED" in x for x in ents[f"{run}/events"])
    assert not any(k.startswith(f"{run}/world/pos/aircraft/geometry") for k in ents)  # no ARES-C meshes
    _res, ulog = _imp(imported, PX4_ULG)
    out2 = tmp_path / "px4.rrd"
    rc, _text, _ = _run(["view", str(ulog.path), "--save", str(out2)], capsys)
    assert rc == 0
    ents = _rrd_entities(out2)
    run = "/" + ulog.path.stem
    assert len(ents[f"{run}/plot/attitude/pitch"]) == ulog.topics["/px4/vehicle_attitude/0"]
    assert f"{run}/plot/servo/1" in ents and any(k.startswith(f"{run}/plot/flight_mode/MANUAL") for k in ents)


def test_replay_of_an_imported_flight(imported):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from perchlink.replay import TelemetryReplay

    _res, log = _imp(imported, SITL_BIN)
    frames = list(TelemetryReplay(log.path, out=None).frames())
    mav = mavlink.MAVLink(None)
    msgs = [(f.t, mav.decode(bytearray(f.data))) for f in frames]
    names = collections.Counter(m.get_type() for _t, m in msgs)
    for n in ("HEARTBEAT", "ATTITUDE", "VFR_HUD", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "SERVO_OUTPUT_RAW",
              "STATUSTEXT"):
        assert names[n] > 0, n
    hb = [m for _t, m in msgs if m.get_type() == "HEARTBEAT"]
    assert all(m.type == mavlink.MAV_TYPE_FIXED_WING and m.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
               for m in hb)
    seen = list(dict.fromkeys(m.custom_mode for m in hb))
    assert seen == [0, 13, 15]  # ArduPlane MANUAL, TAKEOFF, GUIDED
    att = log.arrays("/ardupilot/ATT")
    for t, m in msgs:
        if m.get_type() == "ATTITUDE":
            k = int(np.argmin(np.abs(att["t"] - t)))
            assert att["t"][k] == pytest.approx(t, abs=1e-9) and m.time_boot_ms == int(round(t * 1e3))
            assert m.pitch == pytest.approx(math.radians(att["Pitch"][k]), abs=1e-6)
            assert m.roll == pytest.approx(math.radians(att["Roll"][k]), abs=1e-6)
    gps = log.arrays("/ardupilot/GPS/0")
    gpi = [m for _t, m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    assert [m.lat for m in gpi] == [int(round(x * 1e7)) for x in gps["Lat"]]
    assert [m.alt for m in gpi] == [int(round(x * 1e3)) for x in gps["Alt"]]
    seqs = [f.data[4] for f in frames if not f.synthesized]  # packed in time order: no sequence gaps
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))


def test_mavproxy_watches_an_imported_dataflash_flight(imported, tmp_path):
    import threading

    from perchlink.replay import TelemetryReplay

    if MAVPROXY is None:
        pytest.skip("mavproxy.py is not installed")
    _res, log = _imp(imported, SITL_BIN)
    port = free_udp_port()
    mp = MavProxy(port, tmp_path)
    r = TelemetryReplay(log.path, out=f"udpout:127.0.0.1:{port}", speed=8.0, interactive=False, progress=False)
    player = threading.Thread(target=r.run, daemon=True)
    try:
        player.start()
        mp.expect("Mode GUIDED", timeout=40)
    finally:
        r.stop()
        player.join(5)
        mp.close()
    text = "\n".join(mp.all)
    assert "online system 1" in text and "Mode MANUAL" in text
    assert "AP: ArduPlane V4.7.0-dev (1a102416)" in text
    assert not player.is_alive()


def test_tlog_import_events_like_the_other_formats(imported):
    from pymavlink import mavutil

    res, log = _imp(imported, ALFA_TLOG)
    c = mavutil.mavlink_connection(str(_log(ALFA_TLOG)), dialect="ardupilotmega")
    modes, params, texts = [], {}, []
    while (m := c.recv_match(type=["HEARTBEAT", "PARAM_VALUE", "STATUSTEXT"])) is not None:
        if m.get_type() == "HEARTBEAT" and m.type != 6:
            name = mavutil.mode_string_v10(m)
            if not modes or modes[-1] != name:
                modes.append(name)
        elif m.get_type() == "PARAM_VALUE":
            params.setdefault(m.param_id, m.param_value)
        elif m.get_type() == "STATUSTEXT":
            texts.append(m.text)
    c.close()
    assert [e["mode"] for e in log.events if e["kind"] == "mode"] == modes == ["GUIDED"]
    assert {k: float(v) for k, v in log.metadata["perchlink.parameters"].items()} == params
    assert [e["text"] for e in log.events if e["kind"] == "message"] == texts
    changes = [e for e in log.events if e["kind"] == "parameter"]
    assert {e["name"] for e in changes} == {"STAT_FLTTIME", "STAT_RUNTIME"} and res["parameter_changes"] == 8
    assert log.metadata["perchlink.import"]["vehicle"] == "ARDUPILOTMEGA (FIXED_WING)"


# ---------------------------------------------------------------- the bulk MCAP path, read by the mcap library


def test_ulog_import_reads_the_same_in_the_official_mcap_reader(imported):
    """The bulk-written import is standard MCAP: the mcap library's reader (summary, statistics, chunk
    indexes, CRCs) sees per topic pyulog's message count, its timestamps as log times and its values."""
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from pyulog import ULog

    res, log = _imp(imported, PX4_ULG)
    u = ULog(str(_log(PX4_ULG)))
    ref = {f"/px4/{d.name}/{d.multi_id}": d for d in u.data_list}
    with open(log.path, "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        topic_of = {c.id: c.topic for c in summ.channels.values()}
        counts = {topic_of[c]: n for c, n in summ.statistics.channel_message_counts.items()}
        for tp, d in ref.items():
            assert counts[tp] == len(d.data["timestamp"]), tp
        fox = sum(n for k, n in counts.items() if k.startswith("/foxglove/"))  # tests/test_foxglove.py
        assert summ.statistics.message_count == sum(counts.values()) == res["messages"] + counts[EVENT_TOPIC] + fox
        assert summ.statistics.chunk_count == len(summ.chunk_indexes) >= 1
        got: dict = collections.defaultdict(lambda: {"t": [], "rows": []})
        for _schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.topic in ref:
                got[ch.topic]["t"].append(msg.log_time)
                got[ch.topic]["rows"].append(json.loads(msg.data))
        f.seek(0)
        # every chunk decompressed and its CRC checked
        n_msgs = sum(1 for rec in StreamReader(f, validate_crcs=True).records if type(rec).__name__ == "Message")
        assert n_msgs == summ.statistics.message_count
    for tp, d in ref.items():
        g = got[tp]
        np.testing.assert_array_equal(np.array(g["t"], dtype=np.uint64), d.data["timestamp"].astype(np.uint64) * 1000)
        assert [row["_seq"] for row in g["rows"]] == list(range(len(g["rows"])))
        for fd in d.field_data:
            col = d.data[fd.field_name].tolist()
            mine = [row[fd.field_name] for row in g["rows"]]
            want = [None if isinstance(v, float) and not math.isfinite(v) else v for v in col]
            assert mine == want, f"{tp}.{fd.field_name}"


def test_ulog_bulk_encoding_is_byte_for_byte_the_per_message_encoding():
    """encode_rows (one orjson pass per column) gives exactly the bytes of S.dumps of one dict per row,
    the per-message encoding every other recording uses; NaN, infinities, big uint64, '%' in a name."""
    from perchlink.recording import schemas as S
    from perchlink.recording.ulog import _encode, _seq_ends, encode_rows

    n = 257
    rng = np.random.default_rng(3)
    cols = [np.arange(n, dtype=np.uint64) * 123456789 + 2**63, rng.normal(size=n).astype(np.float32),
            rng.normal(size=n) * 1e-7, rng.integers(-128, 127, n).astype(np.int8), np.zeros(n, np.uint8)]
    cols[1][[3, 9]] = [np.inf, np.nan]
    cols[2][5] = -np.inf
    names = ["timestamp", "x[0]", "odd %s name", "c", "flag"]
    want = [S.dumps({**dict(zip(names, row)), "_seq": i}) for i, row in enumerate(zip(*[c.tolist() for c in cols]))]
    assert encode_rows(names, cols) == want
    assert _encode(names, cols, _seq_ends(n + 40))[0] == want  # the row ends the import shares
    assert _encode(names[:1], [c[:1] for c in cols[:1]], _seq_ends(n))[0] == [want[0][:want[0].index(b",")]
                                                                              + b',"_seq":0}']
    assert json.loads(want[3])["x[0]"] is None and json.loads(want[0])["timestamp"] == 2**63


@pytest.mark.parametrize("n", [1, 2, 5, 300])
def test_ulog_encoding_of_constant_columns_is_the_per_message_encoding(n):
    """Columns with one value in every row are folded into the text between the others (found from
    pyulog's structured array: one byte comparison per topic): still the bytes of S.dumps of one dict
    per row, for field views of a structured array (the import's case) and for separate arrays;
    -0.0 next to 0.0, NaN and infinities (null) and big uint64 kept apart; the null columns reported."""
    from perchlink.recording import schemas as S
    from perchlink.recording.ulog import _encode, encode_rows

    dt = np.dtype([("timestamp", "<u8"), ("flag", "i1"), ("x", "<f4"), ("zero", "<f4"), ("nan", "<f4"),
                   ("inf", "<f8"), ("big", "<u8"), ("id", "<u4"), ("y", "<f8")])
    a = np.zeros(n, dt)
    a["timestamp"] = 1000 + np.arange(n) * 5000
    a["flag"] = 1
    a["x"] = np.linspace(-1, 1, n, dtype=np.float32)
    a["zero"][1::2] = -0.0  # 0.0 and -0.0: equal numbers, different JSON tokens
    a["nan"] = np.nan
    a["inf"] = -np.inf
    a["big"] = 2**64 - 1
    a["id"] = 7
    a["y"] = 1e-7 * np.arange(n)
    names = list(dt.names)
    want = [S.dumps({**dict(zip(names, row)), "_seq": i}) for i, row in enumerate(a.tolist())]
    views = [a[k] for k in names]
    assert all(v.base is a for v in views)  # the structured path
    assert encode_rows(names, views) == want
    assert encode_rows(names, [np.array(v) for v in views]) == want  # separate arrays
    assert sorted(_encode(names, views)[1]) == [names.index("nan"), names.index("inf")]
    row = json.loads(want[-1])
    assert row["nan"] is None and row["inf"] is None and row["big"] == 2**64 - 1 and row["_seq"] == n - 1
    if n > 1:
        assert math.copysign(1.0, json.loads(want[1])["zero"]) == -1.0


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunk_writer_is_standard_mcap(tmp_path, compression):
    """ChunkWriter: messages one by one and in bulk, metadata and attachments, read back by the mcap
    library (summary, log-time order, CRCs validated) and by perchlink's reader, whole and cut short."""
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    from perchlink.recording.mcap_bulk import ChunkWriter

    path = tmp_path / "w.mcap"
    with open(path, "wb") as f:
        w = ChunkWriter(f, chunk_size=4000, compression=compression, level=1)
        w.start("", "test")
        sid = w.register_schema("s", "jsonschema", b'{"type":"object"}')
        a = w.register_channel("/a", "json", sid)
        b = w.register_channel("/b", "json", sid, {"k": "v"})
        w.add_metadata("m", {"x": "1"})
        w.add_attachment(7, 8, "f.txt", "text/plain", b"hello")
        for i in range(100):
            w.add_message(a, log_time=1000 * i, data=json.dumps({"i": i}).encode(), publish_time=5, sequence=i)
        w.flush()
        cut = f.tell()
        n = 500
        which = np.where(np.arange(n) % 5 == 0, a, b)
        t = 100_000 + 10 * np.arange(n, dtype=np.uint64)
        w.add_messages(which, np.arange(n), t, t, [json.dumps({"j": j}).encode() for j in range(n)])
        w.finish()
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s.statistics.message_count == 600 and s.statistics.channel_message_counts == {a: 200, b: 400}
        assert s.statistics.chunk_count == len(s.chunk_indexes) > 3
        assert s.statistics.message_start_time == 0 and s.statistics.message_end_time == 100_000 + 10 * (n - 1)
        msgs = [(ch.topic, m.log_time, json.loads(m.data)) for _s, ch, m in r.iter_messages()]
        assert [m[1] for m in msgs] == sorted(m[1] for m in msgs) and len(msgs) == 600
        assert [m[2]["j"] for m in msgs if "j" in m[2]] == list(range(n))
        assert [(x.name, x.metadata) for x in r.iter_metadata()] == [("m", {"x": "1"})]
        assert [(x.name, x.data) for x in r.iter_attachments()] == [("f.txt", b"hello")]
        f.seek(0)
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 10
    log = read_log(path)
    assert log.topics == {"/a": 200, "/b": 400} and not log.truncated and not log.warnings
    assert log.channels[b].metadata == {"k": "v"}
    short = tmp_path / "cut.mcap"
    short.write_bytes(path.read_bytes()[:cut + 50])  # killed after the flush, inside the next chunk
    log = read_log(short)
    assert log.truncated and log.topics == {"/a": 100}

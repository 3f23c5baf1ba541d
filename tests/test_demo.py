"""perchlink demo: every file it announces exists and reads back; the doublet is consistent with the model."""

from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("rerun")


def rrd_entities(path) -> dict[str, int]:
    """Entity path -> rows in the first recording store of a .rrd file."""
    from rerun.chunk import RrdReader

    out: dict[str, int] = {}
    for ch in RrdReader(str(path)).stream():
        out[ch.entity_path] = out.get(ch.entity_path, 0) + ch.num_rows
    return out


def test_demo_cli(model, tmp_path, capsys, monkeypatch):
    from perchlink.cli import main
    from perchlink.recording.reader import read_log

    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--out", "out", "--no-viewer", "--json"]) == 0
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    assert s["verdict"] == "consistent", s["disagreements"]
    assert "[1/5] aero database" in cap.err and "done in" in cap.err  # progress lines on stderr with --json
    files = s["files"]
    for k in ("perch.mcap", "pitch_up.mcap", "doublet.mcap", "perch+pitch_up.rrd", "doublet.rrd",
              "compare/states.png", "compare/modes.png", "compare/poles.png", "compare/report.md"):
        assert k in files, k
        assert (tmp_path / files[k]).is_file(), files[k]
        assert files[k] in cap.err  # printed where it went
    for name, dur in (("perch", 60.0), ("pitch_up", 60.0), ("doublet", 60.0)):
        log = read_log(tmp_path / files[f"{name}.mcap"])
        assert not log.truncated and log.duration == pytest.approx(dur, abs=0.5)
        assert "/sim/state" in log.topics
    assert any("HIGHRES_IMU" in t for t in read_log(tmp_path / files["doublet.mcap"]).topics)
    both = rrd_entities(tmp_path / files["perch+pitch_up.rrd"])
    assert any(e.startswith("/perch/") for e in both) and any(e.startswith("/pitch_up/") for e in both)
    d = rrd_entities(tmp_path / files["doublet.rrd"])
    for mode in ("short_period", "phugoid"):  # one entity per identified mode, so both are shown together
        assert d.get(f"/doublet/poles/identified/{mode}", 0) >= 1, mode
    assert d.get("/doublet/plot/alpha/estimated", 0) > 1000
    for k in ("states", "modes", "poles"):
        png = (tmp_path / files[f"compare/{k}.png"]).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    md = (tmp_path / files["compare/report.md"]).read_text()
    assert "verdict: consistent" in md and "states.png" in md
    names = {m["name"] for m in s["modes"] if m["verdict"] == "consistent"}
    assert names == {"short_period", "phugoid"}
    assert "doublet vs model: consistent" in cap.err
    assert math.isfinite(s["timings_s"]["compare_s"]) and s["timings_s"]["total_s"] < 60


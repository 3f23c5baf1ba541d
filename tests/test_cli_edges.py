"""CLI rough edges: negative ranges as typed, unwritable outputs as clear errors, typed values echoed as typed."""

from __future__ import annotations

import json

import pytest

from perchlink.cli import main


def _json(capsys, argv: list[str]):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_trim_negative_range_as_written(model, capsys):
    rows = _json(capsys, ["trim", "--alpha", "-3:10:1", "--json"])
    assert [r["alpha_deg"] for r in rows] == list(range(-3, 11))  # exactly the integers typed, -3 included


def test_negative_list_and_fraction_steps(model, capsys):
    rows = _json(capsys, ["trim", "--alpha", "-2.5,0:0.3:0.1", "--json"])
    assert [r["alpha_deg"] for r in rows] == [-2.5, 0.0, 0.1, 0.2, 0.3]  # not 0.30000000000000004


def test_json_echoes_typed_values(model, capsys):
    rows = _json(capsys, ["trim", "--alpha=-3", "--set", "theta_b=-60", "--set", "iota=-5", "--json"])
    assert rows[0]["alpha_deg"] == -3.0 and repr(rows[0]["alpha_deg"]) == "-3.0"
    assert rows[0]["config_deg"]["theta_b"] == -60.0 and rows[0]["config_deg"]["iota"] == -5.0
    recs = _json(capsys, ["modes", "--alpha", "-1,3", "--json"])
    assert [r["alpha_deg"] for r in recs] == [-1.0, 3.0]


@pytest.mark.parametrize("argv", [
    ["simulate", "cruise", "--duration", "0.5", "--out", "{bad}/x.mcap"],
    ["view", "{log}", "--no-predict", "--save", "{bad}/x.rrd"],
    ["demo", "--no-viewer", "--out", "{bad}/demo"],
    ["modes", "--alpha", "2", "--plot", "{bad}/x.png"],  # caught at the top: an OSError with its path
])
def test_unwritable_output_is_a_clear_error(model, tmp_path, capsys, argv):
    """An output under a plain file (not a folder) cannot be written on any OS: a one-line error naming
    the path, exit code 2, no traceback."""
    import perchlink

    bad = tmp_path / "a_file"
    bad.write_text("not a folder")
    log = perchlink.SIM_DIR.parent / "recordings" / "cruise.mcap"
    argv = [a.format(bad=bad, log=log) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"perchlink {argv[0]}: error:" in err and str(bad) in err, err
    assert len(err.strip().splitlines()) == 1, err

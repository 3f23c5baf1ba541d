"""Rerun visualization: logs converted to .rrd and read back without a viewer (RrdReader)."""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from perchlink.recording.reader import read_log  # noqa: E402

DURATION = 5.0


def verify(path) -> None:
    """``rerun rrd verify`` must accept every recording the tests write."""
    exe = shutil.which("rerun")
    cmd = [exe, "rrd", "verify", str(path)] if exe else [sys.executable, "-m", "rerun", "rrd", "verify", str(path)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def read_rrd(path):
    """entity path -> {"rows": temporal rows, "t": sim_time ns, "cols": {column: [row values]}} and
    the blueprint's entity paths -> column names (with their values)."""
    import pyarrow as pa

    rd = RrdReader(str(path))
    out: dict[str, dict] = {}
    for ch in rd.stream():
        b = ch.to_record_batch()
        e = out.setdefault(ch.entity_path, {"rows": 0, "t": [], "cols": {}, "static": {}})
        temporal = "sim_time" in b.schema.names
        if temporal:
            e["rows"] += ch.num_rows
            e["t"] += b.column("sim_time").cast(pa.int64()).to_pylist()
        for name in b.schema.names:
            if ":" not in name:
                continue
            vals = b.column(name).to_pylist()
            (e["cols"] if temporal else e["static"]).setdefault(name, []).extend(vals)
    for e in out.values():  # rows in time order
        if e["t"]:
            order = np.argsort(e["t"], kind="stable")
            e["t"] = [e["t"][i] for i in order]
            e["cols"] = {k: [v[i] for i in order] if len(v) == len(order) else v for k, v in e["cols"].items()}
    bps = rd.blueprints()
    blueprint: dict[str, dict] = {}
    if bps:
        for ch in rd.stream(store=bps[0]):
            b = ch.to_record_batch()
            blueprint[ch.entity_path] = {n: b.column(n).to_pylist() for n in b.schema.names if ":" in n}
    return out, blueprint


def bp_strings(bp: dict, column: str) -> list[str]:
    """Every string in one column of the blueprint store (rows of lists of strings)."""
    out = []
    for v in bp.values():
        for row in v.get(column, []):
            out += row if isinstance(row, list) else [row]
    return out


def _short(model, name: str, out, *, morph_in_window: bool = False, **kw):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario(name))
    sc.duration = DURATION
    if morph_in_window and sc.maneuver is not None:  # squeeze the perch into the short window
        sc.maneuver = dataclasses.replace(sc.maneuver, t_start=0.5, t_end=4.5)
    simulate_to_log(model, sc, out, **kw)
    return out


@pytest.fixture(scope="module")
def logs(model, tmp_path_factory):
    d = tmp_path_factory.mktemp("viz")
    return {"perch": _short(model, "perch", d / "perch.mcap", morph_in_window=True),
            "pitch_up": _short(model, "pitch_up", d / "pitch_up.mcap"), "dir": d}


@pytest.fixture(scope="module")
def perch_rrd(logs):
    from perchlink.cli import main

    out = logs["dir"] / "perch.rrd"
    assert main(["view", str(logs["perch"]), "--save", str(out), "--json"]) == 0
    return out


STATE_ENTITIES = ["world/pos", "world/pos/aircraft", "world/pos/aircraft/velocity", "world/pos/aircraft/lift",
                  "plot/alpha/measured", "plot/V/measured", "plot/q/measured", "plot/theta/measured",
                  "plot/altitude/measured", "plot/thrust/measured"] + \
                 [f"plot/actuators/{a}/{k}" for a in ("iota", "theta_b", "theta_t", "delta_e", "delta_a", "throttle")
                  for k in ("cmd", "actual")]


def test_view_save_rows_and_values_match_the_log(logs, perch_rrd):
    verify(perch_rrd)
    ents, _ = read_rrd(perch_rrd)
    log = read_log(logs["perch"])
    st = log.arrays("/sim/state")
    n = log.topics["/sim/state"]
    assert n == int(round(DURATION * 250)) + 1
    for sub in STATE_ENTITIES:
        e = ents[f"/perch/{sub}"]
        assert e["rows"] == n, sub
    t_ns = np.round(st["t"] * 1e9).astype(np.int64)
    a = ents["/perch/plot/alpha/measured"]
    assert a["t"] == t_ns.tolist()
    np.testing.assert_allclose([v[0] for v in a["cols"]["Scalars:scalars"]], np.degrees(st["alpha"]), rtol=1e-13)
    V = [v[0] for v in ents["/perch/plot/V/measured"]["cols"]["Scalars:scalars"]]
    np.testing.assert_array_equal(V, st["V"])
    tb = [v[0] for v in ents["/perch/plot/actuators/theta_b/actual"]["cols"]["Scalars:scalars"]]
    np.testing.assert_allclose(tb, np.degrees(st["theta_b"]), rtol=1e-13, atol=1e-12)
    assert min(tb) < -59.0  # the squeezed perch does swing the boom down
    tr = np.array(ents["/perch/world/pos"]["cols"]["Transform3D:translation"]).reshape(-1, 3)
    np.testing.assert_allclose(tr[:, 0], st["x"], rtol=0, atol=1e-4)  # stored as float32
    np.testing.assert_allclose(tr[:, 2], st["z"], rtol=1e-6)
    q = np.array(ents["/perch/world/pos/aircraft"]["cols"]["Transform3D:quaternion"]).reshape(-1, 4)
    np.testing.assert_allclose(2 * np.arctan2(q[:, 1], q[:, 3]), st["theta"], atol=1e-6)
    # the flight path: one strip per second of flight, logged at its end, together covering the flight
    segs = sorted(k for k in ents if k.startswith("/perch/world/path/"))
    assert len(segs) == math.ceil(DURATION)
    first = np.array(ents[segs[0]]["cols"]["LineStrips3D:strips"][0][0])
    last = np.array(ents[segs[-1]]["cols"]["LineStrips3D:strips"][0][0])
    np.testing.assert_allclose(first[0], [st["x"][0], 0, st["z"][0]], atol=1e-4)
    np.testing.assert_allclose(last[-1], [st["x"][-1], 0, st["z"][-1]], atol=1e-4)
    assert ents[segs[-1]]["t"] == [t_ns[-1]]
    # events and commands: one row per message, same text
    assert ents["/perch/events"]["rows"] == log.topics["/sim/event"]
    texts = [v[0] for v in ents["/perch/events"]["cols"]["TextLog:text"]]
    ev = log.arrays("/sim/event")
    assert texts == [f"perch [{k}] {x}" for k, x in zip(ev["kind"], ev["text"])]  # the run: the view hides the path
    assert ents["/perch/command/theta_b"]["rows"] == log.topics["/sim/command"]


def test_view_predicted_trim_and_poles(logs, perch_rrd, model):
    from perchlink.dynamics.modes import linear_modes
    from perchlink.dynamics.trim import trim
    from perchlink.simulation.scenario import load_scenario, resolve_scenario

    ents, _ = read_rrd(perch_rrd)
    poles = ents["/perch/poles/predicted"]
    assert 2 * DURATION <= poles["rows"] <= 2 * DURATION + 2  # ~2 Hz of log time, not every sample
    labels = poles["cols"]["Points2D:labels"][0]  # one label per conjugate pair, with the run's name
    assert sorted(labels) == ["", "", "perch phugoid", "perch short period"]
    pos = poles["cols"]["Points2D:positions"][0]
    assert [p[1] < 0 for p, lab in zip(pos, labels) if lab] == [True, True]  # on the upper pole (drawn at -imag)
    # At t = 0 the configuration is the scenario's initial trim: the predicted trim is that point.
    sc = load_scenario(resolve_scenario("perch"))
    tp = trim(model, sc.alpha0, sc.config0, sc.gamma0)
    alpha_trim = ents["/perch/plot/alpha/trim"]["cols"]["Scalars:scalars"][0][0]
    assert alpha_trim == pytest.approx(math.degrees(tp.alpha), abs=1e-4)
    V_trim = ents["/perch/plot/V/trim"]["cols"]["Scalars:scalars"][0][0]
    assert V_trim == pytest.approx(tp.V, rel=1e-5)
    modes, _ = linear_modes(model, tp)
    want = sorted((round(e.real, 3), round(abs(e.imag), 3)) for m in modes for e in m.eigenvalues)
    got = sorted((round(p[0], 3), round(abs(p[1]), 3)) for p in poles["cols"]["Points2D:positions"][0])
    assert got == want
    # the poles move as the configuration morphs (boom down 60 deg by the end)
    last = poles["cols"]["Points2D:positions"][-1]
    assert not np.allclose(np.array(last), np.array(poles["cols"]["Points2D:positions"][0]), atol=1e-3)


def test_view_mesh_follows_the_morph(logs, perch_rrd, model):
    from perchlink.geometry.aircraft import tail_pivot

    ents, _ = read_rrd(perch_rrd)
    tail = ents["/perch/world/pos/aircraft/geometry/tail"]
    assert tail["static"]["Mesh3D:triangle_indices"]  # triangles once, vertices as the boom moves
    assert 2 <= tail["rows"] <= DURATION * 25 + 2  # decimated: only when the configuration moves
    v0 = np.array(tail["cols"]["Mesh3D:vertex_positions"][0]).reshape(-1, 3)
    v1 = np.array(tail["cols"]["Mesh3D:vertex_positions"][-1]).reshape(-1, 3)
    st = read_log(logs["perch"]).arrays("/sim/state")
    px, pz = tail_pivot(model.aircraft, {"theta_b": float(st["theta_b"][-1])})
    drop = tail_pivot(model.aircraft, {"theta_b": 0.0})[1] - pz  # the pivot's drop, geometry frame z up
    assert drop > 0.2
    assert v1[:, 2].mean() < v0[:, 2].mean() - 0.7 * drop  # the tail went down with the boom
    boom = ents["/perch/world/pos/aircraft/geometry/boom"]
    tip = np.array(boom["cols"]["LineStrips3D:strips"][-1]).reshape(-1, 3)[1]
    np.testing.assert_allclose(tip, [px, 0.0, pz], atol=1e-6)  # float32 in the recording
    assert st["theta_b"][-1] == pytest.approx(math.radians(-60), abs=1e-6)
    assert "Mesh3D:vertex_positions" in ents["/perch/world/pos/aircraft/geometry/center_body"]["static"]


def test_geometry_mesh_moves_with_theta_b_and_iota():
    from perchlink.geometry.aircraft import default_aircraft_path, load_aircraft, tail_pivot
    from perchlink.viz.geometry3d import aircraft_parts, boom_points, to_body

    ac = load_aircraft(default_aircraft_path())
    up = aircraft_parts(ac, {"theta_b": 0.0})
    down = aircraft_parts(ac, {"theta_b": math.radians(-60)})
    assert down["tail"].vertices[:, 2].max() < up["tail"].vertices[:, 2].min()
    assert down["tail_delta_e"].vertices[:, 2].max() < up["tail_delta_e"].vertices[:, 2].max()
    np.testing.assert_array_equal(down["center_body"].vertices, up["center_body"].vertices)
    px, pz = tail_pivot(ac, {"theta_b": math.radians(-60)})
    np.testing.assert_allclose(boom_points(ac, {"theta_b": math.radians(-60)})[1], [px, 0, pz])
    # wing incidence: leading edge down for iota < 0 (rotation about the quarter chord)
    w0 = aircraft_parts(ac, {"iota": 0.0})["outer_wing"].vertices
    w1 = aircraft_parts(ac, {"iota": math.radians(-15)})["outer_wing"].vertices
    assert w1[0, 2] < w0[0, 2] - 0.02 and w1[3, 2] > w0[3, 2] + 0.05
    # ruddervator deflection moves its trailing edge down, the tail itself stays
    d = aircraft_parts(ac, {"delta_e": math.radians(20)})
    assert d["tail_delta_e"].vertices[:, 2].min() < up["tail_delta_e"].vertices[:, 2].min()
    np.testing.assert_array_equal(d["tail"].vertices, up["tail"].vertices)
    # body axes: x forward, z down
    b = to_body(np.array([[1.0, 0.2, 0.1]]), 0.2, 0.0)
    np.testing.assert_allclose(b, [[-0.8, 0.2, -0.1]])


def test_view_blueprint_sent_with_the_recording(perch_rrd):
    _, bp = read_rrd(perch_rrd)
    classes = set(bp_strings(bp, "ViewBlueprint:class_identifier"))
    assert {"3D", "TimeSeries", "2D", "TextLog"} <= classes
    assert "/perch/world/pos" in bp_strings(bp, "ViewBlueprint:space_origin")
    assert "alpha [deg]" in bp_strings(bp, "ViewBlueprint:display_name")
    queries = bp_strings(bp, "ViewContents:query")
    assert any("/perch/plot/alpha" in q for q in queries)


def test_view_several_runs_in_one_recording(logs):
    from perchlink.viz.view import log_to_rerun

    out = logs["dir"] / "both.rrd"
    s = log_to_rerun([logs["perch"], logs["pitch_up"]], save=out, predict=False)
    verify(out)
    assert [r["run"] for r in s["runs"]] == ["perch", "pitch_up"]
    ents, bp = read_rrd(out)
    for run, f in (("perch", logs["perch"]), ("pitch_up", logs["pitch_up"])):
        n = read_log(f).topics["/sim/state"]
        assert ents[f"/{run}/plot/alpha/measured"]["rows"] == n
        assert ents[f"/{run}/world/pos"]["rows"] == n
    assert "/perch/poles/predicted" not in ents  # predict=False
    # one grid in the altitude-vs-distance view they share: each run's covers both flights (the same lines and
    # labels), not two grids whose labels print over each other
    grids = {r: ents[f"/{r}/side/{k}"]["static"] for r in ("perch", "pitch_up") for k in ("grid",)}
    ticks = {r: ents[f"/{r}/side/ticks"]["static"] for r in ("perch", "pitch_up")}
    assert grids["perch"]["LineStrips2D:strips"][-1] == grids["pitch_up"]["LineStrips2D:strips"][-1]
    assert ticks["perch"]["Points2D:labels"][-1] == ticks["pitch_up"]["Points2D:labels"][-1]
    assert ticks["perch"]["Points2D:positions"][-1] == ticks["pitch_up"]["Points2D:positions"][-1]
    xs = [read_log(f).arrays("/sim/state")["x"] for f in (logs["perch"], logs["pitch_up"])]
    xg = [pt[0] for strip in grids["perch"]["LineStrips2D:strips"][-1] for pt in strip]
    assert min(xg) <= min(x.min() for x in xs) and max(xg) >= max(x.max() for x in xs)
    queries = bp_strings(bp, "ViewContents:query")
    assert any(q.startswith("/pitch_up/plot/alpha") for q in queries)
    assert any(q.startswith("/perch/plot/alpha") for q in queries)


def test_live_sink_matches_the_log(model, logs, tmp_path):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.viz.entities import log_identified_poles
    from perchlink.viz.rerun_sink import RerunSink
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario("doublet"))
    sc.duration = DURATION
    sink = RerunSink.save(tmp_path / "live.rrd", model.aircraft, name="doublet", model=model, batch_rows=100)
    simulate_to_log(model, sc, tmp_path / "doublet.mcap", extra_sinks=[sink])
    assert sink.flushes >= 10  # sent in batches, not per message and not all at the end
    verify(tmp_path / "live.rrd")
    log = read_log(tmp_path / "doublet.mcap")
    ents, bp = read_rrd(tmp_path / "live.rrd")
    st = log.arrays("/sim/state")
    for sub in STATE_ENTITIES:
        assert ents[f"/doublet/{sub}"]["rows"] == log.topics["/sim/state"], sub
    de = [v[0] for v in ents["/doublet/plot/actuators/delta_e/cmd"]["cols"]["Scalars:scalars"]]
    np.testing.assert_allclose(de, np.degrees(st["delta_e_cmd"]), rtol=1e-13, atol=1e-12)
    assert ents["/doublet/events"]["rows"] == log.topics["/sim/event"]
    assert ents["/doublet/poles/predicted"]["rows"] >= 2 * DURATION
    assert bp  # the blueprint goes with a live recording too
    # the identified-poles hook, as the compare tool would call it
    rec2 = RerunSink.save(tmp_path / "ident.rrd", model.aircraft, name="doublet")
    log_identified_poles(rec2, 2.5, {"short_period": [complex(-8, 6), complex(-8, -6)],
                                     "phugoid": [complex(-0.03, 0.75), complex(-0.03, -0.75)]})
    rec2.close()
    verify(tmp_path / "ident.rrd")
    e2, _ = read_rrd(tmp_path / "ident.rrd")
    for mode, lab, re in (("short_period", "short period", -8), ("phugoid", "phugoid", -0.03)):
        idp = e2[f"/doublet/poles/identified/{mode}"]
        assert idp["rows"] == 1
        assert sorted(idp["cols"]["Points2D:labels"][0]) == ["", f"doublet {lab} (identified)"]
        np.testing.assert_allclose([p[0] for p in idp["cols"]["Points2D:positions"][0]], [re, re])
    # converted (not live), the predicted trim holds across the doublet: no spike while the ruddervator moves
    from perchlink.viz.view import log_to_rerun

    log_to_rerun(tmp_path / "doublet.mcap", save=tmp_path / "conv.rrd", model=model)
    e3, _ = read_rrd(tmp_path / "conv.rrd")
    moved = np.ptp(np.degrees(st["delta_e"]))
    assert moved > 0.5  # the doublet is in the window
    trim_alpha = [v[0] for v in e3["/doublet/plot/alpha/trim"]["cols"]["Scalars:scalars"]]
    assert len(trim_alpha) >= 2 * DURATION and np.ptp(trim_alpha) < 1e-6, trim_alpha


def _run_hue(rgb) -> float:
    import colorsys

    return colorsys.rgb_to_hsv(*(c / 255 for c in rgb[:3]))[0]


def _hue_distance(a: float, b: float) -> float:
    d = abs(a - b) % 1.0
    return min(d, 1.0 - d)


def test_view_one_hue_per_run_and_fixed_pole_bounds(logs):
    """Every series, mesh and pole of a run carries its run's hue (shades of it), the two runs differ;
    the pole views have the fixed bounds of the entities module; side panels start collapsed, paused."""
    from perchlink.viz.entities import PHUGOID_BOUNDS, POLES_BOUNDS, RUN_COLORS
    from perchlink.viz.view import log_to_rerun

    out = logs["dir"] / "hues.rrd"
    log_to_rerun([logs["perch"], logs["pitch_up"]], save=out, predict=False)
    ents, bp = read_rrd(out)

    def colours(run: str) -> list:
        got = []
        for path, e in ents.items():
            if path.startswith(f"/{run}/plot/") or path.startswith(f"/{run}/world/pos/aircraft/geometry/"):
                for k in ("SeriesLines:colors", "Mesh3D:albedo_factor"):
                    for row in e["static"].get(k, []):
                        got += [row] if isinstance(row, int) else list(row)
        return [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in got]

    control = (240, 200, 40)  # the control surfaces: one colour in every run
    for i, run in enumerate(("perch", "pitch_up")):
        cs = [c for c in colours(run) if c != control]
        assert len(cs) > 20, run
        h0 = _run_hue(RUN_COLORS[i])
        assert max(_hue_distance(_run_hue(c), h0) for c in cs) < 0.02, (run, sorted(set(cs)))
    assert _hue_distance(_run_hue(RUN_COLORS[0]), _run_hue(RUN_COLORS[1])) > 0.3
    ranges = [(r["x_range"], r["y_range"]) for r in bp_strings(bp, "VisualBounds2D:range")]
    for (x0, x1), (y0, y1) in (POLES_BOUNDS, PHUGOID_BOUNDS):  # imaginary up: the view holds (re, -im)
        assert (pytest.approx([x0, x1]), pytest.approx([-y1, -y0])) in ranges, ranges
    # the grid's tick labels carry the units
    ticks = ents["/poles/wide/ticks"]["static"]["Points2D:labels"]
    flat_ticks = [x for row in ticks for x in (row if isinstance(row, list) else [row])]
    assert "Re [1/s]" in flat_ticks and "Im [rad/s]" in flat_ticks and "-8" in flat_ticks and "8j" in flat_ticks
    from rerun.blueprint.components import PanelState

    rd = RrdReader(str(out))
    states = {}
    for ch in rd.stream(store=rd.blueprints()[0]):
        b = ch.to_record_batch()
        for name in ("PanelBlueprint:state", "TimePanelBlueprint:state"):
            if name in b.schema.names:
                states[ch.entity_path] = b.column(name).to_pylist()[-1][0]
    assert states == dict.fromkeys(("/time_panel", "/blueprint_panel", "/selection_panel"),
                                   PanelState.Collapsed.value), states
    names = bp_strings(bp, "ViewBlueprint:display_name")
    assert any(n.startswith("wn [rad/s]") for n in names) and any(n.startswith("zeta [-]") for n in names)


def test_view_readout_and_side_view(logs, perch_rrd):
    """Beside the 3-D view: the morph angles, alpha and V as numbers at READOUT_HZ, equal to the log's;
    the altitude-vs-distance marker at the aircraft's place."""
    from perchlink.viz.entities import READOUT_HZ, SIDE_EXAGGERATION

    ents, bp = read_rrd(perch_rrd)
    st = read_log(logs["perch"]).arrays("/sim/state")
    ro = ents["/perch/readout"]
    assert READOUT_HZ * DURATION <= ro["rows"] <= READOUT_HZ * DURATION + 2
    last = ro["cols"]["TextDocument:text"][-1]
    last = last[0] if isinstance(last, list) else last
    for key, v in (("theta_b", math.degrees(st["theta_b"][-1])), ("iota", math.degrees(st["iota"][-1])),
                   ("alpha", math.degrees(st["alpha"][-1])), ("V m/s", st["V"][-1])):
        assert f"{key:<7}{round(v, 1) + 0.0:6.1f}" in last, (key, last)  # no "-0.0"
    assert min(math.degrees(v) for v in st["theta_b"]) < -59  # the morph is in the window
    side = ents["/perch/side/aircraft"]
    p = side["cols"]["Points2D:positions"][-1][0]
    # drawn with the exaggeration the view's title names
    title = next(n for n in bp_strings(bp, "ViewBlueprint:display_name") if n.startswith("altitude vs distance"))
    e = float(title.split("(altitude x")[1].rstrip(")"))
    assert 1 < e <= SIDE_EXAGGERATION
    np.testing.assert_allclose(p, [st["x"][-1], st["z"][-1] * e], rtol=1e-5)


def test_hold_short_inputs():
    from perchlink.viz.predict import hold_short_inputs

    t = np.arange(0, 30, 0.02)
    x = np.full(len(t), -0.05)
    x[(t >= 2) & (t < 2.5)] += 0.02  # doublet
    x[(t >= 2.5) & (t < 3)] -= 0.02
    x[(t >= 8) & (t < 11)] += 0.03  # 3 s pulse
    x[t >= 20] = -0.08  # a new trim: followed
    y = hold_short_inputs(t, x)
    np.testing.assert_array_equal(y[t < 20], -0.05)
    np.testing.assert_array_equal(y[t >= 20], -0.08)
    ramp = np.linspace(-0.05, -0.1, len(t))  # a slow change (a perch): followed exactly
    np.testing.assert_array_equal(hold_short_inputs(t, ramp), ramp)


def test_identified_modes_shown_together(tmp_path):
    """The compare tool's overlay logs each identified mode at its own segment's end: the short period
    must still be shown when the phugoid arrives (one entity per mode), with wn, zeta and sigma."""
    import rerun as rr

    from perchlink.analysis.identify import Identified
    try:
        from perchlink.reporting.compare import log_comparison
    except ImportError:  # before the reporting package
        from perchlink.analysis.report import log_comparison

    sp = Identified("short_period", 13.0, 0.69, 0.2, 0.02, 1.5, 4.9, "fit", 0.01,
                    eigenvalues=(complex(-8.97, 9.41), complex(-8.97, -9.41)))
    ph = Identified("phugoid", 0.72, 0.05, 0.01, 0.01, 14.6, 59.95, "fit", 0.01,
                    eigenvalues=(complex(-0.036, 0.719), complex(-0.036, -0.719)))

    class C:  # the part of a Comparison log_comparison reads
        estimate = None
        identified = [sp, ph]
        modes = [{"verdict": "consistent"}, {"verdict": "consistent"}]

    out = tmp_path / "ident.rrd"
    rec = rr.RecordingStream("perchlink-test")
    rec.save(str(out))
    log_comparison(rec, C(), run="doublet")
    from perchlink.viz.entities import log_identified_poles

    log_identified_poles(rec, 59.95, [ph], run="other")  # an Identified as it is, with its sigma
    rec.flush()
    rec.disconnect()
    ents, _ = read_rrd(out)
    t_end = int(60e9)
    shown = {m: [t for t in ents[f"/doublet/poles/identified/{m}"]["t"] if t <= t_end]
             for m in ("short_period", "phugoid")}
    assert shown["short_period"] and shown["phugoid"]  # both present at t = 60 s (latest-at)
    assert ents["/doublet/poles/identified/short_period"]["t"] == [int(round(4.9e9))]
    wn = ents["/other/plot/modes/phugoid/wn_identified"]["cols"]["Scalars:scalars"]
    assert wn[0][0] == pytest.approx(0.72) and wn[1][0] == pytest.approx(0.72)
    sig = [v[0] for v in ents["/other/plot/modes/phugoid/wn_sigma"]["cols"]["Scalars:scalars"]]
    assert sig[:2] == pytest.approx([0.71, 0.73])
    assert ents["/other/plot/modes/phugoid/wn_identified"]["t"][0] == int(round(14.6e9))  # from the segment's start


def test_simulate_rerun_without_display_saves_a_file(model, tmp_path, monkeypatch):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(resolve_scenario("cruise"))
    sc.duration = 1.0
    simulate_to_log(model, sc, tmp_path / "c.mcap", rerun=True)
    assert (tmp_path / "cruise.rrd").is_file()
    verify(tmp_path / "cruise.rrd")
    ents, _ = read_rrd(tmp_path / "cruise.rrd")
    n = read_log(tmp_path / "c.mcap").topics["/sim/state"]
    assert ents["/cruise/plot/alpha/measured"]["rows"] == n
    # the live sink has the scenario: its ground (100 m under the cruise) placed at every row
    rel = np.array(ents["/cruise/world/pos/ground"]["cols"]["Transform3D:translation"])[:, 0]
    assert len(rel) == n
    np.testing.assert_allclose(rel[:, 2], 100.0, atol=1e-3)


def test_view_without_display_saves_next_to_the_log(logs, monkeypatch, capsys):
    from perchlink.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(logs["pitch_up"]), "--no-predict"]) == 0
    out = logs["pitch_up"].with_suffix(".rrd")
    assert out.is_file()
    assert str(out) in capsys.readouterr().err
    verify(out)
    assert main(["view", str(logs["dir"] / "missing.mcap")]) == 2


def test_reference_recordings_are_reproduced(model, tmp_path):
    """scripts/make_recordings.py remakes recordings/ exactly: same topics, counts, values (1e-9)."""
    from perchlink import SIM_DIR
    from perchlink.viz import recordings as R

    shipped = SIM_DIR.parent / "recordings"
    files = [shipped / f"{s.scenario}.mcap" for s in R.SPECS]
    assert all(f.is_file() for f in files), "run: python scripts/make_recordings.py"
    for f in files:
        assert f.stat().st_size < 2_000_000, f
    R.make(tmp_path)
    diffs = [d for f in files for d in R.compare(f, tmp_path / f.name)]
    assert not diffs, "\n".join(diffs)
    doublet = read_log(shipped / "doublet.mcap").topics
    assert doublet["/sim/state"] == int(45 * R.OUTPUT_RATE_HZ) + 1  # 50 Hz output
    if R.noise_available():
        assert any(t.startswith("/mavlink/1/1/") for t in doublet)
    # and the comparison does see a difference
    bad = tmp_path / "bad"
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario("cruise"))
    sc.output_rate = R.OUTPUT_RATE_HZ
    sc.altitude0 += 1.0
    bad.mkdir()
    simulate_to_log(model, sc, bad / "cruise.mcap")
    assert any("altitude" in d for d in R.compare(shipped / "cruise.mcap", bad / "cruise.mcap"))


def test_shipped_recordings_overlay_in_one_view(tmp_path):
    from perchlink import SIM_DIR
    from perchlink.viz.view import log_to_rerun

    rec = SIM_DIR.parent / "recordings"
    out = tmp_path / "perch_vs_pitch_up.rrd"
    s = log_to_rerun([rec / "perch.mcap", rec / "pitch_up.mcap"], save=out, predict=False)
    verify(out)
    ents, _ = read_rrd(out)
    for r in s["runs"]:
        assert ents[f"/{r['run']}/plot/alpha/measured"]["rows"] == r["topics"]["/sim/state"]


@pytest.fixture(scope="module")
def ares_perch(model, tmp_path_factory):
    """The optimized ARES-C perch, DURATION s: the capture at ~3.5 s and then at rest on the perch."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.viz.view import log_to_rerun
    from perchlink.workflows import simulate_to_log

    d = tmp_path_factory.mktemp("ares_perch")
    sc = load_scenario(resolve_scenario("ares_perch"))
    sc.duration = DURATION
    summary = simulate_to_log(model, sc, d / "ap.mcap")
    view = log_to_rerun([d / "ap.mcap"], save=d / "ap.rrd", predict=False, quiet=True)
    ents, bp = read_rrd(d / "ap.rrd")
    return {"scenario": sc, "summary": summary, "view": view, "ents": ents, "bp": bp,
            "run": view["runs"][0]["run"], "st": read_log(d / "ap.mcap").arrays("/sim/state")}


def test_the_perch_stands_where_the_scenario_puts_it(ares_perch, perch_rrd):
    """A scenario's perch is drawn: in the close-up (under the cg's frame, placed per sample so that cg +
    offset is the perch's earth position at every row) and in the altitude-vs-distance view; a run without
    a perch has none."""
    ents, run, sc = ares_perch["ents"], ares_perch["run"], ares_perch["scenario"]
    pos = np.array(ents[f"/{run}/world/pos"]["cols"]["Transform3D:translation"])[:, 0]
    rel = np.array(ents[f"/{run}/world/pos/perch"]["cols"]["Transform3D:translation"])[:, 0]
    assert len(rel) == len(pos) == len(ares_perch["st"]["t"])
    p = sc.perch
    np.testing.assert_allclose(pos + rel, np.tile([p.x, 0.0, -p.altitude], (len(pos), 1)), atol=1e-4)  # float32
    side = ents[f"/{run}/side/perch"]["static"]["Points2D:positions"][0]
    e = ares_perch["view"]["side_exaggeration"]
    np.testing.assert_allclose(side, [[p.x, -e * p.altitude]], rtol=1e-6)
    assert not any(k.endswith("/perch") for k in read_rrd(perch_rrd)[0])  # the paper's perch has no perch target


def test_the_ground_stands_where_the_scenario_puts_it(model, tmp_path):
    """The scenario's ground in the close-up: a patch under the cg's frame whose offset puts it at the ground's
    altitude at every row and its grid lines at fixed earth x (cg x + offset a multiple of the step, at most
    half a step away); in the altitude-vs-distance view a line at the ground across the flight (here the
    glide ends near it) with the exaggeration the title names, which fits the flight's box."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.viz.entities import GROUND_STEP, SIDE_ASPECT, SIDE_FACTORS
    from perchlink.viz.view import log_to_rerun
    from perchlink.workflows import simulate_to_log

    ground = 0.4  # not the default 0: the offset must come from the scenario (the log's attachment)
    text = resolve_scenario("landing").read_text()
    assert "[ground]\naltitude_m = 0.0" in text
    f = tmp_path / "landing.toml"
    f.write_text(text.replace("[ground]\naltitude_m = 0.0", f"[ground]\naltitude_m = {ground}"))
    sc = load_scenario(f)
    assert sc.ground == ground
    sc.duration = DURATION
    out = tmp_path / "l.mcap"
    simulate_to_log(model, sc, out)
    view = log_to_rerun([out], save=tmp_path / "l.rrd", predict=False, quiet=True)
    ents, bp = read_rrd(tmp_path / "l.rrd")
    st = read_log(out).arrays("/sim/state")
    run = view["runs"][0]["run"]
    pos = np.array(ents[f"/{run}/world/pos"]["cols"]["Transform3D:translation"])[:, 0]
    rel = np.array(ents[f"/{run}/world/pos/ground"]["cols"]["Transform3D:translation"])[:, 0]
    assert len(rel) == len(pos) == len(st["t"])
    np.testing.assert_allclose(pos[:, 2] + rel[:, 2], -ground, atol=1e-4)  # float32
    earth_x = pos[:, 0] + rel[:, 0]
    np.testing.assert_allclose(earth_x / GROUND_STEP, np.round(earth_x / GROUND_STEP), atol=1e-3)
    assert np.all(np.abs(rel[:, 0]) <= 0.5 * GROUND_STEP + 1e-4)
    assert len(np.unique(np.round(earth_x / GROUND_STEP))) > 10  # the patch does follow the flight (~50 m)
    # the patch: a grid and a surface at z = 0 of its frame (0.003 m below, under the lines)
    lines = ents[f"/{run}/world/pos/ground"]["static"]["LineStrips3D:strips"][0]
    assert all(abs(pt[2]) < 1e-9 for strip in lines for pt in strip)
    # the side view: the flight's box reaches down to the ground; the exaggeration is the largest factor that
    # draws it no taller than 1 : SIDE_ASPECT
    h = -st["z"]
    dx, dh = np.ptp(st["x"]), max(h.max(), ground) - min(h.min(), ground)
    e = max([f for f in SIDE_FACTORS if f * dh * SIDE_ASPECT <= dx] or [1.0])
    assert view["side_exaggeration"] == e and e < 25
    assert f"altitude vs distance [m] (altitude x{e:g})" in bp_strings(bp, "ViewBlueprint:display_name")
    g = np.array(ents[f"/{run}/side/ground"]["static"]["LineStrips2D:strips"][0][0])
    np.testing.assert_allclose(g[:, 1], -e * ground, rtol=1e-6)
    assert g[0, 0] <= st["x"].min() and g[1, 0] >= st["x"].max()
    path = np.concatenate([np.array(ents[k]["cols"]["LineStrips2D:strips"][0][0])
                           for k in sorted(ents) if k.startswith(f"/{run}/side/path/")])
    np.testing.assert_allclose(path[:, 1], e * np.interp(path[:, 0], st["x"], st["z"]), rtol=1e-4)


def test_ground_far_below_is_named_not_drawn(ares_perch):
    """The optimized perch at 100 m: its ground 87 m below would squash the side view; a label says where it
    is, and the close-up still has the patch at the ground's altitude."""
    ents, run, st = ares_perch["ents"], ares_perch["run"], ares_perch["st"]
    note = ents[f"/{run}/side/ground"]["static"]
    assert "Points2D:labels" in note and "LineStrips2D:strips" not in note
    below = (-st["z"]).min() - ares_perch["scenario"].ground
    assert note["Points2D:labels"][0][0].startswith(f"ground {below:.0f} m below")
    assert ares_perch["view"]["side_exaggeration"] == 1.0  # a 40 m perch that dives 13 m: true scale
    rel = np.array(ents[f"/{run}/world/pos/ground"]["cols"]["Transform3D:translation"])[:, 0]
    np.testing.assert_allclose(rel[:, 2] + st["z"], -ares_perch["scenario"].ground, atol=1e-4)


def test_alpha_is_a_gap_at_rest_with_the_reason_shown(ares_perch):
    """After the capture the airspeed falls below V_AERO_MIN: there alpha (atan2 of a creep) is a gap in the
    plot, a dash in the readout and a note in the events; everywhere else it is the log's. The simulate
    summary skips the same rows: its alpha peak is the plot's, its final alpha is undefined."""
    from perchlink.dynamics.envelope import V_AERO_MIN

    ents, run, st = ares_perch["ents"], ares_perch["run"], ares_perch["st"]
    a = np.array([v[0] for v in ents[f"/{run}/plot/alpha/measured"]["cols"]["Scalars:scalars"]])
    rest = st["V"] < V_AERO_MIN
    assert rest.sum() > 100 and (~rest).sum() > 100 and rest[-1]
    assert np.all(np.isnan(a[rest]))
    np.testing.assert_allclose(a[~rest], np.degrees(st["alpha"][~rest]), rtol=1e-13)
    s = ares_perch["summary"]
    assert s["alpha_peak_deg"] == pytest.approx(np.nanmax(a), rel=1e-12)
    assert math.isnan(s["alpha_final_deg"])
    assert np.ptp(np.degrees(st["alpha"][rest])) > 90  # what was plotted before: noise over +-180 deg
    # the reason, at the first row at rest
    notes = ents[f"/{run}/notes"]
    first = int(np.flatnonzero(rest)[0])
    texts = dict(zip(notes["t"], notes["cols"]["TextLog:text"]))
    t0 = int(round(st["t"][first] * 1e9))
    assert t0 in texts and f"airspeed below {V_AERO_MIN:g} m/s: alpha undefined" in str(texts[t0])
    # the readout: a dash at rest, the number in flight
    ro = ents[f"/{run}/readout"]
    texts = [t[0] if isinstance(t, list) else t for t in ro["cols"]["TextDocument:text"]]
    ro_t = np.array(ro["t"]) * 1e-9
    at = np.interp(ro_t, st["t"], st["V"]) < V_AERO_MIN
    assert at.any() and (~at).any()
    assert all(("alpha       —" in x) == r for x, r in zip(texts, at))
    assert all((f"undefined: airspeed under {V_AERO_MIN:g} m/s" in x) == r for x, r in zip(texts, at))


def test_lift_arrow_is_aerodynamic_lift(ares_perch, logs):
    """The lift arrow is CL q S: in free flight equal to the lift resolved from the logged forces; at rest
    on the perch (the forces hold the perch's reaction, ~ the weight) about zero."""
    from perchlink.dynamics.environment import Environment
    from perchlink.geometry.aircraft import load_aircraft, resolve_aircraft
    from perchlink.viz.entities import lift_vectors

    ac = load_aircraft(resolve_aircraft(None))
    st = read_log(logs["perch"]).arrays("/sim/state")
    aero = lift_vectors(st, ac, Environment())
    forces = lift_vectors({k: v for k, v in st.items() if k != "CL"}, ac)
    np.testing.assert_allclose(aero, forces, rtol=0, atol=2e-3 * np.abs(forces).max())  # the alpha-dot lift
    st = ares_perch["st"]
    rest = st["V"] < 0.1
    L = np.linalg.norm(lift_vectors(st, ac, ares_perch["scenario"].environment)[rest], axis=1)
    weight = st["mass"][0] * 9.81
    assert rest.sum() > 100 and L.max() < 0.01 * weight  # measured 0.03 N of ~40 N
    F = np.linalg.norm(lift_vectors({k: v for k, v in st.items() if k != "CL"}, ac)[rest], axis=1)
    assert np.median(F) > 0.1 * weight  # what the arrow showed before: part of the perch's reaction (median 8.6 N)


def test_no_trim_prediction_at_rest(model, tmp_path):
    """A landing to rest: the predicted level-flight trim (and its poles, wn, zeta) is drawn while flying and
    is a gap at rest (below V_AERO_MIN), where it is not where the aircraft goes; the poles are cleared."""
    from perchlink.dynamics.envelope import V_AERO_MIN
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.viz.view import log_to_rerun
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario("landing"))
    sc.duration = 18.0  # at rest from 15.5 s
    simulate_to_log(model, sc, tmp_path / "l.mcap")
    log_to_rerun([tmp_path / "l.mcap"], save=tmp_path / "l.rrd", model=model, quiet=True)
    ents, _ = read_rrd(tmp_path / "l.rrd")
    st = read_log(tmp_path / "l.mcap").arrays("/sim/state")
    for key in ("V", "alpha", "thrust"):
        e = ents[f"/landing/plot/{key}/trim"]
        t = np.array(e["t"]) * 1e-9
        v = np.array([x[0] for x in e["cols"]["Scalars:scalars"]])
        rest = np.interp(t, st["t"], st["V"]) < V_AERO_MIN
        assert rest.sum() >= 4 and (~rest).sum() >= 20, key
        assert np.all(np.isnan(v[rest])) and np.all(np.isfinite(v[~rest])), key
    e = ents["/landing/plot/modes/short_period/wn"]  # a row per prediction, NaN at rest (a gap, not a line)
    t = np.array(e["t"]) * 1e-9
    wn = np.array([x[0] for x in e["cols"]["Scalars:scalars"]])
    rest = np.interp(t, st["t"], st["V"]) < V_AERO_MIN
    assert rest.sum() >= 4 and np.all(np.isnan(wn[rest])) and np.isfinite(wn[~rest]).sum() >= 20
    poles = ents["/landing/poles/predicted"]
    assert poles["cols"]["Clear:is_recursive"] == [[True]]  # cleared once, on coming to rest
    assert len(poles["cols"]["Points2D:positions"]) == (~rest).sum()  # poles only while flying


def test_unreadable_scenario_attachment_is_named_without_predictions(logs, tmp_path, monkeypatch):
    """A log whose scenario attachment does not parse: the run's notes say, once, that its perch and ground are
    not drawn, with predictions off too (only the predictions' model loading used to say it), and with them on
    that they use the default environment."""
    import perchlink.viz.view as view

    def notes(predict=False):
        s = view.log_to_rerun([logs["pitch_up"]], save=tmp_path / "b.rrd", predict=predict, predict_hz=0.5,
                              quiet=True)
        return [n for n in s["runs"][0]["notes"] if "scenario attachment unreadable" in n]

    assert notes() == []
    real = view.read_log

    def broken(p):
        lg = real(p)
        lg.attachments["scenario.toml"] = b"[ground\naltitude_m = "
        return lg

    monkeypatch.setattr(view, "read_log", broken)
    got = notes()
    assert len(got) == 1 and "not drawn" in got[0] and "default environment" not in got[0], got
    got = notes(predict=True)
    assert len(got) == 1 and "not drawn" in got[0] and "default environment" in got[0], got


def test_trim_prediction_is_a_gap_where_there_is_no_trim(ares_perch, tmp_path):
    """Along the optimized perch the trim prediction (2 Hz) leaves the table (alpha past 16 deg): every sample
    time keeps its row, NaN where there is no trim, so the plotted line breaks there instead of running straight
    from the last trim to the next; where a trim exists its value is drawn."""
    from perchlink.dynamics.envelope import V_AERO_MIN
    from perchlink.viz.view import log_to_rerun

    st = ares_perch["st"]
    log_to_rerun([ares_perch["view"]["runs"][0]["log"]], save=tmp_path / "p.rrd", quiet=True, predict_hz=2.0)
    ents, _ = read_rrd(tmp_path / "p.rrd")
    run = ares_perch["run"]
    v = ents[f"/{run}/plot/V/trim"]
    t = np.array(v["t"]) * 1e-9
    y = np.array([x[0] for x in v["cols"]["Scalars:scalars"]])
    assert len(t) >= 2 * DURATION - 1 and np.all(np.diff(t) < 0.5 + 1e-6)  # no sample dropped
    alpha = np.degrees(np.interp(t, st["t"], st["alpha"]))
    flying = np.interp(t, st["t"], st["V"]) >= V_AERO_MIN
    beyond = flying & (alpha > 17.0)  # well past the table's 16 deg edge: no trim there
    assert beyond.any() and np.all(np.isnan(y[beyond])), (alpha[beyond], y[beyond])
    assert np.isfinite(y[0]) and y[0] == pytest.approx(st["V"][0], rel=0.02)  # the start is the cruise trim
    k = np.flatnonzero(np.isnan(y))
    assert len(k) and k[0] > 0 and np.isfinite(y[: k[0]]).all()  # a line up to the first gap, then the gap
    for q in ("wn", "zeta"):  # the predicted modes break with the trim (they were joined across the gap)
        e = ents[f"/{run}/plot/modes/short_period/{q}"]
        m = np.array([x[0] for x in e["cols"]["Scalars:scalars"]])
        assert np.array_equal(np.array(e["t"]) * 1e-9, t), q
        assert np.all(np.isnan(m[np.isnan(y)])) and np.isfinite(m[: k[0]]).all(), q

"""The Foxglove topics: checked against Foxglove's own JSON Schemas (the npm package), composed against
perchlink's own geometry, and read with the mcap library's reader (not perchlink's)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from shared_fixtures import ROOT, shared_log

from perchlink.recording import foxglove as F

#: The pinned version of the npm package the schemas are checked against (and vendored from).
FOXGLOVE_SCHEMAS_VERSION = "2.1.0"


@pytest.fixture(scope="session")
def npm_schemas(tmp_path_factory) -> dict[str, dict]:
    """Foxglove's JSON Schemas by title, from ``@foxglove/schemas`` installed with npm (once per session)."""
    npm, node = shutil.which("npm"), shutil.which("node")
    if npm is None or node is None:
        pytest.skip("npm/node not installed: cannot fetch @foxglove/schemas to check the Foxglove messages")
    prefix = tmp_path_factory.mktemp("foxglove-schemas")
    try:
        subprocess.run([npm, "install", "--loglevel=error", "--no-audit", "--no-fund", "--prefer-offline",
                        "--fetch-retries=1", "--fetch-timeout=30000", "--prefix", str(prefix),
                        f"@foxglove/schemas@{FOXGLOVE_SCHEMAS_VERSION}"], check=True, capture_output=True,
                       timeout=180)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as e:
        err = (getattr(e, "stderr", b"") or b"").decode(errors="replace").strip().splitlines()
        pytest.skip(f"npm install @foxglove/schemas@{FOXGLOVE_SCHEMAS_VERSION} failed (offline?): "
                    + (" / ".join(ln.strip() for ln in err[:2]) or type(e).__name__))
    mod = prefix / "node_modules" / "@foxglove" / "schemas" / "jsonschema.js"
    js = "const s=require(process.argv[1]);const o={};for(const k in s){if(s[k]&&s[k].title)o[s[k].title]=s[k];}" \
         "process.stdout.write(JSON.stringify(o));"
    out = subprocess.run([node, "-e", js, str(mod)], check=True, capture_output=True, text=True, timeout=60).stdout
    return json.loads(out)


_VALIDATORS: dict = {}


def _validate(npm_schemas, schema_name: str, payload: dict) -> None:
    import jsonschema

    v = _VALIDATORS.get(schema_name)
    if v is None:
        v = _VALIDATORS[schema_name] = jsonschema.Draft7Validator(npm_schemas[schema_name])
    v.validate(payload)


@pytest.fixture(scope="module")
def perch_log(model, tmp_path_factory):
    """A perch (morph, controls, events) recorded as ``perchlink simulate`` records it."""
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    sc = load_scenario(resolve_scenario("perch"))
    out = tmp_path_factory.mktemp("fox") / "perch.mcap"
    simulate_to_log(model, sc, out)
    return out


def _mcap_messages(path: Path):
    """(topic, schema name, schema encoding, message encoding, log_time ns, decoded JSON or bytes) with the
    mcap library's reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            data = json.loads(message.data) if channel.message_encoding == "json" else message.data
            yield (channel.topic, schema.name if schema else "", schema.encoding if schema else "",
                   channel.message_encoding, message.log_time, data, schema)


def test_simulated_recording_validates_against_foxglove_schemas(perch_log, npm_schemas):
    counts: dict[str, int] = {}
    seen_schema = {}
    for topic, sname, senc, menc, _lt, data, schema in _mcap_messages(perch_log):
        if not topic.startswith("/foxglove/"):
            continue
        assert menc == "json" and senc == "jsonschema"
        assert sname == F.SCHEMA_OF_TOPIC[topic]
        seen_schema[sname] = json.loads(schema.data)
        _validate(npm_schemas, sname, data)
        counts[topic] = counts.get(topic, 0) + 1
    # the schema records are Foxglove's own, verbatim, under Foxglove's names
    for name, s in seen_schema.items():
        assert s == npm_schemas[name], name
    assert set(counts) == set(F.TOPICS)
    assert counts[F.SCENE_TOPIC] == 1
    # 60 s of log: transforms at 20 Hz, poses at 5 Hz; the morph and the controls move the parts
    assert 1190 <= counts[F.TRANSFORMS_TOPIC] <= 1210
    assert 295 <= counts[F.POSE_TOPIC] <= 305
    assert counts[F.PART_TRANSFORMS_TOPIC] > 100
    from perchlink.recording import read_log

    log = read_log(perch_log)
    assert counts[F.LOG_TOPIC] == len(log.events) > 0
    # the independent reader and perchlink's agree on every topic's count
    assert {t: n for t, n in log.topics.items() if t.startswith("/foxglove/")} == counts


@pytest.fixture(scope="module")
def imported_px4(tmp_path_factory):
    """The shared PX4 ULog imported with the default aircraft drawn: (MCAP path, import result)."""
    from perchlink.geometry.aircraft import default_aircraft_path, load_aircraft
    from perchlink.recording.convert import import_log

    src = shared_log("px4_babyshark_vtol_hover_real.ulg")
    out = tmp_path_factory.mktemp("fox-px4") / "px4.mcap"
    return out, import_log(src, out, aircraft=load_aircraft(default_aircraft_path()))


def test_imported_ulog_validates(npm_schemas, imported_px4):
    out, res = imported_px4
    assert res["foxglove"]["attitude"] == "logged" and res["foxglove"]["position"].startswith("GPS")
    counts: dict[str, int] = {}
    first_pose = None
    for topic, sname, _senc, _menc, _lt, data, _s in _mcap_messages(out):
        if topic.startswith("/foxglove/"):
            _validate(npm_schemas, sname, data)
            counts[topic] = counts.get(topic, 0) + 1
            if topic == F.POSE_TOPIC and first_pose is None:
                first_pose = data
    assert counts[F.SCENE_TOPIC] == 1 and counts[F.TRANSFORMS_TOPIC] > 100 and counts[F.LOG_TOPIC] >= 3
    p = first_pose["pose"]["position"]
    assert abs(p["x"]) < 1e-3 and abs(p["y"]) < 1e-3 and abs(p["z"]) < 1e-3  # about the first fix


# ---------------------------------------------------------------- composition against the geometry

def _qmat(q: dict) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _to_world(frame: str, tf: dict[str, dict], pts: np.ndarray) -> np.ndarray:
    """Points in ``frame`` to ``world`` by composing the recorded transforms (child -> transform)."""
    while frame != "world":
        t = tf[frame]
        tr = t["translation"]
        pts = pts @ _qmat(t["rotation"]).T + np.array([tr["x"], tr["y"], tr["z"]])
        frame = t["parent_frame_id"]
    return pts


CONFIGS = [  # degrees: a cruise, a mid-transition and the perch configuration, controls deflected
    {"iota": 0.0, "theta_b": 0.0, "theta_t": 0.0, "delta_e": 0.0, "delta_a": 0.0},
    {"iota": -7.0, "theta_b": -30.0, "theta_t": -20.0, "delta_e": 8.0, "delta_a": -5.0},
    {"iota": -15.0, "theta_b": -60.0, "theta_t": -75.0, "delta_e": -15.0, "delta_a": 10.0},
]


def test_transforms_compose_to_the_geometry(tmp_path):
    from perchlink.geometry.aircraft import default_aircraft_path, load_aircraft, mass_properties
    from perchlink.geometry.mesh import MeshBuilder, boom_points, to_body
    from perchlink.recording import Recorder

    ac = load_aircraft(default_aircraft_path())
    out = tmp_path / "poses.mcap"
    poses = [(12.345, -101.5, 0.1), (40.0, -99.25, 0.6), (75.5, -98.0, 1.2)]  # x, z (down), theta
    states = []
    with Recorder.mcap(out, foxglove=F.FoxgloveLayer(ac, rate_hz=1.0)) as rec:
        for k, (cfg_deg, (x, z, th)) in enumerate(zip(CONFIGS, poses)):
            cfg = {**ac.default_config(), **{n: math.radians(v) for n, v in cfg_deg.items()}}
            _m, xc, zc, _iy = mass_properties(ac, cfg)
            st = {"t": float(k), "x": x, "z": z, "theta": th, "x_cg": xc, "z_cg": zc, **cfg}
            rec.state(float(k), st)
            states.append((cfg, xc, zc, x, z, th))
    body_tf, parts_tf, scene = {}, {}, None
    for topic, _s, _se, _me, lt, data, _sc in _mcap_messages(out):
        if topic == F.TRANSFORMS_TOPIC:
            body_tf[lt] = data["transforms"]
        elif topic == F.PART_TRANSFORMS_TOPIC:
            parts_tf[lt] = data["transforms"]
        elif topic == F.SCENE_TOPIC:
            scene = data
    assert scene is not None and len(body_tf) == len(parts_tf) == 3
    ents = {e["id"]: e for e in scene["entities"]}
    mb = MeshBuilder(ac)
    worst_moving = 0.0
    for k, (cfg, xc, zc, x, z, th) in enumerate(states):
        ns = int(k * 1e9)
        tf = {t["child_frame_id"]: t for t in body_tf[ns] + parts_tf[ns]}
        # perchlink's geometry -> body axes at the cg -> world (x north, y west, z up): a pitch by theta
        c, s = math.cos(th), math.sin(th)
        r_wb = np.diag([1.0, -1.0, -1.0]) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])

        def world(p, xc=xc, zc=zc, r_wb=r_wb, x=x, z=z):
            return to_body(p, xc, zc) @ r_wb.T + np.array([x, 0.0, -z])

        # the cg pose is the body origin
        assert np.allclose(_to_world("body", tf, np.zeros((1, 3))), [[x, 0.0, -z]], atol=1e-3)
        for name, part in mb.parts(cfg).items():
            expect = world(part.vertices)
            ids = [name + "_right", name + "_left"] if name + "_right" in ents else [name]
            got = []
            for eid in ids:  # the mesh builder's order: the right side, then its mirror image
                pts = np.array([[p["x"], p["y"], p["z"]] for p in ents[eid]["triangles"][0]["points"]])
                got.append(_to_world(ents[eid]["frame_id"], tf, pts))
            got = np.concatenate(got)
            assert got.shape == expect.shape, name
            err = np.abs(got - expect).max()
            if name.startswith("outer_wing"):  # sweep 5 deg, dihedral 2.3 deg: the hinge line is near y
                worst_moving = max(worst_moving, err)
                assert err <= 3e-3, (name, k, err)
            elif name == "tail_delta_e":
                # a rigid ruddervator about its hinge line vs the mesh builder's chord-wise turn about y
                # (see perchlink.recording.foxglove): at most 2 sin(a/2) |d| 2 sin(b/2) for a deflection
                # a, the hinge line at b = 40 deg (the anhedral) to y and d = the flap chord (0.75 x 0.20 m)
                a = abs(cfg["delta_e"])
                assert err <= 2 * math.sin(a / 2) * 0.15 * 2 * math.sin(math.radians(20)) + 1e-4, (k, err)
            else:  # centre body, tail: rigid in perchlink too, so the same to the recorded rounding
                assert err <= 1e-5, (name, k, err)
        # the boom, from its hinge to the tail pivot
        pts = np.array([[p["x"], p["y"], p["z"]] for p in ents["boom"]["lines"][0]["points"]])
        assert np.abs(_to_world("boom", tf, pts) - world(boom_points(ac, cfg))).max() <= 1e-5
        # the hinge lines themselves coincide: the outer wing's quarter-chord line, both sides
        for surf in ac.surfaces:
            if surf.frame != "outer_wing":
                continue
            qc = np.array([[st.x_qc, st.y, st.z] for st in (surf.stations[0], surf.stations[-1])])
            for side, sign in (("_right", 1.0), ("_left", -1.0)):
                q = qc * np.array([1.0, sign, 1.0])
                local = q - q[0]
                assert np.abs(_to_world(surf.name + side, tf, local) - world(q)).max() <= 1e-5
    # the configurations do move the parts far more than the difference between the two hinge models
    assert worst_moving > 1e-4


def test_no_foxglove_flag_and_layout(tmp_path):
    from perchlink.cli import main
    from perchlink.recording import read_log

    on, off = tmp_path / "on.mcap", tmp_path / "off.mcap"
    try:
        assert main(["simulate", "cruise", "--duration", "2", "-o", str(off), "--no-foxglove", "--json"]) == 0
        assert main(["simulate", "cruise", "--duration", "2", "-o", str(on), "--json"]) == 0
    finally:
        F.set_default_enabled(True)
    lon, loff = read_log(on), read_log(off)
    assert not [t for t in loff.topics if t.startswith("/foxglove/")]
    assert "perchlink.foxglove" not in loff.metadata
    assert {t for t in lon.topics if t.startswith("/foxglove/")} == set(F.TOPICS) - {F.LOG_TOPIC} | \
        ({F.LOG_TOPIC} if lon.events else set())
    assert lon.topics["/sim/state"] == loff.topics["/sim/state"]


def test_off_means_no_foxglove_topics_even_copied(tmp_path):
    """A model replay copies a log's topics through rec.message: with the topics off, /foxglove/* stay out."""
    from perchlink.recording import Recorder, read_log

    for on in (True, False):
        out = tmp_path / f"copy_{on}.mcap"
        with Recorder.mcap(out, foxglove=on) as rec:
            rec.message(F.TRANSFORMS_TOPIC, 0.0, {"transforms": []}, F.SCHEMA_TRANSFORMS)
            rec.state(0.0, {"t": 0.0, "x": 1.0, "z": -5.0, "theta": 0.0})
        fox = {t: n for t, n in read_log(out).topics.items() if t.startswith("/foxglove/")}
        # (no aircraft: the parts topic has the one body -> airframe a layout follows)
        assert fox == ({F.TRANSFORMS_TOPIC: 2, F.POSE_TOPIC: 1, F.PART_TRANSFORMS_TOPIC: 1} if on else {})


def test_layer_math():
    # the Euler quaternion against a rotation matrix built by hand (yaw, then pitch, then roll)
    r, p, y = 0.3, -0.4, 2.0
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    assert np.allclose(F.quat_matrix(F.quat_euler(r, p, y)), rz @ ry @ rx)
    with pytest.raises(ValueError, match="rate"):
        F.FoxgloveLayer(None, rate_hz=0)
    # a NaN in a state never reaches the JSON
    lay = F.FoxgloveLayer(None)
    (_t, _s, data), = [m for m in lay.from_state(0.0, {"x": float("nan"), "z": 1.0, "theta": 0.0})
                       if m[0] == F.TRANSFORMS_TOPIC]
    assert json.loads(data)["transforms"][0]["translation"]["x"] == 0.0


# ---------------------------------------------------------------- the shipped layouts

#: Plot path modifiers Foxglove Studio and Lichtblick know (their Plot panel's list: the math functions,
#: ``negative``, ``deg2rad``, ``rad2deg``; ``derivative``). An unknown one (e.g. ``.@degrees``) is ignored by
#: the viewer, which then plots the raw value under the layout's label.
VIEWER_MODIFIERS = {"abs", "acos", "asin", "atan", "ceil", "cos", "log", "log1p", "log2", "log10", "round",
                    "sign", "sin", "sqrt", "tan", "trunc", "negative", "deg2rad", "rad2deg", "derivative"}
#: Panel types of the layouts (the Log panel's type is still ``RosOut`` in both viewers: ``Log`` is unknown)
PANEL_TYPES = {"3D", "Plot", "RosOut"}


def _message_path(path: str) -> tuple[str, list[str], str | None]:
    """``/topic.field."quoted[0]".@modifier`` -> (topic, field names, modifier)."""
    import re

    m = re.fullmatch(r'(/[^."]+)((?:\.(?:[A-Za-z0-9_]+|"[^"]*"))+)(?:\.@([A-Za-z0-9_]+))?', path)
    assert m, f"not a message path Foxglove parses: {path!r}"
    names = [n.strip('"') for n in re.findall(r'\.([A-Za-z0-9_]+|"[^"]*")', m.group(2))]
    return m.group(1), names, m.group(3)


def _recording_index(path: Path) -> dict:
    """What a viewer would find in an MCAP (mcap library's reader): the first message of each topic and
    the frames the first FrameTransforms of each topic names (every message of a topic names the same)."""
    from mcap.reader import make_reader

    first: dict[str, object] = {}
    frames: set[str] = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic in first:
                continue
            data = first[channel.topic] = json.loads(message.data)
            if schema is not None and schema.name == "foxglove.FrameTransforms":
                for t in data["transforms"]:
                    frames |= {t["parent_frame_id"], t["child_frame_id"]}
    return {"first": first, "frames": frames}


def _check_layout(layout: dict, index_of) -> int:
    """Every panel of ``layout`` is placed and of a known type; every message path, topic and frame it names
    is in the recording ``index_of(topic)`` returns for it. Returns the number of plotted paths checked."""
    placed: set[str] = set()

    def walk(node):
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert placed == set(layout["configById"])
    n = 0
    for pid, cfg in layout["configById"].items():
        kind = pid.split("!")[0]
        assert kind in PANEL_TYPES, pid
        if kind == "Plot":
            for p in cfg["paths"]:
                topic, names, mod = _message_path(p["value"])
                assert mod is None or mod in VIEWER_MODIFIERS, (pid, p["value"])
                msg = index_of(topic)["first"].get(topic)
                assert msg is not None, f"{pid}: no topic {topic} in the matching recording"
                for name in names:
                    assert isinstance(msg, dict) and name in msg, f"{pid}: {p['value']}: no field {name!r}"
                    msg = msg[name]
                assert isinstance(msg, (int, float)), (pid, p["value"], msg)
                n += 1
        elif kind == "3D":
            for t in cfg["topics"]:
                assert t in index_of(t)["first"], (pid, t)
            assert cfg["followTf"] in index_of(F.TRANSFORMS_TOPIC)["frames"], (pid, cfg["followTf"])
        elif kind == "RosOut":
            assert cfg["topicToRender"] == F.LOG_TOPIC and F.LOG_TOPIC in index_of(F.LOG_TOPIC)["first"]
    return n


def test_perchlink_layout_paths_exist_in_a_recording(perch_log):
    layout = json.loads((ROOT / "docs" / "foxglove" / "perchlink_layout.json").read_text())
    idx = _recording_index(perch_log)
    assert _check_layout(layout, lambda _topic: idx) >= 11
    # the 3-D panel follows a z-up frame (following ``body``, z down, the viewer shows the scene upside down)
    assert layout["configById"]["3D!perchlink"]["followTf"] == "airframe"


def test_imported_layout_paths_exist_in_imported_logs(imported_px4, tmp_path):
    """The imported-log layout's ArduPilot paths are in an imported DataFlash log, its PX4 paths in an
    imported ULog, its Foxglove topics in one of them (the aircraft only with --aircraft), the frame it
    follows in both (also without --aircraft)."""
    from perchlink.recording.convert import import_log

    ardupilot = tmp_path / "ardupilot.mcap"
    import_log(shared_log("arduplane_4.7_sitl_takeoff_guided.BIN"), ardupilot, foxglove=True)
    idx = {"ardupilot": _recording_index(ardupilot), "px4": _recording_index(imported_px4[0])}
    both = {"first": {**idx["ardupilot"]["first"], **idx["px4"]["first"]},
            "frames": idx["ardupilot"]["frames"] & idx["px4"]["frames"]}
    seen: set[str] = set()

    def index_of(topic: str) -> dict:
        kind = topic.split("/")[1]
        if kind == "foxglove":
            return both
        assert kind in idx, f"{topic}: neither an ArduPilot nor a PX4 topic"
        seen.add(kind)
        return idx[kind]

    layout = json.loads((ROOT / "docs" / "foxglove" / "imported_layout.json").read_text())
    assert _check_layout(layout, index_of) >= 12 and seen == {"ardupilot", "px4"}
    assert F.SCENE_TOPIC not in idx["ardupilot"]["first"] and "airframe" in idx["ardupilot"]["frames"]

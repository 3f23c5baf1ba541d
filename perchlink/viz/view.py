"""MCAP logs to a rerun recording (``perchlink view``): bulk ``send_columns``, one run per log.

::

    from perchlink.viz.view import log_to_rerun
    log_to_rerun(["perch.mcap", "pitch_up.mcap"], save="both.rrd")   # or no save: open a viewer

Each log becomes a run named after its scenario (``perchlink`` metadata record) or file name; the
entity paths (:mod:`perchlink.viz.entities`) start with that name, so several runs overlay in one
set of views. The aircraft comes from ``aircraft=`` (an :class:`~perchlink.geometry.aircraft.Aircraft`,
a file or a shipped name), else from the log's ``aircraft.toml`` attachment, else the shipped ARES-C.
Predicted trims and poles need the flight model (``model=``, or loaded for that aircraft and the
log's scenario environment); ``predict=False`` skips them.

Flight logs perchlink did not make (an imported DataFlash, ULog or ground-station tlog: no
``/sim/state`` and no aircraft attachment) need no aircraft: unless ``aircraft=`` is given, they are
shown without meshes or predictions, with the flight channels of
:func:`perchlink.recording.sources.load_telemetry` (any source) plus roll/pitch/yaw
(:func:`perchlink.recording.flight.attitude`):

==========================================  =====================================================
``/RUN/plot/attitude/roll|pitch``           attitude (deg); ``/RUN/plot/heading/yaw`` heading (deg)
``/RUN/plot/theta/measured``, ``q``          pitch (deg) and pitch rate (deg/s)
``/RUN/plot/V/measured``, ``.../ground``     airspeed and GPS ground speed (m/s)
``/RUN/plot/altitude/measured``, ``gps``     barometric and GPS altitude (m; GPS above its first fix)
``/RUN/plot/alpha/measured``                 angle of attack (deg), when the log has one
``/RUN/plot/servo/CH``                       servo outputs, PWM (us) per output channel
``/RUN/plot/actuators/delta_e|throttle``     elevator (deg, when the range is known) and throttle
``/RUN/plot/elevator/normalized``            the autopilot's normalized elevator (+1 nose up)
``/RUN/plot/flight_mode/NAME``               the flight-mode timeline: one bar per mode (level =
                                            order of first use, NaN between its spans)
==========================================  =====================================================

and a layout of their own (:func:`flight_blueprint`); every topic is also under ``/RUN/topics``.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import sys
import tempfile
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from ..recording import schemas as S
from ..recording.reader import read_log
from .blueprint import default_blueprint
from .entities import SIDE_EXAGGERATION, RunLogger, _scalars, entity_name, run_color, side_box, side_exaggeration

APPLICATION_ID = "perchlink"


def viewer_available() -> bool:
    """Whether a rerun viewer window can be spawned here (an executable and a display)."""
    if shutil.which("rerun") is None:
        return False
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def default_save_path(paths: Sequence[str | os.PathLike]) -> Path:
    """Next to the first log: ``run.rrd`` for one log, ``a+b.rrd`` for several."""
    ps = [Path(p) for p in paths]
    stem = "+".join(p.stem for p in ps[:4]) + ("+more" if len(ps) > 4 else "")
    return ps[0].with_name(stem + ".rrd")


def aircraft_from_log(log, notes: list[str], workdir: str | os.PathLike | None = None):
    """The aircraft a log was flown with: the shipped file with the same hash, else its attachment
    (written to ``workdir``, which must outlive the aircraft's use; airfoils from the shipped airfoil
    folder), else the shipped default (with a note)."""
    from .. import SIM_DIR
    from ..errors import InputError
    from ..geometry.aircraft import default_aircraft_path, load_aircraft, shipped_aircraft_by_sha

    text = log.attachments.get("aircraft.toml")
    sha = (log.metadata.get("perchlink") or {}).get("aircraft_sha256", "")
    if text is not None:
        sha = hashlib.sha256(text).hexdigest()
    shipped = shipped_aircraft_by_sha()
    if sha and sha in shipped:
        return load_aircraft(shipped[sha])
    if text is not None:
        tmp = Path(tempfile.mkdtemp(prefix="perchlink-view-", dir=workdir))
        try:
            (tmp / "aircraft").mkdir()
            f = tmp / "aircraft" / "from_log.toml"
            f.write_bytes(text)
            try:
                os.symlink(SIM_DIR / "airfoils", tmp / "airfoils")
            except OSError:
                shutil.copytree(SIM_DIR / "airfoils", tmp / "airfoils")
            ac = load_aircraft(f)
            notes.append("aircraft from the log's aircraft.toml attachment (differs from the shipped files)")
            return ac
        except InputError as e:
            notes.append(f"the log's aircraft.toml does not load ({e}); showing the shipped aircraft")
    else:
        notes.append("the log has no aircraft.toml attachment; showing the shipped aircraft")
    return load_aircraft(default_aircraft_path())


def _resolve_aircraft(aircraft):
    if aircraft is None or hasattr(aircraft, "surfaces"):
        return aircraft
    from ..geometry.aircraft import load_aircraft, resolve_aircraft

    return load_aircraft(resolve_aircraft(aircraft))


def model_for_log(log, aircraft, notes: list[str]):
    """The flight model (aircraft + aero database + the scenario's environment) for predictions."""
    from ..dynamics import load_model

    sc, _ = log_scenario(log)  # unreadable: the default environment, as log_run's note says
    env = sc.environment if sc is not None else None
    try:
        return load_model(aircraft.source or None, env=env, progress=True)
    except Exception as e:  # noqa: BLE001 - predictions are optional
        notes.append(f"no predictions: the flight model did not load ({type(e).__name__}: {e})")
        return None


def log_scenario(log):
    """(the log's scenario attachment as a Scenario, None) or (None, why not: None when it has none).
    Parsed once per attachment text (the model, the side box and the run all ask); read it, do not change it."""
    text = log.attachments.get("scenario.toml")
    if text is None:
        return None, None
    return _parse_scenario(bytes(text))


@functools.lru_cache(maxsize=16)
def _parse_scenario(text: bytes):
    from ..simulation.scenario import load_scenario

    with tempfile.TemporaryDirectory(prefix="perchlink-view-") as d:
        f = Path(d) / "scenario.toml"
        f.write_bytes(text)
        try:
            return load_scenario(f), None
        except Exception as e:  # noqa: BLE001 - the caller says what it does without it
            return None, str(e)


def run_names(logs, paths) -> list[str]:
    names, seen = [], {}
    for log, p in zip(logs, paths):
        name = entity_name((log.metadata.get("perchlink") or {}).get("scenario") or Path(p).stem)
        k = seen.get(name, 0)
        seen[name] = k + 1
        names.append(name if k == 0 else f"{name}_{k + 1}")
    if len(set(names)) < len(names) or any(names.count(n) > 1 for n in names):
        names = [f"{n}_{i}" for i, n in enumerate(names)]
    return names


def is_flight_log(log) -> bool:
    """A log perchlink did not simulate (imported DataFlash, ULog or tlog): no /sim/state, no aircraft."""
    return S.STATE_TOPIC not in log.topics and "aircraft.toml" not in log.attachments


def _text_document(log, run: str, notes: list[str], modes: Sequence[dict] = ()) -> str:
    meta = log.metadata.get("perchlink") or {}
    lines = [f"# {run}", "", f"log: `{log.path.name}` ({log.message_count} messages, {log.duration:.2f} s"
             + (", truncated" if log.truncated else "") + ")", ""]
    lines += [f"- **{k}**: {v}" for k, v in meta.items() if v]
    imp = log.metadata.get("perchlink.import") or {}
    for k in ("source_format", "vehicle", "firmware", "clock"):
        if imp.get(k):
            lines.append(f"- **{k}**: {imp[k]}")
    if modes:
        lines += ["", "| flight mode | from [s] | to [s] |", "|---|---|---|"]
        lines += [f"| {m['name']} | {m['t0']:.2f} | {m['t1']:.2f} |" for m in modes]
    if log.topics:
        lines += ["", "| topic | messages |", "|---|---|"] + [f"| `{t}` | {n} |" for t, n in log.topics.items()]
    if notes or log.warnings:
        lines += ["", "## notes"] + [f"- {w}" for w in [*notes, *log.warnings]]
    return "\n".join(lines)


def log_flight_channels(lg: RunLogger, log, notes: list[str], aircraft=None) -> list[dict]:
    """The flight channels of a third-party log (see the module docstring); returns the mode spans."""
    from ..recording.flight import attitude
    from ..recording.sources import load_telemetry

    try:
        tel = load_telemetry(log, aircraft)
    except Exception as e:  # noqa: BLE001 - the raw topics are still shown
        notes.append(f"flight channels not mapped ({type(e).__name__}: {e}); the raw topics are shown")
        return []
    rec = lg.rec

    def send(path: str, t, v, name: str | None = None) -> None:
        t = np.asarray(t, float)
        if not len(t):
            return
        if name:
            rec.log(lg.p(path), rr.SeriesLines(names=[f"{lg.label} {name}"], widths=[1.5]), static=True)
        _scalars(rec, lg.p(path), t, np.asarray(v, float))
        lg._count(lg.p(path), len(t))

    att = attitude(log)
    if att is not None:
        for k in ("roll", "pitch"):
            send(f"plot/attitude/{k}", att["t"], np.degrees(att[k]), k)
        send("plot/heading/yaw", att["t"], np.degrees(att["yaw"]) % 360.0, "yaw")  # own view: 0..360 squashes pitch
    if tel.attitude is not None:
        send("plot/theta/measured", tel.attitude["t"], np.degrees(tel.attitude["theta"]))
        send("plot/q/measured", tel.attitude["t"], np.degrees(tel.attitude["q"]))
    if tel.airspeed is not None:
        send("plot/V/measured", tel.airspeed["t"], tel.airspeed["V"])
    if tel.gps is not None:
        send("plot/V/ground", tel.gps["t"], tel.gps["speed"], "ground speed")
        h = np.asarray(tel.gps["h"], float)
        ok = np.isfinite(h)
        if ok.any():  # MSL is hundreds of metres away from the baro's boot-relative altitude: same datum
            send("plot/altitude/gps", tel.gps["t"], h - h[ok][0],
                 f"GPS altitude (above first fix, {h[ok][0]:.1f} m MSL)")
    if tel.baro is not None:
        send("plot/altitude/measured", tel.baro["t"], tel.baro["h"])
    if tel.alpha is not None:
        send("plot/alpha/measured", tel.alpha["t"], np.degrees(tel.alpha["alpha"]))
    if tel.servo_pwm is not None:
        for ch, v in tel.servo_pwm.items():
            if ch != "t" and np.any(np.isfinite(v) & (v > 0)):
                send(f"plot/servo/{ch}", tel.servo_pwm["t"], v, f"servo {ch}")
    if tel.actuators is not None:
        send("plot/actuators/delta_e/actual", tel.actuators["t"], np.degrees(tel.actuators["delta_e"]))
        send("plot/actuators/throttle/actual", tel.actuators["t"], tel.actuators["throttle"])
        for n in ("iota", "theta_b", "theta_t", "delta_a"):  # read through the aircraft's servo map
            if n in tel.actuators:
                send(f"plot/actuators/{n}/actual", tel.actuators["t"], np.degrees(tel.actuators[n]), n)
    elif tel.throttle is not None:
        send("plot/actuators/throttle/actual", tel.throttle["t"], tel.throttle["throttle"])
    if tel.elevator is not None:
        send("plot/elevator/normalized", tel.elevator["t"], tel.elevator["e"], "elevator (normalized, +1 nose up)")
    modes = list(tel.modes)
    order: dict[str, int] = {}
    for m in modes:
        order.setdefault(m["name"], len(order))
    for name, k in order.items():  # one bar per mode: its level at both ends of each span, NaN between
        t, v = [], []
        for m in modes:
            if m["name"] == name:
                t += [m["t0"], m["t1"], m["t1"]]
                v += [k, k, np.nan]
        path = f"plot/flight_mode/{entity_name(name)}"
        rec.log(lg.p(path), rr.SeriesLines(names=[f"{lg.label} {name}"], widths=[6.0],
                                           colors=[run_color(k)]), static=True)
        _scalars(rec, lg.p(path), np.array(t), np.array(v))
        lg._count(lg.p(path), len(t))
    for label in tel.missing() if hasattr(tel, "missing") else []:
        notes.append(f"not in this log: {label}")
    return modes


def flight_blueprint(runs: Sequence[str]):
    """The layout for flight logs without an aircraft (attitude, airspeed, altitude, servos, modes)."""
    import rerun.blueprint as rrb

    from .entities import TIMELINE

    runs = [entity_name(r) for r in runs] or ["run"]

    def each(*subs: str) -> list[str]:
        return [f"/{r}/{s}" for r in runs for s in subs]

    views = [
        rrb.TimeSeriesView(name="attitude: roll, pitch [deg]", origin="/", contents=each("plot/attitude/**")),
        rrb.TimeSeriesView(name="pitch rate q [deg/s]", origin="/", contents=each("plot/q/**")),
        rrb.TimeSeriesView(name="airspeed, ground speed [m/s]", origin="/", contents=each("plot/V/**")),
        rrb.TimeSeriesView(name="altitude: baro, GPS [m]", origin="/", contents=each("plot/altitude/**")),
        rrb.TimeSeriesView(name="angle of attack [deg]", origin="/", contents=each("plot/alpha/**")),
        rrb.TimeSeriesView(name="servo outputs [us]", origin="/", contents=each("plot/servo/**")),
        rrb.TimeSeriesView(name="elevator (normalized, deg), throttle", origin="/",
                           contents=each("plot/elevator/**", "plot/actuators/**")),
        rrb.TimeSeriesView(name="flight modes", origin="/", contents=each("plot/flight_mode/**")),
        rrb.TimeSeriesView(name="heading [deg]", origin="/", contents=each("plot/heading/**")),
    ]
    side = rrb.Vertical(rrb.TextDocumentView(name="log", origin="/", contents=each("info")),
                        rrb.TextLogView(name="events", origin="/", contents=each("events", "notes")),
                        row_shares=[2, 3])
    layout = rrb.Horizontal(rrb.Grid(*views, grid_columns=3), side, column_shares=[4, 1])
    return rrb.Blueprint(layout, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="paused"))


def log_side_box(log):
    """The log's box in the altitude-vs-distance view (:func:`~perchlink.viz.entities.side_box`: its flight
    and, when near, its scenario's ground), or None (no positions)."""
    if S.STATE_TOPIC not in log.topics:
        return None
    cols = log.arrays(S.STATE_TOPIC)
    if "x" not in cols or "z" not in cols or not len(cols["x"]):
        return None
    sc, _ = log_scenario(log)
    lo, hi, _ = side_box(np.asarray(cols["x"], float), -np.asarray(cols["z"], float),
                         sc.ground if sc is not None else None)
    return lo, hi


def log_run(rec: rr.RecordingStream, log, run: str, *, aircraft=None, index: int = 0, predictor=None,
            scale: float = 10.0, notes: Sequence[str] = (), side_exaggeration: float = SIDE_EXAGGERATION,
            side_extent=None) -> RunLogger:
    """Every topic of one read log into ``rec`` under ``/run`` (and, for a flight log perchlink did not
    make, its mapped flight channels: :func:`log_flight_channels`). The log's scenario attachment gives
    the perch, the ground and the air density drawn with it; ``side_exaggeration`` and ``side_extent``
    (lo, hi) draw the altitude-vs-distance view as the other runs of the recording do (one grid)."""
    sc, err = log_scenario(log)
    notes = notes if isinstance(notes, list) else list(notes)
    if err:
        notes.append(f"scenario attachment unreadable ({err}): its perch and ground are not drawn"
                     + ("; predictions use the default environment" if predictor is not None else ""))
    lg = RunLogger(rec, run, aircraft, index, predictor, scale, perch=sc.perch if sc is not None else None,
                   ground=sc.ground if sc is not None else None, environment=sc.environment if sc is not None else None,
                   side_exaggeration=side_exaggeration, side_extent=side_extent)
    lg.log_static()
    modes = log_flight_channels(lg, log, notes, aircraft) if is_flight_log(log) else []
    rec.log(lg.p("info"), rr.TextDocument(_text_document(log, run, notes, modes), media_type="text/markdown"),
            static=True)
    t0 = 0.0
    topics = log.topics
    if S.STATE_TOPIC in topics:
        cols = log.arrays(S.STATE_TOPIC)
        t0 = float(cols["t"][0]) if len(cols["t"]) else 0.0
        lg.log_state(cols)
    if S.COMMAND_TOPIC in topics:
        lg.log_commands(log.arrays(S.COMMAND_TOPIC))
    if S.EVENT_TOPIC in topics:
        ev = log.arrays(S.EVENT_TOPIC)
        n = len(ev["t"])
        kinds = ev.get("kind", np.array(["event"] * n, object))
        texts = ev.get("text", np.array([""] * n, object))
        lg.log_events(ev["t"], [str(k) for k in kinds], [str(x) for x in texts])
    for topic in topics:
        if topic in (S.STATE_TOPIC, S.COMMAND_TOPIC, S.EVENT_TOPIC):
            continue
        enc = {c.message_encoding for c in log.channels.values() if c.topic == topic}
        if enc != {"json"}:
            continue
        try:
            lg.log_topic(topic, log.arrays(topic))
        except Exception as e:  # noqa: BLE001 - one odd topic must not lose the flight
            lg.log_note(t0, f"topic {topic} not shown: {e}", "WARN")
    for w in [*notes, *log.warnings]:
        lg.log_note(t0, w, "WARN")
    lg.finish()
    return lg


def log_to_rerun(paths: str | os.PathLike | Sequence[str | os.PathLike], aircraft=None, save=None, *,
                 predict: bool = True, model=None, scale: float = 10.0, spawn: bool | None = None,
                 predict_hz: float = 2.0, quiet: bool = False) -> dict:
    """Convert MCAP logs to one rerun recording: saved to ``save`` (.rrd), else shown in a spawned
    viewer, else (no display) saved next to the first log. Returns a summary (JSON-able)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("no logs given")
    t_start = time.perf_counter()
    logs = [read_log(p) for p in paths]
    names = run_names(logs, paths)
    ac_given = _resolve_aircraft(aircraft)
    target = "file"
    if save is None:
        if spawn is None:
            spawn = viewer_available()
        if spawn:
            target = "viewer"
        else:
            save = default_save_path(paths)
            if not quiet:
                print(f"perchlink view: no display for a viewer here; saving the recording to {save} "
                      f"(open it with: rerun {save})", file=sys.stderr)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
    flights = [is_flight_log(lg) for lg in logs]
    workdir = tempfile.TemporaryDirectory(prefix="perchlink-view-")
    try:
        notes: list[list[str]] = [[] for _ in logs]
        acs = []
        for log, n in zip(logs, notes):  # before the layout: it needs their thrust
            flight = is_flight_log(log) and ac_given is None
            if flight:
                n.append("a flight log perchlink did not simulate: shown without an aircraft or predictions "
                         "(give --aircraft for them)")
            acs.append(ac_given or (None if flight else aircraft_from_log(log, n, workdir.name)))
        boxes = [b for b in map(log_side_box, logs) if b is not None]
        exaggeration = side_exaggeration(boxes)  # one for all runs: they overlay in one view, on one grid
        extent = (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)) if boxes else None
        thrust = [a.propulsion.max_thrust for a in acs if a is not None]
        bp = (flight_blueprint(names) if all(flights) and ac_given is None
              else default_blueprint(names, scale=scale, side_exaggeration=exaggeration,
                                     max_thrust=max(thrust) if thrust else None))
        if target == "viewer":
            rec.spawn(default_blueprint=bp)
        else:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            rec.save(str(save), default_blueprint=bp)
        rec.send_recording_name(" vs ".join(names))
        runs = []
        t_read = time.perf_counter() - t_start
        _log_runs(rec, logs, paths, names, runs, acs, notes, predict, model, predict_hz, scale, exaggeration, extent)
    finally:
        workdir.cleanup()
    rec.flush()
    rec.disconnect()
    return {"out": str(save) if target == "file" else "viewer", "runs": runs, "read_s": t_read,
            "side_exaggeration": exaggeration,
            "wall_s": time.perf_counter() - t_start}


def _log_runs(rec, logs, paths, names, runs, acs, notes_per_log, predict, model, predict_hz, scale,
              exaggeration=SIDE_EXAGGERATION, extent=None):
    from .predict import Predictor

    models: dict[str, object] = {}
    for i, (log, p, name, ac, notes) in enumerate(zip(logs, paths, names, acs, notes_per_log)):
        flight = ac is None
        predictor = None
        if predict and not flight:
            m = model
            if m is None:
                key = ac.sha256 + str(log.attachments.get("scenario.toml", b""))
                if key not in models:
                    models[key] = model_for_log(log, ac, notes)
                m = models[key]
            if m is not None:
                predictor = Predictor(m, predict_hz)
        t1 = time.perf_counter()
        lg = log_run(rec, log, name, aircraft=ac, index=i, predictor=predictor, scale=scale, notes=notes,
                     side_exaggeration=exaggeration, side_extent=extent)
        runs.append({"log": str(p), "run": name, "aircraft": ac.name if ac is not None else None,
                     "topics": dict(log.topics),
                     "entities": dict(lg.rows), "convert_s": time.perf_counter() - t1,
                     "trim_evaluations": predictor.evaluations if predictor else 0, "notes": notes,
                     "warnings": list(log.warnings)})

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
"""

from __future__ import annotations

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
from .entities import RunLogger, entity_name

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


def _shipped_aircraft_by_sha() -> dict[str, Path]:
    from .. import SIM_DIR

    out = {}
    for p in sorted((SIM_DIR / "aircraft").glob("*.toml")):
        out[hashlib.sha256(p.read_bytes()).hexdigest()] = p
    return out


def aircraft_from_log(log, notes: list[str], workdir: str | os.PathLike | None = None):
    """The aircraft a log was flown with: the shipped file with the same hash, else its attachment
    (written to ``workdir``, which must outlive the aircraft's use; airfoils from the shipped airfoil
    folder), else the shipped default (with a note)."""
    from .. import SIM_DIR
    from ..errors import InputError
    from ..geometry.aircraft import default_aircraft_path, load_aircraft

    text = log.attachments.get("aircraft.toml")
    sha = (log.metadata.get("perchlink") or {}).get("aircraft_sha256", "")
    if text is not None:
        sha = hashlib.sha256(text).hexdigest()
    shipped = _shipped_aircraft_by_sha()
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
    from ..simulation.scenario import load_scenario

    env = None
    text = log.attachments.get("scenario.toml")
    if text is not None:
        with tempfile.TemporaryDirectory(prefix="perchlink-view-") as d:
            f = Path(d) / "scenario.toml"
            f.write_bytes(text)
            try:
                env = load_scenario(f).environment
            except Exception as e:  # noqa: BLE001 - predictions are optional
                notes.append(f"scenario attachment unreadable ({e}); default environment for predictions")
    try:
        return load_model(aircraft.source or None, env=env, progress=True)
    except Exception as e:  # noqa: BLE001 - predictions are optional
        notes.append(f"no predictions: the flight model did not load ({type(e).__name__}: {e})")
        return None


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


def _text_document(log, run: str, notes: list[str]) -> str:
    meta = log.metadata.get("perchlink") or {}
    lines = [f"# {run}", "", f"log: `{log.path.name}` ({log.message_count} messages, {log.duration:.2f} s"
             + (", truncated" if log.truncated else "") + ")", ""]
    lines += [f"- **{k}**: {v}" for k, v in meta.items() if v]
    if log.topics:
        lines += ["", "| topic | messages |", "|---|---|"] + [f"| `{t}` | {n} |" for t, n in log.topics.items()]
    if notes or log.warnings:
        lines += ["", "## notes"] + [f"- {w}" for w in [*notes, *log.warnings]]
    return "\n".join(lines)


def log_run(rec: rr.RecordingStream, log, run: str, *, aircraft=None, index: int = 0, predictor=None,
            scale: float = 10.0, notes: Sequence[str] = ()) -> RunLogger:
    """Every topic of one read log into ``rec`` under ``/run``."""
    lg = RunLogger(rec, run, aircraft, index, predictor, scale)
    lg.log_static()
    rec.log(lg.p("info"), rr.TextDocument(_text_document(log, run, list(notes)), media_type="text/markdown"),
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
    bp = default_blueprint(names, scale=scale)
    if target == "viewer":
        rec.spawn(default_blueprint=bp)
    else:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save), default_blueprint=bp)
    rec.send_recording_name(" vs ".join(names))
    runs = []
    t_read = time.perf_counter() - t_start
    models: dict[str, object] = {}
    workdir = tempfile.TemporaryDirectory(prefix="perchlink-view-")
    try:
        _log_runs(rec, logs, paths, names, runs, models, workdir.name, ac_given, predict, model, predict_hz, scale)
    finally:
        workdir.cleanup()
    rec.flush()
    rec.disconnect()
    return {"out": str(save) if target == "file" else "viewer", "runs": runs, "read_s": t_read,
            "wall_s": time.perf_counter() - t_start}


def _log_runs(rec, logs, paths, names, runs, models, workdir, ac_given, predict, model, predict_hz, scale):
    from .predict import Predictor

    for i, (log, p, name) in enumerate(zip(logs, paths, names)):
        notes: list[str] = []
        ac = ac_given or aircraft_from_log(log, notes, workdir)
        predictor = None
        if predict:
            m = model
            if m is None:
                key = ac.sha256 + str(log.attachments.get("scenario.toml", b""))
                if key not in models:
                    models[key] = model_for_log(log, ac, notes)
                m = models[key]
            if m is not None:
                predictor = Predictor(m, predict_hz)
        t1 = time.perf_counter()
        lg = log_run(rec, log, name, aircraft=ac, index=i, predictor=predictor, scale=scale, notes=notes)
        runs.append({"log": str(p), "run": name, "aircraft": ac.name, "topics": dict(log.topics),
                     "entities": dict(lg.rows), "convert_s": time.perf_counter() - t1,
                     "trim_evaluations": predictor.evaluations if predictor else 0, "notes": notes,
                     "warnings": list(log.warnings)})

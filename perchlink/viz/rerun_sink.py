"""Live streaming of a run to rerun: a :class:`~perchlink.recording.recorder.Sink` for the Recorder.

::

    from perchlink.recording import Recorder
    from perchlink.viz.rerun_sink import RerunSink

    sink = RerunSink.live(model.aircraft, name="perch", model=model, scenario=sc)   # viewer, or a .rrd if no display
    with Recorder.mcap("perch.mcap", extra_sinks=[sink]) as rec:
        ...

The sink must not slow the loop: ``write`` only appends the payload to a buffer (about a
microsecond); every ``batch_rows`` messages, or ``batch_seconds`` of wall time, the buffer is handed
to a sender thread that converts it column-wise through the same code as ``perchlink view``
(:class:`perchlink.viz.entities.RunLogger`) and sends it with ``send_columns``, so a live recording
and a converted log hold the same entities. ``threaded=False`` sends on the caller's thread.
Predicted trims and poles need ``model=`` (a FlightModel); without it they are left out. ``scenario=``
(a Scenario) adds its perch and ground and gives the air density of the lift arrow.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from ..recording import schemas as S
from .blueprint import default_blueprint
from .entities import RunLogger, entity_name
from .view import APPLICATION_ID, viewer_available


def _columns(rows: list[dict]) -> dict[str, np.ndarray]:
    """Buffered payloads (with their log time under ``__t``) to column arrays, as the reader gives
    them (``t`` = log time, a payload field ``t`` becomes ``t_payload``)."""
    k0 = rows[0].keys()
    keys = list(k0)
    same = all(r.keys() == k0 for r in rows)
    out: dict[str, np.ndarray] = {}
    if same:
        try:  # all numbers: one 2-D array, one pass over the rows
            a = np.array([list(r.values()) for r in rows], dtype=float)
            out = {k: a[:, j] for j, k in enumerate(keys)}
        except (TypeError, ValueError):
            out = {}
    if not out:
        if not same:
            keys = list(dict.fromkeys(k for r in rows for k in r))
        for k in keys:
            vals = [r.get(k) for r in rows]
            try:
                out[k] = np.array([np.nan if v is None else v for v in vals], dtype=float)
            except (TypeError, ValueError):
                out[k] = np.array(vals, dtype=object)
    if "t" in out:
        out["t_payload"] = out.pop("t")
    out["t"] = out.pop("__t")
    return out


class RerunSink:
    """Streams recorded messages to a rerun recording (viewer or .rrd file), in batches."""

    def __init__(self, rec: rr.RecordingStream, aircraft=None, *, name: str = "run", model=None,
                 predict_hz: float = 2.0, batch_rows: int = 250, batch_seconds: float = 0.2, scale: float = 10.0,
                 target: str = "", threaded: bool = True, scenario=None):
        from .predict import Predictor

        self.rec = rec
        self.target = target
        sc = scenario  # perchlink.simulation.scenario.Scenario: its perch, ground and air are drawn
        self.run_logger = RunLogger(rec, name, aircraft, 0, Predictor(model, predict_hz) if model is not None
                                    else None, scale, perch=getattr(sc, "perch", None),
                                    ground=getattr(sc, "ground", None), environment=getattr(sc, "environment", None))
        self.batch_rows = int(batch_rows)
        self.batch_seconds = float(batch_seconds)
        self._buf: dict[str, list[dict]] = {}
        self._n = 0
        self._t_flush = time.perf_counter()
        self.raw_frames = 0
        self.flushes = 0
        self.flush_seconds = 0.0
        self._closed = False
        self._error: BaseException | None = None
        self.run_logger.log_static()
        self._queue: queue.Queue | None = None
        self._worker: threading.Thread | None = None
        if threaded:  # batches are converted and sent off the caller's thread
            self._queue = queue.Queue()
            self._worker = threading.Thread(target=self._work, name="perchlink-rerun-sink", daemon=True)
            self._worker.start()

    # ------------------------------------------------------------ constructors

    @classmethod
    def _stream(cls, name: str) -> rr.RecordingStream:
        return rr.RecordingStream(APPLICATION_ID, recording_id=f"{entity_name(name)}-{uuid.uuid4()}")

    @classmethod
    def save(cls, path: str | os.PathLike, aircraft=None, *, name: str | None = None, **kw) -> RerunSink:
        """A sink writing a .rrd file (with the default blueprint)."""
        path = Path(path)
        name = name or path.stem
        rec = cls._stream(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path), default_blueprint=default_blueprint(
            [name], scale=kw.get("scale", 10.0),
            max_thrust=aircraft.propulsion.max_thrust if aircraft is not None else None))
        rec.send_recording_name(name)
        return cls(rec, aircraft, name=name, target=str(path), **kw)

    @classmethod
    def live(cls, aircraft=None, *, name: str = "run", save_to: str | os.PathLike | None = None,
             quiet: bool = False, **kw) -> RerunSink:
        """A sink streaming to a viewer: spawned (or connected to, if one is running) when there is a
        display; otherwise the recording is saved to ``save_to`` (default ``NAME.rrd`` in the current
        folder, or ``$PERCHLINK_RERUN_SAVE``) and the place is printed."""
        if save_to is None and viewer_available() and not os.environ.get("PERCHLINK_RERUN_SAVE"):
            rec = cls._stream(name)
            try:
                rec.spawn(default_blueprint=default_blueprint(
                    [name], scale=kw.get("scale", 10.0),
                    max_thrust=aircraft.propulsion.max_thrust if aircraft is not None else None))
                rec.send_recording_name(name)
                if not quiet:
                    print(f"rerun: streaming '{name}' to a viewer", file=sys.stderr)
                return cls(rec, aircraft, name=name, target="viewer", **kw)
            except Exception as e:  # noqa: BLE001 - no viewer after all: fall back to a file
                if not quiet:
                    print(f"rerun: could not start a viewer ({e}); saving to a file instead", file=sys.stderr)
        path = Path(save_to or os.environ.get("PERCHLINK_RERUN_SAVE") or f"{entity_name(name)}.rrd")
        sink = cls.save(path, aircraft, name=name, **kw)
        if not quiet:
            print(f"rerun: no viewer here (no display); saving the live recording to {path} "
                  f"(open it with: rerun {path})", file=sys.stderr)
        return sink

    # ------------------------------------------------------------ Sink protocol

    def write(self, topic: str, t: float, payload: dict, schema_name: str | None) -> None:
        if self._closed:
            return
        p = dict(payload)
        p["__t"] = t
        self._buf.setdefault(topic, []).append(p)
        self._n += 1
        if self._n >= self.batch_rows or ((self._n & 31) == 0
                                          and time.perf_counter() - self._t_flush >= self.batch_seconds):
            self.flush()

    def write_raw(self, topic: str, t: float, data: bytes) -> None:
        self.raw_frames += 1  # wire frames are not shown; their decoded topics are

    def flush(self) -> None:
        """Hand what is buffered to the sender (the worker thread, or this thread if not threaded)."""
        buf, self._buf, self._n = self._buf, {}, 0
        self._t_flush = time.perf_counter()
        if not buf:
            return
        if self._queue is not None:
            self._queue.put(buf)
        else:
            self._send(buf)

    def _work(self) -> None:
        while True:
            buf = self._queue.get()
            if buf is None:
                return
            if self._error is not None:
                continue  # keep draining; the first error is raised by close()
            try:
                self._send(buf)
            except BaseException as e:  # noqa: BLE001 - reported by close()
                self._error = e

    def _send(self, buf: dict[str, list[dict]]) -> None:
        """One batch, column-wise, to the recording."""
        t0 = time.perf_counter()
        lg = self.run_logger
        for topic, rows in buf.items():
            cols = _columns(rows)
            if topic == S.STATE_TOPIC:
                lg.log_state(cols)
            elif topic == S.COMMAND_TOPIC:
                lg.log_commands(cols)
            elif topic == S.EVENT_TOPIC:
                n = len(cols["t"])
                kinds = cols.get("kind", np.array(["event"] * n, object))
                texts = cols.get("text", np.array([""] * n, object))
                lg.log_events(cols["t"], [str(k) for k in kinds], [str(x) for x in texts])
            else:
                lg.log_topic(topic, cols)
        self.flushes += 1
        self.flush_seconds += time.perf_counter() - t0

    def log_identified_poles(self, t: float, modes) -> None:
        """Poles identified from the flight (see :func:`perchlink.viz.entities.log_identified_poles`)."""
        from .entities import log_identified_poles

        log_identified_poles(self, t, modes)

    def close(self) -> None:
        """Send the rest, wait for the sender, finish the recording (raises the sender's error, if any)."""
        if self._closed:
            return
        self.flush()
        self._closed = True
        if self._worker is not None:
            self._queue.put(None)
            self._worker.join()
        if self._error is None:
            self.run_logger.finish()
        self.rec.flush()
        self.rec.disconnect()
        if self._error is not None:
            raise self._error

    @property
    def rows(self) -> dict[str, int]:
        """Rows sent so far per entity path."""
        return dict(self.run_logger.rows)

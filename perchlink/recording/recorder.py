"""The recording path every run uses: one :class:`Recorder` that fans out to sinks.

::

    from perchlink.recording import Recorder

    with Recorder.mcap("run.mcap", metadata={"perchlink": {"seed": "42"}},
                       attachments={"aircraft.toml": text}) as rec:
        rec.state(t, {"u": 12.0, "w": 0.4, "theta": 0.03, ...})
        rec.command(t, {"iota": 0.1})
        rec.event(t, "phase", "perch manoeuvre starts", phase="pitch_up")
        rec.mavlink(t, msg, "out")          # a packed pymavlink message (raw = msg.get_msgbuf())

Times are simulation times in seconds (>= 0). Payloads are flat dicts of numbers (numpy scalars
are fine); NaN and infinities are recorded as null.

With a Foxglove layer (``Recorder.mcap(..., aircraft=ac)`` makes one unless ``foxglove=False``), every
state record and event also gives the Foxglove topics (:mod:`perchlink.recording.foxglove`: frame
transforms, the aircraft scene, the cg pose, the events log), sent to the sinks that take them (MCAP).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable
from typing import Any, Protocol, runtime_checkable

from . import schemas as S


@runtime_checkable
class Sink(Protocol):
    """Where a :class:`Recorder` sends messages. Implementations: :class:`McapSink` (and a rerun sink).

    ``write`` gets a JSON-able dict that already carries ``_seq`` (and ``_dir`` on MAVLink topics);
    ``schema_name`` names a schema in :mod:`perchlink.recording.schemas` (None: infer one).
    ``write_raw`` gets bytes (the MAVLink wire frames on ``/mavlink/raw/out`` and ``/mavlink/raw/in``).
    """

    def write(self, topic: str, t: float, payload: dict, schema_name: str | None) -> None: ...

    def write_raw(self, topic: str, t: float, data: bytes) -> None: ...

    def close(self) -> None: ...


class Recorder:
    """Fans every recorded message out to ``sinks`` (one sink or an iterable of sinks).

    Thread-safe: the physics loop and a MAVLink receive thread may both record.
    """

    def __init__(self, sinks: Sink | Iterable[Sink], *, foxglove=None):
        #: the :class:`~perchlink.recording.foxglove.FoxgloveLayer` deriving the Foxglove topics (or None)
        self.foxglove = foxglove
        #: drop messages on /foxglove/* topics passed to :meth:`message` (a copy of another log's, e.g.
        #: a model replay's) -- set by ``Recorder.mcap(..., foxglove=False)``
        self.drop_foxglove = False
        if isinstance(sinks, Sink) and not isinstance(sinks, (list, tuple)):
            sinks = [sinks]
        self.sinks: list[Sink] = list(sinks)
        self._seq: dict[str, int] = {}
        self._mav: dict[type, S.MavlinkType] = {}
        self._mav_topics: dict[tuple[type, int, int], tuple] = {}  # (class, system, component) -> (type, topic)
        self._lock = threading.Lock()
        self.events: list[dict] = []
        #: MAVLink messages not recorded as decoded topics (unknown ids, bad data), by name.
        self.skipped: dict[str, int] = {}
        self._t_last = 0.0
        self._closed = False

    @classmethod
    def mcap(cls, path: str | os.PathLike, *, metadata: dict[str, dict[str, Any]] | None = None,
             attachments: dict[str, bytes | str] | None = None, flush_interval_s: float | None = 1.0,
             extra_sinks: Iterable[Sink] = (), aircraft=None, foxglove=None) -> Recorder:
        """A recorder writing to a new MCAP file (and to ``extra_sinks``).

        ``foxglove``: the Foxglove topics (True / False / a FoxgloveLayer; None: on unless the process
        turned them off, :func:`perchlink.recording.foxglove.set_default_enabled`), drawing ``aircraft``
        (an :class:`~perchlink.geometry.aircraft.Aircraft`; None: a shipped aircraft file among the
        ``attachments``, else the body pose and events only)."""
        from .foxglove import make_layer
        from .mcap_sink import McapSink

        layer = make_layer(foxglove, aircraft, attachments)
        if layer is not None:
            metadata = {**(metadata or {}), "perchlink.foxglove": layer.metadata()}
        sink = McapSink(path, metadata=metadata, attachments=attachments, flush_interval_s=flush_interval_s)
        rec = cls([sink, *extra_sinks], foxglove=layer)
        rec.drop_foxglove = layer is None
        return rec

    # ------------------------------------------------------------ typed topics

    def _next(self, topic: str) -> int:
        n = self._seq.get(topic, 0)
        self._seq[topic] = n + 1
        return n

    def message(self, topic: str, t: float, payload: dict, schema_name: str | None = None) -> None:
        """A JSON message on any topic. The schema is inferred from the first payload unless
        ``schema_name`` names a registered one (:func:`perchlink.recording.schemas.register`)."""
        if self.drop_foxglove and topic.startswith("/foxglove/"):
            return
        p = dict(payload)
        with self._lock:
            p["_seq"] = self._next(topic)
            self._t_last = t
            for s in self.sinks:
                s.write(topic, t, p, schema_name)

    def state(self, t: float, payload: dict) -> None:
        """``/sim/state``: one message per physics step (keys: t, u, w, q, theta, x, z, V, alpha,
        gamma, <actuator>_cmd and <actuator>, fx, fz, my, mass, x_cg, z_cg, iy, ...; SI, radians)."""
        self.message(S.STATE_TOPIC, t, payload, S.SCHEMA_STATE)
        fg = self.foxglove
        if fg is not None and t >= fg.next_t:  # most records fall between two Foxglove samples
            with self._lock:
                self._write_foxglove(t, self.foxglove.from_state(t, payload))

    def _write_foxglove(self, t: float, msgs) -> None:
        """Foxglove messages (topic, schema, payload) to the sinks that take them (lock held). They
        carry no ``_seq`` (Foxglove's schemas do not have it); the MCAP sequence counts them all the same."""
        for topic, schema, p in msgs:
            self._next(topic)
            for s in self.sinks:
                if getattr(s, "takes_foxglove", False):
                    s.write(topic, t, p, schema)

    def command(self, t: float, payload: dict) -> None:
        """``/sim/command``: actuator commands as they reach the simulator (radians, throttle 0..1)."""
        self.message(S.COMMAND_TOPIC, t, payload, S.SCHEMA_COMMAND)

    def event(self, t: float, kind: str, text: str, **fields: Any) -> None:
        """``/sim/event``: something that happened once. Also listed in the ``perchlink.summary``
        metadata record at close."""
        p = {"kind": str(kind), "text": str(text)}
        p.update(fields)
        self.message(S.EVENT_TOPIC, t, p, S.SCHEMA_EVENT)
        if self.foxglove is not None:
            with self._lock:
                self._write_foxglove(t, [self.foxglove.event(t, kind, text)])
        ev = {"t": t}
        ev.update(p)
        self.events.append(ev)

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        """An extra metadata record, for sinks that keep metadata (MCAP)."""
        with self._lock:
            for s in self.sinks:
                add = getattr(s, "add_metadata", None)
                if add is not None:
                    add(name, data)

    # ------------------------------------------------------------ MAVLink

    def mavlink(self, t: float, msg: Any, direction: str = "out", raw: bytes | None = None) -> None:
        """A MAVLink message sent (``"out"``) or received (``"in"``).

        ``msg`` is a pymavlink ``MAVLink_message`` (packed or decoded, so that its header holds the
        source system and component); ``raw`` is its wire frame (default ``msg.get_msgbuf()``).
        Decoded to ``/mavlink/<sysid>/<compid>/<MSGNAME>`` and the frame to ``/mavlink/raw/<direction>``.
        Unknown message ids are kept raw only (counted in :attr:`skipped`).
        """
        if direction not in S.RAW_TOPICS:
            raise ValueError(f"direction must be 'out' or 'in', got {direction!r}")
        if raw is None:
            raw = msg.get_msgbuf()
            if not raw:
                raise ValueError(f"{msg.get_type()}: message was never packed; pack it or pass raw=")
        raw = bytes(raw)
        cls = type(msg)
        key = (cls, msg.get_srcSystem(), msg.get_srcComponent())
        got = self._mav_topics.get(key)
        if got is None:
            info = self._mav.get(cls)
            if info is None and cls not in self._mav:
                info = self._mav[cls] = S.mavlink_type(cls)
            got = self._mav_topics[key] = (info, None if info is None else f"/mavlink/{key[1]}/{key[2]}/{info.name}")
        info, topic = got
        raw_topic = S.RAW_TOPICS[direction]
        with self._lock:
            self._t_last = t
            if info is None:
                name = msg.get_type()
                self.skipped[name] = self.skipped.get(name, 0) + 1
                if name == "BAD_DATA":
                    return
                for s in self.sinks:
                    s.write_raw(raw_topic, t, raw)
                return
            p = info.payload(msg)
            p["_seq"] = self._next(topic)
            p["_dir"] = direction
            for s in self.sinks:
                both = getattr(s, "write_mavlink", None)  # the decoded message and its frame in one call (MCAP)
                if both is not None:
                    both(topic, t, p, info.schema_name, raw_topic, raw)
                else:
                    s.write(topic, t, p, info.schema_name)
                    s.write_raw(raw_topic, t, raw)

    def mavlink_send_hook(self, clock: Callable[[], float]) -> Callable[..., None]:
        """A callback for ``MAVLink.set_send_callback`` that records every message sent, stamped
        with ``clock()`` (the simulation time)::

            mav.set_send_callback(rec.mavlink_send_hook(lambda: sim.t))
        """

        def hook(msg: Any, *args: Any, **kwargs: Any) -> None:
            self.mavlink(clock(), msg, "out")

        return hook

    # ------------------------------------------------------------ lifetime

    def counts(self) -> dict[str, int]:
        """JSON messages recorded so far, per topic (the raw frame channels are not included)."""
        return dict(self._seq)

    def close(self) -> None:
        """Close every sink (each is tried even if another fails). Idempotent."""
        if self._closed:
            return
        self._closed = True
        first: BaseException | None = None
        for s in self.sinks:
            try:
                s.close()
            except Exception as e:  # noqa: BLE001 - re-raised below
                first = first or e
        if first is not None:
            raise first

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc is not None and not self._closed:
            try:
                self.event(self._t_last, "error", f"{exc_type.__name__}: {exc}")
            except Exception:  # noqa: BLE001 - never mask the original exception
                pass
        self.close()

"""The MCAP sink: one file per run, readable by Foxglove, PlotJuggler and :func:`read_log`.

Crash safety: the sink closes the current chunk and flushes the file at least once per
``flush_interval_s`` of simulation (log) time and of wall time (the latter also from a small
background thread, so an idle writer does not sit on unflushed data). A process killed with SIGKILL
therefore loses at most the last interval; :func:`perchlink.recording.read_log` reads the rest of
the unfinished file.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from . import schemas as S
from .mcap_bulk import ChunkWriter

_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": "none", None: "none"}

_MEDIA = {".toml": "application/toml", ".json": "application/json", ".yaml": "application/yaml",
          ".yml": "application/yaml", ".txt": "text/plain", ".csv": "text/csv", ".md": "text/markdown",
          ".xml": "application/xml", ".parm": "text/plain", ".param": "text/plain"}


def _media_type(name: str, data: bytes) -> str:
    ext = os.path.splitext(name)[1].lower()
    if ext in _MEDIA:
        return _MEDIA[ext]
    try:
        data.decode("utf-8")
        return "text/plain"
    except UnicodeDecodeError:
        return "application/octet-stream"


def _str_map(name: str, data: dict) -> dict[str, str]:
    if not isinstance(data, dict):
        raise TypeError(f"metadata '{name}' must be a dict of str -> str, got {type(data).__name__}")
    out = {}
    for k, v in data.items():
        out[str(k)] = v if isinstance(v, str) else json.dumps(v) if isinstance(v, (dict, list)) else str(v)
    return out


class _Chan:
    __slots__ = ("id", "count")

    def __init__(self, cid: int):
        self.id = cid
        self.count = 0


class McapSink:
    """Writes every topic of a :class:`~perchlink.recording.Recorder` to one MCAP file.

    ``metadata``: name -> {key: value} records (values are converted to str; dicts and lists to
    JSON); a ``perchlink`` record always exists and holds at least the perchlink version.
    ``attachments``: name -> bytes or str (e.g. the aircraft and scenario file texts).
    ``flush_interval_s``: the longest stretch of log time or wall time that may sit in memory
    (None: flush only when a chunk reaches ``chunk_size`` bytes, i.e. no crash safety).
    ``level``: the zstd level (None: 3, zstandard's default).
    ``on_close``: callables ``f(sink)`` run first thing in :meth:`close`, while the sink still writes
    (an import adds its Foxglove topics there, derived from what it wrote). An importer that holds
    what it wrote in memory may set :attr:`written` to an object that reads like
    :class:`~perchlink.recording.reader.Log` for it (``topics``, ``arrays(topic)``, ``events``), so
    that those hooks need not read the file back.
    """

    #: The Recorder sends this sink its Foxglove topics (:mod:`perchlink.recording.foxglove`).
    takes_foxglove = True

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        metadata: dict[str, dict[str, Any]] | None = None,
        attachments: dict[str, bytes | str] | None = None,
        flush_interval_s: float | None = 1.0,
        chunk_size: int = 1 << 20,
        compression: str | None = "zstd",
        flush_thread: bool = True,
        level: int | None = None,
        on_close=(),
    ):
        self.on_close = list(on_close)
        #: what was written, as a Log reads it back (set by an importer; None: read the file)
        self.written = None
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none, got {compression!r}")
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._w = ChunkWriter(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression], level=level)
        self._w.start(profile="", library=f"perchlink/{__version__}")
        self._lock = threading.Lock()
        self._schema_ids: dict[str, int] = {}
        self._chans: dict[str, _Chan] = {}
        self._events: list[dict] = []
        self._t_first: int | None = None
        self._t_last = 0
        self._closed = False
        self._flush_ns = None if flush_interval_s is None else int(flush_interval_s * 1e9)
        self._chunk_size = int(chunk_size)
        self._rows: list[tuple] = []  # messages not yet in a chunk: (channel id, sequence, log ns, publish ns, data)
        self._rows_size = 0
        self._pending = False
        self._last_flush_log = 0
        self._last_flush_wall = time.monotonic_ns()

        meta = {k: _str_map(k, v) for k, v in (metadata or {}).items()}
        base = meta.setdefault("perchlink", {})
        base.setdefault("version", __version__)
        base.setdefault("recording_format", "1")
        base.setdefault("created_utc", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        for name, data in meta.items():
            self._w.add_metadata(name, data)
        now = time.time_ns()
        for name, data in (attachments or {}).items():
            blob = data.encode() if isinstance(data, str) else bytes(data)
            self._w.add_attachment(create_time=now, log_time=0, name=str(name),
                                   media_type=_media_type(str(name), blob), data=blob)
        self._w.flush()
        self._stop = threading.Event()
        self._thread = None
        if flush_thread and self._flush_ns:
            self._thread = threading.Thread(target=self._flush_loop, name="perchlink-mcap-flush", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------ channels

    def _schema_id(self, name: str, sample: dict | None) -> int:
        sid = self._schema_ids.get(name)
        if sid is None:
            schema = S.get(name)
            if schema is None:
                schema = S.infer_schema(name, sample or {})
                S.register(name, schema)
            sid = self._w.register_schema(name=name, encoding="jsonschema", data=S.schema_bytes(schema))
            self._schema_ids[name] = sid
        return sid

    def add_schema(self, name: str, data: bytes) -> None:
        """Write the JSON Schema ``name`` from its encoded bytes now (a bulk import that has them at
        hand), unless one of that name is written already; channels of that schema name then use it."""
        with self._lock:
            if name not in self._schema_ids:
                self._schema_ids[name] = self._w.register_schema(name=name, encoding="jsonschema", data=data)

    def _json_channel(self, topic: str, schema_name: str | None, sample: dict) -> _Chan:
        name = schema_name or S.schema_name_for_topic(topic)
        sid = self._schema_id(name, sample)
        ch = self._chans[topic] = _Chan(self._w.register_channel(topic=topic, message_encoding="json",
                                                                 schema_id=sid))
        return ch

    def _raw_channel(self, topic: str, encoding: str, metadata: dict[str, str] | None) -> _Chan:
        sid = self._schema_ids.get(S.RAW_SCHEMA_NAME)
        if sid is None:
            sid = self._w.register_schema(name=S.RAW_SCHEMA_NAME, encoding=S.RAW_SCHEMA_ENCODING,
                                          data=S.RAW_SCHEMA_TEXT)
            self._schema_ids[S.RAW_SCHEMA_NAME] = sid
        md = dict(metadata or {})
        if topic.startswith("/mavlink/raw/"):
            md.setdefault("direction", topic.rsplit("/", 1)[-1])
        md.setdefault("dialect", "ardupilotmega")
        ch = self._chans[topic] = _Chan(self._w.register_channel(topic=topic, message_encoding=encoding,
                                                                 schema_id=sid, metadata=md))
        return ch

    # ------------------------------------------------------------ writing

    def write(self, topic: str, t: float, payload: dict, schema_name: str | None = None, *,
              publish_ns: int | None = None) -> None:
        """One JSON message. ``t`` = log time in s (>= 0); ``payload['_seq']``, when present, is the
        MCAP sequence number (otherwise a per-topic counter). ``payload`` may also be the message
        already JSON-encoded (bytes: the Foxglove topics), then with a registered ``schema_name``."""
        if isinstance(payload, bytes):
            data, payload = payload, {}
        else:
            data = S.dumps(payload)
        with self._lock:
            ch = self._chans.get(topic)
            if ch is None:
                ch = self._json_channel(topic, schema_name, payload)
            self._add(ch, t, data, payload.get("_seq"), publish_ns)
            if topic == S.EVENT_TOPIC:
                ev = {"t": t}
                ev.update(payload)
                ev.pop("_seq", None)
                self._events.append(ev)

    def write_raw(self, topic: str, t: float, data: bytes, *, encoding: str = S.RAW_ENCODING,
                  metadata: dict[str, str] | None = None, publish_ns: int | None = None) -> None:
        """One binary message (e.g. a MAVLink wire frame on /mavlink/raw/out or /mavlink/raw/in)."""
        with self._lock:
            ch = self._chans.get(topic)
            if ch is None:
                ch = self._raw_channel(topic, encoding, metadata)
            self._add(ch, t, bytes(data), None, publish_ns)

    def write_mavlink(self, topic: str, t: float, payload: dict, schema_name: str | None, raw_topic: str,
                      raw: bytes) -> None:
        """One MAVLink message as the Recorder writes it: its decoded JSON on ``topic`` and its wire frame on
        ``raw_topic``, one after the other (as :meth:`write` then :meth:`write_raw`, under one lock, one
        publish time)."""
        data = S.dumps(payload)
        with self._lock:
            chans = self._chans
            ch = chans.get(topic)
            if ch is None:
                ch = self._json_channel(topic, schema_name, payload)
            rch = chans.get(raw_topic)
            if rch is None:
                rch = self._raw_channel(raw_topic, S.RAW_ENCODING, None)
            wall = time.time_ns()
            self._add(ch, t, data, payload.get("_seq"), wall)
            self._add(rch, t, raw, None, wall)

    def write_encoded(self, channels: list[tuple[str, str]], which: np.ndarray, seqs: np.ndarray,
                      log_ns: np.ndarray, datas: list[bytes]) -> None:
        """Many already JSON-encoded messages at once (a bulk import), written in the order given:
        ``channels`` = [(topic, schema name)], message i on ``channels[which[i]]`` with sequence
        number ``seqs[i]``, log time ``log_ns[i]`` (ns, also the publish time) and data ``datas[i]``."""
        if len(datas) != len(which) or len(datas) != len(seqs) or len(datas) != len(log_ns):
            raise ValueError("write_encoded: which, seqs, log_ns and datas must have one entry per message")
        if not len(datas):
            return
        log_ns = np.asarray(log_ns, dtype=np.uint64)
        which = np.asarray(which)
        with self._lock:
            if self._closed:
                raise ValueError(f"{self.path}: the recording is closed")
            ids = np.empty(len(channels), np.uint16)
            for i, (topic, schema_name) in enumerate(channels):
                ch = self._chans.get(topic)
                if ch is None:
                    ch = self._json_channel(topic, schema_name, {})
                ids[i] = ch.id
            counts = np.bincount(which, minlength=len(channels))
            for i, (topic, _s) in enumerate(channels):
                self._chans[topic].count += int(counts[i])
            # without a flush interval (no crash safety asked for) the chunks are left compressing on
            # worker threads while the caller goes on; they are written by the next chunk or the close
            crash_safe = self._flush_ns is not None
            self._commit()  # the messages written before these, first
            self._w.add_messages(ids[which], seqs, log_ns, log_ns, datas, wait=crash_safe)
            t0, t1 = int(log_ns.min()), int(log_ns.max())
            if self._t_first is None:
                self._t_first = t0
                self._last_flush_log = t0
            self._t_last = max(self._t_last, t1)
            if crash_safe:
                self._flush_locked(t1)

    def _add(self, ch: _Chan, t: float, data: bytes, seq: int | None, publish_ns: int | None) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the recording is closed")
        ns = int(t * 1e9 + 0.5)
        if ns < 0 or t != t:
            raise ValueError(f"log time must be >= 0 s, got {t}")
        wall = time.time_ns() if publish_ns is None else publish_ns
        if seq is None:
            seq = ch.count
        ch.count += 1
        # the message waits in the block (one tuple); the block is encoded at once (ChunkWriter.add_messages:
        # record headers packed with numpy, one join and one compression per chunk) when it reaches a chunk's
        # size or at the flush interval: the same chunks, and the same crash safety, as message by message
        self._rows.append((ch.id, seq, ns, wall, data))
        self._rows_size += 31 + len(data)
        if self._t_first is None:
            self._t_first = ns
            self._last_flush_log = ns
        if ns > self._t_last:
            self._t_last = ns
        self._pending = True
        f = self._flush_ns
        if f is not None and (ns - self._last_flush_log >= f
                              or time.monotonic_ns() - self._last_flush_wall >= f):
            self._flush_locked(ns)
        elif self._rows_size >= self._chunk_size:
            self._commit()

    def _commit(self) -> None:
        """The block of messages waiting (:meth:`_add`) into the file as chunk(s)."""
        rows = self._rows
        if not rows:
            return
        self._rows, self._rows_size = [], 0
        cid, seq, lt, pt, datas = zip(*rows)
        self._w.add_messages(np.array(cid, np.uint16), np.array(seq, np.uint32), np.array(lt, np.uint64),
                             np.array(pt, np.uint64), datas)

    def _flush_locked(self, ns: int | None = None) -> None:
        self._commit()
        self._w.flush()
        self._pending = False
        self._last_flush_wall = time.monotonic_ns()
        self._last_flush_log = self._t_last if ns is None else ns

    def flush(self) -> None:
        """Close the current chunk and push everything to the operating system now."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_loop(self) -> None:
        period = self._flush_ns / 1e9 / 4
        while not self._stop.wait(period):
            with self._lock:
                if (not self._closed and self._pending
                        and time.monotonic_ns() - self._last_flush_wall >= self._flush_ns):
                    self._flush_locked()

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """One more metadata record (e.g. parameters learnt during the run)."""
        with self._lock:
            self._w.add_metadata(name, _str_map(name, data))

    def add_attachment(self, name: str, data: bytes | str) -> None:
        blob = data.encode() if isinstance(data, str) else bytes(data)
        with self._lock:
            self._w.add_attachment(create_time=time.time_ns(), log_time=self._t_last, name=name,
                                   media_type=_media_type(name, blob), data=blob)

    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {k: c.count for k, c in self._chans.items()}

    def close(self) -> None:
        """Write the ``perchlink.summary`` metadata record, the MCAP summary and index, and close."""
        if self._closed:
            return
        hooks, self.on_close = self.on_close, []
        try:
            for f in hooks:
                f(self)
        finally:
            self._close()

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with self._lock:
            t0 = (self._t_first or 0) / 1e9
            summary = {
                "message_counts": json.dumps(self.counts()),
                "events": json.dumps(S._finite(self._events), default=str),
                "t_start": repr(t0),
                "t_end": repr(self._t_last / 1e9),
                "duration": repr(max(self._t_last / 1e9 - t0, 0.0)),
                "closed_cleanly": "true",
            }
            try:
                self._w.add_metadata("perchlink.summary", summary)
                self._commit()  # (after the summary record, where the open chunk always went)
                self._w.finish()
            finally:
                self._closed = True
                self._file.close()

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

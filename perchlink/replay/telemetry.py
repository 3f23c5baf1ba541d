"""Telemetry replay: a recording re-emitted as a live MAVLink stream, with the recorded timing.

::

    from perchlink.replay import TelemetryReplay

    TelemetryReplay("flight.mcap", out="udpout:127.0.0.1:14550", speed=1.0).run()

    for f in TelemetryReplay("flight.tlog", out=None, start=10, end=20).frames():   # no sockets
        print(f.t, f.name, len(f.data))

Recorded raw frames go out byte for byte (original system/component ids, sequence numbers,
MAVLink 1 or 2, signatures); decoded-only messages are re-packed as MAVLink 2 (see
:mod:`perchlink.replay.source`). The frame with log time ``t`` leaves at
``wall0 + (t - t0) / speed``: the schedule is absolute, so lateness never accumulates.

Heartbeats: whenever more than 1 s of log time would pass without a heartbeat from the recorded
vehicle, one is synthesized 1 s after the previous one, with the vehicle's ids and the content of
its most recent recorded heartbeat (type, autopilot, modes, status). The start of the replay (and
every seek or loop) counts as a heartbeat 1 s earlier, so a replay that does not begin with a
heartbeat begins with a synthesized one. While paused, a synthesized heartbeat goes out once a
wall-clock second, so ground stations stay connected.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from bisect import bisect_left, bisect_right
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, TextIO

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's mavutil is imported anywhere

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from ..errors import InputError  # noqa: E402
from .source import HEARTBEAT_ID, MAGIC_V2, ReplaySource, load_source, msg_name  # noqa: E402

DEFAULT_OUT = "udpout:127.0.0.1:14550"
HEARTBEAT_INTERVAL = 1.0
_OUT_SCHEMES = ("udpout:", "udpin:", "udp:", "udpbcast:", "tcp:", "tcpin:")
#: The speed ladder of the interactive '+' and '-' commands (0 = as fast as possible).
SPEEDS = (0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 0.0)
_SPIN_S = 0.0004  # the last stretch before a send is waited out by spinning (sleep overshoots)


@dataclass(frozen=True)
class ReplayFrame:
    """One frame of the replay, in order: log time (s), wire bytes and header fields."""

    t: float
    data: bytes
    msgid: int
    sysid: int
    compid: int
    synthesized: bool = False  # a heartbeat the replay added
    repacked: bool = False  # re-packed from a decoded-only message

    @property
    def name(self) -> str:
        return msg_name(self.msgid)


@dataclass
class ReplayStats:
    """What a :meth:`TelemetryReplay.run` did."""

    sent: int = 0
    synthesized: int = 0
    loops: int = 0
    wall_s: float = 0.0
    log_start: float = 0.0
    log_end: float = 0.0
    #: Largest and mean delay of a send after its scheduled wall time (s; speed > 0 only).
    max_late_s: float = 0.0
    mean_late_s: float = 0.0
    quit: bool = False
    by_name: dict[str, int] = field(default_factory=dict)
    not_resendable: dict[str, tuple[int, str]] = field(default_factory=dict)
    excluded: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"sent": self.sent, "synthesized_heartbeats": self.synthesized, "loops": self.loops,
                "wall_s": self.wall_s, "log_start_s": self.log_start, "log_end_s": self.log_end,
                "max_late_ms": self.max_late_s * 1e3, "mean_late_ms": self.mean_late_s * 1e3, "quit": self.quit,
                "by_name": dict(self.by_name),
                "not_resendable": {k: {"count": c, "reason": r} for k, (c, r) in self.not_resendable.items()},
                "excluded": dict(self.excluded), "warnings": list(self.warnings)}


def parse_speed(text: str | float) -> float:
    """'max' or '0' -> 0.0 (as fast as possible); otherwise a positive factor."""
    if isinstance(text, str) and text.strip().lower() in ("max", "inf", "fast"):
        return 0.0
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise InputError(f"speed '{text}' is not a number or 'max'") from None
    if v != v or v < 0 or v == float("inf"):
        raise InputError(f"speed must be >= 0 (0 or 'max': as fast as possible), got {text}")
    return v


def _next_speed(speed: float, faster: bool) -> float:
    """The next rung of :data:`SPEEDS` above (faster) or below (slower) ``speed``; 0 is the top."""
    if faster:
        return 0.0 if speed == 0 else min((s for s in SPEEDS if s > speed), default=0.0)
    if speed == 0:
        return SPEEDS[-2]
    return max((s for s in SPEEDS if 0 < s < speed), default=speed)


class _Cursor:
    """Walks the source frames [i, i1) and inserts synthesized heartbeats where they are due."""

    def __init__(self, src: ReplaySource, i0: int, i1: int, t_begin: float, heartbeat: bool):
        self.src = src
        self.i, self.i1 = i0, i1
        v = src.vehicle
        self.vehicle = (v.sysid, v.compid) if (heartbeat and v is not None) else None
        self.last_hb = t_begin - HEARTBEAT_INTERVAL
        self.seq = 0
        self._mav = mavlink.MAVLink(None, srcSystem=v.sysid, srcComponent=v.compid) if self.vehicle else None

    def synth(self, t: float) -> ReplayFrame:
        hb = self.src.heartbeat_at(t)
        self._mav.seq = self.seq
        data = hb.message().pack(self._mav)
        self.seq = (self.seq + 1) % 256
        return ReplayFrame(t, data, HEARTBEAT_ID, self.vehicle[0], self.vehicle[1], synthesized=True)

    def peek_t(self) -> float | None:
        return self.src.t[self.i] if self.i < self.i1 else None

    def next(self) -> ReplayFrame | None:
        src = self.src
        tn = src.t[self.i] if self.i < self.i1 else None
        if tn is None:
            return None
        if self.vehicle is not None and tn - self.last_hb > HEARTBEAT_INTERVAL + 1e-9:
            self.last_hb += HEARTBEAT_INTERVAL
            return self.synth(self.last_hb)
        k = self.i
        self.i += 1
        data = src.frame(k)
        f = ReplayFrame(tn, data, src.msgid[k], src.sysid[k], src.compid[k], repacked=bool(src.repacked[k]))
        if self.vehicle is not None and (f.sysid, f.compid) == self.vehicle:
            self.seq = (data[4 if data[0] == MAGIC_V2 else 2] + 1) % 256
            if f.msgid == HEARTBEAT_ID:
                self.last_hb = tn
        return f


class TelemetryReplay:
    """Replays the MAVLink stream of ``source`` (a path, or a :class:`ReplaySource`).

    ``out``: one connection string or a list (``udpout:HOST:PORT``, ``udpin:``, ``tcp:``, ``tcpin:``;
    None: no sockets). ``speed``: 1 = real time, K = K times faster, 0 = as fast as possible.
    ``start``/``end``: log seconds. ``loop``: start over at the end until stopped. ``interactive``:
    read commands from ``stdin`` (``p`` pause/resume, ``s T`` seek, ``+``/``-`` speed, ``q`` quit).
    ``progress``: a progress line on ``stderr``. ``heartbeat``: synthesize heartbeats across gaps.
    ``sinks``: Recorder-style sinks (e.g. a rerun sink) that receive the replayed messages, decoded,
    as they are sent. ``on_frame(frame, wall_time)`` is called after each send.
    """

    def __init__(self, source: str | os.PathLike | ReplaySource, out: str | Iterable[str] | None = DEFAULT_OUT,
                 speed: float | str = 1.0, start: float | None = None, end: float | None = None,
                 loop: bool = False, *, interactive: bool = False, progress: bool = False, heartbeat: bool = True,
                 all_sources: bool = False, sinks: Iterable[Any] = (),
                 on_frame: Callable[[ReplayFrame, float], None] | None = None,
                 stdin: TextIO | None = None, stderr: TextIO | None = None):
        self.src = source if isinstance(source, ReplaySource) else load_source(source, all_sources=all_sources)
        if out is None:
            self.outs: list[str] = []
        elif isinstance(out, str):
            self.outs = [out]
        else:
            self.outs = list(out)
        for o in self.outs:
            if not o.startswith(_OUT_SCHEMES):
                raise InputError(f"output '{o}' is not a MAVLink connection (use udpout:HOST:PORT, udpin:HOST:PORT, "
                                 "tcp:HOST:PORT or tcpin:HOST:PORT)")
        self.speed = parse_speed(speed)
        src = self.src
        for name, v in (("start", start), ("end", end)):
            if v is not None and not (v == v and abs(v) != float("inf")):
                raise InputError(f"--{name} must be a finite number of log seconds, got {v}")
        if start is not None and start > src.t_last:
            raise InputError(f"start {start:g} s is after the last message (log time {src.t_last:.3f} s)",
                             file=src.path)
        if end is not None and end < src.t_first:
            raise InputError(f"end {end:g} s is before the first message (log time {src.t_first:.3f} s)",
                             file=src.path)
        if start is not None and end is not None and end <= start:
            raise InputError(f"end {end:g} s is not after start {start:g} s")
        self.start = src.t_first if start is None else max(float(start), src.t_first)
        self.end = src.t_last if end is None else min(float(end), src.t_last)
        self._i0 = bisect_left(src.t, self.start)
        self._i1 = bisect_right(src.t, self.end)
        self.loop = loop
        self.interactive = interactive
        self.progress = progress
        self.heartbeat = heartbeat
        self.sinks = list(sinks)
        self.on_frame = on_frame
        self._stdin = stdin
        self._stderr = stderr if stderr is not None else sys.stderr
        self._ctl: queue.Queue = queue.Queue()
        self._held: list[tuple[str, Any]] = []
        self.paused = False
        self.position = self.start  # log time of the last frame sent

    # ------------------------------------------------------------------ no sockets

    @property
    def not_resendable(self) -> dict[str, tuple[int, str]]:
        return self.src.not_resendable

    def _cursor(self, t: float | None = None) -> _Cursor:
        t = self.start if t is None else min(max(t, self.start), self.end)
        i0 = bisect_left(self.src.t, t, self._i0, self._i1)
        return _Cursor(self.src, i0, self._i1, t, self.heartbeat)

    def frames(self) -> Iterator[ReplayFrame]:
        """Every frame the replay sends from start to end (once, no looping), in order, with the
        synthesized heartbeats; no sockets and no waiting."""
        c = self._cursor()
        while (f := c.next()) is not None:
            yield f

    # ------------------------------------------------------------------ control (thread-safe)

    def pause(self) -> None:
        self._ctl.put(("pause", None))

    def resume(self) -> None:
        self._ctl.put(("resume", None))

    def toggle_pause(self) -> None:
        self._ctl.put(("toggle", None))

    def seek(self, t: float) -> None:
        self._ctl.put(("seek", float(t)))

    def set_speed(self, speed: float | str) -> None:
        self._ctl.put(("speed", parse_speed(speed)))

    def stop(self) -> None:
        self._ctl.put(("quit", None))

    def command(self, line: str) -> str | None:
        """One terminal command (``p``, ``s T``, ``+``, ``-``, ``q``, ``x K``); returns an error text or None."""
        s = line.strip()
        if not s:
            return None
        try:
            if s in ("p", "pause", " "):
                self.toggle_pause()
            elif s[0] == "s" and s[1:2] in (" ", "") and len(s) > 1:
                self.seek(float(s[1:]))
            elif set(s) <= {"+"}:
                for _ in s:
                    self._ctl.put(("faster", None))
            elif set(s) <= {"-"}:
                for _ in s:
                    self._ctl.put(("slower", None))
            elif s[0] == "x" and len(s) > 1:
                self.set_speed(s[1:].strip())
            elif s in ("q", "quit", "exit"):
                self.stop()
            else:
                return f"unknown command '{s}' (p: pause/resume, s T: seek, +/-: speed, x K: set speed, q: quit)"
        except (ValueError, InputError) as e:
            return f"bad command '{s}': {e}"
        return None

    def _read_stdin(self, stream: TextIO) -> None:
        for line in stream:
            err = self.command(line)
            if err:
                self._stderr.write("\n" + err + "\n")
                self._stderr.flush()

    # ------------------------------------------------------------------ running

    def _open(self) -> list[Any]:
        from pymavlink import mavutil

        conns = []
        v = self.src.vehicle
        for o in self.outs:
            try:
                conns.append(mavutil.mavlink_connection(o, source_system=v.sysid if v else 1,
                                                        source_component=v.compid if v else 1))
            except (OSError, ValueError) as e:
                for c in conns:
                    c.close()
                raise InputError(f"cannot open output '{o}': {e}") from None
        return conns

    def run(self) -> ReplayStats:
        """Replay until the end (or forever with ``loop``, until ``q``/:meth:`stop`/Ctrl-C)."""
        conns = self._open()
        recorder = None
        if self.sinks:
            from ..recording.recorder import Recorder

            recorder = Recorder(self.sinks)
        if self.interactive:
            stream = self._stdin if self._stdin is not None else sys.stdin
            threading.Thread(target=self._read_stdin, args=(stream,), name="replay-stdin", daemon=True).start()
        st = ReplayStats(log_start=self.start, log_end=self.end, not_resendable=dict(self.src.not_resendable),
                         excluded=dict(self.src.excluded), warnings=list(self.src.warnings))
        try:
            self._run(conns, recorder, st)
        except KeyboardInterrupt:
            st.quit = True
        finally:
            for c in conns:
                try:
                    c.close()
                except OSError:
                    pass
            if recorder is not None:
                recorder.close()
            if self.progress:
                self._show(st, final=True)
        return st

    def _run(self, conns: list[Any], recorder: Any, st: ReplayStats) -> None:
        t_wall = time.perf_counter()
        self._late = [0.0, 0]
        try:
            self._loop(conns, recorder, st)
        finally:
            st.wall_s = time.perf_counter() - t_wall
            st.mean_late_s = self._late[0] / self._late[1] if self._late[1] else 0.0

    def _loop(self, conns: list[Any], recorder: Any, st: ReplayStats) -> None:
        decoder = mavlink.MAVLink(None) if recorder is not None else None
        speed = self.speed
        cursor = self._cursor()
        wall0 = time.perf_counter()
        anchor_w, anchor_t = wall0, self.start
        pending: ReplayFrame | None = None
        next_show = wall0
        next_drain = wall0
        last_pause_hb = 0.0
        self._tty = bool(getattr(self._stderr, "isatty", lambda: False)())

        def send(f: ReplayFrame) -> float:
            for c in conns:
                c.write(f.data)
            w = time.perf_counter()
            st.sent += 1
            if f.synthesized:
                st.synthesized += 1
            st.by_name[f.name] = st.by_name.get(f.name, 0) + 1
            if recorder is not None:
                try:
                    m = decoder.decode(bytearray(f.data))
                    recorder.mavlink(f.t, m, "out", raw=f.data)
                except Exception:  # noqa: BLE001 - undecodable frames are sent, not visualized
                    pass
            if self.on_frame is not None:
                self.on_frame(f, w)
            return w

        def log_now(now: float) -> float:
            if self.paused or pending is None or speed <= 0:
                return self.position
            return min(max(anchor_t + (now - anchor_w) * speed, self.position), pending.t)

        while True:
            now = time.perf_counter()
            for cmd, arg in self._commands():
                if cmd == "quit":
                    st.quit = True
                    return
                if cmd in ("pause", "toggle") and not self.paused:
                    self.position = log_now(now)
                    self.paused = True
                elif cmd in ("resume", "toggle") and self.paused:
                    self.paused = False
                    anchor_w, anchor_t = now, self.position
                elif cmd == "seek":
                    cursor = self._cursor(arg)
                    pending = None
                    self.position = min(max(arg, self.start), self.end)
                    anchor_w, anchor_t = now, self.position
                elif cmd in ("speed", "faster", "slower"):
                    self.position = log_now(now)
                    anchor_w, anchor_t = now, self.position
                    speed = self.speed = arg if cmd == "speed" else _next_speed(speed, cmd == "faster")
            if now >= next_drain:
                next_drain = now + 0.1
                for c in conns:
                    try:
                        while c.recv():
                            pass
                    except OSError:
                        pass
            if self.progress and now >= next_show:
                next_show = now + (0.25 if self._tty else 2.0)
                self._show(st)
            if self.paused:
                if self.heartbeat and self.src.vehicle is not None and now - last_pause_hb >= HEARTBEAT_INTERVAL:
                    send(cursor.synth(self.position))
                    last_pause_hb = now
                self._wait(now + 0.1)
                continue
            if pending is None:
                pending = cursor.next()
                if pending is None:
                    if self.loop and self._i1 > self._i0:
                        st.loops += 1
                        cursor = self._cursor()
                        self.position = self.start
                        anchor_w, anchor_t = time.perf_counter(), self.start
                        continue
                    break
            if speed > 0:
                target = anchor_w + (pending.t - anchor_t) / speed
                if not self._wait(target, until_show=next_show if self.progress else None):
                    continue  # a command arrived, or time to refresh the progress line
                w = send(pending)
                late = w - target
                self._late[0] += late
                self._late[1] += 1
                st.max_late_s = max(st.max_late_s, late)
            else:
                send(pending)
            self.position = pending.t
            pending = None

    def _wait(self, deadline: float, until_show: float | None = None) -> bool:
        """Sleep until ``deadline`` (perf_counter s). False if a control command arrived first (it is
        left in the queue) or the progress line is due."""
        while True:
            now = time.perf_counter()
            rem = deadline - now
            if rem <= 0:
                return True
            if self._held or not self._ctl.empty():
                return False
            if until_show is not None and now >= until_show and rem > 0.01:
                return False
            if rem > _SPIN_S:
                time.sleep(min(rem - _SPIN_S, 0.05))
                continue
            while time.perf_counter() < deadline:  # the last stretch: a sleep would overshoot it
                pass
            return True

    def _commands(self) -> list[tuple[str, Any]]:
        out, self._held = self._held, []
        while True:
            try:
                out.append(self._ctl.get_nowait())
            except queue.Empty:
                return out

    def _show(self, st: ReplayStats, final: bool = False) -> None:
        spd = "max" if self.speed == 0 else f"x{self.speed:g}"
        state = " [paused]" if self.paused else ""
        line = (f"replay {self.position:9.2f} s of {self.start:.2f}..{self.end:.2f} s  {spd}  "
                f"{st.sent} sent ({st.synthesized} heartbeats added){state}")
        err = self._stderr
        if getattr(self, "_tty", False):
            err.write("\r" + line.ljust(78) + ("\n" if final else ""))
        else:
            err.write(line + "\n")
        err.flush()

"""The SITL loop: a fixed-rate FlightCore paced against the wall clock (or in lockstep with an
offboard client), with the MAVLink adapter's receive work bounded around every physics step.

::

    from perchlink.dynamics import load_model
    from perchlink.sitl import SitlServer

    SitlServer(load_model(), speedup=2.0).run(duration=30.0)          # blocking

    with SitlServer(model, gcs="udpin:127.0.0.1:0").background() as srv:   # a thread, for scripts/tests
        print(srv.addresses)
        ...

One thread does everything: pacing, receiving (non-blocking sockets, a bounded number of datagrams
and a time budget per pass), stepping, telemetry, logging. Heartbeats go out on the wall clock even
when the simulation is paused (lockstep) or behind real time.
"""

from __future__ import annotations

import copy
import math
import select
import socket
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..dynamics.contact import ContactMonitor
from ..dynamics.model import ACTUATORS
from ..dynamics.trim import TrimPoint, trim
from ..errors import InputError
from ..simulation.scenario import Scenario, command_schedules, initial_trim, load_scenario, resolve_scenario
from ..simulation.sensors import SensorLevels, SensorModel
from ..simulation.simulator import FlightCore, scenario_contact, trim_state
from .adapter import DEFAULT_HOME, MavlinkAdapter, mavlink
from .events import PhysicsEvents
from .scenario_player import ScenarioPlayer, scenario_phases
from .telemetry import extended_sys_state

#: The default start when no scenario file is at hand: level trim at this angle of attack.
DEFAULT_ALPHA_DEG = 4.0
DEFAULT_ALTITUDE = 100.0
#: Behind real time by more than this (wall s), the loop stops trying to catch up (and counts it).
MAX_LAG_S = 0.25
#: Receive work allowed between two steps even when the loop is behind (fraction of a step period).
MIN_RX_FRACTION = 0.15
SENSORS_TOPIC = "/sim/sensors"
#: Late physics steps are announced by STATUSTEXT at most this often (every second in the log).
DEADLINE_TEXT_INTERVAL_S = 10.0
#: Live rerun streaming: messages per batch handed to the sink's sender thread, and wall seconds.
RERUN_BATCH_ROWS = 2000
RERUN_BATCH_S = 0.5
#: EXTENDED_SYS_STATE (the landed state) is sent at this rate (simulation time) and whenever it changes.
LANDED_STATE_HZ = 1.0


def initial_point(model, scenario: Scenario | str | Path | None = None
                  ) -> tuple[TrimPoint, float, Scenario | None]:
    """(trim point, altitude, scenario) the SITL starts from.

    ``scenario``: a Scenario, a scenario file or shipped name; None means the shipped ``cruise``
    scenario if there is one, else level trim at alpha = 4 deg in the default configuration at 100 m.
    """
    sc = scenario
    if sc is None:
        try:
            sc = load_scenario(resolve_scenario("cruise"))
        except InputError:
            sc = None
    elif not isinstance(sc, Scenario):
        sc = load_scenario(resolve_scenario(sc))
    if sc is not None:
        return initial_trim(model, sc), sc.altitude0, sc
    tp = trim(model, math.radians(DEFAULT_ALPHA_DEG), {})
    if not tp.trimmable:
        raise InputError(f"the default start (alpha {DEFAULT_ALPHA_DEG} deg) is not trimmable: {tp.status}")
    return tp, DEFAULT_ALTITUDE, None


@dataclass
class SitlStats:
    sim_time: float = 0.0
    wall_time: float = 0.0
    steps: int = 0
    missed_deadlines: int = 0
    max_lateness_s: float = 0.0
    busy_fraction: float = 0.0
    counters: dict[str, int] = field(default_factory=dict)
    halted: str | None = None

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else 0.0

    def summary(self) -> str:
        c = self.counters
        return (f"t = {self.sim_time:.3f} s simulated in {self.wall_time:.2f} s ({self.realtime_factor:.2f}x), "
                f"{self.steps} steps, {self.missed_deadlines} missed deadlines; rx {c.get('rx_packets', 0)} packets, "
                f"{c.get('bad_crc', 0)} bad CRC, {c.get('junk', 0) + c.get('truncated', 0) + c.get('malformed', 0)} "
                f"malformed, {c.get('unknown_id', 0)} unknown ids, "
                f"{c.get('unsigned', 0) + c.get('bad_signature', 0) + c.get('replay', 0)} signing drops, "
                f"{c.get('dropped_flood', 0) + c.get('kernel_drops', 0)} flood drops; "
                f"{c.get('commands', 0)} commands ({c.get('commands_accepted', 0)} accepted, "
                f"{c.get('commands_denied', 0)} denied, {c.get('commands_unsupported', 0)} unsupported)")


class SitlServer:
    """A simulated vehicle on MAVLink.

    ``model``: a FlightModel (shallow-copied: the server owns its environment, e.g. wind parameters);
    ``scenario``: start point and environment (see :func:`initial_point`); ``gcs``: one or more link
    specs for ground stations; ``offboard``: a link for an offboard autopilot (HIGHRES_IMU, lockstep);
    ``rate_hz``: physics rate; ``speedup``: real-time factor; ``lockstep``: advance only on the
    offboard client's HIL_ACTUATOR_CONTROLS (``lock_steps`` physics steps per frame);
    ``log``: an MCAP path (or pass a ``recorder``); ``signing_key``: 32 bytes;
    ``noise``: SensorLevels (or True for :meth:`SensorLevels.typical`), ``seed`` its random seed;
    ``log_every``: record ``/sim/state`` every N physics steps;
    ``play``: fly the timed commands of a ``scenario`` given here (None: only when one is given;
    the default start, ``cruise``, has none); ``rerun``: stream the run live to rerun through the
    recorder (True: a viewer, or ``NAME.rrd`` when there is no display; a path: save there; or a
    RerunSink).
    """

    def __init__(self, model, *, scenario: Scenario | str | Path | None = None,
                 gcs: str | list[str] | tuple[str, ...] = "udpout:127.0.0.1:14550", offboard: str | None = None,
                 rate_hz: float = 250.0, speedup: float = 1.0, lockstep: bool = False, lock_steps: int = 1,
                 log: str | Path | None = None, recorder=None, signing_key: bytes | None = None,
                 noise: SensorLevels | bool | None = None, seed: int = 0, home: tuple[float, float] = DEFAULT_HOME,
                 log_every: int = 1, play: bool | None = None, rerun=None):
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 100000.0):
            raise InputError(f"physics rate {rate_hz} Hz: expected 1..100000")
        if not lockstep and not (math.isfinite(speedup) and speedup > 0):
            raise InputError(f"speedup {speedup}: expected a positive number")
        if lockstep and not offboard:
            offboard = "udpin:127.0.0.1:14540"
        self.model = copy.copy(model)
        self.trim0, self.altitude0, self.scenario = initial_point(self.model, scenario)
        if self.scenario is not None:
            self.model.env = self.scenario.environment
        # the ground (the scenario's, or the field at altitude 0) and the scenario's perch: contact
        # loads in the model's right-hand side, their events from the monitor after every step
        self.model.contact = scenario_contact(self.model, self.scenario)
        self.monitor = ContactMonitor(self.model.contact) if self.model.contact is not None else None
        # contact events and the aerodynamic table's excursions after every step (the code the ArduPilot
        # backend shares): log events and STATUSTEXT; a crash halts the physics
        self.events = PhysicsEvents(self.model, self.monitor, event=lambda *a, **k: self.adapter.event(*a, **k),
                                    statustext=lambda text, sev: self.adapter.statustext(text[:200], sev),
                                    halt=self._halt)
        self._landed_sent: tuple[int, float] | None = None  # (state, simulation time) last sent
        self.core = FlightCore(self.model, self.trim0, altitude=self.altitude0, rate_hz=rate_hz)
        play = (scenario is not None) if play is None else play
        self.schedules = None
        if play and self.scenario is not None:
            self.schedules, _ = command_schedules(self.model, self.scenario, self.trim0)
        if noise is True:
            noise = SensorLevels.typical()
        self.sensors = SensorModel(noise or SensorLevels(), seed, field_elevation=self.model.env.altitude_m)
        self.seed = seed
        self.lockstep = lockstep
        self.speedup = 0.0 if lockstep else float(speedup)
        self.log_every = max(int(log_every), 1)
        self._own_recorder = False
        if recorder is None and log is not None:
            from ..recording import Recorder

            ac = self.model.aircraft
            att = {}
            if ac.text:
                att[Path(ac.source).name or "aircraft.toml"] = ac.text
            if self.scenario is not None and self.scenario.text:
                att["scenario_" + (Path(self.scenario.source).name or "scenario.toml")] = self.scenario.text
            recorder = Recorder.mcap(log, metadata={
                "perchlink": {"command": "sitl", "aircraft": ac.name, "seed": str(seed)},
                "sitl": {"rate_hz": rate_hz, "speedup": self.speedup, "lockstep": lockstep,
                         "lock_steps": lock_steps, "gcs": gcs if isinstance(gcs, str) else list(gcs),
                         "offboard": offboard or "", "signing": signing_key is not None,
                         "noise": self.sensors.levels.as_dict(), "trim": self.trim0.as_record(),
                         "scenario": self.scenario.name if self.scenario is not None else "",
                         "play": self.schedules is not None, "rerun": rerun is not None and rerun is not False}},
                attachments=att, aircraft=ac)
            self._own_recorder = True
        self.rerun_sink = None
        if rerun is not None and rerun is not False:
            try:
                self.rerun_sink = self._make_rerun_sink(rerun)
            except Exception:
                if self._own_recorder:
                    recorder.close()
                raise
            if recorder is None:
                from ..recording import Recorder

                recorder = Recorder([self.rerun_sink])
                self._own_recorder = True
            else:
                recorder.sinks.append(self.rerun_sink)
        self.recorder = recorder
        self._owned = recorder if self._own_recorder else None
        gcs_list = [gcs] if isinstance(gcs, str) else list(gcs)
        env = self.model.env
        try:
            self.adapter = MavlinkAdapter(self.core, gcs=gcs_list, offboard=offboard, sensors=self.sensors,
                                          set_wind=self._set_wind, wind=(env.wind_x, env.wind_z), recorder=recorder,
                                          signing_key=signing_key, lockstep=lockstep, lock_steps=lock_steps,
                                          home=home, field_elevation=env.altitude_m, speedup=self.speedup)
        except Exception:
            if self._own_recorder:
                recorder.close()
            elif self.rerun_sink is not None:
                recorder.sinks.remove(self.rerun_sink)
                self.rerun_sink.close()
            raise
        self.adapter.on_reset = self.reset
        self.player = None
        if self.schedules is not None:
            self.player = ScenarioPlayer(self.core, self.schedules, scenario_phases(self.scenario),
                                         name=self.scenario.name, announce=self._announce)
            self.adapter.player = self.player
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._stop = threading.Event()
        self.ready = threading.Event()
        self.halted: str | None = None
        self.log_error: str | None = None
        self.stats = SitlStats()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def _make_rerun_sink(self, rerun):
        from ..viz.rerun_sink import RerunSink

        if hasattr(rerun, "write") and hasattr(rerun, "close"):
            return rerun
        name = self.scenario.name if self.scenario is not None else "sitl"
        save_to = None if rerun is True else rerun
        # larger batches than the batch simulator's: the sender thread's cost is mostly per batch and
        # per entity, and it shares the interpreter with the loop (the view lags by up to 0.5 s)
        return RerunSink.live(self.model.aircraft, name=name, model=self.model, save_to=save_to,
                              batch_rows=RERUN_BATCH_ROWS, batch_seconds=RERUN_BATCH_S)

    def _announce(self, kind: str, text: str) -> None:
        """A scenario phase or a hand-over of an actuator: STATUSTEXT on every link and a log event."""
        self.adapter.event(kind, text)
        self.adapter.statustext(text[:200], mavlink.MAV_SEVERITY_NOTICE if kind == "override"
                                else mavlink.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ info
    @property
    def addresses(self) -> dict[str, tuple[str, int]]:
        """Link name -> the local (host, port) its socket is bound to."""
        return {link.name: link.local for link in self.adapter.links}

    def describe(self) -> str:
        mode = (f"lockstep, {self.adapter.lock_steps} step(s) per HIL_ACTUATOR_CONTROLS" if self.lockstep
                else f"real time x{self.speedup:g}")
        tp = self.trim0
        return (f"perchlink sitl: ready: {self.model.aircraft.name} trimmed at V {tp.V:.2f} m/s, alpha "
                f"{math.degrees(tp.alpha):.2f} deg, {self.altitude0:g} m; {1 / self.core.dt:g} Hz physics, {mode}; "
                + "; ".join(self.adapter.describe())
                + ("; signing on" if self.adapter.key is not None else "")
                + (f"; log {self._owned.sinks[0].path}" if self._owned is not None
                   and hasattr(self._owned.sinks[0], "path") else "")
                + (f"; rerun {self.rerun_sink.target}" if self.rerun_sink is not None else "")
                + (f"; flying the {self.scenario.name} scenario's commands" if self.player is not None else ""))

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask the loop to end (thread- and signal-safe); it finishes within a few milliseconds."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _set_wind(self, wx: float, wz: float) -> None:
        self.model.env = replace(self.model.env, wind_x=wx, wind_z=wz)

    def reset(self) -> None:
        """Back to the initial trim (state, actuators, commands); the clock keeps running."""
        core, tp = self.core, self.trim0
        core.y = trim_state(tp, self.altitude0)
        core.act = np.array([tp.config[n] for n in ACTUATORS], float)
        core.cmd = core.act.copy()
        core._rate = np.zeros(len(ACTUATORS))
        self.halted = None
        if self.monitor is not None:
            self.events.reset()  # releases a grasp
            core._end = None
        self.adapter.status = mavlink.MAV_STATE_ACTIVE
        self.adapter.event("reset", "simulation reset to the initial trim")

    # ------------------------------------------------------------------ stepping
    def _halt(self, why: str) -> None:
        self.halted = why
        self.adapter.status = mavlink.MAV_STATE_CRITICAL
        self.adapter.event("error", f"physics stopped: {why}")
        self.adapter.statustext(f"physics stopped: {why}"[:150], mavlink.MAV_SEVERITY_CRITICAL)

    def _record(self) -> None:
        core, rec = self.core, self.recorder
        noisy = self.sensors.levels.any
        if rec is None and not noisy:
            return
        r = core.record()
        m = self.sensors.measure(r["t"], r) if noisy else None
        self.adapter.set_step_data(r, m)
        if rec is not None and core.steps % self.log_every == 0:
            try:
                rec.state(r["t"], r)
                if m is not None:
                    rec.message(SENSORS_TOPIC, r["t"], m)
            except Exception as e:  # noqa: BLE001 - e.g. a full disk: fly on without the log
                self._log_failed(e)

    def _log_failed(self, e: Exception) -> None:
        self.recorder = None
        self.adapter.recorder = None
        for link in self.adapter.links:
            link.mav.set_send_callback(None)
        self.log_error = f"{type(e).__name__}: {e}"
        self.adapter.event("error", f"logging stopped: {self.log_error}")
        self.adapter.statustext(f"log failed, logging off: {self.log_error}"[:100], mavlink.MAV_SEVERITY_ERROR)

    def _step(self) -> None:
        core = self.core
        try:
            if self.player is not None:
                self.player.before_step()
            core.step()
            if not all(map(math.isfinite, core.y_list)):  # the state as floats: no array per step
                raise FloatingPointError("the state is no longer finite")
        except (FloatingPointError, ValueError, ZeroDivisionError, OverflowError) as e:
            self._halt(str(e))
            return
        self.events.check(core)
        self.adapter.check_rc_timeout()
        self._record()
        self.adapter.emit_streams()
        if self.monitor is not None:
            self._landed_state()

    def _landed_state(self) -> None:
        """EXTENDED_SYS_STATE on every link with a peer: when the landed state changes, and at LANDED_STATE_HZ."""
        state, t = self.monitor.landed_state, self.core.t
        last = self._landed_sent
        if last is not None and last[0] == state and t < last[1] + 1.0 / LANDED_STATE_HZ - 0.5 * self.core.dt:
            return
        self._landed_sent = (state, t)
        msg = extended_sys_state(state)
        for link in self.adapter.links:
            if link.targets():
                link.mav.send(msg)

    # ------------------------------------------------------------------ the loop
    def run(self, duration: float | None = None, *, wall_timeout: float | None = None) -> SitlStats:
        """Run until ``duration`` simulated seconds, ``wall_timeout`` wall seconds, or :meth:`stop`.

        Closes the sockets and the log at the end (a server runs once)."""
        if self._closed:
            raise RuntimeError("this SitlServer has already run; make a new one")
        a = self.adapter
        clock = time.perf_counter
        start = clock()
        self._t_start = start
        end_t = None if duration is None else self.core.t + duration
        wall_end = None if wall_timeout is None else start + wall_timeout
        a.event("phase", f"sitl start: {self.describe()}")
        self._record()
        a.emit_streams()
        self.ready.set()
        try:
            if self.lockstep:
                self._loop_lockstep(end_t, wall_end)
            else:
                self._loop_realtime(end_t, wall_end)
        finally:
            self.stats.wall_time = clock() - start
            self.stats.sim_time = self.core.t - self.core.t0
            self.stats.steps = self.core.steps
            self.stats.counters = a.counters.snapshot()
            self.stats.missed_deadlines = a.counters["missed_deadlines"]
            self.stats.halted = self.halted
            self._close()
        return self.stats

    def _sockets(self) -> list:
        return [link.sock for link in self.adapter.links] + [self._wake_r]

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(64):
                pass
        except (BlockingIOError, OSError):
            pass

    def _wait(self, timeout: float) -> None:
        if timeout <= 0 or self.adapter.backlog:
            return
        try:
            r, _, _ = select.select(self._sockets(), [], [], timeout)
        except (OSError, ValueError):
            return
        if self._wake_r in r:
            self._drain_wake()

    def _housekeeping(self, now: float) -> float:
        """Heartbeats (wall clock, per link) and the once-a-second tick; returns the next wake time."""
        a = self.adapter
        nxt = min(now + 1.0, a.heartbeats_due(now))
        if now >= self._next_tick:
            span = now - self._tick_start
            load = self._busy / span if span > 0 else 0.0
            a.loop_stats["load"] = load
            self.stats.busy_fraction = load
            self._busy = 0.0
            self._tick_start = now
            missed = a.counters["missed_deadlines"]
            if missed > self._missed_logged:
                n = missed - self._missed_logged
                self._missed_logged = missed
                a.event("deadline", f"{n} physics steps started late in the last second", late_steps=n,
                        total=missed)
            if missed > self._missed_reported and now >= self._next_deadline_text:
                n = missed - self._missed_reported
                self._missed_reported = missed
                self._next_deadline_text = now + DEADLINE_TEXT_INTERVAL_S
                a.statustext(f"physics behind real time: {n} late steps ({missed} in all)",
                             mavlink.MAV_SEVERITY_WARNING)
            a.second_tick()
            self._next_tick = max(self._next_tick + 1.0, now)
        return min(nxt, self._next_tick)

    def _init_timers(self, now: float) -> None:
        for link in self.adapter.links:
            link.next_heartbeat = now
        self._next_tick = now + 1.0
        self._tick_start = now
        self._busy = 0.0
        self._missed_reported = self._missed_logged = 0
        self._next_deadline_text = now

    def _loop_realtime(self, end_t: float | None, wall_end: float | None) -> None:
        a, core = self.adapter, self.core
        clock = time.perf_counter
        period = core.dt / self.speedup
        now = clock()
        self._init_timers(now)
        next_step = now
        while not self._stop.is_set():
            now = clock()
            wake = self._housekeeping(now)
            if self._finished(now, end_t, wall_end):
                break
            if self.halted is None and now >= next_step:
                late = now - next_step
                if late > period:
                    a.counters.inc("missed_deadlines")
                    self.stats.max_lateness_s = max(self.stats.max_lateness_s, late)
                if late > max(MAX_LAG_S, 2 * period):
                    a.counters.inc("lag_resyncs")
                    a.event("deadline", f"{late:.3f} s behind real time: skipping ahead (simulation slows)")
                    next_step = now
                t0 = clock()
                self._step()
                next_step += period
                a.poll(clock() + MIN_RX_FRACTION * period)
                self._busy += clock() - t0
                continue
            target = min(next_step if self.halted is None else now + 0.05, wake)
            t0 = clock()
            a.poll(target - 5e-5)
            self._busy += clock() - t0
            self._wait(target - clock())

    def _finished(self, now: float, end_t: float | None, wall_end: float | None) -> bool:
        """The run's end: its wall-clock limit, or its simulated duration (to the nearest step)."""
        if wall_end is not None and now >= wall_end:
            return True
        return end_t is not None and self.core.t >= end_t - 0.5 * self.core.dt

    def _loop_lockstep(self, end_t: float | None, wall_end: float | None) -> None:
        a = self.adapter
        clock = time.perf_counter
        now = clock()
        self._init_timers(now)
        a.send_frame()
        last_frame = now
        while not self._stop.is_set():
            now = clock()
            wake = self._housekeeping(now)
            if self._finished(now, end_t, wall_end):
                break
            t0 = clock()
            if a.poll(now + 0.005, stop_on_frame=True):
                a.pending_frames = 0
                if self.halted is None:
                    for _ in range(a.lock_steps):
                        self._step()
                        if self.halted is not None:
                            break
                a.send_frame()
                last_frame = clock()
                self._busy += last_frame - t0
                continue
            self._busy += clock() - t0
            if now - last_frame > 1.0:  # nobody stepping: offer the current frame again
                a.send_frame()
                last_frame = now
            self._wait(min(wake, last_frame + 1.0) - clock())

    # ------------------------------------------------------------------ lifetime
    def _close(self) -> None:
        if self._closed:
            return
        self._closed = True
        a = self.adapter
        try:
            a.event("phase", "sitl stop: " + self.stats.summary(), **{k: v for k, v in a.counters.snapshot().items()})
        except Exception:  # noqa: BLE001
            pass
        a.close()
        for s in (self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass
        if self._own_recorder and self._owned is not None:
            try:
                self._owned.close()
            except Exception as e:  # noqa: BLE001 - the run is over; say so instead of raising
                self.log_error = self.log_error or f"{type(e).__name__}: {e}"
        elif self.rerun_sink is not None:  # added to the caller's recorder: ours to finish
            rec = self.recorder or getattr(self.adapter, "recorder", None)
            if rec is not None and self.rerun_sink in rec.sinks:
                rec.sinks.remove(self.rerun_sink)
            try:
                self.rerun_sink.close()
            except Exception as e:  # noqa: BLE001
                self.log_error = self.log_error or f"{type(e).__name__}: {e}"

    def close(self) -> None:
        """Release the sockets and the log without running (run() does this itself)."""
        self._close()

    def background(self, duration: float | None = None, *, wall_timeout: float | None = None,
                   ready_timeout: float = 10.0):
        """Run in a daemon thread for the ``with`` block; stop, join and re-raise its error at the end."""
        return run_in_background(self, "perchlink-sitl", duration, wall_timeout, ready_timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


@contextmanager
def run_in_background(loop, name: str, duration: float | None, wall_timeout: float | None,
                      ready_timeout: float = 10.0):
    """``loop.run(duration, wall_timeout=...)`` in a daemon thread for a ``with`` block (the SITL server
    and the ArduPilot JSON backend alike): waits for ``loop.ready``, yields ``loop``, then stops, joins
    and re-raises the thread's error. ``loop`` has ``run``, ``stop``, ``ready`` (an Event) and the
    ``_thread`` / ``_error`` slots."""
    def target():
        try:
            loop.run(duration, wall_timeout=wall_timeout)
        except BaseException as e:  # noqa: BLE001 - handed to the caller
            loop._error = e
            loop.ready.set()

    loop._thread = threading.Thread(target=target, name=name, daemon=True)
    loop._thread.start()
    if not loop.ready.wait(ready_timeout):
        loop.stop()
        raise RuntimeError(f"{name} did not start within {ready_timeout:g} s")
    if loop._error is not None:
        raise loop._error
    try:
        yield loop
    finally:
        loop.stop()
        loop._thread.join(timeout=10)
        if loop._error is not None:
            raise loop._error


__all__ = ["SitlServer", "SitlStats", "initial_point", "run_in_background"]

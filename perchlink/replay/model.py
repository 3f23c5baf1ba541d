"""Model replay: the recorded actuator positions run through the simulator core, and the predicted
trajectory compared with the measured one.

::

    from perchlink.replay.model import model_replay

    res = model_replay("flight.mcap", aircraft="my_variant.toml", out="flight.replay.mcap")
    print(res.summary["alpha"])     # {'rms': ..., 'max_abs': ..., 't_exceeds': ..., ...}

Inputs taken from the log, in this order of preference (what was used is ``actuator_source``):

1. ``/sim/state`` actual positions (``iota``, ``theta_b``, ``theta_t``, ``delta_e``, ``delta_a``,
   ``throttle``): imposed on the core, linearly interpolated between samples;
2. ``/sim/command``: commands held between messages, the core moves the actuators at their rate
   limits (as the simulator did);
3. ``ACTUATOR_OUTPUT_STATUS`` (perchlink SITL convention: ``actuator[0..5]`` are the actual positions
   in SI units, in the order above): imposed;
4. ``SERVO_OUTPUT_RAW``: PWM 1000..2000 us mapped linearly onto each actuator's range with the SITL's
   default servo map (1 delta_a, 2 delta_e, 3 throttle, 9 iota, 10 theta_b, 11 theta_t): imposed.
   A changed ``SERVOn_FUNCTION`` is not in the log and is not followed.

Actuators the chosen source does not carry are held at the aircraft's default (listed in
``missing``). The initial state is the first ``/sim/state`` sample; without ``/sim/state`` it is
built from ``ATTITUDE`` (theta, q) and ``LOCAL_POSITION_NED`` (x, z, body velocities from vx, vz
and theta), and the measurement is ATTITUDE, LOCAL_POSITION_NED, ``VFR_HUD`` airspeed and
``AOA_SSA`` angle of attack, interpolated onto the prediction's time grid.

The prediction uses :class:`~perchlink.simulation.simulator.FlightCore` (fixed-step RK4) stepping on
the recording's sample times (``/sim/state`` rate, else 100 Hz).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..dynamics.actuators import ActuatorPaths
from ..dynamics.model import ACTUATORS
from ..errors import InputError
from ..geometry.servo_map import DEFAULT_SERVOS, PWM_MAX, PWM_MIN, pwm_to_si
from ..simulation.simulator import FlightCore

#: Compared quantities: (unit in reports, factor from SI, default threshold in report units).
QUANTITIES: dict[str, tuple[str, float, float]] = {
    "alpha": ("deg", math.degrees(1.0), 1.0),
    "q": ("deg/s", math.degrees(1.0), 5.0),
    "theta": ("deg", math.degrees(1.0), 1.0),
    "V": ("m/s", 1.0, 0.5),
    "altitude": ("m", 1.0, 1.0),
}
PREDICTED_TOPIC, MEASURED_TOPIC, ERROR_TOPIC = "/replay/predicted", "/replay/measured", "/replay/error"


@dataclass
class ModelReplayResult:
    log: str
    aircraft: str
    actuator_source: str
    initial_state_source: str
    t: np.ndarray
    predicted: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    error: dict[str, np.ndarray]
    summary: dict[str, dict[str, Any]]
    missing: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    out: str | None = None
    rerun_target: str | None = None

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def samples(self) -> int:
        return len(self.t)

    def as_dict(self) -> dict[str, Any]:
        return {"log": self.log, "aircraft": self.aircraft, "actuator_source": self.actuator_source,
                "initial_state_source": self.initial_state_source, "duration_s": self.duration,
                "samples": self.samples, "missing_actuators": list(self.missing), "summary": self.summary,
                "warnings": list(self.warnings), "out": self.out,
                "rerun": self.rerun_target}


# ---------------------------------------------------------------------------- inputs


def _finite_rows(cols: dict[str, np.ndarray], names) -> np.ndarray:
    ok = np.ones(len(cols["t"]), bool)
    for n in names:
        ok &= np.isfinite(cols[n].astype(float))
    return ok


def _actuators_from_log(log, model) -> tuple[str, str, dict[str, tuple[np.ndarray, np.ndarray]], list[str]]:
    """(source name, mode 'positions'|'commands', name -> (t, values), missing names)."""
    topics = log.topics
    acts = model.aircraft.actuators
    if "/sim/state" in topics:
        c = log.arrays("/sim/state")
        have = [n for n in ACTUATORS if n in c and np.isfinite(c[n].astype(float)).any()]
        if have:
            out = {}
            for n in have:
                v = c[n].astype(float)
                ok = np.isfinite(v)
                out[n] = (c["t"][ok], v[ok])
            return "/sim/state (actual positions)", "positions", out, [n for n in ACTUATORS if n not in have]
    if "/sim/command" in topics:
        c = log.arrays("/sim/command")
        have = [n for n in ACTUATORS if n in c]
        out = {}
        for n in have:
            v = c[n].astype(float)
            ok = np.isfinite(v)
            if ok.any():
                out[n] = (c["t"][ok], v[ok])
        if out:
            return "/sim/command (commands, rate-limited by the model)", "commands", out, \
                [n for n in ACTUATORS if n not in out]
    aos = [t for t in topics if t.endswith("/ACTUATOR_OUTPUT_STATUS") and t.startswith("/mavlink/")]
    if aos:
        c = log.arrays(sorted(aos)[0])
        a = np.asarray(c["actuator"], float)
        if a.ndim == 2 and a.shape[1] >= len(ACTUATORS):
            out = {n: (c["t"], a[:, k]) for k, n in enumerate(ACTUATORS)}
            return f"{sorted(aos)[0]} (actuator[0..5], SI)", "positions", out, []
    sor = [t for t in topics if t.endswith("/SERVO_OUTPUT_RAW") and t.startswith("/mavlink/")]
    if sor:
        c = log.arrays(sorted(sor)[0])
        out = {}
        for s, n in DEFAULT_SERVOS.items():
            key = f"servo{s}_raw"
            if key not in c:
                continue
            pwm = c[key].astype(float)
            ok = np.isfinite(pwm) & (pwm > 0)
            if not ok.any():
                continue
            lo, hi = acts[n].min, acts[n].max
            out[n] = (c["t"][ok], pwm_to_si(np.clip(pwm[ok], PWM_MIN, PWM_MAX), lo, hi))
        if out:
            return f"{sorted(sor)[0]} (PWM, default servo map)", "positions", out, \
                [n for n in ACTUATORS if n not in out]
    raise InputError("no actuator positions in the log: model replay needs /sim/state, /sim/command, "
                     "ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW (topics: " + ", ".join(topics) + ")",
                     file=log.path)


def _measured_from_log(log) -> tuple[str, np.ndarray | None, dict[str, tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """(source, uniform time grid or None, quantity -> (t, SI values), initial state u w q theta x z)."""
    topics = log.topics
    if "/sim/state" in topics:
        c = log.arrays("/sim/state")
        ok = _finite_rows(c, ("u", "w", "q", "theta", "x", "z"))
        if ok.sum() >= 2:
            t = c["t"][ok]
            meas = {}
            for q in QUANTITIES:
                if q == "altitude":
                    meas[q] = (t, -c["z"][ok].astype(float))
                elif q in c:
                    meas[q] = (t, c[q][ok].astype(float))
            for q in ("u", "w", "x", "z"):
                meas[q] = (t, c[q][ok].astype(float))
            y0 = np.array([float(c[n][ok][0]) for n in ("u", "w", "q", "theta", "x", "z")])
            return "/sim/state", t, meas, y0

    def find(name):
        cands = sorted(t for t in topics if t.startswith("/mavlink/") and t.endswith("/" + name))
        return log.arrays(cands[0]) if cands else None

    att, lpn = find("ATTITUDE"), find("LOCAL_POSITION_NED")
    if att is None or lpn is None:
        raise InputError("no measured state in the log: model replay needs /sim/state, or MAVLink ATTITUDE "
                         "and LOCAL_POSITION_NED (topics: " + ", ".join(topics) + ")", file=log.path)
    meas = {"theta": (att["t"], att["pitch"].astype(float)), "q": (att["t"], att["pitchspeed"].astype(float)),
            "altitude": (lpn["t"], -lpn["z"].astype(float)), "x": (lpn["t"], lpn["x"].astype(float)),
            "z": (lpn["t"], lpn["z"].astype(float))}
    hud, aoa = find("VFR_HUD"), find("AOA_SSA")
    if hud is not None:
        meas["V"] = (hud["t"], hud["airspeed"].astype(float))
    if aoa is not None:
        meas["alpha"] = (aoa["t"], np.radians(aoa["AOA"].astype(float)))
    t0 = max(att["t"][0], lpn["t"][0])
    th = float(np.interp(t0, *meas["theta"]))
    vx = float(np.interp(t0, lpn["t"], lpn["vx"].astype(float)))
    vz = float(np.interp(t0, lpn["t"], lpn["vz"].astype(float)))
    u = vx * math.cos(th) - vz * math.sin(th)
    w = vx * math.sin(th) + vz * math.cos(th)
    y0 = np.array([u, w, float(np.interp(t0, *meas["q"])), th, float(np.interp(t0, *meas["x"])),
                   float(np.interp(t0, *meas["z"]))])
    t_end = min(att["t"][-1], lpn["t"][-1])
    n = int(math.floor((t_end - t0) * 100.0 + 1e-9)) + 1
    return "MAVLink ATTITUDE + LOCAL_POSITION_NED", t0 + np.arange(n) / 100.0, meas, y0


def _default_model(log, aircraft):
    from ..dynamics import load_model
    from ..geometry.aircraft import load_aircraft, resolve_aircraft

    warnings = []
    if aircraft is None:
        meta = log.metadata.get("perchlink", {})
        name = meta.get("aircraft", "")
        path = resolve_aircraft(None)
        ac = load_aircraft(path)
        sha = meta.get("aircraft_sha256", "")
        if name and name != ac.name:
            warnings.append(f"the log was made with aircraft '{name}', replaying with '{ac.name}' (give --aircraft)")
        elif sha and ac.sha256 and sha != ac.sha256:
            warnings.append(f"the log's aircraft file differs from the shipped {ac.name} (sha256 {sha[:12]} vs "
                            f"{ac.sha256[:12]}); give --aircraft to replay with the recorded one")
        aircraft = path
    return load_model(aircraft), warnings


class _Config:
    """What FlightCore reads from a trim point when the initial state is given: ``config``."""

    config: dict[str, float]


class _ImposedCore(FlightCore):
    """FlightCore whose actuators follow recorded positions (linear between samples) instead of
    moving toward held commands."""

    def __init__(self, model, tp, paths: ActuatorPaths, **kw):
        super().__init__(model, tp, **kw)
        self.paths = paths
        self.act = np.array(paths.at(self.t)[0], float)
        self.cmd = self.act.copy()

    def _act_at(self, h: float) -> np.ndarray:
        return np.array(self.paths.at(self.t + h)[0], float)

    def step(self) -> None:
        super().step()
        self.cmd = self.act.copy()


def _paths(series: dict[str, tuple[np.ndarray, np.ndarray]], defaults: dict[str, float]) -> ActuatorPaths:
    out = []
    for n in ACTUATORS:
        if n in series:
            t, v = series[n]
            order = np.argsort(t, kind="stable")
            out.append((np.asarray(t, float)[order], np.asarray(v, float)[order]))
        else:
            out.append((np.array([0.0]), np.array([defaults[n]])))
    return ActuatorPaths(ACTUATORS, out)


def _first_exceed(t: np.ndarray, err: np.ndarray, thr: float) -> float | None:
    idx = np.nonzero(np.abs(err) > thr)[0]
    return float(t[idx[0]]) if len(idx) else None


def model_replay(log_path: str | os.PathLike, *, aircraft: str | os.PathLike | None = None, model=None,
                 out: str | os.PathLike | None = None, thresholds: dict[str, float] | None = None,
                 rerun: bool = False, progress: bool = False) -> ModelReplayResult:
    """Run the recorded actuator positions of ``log_path`` through the model and compare.

    ``model``: a FlightModel (else ``aircraft``, a file or shipped name, is loaded; default the
    shipped aircraft the log names). ``out``: an MCAP file to write with the original topics plus
    ``/replay/predicted``, ``/replay/measured`` and ``/replay/error``. ``thresholds``: per quantity,
    in report units (deg, deg/s, m/s, m), for the time the error first exceeds it.
    """
    from ..recording.reader import LogError, read_log

    try:
        log = read_log(log_path)
    except LogError as e:
        raise InputError(e.reason, file=log_path) from None
    thr = {q: QUANTITIES[q][2] for q in QUANTITIES}
    for k, v in (thresholds or {}).items():
        if k not in QUANTITIES:
            raise InputError(f"unknown quantity '{k}' for a threshold (known: {', '.join(QUANTITIES)})")
        if not (v > 0 and math.isfinite(v)):
            raise InputError(f"threshold for {k} must be a positive number, got {v}")
        thr[k] = float(v)
    if out is not None and Path(out).resolve() == Path(log_path).resolve():
        raise InputError("the output file would overwrite the log being replayed", file=out)
    warnings = list(log.warnings)
    if model is None:
        model, w = _default_model(log, aircraft)
        warnings += w
    ac = model.aircraft
    meas_src, grid, meas, y0 = _measured_from_log(log)
    act_src, mode, series, missing = _actuators_from_log(log, model)
    defaults = {n: float(ac.actuators[n].default) for n in ACTUATORS}
    if grid is None or len(grid) < 2:
        raise InputError("too few samples for a model replay", file=log_path)
    t0 = float(grid[0])
    dt = float(np.median(np.diff(grid)))
    if not dt > 0:
        raise InputError("the recording's sample times do not advance", file=log_path)
    tp = _Config()
    if mode == "positions":
        paths = _paths(series, defaults)
        tp.config = dict(zip(ACTUATORS, (float(v) for v in paths.at(t0)[0])))
        core: FlightCore = _ImposedCore(model, tp, paths, rate_hz=1.0 / dt, y0=y0, t0=t0)
        cmd_times: list = []
    else:
        first = {n: (float(np.interp(t0, *series[n])) if n in series else defaults[n]) for n in ACTUATORS}
        tp.config = first
        core = FlightCore(model, tp, rate_hz=1.0 / dt, y0=y0, t0=t0)
        cmd_times = sorted({float(x) for n in series for x in series[n][0]})
    n_steps = len(grid) - 1
    pred_rows = [core.record()]
    ci = 0
    for _k in range(n_steps):
        if mode == "commands":
            while ci < len(cmd_times) and cmd_times[ci] <= core.t + 1e-9:
                tc = cmd_times[ci]
                for n, (ts, vs) in series.items():
                    j = np.searchsorted(ts, tc, side="right") - 1
                    if j >= 0:
                        core.set_command(n, float(np.clip(vs[j], core.lo[core.index[n]], core.hi[core.index[n]])))
                ci += 1
        core.step()
        rec = core.record()
        pred_rows.append(rec)
    t_pred = np.array([r["t"] for r in pred_rows])
    predicted = {q: np.array([r["altitude"] if q == "altitude" else r[q] for r in pred_rows], float)
                 for q in list(QUANTITIES) + ["u", "w", "x", "z"]}
    measured = {}
    for q, (tm, vm) in meas.items():
        ok = np.isfinite(vm)
        if ok.sum() >= 1:
            a, b = tm[ok][0], tm[ok][-1]
            tq = np.where((t_pred < a) & (t_pred > a - 0.5 * dt), a,
                          np.where((t_pred > b) & (t_pred < b + 0.5 * dt), b, t_pred))  # rounding at the ends
            measured[q] = np.interp(tq, tm[ok], vm[ok], left=np.nan, right=np.nan)
    error = {q: predicted[q] - measured[q] for q in measured if q in predicted}
    summary = {}
    for q, (unit, f, _d) in QUANTITIES.items():
        e = error.get(q)
        if e is None:
            summary[q] = {"unit": unit, "rms": None, "max_abs": None, "final": None, "threshold": thr[q],
                          "t_exceeds": None, "t_max": None, "measured": False}
            continue
        ok = np.isfinite(e)
        eu = e[ok] * f
        tt = t_pred[ok]
        summary[q] = {"unit": unit, "rms": float(np.sqrt(np.mean(eu ** 2))) if len(eu) else None,
                      "max_abs": float(np.max(np.abs(eu))) if len(eu) else None,
                      "final": float(eu[-1]) if len(eu) else None, "threshold": thr[q],
                      "t_exceeds": _first_exceed(tt, eu, thr[q]), "t_max": float(tt[np.argmax(np.abs(eu))])
                      if len(eu) else None, "measured": True}
    res = ModelReplayResult(str(log.path), f"{ac.name} ({ac.source})" if getattr(ac, "source", "") else ac.name,
                            act_src, meas_src, t_pred, predicted, measured, error, summary, missing, warnings)
    if out is not None or rerun:
        _write(res, log, pred_rows, out, rerun=rerun, model=model)
        res.out = str(out) if out is not None else None
    return res


class _PredictedRun:
    """Feeds ``/replay/predicted`` to a second rerun run (as its ``/sim/state``), so that the viewer
    overlays prediction and measurement; the measured run's sink closes the shared stream."""

    def __init__(self, sink):
        self.sink = sink

    def write(self, topic: str, t: float, payload: dict, schema_name: str | None) -> None:
        if topic == PREDICTED_TOPIC:
            self.sink.write("/sim/state", t, payload, schema_name)

    def write_raw(self, topic: str, t: float, data: bytes) -> None:
        pass

    def close(self) -> None:
        self.sink.flush()
        self.sink.run_logger.finish()


def rerun_overlay(aircraft, out: str | os.PathLike | None):
    """(measured sink, predicted sink, target): one rerun recording with two runs, spawned in a
    viewer when there is one, else saved to ``$PERCHLINK_RERUN_SAVE`` or beside ``out`` (.rrd)."""
    import uuid

    import rerun as rr

    from ..viz.blueprint import default_blueprint
    from ..viz.rerun_sink import RerunSink
    from ..viz.view import APPLICATION_ID, viewer_available

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"model-replay-{uuid.uuid4()}")
    bp = default_blueprint(["measured", "predicted"])
    save = os.environ.get("PERCHLINK_RERUN_SAVE")
    if not save and viewer_available():
        rec.spawn(default_blueprint=bp)
        target = "viewer"
    else:
        path = Path(save) if save else (Path(out).with_suffix(".rrd") if out else Path("model_replay.rrd"))
        rec.save(str(path), default_blueprint=bp)
        target = str(path)
    rec.send_recording_name("model replay")
    measured = RerunSink(rec, aircraft, name="measured", target=target)
    predicted = RerunSink(rec, aircraft, name="predicted", target=target)
    predicted.run_logger.index = 1
    return measured, _PredictedRun(predicted), target


def _write(res: ModelReplayResult, log, pred_rows: list[dict], out, *, rerun: bool, model) -> None:
    import json

    from ..recording import schemas as S
    from ..recording.recorder import Recorder

    sinks: list = []
    if rerun:
        m, p, res.rerun_target = rerun_overlay(model.aircraft, out)
        sinks = [p, m]  # the measured run's sink closes the stream: last
    meta = {name: dict(v) for name, v in log.metadata.items() if name != "perchlink.summary"}
    meta["perchlink.replay"] = {"kind": "model_replay", "source_log": str(log.path), "aircraft": res.aircraft,
                                "actuator_source": res.actuator_source,
                                "initial_state_source": res.initial_state_source,
                                "summary": json.dumps(res.summary)}
    # keep the original channels' schemas (by name) so the copy reads and plots like the original
    for sch in log.schemas.values():
        if sch.encoding == "jsonschema" and S.get(sch.name) is None:
            try:
                S.register(sch.name, json.loads(sch.data))
            except ValueError:
                pass
    schema_of = {cid: log.schemas[c.schema_id].name if c.schema_id in log.schemas else None
                 for cid, c in log.channels.items()}
    rec = (Recorder.mcap(out, metadata=meta, attachments=dict(log.attachments), extra_sinks=sinks)
           if out is not None else Recorder(sinks))
    with rec:
        for cid, _seq, lt, _pt, data in log.iter_records():
            ch = log.channels.get(cid)
            if ch is None:
                continue
            t = lt / 1e9
            if ch.message_encoding == "json":
                try:
                    p = S.loads(data)
                except ValueError:
                    continue
                p.pop("_seq", None)
                rec.message(ch.topic, t, p, schema_of.get(cid))
            else:
                for s in rec.sinks:
                    s.write_raw(ch.topic, t, bytes(data))
        for k, r in enumerate(pred_rows):
            t = float(res.t[k])
            rec.message(PREDICTED_TOPIC, t, r, S.SCHEMA_STATE)
            m = {"t": t}
            m.update({q: float(v[k]) for q, v in res.measured.items()})
            rec.message(MEASURED_TOPIC, t, m)
            e = {"t": t}
            e.update({q: float(v[k]) for q, v in res.error.items()})
            rec.message(ERROR_TOPIC, t, e)

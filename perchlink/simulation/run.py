"""What every run writes besides its states: reproducibility metadata, attachments, and the
batch result fed through a recorder (the same Recorder API the SITL uses)."""

from __future__ import annotations

import math
import platform
from typing import Any

import numpy as np

from ..dynamics.model import ACTUATORS


def run_metadata(model, scenario=None, *, seed: int | None = None, kind: str = "simulate",
                 extra: dict[str, Any] | None = None) -> tuple[dict[str, dict[str, str]], dict[str, str]]:
    """(metadata records, attachments) that make a run reproducible: versions, hashes, seed, inputs."""
    from .. import __version__

    ac = model.aircraft
    meta = {
        "perchlink": {
            "version": __version__, "kind": kind, "seed": "" if seed is None else str(seed),
            "aircraft": ac.name, "aircraft_sha256": ac.sha256,
            "aero_db_sha256": str(getattr(model.db, "meta", {}).get("sha256", "")) if hasattr(model.db, "meta") else "",
            "scenario": scenario.name if scenario else "", "python": platform.python_version(),
            "numpy": np.__version__,
        }
    }
    if extra:
        meta["perchlink"].update({k: str(v) for k, v in extra.items()})
    att = {"aircraft.toml": ac.text}
    if scenario is not None and scenario.text:
        att["scenario.toml"] = scenario.text
    return meta, att


_CMD_KEYS = tuple(n + "_cmd" for n in ACTUATORS)


def record_result(recorder, result, *, telemetry=None) -> None:
    """Write a batch SimResult through a Recorder: /sim/state every sample, /sim/command whenever a
    command changes, /sim/event for phases and contact events (``result.events``: (t, kind, text) or
    (t, kind, text, fields)); ``telemetry(t, record)`` (optional) emits sensor data."""
    last = None
    events = list(result.events)
    ei = 0
    for rec in result.records:
        t = rec["t"]
        while ei < len(events) and events[ei][0] <= t + 1e-12:
            _event(recorder, events[ei])
            ei += 1
        cmd = tuple(map(rec.__getitem__, _CMD_KEYS))
        if cmd != last:
            recorder.command(t, {"t": t, "source": "scenario", **dict(zip(ACTUATORS, cmd))})
            last = cmd
        recorder.state(t, rec)
        if telemetry is not None:
            telemetry(t, rec)
    for e in events[ei:]:
        _event(recorder, e)


def _event(recorder, e) -> None:
    te, kind, text = e[:3]
    recorder.event(te, kind, text, **(e[3] if len(e) > 3 else {}))


def degrees(rec: dict) -> dict:
    """A /sim/state-like record with angles in degrees (for people: tables and plots)."""
    out = {}
    for k, v in rec.items():
        if k in ("alpha", "theta", "gamma", "q") or k.split("_cmd")[0] in ACTUATORS[:5]:
            out[k + "_deg"] = math.degrees(v)
        else:
            out[k] = v
    return out

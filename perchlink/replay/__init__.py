"""perchlink.replay: play a recording back.

* Telemetry replay (:class:`TelemetryReplay`): the recorded MAVLink stream re-emitted over UDP/TCP
  with the recorded timing, for ground stations and tools (docs/replay.md).
* Model replay (:func:`model_replay`): the recorded actuator positions run through the simulator
  core and the prediction compared with the measurement.
"""

from .source import ReplaySource, load_source
from .telemetry import DEFAULT_OUT, ReplayFrame, ReplayStats, TelemetryReplay, parse_speed

__all__ = ["TelemetryReplay", "ReplayFrame", "ReplayStats", "ReplaySource", "load_source", "parse_speed",
           "DEFAULT_OUT"]

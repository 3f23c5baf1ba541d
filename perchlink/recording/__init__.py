"""perchlink.recording: one recording path for every run (batch simulation or SITL).

Writing: :class:`Recorder` fans out to sinks (:class:`McapSink`, ...). Reading:
:func:`read_log` gives a :class:`Log` of numpy arrays. See docs/recording.md.
"""

from .mcap_sink import McapSink
from .reader import Log, LogError, read_log
from .recorder import Recorder, Sink
from .schemas import COMMAND_TOPIC, EVENT_TOPIC, RAW_TOPICS, STATE_TOPIC

__all__ = ["Recorder", "Sink", "McapSink", "read_log", "Log", "LogError",
           "STATE_TOPIC", "COMMAND_TOPIC", "EVENT_TOPIC", "RAW_TOPICS"]

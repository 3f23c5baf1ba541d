"""perchlink.sitl: the simulated vehicle on MAVLink 2 (UDP), for ground stations and offboard autopilots.

:class:`SitlServer` runs the loop (pacing, lockstep, logging); :class:`MavlinkAdapter` does the
MAVLink side (telemetry, commands, parameters, signing, counters). See docs/sitl.md.
"""

from .adapter import DEFAULT_SERVOS, MavlinkAdapter, load_signing_key, parse_link
from .server import SitlServer, SitlStats, initial_point

__all__ = ["SitlServer", "SitlStats", "MavlinkAdapter", "initial_point", "load_signing_key", "parse_link",
           "DEFAULT_SERVOS"]

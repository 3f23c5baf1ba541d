"""What the physics says after a SITL step, for both loops (the standalone :class:`~perchlink.sitl.server.SitlServer`
and the ArduPilot JSON backend, :class:`~perchlink.sitl.ardupilot.JsonBackend`): one piece of code, two sets of
sinks.

- **Contact** (:class:`perchlink.dynamics.contact.ContactMonitor`: touchdown, lift-off, perch capture or miss,
  crash, rest): a log event each (kind, text and the event's fields) and a STATUSTEXT (NOTICE; a missed perch
  WARNING); a crash stops the physics (the loop's ``halt``).
- **Aerodynamics outside the table** (:class:`perchlink.dynamics.envelope.EnvelopeWatch`, the check whose
  events ``perchlink simulate`` logs): an ``aero`` log event where an axis leaves the table and where it comes
  back (the same texts as simulate's, at most ``MAX_EVENTS`` per axis), and a short STATUSTEXT, rate-limited
  per axis on simulation time: ``alpha 16.4 deg beyond the table (16 deg): post-stall model`` (WARNING) and
  ``alpha back inside the table (peak 18.2 deg, 1.3 s outside)`` (INFO). Within
  :data:`AERO_TEXT_INTERVAL_S` of that axis's last leaving text, an excursion of it is not announced (neither
  its leaving nor its return); the axis's next leaving text counts those held back. The log has them (up to
  ``MAX_EVENTS`` per axis, as simulate's).
"""

from __future__ import annotations

import math

from ..dynamics.envelope import EnvelopeWatch, point_envelope
from ..dynamics.model import ACTUATORS

#: Simulation seconds between two STATUSTEXTs announcing that the aerodynamics left the table.
AERO_TEXT_INTERVAL_S = 2.0

#: MAV_SEVERITY values (MAVLink common.xml), without importing pymavlink here
WARNING, NOTICE, INFO = 4, 5, 6
_TREATMENT = {"post_stall": "post-stall model", "clamped": "clamped to the table's edge"}


class PhysicsEvents:
    """Contact and aerodynamic-table events of a FlightCore, after every step (or frame).

    ``model``: the loop's model (its envelope); ``monitor``: a ContactMonitor or None; ``event(kind, text,
    **fields)``: the log; ``statustext(text, severity)``: the ground stations (may do nothing);
    ``halt(text)``: a crash stops the physics. :meth:`check` takes the core (a loop may replace it).
    """

    def __init__(self, model, monitor, *, event, statustext, halt, text_interval_s: float = AERO_TEXT_INTERVAL_S):
        self.monitor = monitor
        self.watch = EnvelopeWatch(model)
        self.event, self.statustext, self.halt = event, statustext, halt
        self.text_interval_s = float(text_interval_s)
        self.contact_events = 0
        self.aero_events = 0
        self.aero_texts = 0
        self._next_text_t: dict[str, float] = {}  # axis -> simulation time of its next leaving text
        self._held: dict[str, int] = {}  # axis -> its excursions not announced since its last leaving text
        self._announced: dict[str, dict] = {}  # axis -> {"peak": record, "t0": s} while an announced one lasts
        # the cheap test that a step is inside the table: alpha strictly within the table's alpha range (1e-6 rad
        # inside the edges) and the actuator positions of the last step judged inside on every other axis
        r = point_envelope(model, math.pi / 2, {}).get("alpha")
        self._alpha_in = ((math.radians(r["table_deg"][0]) + 1e-6, math.radians(r["table_deg"][1]) - 1e-6)
                          if r is not None else (0.0, 0.0))
        self._act_in = None
        self._t_last = -math.inf

    def reset(self) -> None:
        """Back to the start (a reset or restart): the grasp released; the table check goes on."""
        if self.monitor is not None:
            self.monitor.reset()

    def check(self, core) -> None:
        """The events of the step just taken by ``core``."""
        if self.monitor is not None:
            for e in core.contact_events(self.monitor):
                self.contact_events += 1
                fields = {k: v for k, v in e.items() if k not in ("t", "kind", "text")}
                self.event(e["kind"], e["text"], **fields)
                if e["kind"] == "crash":
                    self.halt(e["text"])
                else:
                    self.statustext(e["text"], WARNING if e["kind"] == "perch_miss" else NOTICE)
        loads = core.loads
        w = self.watch
        if core.t < self._t_last:  # the clock went back (ArduPilot restarted: a new run from t = 0)
            self._next_text_t.clear()
            w.clock_back()
        self._t_last = core.t
        act, alpha = core.act_list, loads.alpha
        lo, hi = self._alpha_in
        env = w.env
        for _, kind, text in w.sample(core.t, alpha, lambda: dict(zip(ACTUATORS, act)), loads.V,
                                      lo < alpha < hi and act == self._act_in):
            self.aero_events += 1
            self.event(kind, text)
        if w.env is not env:  # judged: these positions are inside on the other axes, or not
            self._act_in = act if all(k == "alpha" for k in w.env) else None
        if w.outside or w.changes:
            self._aero_texts(core.t)

    def _aero_texts(self, t: float) -> None:
        w, ann = self.watch, self._announced
        for name, r in w.env.items():  # the peak of each announced excursion
            a = ann.get(name)
            if a is not None and abs(r["beyond_deg"]) > abs(a["peak"]["beyond_deg"]):
                a["peak"] = r
        for name, leaving in w.changes:
            if leaving:
                if t < self._next_text_t.get(name, -math.inf):
                    self._held[name] = self._held.get(name, 0) + 1
                    continue
                r = w.env[name]
                lo, hi = r["table_deg"]
                edge = hi if r["beyond_deg"] > 0 else lo
                held = self._held.pop(name, 0)
                more = f" (+{held} more not announced)" if held else ""
                self.statustext(f"{name} {r['value_deg']:.4g} deg beyond the table ({edge:g} deg): "
                                f"{_TREATMENT.get(r['treatment'], r['treatment'])}{more}", WARNING)
                self.aero_texts += 1
                self._next_text_t[name] = t + self.text_interval_s
                ann[name] = {"peak": r, "t0": t}
            elif name in ann:
                a = ann.pop(name)
                self.statustext(f"{name} back inside the table (peak {a['peak']['value_deg']:.4g} deg, "
                                f"{t - a['t0']:.3g} s outside)", INFO)
                self.aero_texts += 1


__all__ = ["AERO_TEXT_INTERVAL_S", "PhysicsEvents"]

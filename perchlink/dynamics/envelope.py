"""Where a result stands against the aerodynamic model's validity: inside the table, past stall, clamped.

``model.envelope(alpha, config)`` (:meth:`perchlink.dynamics.model.FlightModel.envelope`, and the
coefficient model's) gives, per axis outside the table, its value, the table's range, how far beyond
(degrees) and the treatment: ``"post_stall"`` for alpha beyond the lifting-line table (the flat-plate /
Viterna blend of :mod:`perchlink.aero.post_stall`, or the coefficient aircraft's sigmoid) and
``"clamped"`` for a morph or control axis outside its table (the table's edge value is used). Here:
the status word every command reports, one-line descriptions, and the same for a whole run (summary
and log events).
"""

from __future__ import annotations

#: Aerodynamic status of a point, best first.
STATUSES = {
    "ok": "inside the aerodynamic table",
    "post_stall": "angle of attack beyond the lifting-line table: the post-stall blend model, not the table",
    "out_of_table": "a morph or control axis outside the aerodynamic table: clamped to its edge value",
}


def point_envelope(model, alpha: float, config: dict[str, float]) -> dict[str, dict]:
    """``model.envelope`` ({} for a model without one)."""
    f = getattr(model, "envelope", None)
    return f(alpha, config) if f is not None else {}


def envelope_status(env: dict[str, dict]) -> str:
    """"out_of_table" if any axis is clamped, else "post_stall" if alpha is past the table, else "ok"."""
    if any(r["treatment"] == "clamped" for r in env.values()):
        return "out_of_table"
    return "post_stall" if env else "ok"


def describe(name: str, r: dict) -> str:
    """One line: ``alpha 30 deg is 14 deg beyond the table [-6, 16] deg: post_stall (flat-plate ...)``."""
    lo, hi = r["table_deg"]
    return (f"{name} {r['value_deg']:.4g} deg is {abs(r['beyond_deg']):.3g} deg "
            f"{'above' if r['beyond_deg'] > 0 else 'below'} the table [{lo:.4g}, {hi:.4g}] deg: "
            f"{r['treatment']} ({r['model']})")


#: Leave/return events logged per axis and run; further crossings are counted in the summary only.
MAX_EVENTS = 20
#: Below this airspeed (m/s) the angle of attack means nothing (an aircraft at rest on the ground or on its
#: perch: atan2 of a creeping velocity) and the aerodynamic loads are negligible: such samples are not judged.
V_AERO_MIN = 1.0


ORDER = list(STATUSES)  # best first


class EnvelopeWatch:
    """A run's excursions outside the table, sample by sample (a batch run's samples, or a SITL's steps as
    they are taken): :meth:`sample` returns the ``(t, "aero", text)`` events of that sample (an axis leaving
    the table, coming back; at most :data:`MAX_EVENTS` per axis, then one note), :meth:`summary` the
    run's ``aero_status`` and ``out_of_table`` so far. Time outside is sample-and-hold: a sample found
    outside counts until the next sample."""

    def __init__(self, model):
        self.model = model
        self.out: dict[str, dict] = {}
        self.events: list[tuple[float, str, str]] = []
        self.worst = "ok"
        self._out_prev: dict[str, bool] = {}
        self._pending: tuple[float, list[str]] | None = None  # (t, axes outside) of the last judged sample
        #: The last judged sample's envelope ({} inside) and its changes: (axis, True leaving / False back)
        self.env: dict[str, dict] = {}
        self.changes: list[tuple[str, bool]] = []

    def clock_back(self) -> None:
        """The run's clock went back (a SITL peer restarted at t = 0): the time outside is not carried across."""
        self._pending = None

    @property
    def outside(self) -> bool:
        """Whether an axis was outside the table at the last sample judged."""
        return any(self._out_prev.values())

    def sample(self, t: float, alpha: float, config, V: float | None = None, inside: bool | None = None
               ) -> list[tuple[float, str, str]]:
        """One sample at time ``t``: ``alpha``, ``config`` (a dict actuator -> SI value, or a callable giving
        it: only called when the sample is judged), airspeed ``V`` (below :data:`V_AERO_MIN`: at rest, not
        judged), ``inside``: True when the caller knows every axis is inside the table (skipped while no
        axis is out). Returns this sample's events (also appended to :attr:`events`)."""
        pend, self._pending = self._pending, None
        if self.changes:
            self.changes = []
        if pend is not None:
            dt = t - pend[0]
            for name in pend[1]:
                self.out[name]["duration_s"] += dt
        if inside and not self.outside:
            return []
        if V is not None and not V >= V_AERO_MIN:
            return []
        cfg = config() if callable(config) else config
        env = self.env = point_envelope(self.model, alpha, cfg)
        st = envelope_status(env)
        if ORDER.index(st) > ORDER.index(self.worst):
            self.worst = st
        events: list[tuple[float, str, str]] = []
        out, prev = self.out, self._out_prev
        for name in set(env) | set(prev):
            r = env.get(name)
            was_out = prev.get(name, False)
            if r is not None:
                o = out.get(name)
                if o is None:
                    o = out[name] = {"table_deg": r["table_deg"], "treatment": r["treatment"], "model": r["model"],
                                     "beyond_deg": 0.0, "value_deg": r["value_deg"], "t_s": t,
                                     "first_t_s": t, "duration_s": 0.0}
                if abs(r["beyond_deg"]) > abs(o["beyond_deg"]):
                    o.update(beyond_deg=r["beyond_deg"], value_deg=r["value_deg"], t_s=t)
                if not was_out:
                    self.changes.append((name, True))
                    o["exits"] = o.get("exits", 0) + 1
                    if o["exits"] <= MAX_EVENTS:
                        events.append((t, "aero", "leaves the aerodynamic table: " + describe(name, r)))
                    elif o["exits"] == MAX_EVENTS + 1:
                        events.append((t, "aero", f"{name}: further excursions outside the aerodynamic "
                                                  "table not logged (see the run summary)"))
                prev[name] = True
            elif was_out:
                self.changes.append((name, False))
                if out[name]["exits"] <= MAX_EVENTS:
                    events.append((t, "aero", f"{name} back inside the aerodynamic table"))
                prev[name] = False
        if env:
            self._pending = (t, list(env))
        self.events.extend(events)
        return events

    def summary(self) -> dict:
        """``aero_status`` (the worst status met) and ``out_of_table`` (per axis: the farthest excursion, its
        value and time, the time spent outside, the treatment, the number of exits)."""
        return {"aero_status": self.worst, "out_of_table": self.out}


def run_envelope(model, t, alpha, act, actuators, V=None) -> tuple[dict, list[tuple[float, str, str]]]:
    """A run's excursions outside the table from its samples (time ``t``, ``alpha``, actuator rows ``act``
    in the order ``actuators``): (summary, events), by :class:`EnvelopeWatch` over the samples. Summary:
    ``aero_status`` (the worst status met) and ``out_of_table`` (per axis: the farthest excursion, its value
    and time, the time spent outside, the treatment); events ``(t, "aero", text)`` where an axis leaves the
    table and where it comes back (at most :data:`MAX_EVENTS` per axis: a run dithering about an edge says
    so once, the summary has the rest). ``V``: the airspeed of each sample; samples below
    :data:`V_AERO_MIN` are skipped (at rest)."""
    watch = EnvelopeWatch(model)
    n = len(t)
    # samples inside the table on every axis while no axis is out change nothing: found at once where the
    # model can say so (FlightModel.inside_mask), the others looked at one by one
    mask = getattr(model, "inside_mask", None)
    inside = mask(alpha, act, actuators).tolist() if mask is not None and n else [False] * n
    for k in range(n):
        watch.sample(float(t[k]), float(alpha[k]), lambda k=k: dict(zip(actuators, (float(x) for x in act[k]))),
                     None if V is None else V[k], inside[k])
    return watch.summary(), watch.events


def summary_lines(summary: dict) -> list[str]:
    """Text lines for a run summary's ``out_of_table`` (empty when the run stayed inside the table)."""
    lines = []
    for name, o in summary.get("out_of_table", {}).items():
        lo, hi = o["table_deg"]
        lines.append(f"  {o['treatment']}: {name} up to {o['value_deg']:.4g} deg ({abs(o['beyond_deg']):.3g} deg "
                     f"{'above' if o['beyond_deg'] > 0 else 'below'} the table [{lo:.4g}, {hi:.4g}] deg) at "
                     f"t = {o['t_s']:.2f} s, {o['duration_s']:.2f} s outside: {o['model']}")
    return lines


__all__ = ["STATUSES", "V_AERO_MIN", "EnvelopeWatch", "point_envelope", "envelope_status", "describe", "run_envelope",
           "summary_lines"]

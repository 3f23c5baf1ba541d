"""Playing a scenario's timed commands in the SITL, on simulation time, with the ground station
able to take any actuator over.

The schedules are those of the batch simulator (:func:`perchlink.simulation.scenario.command_schedules`:
maneuver trims, steps, ramps, doublets). Before each physics step of ``dt`` the player sets, for every
actuator it still owns, the command to the schedule's value at the END of the step (a step of the
schedule at that instant not yet taken) and the actuator's rate for that step: while the actuator is
on the schedule (within :data:`TRACKING` of its value at the step's start, where it does not jump),
the rate that reaches the command linearly, never above the rate limit; else (behind it: after a step
of the schedule, a ramp faster than the rate, a hand-back) the rate limit, stopping at the command.
So the actuator moves as the batch simulator's rate-limited follower of the schedule: a ramp within
the rate limit exactly at every step's end (to rounding; an optimizer's schedule of absolute ramps is
flown knot for knot) and linearly within the step (the chord where a knot falls inside it); a step
on the step grid switches at its time and is followed at the rate limit, arriving within the step
where it does. The actuator's own rate limit is restored when the schedule lets it go; a rate limit
set meanwhile (PARAM_SET ``*_RATE``) is kept as the limit.

Ownership per actuator (docs/sitl.md, "Scenarios"):

``scenario``  the schedule drives the command (the start state of every actuator);
``rc``        an RC_CHANNELS_OVERRIDE or MANUAL_CONTROL holds it; when the override is released or
              times out (RC_TIMEOUT) the actuator goes back to the schedule;
``gcs``       a command from a ground station or the offboard link (DO_SET_ACTUATOR, DO_SET_SERVO,
              HIL_ACTUATOR_CONTROLS with a finite value) took it for the rest of the run.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

from ..dynamics.model import ACTUATORS

SCENARIO, RC, GCS = "scenario", "rc", "gcs"
#: An actuator this close to its schedule's value (rad, throttle fraction) is on it (tracking a ramp).
TRACKING = 1e-9


def _fmt(name: str, v: float) -> str:
    return f"{v:.3g}" if name == "throttle" else f"{math.degrees(v):.2f} deg"


def scenario_phases(sc) -> list[tuple[float, str]]:
    """(time, text) of a scenario's phases: maneuver start/end, each command's start (and end)."""
    out: list[tuple[float, str]] = []
    if sc.maneuver is not None:
        m = sc.maneuver
        out.append((m.t_start, f"maneuver start (alpha {math.degrees(m.alpha_start):g} -> "
                               f"{math.degrees(m.alpha_end):g} deg until t = {m.t_end:g} s)"))
        out.append((m.t_end, "maneuver end"))
    for c in sc.commands:
        unit = (lambda v: f"{v:g}") if c.actuator == "throttle" else (lambda v: f"{math.degrees(v):g} deg")
        if c.kind == "doublet":
            out.append((c.t_start, f"{c.actuator} doublet {unit(c.delta)}, {c.t_end - c.t_start:g} s"))
        else:
            what = f"to {unit(c.value)}" if c.value is not None else f"by {unit(c.delta)}"
            out.append((c.t_start, f"{c.actuator} {c.kind} {what}"
                        + (f" until t = {c.t_end:g} s" if c.kind == "ramp" else "")))
        if c.kind in ("ramp", "doublet"):
            out.append((c.t_end, f"{c.actuator} {c.kind} end"))
    out.append((sc.duration, "scenario end: commands hold their last values"))
    out.sort(key=lambda p: p[0])
    return out


class ScenarioPlayer:
    """Applies ``schedules`` (actuator -> PiecewiseLinear, SI) to a FlightCore on its clock.

    ``announce(kind, text)`` is called for phases (kind ``phase``) and for hand-overs (kind
    ``override``); the server turns those into STATUSTEXT and log events. Scenario time is the
    core's time since its start (``core.t - core.t0``).
    """

    def __init__(self, core, schedules: dict, phases: list[tuple[float, str]], *, name: str = "scenario",
                 announce=None):
        self.core = core
        self.name = name
        self.schedules = {n: schedules[n] for n in ACTUATORS if n in schedules}
        #: actuators whose schedule ever changes (the others never need a command)
        self.active = [n for n, f in self.schedules.items() if len(f.t) > 1 and float(f.v.min()) != float(f.v.max())]
        self.owner = {n: SCENARIO for n in self.schedules}
        self.phases = list(phases)
        self._next_phase = 0
        self.announce = announce or (lambda kind, text: None)
        self.applied = 0  # commands set from the schedules (changes only)
        self._knots = {n: (f.t.tolist(), f.v.tolist()) for n, f in self.schedules.items()}
        #: each actuator's rate limit (the core's rate array holds the per-step rate while the schedule drives)
        self._limit = {n: float(core.rate[core.index[n]]) for n in self.schedules}
        self._written: dict[str, float] = {}  # the per-step rate last written (anything else is a new limit)

    def value(self, name: str, t: float) -> float:
        """The schedule's command for ``name`` at scenario time ``t``, within the current limits."""
        core = self.core
        k = core.index[name]
        v = self.schedules[name](t)
        return min(max(v, float(core.lo[k])), float(core.hi[k]))

    def end_value(self, name: str, t: float, *, before: bool = True) -> float:
        """The schedule's value at ``t`` approached from before (a step at ``t``, to within 1 ns, is not
        yet taken), within the current limits: the command for a step that ends at ``t``. ``before=False``:
        from after (a step at ``t`` taken: the schedule's own value at ``t``)."""
        ts, vs = self._knots[name]
        i = (bisect_left(ts, t - 1e-9) if before else bisect_right(ts, t)) - 1  # the last knot before t
        if i < 0:
            v = vs[0]
        elif i >= len(ts) - 1:
            v = vs[-1]
        else:  # PiecewiseLinear's interpolation, on its segment ending at or after t
            t0, t1 = ts[i], ts[i + 1]
            v = vs[i] + (vs[i + 1] - vs[i]) * (t - t0) / (t1 - t0)
        core = self.core
        k = core.index[name]
        return min(max(v, float(core.lo[k])), float(core.hi[k]))

    def rate_limit(self, name: str) -> float:
        """The actuator's rate limit: the core's rate unless it is the per-step rate this player wrote
        (a rate set by someone else since, e.g. PARAM_SET ``*_RATE``, is the new limit)."""
        r = float(self.core.rate[self.core.index[name]])
        w = self._written.get(name)
        if w is None or r != w:
            self._limit[name] = r
        return self._limit[name]

    def _release(self, name: str) -> None:
        """The schedule no longer drives ``name``: its own rate limit back in the core."""
        if name in self._written:
            self.core.rate[self.core.index[name]] = self.rate_limit(name)
            del self._written[name]

    def before_step(self) -> None:
        """Set the commands (and the step's rates) of the actuators the scenario still owns for the coming
        step; announce the phases that start within it."""
        core = self.core
        t = core.t - core.t0
        dt = core.dt
        tm, te = t + 0.5 * dt, t + dt
        while self._next_phase < len(self.phases) and self.phases[self._next_phase][0] < tm:
            tp, text = self.phases[self._next_phase]
            self._next_phase += 1
            self.announce("phase", f"{self.name} t={tp:g}s: {text}")
        act = core.act_list
        for n in self.active:
            if self.owner[n] != SCENARIO:
                continue
            v = self.end_value(n, te)
            k = core.index[n]
            lim = self.rate_limit(n)
            if abs(act[k] - self.end_value(n, t, before=False)) <= TRACKING:
                # on the schedule (which does not jump here): the rate that arrives at v at the step's end
                # (a hair more, so that it does exactly), capped
                r = min(lim, abs(v - act[k]) / dt * (1.0 + 1e-12))
            else:  # behind it (a step, a ramp faster than the rate, a hand-back): at the limit, stopping at v
                r = lim
            core.rate[k] = self._written[n] = r
            if v != core.cmd[k]:
                core.cmd[k] = v
                self.applied += 1

    def owns(self, name: str) -> bool:
        return self.owner.get(name) == SCENARIO

    def take(self, names, source: str) -> None:
        """A ground station or the offboard link commanded these actuators: theirs from now on."""
        took = [n for n in names if self.owner.get(n, GCS) != GCS]
        for n in took:
            self.owner[n] = GCS
            self._release(n)
        if took:
            self.announce("override", f"{source} has {', '.join(took)}: the {self.name} schedule no longer "
                                      f"drives {'it' if len(took) == 1 else 'them'}")

    def suspend(self, names, source: str) -> None:
        """An RC override holds these actuators for now (back to the schedule when it ends)."""
        took = [n for n in names if self.owner.get(n) == SCENARIO]
        for n in took:
            self.owner[n] = RC
            self._release(n)
        if took:
            self.announce("override", f"{source} overrides {', '.join(took)} (the {self.name} schedule "
                                      f"resumes when the override ends)")

    def resume(self, names) -> list[str]:
        """The RC override of these actuators ended: those the override took from the schedule go back
        to it (their command is set now); returns them."""
        back = [n for n in names if self.owner.get(n) == RC]
        core = self.core
        tm = core.t - core.t0 + 0.5 * core.dt
        for n in back:
            self.owner[n] = SCENARIO
            core.set_command(n, self.value(n, tm))
        if back:
            self.announce("override", f"{', '.join(back)} back on the {self.name} schedule "
                                      f"({', '.join(_fmt(n, self.value(n, tm)) for n in back)})")
        return back


__all__ = ["ScenarioPlayer", "scenario_phases", "SCENARIO", "RC", "GCS"]

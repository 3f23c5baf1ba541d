"""Playing a scenario's timed commands in the SITL, on simulation time, with the ground station
able to take any actuator over.

The schedules are those of the batch simulator (:func:`perchlink.simulation.scenario.command_schedules`:
maneuver trims, steps, ramps, doublets). Before each physics step of ``dt`` the player sets the
command of every actuator it still owns to the schedule's value at the middle of the step (the
FlightCore holds a command over a step, so a ramp is followed to within half a step, and a step on
the step grid switches at its time exactly).

Ownership per actuator (docs/sitl.md, "Scenarios"):

``scenario``  the schedule drives the command (the start state of every actuator);
``rc``        an RC_CHANNELS_OVERRIDE or MANUAL_CONTROL holds it; when the override is released or
              times out (RC_TIMEOUT) the actuator goes back to the schedule;
``gcs``       a command from a ground station or the offboard link (DO_SET_ACTUATOR, DO_SET_SERVO,
              HIL_ACTUATOR_CONTROLS with a finite value) took it for the rest of the run.
"""

from __future__ import annotations

import math

from ..dynamics.model import ACTUATORS

SCENARIO, RC, GCS = "scenario", "rc", "gcs"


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

    def value(self, name: str, t: float) -> float:
        """The schedule's command for ``name`` at scenario time ``t``, within the current limits."""
        core = self.core
        k = core.index[name]
        v = self.schedules[name](t)
        return min(max(v, float(core.lo[k])), float(core.hi[k]))

    def before_step(self) -> None:
        """Set the commands of the actuators the scenario still owns for the coming step; announce
        the phases that start within it."""
        core = self.core
        t = core.t - core.t0
        tm = t + 0.5 * core.dt
        while self._next_phase < len(self.phases) and self.phases[self._next_phase][0] < tm:
            tp, text = self.phases[self._next_phase]
            self._next_phase += 1
            self.announce("phase", f"{self.name} t={tp:g}s: {text}")
        for n in self.active:
            if self.owner[n] != SCENARIO:
                continue
            v = self.value(n, tm)
            k = core.index[n]
            if v != core.cmd[k]:
                core.set_command(n, v)
                self.applied += 1

    def owns(self, name: str) -> bool:
        return self.owner.get(name) == SCENARIO

    def take(self, names, source: str) -> None:
        """A ground station or the offboard link commanded these actuators: theirs from now on."""
        took = [n for n in names if self.owner.get(n, GCS) != GCS]
        for n in took:
            self.owner[n] = GCS
        if took:
            self.announce("override", f"{source} has {', '.join(took)}: the {self.name} schedule no longer "
                                      f"drives {'it' if len(took) == 1 else 'them'}")

    def suspend(self, names, source: str) -> None:
        """An RC override holds these actuators for now (back to the schedule when it ends)."""
        took = [n for n in names if self.owner.get(n) == SCENARIO]
        for n in took:
            self.owner[n] = RC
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

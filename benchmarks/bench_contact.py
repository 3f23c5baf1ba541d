"""What ground and perch contact cost (perchlink.dynamics.contact), as ratios against baselines run in the
same process (best of several runs; the machine is shared):

* the right-hand side with no contact set, against the same ``FlightModel._rhs`` with the contact lines
  taken out of its source (the code before the hook): what free flight pays for the hook;
* the right-hand side with the ground set and the aircraft at 100 m (the one-comparison path), and on
  its gear on the ground (spring-damper, friction), against no contact;
* a FlightCore (SITL) step followed by the ContactMonitor, against the step alone;
* batch ``simulate`` of the cruise scenario with its ground at altitude 0, against ``contact=False``.

Run: python benchmarks/bench_contact.py
"""

from __future__ import annotations

import copy
import inspect
import math
import textwrap
import time

from perchlink.dynamics import load_model
from perchlink.dynamics.contact import Contact, ContactMonitor
from perchlink.dynamics.model import ACTUATORS, FlightModel
from perchlink.dynamics.trim import trim
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.simulation.simulator import FlightCore, simulate, trim_state, with_contact


def interleaved(fns: dict, rounds: int = 21) -> dict:
    """Best time of each callable, measured in turns (a load that comes and goes hits all alike)."""
    out = {k: float("inf") for k in fns}
    keys = list(fns)
    for r in range(rounds):
        for k in keys[r % len(keys):] + keys[:r % len(keys)]:  # each goes first in turn
            fn = fns[k]
            t0 = time.perf_counter()
            fn()
            out[k] = min(out[k], time.perf_counter() - t0)
    return out


def best(fn, repeat: int = 7) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def without_hook():
    """FlightModel with ``_rhs`` recompiled from its source minus the contact lines (None if they moved)."""
    src = textwrap.dedent(inspect.getsource(FlightModel._rhs))
    hook = ("        if self.contact is not None and z >= self.contact.z_active:  # ground, perch: before the "
            "alpha-dot solve\n"
            "            fx, fz, my = self.contact.loads(t, y, tb, tt, sv, fx, fz, my)\n")
    rest = ("            if self.contact is None:\n"
            "                raise FloatingPointError(\"airspeed fell to zero: the model is not valid at rest\")\n"
            "            V = 1e-3  # at rest on the gear or the perch: aerodynamic loads ~1e-7 N, the rate terms "
            "finite\n")
    src = textwrap.indent(src, "    ")
    if hook not in src or rest not in src:
        return None
    src = src.replace(hook, "").replace(rest, "            raise FloatingPointError(\"airspeed fell to zero\")\n")
    ns: dict = {}
    import perchlink.dynamics.model as mod

    exec(compile("class _Before(FlightModel):\n" + src, "<rhs before the contact hook>", "exec"), vars(mod), ns)
    return ns["_Before"]


def main() -> None:
    model = load_model(progress=True)
    tp = trim(model, math.radians(4), {})
    y = trim_state(tp).tolist()
    act = [tp.config[n] for n in ACTUATORS]
    zr = [0.0] * 6
    n = 300  # short blocks, many rounds: the best block of each is one the shared machine left alone

    def calls(m, yy):
        return lambda: [m.rhs(0.0, yy, act, zr) for _ in range(n)]

    c = Contact(model.aircraft, ground=0.0)
    mc = with_contact(model, c)
    h = 0.272  # on the gear (the stance of tests/test_contact.py), rolling at 2 m/s
    th = math.radians(4.1)
    yg = [2.0 * math.cos(th), 2.0 * math.sin(th), 0.0, th, 0.0, -h]
    fns = {"free": calls(model, y), "high": calls(mc, y), "gear": calls(mc, yg)}
    Before = without_hook()
    if Before is not None:
        old = copy.copy(model)  # the same instance state (tables, caches), the code before the hook
        old.__class__ = Before
        fns["before"] = calls(old, y)
    w = {k: v / n for k, v in interleaved(fns, 200).items()}
    free = w["free"]
    if Before is not None:
        print(f"right-hand side, free flight: {free * 1e6:.2f} us per call; before the contact hook "
              f"{w['before'] * 1e6:.2f} us: ratio {free / w['before']:.3f}")
    else:
        print("right-hand side before the contact hook: not rebuilt (the hook's lines changed)")
    print(f"ground set, aircraft at 100 m: {w['high'] * 1e6:.2f} us per call, ratio {w['high'] / free:.3f} "
          "to no contact")
    print(f"on the gear, rolling at 2 m/s: {w['gear'] * 1e6:.2f} us per call, ratio {w['gear'] / free:.3f} "
          "to free flight")

    steps = 2500

    def fly(m, mon):
        def run():
            core = FlightCore(m, tp)
            for _ in range(steps):
                core.step()
                if mon is not None:
                    core.contact_events(mon)
        return run

    ww = interleaved({"free": fly(model, None), "contact": fly(mc, ContactMonitor(c))}, 7)
    w0, w1 = ww["free"], ww["contact"]
    print(f"FlightCore step at 100 m: {w0 / steps * 1e6:.1f} us; with the ground and the monitor "
          f"{w1 / steps * 1e6:.1f} us: ratio {w1 / w0:.3f}")
    sc = load_scenario(resolve_scenario("cruise"))
    ww = interleaved({"free": lambda: simulate(model, sc, contact=False), "ground": lambda: simulate(model, sc)}, 5)
    ws, wc = ww["free"], ww["ground"]
    print(f"simulate cruise {sc.duration:g} s: free {ws:.3f} s, with its ground at 0 m {wc:.3f} s: ratio {wc / ws:.3f}")
    sc = load_scenario(resolve_scenario("landing"))
    r = simulate(model, sc)
    wl = best(lambda: simulate(model, sc), 3)
    print(f"simulate landing {sc.duration:g} s (touchdown, roll-out, rest): {wl:.3f} s, {r.nfev} RHS calls, "
          f"{sc.duration / wl:.0f} simulated s per wall s")


if __name__ == "__main__":
    main()

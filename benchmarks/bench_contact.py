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
    hook = ("        if self.contact is not None:  # ground and perch loads about the cg, before the alpha-dot solve\n"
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
    n = 5000

    def per_call(m, yy):
        return best(lambda: [m.rhs(0.0, yy, act, zr) for _ in range(n)]) / n

    free = per_call(model, y)
    Before = without_hook()
    if Before is not None:
        old = Before(model.aircraft, model.db, model.env)
        base = per_call(old, y)
        print(f"right-hand side, free flight: {free * 1e6:.2f} us per call; before the contact hook "
              f"{base * 1e6:.2f} us: ratio {free / base:.3f}")
    else:
        print("right-hand side before the contact hook: not rebuilt (the hook's lines changed)")
    c = Contact(model.aircraft, ground=0.0)
    mc = with_contact(model, c)
    high = per_call(mc, y)
    print(f"ground set, aircraft at 100 m: {high * 1e6:.2f} us per call, ratio {high / free:.3f} to no contact")
    h = 0.272  # on the gear (the stance of tests/test_contact.py)
    th = math.radians(4.1)
    yg = [2.0 * math.cos(th), 2.0 * math.sin(th), 0.0, th, 0.0, -h]
    on = per_call(mc, yg)
    print(f"on the gear, rolling at 2 m/s: {on * 1e6:.2f} us per call, ratio {on / free:.3f} to free flight")

    steps = 2500

    def fly(m, mon):
        def run():
            core = FlightCore(m, tp)
            for _ in range(steps):
                core.step()
                if mon is not None:
                    core.contact_events(mon)
        return run

    w0 = best(fly(model, None), 5)
    w1 = best(fly(mc, ContactMonitor(c)), 5)
    print(f"FlightCore step at 100 m: {w0 / steps * 1e6:.1f} us; with the ground and the monitor "
          f"{w1 / steps * 1e6:.1f} us: ratio {w1 / w0:.3f}")
    sc = load_scenario(resolve_scenario("cruise"))
    ws = best(lambda: simulate(model, sc, contact=False), 3)
    wc = best(lambda: simulate(model, sc), 3)
    print(f"simulate cruise {sc.duration:g} s: free {ws:.3f} s, with its ground at 0 m {wc:.3f} s: ratio {wc / ws:.3f}")
    sc = load_scenario(resolve_scenario("landing"))
    r = simulate(model, sc)
    wl = best(lambda: simulate(model, sc), 3)
    print(f"simulate landing {sc.duration:g} s (touchdown, roll-out, rest): {wl:.3f} s, {r.nfev} RHS calls, "
          f"{sc.duration / wl:.0f} simulated s per wall s")


if __name__ == "__main__":
    main()

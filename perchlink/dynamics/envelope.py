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


def run_envelope(model, t, alpha, act, actuators, V=None) -> tuple[dict, list[tuple[float, str, str]]]:
    """A run's excursions outside the table from its samples (time ``t``, ``alpha``, actuator rows ``act``
    in the order ``actuators``): (summary, events). Summary: ``aero_status`` (the worst status met) and
    ``out_of_table`` (per axis: the farthest excursion, its value and time, the time spent outside, the
    treatment); events ``(t, "aero", text)`` where an axis leaves the table and where it comes back (at most
    :data:`MAX_EVENTS` per axis: a run dithering about an edge says so once, the summary has the rest).
    ``V``: the airspeed of each sample; samples below :data:`V_AERO_MIN` are skipped (at rest)."""
    out: dict[str, dict] = {}
    events: list[tuple[float, str, str]] = []
    inside_prev: dict[str, bool] = {}
    worst = "ok"
    order = list(STATUSES)
    n = len(t)
    # samples inside the table on every axis while no axis is out change nothing: found at once where the
    # model can say so (FlightModel.inside_mask), the others looked at one by one
    mask = getattr(model, "inside_mask", None)
    inside = mask(alpha, act, actuators).tolist() if mask is not None and n else [False] * n
    for k in range(n):
        if inside[k] and not any(inside_prev.values()):
            continue
        if V is not None and not V[k] >= V_AERO_MIN:
            continue
        cfg = dict(zip(actuators, (float(x) for x in act[k])))
        env = point_envelope(model, float(alpha[k]), cfg)
        st = envelope_status(env)
        if order.index(st) > order.index(worst):
            worst = st
        dt = float(t[k + 1] - t[k]) if k + 1 < n else 0.0
        for name in set(env) | set(inside_prev):
            r = env.get(name)
            was_out = inside_prev.get(name, False)
            if r is not None:
                o = out.get(name)
                if o is None:
                    o = out[name] = {"table_deg": r["table_deg"], "treatment": r["treatment"], "model": r["model"],
                                     "beyond_deg": 0.0, "value_deg": r["value_deg"], "t_s": float(t[k]),
                                     "first_t_s": float(t[k]), "duration_s": 0.0}
                if abs(r["beyond_deg"]) > abs(o["beyond_deg"]):
                    o.update(beyond_deg=r["beyond_deg"], value_deg=r["value_deg"], t_s=float(t[k]))
                o["duration_s"] += dt
                if not was_out:
                    o["exits"] = o.get("exits", 0) + 1
                    if o["exits"] <= MAX_EVENTS:
                        events.append((float(t[k]), "aero", "leaves the aerodynamic table: " + describe(name, r)))
                    elif o["exits"] == MAX_EVENTS + 1:
                        events.append((float(t[k]), "aero", f"{name}: further excursions outside the aerodynamic "
                                                            "table not logged (see the run summary)"))
                inside_prev[name] = True
            elif was_out:
                if out[name]["exits"] <= MAX_EVENTS:
                    events.append((float(t[k]), "aero", f"{name} back inside the aerodynamic table"))
                inside_prev[name] = False
    return {"aero_status": worst, "out_of_table": out}, events


def summary_lines(summary: dict) -> list[str]:
    """Text lines for a run summary's ``out_of_table`` (empty when the run stayed inside the table)."""
    lines = []
    for name, o in summary.get("out_of_table", {}).items():
        lo, hi = o["table_deg"]
        lines.append(f"  {o['treatment']}: {name} up to {o['value_deg']:.4g} deg ({abs(o['beyond_deg']):.3g} deg "
                     f"{'above' if o['beyond_deg'] > 0 else 'below'} the table [{lo:.4g}, {hi:.4g}] deg) at "
                     f"t = {o['t_s']:.2f} s, {o['duration_s']:.2f} s outside: {o['model']}")
    return lines


__all__ = ["STATUSES", "V_AERO_MIN", "point_envelope", "envelope_status", "describe", "run_envelope", "summary_lines"]

"""Figures of ``perchlink optimize perch ares --plot DIR``: the ARES-C's optimal perch, frozen and morphing
(trajectory, angle of attack and speed, the morph degrees of freedom, the controls); and the section of
``perchlink report`` that flies the shipped optimized schedules (sim/scenarios/ares_perch*.toml) with
``simulate`` and reports their arrival, capture and morphing-vs-frozen numbers (:func:`perch_section`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import pyplot


def ares_perch_figures(out: str | Path, results: dict) -> list[Path]:
    """Write ares_perch.png (altitude vs distance, alpha, V, morph, controls over time) into ``out``;
    ``results``: {name: AresResult} (e.g. frozen, morphing)."""
    from ..optimize.ares import dense

    plt = pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axs = plt.subplots(3, 2, figsize=(11, 9))
    ax_tr, ax_a, ax_v, ax_m, ax_e, ax_t = axs.ravel()
    for k, (name, r) in enumerate(results.items()):
        d = dense(r)
        col = f"C{k}"
        lab = f"{name} (final {r.final_speed:.2f} m/s, T {r.T:.2f} s)"
        ax_tr.plot(d["x"], d["altitude"] - r.altitude0, "-o", ms=2, color=col, label=lab)
        ax_a.plot(d["t"], d["alpha_deg"], color=col, label=f"{name} alpha")
        ax_a.plot(d["t"], d["theta_deg"], "--", color=col, lw=1, label=f"{name} pitch")
        ax_v.plot(d["t"], d["V"], color=col, label=name)
        for ls, n in zip(("-", "--", ":"), ("iota", "theta_b", "theta_t")):
            ax_m.plot(d["t"], d["act"][n], ls, color=col, label=f"{name} {n}")
        ax_e.plot(d["t"], d["act"]["delta_e"], color=col, label=name)
        ax_t.plot(d["t"], d["act"]["throttle"], color=col, label=name)
    ax_tr.set(xlabel="distance (m)", ylabel="altitude change (m)", title="trajectory (cg, knots)")
    ax_a.set(xlabel="t (s)", ylabel="deg", title="angle of attack (table: -6..16 deg) and pitch")
    ax_v.set(xlabel="t (s)", ylabel="m/s", title="airspeed")
    ax_m.set(xlabel="t (s)", ylabel="deg", title="morph: iota, theta_b, theta_t")
    ax_e.set(xlabel="t (s)", ylabel="deg", title="ruddervator (delta_e)")
    ax_t.set(xlabel="t (s)", ylabel="-", title="throttle")
    for ax in axs.ravel():
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    p = out / "ares_perch.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return [p]


# ------------------------------------------------------------------ the shipped optimized perch in `perchlink report`

#: The optimized ARES-C perch schedules `perchlink report` flies (written by `perchlink optimize perch ares
#: --out sim/scenarios/ares_perch.toml`), by label.
SHIPPED_PERCH = {"morphing": "ares_perch.toml", "frozen": "ares_perch_frozen.toml"}
#: The re-simulation's tolerance (the optimizer's own check of its schedules: RK45 at rtol = atol = 1e-9).
PERCH_RTOL = 1e-9


def shipped_perch_paths() -> dict[str, Path]:
    """{label: path} of the shipped optimized perch scenarios that exist (sim/scenarios/ares_perch*.toml)."""
    from .. import SIM_DIR

    d = SIM_DIR / "scenarios"
    return {k: d / n for k, n in SHIPPED_PERCH.items() if (d / n).is_file()}


def perch_numbers(model, result) -> dict:
    """What the report says about one flown perch schedule (a SimResult of ``simulate``): the arrival (the perch
    capture if there is one, else the run's end): its time, airspeed, ground speed and altitude change; the peak
    angle of attack up to it (flying samples, V >= 1 m/s); the capture outcome (captured, or missed: the perch
    point's closest approach and its speed there against the capture speed; or no perch in the scenario);
    where the aerodynamics left the table."""
    from ..dynamics.envelope import V_AERO_MIN, run_envelope
    from ..dynamics.model import ACTUATORS

    t = result.t
    V = result.column("V")
    alpha = result.column("alpha")
    z = result.y[:, 5]
    cs = result.contact_summary()
    cap = next((e for e in cs["contact_events"] if e["kind"] == "perch"), None)
    k = len(t) - 1 if cap is None else int(np.searchsorted(t, cap["t"], side="right")) - 1
    k = max(k, 0)
    flying = V[:k + 1] >= V_AERO_MIN
    perch = cs.get("perch")
    if perch is None:
        outcome = "no perch target in the scenario"
    elif perch["captured"]:
        outcome = f"captured at t = {cap['t']:.3f} s ({cap['distance_m'] * 100:.1f} cm off the perch)"
    else:  # the perch point's closest approach over the whole run (the simulate summary's)
        c = perch["closest"]
        outcome = (f"missed: the perch point passed {c['distance_m']:.3f} m from the perch at {c['speed_m_s']:.2f} m/s "
                   f"(t = {c['t']:.3f} s; capture within {result.scenario.perch.capture_radius:g} m)")
    aero, _ = run_envelope(model, t, alpha, result.act, ACTUATORS, V=V)
    out = {"scenario": result.scenario.name if result.scenario is not None else "",
           "arrival": "perch capture" if cap is not None else "end of the schedule",
           "t_arrival_s": float(cap["t"] if cap is not None else t[-1]),
           "airspeed_arrival_m_s": float(V[k]),
           "ground_speed_arrival_m_s": float(cap["speed_m_s"]) if cap is not None else None,
           "altitude_change_m": float(-(z[k] - z[0])),
           "alpha_peak_deg": math.degrees(float(alpha[:k + 1][flying].max())) if flying.any() else math.nan,
           "captured": bool(cap is not None), "outcome": outcome,
           "aero_status": aero["aero_status"], "out_of_table": aero["out_of_table"],
           "landed": cs.get("landed"), "stopped": cs.get("stopped")}
    if perch is not None:
        out["perch"] = perch
    return out


def perch_section(model, out: str | Path, paths: dict[str, Path] | None = None) -> dict:
    """The report's section on the optimized ARES-C perch: each schedule (``paths``: {label: scenario file},
    default :func:`shipped_perch_paths`) flown by ``simulate`` (RK45, rtol 1e-9; no re-solve), its numbers
    (:func:`perch_numbers`), morphing against frozen, and ``ares_perch_flown.png`` (both trajectories, airspeed,
    angle of attack, the morph). Returns ``{"runs", "difference", "figure", "lines"}`` (``lines``: Markdown);
    without any scenario only a line saying they are absent."""
    from ..simulation.scenario import load_scenario
    from ..simulation.simulator import simulate

    paths = shipped_perch_paths() if paths is None else dict(paths)
    head = ["## The optimized ARES-C perch (flown by simulate)", ""]
    if not paths:
        return {"runs": {}, "difference": None, "figure": None,
                "lines": head + ["The optimized perch scenarios (sim/scenarios/ares_perch.toml, ares_perch_frozen.toml,"
                                 " written by `perchlink optimize perch ares --out`) are absent: not flown.", ""]}
    results, runs = {}, {}
    for label, p in paths.items():
        sc = load_scenario(p)
        results[label] = r = simulate(model, sc, rtol=PERCH_RTOL, atol=PERCH_RTOL)
        runs[label] = {"file": Path(p).name, **perch_numbers(model, r)}
    diff = None
    if "morphing" in runs and "frozen" in runs:
        m, f = runs["morphing"], runs["frozen"]
        diff = {k: m[k] - f[k] for k in ("airspeed_arrival_m_s", "t_arrival_s", "altitude_change_m", "alpha_peak_deg")}
    fig = _perch_figure(Path(out), results, runs)
    lines = head + [f"Each schedule flown open loop by `perchlink simulate`'s RK45 (rtol {PERCH_RTOL:g}) on aircraft "
                    f"`{model.aircraft.name}`; the arrival is the perch capture, else the schedule's end (alpha peak: "
                    "up to the arrival, flying samples).", "",
                    "| run | file | arrival | time (s) | airspeed (m/s) | altitude change (m) | alpha peak (deg) | "
                    "perch | aerodynamics |", "|---|---|---|---|---|---|---|---|---|"]
    for label, v in runs.items():
        lines.append(f"| {label} | `{v['file']}` | {v['arrival']} | {v['t_arrival_s']:.3f} | "
                     f"{v['airspeed_arrival_m_s']:.3f} | {v['altitude_change_m']:+.3f} | {v['alpha_peak_deg']:.2f} | "
                     f"{v['outcome']} | {v['aero_status']} |")
    if diff is not None:
        lines += ["", f"Morphing - frozen: arrival airspeed {diff['airspeed_arrival_m_s']:+.3f} m/s, time "
                      f"{diff['t_arrival_s']:+.3f} s, altitude change {diff['altitude_change_m']:+.3f} m, alpha peak "
                      f"{diff['alpha_peak_deg']:+.2f} deg."]
    for label, v in runs.items():
        for name, o in v["out_of_table"].items():
            lines.append(f"- {label} (the whole run): {o['treatment']} {name} up to {o['value_deg']:.4g} deg (table "
                         f"{o['table_deg'][0]:.4g}..{o['table_deg'][1]:.4g} deg), {o['duration_s']:.2f} s outside")
    lines += ["", f"![ares_perch_flown]({fig.name})", ""]
    return {"runs": runs, "difference": diff, "figure": str(fig), "lines": lines}


def _perch_figure(out: Path, results: dict, runs: dict) -> Path:
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    fig, axs = plt.subplots(2, 2, figsize=(11, 7))
    ax_tr, ax_v, ax_a, ax_m = axs.ravel()
    for k, (label, r) in enumerate(results.items()):
        col, v = f"C{k}", runs[label]
        x, alt = r.y[:, 4], -r.y[:, 5]
        ax_tr.plot(x, alt - alt[0], color=col, label=f"{label}: {v['arrival']} at {v['airspeed_arrival_m_s']:.2f} m/s")
        if "perch" in v:
            ax_tr.plot([v["perch"]["x_m"]], [v["perch"]["altitude_m"] - alt[0]], "*", color=col, ms=12)
        ax_v.plot(r.t, r.column("V"), color=col, label=label)
        ax_a.plot(r.t, np.degrees(r.column("alpha")), color=col, label=label)
        for ls, n in zip(("-", "--", ":"), ("iota", "theta_b", "theta_t")):
            ax_m.plot(r.t, np.degrees(r.column(n)), ls, color=col, label=f"{label} {n}")
        for a in (ax_v, ax_a):
            a.axvline(v["t_arrival_s"], color=col, lw=0.8, ls=":")
    ax_tr.set(xlabel="distance (m)", ylabel="altitude change (m)", title="trajectory (cg; perch *)")
    ax_v.set(xlabel="t (s)", ylabel="m/s", title="airspeed (arrival dotted)")
    ax_a.set(xlabel="t (s)", ylabel="deg", title="angle of attack")
    ax_m.set(xlabel="t (s)", ylabel="deg", title="morph: iota, theta_b, theta_t")
    for a in axs.ravel():
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    p = out / "ares_perch_flown.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p

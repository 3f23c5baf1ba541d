"""``perchlink report``: the paper's study as figures (PNG) and a Markdown page.

Trim curves (Fig. 9), eigenvalue migration with trim alpha (Fig. 10) and along the maneuvers
(Fig. 13), trim change along the maneuvers (Fig. 12), and the perch vs pitch-up trajectories,
velocities and angle of attack (Figs. 14-16); the optimized ARES-C perch, morphing and frozen, flown by
simulate from the shipped schedules (:func:`.ares_perch.perch_section`); and the page "the paper's
claims" (``claims.md``, :mod:`.claims`): each stated result, its figure, perchlink's number and pass/fail.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import pyplot as _plt


def plot_eigen_migration(series: dict[str, list[dict]], path: str | Path, title: str = "Eigenvalue migration") -> Path:
    """Poles in the complex plane for each series (a list of `perchlink modes` records)."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    markers = ["o", "."]
    for k, (label, recs) in enumerate(series.items()):
        for name, a in (("short_period", ax[0]), ("phugoid", ax[1]), ("real", ax[0])):
            pts = [(e[0], e[1]) for r in recs for m in r["modes"] if m["name"] == name for e in m["eigenvalues"]]
            if pts:
                p = np.array(pts)
                a.plot(p[:, 0], p[:, 1], markers[k % 2], label=f"{label}: {name.replace('_', ' ')}",
                       mfc="none" if k % 2 == 0 else None)
    for a, t in zip(ax, ("short period (and real roots)", "phugoid")):
        a.axvline(0, color="k", lw=0.5)
        a.axhline(0, color="k", lw=0.5)
        a.set_xlabel("real part (1/s)")
        a.set_ylabel("imaginary part (rad/s)")
        a.set_title(t)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


TRIM_ALPHAS_DEG = tuple(float(a) for a in np.arange(-2.0, 10.01, 1.0))


def trim_figure(model, out: Path, alphas_deg=TRIM_ALPHAS_DEG, flaperons_deg=(0.0, 5.0, 10.0)) -> Path:
    """Fig. 9: ruddervator, velocity, thrust and power to trim vs alpha, one curve per flaperon."""
    from ..dynamics.trim import trim

    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    for da in flaperons_deg:
        pts = [trim(model, math.radians(a), {"delta_a": math.radians(da)}) for a in alphas_deg]
        ok = [p for p in pts if p.trimmable]
        a = [math.degrees(p.alpha) for p in ok]
        lab = f"delta_a = {da:g} deg"
        ax[0, 0].plot(a, [math.degrees(p.delta_e) for p in ok], "o-", label=lab)
        ax[0, 1].plot(a, [p.V for p in ok], "o-", label=lab)
        ax[1, 0].plot(a, [p.thrust_to_weight for p in ok], "o-", label=lab)
        ax[1, 1].plot(a, [p.power for p in ok], "o-", label=lab)
    for a, yl in zip(ax.flat, ("ruddervator delta_e (deg)", "trim velocity V (m/s)", "thrust / weight", "power (W)")):
        a.set_xlabel("angle of attack alpha (deg)")
        a.set_ylabel(yl)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Trim (Fig. 9)")
    fig.tight_layout()
    p = out / "fig09_trim.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def write_report(model, out_dir: str | Path) -> dict:
    """Write every figure and ``report.md``; returns {figure name: path} plus key numbers."""
    from ..dynamics.modes import mode_records
    from ..dynamics.trim import trim
    from ..simulation.scenario import initial_trim, load_scenario, maneuver_trims, resolve_scenario
    from ..simulation.simulator import simulate

    if getattr(model.aircraft, "is_coefficient", False):
        from ..errors import InputError

        raise InputError("the report is the paper's morphing study (flaperon sweeps, the perch and pitch-up "
                         "maneuvers); an aircraft given by coefficients does not morph: use trim, modes and "
                         "simulate on it", file=model.aircraft.source)
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = {"trim": trim_figure(model, out)}
    pts = [trim(model, math.radians(a), {"delta_a": math.radians(5.0)}) for a in np.arange(-3.0, 10.01, 1.0)]
    figs["eig_alpha"] = plot_eigen_migration({"delta_a = 5 deg": mode_records(model, pts)}, out / "fig10_eig_alpha.png",
                                             "Eigenvalue migration as trim alpha varies, -3..10 deg (Fig. 10)")
    runs, paths = {}, {}
    for name in ("perch", "pitch_up"):
        sc = load_scenario(resolve_scenario(name))
        tps = maneuver_trims(model, sc, initial_trim(model, sc))
        paths[name] = tps
        runs[name] = simulate(model, sc, output_rate=20.0)
    figs["eig_maneuver"] = plot_eigen_migration(
        {k: mode_records(model, [tp for _, tp in v]) for k, v in paths.items()}, out / "fig13_eig_maneuvers.png",
        "Eigenvalue migration along the maneuvers: perch (o), pitch-up (.) (Fig. 13)")
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    for name, tps in paths.items():
        t = [x for x, _ in tps]
        ax[0].plot(t, [math.degrees(p.delta_e) for _, p in tps], "o-", label=name)
        ax[1].plot(t, [p.V for _, p in tps], "o-", label=name)
        ax[2].plot(t, [p.thrust for _, p in tps], "o-", label=name)
    for a, yl in zip(ax, ("trim ruddervator delta_e (deg)", "trim velocity V (m/s)", "trim thrust (N)")):
        a.set_xlabel("time along the maneuver (s)")
        a.set_ylabel(yl)
        a.grid(True, alpha=0.3)
        a.legend()
    fig.suptitle("Change in trim throughout the maneuvers (Fig. 12)")
    fig.tight_layout()
    figs["trim_maneuver"] = out / "fig12_trim_maneuvers.png"
    fig.savefig(figs["trim_maneuver"], dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for name, r in runs.items():
        ax[0, 0].plot(r.y[:, 4], -r.y[:, 5], label=name)
        ax[0, 1].plot(r.t, r.column("V"), label=name)
        ax[1, 0].plot(r.t, np.degrees(r.column("alpha")), label=name)
        ax[1, 1].plot(r.t, np.degrees(r.column("delta_e")), label=name)
    labels = (("downrange x (m)", "altitude (m)", "Trajectory (Fig. 14)"),
              ("time (s)", "airspeed V (m/s)", "Velocity (Fig. 15)"),
              ("time (s)", "angle of attack (deg)", "Angle of attack (Fig. 16)"),
              ("time (s)", "ruddervator (deg)", "Ruddervator"))
    for a, (xl, yl, tt) in zip(ax.flat, labels):
        a.set_xlabel(xl)
        a.set_ylabel(yl)
        a.set_title(tt)
        a.grid(True, alpha=0.3)
        a.legend()
    fig.tight_layout()
    figs["maneuvers"] = out / "fig14_16_maneuvers.png"
    fig.savefig(figs["maneuvers"], dpi=110)
    plt.close(fig)
    numbers = {n: {"alpha_peak_deg": math.degrees(float(r.column("alpha").max())),
                   "alpha_final_deg": math.degrees(float(r.column("alpha")[-1])),
                   "V_initial_m_s": float(r.column("V")[0]), "V_final_m_s": float(r.column("V")[-1]),
                   "delta_e_initial_deg": math.degrees(float(r.column("delta_e")[0])),
                   "delta_e_final_deg": math.degrees(float(r.column("delta_e")[-1]))} for n, r in runs.items()}
    lines = ["# perchlink report: longitudinal dynamics of the ARES-C", "",
             f"Aircraft `{model.aircraft.name}` (file sha256 `{model.aircraft.sha256[:12]}`).", ""]
    for k, p in figs.items():
        lines += [f"## {k.replace('_', ' ')}", "", f"![{k}]({Path(p).name})", ""]
    lines += ["## Maneuver numbers", "", "| run | alpha peak (deg) | alpha final (deg) | V start (m/s) | V end (m/s) |"
              " delta_e start (deg) | delta_e end (deg) |", "|---|---|---|---|---|---|---|"]
    for n, v in numbers.items():
        lines.append(f"| {n} | {v['alpha_peak_deg']:.2f} | {v['alpha_final_deg']:.2f} | {v['V_initial_m_s']:.2f} | "
                     f"{v['V_final_m_s']:.2f} | {v['delta_e_initial_deg']:.2f} | {v['delta_e_final_deg']:.2f} |")
    from .ares_perch import perch_section

    perch = perch_section(model, out)  # the shipped optimized perch schedules, flown (or a line: absent)
    lines += [""] + perch["lines"]
    from .claims import claims_markdown, evaluate_claims, write_claims_page

    claims = evaluate_claims(model)
    claims_page = write_claims_page(model, out, claims)
    lines += ["", f"## The paper's claims ({sum(c.passed for c in claims)} of {len(claims)} hold; "
              f"also [{claims_page.name}]({claims_page.name}))", ""] + claims_markdown(claims)[4:]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return {"figures": {k: str(v) for k, v in figs.items()}, "page": str(out / "report.md"), "maneuvers": numbers,
            "claims_page": str(claims_page), "claims": [c.as_record() for c in claims],
            "ares_perch": {k: v for k, v in perch.items() if k != "lines"}}

"""Figures of ``perchlink optimize perch ares --plot DIR``: the ARES-C's optimal perch, frozen and morphing
(trajectory, angle of attack and speed, the morph degrees of freedom, the controls)."""

from __future__ import annotations

from pathlib import Path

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

"""Figures of ``perchlink optimize perch --plot DIR``: the optimal perch (path with the glider's pose,
states and input, angles of attack) and the Monte Carlo's arrivals against the perch box."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import pyplot


def _glider_outline(x, z, th, phi, l_h=0.27, l_e=0.022, half_chord=0.06):
    """Line segments of the glider's side view: wing (a plate at the cg) and elevator (on its hinge)."""
    c, s = math.cos(th), math.sin(th)
    wing = ([x - half_chord * c, x + half_chord * c], [z - half_chord * s, z + half_chord * s])
    hx, hz = x - l_h * c, z - l_h * s
    ce, se = math.cos(th + phi), math.sin(th + phi)
    elev = ([hx, hx - 2 * l_e * ce], [hz, hz - 2 * l_e * se])
    boom = ([x, hx], [z, hz])
    return wing, boom, elev


def perch_figures(out: str | Path, series: dict, problem, mc: dict | None = None, nominal_series: dict | None = None
                  ) -> list[Path]:
    """Write trajectory.png, states.png and (with a Monte Carlo) monte_carlo.png into ``out``."""
    plt = pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    t, x, u = series["t"], series["x"], series["u"]
    p = problem.glider

    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(x[0], x[1], "-", color="C0", label="optimum (cg)")
    if nominal_series is not None:
        ax.plot(nominal_series["x"][0], nominal_series["x"][1], "--", color="C1", lw=1,
                label="tracked nominal (limits backed off)")
    for k in np.linspace(0, len(t) - 1, 12).astype(int):
        for seg, col in zip(_glider_outline(x[0, k], x[1, k], x[2, k], x[3, k], p.l_h, p.l_e), ("k", "0.5", "C3")):
            ax.plot(*seg, color=col, lw=1.5 if col == "k" else 1)
    ax.plot([problem.x_final], [problem.z_final], "r*", ms=12, label="perch")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(f"{problem.name}: T = {t[-1]:.3f} s (glider drawn every {t[-1] / 11:.2f} s; elevator red)")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    axs[0].plot(t, np.degrees(x[2]), label="pitch")
    axs[0].plot(t, np.degrees(series["alpha_w"]), label="wing angle of attack")
    axs[0].plot(t, np.degrees(series["alpha_e"]), label="elevator angle of attack")
    axs[0].axhspan(*np.degrees(problem.theta_final), color="g", alpha=0.1, label="final pitch range")
    axs[0].set_ylabel("deg")
    axs[1].plot(t, series["speed"], label="speed")
    axs[1].plot(t, x[4], label="xd")
    axs[1].plot(t, x[5], label="zd")
    axs[1].set_ylabel("m/s")
    axs[2].plot(t, np.degrees(x[3]), label="elevator phi")
    for lim in (p.phi_min, p.phi_max):
        axs[2].axhline(math.degrees(lim), color="r", lw=0.8, ls=":")
    axs[2].set_ylabel("deg")
    axs[3].plot(t, u, label="phi_dot (input)")
    for lim in (-p.phi_rate_max, p.phi_rate_max):
        axs[3].axhline(lim, color="r", lw=0.8, ls=":")
    axs[3].set_ylabel("rad/s")
    axs[3].set_xlabel("t (s)")
    for a in axs:
        a.legend(fontsize=8, loc="best")
        a.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "states.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if mc is not None:
        xf = np.asarray(mc["final_states"]).T
        inside = np.asarray(mc["inside_mask"], dtype=bool)
        fig, axs = plt.subplots(1, 2, figsize=(10, 4.5))
        tol = mc["position_tolerance_m"]
        axs[0].plot(xf[0, inside] * 100, xf[1, inside] * 100, "o", ms=3, color="C0", label="inside")
        axs[0].plot(xf[0, ~inside] * 100, xf[1, ~inside] * 100, "x", color="C3", label="outside")
        axs[0].add_patch(plt.Rectangle(((problem.x_final - tol) * 100, (problem.z_final - tol) * 100), 200 * tol,
                                       200 * tol, fill=False, ec="g", label="perch box"))
        axs[0].set_xlabel("x at T (cm)")
        axs[0].set_ylabel("z at T (cm)")
        axs[0].set_aspect("equal")
        axs[1].plot(xf[4], xf[5], "o", ms=3)
        axs[1].add_patch(plt.Rectangle((-problem.xd_final_max, -problem.zd_final_max), 2 * problem.xd_final_max,
                                       2 * problem.zd_final_max, fill=False, ec="g"))
        axs[1].set_xlabel("xd at T (m/s)")
        axs[1].set_ylabel("zd at T (m/s)")
        fig.suptitle(f"TVLQR Monte Carlo: {mc['inside']}/{mc['runs']} inside the perch box (seed {mc['seed']})")
        for a in axs:
            a.grid(alpha=0.3)
        axs[0].legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "monte_carlo.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths

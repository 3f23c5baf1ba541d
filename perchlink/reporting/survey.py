"""The page and figure of ``perchlink identify --report``: a
:class:`~perchlink.analysis.survey.Survey` as ``report.md`` (channels, flight modes, steady segments,
the identified modes, what the log lacks) and ``fits.png`` (each fit against its data).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from . import fmt
from . import pyplot as _plt

_fmt = partial(fmt, missing="n/a")


def write_report(s, out_dir) -> dict[str, str]:
    """``report.md`` (segments, fits, what the log lacks) and ``fits.png`` (each fit against its data)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    fits = [r for r in s.identified if r.fit]
    if fits:
        plt = _plt()
        fig, axs = plt.subplots(len(fits), 1, figsize=(8, 2.4 * len(fits)), squeeze=False)
        for ax, r in zip(axs[:, 0], fits):
            ax.plot(r.fit["t"], r.fit["measured"], ".", ms=3, label=f"measured {r.fit.get('signal', '')}")
            ax.plot(r.fit["t"], r.fit["fitted"], "-", label="fit")
            ax.set_title(f"{r.mode} {r.t0:.1f}-{r.t1:.1f} s: wn {r.wn:.3f} +- {r.wn_sigma:.3f} rad/s, "
                         f"zeta {r.zeta:.3f} +- {r.zeta_sigma:.3f}", fontsize=9)
            ax.legend(fontsize=7)
        axs[-1, 0].set_xlabel("log time (s)")
        fig.tight_layout()
        fig.savefig(out / "fits.png", dpi=110)
        plt.close(fig)
        files["fits"] = str(out / "fits.png")
    L = [f"# perchlink identify: {s.log}", "", f"Source: {s.source} ({s.vehicle or 'vehicle not stated'}), "
         f"{s.duration_s:.1f} s; estimator {s.estimator['method']}.", "", "## Channels", "",
         "| quantity | from |", "|---|---|"]
    L += [f"| {k} | {v} |" for k, v in s.channels.items()]
    L += ["", "## Flight modes", ""] + [f"- {m['name']} {m['t0']:.1f}-{m['t1']:.1f} s "
                                         f"({'closed' if m.get('closed_loop') else 'open'} loop, "
                                         f"{m.get('in_flight_s', 0):.0f} s in flight)" for m in s.modes]
    L += ["", "## Steady segments", ""]
    if s.steady:
        L += ["| t (s) | mode | loop | V (m/s) | pitch (deg) | throttle | elevator |", "|---|---|---|---|---|---|---|"]
        for g in s.steady:
            el = (f"{_fmt(g.get('elevator_deg'), '.2f')} deg" if g.get("elevator_deg") is not None
                  else _fmt(g.get("elevator_norm"), "+.3f"))
            L.append(f"| {g['t0_s']:.1f}-{g['t1_s']:.1f} | {g['mode']} | {'closed' if g['closed_loop'] else 'open'} "
                     f"| {_fmt(g['airspeed_m_s'], '.2f')} | {_fmt(g['pitch_deg'], '.2f')} | "
                     f"{_fmt(g['throttle'], '.2f')} | {el} |")
    else:
        L.append("None found.")
    for name, recs in (("short_period", s.short_period), ("phugoid", s.phugoid)):
        L += ["", f"## {name.replace('_', ' ')}", ""]
        summ = s.summary[name]
        if summ:
            L.append(f"**wn {summ['wn_rad_s']:.3f} +- {summ['wn_sigma']:.3f} rad/s, zeta {summ['zeta']:.3f} +- "
                     f"{summ['zeta_sigma']:.3f}** from {summ['fits']} fit(s), {summ['from']}."
                     + (f" {summ['warning']}." if summ.get("warning") else ""))
        else:
            L.append("Not identified.")
        L.append("")
        for r in recs:
            loop = "closed loop" if r.get("closed_loop") else "open loop"
            if r.get("identified"):
                L.append(f"- {r['t0_s']:.1f}-{r['t1_s']:.1f} s, {r.get('mode')} ({loop}): wn {r['wn_rad_s']:.3f} +- "
                         f"{r['wn_sigma']:.3f} rad/s, zeta {r['zeta']:.3f} +- {r['zeta_sigma']:.3f}, "
                         f"R^2 {r['fit_r2']:.2f}" + (f". {r['note']}" if r.get("note") else ""))
            else:
                L.append(f"- {r['t0_s']:.1f}-{r['t1_s']:.1f} s, {r.get('mode')} ({loop}): not identified: {r['why']}")
    L += ["", "## What the log lacks", ""]
    L += [f"- {k}: {x}" for k, v in s.lacks.items() for x in v] or ["Nothing the analysis needs."]
    if s.notes:
        L += ["", "## Notes", ""] + [f"- {x}" for x in s.notes]
    if "fits" in files:
        L += ["", "![fits](fits.png)"]
    (out / "report.md").write_text("\n".join(L) + "\n")
    files["report"] = str(out / "report.md")
    return files


__all__ = ["write_report"]

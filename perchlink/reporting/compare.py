"""Figures, a Markdown page and rerun overlays of a :class:`~perchlink.analysis.compare.Comparison`.

::

    from perchlink.analysis.compare import compare_log
    from perchlink.reporting.compare import write_report, comparison_to_rerun

    c = compare_log("doublet.mcap", model)
    write_report(c, "report/")                      # states.png, modes.png, poles.png, report.md
    comparison_to_rerun(c, "doublet.mcap", model, save="doublet.rrd")

Figures (matplotlib, Agg backend, no display needed):

* ``states.png``: estimated alpha, q, theta, V against time (raw telemetry faint behind), the trim
  segments shaded, and the model's trim prediction for each segment as a horizontal line over it;
* ``modes.png``: for each mode fit, the measured response and the fitted model response;
* ``poles.png``: identified vs predicted eigenvalues in the complex plane, one panel per mode.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from . import fmt as _fmt
from . import pyplot as _plt

#: Signals of the mode fits: name -> (label, unit, factor from SI).
SIGNALS = {"q": ("pitch rate q", "deg/s", 180 / math.pi), "V": ("airspeed V", "m/s", 1.0),
           "theta": ("pitch angle theta", "deg", 180 / math.pi), "alpha": ("alpha", "deg", 180 / math.pi)}


def _states_figure(c, path: Path) -> None:
    plt = _plt()
    est, tel = c.estimate, c.telemetry
    d = 180 / math.pi
    rows = [("alpha", "alpha [deg]", d, tel.alpha and (tel.alpha["t"], tel.alpha["alpha"]), "AOA_SSA vane"),
            ("q", "q [deg/s]", d, None, "gyro"),
            ("theta", "theta [deg]", d, tel.attitude and (tel.attitude["t"], tel.attitude["theta"]),
             "ATTITUDE pitch"),
            ("V", "V [m/s]", 1.0, tel.airspeed and (tel.airspeed["t"], tel.airspeed["V"]), "VFR_HUD airspeed")]
    if tel.imu is not None:
        rows[1] = ("q", "q [deg/s]", d, (tel.imu["t"], tel.imu["gyro"]), "HIGHRES_IMU gyro")
    elif tel.attitude is not None:
        rows[1] = ("q", "q [deg/s]", d, (tel.attitude["t"], tel.attitude["q"]), "ATTITUDE pitchspeed")
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for ax, (key, label, f, raw, rawname) in zip(axes, rows):
        if raw:
            ax.plot(raw[0], np.asarray(raw[1]) * f, color="0.75", lw=0.6, label=f"measured ({rawname})")
        ax.plot(est.t, getattr(est, key) * f, color="C0", lw=1.0, label=f"estimated ({c.estimator['method']})")
        first = True
        for s in c.trims:
            ax.axvspan(s["t0_s"], s["t1_s"], color="C2", alpha=0.08, lw=0)
            pred = {"alpha": s["alpha_deg"], "q": 0.0}
            qs = s["quantities"]
            if key == "theta" and "theta" in qs:
                pred["theta"] = qs["theta"]["predicted"]
            if key == "V" and "V" in qs:
                pred["V"] = qs["V"]["predicted"]
            if key in pred:
                ax.hlines(pred[key], s["t0_s"], s["t1_s"], colors="C3", lw=2.0,
                          label="model trim (per segment)" if first else None)
                first = False
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("log time [s]")
    axes[0].set_title(f"estimated states vs the model's trim (verdict: {c.verdict})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _modes_figure(c, path: Path) -> bool:
    plt = _plt()
    fits = [(r, m) for r, m in zip(c.identified, c.modes) if r.fit]
    if not fits:
        return False
    fig, axes = plt.subplots(len(fits), 1, figsize=(10, 3.0 * len(fits)), squeeze=False)
    for ax, (r, m) in zip(axes[:, 0], fits):
        label, unit, f = SIGNALS.get(r.fit.get("signal", ""), (r.fit.get("signal", "signal"), "SI", 1.0))
        src = "gyro" if r.fit.get("signal") == "q" else "estimated"
        ax.plot(r.fit["t"], np.asarray(r.fit["measured"]) * f, color="0.5", lw=0.8, label=f"measured ({src})")
        ax.plot(r.fit["t"], np.asarray(r.fit["fitted"]) * f, color="C1", lw=1.5,
                label=f"fitted {r.mode.replace('_', ' ')}: wn {r.wn:.3f} rad/s, zeta {r.zeta:.3f}")
        ax.set_ylabel(f"{label} [{unit}]")
        ax.set_xlabel("log time [s]")
        ax.set_title(f"{r.mode.replace('_', ' ')} {r.t0:.1f}-{r.t1:.1f} s [{m['verdict']}]", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _poles_figure(c, path: Path) -> bool:
    plt = _plt()
    names = sorted({m["name"] for m in c.modes})
    if not names:
        return False
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 5), squeeze=False)
    for ax, name in zip(axes[0], names):
        first_i = first_p = True
        for m in c.modes:
            if m["name"] != name:
                continue
            ev = m["identified"].get("eigenvalue")
            ok = m["verdict"] not in ("not identified",)
            if ev is not None and all(v is not None and math.isfinite(v) for v in ev):
                ax.plot([ev[0], ev[0]], [ev[1], -ev[1]], "o", ms=9, mfc="none" if not ok else "C0",
                        mec="C0", label=("identified" if first_i else None))
                first_i = False
            pe = (m.get("predicted") or {}).get("eigenvalue")
            if pe is not None:
                ax.plot([pe[0], pe[0]], [pe[1], -pe[1]], "x", ms=9, mew=2, color="C3",
                        label=("predicted (model)" if first_p else None))
                first_p = False
        ax.axhline(0, color="0.6", lw=0.6)
        ax.axvline(0, color="0.6", lw=0.6)
        ax.set_xlabel("real part [1/s]")
        ax.set_ylabel("imaginary part [rad/s]")
        ax.set_title(name.replace("_", " ") + " (hollow: fit rejected)", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _markdown(c, files: dict[str, str], log_name: str) -> str:
    L = [f"# compare: {log_name}", "", f"**verdict: {c.verdict}**", ""]
    if c.disagreements:
        L += ["Disagreements:", ""] + [f"- {d}" for d in c.disagreements] + [""]
    L += [f"Estimator: {c.estimator['method']}, {c.estimator['samples']} samples.", ""]
    if "states" in files:
        L += ["## States and trim", "", f"![states]({files['states']})", ""]
    if c.trims:
        L += ["| segment [s] | alpha [deg] | quantity | measured | predicted | residual | sigma | ok |",
              "|---|---|---|---|---|---|---|---|"]
        for s in c.trims:
            for k, q in s["quantities"].items():
                L.append(f"| {s['t0_s']:.1f}-{s['t1_s']:.1f} | {s['alpha_deg']:.2f} | {k} [{q['unit']}] | "
                         f"{q['measured']:.3f} | {q['predicted']:.3f} | {q['residual']:+.3f} | {q['sigma']:.3f} | "
                         f"{'yes' if q['consistent'] else 'NO'} |")
        L.append("")
    if c.modes:
        L += ["## Modes", ""]
        if "modes" in files:
            L += [f"![mode fits]({files['modes']})", ""]
        if "poles" in files:
            L += [f"![poles]({files['poles']})", ""]
        L += ["| mode | window [s] | wn [rad/s] | zeta | model wn | model zeta | verdict |",
              "|---|---|---|---|---|---|---|"]
        for m in c.modes:
            i, p = m["identified"], m.get("predicted", {})
            L.append(f"| {m['name']} | {m['t0_s']:.1f}-{m['t1_s']:.1f} | {_fmt(i['wn_rad_s'])} +- "
                     f"{_fmt(i['wn_sigma'])} | {_fmt(i['zeta'])} +- {_fmt(i['zeta_sigma'])} | "
                     f"{_fmt(p.get('wn_rad_s'))} | {_fmt(p.get('zeta'))} | {m['verdict']}"
                     + (f" ({m['note']})" if m.get("note") else "") + " |")
        L.append("")
    if c.cannot or c.notes:
        L += ["## Limits", ""] + [f"- cannot estimate: {x}" for x in c.cannot] + [f"- {x}" for x in c.notes] + [""]
    return "\n".join(L)


def write_report(c, out_dir: str | os.PathLike, *, log_name: str = "") -> dict[str, str]:
    """PNG figures and ``report.md`` into ``out_dir``; returns kind -> file path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rel: dict[str, str] = {}
    if c.estimate is not None:
        _states_figure(c, out / "states.png")
        rel["states"] = "states.png"
    if _modes_figure(c, out / "modes.png"):
        rel["modes"] = "modes.png"
    if _poles_figure(c, out / "poles.png"):
        rel["poles"] = "poles.png"
    (out / "report.md").write_text(_markdown(c, rel, log_name or "log"))
    files = {k: str(out / v) for k, v in rel.items()}
    files["markdown"] = str(out / "report.md")
    return files


#: Entity (under ``/RUN``) of the estimated states; the default blueprint's plots show ``plot/KEY/**``.
ESTIMATED = "plot/{key}/estimated"


def log_comparison(rec, c, *, run: str = "run") -> list[str]:
    """The comparison's overlays into a rerun stream: estimated alpha/q/theta/V (deg, deg/s, m/s)
    next to the logged ones, and the identified poles (:func:`perchlink.viz.entities.log_identified_poles`)."""
    import rerun as rr

    from ..viz.entities import _scalars, entity_name, log_identified_poles, run_shade

    run = entity_name(run)
    paths = []
    est = c.estimate
    if est is not None:
        for key, f in (("alpha", 180 / math.pi), ("q", 180 / math.pi), ("theta", 180 / math.pi), ("V", 1.0)):
            path = f"/{run}/" + ESTIMATED.format(key=key)
            rec.log(path, rr.SeriesLines(colors=[run_shade(0, 1)], names=[f"{key} estimated ({est.method})"],
                                         widths=[1.0]), static=True)
            v = getattr(est, key) * f
            ok = np.isfinite(v)
            if ok.any():
                _scalars(rec, path, est.t[ok], v[ok])
                paths.append(path)
    idents = [(r, m) for r, m in zip(c.identified, c.modes) if r.eigenvalues]
    for r, m in idents:
        if m["verdict"] == "not identified":
            continue
        # the Identified result itself: its segment and 1-sigma go to the wn/zeta plots too
        paths.extend(log_identified_poles(rec, float(r.t1), [r], run=run))
    return sorted(set(paths))


def comparison_to_rerun(c, log_path: str | os.PathLike, model=None, *, save: str | os.PathLike | None = None,
                        spawn: bool | None = None, run: str | None = None, quiet: bool = False) -> dict:
    """The log (as ``perchlink view`` shows it) plus the comparison's overlays in one recording: a
    spawned viewer when there is a display (and no ``save``), else ``save`` (default: next to the log,
    ``NAME.compare.rrd``)."""
    import sys
    import uuid

    import rerun as rr

    from ..recording.reader import read_log
    from ..viz.blueprint import default_blueprint
    from ..viz.predict import Predictor
    from ..viz.view import APPLICATION_ID, aircraft_from_log, log_run, run_names, viewer_available

    log_path = Path(log_path)
    log = read_log(log_path)
    run = run or run_names([log], [log_path])[0]
    if save is None and (viewer_available() if spawn is None else spawn):
        target = "viewer"
    else:
        target = str(save or log_path.with_name(log_path.stem + ".compare.rrd"))
        if save is None and not quiet:
            print(f"perchlink compare: no display for a viewer here; saving the overlays to {target} "
                  f"(open it with: rerun {target})", file=sys.stderr)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
    bp = default_blueprint([run])
    if target == "viewer":
        rec.spawn(default_blueprint=bp)
    else:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        rec.save(target, default_blueprint=bp)
    rec.send_recording_name(f"{run} vs model")
    notes: list[str] = []
    import tempfile

    with tempfile.TemporaryDirectory(prefix="perchlink-compare-") as wd:
        ac = model.aircraft if model is not None else aircraft_from_log(log, notes, wd)
        log_run(rec, log, run, aircraft=ac, predictor=Predictor(model) if model is not None else None, notes=notes)
    paths = log_comparison(rec, c, run=run)
    rec.flush()
    rec.disconnect()
    return {"out": target, "run": run, "entities": paths}


__all__ = ["write_report", "log_comparison", "comparison_to_rerun"]

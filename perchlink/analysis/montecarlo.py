"""Monte Carlo over a scenario: dispersions drawn per run, flown in chunks by the batch engine, summarized.

* Dispersions (:func:`parse_dispersion`): ``NAME=DIST`` with NAME one of the batch engine's run
  parameters (:data:`perchlink.simulation.batch.PARAMETERS`) and DIST ``normal(MEAN,SD)``,
  ``uniform(LO,HI)``, ``triangular(LO,MODE,HI)``, ``truncnormal(MEAN,SD,LO,HI)`` or a number.
* Reproducibility: run i's value of parameter NAME comes from its own random stream
  (:func:`perchlink.simulation.batch.parameter_seed`: the seed, i and NAME), so it does not depend on the
  number of runs, on the chunking, on where a chunk runs, nor on the other parameters. A scenario with
  Dryden turbulence gets a realization per run, seeded the same way (stream "turbulence").
* Chunks (:func:`run_chunk`) are the unit of work, run in this process or on a Dask cluster
  (:func:`run_montecarlo` with ``scheduler``); both use the same chunk boundaries, so the results are
  the same floats.
* Outcomes per run: peak and minimum angle of attack, final angle and speed, minimum speed, altitude
  change and minimum, peak pitch rate, the flag (why a run stopped: outside the model, on the ground,
  diverged, or not set up) and success. A run that stopped has no final values (NaN), never made-up ones.
"""

from __future__ import annotations

import math
import re
import threading
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..simulation.batch import FLAGS, PARAMETERS, parameter_seed

#: Runs per chunk: wide arrays amortize numpy's per-call cost (1,000 perch flights: 3.9 s in one chunk, 7.4 s in
#: chunks of 250, measured); a cluster with many workers wants smaller ones (--chunk).
CHUNK = 1000
#: Outcome columns of the per-run table, in order.
OUTCOMES = ("alpha_peak_deg", "alpha_min_deg", "alpha_final_deg", "V_initial_m_s", "V_final_m_s", "V_min_m_s",
            "altitude_change_m", "altitude_min_m", "q_peak_deg_s")
_NUM = r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*"
_DISTS = {"normal": 2, "uniform": 2, "triangular": 3, "truncnormal": 4}


@dataclass(frozen=True)
class Dispersion:
    name: str
    kind: str  # "const", "normal", "uniform", "triangular", "truncnormal"
    args: tuple[float, ...]

    def draw(self, seed: int, run: int) -> float:
        if self.kind == "const":
            return self.args[0]
        rng = np.random.default_rng(parameter_seed(seed, run, self.name))
        a = self.args
        if self.kind == "normal":
            return float(a[0] + a[1] * rng.standard_normal())
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "triangular":
            return float(rng.triangular(a[0], a[1], a[2]))
        for _ in range(10000):  # truncnormal: rejection (the bounds are checked to hold probability)
            v = a[0] + a[1] * rng.standard_normal()
            if a[2] <= v <= a[3]:
                return float(v)
        raise InputError(f"{self.name}: truncnormal bounds hold too little probability")

    def text(self) -> str:
        if self.kind == "const":
            return f"{self.name}={self.args[0]:g}"
        return f"{self.name}={self.kind}({','.join(f'{v:g}' for v in self.args)})"


def parse_dispersion(text: str) -> Dispersion:
    """``NAME=DIST`` (module docstring) -> Dispersion; errors name what is wrong."""
    if "=" not in text:
        raise InputError(f"'{text}': a dispersion is NAME=DIST (e.g. mass_scale=normal(1,0.03))")
    name, dist = (s.strip() for s in text.split("=", 1))
    if name not in PARAMETERS:
        raise InputError(f"'{name}' is not a run parameter (known: {', '.join(PARAMETERS)})")
    m = re.fullmatch(_NUM, dist)
    if m:
        return Dispersion(name, "const", (float(m.group(1)),))
    m = re.fullmatch(r"\s*(\w+)\s*\((.*)\)\s*", dist)
    if not m or m.group(1) not in _DISTS:
        raise InputError(f"'{dist}' is not a distribution (a number, or one of: "
                         + ", ".join(f"{k}({','.join('ABCD'[:n])})" for k, n in _DISTS.items()) + ")")
    kind = m.group(1)
    parts = m.group(2).split(",")
    if len(parts) != _DISTS[kind] or not all(re.fullmatch(_NUM, p) for p in parts):
        raise InputError(f"'{dist}': {kind} takes {_DISTS[kind]} numbers")
    a = tuple(float(p) for p in parts)
    if kind in ("normal", "truncnormal") and a[1] < 0:
        raise InputError(f"'{dist}': the standard deviation must be >= 0")
    if kind == "uniform" and not a[0] <= a[1]:
        raise InputError(f"'{dist}': uniform(LO,HI) needs LO <= HI")
    if kind == "triangular" and not (a[0] <= a[1] <= a[2] and a[0] < a[2]):
        raise InputError(f"'{dist}': triangular(LO,MODE,HI) needs LO <= MODE <= HI, LO < HI")
    if kind == "truncnormal":
        if not a[2] < a[3]:
            raise InputError(f"'{dist}': truncnormal(MEAN,SD,LO,HI) needs LO < HI")
        if a[1] == 0 and not a[2] <= a[0] <= a[3]:
            raise InputError(f"'{dist}': the mean is outside the bounds with SD 0")
        if a[1] > 0:
            z = (np.array([a[2], a[3]]) - a[0]) / a[1]
            p = 0.5 * (math.erf(z[1] / math.sqrt(2)) - math.erf(z[0] / math.sqrt(2)))
            if p < 1e-3:
                raise InputError(f"'{dist}': the bounds hold only {p:.2g} of the probability")
    return Dispersion(name, kind, a)


def draw_runs(dispersions: list[Dispersion], seed: int, runs) -> tuple[list[dict], list[int]]:
    """(parameters, turbulence seeds) of the given run indices."""
    names = [d.name for d in dispersions]
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise InputError("a parameter is dispersed twice: " + ", ".join(twice))
    params = [{d.name: d.draw(seed, i) for d in dispersions} for i in runs]
    tseeds = [int(parameter_seed(seed, i, "turbulence").generate_state(1)[0]) for i in runs]
    return params, tseeds


# ------------------------------------------------------------------ chunks

@dataclass
class Task:
    """Everything a chunk needs (picklable: it goes to Dask workers)."""

    model: object
    scenario: object
    dispersions: list[Dispersion]
    seed: int
    rate_hz: float = 250.0
    traces: tuple[int, ...] = ()  # run indices whose trajectories are kept


#: Chunks in one process run one at a time: the flight model and its aero table keep caches that are not
#: thread-safe (a Dask worker with several threads gets its parallelism from processes instead:
#: ``dask worker --nworkers N --nthreads 1``).
_CHUNK_LOCK = threading.Lock()


def run_chunk(task: Task, runs: list[int]) -> dict:
    """Fly runs ``runs`` (indices) of the Monte Carlo: the per-run table's columns for them, flags,
    notes and the trajectories of the traced runs among them."""
    with _CHUNK_LOCK:
        return _run_chunk(task, runs)


def _run_chunk(task: Task, runs: list[int]) -> dict:
    from ..simulation.batch import fly_batch, setup_runs

    params, tseeds = draw_runs(task.dispersions, task.seed, runs)
    nom, setups = setup_runs(task.model, task.scenario, params, tseeds)
    local_traces = tuple(k for k, i in enumerate(runs) if i in set(task.traces))
    res = fly_batch(task.model, task.scenario, setups, nom, rate_hz=task.rate_hz, traces=local_traces)
    out = {"run": np.asarray(runs, dtype=np.int64)}
    for d in task.dispersions:
        out[d.name] = np.array([p[d.name] for p in params])
    out.update({k: res.outcomes[k] for k in OUTCOMES})
    out["flag"] = np.array(res.flags, dtype=object)
    out["flag_time_s"] = res.flag_time
    notes = [re.sub(r"^run (\d+)", lambda m: f"run {runs[int(m.group(1))]}", s) for s in res.notes]
    return {"columns": out, "notes": notes, "traces": {runs[k]: v for k, v in res.traces.items()},
            "evaluations": res.evaluations}


def chunks(n: int, size: int = CHUNK) -> list[list[int]]:
    return [list(range(i, min(n, i + size))) for i in range(0, n, size)]


@dataclass
class MonteCarloResult:
    columns: dict[str, np.ndarray]
    notes: list[str]
    traces: dict[int, dict[str, np.ndarray]]
    dispersions: list[Dispersion]
    seed: int
    runs: int
    wall_s: float = 0.0
    where: str = "local"
    limits: dict = field(default_factory=dict)

    @property
    def success(self) -> np.ndarray:
        return self.columns["success"]


def _merge(parts: list[dict]) -> tuple[dict, list, dict, int]:
    cols = {k: np.concatenate([p["columns"][k] for p in parts]) for k in parts[0]["columns"]}
    notes = [s for p in parts for s in p["notes"]]
    traces = {k: v for p in parts for k, v in p["traces"].items()}
    return cols, notes, traces, sum(p["evaluations"] for p in parts)


def run_montecarlo(model, scenario, dispersions: list[Dispersion], runs: int, *, seed: int = 0,
                   rate_hz: float = 250.0, chunk: int = CHUNK, scheduler: str | None = None, n_traces: int = 20,
                   max_alpha_deg: float | None = None, min_altitude_m: float | None = None,
                   progress=None, connect_timeout_s: float = 10.0) -> MonteCarloResult:
    """``runs`` flights of ``scenario`` with ``dispersions`` (module docstring). ``scheduler``: a Dask
    scheduler address (``tcp://host:port``) to run the chunks on; ``progress(done_runs)`` after each
    chunk. ``max_alpha_deg`` / ``min_altitude_m``: a run beyond them counts as a failure (its reason
    ``alpha_limit`` / ``altitude_limit``), besides the engine's flags."""
    import time

    if runs < 1:
        raise InputError("--runs must be >= 1")
    t0 = time.perf_counter()
    task = Task(model, scenario, list(dispersions), int(seed), rate_hz, tuple(range(min(n_traces, runs))))
    parts_idx = chunks(runs, chunk)
    if scheduler is None:
        parts = []
        for idx in parts_idx:
            parts.append(run_chunk(task, idx))
            if progress:
                progress(len(idx))
        where = "local"
    else:
        parts = _run_dask(task, parts_idx, scheduler, progress, connect_timeout_s)
        where = scheduler
    cols, notes, traces, _ = _merge(parts)
    flags = cols["flag"]
    reason = np.array([f for f in flags], dtype=object)
    if max_alpha_deg is not None:
        reason = np.where((reason == "") & (cols["alpha_peak_deg"] > max_alpha_deg), "alpha_limit", reason)
    if min_altitude_m is not None:
        reason = np.where((reason == "") & (cols["altitude_min_m"] < min_altitude_m), "altitude_limit", reason)
    cols["failure"] = reason.astype(object)
    cols["success"] = reason == ""
    limits = {"max_alpha_deg": max_alpha_deg, "min_altitude_m": min_altitude_m}
    return MonteCarloResult(cols, notes, traces, list(dispersions), int(seed), runs, time.perf_counter() - t0,
                            where, limits)


def _run_dask(task: Task, parts_idx: list[list[int]], scheduler: str, progress, timeout: float) -> list[dict]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs dask.distributed: pip install 'perchlink[dask]'") from None
    try:
        client = Client(scheduler, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as e:
        raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
    try:
        t = client.scatter(task, broadcast=True)
        futs = [client.submit(run_chunk, t, idx, pure=False) for idx in parts_idx]
        order = {f.key: k for k, f in enumerate(futs)}
        parts: list = [None] * len(futs)
        for f in as_completed(futs, loop=client.loop):
            parts[order[f.key]] = f.result()
            if progress:
                progress(len(parts_idx[order[f.key]]))
        return parts
    finally:
        client.close()


# ------------------------------------------------------------------ summary and files

def summary(res: MonteCarloResult, percentiles=(1, 5, 50, 95, 99)) -> dict:
    """Percentiles (over the successful runs) of every outcome, failure counts by reason."""
    ok = res.success
    out = {"runs": res.runs, "seed": res.seed, "succeeded": int(ok.sum()), "failed": int((~ok).sum()),
           "dispersions": [d.text() for d in res.dispersions], "where": res.where, "wall_s": res.wall_s,
           "limits": {k: v for k, v in res.limits.items() if v is not None}}
    reasons = {}
    for r in res.columns["failure"][~ok]:
        reasons[r] = reasons.get(r, 0) + 1
    meaning = dict(FLAGS, alpha_limit="peak angle of attack above --max-alpha",
                   altitude_limit="altitude below --min-altitude")
    out["failures"] = {r: {"count": n, "meaning": meaning.get(r, r)} for r, n in sorted(reasons.items())}
    stats = {}
    for k in OUTCOMES:
        v = res.columns[k][ok]
        v = v[np.isfinite(v)]
        if len(v) == 0:
            stats[k] = None
            continue
        s = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
             "min": float(v.min()), "max": float(v.max())}
        s.update({f"p{p:g}": float(np.percentile(v, p)) for p in percentiles})
        stats[k] = s
    out["outcomes"] = stats
    return out


def write_table(res: MonteCarloResult, path_stem) -> tuple[str, str]:
    """The per-run table as Parquet (pyarrow) or, without pyarrow, CSV. Returns (path, note)."""
    from pathlib import Path

    cols = {k: (v.astype(str) if v.dtype == object else v) for k, v in res.columns.items()}
    stem = Path(path_stem)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        import csv

        p = stem.with_suffix(".csv")
        with open(p, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(cols))
            for row in zip(*cols.values()):
                w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else x for x in row])
        return str(p), "pyarrow is not installed: the per-run table is CSV, not Parquet"
    p = stem.with_suffix(".parquet")
    meta = {"perchlink.seed": str(res.seed), "perchlink.dispersions": ";".join(d.text() for d in res.dispersions)}
    table = pa.table(cols).replace_schema_metadata(meta)
    pq.write_table(table, p)
    return str(p), ""


def plot(res: MonteCarloResult, out_dir) -> list[str]:
    """histograms.png (every outcome, successful runs) and dispersion.png (peak alpha against altitude
    change per run, failures marked, and the traced trajectories' altitude and alpha)."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    ok = res.success
    files = []
    fig, axs = plt.subplots(3, 3, figsize=(12, 9))
    for ax, k in zip(axs.ravel(), OUTCOMES):
        v = res.columns[k][ok]
        v = v[np.isfinite(v)]
        if len(v):
            ax.hist(v, bins=min(50, max(5, int(math.sqrt(len(v))))), color="tab:blue")
        ax.set_title(k, fontsize=9)
    fig.suptitle(f"{res.runs} runs, {int(ok.sum())} succeeded (seed {res.seed})")
    fig.tight_layout()
    p = out_dir / "histograms.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    files.append(str(p))
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4.5))
    c = res.columns
    a1.scatter(c["altitude_change_m"][ok], c["alpha_peak_deg"][ok], s=6, label="succeeded")
    bad = ~ok
    if bad.any():
        a1.scatter(np.nan_to_num(c["altitude_change_m"][bad]), c["alpha_peak_deg"][bad], s=10, c="tab:red",
                   marker="x", label="failed (altitude change at 0 when not flown to the end)")
    a1.set_xlabel("altitude change, m")
    a1.set_ylabel("peak alpha, deg")
    a1.legend(fontsize=7)
    for _, tr in sorted(res.traces.items()):
        a2.plot(tr["x"], tr["altitude"], lw=0.7)
        a3.plot(tr["t"], np.degrees(tr["alpha"]), lw=0.7)
    a2.set_xlabel("x, m")
    a2.set_ylabel("altitude, m")
    a2.set_title(f"{len(res.traces)} sampled trajectories")
    a3.set_xlabel("t, s")
    a3.set_ylabel("alpha, deg")
    fig.tight_layout()
    p = out_dir / "dispersion.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    files.append(str(p))
    return files


def write_rerun(res: MonteCarloResult, path) -> str:
    """A rerun recording of the traced runs overlaid: the side view (altitude over distance) as static
    strips, and alpha, V and altitude as time series (``sim_time``), one entity per run."""
    import uuid
    from pathlib import Path

    import rerun as rr

    from ..viz.entities import run_color, time_column
    from ..viz.view import APPLICATION_ID

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"montecarlo-{uuid.uuid4()}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(path))
    rec.send_recording_name(f"montecarlo: {len(res.traces)} of {res.runs} runs (seed {res.seed})")
    for k, (i, tr) in enumerate(sorted(res.traces.items())):
        color = run_color(k) if res.success[i] else (220, 40, 40, 255)
        rec.log(f"/montecarlo/side/run{i}", rr.LineStrips2D([np.c_[tr["x"], -tr["altitude"]]], colors=[color],
                                                            radii=[-1.0]), static=True)
        idx = [time_column(tr["t"])]
        for name, v in (("alpha_deg", np.degrees(tr["alpha"])), ("V_m_s", tr["V"]), ("altitude_m", tr["altitude"])):
            rec.send_columns(f"/montecarlo/{name}/run{i}", indexes=idx, columns=rr.Scalars.columns(scalars=v))
    rec.flush()
    return str(path)

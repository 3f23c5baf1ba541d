"""The small reference recordings shipped in ``recordings/`` (MCAP), and how to remake and check them.

``python scripts/make_recordings.py`` writes them; ``--check`` remakes them in a temporary folder
and compares (same topics, same message counts, same log times, values equal within 1e-9). They
are the shipped scenarios flown with the shipped aircraft, at a 50 Hz output rate (the physics is
the same RK45 run as at 250 Hz, only sampled less often) so each file stays well under 2 MB:

* ``cruise.mcap``   — level trim, nothing commanded;
* ``perch.mcap``    — the perching initiation (wings to -5 deg, boom down 60 deg, alpha 0 -> 5 deg);
* ``pitch_up.mcap`` — the same alpha change without morphing;
* ``doublet.mcap``  — ruddervator doublet and pulse, with seeded sensor noise and MAVLink telemetry
  (``--noise``, seed 0), the input of the mode-identification tools; the first 45 s.

They are truth for the code as it is: when the aircraft file or the model changes on purpose,
remake them (the check says so when the recorded aircraft differs from the shipped one).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

OUTPUT_RATE_HZ = 50.0
TOLERANCE = 1e-9


@dataclass(frozen=True)
class Spec:
    scenario: str
    noise: bool = False
    seed: int = 0
    duration: float | None = None  # None: the scenario's own


#: The doublet is cut to 45 s (doublet at 2 s, pulse at 10-13 s, then ~7 phugoid periods): with its
#: MAVLink telemetry a full minute would be just over 2 MB.
SPECS = (Spec("cruise"), Spec("perch"), Spec("pitch_up"), Spec("doublet", noise=True, seed=0, duration=45.0))


def noise_available() -> bool:
    try:
        from ..sitl.telemetry import batch_telemetry  # noqa: F401
    except ImportError:
        return False
    return True


def make(out_dir: str | Path, specs=SPECS, *, aircraft=None) -> dict[str, dict]:
    """Fly and record every spec into ``out_dir``; returns the simulate summaries by file name."""
    from ..dynamics import load_model
    from ..simulation.scenario import load_scenario, resolve_scenario
    from ..workflows import simulate_to_log

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = {}
    for sp in specs:
        sc = load_scenario(resolve_scenario(sp.scenario))
        sc.output_rate = OUTPUT_RATE_HZ
        if sp.duration is not None:
            sc.duration = sp.duration
        model = load_model(aircraft, env=sc.environment)
        noise = sp.noise and noise_available()
        f = out_dir / f"{sp.scenario}.mcap"
        out[f.name] = simulate_to_log(model, sc, f, noise=noise, seed=sp.seed)
    return out


def _equal(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    if a.shape != b.shape:
        return False
    if a.dtype.kind in "fiub" and b.dtype.kind in "fiub":
        a, b = a.astype(float), b.astype(float)
        return bool(np.all((np.abs(a - b) <= tol * np.maximum(1.0, np.abs(a))) | (np.isnan(a) & np.isnan(b))))
    return bool(np.all(a == b))


def compare(ref: str | Path, new: str | Path, tol: float = TOLERANCE) -> list[str]:
    """Differences between two recordings (empty: the same within ``tol``)."""
    from ..recording.reader import read_log

    a, b = read_log(ref), read_log(new)
    name = Path(ref).name
    diffs = []
    sha_a = (a.metadata.get("perchlink") or {}).get("aircraft_sha256", "")
    sha_b = (b.metadata.get("perchlink") or {}).get("aircraft_sha256", "")
    if sha_a != sha_b:
        diffs.append(f"{name}: recorded with another aircraft file (sha256 {sha_a[:12]} vs the shipped "
                     f"{sha_b[:12]}): the recordings are stale, remake them with scripts/make_recordings.py")
    if a.topics != b.topics:
        diffs.append(f"{name}: topics/counts differ: {a.topics} vs {b.topics}")
        return diffs
    for topic in a.topics:
        enc = {c.message_encoding for c in a.channels.values() if c.topic == topic}
        if enc != {"json"}:
            ra, rb = list(a.iter_raw()), list(b.iter_raw())
            if [r[3] for r in ra] != [r[3] for r in rb]:
                diffs.append(f"{name}: raw frames on {topic} differ")
            continue
        ca, cb = a.arrays(topic), b.arrays(topic)
        if ca.keys() != cb.keys():
            diffs.append(f"{name} {topic}: fields differ: {sorted(set(ca) ^ set(cb))}")
            continue
        if not np.array_equal(np.round(ca["t"] * 1e9), np.round(cb["t"] * 1e9)):
            diffs.append(f"{name} {topic}: log times differ")
        for k in ca:
            if not _equal(ca[k], cb[k], tol):
                x, y = ca[k], cb[k]
                detail = ""
                if x.dtype.kind == "f" and y.dtype.kind == "f" and x.shape == y.shape:
                    d = np.nanmax(np.abs(x - y)) if len(x) else 0.0
                    detail = f" (max |diff| {d:.3g})"
                diffs.append(f"{name} {topic}.{k}: values differ{detail}")
    return diffs


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def describe(path: str | Path) -> dict:
    from ..recording.reader import read_log

    log = read_log(path)
    st = log.arrays("/sim/state") if "/sim/state" in log.topics else {}
    return {"file": Path(path).name, "bytes": Path(path).stat().st_size, "duration_s": log.duration,
            "topics": dict(log.topics),
            "alpha_final_deg": math.degrees(float(st["alpha"][-1])) if "alpha" in st else None}

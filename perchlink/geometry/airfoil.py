"""Airfoil section data: real polars read from plain files, and the built-in ideal thin section.

A polar file is CSV (``sim/airfoils/<name>.csv``): comment lines start with ``#`` (the source and
its citation), then a header ``re,alpha_deg,cl,cd,cm`` and one row per (Reynolds number, angle).
Every polar is resampled at load onto one common, uniform angle grid (:data:`ALPHA_GRID`) so that
lofting between sections and vectorized look-ups are plain array arithmetic.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError

#: Common section-angle grid, radians: -25..+30 deg in 0.25 deg steps.
ALPHA_GRID = np.deg2rad(np.arange(-25.0, 30.0 + 1e-9, 0.25))
_DA = ALPHA_GRID[1] - ALPHA_GRID[0]

#: Name of the ideal section: cl = 2*pi*alpha, cd = cm = 0 at every angle.
THIN = "thin"


@dataclass(frozen=True)
class Polar:
    """Section coefficients on :data:`ALPHA_GRID` at one or more Reynolds numbers.

    ``cl``, ``cd``, ``cm`` have shape ``(len(re), len(ALPHA_GRID))``; ``cm`` is about the quarter chord,
    positive nose-up.
    """

    name: str
    re: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray
    source: str = ""

    def at_re(self, re: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cl, cd, cm) on ALPHA_GRID, linearly interpolated in log(Re) and clamped to the data."""
        if len(self.re) == 1:
            return self.cl[0], self.cd[0], self.cm[0]
        lr = np.log(self.re)
        x = float(np.clip(np.log(re), lr[0], lr[-1]))
        i = int(np.clip(np.searchsorted(lr, x) - 1, 0, len(lr) - 2))
        t = (x - lr[i]) / (lr[i + 1] - lr[i])
        return tuple((1 - t) * a[i] + t * a[i + 1] for a in (self.cl, self.cd, self.cm))

    def linear_fit(self, re: float, lo_deg: float = -4.0, hi_deg: float = 6.0) -> tuple[float, float]:
        """Lift slope (per rad) and zero-lift angle (rad) fitted over the attached-flow range."""
        cl, _, _ = self.at_re(re)
        m = (ALPHA_GRID >= np.deg2rad(lo_deg) - 1e-12) & (ALPHA_GRID <= np.deg2rad(hi_deg) + 1e-12)
        slope, icpt = np.polyfit(ALPHA_GRID[m], cl[m], 1)
        return float(slope), float(-icpt / slope)


def thin_polar() -> Polar:
    """The ideal thin section used for verification against lifting-line known answers."""
    z = np.zeros((1, len(ALPHA_GRID)))
    return Polar(THIN, np.array([1e6]), (2 * np.pi * ALPHA_GRID)[None, :], z, z.copy(), "thin-airfoil theory")


def interp_uniform(table: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Linear interpolation of per-row tables on ALPHA_GRID, clamped at the grid ends.

    ``table`` is ``(n, len(ALPHA_GRID))`` (one row per strip); ``alpha`` is ``(n, ...)`` radians.
    Vectorized over strips and cases, which a loop of ``np.interp`` is not.
    """
    s = (np.clip(alpha, ALPHA_GRID[0], ALPHA_GRID[-1]) - ALPHA_GRID[0]) / _DA
    i = np.minimum(s.astype(np.intp), len(ALPHA_GRID) - 2)
    t = s - i
    rows = np.arange(table.shape[0]).reshape((-1,) + (1,) * (alpha.ndim - 1))
    return (1 - t) * table[rows, i] + t * table[rows, i + 1]


def read_polar_csv(path: Path) -> Polar:
    """Read a polar file (format in the module docstring) and resample it onto ALPHA_GRID."""
    path = Path(path)
    if not path.is_file():
        raise InputError("airfoil polar file not found", file=path)
    source_lines: list[str] = []
    rows: list[list[str]] = []
    with path.open(newline="") as f:
        for line in f:
            if line.startswith("#"):
                source_lines.append(line[1:].strip())
            elif line.strip():
                rows.append(next(csv.reader([line])))
    if not rows or [h.strip() for h in rows[0]] != ["re", "alpha_deg", "cl", "cd", "cm"]:
        raise InputError("header must be 're,alpha_deg,cl,cd,cm'", file=path)
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=float)
    except ValueError as e:
        raise InputError(f"non-numeric value ({e})", file=path) from None
    if data.ndim != 2 or data.shape[0] < 4 or not np.all(np.isfinite(data)):
        raise InputError("needs at least 4 finite rows", file=path)
    res = np.unique(data[:, 0])
    out = {k: [] for k in ("cl", "cd", "cm")}
    for re in res:
        d = data[data[:, 0] == re]
        d = d[np.argsort(d[:, 1])]
        a = np.deg2rad(d[:, 1])
        if np.any(np.diff(a) <= 0):
            raise InputError(f"repeated alpha_deg at re={re:g}", file=path, field="alpha_deg")
        if a[0] > np.deg2rad(-10) + 1e-9 or a[-1] < np.deg2rad(20) - 1e-9:
            raise InputError(f"polar at re={re:g} must cover -10..20 deg, has {d[0, 1]:g}..{d[-1, 1]:g}",
                             file=path, field="alpha_deg")
        for j, k in enumerate(("cl", "cd", "cm")):
            # Beyond the data the section is held at its last value (no extrapolated lift).
            out[k].append(np.interp(ALPHA_GRID, a, d[:, 2 + j]))
    return Polar(path.stem, res, *(np.array(out[k]) for k in ("cl", "cd", "cm")),
                 source=" ".join(source_lines))


@lru_cache(maxsize=64)
def _load_cached(path: str, mtime: float) -> Polar:
    return read_polar_csv(Path(path))


def load_polar(name: str, search_dirs: tuple[Path, ...]) -> Polar:
    """The polar called ``name``: ``thin`` or ``<dir>/<name>.csv`` in the first dir that has it."""
    if name == THIN:
        return thin_polar()
    for d in search_dirs:
        p = Path(d) / f"{name}.csv"
        if p.is_file():
            return _load_cached(str(p.resolve()), p.stat().st_mtime)
    raise InputError(f"unknown airfoil '{name}' (looked for {name}.csv in "
                     + ", ".join(str(d) for d in search_dirs) + f", or use '{THIN}')")


def blend(a: Polar, b: Polar, t: float, re: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Section coefficients lofted linearly between two sections at fraction ``t`` (0 = a, 1 = b)."""
    ca, cb = a.at_re(re), b.at_re(re)
    return tuple((1 - t) * x + t * y for x, y in zip(ca, cb))

"""The morphing aerodynamic database: Weissinger loads tabulated over flight condition and shape.

Axes (paper Table 1, in radians in memory): ``alpha``, ``iota``, ``theta_b``, ``tail_incidence``
(= theta_t - theta_b, :func:`~perchlink.geometry.aircraft.tail_incidence`), ``delta_a``, ``delta_e``;
their ranges come from the aircraft file's ``[database]`` section (degrees: min, max, step).
Channels per grid point: :data:`CHANNELS` (coefficients on S and c_bar, Cm about the reference point,
eps in rad). Totals are the sums of the two components.

Building groups the cases by geometry: the Weissinger matrix depends only on theta_b, so each boom
angle is factored once and all of its cases are right-hand-side columns, in chunks that an executor
(local processes, in-process, or a Dask cluster) runs in parallel.

Look-ups are multilinear on the grid; outside it they clamp to the edge, count, and warn once per axis
(``strict=True`` raises instead): never silent extrapolation. The flight model extends alpha beyond
the grid with the post-stall blend of :mod:`perchlink.aero.post_stall` (the other axes stay clamped),
and reports both (:mod:`perchlink.dynamics.envelope`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import time
import warnings
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import InputError, OutOfTableWarning
from ..geometry.aircraft import Aircraft, surface_placement

AXES = ("alpha", "iota", "theta_b", "tail_incidence", "delta_a", "delta_e")
CHANNELS = ("wing_body.CL", "wing_body.CD", "wing_body.CDi", "wing_body.Cm",
            "tail.CL", "tail.CD", "tail.CDi", "tail.Cm", "eps")
#: Version of the .npz layout written by :meth:`AeroDatabase.save`; load refuses any other (a cache of
#: another version is rebuilt). 2: meta carries converged_fraction_by_alpha.
FORMAT_VERSION = 2
DEFAULT_PANELS = 40
#: Cases per executor task (REFERENCES: >= ~50 per task amortizes the dispatch; larger chunks keep
#: the batched solve efficient, smaller ones balance 2 workers and move the progress bar).
CHUNK = 4096
#: Below this many cases a process pool costs more than it saves (measured, benchmarks/bench_aero.py).
POOL_MIN_CASES = 8000


def grid_axes(aircraft: Aircraft, overrides: dict[str, tuple[float, float, float]] | None = None
              ) -> dict[str, np.ndarray]:
    """Axes in radians from the aircraft's ``[database]`` (degrees: min, max, step), with overrides.

    Every axis must be present and its step must divide its range (the look-up relies on uniform
    spacing); a single-point axis is given as min == max.
    """
    spec = dict(aircraft.database)
    spec.update(overrides or {})
    out = {}
    for name in AXES:
        if name not in spec:
            raise InputError(f"aircraft '{aircraft.name}' has no database axis '{name}' (needs all of: "
                             + ", ".join(AXES) + ")", file=aircraft.source or None, field=f"database.{name}")
        lo, hi, step = (float(v) for v in spec[name])
        if hi == lo:
            out[name] = np.array([math.radians(lo)])
            continue
        n = (hi - lo) / step
        if step <= 0 or hi < lo or abs(n - round(n)) > 1e-6:
            raise InputError(f"step {step:g} must divide the range {lo:g}..{hi:g}", file=aircraft.source or None,
                             field=f"database.{name}")
        out[name] = np.deg2rad(np.linspace(lo, hi, int(round(n)) + 1))
    return out


# ---------------------------------------------------------------- the table

@dataclass
class AeroDatabase:
    """A tabulated aerodynamic model: ``values[i_alpha, i_iota, ..., i_channel]``.

    ``axes``: name -> grid (rad, uniform, increasing); ``names``: channel names; ``meta``: provenance
    (aircraft name and file sha256, perchlink version, units, panels, created, seconds, ...).
    """

    axes: dict[str, np.ndarray]
    names: tuple[str, ...]
    values: np.ndarray
    meta: dict = field(default_factory=dict)
    strict: bool = False

    def __post_init__(self):
        self.axes = {k: np.asarray(v, dtype=float) for k, v in self.axes.items()}
        self.names = tuple(self.names)
        self.values = np.ascontiguousarray(self.values, dtype=float)
        shape = tuple(len(a) for a in self.axes.values())
        if self.values.shape != shape + (len(self.names),):
            raise InputError(f"table shape {self.values.shape} does not match axes {shape} and "
                             f"{len(self.names)} channels")
        self._prepare()

    def _prepare(self) -> None:
        """Precompute what the scalar look-up needs as plain Python numbers (no numpy per call)."""
        self._axis_names = tuple(self.axes)
        self._lo = [float(a[0]) for a in self.axes.values()]
        self._hi = [float(a[-1]) for a in self.axes.values()]
        self._n = [len(a) for a in self.axes.values()]
        self._step = [float(a[1] - a[0]) if len(a) > 1 else 1.0 for a in self.axes.values()]
        self._inv = [1.0 / s for s in self._step]
        nout = len(self.names)
        self._flat = self.values.reshape(-1, nout)
        strides = np.cumprod([1] + self._n[::-1])[:-1][::-1]  # row strides of the flattened grid
        self._strides = [int(s) for s in strides]
        # The 2^d cell corners: bit k of a corner's index is its side along axis k (the order in which
        # lookup() builds the weights); a single-point axis contributes offset 0 on both sides.
        d = len(self._n)
        if d != 6:
            raise InputError(f"the table needs the 6 axes {', '.join(AXES)}, has {', '.join(self._axis_names)}")
        self._corner_bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1  # (2^d, d)
        eff = [s if n > 1 else 0 for s, n in zip(self._strides, self._n)]
        self._offsets = self._corner_bits @ np.array(eff)
        # Scalar path (lookup_list): offsets of the 16 slow-axis corners (axes 1-4, bit j = axis 1 + j)
        # for each of the 4 fast corners (alpha side * 2 + delta_e side): shape (4, 16).
        slow = ((np.arange(16)[:, None] >> np.arange(4)[None, :]) & 1) @ np.array(eff[1:5])
        fast = np.array([0, eff[5], eff[0], eff[0] + eff[5]])
        self._off2 = fast[:, None] + slow[None, :]  # (4 fast, 16 slow)
        self._skey: tuple | None = None
        self._sbase = 0
        self._sw = np.ones(16)
        self._blocks: dict[tuple[int, int], list] = {}
        self._rows: dict[int, np.ndarray] = {}
        self._cells: dict[int, np.ndarray] = {}  # lookup(): the 64 corner rows of a cell
        self.out_of_table = 0
        self.out_of_table_axes = {k: 0 for k in self._axis_names}
        self._warned: set[str] = set()
        self._calls = 0  # look-ups so far, so one look-up leaving on two axes counts once
        self._last_out_call = -1

    # ------------------------------------------------------------ look-ups
    def _outside(self, k: int, v: float) -> None:
        name = self._axis_names[k]
        lo, hi = math.degrees(self._lo[k]), math.degrees(self._hi[k])
        if self.strict:
            raise InputError(f"{name} = {math.degrees(v):.4g} deg is outside the aerodynamic table "
                             f"[{lo:g}, {hi:g}] deg")
        self.out_of_table_axes[name] += 1
        if name not in self._warned:
            self._warned.add(name)
            warnings.warn(f"{name} = {math.degrees(v):.4g} deg outside the aerodynamic table [{lo:g}, {hi:g}] deg: "
                          "clamped to the edge (counted in .out_of_table)", OutOfTableWarning, stacklevel=3)

    def lookup(self, alpha: float, iota: float, theta_b: float, tail_incidence: float, delta_a: float,
               delta_e: float) -> np.ndarray:
        """Channels (n_out,) at one point, multilinear.

        Plain Python floats for the cell search, one gather of the 64 cell corners, and two small dot
        products with the corner weights of axes 0-2 and 3-5 (built by doubling). Trim and the linear
        models use this path; ODE right-hand sides use :meth:`lookup_list` (the same values to
        ~1e-16 relative, in a different summation order, ~4x faster).
        """
        base = 0
        wa = [1.0]
        wb = [1.0]
        k = 0
        for v in (alpha, iota, theta_b, tail_incidence, delta_a, delta_e):
            v = float(v)
            lo = self._lo[k]
            if not (lo - 1e-9 <= v <= self._hi[k] + 1e-9):  # also catches NaN
                v = self._clamp(k, v)
            n = self._n[k]
            t = 0.0
            if n > 1:
                x = (v - lo) * self._inv[k]
                i = int(x)
                if i >= n - 1:
                    i = n - 2
                elif i < 0:
                    i = 0
                t = x - i
                base += i * self._strides[k]
            u = 1.0 - t
            if k < 3:
                wa = [a * u for a in wa] + [a * t for a in wa]
            else:
                wb = [a * u for a in wb] + [a * t for a in wb]
            k += 1
        self._calls += 1
        # Corner c = a + 8 b (a: bits of axes 0-2, b: bits of axes 3-5) -> rows[b, a, :], cached by cell
        # (trim's root finder stays in one or two cells). The weights go to np.dot as arrays: the same
        # conversion np.dot makes of a list, ~3 us less per call.
        rows = self._cells.get(base)
        if rows is None:
            if len(self._cells) > 4096:
                self._cells.clear()
            rows = self._cells[base] = self._flat.take(self._offsets + base, axis=0).reshape(8, 8, -1)
        return np.dot(np.array(wb), np.dot(np.array(wa), rows))

    def lookup_list(self, alpha: float, iota: float, theta_b: float, tail_incidence: float, delta_a: float,
                    delta_e: float) -> list[float]:
        """:meth:`lookup` as a list of Python floats: the scalar path of ODE right-hand sides (same
        bounds handling, counting, warnings and strict errors).

        Multilinear interpolation is separable, so it is done in two stages. The four slow axes
        (iota, theta_b, tail incidence, delta_a: the morphing shape and the aileron) are reduced
        first, with their 16 corner weights, to the 2 x 2 corners of the current (alpha, delta_e)
        cell; that block is cached while the slow values stay exactly the same (they change only
        while the aircraft morphs), and the gathered 64 table rows are cached by cell. What is
        left per call is the bounds check and a bilinear blend of 4 corners on Python floats.
        The result is the same multilinear value (summation order differs: ~1e-16 relative).
        """
        lo, hi = self._lo, self._hi
        alpha, iota, theta_b = float(alpha), float(iota), float(theta_b)
        tail_incidence, delta_a, delta_e = float(tail_incidence), float(delta_a), float(delta_e)
        # Bounds in axis order (strict mode raises on the first axis out), as NaN-safe comparisons.
        if not (lo[0] - 1e-9 <= alpha <= hi[0] + 1e-9):
            alpha = self._clamp(0, alpha)
        if not (lo[1] - 1e-9 <= iota <= hi[1] + 1e-9):
            iota = self._clamp(1, iota)
        if not (lo[2] - 1e-9 <= theta_b <= hi[2] + 1e-9):
            theta_b = self._clamp(2, theta_b)
        if not (lo[3] - 1e-9 <= tail_incidence <= hi[3] + 1e-9):
            tail_incidence = self._clamp(3, tail_incidence)
        if not (lo[4] - 1e-9 <= delta_a <= hi[4] + 1e-9):
            delta_a = self._clamp(4, delta_a)
        if not (lo[5] - 1e-9 <= delta_e <= hi[5] + 1e-9):
            delta_e = self._clamp(5, delta_e)
        self._calls += 1
        key = (iota, theta_b, tail_incidence, delta_a)
        if key != self._skey:
            self._set_slow(key)
        ia, ta = self._cell_of(0, alpha)
        ie, te = self._cell_of(5, delta_e)
        ck = (ia, ie)
        blk = self._blocks.get(ck)
        if blk is None:
            blk = self._blocks[ck] = self._block(ia, ie)
        r00, r01, r10, r11 = blk  # corners (alpha side, delta_e side)
        ua, ue = 1.0 - ta, 1.0 - te
        w00, w01, w10, w11 = ua * ue, ua * te, ta * ue, ta * te
        return [w00 * a + w01 * b + w10 * c + w11 * d for a, b, c, d in zip(r00, r01, r10, r11)]

    def _cell_of(self, k: int, v: float) -> tuple[int, float]:
        """(cell index, fraction) of an in-range value on axis k (a single-point axis: (0, 0.0))."""
        n = self._n[k]
        if n == 1:
            return 0, 0.0
        x = (v - self._lo[k]) * self._inv[k]
        i = int(x)
        if i >= n - 1:
            i = n - 2
        elif i < 0:
            i = 0
        return i, x - i

    def _set_slow(self, key: tuple[float, float, float, float]) -> None:
        """Cell and 16 corner weights of the slow axes 1-4 (corner bit j = side along axis 1 + j)."""
        # _cell_of of the four axes written out (the same operations): this runs on every right-hand-side
        # call while the aircraft morphs
        ns, los, inv, st = self._n, self._lo, self._inv, self._strides
        base = 0
        ts = []
        for k in (1, 2, 3, 4):
            n = ns[k]
            if n == 1:
                ts.append(0.0)
                continue
            x = (key[k - 1] - los[k]) * inv[k]
            i = int(x)
            if i >= n - 1:
                i = n - 2
            elif i < 0:
                i = 0
            ts.append(x - i)
            base += i * st[k]
        self._sbase = base
        t1, t2, t3, t4 = ts
        u1, u2, u3, u4 = 1.0 - t1, 1.0 - t2, 1.0 - t3, 1.0 - t4
        w12 = (u1 * u2, t1 * u2, u1 * t2, t1 * t2)
        w34 = (u3 * u4, t3 * u4, u3 * t4, t3 * t4)
        # an array now: np.dot converting a list of 16 floats costs more than the product itself (~3 us)
        self._sw = np.array([a * b for b in w34 for a in w12])
        self._skey = key
        self._blocks = {}

    def _block(self, ia: int, ie: int) -> tuple[list[float], list[float], list[float], list[float]]:
        """The 4 (alpha, delta_e) corners of the cell, reduced over the slow axes with the current weights."""
        base = self._sbase + ia * self._strides[0] + ie * self._strides[5]
        rows = self._rows.get(base)
        if rows is None:
            if len(self._rows) > 4096:
                self._rows.clear()
            # (16 slow corners, 4 fast corners x n_out), contiguous for one dot per block.
            rows = np.ascontiguousarray(self._flat.take(self._off2.T + base, axis=0).reshape(16, -1))
            self._rows[base] = rows
        v = np.dot(self._sw, rows).tolist()
        n = len(self.names)
        return v[:n], v[n:2 * n], v[2 * n:3 * n], v[3 * n:]

    def _clamp(self, k: int, v: float) -> float:
        """Count, warn (once per axis) or raise for a value outside axis k; return the edge value."""
        if self._calls != self._last_out_call:
            self._last_out_call = self._calls
            self.out_of_table += 1
        self._outside(k, v)
        return self._lo[k] if (v != v or v < self._lo[k]) else self._hi[k]

    def lookup_many(self, points: np.ndarray) -> np.ndarray:
        """Channels (n, n_out) at points (n, 6) in axis order; same clamping, counting and warnings."""
        p = np.array(points, dtype=float, ndmin=2)
        if p.shape[1] != len(self._n):
            raise InputError(f"points must have {len(self._n)} columns ({', '.join(self._axis_names)})")
        lo, hi = np.array(self._lo), np.array(self._hi)
        bad = (p < lo - 1e-9) | (p > hi + 1e-9) | np.isnan(p)
        if bad.any():
            rows = np.flatnonzero(bad.any(axis=1))
            for k in np.flatnonzero(bad.any(axis=0)):
                idx = np.flatnonzero(bad[:, k])
                self._outside(k, p[idx[0], k])  # raises when strict; counts one and warns once
                self.out_of_table_axes[self._axis_names[k]] += len(idx) - 1
            self.out_of_table += len(rows)
            p = np.where(np.isnan(p), lo, np.clip(p, lo, hi))
        n = np.array(self._n)
        x = (p - lo) * np.array(self._inv)
        i = np.clip(x.astype(np.intp), 0, np.maximum(n - 2, 0))
        t = np.where(n > 1, x - i, 0.0)
        base = (i * np.array(self._strides)).sum(axis=1)
        # corner weights (n, 64) by doubling along the axes, corner bit k = side along axis k: the product
        # of the six factors in axis order, as np.prod over them gives it, without the (n, 64, 6) temporaries
        w = np.ones((len(p), 1))
        for k in range(t.shape[1]):
            tk = t[:, k:k + 1]
            w = np.concatenate([w * (1.0 - tk), w * tk], axis=1)
        rows = self._flat[base[:, None] + self._offsets[None, :]]  # (n, 64, n_out)
        return np.einsum("nc,nco->no", w, rows)

    def __call__(self, *args) -> np.ndarray:
        return self.lookup(*args)

    def reset_counters(self) -> None:
        self.out_of_table = 0
        self.out_of_table_axes = {k: 0 for k in self._axis_names}
        self._warned.clear()

    def channel(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"no channel '{name}' (have: {', '.join(self.names)})") from None

    def with_channels(self, names: list[str], values: np.ndarray) -> "AeroDatabase":
        """A new table with extra channels (grid_shape + (len(names),)) appended on the same grid."""
        extra = np.asarray(values, dtype=float)
        if extra.ndim == self.values.ndim - 1:
            extra = extra[..., None]
        dup = set(names) & set(self.names)
        if dup:
            raise InputError(f"channels already present: {', '.join(sorted(dup))}")
        return AeroDatabase(dict(self.axes), self.names + tuple(names),
                            np.concatenate([self.values, extra], axis=-1), dict(self.meta), self.strict)

    @property
    def combinations(self) -> int:
        return int(np.prod([len(a) for a in self.axes.values()]))

    # ------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write one .npz holding everything (format: docs/aero.md); atomic (temporary file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        arrays = {f"axis_{k}": v for k, v in self.axes.items()}
        with open(tmp, "wb") as f:
            np.savez(f, format_version=np.array(FORMAT_VERSION), axis_names=np.array(list(self.axes)),
                     names=np.array(list(self.names)), values=self.values,
                     meta=np.array(json.dumps(self.meta, sort_keys=True)), **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path, *, strict: bool = False) -> "AeroDatabase":
        """Read a file written by :meth:`save`; refuses unknown format versions and foreign files."""
        path = Path(path)
        if not path.is_file():
            raise InputError("aerodynamic database not found", file=path)
        try:
            with np.load(path, allow_pickle=False) as z:
                if "format_version" not in z.files:
                    raise InputError("not a perchlink aerodynamic database (no format_version)", file=path)
                ver = int(z["format_version"])
                if ver != FORMAT_VERSION:
                    raise InputError(f"unknown database format version {ver} (this perchlink reads "
                                     f"{FORMAT_VERSION}); rebuild it with 'perchlink aero build'", file=path)
                axes = {str(k): z[f"axis_{k}"] for k in z["axis_names"]}
                names = tuple(str(n) for n in z["names"])
                values = z["values"]
                meta = json.loads(str(z["meta"]))
        except InputError:
            raise
        except (OSError, ValueError, KeyError) as e:
            raise InputError(f"unreadable aerodynamic database ({e})", file=path) from None
        return cls(axes, names, values, meta, strict)

    @classmethod
    def load_for(cls, path: str | Path, aircraft: Aircraft, *, strict: bool = False) -> "AeroDatabase":
        """:meth:`load`, then check the table was built from this very aircraft file (sha256)."""
        db = cls.load(path, strict=strict)
        have = db.meta.get("aircraft_sha256", "")
        if have != aircraft.sha256:
            raise InputError(f"database was built for another aircraft file (sha256 {have[:12] or '?'}, "
                             f"'{db.meta.get('aircraft', '?')}'); this one is {aircraft.sha256[:12]} "
                             f"('{aircraft.name}'): rebuild it with 'perchlink aero build'", file=path)
        return db


# ---------------------------------------------------------------- building

#: Per-process cache of factored systems, so the chunks of one geometry a worker runs share a factorization.
_SYSTEMS: dict[str, object] = {}

#: Sub-grid of one geometry group: every axis but theta_b, in table order.
_SUB = tuple(a for a in AXES if a != "theta_b")


def _solve_chunk(token: str, lattice, surf_inc: np.ndarray, sub_axes: dict[str, np.ndarray], start: int,
                 stop: int, options: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve cases [start, stop) of one theta_b group (flattened sub-grid): (values, iterations, converged).

    ``surf_inc`` is (n_surfaces, n_iota, n_tail_incidence): each surface's incidence from
    ``surface_placement`` for every (iota, tail incidence) pair of the grid.
    """
    from .weissinger import assemble, loads, solve, strip_inputs

    system = _SYSTEMS.get(token)
    if system is None:
        if len(_SYSTEMS) > 16:
            _SYSTEMS.clear()
        system = _SYSTEMS[token] = assemble(lattice)
    shape = tuple(len(sub_axes[a]) for a in _SUB)
    ia, ii, it, ida, ide = np.unravel_index(np.arange(start, stop), shape)
    alpha = sub_axes["alpha"][ia]
    inc = surf_inc[:, ii, it]
    defl = {"delta_a": sub_axes["delta_a"][ida], "delta_e": sub_axes["delta_e"][ide]}
    geo, flap = strip_inputs(system, alpha, inc, defl)
    sol = solve(system, geo, flap, **options)
    parts, eps = loads(system, alpha, sol, flap)
    cols = []
    for name in CHANNELS:
        if name == "eps":
            cols.append(eps)
        else:
            comp, coef = name.split(".")
            cols.append(getattr(parts[comp], coef))
    return np.stack(cols, axis=1), sol.iterations, sol.converged


class _InProcess(Executor):
    """Runs each task at submit time: the executor for small jobs (no pool start-up, no pickling)."""

    def submit(self, fn, /, *args, **kwargs):
        from concurrent.futures import Future

        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - handed to the caller through the future
            f.set_exception(e)
        return f


#: Environment of the pool's workers: one BLAS thread each (the workers already use every core;
#: threaded BLAS on these small matrices only oversubscribes).
_WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _spawn_safe() -> bool:
    """Whether "spawn" workers can start: they re-import the main script, which must then be
    guarded by ``if __name__ == "__main__":`` (a user's top-level script often is not)."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if not path:
        return True  # interactive or -c: nothing to re-import
    try:
        return "__main__" in Path(path).read_text(errors="ignore")
    except OSError:
        return False


def _local_pool() -> ProcessPoolExecutor:
    """A process pool of one worker per core (at most 2: this is a 2-core target), started with
    "spawn" so each worker imports numpy with :data:`_WORKER_ENV` in place; start the workers now,
    while that environment is set."""
    import multiprocessing as mp

    n = max(1, min(2, os.cpu_count() or 1))
    saved = {k: os.environ.get(k) for k in _WORKER_ENV}
    os.environ.update(_WORKER_ENV)
    try:
        pool = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"))
        for f in [pool.submit(_noop) for _ in range(n)]:
            f.result()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return pool


def _noop() -> None:
    return None


def _show_progress(progress: bool | None) -> bool:
    if progress is not None:
        return bool(progress)
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def build_database(aircraft: Aircraft, *, panels: int = DEFAULT_PANELS, executor: Executor | None = None,
                   scheduler: str | None = None, progress: bool | None = None,
                   axes: dict[str, tuple[float, float, float]] | None = None, chunk: int = CHUNK,
                   relax: float = 1.0, tol: float = 1e-4, max_iter: int = 80) -> AeroDatabase:
    """Tabulate the Weissinger loads of ``aircraft`` over its ``[database]`` grid.

    ``axes`` overrides grid axes (degrees: min, max, step), e.g. for a small test grid. ``executor``
    is any ``concurrent.futures.Executor``; by default small jobs run in-process and large ones in a
    local process pool; ``scheduler="tcp://host:8786"`` uses a Dask cluster
    (``Client(scheduler).get_executor()``, extra ``perchlink[dask]``). ``progress``: a tqdm bar on
    stderr (default: only when stderr is a terminal).
    """
    from .lattice import build_lattice

    t0 = time.perf_counter()
    grid = grid_axes(aircraft, axes)
    sub = {a: grid[a] for a in _SUB}
    per_group = int(np.prod([len(v) for v in sub.values()]))
    total = per_group * len(grid["theta_b"])
    options = dict(relax=relax, tol=tol, max_iter=max_iter)
    client = None
    own_pool = None
    if executor is None and scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--scheduler needs Dask: pip install 'perchlink[dask]'") from None
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise InputError(f"cannot reach the Dask scheduler at {scheduler} ({e})") from None
        executor = client.get_executor()
    if executor is None:
        executor = _InProcess()
        if total >= POOL_MIN_CASES and (os.cpu_count() or 1) > 1 and _spawn_safe():
            try:
                own_pool = executor = _local_pool()
            except BrokenProcessPool:  # workers could not start: build here instead
                own_pool, executor = None, _InProcess()
    tag = f"{aircraft.sha256 or id(aircraft)}:{aircraft.name}:{panels}"
    futures = []
    try:
        for ib, tb in enumerate(grid["theta_b"]):
            cfg = {"theta_b": float(tb)}
            lattice = build_lattice(aircraft, cfg, panels=panels)
            surf_inc = np.empty((len(aircraft.surfaces), len(sub["iota"]), len(sub["tail_incidence"])))
            for i, io in enumerate(sub["iota"]):
                for j, ti in enumerate(sub["tail_incidence"]):
                    c = {**lattice.config, "iota": float(io), "theta_t": float(ti + tb)}
                    surf_inc[:, i, j] = [surface_placement(aircraft, s, c)[2] for s in aircraft.surfaces]
            token = f"{tag}:{float(tb)!r}"
            for start in range(0, per_group, chunk):
                stop = min(per_group, start + chunk)
                fut = executor.submit(_solve_chunk, token, lattice, surf_inc, sub, start, stop, options)
                futures.append((ib, start, stop, fut))
        values = np.empty((len(grid["theta_b"]), per_group, len(CHANNELS)))
        iters = np.empty((len(grid["theta_b"]), per_group), dtype=int)
        conv = np.empty((len(grid["theta_b"]), per_group), dtype=bool)
        from tqdm import tqdm

        with tqdm(total=total, desc=f"aero database {aircraft.name}", unit="case", file=sys.stderr,
                  disable=not _show_progress(progress), leave=False) as bar:
            for ib, start, stop, fut in futures:
                v, it, cv = fut.result()
                values[ib, start:stop], iters[ib, start:stop], conv[ib, start:stop] = v, it, cv
                bar.update(stop - start)
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)
        if client is not None:
            client.close()
    # (theta_b, alpha, iota, tail_incidence, delta_a, delta_e, out) -> table axis order.
    shape = tuple(len(sub[a]) for a in _SUB)
    values = values.reshape((len(grid["theta_b"]),) + shape + (len(CHANNELS),))
    values = np.moveaxis(values, 0, AXES.index("theta_b"))
    seconds = time.perf_counter() - t0
    from .. import __version__

    ref = aircraft.reference
    meta = {
        "aircraft": aircraft.name, "aircraft_sha256": aircraft.sha256, "aircraft_source": aircraft.source,
        "perchlink_version": __version__, "format_version": FORMAT_VERSION, "panels": panels,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"), "seconds": round(seconds, 3),
        "combinations": total, "converged_fraction": float(conv.mean()),
        # per alpha node: non-convergence gathers beyond stall, at the table's alpha edges
        "converged_fraction_by_alpha": np.moveaxis(conv.reshape((len(grid["theta_b"]),) + shape), 1, 0)
        .reshape(shape[0], -1).mean(axis=1).round(5).tolist(), "max_iterations": int(iters.max()),
        "mean_iterations": float(iters.mean()), "solver": dict(options, method="Weissinger + DeYoung-Harper"),
        "units": {"angles": "rad", "coefficients": f"on S = {ref.area:g} m^2 and c_bar = {ref.chord:g} m",
                  "Cm": f"about x = {ref.x:g} m, z = {ref.z:g} m (geometry frame), nose-up positive",
                  "eps": "rad, mean downwash angle at the tail"},
        "reference": {"area": ref.area, "span": ref.span, "chord": ref.chord, "x": ref.x, "z": ref.z,
                      "speed": ref.speed},
        "sha256": hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest(),
    }
    return AeroDatabase(grid, CHANNELS, values, meta)


# ---------------------------------------------------------------- cache

def cache_path(aircraft: Aircraft) -> Path:
    """``$PERCHLINK_CACHE/aero_db/<name>-<sha12>.npz`` (cache root default ``~/.cache/perchlink``)."""
    root = Path(os.environ.get("PERCHLINK_CACHE") or Path.home() / ".cache" / "perchlink")
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", aircraft.name).strip("_") or "aircraft"
    return root / "aero_db" / f"{name}-{(aircraft.sha256 or 'nohash')[:12]}.npz"


def load_or_build(aircraft: Aircraft, path: str | Path | None = None, *, progress: bool | None = None,
                  panels: int = DEFAULT_PANELS, **build_options) -> AeroDatabase:
    """The aircraft's database from ``path`` (default :func:`cache_path`), built and saved if the file
    is missing, unreadable, of another format version, for another aircraft file or panel count."""
    path = Path(path) if path is not None else cache_path(aircraft)
    if path.is_file():
        try:
            db = AeroDatabase.load_for(path, aircraft)
            if db.meta.get("panels") == panels:
                return db
        except InputError:
            pass  # stale or foreign: rebuild below
    db = build_database(aircraft, panels=panels, progress=progress, **build_options)
    db.save(path)
    return db


__all__ = ["AeroDatabase", "AXES", "CHANNELS", "FORMAT_VERSION", "build_database", "load_or_build",
           "cache_path", "grid_axes"]

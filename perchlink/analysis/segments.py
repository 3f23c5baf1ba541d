"""Finding the quasi-steady (trim) segments and the transients of a flight, from telemetry only.

Criterion for a **trim segment** (documented in docs/compare.md):

* no actuator moves: every logged actuator stays within ``ACT_TOL`` of its value (rad; throttle in
  units of full throttle), and the first ``SETTLE_S`` seconds after any actuator change are skipped;
* the estimated state is quiet: the rolling standard deviation over ``WINDOW_S`` of the estimated
  pitch rate, angle of attack and airspeed stay below ``STD_MAX`` (q 1.5 deg/s, alpha 0.4 deg,
  V 0.4 m/s);
* the state is steady on the phugoid's time scale too: the rolling standard deviation over half a
  Lanchester period (``pi sqrt(2) V / g / 2``, from the log's median airspeed) of the airspeed and the
  pitch angle stay below ``SLOW_STD_MAX`` (0.3 m/s, 1.5 deg). A phugoid under way (after an input or a
  gust) trades speed for height at nearly constant alpha, so the fast criterion does not see it, but a
  segment that covers part of one is not a trim;
* it does not overlap a stretch of disturbed air (``exclude``: intervals, e.g. the gusts the wind
  estimate found, :mod:`.wind`);
* the run lasts at least ``MIN_TRIM_S`` (3 s).

A **transient** is a cluster of actuator changes (ruddervator or throttle edges less than
``CLUSTER_S`` apart) while the morph actuators (iota, theta_b, theta_t, delta_a) hold still. Its
*input window* runs from ``PRE_S`` before the first edge to ``POST_S`` after the last (short-period
identification); its *free response* runs from ``FREE_DELAY_S`` after the last edge until the next
actuator change or the end of the log (phugoid identification).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..dynamics.model import ACTUATORS

ACT_TOL = 2e-4
SETTLE_S = 1.0
WINDOW_S = 1.0
STD_MAX = {"q": np.radians(1.5), "alpha": np.radians(0.4), "V": 0.4}
MIN_TRIM_S = 3.0
SLOW_STD_MAX = {"V": 0.3, "theta": np.radians(1.5)}
#: Largest single elevator/throttle change that does not break a trim segment flown by an autopilot.
CLOSED_LOOP_ACT_TOL = {"delta_e": np.radians(0.3), "throttle": 0.02}
G = 9.80665
CLUSTER_S = 2.0
PRE_S = 0.5
POST_S = 2.0
FREE_DELAY_S = 1.5
MORPH = ("iota", "theta_b", "theta_t", "delta_a")
INPUTS = ("delta_e", "throttle")


@dataclass
class Edge:
    """One actuator change between two logged samples: (t_before, t_after], value before and after."""

    actuator: str
    t0: float
    t1: float
    v0: float
    v1: float


@dataclass
class Transient:
    edges: list[Edge]
    t_input: tuple[float, float]  # input window (short period)
    t_free: tuple[float, float]  # free response window (phugoid)
    config: dict[str, float] = field(default_factory=dict)  # actuators after the input


@dataclass
class Segment:
    t0: float
    t1: float
    config: dict[str, float]  # actuator positions held over the segment (NaN when not logged)

    @property
    def duration(self) -> float:
        return self.t1 - self.t0


def actuator_edges(act: dict[str, np.ndarray] | None) -> list[Edge]:
    """Changes between consecutive actuator samples; consecutive same-direction changes of one
    actuator (a rate-limited ramp spanning samples) merge into one edge."""
    if act is None:
        return []
    t = act["t"]
    out: list[Edge] = []
    for name in ACTUATORS:
        v = act.get(name)
        if v is None or len(v) < 2:
            continue
        d = np.diff(v)
        k = 0
        while k < len(d):
            if abs(d[k]) <= ACT_TOL:
                k += 1
                continue
            j = k
            while j + 1 < len(d) and abs(d[j + 1]) > ACT_TOL and np.sign(d[j + 1]) == np.sign(d[k]):
                j += 1
            out.append(Edge(name, float(t[k]), float(t[j + 1]), float(v[k]), float(v[j + 1])))
            k = j + 1
    out.sort(key=lambda e: e.t0)
    return out


def _rolling_std(t: np.ndarray, x: np.ndarray, width: float) -> np.ndarray:
    dt = np.median(np.diff(t)) if len(t) > 1 else 1.0
    n = max(int(round(width / dt)), 3)
    if len(x) < n:
        return np.full(len(x), np.inf)
    c1 = np.cumsum(np.insert(x, 0, 0.0))
    c2 = np.cumsum(np.insert(x * x, 0, 0.0))
    s1 = c1[n:] - c1[:-n]
    s2 = c2[n:] - c2[:-n]
    var = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
    out = np.full(len(x), np.inf)
    h = n // 2
    out[h:h + len(var)] = np.sqrt(var)
    return out


def config_at(act: dict[str, np.ndarray] | None, t: float) -> dict[str, float]:
    if act is None:
        return {}
    k = int(np.clip(np.searchsorted(act["t"], t, side="right") - 1, 0, len(act["t"]) - 1))
    return {n: float(act[n][k]) for n in ACTUATORS if n in act}


def slow_window(est) -> float:
    """Half the Lanchester phugoid period at the log's median airspeed (s): the slow-steadiness window."""
    V = est.V[np.isfinite(est.V)]
    v = float(np.median(V)) if len(V) else 15.0
    return 0.5 * np.pi * np.sqrt(2.0) * max(v, 1.0) / G


def slow_std(est, name: str) -> np.ndarray:
    """Rolling standard deviation of ``est.<name>`` over :func:`slow_window` (inf where undefined)."""
    x = getattr(est, name)
    if not np.all(np.isfinite(x)):
        return np.full(len(x), np.inf)
    return _rolling_std(est.t, x, slow_window(est))


def config_mean(act: dict[str, np.ndarray] | None, t0: float, t1: float) -> dict[str, float]:
    """Mean actuator positions over [t0, t1] (the held value when nothing moved; an autopilot's mean)."""
    if act is None:
        return {}
    m = (act["t"] >= t0) & (act["t"] <= t1)
    if not m.any():
        return config_at(act, 0.5 * (t0 + t1))
    return {n: float(np.mean(act[n][m])) for n in ACTUATORS if n in act}


def trim_segments(est, act: dict[str, np.ndarray] | None, edges: list[Edge] | None = None,
                  exclude: list[tuple[float, float]] = (),
                  closed_loop: list[tuple[float, float]] = ()) -> list[Segment]:
    """Quasi-steady segments (the criterion of the module docstring) on the estimator grid.

    ``closed_loop``: spans flown by an autopilot, whose elevator and throttle keep moving by small
    amounts while it holds the aircraft steady: there, changes of those two below ``CLOSED_LOOP_ACT_TOL``
    do not break a segment, and the segment's configuration is the mean over it."""
    t = est.t
    if len(t) < 10:
        return []
    ok = np.ones(len(t), bool)
    for name, ch in (("V", "airspeed"), ("theta", "theta")):
        thr = SLOW_STD_MAX[name]
        if getattr(est, "method", "") == "raw":  # the channel's own white noise on top
            thr = float(np.hypot(thr, 1.5 * est.noise.get(ch, 0.0)))
        ok &= slow_std(est, name) < thr
    for a, b in exclude:
        ok &= ~((t >= a) & (t <= b))
    for name in ("q", "alpha", "V"):
        x = getattr(est, name)
        if not np.all(np.isfinite(x)):
            if name == "alpha":
                continue
            return []
        thr = STD_MAX[name]
        if getattr(est, "method", "") == "raw":  # unfiltered channels: their own white noise on top
            ch = {"q": "gyro", "alpha": "alpha", "V": "airspeed"}[name]
            thr = float(np.hypot(thr, 2.0 * est.noise.get(ch, 0.0)))
        ok &= _rolling_std(t, x, WINDOW_S) < thr
    for e in (edges if edges is not None else actuator_edges(act)):
        if (e.actuator in INPUTS and abs(e.v1 - e.v0) < CLOSED_LOOP_ACT_TOL.get(e.actuator, 0.0)
                and any(a <= e.t0 and e.t1 <= b for a, b in closed_loop)):
            continue
        ok &= ~((t > e.t0 - 0.5 * WINDOW_S) & (t < e.t1 + SETTLE_S))
    ok[t < t[0] + 0.5 * WINDOW_S] = False  # the filter settles
    segs: list[Segment] = []
    k = 0
    n = len(t)
    while k < n:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and ok[j + 1]:
            j += 1
        if t[j] - t[k] >= MIN_TRIM_S:
            segs.append(Segment(float(t[k]), float(t[j]), config_mean(act, float(t[k]), float(t[j]))))
        k = j + 1
    return segs


def fast_edges(act: dict[str, np.ndarray] | None, names=INPUTS) -> list[Edge]:
    """Step-like changes: one sample interval whose change is above ``ACT_TOL`` and more than three
    times the changes of both neighbouring intervals (a slow ramp is not an edge)."""
    if act is None:
        return []
    t = act["t"]
    out = []
    for name in names:
        v = act.get(name)
        if v is None or len(v) < 3:
            continue
        d = np.abs(np.diff(v))
        nb = np.maximum(np.concatenate([[0.0], d[:-1]]), np.concatenate([d[1:], [0.0]]))
        for k in np.nonzero((d > ACT_TOL) & (d > 3 * nb))[0]:
            out.append(Edge(name, float(t[k]), float(t[k + 1]), float(v[k]), float(v[k + 1])))
    out.sort(key=lambda e: e.t0)
    return out


def still_windows(act: dict[str, np.ndarray] | None, t_start: float, t_end: float, edges: list[Edge]
                  ) -> list[tuple[float, float]]:
    """Intervals with no actuator movement, each starting ``FREE_DELAY_S`` after the last movement."""
    moves = sorted((e.t0, e.t1) for e in edges)
    out = []
    cur = t_start
    for a, b in moves:
        if a > cur:
            out.append((cur, a))
        cur = max(cur, b + FREE_DELAY_S)
    if t_end > cur:
        out.append((cur, t_end))
    return out


def transients(act: dict[str, np.ndarray] | None, t_end: float, edges: list[Edge] | None = None) -> list[Transient]:
    """Clusters of fast ruddervator/throttle edges with the morph actuators still; the free window
    is the first still interval after the cluster."""
    edges = actuator_edges(act) if edges is None else edges
    inputs = fast_edges(act)
    morph_t = sorted([e.t0 for e in edges if e.actuator in MORPH] + [e.t1 for e in edges if e.actuator in MORPH])
    clusters: list[list[Edge]] = []
    for e in inputs:
        if clusters and e.t0 - clusters[-1][-1].t1 < CLUSTER_S:
            clusters[-1].append(e)
        else:
            clusters.append([e])
    still = still_windows(act, float(act["t"][0]) if act is not None else 0.0, t_end, edges)
    out = []
    for c in clusters:
        a, b = c[0].t0 - PRE_S, c[-1].t1 + POST_S
        if any(a <= tm <= b for tm in morph_t):
            continue
        free = next((w for w in still if w[0] >= c[-1].t1), (t_end, t_end))
        out.append(Transient(c, (a, min(b, t_end)), free, config_at(act, free[0])))
    return out


__all__ = ["Edge", "Segment", "Transient", "actuator_edges", "trim_segments", "transients", "config_at",
           "fast_edges", "still_windows", "slow_window", "slow_std", "config_mean"]

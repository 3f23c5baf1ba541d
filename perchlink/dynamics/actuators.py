"""Rate-limited actuators (morphing and control surfaces, throttle).

One model, two uses: :func:`advance` moves a position toward a command held over a step (the
real-time loop), and :func:`rate_limited_path` gives the exact piecewise-linear response to a
piecewise-linear command schedule (batch runs), built from the same segment rule.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np


def advance(p: float, c: float, rate: float, dt: float) -> float:
    """Position after ``dt`` moving toward a constant command ``c`` at no more than ``rate``."""
    step = rate * dt
    d = c - p
    return c if abs(d) <= step else p + math.copysign(step, d)


@dataclass(frozen=True)
class PiecewiseLinear:
    """A schedule given by knots; repeated times make steps (the later knot wins from then on)."""

    t: np.ndarray
    v: np.ndarray

    @staticmethod
    def constant(value: float, t0: float = 0.0) -> "PiecewiseLinear":
        return PiecewiseLinear(np.array([t0]), np.array([float(value)]))

    def __call__(self, t: float) -> float:
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        if i < 0:
            return float(self.v[0])
        if i >= len(self.t) - 1:
            return float(self.v[-1])
        t0, t1 = self.t[i], self.t[i + 1]
        return float(self.v[i] + (self.v[i + 1] - self.v[i]) * (t - t0) / (t1 - t0))

    def left(self, t: float) -> float:
        """The limit from the left at t: before a step at t, its earlier value (exact, no nudged time)."""
        i = int(np.searchsorted(self.t, t, side="left")) - 1
        if i < 0:
            return float(self.v[0])
        if i >= len(self.t) - 1:
            return float(self.v[-1])
        t0, t1 = self.t[i], self.t[i + 1]
        if t == t1:
            return float(self.v[i + 1])
        return float(self.v[i] + (self.v[i + 1] - self.v[i]) * (t - t0) / (t1 - t0))


def rate_limited_path(cmd: PiecewiseLinear, p0: float, rate: float, t0: float, t1: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Exact knots (t, p) of a rate-limited follower of a piecewise-linear command on [t0, t1]."""
    ts = [t0]
    ps = [p0]
    p, t = p0, t0
    # Segment boundaries: command knots inside the window, then the window end.
    bounds = [float(x) for x in cmd.t if t0 < x < t1] + [t1]
    for tb in bounds:
        while t < tb - 1e-12:
            ca = cmd(t)
            cb = cmd(tb - 1e-12) if tb > t else ca
            s = (cb - ca) / (tb - t)  # command slope on this segment
            d = ca - p
            if abs(d) <= 1e-12 and abs(s) <= rate:
                p, t = cb, tb  # tracking
            else:
                direction = math.copysign(1.0, d if abs(d) > 1e-12 else s)
                closing = direction * rate - s  # how fast the gap closes
                tau = d / closing if closing != 0 else math.inf
                if 0 < tau < tb - t:
                    p, t = ca + s * tau, t + tau  # catches the command inside the segment
                else:
                    p, t = p + direction * rate * (tb - t), tb
            ts.append(t)
            ps.append(p)
        # A step at the boundary is seen at the start of the next segment.
    return np.array(ts), np.array(ps)


class ActuatorPaths:
    """Positions and rates of all actuators as functions of time, on one merged knot grid.

    Evaluation is one ``searchsorted`` and a lerp for every actuator at once, cheap enough for an
    ODE right-hand side.
    """

    def __init__(self, names: tuple[str, ...], paths: list[tuple[np.ndarray, np.ndarray]]):
        self.names = names
        grid = np.unique(np.concatenate([p[0] for p in paths]))
        self.t = grid
        self.p = np.stack([np.interp(grid, tk, pk) for tk, pk in paths], axis=1)
        dt = np.diff(grid)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.slope = np.where(dt[:, None] > 0, np.diff(self.p, axis=0) / dt[:, None], 0.0)
        # The same knots as Python floats, for at_list (the ODE right-hand side's path).
        self._tl = self.t.tolist()
        self._pl = self.p.tolist()
        self._sl = self.slope.tolist()
        self._zero = [0.0] * len(names)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(positions, rates) at time t, in the order of ``names``."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        if i < 0:
            return self.p[0], np.zeros(len(self.names))
        if i >= len(self.t) - 1:
            return self.p[-1], np.zeros(len(self.names))
        s = self.slope[i]
        return self.p[i] + s * (t - self.t[i]), s

    def at_list(self, t: float) -> tuple[list[float], list[float]]:
        """:meth:`at` on plain floats (lists), for right-hand sides called thousands of times."""
        i = bisect_right(self._tl, t) - 1
        if i < 0:
            return self._pl[0], self._zero
        if i >= len(self._tl) - 1:
            return self._pl[-1], self._zero
        s = self._sl[i]
        dt = t - self._tl[i]
        return [p + r * dt for p, r in zip(self._pl[i], s)], s

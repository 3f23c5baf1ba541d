"""Model predictions drawn beside a flight: the trim point and linear modes of the current configuration.

"The trim of the current configuration" at an instant is the level-flight trim (Eqs. 11-16) of the
actual morph and flaperon settings (iota, theta_b, theta_t, delta_a) *and the actual ruddervator*:
the angle of attack at which that ruddervator gives zero pitching moment, found with
:func:`perchlink.dynamics.trim.trim` (which returns the ruddervator for an angle of attack) by a secant
search warm-started from the previous point. It is where the aircraft would settle if the surfaces
stayed put, and it is what the quasi-static maneuvers command, so during a perch the measured alpha
should track it. Its airspeed, pitch angle, throttle and thrust are the reference lines; its
eigenvalues (:func:`perchlink.dynamics.modes.linear_modes`) are the predicted poles.

Predictions are evaluated at a few hertz of log time (``rate_hz``), not every sample, and cached by
configuration (rounded to 1e-5 rad), so a flight whose configuration holds still costs one trim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MORPH = ("iota", "theta_b", "theta_t", "delta_a")
_KEY_RES = 1e-5  # rad
#: A ruddervator excursion that comes back to where it started within HOLD_S seconds (a doublet, a
#: pulse) is an input, not a new trim: the predictions hold the ruddervator from before it.
HOLD_S = 5.0
HOLD_TOL = math.radians(0.2)  # rad: "back where it started"
HOLD_SETTLE_S = 0.5  # s it must stay there to count as back


@dataclass
class Prediction:
    t: float
    status: str  # trim status ("ok" when the point is trimmable), or "no_solution"
    alpha: float = math.nan
    V: float = math.nan
    theta: float = math.nan
    throttle: float = math.nan
    thrust: float = math.nan
    delta_e: float = math.nan
    modes: tuple = ()  # perchlink.dynamics.modes.Mode, named

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def sample_indices(t: np.ndarray, rate_hz: float, t_last: float | None = None) -> np.ndarray:
    """Indices of ``t``: the first sample (or the first 1/rate_hz after ``t_last``), then one every
    1/rate_hz seconds."""
    t = np.asarray(t, float)
    if not len(t):
        return np.zeros(0, int)
    dt = 1.0 / rate_hz
    out = []
    nxt = t[0] if t_last is None else t_last + dt
    for i, ti in enumerate(t):
        if ti >= nxt - 1e-9:
            out.append(i)
            nxt = ti + dt
    return np.array(out, int)


def hold_short_inputs(t: np.ndarray, x: np.ndarray, *, hold_s: float = HOLD_S, tol: float = HOLD_TOL,
                      settle_s: float = HOLD_SETTLE_S) -> np.ndarray:
    """``x`` (e.g. the ruddervator) with every short input replaced by the value before it.

    A short input is a departure by more than ``tol`` from the level held so far that comes back
    within ``tol`` of that level, and stays there for ``settle_s``, no later than ``hold_s`` after it
    began (a doublet, a pulse). A departure that does not come back (a new trim, the ramp of a
    perch) is followed: the level moves with it. Slow drifts (less than ``tol`` per sample) are
    followed too."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    y = x.copy()
    n = len(x)
    if n < 3:
        return y
    ref = x[0]
    i = 1
    while i < n:
        if not math.isfinite(x[i]) or abs(x[i] - ref) <= tol:
            if math.isfinite(x[i]):
                ref = x[i]
            i += 1
            continue
        k_end = int(np.searchsorted(t, t[i] + hold_s, side="right"))
        k_set = int(np.searchsorted(t, t[min(k_end, n - 1)] + settle_s, side="right"))
        win = np.abs(x[i:k_set] - ref) <= tol
        back = None
        if win.any():
            cs = np.r_[0, np.cumsum(~win)]  # departures so far in the window
            for j in np.flatnonzero(win):
                jj = i + int(j)
                if jj >= k_end:
                    break
                m = int(np.searchsorted(t, t[jj] + settle_s, side="left"))
                if m > n - 1 and t[-1] - t[jj] < settle_s:
                    break  # the log ends before it has settled: not known to be back
                m = min(m, n)
                if cs[m - i] - cs[int(j)] == 0:
                    back = jj
                    break
        if back is None:
            ref = x[i]
            i += 1
            continue
        y[i:back] = ref
        i = back
    return y


class Predictor:
    """Trims and modes of configurations, cached; ``model`` is a :class:`~perchlink.dynamics.model.FlightModel`."""

    def __init__(self, model, rate_hz: float = 2.0):
        self.model = model
        self.rate_hz = float(rate_hz)
        self._cache: dict[tuple, Prediction] = {}
        self._alpha_guess = math.radians(4.0)
        self._slope = 0.0  # d(trim delta_e)/d(alpha) at the last solution
        self.evaluations = 0
        ax = getattr(model.db, "axes", {}).get("alpha") if hasattr(model, "db") else None
        if ax is not None and len(ax):
            self._alpha_lo, self._alpha_hi = float(np.min(ax)), float(np.max(ax))
        else:
            self._alpha_lo, self._alpha_hi = math.radians(-6.0), math.radians(16.0)

    # ------------------------------------------------------------ one configuration

    def _trim_at(self, alpha: float, cfg: dict[str, float]):
        from ..dynamics.trim import trim

        self.evaluations += 1
        tp = trim(self.model, alpha, cfg)
        self._last = (alpha, tp)
        return tp

    def _solve_alpha(self, cfg: dict[str, float], delta_e: float) -> float | None:
        """Angle of attack whose trim ruddervator is ``delta_e``: secant from the previous solution
        (the ruddervator is nearly linear in alpha, so two or three trims), else a scan for a sign
        change over the table's alpha range and bisection."""
        lo, hi = self._alpha_lo, self._alpha_hi
        h = math.radians(0.25)
        a0 = min(max(self._alpha_guess, lo), hi - h)
        f0 = self._trim_at(a0, cfg).delta_e - delta_e
        if abs(f0) < 1e-7:
            return a0
        # first step with the slope d(delta_e)/d(alpha) of the previous solution, then secant
        a1 = a0 - f0 / self._slope if self._slope else a0 + h
        a1 = min(max(a1, lo), hi)
        if a1 == a0:
            a1 = a0 + h if a0 + h <= hi else a0 - h
        f1 = self._trim_at(a1, cfg).delta_e - delta_e
        for _ in range(10):
            if not (math.isfinite(f0) and math.isfinite(f1)) or f1 == f0:
                break
            if abs(f1) < 1e-7:
                self._slope = (f1 - f0) / (a1 - a0)
                return a1
            a2 = a1 - f1 * (a1 - a0) / (f1 - f0)
            if not lo - 1e-9 <= a2 <= hi + 1e-9:
                break
            self._slope = (f1 - f0) / (a1 - a0)
            a0, f0 = a1, f1
            a1, f1 = a2, self._trim_at(a2, cfg).delta_e - delta_e
        grid = np.linspace(lo, hi, 12)
        vals = [self._trim_at(float(a), cfg).delta_e - delta_e for a in grid]
        for (a, fa), (b, fb) in zip(zip(grid, vals), zip(grid[1:], vals[1:])):
            if math.isfinite(fa) and math.isfinite(fb) and fa * fb <= 0:
                a, b = float(a), float(b)
                for _ in range(40):
                    m = 0.5 * (a + b)
                    fm = self._trim_at(m, cfg).delta_e - delta_e
                    if fa * fm <= 0:
                        b = m
                    else:
                        a, fa = m, fm
                    if b - a < 1e-9:
                        break
                return 0.5 * (a + b)
        return None

    def predict(self, t: float, config: dict[str, float]) -> Prediction:
        """The trim point and modes of the configuration (morph settings and ruddervator) at time ``t``."""
        key = tuple(round(config.get(k, 0.0) / _KEY_RES) for k in (*MORPH, "delta_e"))
        hit = self._cache.get(key)
        if hit is not None:
            return Prediction(t, hit.status, hit.alpha, hit.V, hit.theta, hit.throttle, hit.thrust, hit.delta_e,
                              hit.modes)
        cfg = {k: float(config[k]) for k in MORPH if k in config}
        de = float(config.get("delta_e", 0.0))
        alpha = self._solve_alpha(cfg, de)
        if alpha is None:
            p = Prediction(t, "no_solution", delta_e=de)
        else:
            last = getattr(self, "_last", None)
            tp = last[1] if last is not None and last[0] == alpha else self._trim_at(alpha, cfg)
            self._alpha_guess = alpha
            modes: tuple = ()
            if tp.trimmable:
                from ..dynamics.modes import linear_modes

                try:
                    modes = tuple(linear_modes(self.model, tp)[0])
                except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                    modes = ()
            p = Prediction(t, tp.status, tp.alpha, tp.V, tp.theta, tp.throttle, tp.thrust, tp.delta_e, modes)
        self._cache[key] = p
        return p

    # ------------------------------------------------------------ a stretch of a flight

    def sample_indices(self, t: np.ndarray, t_last: float | None = None) -> np.ndarray:
        """Indices of ``t`` at which to predict: the first sample, then one every 1/rate_hz seconds."""
        return sample_indices(t, self.rate_hz, t_last)

    def predict_columns(self, cols: dict[str, np.ndarray], t_last: float | None = None) -> list[Prediction]:
        """Predictions at a few hertz along /sim/state columns (needs the actual actuator columns)."""
        t = cols["t"]
        idx = self.sample_indices(t, t_last)
        cols = dict(cols)
        if "delta_e" in cols and len(idx):  # doublets and pulses are inputs, not trims: hold across them
            cols["delta_e"] = hold_short_inputs(t, cols["delta_e"])
        out = []
        for i in idx:
            cfg = {k: float(cols[k][i]) for k in (*MORPH, "delta_e") if k in cols and math.isfinite(cols[k][i])}
            out.append(self.predict(float(t[i]), cfg))
        return out

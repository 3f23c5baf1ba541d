"""Command schedules: exact left limits, and chained ramps that add no false steps."""

from __future__ import annotations

import math

import numpy as np

from perchlink.dynamics.actuators import PiecewiseLinear
from perchlink.simulation.scenario import add_schedules


def test_left_limit_is_exact_at_steps_and_on_ramps():
    f = PiecewiseLinear(np.array([0.0, 1.0, 1.0, 2.0]), np.array([0.0, 1.0, 3.0, 3.0]))
    assert f.left(1.0) == 1.0 and f(1.0) == 3.0  # the step: before and after
    assert f.left(0.25) == f(0.25) == 0.25  # continuous: both limits agree exactly
    assert f.left(-1.0) == 0.0 and f.left(5.0) == 3.0  # held beyond the knots


def test_chained_ramps_add_no_false_steps():
    # An optimizer's schedule: many absolute ramps end to end. Each sum must keep the knots, no step
    # of slope x (nudged time) at each knot, whatever the number of ramps.
    rng = np.random.default_rng(3)
    n = 40
    t = np.linspace(0.0, 10.0, n + 1)
    v = np.cumsum(rng.normal(0.0, 0.05, n + 1))
    f = PiecewiseLinear(np.array([0.0]), np.array([v[0]]))
    for k in range(n):
        base = f(t[k])
        f = add_schedules(f, PiecewiseLinear(np.array([t[k], t[k + 1]]), np.array([0.0, v[k + 1] - base])))
    assert len(f.t) == len(np.unique(f.t)) == n + 1  # one knot per time: no repeated knot, no step
    assert np.allclose(f.v, v, rtol=0.0, atol=1e-14)
    assert max(abs(f.left(x) - f(x)) for x in t) < 1e-14
    assert math.isclose(f(t[-1] + 1.0), v[-1], abs_tol=1e-14)

"""perchlink.dynamics.brent: the same roots as scipy.optimize.brentq, iterate for iterate."""

from __future__ import annotations

import math

import pytest
from scipy.optimize import brentq as scipy_brentq

from perchlink.dynamics.brent import brentq

CASES = [
    (lambda x: x * x - 2.0, 0.0, 2.0, {}),  # sqrt(2)
    (lambda x: math.cos(x) - x, 0.0, 1.0, {"xtol": 1e-10}),
    (lambda x: x ** 3 - 2.0 * x - 5.0, 2.0, 3.0, {}),  # Wallis: 2.0945514815423265
    (lambda x: math.exp(x) - 10.0, -5.0, 5.0, {"xtol": 1e-10}),
    (lambda x: math.atan(50.0 * (x - 0.123)), -3.0, 1.0, {}),  # steep: extrapolation and bisection
    (lambda x: x, -1.0, 3.0, {}),
    (lambda x: 1e-3 * math.sin(x) + 2e-4, 3.0, 4.0, {"xtol": 1e-10}),
]


@pytest.mark.parametrize("k", range(len(CASES)))
def test_same_root_and_calls_as_scipy(k):
    f, a, b, kw = CASES[k]
    seen_ours, seen_scipy = [], []
    ours = brentq(lambda x: seen_ours.append(x) or f(x), a, b, **kw)
    ref = scipy_brentq(lambda x: seen_scipy.append(x) or f(x), a, b, **kw)
    assert ours == ref  # bit for bit
    assert seen_ours == seen_scipy  # the same iterates
    assert abs(f(ours)) < 1e-6  # and a root


def test_known_answers_and_errors():
    assert abs(brentq(lambda x: x * x - 2.0, 0.0, 2.0) - math.sqrt(2.0)) < 4e-12
    assert abs(brentq(lambda x: math.exp(x) - 10.0, -5.0, 5.0) - math.log(10.0)) < 4e-12
    assert brentq(lambda x: x - 1.0, 1.0, 2.0) == 1.0  # a root at an end
    with pytest.raises(ValueError, match="different signs"):
        brentq(lambda x: x * x + 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        brentq(lambda x: math.nan if x > 0.5 else x - 0.7, 0.0, 1.0)
    with pytest.raises(RuntimeError, match="converge"):
        brentq(lambda x: math.atan(50.0 * (x - 0.123)), -3.0, 1.0, maxiter=3)


def test_non_convergence_like_scipy():
    f = lambda x: (x - 0.3) ** 3  # noqa: E731 - a triple root: neither converges in 100 iterations
    with pytest.raises(RuntimeError):
        scipy_brentq(f, -1.0, 2.0)
    with pytest.raises(RuntimeError):
        brentq(f, -1.0, 2.0)

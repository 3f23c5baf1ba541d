"""Brent's root finder on Python floats: scipy's ``optimize.brentq`` operation for operation.

A port of scipy's C ``brentq`` (``scipy/optimize/Zeros/brentq.c``: the same iterates, the same
floats), so that trim does not import ``scipy.optimize``, which costs a command ~0.3-0.5 s of CPU at
start-up. tests/test_brent.py checks it against scipy's root for root and call for call.
"""

from __future__ import annotations

import math
from typing import Callable

#: scipy's defaults: xtol 2e-12, rtol 4 * machine epsilon, 100 iterations.
XTOL, RTOL, MAXITER = 2e-12, 4 * 2.220446049250313e-16, 100


def brentq(f: Callable[[float], float], a: float, b: float, xtol: float = XTOL, rtol: float = RTOL,
           maxiter: int = MAXITER) -> float:
    """A root of ``f`` in [a, b] (f(a) and f(b) of opposite signs), as ``scipy.optimize.brentq``.

    ValueError when the signs agree or a value is NaN, RuntimeError when it has not converged in
    ``maxiter`` iterations (scipy's ``disp=True``)."""

    def g(x: float) -> float:
        v = float(f(x))
        if v != v:
            raise ValueError(f"the function value at x = {x!r} is NaN; the root finder cannot continue")
        return v

    if xtol <= 0:
        raise ValueError(f"xtol too small ({xtol:g} <= 0)")
    if rtol < RTOL:
        raise ValueError(f"rtol too small ({rtol:g} < {RTOL:g})")
    xpre, xcur = float(a), float(b)
    fpre, fcur = g(xpre), g(xcur)
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if math.copysign(1.0, fpre) == math.copysign(1.0, fcur):
        raise ValueError("f(a) and f(b) must have different signs")
    xblk = fblk = spre = scur = 0.0
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and math.copysign(1.0, fpre) != math.copysign(1.0, fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):  # good short step
                spre, scur = scur, stry
            else:  # bisect
                spre = scur = sbis
        else:  # bisect
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = g(xcur)
    raise RuntimeError(f"brentq: failed to converge after {maxiter} iterations, value is {xcur!r}")

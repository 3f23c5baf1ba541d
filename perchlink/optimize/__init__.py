"""Perch trajectory optimization: direct collocation (CasADi + IPOPT) over the same right-hand side the
simulator integrates, then open-loop and time-varying-LQR re-simulation of the optimum.

CasADi is an optional dependency (``pip install 'perchlink[optimize]'``); :func:`require_casadi` gives
a clear error when it is missing. Docs: ``docs/optimize.md``.
"""

from __future__ import annotations

from ..errors import PerchlinkError


class MissingDependency(PerchlinkError):
    """An optional dependency a command needs is not installed."""


def require_casadi():
    """The casadi module, or a MissingDependency naming the extra to install."""
    try:
        import casadi
    except ImportError:
        raise MissingDependency("the trajectory optimizer needs CasADi (with IPOPT): "
                                "pip install 'perchlink[optimize]'  (or: pip install casadi)") from None
    return casadi

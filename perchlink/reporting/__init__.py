"""perchlink.reporting: every figure (PNG, matplotlib) and Markdown page perchlink writes, one module a report.

- :mod:`.paper`: ``perchlink report``, the paper's study (trim, eigenvalue migration, maneuvers) and the
  eigenvalue-migration figure of ``perchlink modes --plot``;
- :mod:`.compare`: ``perchlink compare --report`` (states, mode fits, poles, the page) and its rerun
  overlays (``compare --rerun``, ``perchlink demo``);
- :mod:`.survey`: ``perchlink identify --report`` (the fits and the page of a log survey).

Reports read the results of the layers below (dynamics, simulation, analysis, viz) and compute nothing
of their own; the CLI calls them. Figures use matplotlib's Agg backend: no display is needed.
"""

from __future__ import annotations

import math


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (imported on first use: matplotlib is slow to import)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def fmt(v, spec: str = ".3f", missing: str = "-") -> str:
    """``v`` formatted for a table; ``missing`` for None or a non-finite float."""
    return missing if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


__all__ = ["pyplot", "fmt"]

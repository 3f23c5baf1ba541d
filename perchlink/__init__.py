"""perchlink: longitudinal flight dynamics, SITL and log replay for the morphing ARES-C perching aircraft.

Layers import only downward:
geometry -> aero -> dynamics -> simulation -> (recording, sitl, viz, analysis, replay) -> cli
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("perchlink")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0"

from pathlib import Path as _Path

#: The data folder with aircraft, airfoil and scenario definitions shipped with perchlink.
SIM_DIR = _Path(__file__).resolve().parent.parent / "sim"

__all__ = ["__version__", "SIM_DIR"]

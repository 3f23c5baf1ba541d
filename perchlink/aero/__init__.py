"""Aerodynamics: the modified Weissinger lifting line (DeYoung-Harper real-airfoil correction) and the
morphing aerodynamic database built from it. See docs/aero.md.

>>> from perchlink.aero import Weissinger
>>> res = Weissinger(aircraft, {"iota": -0.05}, panels=40).run(alpha=[0.0, 0.05, 0.1])
"""

from .database import AXES, CHANNELS, AeroDatabase, build_database, cache_path, load_or_build

#: Imported on first use (PEP 562): the solver needs scipy.linalg (~0.2 s of a command's start-up), which
#: reading a cached table does not.
_LAZY = {"Lattice": "lattice", "build_lattice": "lattice", "single_surface_aircraft": "lattice",
         "wing_surface": "lattice", "Weissinger": "weissinger", "WeissingerResult": "weissinger"}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f".{mod}", __name__), name)

__all__ = ["Weissinger", "WeissingerResult", "Lattice", "build_lattice", "single_surface_aircraft",
           "wing_surface", "AeroDatabase", "build_database", "load_or_build", "cache_path", "AXES", "CHANNELS"]

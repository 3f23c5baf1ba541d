"""Aerodynamics: the modified Weissinger lifting line (DeYoung-Harper real-airfoil correction) and the
morphing aerodynamic database built from it. See docs/aero.md.

>>> from perchlink.aero import Weissinger
>>> res = Weissinger(aircraft, {"iota": -0.05}, panels=40).run(alpha=[0.0, 0.05, 0.1])
"""

from .database import AXES, CHANNELS, AeroDatabase, build_database, cache_path, load_or_build
from .lattice import Lattice, build_lattice, single_surface_aircraft, wing_surface
from .weissinger import Weissinger, WeissingerResult

__all__ = ["Weissinger", "WeissingerResult", "Lattice", "build_lattice", "single_surface_aircraft",
           "wing_surface", "AeroDatabase", "build_database", "load_or_build", "cache_path", "AXES", "CHANNELS"]

"""Geometry and airfoils: the aircraft as plain data (no analysis here)."""

from .aircraft import (
    Aircraft,
    config_from_args,
    load_aircraft,
    mass_properties,
    resolve_aircraft,
    surface_placement,
    tail_incidence,
    tail_pivot,
)

__all__ = ["Aircraft", "config_from_args", "load_aircraft", "mass_properties", "resolve_aircraft",
           "surface_placement", "tail_incidence", "tail_pivot"]

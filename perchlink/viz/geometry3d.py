"""Moved to :mod:`perchlink.geometry.mesh` (the recording layer draws the aircraft for Foxglove with the
same meshes, and may only import downward); this module re-exports it for the viewer."""

from ..geometry.mesh import (  # noqa: F401
    COLORS,
    GEOMETRY_TO_BODY,
    MeshBuilder,
    MeshPart,
    aircraft_parts,
    boom_points,
    mesh_actuators,
    surface_parts,
    to_body,
)

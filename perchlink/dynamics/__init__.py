"""Flight dynamics: force model, Datcom derivatives, trim, linear modes (Eqs. 5-17)."""

from __future__ import annotations

from pathlib import Path


def load_model(aircraft: str | Path | None = None, *, env=None, db_path: str | Path | None = None,
               progress: bool = False):
    """Aircraft file (path or shipped name) -> FlightModel, building or loading its aero database."""
    from ..aero.database import AeroDatabase, load_or_build
    from ..geometry.aircraft import load_aircraft, resolve_aircraft
    from .model import FlightModel

    ac = load_aircraft(resolve_aircraft(aircraft))
    if db_path is not None and Path(db_path).is_file():
        db = AeroDatabase.load_for(db_path, ac) if hasattr(AeroDatabase, "load_for") else AeroDatabase.load(db_path)
    else:
        db = load_or_build(ac, db_path, progress=progress)
    return FlightModel(ac, db, env)


__all__ = ["load_model"]

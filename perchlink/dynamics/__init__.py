"""Flight dynamics: force model, Datcom derivatives, trim, linear modes (Eqs. 5-17)."""

from __future__ import annotations

from pathlib import Path


def load_model(aircraft: str | Path | None = None, *, env=None, db_path: str | Path | None = None,
               progress: bool = False):
    """Aircraft file (path or shipped name) -> flight model.

    Dispatches on the file's kind: a lifting-surface aircraft gives a :class:`~.model.FlightModel`
    (building or loading its aero database); an aircraft given by coefficients
    (``[aerodynamics] model = "coefficients"``) a :class:`~.coefficient_model.CoefficientFlightModel`
    (no database; ``db_path`` must not be given).
    """
    from ..aero.database import AeroDatabase, load_or_build
    from ..geometry.aircraft import load_aircraft, resolve_aircraft
    from .model import FlightModel

    ac = load_aircraft(resolve_aircraft(aircraft))
    if ac.is_coefficient:
        from .coefficient_model import CoefficientFlightModel

        if db_path is not None:
            from ..errors import InputError

            raise InputError("an aircraft given by coefficients has no aero database (drop the database "
                             "argument)", file=ac.source)
        return CoefficientFlightModel(ac, env)
    if db_path is not None and Path(db_path).is_file():
        db = AeroDatabase.load_for(db_path, ac) if hasattr(AeroDatabase, "load_for") else AeroDatabase.load(db_path)
    else:
        db = load_or_build(ac, db_path, progress=progress)
    return FlightModel(ac, db, env)


__all__ = ["load_model"]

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


def shipped_file(arg, folder: str, what: str) -> _Path:
    """``arg`` as a path if it is a file, else the shipped ``sim/<folder>/<arg>.toml``; an InputError
    naming ``what`` and listing the shipped names otherwise."""
    from .errors import InputError

    p = _Path(arg)
    if p.is_file():
        return p
    cand = SIM_DIR / folder / f"{arg}.toml"
    if cand.is_file():
        return cand
    names = sorted(q.stem for q in (SIM_DIR / folder).glob("*.toml"))
    raise InputError(f"no {what} '{arg}' (a path, or one of: {', '.join(names)})")


__all__ = ["__version__", "SIM_DIR", "shipped_file"]

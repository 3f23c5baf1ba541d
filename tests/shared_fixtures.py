"""Where the tests find the third-party fixtures (never copied into the project): the shared flight
logs (``../shared/logs`` from the project root, or ``$PERCHLINK_SHARED_LOGS``) and a real ArduPlane
SITL build (``$ARDUPLANE_BIN``, default ``../shared/ardupilot/arduplane``). Tests that need one skip
with the reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from perchlink.sitl.arduplane import ArduPlaneNotFound, find_arduplane

ROOT = Path(__file__).resolve().parents[1]
LOGS = Path(os.environ.get("PERCHLINK_SHARED_LOGS") or ROOT.parent / "shared" / "logs")


def shared_log(name: str) -> Path:
    """The third-party log ``name``, or a skip saying where it was looked for."""
    p = LOGS / name
    if not p.is_file():
        pytest.skip(f"third-party log {name} not found in {LOGS} (set PERCHLINK_SHARED_LOGS to the folder "
                    "holding the shared logs)")
    return p


try:
    ARDUPLANE: Path | None = find_arduplane()
except ArduPlaneNotFound as e:
    ARDUPLANE, _WHY = None, str(e)
else:
    _WHY = ""

#: Module marks for tests that fly a real ArduPlane: slow, and skipped with the reason without one.
NEEDS_ARDUPLANE = [pytest.mark.slow, pytest.mark.skipif(ARDUPLANE is None, reason=f"no ArduPlane SITL: {_WHY}")]

"""Shared fixtures. The aerodynamic database is built once per test session into a private cache."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before anything imports pymavlink's mavutil
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # as the CLI does (perchlink.cli)
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

# The suite runs on several cores (pytest-xdist, ``-n auto`` in pyproject.toml). Each test module stays on
# one worker, so its module fixtures (a flight, an optimization) are computed once; the two modules that fly
# the real ArduPlane share a worker, so no two ArduPlane flights compete for the cores.
_SHARED_WORKER = {"test_ardupilot_real": "arduplane", "test_arduplane_plane": "arduplane"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        mod = item.module.__name__ if item.module is not None else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(_SHARED_WORKER.get(mod, mod)))


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Tests never read or write the user's cache: one fresh database cache per session."""
    if "PERCHLINK_TEST_CACHE" in os.environ:  # reuse between local runs when asked to
        os.environ["PERCHLINK_CACHE"] = os.environ["PERCHLINK_TEST_CACHE"]
    else:
        os.environ["PERCHLINK_CACHE"] = str(tmp_path_factory.mktemp("perchlink-cache"))
    yield


@pytest.fixture(scope="session")
def model(_private_cache):
    """The shipped ARES-C with its full aerodynamic database (built once per session)."""
    from perchlink.dynamics import load_model

    return load_model()


@pytest.fixture(scope="session")
def model_v1(_private_cache):
    """The first-guess ARES-C (``sim/aircraft/ares_c_v1.toml``, static margin 25-28 %, short period zeta
    ~0.65) with its full database (built once per session, ~4 s): for the tests that are about a property
    of it the calibrated default does not have (each says which)."""
    from perchlink.dynamics import load_model

    return load_model("ares_c_v1")


@pytest.fixture(scope="session")
def accuracy_table():
    """``scripts/identify_accuracy_table.py`` as a module: its aircraft variants, flights and identification
    (the accuracy tests run a reduced set of what it tabulates)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "identify_accuracy_table.py"
    spec = importlib.util.spec_from_file_location("identify_accuracy_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod

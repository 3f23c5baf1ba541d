"""The morphing aerodynamic database: grid, look-ups, files, executors."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from perchlink.aero.database import (
    AXES,
    CHANNELS,
    AeroDatabase,
    _InProcess,
    build_database,
    cache_path,
    grid_axes,
    load_or_build,
)
from perchlink.aero.weissinger import Weissinger
from perchlink.errors import InputError, OutOfTableWarning
from perchlink.geometry.aircraft import load_aircraft

# A small grid in the attached-flow range (degrees: min, max, step) to keep the tests fast.
SMALL = {"alpha": (0.0, 8.0, 2.0), "iota": (-5.0, 0.0, 5.0), "theta_b": (-30.0, 0.0, 15.0),
         "tail_incidence": (-10.0, 10.0, 5.0), "delta_a": (-10.0, 10.0, 10.0), "delta_e": (-10.0, 10.0, 5.0)}
PANELS = 20


@pytest.fixture(scope="module")
def ares():
    return load_aircraft("sim/aircraft/ares_c.toml")


@pytest.fixture(scope="module")
def small(ares):
    return build_database(ares, panels=PANELS, axes=SMALL, executor=_InProcess(), progress=False)


def direct(ares, alpha, iota, theta_b, ti, da, de):
    """Channels from a direct solve at one point (config in rad)."""
    cfg = {"iota": iota, "theta_b": theta_b, "theta_t": ti + theta_b, "delta_a": da, "delta_e": de}
    r = Weissinger(ares, cfg, panels=PANELS).run([alpha])
    out = []
    for name in CHANNELS:
        if name == "eps":
            out.append(r.eps[0])
        else:
            comp, coef = name.split(".")
            out.append(getattr(r.parts[comp], coef)[0])
    return np.array(out)


def test_full_ares_c_grid_axes(ares):
    g = grid_axes(ares)
    assert tuple(g) == AXES
    assert int(np.prod([len(v) for v in g.values()])) == 75600 >= 9500
    # Every configuration the perch uses is inside: boom down 60 deg, wing incidence -5 deg.
    assert g["theta_b"][0] == pytest.approx(np.deg2rad(-60)) and g["iota"][0] <= np.deg2rad(-5)
    with pytest.raises(InputError, match="step"):
        grid_axes(ares, {"alpha": (0.0, 5.0, 2.0)})


def test_table_holds_the_solver_values_at_nodes(ares, small):
    ax = small.axes
    for idx in [(0, 0, 0, 0, 0, 0), (3, 1, 2, 4, 1, 3), (4, 0, 1, 2, 2, 0)]:
        p = [float(ax[k][i]) for k, i in zip(AXES, idx)]
        np.testing.assert_allclose(small.values[idx], direct(ares, *p), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(small.lookup(*p), small.values[idx], rtol=0, atol=1e-12)


def test_interpolation_against_direct_solves_off_grid(ares, small):
    """Multilinear interpolation error is bounded by sum_k h_k^2/8 |f_kk|: with 2-5 deg steps in the
    attached-flow range that is a few thousandths in CL and Cm. Assert it, channel by channel.
    (Where sections stall, e.g. iota = -10 deg at low alpha, f_kk and so the error are ~10x larger.)"""
    rng = np.random.default_rng(7)
    lo = np.array([small.axes[k][0] for k in AXES])
    hi = np.array([small.axes[k][-1] for k in AXES])
    pts = rng.uniform(lo, hi, size=(12, 6))
    got = small.lookup_many(pts)
    want = np.array([direct(ares, *p) for p in pts])
    # Relative to each channel's range over the table: lift, moment and downwash within 3 %; drag,
    # convex in the flap angles (10 deg steps) and in alpha, reads high by up to ~7 %.
    for j, name in enumerate(CHANNELS):
        frac = 0.08 if name.endswith(("CD", "CDi")) else 0.03
        span = np.ptp(small.values[..., j])
        assert np.max(np.abs(got[:, j] - want[:, j])) < frac * span, name
    assert np.max(np.abs(got[:, 0] - want[:, 0])) < 0.015  # wing-body CL, absolute
    # And the table is not trivially flat: the channels vary far more than the tolerance.
    assert np.ptp(want[:, CHANNELS.index("wing_body.CL")]) > 0.3


def test_lookup_many_matches_scalar_lookup(small):
    rng = np.random.default_rng(1)
    lo = np.array([small.axes[k][0] for k in AXES])
    hi = np.array([small.axes[k][-1] for k in AXES])
    pts = rng.uniform(lo, hi, size=(50, 6))
    np.testing.assert_allclose(small.lookup_many(pts), [small.lookup(*p) for p in pts], rtol=0, atol=1e-13)


def test_out_of_table_clamps_counts_warns_once_and_strict_raises(small):
    db = AeroDatabase(small.axes, small.names, small.values, small.meta)
    inside = [float(db.axes[k][1]) for k in AXES]
    edge = db.lookup(float(db.axes["alpha"][-1]), *inside[1:])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = db.lookup(np.deg2rad(30.0), *inside[1:])
        db.lookup(np.deg2rad(40.0), *inside[1:])
        db.lookup(np.deg2rad(40.0), inside[1], np.deg2rad(-80.0), *inside[3:])  # two axes, one look-up
    oot = [x for x in w if issubclass(x.category, OutOfTableWarning)]
    assert len(oot) == 2 and "alpha" in str(oot[0].message) and "theta_b" in str(oot[1].message)
    np.testing.assert_array_equal(a, edge)  # clamped, not extrapolated
    assert db.out_of_table == 3
    assert db.out_of_table_axes["alpha"] == 3 and db.out_of_table_axes["theta_b"] == 1
    with pytest.warns(OutOfTableWarning, match="iota"):  # first time for iota; alpha stays quiet
        db.lookup_many(np.array([inside, [np.deg2rad(-30.0), np.deg2rad(10.0)] + inside[2:]]))
    assert db.out_of_table == 4 and db.out_of_table_axes["alpha"] == 4 and db.out_of_table_axes["iota"] == 1
    strict = AeroDatabase(small.axes, small.names, small.values, small.meta, strict=True)
    with pytest.raises(InputError, match=r"delta_e = 45 deg"):
        strict.lookup(*inside[:5], np.deg2rad(45.0))


def test_save_load_round_trip_and_refusals(ares, small, tmp_path):
    p = small.save(tmp_path / "db.npz")
    back = AeroDatabase.load(p)
    np.testing.assert_array_equal(back.values, small.values)
    assert back.names == small.names == CHANNELS
    for k in AXES:
        np.testing.assert_array_equal(back.axes[k], small.axes[k])
    assert back.meta == small.meta
    assert back.meta["aircraft_sha256"] == ares.sha256 and back.meta["panels"] == PANELS
    AeroDatabase.load_for(p, ares)
    other = replace(ares, sha256="0" * 64)
    with pytest.raises(InputError, match="another aircraft file"):
        AeroDatabase.load_for(p, other)
    with np.load(p) as z:
        data = dict(z)
    data["format_version"] = np.array(99)
    np.savez(tmp_path / "future.npz", **data)
    with pytest.raises(InputError, match="format version 99"):
        AeroDatabase.load(tmp_path / "future.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError):
        AeroDatabase.load(tmp_path / "junk.npz")


def test_dask_local_cluster_gives_identical_values(ares, small):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, processes=False, threads_per_worker=1,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        db = build_database(ares, panels=PANELS, axes=SMALL, executor=client.get_executor(), progress=False,
                            chunk=100)
    np.testing.assert_allclose(db.values, small.values, rtol=0, atol=1e-12)


def test_load_or_build_caches_and_rebuilds_stale(ares, tmp_path, monkeypatch):
    monkeypatch.setenv("PERCHLINK_CACHE", str(tmp_path))
    tiny = {**SMALL, "alpha": (0.0, 4.0, 4.0), "theta_b": (0.0, 0.0, 15.0)}
    small_ac = replace(ares, database={**ares.database, **tiny})
    path = cache_path(small_ac)
    assert path.parent == tmp_path / "aero_db" and path.name.startswith("ARES-C-")
    a = load_or_build(small_ac, panels=PANELS, progress=False)
    assert path.is_file()
    b = load_or_build(small_ac, panels=PANELS, progress=False)
    assert b.meta["created"] == a.meta["created"] and b.meta["seconds"] == a.meta["seconds"]  # loaded
    stale = replace(small_ac, sha256="f" * 64)
    c = load_or_build(stale, path, panels=PANELS, progress=False)  # same file, other aircraft: rebuilt
    assert c.meta["aircraft_sha256"] == "f" * 64
    assert AeroDatabase.load(path).meta["aircraft_sha256"] == "f" * 64


def test_full_ares_c_database(ares):
    """The shipped grid, in the session's private cache (the dynamics tests reuse it)."""
    db = load_or_build(ares, progress=False)
    assert db.combinations == 75600 and db.values.shape[-1] == len(CHANNELS)
    # The lifting line's DeYoung-Harper iteration on airfoil data has no unique solution past the sections'
    # stall (negative lift slope): what does not converge sits at the table's alpha edges (alpha 14-16
    # and -6 deg: ~90 % of the ~3 % unconverged cases of the shipped aircraft), which the post-stall blend
    # takes over from. Where the trims and maneuvers fly (alpha -4..12 deg) nearly every case converges.
    assert db.meta["converged_fraction"] > 0.95
    alphas = np.degrees(db.axes["alpha"])
    by_alpha = np.array(db.meta["converged_fraction_by_alpha"])
    flown = (alphas >= -4.0 - 1e-9) & (alphas <= 12.0 + 1e-9)
    assert by_alpha[flown].min() > 0.98 and by_alpha[flown].mean() > 0.99, dict(zip(alphas, by_alpha))
    assert np.all(np.isfinite(db.values))
    i = CHANNELS.index
    # Cruise point (all zero): lift up, tail trimming load small, downwash positive.
    v = db.lookup(np.deg2rad(4.0), 0.0, 0.0, 0.0, 0.0, 0.0)
    assert v[i("wing_body.CL")] > 0.3 and abs(v[i("tail.CL")]) < 0.1 and 0 < v[i("eps")] < 0.1
    # Negative wing incidence lowers the wing-body lift (paper Fig. 8).
    assert db.lookup(np.deg2rad(4.0), np.deg2rad(-10.0), 0.0, 0.0, 0.0, 0.0)[i("wing_body.CL")] < \
        v[i("wing_body.CL")] - 0.1

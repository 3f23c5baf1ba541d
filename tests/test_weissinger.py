"""Known answers for the modified Weissinger lifting line (values: shared REFERENCES.md, thin sections).

Discrete Weissinger converges like 1/N in spanwise panels, so converged values are Richardson
extrapolations 2 f(2N) - f(N).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from perchlink.aero.lattice import build_lattice, flap_effectiveness, single_surface_aircraft, wing_surface
from perchlink.aero.weissinger import Weissinger, assemble
from perchlink.geometry.aircraft import load_aircraft, surface_placement
from perchlink.geometry.airfoil import ALPHA_GRID


def rectangle(aspect: float = 6.0, airfoil: str = "thin", dirs=(), **kw):
    """Rectangular wing of chord 1 and aspect ratio ``aspect``."""
    half = aspect / 2
    return single_surface_aircraft(wing_surface(np.array([0.0, half]), np.array([1.0, 1.0]), airfoil=airfoil),
                                   airfoil_dirs=dirs, **kw)


def ellipse(aspect: float = 6.0, stations: int = 401):
    """Elliptic wing (straight quarter-chord line), span = aspect, area = aspect (c_avg = 1)."""
    half = aspect / 2
    y = half * np.sin(np.linspace(0.0, np.pi / 2, stations))  # stations dense at the tip
    c = (4 / np.pi) * np.sqrt(np.clip(1 - (y / half) ** 2, 0.0, 1.0))
    return single_surface_aircraft(wing_surface(y, c), area=aspect, span=aspect, chord=1.0)


def cla(ac, n: int) -> float:
    return float(Weissinger(ac, panels=n).run([0.0]).CL_alpha[0])


def richardson(f, n: int = 40) -> float:
    return 2 * f(2 * n) - f(n)


def span_load_at(ac, n: int, eta: np.ndarray) -> np.ndarray:
    r = Weissinger(ac, panels=n).run([0.05])
    o = np.argsort(r.y)
    return np.interp(eta * ac.reference.span / 2, r.y[o], r.span_load(0)[o])


ETA = np.array([0.0, 0.25, 0.5, 0.75, 0.9, 0.95])


def test_rectangle_lift_slope_is_weissinger_not_prandtl():
    ac = rectangle()
    conv = richardson(lambda n: cla(ac, n))
    assert conv == pytest.approx(4.181, rel=0.01)
    # Classical Prandtl lifting line (induced angle on the bound vortex) gives 4.53: we must not.
    assert abs(conv - 4.530) / 4.530 > 0.05
    # 40 cosine panels per semispan read about 1 % high.
    assert cla(ac, 40) / 4.181 - 1 == pytest.approx(0.01, abs=0.004)


def test_error_falls_with_panel_count():
    for ac, exact in ((rectangle(), 4.181), (ellipse(), 4.375)):
        err = [abs(cla(ac, n) - exact) for n in (10, 20, 40, 80)]
        assert all(b < 0.7 * a for a, b in zip(err, err[1:])), err


def test_rectangle_span_load_and_efficiency():
    ac = rectangle()
    # The reference span loads are those of the one-chordwise-panel vortex lattice at 40 panels per
    # semispan (AeroSandbox's VLM gives 1.181 ... 0.500); the converged tip load is a few % lower.
    got = span_load_at(ac, 40, ETA)
    np.testing.assert_allclose(got, [1.178, 1.159, 1.090, 0.915, 0.661, 0.499], rtol=0.02)

    def e(n):
        return float(Weissinger(ac, panels=n).run([0.05]).e[0])

    assert 0.98 <= richardson(e) <= 0.986


def test_elliptic_wing():
    ac = ellipse()
    assert richardson(lambda n: cla(ac, n)) == pytest.approx(4.375, rel=0.01)

    def e(n):
        return float(Weissinger(ac, panels=n).run([0.05]).e[0])

    assert richardson(e) == pytest.approx(1.0, abs=0.01)
    ell = (4 / np.pi) * np.sqrt(1 - ETA**2)
    got = span_load_at(ac, 80, ETA)
    np.testing.assert_allclose(got[:4], ell[:4], rtol=0.015)
    # Near the tip the chord, and so the 3/4-chord control point's distance behind the bound vortex,
    # goes to zero: the converged three-quarter-chord solution falls below the ellipse there (also in
    # AeroSandbox's one-chordwise-panel VLM, -3.7 % / -5.8 % at eta 0.9 / 0.95). Bound it.
    assert np.all(got[4:] < ell[4:])
    assert np.all(got[4:] > 0.93 * ell[4:])


def _kappa_polar(tmp_path, kappa: float) -> str:
    name = f"k{int(round(kappa * 100))}"
    a = np.arange(-20.0, 25.0 + 1e-9, 1.0)
    rows = "\n".join(f"1e6,{x:g},{kappa * 2 * np.pi * np.deg2rad(x):.10f},0,0" for x in a)
    text = f"# ideal section scaled by kappa = {kappa}\nre,alpha_deg,cl,cd,cm\n{rows}\n"
    (tmp_path / f"{name}.csv").write_text(text)
    return name


@pytest.mark.parametrize("kappa, expected", [(1.0, 4.181), (0.9, 3.893), (0.8, 3.583)])
def test_deyoung_harper_slope_scaling(tmp_path, kappa, expected):
    ac = rectangle(airfoil=_kappa_polar(tmp_path, kappa), dirs=(tmp_path,))
    lat = build_lattice(ac, panels=20)
    np.testing.assert_allclose(lat.kappa, kappa, rtol=1e-9)
    assert richardson(lambda n: cla(ac, n)) == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("anhedral_deg, ratio", [(30.0, 0.789), (45.0, 0.572)])
def test_inverted_v_tail_lift_slope_ratio(anhedral_deg, ratio):
    g = np.deg2rad(anhedral_deg)
    # Two panels of length 2 and chord 1: aspect ratio 4 along the panels.
    tail = wing_surface(np.array([0.0, 2 * np.cos(g)]), np.array([1.0, 1.0]),
                        z=np.array([0.0, -2 * np.sin(g)]), component="tail", name="v")
    v = single_surface_aircraft(tail, area=4.0, span=4.0, chord=1.0)
    flat = rectangle(4.0)
    lat = build_lattice(v, panels=10)
    np.testing.assert_allclose(lat.normal[:, 2], np.cos(g))
    got = cla(v, 40) / cla(flat, 40)
    assert got == pytest.approx(ratio, rel=0.01)
    assert abs(got - np.cos(g) ** 2) > 0.03  # panel interference: not just cos^2


def test_downwash_behind_rectangle():
    ac = rectangle()
    pts = np.array([[k, 0.0, 0.0] for k in (2.0, 3.0, 4.0, 6.0)])  # chords behind c/4 (at x = 0), centreline

    def deda(n):
        w = Weissinger(ac, panels=n)
        r = w.run([0.1])
        return -w.induced_velocity(r, 0, pts)[:, 2] / 0.1

    np.testing.assert_allclose(2 * deda(160) - deda(80), [0.453, 0.407, 0.388, 0.372], rtol=0.015)


def test_moment_reference_and_sign():
    # Thin sections, reference at the quarter chord: no moment. One chord ahead: lift behind the
    # reference point pitches nose-down: Cm = -(body normal force) * 1 / c_bar = -(CL cos a + CD sin a) / c_bar.
    ac = rectangle()
    r0 = Weissinger(ac, panels=20).run([0.1])
    assert abs(r0.Cm[0]) < 1e-12
    ref = ac.reference
    moved = replace(ac, reference=replace(ref, x=-1.0))
    r1 = Weissinger(moved, panels=20).run([0.1])
    cn = r1.CL[0] * np.cos(0.1) + r1.CD[0] * np.sin(0.1)
    assert r1.Cm[0] == pytest.approx(-cn * 1.0 / ref.chord, rel=1e-9)
    # Trefftz-plane induced drag against the span efficiency: CDi = CL^2 / (pi A e).
    aspect = ref.span**2 / ref.area
    assert r0.CDi[0] == pytest.approx(r0.CL[0] ** 2 / (np.pi * aspect * r0.e[0]), rel=1e-12)
    assert r0.CD[0] == pytest.approx(r0.CDi[0])  # thin sections: no profile drag


def test_flap_effectiveness_thin_airfoil():
    # Abbott & von Doenhoff Fig. 4.x: a 25 % flap has tau = 0.609; a full-chord "flap" rotates the section.
    assert float(flap_effectiveness(0.25)) == pytest.approx(0.609, abs=0.002)
    assert float(flap_effectiveness(1.0)) == pytest.approx(1.0)
    assert float(flap_effectiveness(0.0)) == 0.0


@pytest.fixture(scope="module")
def ares():
    return load_aircraft("sim/aircraft/ares_c.toml")


def test_matrix_depends_only_on_boom_angle(ares):
    base = assemble(build_lattice(ares, {}, panels=20)).aic
    other = assemble(build_lattice(ares, {"iota": -0.2, "theta_t": 0.1, "delta_e": 0.2}, panels=20)).aic
    np.testing.assert_array_equal(base, other)
    moved = assemble(build_lattice(ares, {"theta_b": -0.5}, panels=20)).aic
    assert np.max(np.abs(moved - base)) > 1e-3
    lat = build_lattice(ares, {"theta_b": -0.5, "theta_t": -0.4}, panels=20)
    tail = ares.surfaces[2]
    dx, dz, inc = surface_placement(ares, tail, lat.config)
    on = lat.surface == 2
    assert inc == pytest.approx(0.1)
    np.testing.assert_allclose(lat.incidence[on], lat.normal[on, 2] * 0.1)  # rotation about y, cos(anhedral)
    assert np.all(lat.mid[on, 0] > dx)  # translated to the pivot


def test_ares_c_real_airfoils(ares):
    alpha = np.deg2rad(np.arange(-4.0, 10.1, 2.0))
    r = Weissinger(ares, panels=40).run(alpha)
    assert r.converged.all() and r.iterations.max() < 30
    for k in ("CL", "CD", "CDi", "Cm"):
        np.testing.assert_allclose(getattr(r, k), sum(getattr(p, k) for p in r.parts.values()), rtol=1e-12)
    # Cambered sections lift at zero angle; the lift slope is below the Helmbold/DATCOM band
    # (2 pi A / (2 + sqrt(4 + A^2/kappa^2)) ~ 5.0 for A = 6.25, kappa ~ 1.05) and above half of it.
    assert r.CL[2] > 0.1
    assert 3.5 < r.CL_alpha[3] < 5.3
    assert np.all(np.diff(r.Cm) < 0)  # statically stable about the reference point
    assert np.all(r.CD > r.CDi) and np.all(r.CDi >= 0)
    assert np.all(np.diff(r.eps) > 0) and 0.2 < np.polyfit(alpha, r.eps, 1)[0] < 0.6


def test_ruddervator_effectiveness_falls_at_high_deflection(ares):
    alpha = np.deg2rad(12.0)

    def tail_cl(de_deg):
        w = Weissinger(ares, {"delta_e": np.deg2rad(de_deg)}, panels=30)
        return float(w.run([alpha]).parts["tail"].CL[0])

    d = np.deg2rad(2.0)
    near0 = (tail_cl(1.0) - tail_cl(-1.0)) / d
    at20 = (tail_cl(20.0) - tail_cl(18.0)) / d
    assert near0 > 0.2 and at20 < 0.6 * near0


def test_alpha_grid_covers_database_sections():
    # The effective-angle iteration reads polars on ALPHA_GRID; it must span stall on both sides.
    assert np.rad2deg(ALPHA_GRID[0]) <= -20 and np.rad2deg(ALPHA_GRID[-1]) >= 25


def test_cli_coeffs_json_and_errors(capsys):
    import json

    from perchlink.cli import main

    assert main(["aero", "coeffs", "--alpha", "0,4", "--set", "iota=-5", "--panels", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["alpha_deg"] for r in out["rows"]] == [0.0, 4.0]
    assert out["config_deg"]["iota"] == pytest.approx(-5.0)
    r = out["rows"][1]
    assert r["CL"] == pytest.approx(r["wing_body.CL"] + r["tail.CL"])
    assert out["rows"][1]["CL"] > out["rows"][0]["CL"] and 3.0 < r["CL_alpha_per_rad"] < 6.5
    assert main(["aero", "coeffs", "--set", "nope=1"]) == 2
    assert "unknown actuator 'nope'" in capsys.readouterr().err
    assert main(["aero", "build", "--out", "x.txt"]) == 2

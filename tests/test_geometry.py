"""Aircraft files: validation errors name the file, field and reason; mass properties follow the morph."""

from __future__ import annotations

import math

import pytest

from perchlink.errors import InputError
from perchlink.geometry import load_aircraft, mass_properties, resolve_aircraft


@pytest.fixture(scope="module")
def ac():
    return load_aircraft(resolve_aircraft(None))


def test_shipped_aircraft_matches_paper(ac):
    assert ac.reference.span == pytest.approx(2.0)
    assert ac.mass * 9.80665 == pytest.approx(40.0, rel=0.01)


def _brute_mass(ac, tb, tt):
    """Independent per-item sum (no precomputed frame sums)."""
    b = ac.boom

    def rot(x, z, p):
        return x * math.cos(p) - z * math.sin(p), x * math.sin(p) + z * math.cos(p)

    px, pz = (b.hinge_x + rot(b.length, 0, tb)[0], b.hinge_z + rot(b.length, 0, tb)[1])
    pts = []
    for it in ac.masses:
        if it.frame == "boom":
            x, z = rot(it.x, it.z, tb)
            x, z = x + b.hinge_x, z + b.hinge_z
        elif it.frame == "tail":
            x, z = rot(it.x, it.z, tb - tt)
            x, z = x + px, z + pz
        else:
            x, z = it.x, it.z
        pts.append((it.mass, x, z, it.iyy))
    m = sum(p[0] for p in pts)
    xc = sum(p[0] * p[1] for p in pts) / m
    zc = sum(p[0] * p[2] for p in pts) / m
    return m, xc, zc, sum(p[3] + p[0] * ((p[1] - xc) ** 2 + (p[2] - zc) ** 2) for p in pts)


@pytest.mark.parametrize("tb,tt", [(0.0, 0.0), (-1.047, -1.187), (-0.5, 0.2)])
def test_mass_properties_follow_configuration(ac, tb, tt):
    got = mass_properties(ac, {"theta_b": tb, "theta_t": tt})
    assert got == pytest.approx(_brute_mass(ac, tb, tt), rel=1e-12)


def test_boom_down_moves_cg_forward_and_down(ac):
    m0, x0, z0, i0 = mass_properties(ac, {"theta_b": 0.0, "theta_t": 0.0})
    m1, x1, z1, i1 = mass_properties(ac, {"theta_b": math.radians(-60), "theta_t": math.radians(-60)})
    assert x1 < x0 and z1 < z0 and i1 < i0


def _write(tmp_path, text):
    src = resolve_aircraft(None).read_text()
    p = tmp_path / "bad.toml"
    p.write_text(text(src))
    return p


@pytest.mark.parametrize("edit,field,reason", [
    (lambda s: s.replace("span_m = 2.0", ""), "reference.span_m", "missing"),
    (lambda s: s.replace('airfoil = "sd7037"', 'airfoil = "nosuch"'), "airfoil", "unknown airfoil"),
    (lambda s: s.replace("y_m = 1.0\n", "y_m = 0.1\n"), "station.y_m", "increase"),
    (lambda s: s.replace("min_deg = -60.0", "min_deg = 60.0"), "actuators.theta_b", "min must be below max"),
])
def test_bad_aircraft_file_names_file_field_reason(tmp_path, edit, field, reason):
    p = _write(tmp_path, edit)
    with pytest.raises(InputError) as e:
        load_aircraft(p)
    msg = str(e.value)
    assert "bad.toml" in msg and field in msg and reason in msg

"""The speed paths against the plain ones they replace: dopri's coefficients against scipy's RK45, the
vectorized /sim/state loads (FlightModel.loads_many) against the scalar right-hand side's, the CLI's
one-subcommand parser against the full one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perchlink.dynamics import load_model
from perchlink.dynamics.model import ACTUATORS
from perchlink.simulation import dopri
from perchlink.simulation.scenario import load_scenario, resolve_scenario
from perchlink.simulation.simulator import simulate


def test_dopri_coefficients_are_scipys_bit_for_bit():
    from scipy.integrate import RK45

    assert dopri._C == RK45.C.tolist()
    assert [row for row in dopri._A] == [row[:i] for i, row in enumerate(RK45.A.tolist())]
    assert dopri._B == RK45.B.tolist() and dopri._E == RK45.E.tolist()
    assert np.array_equal(dopri._P, RK45.P)


@pytest.mark.parametrize("name,duration", [("perch", 32.0), ("landing", None), ("wind_doublet", 12.0)])
def test_records_equal_the_scalar_loads(name, duration):
    """Every /sim/state record (morphing, ground contact, wind) against derivatives() at that sample."""
    sc = load_scenario(resolve_scenario(name))
    if duration:
        sc.duration = duration
    model = load_model(None, env=sc.environment)
    res = simulate(model, sc)
    recs = res.records
    m = res._model
    step = max(1, len(res.t) // 800)
    for k in range(0, len(res.t), step):
        p, r = res._paths.at(res.t[k])
        _, ld = m.derivatives(res.t[k], res.y[k], p, r)
        rec = recs[k]
        assert [rec[n] for n in ACTUATORS] == p.tolist()
        mp = m.mass(dict(zip(ACTUATORS, p)))
        assert (rec["mass"], rec["x_cg"], rec["z_cg"], rec["iy"]) == mp
        for key, want in (("V", ld.V), ("alpha", ld.alpha), ("CL", ld.CL), ("CD", ld.CD), ("Cm", ld.Cm),
                          ("fx", ld.fx), ("fz", ld.fz), ("my", ld.my), ("thrust", ld.thrust)):
            assert math.isclose(rec[key], want, rel_tol=1e-12, abs_tol=1e-12), (name, k, key, rec[key], want)


def test_cli_registers_only_the_named_subcommand():
    from perchlink.cli import SUBCOMMANDS, _wanted, build_parser

    assert _wanted(["simulate", "perch"]) == ("simulate",)
    assert _wanted(["--help"]) == SUBCOMMANDS and _wanted([]) == SUBCOMMANDS
    full = build_parser()
    one = build_parser(["trim"])
    sub = next(a for a in one._actions if a.dest == "command")  # noqa: SLF001
    assert list(sub.choices) == ["trim"]
    a1 = one.parse_args(["trim", "--alpha", "2"])
    a2 = full.parse_args(["trim", "--alpha", "2"])
    assert vars(a1) == vars(a2)

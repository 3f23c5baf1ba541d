"""perchlink optimize perch on Tedrake's perching glider: the collocation's residuals recomputed from the
numpy right-hand side, mesh convergence (25 vs 41 intervals), the optimum re-flown open loop with RK45 at
rtol 1e-9, the TVLQR tracker against open loop from a dispersed launch, the batch integrator against
RK45, the seeded launch-dispersion Monte Carlo, the CLI and the missing-CasADi message."""

from __future__ import annotations

import csv
import json
import math
import sys

import numpy as np
import pytest

pytest.importorskip("casadi")

from perchlink.cli import main  # noqa: E402
from perchlink.dynamics.glider_model import GliderModel  # noqa: E402
from perchlink.optimize.collocation import solve_perch  # noqa: E402
from perchlink.optimize.problem import load_problem, resolve_problem  # noqa: E402
from perchlink.optimize.tracking import TVLQR, monte_carlo, open_loop  # noqa: E402


@pytest.fixture(scope="module")
def problem():
    return load_problem(resolve_problem("glider_perch"))


@pytest.fixture(scope="module")
def optima(problem):
    return {n: solve_perch(problem, n) for n in (25, 41)}


@pytest.fixture(scope="module")
def tracked(problem):
    nominal = solve_perch(problem.backed_off(), 40)
    return nominal, TVLQR(problem, nominal)


def _hermite_simpson_defects(model, res):
    """The collocation residuals, recomputed here from the numpy right-hand side."""
    h = res.T / res.intervals
    f = np.array([model.rhs(0.0, x, u) for x, u in zip(res.x, res.u)])
    out = []
    for k in range(res.intervals):
        xc = 0.5 * (res.x[k] + res.x[k + 1]) + h / 8 * (f[k] - f[k + 1])
        fc = model.rhs(0.0, xc, 0.5 * (res.u[k] + res.u[k + 1]))
        out.append(res.x[k + 1] - res.x[k] - h / 6 * (f[k] + 4 * fc + f[k + 1]))
    return np.array(out)


def test_the_optimum_satisfies_the_problem(problem, optima):
    model = GliderModel(problem.glider)
    for res in optima.values():
        assert res.success, res.status
        assert res.defect_max < 1e-6
        assert np.max(np.abs(_hermite_simpson_defects(model, res))) < 1e-6
        xf = res.final_state
        assert abs(xf[0]) < 1e-8 and abs(xf[1]) < 1e-8
        assert math.pi / 6 - 1e-8 <= xf[2] <= 1 + 1e-8
        assert abs(xf[4]) <= 2 + 1e-8 and abs(xf[5]) <= 2 + 1e-8
        assert problem.t_min <= res.T <= problem.t_max
        assert 0.7 < res.T < 1.0  # the experiments' perch takes about 0.8 s
        assert np.all(res.x[:, 3] >= problem.glider.phi_min - 1e-8) and np.all(res.x[:, 3] <= problem.glider.phi_max
                                                                               + 1e-8)
        assert np.max(np.abs(res.u)) <= problem.glider.phi_rate_max + 1e-8
        np.testing.assert_allclose(res.x[0], problem.x0, atol=1e-12)
        # the reported cost is the cost of these knots (integral of the piecewise-linear input, exact)
        tt = np.linspace(0, res.T, 20001)
        running = problem.input_weight * np.trapezoid(res.u_at(tt) ** 2, tt)
        e = xf - problem.target
        assert res.cost == pytest.approx(running + np.sum(problem.final_weights * e * e), rel=1e-6)


def test_mesh_25_to_41_intervals_changes_the_optimum_by_under_2_percent(optima):
    a, b = optima[25].cost, optima[41].cost
    assert abs(a - b) / b < 0.02
    assert abs(optima[25].T - optima[41].T) / optima[41].T < 0.02


def test_open_loop_rk45_reaches_the_perch(problem, optima):
    (_, xs), arr = open_loop(problem, optima[41], rtol=1e-9)
    assert arr.reached and arr.position_error < 0.05
    assert abs(arr.x_final[4]) <= 2 + 1e-5 and abs(arr.x_final[5]) <= 2 + 1e-5
    # and it follows the collocation's knots all along, not just at the end
    assert np.max(np.abs(xs[:, :2] - optima[41].x[:, :2])) < 1e-3


def test_tvlqr_tracks_where_open_loop_misses(problem, tracked):
    nominal, tracker = tracked
    x0 = problem.x0.copy()
    x0[1] += 0.04
    x0[4] += 0.3
    (_, _), ol = open_loop(problem, nominal, x0)
    (_, _), cl = tracker.fly(problem, x0)
    assert ol.position_error > 0.08 and not ol.reached
    assert cl.position_error < 0.05 and cl.reached and cl.in_box
    # the batch integrator (fixed-step RK4) of the Monte Carlo lands where RK45 does
    xb = tracker.fly_batch(x0[:, None], 800)[:, 0]
    np.testing.assert_allclose(xb, cl.x_final, atol=2e-4)


def test_monte_carlo_with_the_tracker(problem, tracked):
    nominal, tracker = tracked
    mc = monte_carlo(problem, nominal, tracker, runs=100, seed=11)
    assert mc["inside"] >= 95, mc
    again = monte_carlo(problem, nominal, tracker, runs=5, seed=11)
    assert again["dz0"] == mc["dz0"][:5] and again["final_states"] == mc["final_states"][:5]
    assert np.std(mc["dv0"]) == pytest.approx(problem.mc_speed_sigma, rel=0.25)


def test_cli_json_and_csv_schedule(tmp_path, capsys):
    out = tmp_path / "glider.csv"
    assert main(["optimize", "perch", "--json", "--knots", "26", "--runs", "20", "--out", str(out)]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["status"] == "Solve_Succeeded" and rec["knots"] == 26 and rec["defect_max"] < 1e-6
    assert rec["reached_by"] == "open loop" and rec["monte_carlo"]["runs"] == 20
    assert 0.5 <= rec["T_s"] <= 2.0 and rec["final_state"]["theta_deg"] >= 30.0 - 1e-6
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 26 and float(rows[-1]["t_s"]) == pytest.approx(rec["T_s"])
    assert float(rows[0]["xd"]) == 7.0 and abs(float(rows[-1]["x"])) < 1e-8
    js = tmp_path / "glider.json"
    assert main(["optimize", "perch", "--knots", "11", "--runs", "0", "--out", str(js)]) == 0
    capsys.readouterr()
    data = json.loads(js.read_text())
    assert data["columns"][0] == "t_s" and len(data["knots_data"]) == 11 and data["status"] == "Solve_Succeeded"


def test_cli_text_and_errors(tmp_path, capsys):
    assert main(["optimize", "perch", "glider_perch", "--runs", "5", "--knots", "21", "--plot", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "manoeuvre time T =" in text and "reached by: open loop" in text and "5 runs" in text
    for name in ("trajectory.png", "states.png", "monte_carlo.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["optimize", "perch", "--fixed-config"]) == 2
    assert "no morph degrees of freedom" in capsys.readouterr().err
    assert main(["optimize", "perch", "--out", str(tmp_path / "s.toml")]) == 2
    assert "not a perchlink scenario" in capsys.readouterr().err
    assert main(["optimize", "perch", "nope"]) == 2
    assert "glider_perch" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["optimize", "perch", "--knots", "2"])


def test_missing_casadi_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "casadi", None)
    assert main(["optimize", "perch", "--runs", "0"]) == 2
    assert "pip install 'perchlink[optimize]'" in capsys.readouterr().err


def _problem_variant(tmp_path, *subs):
    from perchlink.optimize.problem import resolve_problem as rp

    text = rp("glider_perch").read_text()
    for a, b in subs:
        assert a in text, a
        text = text.replace(a, b)
    path = tmp_path / "variant.toml"
    path.write_text(text)
    return path


def test_problem_file_errors_name_the_field(tmp_path):
    from perchlink.errors import InputError

    cases = [(("min_s = 0.5", "min_s = 3.0"), "time"),
             (("final_weights = [10.0, 10.0, 1.0, 10.0, 1.0, 1.0, 1.0]", "final_weights = [1.0, 2.0]"),
              "cost.final_weights"),
             (("theta_min_deg = 30.0", "theta_min_deg = 80.0"), "final"),
             (("x_m = -3.5", "x_m = -9.0"), "initial"),
             (('aircraft = "perching_glider"', 'aircraft = "ares_c"'), "aerodynamics.model"),
             (("back_off_speed_m_s = 0.2", "back_off_speed_m_s = 2.5"), "tracker")]
    for sub, field in cases:
        path = _problem_variant(tmp_path, sub)
        with pytest.raises(InputError, match=field.replace(".", r"\.")):
            p = load_problem(path)
            p.backed_off()


def test_an_infeasible_perch_says_so(tmp_path, capsys):
    path = _problem_variant(tmp_path, ("xd_max_m_s = 2.0 ", "xd_max_m_s = 0.05"),
                            ("zd_max_m_s = 2.0 ", "zd_max_m_s = 0.05"), ("max_s = 2.0", "max_s = 0.6"),
                            ("guess_s = 1.0", "guess_s = 0.55"),
                            ("back_off_speed_m_s = 0.2", "back_off_speed_m_s = 0.0"))
    assert main(["optimize", "perch", str(path), "--runs", "0", "--knots", "16", "--json"]) == 1
    rec = json.loads(capsys.readouterr().out)
    assert not rec["success"] and rec["status"] != "Solve_Succeeded"
    assert any("did not converge" in n for n in rec["notes"]) and rec["reached_by"] == "neither"

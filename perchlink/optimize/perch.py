"""``perchlink optimize perch`` as a Python API: solve, check by re-simulation, track, disperse."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..dynamics.glider_model import STATE_NAMES
from ..errors import InputError
from .collocation import CollocationResult, solve_perch
from .problem import PerchProblem
from .tracking import TVLQR, monte_carlo, open_loop


def state_record(x) -> dict:
    """A state as named values (SI; angles also in degrees)."""
    x = [float(v) for v in x]
    out = dict(zip(STATE_NAMES, x))
    out["theta_deg"], out["phi_deg"], out["thetad_deg_s"] = math.degrees(x[2]), math.degrees(x[3]), math.degrees(x[6])
    out["speed_m_s"] = math.hypot(x[4], x[5])
    return out


def result_record(res: CollocationResult) -> dict:
    return {"status": res.status, "success": res.success, "cost": res.cost, "T_s": res.T,
            "final_state": state_record(res.final_state), "defect_max": res.defect_max,
            "knots": res.intervals + 1, "intervals": res.intervals, "solver": res.stats}


def optimize_perch(problem: PerchProblem, knots: int = 41, *, runs: int | None = None, seed: int | None = None
                   ) -> tuple[dict, CollocationResult, dict]:
    """Solve the problem on ``knots`` knots, re-simulate the optimum open loop (RK45, rtol 1e-9), build the
    TVLQR tracker along the backed-off nominal and fly the launch-dispersion Monte Carlo (``runs``, default
    the problem's; 0 skips it). Returns the report record, the optimum and the details (``nominal``: the
    tracked optimum, ``tracker``, ``monte_carlo``: the full Monte Carlo result or None)."""
    if knots < 3:
        raise InputError(f"--knots must be at least 3, got {knots}")
    res = solve_perch(problem, knots - 1)
    rec = {"problem": problem.name, "aircraft": problem.glider.name, "method": "direct collocation "
           "(Hermite-Simpson, first-order-hold input), CasADi + IPOPT", **result_record(res), "notes": []}
    if not res.success:
        rec["notes"].append(f"IPOPT did not converge ({res.status}): the schedule is its last iterate, not an optimum")
    (_, _), ol = open_loop(problem, res)
    rec["open_loop"] = {"integrator": "scipy RK45, rtol 1e-9, atol 1e-12", **ol.as_record()}
    rec["open_loop"]["final_state"] = state_record(ol.x_final)

    backed = problem.back_off_speed > 0.0 or problem.back_off_pitch > 0.0
    nom = solve_perch(problem.backed_off(), knots - 1) if backed else res
    if not nom.success:
        rec["notes"].append(f"the tracked nominal (final limits backed off) did not converge ({nom.status})")
    tracker = TVLQR(problem, nom)
    (_, _), cl = tracker.fly(problem, problem.x0)
    rec["tracker"] = {"kind": "time-varying LQR", "q": problem.q_tracker.tolist(), "r": problem.r_tracker,
                      "qf": (problem.qf_tracker if problem.qf_tracker is not None else problem.q_tracker).tolist(),
                      "back_off_speed_m_s": problem.back_off_speed,
                      "back_off_pitch_deg": math.degrees(problem.back_off_pitch),
                      "nominal": result_record(nom), "from_x0": cl.as_record()}
    rec["tracker"]["from_x0"]["final_state"] = state_record(cl.x_final)
    rec["reached_by"] = "open loop" if ol.reached else ("TVLQR tracker" if cl.reached else "neither")
    if rec["reached_by"] == "neither":
        rec["notes"].append("neither the open-loop schedule nor the tracker reaches the perch within 5 cm and the "
                            "speed limits")
    runs = problem.mc_runs if runs is None else int(runs)
    mc = None
    if runs > 0:
        mc = monte_carlo(problem, nom, tracker, runs=runs, seed=seed)
        rec["monte_carlo"] = {k: v for k, v in mc.items() if not isinstance(v, list)}
    return rec, res, {"nominal": nom, "tracker": tracker, "monte_carlo": mc}


def dense_series(problem: PerchProblem, res: CollocationResult, samples: int = 401) -> dict:
    """The optimum on a fine time grid (the collocation's cubic state, linear input): state, input, the
    plates' angles of attack and the speed, for figures."""
    from ..dynamics.glider_model import GliderModel

    t = np.linspace(0.0, res.T, samples)
    x = res.x_at(t)
    u = res.u_at(t)
    ld = GliderModel(problem.glider).loads(x, u)
    return {"t": t, "x": x, "u": u, "alpha_w": ld["alpha_w"], "alpha_e": ld["alpha_e"],
            "speed": np.hypot(x[4], x[5])}


def write_schedule(path: str | Path, res: CollocationResult, rec: dict) -> Path:
    """The optimum's knots (time, state, input) as CSV (one row per knot, SI and radians) or JSON
    (the report record plus the knots). A glider schedule is not a perchlink scenario (scenarios
    schedule the ARES-C's actuators), so a ``.toml`` is refused."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".toml":
        raise InputError("the glider's schedule is not a perchlink scenario (scenarios drive the ARES-C's "
                         "actuators from a trim); write it as .csv or .json", field="--out")
    if ext not in (".csv", ".json"):
        raise InputError(f"--out must end in .csv or .json for the glider, got '{path.name}'")
    header = ["t_s", *STATE_NAMES, "phi_dot"]
    rows = np.column_stack([res.t, res.x, res.u])
    if ext == ".csv":
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for r in rows:
                w.writerow([repr(float(v)) for v in r])
    else:
        path.write_text(json.dumps({**rec, "columns": header, "knots_data": rows.tolist()}, indent=1))
    return path

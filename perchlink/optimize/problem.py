"""The perch problem as data: ``sim/optimize/*.toml`` (the glider's: ``glider_perch.toml``).

A problem names its aircraft, the initial state, the time bounds, the final constraints (the perch),
bounds along the path, the cost, the tracker's weights and the Monte Carlo dispersions. Angles in the
file are degrees; :class:`PerchProblem` holds SI and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..dynamics.glider_model import STATE_NAMES, GliderParams, glider_path, load_glider
from ..errors import InputError
from ..geometry.aircraft import _Fields, read_toml

#: The state's fields in the file, and whether each is an angle (degrees in the file).
_STATE_FIELDS = (("x_m", False), ("z_m", False), ("theta_deg", True), ("phi_deg", True), ("xd_m_s", False),
                 ("zd_m_s", False), ("thetad_deg_s", True))
_ANGLE = np.array([a for _, a in _STATE_FIELDS])


@dataclass
class PerchProblem:
    name: str
    description: str
    glider: GliderParams
    x0: np.ndarray
    t_min: float
    t_max: float
    t_guess: float
    x_final: float
    z_final: float
    theta_final: tuple[float, float]
    xd_final_max: float
    zd_final_max: float
    path_lo: np.ndarray  # (7,) bounds at every knot (the elevator's from the glider)
    path_hi: np.ndarray
    input_weight: float
    final_weights: np.ndarray
    target: np.ndarray
    q_tracker: np.ndarray
    r_tracker: float
    qf_tracker: np.ndarray | None = None  # S(T) of the Riccati equation (default: q_tracker)
    back_off_speed: float = 0.0  # m/s: the tracked nominal's final speed limits are tightened by this
    back_off_pitch: float = 0.0  # rad: and its final pitch range on both sides
    mc_runs: int = 100
    mc_seed: int = 1
    mc_speed_sigma: float = 0.2
    mc_height_sigma: float = 0.04
    position_tolerance: float = 0.05
    source: str = ""

    def final_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the final state (the perch box of the constraints)."""
        p = self.glider
        lo = np.array([self.x_final, self.z_final, self.theta_final[0], p.phi_min, -self.xd_final_max,
                       -self.zd_final_max, -np.inf])
        hi = np.array([self.x_final, self.z_final, self.theta_final[1], p.phi_max, self.xd_final_max,
                       self.zd_final_max, np.inf])
        return lo, hi

    def backed_off(self) -> "PerchProblem":
        """The same problem with the final speed and pitch limits tightened by the tracker's back-off
        margins: the nominal a tracker flies, so that dispersed runs around it can stay inside the box
        (the optimum of the problem as posed sits on the box's edges)."""
        from dataclasses import replace

        lo, hi = self.theta_final[0] + self.back_off_pitch, self.theta_final[1] - self.back_off_pitch
        if not (lo <= hi and self.back_off_speed < min(self.xd_final_max, self.zd_final_max)):
            raise InputError("the tracker's back-off margins leave no room in the perch box", file=self.source,
                             field="tracker")
        return replace(self, theta_final=(lo, hi), xd_final_max=self.xd_final_max - self.back_off_speed,
                       zd_final_max=self.zd_final_max - self.back_off_speed)

    def in_perch_box(self, xf: np.ndarray, tol: float | None = None) -> np.ndarray:
        """Whether final state(s) ``xf`` ((7,) or (7, n)) are inside the perch box: position within
        ``tol`` (default :attr:`position_tolerance`) of the perch, speeds and pitch within the limits."""
        tol = self.position_tolerance if tol is None else tol
        xf = np.asarray(xf, dtype=float)
        return ((np.abs(xf[0] - self.x_final) <= tol) & (np.abs(xf[1] - self.z_final) <= tol)
                & (xf[2] >= self.theta_final[0] - 1e-9) & (xf[2] <= self.theta_final[1] + 1e-9)
                & (np.abs(xf[4]) <= self.xd_final_max + 1e-6) & (np.abs(xf[5]) <= self.zd_final_max + 1e-6))


def _state(t: _Fields, defaults: dict | None = None) -> np.ndarray:
    out = []
    for key, is_angle in _STATE_FIELDS:
        v = t.num(key, None if defaults is None else defaults.get(key, 0.0))
        out.append(math.radians(v) if is_angle else v)
    return np.array(out)


def _vector(t: _Fields, key: str, n: int, default=None) -> np.ndarray:
    v = t.d.get(key, default)
    if v is None:
        raise InputError("missing required field", file=t.file, field=t.path(key))
    if not isinstance(v, list) or len(v) != n or not all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                                        and math.isfinite(a) for a in v):
        raise InputError(f"must be a list of {n} finite numbers ({', '.join(STATE_NAMES) if n == 7 else ''})",
                         file=t.file, field=t.path(key))
    return np.array(v, dtype=float)


def load_problem(path: str | Path) -> PerchProblem:
    """Read a perch problem file; every error names the file and the field."""
    path = Path(path)
    top, _ = read_toml(path, "perch problem")
    glider = load_glider(glider_path(top.text("aircraft", "perching_glider")))
    x0 = _state(top.table("initial"), {})
    tt = top.table("time")
    t_min, t_max = tt.num("min_s", positive=True), tt.num("max_s", positive=True)
    if not t_min < t_max:
        raise InputError("min_s must be below max_s", file=path, field="time")
    t_guess = tt.num("guess_s", 0.5 * (t_min + t_max), positive=True)
    if not t_min <= t_guess <= t_max:
        raise InputError("guess_s must be within [min_s, max_s]", file=path, field="time.guess_s")
    f = top.table("final")
    th = (math.radians(f.num("theta_min_deg")), math.radians(f.num("theta_max_deg")))
    if not th[0] <= th[1]:
        raise InputError("theta_min_deg must not exceed theta_max_deg", file=path, field="final")
    pt = top.table("path", required=False)
    rad = math.radians
    lo = np.array([pt.num("x_min_m", -1e3), pt.num("z_min_m", -1e3), rad(pt.num("theta_min_deg", -90.0)),
                   glider.phi_min, -np.inf, -np.inf, -np.inf])
    hi = np.array([pt.num("x_max_m", 1e3), pt.num("z_max_m", 1e3), rad(pt.num("theta_max_deg", 90.0)),
                   glider.phi_max, np.inf, np.inf, np.inf])
    if np.any(lo > hi):
        raise InputError("a lower bound exceeds its upper bound", file=path, field="path")
    if np.any(x0 < lo) or np.any(x0 > hi):
        raise InputError("the initial state is outside the path bounds (or the elevator limits)", file=path,
                         field="initial")
    c = top.table("cost")
    tgt = _vector(c, "target", 7)
    tgt = np.where(_ANGLE, np.radians(tgt), tgt)
    wf = _vector(c, "final_weights", 7)
    if np.any(wf < 0):
        raise InputError("weights must be >= 0", file=path, field="cost.final_weights")
    tr = top.table("tracker", required=False)
    q = _vector(tr, "q", 7, [10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0])
    if np.any(q < 0):
        raise InputError("weights must be >= 0", file=path, field="tracker.q")
    qf = _vector(tr, "qf", 7, list(q))
    if np.any(qf < 0):
        raise InputError("weights must be >= 0", file=path, field="tracker.qf")
    mc = top.table("monte_carlo", required=False)
    runs = mc.num("runs", 100, positive=True)
    if runs != int(runs):
        raise InputError("must be a whole number", file=path, field="monte_carlo.runs")
    return PerchProblem(
        name=top.text("name", path.stem), description=top.text("description", ""), glider=glider, x0=x0,
        t_min=t_min, t_max=t_max, t_guess=t_guess, x_final=f.num("x_m"), z_final=f.num("z_m"), theta_final=th,
        xd_final_max=f.num("xd_max_m_s", positive=True), zd_final_max=f.num("zd_max_m_s", positive=True),
        path_lo=lo, path_hi=hi, input_weight=c.num("input_weight", nonneg=True), final_weights=wf, target=tgt,
        q_tracker=q, r_tracker=tr.num("r", 0.1, positive=True), qf_tracker=qf,
        back_off_speed=tr.num("back_off_speed_m_s", 0.0, nonneg=True),
        back_off_pitch=math.radians(tr.num("back_off_pitch_deg", 0.0, nonneg=True)), mc_runs=int(runs),
        mc_seed=int(mc.num("seed", 1)), mc_speed_sigma=mc.num("speed_sigma_m_s", 0.2, nonneg=True),
        mc_height_sigma=mc.num("height_sigma_m", 0.04, nonneg=True),
        position_tolerance=mc.num("position_tolerance_m", 0.05, positive=True), source=str(path))


def resolve_problem(arg: str | Path | None) -> Path:
    """A path or the name of a shipped problem (``sim/optimize/<name>.toml``; default glider_perch)."""
    from .. import shipped_file

    return shipped_file("glider_perch" if arg is None else arg, "optimize", "perch problem")

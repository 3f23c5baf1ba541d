"""Modified Weissinger lifting line with the DeYoung-Harper real-airfoil correction.

The method (paper: "an extended lifting-line model based off of Weissinger's method"; Weissinger,
NACA TM-1120; DeYoung & Harper, NACA TR-921):

* one horseshoe vortex per strip (:mod:`perchlink.aero.lattice`), flow tangency at one control point
  per strip: ``A @ Gamma = -V * theta`` with ``A`` the normal-wash of unit horseshoes;
* chord distortion: the control point sits ``kappa c / 2`` behind the bound vortex, ``kappa = a0/(2 pi)``
  from the strip's real section slope, so the 2-D limit of a strip gives ``cl = a0 * theta``
  ("the dimensional circulation about every span station matches ... an ideal airfoil"); ``kappa`` is
  fixed per geometry, so it lives in the matrix;
* effective incidence: the right-hand side carries a per-strip correction ``Delta`` iterated until every
  strip's ``cl = 2 Gamma / (V c)`` equals its real section's ``cl(alpha_e)`` at its effective angle
  ``alpha_e`` (geometric + induced + flap shift ``tau delta``), which brings in stall and flap
  saturation ("this correction ... may alternatively be factored in by adjusting the wing incidence
  angle along the span");
* forces: lift by Kutta-Joukowski with the free stream, profile drag from section ``cd``, induced drag
  in the Trefftz plane, pitching moment from the strip forces at their quarter chords plus section
  ``cm`` (and the thin-airfoil flap moment).

The matrix depends only on strip positions; angles of attack, incidences and flaps change only the
right-hand sides, which are solved as the columns of one matrix with one LU factorization.

Symmetric aircraft with symmetric inputs (all longitudinal cases) are solved on the right half: each
column of the folded matrix is a strip plus its mirror image.

Units: SI and radians; circulations are given per unit free-stream speed (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..geometry.aircraft import COMPONENTS, Aircraft, surface_placement
from ..geometry.airfoil import ALPHA_GRID, interp_uniform
from .lattice import Lattice, build_lattice, core_radii, horseshoe_velocity, strip_incidence, trefftz_velocity

#: Step for the case's lift-curve slope (central difference of the nonlinear solution), rad.
DALPHA = np.deg2rad(0.5)


@dataclass(frozen=True)
class System:
    """A factored Weissinger system for one geometry (see :func:`assemble`)."""

    lattice: Lattice
    rows: np.ndarray  # strips solved for (right half when folded)
    weight: np.ndarray  # 2 for a strip standing for itself and its mirror, else 1
    lu: tuple[np.ndarray, np.ndarray]
    aic: np.ndarray  # folded normal-wash matrix at the control points (per unit Gamma)
    trefftz: np.ndarray  # folded Trefftz-plane normal-wash at the strip midpoints (per unit Gamma)
    folded: bool
    cl_gain: np.ndarray  # G = -diag(2/c) A^-1: strip cl per radian of right-hand side (see solve)

    @property
    def n(self) -> int:
        return len(self.rows)


def assemble(lattice: Lattice) -> System:
    """Influence matrices and the LU factorization for one lattice (the only O(n^3) step)."""
    lat = lattice
    fold = bool(np.all(lat.mirror >= 0))
    rows = np.flatnonzero(lat.mid[:, 1] > 0) if fold else np.arange(lat.n)
    comp = lat.component[rows]
    core = core_radii(lat, comp)
    v = horseshoe_velocity(lat.cp[rows], lat.a, lat.b, core)
    aic = np.einsum("pnk,pk->pn", v, lat.normal[rows])
    t = trefftz_velocity(lat.mid[rows, 1:], lat.a, lat.b, core)
    tre = np.einsum("pnk,pk->pn", t, lat.normal[rows, 1:])
    if fold:
        aic = aic[:, rows] + aic[:, lat.mirror[rows]]
        tre = tre[:, rows] + tre[:, lat.mirror[rows]]
    weight = np.full(len(rows), 2.0 if fold else 1.0)
    lu = scipy.linalg.lu_factor(aic)
    # All right-hand sides of this geometry go through one factorization: solving it for the identity
    # once makes every later batch of columns one matrix product (BLAS-3, read-only, thread-safe).
    cl_gain = -(2.0 / lat.chord[rows])[:, None] * scipy.linalg.lu_solve(lu, np.eye(len(rows)))
    return System(lat, rows, weight, lu, aic, tre, fold, cl_gain)


def strip_inputs(system: System, alpha: np.ndarray, surface_incidence: np.ndarray,
                 deflections: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-case geometric section angles (n, m) without flap, and flap deflections (n, m) per strip.

    ``surface_incidence`` is (n_surfaces, m) from ``surface_placement``; ``deflections`` maps an
    actuator name to its (m,) deflection (rad, trailing edge down positive).
    """
    lat, r = system.lattice, system.rows
    alpha = np.atleast_1d(np.asarray(alpha, dtype=float))
    nz = lat.normal[r, 2][:, None]
    geo = nz * alpha[None, :] + strip_incidence(lat.twist[r][:, None], nz, surface_incidence[lat.surface[r]])
    flap = np.zeros_like(geo)
    acts = np.array(lat.flap_actuator)[r]
    for name, d in deflections.items():
        on = acts == name
        if on.any():
            flap[on] = lat.flap_gain[r][on][:, None] * np.asarray(d, dtype=float)[None, :]
    return geo, flap


@dataclass
class Solution:
    """Raw per-case solution on the solved strips (n, m arrays; see :func:`solve`)."""

    gamma: np.ndarray  # circulation / V
    alpha_e: np.ndarray  # section effective angle (incl. flap shift) the real polar is read at
    iterations: np.ndarray  # (m,)
    converged: np.ndarray  # (m,) bool
    residual: np.ndarray  # (m,) max |cl_polar(alpha_e) - cl| over strips


#: Lift response of a strip's neighbourhood assumed by the iteration step (cl_3D / cl_2D of the mean
#: lifting-line mode, ~0.5 at these aspect ratios); see :func:`solve`.
LAMBDA_STEP = 0.5


def solve(system: System, geo: np.ndarray, flap: np.ndarray, *, relax: float = 1.0, tol: float = 1e-4,
          max_iter: int = 80) -> Solution:
    """DeYoung-Harper effective-incidence iteration, vectorized over the cases (columns).

    ``geo`` (n, m): geometric section angles; ``flap`` (n, m): flap deflections (the polar sees
    ``tau * flap`` more). The linear system gives ``cl = G (geo + tau flap - alpha0 + Delta)`` with
    ``G = -diag(2/c) A^-1`` (one LU, applied to all columns), the angle the linear section needed is
    ``alpha_e = alpha0 + cl/a0 - Delta``, and the residual ``R = cl_polar(alpha_e) - cl``. Step:
    ``Delta += relax * R / D`` with ``D = a0 (L + (1 - L) clip(s / a0, 0, 1))``, ``s`` the polar's local
    slope and ``L`` = :data:`LAMBDA_STEP`: the exact Newton step of a strip whose surroundings respond
    like the mean lifting-line mode. It is exact for linear strips (s = a0: D = a0, one step) and
    1/L faster than ``R / a0`` on stalled strips (s ~ 0), which otherwise stall the iteration. Past stall
    (s < 0) lifting-line solutions are not unique; the iteration finds one, and columns that do not
    meet ``tol`` (max |R| over strips, in cl) after ``max_iter`` are reported, not hidden.
    """
    lat, r = system.lattice, system.rows
    a0, al0 = lat.a0[r][:, None], lat.alpha0[r][:, None]
    n = len(r)
    g_cl = system.cl_gain
    tab = lat.cl[r]
    ng = tab.shape[1]
    da = ALPHA_GRID[1] - ALPHA_GRID[0]
    flat = tab.ravel()
    slope = (np.diff(tab, axis=1, append=tab[:, -1:]) / da).ravel()
    row0 = (np.arange(n) * ng)[:, None]
    base = geo + lat.tau[r][:, None] * flap - al0
    m = base.shape[1]
    cl_all = np.empty((n, m))
    alpha_e = np.empty((n, m))
    its = np.zeros(m, dtype=int)
    res = np.full(m, np.inf)
    # The unfinished columns, kept compact (no gather/scatter per iteration).
    cols = np.arange(m)
    b = base
    d = np.zeros((n, m))
    for it in range(1, max_iter + 1):
        cl = g_cl @ (b + d)
        ae = al0 + cl / a0 - d  # the angle the linear section needed: geometric + induced (+ flap shift)
        # Uniform-grid linear interpolation of the polar and its slope (clamped at the grid ends).
        x = (np.clip(ae, ALPHA_GRID[0], ALPHA_GRID[-1]) - ALPHA_GRID[0]) / da
        i = np.minimum(x.astype(np.intp), ng - 2)
        idx = i + row0
        s = slope[idx]
        err = flat[idx] + (x - i) * da * s - cl
        e = np.max(np.abs(err), axis=0)
        d += relax * err / (a0 * LAMBDA_STEP + (1 - LAMBDA_STEP) * np.clip(s, 0.0, a0))
        done = e < tol
        if it == max_iter:
            done[:] = True
        if done.any():
            k = cols[done]
            cl_all[:, k], alpha_e[:, k], res[k], its[k] = cl[:, done], ae[:, done], e[done], it
            keep = ~done
            cols, b, d = cols[keep], b[:, keep], d[:, keep]
            if cols.size == 0:
                break
    gamma = 0.5 * lat.chord[r][:, None] * cl_all
    return Solution(gamma, alpha_e, its, res < tol, res)


@dataclass
class Loads:
    """Coefficients on the aircraft reference area S and chord c_bar, one value per case."""

    CL: np.ndarray
    CD: np.ndarray
    CDi: np.ndarray
    Cm: np.ndarray


def loads(system: System, alpha: np.ndarray, sol: Solution, flap: np.ndarray
          ) -> tuple[dict[str, Loads], np.ndarray]:
    """Per-component loads and the mean downwash angle at the tail, eps (rad), per case.

    CL: Kutta-Joukowski with the free stream, ``L = rho V Gamma l_y`` per strip. CD = profile
    (section cd at alpha_e) + induced; induced drag from the Trefftz plane,
    ``D_i = -rho/2 sum Gamma s w_n`` with ``w_n`` the far-wake normal-wash, split per strip so the
    components sum to the total. Cm about (reference.x, reference.z), nose-up positive: the strip
    forces at their quarter-chord midpoints (lift normal to the stream, drag along it) plus
    ``q c^2 cm l_y`` from the section moment (polar at alpha_e plus the thin-airfoil flap moment).

    eps: normal-wash of the wing_body strips at the tail control points, as the equivalent change of
    angle of attack, span-weighted: ``-sum(s n_z w) / sum(s n_z^2)``.
    """
    lat, r = system.lattice, system.rows
    ref = lat.reference
    alpha = np.atleast_1d(np.asarray(alpha, dtype=float))
    g = sol.gamma
    c, s, ly = lat.chord[r][:, None], lat.width[r][:, None], lat.ly[r][:, None]
    cd = interp_uniform(lat.cd[r], sol.alpha_e)
    cm = interp_uniform(lat.cm[r], sol.alpha_e) + lat.dcm_flap[r][:, None] * flap
    lift = 2.0 * g * ly  # L / q per strip
    d_ind = -g * s * (system.trefftz @ g)  # D_i / q per strip
    drag = c * s * cd + d_ind
    # Force components in the geometry frame (x aft, z up): lift along (-sin a, cos a), drag (cos a, sin a).
    ca, sa = np.cos(alpha)[None, :], np.sin(alpha)[None, :]
    fx = -lift * sa + drag * ca
    fz = lift * ca + drag * sa
    rx = (lat.mid[r, 0] - ref.x)[:, None]
    rz = (lat.mid[r, 2] - ref.z)[:, None]
    my = rz * fx - rx * fz + c**2 * cm * ly  # +y moment = nose-up in x-aft/z-up axes
    out = {}
    for k, name in enumerate(COMPONENTS):
        w = np.where(lat.component[r] == k, system.weight, 0.0) / ref.area
        out[name] = Loads(w @ lift, w @ drag, w @ d_ind, (w @ my) / ref.chord)
    eps = np.zeros(g.shape[1])
    wing = lat.component[r] == COMPONENTS.index("wing_body")
    tail = lat.component[r] == COMPONENTS.index("tail")
    if wing.any() and tail.any():
        w = system.aic[np.ix_(tail, wing)] @ g[wing]
        sw = (lat.width[r] * lat.normal[r, 2])[tail][:, None]
        eps = -np.sum(sw * w, axis=0) / np.sum(sw * lat.normal[r, 2][tail][:, None])
    return out, eps


@dataclass
class WeissingerResult:
    """Result of :meth:`Weissinger.run` for m angles of attack (arrays of length m unless noted)."""

    alpha: np.ndarray
    CL: np.ndarray
    CD: np.ndarray
    CDi: np.ndarray
    Cm: np.ndarray
    parts: dict[str, Loads]  # per component: "wing_body", "tail"
    CL_alpha: np.ndarray  # per rad, central difference of the nonlinear solution (+-DALPHA)
    e: np.ndarray  # span efficiency CL^2 / (pi A CDi), A = b^2 / S
    eps: np.ndarray  # mean downwash angle at the tail, rad
    y: np.ndarray  # (n,) strip mid-span y, every strip of the lattice
    clc: np.ndarray  # (m, n) section cl * c, m
    gamma: np.ndarray  # (m, n) circulation / V, m
    iterations: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    meta: dict = field(default_factory=dict)

    def span_load(self, k: int = 0) -> np.ndarray:
        """c cl / (CL c_avg), c_avg = S / b, of case k at the strips ``y``."""
        ref = self.meta["reference"]
        return self.clc[k] / (self.CL[k] * ref.area / ref.span)


def expand(system: System, q: np.ndarray) -> np.ndarray:
    """A per-solved-strip array (n_solved, ...) to every strip of the lattice (mirror images copied)."""
    lat = system.lattice
    out = np.empty((lat.n,) + q.shape[1:])
    out[system.rows] = q
    if system.folded:
        out[lat.mirror[system.rows]] = q
    return out


def induced_velocity(system: System, gamma: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Velocity / V (P, 3) induced at ``points`` (P, 3) by the solved circulation ``gamma`` (n_solved,).

    Uses the off-surface vortex core (:data:`~perchlink.aero.lattice.CORE_OTHER`), as the tail sees.
    """
    lat = system.lattice
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    core = core_radii(lat, np.full(len(pts), -1))
    v = horseshoe_velocity(pts, lat.a, lat.b, core)
    return np.einsum("pnk,n->pk", v, expand(system, np.asarray(gamma)))


class Weissinger:
    """The modified Weissinger method for one aircraft configuration (AeroSandbox-style front end).

    >>> res = Weissinger(aircraft, {"iota": -0.05}, panels=40).run(alpha=np.deg2rad([0, 4, 8]))
    >>> res.CL, res.parts["tail"].Cm, res.CL_alpha

    ``config`` holds actuator values in rad (missing ones take the aircraft's defaults); flap
    deflections are read from it by actuator name.
    """

    def __init__(self, aircraft: Aircraft, config: dict[str, float] | None = None, *, panels: int = 40,
                 relax: float = 1.0, tol: float = 1e-4, max_iter: int = 80):
        self.aircraft = aircraft
        self.lattice = build_lattice(aircraft, config, panels=panels)
        self.config = self.lattice.config
        self.system = assemble(self.lattice)
        self.options = dict(relax=relax, tol=tol, max_iter=max_iter)

    def run(self, alpha) -> WeissingerResult:
        """Solve at the angles of attack ``alpha`` (rad, scalar or sequence)."""
        sysm, lat, ac = self.system, self.lattice, self.aircraft
        alpha = np.atleast_1d(np.asarray(alpha, dtype=float))
        m = len(alpha)
        # Each angle and its two neighbours for the slope, all as columns of one right-hand side.
        al = np.concatenate([alpha, alpha - DALPHA, alpha + DALPHA])
        inc = np.array([surface_placement(ac, s, self.config)[2] for s in ac.surfaces])
        inc = np.repeat(inc[:, None], len(al), axis=1)
        defl = {n: np.full(len(al), self.config.get(n, 0.0)) for n in set(lat.flap_actuator) if n}
        geo, flap = strip_inputs(sysm, al, inc, defl)
        sol = solve(sysm, geo, flap, **self.options)
        parts, eps = loads(sysm, al, sol, flap)
        tot = {k: sum(getattr(p, k) for p in parts.values()) for k in ("CL", "CD", "CDi", "Cm")}
        ref = lat.reference
        aspect = ref.span**2 / ref.area
        with np.errstate(divide="ignore", invalid="ignore"):
            e = tot["CL"] ** 2 / (np.pi * aspect * tot["CDi"])
        cla = (tot["CL"][2 * m:] - tot["CL"][m:2 * m]) / (2 * DALPHA)
        gam = expand(sysm, sol.gamma[:, :m]).T
        first = slice(0, m)
        return WeissingerResult(
            alpha=alpha, CL=tot["CL"][first], CD=tot["CD"][first], CDi=tot["CDi"][first], Cm=tot["Cm"][first],
            parts={k: Loads(p.CL[first], p.CD[first], p.CDi[first], p.Cm[first]) for k, p in parts.items()},
            CL_alpha=cla, e=e[first], eps=eps[first], y=lat.mid[:, 1].copy(), clc=2 * gam, gamma=gam,
            iterations=sol.iterations[first], converged=sol.converged[first], residual=sol.residual[first],
            meta={"reference": ref, "panels": lat.panels, "strips": lat.n, "solved": sysm.n,
                  "all_converged": bool(np.all(sol.converged))})

    def induced_velocity(self, result: WeissingerResult, k: int, points: np.ndarray) -> np.ndarray:
        """Velocity / V induced at ``points`` (P, 3) by case ``k`` of ``result``."""
        return induced_velocity(self.system, result.gamma[k][self.system.rows], points)


__all__ = ["Weissinger", "WeissingerResult", "Loads", "System", "Solution", "assemble", "solve", "loads",
           "strip_inputs", "induced_velocity", "expand", "DALPHA"]

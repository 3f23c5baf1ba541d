"""Dryden turbulence (MIL-F-8785C, MIL-HDBK-1797): longitudinal u and w gust components, seeded.

Spectra (one-sided, in temporal frequency f in Hz, at the airspeed V, tau = L / V; Taylor's frozen field:
the spatial forms of the standard, Phi(Omega) with Omega = 2 pi f / V, times dOmega/df = 2 pi / V)::

    S_u(f) = sigma_u^2 * 4 tau_u / (1 + (2 pi f tau_u)^2)
    S_w(f) = sigma_w^2 * 2 tau_w * (1 + 3 (2 pi f tau_w)^2) / (1 + (2 pi f tau_w)^2)^2

each integrating to sigma^2 over 0 < f < infinity. The shaping filters are the standard's

    H_u(s) = sigma_u sqrt(2 tau_u / pi) / (1 + tau_u s)
    H_w(s) = sigma_w sqrt(tau_w / pi) (1 + sqrt(3) tau_w s) / (1 + tau_w s)^2

(airspeed-dependent through tau = L / V). Here they are sampled *exactly* on a time grid: each filter's
state is a stationary Gaussian process; over one grid step it evolves as x' = A_d x + e with
A_d = expm(A dt) and e ~ N(0, P - A_d P A_d^T), P the stationary covariance (continuous Lyapunov
equation), so the samples have the Dryden autocovariance at every lag (no discretization error; the
sampled spectrum is the Dryden one folded at the grid's Nyquist frequency). Between samples
:meth:`Dryden.at` interpolates linearly, so the field is a fixed continuous function of time: the ODE
right-hand side stays cheap and every integrator stage sees the same air. The interpolant has a kink
at every sample: a fixed-step integrator should step on the sample grid (the default 250 Hz is the
simulator's output and the SITL's physics rate), and an adaptive one takes short steps through them.

Intensities by name (``light``, ``moderate``, ``severe``) follow MIL-F-8785C's low-altitude model
(h < 1000 ft above ground): W20 (wind speed at 20 ft) of 15, 30 and 45 kt, sigma_w = 0.1 W20,
sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4, L_w = h, L_u = h / (0.177 + 0.000823 h)^1.2 (h, L in ft).
Above 1000 ft the standard takes the intensities from its probability-of-exceedance chart, which is not
coded here: give ``sigma_u``, ``sigma_w`` and the scale lengths instead (an error says so).

Axes: the longitudinal plane of :mod:`.environment` (earth x forward along the initial heading, z down);
u_g goes along earth x and w_g along earth z (positive down): the standard's axes for flight near
level, which perch and cruise runs are. The filters are frozen at one airspeed ``airspeed`` (the
standard's use: a flight at roughly constant speed); a run that slows a lot sees the spectrum of its
nominal speed.

The field is generated in blocks of :data:`BLOCK` samples as the run asks for them (block k from the
seed and k only, the filter state carried across), so a SITL run that lasts longer than planned keeps
getting the same, reproducible air.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..errors import InputError

FT = 0.3048  # m
KT = 0.514444  # m/s
#: W20 (wind speed at 20 ft) of MIL-F-8785C's named low-altitude intensities, knots.
W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
#: Samples of turbulence generated per block (10 s at the default 250 Hz).
BLOCK = 2500


def low_altitude_parameters(intensity: str, altitude_m: float) -> tuple[float, float, float, float]:
    """(sigma_u, sigma_w, L_u, L_w) in m/s and m of MIL-F-8785C's low-altitude model at a height above
    ground (10 ft <= h <= 1000 ft)."""
    key = str(intensity).lower()
    if key not in W20_KT:
        raise InputError(f"unknown turbulence intensity '{intensity}' (light, moderate, severe, or give the "
                         "sigmas and scale lengths)")
    h = altitude_m / FT
    if not (10.0 <= h <= 1000.0):
        raise InputError(f"named Dryden intensities use MIL-F-8785C's low-altitude model (10 to 1000 ft, "
                         f"3 to 305 m above ground); {altitude_m:g} m is outside it: give sigma_u_m_s, "
                         "sigma_w_m_s, scale_u_m and scale_w_m")
    sw = 0.1 * W20_KT[key] * KT
    k = 0.177 + 0.000823 * h
    return sw / k ** 0.4, sw, h / k ** 1.2 * FT, h * FT


def dryden_psd(f, sigma: float, scale: float, airspeed: float, component: str) -> np.ndarray:
    """One-sided Dryden power spectral density (m^2/s^2 per Hz) of component ``"u"`` or ``"w"`` at
    frequencies ``f`` (Hz) for a gust rms ``sigma``, scale length ``scale`` and airspeed."""
    f = np.asarray(f, dtype=float)
    tau = scale / airspeed
    x = (2 * math.pi * f * tau) ** 2
    if component == "u":
        return sigma ** 2 * 4 * tau / (1 + x)
    if component == "w":
        return sigma ** 2 * 2 * tau * (1 + 3 * x) / (1 + x) ** 2
    raise ValueError("component must be 'u' or 'w'")


@lru_cache(maxsize=64)
def _filter(component: str, tau: float, sigma: float, dt: float):
    """(A_d, noise factor G, C, stationary covariance P) of the exactly sampled shaping filter."""
    from scipy.linalg import expm, solve_continuous_lyapunov

    if component == "u":
        A, B, C = np.array([[-1 / tau]]), np.array([[1 / tau]]), np.array([1.0])
    else:  # (1 + sqrt3 tau s) / (1 + tau s)^2, controllable canonical form
        A = np.array([[0.0, 1.0], [-1 / tau ** 2, -2 / tau]])
        B = np.array([[0.0], [1 / tau ** 2]])
        C = np.array([1.0, math.sqrt(3) * tau])
    P = solve_continuous_lyapunov(A, -B @ B.T)
    P *= sigma ** 2 / float(C @ P @ C)  # output variance sigma^2 (the filter gain of the standard)
    Ad = expm(A * dt)
    Q = P - Ad @ P @ Ad.T
    Q = 0.5 * (Q + Q.T)
    w, v = np.linalg.eigh(Q)
    G = v * np.sqrt(np.clip(w, 0.0, None))  # Q = G G^T (rank-safe)
    return Ad, G, C, P


@dataclass(frozen=True)
class Dryden:
    """Dryden gusts (module docstring) for :attr:`Environment.gusts` (``at(t) -> (wx, wz)``).

    ``sigma_u``, ``sigma_w`` (m/s), ``scale_u``, ``scale_w`` (m), ``airspeed`` (m/s, the filters'
    V), ``seed``; samples every ``dt`` seconds; zero before ``t_start`` and after ``t_end`` (no ramps:
    the field starts stationary). Build from a named intensity with :meth:`from_intensity`.
    """

    sigma_u: float
    sigma_w: float
    scale_u: float
    scale_w: float
    airspeed: float
    seed: int = 0
    dt: float = 0.004
    t_start: float = 0.0
    t_end: float = math.inf

    def __post_init__(self):
        for k in ("sigma_u", "sigma_w"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"Dryden {k} must be finite and >= 0 (got {v})")
        for k in ("scale_u", "scale_w", "airspeed", "dt"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"Dryden {k} must be finite and > 0 (got {v})")
        if int(self.seed) != self.seed or self.seed < 0:
            raise InputError(f"Dryden seed must be a non-negative integer (got {self.seed})")
        object.__setattr__(self, "_parts", [])  # generated blocks: (u samples, w samples)
        object.__setattr__(self, "_state", None)
        object.__setattr__(self, "_per_block", BLOCK)

    @classmethod
    def from_intensity(cls, intensity: str, altitude_m: float, airspeed: float, **kw) -> "Dryden":
        """MIL-F-8785C low-altitude turbulence of a named intensity at a height above ground."""
        su, sw, lu, lw = low_altitude_parameters(intensity, altitude_m)
        return cls(su, sw, lu, lw, airspeed, **kw)

    # ------------------------------------------------------------------ generation
    def _filters(self):
        f = self.__dict__.get("_f")
        if f is None:
            V = self.airspeed
            f = (_filter("u", self.scale_u / V, 1.0, self.dt), _filter("w", self.scale_w / V, 1.0, self.dt))
            object.__setattr__(self, "_f", f)
        return f

    def _extend(self) -> None:
        """Generate the next block (block k from SeedSequence((seed, k)); the filter state carries on)."""
        k = len(self._parts)
        rng = np.random.default_rng(np.random.SeedSequence((int(self.seed), k)))
        n = self._per_block
        out = []
        state = self._state or [None, None]
        for j, (Ad, G, C, P) in enumerate(self._filters()):
            d = len(C)
            noise = rng.standard_normal((n, d))
            if state[j] is None:  # a stationary start: x0 ~ N(0, P)
                x0 = np.linalg.cholesky(P + 1e-300 * np.eye(d)) @ rng.standard_normal(d)
            else:
                x0 = state[j]
            x = _recurse(Ad, noise @ G.T, x0)
            out.append(x @ C)
            state[j] = x[-1] @ Ad.T + noise[-1] @ G.T
        object.__setattr__(self, "_state", state)
        self._parts.append((out[0], out[1]))

    def samples(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``n`` samples (u_g, w_g) of the field, in m/s, at t = t_start + i dt."""
        while len(self._parts) * self._per_block < n:
            self._extend()
        u = np.concatenate([p[0] for p in self._parts])[:n]
        w = np.concatenate([p[1] for p in self._parts])[:n]
        return self.sigma_u * u, self.sigma_w * w

    def grid(self, t_end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, u_g, w_g) sampled from t_start to at least ``t_end`` (for vectorized users)."""
        n = int(math.ceil((min(t_end, self.t_end) - self.t_start) / self.dt)) + 2
        u, w = self.samples(max(n, 2))
        return self.t_start + self.dt * np.arange(len(u)), u, w

    def at(self, t: float) -> tuple[float, float]:
        if t < self.t_start or t > self.t_end:
            return 0.0, 0.0
        x = (t - self.t_start) / self.dt
        i = int(x)
        b = self._per_block
        blk, j = divmod(i, b)
        parts = self._parts
        while len(parts) <= blk + (1 if j == b - 1 else 0):
            self._extend()
        s = x - i
        pu, pw = parts[blk]
        if j + 1 < b:
            u0, u1, w0, w1 = pu[j], pu[j + 1], pw[j], pw[j + 1]
        else:
            nu, nw = parts[blk + 1]
            u0, u1, w0, w1 = pu[j], nu[0], pw[j], nw[0]
        return (self.sigma_u * float(u0 + s * (u1 - u0)), self.sigma_w * float(w0 + s * (w1 - w0)))


def _recurse(Ad: np.ndarray, e: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """States x_0..x_{n-1} of x_{i+1} = Ad x_i + e_i (d = 1 or 2) by scipy's lfilter
    (X = adj(zI - Ad) / det(zI - Ad) E); the initial state enters as one more input row before e_0
    (x_{-1} = 0, e_{-1} = x0), so no free response is computed separately."""
    from scipy.signal import lfilter

    e = np.vstack([np.asarray(x0, dtype=float)[None, :], e])  # v_{-1} = x0, then e_0 .. e_{n-1}
    d = e.shape[1]
    if d == 1:
        return lfilter([0.0, 1.0], [1.0, -float(Ad[0, 0])], e[:, 0])[1:, None]
    tr, det = float(np.trace(Ad)), float(np.linalg.det(Ad))
    den = [1.0, -tr, det]
    a00, a01, a10, a11 = (float(v) for v in Ad.ravel())
    # adj(zI - Ad) = [[z - a11, a01], [a10, z - a00]], over z^2, in powers of z^-1
    nums = (((0.0, 1.0, -a11), (0.0, 0.0, a01)), ((0.0, 0.0, a10), (0.0, 1.0, -a00)))
    out = np.empty((len(e) - 1, 2))
    for r in range(2):
        out[:, r] = (lfilter(nums[r][0], den, e[:, 0]) + lfilter(nums[r][1], den, e[:, 1]))[1:]
    return out


#: Fields of a scenario's ``[environment.dryden]`` table.
TABLE_FIELDS = ("intensity", "height_m", "sigma_u_m_s", "sigma_w_m_s", "scale_u_m", "scale_w_m", "airspeed_m_s",
                "seed", "sample_rate_hz", "t_start_s", "t_end_s")


def dryden_from_table(t, height_m: float) -> Dryden:
    """A :class:`Dryden` from a scenario's ``[environment.dryden]`` table (a ``_Fields``): a named
    ``intensity`` at ``height_m`` (default: the scenario's initial altitude ``height_m``) or all of
    ``sigma_u_m_s``, ``sigma_w_m_s``, ``scale_u_m``, ``scale_w_m``; always ``airspeed_m_s`` (the
    filters' V: the run's trim airspeed, which ``perchlink trim`` prints)."""
    unknown = sorted(set(t.d) - set(TABLE_FIELDS))
    if unknown:
        raise InputError(f"unknown field(s) {', '.join(unknown)} (known: {', '.join(TABLE_FIELDS)})", file=t.file,
                         field=t.prefix)
    explicit = ("sigma_u_m_s", "sigma_w_m_s", "scale_u_m", "scale_w_m")
    given = [k for k in explicit if t.has(k)]
    if not t.has("airspeed_m_s"):
        raise InputError("missing required field: the Dryden filters depend on the airspeed (give the run's trim "
                         "airspeed; `perchlink trim` prints it)", file=t.file, field=t.path("airspeed_m_s"))
    kw = dict(seed=int(t.num("seed", 0.0, nonneg=True)), dt=1.0 / t.num("sample_rate_hz", 250.0, positive=True),
              t_start=t.num("t_start_s", 0.0), t_end=t.num("t_end_s", math.inf))
    if t.num("seed", 0.0) != kw["seed"]:
        raise InputError("must be an integer", file=t.file, field=t.path("seed"))
    V = t.num("airspeed_m_s", positive=True)
    if t.has("intensity"):
        if given:
            raise InputError(f"give either intensity or {', '.join(explicit)}, not both", file=t.file,
                             field=t.prefix)
        name = t.text("intensity", choices=tuple(W20_KT))
        try:
            return Dryden.from_intensity(name, t.num("height_m", height_m, positive=True), V, **kw)
        except InputError as e:
            raise InputError(str(e), file=t.file, field=t.path("intensity")) from None
    if len(given) != len(explicit):
        raise InputError(f"give intensity (light, moderate, severe) or all of {', '.join(explicit)}", file=t.file,
                         field=t.prefix)
    return Dryden(t.num("sigma_u_m_s", nonneg=True), t.num("sigma_w_m_s", nonneg=True),
                  t.num("scale_u_m", positive=True), t.num("scale_w_m", positive=True), V, **kw)

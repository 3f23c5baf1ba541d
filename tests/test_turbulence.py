"""Dryden turbulence: spectra and variance of the generated gusts against MIL-F-8785C's forms.

Tolerances come from the estimators' sampling distributions, not from the code's output:

* Welch with a Hann window and no overlap over K independent segments: one bin's estimate has relative
  variance 1/K; the periodograms of bins k and k+l of a Hann-windowed segment are correlated with
  rho^2 = 4/9 (l = 1), 1/36 (l = 2), 0 beyond (the window's DFT is (-1/4, 1/2, -1/4)), so an average of
  M adjacent bins has relative variance (1 + 2 (4/9 + 1/36)) / (M K). Band averages must lie within
  5 standard deviations of the expected value (a Gaussian's two-sided tail beyond 5 sigma: 6e-7 per band).
* The sample variance of N samples of a stationary Gaussian process with autocorrelation rho has
  variance (2 sigma^4 / N) sum_k rho(k)^2 (all lags), rho from the Dryden autocovariances
  R_u = sigma^2 exp(-|t| / tau), R_w = sigma^2 (1 - |t| / (2 tau)) exp(-|t| / tau).

The sampled process's spectrum is the continuous Dryden one folded at the Nyquist frequency (exact
sampling): the expected values sum the Dryden PSD over the aliases f + n fs.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.signal import welch

from perchlink.dynamics.environment import Environment
from perchlink.dynamics.turbulence import BLOCK, Dryden, dryden_psd, low_altitude_parameters
from perchlink.errors import InputError

HANN_RHO2 = 1.0 + 2.0 * (4.0 / 9.0 + 1.0 / 36.0)


def _aliased(f, sigma, L, V, comp, fs, n_alias=2000):
    n = np.arange(-n_alias, n_alias + 1)
    return dryden_psd(np.abs(f[:, None] + n[None, :] * fs), sigma, L, V, comp).sum(axis=1)


@pytest.mark.parametrize("comp", ["u", "w"])
def test_welch_psd_and_variance_match_dryden(comp):
    sigma_u, sigma_w, L_u, L_w, V = 1.3, 0.9, 60.0, 30.0, 15.0
    dt = 0.05
    dr = Dryden(sigma_u, sigma_w, L_u, L_w, V, seed=11, dt=dt)
    nseg, K = 8192, 48  # 410 s segments (resolution 1/170 of the u corner frequency), 48 averages
    u, w = dr.samples(nseg * K)
    x, sigma, L = (u, sigma_u, L_u) if comp == "u" else (w, sigma_w, L_w)
    fs = 1.0 / dt
    f, p = welch(x, fs=fs, window="hann", nperseg=nseg, noverlap=0, detrend=False)
    expect = _aliased(f[1:], sigma, L, V, comp, fs)
    p = p[1:]
    fc = V / (2 * math.pi * L)
    edges = np.geomspace(max(5 * f[1], fc / 10), 0.8 * fs / 2, 15)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (f[1:] >= lo) & (f[1:] < hi)
        M = int(sel.sum())
        assert M >= 3
        ratio = p[sel].mean() / expect[sel].mean()
        tol = 5.0 * math.sqrt(HANN_RHO2 / (M * K))
        assert abs(ratio - 1.0) < tol, (comp, lo, hi, M, ratio, tol)
    # variance: sigma^2 within 5 standard deviations of the sample variance's sampling spread
    tau = L / V
    lag = dt * np.arange(1, int(40 * tau / dt))
    rho = np.exp(-lag / tau) * (1.0 if comp == "u" else (1.0 - lag / (2 * tau)))
    s2 = float(np.mean(x ** 2))  # zero-mean process: the mean is known
    sd = sigma ** 2 * math.sqrt(2.0 / len(x) * (1.0 + 2.0 * float(np.sum(rho ** 2))))
    assert abs(s2 - sigma ** 2) < 5 * sd, (s2, sigma ** 2, sd)


def test_low_altitude_intensities_follow_mil_f_8785c():
    # at 1000 ft the low-altitude model meets sigma_u = sigma_w = 0.1 W20 and L_u = L_w = 1000 ft
    su, sw, lu, lw = low_altitude_parameters("moderate", 1000 * 0.3048)
    assert su == pytest.approx(0.1 * 30 * 0.514444, rel=1e-3) and sw == pytest.approx(su, rel=1e-3)
    assert lu == pytest.approx(304.8, rel=1e-3) and lw == pytest.approx(304.8, rel=1e-9)
    # light at 20 ft: sigma_w = 1.5 kt; L_w = 20 ft; sigma_u / sigma_w = (0.177 + 0.01646)^-0.4 = 1.93
    su, sw, lu, lw = low_altitude_parameters("light", 20 * 0.3048)
    assert sw == pytest.approx(1.5 * 0.514444, rel=1e-6)
    assert su / sw == pytest.approx(1.9297, rel=1e-3)
    assert lw == pytest.approx(6.096) and lu == pytest.approx(20 / 0.19346 ** 1.2 * 0.3048, rel=1e-3)
    s1 = low_altitude_parameters("severe", 100)
    assert s1[1] == pytest.approx(3 * low_altitude_parameters("light", 100)[1])
    with pytest.raises(InputError, match="low-altitude"):
        low_altitude_parameters("light", 2000.0)
    with pytest.raises(InputError, match="unknown turbulence intensity"):
        low_altitude_parameters("mild", 100.0)


def test_field_is_seeded_continuous_and_extends_across_blocks():
    a = Dryden(1.0, 1.0, 50.0, 20.0, 15.0, seed=4)
    b = Dryden(1.0, 1.0, 50.0, 20.0, 15.0, seed=4)
    c = Dryden(1.0, 1.0, 50.0, 20.0, 15.0, seed=5)
    t = np.linspace(0.0, 2.5 * BLOCK * 0.004, 3001)
    # asked in a different order (b starts late: its blocks are generated on demand, in order)
    late = [b.at(s) for s in t[::-1]]
    assert [a.at(s) for s in t] == late[::-1]
    assert a.at(10.0) != c.at(10.0)
    # linear between samples, continuous across a block boundary
    tb = BLOCK * 0.004  # a block boundary at the default 250 Hz
    e = 1e-9
    assert a.at(tb - e) == pytest.approx(a.at(tb + e), abs=1e-6)
    u, w = a.samples(3)
    assert a.at(0.5 * a.dt) == pytest.approx((0.5 * (u[0] + u[1]), 0.5 * (w[0] + w[1])))
    env = Environment(gusts=(Dryden(1.0, 1.0, 50.0, 20.0, 15.0, seed=4, t_start=1.0, t_end=2.0),))
    assert env.wind(0.5) == (0.0, 0.0) and env.wind(2.5) == (0.0, 0.0) and env.wind(1.5) != (0.0, 0.0)
    with pytest.raises(InputError, match="airspeed"):
        Dryden(1.0, 1.0, 50.0, 20.0, 0.0)


def test_scenario_dryden_table_flies_and_is_reproducible(tmp_path, model):
    from perchlink.simulation.scenario import load_scenario
    from perchlink.simulation.simulator import simulate

    text = """name = "dryden_cruise"
duration_s = 3.0
[initial]
alpha_deg = 2.0
altitude_m = 60.0
[environment.dryden]
intensity = "moderate"
airspeed_m_s = 15.0
seed = 7
"""
    p = tmp_path / "d.toml"
    p.write_text(text)
    sc = load_scenario(p)
    (dr,) = sc.environment.gusts
    su, sw, lu, lw = low_altitude_parameters("moderate", 60.0)
    assert (dr.sigma_u, dr.sigma_w, dr.scale_u, dr.scale_w, dr.seed) == (su, sw, lu, lw, 7)
    runs = []
    for s in (sc, load_scenario(p)):
        m = copy.copy(model)  # the session's model keeps its environment
        m.env = s.environment
        runs.append(simulate(m, s, output_rate=50.0).y)
    assert np.array_equal(runs[0], runs[1])
    assert np.ptp(runs[0][:, 1]) > 0.01  # the gusts move w
    p.write_text(text.replace('intensity = "moderate"\n', 'intensity = "moderate"\nsigma_u_m_s = 1.0\n'))
    with pytest.raises(InputError, match="not both"):
        load_scenario(p)
    p.write_text(text.replace("airspeed_m_s = 15.0\n", ""))
    with pytest.raises(InputError, match="airspeed"):
        load_scenario(p)

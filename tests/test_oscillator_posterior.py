"""The oscillator posterior: log-density and the emcee run against the Laplace approximation."""

import math

import numpy as np
import pytest

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.force_record import ForceRecord
from bayes_bw.models import get_oscillator
from bayes_bw.oscillator_fit import fit_oscillator
from bayes_bw.oscillator_posterior import OscillatorLogPosterior, sample_oscillator

R = 5  # integration points per sample: the records are made and fitted at 3.75 kHz, for speed


def _record(period=256, periods=3, seed=2):
    fine = hb.multisine(seed, period=period, upsample=R)
    _, y = hb.simulate_fine(np.append(np.tile(fine, periods), fine[0]), upsample=R)
    y = y[:-1] + hb.NOISE_SD * np.random.default_rng(seed + 1).standard_normal(period * periods)
    return ForceRecord(t=np.arange(period * periods) / hb.FS, u=np.tile(fine[::R], periods), y=y,
                       period_samples=period)


def test_log_posterior_is_the_gaussian_log_likelihood_inside_the_bounds():
    rec = _record()
    osc = get_oscillator("oscillator-bw")
    free = ("alpha", "beta")
    fixed = {k: v for k, v in hb.TRUTH.items() if k not in free}
    kw = dict(interpolation="fourier", upsample=R, substeps=1)
    lp = OscillatorLogPosterior(rec, osc, free, fixed, osc.default_bounds, 8e-6, kw)
    rows = np.array([[5e4, 800.0], [5.1e4, 790.0], [5e4, 2e4]])  # the last is outside the beta bound
    out = lp(rows)
    for i in range(2):
        y = osc.simulate(dict(fixed, alpha=rows[i, 0], beta=rows[i, 1]), rec.u, rec.dt, **kw).y
        n = rec.n_samples
        ll = -0.5 * np.sum((rec.y - y) ** 2) / 8e-6**2 - n * math.log(8e-6) - 0.5 * n * math.log(2 * math.pi)
        assert out[i] == pytest.approx(ll, rel=1e-12)
    assert out[2] == -np.inf


@pytest.mark.slow
def test_posterior_matches_the_laplace_approximation():
    """The posterior of this record is nearly Gaussian (se of a few tenths of
    a percent), so the sampled sd must match the fit's standard errors. With
    16 walkers x 200 steps after a 50-step burn-in and tau ~ 12 (measured),
    about 270 effective draws: the sd ratio has Monte Carlo sd
    1/sqrt(2 * 270) = 4.3 %, the mean 1/sqrt(270) = 0.06 se; bounds of
    0.75-1.25 and 0.35 se are more than 5 sigma. (~25 s: 4000 simulations.)"""
    rec = _record()
    fit = fit_oscillator(rec, upsample=R)
    chain = sample_oscillator(rec, fit, walkers=16, steps=250, seed=0)
    assert 0.15 < chain.acceptance < 0.6
    d = chain.draws(burn=50)
    for i, k in enumerate(chain.names):
        assert 0.75 < d[:, i].std() / fit.stderr[k] < 1.25, k
        assert abs(d[:, i].mean() - fit.params[k]) < 0.35 * fit.stderr[k], k
    lo, hi = chain.interval("beta", 0.9, burn=50)
    assert lo < fit.params["beta"] < hi

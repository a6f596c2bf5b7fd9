"""Approximate leave-future-out (bayes_bw.lfo) against the exact answer of a conjugate model; the filter's prefix."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.lfo import LFOResult, elpd_difference, psis_lfo
from bayes_bw.likelihood.eiv import EIVLikelihood

# D independent normal means mu_d with known sd SIGMA, priors mu_d ~ N(0, PRIOR_SD^2), one D-vector y_i per
# time step: the posterior of y_<i and the predictive density of y_i given y_<i are in closed form, so the
# exact one-step-ahead LFO is known. D = 6 parameters, as many as the hysteresis models have, so that the
# importance weights degrade (and refits happen) as they do there.
SIGMA, PRIOR_SD, D, N, L, S = 1.0, 3.0, 6, 200, 5, 4000


def _posterior(y: np.ndarray, i: int) -> tuple[np.ndarray, float]:
    """Means (D,) and the common sd of mu given y_0 .. y_{i-1}."""
    prec = 1 / PRIOR_SD**2 + i / SIGMA**2
    return np.sum(y[:i], axis=0) / SIGMA**2 / prec, float(1 / math.sqrt(prec))


def _exact(y: np.ndarray) -> np.ndarray:
    out = np.full(y.shape[0], np.nan)
    for i in range(L, y.shape[0]):
        m, s = _posterior(y, i)
        out[i] = float(np.sum(stats.norm.logpdf(y[i], m, math.sqrt(SIGMA**2 + s**2))))
    return out


def _lfo(y: np.ndarray, k_threshold: float, seed: int = 0) -> LFOResult:
    rng = np.random.default_rng(seed)

    def refit(i, _previous):
        m, s = _posterior(y, i)
        return rng.normal(m, s, size=(S, D))

    def pointwise_of(draws):
        return np.sum(stats.norm.logpdf(y[None, :, :], draws[:, None, :], SIGMA), axis=2)

    return psis_lfo(pointwise_of, refit, y.shape[0], L, k_threshold=k_threshold)


def _mc_sd(y: np.ndarray, i: int, i_fit: int) -> float:
    """Delta-method sd of the estimate of elpd_i from S draws of p(mu | y_<i_fit) weighted to p(mu | y_<i).

    With exact weights w = p_target / q (E_q w = 1), the self-normalised estimate of pbar = E_t[p(y_i | mu)]
    has variance E_q[w^2 (p - pbar)^2] / S = (E_q[w^2 p^2] - 2 pbar E_q[w^2 p] + pbar^2 E_q[w^2]) / S; each
    expectation is a product over the D coordinates of a 1-D integral, done by quadrature. The log's sd
    is that over pbar. PSIS only truncates the largest weights, which lowers the variance further.
    """
    mq, sq = _posterior(y, i_fit)
    mt, st = _posterior(y, i)
    e = np.ones(4)  # E_t[p], E_q[w^2 p^2], E_q[w^2 p], E_q[w^2]
    for d in range(D):
        mu = np.linspace(mt[d] - 12 * st, mt[d] + 12 * st, 4001)
        q = np.maximum(stats.norm.pdf(mu, mq[d], sq), 1e-300)
        t = stats.norm.pdf(mu, mt[d], st)
        p = stats.norm.pdf(y[i, d], mu, SIGMA)
        w2q = t**2 / q
        e *= [np.trapezoid(t * p, mu), np.trapezoid(w2q * p**2, mu), np.trapezoid(w2q * p, mu),
              np.trapezoid(w2q, mu)]
    pbar = e[0]
    var = max(e[1] - 2 * pbar * e[2] + pbar**2 * e[3], 0.0) / S
    return float(math.sqrt(var) / pbar)


def test_lfo_equals_the_exact_leave_future_out_of_a_conjugate_model():
    y = np.random.default_rng(5).normal(1.3, SIGMA, size=(N, D))
    exact = _exact(y)
    res = _lfo(y, 0.7)
    assert res.refits[0] == L and np.all(np.diff(res.refits) > 0)
    assert 1 < len(res.refits) < (N - L) / 4  # PSIS carried most steps, refits where k rose
    assert np.nanmax(res.pareto_k) <= 0.7 and res.n_bad_k == 0
    assert all(np.isnan(res.pareto_k[i]) for i in res.refits)  # a refit's own term is plain Monte Carlo
    assert np.all(np.isnan(res.pointwise[:L])) and np.all(np.isfinite(res.predicted))
    # error bound: the errors of the terms are correlated (shared draws between refits), so the sd of
    # the sum is at most the sum of the sds (triangle inequality); require 4 such sds
    fits = np.searchsorted(res.refits, np.arange(L, N), side="right") - 1
    sds = np.array([_mc_sd(y, i, res.refits[f]) for i, f in zip(range(L, N), fits)])
    assert abs(res.elpd - np.nansum(exact)) <= 4 * sds.sum(), (res.elpd, np.nansum(exact), sds.sum())
    assert np.all(np.abs(res.predicted - exact[L:]) <= 5 * sds)  # 5 sd each: P < 6e-7 per term, 195 terms


def test_the_difference_of_two_results_and_its_standard_errors():
    rng = np.random.default_rng(6)
    e = rng.standard_normal(N)
    ar = np.convolve(e, np.ones(5) / 5, mode="same")  # a correlated series: tau about 5

    def result(v):
        v = v.copy()
        v[:L] = np.nan
        return LFOResult(pointwise=v, L=L, pareto_k=np.full(N, np.nan), refits=[L])

    a, b = result(-1.0 + ar), result(np.full(N, -1.1))
    d = elpd_difference(a, b)
    diff = a.predicted - b.predicted
    assert d["elpd_diff"] == pytest.approx(np.sum(diff)) and d["n"] == N - L
    assert d["dse_iid"] == pytest.approx(math.sqrt(N - L) * np.std(diff, ddof=1))
    assert d["tau"] > 2 and d["dse"] == pytest.approx(d["dse_iid"] * math.sqrt(d["tau"]))
    other = LFOResult(pointwise=np.zeros(N), L=L + 1, pareto_k=np.zeros(N), refits=[L + 1])
    with pytest.raises(ValueError, match="different samples"):
        elpd_difference(a, other)


def test_bad_arguments_are_named():
    y = np.zeros(20)
    with pytest.raises(ValueError, match="L"):
        psis_lfo(lambda d: np.zeros((d.shape[0], 20)), lambda i, p: np.zeros((10, 1)), 20, 20)
    assert y.size == 20


def test_the_filter_on_a_prefix_is_the_prefix_of_the_filter():
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 4.0, 2.0, fs=100.0), noise=0.02, seed=2)
    lik = EIVLikelihood(data, q=300.0, start=dict(CANONICAL_TRUTH, eps=0.02), input_prior="resonator")
    coords = np.array([[*CANONICAL_TRUTH.values(), 0.02], [0.06, 0.5, 1.1, 0.7, 0.25, 2.8, 0.03]])
    full = lik.pointwise(coords)
    part = lik.first(120)
    assert part.n_samples == 120 and lik.n_samples == data.n_samples  # the original is unchanged
    np.testing.assert_allclose(part.pointwise(coords), full[:, :120], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(part.log_likelihood(coords), full[:, :120].sum(axis=1), rtol=1e-10)
    with pytest.raises(ValueError, match="n"):
        lik.first(data.n_samples + 1)

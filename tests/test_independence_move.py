"""The independence Metropolis--Hastings move (bayes_bw._independence) samples its target.

Target: a correlated 3-d Gaussian N(mu, S). Proposal: a Student t whose
location is off by half a target sd in every coordinate and whose scale is
1.5^2 times the target's covariance -- deliberately not the target, so the
proposal density ratio matters: without it the chain would sample p * q
(per coordinate, for p = N(0, 1) and a Gaussian q = N(0.5, 1.5^2): mean
0.154, variance 0.69; measured with this seed and the ratio left out: means
0.15-0.17 sd off, variances 0.65 of the target's, 15 and 25 standard errors
beyond the truth, so the test fails).

Tolerances: the chain's integrated autocorrelation time tau (per coordinate,
estimated from the chain; a bound on it, 5 for the move alone and 6 mixed
with the ensemble's moves where 3.7 and 4.3 were measured, checks that the
move mixes) gives the effective sample size
N / tau of N = walkers x steps draws; a mean is then within 5 standard errors
sqrt(S_jj tau / N) of mu_j, a variance within 5 sqrt(2 tau / N) S_jj (the
sd of a Gaussian sample variance), a tail probability P(x_j > mu_j + 1.645 sd_j)
= 0.05 within 5 sqrt(0.05 * 0.95 tau / N). Each fails with probability
< 1e-6 for a correct sampler; the seed is fixed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from bayes_bw._independence import IndependenceMove, independence_moves
from bayes_bw._run import default_moves, seeded_ensemble
from bayes_bw.diagnostics import integrated_time

MU = np.array([1.0, -2.0, 0.5])
SD = np.array([1.0, 0.5, 2.0])
CORR = np.array([[1.0, 0.6, -0.3], [0.6, 1.0, 0.2], [-0.3, 0.2, 1.0]])
S = CORR * np.outer(SD, SD)
S_INV = np.linalg.inv(S)


class Gaussian:
    ndim = 3

    def __call__(self, x):
        d = np.atleast_2d(x) - MU
        return -0.5 * np.einsum("ij,jk,ik->i", d, S_INV, d)


def _run(moves, walkers=16, steps=3000, seed=3):
    sampler = seeded_ensemble(walkers, Gaussian(), moves, np.random.SeedSequence(seed))
    p0 = np.random.default_rng(seed).multivariate_normal(MU, S, size=walkers)
    sampler.run_mcmc(p0, steps, progress=False)
    return sampler


def _check(sampler, tau_max, burn=100):
    chain = sampler.get_chain()[burn:]
    tau = integrated_time(chain)
    assert np.all(tau <= tau_max), tau
    x = chain.reshape(-1, 3)
    n = x.shape[0]
    for j in range(3):
        se = np.sqrt(S[j, j] * tau[j] / n)
        assert abs(x[:, j].mean() - MU[j]) < 5 * se, (j, x[:, j].mean(), se)
        var = x[:, j].var(ddof=1)
        assert abs(var - S[j, j]) < 5 * np.sqrt(2 * tau[j] / n) * S[j, j], (j, var)
        tail = np.mean(x[:, j] > MU[j] + 1.645 * SD[j])
        assert abs(tail - 0.05) < 5 * np.sqrt(0.05 * 0.95 * tau[j] / n), (j, tail)
    # the correlations, each within 5 of its rough sd (1 - r^2) sqrt(tau / n)
    r = np.corrcoef(x.T)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        assert abs(r[i, j] - CORR[i, j]) < 5 * (1 - CORR[i, j] ** 2) * np.sqrt(max(tau) / n), (i, j, r[i, j])


def _proposal():
    return MU + 0.5 * SD, 1.5**2 * S


def test_independence_move_alone_samples_the_gaussian_target():
    mean, scale = _proposal()
    sampler = _run([(IndependenceMove(mean, scale), 1.0)])
    acc = np.mean(sampler.acceptance_fraction)
    assert 0.3 < acc < 0.95, acc  # a proposal that misses the target is accepted often, not always
    _check(sampler, 5.0)


def test_independence_move_mixed_with_the_ensemble_moves():
    mean, scale = _proposal()
    moves = independence_moves(mean, scale, default_moves())
    assert [w for _, w in moves] == pytest.approx([0.8, 0.16, 0.04])
    _check(_run(moves), 6.0)


def test_log_density_is_the_multivariate_t():
    mean, scale = _proposal()
    move = IndependenceMove(mean, scale, dof=7.0)
    x = np.random.default_rng(1).standard_normal((5, 3)) * 3
    ref = stats.multivariate_t(loc=mean, shape=scale, df=7.0).logpdf(x)
    np.testing.assert_allclose(move.log_density(x), ref, rtol=1e-12)


def test_rejects_bad_proposals():
    with pytest.raises(ValueError, match="positive definite"):
        IndependenceMove([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match="symmetric"):
        IndependenceMove([0.0, 0.0], [[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"dof must be a finite number > 2, got 2\.0"):
        IndependenceMove([0.0], [[1.0]], dof=2)
    with pytest.raises(ValueError, match=r"scale must be a finite \(2, 2\) matrix"):
        IndependenceMove([0.0, 0.0], [[1.0]])
    with pytest.raises(ValueError, match=r"weight must be in \(0, 1\]"):
        independence_moves([0.0], [[1.0]], default_moves(), weight=0)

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


# -- the pilot (the hysteresis sampler's default moves) ------------------------------------------------------
class Banana:
    """x0 ~ N(0, 1), x1 | x0 ~ N(2 x0^2, 0.1^2), x2 ~ N(0, 1): a curved ridge no Gaussian or t covers."""

    ndim = 3

    def __call__(self, x):
        x = np.atleast_2d(x)
        return -0.5 * (x[:, 0] ** 2 + ((x[:, 1] - 2.0 * x[:, 0] ** 2) / 0.1) ** 2 + x[:, 2] ** 2)


def _pilot(target, u0, seed, steps=None):
    """:func:`run_pilot` as the sampler calls it: the ensemble moves, the pilot's and the judge's seeds."""
    from bayes_bw._independence import PILOT_STEPS, run_pilot

    ss_run, ss_judge = np.random.SeedSequence(seed).spawn(2)
    sampler = seeded_ensemble(u0.shape[0], target, default_moves(), ss_run)
    return run_pilot(sampler, u0, ss_judge, steps=PILOT_STEPS if steps is None else steps)


def test_pilot_fits_the_gaussian_and_its_mixture_samples_it():
    """Started in a narrow ball one unit off the mean, the pilot's t lands on the target (its location
    within 0.3 sd, its sds within 20 %: the pilot's second half holds 1600 draws of tau ~ 10, ESS ~ 160,
    so the sd of a mean is ~ 0.08 sd and of an sd ~ 6 %; both bounds are > 3 of these), is judged good
    (measured k_hat -0.07, efficiency 0.91), and the chain of the mixture from the pilot's last positions
    passes the same checks as the fixed proposal's above, with tau <= 4 (1.9-2.2 measured)."""
    from bayes_bw._independence import K_HAT_MAX, MIN_ESS_FRACTION

    u0 = MU + 1.0 + 0.01 * np.random.default_rng(5).standard_normal((16, 3))
    pilot = _pilot(Gaussian(), u0, 8)
    assert pilot.used and pilot.k_hat < K_HAT_MAX and pilot.ess_fraction >= MIN_ESS_FRACTION
    assert np.all(np.abs(pilot.mean - MU) < 0.3 * SD)
    sd = np.sqrt(np.diag(pilot.scale) * pilot.dof / (pilot.dof - 2))
    assert np.all(np.abs(sd / SD - 1) < 0.2)
    moves = pilot.moves(default_moves())
    assert [type(m).__name__ for m, _ in moves] == ["IndependenceMove", "DEMove", "DESnookerMove"]
    sampler = seeded_ensemble(16, Gaussian(), moves, np.random.SeedSequence(9))
    sampler.run_mcmc(pilot.positions, 3000, progress=False)
    _check(sampler, 4.0)


@pytest.mark.parametrize("case", ["banana", "start far out"])
def test_pilot_keeps_the_ensemble_moves_where_the_t_does_not_fit(case):
    """A curved ridge (over eight seeds k_hat 0.2-20, efficiency 0.014-0.14: k_hat alone would have passed
    two of them, the efficiency bound catches both) and a 20-step pilot from a start 30 sd wide (a proposal
    far wider than the target: efficiency 0.005-0.015): the ensemble moves run alone."""
    rng = np.random.default_rng(11)
    if case == "banana":
        x0 = rng.standard_normal((16, 3))
        x0[:, 1] = 2 * x0[:, 0] ** 2
        pilot = _pilot(Banana(), x0, 3)
    else:
        pilot = _pilot(Gaussian(), MU + 30 * SD * rng.standard_normal((16, 3)), 3, steps=20)
    assert not pilot.used, pilot.describe()
    ensemble = default_moves()
    assert pilot.moves(ensemble) == ensemble


def test_pilot_round_trip_and_untrusted_input():
    from bayes_bw._independence import Pilot

    pilot = _pilot(Gaussian(), MU + 0.1 * np.random.default_rng(2).standard_normal((16, 3)), 4)
    back = Pilot.from_dict(pilot.to_dict(), 3)
    assert back.used == pilot.used and back.k_hat == pilot.k_hat and back.weight == pilot.weight
    np.testing.assert_array_equal(back.mean, pilot.mean)
    np.testing.assert_array_equal(back.scale, pilot.scale)
    good = pilot.to_dict()
    bad = [("not a dict", "not a mapping"), ({**good, "independence": "yes"}, "'independence' must be true or false"),
           ({**good, "mean": [0.0, 1.0]}, r"shapes \(3,\) and \(3, 3\)"),
           ({**good, "scale": [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "positive definite"),
           ({**good, "mean": ["a", 0, 0]}, "numeric arrays"), ({**good, "weight": 1.5}, r"weight must be in \(0, 1\]"),
           ({**good, "dof": "x"}, "must be numbers")]
    for d, match in bad:
        with pytest.raises(ValueError, match="the file's pilot: .*" + match if isinstance(d, dict) else match):
            Pilot.from_dict(d, 3, what="the file's pilot")

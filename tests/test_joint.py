"""Joint posterior of several records (shared theta, one eps per record)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.joint import JointLogPosterior, sample_joint
from bayes_bw.likelihood import LogPosterior

EPS = (0.01, 0.05)


@pytest.fixture(scope="module")
def records():
    # short records (3 cycles) of the canonical truth at two frequencies and two noise levels
    out = []
    for f, eps, seed in ((3.0, EPS[0], 11), (5.0, EPS[1], 12)):
        out.append(synthetic("present", CANONICAL_TRUTH, harmonic(1.0, f, cycles=3), noise=eps, seed=seed,
                             noise_on="z", name=f"h{int(f)}"))
    return out


@pytest.fixture(scope="module")
def joint_lp(records):
    comps = [LogPosterior.from_data(r, "present") for r in records]
    return JointLogPosterior(comps, labels=("a", "b"))


def test_joint_is_sum_of_components(joint_lp):
    # independent truth: each component's log-posterior counts theta's prior
    # once, so the joint equals the sum minus (D - 1) theta priors
    jl = joint_lp
    rng = np.random.default_rng(3)
    theta = np.array([CANONICAL_TRUTH[k] for k in jl.param_names])
    rows = np.column_stack([theta * (1 + 0.02 * rng.standard_normal((5, theta.size))),
                            rng.uniform(0.005, 0.1, (5, 2))])
    got = jl(rows)
    # theta's prior of record d (each record's default prior follows its own units; the joint takes the first's)
    def prior_theta(d):
        c = jl.components[d]
        return c.prior(jl.component_coords(rows, d)) - c.prior.bounds["eps"].logpdf(rows[:, len(jl.param_names) + d])

    want = sum(c(jl.component_coords(rows, d)) for d, c in enumerate(jl.components)) \
        - sum(prior_theta(d) for d in range(1, jl.n_records))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    assert jl.names == (*jl.param_names, "eps_a", "eps_b") and jl.ndim == 8
    assert math.isclose(jl(rows[0]), got[0])


def test_joint_of_one_record_is_the_record(records):
    lp = LogPosterior.from_data(records[0], "present")
    jl = JointLogPosterior([lp])
    rows = np.array([[*CANONICAL_TRUTH.values(), 0.01], [*CANONICAL_TRUTH.values(), 0.03]])
    np.testing.assert_allclose(jl(rows), lp(rows), rtol=1e-13)


def test_joint_support(joint_lp):
    jl = joint_lp
    row = np.array([*CANONICAL_TRUTH.values(), 0.01, 0.05])
    assert np.isfinite(jl(row))
    bad = row.copy()
    bad[-1] = 2.0  # eps_b above its prior bound (1.0)
    assert jl(bad) == -np.inf
    bad = row.copy()
    bad[2] = -1.0  # alpha < 0 violates the physical constraint
    assert jl(bad) == -np.inf
    with pytest.raises(ValueError, match="8 columns"):
        jl(row[:-1])


def test_joint_rejects_bad_components(records):
    a = LogPosterior.from_data(records[0], "present")
    with pytest.raises(ValueError, match="share the model"):
        JointLogPosterior([a, LogPosterior.from_data(records[1], "bw")])
    with pytest.raises(ValueError, match="fixes eps"):
        JointLogPosterior([a, LogPosterior.from_data(records[1], "present", eps=0.05)])
    with pytest.raises(ValueError, match="distinct"):
        JointLogPosterior([a, a], labels=("x", "x"))
    with pytest.raises(TypeError, match="non-empty sequence"):
        sample_joint([], "present")


def test_sample_joint_recovers_each_noise_level(records):
    # Both records share theta; their noise levels differ by 5x. For Eq. 15
    # noise on z alone the Fisher information of eps from N samples is
    # 2N / eps^2, so the posterior sd of eps_d is about eps_d / sqrt(2 N_d)
    # (N = 200 and 120 here: 0.0005 and 0.0032). The posterior mean is within
    # 4 of those sd of the truth (two-sided normal tail 6e-5 per record),
    # plus the Monte Carlo error of a short chain (bounded by sd / sqrt(ESS),
    # ESS >= 20 checked), plus the downward pull of the variance floor
    # sigma0 = 0.06 eps rms(z), under 0.2 % of eps^2 rms(z)^2 / mean(z^2).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample_joint(records, "present", max_steps=600, max_rhat=None, min_ess=None, seed=0)
    df = res.summary()
    for d, (lab, eps) in enumerate(zip(res.labels, EPS)):
        name = f"eps_{lab}"
        n = records[d].n_samples
        sd = eps / math.sqrt(2 * n)
        assert df.loc[name, "ess_bulk"] >= 20
        mc = df.loc[name, "sd"] / math.sqrt(df.loc[name, "ess_bulk"])
        assert abs(df.loc[name, "mean"] - eps) < 4 * sd + 4 * mc, (name, df.loc[name, "mean"], eps)
    ez = res.E_z()
    assert set(ez) == set(res.labels)
    # the pre-burn ran (600 // 10 = 60 steps a round) and is recorded with the run
    assert res.pre_burn.steps_per_round == 60 and res.pre_burn.steps >= 60
    from bayes_bw._arviz import attrs

    assert attrs(res.idata)["pre_burn"]["steps"] == res.pre_burn.steps
    # then the pilot (default moves), recorded with its verdict and the moves it chose
    pilot = attrs(res.idata)["pilot"]
    assert pilot["steps"] == 200 and isinstance(pilot["independence"], bool)
    assert attrs(res.idata)["moves"][0] == ("IndependenceMove:0.8" if pilot["independence"] else "DEMove:0.8")
    ll = res.idata.log_likelihood["z"].values
    assert ll.shape[-1] == sum(r.n_samples for r in records)
    assert res.record_slices[1] == slice(records[0].n_samples, ll.shape[-1])


class _TwoModes:
    """A 2-D target: unit Gaussians at x = -15 and x = +15, the one at -15 ``drop`` log-units lower.

    (Between them the log-density falls to about -112 - drop / 2: for drop < 450 both are local modes.)
    """

    ndim = 2

    def __init__(self, drop: float):
        self.drop = drop

    def __call__(self, u):
        u = np.atleast_2d(u)
        right = -0.5 * ((u[:, 0] - 15) ** 2 + u[:, 1] ** 2)
        left = -0.5 * ((u[:, 0] + 15) ** 2 + u[:, 1] ** 2) - self.drop
        return np.logaddexp(right, left)


def _split_start(n_walkers: int, rng) -> np.ndarray:
    # a quarter of the walkers in the left mode, the rest in the right one
    u = rng.standard_normal((n_walkers, 2))
    u[:, 0] += np.where(np.arange(n_walkers) < n_walkers // 4, -15.0, 15.0)
    return u


def test_stranded_walkers_levels():
    from bayes_bw.diagnostics import stranded_walkers

    lp = np.zeros((10, 4))
    lp[:, 2] = -80.0
    lp[:5, 3] = -500.0  # far below in the first half only: its level (second half) is 0
    bad, spread = stranded_walkers(lp, 50.0)
    assert bad == [2] and spread == 80.0
    assert stranded_walkers(lp, 100.0) == ([], 80.0)


def test_pre_burn_moves_walkers_out_of_a_low_mode():
    # Small Metropolis steps (sd 0.3) never cross between modes 30 sd apart, so walkers
    # started in the mode 200 log-units lower stay there unless the pre-burn re-seeds them.
    # (DE moves would jump along the difference of two walkers in different modes; in the
    # 9-dimensional, curved modes of a joint fit they measurably do not.)
    from emcee.moves import GaussianMove

    from bayes_bw.joint import RESEED_GAP, _pre_burn

    rng = np.random.default_rng(3)
    u0 = _split_start(32, rng)
    target = _TwoModes(drop=200.0)
    u, pre = _pre_burn(target, u0, [GaussianMove(0.09)], np.random.SeedSequence(1), steps=200, gap=RESEED_GAP)
    assert pre.reseeded[0] == 8 and pre.reseeded[-1] == 0
    assert np.all(u[:, 0] > 0)
    assert all(-210 < x < -190 for x in pre.low_levels[0])  # the drop, up to the walkers' spread
    assert "moved 8 walker(s) that stayed" in pre.sentence()
    assert len(np.unique(u[:, 0])) == 32  # the moved walkers are not copies
    # no pre-burn without a gap: the walkers of the low mode stay
    u_none, pre_none = _pre_burn(target, u0, [GaussianMove(0.09)], np.random.SeedSequence(1), steps=200, gap=None)
    assert pre_none.steps == 0 and np.array_equal(u_none, u0)


def test_pre_burn_keeps_modes_of_equal_height():
    # Two modes of equal mass: both are real posterior mass, nothing is re-seeded.
    from emcee.moves import GaussianMove

    from bayes_bw.joint import RESEED_GAP, _pre_burn

    rng = np.random.default_rng(4)
    u0 = _split_start(32, rng)
    u, pre = _pre_burn(_TwoModes(drop=0.0), u0, [GaussianMove(0.09)], np.random.SeedSequence(2), steps=200,
                       gap=RESEED_GAP)
    assert pre.reseeded == [0] and pre.sentence() == ""
    assert np.sum(u[:, 0] < 0) == 8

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
    ll = res.idata.log_likelihood["z"].values
    assert ll.shape[-1] == sum(r.n_samples for r in records)
    assert res.record_slices[1] == slice(records[0].n_samples, ll.shape[-1])

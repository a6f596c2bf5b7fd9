"""Priors and the Eq. 15 log-posterior, checked against independent re-implementations."""

import json
import math
import pickle

import numpy as np
import pytest
from scipy import integrate, stats

from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
from bayes_bw.likelihood import SIGMA0_NOISE_REL, SIGMA0_REL, BoundedPrior, LogPosterior, Prior, default_sigma0

TRUTH = np.array([CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")])


@pytest.fixture(scope="module")
def data():
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=11)


@pytest.fixture(scope="module")
def lp(data):
    return LogPosterior.from_data(data, excitation=data.excitation())


# -- priors -------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["uniform", "loguniform"])
def test_bounded_prior_is_a_normalised_density(kind):
    p = BoundedPrior(0.2, 7.0, kind)
    total, _ = integrate.quad(lambda x: math.exp(float(p.logpdf(x))), 0.2, 7.0)
    assert total == pytest.approx(1.0, rel=1e-9)
    assert p.logpdf(0.19) == -np.inf and p.logpdf(7.01) == -np.inf
    draws = p.sample(np.random.default_rng(0), 20000)
    assert draws.min() >= 0.2 and draws.max() <= 7.0
    # the draws follow the density: KS test against the exact CDF
    cdf = (lambda x: (x - 0.2) / 6.8) if kind == "uniform" else (lambda x: np.log(x / 0.2) / np.log(35.0))
    assert stats.kstest(draws, cdf).pvalue > 1e-3


def test_prior_names_overrides_and_support():
    prior = Prior("present", priors={"n": (1, 6)}, constraints="bouc-wen-stable")
    assert prior.names == ("c", "m", "alpha", "beta", "gamma", "n", "eps")
    assert prior.bounds["n"].low == 1.0 and prior.bounds["n"].high == 6.0
    assert prior.bounds["eps"].kind == "loguniform"
    inside = np.r_[TRUTH, 0.05]
    outside_n = inside.copy()
    outside_n[5] = 6.5
    bad_constraint = inside.copy()
    bad_constraint[3], bad_constraint[4] = 0.1, -0.3  # beta + gamma < 0
    lp = prior(np.array([inside, outside_n, bad_constraint]))
    assert np.isfinite(lp[0]) and lp[1] == -np.inf and lp[2] == -np.inf
    # with no constraints, or the default "bounded" set (alpha > 0 only), the last point is allowed
    assert np.isfinite(Prior("present", constraints=None)(bad_constraint[None])[0])
    assert np.isfinite(Prior("present", priors={"n": (1, 6)})(bad_constraint[None])[0])
    # a fixed eps removes the coordinate
    assert Prior("present", eps=0.05).names == ("c", "m", "alpha", "beta", "gamma", "n")


def test_prior_density_value():
    prior = Prior("bw", priors={"alpha": (0, 2), "beta": (-1, 1), "gamma": (-1, 1), "n": (1, 5)})
    x = np.array([[1.0, 0.5, 0.1, 2.0, 0.05]])
    expected = -np.log(2) - np.log(2) - np.log(2) - np.log(4) + (-np.log(0.05) - np.log(np.log(1.0 / 1e-3)))
    assert prior(x)[0] == pytest.approx(expected, rel=1e-12)


def test_prior_draws_respect_constraints():
    prior = Prior("present", constraints="bouc-wen-stable")
    draws = prior.sample(np.random.default_rng(1), 500)
    assert draws.shape == (500, 7)
    assert np.all(draws[:, 3] + draws[:, 4] > 0)
    assert np.all(np.isfinite(prior(draws)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(priors={"n": (6, 1)}), "low < high"),
        (dict(priors={"n": (3, 3)}), "low < high"),
        (dict(priors={"m": (0, 1)}), "low > 0"),
        (dict(priors={"zeta": (0, 1)}), "unknown parameter 'zeta'"),
        (dict(priors={"eps": (0.0, 0.5, "loguniform")}), "low > 0"),
        (dict(eps=0.0), r"eps must be in \(0, 10\]"),
        (dict(eps=-0.05), r"eps must be in \(0, 10\]"),
        (dict(constraints=["beta>gamma"]), "unknown constraint"),
    ],
)
def test_bad_prior_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Prior("present", **kwargs)


def test_physical_constraints_exist_for_every_model():
    from bayes_bw.likelihood import CONSTRAINTS

    assert "beta+gamma>0" in CONSTRAINTS
    # every model has alpha, beta and gamma: the named sets never refer to a missing one
    assert Prior("bw", constraints="bouc-wen-stable").constraints == ("alpha>0", "beta+gamma>0")
    assert Prior("bw", constraints="physical").constraints == ("alpha>0", "beta+gamma>0")  # the older name
    assert Prior("bw").constraints == ("alpha>0",)  # default "bounded"
    assert Prior("bw", constraints="none").constraints == ()


# -- log-posterior ------------------------------------------------------------
def _naive_log_posterior(lp, row):
    """The Eq. 15 log-posterior written out sample by sample with scipy."""
    model = GeneralizedBoucWen()
    theta = dict(zip(model.param_names, row[:6]))
    eps = row[6]
    # the default box of the model in the record's units: alpha in z/x, c in z/x^m, beta and gamma in 1/(x z^(n-1))
    xs, zs = np.sqrt(np.mean(lp.excitation.x**2)), np.sqrt(np.mean(lp.z**2))
    unit = {"alpha": zs / xs, "c": zs / xs ** theta["m"], "beta": 1 / (xs * zs ** (theta["n"] - 1)),
            "gamma": 1 / (xs * zs ** (theta["n"] - 1))}
    prior = 0.0
    for name, val in zip(lp.names, row):
        b = lp.prior.bounds[name]
        lo, hi = b.low * unit.get(name, 1.0), b.high * unit.get(name, 1.0)
        if not lo <= val <= hi:
            return -np.inf
        prior += -np.log(val) - np.log(np.log(hi / lo)) if b.kind == "loguniform" else -np.log(hi - lo)
    if theta["alpha"] <= 0:  # the default constraints, "bounded"
        return -np.inf
    z = model.simulate(theta, lp.excitation).z
    total = prior
    for zk, obs in zip(z, lp.z):
        total += stats.norm.logpdf(obs, loc=zk, scale=math.sqrt(max(eps**2 * zk**2, lp.sigma0**2)))
    return total


def test_log_posterior_matches_naive_implementation(lp):
    rng = np.random.default_rng(2)
    rows = np.r_[TRUTH, 0.05] * (1 + 0.02 * rng.standard_normal((5, 7)))
    vec = lp(rows)
    for r, v in zip(rows, vec):
        assert v == pytest.approx(_naive_log_posterior(lp, r), rel=1e-10, abs=1e-8)
    # a single row gives a float, and agrees with the batch
    assert isinstance(lp(rows[0]), float)
    assert lp(rows[0]) == pytest.approx(vec[0], rel=1e-12)


def test_describe_states_the_variance_the_code_uses(lp):
    """describe()'s formula is the one the naive implementation above checks: the floor replaces
    eps^2 z^2 where that is smaller, it is not added to it."""
    d = lp.describe()
    assert json.loads(json.dumps(d)) == d
    assert (d["name"], d["noise"], d["eps"]) == ("conditional", "eq15", "sampled")
    assert d["formula"] == "z~_k ~ N(z_k(theta), max(eps^2 z_k^2, sigma0^2))"
    assert d["sigma0"] == lp.sigma0
    eps = 0.05
    zs = np.array([0.0, 0.5 * lp.sigma0 / eps, 10 * lp.sigma0 / eps])
    np.testing.assert_array_equal(lp.variance(zs, eps)[0], [lp.sigma0**2, lp.sigma0**2, (eps * zs[2]) ** 2])


def test_conditional_likelihood_implements_the_interface(lp):
    from bayes_bw.likelihood import Likelihood

    assert isinstance(lp, Likelihood) and lp.name == "conditional"
    rows = np.array([np.r_[TRUTH, 0.05], np.r_[TRUTH * 1.01, 0.04]])
    np.testing.assert_array_equal(lp.pointwise(rows), lp.log_likelihood_pointwise(rows))
    np.testing.assert_allclose(lp.log_likelihood(rows), lp.pointwise(rows).sum(axis=1), rtol=1e-14)
    # the fingerprint identifies the problem: the same floor gives the same one, another floor another
    assert lp.with_sigma0(lp.sigma0).fingerprint() == lp.fingerprint()
    assert lp.with_sigma0(2 * lp.sigma0).fingerprint()["sigma0"] == 2 * lp.sigma0
    assert lp.with_sigma0(2 * lp.sigma0).fingerprint()["data_sha256"] == lp.fingerprint()["data_sha256"]


def test_pointwise_log_likelihood_sums_to_total(lp):
    rows = np.array([np.r_[TRUTH, 0.05], np.r_[TRUTH * 1.01, 0.04]])
    pw = lp.log_likelihood_pointwise(rows)
    assert pw.shape == (2, lp.n_samples)
    np.testing.assert_allclose(pw.sum(axis=1) + lp.prior(rows), lp(rows), rtol=1e-12)


def test_default_sigma0_is_relative_to_rms_z_and_noise(data, lp):
    rms = np.sqrt(np.mean(data.z**2))
    assert lp.sigma0 == pytest.approx(SIGMA0_REL * rms, rel=1e-12)
    assert default_sigma0(data.z, 0.01) == pytest.approx(SIGMA0_NOISE_REL * 0.01 * rms, rel=1e-12)
    # the two rules agree at 5 %
    assert default_sigma0(data.z, 0.05) == pytest.approx(default_sigma0(data.z), rel=1e-12)
    # a fixed eps sets the floor
    fixed = LogPosterior.from_data(data, eps=0.02, excitation=lp.excitation)
    assert fixed.sigma0 == pytest.approx(SIGMA0_NOISE_REL * 0.02 * rms, rel=1e-12)


def test_outside_support_and_blowups_give_minus_inf_never_nan(data):
    lp = LogPosterior.from_data(data, constraints=None, priors={"beta": (-20, 20), "gamma": (-20, 20)})
    blow = np.r_[1e-3, 0.6, 10.0, -10.0, -10.0, 10.0, 0.05]  # softening without bound: the state blows up
    assert not np.all(np.isfinite(lp.simulate(blow[None])))
    out = np.r_[TRUTH, 2.0]  # eps outside its prior
    vals = lp(np.array([np.r_[TRUTH, 0.05], blow, out]))
    assert np.isfinite(vals[0])
    assert vals[1] == -np.inf and vals[2] == -np.inf
    assert not np.any(np.isnan(vals))


def test_fixed_eps(data):
    lp_fixed = LogPosterior.from_data(data, eps=0.05, excitation=data.excitation())
    lp_free = LogPosterior.from_data(data, excitation=data.excitation())
    assert lp_fixed.ndim == 6
    expected = lp_free(np.r_[TRUTH, 0.05]) - lp_free.prior(np.r_[TRUTH, 0.05])[0] + lp_fixed.prior(TRUTH)[0]
    assert lp_fixed(TRUTH) == pytest.approx(expected, rel=1e-12)


def test_log_posterior_pickles(lp):
    rows = np.r_[TRUTH, 0.05][None] * np.array([[1.0], [1.01]])
    clone = pickle.loads(pickle.dumps(lp))
    np.testing.assert_array_equal(clone(rows), lp(rows))


def test_predictive_noise_follows_eq15(lp):
    """Predictive draws at one point: standardised residuals are standard normal."""
    row = np.r_[TRUTH, 0.05]
    zs = lp.simulate(row[None])[0]
    draws = lp.predictive(np.repeat(row[None], 200, axis=0), np.random.default_rng(3))
    u = ((draws - zs) / np.sqrt(np.maximum((0.05 * zs) ** 2, lp.sigma0**2))).ravel()
    # 133400 N(0,1) values: mean within 5 sd (5 / sqrt(133400) = 0.014), variance within 5 sd of 1
    assert abs(u.mean()) < 5 / math.sqrt(u.size)
    assert abs(u.var() - 1) < 5 * math.sqrt(2 / u.size)


def test_nan_in_data_raises(data):
    from bayes_bw.likelihood import as_dataset

    bad = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=11)
    bad.z = bad.z.copy()
    bad.z[10] = np.nan
    with pytest.raises(ValueError, match=r"data\.z has 1 non-finite"):
        as_dataset(bad)
    with pytest.raises(ValueError, match="non-finite"):
        LogPosterior.from_data(bad)


@pytest.mark.parametrize("sigma0", [0.0, -1e-3])
def test_bad_sigma0_raises(data, sigma0):
    with pytest.raises(ValueError, match="sigma0 must be > 0"):
        LogPosterior.from_data(data, sigma0=sigma0)


def test_joint_prior_is_the_sum_of_the_coordinates_logpdf():
    """Prior.__call__ (constants summed once) against the per-coordinate BoundedPrior.logpdf, inside and
    outside the box and the constraints, with uniform and log-uniform coordinates."""
    from bayes_bw.likelihood import Prior
    from bayes_bw.likelihood.noise import noise_model

    rng = np.random.default_rng(0)
    prior = Prior("present", priors={"c": (1e-3, 1.0, "loguniform")}, noise=noise_model("mixed", np.ones(10)))
    x = prior.sample(rng, 500)
    x[:20] *= rng.uniform(-3, 3, (20, x.shape[1]))  # many outside the box or the constraints
    ref = np.sum([bp.logpdf(x[:, i]) for i, bp in enumerate(prior.bounds.values())], axis=0)
    ref[~prior.in_support(x)] = -np.inf
    got = prior(x)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
    assert np.sum(~np.isfinite(got)) >= 10
    np.testing.assert_allclose(got[np.isfinite(got)], ref[np.isfinite(ref)], rtol=0, atol=1e-13)

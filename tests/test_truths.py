"""Value tests against independent truth for the numbers a regression could silently change.

Each test computes its truth another way (a closed form, a direct implementation, a Monte Carlo
experiment) and is chosen where the deliberate bugs of ``benchmarks/mutation_check.py`` make a
difference (e.g. the burn-in at a tau where 2 tau and 1 tau differ; a non-default HDI level).
"""

from __future__ import annotations

import math
import warnings

import emcee
import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.diagnostics import arrival, check_convergence, kept_part
from bayes_bw.estimate._lsq import _covariance
from bayes_bw.estimate.equation_error import EquationError
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.models import get_model
from bayes_bw.plots import loop_plot
from bayes_bw.sampler import sample


def _ar1(rng, n_steps, n_walkers, phis, offsets=None):
    """AR(1) walkers x_t = phi x_(t-1) + sqrt(1 - phi^2) e_t (unit variance), one coordinate per phi.

    The integrated autocorrelation time of an AR(1) is (1 + phi) / (1 - phi).
    """
    phis = np.asarray(phis, dtype=float)
    x = np.empty((n_steps, n_walkers, phis.size))
    x[0] = rng.standard_normal((n_walkers, phis.size))
    e = rng.standard_normal((n_steps, n_walkers, phis.size)) * np.sqrt(1 - phis**2)
    for t in range(1, n_steps):
        x[t] = phis * x[t - 1] + e[t]
    if offsets is not None:
        x = x + offsets
    return x


def _tau(chain):
    """emcee's integrated autocorrelation time (c = 5, no length check): the definition the package uses."""
    return emcee.autocorr.integrated_time(chain, c=5, tol=0, quiet=True)


@pytest.fixture(scope="module")
def short():
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return sample(data, start=CANONICAL_TRUTH, seed=3, max_steps=300, progress=False, log_likelihood=False)


# -- burn-in and thinning ------------------------------------------------------------------------------------
def test_burn_in_is_two_tau_and_thinning_half_the_kept_tau():
    """AR(1) with phi = 0.9: tau = 19, so 2 tau = 38 and 1 tau = 19 steps differ by far more than tau's error."""
    rng = np.random.default_rng(0)
    chain = _ar1(rng, 2000, 32, [0.9])
    tau_all = _tau(chain)
    assert 15 < tau_all[0] < 23  # (1 + 0.9) / (1 - 0.9) = 19: the estimator is near the truth
    burn, tau_kept, thin = kept_part(chain, tau_all, arrival=0)
    assert burn == math.ceil(2 * tau_all[0])
    np.testing.assert_allclose(tau_kept, _tau(chain[burn:]), rtol=1e-12)
    assert thin == int(tau_kept[0] / 2)
    # a late walker extends the burn-in to its arrival, capped at half the chain
    assert kept_part(chain, tau_all, arrival=500)[0] == 500
    assert kept_part(chain, tau_all, arrival=1500)[0] == 1000


def test_the_sampler_burn_in_and_thinning_recomputed(short):
    """burn = max(ceil(2 tau), the step the last walker reaches the bulk), at most half the chain; recomputed
    here from the chain and its log-probabilities (in a short run the arrival often decides; the 2-tau part
    is checked where it decides, above)."""
    lp = short.log_prob
    bulk = lp >= np.median(lp[lp.shape[0] // 2:])
    first = np.where(bulk.any(axis=0), np.argmax(bulk, axis=0), lp.shape[0])
    tau = _tau(short.chain)
    expected = min(short.n_steps // 2, max(math.ceil(2 * np.max(tau)), int(first.max())))
    assert short.burn == expected
    kept_tau = _tau(short.chain[expected:])
    assert short.thin == max(1, int(np.max(kept_tau) / 2))


# -- the stopping rule -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_speeds():
    """tau = 1 (phi = 0) and tau = 39 (phi = 0.95; estimated ~26 from 1000 steps) in one chain."""
    chain = _ar1(np.random.default_rng(1), 1000, 32, [0.0, 0.95])
    return chain, _tau(chain)


def test_stopping_rule_uses_the_largest_tau(two_speeds):
    chain, tau = two_speeds
    assert tau[0] < 2 and 20 < tau[1] < 50
    # 1000 steps are > 10 tau of both coordinates, but > 50 tau of the fast one only
    assert check_convergence(chain, tau, n_tau=10, tau_rtol=0.05, max_rhat=None, min_ess=None)[0]
    assert not check_convergence(chain, tau, n_tau=50, tau_rtol=0.05, max_rhat=None, min_ess=None)[0]


def test_stopping_rule_needs_tau_settled(two_speeds):
    chain, tau = two_speeds
    assert not check_convergence(chain, 0.5 * tau, n_tau=10, tau_rtol=0.05, max_rhat=None, min_ess=None)[0]
    assert check_convergence(chain, 0.97 * tau, n_tau=10, tau_rtol=0.05, max_rhat=None, min_ess=None)[0]


def test_stopping_rule_needs_every_r_hat():
    """Coordinate 1's walkers sit at offsets of +-0.5 sd: its R-hat is far above 1.01, coordinate 0's is ~1."""
    rng = np.random.default_rng(2)
    offsets = np.zeros((32, 2))
    offsets[:, 1] = np.where(np.arange(32) % 2, 0.5, -0.5)
    chain = _ar1(rng, 1000, 32, [0.0, 0.0], offsets)
    tau = _tau(chain)
    assert not check_convergence(chain, tau, n_tau=10, tau_rtol=0.05, max_rhat=1.01, min_ess=None)[0]
    assert check_convergence(chain[:, :, :1], tau[:1], n_tau=10, tau_rtol=0.05, max_rhat=1.01, min_ess=None)[0]


def test_stopping_rule_needs_every_walker_in_the_bulk_by_half_way():
    rng = np.random.default_rng(3)
    chain = _ar1(rng, 1000, 32, [0.0])
    tau = _tau(chain)
    log_prob = -0.5 * chain[:, :, 0] ** 2
    late = log_prob.copy()
    late[:700, 5] = -50.0  # walker 5 reaches the bulk at step 700 > 1000 / 2
    assert arrival(late) >= 700
    assert check_convergence(chain, tau, 10, 0.05, None, None, log_prob=log_prob)[0]
    assert not check_convergence(chain, tau, 10, 0.05, None, None, log_prob=late)[0]


# -- the summary at a non-default level -------------------------------------------------------------------------
def _direct_hdi(x: np.ndarray, prob: float) -> tuple[float, float]:
    """The shortest interval holding floor(prob n) + 1 of the sorted draws."""
    x = np.sort(x)
    k = int(math.floor(prob * x.size))
    widths = x[k:] - x[: x.size - k]
    i = int(np.argmin(widths))
    return float(x[i]), float(x[i + k])


@pytest.mark.parametrize("prob", [0.5, 0.99])
def test_summary_hdi_at_a_non_default_level(short, prob):
    df = short.summary(hdi_prob=prob)
    flat = short.flat_samples()
    for j, name in enumerate(short.names):
        lo, hi = _direct_hdi(flat[:, j], prob)
        assert df.loc[name, "hdi_low"] == pytest.approx(lo, rel=1e-12)
        assert df.loc[name, "hdi_high"] == pytest.approx(hi, rel=1e-12)
    d = short.summary_dict(hdi_prob=prob)
    assert d["hdi_prob"] == prob
    assert d["params"]["c"]["hdi_low"] == df.loc["c", "hdi_low"]


# -- the Jacobian covariance ------------------------------------------------------------------------------------
def test_covariance_is_s2_inverse_normal_matrix_and_matches_monte_carlo():
    """Linear least squares y = A b + e, e ~ N(0, 0.3^2): cov(b_hat) = sigma^2 (A^T A)^-1 exactly.

    Closed form: ``_covariance(A, r)`` must equal ``s^2 (A^T A)^-1``, ``s^2 = r.r / (K - k)``.
    Monte Carlo: over R = 400 replicates the mean reported variance estimates sigma^2 (A^T A)^-1_jj
    with relative sd sqrt(2 / (R (K - k))) < 0.5 %, and the empirical variance of b_hat has relative
    sd sqrt(2 / R) = 7.1 %; their ratio must be 1 within 4 x 7.1 % = 0.28. The negative control (the
    covariance x 1.5) is outside that band, so the band can tell.
    """
    rng = np.random.default_rng(5)
    K, k, sigma, R = 200, 3, 0.3, 400
    t = np.linspace(0, 1, K)
    A = np.column_stack([np.ones(K), t, np.sin(6 * t)])
    b = np.array([1.0, -2.0, 0.5])
    est, reported = [], []
    for _ in range(R):
        y = A @ b + sigma * rng.standard_normal(K)
        bh = np.linalg.lstsq(A, y, rcond=None)[0]
        r = A @ bh - y
        cov = _covariance(A, r)
        if not reported:
            np.testing.assert_allclose(cov, (r @ r) / (K - k) * np.linalg.inv(A.T @ A), rtol=1e-9)
        est.append(bh)
        reported.append(np.diag(cov))
    ratio = np.var(est, axis=0, ddof=1) / np.mean(reported, axis=0)
    band = 4 * math.sqrt(2 / R)
    assert np.all(np.abs(ratio - 1) < band), ratio
    assert np.all(np.abs(ratio / 1.5 - 1) > band)  # negative control: a covariance 1.5 x too large is caught


# -- the loop plot's band, read back from the figure ------------------------------------------------------------
def test_loop_plot_draws_the_90_percent_predictive_band(short):
    fig = loop_plot(short)
    ax = fig.axes[0]
    ys = np.concatenate([p.vertices[:, 1] for c in ax.collections for p in c.get_paths()])
    pred = short.predictive(n_draws=400, seed=0)  # the draws loop_plot uses by default
    q05, q95 = np.quantile(pred, [0.05, 0.95], axis=0)
    plotted = np.unique(np.round(ys, 12))
    assert np.array_equal(plotted, np.unique(np.round(np.r_[q05, q95], 12)))
    # and it is a 90 % band: 90 % of the draws at each sample lie inside it (400 draws: to 1/400)
    inside = np.mean((pred >= q05) & (pred <= q95), axis=0)
    assert np.all(np.abs(inside - 0.9) <= 2 / 400 + 1e-12)


# -- the stage-1 regressor I1 against its closed form -----------------------------------------------------------
@pytest.mark.parametrize("model", ["present", "coupled"])
@pytest.mark.parametrize("form", ["integral", "derivative"])
def test_stage1_damping_regressor_is_the_closed_form(model, form):
    """x = A sin(w t): D = |xdot|^m sgn(xdot) = |A w cos(w t)|^m sgn(cos(w t)); I1 = D(t_k+1) - D(t_k)
    (integral form), or dD/dt = m |xdot|^(m - 1) xddot with xddot = -A w^2 sin(w t) (derivative form)."""
    A, f, m = 1.3, 3.0, 0.6
    exc = harmonic(A, f)
    w = 2 * np.pi * f
    data = synthetic(model, CANONICAL_TRUTH, exc, noise=0.0)
    ee = EquationError(get_model(model), exc, data.z, form=form)
    col = ee.regressors(m, 3.0)[:, 0]
    v = A * w * np.cos(w * exc.t)
    D = np.abs(v) ** m * np.sign(v)
    if form == "integral":
        expected = np.diff(D)
    else:
        expected = (m * np.abs(v) ** (m - 1) * (-A * w**2 * np.sin(w * exc.t)))[ee.rows]
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(col, expected, rtol=0, atol=1e-9 * scale)


# -- the start of eps and the variance floor ---------------------------------------------------------------------
def test_noise_start_is_the_moment_estimate():
    """eps starts at sqrt(sum((z - z_hat)^2 - sigma0^2) / sum z_hat^2) at the centre, sd eps / sqrt(2 N):
    the mean of 32 walkers is within 4 sd / sqrt(32) of it."""
    from bayes_bw.likelihood import LogPosterior
    from bayes_bw.sampler import initial_positions

    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=8)
    lp = LogPosterior.from_data(data, "present", excitation=harmonic(1.0, 3.0))
    theta = np.array([CANONICAL_TRUTH[k] for k in lp.model.param_names])
    zs = lp.model.simulate_batch(theta[None, :], lp.excitation)[0]
    e_hat = math.sqrt(np.sum((data.z - zs) ** 2 - lp.sigma0**2) / np.sum(zs**2))
    assert 0.04 < e_hat < 0.06
    pos, source = initial_positions(lp, CANONICAL_TRUTH, 32, np.random.default_rng(0))
    e_sd = e_hat / math.sqrt(2 * data.n_samples)
    assert source == "point" and abs(pos[:, -1].mean() - e_hat) < 4 * e_sd / math.sqrt(32)


def test_default_floor_scales_with_the_noise_level():
    from bayes_bw.likelihood import default_sigma0

    z = np.sin(np.linspace(0, 20, 500))
    rms = math.sqrt(np.mean(z**2))
    for eps in (0.01, 0.05, 0.1):
        assert default_sigma0(z, eps) == pytest.approx(0.06 * eps * rms, rel=1e-12)


def test_checks_fall_on_every_multiple_of_check_every():
    """A check at every multiple of check_every (so a resumed run checks where an uninterrupted one does),
    and at max_steps."""
    from bayes_bw.diagnostics import StoppingRule

    rule = StoppingRule(max_steps=450, check_every=100)
    it, seen = 0, []
    while it < rule.max_steps:
        it = rule.next_check(it)
        seen.append(it)
    assert seen == [100, 200, 300, 400, 450]
    assert [rule.next_check(i) for i in (0, 99, 100, 101, 399, 400)] == [100, 100, 200, 200, 400, 450]

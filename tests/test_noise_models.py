"""The noise models (eq15, additive, mixed): the likelihood, the compiled reduction, the stage-3 weights
and the posterior under the noise the record really has."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.data import Dataset
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.likelihood import LogPosterior, Prior
from bayes_bw.likelihood.noise import AdditiveNoise, Eq15Noise, MixedNoise, noise_model
from bayes_bw.models import _kernels
from bayes_bw.models.hysteresis import _stick_length

NAMES6 = ("c", "m", "alpha", "beta", "gamma", "n")
TRUTH = np.array([CANONICAL_TRUTH[k] for k in NAMES6])
#: Additive noise sd of the test records, as a fraction of the rms of the noise-free z.
SIGMA_REL = 0.05


def additive_record(seed: int) -> tuple[Dataset, float]:
    """The canonical record with additive Gaussian noise of fixed sd on z (x noise-free); (data, sigma)."""
    clean = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.0, seed=0)
    sigma = SIGMA_REL * float(np.sqrt(np.mean(clean.z**2)))
    z = clean.z + sigma * np.random.default_rng(seed).standard_normal(clean.z.size)
    return Dataset(t=clean.t, x=clean.x, z=z, name=f"additive_{seed}"), sigma


@pytest.fixture(scope="module")
def eq15_data():
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=0, noise_on="z")


def test_variances_are_the_stated_formulas(eq15_data):
    zs = np.array([[0.0, 0.5, -2.0]])
    e15, add, mix = Eq15Noise(0.01), AdditiveNoise(1.0), MixedNoise(1.0)
    np.testing.assert_allclose(e15.variance(zs, 0.1)[0], [1e-4, 0.0025, 0.04], rtol=1e-15)
    np.testing.assert_array_equal(add.variance(zs, 0.3)[0], [0.09, 0.09, 0.09])
    np.testing.assert_allclose(mix.variance(zs, np.array([[0.1, 0.3]]))[0], [0.09, 0.0925, 0.13], rtol=1e-15)
    for nm, formula in ((e15, "max(eps^2 z_k^2, sigma0^2)"), (add, "sigma^2"), (mix, "eps^2 z_k^2 + sigma^2")):
        assert nm.formula() == f"z~_k ~ N(z_k(theta), {formula})"
    # the coordinates come from the noise model; sigma's prior follows the scale of z
    for name, names in (("eq15", ("eps",)), ("additive", ("sigma",)), ("mixed", ("eps", "sigma"))):
        lp = LogPosterior.from_data(eq15_data, noise=name)
        assert lp.names == NAMES6 + names and lp.describe()["noise"] == name
        assert lp.fingerprint()["noise"] == name
    rms = float(np.sqrt(np.mean(eq15_data.z**2)))
    b = Prior("present", noise=noise_model("additive", eq15_data.z)).bounds["sigma"]
    assert b.kind == "loguniform" and (b.low, b.high) == pytest.approx((1e-4 * rms, rms), rel=1e-12)
    with pytest.raises(ValueError, match="has no eps"):
        Prior("present", eps=0.05, noise=noise_model("additive", eq15_data.z))
    with pytest.raises(ValueError, match="noise must be one of"):
        noise_model("gaussian", eq15_data.z)


@pytest.mark.parametrize("name", ["eq15", "additive", "mixed"])
def test_compiled_log_likelihood_equals_the_numpy_sum(eq15_data, name):
    """The kernel's reduction against the pointwise numpy density (independent code), rows inside and
    blowing up. Agreement to 1e-12 relative: both sum ~400 terms of magnitude <~ 10 in float64."""
    lp = LogPosterior.from_data(eq15_data, noise=name)
    rng = np.random.default_rng(3)
    rms = float(np.sqrt(np.mean(eq15_data.z**2)))
    extra = {"eq15": [0.05], "additive": [0.05 * rms], "mixed": [0.05, 0.01 * rms]}[name]
    rows = np.tile(np.r_[TRUTH, extra], (13, 1))
    rows[:, :6] *= 1 + 0.02 * rng.standard_normal((13, 6))
    rows[-1, :6] = [1e-3, 0.6, 10.0, -10.0, -10.0, 10.0]  # softening without bound: the state blows up
    fast = lp.log_likelihood(rows)
    slow = lp.pointwise(rows).sum(axis=1)
    np.testing.assert_allclose(fast[:-1], slow[:-1], rtol=1e-12)
    assert fast[-1] == slow[-1] == -np.inf


def test_rows_on_different_grids_equal_their_own_grid(eq15_data):
    """loglik_batch gives each row its own substeps (the amplitude-aware rule): a batch mixing rows that need
    different grids equals, row by row and bit for bit, the batch of those rows alone on their grid."""
    lp = LogPosterior.from_data(eq15_data)
    th = np.tile(TRUTH, (6, 1))
    th[3:, 2:5] *= 40.0  # a 40 times stiffer loop bends on a 40 times shorter stick: more substeps
    s_rows = lp.excitation.substeps_for(_stick_length(th[:, 2:]))
    assert s_rows[0] == s_rows[2] < s_rows[3] == s_rows[5]
    pars = np.column_stack([np.full(6, 0.05), np.zeros(6)])
    args = (lp.excitation, lp.z, _kernels.NOISE_EQ15)
    mixed = lp.model.loglik_batch(th, *args, pars, lp.sigma0)
    for rows in (slice(0, 3), slice(3, 6)):
        alone = lp.model.loglik_batch(th[rows], *args, pars[rows], lp.sigma0, substeps=int(s_rows[rows][0]))
        np.testing.assert_array_equal(mixed[rows], alone)


def _z_scores(res, sd=None):
    se = np.sqrt(np.diag(res.cov)) if sd is None else sd
    return (res.params.to_array() - TRUTH) / se


def test_stage3_weights_follow_the_noise_model():
    """Additive record (sd 5 % of rms z, x noise-free), seeds 0 and 1.

    The unweighted fit (noise="additive") is the maximum-likelihood estimate under this noise and its
    Jacobian covariance is valid: every parameter within 4 of its standard errors (P(|N(0,1)| > 4) =
    6.3e-5, 12 checks: < 1e-3 false alarms). The Eq. 15 weights (noise="eq15") put weight 1/|z| on the
    samples next to the zero crossings, where additive noise swamps z: measured 6.2 (seed 0) and 21.9
    (seed 1) of the additive standard errors off in the worst parameter; > 4 is required on each seed.
    """
    for seed in (0, 1):
        data, _ = additive_record(seed)
        add = estimate(data, noise="additive")
        assert add.converged and add.start["weights"] == "none"
        z_add = _z_scores(add)
        assert np.all(np.abs(z_add) < 4), z_add
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            rel = estimate(data, noise="eq15")
        assert rel.start["weights"] == "relative"
        off = _z_scores(rel, sd=np.sqrt(np.diag(add.cov)))
        assert np.max(np.abs(off)) > 4, off


def test_on_an_eq15_record_the_relative_weights_are_the_efficient_ones(eq15_data):
    """The reverse case: the Eq. 15 record. Both fits are consistent (within 4 standard errors of their
    own, as above); the relative weights (the likelihood's) give the smaller standard errors (measured: the
    unweighted ones 1.2--3.2 times larger, parameter by parameter)."""
    rel = estimate(eq15_data, noise="eq15")
    add = estimate(eq15_data, noise="additive")
    assert np.all(np.abs(_z_scores(rel)) < 4) and np.all(np.abs(_z_scores(add)) < 4)
    se_rel, se_add = np.sqrt(np.diag(rel.cov)), np.sqrt(np.diag(add.cov))
    assert np.all(se_add > se_rel)
    # the mixed weights (1 / sqrt(s^2 + e^2 z^2), regressed from the residuals) fit it as well
    mix = estimate(eq15_data, noise="mixed")
    assert mix.start["weights"] == "mixed" and "mixed weights" in mix.stages[-1]["stage"]
    assert np.all(np.abs(_z_scores(mix)) < 4)


def test_additive_posterior_covers_on_an_additive_record(tmp_path):
    """The posterior under noise="additive" on the additive record (seed 0): every theta coordinate and
    sigma within 4 posterior sd of the truth (a calibrated posterior misses that by chance with
    probability 6.3e-5 per coordinate, 7 coordinates: < 5e-4). About 20 s of sampling (idle machine)."""
    from bayes_bw.sampler import sample

    data, sigma = additive_record(0)
    res = sample(data, noise="additive", seed=0, progress=False, max_steps=6000, min_ess=400.0)
    assert res.converged, res.message
    assert res.names == NAMES6 + ("sigma",)
    flat = res.flat_samples()
    z = (flat.mean(axis=0) - np.r_[TRUTH, sigma]) / flat.std(axis=0)
    assert np.all(np.abs(z) < 4), z
    assert res.log_posterior.describe()["formula"] == "z~_k ~ N(z_k(theta), sigma^2)"
    # the report of the run states that formula and draws the residuals against |z|
    from bayes_bw.report import write_report

    res.save(tmp_path / "run", plots=False)
    text = " ".join(write_report(tmp_path / "run", data=data).read_text().split())
    assert "z~_k ~ N(z_k(theta), sigma^2)" in text and "noise model additive" in text
    assert "residuals against |z|" in text and "the variance floor" not in text


def test_warmup_forgets_an_unknown_initial_state():
    """A record whose hysteretic state starts at z0 = 0.5 (noise-free x, 1 % Eq. 15 noise on z), fitted at
    the true theta with the default z0 = 0. Without a warm-up the first loading branch is simulated from
    the wrong state and the log-likelihood falls far below that of the true z0. The two simulations
    approach each other by a factor of about 24 per cycle (measured: max |dz| / rms z = 0.69, 0.026,
    1.1e-3, 4.7e-5, 2.0e-6 in cycles 1--5), so with four cycles (4/3 s) of warm-up the counted samples
    differ by <= 2.0e-6 rms z: against a noise sd of ~1 % of |z| that moves the log-likelihood by about
    sum_k r_k dz_k / v_k ~ sqrt(N) * 2e-4 ~ 0.005; 0.05 is required.
    """
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.01, seed=4, noise_on="z", z0=0.5)
    row = np.r_[TRUTH, 0.01][None]

    def ll(z0, warmup):
        return float(LogPosterior.from_data(data, z0=z0, warmup=warmup, eps=0.01).log_likelihood(TRUTH[None])[0])

    assert ll(0.5, 0.0) - ll(0.0, 0.0) > 100  # measured: the wrong z0 costs thousands of log units
    assert abs(ll(0.5, 4 / 3) - ll(0.0, 4 / 3)) < 0.05
    lp = LogPosterior.from_data(data, warmup=4 / 3)
    assert lp.first == int(np.sum(data.t - data.t[0] < 4 / 3)) and lp.describe()["warmup_samples"] == lp.first
    pw = lp.pointwise(row)
    assert np.all(pw[:, : lp.first] == 0.0)
    np.testing.assert_allclose(lp.log_likelihood(row), pw.sum(axis=1), rtol=1e-12)
    with pytest.raises(ValueError, match="warmup must be"):
        LogPosterior.from_data(data, warmup=10.0)


def test_cli_noise_option_reaches_the_estimate(tmp_path, capsys):
    import json

    from bayes_bw.cli import main

    data, _ = additive_record(0)
    csv = data.to_csv(tmp_path / "a.csv")
    assert main(["estimate", str(csv), "--noise", "additive", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["start"]["weights"] == "none"
    assert main(["estimate", str(csv), "--noise", "gauss"]) == 2
    assert "--noise" in capsys.readouterr().err

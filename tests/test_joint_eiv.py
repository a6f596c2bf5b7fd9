"""Joint fits under the errors-in-variables likelihood: each record's own choice, the sum of its likelihoods."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, swept_sine, synthetic
from bayes_bw.cli import main
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.input_model import input_model
from bayes_bw.joint import JointLogPosterior, _build_joint_log_posterior, sample_joint
from bayes_bw.likelihood import LogPosterior, default_sigma0
from bayes_bw.likelihood.eiv_target import EIVPosterior

TRUTH = np.array([*CANONICAL_TRUTH.values()])


@pytest.fixture(scope="module")
def records():
    """One record per likelihood under "auto": a sweep (non-periodic, noise on x) and a periodic 3 Hz record."""
    sweep = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 5.0, 4.0, fs=100.0), noise=0.02, seed=3)
    harm = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.02, seed=4)
    return sweep, harm


def test_each_record_gets_its_own_likelihood_and_the_joint_is_their_sum(records):
    sweep, harm = records
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        jl, ests, choices = _build_joint_log_posterior([sweep, harm], "present", ["sweep", "harm"], priors=None,
                                                       constraints="physical", estimate_options=None,
                                                       likelihood="auto")
    assert [c.name for c in choices] == ["eiv", "conditional"]
    assert isinstance(jl.components[0], EIVPosterior) and isinstance(jl.components[1], LogPosterior)
    # independently: the sweep's filter as a single-record posterior builds it (q by maximum marginal
    # likelihood at its two-stage estimate), the 3 Hz record's conditional likelihood
    est = estimate(sweep, model="present", excitation=input_model(sweep))
    lp = LogPosterior.from_data(sweep, "present", excitation=input_model(sweep))
    lp = lp.with_sigma0(default_sigma0(sweep.z, est.sigma))
    own = EIVPosterior.build(lp, sweep, start=est, eps_ref=est.sigma)
    assert own.filter.q == pytest.approx(jl.components[0].filter.q, rel=1e-12)
    assert own.filter.input_prior == jl.components[0].filter.input_prior
    pts = np.array([[*TRUTH, 0.02, 0.021], [*(TRUTH * 1.01), 0.025, 0.019]])
    want = (jl.prior(pts[:, :7]) + jl.components[1].prior.bounds["eps"].logpdf(pts[:, 7])
            + own.log_likelihood(pts[:, :7]) + jl.components[1].log_likelihood(pts[:, [0, 1, 2, 3, 4, 5, 7]]))
    np.testing.assert_allclose(jl(pts), want, rtol=1e-12)
    assert len(ests) == 2


def test_sample_joint_under_auto_stores_and_prints_the_choices(records):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample_joint(list(records), "present", labels=("sweep", "harm"), max_steps=400, max_rhat=None,
                           min_ess=None, seed=0)
    assert [c.name for c in res.likelihood_choices] == ["eiv", "conditional"]
    lines = res.likelihood_lines()
    assert lines[0].startswith("sweep: eiv (chosen automatically") and "periodic" in lines[1]
    attrs = res.idata.posterior.attrs
    stored = attrs["likelihood_choice"]
    stored = json.loads(stored) if isinstance(stored, str) else stored
    assert [c["name"] for c in stored] == ["eiv", "conditional"]
    assert attrs["likelihood"] == "conditional+eiv"
    # one theta serves both records (same truth): the joint posterior covers it. Per coordinate a
    # calibrated posterior puts the truth beyond 4 sd with probability 6e-5 (8 coordinates: < 5e-4).
    s = res.summary()
    z = (s["mean"].to_numpy()[:6] - TRUTH) / s["sd"].to_numpy()[:6]
    assert np.all(np.abs(z) < 4), z
    for lab in ("sweep", "harm"):
        assert abs(s.loc[f"eps_{lab}", "mean"] - 0.02) < 4 * s.loc[f"eps_{lab}", "sd"]


def test_joint_likelihood_argument(records):
    sweep, harm = records
    with pytest.raises(ValueError, match="likelihood must be one of"):
        sample_joint([sweep, harm], likelihood="exact")
    with pytest.raises(ValueError, match="coupled"):
        sample_joint([sweep, harm], "coupled", likelihood="eiv", max_steps=10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        jl, _, choices = _build_joint_log_posterior([sweep, harm], "present", ["a", "b"], priors=None,
                                                    constraints="physical", estimate_options=None,
                                                    likelihood="conditional")
    assert all(isinstance(c, LogPosterior) for c in jl.components) and [c.name for c in choices] == ["conditional"] * 2
    with pytest.raises(TypeError, match="LogPosterior or an EIVPosterior"):
        JointLogPosterior([object()])


def test_cli_joint_refuses_eiv_with_the_coupled_model(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["joint", "rail_unevenness", "swept_sine_table6", "-o", "j", "--model", "coupled",
               "--likelihood", "eiv"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--likelihood eiv cannot be used" in err and len(err.strip().splitlines()) == 1

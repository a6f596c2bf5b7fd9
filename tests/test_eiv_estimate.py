"""The errors-in-variables estimate (bayes_bw.eiv_posterior.eiv_estimate, ``bayes-bw estimate --likelihood``).

The record is the short fixed-seed sweep of tests/test_likelihood_choice.py: a
1--8 Hz sweep over 5 s at 200 Hz (amplitude falling -30 dB/decade), the Section
3.4 truth, Eq. 15 noise of 2 % on x and z, seed 0. Measured on it: the
conditional two-stage estimate is off by beta -15 %, n -4.8 % with z-scores
-14.6 and -11.1 against its own standard errors, and eps 0.042 for a true
0.02; the filter's maximum (the AM-FM resonator, the default's choice here) by
beta -3.6 %, n -1.3 % with Laplace z-scores -1.7 and -1.7, and eps 0.0199
(z -0.3) (with the phase resonator before it: beta -6.7 %, n -1.9 %, z -1.9
and -1.8).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.cli import main
from bayes_bw.eiv_posterior import EIVEstimate, eiv_estimate, estimate_with_likelihood
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.sampler import sample

NAMES = tuple(CANONICAL_TRUTH)
TRUTH = np.array(list(CANONICAL_TRUTH.values()) + [0.02])


@pytest.fixture(scope="module")
def sweep():
    return synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 5.0, 200.0), noise=0.02, seed=0)


@pytest.fixture(scope="module")
def both(sweep):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate(sweep), eiv_estimate(sweep)


def test_the_filters_maximum_is_closer_to_the_truth_in_beta_and_n(both):
    cond, eiv = both
    assert isinstance(eiv, EIVEstimate) and eiv.converged, eiv.message
    assert eiv.two_stage.params.to_dict() == pytest.approx(cond.params.to_dict(), rel=1e-12)
    for name in ("beta", "n"):
        err_c = abs(cond.params[name] / CANONICAL_TRUTH[name] - 1)
        err_e = abs(eiv.params[name] / CANONICAL_TRUTH[name] - 1)
        assert err_e < 0.5 * err_c, (name, err_e, err_c)
    # eps: the conditional fit's residual level carries the input model's error (0.042); the filter's is the noise
    assert abs(eiv.eps / 0.02 - 1) < 0.1 < abs(cond.sigma / 0.02 - 1)


def test_the_laplace_standard_errors_cover_the_truth_the_conditional_ones_do_not(both):
    """If a covariance describes the error, each |z| exceeds 3 with probability 0.0027: beta and n
    (and eps) within 3 Laplace standard errors; the conditional standard errors put the truth beyond
    3 (measured 14.6 and 11.1, i.e. that covariance is several times too small)."""
    cond, eiv = both
    se = eiv.stderr
    assert set(se) == set(NAMES) | {"eps"} and eiv.cov.shape == (6, 6) and eiv.cov_full.shape == (7, 7)
    np.testing.assert_array_equal(eiv.cov, eiv.cov_full[:6, :6])
    for name in ("beta", "n"):
        z_e = (eiv.params[name] - CANONICAL_TRUTH[name]) / se[name]
        z_c = (cond.params[name] - CANONICAL_TRUTH[name]) / cond.std[name]
        assert abs(z_e) <= 3 < abs(z_c), (name, z_e, z_c)
    assert abs(eiv.eps - 0.02) / se["eps"] <= 3
    assert eiv.q > 0 and eiv.q_info["at"][:6] == pytest.approx(cond.params.to_array().tolist())
    assert eiv.frequency == "sweep" and eiv.nfev > 0 and np.isfinite(eiv.log_likelihood)


def test_sample_starts_from_it_without_a_new_search(sweep, both):
    _, eiv = both
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(sweep, likelihood="eiv", start=eiv, n_walkers=16, max_steps=100, progress=False)
    info = res.idata.posterior.attrs["eiv"]
    info = json.loads(info) if isinstance(info, str) else info
    assert res.start_source == "eiv-maximum"
    assert info["start"]["reused"] == "eiv_estimate" and info["start"]["nfev"] == 0
    np.testing.assert_allclose(info["start"]["maximum"], eiv.point, rtol=1e-12)
    assert res.log_posterior.filter.fingerprint() == eiv.fingerprint


def test_cli_eiv_json_has_the_estimates_shape_and_a_likelihood_block(sweep, both, tmp_path, capsys):
    _, eiv = both
    path = sweep.to_csv(tmp_path / "sweep.csv")
    assert main(["estimate", str(path), "--likelihood", "conditional", "--json"]) == 0
    cond = json.loads(capsys.readouterr().out)
    out_file = tmp_path / "est.json"
    assert main(["estimate", str(path), "--likelihood", "eiv", "--bootstrap", "2", "--json", "-o", str(out_file)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert json.loads(out_file.read_text()) == out
    boot = out.pop("bootstrap")  # of the two-stage estimate: the filter is not re-maximised per replicate
    assert boot["replicates"] == 2 and boot["likelihood"] == "conditional"
    assert set(out) == set(cond)  # the same keys, each holding the errors-in-variables estimate
    assert cond["likelihood"] == {"name": "conditional", "requested": "conditional",
                                  "reason": "likelihood='conditional'"}
    assert out["params"] == pytest.approx(eiv.params.to_dict(), rel=1e-9)
    assert out["sigma"] == pytest.approx(eiv.eps, rel=1e-9) and np.shape(out["cov"]) == (6, 6)
    assert out["std"] == pytest.approx(eiv.std, rel=1e-6) and out["converged"] is True
    lik = out["likelihood"]
    assert (lik["name"], lik["requested"]) == ("eiv", "eiv") and lik["names"] == [*NAMES, "eps"]
    assert np.shape(lik["cov"]) == (7, 7) and lik["q"] == pytest.approx(eiv.q, rel=1e-9)
    for key in ("q_info", "frequency", "sigma0", "sigma0_x", "eps_std", "log_likelihood", "nfev", "message"):
        assert key in lik
    assert lik["two_stage"]["params"] == pytest.approx(cond["params"], rel=1e-9)
    np.testing.assert_allclose(lik["two_stage"]["cov"], cond["cov"], rtol=1e-9)
    assert _without_times(out["stages"]) == _without_times(cond["stages"])  # the two-stage fit's record
    # auto on this record (non-periodic, noise on x) chooses eiv, with the reason printed
    assert main(["estimate", str(path)]) == 0
    text = capsys.readouterr().out
    assert "errors-in-variables maximum" in text and "eiv (chosen automatically: non-periodic record" in text


def _without_times(d):
    if isinstance(d, dict):
        return {k: _without_times(v) for k, v in d.items() if k != "seconds"}
    if isinstance(d, list):
        return [_without_times(v) for v in d]
    return d


def test_auto_on_a_periodic_record_gives_the_conditional_estimate_unchanged(capsys):
    assert main(["estimate", "harmonic_3hz_5pct", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    lik = out.pop("likelihood")
    assert (lik["name"], lik["requested"]) == ("conditional", "auto") and "periodic" in lik["reason"]
    from bayes_bw.datasets import load_dataset

    data = load_dataset("harmonic_3hz_5pct")
    ref = estimate(data).to_dict()
    assert _without_times({k: v for k, v in out.items() if k != "data"}) == _without_times(json.loads(
        json.dumps(ref, default=float)))
    est, choice = estimate_with_likelihood(data, "present", "auto")
    assert choice.name == "conditional" and est.to_dict()["params"] == ref["params"]


@pytest.mark.parametrize("argv, needle", [
    (["--likelihood", "EIV"], "argument --likelihood: invalid choice: 'EIV'"),
    (["--likelihood", "eiv", "--noise", "additive"],
     "--likelihood eiv cannot be used: noise='additive': the errors-in-variables filter implements the Eq. 15"),
    (["--likelihood", "eiv", "--model", "coupled"], "--likelihood eiv cannot be used: model='coupled'"),
    (["--likelihood", "eiv", "--model", "oscillator-bw"], "--likelihood does not apply to the oscillator model"),
])
def test_cli_bad_likelihood_is_one_line_exit_2(argv, needle, capsys, monkeypatch, tmp_path):
    import bayes_bw.estimate

    def forbidden(*args, **kwargs):
        raise AssertionError("the estimate ran on bad input")

    monkeypatch.setattr(bayes_bw.estimate, "estimate", forbidden)
    data = "harmonic_3hz_5pct"
    if "oscillator-bw" in argv:  # a force-input record (t, u, y)
        data = tmp_path / "force.csv"
        data.write_text("t,u,y\n" + "".join(f"{0.005 * i:.3f},{np.sin(i / 3):.4f},{np.cos(i / 3):.4f}\n"
                                             for i in range(40)))
    assert main(["estimate", str(data), *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith("bayes-bw estimate: error: ")
    assert needle in err, err


def test_api_bad_values_name_the_argument(sweep):
    with pytest.raises(ValueError, match="eiv_estimate: model='coupled'"):
        eiv_estimate(sweep, "coupled")
    with pytest.raises(ValueError, match="start must be a two-stage estimate .* got str"):
        eiv_estimate(sweep, start="estimate")
    with pytest.raises(ValueError, match="likelihood must be one of 'auto', 'conditional', 'eiv', got 'x'"):
        estimate_with_likelihood(sweep, "present", "x")

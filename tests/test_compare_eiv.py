"""Model comparison under the errors-in-variables likelihood: leave-future-out, one criterion, E_z defined."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, relative_error_Ez, swept_sine, synthetic
from bayes_bw.cli import main
from bayes_bw.compare import LFO_NOTE, ComparisonResult, _start_of, compare_models
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.input_model import input_model
from bayes_bw.lfo import eiv_lfo, elpd_difference
from bayes_bw.sampler import sample

# Short chains and refits: the ranking claim needs draws near the mode, not a converged posterior.
SHORT = {"max_steps": 400, "max_rhat": None, "min_ess": None}
LFO = {"refit_steps": 300}


def _record():
    """A non-periodic record of the present model (Section 3.4 truth), Eq. 15 noise 2 % on x and z."""
    return synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 5.0, 4.0, fs=100.0), noise=0.02, seed=3)


@pytest.fixture(scope="module")
def eiv_comparison():
    data = _record()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        with pytest.warns(UserWarning, match="'coupled' left out"):
            res = compare_models(data, models=("bw", "coupled", "present"), sample_kwargs=SHORT, lfo_options=LFO,
                                 seed=0)
    return data, res


def test_the_criterion_prefers_the_true_model(eiv_comparison):
    # truth: the present model (c = 0.05, m = 0.6); Bouc-Wen has no rate-dependent term. The difference
    # must exceed its standard error with the pointwise differences' autocorrelation (dse), 4 times
    # (one-sided p < 3e-5 for a normal estimate).
    _, res = eiv_comparison
    assert res.criterion == "lfo" and res.likelihood_choice["name"] == "eiv"
    assert res.rank == ["present", "bw"] and res.rank_Ez[0] == "present"
    d = res.differences()["bw"]
    assert d["elpd_diff"] > 4 * d["dse"] > 0, d
    assert d["dse"] >= d["dse_iid"]  # tau >= 1
    assert res.fits["present"].lfo.elpd > res.fits["bw"].lfo.elpd


def test_the_criterion_is_not_met_between_two_fits_of_one_model(eiv_comparison):
    """Negative control of the criterion above (``elpd_diff > 4 dse``): the same model against itself.

    The comparison's fit of the present model (posterior seed 0, LFO refits seed 0) against a second,
    independent fit of the same model to the same record (posterior and refits seed 1, the same options).
    Both estimate the same elpd_LFO, so the true difference is 0 and ``elpd_diff`` is Monte Carlo error
    only (the chains, the PSIS weights and where the refits fall). ``dse`` is the standard error of the
    sum of the pointwise differences (with their autocorrelation time); if it estimates the sd of that
    error, ``elpd_diff / dse`` is about standard normal and lies beyond +-4 with probability 6e-5, so
    neither fit may "win" by the criterion. Measured on this record (``benchmarks/lfo_same_model.py``,
    seeds 0-5): elpd 2851.82-2852.20, sd 0.15, so a difference has sd about 0.21, against dse
    0.35-0.65 (15 pairs: elpd_diff / dse in [-0.44, 1.07]): here dse is about twice the Monte Carlo
    sd, so the Monte Carlo error alone stays far from 4 dse, while the Bouc-Wen fit, the misspecified
    model, loses by 16 dse in the test above. The two fits must be different runs (a difference of
    exactly 0 with dse 0 would fail ``> 4 dse > 0`` trivially, which would show nothing).
    """
    data, res = eiv_comparison
    first = res.fits["present"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        post = sample(data, "present", start=_start_of(first.estimate), seed=1, likelihood="eiv", progress=False,
                      **SHORT)
    second = eiv_lfo(post, seed=1, **LFO)
    assert second.L == first.lfo.L and second.refits[0] == first.lfo.refits[0]
    assert not np.array_equal(second.predicted, first.lfo.predicted)  # two different Monte Carlo runs
    for a, b in ((first.lfo, second), (second, first.lfo)):
        d = elpd_difference(a, b)
        assert d["dse"] > 0 and d["elpd_diff"] != 0, d
        assert not d["elpd_diff"] > 4 * d["dse"], d  # the criterion of the test above is not met either way
    d = elpd_difference(first.lfo, second)
    d_true = res.differences()["bw"]
    # the control's |difference| in its own dse is far below the misspecified model's
    assert abs(d["elpd_diff"]) / d["dse"] < 4 < d_true["elpd_diff"] / d_true["dse"], (d, d_true)


def test_the_coupled_model_is_left_out_with_its_reason(eiv_comparison, tmp_path):
    _, res = eiv_comparison
    assert set(res.fits) == {"bw", "present"}
    assert "coupled" in res.excluded and "Eq. 5" in res.excluded["coupled"]
    text = res.format()
    assert "left out: coupled" in text and "likelihood: eiv (chosen automatically" in text
    assert "LFO" in text and "Buerkner" in text
    d = res.to_dict()
    json.dumps(d)
    assert d["criterion"] == "lfo" and d["excluded"] == res.excluded and d["note"] == LFO_NOTE
    assert "rank_loo" not in d
    with pytest.raises(ValueError, match="not LOO"):
        _ = res.rank_loo
    out = res.save(tmp_path / "cmp")
    saved = json.loads(out["json"].read_text())
    assert saved["criterion"] == "lfo" and saved["models"]["bw"]["lfo"]["refits"] == res.fits["bw"].lfo.refits
    assert (tmp_path / "cmp" / "present" / "posterior.nc").is_file() and not (tmp_path / "cmp" / "coupled").exists()


def test_E_z_is_defined_under_the_filter(eiv_comparison):
    data, res = eiv_comparison
    exc = input_model(data)
    for f in res.fits.values():
        post = f.posterior
        assert f.likelihood == "eiv" and post.likelihood == "eiv"
        # E_z: the model's z along the input model of the measured x, against the measured z (Eq. 16)
        theta = post.posterior_mean().to_array()
        z_hat = post.model.simulate_batch(theta[None, :], exc)[0]
        assert math.isclose(f.Ez_posterior, relative_error_Ez(data.z, z_hat), rel_tol=1e-9)
        # E_z of the filter: its one-step-ahead prediction of z at the posterior mean (theta and eps)
        mean = [float(post.idata.posterior[k].mean()) for k in post.log_posterior.names]
        inn = post.log_posterior.filter.innovations(np.array(mean))
        assert math.isclose(f.Ez_filter, np.linalg.norm(inn["z"]) / np.linalg.norm(data.z), rel_tol=1e-9)
        # the LFO terms: the first quarter is the first fit, every later sample predicted
        assert f.lfo.L == data.n_samples // 4 and f.lfo.predicted.size == data.n_samples - f.lfo.L
        assert np.all(np.isfinite(f.lfo.predicted))
    # the table's differences are those of the two LFO results
    d = elpd_difference(res.fits["present"].lfo, res.fits["bw"].lfo)
    table = res.table()
    assert table.loc["bw", "elpd_diff"] == pytest.approx(d["elpd_diff"])
    for name, f in res.fits.items():
        assert table.loc[name, "pareto_k_bad"] == f.lfo.n_bad_k == int(np.sum(f.lfo.pareto_k > 0.7))
        assert table.loc[name, "refits"] == len(f.lfo.refits)


def test_a_comparison_never_mixes_criteria(eiv_comparison):
    _, res = eiv_comparison
    fits = dict(res.fits)
    fits["present"] = dataclasses.replace(fits["present"], criterion="loo", likelihood="conditional", lfo=None,
                                          elpd_loo=0.0)
    with pytest.raises(ValueError, match="never mixed"):
        ComparisonResult(fits=fits, loo_table=None, criterion="lfo")
    with pytest.raises(ValueError, match="never mixed"):
        ComparisonResult(fits=fits, loo_table=object(), criterion="loo")
    bad_L = dict(res.fits)
    lfo = dataclasses.replace(bad_L["bw"].lfo, L=bad_L["bw"].lfo.L + 1)
    bad_L["bw"] = dataclasses.replace(bad_L["bw"], lfo=lfo)
    with pytest.raises(ValueError, match="one L"):
        ComparisonResult(fits=bad_L, loo_table=None, criterion="lfo")


def test_eiv_refuses_the_coupled_model_and_needs_two_models():
    data = _record()
    with pytest.raises(ValueError, match="likelihood='eiv'.*coupled"):
        compare_models(data, models=("coupled", "present"), likelihood="eiv")
    with pytest.warns(UserWarning, match="left out"), pytest.raises(ValueError, match="at least two models"):
        compare_models(data, models=("coupled", "present"))
    with pytest.raises(ValueError, match="must not set 'likelihood'"):
        compare_models(data, sample_kwargs={"likelihood": "eiv"})
    with pytest.raises(ValueError, match="likelihood must be one of"):
        compare_models(data, likelihood="exact")


def test_conditional_on_the_same_record_is_loo_with_every_model():
    data = _record()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = compare_models(data, models=("coupled", "present"), likelihood="conditional",
                             sample_kwargs={"max_steps": 150, "max_rhat": None, "min_ess": None}, seed=0)
    assert res.criterion == "loo" and not res.excluded
    assert set(res.fits) == {"coupled", "present"}
    assert all(f.likelihood == "conditional" and f.lfo is None and np.isnan(f.Ez_filter) for f in res.fits.values())
    assert res.rank_loo == res.rank


def test_cli_compare_refuses_eiv_with_the_coupled_model(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["compare", "rail_unevenness", "-o", "x", "--likelihood", "eiv"]) == 2
    err = capsys.readouterr().err
    assert "--likelihood eiv cannot be used" in err and "coupled" in err and len(err.strip().splitlines()) == 1

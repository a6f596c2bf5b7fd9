"""Model comparison: E_z (Eq. 16) and PSIS-LOO ranking on the bundled swept-sine record (conditional likelihood).

The errors-in-variables comparison of the same kind of record (leave-future-out) is in test_compare_eiv.py.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from bayes_bw import _arviz, load_dataset, relative_error_Ez
from bayes_bw.cli import main
from bayes_bw.compare import LOO_NOTE, compare_models
from bayes_bw.exceptions import ConvergenceWarning

# Short chains: the ranking claim does not need a converged posterior, only
# draws near the mode (the walkers start at the two-stage estimate).
SHORT = {"max_steps": 300, "max_rhat": None, "min_ess": None}


@pytest.fixture(scope="module")
def swept_comparison():
    data = load_dataset("swept_sine_table6")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = compare_models(data, models=("bw", "present"), likelihood="conditional", sample_kwargs=SHORT, seed=0)
    return data, res


def test_present_beats_bouc_wen_on_swept_sine(swept_comparison):
    # Section 4 of the paper: the present model fits the multi-frequency record
    # better than Bouc-Wen (E_z 6.41 % vs 12.44 % on its experiment). The record
    # is synthetic with the Table 6 parameters of the present model.
    _, res = swept_comparison
    bw, pr = res.fits["bw"], res.fits["present"]
    assert pr.Ez_posterior < bw.Ez_posterior
    assert pr.Ez_estimate < bw.Ez_estimate
    assert res.rank_Ez[0] == "present"
    assert res.rank_loo[0] == "present"
    assert pr.elpd_loo > bw.elpd_loo
    # The present model predicts most samples better. The elpd difference's standard
    # error (dse) is no test here: one sample carries 99 % of the variance of the pointwise
    # differences of these short chains (measured), so a sign test is used instead. Under
    # "no difference" the share of samples where the present model wins is 1/2 with sd
    # 1/(2 sqrt(N_eff)), N_eff = N / tau from the autocorrelation of the signs (neighbouring
    # samples are not independent, see LOO_NOTE); require 4 sd above 1/2 (p < 3e-5).
    import emcee

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # arviz: Pareto k > 0.7, expected here (see above)
        diff = (_arviz.loo(pr.posterior.idata, pointwise=True).loo_i.values
                - _arviz.loo(bw.posterior.idata, pointwise=True).loo_i.values)
    signs = np.sign(diff)
    n_eff = signs.size / emcee.autocorr.integrated_time(signs, quiet=True)[0]
    assert np.mean(diff > 0) > 0.5 + 4 * 0.5 / math.sqrt(n_eff), (np.mean(diff > 0), n_eff)


def test_comparison_numbers_are_consistent(swept_comparison):
    data, res = swept_comparison
    table = res.table()
    assert list(table.index) == res.rank_loo
    for name, fit in res.fits.items():
        # E_z of the posterior mean, recomputed independently from the simulation
        theta = fit.posterior.posterior_mean().to_array()
        z_hat = fit.posterior.model.simulate_batch(theta[None, :], fit.posterior.log_posterior.excitation)[0]
        assert math.isclose(fit.Ez_posterior, relative_error_Ez(data.z, z_hat), rel_tol=1e-9)
        assert math.isclose(table.loc[name, "Ez_posterior_pct"], 100 * fit.Ez_posterior)
        # elpd_loo <= lppd = sum_k log mean_s p(z_k | theta_s), with p_loo = lppd - elpd_loo
        ll = fit.posterior.idata.log_likelihood["z"].values.astype(float).reshape(-1, data.n_samples)
        mx = ll.max(axis=0)
        lppd = float(np.sum(mx + np.log(np.mean(np.exp(ll - mx), axis=0))))
        assert math.isclose(lppd - fit.elpd_loo, fit.p_loo, rel_tol=1e-6, abs_tol=1e-6)
        # lag-1 sample autocorrelation of the residuals at the posterior mean, from its definition
        r = data.z - z_hat
        r = r - r.mean()
        assert math.isclose(fit.residual_acf1, float(np.sum(r[:-1] * r[1:]) / np.sum(r * r)), rel_tol=1e-9)
    d = res.to_dict()
    assert d["rank_Ez"] == res.rank_Ez and d["note"] == LOO_NOTE
    json.dumps(d)
    text = res.format()
    assert "E_z" in text and "elpd_loo" in text and "note:" in text


def test_bad_models_argument():
    data = load_dataset("table5_3hz")
    with pytest.raises(ValueError, match="at least two distinct"):
        compare_models(data, models=("bw",))
    with pytest.raises(ValueError, match="at least two distinct"):
        compare_models(data, models=("bw", "bw"))
    with pytest.raises(TypeError, match="models must be a sequence"):
        compare_models(data, models="bw")
    with pytest.raises(ValueError, match="must not set 'seed'"):
        compare_models(data, sample_kwargs={"seed": 1})
    with pytest.raises(ValueError, match="unknown model|model"):
        compare_models(data, models=("bw", "nonsense"))


def test_cli_compare_prints_both_measures(tmp_path, capsys):
    out = tmp_path / "cmp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        rc = main(["compare", "table5_3hz", "-o", str(out), "--models", "bw", "present", "--max-steps", "200",
                   "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["models"]) == {"bw", "present"}
    for m in d["models"].values():
        assert np.isfinite(m["Ez_posterior"]) and np.isfinite(m["elpd_loo"])
    assert (out / "comparison.json").is_file() and (out / "comparison.csv").is_file()
    assert (out / "present" / "posterior.nc").is_file()


@pytest.mark.parametrize("argv, msg", [
    (["compare", "no_such_file.csv", "-o", "x"], "no_such_file.csv"),
    (["compare", "table5_3hz", "-o", "x", "--models", "bw"], "at least two distinct models"),
    (["compare", "table5_3hz", "-o", "x", "--models", "bw", "foo"], "invalid choice"),
])
def test_cli_compare_bad_input(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1

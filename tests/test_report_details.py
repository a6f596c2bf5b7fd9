"""The report's sections on the chain, correlations, estimate, residuals and priors: every number from the
run files, recomputed here from them."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, _arviz, harmonic, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.report import load_run, write_report
from bayes_bw.report.details import MAX_LAG, autocorrelation, build_details
from bayes_bw.sampler import sample


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=17, name="details")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, start=CANONICAL_TRUTH, seed=4, max_steps=300, progress=False, log_likelihood=False)
    res.estimate = estimate(data)
    out = tmp_path_factory.mktemp("details") / "run"
    res.save(out, plots=False)
    rec = load_run(out, data=data)
    return rec, build_details(rec, rec.predictive_stats())


def _num(text: str) -> float:
    return float(text.replace("−", "-"))


def _last_digit(text: str) -> float:
    """Half a unit in the last digit shown (``"15.2"``: 0.05; ``"1.23e-05"``: 5e-8): the rounding of the
    displayed number."""
    mant, _, exp = text.replace("−", "-").lower().partition("e")
    decimals = len(mant.partition(".")[2])
    return 0.5 * 10.0 ** (-decimals + (int(exp) if exp else 0))


def test_correlation_matrix_is_that_of_the_stored_draws(run):
    rec, d = run
    idata = _arviz.from_netcdf(rec.directory / "posterior.nc")
    flat = np.stack([idata.posterior[n].values.ravel() for n in rec.names], axis=1)
    c = np.corrcoef(flat, rowvar=False)
    shown = np.array([[_num(v) for v in row[1:]] for row in d["correlations"]["rows"]])
    np.testing.assert_allclose(shown, c, atol=0.005 + 1e-12)  # two decimals
    i, j = rec.names.index("c"), rec.names.index("m")
    assert c[i, j] < -0.9 and "c–m" in d["correlations"]["strong"]  # c and m trade off (Eq. 6)


def test_residual_autocorrelation_is_of_the_posterior_mean_residuals(run):
    rec, d = run
    flat = rec.draws.reshape(-1, rec.draws.shape[-1])
    z_hat = rec.result.log_posterior.simulate(flat.mean(axis=0)[None])[0]
    r = rec.data.z - z_hat
    r = r - r.mean()
    acf = [float(np.sum(r[:-k] * r[k:]) / np.sum(r * r)) for k in range(1, MAX_LAG + 1)]
    np.testing.assert_allclose([_num(a["value"]) for a in d["residuals"]["acf"]], acf, atol=0.0005 + 1e-12)
    np.testing.assert_allclose(autocorrelation(rec.data.z - z_hat), acf, rtol=1e-12)
    assert d["residuals"]["band"] == f"{1.96 / math.sqrt(r.size):.3f}"
    # white noise has lag-1 autocorrelation ~ N(0, 1/N): the statistic is the right one
    rng = np.random.default_rng(0)
    assert abs(autocorrelation(rng.standard_normal(10000), 1)[0]) < 4 / math.sqrt(10000)


def test_estimate_rows_are_estimate_json_against_the_draws(run):
    rec, d = run
    flat = rec.draws.reshape(-1, rec.draws.shape[-1])
    rows = {r[0]: r for r in d["versus"]["rows"]}
    from bayes_bw._format import label

    for j, n in enumerate(rec.model.param_names):
        row = rows[label(n)]
        v, s = rec.estimate["params"][n], rec.estimate["std"][n]
        assert _num(row[1]) == pytest.approx(v, rel=5e-4) and _num(row[2]) == pytest.approx(s, rel=5e-4)
        z = (v - flat[:, j].mean()) / flat[:, j].std(ddof=1)
        assert _num(row[5]) == pytest.approx(z, abs=0.006)


def test_prior_sds_are_those_of_the_recorded_bounds(run):
    rec, d = run
    bounds = rec.prior_bounds()
    from bayes_bw._format import label

    for row in d["prior"]["rows"]:
        n = next(k for k in rec.names if label(k) == row[0])
        lo, hi, kind = bounds[n]
        if kind == "uniform":
            sd = (hi - lo) / math.sqrt(12)
        else:  # log-uniform on [lo, hi]: moments by numerical integration of 1 / (x ln(hi / lo))
            x = np.geomspace(lo, hi, 200001)
            p = 1 / (x * math.log(hi / lo))
            m1, m2 = np.trapezoid(x * p, x), np.trapezoid(x * x * p, x)
            sd = math.sqrt(m2 - m1**2)
        # the table shows three significant digits: the shown sd is the true one rounded to its last digit
        assert abs(_num(row[2]) - sd) <= _last_digit(row[2]) * (1 + 1e-9), (row, sd)


def test_tau_history_is_recorded_at_every_check_and_drawn(run):
    rec, d = run
    assert rec.attrs["tau_history_step"] == [100, 200, 300]
    assert len(rec.attrs["tau_history"]) == 3 and len(rec.attrs["tau_history"][0]) == len(rec.names)
    np.testing.assert_allclose(rec.attrs["tau_history"][-1], rec.attrs["tau"], rtol=1e-12)  # the run's tau
    assert d["chain"]["figure"]["uri"].startswith("data:image/png;base64,") and d["chain"]["note"] is None


def test_the_sections_render(run, tmp_path):
    rec, _ = run
    text = write_report(rec, tmp_path / "r.html").read_text(encoding="utf-8")
    for sid in ("chain", "correlations", "versus", "prior", "residuals"):
        assert f'<section id="{sid}">' in text
    assert "treat the residuals as independent" in text

"""Tests of the two-stage estimator with output-error refinement (bayes_bw.estimate).

Truth comes from the synthetic data's known parameters, closed forms of the
harmonic input, finite differences (for the Appendix A Jacobian), the paper's
Table 2 and the Cramer--Rao bound of the Section 3.4 case.
"""

import json
import math
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, Dataset, get_model, harmonic, swept_sine, synthetic
from bayes_bw.cli import main
from bayes_bw.estimate import (
    TABLE4_GRID,
    EquationError,
    EstimateResult,
    OutputError,
    estimate,
    input_model,
    multistart,
    select_harmonics,
)
from bayes_bw.exceptions import ConvergenceWarning

TRUTH = np.array([CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")])
NAMES = ("c", "m", "alpha", "beta", "gamma", "n")
TABLE5_3HZ = dict(zip(NAMES, (0.0240, 0.7973, 0.8300, 0.1265, -0.0352, 5.1540)))
TABLE6 = dict(zip(NAMES, (0.0055, 0.7700, 0.9614, 1.1226, -0.6724, 2.8639)))


def _truth_for(model):
    return {k: CANONICAL_TRUTH[k] for k in model.param_names}


def _canonical(noise=0.0, seed=0, model="present", params=None, excitation=None):
    model = get_model(model)
    exc = harmonic(1.0, 3.0) if excitation is None else excitation
    return synthetic(model, params or _truth_for(model), exc, noise=noise, seed=seed)


# --------------------------------------------------------------------------
# Appendix A Jacobian against finite differences
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["present", "coupled", "bw"])
@pytest.mark.parametrize("form", ["integral", "derivative"])
@pytest.mark.parametrize("point", ["canonical", "table5"])
def test_jacobian_matches_central_differences(name, form, point):
    model = get_model(name)
    data = _canonical(0.02, seed=3, model=model)
    ee = EquationError(model, input_model(data), data.z, form=form)
    base = _truth_for(model) if point == "canonical" else {k: TABLE5_3HZ[k] for k in model.param_names}
    theta = model.params(base).to_array() * 1.07  # off the truth: residual not small
    J = ee.jacobian(theta)
    for i in range(theta.size):
        h = 1e-6 * max(abs(theta[i]), 1e-2)
        tp, tm = theta.copy(), theta.copy()
        tp[i] += h
        tm[i] -= h
        fd = (ee.residual(tp) - ee.residual(tm)) / (2 * h)
        # central differences: truncation ~h^2 R''' and rounding ~1e-16 |R| / h, both
        # far below 1e-6 of the column's scale for these smooth residuals
        scale = np.max(np.abs(fd))
        assert scale > 0
        err = np.max(np.abs(J[:, i] - fd)) / scale
        assert err < 1e-6, f"{name}/{form}: column {model.param_names[i]} differs from FD by {err:.2e}"


def test_integral_weights_are_exact_for_a_sine():
    # x = sin(w t): int xdot over an interval is the difference of x, and
    # int |xdot| is the total variation, split at a reversal inside the interval.
    exc = harmonic(1.0, 3.0)
    data = synthetic(get_model("present"), CANONICAL_TRUTH, exc)
    ee = EquationError(get_model("present"), exc, data.z, form="integral")
    t = exc.t
    x = np.sin(2 * np.pi * 3.0 * t)
    assert np.allclose(ee.X, np.diff(x), atol=1e-12)
    a1, b1 = ee.w1
    tv = np.empty(t.size - 1)
    w = 2 * np.pi * 3.0
    for k in range(t.size - 1):
        ta, tb = t[k], t[k + 1]
        # reversals of sin(w t) are at w t = pi/2 + j pi
        j = np.arange(math.ceil((w * ta - np.pi / 2) / np.pi), math.floor((w * tb - np.pi / 2) / np.pi) + 1)
        pts = np.concatenate([[ta], (np.pi / 2 + j * np.pi) / w, [tb]])
        tv[k] = np.sum(np.abs(np.diff(np.sin(w * pts))))
    assert np.allclose(a1 + b1, tv, rtol=0, atol=1e-9)


def test_stage1_is_exact_up_to_quadrature_for_bouc_wen_at_the_true_n():
    # Eq. 2 has no damping term, so z_BW = z holds and stage 1 at the true n is
    # the least-squares solution of an equation that is exact but for the
    # quadrature of the Bouc-Wen terms (linear in z_BW over 5 ms)
    model = get_model("bw")
    data = _canonical(model=model)
    ee = EquationError(model, input_model(data), data.z)
    th = ee.stage1(1.0, 3.0)
    assert np.allclose(th, model.params(_truth_for(model)).to_array(), rtol=1e-2)


# --------------------------------------------------------------------------
# noise-free recovery
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["present", "coupled", "bw"])
def test_noise_free_every_table4_start_recovers_the_truth(name):
    model = get_model(name)
    data = _canonical(model=model)
    ms = multistart(data, model)
    truth = model.params(_truth_for(model)).to_array()
    assert len(ms.results) == len(TABLE4_GRID)
    for (m0, n0), r in zip(ms.grid, ms.results):
        assert r.converged, f"start ({m0}, {n0}) did not converge: {r.message}"
        err = np.max(np.abs(r.params.to_array() / truth - 1))
        assert err < 1e-3, f"start ({m0}, {n0}): relative error {err:.2e}"
        assert r.E_z < 1e-6
    assert ms.best is not None and ms.best.E_z == min(r.E_z for r in ms.results)


def test_noise_free_table5_and_table6_sets_are_recovered():
    model = get_model("present")
    d5 = synthetic(model, TABLE5_3HZ, harmonic(1.0, 3.0))
    r5 = estimate(d5)
    assert r5.converged
    assert np.max(np.abs(r5.params.to_array() / model.params(TABLE5_3HZ).to_array() - 1)) < 1e-3
    # the sweep: non-periodic, so the default input model is a smoothing spline
    d6 = synthetic(model, TABLE6, swept_sine(1.0, 10.0, 5.0))
    r6 = estimate(d6)
    assert r6.converged and r6.excitation.info["method"] == "spline"
    assert np.max(np.abs(r6.params.to_array() / model.params(TABLE6).to_array() - 1)) < 1e-3


# --------------------------------------------------------------------------
# Table 2 over 20 seeds
# --------------------------------------------------------------------------
SEEDS = range(20)
PAPER_TABLE2_ERR = {  # the paper's single-run relative errors of gamma and n (Table 2)
    0.05: {"gamma": abs(0.2680 / 0.2 - 1), "n": abs(2.7803 / 3 - 1)},
    0.10: {"gamma": abs(0.3002 / 0.2 - 1), "n": abs(2.6160 / 3 - 1)},
}


@pytest.fixture(scope="module")
def table2_fits():
    fits = {}
    for eps in (0.01, 0.05, 0.10):
        fits[eps] = [estimate(_canonical(eps, seed=s)) for s in SEEDS]
    return fits


def _median_errors(fits):
    errs = np.array([np.abs(r.params.to_array() / TRUTH - 1) for r in fits])
    return dict(zip(NAMES, np.median(errs, axis=0)))


@pytest.mark.parametrize("eps", [0.05, 0.10])
def test_table2_gamma_and_n_no_worse_than_the_paper(table2_fits, eps):
    fits = table2_fits[eps]
    assert all(r.converged for r in fits)
    med = _median_errors(fits)
    for k in ("gamma", "n"):
        assert med[k] <= PAPER_TABLE2_ERR[eps][k], f"eps={eps}: median |err| of {k} {med[k]:.3f}"


def _crlb_relative_sd(eps):
    """Cramer--Rao bound of each parameter for Eq. 15 noise on z alone, at the truth.

    Fisher information ``J^T Sigma^-1 J`` with ``J = dz_sim/dtheta`` and
    ``sigma_k = eps |z_k|`` (floored at 1e-3 of the peak, where the bound has
    converged: 3.15 % for gamma at floor 1e-3, 3.24 % at 1e-2).
    """
    model = get_model("present")
    exc = harmonic(1.0, 3.0)
    z = model.simulate(CANONICAL_TRUTH, exc).z
    oe = OutputError(model, exc, z)
    J = oe.jacobian(TRUTH)
    sig = eps * np.maximum(np.abs(z), 1e-3 * np.max(np.abs(z)))
    Jw = J / sig[:, None]
    return np.sqrt(np.diag(np.linalg.inv(Jw.T @ Jw))) / TRUTH


def test_table2_one_percent_every_parameter_within_two_percent_but_gamma(table2_fits):
    fits = table2_fits[0.01]
    assert all(r.converged for r in fits)
    med = _median_errors(fits)
    for k in ("c", "m", "alpha", "beta", "n"):
        assert med[k] <= 0.02, f"median |err| of {k} {med[k]:.4f}"
    # gamma: no unbiased estimator can reach 2 %. Its Cramer-Rao standard
    # deviation (z noise alone) is sd = 3.2 % at 1 %; the median of |N(0, sd)| is
    # 0.674 sd = 2.1 %, and the median of 20 draws scatters by
    # 1 / (2 f(q) sqrt(20)) = 0.176 sd (f the half-normal density at its median
    # q). Allow the expected median plus three of those: 1.2 sd.
    sd = _crlb_relative_sd(0.01)[NAMES.index("gamma")]
    assert 0.02 < 0.674 * sd  # the 2 % target is below the bound
    assert med["gamma"] <= (0.674 + 3 * 0.176) * sd, f"median |err| of gamma {med['gamma']:.4f}, sd {sd:.4f}"


def test_one_percent_scatter_is_that_of_an_efficient_estimator():
    """At 1 % noise on z the default estimator reaches the Cramer--Rao bound.

    Independent truth: the linearised covariance of weighted least squares
    with the default weights ``1 / max(|z|, 0.01 max|z|)^2`` under the true
    Eq. 15 noise (``var_k = eps^2 z_k^2``), the sandwich ``A^-1 B A^-1`` with
    ``A = J^T W J`` and ``B = J^T W Sigma W J``, ``J = dz/dtheta`` at the truth.

    1. Its standard deviations are within 5 % of the Cramer--Rao bound for
       every parameter but beta (the weight floor costs beta 17 %: 0.68 %
       against 0.58 %), so no estimator can do much better.
    2. The scatter of 20 seeds matches it: for unbiased Gaussian errors,
       ``20 rms^2 / sd^2`` is chi-square with 20 degrees of freedom; the
       two-sided band at family alpha 0.01 with Bonferroni over 6 parameters
       is rms / sd in [0.54, 1.51].
    3. Hence the 2 % target for gamma at 1 % is out of reach: sd 3.2 %, so
       the expected median |error| of 20 draws is 0.674 sd = 2.2 %.
    """
    from scipy import stats

    model = get_model("present")
    exc = harmonic(1.0, 3.0)
    z = model.simulate(CANONICAL_TRUTH, exc).z
    J = OutputError(model, exc, z).jacobian(TRUTH)
    var = (0.01 * z) ** 2
    W = 1.0 / np.maximum(np.abs(z), 0.01 * np.max(np.abs(z))) ** 2
    A = np.linalg.inv(J.T @ (W[:, None] * J))
    sandwich = np.sqrt(np.diag(A @ (J.T @ ((W * W * var)[:, None] * J)) @ A)) / TRUTH
    crlb = np.sqrt(np.diag(np.linalg.inv(J.T @ (J / var[:, None])))) / TRUTH
    eff = dict(zip(NAMES, sandwich / crlb))
    # deterministic numbers (no noise draw): 1.004-1.041 for five parameters, 1.171 for beta
    assert all(1 - 1e-9 < v < 1.05 for k, v in eff.items() if k != "beta"), eff
    assert eff["beta"] < 1.2, eff

    errs = np.array([estimate(synthetic(model, CANONICAL_TRUTH, exc, noise=0.01, seed=s, noise_on="z"))
                     .params.to_array() / TRUTH - 1 for s in SEEDS])
    ratio = np.sqrt(np.mean(errs**2, axis=0)) / sandwich
    a = 0.01 / 6
    lo, hi = np.sqrt(stats.chi2.ppf([a / 2, 1 - a / 2], len(SEEDS)) / len(SEEDS))
    assert np.all((ratio > lo) & (ratio < hi)), dict(zip(NAMES, ratio.round(2)))
    assert 0.674 * sandwich[NAMES.index("gamma")] > 0.02


def test_covariance_matches_the_scatter_over_seeds():
    # The covariance accounts for the output noise (Eq. 15 on z); with noise on z
    # alone it is complete. z-scores (estimate - truth) / std: for a calibrated
    # covariance their rms over 20 seeds is 1 with sampling sd 1/sqrt(2 * 20) =
    # 0.16; accept [0.5, 1.5] (3 sd).
    model = get_model("present")
    fits = [estimate(synthetic(model, CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=s, noise_on="z"))
            for s in SEEDS]
    z = np.array([(r.params.to_array() - TRUTH) / np.sqrt(np.diag(r.cov)) for r in fits])
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.5) & (rms < 1.5)), dict(zip(NAMES, rms.round(2)))


@pytest.mark.parametrize("eps", [0.01, 0.05, 0.10])
def test_sigma_estimates_the_relative_noise_level(table2_fits, eps):
    # with relative weights the stage-3 residual is eps n2 (Eq. 15): its rms
    # over 667 samples is eps within 1/sqrt(2 * 667) = 2.7 %; the median over 20
    # seeds within 10 % leaves room for the input-noise part.
    sig = np.median([r.sigma for r in table2_fits[eps]])
    assert abs(sig / eps - 1) < 0.10


# --------------------------------------------------------------------------
# modes, options and the result object
# --------------------------------------------------------------------------
def test_result_object_and_to_dict_are_complete():
    res = estimate(_canonical(0.02, seed=1))
    assert isinstance(res, EstimateResult)
    assert res.converged and res.refined and res.form == "integral"
    assert res.stage1["m"] == 0.4 and res.stage1["n"] == 1.0
    assert res.cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(res.cov) > 0)
    assert res.nfev > 0 and res.residual_norm > 0 and 0 < res.E_z < 0.05
    assert res.z_fit.shape == (667,)
    d = json.loads(json.dumps(res.to_dict()))
    for key in ("model", "params", "stage1", "stage2", "E_z", "converged", "cov", "message", "std"):
        assert key in d
    assert list(d["params"]) == list(NAMES)
    assert "E_z (Eq. 16)" in res.summary()


def test_paper_mode_runs_the_paper_two_stages_only():
    res = estimate(_canonical(0.01), paper=True)
    assert res.form == "derivative" and not res.refined
    assert [s["stage"][0] for s in res.stages] == ["1", "2"]
    assert "Levenberg-Marquardt" in res.stages[1]["stage"]
    # the same result from the explicit options (bounds "none" = unbounded LM)
    res2 = estimate(_canonical(0.01), form="derivative", refine=False, bounds="none")
    assert np.allclose(res.params.to_array(), res2.params.to_array())


def test_refinement_beats_the_equation_error_alone():
    res = estimate(_canonical(0.01, seed=2))
    two = estimate(_canonical(0.01, seed=2), refine=False)
    assert np.allclose(two.params.to_array(), res.stage2.to_array())
    assert res.E_z < two.E_z


def test_unweighted_refinement_is_available():
    res = estimate(_canonical(0.02, seed=4), weights="none")
    assert res.converged and [s["stage"] for s in res.stages][-1].startswith("3: output error, unweighted")


# --------------------------------------------------------------------------
# failures are reported, never returned as converged
# --------------------------------------------------------------------------
def test_iteration_limit_is_reported_as_failure():
    with pytest.warns(ConvergenceWarning, match="maximum number"):
        res = estimate(_canonical(0.05, seed=1), max_nfev=1)
    assert not res.converged and "maximum number" in res.message and res.cov is None


def test_estimate_on_a_bound_is_reported_as_failure():
    bounds = dict(get_model("present").default_bounds, n=(0.5, 2.0))  # the truth n = 3 is outside
    with pytest.warns(ConvergenceWarning):
        res = estimate(_canonical(0.01), bounds=bounds)
    assert not res.converged and "n = 2 is at its bound 2" in res.message


@pytest.mark.parametrize("seed", [6, 7])
def test_a_fit_held_just_inside_a_bound_is_reported_as_failure(seed):
    # 10 % noise, two stages: the equation error's optimum lies at n < 0.5 (its
    # errors-in-variables bias); TRF stops 3e-4 and 4e-3 inside the bound,
    # where a bare edge test (1e-6 of the range) passes it as converged. The
    # box is given (the model's unscaled one): the trust-region path, and so
    # where it stops, depends on the box.
    box = get_model("present").default_bounds
    with pytest.warns(ConvergenceWarning, match="held at its bound"):
        res = estimate(_canonical(0.10, seed=seed), refine=False, bounds=box)
    assert not res.converged and "n = 0.50" in res.message and "would go below it" in res.message
    # the same records refined: an interior optimum, accepted
    assert estimate(_canonical(0.10, seed=seed)).converged


def test_an_interior_estimate_next_to_a_bound_is_accepted():
    # a truth just inside the default bounds of n (0.5, 10): an optimum 0.3 %
    # of the range from the bound is not "held" there, since its step stays inside
    model = get_model("present")
    truth = dict(CANONICAL_TRUTH, n=0.53)
    res = estimate(synthetic(model, truth, harmonic(1.0, 3.0), noise=0.01, seed=2))
    assert res.converged, res.message
    assert abs(res.params["n"] / 0.53 - 1) < 0.05


def test_a_fit_that_explains_nothing_is_reported_as_failure():
    # an optimiser end point that is plausible (the truth, inside the bounds)
    # but simulates z of the wrong sign: E_z = |z - (-z)| / |z| = 2 > MAX_E_Z
    from types import SimpleNamespace

    from bayes_bw.estimate import MAX_E_Z, _failure_reason

    model = get_model("present")
    exc = harmonic(1.0, 3.0)
    z = model.simulate(CANONICAL_TRUTH, exc).z
    sol = SimpleNamespace(x=TRUTH.copy(), status=1, message="")
    box = tuple(np.array([model.default_bounds[k][i] for k in NAMES]) for i in (0, 1))
    reason, _ = _failure_reason(model, OutputError(model, exc, -z), sol, box, "stage 3")
    assert reason == (f"stage 3: the fit explains too little of z (E_z = 200% > {MAX_E_Z:.0%}); "
                      "the model does not describe this record")
    assert _failure_reason(model, OutputError(model, exc, z), sol, box, "stage 3")[0] is None
    # garbage records end in a failure, whichever check catches them first
    d = _canonical(0.01, seed=3)
    rng = np.random.default_rng(1)
    for junk in (0.5 * rng.standard_normal(d.n_samples), np.full(d.n_samples, 0.3), np.roll(d.z, 33)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            assert not estimate(Dataset(t=d.t, x=d.x, z=junk)).converged


def test_absurd_paper_mode_estimate_is_reported_as_failure():
    # the paper's Table 4 failure mode: unbounded LM to beta ~ 1e2 or worse
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        fits = [estimate(_canonical(0.10, seed=s), paper=True) for s in range(8)]
    failed = [r for r in fits if not r.converged]
    assert failed, "expected the derivative form to diverge for some seed at 10 % noise"
    box = get_model("present").default_bounds
    for r in fits:
        inside = all(box[k][0] < v < box[k][1] for k, v in r.params.items())
        assert r.converged == (inside and math.isfinite(r.E_z)), r.message
        if not r.converged:
            assert r.cov is None and r.message


def test_blow_up_of_every_simulation_is_reported(monkeypatch):
    model = get_model("present")
    monkeypatch.setattr(type(model), "simulate_batch",
                        lambda self, th, exc, **kw: np.full((np.atleast_2d(th).shape[0], exc.n_samples), np.nan))
    with pytest.warns(ConvergenceWarning, match="blows up"):
        res = estimate(_canonical(0.01), model)
    assert not res.converged and res.E_z == math.inf and res.cov is None


# --------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------
def _data(t, x, z):
    return Dataset(t=t, x=x, z=z)


def test_bad_input_raises_clear_errors():
    good = _canonical(0.01)
    t = good.t
    with pytest.raises(ValueError, match="data.x is constant"):
        estimate(_data(t, np.ones_like(t), good.z))
    with pytest.raises(ValueError, match="data.z is all zero"):
        estimate(_data(t, good.x, np.zeros_like(t)))
    bad = _canonical(0.01)
    bad.z[10] = np.nan  # mutated after construction
    with pytest.raises(ValueError, match=r"data.z has 1 non-finite value"):
        estimate(bad)
    short = synthetic(get_model("present"), CANONICAL_TRUTH, harmonic(1.0, 3.0, cycles=0.4))
    with pytest.raises(ValueError, match="1 velocity reversal"):
        estimate(short)
    with pytest.raises(ValueError, match="m0 must be > 0"):
        estimate(good, m0=0.0)
    with pytest.raises(ValueError, match="n0 must be > 0"):
        estimate(good, n0=-1.0)
    with pytest.raises(ValueError, match="form must be one of"):
        estimate(good, form="spline")
    with pytest.raises(ValueError, match="unknown model"):
        estimate(good, "wen")
    with pytest.raises(TypeError, match="data must be a bayes_bw.Dataset"):
        estimate(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="excitation must have the sample times"):
        estimate(good, excitation=harmonic(1.0, 3.0, cycles=5))
    with pytest.raises(ValueError, match="weights must be"):
        estimate(good, weights="inverse")
    with pytest.raises(ValueError, match="grid entries must be"):
        multistart(good, grid=[0.4])


def test_input_model_selects_one_harmonic_for_a_noisy_sine_and_three_for_a_distorted_one():
    t = np.arange(667) / 200.0
    rng = np.random.default_rng(0)
    for eps in (0.01, 0.05, 0.10):
        d = _canonical(eps, seed=5)
        assert select_harmonics(d.t, d.x, 3.0) == 1
    x = np.sin(2 * np.pi * 3 * t) + 0.03 * np.sin(2 * np.pi * 9 * t + 0.3)
    x = x + 0.05 * np.abs(x) * rng.standard_normal(t.size)
    assert select_harmonics(t, x, 3.0) == 3
    exc = input_model(_canonical(0.05, seed=5))
    assert exc.info["method"] == "fourier" and exc.info["harmonics"] == 1
    # the same input model wherever it is built: Dataset.excitation, measured, the likelihood
    d = _canonical(0.05, seed=5)
    assert d.excitation().info["harmonics"] == 1 and d.excitation().info["harmonics_selected_by"] == "bic"
    assert d.excitation(harmonics=5).info["harmonics"] == 5
    from bayes_bw.likelihood import LogPosterior

    np.testing.assert_array_equal(LogPosterior.from_data(d).excitation.xdot, exc.xdot)


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
def test_cli_estimate_json(tmp_path, capsys):
    path = _canonical(0.02, seed=7).to_csv(tmp_path / "d.csv")
    assert main(["estimate", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("model", "params", "stage1", "E_z", "converged", "cov"):
        assert key in out
    assert out["model"] == "present" and out["converged"] is True
    assert set(out["params"]) == set(NAMES)
    assert abs(out["params"]["n"] - 3.0) < 0.15
    assert main(["estimate", str(path), "--model", "bw", "--n0", "2"]) == 0
    assert "BoucWen (bw)" in capsys.readouterr().out


def test_cli_estimate_multistart(tmp_path, capsys):
    path = _canonical(0.01, seed=8).to_csv(tmp_path / "d.csv")
    assert main(["estimate", str(path), "--multistart", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["multistart"]) == len(TABLE4_GRID) and out["converged"]


def test_cli_estimate_bad_input_is_one_line_exit_2(tmp_path, capsys):
    d = _canonical(0.01)
    const = Dataset(t=d.t, x=np.full_like(d.t, 0.3), z=d.z)
    p1 = const.to_csv(tmp_path / "const.csv")
    assert main(["estimate", str(p1)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "x is constant" in err and "Traceback" not in err
    p2 = tmp_path / "nan.csv"
    p2.write_text("t,x,z\n0,0,0\n0.005,0.1,nan\n")
    assert main(["estimate", str(p2)]) == 2
    assert "NaN" in capsys.readouterr().err
    p3 = Dataset(t=d.t, x=d.x, z=np.zeros_like(d.t)).to_csv(tmp_path / "zero.csv")
    assert main(["estimate", str(p3)]) == 2
    assert "z is all zero" in capsys.readouterr().err
    short = synthetic(get_model("present"), CANONICAL_TRUTH, harmonic(1.0, 3.0, cycles=0.4))
    p4 = short.to_csv(tmp_path / "short.csv")
    assert main(["estimate", str(p4)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "velocity reversal" in err
    path = d.to_csv(tmp_path / "d.csv")
    assert main(["estimate", str(path), "--m0", "-1"]) == 2
    assert "m0 must be > 0" in capsys.readouterr().err
    assert main(["estimate", str(tmp_path / "missing.csv")]) == 2
    assert "not found" in capsys.readouterr().err


# --------------------------------------------------------------------------
# parametric bootstrap: the uncertainty with the input noise
# --------------------------------------------------------------------------
def test_bootstrap_with_an_exact_input_agrees_with_the_jacobian_standard_errors():
    """With the input exact and noise on z alone the Jacobian covariance is complete (see
    test_covariance_matches_the_scatter_over_seeds), so the bootstrap's sd must match it:
    for B = 40 Gaussian draws, 39 sd^2 / se^2 is chi-square(39); the two-sided band at
    family alpha 0.01 with Bonferroni over 6 parameters is sd / se in [0.63, 1.45]."""
    from scipy import stats

    from bayes_bw.estimate import bootstrap

    data = synthetic(get_model("present"), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=3, noise_on="z")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no InputNoiseWarning either
        boot = bootstrap(data, replicates=40, seed=1, excitation=harmonic(1.0, 3.0))
    assert boot.eps_x == 0.0 and abs(boot.eps_z / 0.05 - 1) < 0.1
    assert boot.n_failed == 0 and boot.draws.shape == (40, 6)
    a = 0.01 / 6
    lo, hi = np.sqrt(stats.chi2.ppf([a / 2, 1 - a / 2], 39) / 39)
    ratio = np.array([boot.std[k] / boot.estimate.std[k] for k in NAMES])
    assert np.all((ratio > lo) & (ratio < hi)), dict(zip(NAMES, ratio.round(2)))


def test_bootstrap_measures_the_input_noise_of_a_sweep():
    """The Table 6 sweep at 1 % noise on x and z, smoothing-spline input model: the
    estimate is many Jacobian standard errors from the truth (beta 33, n 24 on seed 0),
    and the bootstrap says so -- an InputNoiseWarning, and the truth within 3 bootstrap
    rmse of the estimate for every parameter (3 sd of a calibrated uncertainty)."""
    from bayes_bw.estimate import bootstrap
    from bayes_bw.exceptions import InputNoiseWarning

    data = synthetic(get_model("present"), TABLE6, swept_sine(1.0, 10.0, 20.0), noise=0.01, seed=0)
    with pytest.warns(InputNoiseWarning, match="understates the uncertainty"):
        boot = bootstrap(data, replicates=10, seed=0)
    est = boot.estimate
    truth = np.array([TABLE6[k] for k in NAMES])
    err = est.params.to_array() - truth
    se = np.array([est.std[k] for k in NAMES])
    rmse = np.array([boot.rmse[k] for k in NAMES])
    assert np.max(np.abs(err) / se) > 10
    assert np.all(np.abs(err) < 3 * rmse), dict(zip(NAMES, (err / rmse).round(2)))
    # The noise level on x from fourth differences, not from the smoother's residuals
    # (0.0078 for 0.01). Tolerance: d4 = e_k - 4 e_k+1 + 6 e_k+2 - 4 e_k+3 + e_k+4 has
    # variance 70 var(e) and lag correlations -0.8, 0.4, -0.11, 0.014, so the sum of d4^2
    # over N = 4000 samples has relative sd sqrt(2 (1 + 2 sum rho^2) / N) = 3.6 % and eps
    # 1.8 % (somewhat more with the |x| weighting); the signal adds (omega dt)^4 <= 1 % of
    # x at 10 Hz. 10 % is about 4.5 sd beyond that leakage.
    assert abs(boot.eps_x / 0.01 - 1) < 0.1
    d = boot.to_dict()
    assert d["replicates"] == 10 and set(d["rmse"]) == set(NAMES) and len(d["cov"]) == 6


def test_bootstrap_bad_input():
    from bayes_bw.estimate import bootstrap

    data = _canonical(0.05, seed=1)
    with pytest.raises(ValueError, match="replicates must be >= 2"):
        bootstrap(data, replicates=1)
    with pytest.raises(TypeError, match="result must be an EstimateResult"):
        bootstrap(data, result={"c": 1})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        failed = estimate(data, max_nfev=1)
    with pytest.raises(ValueError, match="did not converge"):
        bootstrap(data, result=failed)


def test_cli_estimate_bootstrap(tmp_path, capsys):
    path = _canonical(0.05, seed=7).to_csv(tmp_path / "d.csv")
    assert main(["estimate", str(path), "--bootstrap", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["bootstrap"]["replicates"] == 5 and set(out["bootstrap"]["std"]) == set(NAMES)
    assert main(["estimate", str(path), "--bootstrap", "1"]) == 2
    assert "--bootstrap: needs at least 2 replicates, got 1" in capsys.readouterr().err

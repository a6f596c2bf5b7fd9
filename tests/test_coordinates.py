"""Sampling coordinates, priors in the record's units, and the named constraint sets."""

from __future__ import annotations

import dataclasses
import math
import warnings

import emcee
import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, BoucWen, Dataset, harmonic, synthetic
from bayes_bw._run import default_moves
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.likelihood import (
    Coordinates,
    DataScale,
    LogDensity,
    LogPosterior,
    Prior,
    SampledTarget,
    default_coordinates,
)
from bayes_bw.models import get_model
from bayes_bw.sampler import _start_centre, sample

SCALE = DataScale(x=0.3, v=7.0, z=3.0)  # far from 1, so that every scale enters the transforms
TRUTH = np.r_[[CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")], 0.05]


def _rows(rng, size=50):
    return TRUTH * (1 + 0.2 * rng.standard_normal((size, 7)))


# -- the transform ---------------------------------------------------------------------
def test_scale_free_coordinates_names_and_round_trip():
    co = default_coordinates(Prior("present"), SCALE)
    assert co.names == ("log_c_v", "m", "log_alpha_s", "beta_s", "gamma_s", "n", "log_eps")
    th = np.abs(_rows(np.random.default_rng(0)))
    np.testing.assert_allclose(co.from_sampling(co.to_sampling(th)), th, rtol=1e-13)
    # the damping coordinate is the log of the damping force at the rms velocity over the rms force
    u = co.to_sampling(TRUTH[None])[0]
    assert u[0] == pytest.approx(math.log(TRUTH[0] * SCALE.v ** TRUTH[1] / SCALE.z), rel=1e-13)
    assert u[3] == pytest.approx(TRUTH[3] * SCALE.x * SCALE.z ** (TRUTH[5] - 1), rel=1e-13)
    assert default_coordinates(Prior("present"), kind="paper").is_identity


@pytest.mark.parametrize("kind", ["scale-free", "log"])
def test_log_jacobian_equals_the_numerical_determinant(kind):
    """Independent truth: log |det| of the central-difference Jacobian of from_sampling."""
    co = default_coordinates(Prior("present"), SCALE, kind=kind)
    for th in np.abs(_rows(np.random.default_rng(1), 5)):
        u = co.to_sampling(th[None])[0]
        h = 1e-6 * np.maximum(1.0, np.abs(u))
        jac = np.empty((7, 7))
        for j in range(7):
            du = np.zeros(7)
            du[j] = h[j]
            jac[:, j] = (co.from_sampling((u + du)[None])[0] - co.from_sampling((u - du)[None])[0]) / (2 * h[j])
        assert co.log_jacobian(u[None])[0] == pytest.approx(np.linalg.slogdet(jac)[1], abs=1e-6)


def test_non_positive_prior_support_is_sampled_linearly():
    co = default_coordinates(Prior("present", priors={"c": (-0.1, 1.0)}, constraints="none"), SCALE)
    assert co.names[0] == "c_v"
    co = default_coordinates(Prior("present", priors={"alpha": (-1.0, 10.0)}, constraints="none"), SCALE)
    assert co.names[2] == "alpha_s"


class _PriorOnly(LogDensity):
    """The box prior alone, as a log-density in the paper's parameters."""

    def __init__(self, prior):
        self.prior, self.names = prior, prior.names

    def log_prior(self, coords):
        return self.prior(coords)

    def _add_log_likelihood(self, lp, coords):
        return lp


class _NoSlopeJacobian(Coordinates):
    """A wrong Jacobian (the n-dependence of the beta, gamma scale left out): the negative control."""

    def log_jacobian(self, u):
        uu = np.atleast_2d(u)
        return super().log_jacobian(uu) + 2 * math.log(SCALE.z) * uu[:, 5]


def _prior_quartile_errors(coords, prior, seed=3):
    """Sample the prior through ``coords``; per parameter and box quartile, (fraction below - q) / se.

    The box prior's marginals are uniform (log-uniform for eps): a fraction ``q`` of
    the prior lies below its q-quantile. For the MCMC draws, the standard error of
    the fraction below is ``sqrt(q (1 - q) / ESS)`` with ESS the effective sample
    size of the indicator (arviz, walkers as chains).
    """
    import arviz as az

    target = SampledTarget(_PriorOnly(prior), coords)
    rng = np.random.default_rng(seed)
    p0 = target.to_sampling(prior.sample(rng, 32))
    saved = np.random.get_state()  # noqa: NPY002 -- emcee reads the legacy global generator
    np.random.seed(seed)  # noqa: NPY002
    try:
        # the package's mixture (emcee's DE, the corrected snooker: emcee 3.1.6's own snooker is not invariant)
        sampler = emcee.EnsembleSampler(32, 7, target, vectorize=True, moves=default_moves())
        sampler.run_mcmc(p0, 6000, progress=False)
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    u = sampler.get_chain(discard=1000)
    th = coords.from_sampling(u.reshape(-1, 7)).reshape(u.shape)
    errs = []
    for i, (name, bp) in enumerate(prior.bounds.items()):
        for q in (0.25, 0.5, 0.75):
            if bp.kind == "uniform":
                cut = bp.low + q * (bp.high - bp.low)
            else:
                cut = bp.low * (bp.high / bp.low) ** q
            below = (th[:, :, i] < cut).astype(float).T  # (walkers, draws)
            ess = float(az.ess(below))
            errs.append(((below.mean() - q) / math.sqrt(q * (1 - q) / ess), name, q))
    return errs


def test_sampling_the_prior_through_the_transform_gives_the_box_marginals():
    """The exact log-Jacobian: walkers moving in u reproduce the box prior of theta.

    21 checks (7 parameters x 3 quartiles) at |z| <= 4 (two-sided 6e-5 each under the
    normal approximation of the fraction, 1.3e-3 for all together). The negative control
    with the n-term of the beta/gamma scale left out of the Jacobian tilts n's marginal
    by exp(2 (n - 1) log z_rms) and fails.
    """
    prior = Prior("present", constraints="none")  # the box alone, unscaled: uniform marginals
    co = default_coordinates(prior, SCALE)
    errs = _prior_quartile_errors(co, prior)
    worst = max(errs, key=lambda e: abs(e[0]))
    assert abs(worst[0]) <= 4.0, worst
    wrong = _NoSlopeJacobian(co.params, co.transforms, name="wrong")
    bad = max(_prior_quartile_errors(wrong, prior), key=lambda e: abs(e[0]))
    assert abs(bad[0]) > 4.0 and bad[1] == "n", bad


# -- priors in the record's units --------------------------------------------------------
def _converted(data: Dataset, kx: float, kz: float) -> Dataset:
    """The record in other units: x (and its derivatives) times kx, z times kz; everything else as it is."""
    def scaled(a, k):
        return None if a is None else np.asarray(a) * k

    return dataclasses.replace(data, x=data.x * kx, z=data.z * kz, xdot=scaled(data.xdot, kx),
                               xddot=scaled(data.xddot, kx), x_true=scaled(data.x_true, kx),
                               z_true=scaled(data.z_true, kz), truth=None)


def _theta_converted(th: np.ndarray, kx: float, kz: float) -> np.ndarray:
    """Parameters in the units x * kx, z * kz (time unchanged): c z/x^m, alpha z/x, beta 1/(x z^(n-1))."""
    out = np.array(th, dtype=float, copy=True)
    m, n = out[..., 1], out[..., 5]
    out[..., 0] *= kz / kx**m
    out[..., 2] *= kz / kx
    out[..., 3] *= 1 / (kx * kz ** (n - 1))
    out[..., 4] *= 1 / (kx * kz ** (n - 1))
    return out


def test_default_prior_follows_the_units_of_the_record():
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    kx, kz = 1000.0, 250.0
    lp = LogPosterior.from_data(data, excitation=data.excitation())
    lq = LogPosterior.from_data(_converted(data, kx, kz), excitation=_converted(data, kx, kz).excitation())
    rows = np.abs(_rows(np.random.default_rng(5), 200))
    a = lp.prior(rows)
    b = lq.prior(_theta_converted(rows, kx, kz))
    # the same support, and the density changes by the Jacobian of the unit change only
    assert np.array_equal(np.isfinite(a), np.isfinite(b)) and np.isfinite(a).sum() > 50
    jac = np.log(kz / kx ** rows[:, 1]) + np.log(kz / kx) - 2 * np.log(kx * kz ** (rows[:, 5] - 1))
    ok = np.isfinite(a)
    np.testing.assert_allclose(b[ok], a[ok] - jac[ok], rtol=0, atol=1e-9)
    # the box of alpha moves with the units
    assert lq.prior.high[2] == pytest.approx(lp.prior.high[2] * kz / kx, rel=1e-12)


def test_mm_and_n_record_gives_the_same_chain_after_conversion():
    """Scale-free coordinates, priors in the record's units: the same chain, to rounding.

    The two runs see the same sampling coordinates and log-density up to rounding (and a
    constant). Rounding differences of the walkers grow through the ensemble moves (each
    proposal adds gamma times a difference of two walkers; the snooker's, along the unit vector
    of a difference, grows them fastest): measured 3e-15 at the start, 6e-12 at step 50,
    2.7e-8 at step 100, 1.4e-6 at step 135, 0.28 at step 200 (relative; a decision taken the
    other way from there). After 100 steps the chains must agree to 1e-6, and every
    accept/reject decision must be the same. The ensemble moves alone: the default pilot's 200
    steps before the chain would take the rounding differences past that point.
    """
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    kx, kz = 1000.0, 250.0
    other = _converted(data, kx, kz)
    rng = np.random.default_rng(8)
    start = TRUTH * (1 + 0.005 * rng.standard_normal((32, 7)))
    kw = dict(max_steps=100, check_every=100, progress=False, log_likelihood=False, seed=3, moves="ensemble")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        a = sample(data, start=start, sigma0=0.002, **kw)
        b = sample(other, start=_theta_converted(start, kx, kz), sigma0=0.002 * kz, **kw)
    back = _theta_converted(b.chain, 1 / kx, 1 / kz)
    np.testing.assert_allclose(back, a.chain, rtol=1e-6)
    np.testing.assert_array_equal(a.acceptance, b.acceptance)


# -- constraints ---------------------------------------------------------------------------
def _noel_schoukens():
    """The Noel--Schoukens Bouc--Wen benchmark's hysteresis in this notation (z in N, x in m).

    Their zdot = alpha xdot - beta (gamma |xdot| |z|^(nu-1) z + delta xdot |z|^nu) with alpha = 5e4,
    beta = 1e3, gamma = 0.8, delta = -1.1, nu = 1 is Eq. 2 with beta' = 800, gamma' = -1100.
    """
    theta = {"alpha": 5.0e4, "beta": 800.0, "gamma": -1100.0, "n": 1.0}
    data = synthetic("bw", theta, harmonic(1.0e-3, 5.0), noise=0.02, seed=2)
    return theta, data


def test_default_constraints_admit_the_noel_schoukens_set():
    theta, data = _noel_schoukens()
    assert theta["beta"] + theta["gamma"] == -300.0
    point = np.r_[list(theta.values()), 0.02]
    lp = LogPosterior.from_data(data, "bw")
    assert lp.prior.constraint_label == "bounded"
    assert np.isfinite(lp(point[None]))[0]
    strict = LogPosterior.from_data(data, "bw", constraints="bouc-wen-stable")
    assert strict(point[None])[0] == -np.inf
    assert strict.prior.violations(point) == ["constraint beta+gamma>0 (constraints='bouc-wen-stable')"]


def test_the_estimator_box_follows_the_units_and_finds_the_noel_schoukens_set():
    """The two-stage estimate searches the prior's outer box in the record's units, by default and as the
    sampler's start; the model's unscaled box (alpha <= 10) cannot hold this set (alpha = 5e4)."""
    from bayes_bw.estimate import data_scaled_bounds, estimate
    from bayes_bw.sampler import estimate_bounds

    theta, data = _noel_schoukens()
    lp = LogPosterior.from_data(data, "bw")
    box = data_scaled_bounds(get_model("bw"), data, lp.excitation)
    sampler_box = estimate_bounds(lp.prior)
    for name in get_model("bw").param_names:
        assert box[name] == pytest.approx(sampler_box[name], rel=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        unscaled = estimate(data, model="bw", bounds=get_model("bw").default_bounds)
        est = estimate(data, model="bw")
        given = estimate(data, model="bw", bounds=estimate_bounds(lp.prior))
    assert not unscaled.converged and "bound" in unscaled.message
    assert est.converged and est.start["bounds"] == "data-scaled"
    np.testing.assert_allclose(est.params.to_array(), given.params.to_array(), rtol=1e-6)
    # 2 % noise on 1000 samples: the estimate is within a few percent of the truth
    np.testing.assert_allclose(est.params.to_array(), list(theta.values()), rtol=0.05)


def test_a_start_outside_an_active_constraint_is_named():
    theta, data = _noel_schoukens()
    strict = LogPosterior.from_data(data, "bw", constraints="bouc-wen-stable")
    centre, why = _start_centre(strict, BoucWen().params(theta))
    assert centre is None and "constraint beta+gamma>0" in why and "bouc-wen-stable" in why


def test_the_report_names_the_constraint_instead_of_widen_the_prior():
    class Run:
        names = ("alpha", "beta", "gamma", "n", "eps")
        estimate = {"converged": True, "message": "ok"}
        attrs = {"start": "prior", "constraints": "bouc-wen-stable", "converged": True, "message": "",
                 "start_note": "the starting point (estimate) violates constraint beta+gamma>0 "
                               "(constraints='bouc-wen-stable')", "tau": [1.0] * 5, "n_steps": 100}

    from bayes_bw.diagnostics import _estimate_check

    d = _estimate_check(Run())
    assert not d.ok and "constraint beta+gamma>0" in d.message and "--constraint bounded" in d.message
    assert "widen" not in d.message


# -- the resume fingerprint ------------------------------------------------------------------
def test_a_chain_is_not_resumed_in_other_coordinates(tmp_path):
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    h5 = tmp_path / "chain.h5"
    kw = dict(start=CANONICAL_TRUTH, sigma0=0.002, max_steps=100, progress=False, log_likelihood=False,
              max_rhat=None, min_ess=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sample(data, backend=h5, coordinates="paper", **kw)
        with pytest.raises(ValueError, match="differs in: .*coordinates"):
            sample(data, backend=h5, **kw)


def test_bounds_at_a_point_are_those_of_theta():
    prior = Prior("present", scale=SCALE)
    b = prior.bounds_at(TRUTH)
    m, n = TRUTH[1], TRUTH[5]
    assert (b["alpha"].low, b["alpha"].high) == pytest.approx((0.01 * SCALE.z / SCALE.x, 10 * SCALE.z / SCALE.x))
    assert b["c"].high == pytest.approx(1.0 * SCALE.z / SCALE.x**m)
    assert b["beta"].high == pytest.approx(10 / (SCALE.x * SCALE.z ** (n - 1)))
    assert b["n"] == prior.bounds["n"] and b["eps"] == prior.bounds["eps"]
    # the stored description names the point's bounds
    assert prior.to_dict(at=TRUTH)["bounds"]["alpha"]["high"] == pytest.approx(b["alpha"].high)


# -- the command line ------------------------------------------------------------------------
@pytest.mark.parametrize("argv, want", [
    ([], ("bounded", "scale-free")),
    (["--constraint", "bouc-wen-stable"], ("bouc-wen-stable", "scale-free")),
    (["--no-constraints", "--coordinates", "paper"], ("none", "paper")),
])
def test_cli_passes_the_constraint_set_and_coordinates(tmp_path, monkeypatch, capsys, argv, want):
    import bayes_bw.sampler
    from bayes_bw.cli import main

    seen = {}

    def fake_sample(data, model, **kw):
        seen.update(kw)
        raise ValueError("stopped before sampling")

    monkeypatch.setattr(bayes_bw.sampler, "sample", fake_sample)
    assert main(["sample", "harmonic_3hz_5pct", "-o", str(tmp_path / "run"), *argv]) == 2
    assert (seen["constraints"], seen["coordinates"]) == want


def test_cli_unknown_constraint_set_is_one_line_exit_2(tmp_path, capsys):
    from bayes_bw.cli import main

    assert main(["sample", "harmonic_3hz_5pct", "-o", str(tmp_path / "run"), "--constraint", "stable"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--constraint" in err[0] and "bouc-wen-stable" in err[0]


def test_the_start_ball_in_sampling_coordinates_keeps_c_away_from_zero():
    """A ball with c's sd at 40 % of c: in c, a few walkers start next to 0 (m unidentified there);
    drawn in the sampling coordinates, c is log-normal with the same linearised spread."""
    from types import SimpleNamespace

    from bayes_bw.sampler import initial_positions

    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    lp = LogPosterior.from_data(data, excitation=data.excitation())
    theta = TRUTH[:6]
    cov = np.diag((0.01 * theta) ** 2)
    cov[0, 0] = (0.4 * theta[0]) ** 2
    est = SimpleNamespace(params=lp.model.params(theta), cov=cov, converged=True)
    co = default_coordinates(lp.prior, lp.data_scale)
    pos_u, _ = initial_positions(lp, est, 400, np.random.default_rng(0), coordinates=co)
    pos_t, _ = initial_positions(lp, est, 400, np.random.default_rng(0))
    # the Gaussian in c puts walkers at 0 < c < 0.1 c (2.25 to 2.5 sd below: 0.6 % of the draws; seed fixed)
    assert pos_t[:, 0].min() < 0.1 * theta[0]
    logc = np.log(pos_u[:, 0])
    # log-normal: sd of log c is the linearised 0.4 (to sampling error, 4 se of an sd from 400 draws)
    assert abs(np.std(logc) - 0.4) < 4 * 0.4 / np.sqrt(2 * 400)
    assert pos_u[:, 0].min() > 0.1 * theta[0]


@pytest.mark.parametrize("model", ["present", "bw", "coupled"])
def test_the_estimator_box_is_the_outer_box_of_the_prior_support(model):
    """``scaled_box`` (the estimator's default) and the prior's outer box are computed separately; they agree."""
    from bayes_bw.models.units import scaled_box

    mdl = get_model(model)
    prior = Prior(mdl, scale=SCALE)
    box = scaled_box(mdl, SCALE)
    for i, name in enumerate(mdl.param_names):
        assert box[name] == pytest.approx((prior.low[i], prior.high[i]), rel=1e-12), name

"""The sampler's compiled log-density (coordinates, prior, noise arguments, substep rule and kernel) against
the Python implementation it replaces (``SampledTarget.reference``: Coordinates, Prior, LogDensity and
HysteresisModel.loglik_batch, independent code paths over the same definitions).

Tolerance: the compiled path does the same operations in the same order, but its ``exp``, ``log`` and ``pow``
are the C library's, numpy's are its own SIMD versions; the two differ by at most one unit in the last place
(2.2e-16 relative) for a few per cent of arguments. A one-ulp change of theta moves the simulated z by about the
response's sensitivity (|d log z / d log theta| <= ~10 here) times 2.2e-16, and the log-likelihood, a sum of
667 terms of size ~1 whose residuals (z~ - z) are 5 % of z, by about 667 * 2 * 10 * 2.2e-16 / 0.05 ~ 6e-11 in
absolute terms at worst, i.e. ~1e-13 relative to |log p| ~ 1e3 (measured: 2e-14). The tests ask 1e-12
relative: more than that is a different formula, not rounding.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.likelihood import LogPosterior, SampledTarget, _compiled, default_coordinates

RTOL = 1e-12
TRUTH = np.array([CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")])


@pytest.fixture(scope="module")
def data():
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0, cycles=4), noise=0.05, seed=3)


def _target(lp, kind="scale-free"):
    t = SampledTarget(lp, default_coordinates(lp.prior, lp.data_scale, kind=kind))
    assert t.compiled is not None
    return t


def _rows(t, lp, rng, size=400, spread=1.0):
    """Rows in sampling coordinates scattered widely around the truth: some outside the prior box or the
    constraints (``-inf`` from the prior), some that need more substeps, some that blow up."""
    th = np.tile(np.r_[TRUTH[-len(lp.prior.param_names):], [0.05] * (lp.ndim - len(lp.prior.param_names))],
                 (size, 1))
    th[:, : len(lp.prior.param_names)] *= np.exp(spread * rng.standard_normal((size, len(lp.prior.param_names))))
    th[: size // 4, lp.prior.param_names.index("gamma")] *= -3  # softening rows: some are unbounded
    u = t.to_sampling(th)
    u[~np.isfinite(u)] = 0.3
    u += 0.05 * rng.standard_normal(u.shape)
    return np.ascontiguousarray(u)


def _compare(t, u):
    a = t.compiled(u)
    b = t.reference(u)
    assert a.dtype == np.float64 and a.shape == b.shape
    np.testing.assert_array_equal(np.isneginf(a), np.isneginf(b))
    assert np.all(np.isfinite(a) | np.isneginf(a)), "NaN or +inf from the compiled path"
    fin = np.isfinite(b)
    assert fin.sum() >= min(10, b.size)  # finite values compared, not only -inf
    np.testing.assert_allclose(a[fin], b[fin], rtol=RTOL, atol=0)
    return a, b


def _blown_up(lp, t, u):
    """Rows inside the prior support whose simulation blew up (-inf from the likelihood)."""
    prior_ok = np.isfinite(lp.prior(t.from_sampling(u)))
    return prior_ok & np.isneginf(t.reference(u))


def test_compiled_equals_reference_default(data):
    lp = LogPosterior.from_data(data)
    t = _target(lp)
    rng = np.random.default_rng(0)
    u = _rows(t, lp, rng)
    a, b = _compare(t, u)
    prior_inf = ~np.isfinite(lp.prior(t.from_sampling(u)))
    assert 40 < prior_inf.sum() < 360  # both branches of the support check are exercised
    # the substep rule gives several counts among these rows (the per-count groups of the kernel calls)
    *_, s, _ = _compiled.prepare(u, *t.compiled._args)
    assert np.unique(s[~prior_inf]).size > 1
    # blow-ups: rows inside the support that the simulation rejects; with only in-support rows in the call
    # (the one-grid branch, which hands a blown-up row to the retry)
    blown = _blown_up(lp, t, u)
    assert blown.sum() > 0
    s0 = s[blown][0]
    inside = np.vstack([u[blown & (s == s0)][:1], u[~prior_inf & ~blown & (s == s0)][:15]])
    a, b = _compare(t, np.ascontiguousarray(inside))
    assert np.isneginf(a[0]) and np.isfinite(a[1:]).all()
    # the sampler's case: a half-step of 16 rows all inside the support, and the single-row call
    near = t.to_sampling(np.tile(np.r_[TRUTH, 0.05], (16, 1)) * (1 + 0.01 * rng.standard_normal((16, 7))))
    _compare(t, np.ascontiguousarray(near))
    assert t(near[0]) == pytest.approx(float(t.reference(near[:1])[0]), rel=RTOL)
    assert isinstance(t(near[0]), float)
    assert t(np.empty((0, 7))).shape == (0,) == t.reference(np.empty((0, 7))).shape
    # non-finite coordinates: -inf on both paths (emcee refuses them before the call; other callers may not)
    bad = np.ascontiguousarray(np.vstack([near[:2], near[:2]]))
    bad[0, 0], bad[1, 3], bad[2, 6], bad[3, 5] = np.nan, np.inf, -np.inf, np.nan
    np.testing.assert_array_equal(t.compiled(bad), t.reference(bad))
    assert np.isneginf(t.compiled(bad)).all()


def test_compiled_prior_and_jacobian_pieces(data):
    """prepare's prior and log-Jacobian against Prior.__call__ and Coordinates.log_jacobian, row by row."""
    lp = LogPosterior.from_data(data)
    t = _target(lp)
    u = _rows(t, lp, np.random.default_rng(1))
    prior, jac, thk, pars, _, _ = _compiled.prepare(u, *t.compiled._args)
    th = t.from_sampling(u)
    ref = lp.prior(th)
    np.testing.assert_array_equal(np.isneginf(prior), np.isneginf(ref))
    np.testing.assert_allclose(prior[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-14)
    np.testing.assert_allclose(jac, t.coordinates.log_jacobian(u), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(thk, th[:, :6], rtol=1e-15)
    np.testing.assert_allclose(pars[:, 0], th[:, 6], rtol=1e-15)
    np.testing.assert_array_equal(pars[:, 1], 0.0)


@pytest.mark.parametrize("case", ["additive", "mixed", "eps fixed, bouc-wen-stable", "bw", "coupled",
                                  "paper coordinates", "substeps 3", "warmup"])
def test_compiled_equals_reference_variants(data, case):
    kw = {}
    model, kind = "present", "scale-free"
    if case in ("additive", "mixed"):
        kw["noise"] = case
    elif case.startswith("eps fixed"):
        kw.update(eps=0.05, constraints="bouc-wen-stable")
    elif case in ("bw", "coupled"):
        model = case
    elif case == "paper coordinates":
        kind = "paper"
    elif case == "warmup":
        kw["warmup"] = 0.2
    d = data
    if model != "present":
        truth = dict(CANONICAL_TRUTH) if model == "coupled" else {k: CANONICAL_TRUTH[k]
                                                                  for k in ("alpha", "beta", "gamma", "n")}
        d = synthetic(model, truth, harmonic(1.0, 3.0, cycles=4), noise=0.05, seed=3)
    lp = LogPosterior.from_data(d, model, **kw)
    if case == "substeps 3":
        lp = LogPosterior(lp.model, lp.excitation, lp.z, lp.prior, noise=lp.noise, substeps=3)
    t = _target(lp, kind)
    u = _rows(t, lp, np.random.default_rng(2), size=200)
    _compare(t, u)


def test_python_path_where_not_compiled(data):
    """A callable constraint (or any target the compiled path does not reproduce) keeps the Python path."""
    def small_c(p):
        return p["c"] < 0.2

    lp = LogPosterior.from_data(data, constraints=("alpha>0", small_c))
    t = SampledTarget(lp, default_coordinates(lp.prior, lp.data_scale))
    assert t.compiled is None
    u = _rows(t, lp, np.random.default_rng(3), size=50)
    np.testing.assert_array_equal(t(u), t.reference(u))


def test_pickled_target_rebuilds_compiled_path(data):
    lp = LogPosterior.from_data(data)
    t = _target(lp)
    u = _rows(t, lp, np.random.default_rng(4), size=32)
    t2 = pickle.loads(pickle.dumps(t))
    assert "_compiled" not in t2.__dict__
    np.testing.assert_array_equal(t2(u), t(u))
    assert t2.compiled is not None

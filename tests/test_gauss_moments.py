"""Closed-form moments of the damping term under a Gaussian velocity (bayes_bw.likelihood._gauss_moments) and the
filter's ``update_rule="moments"``, against numerical integration."""

import numpy as np
import pytest
from scipy import integrate, stats

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.likelihood import _eiv_general
from bayes_bw.likelihood._gauss_moments import T_SERIES, abs_moment, damping_moments, signed_moment
from bayes_bw.likelihood.eiv import EIVLikelihood

_QUAD = dict(epsabs=0.0, epsrel=1e-13, limit=400)


def _one_sided(t, p):
    """E[(u + t)^p; u + t > 0], u ~ N(0, 1): the integral over y = u + t > 0, split at the density's peak."""
    f = lambda y: y**p * stats.norm.pdf(y - t)  # noqa: E731
    hi = max(t, 0.0) + 40.0
    if t > 0:
        return integrate.quad(f, 0.0, t, **_QUAD)[0] + integrate.quad(f, t, hi, **_QUAD)[0]
    return integrate.quad(f, 0.0, hi, **_QUAD)[0]


# t on both sides of zero, in the series (|t| <= 8) and the asymptotic branch, and on both sides of the switch
_T = [0.0, 1e-3, 0.5, -1.7, 3.0, 5.5, -7.9, T_SERIES - 1e-9, T_SERIES + 1e-9, -8.5, 12.0, 30.0, -100.0]


@pytest.mark.parametrize("p", [-0.5, -0.2, 0.3, 0.8, 1.0, 1.6, 2.0, 3.4])
def test_absolute_and_signed_moments_against_quadrature(p):
    """A_p(t) = M(t) + M(-t) and S_p(t) = M(t) - M(-t) with M the one-sided integral; the error is measured
    relative to A_p(|t|), the scale of both (S_p alone cancels near t = 0). The quadrature's own relative
    error is about 1e-13, and the series and the asymptotic expansion are accurate to 1e-14 (the far side's
    mass beyond |t| = 8 is phi(8) = 5e-15 of the total)."""
    for t in _T:
        a, b = _one_sided(t, p), _one_sided(-t, p)
        scale = a + b
        assert abs(abs_moment(t, p) - (a + b)) <= 1e-12 * scale, (p, t)
        assert abs(signed_moment(t, p) - (a - b)) <= 1e-12 * scale, (p, t)


def test_closed_forms_at_integer_powers():
    """E|u + t|^2 = 1 + t^2 and E[sgn |u + t|^1] = t exactly, in both branches."""
    for t in (0.0, 0.7, -3.0, 9.0, -40.0):
        assert abs_moment(t, 2.0) == pytest.approx(1.0 + t * t, rel=1e-13)
        assert signed_moment(t, 1.0) == pytest.approx(t, rel=1e-13, abs=1e-15)


@pytest.mark.parametrize("mu,s,m", [(0.01, 0.02, 0.7), (-0.3, 0.1, 1.4), (2.0, 1e-4, 0.5), (0.0, 0.3, 0.35)])
def test_damping_moments_against_quadrature(mu, s, m):
    """E g, Cov(v, g) / s^2 and Var g of g = |v|^m sgn(v), v ~ N(mu, s^2), by quadrature in v (split at 0 and
    at mu). kappa by Stein's lemma (m E|v|^(m-1)) must equal the covariance integral."""
    # in u = (v - mu) / s, split at the kink u0 and at the peak; g(v) - g(mu) keeps kappa's integrand free of
    # the cancellation of a large constant where s << |mu|
    g = lambda v: np.sign(v) * abs(v) ** m  # noqa: E731
    edges = sorted({-40.0, 0.0, 40.0, min(max(-mu / s, -40.0), 40.0)})

    def integral(f):
        return sum(integrate.quad(lambda u: f(u) * stats.norm.pdf(u), a, b, **_QUAD)[0]
                   for a, b in zip(edges, edges[1:]))

    eg = integral(lambda u: g(mu + s * u))
    kap = integral(lambda u: u * (g(mu + s * u) - g(mu))) / s
    var = integral(lambda u: (g(mu + s * u) - eg) ** 2)
    got = damping_moments(mu, s, m)
    scale = (abs(mu) + s) ** m
    assert abs(got[0] - eg) <= 1e-11 * scale
    assert got[1] == pytest.approx(kap, rel=1e-9)
    assert got[2] == pytest.approx(var, rel=1e-8, abs=1e-12 * scale**2)


def test_moments_update_against_quadrature_at_the_first_sample():
    """The first sample's update (no prediction): from a correlated Gaussian state whose velocity straddles zero,
    the z~ innovation's mean and variance must be those of the exact moments of h = z_BW + c g(xdot) after the
    (linear) update with x~, computed here by quadrature in xdot with z_BW conditioned on it, and the Eq. 15
    noise variance eps^2 E[h^2]."""
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 0.5, 200.0), noise=0.02, seed=0)
    lik = EIVLikelihood(data, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02), update_rule="moments",
                        sigma0=1e-12, sigma0_x=1e-12)
    theta = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    th, eps = lik._split(theta[None])
    mu0 = np.array([data.x[0] + 1e-3, 0.004, 0.3, 0.01])
    sd = np.array([2e-3, 0.01, 0.5, 0.02])
    corr = np.array([[1, 0.3, 0.1, 0.2], [0.3, 1, 0.2, 0.6], [0.1, 0.2, 1, 0.1], [0.2, 0.6, 0.1, 1]])
    p0 = corr * np.outer(sd, sd)
    _, ll = _eiv_general.filter_batch(lik.model.code, th, eps, np.full(1, lik.q), lik._F, lik._Q, lik._x, lik._z,
                                      lik.dt, mu0, p0, 1e-12, 1e-12, lik._xi_p, lik._w_p, lik._xi_u, lik._w_u, 0, True)
    # the x~ update, exact
    e2 = 0.02**2
    sxx = p0[0, 0] + e2 * (mu0[0] ** 2 + p0[0, 0])
    mu = mu0 + p0[:, 0] * (data.x[0] - mu0[0]) / sxx
    P = p0 - np.outer(p0[:, 0], p0[:, 0]) / sxx
    c, m = theta[0], theta[1]
    mv, sv, mz = mu[1], np.sqrt(P[1, 1]), mu[3]
    beta = P[1, 3] / P[1, 1]
    pdf = lambda v: stats.norm.pdf(v, mv, sv)  # noqa: E731

    def integral(f):
        edges = [mv - 40 * sv, min(0.0, mv), max(0.0, mv), mv + 40 * sv]
        return sum(integrate.quad(lambda v: f(v) * pdf(v), a, b, **_QUAD)[0] for a, b in zip(edges, edges[1:]))

    # h given v: mean mz + beta (v - mv) + c g(v), variance P_zz - beta^2 P_vv
    cond_var = P[3, 3] - beta * P[1, 3]
    hmean = lambda v: mz + beta * (v - mv) + c * np.sign(v) * abs(v) ** m  # noqa: E731
    eh = integral(hmean)
    eh2 = integral(lambda v: hmean(v) ** 2) + cond_var
    assert ll[0, 0, 3] == pytest.approx(data.z[0] - eh, rel=1e-9)
    assert ll[0, 0, 4] == pytest.approx(eh2 - eh**2 + e2 * eh2, rel=1e-9)


def test_moments_rule_without_damping_equals_the_point_rules():
    """Bouc-Wen (no damping term): h = z_BW is linear, every rule's moments are exact, and with floors that do
    not bind the moments rule (which runs in the general kernel) equals the four-state kernel's cubature."""
    data = synthetic("bw", dict(alpha=1.0, beta=0.5, gamma=0.5, n=1.5), swept_sine(1.0, 8.0, 2.0, 200.0),
                     noise=0.02, seed=1)
    point = np.array([1.0, 0.5, 0.5, 1.5, 0.02])
    rows = point * (1 + 0.02 * np.random.default_rng(0).standard_normal((5, 5)))
    # floors far below eps^2 P_zz of the first sample (1e-17; the rules floor E[h^2] and the points' h_i^2)
    kw = dict(q=5e4, start=dict(alpha=1.0, beta=0.5, gamma=0.5, n=1.5, eps=0.02), sigma0=1e-12, sigma0_x=1e-12)
    a = EIVLikelihood(data, "bw", update_rule="moments", **kw).log_likelihood(rows)
    b = EIVLikelihood(data, "bw", update_rule="cubature", **kw).log_likelihood(rows)
    np.testing.assert_allclose(a, b, rtol=1e-10)


def test_bad_update_rule_is_named():
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 0.5, 200.0), noise=0.02, seed=0)
    with pytest.raises(ValueError, match="update_rule must be 'auto', 'moments' or one of .*got 'exact'"):
        EIVLikelihood(data, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02), update_rule="exact")

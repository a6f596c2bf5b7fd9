"""Fractional absolute moments of a Gaussian, for the damping term's expectations.

The errors-in-variables filter's update with the measured force needs the
mean, the variance and the covariance with the state of ``c |v|^m sgn(v)``
under a Gaussian velocity ``v ~ N(mu, s^2)``. With ``t = mu / s`` and
``u ~ N(0, 1)`` they follow from two functions of ``t``:

* ``A_p(t) = E|u + t|^p`` (``p > -1``), so that ``E|v|^p = s^p A_p(t)``;
* ``S_p(t) = E[sgn(u + t) |u + t|^p]``, so that ``E[|v|^p sgn v] = s^p S_p(t)``.

Splitting the integral at ``v = 0`` and expanding ``exp(t y)`` gives series
whose terms are all positive (no cancellation),

    A_p(t) = 2 phi(t) sum_j t^(2j)     2^((p+2j-1)/2) Gamma((p+2j+1)/2) / (2j)!
    S_p(t) = 2 phi(t) sum_j t^(2j+1)   2^((p+2j)/2)   Gamma((p+2j+2)/2) / (2j+1)!

(``phi`` the standard normal density; these are Kummer's
``1F1(-p/2; 1/2; -t^2/2)`` and ``t 1F1((1-p)/2; 3/2; -t^2/2)`` forms of the
absolute moments, Winkelbauer 2012, arXiv:1209.4340). They are summed for
``|t| <= T_SERIES``. Beyond it the mass on the far side of zero is below
``phi(T_SERIES) ~ 5e-15`` and the asymptotic expansion
``|t|^p sum_j binom(p, 2j) (2j-1)!! t^(-2j)`` (exact for integer ``p``) is
used, with ``S_p = sgn(t) A_p``. Both agree with ``scipy.integrate.quad`` to
about 1e-13 relative (``tests/test_gauss_moments.py``).
"""

from __future__ import annotations

import math

import numba

_FLAGS = dict(cache=True, nogil=True, error_model="numpy")
#: Beyond this ``|mu| / s`` the asymptotic expansion replaces the series.
T_SERIES = 8.0
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


@numba.njit(**_FLAGS)
def _series(t, p, odd):
    """``2 phi(t) sum_j t^k 2^((p+k-1)/2) Gamma((p+k+1)/2) / k!`` over even (``odd=0``) or odd (1) ``k``."""
    t2 = t * t
    term = (t if odd else 1.0) * 2.0 ** (0.5 * (p + odd - 1.0)) * math.gamma(0.5 * (p + odd + 1.0))
    total = term
    j = 0
    while True:
        k = 2.0 * j + odd  # the ratio of term k + 2 to term k
        term *= t2 * (p + k + 1.0) / ((k + 1.0) * (k + 2.0))
        total += term
        j += 1
        if (abs(term) <= 1e-17 * abs(total) and 2.0 * j > t2) or j > 400:
            break
    return 2.0 * _INV_SQRT_2PI * math.exp(-0.5 * t2) * total


@numba.njit(**_FLAGS)
def abs_moment(t, p):
    """``E|u + t|^p`` for ``u ~ N(0, 1)`` and ``p > -1``."""
    if abs(t) <= T_SERIES:
        return _series(t, p, 0)
    return abs(t) ** p * _asymptotic(t * t, p)


@numba.njit(**_FLAGS)
def signed_moment(t, p):
    """``E[sgn(u + t) |u + t|^p]`` for ``u ~ N(0, 1)`` and ``p > -1``."""
    if abs(t) <= T_SERIES:
        return _series(t, p, 1)
    return math.copysign(abs(t) ** p * _asymptotic(t * t, p), t)


@numba.njit(**_FLAGS)
def _asymptotic(t2, p):
    """``sum_j binom(p, 2j) (2j-1)!! t^(-2j)``, summed while its terms fall (``t^2 > 64``)."""
    term = 1.0
    total = 1.0
    for j in range(30):
        nxt = term * (p - 2.0 * j) * (p - 2.0 * j - 1.0) / ((2.0 * j + 2.0) * t2)
        if nxt == 0.0 or abs(nxt) >= abs(term):
            break
        term = nxt
        total += term
        if abs(term) <= 1e-17 * abs(total):
            break
    return total


@numba.njit(**_FLAGS)
def damping_moments(mu, s, m):
    """Moments of ``g = |v|^m sgn(v)`` under ``v ~ N(mu, s^2)``, ``s > 0``, ``m > 0``.

    Returns ``(E g, kappa, var g)`` with ``kappa = Cov(v, g) / s^2 = m E|v|^(m-1)``
    (Stein's lemma; this form has no cancellation where ``|mu| >> s``), so that
    for any ``y`` jointly Gaussian with ``v``, ``Cov(y, g) = kappa Cov(y, v)``.
    Where ``|mu| > T_SERIES s`` (most samples: the velocity is known to a small
    fraction of itself) the three asymptotic sums share one power of ``|mu|``
    and one loop.
    """
    t = mu / s
    if abs(t) <= T_SERIES:
        sm = s ** m
        eg = sm * signed_moment(t, m)
        kappa = m * sm / s * abs_moment(t, m - 1.0)
        egg = sm * sm * abs_moment(t, 2.0 * m)
    else:
        amu = abs(mu)
        am = amu ** m
        it2 = 1.0 / (t * t)
        p1, p0, p2 = m, m - 1.0, 2.0 * m
        a1 = a0 = a2 = 1.0
        s1 = s0 = s2 = 1.0
        for j in range(30):
            tj = 2.0 * j
            f = it2 / (tj + 2.0)
            n1 = a1 * (p1 - tj) * (p1 - tj - 1.0) * f
            n0 = a0 * (p0 - tj) * (p0 - tj - 1.0) * f
            n2 = a2 * (p2 - tj) * (p2 - tj - 1.0) * f
            if abs(n1) >= abs(a1) or abs(n0) >= abs(a0) or abs(n2) >= abs(a2):
                break  # the expansion's smallest term (never reached for |t| > 8 before 1e-17)
            a1, a0, a2 = n1, n0, n2
            s1 += a1
            s0 += a0
            s2 += a2
            if abs(a1) + abs(a0) + abs(a2) <= 1e-17:
                break
        eg = math.copysign(am * s1, mu)
        kappa = m * am / amu * s0
        egg = am * am * s2
    vg = egg - eg * eg
    return eg, kappa, vg if vg > 0.0 else 0.0

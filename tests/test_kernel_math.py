"""The exp2 / log2 of the simulation kernels against exact arithmetic.

The kernels compute ``|z|^n`` as ``exp2(n log2 |z|)`` with their own
``_exp2`` and ``_log2`` (straight-line arithmetic that the compiler turns into
SIMD code). These tests hold both to the accuracy derived in their comments,
against 40-digit ``decimal`` arithmetic, and check the special values that the
blow-up detection of the simulator relies on (inf and NaN must propagate).
"""

from __future__ import annotations

import decimal
import math

import numba
import numpy as np
import pytest

from bayes_bw.models import _kernels

EPS = 2.0**-52  # spacing of doubles at 1
LN2 = decimal.Decimal(2).ln(decimal.Context(prec=40))


# The same compilation flags as the kernels (FMA contraction on), looping over
# an array as the kernels' lane loops do.
@numba.njit(error_model="numpy", fastmath={"contract"})
def _log2_all(x):
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = _kernels._log2(x[i])
    return out


@numba.njit(error_model="numpy", fastmath={"contract"})
def _exp2_all(y):
    out = np.empty_like(y)
    for i in range(y.shape[0]):
        out[i] = _kernels._exp2(y[i])
    return out


@numba.njit(error_model="numpy", fastmath={"contract"})
def _power_all(a, e):
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = _kernels._power(a[i], e[i])
    return out


def _exact(func, values):
    """func(Decimal) -> Decimal at 40 digits, for each float in values."""
    with decimal.localcontext() as ctx:
        ctx.prec = 40
        return [func(decimal.Decimal(float(v))) for v in values]


def _rel_err(got, exact):
    """|got - exact| / |exact| in exact arithmetic, as floats."""
    return np.array([float(abs(decimal.Decimal(float(g)) - e) / abs(e)) for g, e in zip(got, exact)])


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(20240611)


def test_log2_is_accurate(rng):
    """|log2 - exact| <= 2 eps |exact| over the normal range.

    Bound: the fdlibm polynomial gives log(m), |log m| <= ln(2)/2, with less
    than 1 ulp <= eps |log m| of error; times 1/ln 2 (rounded, relative error
    eps/2) that is at most 1.5 eps |log2 m|, and adding the integer exponent
    rounds once more (eps/2 of the result). |log2 m| <= |result| (the
    exponent is 0 or |log2 m| <= 1/2 <= |result|), so the total is <= 2 eps.
    Measured: 1.4 ulp at most.
    """
    x = np.concatenate([
        np.exp(rng.uniform(math.log(2.3e-308), math.log(1.7e308), 1500)),
        rng.uniform(0.5, 2.0, 1000),  # around log2 x = 0, where relative accuracy is hardest
        1.0 + rng.uniform(-1e-6, 1e-6, 200),
    ])
    got = _log2_all(x)
    exact = _exact(lambda d: d.ln() / LN2, x)
    keep = [i for i, e in enumerate(exact) if e != 0]
    err = _rel_err(got[keep], [exact[i] for i in keep])
    assert err.max() <= 2 * EPS, err.max() / EPS


def test_exp2_is_accurate(rng):
    """|exp2 - exact| <= eps |exact| on [-1021, 1024).

    Bound: the Taylor remainder is below 1e-18; the last Horner steps
    1 + r (E1 + r (E2 + r q)) round at most 0.5 ulp in the final step plus
    0.5 ulp of the inner bracket scaled by |r| <= 1/2 times E1 / 1 < 0.7, and the
    higher terms (Estrin's tree) reach the result scaled by |r|^3 <= 1/8;
    scaling by 2^k is exact. Together < 0.8 ulp < eps relative. Measured: 0.74 ulp.
    """
    y = np.concatenate([rng.uniform(-1021.0, 1024.0, 1500), rng.uniform(-1.0, 1.0, 1000),
                        rng.uniform(-1e-9, 1e-9, 200)])
    y = y[y < 1023.999]
    got = _exp2_all(y)
    exact = _exact(lambda d: (d * LN2).exp(), y)
    err = _rel_err(got, exact)
    assert err.max() <= EPS, err.max() / EPS


def test_power_is_as_accurate_as_exp_log(rng):
    """a^e = exp2(e log2 a): relative error <= ln 2 (2.5 eps |e log2 a|) + 2 eps.

    The error of y = e log2 a is |e| times that of log2 a (2 eps |log2 a|) plus
    one rounding (eps/2 |y|); 2^y turns an absolute error d of y into a
    relative error ln(2) d, and adds its own eps. The parameter ranges are
    those of the models (|z| and |xdot| up to 1e3, exponents 0.05 to 10).
    """
    a = np.exp(rng.uniform(math.log(1e-30), math.log(1e3), 2000))
    e = rng.uniform(0.05, 10.0, 2000)
    got = _power_all(a, e)
    exact = [(ee * aa.ln()).exp() for aa, ee in zip(_exact(lambda d: d, a), _exact(lambda d: d, e))]
    err = _rel_err(got, exact)
    y = np.abs(e * np.log2(a))
    bound = math.log(2) * 2.5 * EPS * y + 2 * EPS
    assert np.all(err <= bound), np.max(err / bound)


def test_exact_powers_of_two():
    k = np.arange(-1021, 1024, dtype=float)
    np.testing.assert_array_equal(_exp2_all(k), 2.0**k)
    np.testing.assert_array_equal(_log2_all(2.0**k), k)


def test_special_values():
    """What the blow-up detection needs: inf and NaN propagate, 0 gives 0 power."""
    inf, nan = math.inf, math.nan
    log2 = _log2_all(np.array([0.0, -0.0, 5e-324, 1e-310, inf, nan, 1.0]))
    np.testing.assert_array_equal(log2[:5], [-inf, -inf, -inf, -inf, inf])  # subnormals flushed to zero
    assert math.isnan(log2[5]) and log2[6] == 0.0
    exp2 = _exp2_all(np.array([-inf, inf, nan, 1100.0, 1024.0, -1022.0, -1100.0, 0.0]))
    np.testing.assert_array_equal(exp2[[0, 1, 3, 4, 5, 6, 7]], [0.0, inf, inf, inf, 0.0, 0.0, 1.0])
    assert math.isnan(exp2[2])
    assert _exp2_all(np.array([1023.9]))[0] == pytest.approx(2.0**1023.9, rel=1e-15)
    p = _power_all(np.array([0.0, 0.0, inf, nan, 2.0]), np.array([3.0, 0.5, 2.0, 2.0, nan]))
    assert p[0] == 0.0 and p[1] == 0.0 and p[2] == inf
    assert math.isnan(p[3]) and math.isnan(p[4])


def test_pure_python_versions_agree(rng):
    """The .py_func versions (no FMA) give the compiled results to 1 ulp."""
    x = np.exp(rng.uniform(-700, 700, 300))
    y = rng.uniform(-1000, 1000, 300)
    py_log2 = np.array([_kernels._log2.py_func(float(v)) for v in x])
    py_exp2 = np.array([_kernels._exp2.py_func(float(v)) for v in y])
    np.testing.assert_allclose(py_log2, _log2_all(x), rtol=2 * EPS, atol=0)
    np.testing.assert_allclose(py_exp2, _exp2_all(y), rtol=2 * EPS, atol=0)
    assert _kernels._log2.py_func(0.0) == -math.inf and math.isnan(_kernels._exp2.py_func(math.nan))


@numba.njit(error_model="numpy", fastmath={"contract"})
def _damping_log_all(v, c, m):
    out = np.empty_like(v)
    for i in range(v.shape[0]):
        out[i] = _kernels._damping_log(v[i], _kernels._log2(abs(v[i])), c, m)
    return out


@pytest.mark.parametrize("m", [0.05, 0.6, 1.0, 2.0])
def test_damping_from_log_matches_reference(rng, m):
    """The kernels' c |v|^m sgn(v) from log2 |v| equals the reference form (C library pow)."""
    v = np.concatenate([rng.normal(0.0, 20.0, 500), [0.0, -0.0, 1e-12, -3.0]])
    fast = _damping_log_all(v, 0.05, m)
    ref = np.array([_kernels._damping(vv, 0.05, m) for vv in v])
    np.testing.assert_allclose(fast, ref, rtol=8 * EPS, atol=0)
    assert fast[-4] == 0.0 and fast[-3] == 0.0

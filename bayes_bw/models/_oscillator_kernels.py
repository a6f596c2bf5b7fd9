"""Compiled simulation kernels of the force-driven hysteretic oscillators.

The equation of motion is

    mass yddot + damping ydot + stiffness y + z = u(t),

with z the restoring force of one of the hysteresis models of
:mod:`bayes_bw.models._kernels`, driven by the velocity ``ydot`` (which is
now a state, not an input). The state ``(y, ydot, w)`` (``w`` the Bouc--Wen
state) is integrated with the classical fourth-order Runge--Kutta method.

Parameters arrive as a float array in the order
``(mass, damping, stiffness, c, m, alpha, beta, gamma, n)`` and the model as
the integer code of :mod:`bayes_bw.models._kernels` (``BOUC_WEN`` ignores
``c`` and ``m``).

Input
-----
The input force is given on a uniform grid of spacing ``dt`` and held
between its samples either linearly (``HOLD_LINEAR``: ``u`` piecewise linear,
the natural reading of a sampled force and exact for a record that was
upsampled to this grid) or constantly (``HOLD_ZERO``: a zero-order hold, the
output of a digital-to-analogue converter). Each input interval is cut into
``substeps`` equal Runge--Kutta steps; the input is smooth inside an interval,
so its kinks fall on step boundaries and cost no order of accuracy.

Sign changes
------------
The right-hand side has kinks where the velocity changes sign (``|ydot|``)
and where the Bouc--Wen argument does (``|z|^n``, a kink for ``n = 1``, the
benchmark's value); a step that straddles one is only second-order accurate.
A step over which either switching function changes sign is therefore taken
again in pieces, split at the sign change: its time is the root of the cubic
Hermite interpolant of the function through the two ends of the step (values
and rates), refined by one Newton step on a re-integration to that time. The
function just zeroed is not split on in the next piece.

A parameter set whose state leaves the finite range returns NaN from the
first bad sample on (no exception, so that a sampler can reject it).

The parameter sets of a batch are independent rows, integrated in parallel
(``prange`` over the rows); within a row the loop is scalar, because every row
splits its steps at its own reversal times.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._kernels import BLOWUP, BOUC_WEN, COUPLED, PRESENT, _power  # noqa: F401  (codes re-exported)

#: Hold of the input between its samples.
HOLD_LINEAR = 0
HOLD_ZERO = 1

#: Most splits of one step at sign changes (the rest of the step is then taken whole).
MAX_SPLITS = 4

#: Number of parameters in the kernel's parameter vector.
N_THETA = 9

_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_jit = numba.njit(**_FLAGS)
_inline = numba.njit(inline="always", **_FLAGS)


@_inline
def _signed_power(v, c, m):
    """``c |v|^m sgn(v)`` (0 at ``v = 0``)."""
    if v == 0.0:
        return 0.0
    return c * math.copysign(_power(abs(v), m), v)


@_inline
def _bw(v, z, alpha, beta, gamma, n):
    """Right-hand side of Eq. 2 at velocity ``v`` and state ``z`` (``|z|^n`` exact
    and without the exp2/log2 pair at ``n = 1``, the benchmark's value)."""
    p = abs(z) if n == 1.0 else _power(abs(z), n)
    return alpha * v - beta * abs(v) * math.copysign(p, z) - gamma * v * p


@_inline
def _rhs(code, th, u, y, v, w):
    """Time derivatives ``(ydot, yddot, wdot)`` and the total restoring force z."""
    if code == BOUC_WEN:
        z = w
        wdot = _bw(v, w, th[5], th[6], th[7], th[8])
    else:
        z = w + _signed_power(v, th[3], th[4])
        if code == COUPLED:
            wdot = _bw(v, z, th[5], th[6], th[7], th[8])
        else:
            wdot = _bw(v, w, th[5], th[6], th[7], th[8])
    a = (u - th[1] * v - th[2] * y - z) / th[0]
    return v, a, wdot, z


@_inline
def _input(u0, slope, s):
    """The input at time ``s`` after the start of its interval."""
    return u0 + slope * s


@_jit
def _rk4(code, th, u0, slope, s0, h, y, v, w):
    """One classical Runge--Kutta step of length ``h`` from time ``s0`` in the
    input interval; returns the new ``(y, v, w)``."""
    ua = _input(u0, slope, s0)
    ub = _input(u0, slope, s0 + 0.5 * h)
    uc = _input(u0, slope, s0 + h)
    k1y, k1v, k1w, _ = _rhs(code, th, ua, y, v, w)
    k2y, k2v, k2w, _ = _rhs(code, th, ub, y + 0.5 * h * k1y, v + 0.5 * h * k1v, w + 0.5 * h * k1w)
    k3y, k3v, k3w, _ = _rhs(code, th, ub, y + 0.5 * h * k2y, v + 0.5 * h * k2v, w + 0.5 * h * k2w)
    k4y, k4v, k4w, _ = _rhs(code, th, uc, y + h * k3y, v + h * k3v, w + h * k3w)
    y1 = y + h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
    v1 = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    w1 = w + h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    return y1, v1, w1


@_inline
def _events(code, th, u, y, v, w):
    """The two switching functions and their time derivatives: the velocity
    (``|ydot|`` in Eq. 2) and the argument of ``|z|`` in the Bouc--Wen terms
    (``w``, or the total z for Eq. 5, whose rate is approximated by ``wdot``)."""
    _, a, wdot, z = _rhs(code, th, u, y, v, w)
    g = z if code == COUPLED else w
    return v, a, g, wdot


@_inline
def _argument(code, th, v, w):
    """The argument of ``|z|^n`` in the Bouc--Wen terms."""
    return w + _signed_power(v, th[3], th[4]) if code == COUPLED else w


@_jit
def _hermite_root(v0, d0, v1, d1):
    """Root in ``(0, 1)`` of the cubic Hermite interpolant with ``p(0) = v0``,
    ``p'(0) = d0``, ``p(1) = v1``, ``p'(1) = d1``, given ``v0 v1 < 0``.

    Safeguarded Newton iteration (bisection whenever Newton leaves the
    bracket); 40 iterations at most, far more than the few that converge it.
    """
    lo = 0.0
    hi = 1.0
    plo = v0
    x = v0 / (v0 - v1)  # the secant root as the first guess
    for _ in range(40):
        x2 = x * x
        x3 = x2 * x
        p = (2 * x3 - 3 * x2 + 1) * v0 + (x3 - 2 * x2 + x) * d0 + (-2 * x3 + 3 * x2) * v1 + (x3 - x2) * d1
        if p == 0.0:
            return x
        if (p > 0.0) == (plo > 0.0):
            lo = x
            plo = p
        else:
            hi = x
        dp = (6 * x2 - 6 * x) * v0 + (3 * x2 - 4 * x + 1) * d0 + (-6 * x2 + 6 * x) * v1 + (3 * x2 - 2 * x) * d1
        xn = x - p / dp if dp != 0.0 else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) < 1e-15:
            return xn
        x = xn
    return x


@_jit
def _step(code, th, u0, slope, s0, h, y, v, w):
    """A step of length ``h`` from time ``s0``, split at every sign change of
    the velocity and of the Bouc--Wen argument inside it (at most
    ``MAX_SPLITS``), each located to fourth order and refined by one Newton
    step on a re-integration to it."""
    s = s0
    rest = h
    skip = -1  # the switching function that was just zeroed: not split on again at once
    for _ in range(MAX_SPLITS + 1):
        y1, v1, w1 = _rk4(code, th, u0, slope, s, rest, y, v, w)
        # the switching functions are cheap; their rates are computed only on a sign change
        ca = skip != 0 and v * v1 < 0.0
        cb = skip != 1 and _argument(code, th, v, w) * _argument(code, th, v1, w1) < 0.0
        if not (ca or cb):
            return y1, v1, w1
        ga0, da0, gb0, db0 = _events(code, th, _input(u0, slope, s), y, v, w)
        ga1, da1, gb1, db1 = _events(code, th, _input(u0, slope, s + rest), y1, v1, w1)
        xa = _hermite_root(ga0, rest * da0, ga1, rest * da1) if ca else 2.0
        xb = _hermite_root(gb0, rest * db0, gb1, rest * db1) if cb else 2.0
        if xa >= 1.0 and xb >= 1.0:
            return y1, v1, w1
        which = 0 if xa <= xb else 1
        hs = min(xa, xb) * rest
        ys, vs, ws = _rk4(code, th, u0, slope, s, hs, y, v, w)
        ga, da, gb, db = _events(code, th, _input(u0, slope, s + hs), ys, vs, ws)
        g = ga if which == 0 else gb
        d = da if which == 0 else db
        if d != 0.0:
            hn = hs - g / d
            if 0.0 < hn < rest:
                hs = hn
                ys, vs, ws = _rk4(code, th, u0, slope, s, hs, y, v, w)
        y, v, w = ys, vs, ws
        s += hs
        rest -= hs
        skip = which
    return _rk4(code, th, u0, slope, s, rest, y, v, w)


@_jit
def _simulate_row(code, th, u, dt, substeps, stride, hold, y0, v0, w0, y_out, v_out, z_out, a_out):
    """Integrate one parameter set; write y, ydot, z and yddot at every
    ``stride``-th input sample (``y_out`` etc. of length ``(len(u) - 1) // stride + 1``)."""
    nout = y_out.shape[0]
    h = dt / substeps
    y = y0
    v = v0
    w = w0
    _, a, _, z = _rhs(code, th, u[0], y, v, w)
    y_out[0] = y
    v_out[0] = v
    z_out[0] = z
    a_out[0] = a
    bad = False
    for j in range(1, nout):
        if not bad:
            for k in range((j - 1) * stride, j * stride):
                u0 = u[k]
                slope = 0.0 if hold == HOLD_ZERO else (u[k + 1] - u[k]) / dt
                for q in range(substeps):
                    y, v, w = _step(code, th, u0, slope, q * h, h, y, v, w)
                if not (abs(y) < BLOWUP and abs(v) < BLOWUP and abs(w) < BLOWUP):
                    bad = True
                    break
        if bad:
            y_out[j] = np.nan
            v_out[j] = np.nan
            z_out[j] = np.nan
            a_out[j] = np.nan
            continue
        # right-continuous: under a zero-order hold the new value applies from t_j on
        _, a, _, z = _rhs(code, th, u[j * stride], y, v, w)
        y_out[j] = y
        v_out[j] = v
        z_out[j] = z
        a_out[j] = a


@numba.njit(cache=True, nogil=True, parallel=True)
def simulate_batch(code, thetas, u, dt, substeps, stride, hold, y0, v0, w0):
    """Simulate many parameter sets in parallel; return y, shape ``(P, N_out)``.

    Parameters
    ----------
    code : int
        ``PRESENT``, ``COUPLED`` or ``BOUC_WEN``.
    thetas : ndarray, shape (P, 9)
        Rows ``(mass, damping, stiffness, c, m, alpha, beta, gamma, n)``.
    u : ndarray, shape (K,)
        Input force on the integration grid (spacing ``dt``).
    dt : float
    substeps : int
        Runge--Kutta steps per input interval.
    stride : int
        Output every ``stride``-th input sample; ``(K - 1) % stride == 0``.
    hold : int
        ``HOLD_LINEAR`` or ``HOLD_ZERO``.
    y0, v0, w0 : float
        Initial displacement, velocity and Bouc--Wen state.
    """
    npar = thetas.shape[0]
    nout = (u.shape[0] - 1) // stride + 1
    y = np.empty((npar, nout))
    for i in numba.prange(npar):
        vv = np.empty(nout)
        zz = np.empty(nout)
        aa = np.empty(nout)
        _simulate_row(code, thetas[i], u, dt, substeps, stride, hold, y0, v0, w0, y[i], vv, zz, aa)
    return y


@_jit
def simulate_components(code, theta, u, dt, substeps, stride, hold, y0, v0, w0):
    """Simulate one parameter set; return ``(y, ydot, z, yddot)`` at the output samples."""
    nout = (u.shape[0] - 1) // stride + 1
    y = np.empty(nout)
    v = np.empty(nout)
    z = np.empty(nout)
    a = np.empty(nout)
    _simulate_row(code, theta, u, dt, substeps, stride, hold, y0, v0, w0, y, v, z, a)
    return y, v, z, a

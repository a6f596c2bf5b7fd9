"""Particle-filter reference for the errors-in-variables likelihood (private, not used by the sampler).

The state-space model of :class:`bayes_bw.likelihood.eiv.EIVLikelihood`
(state ``(x, xdot, xddot, z_BW)``, the same transition ``F_k``, process noise
``q Q_k``, initial state and floors) with the Eq. 15 observation densities
evaluated exactly at each particle: ``x~_k ~ N(x_k, max(eps^2 x_k^2,
sigma0_x^2))`` and ``z~_k ~ N(z_k, max(eps^2 z_k^2, sigma0^2))``. A bootstrap
particle filter with systematic resampling when the effective sample size
falls below half the particles (Doucet & Johansen 2011) estimates
``p(x~, z~ | theta)`` without bias; its logarithm is biased low by about half
the estimator's variance, measured by repeating with other seeds.

The path of a particle over an interval: its linear part moves by ``F_k`` plus
a draw of the process noise; ``z_BW`` is integrated in the displacement like
the filter does (one RK4 step per monotone piece, the reversal placed where
the deterministic velocity ``xdot + t xddot`` changes sign), over the
particle's realised displacement.

Random numbers come from ``numpy.random`` seeded per row (numba's per-thread
legacy generator: a ``Generator`` cannot be seeded inside a ``prange``
loop), so rows with the same ``seed`` use common random numbers.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..models._kernels import BOUC_WEN, _power
from ._eiv_kernels import _rk4_x

_FLAGS = dict(cache=True, nogil=True, error_model="numpy")
_LOG_2PI = math.log(2.0 * math.pi)


@numba.njit(**_FLAGS)
def _liu_west(S, h):
    """Shrink the (equally weighted) particles towards their mean and add Gaussian jitter, keeping mean and covariance.

    ``s <- a s + (1 - a) mean + h L e``, ``a = sqrt(1 - h^2)``, ``L L^T`` the particles' covariance (Liu & West 2001).
    """
    npart = S.shape[0]
    mean = np.zeros(4)
    for i in range(npart):
        for a in range(4):
            mean[a] += S[i, a] / npart
    C = np.zeros((4, 4))
    for i in range(npart):
        for a in range(4):
            for b in range(4):
                C[a, b] += (S[i, a] - mean[a]) * (S[i, b] - mean[b]) / npart
    L = np.zeros((4, 4))
    for a in range(4):
        for b in range(a + 1):
            v = C[a, b]
            for j in range(b):
                v -= L[a, j] * L[b, j]
            if a == b:
                L[a, a] = math.sqrt(v) if v > 0 else 0.0
            else:
                L[a, b] = v / L[b, b] if L[b, b] > 0 else 0.0
    sh = math.sqrt(1.0 - h * h)
    for i in range(npart):
        e = np.random.standard_normal(4)  # noqa: NPY002 (numba's per-thread generator)
        for a in range(4):
            v = sh * S[i, a] + (1.0 - sh) * mean[a]
            for b in range(a + 1):
                v += h * L[a, b] * e[b]
            S[i, a] = v


@numba.njit(**_FLAGS)
def _systematic_resample(S, S2, wn, sw, logw):
    """Systematic resampling of the particles ``S`` by the weights ``wn / sw``; equal log-weights after."""
    npart = S.shape[0]
    u = np.random.random() / npart  # noqa: NPY002 (numba's per-thread generator)
    cum = wn[0] / sw
    j = 0
    for i in range(npart):
        t = u + i / npart
        while t > cum and j < npart - 1:
            j += 1
            cum += wn[j] / sw
        for a in range(4):
            S2[i, a] = S[j, a]
    for i in range(npart):
        for a in range(4):
            S[i, a] = S2[i, a]
        logw[i] = -math.log(npart)


@numba.njit(**_FLAGS)
def _pf_row(code, theta, eps, q, F, Q, xobs, zobs, dt, mu0, l0, k0, sx0, sz0, npart, seed, ess_frac, jitter, out_ess):
    np.random.seed(seed)  # noqa: NPY002 (numba's per-thread generator)
    if code == BOUC_WEN:
        c = 0.0
        m = 1.0
    else:
        c = theta[0]
        m = theta[1]
    alpha = theta[2]
    beta = theta[3]
    gamma = theta[4]
    n = theta[5]
    eps2 = eps * eps
    sx2 = sx0 * sx0
    sz2 = sz0 * sz0
    nsamp = xobs.shape[0]
    S = np.empty((npart, 4))
    S2 = np.empty((npart, 4))
    logw = np.full(npart, -math.log(npart))
    wn = np.empty(npart)
    for i in range(npart):
        e = np.random.standard_normal(4)  # noqa: NPY002 (numba's per-thread generator)
        for a in range(4):
            v = mu0[a]
            for b in range(a + 1):
                v += l0[a, b] * e[b]
            S[i, a] = v
    total = 0.0
    L = np.zeros((3, 3))
    for k in range(k0, nsamp):
        if k > k0:
            # Cholesky of q Q_k-1 (3 x 3)
            a00 = q * Q[k - 1, 0, 0]
            a10 = q * Q[k - 1, 1, 0]
            a11 = q * Q[k - 1, 1, 1]
            a20 = q * Q[k - 1, 2, 0]
            a21 = q * Q[k - 1, 2, 1]
            a22 = q * Q[k - 1, 2, 2]
            L[0, 0] = math.sqrt(a00)
            L[1, 0] = a10 / L[0, 0]
            L[1, 1] = math.sqrt(max(a11 - L[1, 0] ** 2, 0.0))
            L[2, 0] = a20 / L[0, 0]
            L[2, 1] = (a21 - L[2, 0] * L[1, 0]) / L[1, 1] if L[1, 1] > 0 else 0.0
            L[2, 2] = math.sqrt(max(a22 - L[2, 0] ** 2 - L[2, 1] ** 2, 0.0))
            f01 = F[k - 1, 0, 1]
            f02 = F[k - 1, 0, 2]
            f11 = F[k - 1, 1, 1]
            f12 = F[k - 1, 1, 2]
            f21 = F[k - 1, 2, 1]
            f22 = F[k - 1, 2, 2]
            for i in range(npart):
                e0 = np.random.standard_normal()  # noqa: NPY002 (numba's per-thread generator)
                e1 = np.random.standard_normal()  # noqa: NPY002 (numba's per-thread generator)
                e2 = np.random.standard_normal()  # noqa: NPY002 (numba's per-thread generator)
                vi = S[i, 1]
                ai = S[i, 2]
                w = S[i, 3]
                n0 = L[0, 0] * e0
                n1 = L[1, 0] * e0 + L[1, 1] * e1
                n2 = L[2, 0] * e0 + L[2, 1] * e1 + L[2, 2] * e2
                dxd = f01 * vi + f02 * ai
                ve = f11 * vi + f12 * ai
                dxt = dxd + n0
                s = 1.0 if vi >= 0.0 else -1.0
                if vi * ve < 0.0:
                    dx1 = 0.5 * vi * vi * dt / (vi - ve)
                    w = _rk4_x(w, dx1, s, alpha, beta, gamma, n)
                    w = _rk4_x(w, dxt - dx1, -s, alpha, beta, gamma, n)
                else:
                    w = _rk4_x(w, dxt, s, alpha, beta, gamma, n)
                S[i, 0] = S[i, 0] + dxt
                S[i, 1] = ve + n1
                S[i, 2] = f21 * vi + f22 * ai + n2
                S[i, 3] = w
        if k == k0 and k0 > 0:
            continue  # the initial particles are the filtering distribution at k0
        # weights
        mx = -np.inf
        for i in range(npart):
            xi = S[i, 0]
            rx = eps2 * xi * xi
            rx = rx if rx > sx2 else sx2
            vi = S[i, 1]
            zi = S[i, 3] + c * math.copysign(_power(abs(vi), m), vi)
            rz = eps2 * zi * zi
            rz = rz if rz > sz2 else sz2
            dxo = xobs[k] - xi
            dzo = zobs[k] - zi
            lw = -0.5 * (2.0 * _LOG_2PI + math.log(rx) + math.log(rz) + dxo * dxo / rx + dzo * dzo / rz)
            if not (lw > -np.inf):
                lw = -np.inf
            logw[i] += lw
            if logw[i] > mx:
                mx = logw[i]
        if not (mx > -np.inf):
            return -np.inf
        # log of the incremental likelihood: log sum W_prev * g = log sum exp(logw) - log sum exp(logw_prev)
        sw = 0.0
        sw2 = 0.0
        for i in range(npart):
            wn[i] = math.exp(logw[i] - mx)
            sw += wn[i]
            sw2 += wn[i] * wn[i]
        # logw was normalised (log-sum-exp 0) after the previous step
        total += mx + math.log(sw)
        for i in range(npart):
            logw[i] -= mx + math.log(sw)
        ess = sw * sw / sw2
        out_ess[k] = ess
        if ess < ess_frac * npart:
            _systematic_resample(S, S2, wn, sw, logw)
            if jitter > 0.0:
                _liu_west(S, jitter)
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def pf_batch(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, l0, k0, sx0, sz0, npart, seeds, ess_frac=0.5,
             jitter=0.0):
    """``log p^(x~, z~ | theta)`` of each row (seed ``seeds[r]``) and the effective sample sizes, (P,), (P, N)."""
    npar = thetas.shape[0]
    total = np.empty(npar)
    ess = np.zeros((npar, xobs.shape[0]))
    for r in numba.prange(npar):
        total[r] = _pf_row(code, thetas[r], eps[r], q[r], F, Q, xobs, zobs, dt, mu0[r], l0[r], k0, sx0, sz0,
                           npart, seeds[r], ess_frac, jitter, ess[r])
    return total, ess


def pf_log_likelihood(lik, coords, npart: int = 4000, seeds=0, q: float | None = None, ess_frac: float = 0.5,
                      start=None, jitter: float = 0.0):
    """Particle-filter estimate of ``log p(x~, z~ | coords)`` on the state-space model of ``lik``.

    ``lik`` is an :class:`~bayes_bw.likelihood.eiv.EIVLikelihood`; ``coords``
    has shape ``(P, ndim)``; ``seeds`` an int (common random numbers for all
    rows) or one per row. ``start``: ``None`` (from the initial state of
    ``lik``) or ``(k0, mu (P, 4), P (P, 4, 4))``, the filtering distribution
    at sample ``k0`` of each row: the estimate is then of
    ``log p(y_k0+1..N | y_0..k0)`` under that distribution.
    Returns ``(log_likelihood (P,), ess (P, N))``.
    """
    if lik._F.shape[1] != 3:
        raise ValueError(f"the particle filter supports the four-state filter (white forcing) only; lik has "
                         f"forcing={lik.forcing!r}")
    th, eps = lik._split(coords)
    p = len(th)
    qq = np.full(p, lik.q if q is None else q, dtype=float)
    seeds = np.broadcast_to(np.asarray(seeds, dtype=np.int64), (p,)).copy()
    if start is None:
        k0, mu, cov = 0, np.broadcast_to(lik.mu0, (p, 4)), np.broadcast_to(lik.P0, (p, 4, 4))
    else:
        k0, mu, cov = start
    l0 = np.ascontiguousarray(np.linalg.cholesky(0.5 * (cov + np.swapaxes(cov, 1, 2))
                                                 + 1e-30 * np.eye(4)))
    with np.errstate(all="ignore"):
        return pf_batch(lik.model.code, th, eps, qq, lik._F, lik._Q, lik._x, lik._z, lik.dt,
                        np.ascontiguousarray(mu, dtype=float), l0, int(k0), lik.sigma0_x, lik.sigma0, int(npart),
                        seeds, float(ess_frac), float(jitter))

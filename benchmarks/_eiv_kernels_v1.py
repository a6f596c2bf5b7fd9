"""Frozen copy of the errors-in-variables filter kernel before its SIMD-block rewrite (one row per thread).

Kept only as the reference of ``benchmarks/bench_eiv_kernel.py`` (old kernel
against new in the same run) and of ``benchmarks/eiv_kernel_reference.py``,
which wrote the stored log-likelihoods of ``tests/data/eiv_kernel_reference.npz``.
It is not part of the package. The original module docstring follows.

Compiled sigma-point Kalman filter of the errors-in-variables likelihood.

The filter of :mod:`bayes_bw.likelihood.eiv`, for a batch of parameter sets: one row
(one parameter set) per iteration of a ``prange`` loop, each row a sequential
pass over the samples. Everything inside the time loop is scalar arithmetic on
preallocated per-row scratch arrays (no allocation per step).

State ``s = (x, xdot, xddot, z_BW)``; the first three follow the integrated
Wiener prior ``d(xddot)/dt = w(t)``, ``E[w(t) w(t')] = q delta(t - t')``, the
last one Eq. 2 / 6b along the input path. Observations ``x~`` (linear in the
state) and ``z~ = z_BW + c |xdot|^m sgn(xdot)`` with the Eq. 15 variances.

Sigma points are used only where the model is nonlinear:

* prediction: the nonlinear map ``z_BW(t_k) -> z_BW(t_k+1)`` depends on
  ``u = (xdot, xddot, z_BW)`` only; it is evaluated at the points
  ``u_i = mu_u + L xi_i`` of a unit point set ``xi`` (``L L^T = P_uu``) and its
  covariance with the whole state follows from the statistical linear
  regression ``beta = L^-T sum_i w_i xi_i (g_i - g_bar)`` (exact for a
  Gaussian state: ``Cov(s, g) = P_su P_uu^-1 Cov(u, g)``);
* the update with ``x~`` is an exact linear Kalman update with the expected
  Eq. 15 variance ``eps^2 (mu_x^2 + P_xx)``;
* the update with ``z~`` uses points in ``u = (xdot, z_BW)`` in the same way,
  with the state-dependent variance averaged over the points.

The point sets are inputs (shape ``(npts, d)`` with weights), so the same
kernel runs the spherical-radial cubature rule (``2 d`` points, degree 3) or a
Gauss--Hermite product rule (``p^d`` points).

Size: ``_filter_row`` is one function of about 260 lines on purpose: it is the
whole time loop of one row, hand-unrolled over the 4-dimensional state so that
numba keeps the mean and covariance entries in registers and allocates nothing
per step; split into helper functions it would pass and return some 20 scalars
per call at every sample.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from bayes_bw.models._kernels import BLOWUP, BOUC_WEN, _power

_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_jit = numba.njit(**_FLAGS)
_inline = numba.njit(inline="always", **_FLAGS)
_LOG_2PI = math.log(2.0 * math.pi)
#: Smallest pivot of the small Cholesky factorisations, relative to the
#: diagonal scale of the state (a state that is known exactly, like z_BW at
#: t = 0, has a zero variance).
_PIVOT_REL = 1.0e-14


@_inline
def _slope(w, s, alpha, beta, gamma, n):
    """``dz_BW/dx`` of Eq. 2 for a displacement moving in direction ``s = +-1``."""
    p = _power(abs(w), n)
    return alpha - gamma * p - beta * s * math.copysign(p, w)


@_jit
def _rk4_x(w, dx, s, alpha, beta, gamma, n):
    """One classical Runge--Kutta step of ``dz_BW/dx`` over ``dx`` in direction ``s``.

    The Bouc--Wen part is rate independent: ``z_BW`` at the end of a monotone
    piece of the input path depends on its displacement only.
    """
    k1 = _slope(w, s, alpha, beta, gamma, n)
    k2 = _slope(w + 0.5 * dx * k1, s, alpha, beta, gamma, n)
    k3 = _slope(w + 0.5 * dx * k2, s, alpha, beta, gamma, n)
    k4 = _slope(w + dx * k3, s, alpha, beta, gamma, n)
    return w + dx / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@_jit
def _filter_row(code, theta, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u,
                iterations, pointwise, ll_row):
    """One parameter set: returns the total log-likelihood; fills ``ll_row`` if ``pointwise``."""
    nsamp = xobs.shape[0]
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
    # transition of the integrated Wiener part and its process noise
    mu = np.empty(4)
    P = np.empty((4, 4))
    Pn = np.empty((4, 4))
    cov = np.empty(4)
    mpr = np.empty(4)
    Ppr = np.empty((4, 4))
    npp = xi_p.shape[0]
    gpt = np.empty(npp)
    wpt = np.empty(npp)
    spt = np.empty(npp)
    dx1pt = np.empty(npp)
    dx2pt = np.empty(npp)
    k1pt = np.empty(npp)
    k2pt = np.empty(npp)
    k3pt = np.empty(npp)
    hpt = np.empty(xi_u.shape[0])
    for i in range(4):
        mu[i] = mu0[i]
        for j in range(4):
            P[i, j] = p0[i, j]
    scale = np.empty(4)
    for i in range(4):
        scale[i] = max(p0[i, i], 1e-300)
    total = 0.0
    npu = xi_u.shape[0]
    for k in range(nsamp):
        if k > 0:
            # ---------------- prediction over [t_k-1, t_k] ----------------
            f01 = F[k - 1, 0, 1]
            f02 = F[k - 1, 0, 2]
            f11 = F[k - 1, 1, 1]
            f12 = F[k - 1, 1, 2]
            f21 = F[k - 1, 2, 1]
            f22 = F[k - 1, 2, 2]
            q00 = q * Q[k - 1, 0, 0]
            q01 = q * Q[k - 1, 0, 1]
            q02 = q * Q[k - 1, 0, 2]
            q11 = q * Q[k - 1, 1, 1]
            q12 = q * Q[k - 1, 1, 2]
            q22 = q * Q[k - 1, 2, 2]
            # Cholesky of P_uu, u = (xdot, xddot, z_BW) = state indices 1, 2, 3
            a11 = P[1, 1]
            a21 = P[2, 1]
            a22 = P[2, 2]
            a31 = P[3, 1]
            a32 = P[3, 2]
            a33 = P[3, 3]
            l11 = math.sqrt(max(a11, _PIVOT_REL * scale[1]))
            l21 = a21 / l11
            l31 = a31 / l11
            l22 = math.sqrt(max(a22 - l21 * l21, _PIVOT_REL * scale[2]))
            l32 = (a32 - l31 * l21) / l22
            l33 = math.sqrt(max(a33 - l31 * l31 - l32 * l32, _PIVOT_REL * scale[3]))
            mv = mu[1]
            ma = mu[2]
            mw = mu[3]
            # the points, and the displacement of each over the interval up to its
            # first velocity reversal (dx1; dx2 after it, 0 without a reversal)
            for i in range(npp):
                e1 = xi_p[i, 0]
                e2 = xi_p[i, 1]
                e3 = xi_p[i, 2]
                vi = mv + l11 * e1
                ai = ma + l21 * e1 + l22 * e2
                wpt[i] = mw + l31 * e1 + l32 * e2 + l33 * e3
                dxt = f01 * vi + f02 * ai
                ve = f11 * vi + f12 * ai
                rev = vi * ve < 0.0
                # up to the reversal of the velocity, taken linear in t over the interval
                dx1 = 0.5 * vi * vi * dt / (vi - ve) if rev else dxt
                dx1pt[i] = dx1
                dx2pt[i] = dxt - dx1 if rev else 0.0
                spt[i] = 1.0 if vi >= 0.0 else -1.0
            # one RK4 step of dz_BW/dx over dx1, stage by stage over the points
            # (independent chains: the loops are free of branches and calls)
            gbar = 0.0
            dbar = 0.0  # mean dz_BW/dx at the start (carries the process noise of x into z_BW)
            for i in range(npp):
                k1pt[i] = _slope(wpt[i], spt[i], alpha, beta, gamma, n)
                dbar += w_p[i] * k1pt[i]
            for i in range(npp):
                k2pt[i] = _slope(wpt[i] + 0.5 * dx1pt[i] * k1pt[i], spt[i], alpha, beta, gamma, n)
            for i in range(npp):
                k3pt[i] = _slope(wpt[i] + 0.5 * dx1pt[i] * k2pt[i], spt[i], alpha, beta, gamma, n)
            for i in range(npp):
                k4 = _slope(wpt[i] + dx1pt[i] * k3pt[i], spt[i], alpha, beta, gamma, n)
                gpt[i] = wpt[i] + dx1pt[i] / 6.0 * (k1pt[i] + 2.0 * k2pt[i] + 2.0 * k3pt[i] + k4)
            # the rest of the interval after a reversal (rare: points next to xdot = 0)
            for i in range(npp):
                if dx2pt[i] != 0.0:
                    gpt[i] = _rk4_x(gpt[i], dx2pt[i], -spt[i], alpha, beta, gamma, n)
            for i in range(npp):
                gbar += w_p[i] * gpt[i]
            b1 = 0.0
            b2 = 0.0
            b3 = 0.0
            vg = 0.0
            for i in range(npp):
                d = gpt[i] - gbar
                wd = w_p[i] * d
                b1 += wd * xi_p[i, 0]
                b2 += wd * xi_p[i, 1]
                b3 += wd * xi_p[i, 2]
                vg += wd * d
            # beta = L^-T b (back substitution)
            r3 = b3 / l33
            r2 = (b2 - l32 * r3) / l22
            r1 = (b1 - l21 * r2 - l31 * r3) / l11
            for s in range(4):
                cov[s] = P[s, 1] * r1 + P[s, 2] * r2 + P[s, 3] * r3  # Cov(s, g)
            # linear part: F P F^T + Q
            for i in range(3):
                for j in range(3):
                    Pn[i, j] = P[i, j]
            # rows: Pn <- F Pn
            # (F = [[1, f01, f02], [0, f11, f12], [0, f21, f22]]: x does not feed back)
            for j in range(3):
                r0 = Pn[0, j] + f01 * Pn[1, j] + f02 * Pn[2, j]
                r1 = f11 * Pn[1, j] + f12 * Pn[2, j]
                r2 = f21 * Pn[1, j] + f22 * Pn[2, j]
                Pn[0, j] = r0
                Pn[1, j] = r1
                Pn[2, j] = r2
            # columns: Pn <- Pn F^T
            for i in range(3):
                r0 = Pn[i, 0] + f01 * Pn[i, 1] + f02 * Pn[i, 2]
                r1 = f11 * Pn[i, 1] + f12 * Pn[i, 2]
                r2 = f21 * Pn[i, 1] + f22 * Pn[i, 2]
                Pn[i, 0] = r0
                Pn[i, 1] = r1
                Pn[i, 2] = r2
            Pn[0, 0] += q00
            Pn[0, 1] += q01
            Pn[1, 0] += q01
            Pn[0, 2] += q02
            Pn[2, 0] += q02
            Pn[1, 1] += q11
            Pn[1, 2] += q12
            Pn[2, 1] += q12
            Pn[2, 2] += q22
            # cross terms with z_BW: F Cov(lin, g) + dz/dx * Q[0, :]
            c0 = cov[0] + f01 * cov[1] + f02 * cov[2] + dbar * q00
            c1 = f11 * cov[1] + f12 * cov[2] + dbar * q01
            c2 = f21 * cov[1] + f22 * cov[2] + dbar * q02
            Pn[0, 3] = c0
            Pn[3, 0] = c0
            Pn[1, 3] = c1
            Pn[3, 1] = c1
            Pn[2, 3] = c2
            Pn[3, 2] = c2
            Pn[3, 3] = vg + dbar * dbar * q00
            for i in range(4):
                for j in range(4):
                    P[i, j] = Pn[i, j]
            x0 = mu[0]
            mu[0] = x0 + f01 * mv + f02 * ma
            mu[1] = f11 * mv + f12 * ma
            mu[2] = f21 * mv + f22 * ma
            mu[3] = gbar
            if not (abs(gbar) < BLOWUP):
                total = -np.inf
                break
        # ---------------- update with x~_k (linear) ----------------
        rx = eps2 * (mu[0] * mu[0] + P[0, 0])
        rx = rx if rx > sx2 else sx2
        sxx = P[0, 0] + rx
        inn = xobs[k] - mu[0]
        if pointwise:
            ll_row[k, 1] = inn
            ll_row[k, 2] = sxx
        llx = -0.5 * (_LOG_2PI + math.log(sxx) + inn * inn / sxx)
        for s in range(4):
            cov[s] = P[s, 0]
        for s in range(4):
            mu[s] += cov[s] / sxx * inn
        for i in range(4):
            for j in range(4):
                P[i, j] -= cov[i] * cov[j] / sxx
        # ---------------- update with z~_k (points in u = (xdot, z_BW)) ----------------
        # Statistical linear regression z ~ hbar + beta . (u - m_u) + e, var(e) = omega,
        # about the prior (pass 0) or, iterated (posterior linearisation), about
        # the previous pass's posterior; the update itself always starts from the prior.
        for i in range(4):
            mpr[i] = mu[i]
            for j in range(4):
                Ppr[i, j] = P[i, j]
        for _ in range(iterations + 1):
            a11 = P[1, 1]
            a31 = P[3, 1]
            a33 = P[3, 3]
            l11 = math.sqrt(max(a11, _PIVOT_REL * scale[1]))
            l31 = a31 / l11
            l33 = math.sqrt(max(a33 - l31 * l31, _PIVOT_REL * scale[3]))
            mv = mu[1]
            mw = mu[3]
            hbar = 0.0
            rz = 0.0
            for i in range(npu):  # branch-free: c = 0 for Eq. 2
                e1 = xi_u[i, 0]
                e2 = xi_u[i, 1]
                vi = mv + l11 * e1
                hi = mw + l31 * e1 + l33 * e2 + c * math.copysign(_power(abs(vi), m), vi)
                hpt[i] = hi
                ri = eps2 * hi * hi
                hbar += w_u[i] * hi
                rz += w_u[i] * max(ri, sz2)
            b1 = 0.0
            b2 = 0.0
            vh = 0.0
            for i in range(npu):
                d = hpt[i] - hbar
                wd = w_u[i] * d
                b1 += wd * xi_u[i, 0]
                b2 += wd * xi_u[i, 1]
                vh += wd * d
            r2 = b2 / l33
            r1 = (b1 - l31 * r2) / l11
            # omega = var(h) - beta^T P_uu beta about the linearisation point (>= 0)
            omega = vh - (r1 * r1 * a11 + 2.0 * r1 * r2 * a31 + r2 * r2 * a33)
            omega = omega if omega > 0.0 else 0.0
            for s in range(4):
                cov[s] = Ppr[s, 1] * r1 + Ppr[s, 3] * r2
            szz = r1 * cov[1] + r2 * cov[3] + omega + rz
            inn = zobs[k] - (hbar + r1 * (mpr[1] - mv) + r2 * (mpr[3] - mw))
            for i in range(4):
                mu[i] = mpr[i] + cov[i] / szz * inn
                for j in range(4):
                    P[i, j] = Ppr[i, j] - cov[i] * cov[j] / szz
        if pointwise:
            ll_row[k, 3] = inn
            ll_row[k, 4] = szz
        llz = -0.5 * (_LOG_2PI + math.log(szz) + inn * inn / szz)
        lk = llx + llz
        if pointwise:
            ll_row[k, 0] = lk
        total += lk
        if not (total > -np.inf):
            total = -np.inf
            break
    if not (total > -np.inf):  # NaN too
        total = -np.inf
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def filter_batch(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u, iterations,
                 pointwise):
    """Log-likelihood of every row of ``thetas``, in parallel over rows.

    Parameters
    ----------
    code : int
        ``PRESENT`` or ``BOUC_WEN`` (:mod:`bayes_bw._kernels`).
    thetas : ndarray, shape (P, 6)
        ``(c, m, alpha, beta, gamma, n)``.
    eps, q : ndarray, shape (P,)
        Eq. 15 noise level and input-prior intensity of each row.
    F, Q : ndarray, shape (N - 1, 3, 3)
        Transition of ``(x, xdot, xddot)`` over each sample interval (first
        column ``(1, 0, 0)``: x does not feed back) and its process-noise
        covariance per unit ``q``.
    xobs, zobs : ndarray, shape (N,)
        Measured x and z.
    dt : float
        Sample interval.
    mu0 : ndarray, shape (4,)
        Prior mean of the state at the first sample.
    p0 : ndarray, shape (4, 4)
        Prior covariance of the state at the first sample.
    sx0, sz0 : float
        Variance floors of the x and z observations.
    xi_p, w_p : ndarray, shape (Kp, 3) and (Kp,)
        Unit point set and weights of the prediction (``sum w xi xi^T = I``).
    xi_u, w_u : ndarray, shape (Ku, 2) and (Ku,)
        The same for the update with z.
    iterations : int
        Extra passes of the update with z, each linearising about the previous
        pass's posterior (iterated posterior linearisation; 0: the plain
        cubature update).
    pointwise : bool
        Also return the log predictive density of every sample.

    Returns
    -------
    total : ndarray, shape (P,)
        ``log p(x~, z~ | theta, eps, q)``; ``-inf`` where the filter breaks down.
    ll : ndarray, shape (P, N, 5) (or (P, 0, 5) without ``pointwise``)
        Per sample: ``log p(x~_k, z~_k | earlier samples)``, then the
        innovation and its predicted variance of x~_k and of z~_k.
    """
    npar = thetas.shape[0]
    nsamp = xobs.shape[0]
    total = np.empty(npar)
    ll = np.empty((npar, nsamp if pointwise else 0, 5))
    for r in numba.prange(npar):
        total[r] = _filter_row(code, thetas[r], eps[r], q[r], F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p,
                               xi_u, w_u, iterations, pointwise, ll[r])
    return total, ll

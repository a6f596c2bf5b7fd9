"""Compiled sigma-point Kalman filter of the errors-in-variables likelihood.

The filter of :mod:`bayes_bw.likelihood.eiv`, for a batch of parameter sets.

State ``s = (x, xdot, xddot, z_BW)``; the first three follow a linear-Gaussian
input prior (transition ``F_k`` and process noise ``q Q_k`` per interval,
computed once per record), the last one Eq. 2 / 6b along the input path.
Observations ``x~`` (linear in the state) and ``z~ = z_BW + c |xdot|^m
sgn(xdot)`` with the Eq. 15 variances.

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

Speed
-----
The rows (parameter sets) are filtered in blocks of up to
:data:`bayes_bw.models._kernels.LANES`, one block per thread at a time, as
the simulator does (:mod:`bayes_bw.models._kernels`); a block is padded to a
multiple of ``VECTOR`` rows with copies of its last row (a single row is not
padded), and a batch of up to ``LANES`` rows is still shared by the threads
(:func:`_filter_block_rows`). A block keeps its state in structure-of-arrays
form: each mean and covariance entry, each Cholesky factor and each sigma
point's value is an array over the block's rows, and every stage of the
filter is a loop over the rows (inside a loop over the points; the RK4
stages one loop over all points of all rows, with the row parameters
repeated per point) whose body is straight-line arithmetic, which the
compiler turns into SIMD instructions. Powers are ``exp2(e log2 a)`` and the
logarithms of the innovation variances ``log2``, by the polynomial kernels
of :mod:`bayes_bw.models._kernels` (a call to the C library would not
vectorize). The one branch of the prediction, the split of a sigma point's
interval at a velocity reversal, runs for a point only when some row of the
block needs it, over all the rows, its result kept by a select where it
applies. The transition and process-noise entries are read once per sample
for the whole block. A row whose state blows up is flagged and carried along
(its lanes compute values that are never reported); the block stops when
all its rows have failed. Rows never mix: a row's value does not depend on
the block it is in (``tests/test_eiv_kernel.py``). ``docs/eiv.md`` (Speed)
gives the measurements.

Size: ``_filter_block`` is one function of about 360 lines on purpose: it is
the whole time loop of one block, hand-unrolled over the 4-dimensional state
so that each stage is one loop over the rows with the mean and covariance
entries in registers; split into helper functions it would pass some 40
arrays per call at every sample.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..models._kernels import BLOWUP, BOUC_WEN, LANES, VECTOR, _block_rows, _log2, _power

_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_jit = numba.njit(**_FLAGS)
_inline = numba.njit(inline="always", **_FLAGS)
_LOG_2PI = math.log(2.0 * math.pi)
_LN2 = math.log(2.0)
#: Smallest pivot of the small Cholesky factorisations, relative to the
#: diagonal scale of the state (a state that is known exactly, like z_BW at
#: t = 0, has a zero variance).
_PIVOT_REL = 1.0e-14

# rows of the per-block work array (one entry per row of the block)
_M0, _M1, _M2, _M3 = 0, 1, 2, 3  # state mean
_P00, _P01, _P02, _P03, _P11, _P12, _P13, _P22, _P23, _P33 = range(4, 14)  # state covariance (upper triangle)
_PRIOR = 14  # 14 more rows: mean and covariance before the update with z~ (same order)
_C, _MM, _AL, _BE, _GA, _N, _EPS2, _Q = range(28, 36)  # parameters
_L11, _L21, _L22, _L31, _L32, _L33 = range(36, 42)  # Cholesky factor of P_uu
_GBAR, _DBAR, _B1, _B2, _B3, _VG = range(42, 48)  # sigma-point sums
_HBAR, _RZ, _TOT, _LLX, _BAD, _DMP = range(48, 54)
_NWORK = 54


@_inline
def _slope(w, s, alpha, beta, gamma, n):
    """``dz_BW/dx`` of Eq. 2 for a displacement moving in direction ``s = +-1``."""
    p = _power(abs(w), n)
    return alpha - gamma * p - beta * s * math.copysign(p, w)


@_inline
def _rk4_step(w, dx, s, alpha, beta, gamma, n):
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
def _rk4_x(w, dx, s, alpha, beta, gamma, n):
    """:func:`_rk4_step` as a compiled function of its own (for callers outside this module)."""
    return _rk4_step(w, dx, s, alpha, beta, gamma, n)


@_jit
def _filter_block(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u,
                  iterations, pointwise, nb, ll, total):
    """Filter the ``L`` rows of ``thetas`` (1 or a multiple of ``VECTOR``) as one block.

    Writes the log-likelihood of rows ``0:nb`` to ``total[0:nb]`` and, if
    ``pointwise``, their per-sample terms to ``ll[0:nb]`` (the other rows are
    padding).
    """
    nl = thetas.shape[0]
    nsamp = xobs.shape[0]
    npp = xi_p.shape[0]
    npu = xi_u.shape[0]
    wk = np.empty((_NWORK, nl))
    mu_0, mu_1, mu_2, mu_3 = wk[_M0], wk[_M1], wk[_M2], wk[_M3]
    p00, p01, p02, p03, p11 = wk[_P00], wk[_P01], wk[_P02], wk[_P03], wk[_P11]
    p12, p13, p22, p23, p33 = wk[_P12], wk[_P13], wk[_P22], wk[_P23], wk[_P33]
    # mean and covariance before the update with z~: a copy only if the update is iterated
    pr = _PRIOR - _M0 if iterations > 0 else 0
    pm0, pm1, pm2, pm3 = wk[_M0 + pr], wk[_M1 + pr], wk[_M2 + pr], wk[_M3 + pr]
    q00p, q01p, q02p, q03p, q11p = wk[_P00 + pr], wk[_P01 + pr], wk[_P02 + pr], wk[_P03 + pr], wk[_P11 + pr]
    q12p, q13p, q22p, q23p, q33p = wk[_P12 + pr], wk[_P13 + pr], wk[_P22 + pr], wk[_P23 + pr], wk[_P33 + pr]
    cc, mm, al, be, ga, nn, e2, qq = wk[_C], wk[_MM], wk[_AL], wk[_BE], wk[_GA], wk[_N], wk[_EPS2], wk[_Q]
    l11, l21, l22, l31, l32, l33 = wk[_L11], wk[_L21], wk[_L22], wk[_L31], wk[_L32], wk[_L33]
    gbar, dbar, b1, b2, b3, vg = wk[_GBAR], wk[_DBAR], wk[_B1], wk[_B2], wk[_B3], wk[_VG]
    hbar, rz, tot, llx, bad, dmp = wk[_HBAR], wk[_RZ], wk[_TOT], wk[_LLX], wk[_BAD], wk[_DMP]
    # sigma points of the prediction, point i of row j at i * nl + j
    pts = np.empty((8, npp * nl))
    wpt, dx1, dx2, spt, k1, k2, k3, gpt = pts[0], pts[1], pts[2], pts[3], pts[4], pts[5], pts[6], pts[7]
    hpt = np.empty(npu * nl)
    revp = np.empty(npp, dtype=np.int64)  # rows of the block whose point i reverses in the interval
    rep = np.empty((4, npp * nl))  # alpha, beta, gamma, n of row j at i * nl + j
    alr, ber, gar, nnr = rep[0], rep[1], rep[2], rep[3]
    for i in range(npp):
        for j in range(nl):
            alr[i * nl + j] = thetas[j, 2]
            ber[i * nl + j] = thetas[j, 3]
            gar[i * nl + j] = thetas[j, 4]
            nnr[i * nl + j] = thetas[j, 5]
    sx2 = sx0 * sx0
    sz2 = sz0 * sz0
    piv1 = _PIVOT_REL * max(p0[1, 1], 1e-300)
    piv2 = _PIVOT_REL * max(p0[2, 2], 1e-300)
    piv3 = _PIVOT_REL * max(p0[3, 3], 1e-300)
    for j in range(nl):
        cc[j] = 0.0 if code == BOUC_WEN else thetas[j, 0]
        mm[j] = 1.0 if code == BOUC_WEN else thetas[j, 1]
        al[j] = thetas[j, 2]
        be[j] = thetas[j, 3]
        ga[j] = thetas[j, 4]
        nn[j] = thetas[j, 5]
        e2[j] = eps[j] * eps[j]
        qq[j] = q[j]
        mu_0[j], mu_1[j], mu_2[j], mu_3[j] = mu0[0], mu0[1], mu0[2], mu0[3]
        p00[j], p01[j], p02[j], p03[j] = p0[0, 0], p0[0, 1], p0[0, 2], p0[0, 3]
        p11[j], p12[j], p13[j] = p0[1, 1], p0[1, 2], p0[1, 3]
        p22[j], p23[j], p33[j] = p0[2, 2], p0[2, 3], p0[3, 3]
        tot[j] = 0.0
        bad[j] = 0.0
    for k in range(nsamp):
        if k > 0:
            # ---------------- prediction over [t_k-1, t_k] ----------------
            f01 = F[k - 1, 0, 1]
            f02 = F[k - 1, 0, 2]
            f11 = F[k - 1, 1, 1]
            f12 = F[k - 1, 1, 2]
            f21 = F[k - 1, 2, 1]
            f22 = F[k - 1, 2, 2]
            Q00 = Q[k - 1, 0, 0]
            Q01 = Q[k - 1, 0, 1]
            Q02 = Q[k - 1, 0, 2]
            Q11 = Q[k - 1, 1, 1]
            Q12 = Q[k - 1, 1, 2]
            Q22 = Q[k - 1, 2, 2]
            # Cholesky of P_uu, u = (xdot, xddot, z_BW) = state indices 1, 2, 3
            for j in range(nl):
                a = math.sqrt(max(p11[j], piv1))
                b = p12[j] / a
                c = p13[j] / a
                d = math.sqrt(max(p22[j] - b * b, piv2))
                e = (p23[j] - c * b) / d
                l11[j] = a
                l21[j] = b
                l31[j] = c
                l22[j] = d
                l32[j] = e
                l33[j] = math.sqrt(max(p33[j] - c * c - e * e, piv3))
                gbar[j] = 0.0
                dbar[j] = 0.0  # mean dz_BW/dx at the start (carries the process noise of x into z_BW)
            # the points, and the displacement of each over the interval up to its
            # first velocity reversal (dx1; dx2 after it, 0 without a reversal)
            for i in range(npp):
                e1 = xi_p[i, 0]
                e2i = xi_p[i, 1]
                e3 = xi_p[i, 2]
                o = i * nl
                nrev = 0
                for j in range(nl):
                    vi = mu_1[j] + l11[j] * e1
                    ai = mu_2[j] + l21[j] * e1 + l22[j] * e2i
                    wpt[o + j] = mu_3[j] + l31[j] * e1 + l32[j] * e2i + l33[j] * e3
                    ve = f11 * vi + f12 * ai
                    rev = vi * ve < 0.0
                    dx1[o + j] = f01 * vi + f02 * ai
                    dx2[o + j] = ve if rev else 0.0  # the end velocity, only where it reverses
                    spt[o + j] = 1.0 if vi >= 0.0 else -1.0
                    nrev += 1 if rev else 0
                revp[i] = nrev
                if nrev > 0:  # split at the reversal, the velocity taken linear in t over the interval
                    for j in range(nl):
                        vi = mu_1[j] + l11[j] * e1
                        ve = dx2[o + j]
                        dxt = dx1[o + j]
                        d1 = 0.5 * vi * vi * dt / (vi - ve)
                        rev = ve != 0.0
                        dx1[o + j] = d1 if rev else dxt
                        dx2[o + j] = dxt - d1 if rev else 0.0
            # one RK4 step of dz_BW/dx over dx1, stage by stage, each stage one loop over
            # all points of all rows (the row parameters repeated per point: long loops
            # keep several vectors in flight, and a single row still fills them)
            nt = npp * nl
            for o in range(nt):
                k1[o] = _slope(wpt[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
            for i in range(npp):
                o = i * nl
                wi = w_p[i]
                for j in range(nl):
                    dbar[j] += wi * k1[o + j]
            for o in range(nt):
                k2[o] = _slope(wpt[o] + 0.5 * dx1[o] * k1[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
            for o in range(nt):
                k3[o] = _slope(wpt[o] + 0.5 * dx1[o] * k2[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
            for o in range(nt):
                h = dx1[o]
                s4 = _slope(wpt[o] + h * k3[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
                gpt[o] = wpt[o] + h / 6.0 * (k1[o] + 2.0 * k2[o] + 2.0 * k3[o] + s4)
            # the rest of the interval after a reversal (points next to xdot = 0): for
            # every point with a reversal in some row, one more RK4 step over all rows,
            # kept where dx2 != 0 (a select, so that the loop stays vectorised)
            for i in range(npp):
                o = i * nl
                if revp[i] > 0:
                    for j in range(nl):
                        h2 = dx2[o + j]
                        g1 = gpt[o + j]
                        g2 = _rk4_step(g1, h2, -spt[o + j], al[j], be[j], ga[j], nn[j])
                        gpt[o + j] = g2 if h2 != 0.0 else g1
            for i in range(npp):
                o = i * nl
                wi = w_p[i]
                for j in range(nl):
                    gbar[j] += wi * gpt[o + j]
            for j in range(nl):
                b1[j] = 0.0
                b2[j] = 0.0
                b3[j] = 0.0
                vg[j] = 0.0
            for i in range(npp):
                o = i * nl
                wi = w_p[i]
                e1 = xi_p[i, 0]
                e2i = xi_p[i, 1]
                e3 = xi_p[i, 2]
                for j in range(nl):
                    d = gpt[o + j] - gbar[j]
                    wd = wi * d
                    b1[j] += wd * e1
                    b2[j] += wd * e2i
                    b3[j] += wd * e3
                    vg[j] += wd * d
            for j in range(nl):
                # beta = L^-T b (back substitution), Cov(s, g) = P_su beta
                r3 = b3[j] / l33[j]
                r2 = (b2[j] - l32[j] * r3) / l22[j]
                r1 = (b1[j] - l21[j] * r2 - l31[j] * r3) / l11[j]
                a00, a01, a02, a03 = p00[j], p01[j], p02[j], p03[j]
                a11, a12, a13, a22, a23 = p11[j], p12[j], p13[j], p22[j], p23[j]
                cv0 = a01 * r1 + a02 * r2 + a03 * r3
                cv1 = a11 * r1 + a12 * r2 + a13 * r3
                cv2 = a12 * r1 + a22 * r2 + a23 * r3
                # linear part F P F^T + q Q
                # (F = [[1, f01, f02], [0, f11, f12], [0, f21, f22]]: x does not feed back)
                g00 = a00 + f01 * a01 + f02 * a02
                g01 = a01 + f01 * a11 + f02 * a12
                g02 = a02 + f01 * a12 + f02 * a22
                g11 = f11 * a11 + f12 * a12
                g12 = f11 * a12 + f12 * a22
                g21 = f21 * a11 + f22 * a12
                g22 = f21 * a12 + f22 * a22
                qj = qq[j]
                q00 = qj * Q00
                p00[j] = g00 + f01 * g01 + f02 * g02 + q00
                p01[j] = f11 * g01 + f12 * g02 + qj * Q01
                p02[j] = f21 * g01 + f22 * g02 + qj * Q02
                p11[j] = f11 * g11 + f12 * g12 + qj * Q11
                p12[j] = f21 * g11 + f22 * g12 + qj * Q12
                p22[j] = f21 * g21 + f22 * g22 + qj * Q22
                # cross terms with z_BW: F Cov(lin, g) + dz/dx * q Q[0, :]
                db = dbar[j]
                p03[j] = cv0 + f01 * cv1 + f02 * cv2 + db * q00
                p13[j] = f11 * cv1 + f12 * cv2 + db * (qj * Q01)
                p23[j] = f21 * cv1 + f22 * cv2 + db * (qj * Q02)
                p33[j] = vg[j] + db * db * q00
                mv = mu_1[j]
                ma = mu_2[j]
                mu_0[j] = mu_0[j] + f01 * mv + f02 * ma
                mu_1[j] = f11 * mv + f12 * ma
                mu_2[j] = f21 * mv + f22 * ma
                gb = gbar[j]
                mu_3[j] = gb
                bad[j] = bad[j] if abs(gb) < BLOWUP else 1.0
        # ---------------- update with x~_k (linear) ----------------
        xk = xobs[k]
        for j in range(nl):
            a00, a01, a02, a03 = p00[j], p01[j], p02[j], p03[j]
            m0 = mu_0[j]
            rx = e2[j] * (m0 * m0 + a00)
            rx = rx if rx > sx2 else sx2
            sxx = a00 + rx
            inn = xk - m0
            isx = 1.0 / sxx
            llx[j] = -0.5 * (_LOG_2PI + _LN2 * _log2(sxx) + inn * inn * isx)
            kg = inn * isx
            mu_0[j] = m0 + a00 * kg
            mu_1[j] += a01 * kg
            mu_2[j] += a02 * kg
            mu_3[j] += a03 * kg
            c0 = a00 * isx
            c1 = a01 * isx
            c2 = a02 * isx
            c3 = a03 * isx
            p00[j] = a00 - a00 * c0
            p01[j] = a01 - a01 * c0
            p02[j] = a02 - a02 * c0
            p03[j] = a03 - a03 * c0
            p11[j] -= a01 * c1
            p12[j] -= a02 * c1
            p13[j] -= a03 * c1
            p22[j] -= a02 * c2
            p23[j] -= a03 * c2
            p33[j] -= a03 * c3
            hbar[j] = inn  # kept for the per-sample output
            rz[j] = sxx
        if pointwise:
            for j in range(nb):
                ll[j, k, 1] = hbar[j]
                ll[j, k, 2] = rz[j]
        # ---------------- update with z~_k (points in u = (xdot, z_BW)) ----------------
        # Statistical linear regression z ~ hbar + beta . (u - m_u) + e, var(e) = omega,
        # about the prior (pass 0) or, iterated (posterior linearisation), about
        # the previous pass's posterior; the update itself always starts from the prior.
        for j in range(nl if iterations > 0 else 0):
            pm0[j], pm1[j], pm2[j], pm3[j] = mu_0[j], mu_1[j], mu_2[j], mu_3[j]
            q00p[j], q01p[j], q02p[j], q03p[j] = p00[j], p01[j], p02[j], p03[j]
            q11p[j], q12p[j], q13p[j] = p11[j], p12[j], p13[j]
            q22p[j], q23p[j], q33p[j] = p22[j], p23[j], p33[j]
        zk = zobs[k]
        for _ in range(iterations + 1):
            for j in range(nl):
                a = math.sqrt(max(p11[j], piv1))
                c = p13[j] / a
                l11[j] = a
                l31[j] = c
                l33[j] = math.sqrt(max(p33[j] - c * c, piv3))
                hbar[j] = 0.0
                rz[j] = 0.0
            # the damping term c |xdot|^m sgn(xdot) (branch-free: c = 0 for Eq. 2); points
            # with xi = 0 along xdot all sit at the mean velocity and share one value
            for j in range(nl):
                v = mu_1[j]
                dmp[j] = cc[j] * math.copysign(_power(abs(v), mm[j]), v)
            for i in range(npu):
                e1 = xi_u[i, 0]
                e2i = xi_u[i, 1]
                wi = w_u[i]
                o = i * nl
                if e1 == 0.0:
                    for j in range(nl):
                        hpt[o + j] = mu_3[j] + l33[j] * e2i + dmp[j]
                else:
                    for j in range(nl):
                        vi = mu_1[j] + l11[j] * e1
                        dv = cc[j] * math.copysign(_power(abs(vi), mm[j]), vi)
                        hpt[o + j] = mu_3[j] + l31[j] * e1 + l33[j] * e2i + dv
                for j in range(nl):
                    hi = hpt[o + j]
                    ri = e2[j] * hi * hi
                    hbar[j] += wi * hi
                    rz[j] += wi * (ri if ri > sz2 else sz2)
            for j in range(nl):
                b1[j] = 0.0
                b2[j] = 0.0
                vg[j] = 0.0
            for i in range(npu):
                e1 = xi_u[i, 0]
                e2i = xi_u[i, 1]
                wi = w_u[i]
                o = i * nl
                for j in range(nl):
                    d = hpt[o + j] - hbar[j]
                    wd = wi * d
                    b1[j] += wd * e1
                    b2[j] += wd * e2i
                    vg[j] += wd * d
            for j in range(nl):
                r2 = b2[j] / l33[j]
                r1 = (b1[j] - l31[j] * r2) / l11[j]
                # omega = var(h) - beta^T P_uu beta about the linearisation point (>= 0)
                omega = vg[j] - (r1 * r1 * p11[j] + 2.0 * r1 * r2 * p13[j] + r2 * r2 * p33[j])
                omega = omega if omega > 0.0 else 0.0
                cv0 = q01p[j] * r1 + q03p[j] * r2
                cv1 = q11p[j] * r1 + q13p[j] * r2
                cv2 = q12p[j] * r1 + q23p[j] * r2
                cv3 = q13p[j] * r1 + q33p[j] * r2
                szz = r1 * cv1 + r2 * cv3 + omega + rz[j]
                inn = zk - (hbar[j] + r1 * (pm1[j] - mu_1[j]) + r2 * (pm3[j] - mu_3[j]))
                isz = 1.0 / szz
                kg = inn * isz
                mu_0[j] = pm0[j] + cv0 * kg
                mu_1[j] = pm1[j] + cv1 * kg
                mu_2[j] = pm2[j] + cv2 * kg
                mu_3[j] = pm3[j] + cv3 * kg
                d0 = cv0 * isz
                d1 = cv1 * isz
                d2 = cv2 * isz
                d3 = cv3 * isz
                p00[j] = q00p[j] - cv0 * d0
                p01[j] = q01p[j] - cv1 * d0
                p02[j] = q02p[j] - cv2 * d0
                p03[j] = q03p[j] - cv3 * d0
                p11[j] = q11p[j] - cv1 * d1
                p12[j] = q12p[j] - cv2 * d1
                p13[j] = q13p[j] - cv3 * d1
                p22[j] = q22p[j] - cv2 * d2
                p23[j] = q23p[j] - cv3 * d2
                p33[j] = q33p[j] - cv3 * d3
                hbar[j] = inn  # the last pass's innovation and variance
                rz[j] = szz
        if pointwise:
            for j in range(nb):
                ll[j, k, 3] = hbar[j]
                ll[j, k, 4] = rz[j]
        nbad = 0
        for j in range(nl):
            szz = rz[j]
            inn = hbar[j]
            lk = llx[j] - 0.5 * (_LOG_2PI + _LN2 * _log2(szz) + inn * inn / szz)
            t = tot[j] + lk
            tot[j] = t
            bj = bad[j] if t > -np.inf else 1.0  # NaN too
            bad[j] = bj
            nbad += 1 if bj != 0.0 else 0
            llx[j] = lk
        if pointwise:
            for j in range(nb):
                ll[j, k, 0] = llx[j]
        if nbad == nl:  # every row of the block has failed
            break
    for j in range(nb):
        t = tot[j]
        total[j] = t if bad[j] == 0.0 and t > -np.inf else -np.inf


@_jit
def _filter_block_rows(npar, nthreads):
    """Rows per block: :func:`~bayes_bw.models._kernels._block_rows`, except that a batch of at most
    ``LANES`` rows is still shared by the threads (a block of the filter is long enough that
    two blocks of 8 rows finish sooner than one of 16 on two threads)."""
    if npar <= LANES and nthreads > 1 and npar > VECTOR:
        per = (npar + nthreads - 1) // nthreads
        return ((per + VECTOR - 1) // VECTOR) * VECTOR
    return _block_rows(npar, nthreads)


@_jit
def _padded_block(code, thetas, eps, q, lo, nb, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u,
                  iterations, pointwise, ll, total):
    """Rows ``lo:lo + nb`` as one block, padded to a multiple of ``VECTOR`` rows with copies of the last."""
    npad = 1 if nb == 1 else ((nb + VECTOR - 1) // VECTOR) * VECTOR
    th = np.empty((npad, thetas.shape[1]))
    ep = np.empty(npad)
    qp = np.empty(npad)
    for i in range(npad):
        r = lo + min(i, nb - 1)
        for c in range(thetas.shape[1]):
            th[i, c] = thetas[r, c]
        ep[i] = eps[r]
        qp[i] = q[r]
    _filter_block(code, th, ep, qp, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u, iterations,
                  pointwise, nb, ll[lo : lo + nb], total[lo : lo + nb])


@numba.njit(cache=True, nogil=True, parallel=True)
def _filter_batch(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u, iterations,
                  pointwise, nthreads):
    """:func:`filter_batch` with the number of threads given (it sets the block size only)."""
    npar = thetas.shape[0]
    nsamp = xobs.shape[0]
    total = np.empty(npar)
    ll = np.empty((npar, nsamp if pointwise else 0, 5))
    rows = _filter_block_rows(npar, nthreads)
    nblocks = (npar + rows - 1) // rows
    for b in numba.prange(nblocks):
        lo = b * rows
        _padded_block(code, thetas, eps, q, lo, min(rows, npar - lo), F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p,
                      w_p, xi_u, w_u, iterations, pointwise, ll, total)
    return total, ll


def filter_batch(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u, iterations,
                 pointwise):
    """Log-likelihood of every row of ``thetas``, in parallel over blocks of rows.

    The rows are cut into blocks as :func:`bayes_bw.models._kernels.simulate_batch`
    cuts them (:func:`~bayes_bw.models._kernels._block_rows` with the current
    number of numba threads); a row's result does not depend on the block it
    is in.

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
        Prior covariance of the state at the first sample (symmetric; its
        upper triangle is read).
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
        innovation and its predicted variance of x~_k and of z~_k (undefined
        after the sample where a row's filter broke down).
    """
    return _filter_batch(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u,
                         iterations, pointwise, numba.get_num_threads())

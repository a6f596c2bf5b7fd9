"""Compiled errors-in-variables filter for an input prior of any order.

The filter of :mod:`bayes_bw.likelihood._eiv_kernels` (same scheme, same
point sets, same floors and the same per-sample output) for a state
``s = (x, xdot, xddot, f_1, ..., z_BW)`` whose linear input part has ``d >= 3``
components: the extra ones (``f_1, ...``) are further states of the input
prior, such as the low-pass forcing of :func:`bayes_bw.likelihood.eiv.forced_transition`.

* Prediction: sigma points in ``u = (xdot, xddot, f_1, ..., z_BW)`` (every
  state but x; dimension ``d``). Over an interval the displacement of a point
  is ``F[0, 1:] u_lin`` and its end velocity ``F[1, 1:] u_lin``; its velocity
  is taken linear in t between the two to split the interval at a reversal,
  and ``z_BW`` is integrated in the displacement by RK4 per monotone piece,
  as in the four-state kernel. The covariance of the new ``z_BW`` with the
  whole state follows from the statistical linear regression on the points,
  and the displacement's process noise is carried into ``z_BW`` by the mean
  slope.
* The updates with x~ (exact, linear) and z~ (points in ``(xdot, z_BW)``,
  optionally iterated) are those of the four-state kernel; with no z-update
  points (``update_rule="moments"``) the damping term's moments come in closed
  form from :func:`bayes_bw.likelihood._gauss_moments.damping_moments`.

With ``d = 3`` it computes what :func:`bayes_bw.likelihood._eiv_kernels.filter_batch`
computes (``tests/test_eiv_general.py``). The rows are filtered in blocks, as
there, with each state entry an array over the block's rows (the innermost
loops run over the rows and vectorise); the loops over the state's entries
are ordinary loops rather than unrolled, which makes it about twice as slow
as the hand-unrolled four-state kernel (32 rows of a 4000-sample record: 37 ms
with ``d = 4`` against 19 ms for that kernel with ``d = 3``, one thread).
That kernel is used wherever the input prior has three input states.

Size: ``_filter_block`` is one function of about 380 lines on purpose, as in
the four-state kernel: it is the whole time loop of one block, and split into
helper functions it would pass some 40 work arrays per call at every sample.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..models._kernels import BLOWUP, BOUC_WEN, VECTOR, _log2, _power
from ._eiv_kernels import _PIVOT_REL, _filter_block_rows, _rk4_step, _slope
from ._gauss_moments import damping_moments

_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_LOG_2PI = math.log(2.0 * math.pi)
_LN2 = math.log(2.0)


@numba.njit(**_FLAGS)
def _filter_block(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u, iterations,
                  pointwise, nb, ll, total):
    """Filter the ``L`` rows of ``thetas`` (1 or a multiple of ``VECTOR``) as one block, structure of arrays.

    Every state entry, covariance entry and sigma-point value is an array over the block's rows and every
    stage is a loop over the rows (innermost, so that it vectorises), as in the four-state kernel; the loops
    over the state's entries are ordinary loops. Writes rows ``0:nb`` (the others are padding).
    """
    nl = thetas.shape[0]
    d = F.shape[1]
    D = d + 1
    iz = d
    du = d
    nsamp = xobs.shape[0]
    npp = xi_p.shape[0]
    npu = xi_u.shape[0]
    mu = np.empty((D, nl))
    P = np.empty((D, D, nl))
    pm = np.empty((D, nl))
    pP = np.empty((D, D, nl))
    L = np.zeros((du, du, nl))
    G = np.empty((d, d, nl))
    cv = np.empty((D, nl))
    bb = np.empty((du, nl))
    rr = np.empty((du, nl))
    cc = np.empty(nl)
    mm = np.empty(nl)
    al = np.empty(nl)
    be = np.empty(nl)
    ga = np.empty(nl)
    nn = np.empty(nl)
    e2 = np.empty(nl)
    qq = np.empty(nl)
    gbar = np.empty(nl)
    dbar = np.empty(nl)
    vg = np.empty(nl)
    hbar = np.empty(nl)
    rz = np.empty(nl)
    tot = np.empty(nl)
    llx = np.empty(nl)
    bad = np.empty(nl)
    b1 = np.empty(nl)
    b2 = np.empty(nl)
    l1 = np.empty(nl)
    l31 = np.empty(nl)
    l3 = np.empty(nl)
    r1 = np.empty(nl)
    r2 = np.empty(nl)
    szz = np.empty(nl)
    inn = np.empty(nl)
    nt = npp * nl
    upt = np.empty((du, nt))  # the prediction's points, point i of row j at i * nl + j
    dx1 = np.empty(nt)
    dx2 = np.empty(nt)
    spt = np.empty(nt)
    k1 = np.empty(nt)
    k2 = np.empty(nt)
    k3 = np.empty(nt)
    gpt = np.empty(nt)
    hpt = np.empty(npu * nl)
    revp = np.empty(npp, dtype=np.int64)
    alr = np.empty(nt)
    ber = np.empty(nt)
    gar = np.empty(nt)
    nnr = np.empty(nt)
    for i in range(npp):
        for j in range(nl):
            alr[i * nl + j] = thetas[j, 2]
            ber[i * nl + j] = thetas[j, 3]
            gar[i * nl + j] = thetas[j, 4]
            nnr[i * nl + j] = thetas[j, 5]
    sx2 = sx0 * sx0
    sz2 = sz0 * sz0
    piv = np.empty(D)
    for a in range(D):
        piv[a] = _PIVOT_REL * max(p0[a, a], 1e-300)
    for j in range(nl):
        cc[j] = 0.0 if code == BOUC_WEN else thetas[j, 0]
        mm[j] = 1.0 if code == BOUC_WEN else thetas[j, 1]
        al[j] = thetas[j, 2]
        be[j] = thetas[j, 3]
        ga[j] = thetas[j, 4]
        nn[j] = thetas[j, 5]
        e2[j] = eps[j] * eps[j]
        qq[j] = q[j]
        tot[j] = 0.0
        bad[j] = 0.0
    for a in range(D):
        for j in range(nl):
            mu[a, j] = mu0[a]
        for c in range(D):
            v0 = p0[min(a, c), max(a, c)]  # the upper triangle
            for j in range(nl):
                P[a, c, j] = v0
    for k in range(nsamp):
        if k > 0:
            # ---------------- prediction over [t_k-1, t_k] ----------------
            for a in range(du):  # Cholesky of P_uu, u = state indices 1..d
                for j in range(nl):
                    gbar[j] = P[1 + a, 1 + a, j]  # scratch: the pivot
                for e in range(a):
                    for j in range(nl):
                        gbar[j] -= L[a, e, j] * L[a, e, j]
                pa = piv[1 + a]
                for j in range(nl):
                    L[a, a, j] = math.sqrt(max(gbar[j], pa))
                for c in range(a + 1, du):
                    for j in range(nl):
                        dbar[j] = P[1 + c, 1 + a, j]
                    for e in range(a):
                        for j in range(nl):
                            dbar[j] -= L[c, e, j] * L[a, e, j]
                    for j in range(nl):
                        L[c, a, j] = dbar[j] / L[a, a, j]
            for j in range(nl):
                gbar[j] = 0.0
                dbar[j] = 0.0
            for i in range(npp):
                o = i * nl
                for a in range(du):
                    for j in range(nl):
                        upt[a, o + j] = mu[1 + a, j]
                    for c in range(a + 1):
                        xc = xi_p[i, c]
                        for j in range(nl):
                            upt[a, o + j] += L[a, c, j] * xc
                nrev = 0
                for j in range(nl):
                    vi = upt[0, o + j]
                    dxt = 0.0
                    ve = 0.0
                    for a in range(1, d):
                        dxt += F[k - 1, 0, a] * upt[a - 1, o + j]
                        ve += F[k - 1, 1, a] * upt[a - 1, o + j]
                    rev = vi * ve < 0.0
                    d1 = 0.5 * vi * vi * dt / (vi - ve) if rev else dxt
                    dx1[o + j] = d1
                    dx2[o + j] = dxt - d1 if rev else 0.0
                    spt[o + j] = 1.0 if vi >= 0.0 else -1.0
                    nrev += 1 if rev else 0
                revp[i] = nrev
            wz = upt[du - 1]  # z_BW at the points
            for o in range(nt):
                k1[o] = _slope(wz[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
            for i in range(npp):
                o = i * nl
                wi = w_p[i]
                for j in range(nl):
                    dbar[j] += wi * k1[o + j]
            for o in range(nt):
                k2[o] = _slope(wz[o] + 0.5 * dx1[o] * k1[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
            for o in range(nt):
                k3[o] = _slope(wz[o] + 0.5 * dx1[o] * k2[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
            for o in range(nt):
                h = dx1[o]
                s4 = _slope(wz[o] + h * k3[o], spt[o], alr[o], ber[o], gar[o], nnr[o])
                gpt[o] = wz[o] + h / 6.0 * (k1[o] + 2.0 * k2[o] + 2.0 * k3[o] + s4)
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
                vg[j] = 0.0
            for a in range(du):
                for j in range(nl):
                    bb[a, j] = 0.0
            for i in range(npp):
                o = i * nl
                wi = w_p[i]
                for j in range(nl):
                    dd = gpt[o + j] - gbar[j]
                    vg[j] += wi * dd * dd
                for a in range(du):
                    xa = xi_p[i, a]
                    for j in range(nl):
                        bb[a, j] += wi * (gpt[o + j] - gbar[j]) * xa
            for a in range(du - 1, -1, -1):  # r = L^-T b
                for j in range(nl):
                    rr[a, j] = bb[a, j]
                for c in range(a + 1, du):
                    for j in range(nl):
                        rr[a, j] -= L[c, a, j] * rr[c, j]
                for j in range(nl):
                    rr[a, j] /= L[a, a, j]
            for a in range(d):  # Cov(lin, g) = P_lin,u r
                for j in range(nl):
                    cv[a, j] = 0.0
                for c in range(du):
                    for j in range(nl):
                        cv[a, j] += P[a, 1 + c, j] * rr[c, j]
            # linear part F P F^T + q Q (G = F P first)
            for a in range(d):
                for c in range(d):
                    for j in range(nl):
                        G[a, c, j] = 0.0
                    for e in range(d):
                        fae = F[k - 1, a, e]
                        if fae != 0.0:
                            for j in range(nl):
                                G[a, c, j] += fae * P[e, c, j]
            for a in range(d):
                for c in range(a, d):
                    qac = Q[k - 1, a, c]
                    for j in range(nl):
                        P[a, c, j] = qq[j] * qac
                    for e in range(d):
                        fce = F[k - 1, c, e]
                        if fce != 0.0:
                            for j in range(nl):
                                P[a, c, j] += G[a, e, j] * fce
                    for j in range(nl):
                        P[c, a, j] = P[a, c, j]
            q00 = Q[k - 1, 0, 0]
            for a in range(d):  # cross terms with z_BW: F Cov(lin, g) + dz/dx * q Q[:, 0]
                qa0 = Q[k - 1, a, 0]
                for j in range(nl):
                    P[a, iz, j] = dbar[j] * qq[j] * qa0
                for e in range(d):
                    fae = F[k - 1, a, e]
                    if fae != 0.0:
                        for j in range(nl):
                            P[a, iz, j] += fae * cv[e, j]
                for j in range(nl):
                    P[iz, a, j] = P[a, iz, j]
            for j in range(nl):
                P[iz, iz, j] = vg[j] + dbar[j] * dbar[j] * qq[j] * q00
            for a in range(d):
                for j in range(nl):
                    pm[a, j] = mu[a, j]  # scratch: the old mean
            for a in range(d):
                for j in range(nl):
                    mu[a, j] = 0.0
                for e in range(d):
                    fae = F[k - 1, a, e]
                    if fae != 0.0:
                        for j in range(nl):
                            mu[a, j] += fae * pm[e, j]
            for j in range(nl):
                gb = gbar[j]
                mu[iz, j] = gb
                bad[j] = bad[j] if abs(gb) < BLOWUP else 1.0
        # ---------------- update with x~_k (linear) ----------------
        xk = xobs[k]
        for j in range(nl):
            m0 = mu[0, j]
            a00 = P[0, 0, j]
            rx = e2[j] * (m0 * m0 + a00)
            rx = rx if rx > sx2 else sx2
            sxx = a00 + rx
            ix = xk - m0
            llx[j] = -0.5 * (_LOG_2PI + _LN2 * _log2(sxx) + ix * ix / sxx)
            inn[j] = ix
            szz[j] = sxx
        for a in range(D):
            for j in range(nl):
                cv[a, j] = P[a, 0, j]
        for a in range(D):
            for j in range(nl):
                mu[a, j] += cv[a, j] * (inn[j] / szz[j])
            for c in range(a, D):
                for j in range(nl):
                    v = P[a, c, j] - cv[a, j] * cv[c, j] / szz[j]
                    P[a, c, j] = v
                    P[c, a, j] = v
        if pointwise:
            for j in range(nb):
                ll[j, k, 1] = inn[j]
                ll[j, k, 2] = szz[j]
        # ---------------- update with z~_k (points in (xdot, z_BW)) ----------------
        for a in range(D):
            for j in range(nl):
                pm[a, j] = mu[a, j]
            for c in range(D):
                for j in range(nl):
                    pP[a, c, j] = P[a, c, j]
        zk = zobs[k]
        for _ in range(iterations + 1):
            for j in range(nl):
                a1 = math.sqrt(max(P[1, 1, j], piv[1]))
                c1 = P[1, iz, j] / a1
                l1[j] = a1
                l31[j] = c1
                l3[j] = math.sqrt(max(P[iz, iz, j] - c1 * c1, piv[iz]))
                hbar[j] = 0.0
                rz[j] = 0.0
            if npu == 0:  # moments of c |xdot|^m sgn(xdot) in closed form (_gauss_moments)
                for j in range(nl):
                    cj = cc[j]
                    a1 = l1[j]
                    if cj != 0.0:
                        eg, kap, varg = damping_moments(mu[1, j], a1, mm[j])
                    else:
                        eg, kap, varg = 0.0, 0.0, 0.0
                    hb = mu[iz, j] + cj * eg
                    hbar[j] = hb
                    r1[j] = cj * kap
                    r2[j] = 1.0
                    om = cj * cj * (varg - kap * kap * a1 * a1)
                    vg[j] = om if om > 0.0 else 0.0
                    ri = e2[j] * (hb * hb + P[iz, iz, j] + 2.0 * cj * kap * P[1, iz, j] + cj * cj * varg)
                    rz[j] = ri if ri > sz2 else sz2
            else:
                for i in range(npu):
                    e1 = xi_u[i, 0]
                    e2i = xi_u[i, 1]
                    wi = w_u[i]
                    o = i * nl
                    for j in range(nl):
                        vi = mu[1, j] + l1[j] * e1
                        hi = mu[iz, j] + l31[j] * e1 + l3[j] * e2i + cc[j] * math.copysign(_power(abs(vi), mm[j]), vi)
                        hpt[o + j] = hi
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
                        dd = hpt[o + j] - hbar[j]
                        wd = wi * dd
                        b1[j] += wd * e1
                        b2[j] += wd * e2i
                        vg[j] += wd * dd
                for j in range(nl):
                    s2 = b2[j] / l3[j]
                    s1 = (b1[j] - l31[j] * s2) / l1[j]
                    r1[j] = s1
                    r2[j] = s2
                    om = vg[j] - (s1 * s1 * P[1, 1, j] + 2.0 * s1 * s2 * P[1, iz, j] + s2 * s2 * P[iz, iz, j])
                    vg[j] = om if om > 0.0 else 0.0
            for a in range(D):
                for j in range(nl):
                    cv[a, j] = pP[a, 1, j] * r1[j] + pP[a, iz, j] * r2[j]
            for j in range(nl):
                szz[j] = r1[j] * cv[1, j] + r2[j] * cv[iz, j] + vg[j] + rz[j]
                inn[j] = zk - (hbar[j] + r1[j] * (pm[1, j] - mu[1, j]) + r2[j] * (pm[iz, j] - mu[iz, j]))
            for a in range(D):
                for j in range(nl):
                    mu[a, j] = pm[a, j] + cv[a, j] * (inn[j] / szz[j])
                for c in range(a, D):
                    for j in range(nl):
                        v = pP[a, c, j] - cv[a, j] * cv[c, j] / szz[j]
                        P[a, c, j] = v
                        P[c, a, j] = v
        if pointwise:
            for j in range(nb):
                ll[j, k, 3] = inn[j]
                ll[j, k, 4] = szz[j]
        nbad = 0
        for j in range(nl):
            s = szz[j]
            iv = inn[j]
            lk = llx[j] - 0.5 * (_LOG_2PI + _LN2 * _log2(s) + iv * iv / s)
            t = tot[j] + lk
            tot[j] = t
            bj = bad[j] if t > -np.inf else 1.0  # NaN too
            bad[j] = bj
            nbad += 1 if bj != 0.0 else 0
            llx[j] = lk
        if pointwise:
            for j in range(nb):
                ll[j, k, 0] = llx[j]
        if nbad == nl:
            break
    for j in range(nb):
        t = tot[j]
        total[j] = t if bad[j] == 0.0 and t > -np.inf else -np.inf


@numba.njit(**_FLAGS)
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
def _filter_batch_blocks(code, thetas, eps, q, F, Q, xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u,
                         iterations, pointwise, nthreads):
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
    """Log-likelihood of every row of ``thetas``, in parallel over blocks of rows (as the four-state kernel).

    The arguments and the returned ``(total, ll)`` are those of
    :func:`bayes_bw.likelihood._eiv_kernels.filter_batch`, except that ``F``
    and ``Q`` have shape ``(N - 1, d, d)`` with ``d >= 3`` (first column
    ``(1, 0, ..., 0)``), ``mu0`` shape ``(d + 1,)``, ``p0`` shape
    ``(d + 1, d + 1)`` (its upper triangle is read) and ``xi_p`` shape
    ``(Kp, d)``.
    """
    d = F.shape[1]
    if F.ndim != 3 or d < 3 or F.shape[2] != d or Q.shape != F.shape:
        raise ValueError(f"F and Q must have shape (N - 1, d, d) with d >= 3, got {F.shape} and {Q.shape}")
    if mu0.shape != (d + 1,) or p0.shape != (d + 1, d + 1) or xi_p.shape[1] != d:
        raise ValueError(f"mu0, p0 and xi_p must have shapes ({d + 1},), ({d + 1}, {d + 1}) and (K, {d}), got "
                         f"{mu0.shape}, {p0.shape} and {xi_p.shape}")
    return _filter_batch_blocks(code, np.ascontiguousarray(thetas, dtype=float),
                                np.ascontiguousarray(eps, dtype=float), np.ascontiguousarray(q, dtype=float), F, Q,
                                xobs, zobs, dt, mu0, p0, sx0, sz0, xi_p, w_p, xi_u, w_u, iterations, pointwise,
                                numba.get_num_threads())

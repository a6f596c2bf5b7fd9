"""Compiled simulation kernels.

Every hot loop of bayes_bw lives here, written as a plain Python loop over
scalars and arrays and compiled with numba. The kernels take no Python
objects: a model is passed as an integer code and its parameters as a float
array in the paper's order ``(c, m, alpha, beta, gamma, n)``.

Integration scheme
------------------
The Bouc--Wen state is integrated with the classical fourth-order Runge--Kutta
method on an *integration grid* prepared once per excitation
(:meth:`bayes_bw.excitation.Excitation.integration_grid`): the sample interval
is cut into ``substeps`` equal steps and every step that contains a velocity
reversal is split at the reversal. The velocity is supplied at every grid node
and at every step midpoint, so the scheme never assumes a piecewise-linear
displacement (which would miss the turning points). Splitting at the reversals
keeps the fourth order: ``|xdot|`` has a kink there, and an unsplit step that
straddles it is only second-order accurate. How many substeps a parameter set
needs is the models' choice (:meth:`bayes_bw.models.HysteresisModel.substeps_for`);
:func:`simulate_batch_grids` integrates rows that need different grids in one
parallel call.

A parameter set whose state leaves the finite range returns NaN from the first
bad sample on; no exception is raised, so that a sampler can reject it.

Speed
-----
The parameter sets of a batch are integrated in blocks of up to ``LANES``
rows (padded to a multiple of ``VECTOR``), one block per thread at a time. In
a block, each Runge--Kutta stage is one loop over the rows, with nothing but
arithmetic in its body, which the compiler turns into SIMD instructions: the
rows are independent, so several vector chains are in flight at once and the
latency of one stage is hidden behind the others. ``|z|^n`` is computed as
``exp2(n log2 |z|)`` by :func:`_log2` and :func:`_exp2`, straight-line
polynomial code that vectorizes (a call to the C library's ``exp``/``log``
would not); both are accurate to about one unit in the last place (see their
docstrings). The model-specific work (the damping of Eq. 5) is done in loops
of its own, outside the stage loops, which therefore contain no branch.

The pure-Python versions are reachable as ``kernel.py_func``; the test-suite
checks that both agree.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: Integer codes of the models understood by the kernels.
PRESENT = 0  # Eq. 6a-c: z = z_BW + c |xdot|^m sgn(xdot), z_BW from Eq. 6b
COUPLED = 1  # Eq. 5: the damping term is part of the state seen by the BW terms
BOUC_WEN = 2  # Eq. 2: no damping term

#: States whose magnitude exceeds this are treated as blown up.
BLOWUP = 1.0e100

#: Rows of a block, integrated together, one SIMD loop per Runge--Kutta stage.
#: 16 rows are four 4-wide vectors, enough independent chains to hide the
#: latency of a stage (measured on an AVX-512 Xeon: 1.7x faster per
#: simulation than 8 rows).
LANES = 16

#: float64 lanes of the compiled SIMD loops (4 on x86-64 with AVX2 or AVX-512,
#: where LLVM prefers 256-bit vectors). Blocks are padded to a multiple of it:
#: a leftover row would run through the scalar remainder of every stage loop,
#: which costs as much as a whole vector (measured).
VECTOR = 4

# error_model="numpy": division follows IEEE 754 (no zero check, which would
# be a branch in the lane loops); fastmath "contract" only fuses a * b + c into
# one rounding (FMA) and keeps the IEEE semantics of NaN and inf, on which the
# blow-up detection relies.
_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_jit = numba.njit(**_FLAGS)
_inline = numba.njit(inline="always", **_FLAGS)

# --------------------------------------------------------------------------
# exp2 and log2 as vectorizable arithmetic
# --------------------------------------------------------------------------
_INV_LN2 = 1.4426950408889634  # 1 / ln 2
_MIN_NORMAL = 2.2250738585072014e-308  # 2^-1022
_SQRT_HALF_BITS = 0x3FE6A09E667F3BCD  # bit pattern of sqrt(1/2)
_ROUND = 6755399441055744.0  # 1.5 * 2^52: (y + _ROUND) - _ROUND rounds y to an integer

# log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)), s = f / (2 + f): the minimax
# coefficients of R on |s| <= 0.1716 of the FreeBSD/fdlibm ``e_log.c``
# (error below 1 ulp).
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01

# 2^r = sum_j (r ln 2)^j / j! on |r| <= 1/2, cut after j = 13: the remainder
# is below (ln 2 / 2)^14 / 14! * sqrt(2) < 1e-18.
_E0 = 1.0
_E1 = 0.6931471805599453
_E2 = 0.2402265069591007
_E3 = 0.05550410866482158
_E4 = 0.009618129107628477
_E5 = 0.0013333558146428441
_E6 = 0.00015403530393381606
_E7 = 1.5252733804059838e-05
_E8 = 1.3215486790144305e-06
_E9 = 1.0178086009239699e-07
_E10 = 7.054911620801121e-09
_E11 = 4.445538271870811e-10
_E12 = 2.567843599348821e-11
_E13 = 1.3691488853904124e-12


@_inline
def _log2(x):
    """Base-2 logarithm of ``x >= 0`` in straight-line arithmetic.

    ``x = 2^e m`` with ``m`` in ``[sqrt(1/2), sqrt(2))`` (read from the bits of
    ``x``), ``log m`` by the fdlibm polynomial. Measured error: at most 1.4
    ulp against a 40-digit reference over the normal range. Subnormal ``x``
    is flushed to zero: ``_log2(x) = -inf`` for ``x < 2^-1022``;
    ``_log2(inf) = inf``, NaN gives NaN.
    """
    x = float(x)  # a no-op when compiled; plain Python floats in .py_func (no numpy warnings)
    bits = np.float64(x).view(np.int64)
    # subtracting the bits of sqrt(1/2) makes the exponent field count from
    # there: k is the e of x = 2^e m with m in [sqrt(1/2), sqrt(2))
    k = (bits - _SQRT_HALF_BITS) >> 52
    m = float(np.int64(bits - (k << 52)).view(np.float64))
    e = float(k)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = w * (_LG2 + w * (_LG4 + w * _LG6)) + z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    hfsq = 0.5 * f * f
    out = e + (f - (hfsq - s * (hfsq + r))) * _INV_LN2
    out = -np.inf if x < _MIN_NORMAL else out  # 0 (and subnormals, flushed to 0)
    return x if not (x < np.inf) else out  # inf and NaN pass through


@_inline
def _exp2(y):
    """``2^y`` in straight-line arithmetic.

    ``y = k + r`` with integer ``k`` and ``|r| <= 1/2``; ``2^r`` from its
    Taylor series, ``2^k`` written into the exponent bits. Measured error: at
    most 0.8 ulp against a 40-digit reference. Results below ``2^-1021`` are
    flushed to 0 (never subnormal); ``2^y`` overflows to inf; NaN gives NaN.
    """
    y = float(y)  # a no-op when compiled; plain Python floats in .py_func (no numpy warnings)
    yc = y if y < 1024.0 else 1024.0  # also maps NaN to a safe integer below
    yc = yc if yc > -1021.0 else -1021.0
    k = (yc + _ROUND) - _ROUND  # nearest integer, in [-1021, 1024]
    r = y - k
    # the terms of degree >= 3 by Estrin's scheme (a tree of depth 4), the
    # last three by Horner's rule (which keeps the rounding error near 0.5 ulp);
    # a chain of 13 multiply-adds made the latency dominate the kernel
    r2 = r * r
    r4 = r2 * r2
    q = ((_E3 + _E4 * r) + (_E5 + _E6 * r) * r2) + ((_E7 + _E8 * r) + (_E9 + _E10 * r) * r2) * r4
    q = q + ((_E11 + _E12 * r) + _E13 * r2) * (r4 * r4)
    p = _E0 + r * (_E1 + r * (_E2 + r * q))
    half_scale = float(np.int64((np.int64(k) + 1022) << 52).view(np.float64))  # 2^(k - 1)
    # y >= 1024 overflows to inf in this product; y = +inf too, as r = +inf and
    # every coefficient is positive (no inf - inf); NaN stays NaN through r
    out = p * half_scale * 2.0
    return 0.0 if y < -1021.0 else out


@_inline
def _power(a, e):
    """``a^e`` for ``a >= 0``, as ``exp2(e log2 a)`` (0 for ``a = 0``, ``e > 0``).

    The relative error is ``ln 2`` times the absolute error of ``e log2 a``:
    a few ``1e-16 (1 + |e log2 a|)``, as for the C library's ``exp(e log a)``.
    """
    return _exp2(e * _log2(a))


# --------------------------------------------------------------------------
# The model equations
# --------------------------------------------------------------------------
@_jit
def _sign(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@_inline
def _bw_rate(v, z, alpha, beta, gamma, n):
    """Right-hand side of Eq. 2 at velocity ``v`` and state ``z``.

    ``|z|^(n-1) z`` is written ``sgn(z) |z|^n`` so that it stays finite at
    ``z = 0`` for ``n < 1``.
    """
    p = _power(abs(z), n)
    return alpha * v - beta * abs(v) * math.copysign(p, z) - gamma * v * p


@_jit
def _damping(v, c, m):
    """The m-th power velocity damping force ``c |v|^m sgn(v)`` (Eq. 3).

    The reference form; the kernels use :func:`_damping_log`, the same force
    from a ``log2 |v|`` computed once for all rows.
    """
    av = abs(v)
    if av == 0.0:
        return 0.0
    return c * av**m * _sign(v)


@_inline
def _damping_log(v, log2_abs_v, c, m):
    """``c |v|^m sgn(v)`` from a precomputed ``log2 |v|`` (``-inf`` for ``v = 0``)."""
    return c * math.copysign(_exp2(m * log2_abs_v), v)


# --------------------------------------------------------------------------
# The integrator
# --------------------------------------------------------------------------
@_jit
def _simulate_block(code, thetas, z0, h, v_node, v_mid, sample_node, v_sample, z_out, zbw_out):
    """Integrate a block of parameter sets; write z and z_BW at the sample times.

    Parameters
    ----------
    code : int
        ``PRESENT``, ``COUPLED`` or ``BOUC_WEN``.
    thetas : ndarray, shape (L, 6)
        Rows ``(c, m, alpha, beta, gamma, n)``; for ``BOUC_WEN`` c and m are ignored.
    z0 : float
        Initial Bouc--Wen state.
    h : ndarray, shape (M,)
        Step lengths of the integration grid.
    v_node, v_mid : ndarray, shape (M + 1,) and (M,)
        Velocity at the grid nodes and at the step midpoints.
    sample_node : ndarray of int, shape (N,)
        Grid node of each sample (increasing, ``sample_node[0] == 0``).
    v_sample : ndarray, shape (N,)
        Velocity at the samples (for the damping term).
    z_out, zbw_out : ndarray, shape (L, N)
        Output: total z and the Bouc--Wen state.

    Notes
    -----
    One loop over the L rows per Runge--Kutta stage (see the module notes);
    the per-row state lives in the rows of one work array.
    """
    coupled = code == COUPLED
    nl = thetas.shape[0]
    nsamp = sample_node.shape[0]
    work = np.empty((13, nl))
    c, m, alpha, beta, gamma, n = work[0], work[1], work[2], work[3], work[4], work[5]
    w, k1, k2, k3 = work[6], work[7], work[8], work[9]
    # Eq. 5: damping at the start node, midpoint and end node of the step (zero otherwise)
    d0, dh, d1 = work[10], work[11], work[12]
    for i in range(nl):
        c[i] = 0.0 if code == BOUC_WEN else thetas[i, 0]
        m[i] = 1.0 if code == BOUC_WEN else thetas[i, 1]
        alpha[i] = thetas[i, 2]
        beta[i] = thetas[i, 3]
        gamma[i] = thetas[i, 4]
        n[i] = thetas[i, 5]
        w[i] = z0
        zbw_out[i, 0] = z0
        d0[i] = 0.0
        dh[i] = 0.0
        d1[i] = 0.0
    # log2 |v| once per block (Eq. 5 only): the damping c |v|^m is then one exp2 per row
    log2_v_node = np.empty(v_node.shape[0] if coupled else 0)
    log2_v_mid = np.empty(v_mid.shape[0] if coupled else 0)
    if coupled:
        for k in range(v_node.shape[0]):
            log2_v_node[k] = _log2(abs(v_node[k]))
        for k in range(v_mid.shape[0]):
            log2_v_mid[k] = _log2(abs(v_mid[k]))
        for i in range(nl):
            d0[i] = _damping_log(v_node[0], log2_v_node[0], c[i], m[i])
    for j in range(1, nsamp):
        for k in range(sample_node[j - 1], sample_node[j]):
            hk = h[k]
            v0 = v_node[k]
            vh = v_mid[k]
            v1 = v_node[k + 1]
            if coupled:  # outside the stage loops, which stay free of branches
                for i in range(nl):
                    dh[i] = _damping_log(vh, log2_v_mid[k], c[i], m[i])
                    d1[i] = _damping_log(v1, log2_v_node[k + 1], c[i], m[i])
            for i in range(nl):
                k1[i] = _bw_rate(v0, w[i] + d0[i], alpha[i], beta[i], gamma[i], n[i])
            for i in range(nl):
                k2[i] = _bw_rate(vh, w[i] + dh[i] + 0.5 * hk * k1[i], alpha[i], beta[i], gamma[i], n[i])
            for i in range(nl):
                k3[i] = _bw_rate(vh, w[i] + dh[i] + 0.5 * hk * k2[i], alpha[i], beta[i], gamma[i], n[i])
            for i in range(nl):
                k4 = _bw_rate(v1, w[i] + d1[i] + hk * k3[i], alpha[i], beta[i], gamma[i], n[i])
                wi = w[i] + hk / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4)
                w[i] = wi if abs(wi) < BLOWUP else np.nan  # NaN stays NaN from here on
                d0[i] = d1[i]  # the next step starts at this node
        for i in range(nl):
            zbw_out[i, j] = w[i]
    if code == BOUC_WEN:
        for i in range(nl):
            for s in range(nsamp):
                z_out[i, s] = zbw_out[i, s]
    else:
        log2_v_sample = np.empty(nsamp)
        for s in range(nsamp):
            log2_v_sample[s] = _log2(abs(v_sample[s]))
        for i in range(nl):
            for s in range(nsamp):
                z_out[i, s] = zbw_out[i, s] + _damping_log(v_sample[s], log2_v_sample[s], c[i], m[i])


@_jit
def _block_rows(npar, nthreads):
    """Rows per block for ``npar`` rows on ``nthreads`` threads.

    At most ``LANES`` and a multiple of ``VECTOR``. A batch of more than
    ``LANES`` rows is cut into a multiple of ``nthreads`` blocks, so that every
    thread gets the same share (``prange`` hands each thread an equal number
    of blocks); a smaller batch is one block, integrated by one thread.
    """
    nblocks = (npar + LANES - 1) // LANES
    if nblocks > 1:
        nblocks = ((nblocks + nthreads - 1) // nthreads) * nthreads
    rows = (npar + nblocks - 1) // nblocks
    return min(LANES, ((rows + VECTOR - 1) // VECTOR) * VECTOR)


@_jit
def _padded_block(code, thetas, lo, nb, z0, h, v_node, v_mid, sample_node, v_sample, z):
    """Rows ``lo:lo + nb`` of ``thetas`` as one block, padded to a multiple of
    ``VECTOR`` rows with copies of the last; their total z goes to ``z[lo:lo + nb]``."""
    nsamp = sample_node.shape[0]
    npad = ((nb + VECTOR - 1) // VECTOR) * VECTOR
    th = np.empty((npad, thetas.shape[1]))
    for i in range(npad):
        for q in range(thetas.shape[1]):
            th[i, q] = thetas[lo + min(i, nb - 1), q]
    zb = np.empty((npad, nsamp))
    zbw = np.empty((npad, nsamp))
    _simulate_block(code, th, z0, h, v_node, v_mid, sample_node, v_sample, zb, zbw)
    for i in range(nb):
        for s in range(nsamp):
            z[lo + i, s] = zb[i, s]


@numba.njit(cache=True, nogil=True, parallel=True)
def simulate_batch(code, thetas, z0, h, v_node, v_mid, sample_node, v_sample, nthreads=1):
    """Simulate many parameter sets, in parallel over blocks of up to ``LANES`` rows.

    ``nthreads`` (the caller's ``numba.get_num_threads()``) only sets the block
    size (:func:`_block_rows`); a block that is not a multiple of ``VECTOR``
    rows is padded with copies of its last row. Returns an array of shape
    ``(P, N)`` with the total z of each row.
    """
    npar = thetas.shape[0]
    z = np.empty((npar, sample_node.shape[0]))
    rows = _block_rows(npar, nthreads)
    nblocks = (npar + rows - 1) // rows
    for b in numba.prange(nblocks):
        lo = b * rows
        _padded_block(code, thetas, lo, min(rows, npar - lo), z0, h, v_node, v_mid, sample_node, v_sample, z)
    return z


@numba.njit(cache=True, nogil=True, parallel=True)
def simulate_batch_grids(code, thetas, group_start, z0, h, h_start, v_node, v_mid, sample_node, v_sample,
                         nthreads=1):
    """:func:`simulate_batch` for rows that need different integration grids, in one parallel call.

    The rows of ``thetas`` come in ``G`` groups, group ``g`` being rows
    ``group_start[g]:group_start[g + 1]``, integrated on grid ``g``. The grids
    are concatenated: grid ``g`` has the steps ``h[h_start[g]:h_start[g + 1]]``
    and the same slice of ``v_mid``, the nodes ``v_node[h_start[g] + g :
    h_start[g + 1] + g + 1]`` (one more node than steps per grid), and its
    sample nodes (local to the grid) in row ``g`` of ``sample_node`` (G, N).
    Every group is cut into blocks as :func:`simulate_batch` cuts a batch, and
    all blocks of all groups share one ``prange``, so that a batch split
    between two grids still keeps every thread busy. Returns ``(P, N)``.
    """
    npar = thetas.shape[0]
    ngroups = group_start.shape[0] - 1
    z = np.empty((npar, sample_node.shape[1]))
    nblocks = 0
    for g in range(ngroups):
        n_g = group_start[g + 1] - group_start[g]
        if n_g > 0:
            rows = _block_rows(n_g, nthreads)
            nblocks += (n_g + rows - 1) // rows
    block_group = np.empty(nblocks, dtype=np.int64)
    block_lo = np.empty(nblocks, dtype=np.int64)
    block_nb = np.empty(nblocks, dtype=np.int64)
    b = 0
    for g in range(ngroups):
        n_g = group_start[g + 1] - group_start[g]
        if n_g > 0:
            rows = _block_rows(n_g, nthreads)
            for lo in range(group_start[g], group_start[g + 1], rows):
                block_group[b] = g
                block_lo[b] = lo
                block_nb[b] = min(rows, group_start[g + 1] - lo)
                b += 1
    for b in numba.prange(nblocks):
        g = block_group[b]
        h0, h1 = h_start[g], h_start[g + 1]
        _padded_block(code, thetas, block_lo[b], block_nb[b], z0, h[h0:h1], v_node[h0 + g : h1 + g + 1],
                      v_mid[h0:h1], sample_node[g], v_sample, z)
    return z


#: Noise models of :func:`loglik_batch` (the codes of :mod:`bayes_bw.likelihood.noise`).
NOISE_EQ15 = 0  # v = max(eps^2 z^2, floor^2)
NOISE_ADDITIVE = 1  # v = sigma^2
NOISE_MIXED = 2  # v = eps^2 z^2 + sigma^2
_HALF_LOG_2PI = 0.9189385332046727  # log(2 pi) / 2


_LN2 = 0.6931471805599453  # log 2


@_jit
def _row_loglik(noise_code, eps, sigma, floor2, z_obs, z_row, first, terms):
    """Gaussian log-likelihood of ``z_obs[first:]`` given one simulated row; NaN for a blow-up.

    ``-0.5 sum_k (log 2 pi v_k + (z~_k - z_k)^2 / v_k)`` with the variance
    ``v_k`` of noise model ``noise_code``. The terms are computed first, into
    ``terms`` (length >= N), in a loop without a branch or a call that the
    compiler turns into SIMD code (``log v`` as ``ln 2 * log2 v`` by
    :func:`_log2`; a blow-up makes its term NaN), then summed in order: the
    same sum as a plain loop, up to the last bits of ``log`` (3e-16 relative,
    measured), at about 0.6 times its cost.
    """
    e2 = eps * eps
    s2 = sigma * sigma
    n = z_row.shape[0]
    if noise_code == NOISE_EQ15:
        for k in range(first, n):
            zs = z_row[k]
            v = max(e2 * zs * zs, floor2)
            r = z_obs[k] - zs
            t = _LN2 * _log2(v) + r * r / v
            terms[k] = t if abs(zs) < BLOWUP else np.nan  # NaN too
    elif noise_code == NOISE_ADDITIVE:
        for k in range(first, n):
            zs = z_row[k]
            r = z_obs[k] - zs
            t = _LN2 * _log2(s2) + r * r / s2
            terms[k] = t if abs(zs) < BLOWUP else np.nan
    else:
        for k in range(first, n):
            zs = z_row[k]
            v = e2 * zs * zs + s2
            r = z_obs[k] - zs
            t = _LN2 * _log2(v) + r * r / v
            terms[k] = t if abs(zs) < BLOWUP else np.nan
    acc = 0.0
    for k in range(first, n):
        acc += terms[k]
    return -0.5 * acc - (n - first) * _HALF_LOG_2PI


@_jit
def _loglik_block(code, thetas, lo, nb, z0, h, v_node, v_mid, sample_node, v_sample, noise_code, noise_pars,
                  floor, z_obs, first, out):
    """Rows ``lo:lo + nb`` as one padded block; their log-likelihood goes to ``out[lo:lo + nb]``."""
    nsamp = sample_node.shape[0]
    npad = ((nb + VECTOR - 1) // VECTOR) * VECTOR
    th = np.empty((npad, thetas.shape[1]))
    for i in range(npad):
        for q in range(thetas.shape[1]):
            th[i, q] = thetas[lo + min(i, nb - 1), q]
    zb = np.empty((npad, nsamp))
    zbw = np.empty((npad, nsamp))
    _simulate_block(code, th, z0, h, v_node, v_mid, sample_node, v_sample, zb, zbw)
    floor2 = floor * floor
    terms = zbw[0]  # free after the simulation
    for i in range(nb):
        out[lo + i] = _row_loglik(noise_code, noise_pars[lo + i, 0], noise_pars[lo + i, 1], floor2, z_obs, zb[i],
                                  first, terms)


@numba.njit(cache=True, nogil=True, parallel=True)
def loglik_batch(code, thetas, z0, h, v_node, v_mid, sample_node, v_sample, noise_code, noise_pars, floor, z_obs,
                 first=0, nthreads=1):
    """Simulate many parameter sets and reduce each to its Gaussian log-likelihood.

    The same blocks as :func:`simulate_batch`, but each row's simulated z is
    reduced to ``sum_k log N(z_obs[k]; z_k, v_k)`` over ``k >= first`` inside
    the block (the (P, N) array of simulated values is never built).
    ``noise_pars`` has shape (P, 2): ``(eps, sigma)`` per row (the unused one
    ignored); ``floor`` is the variance floor of ``NOISE_EQ15``. Returns shape
    (P,), NaN for a row whose state blew up.
    """
    npar = thetas.shape[0]
    out = np.empty(npar)
    rows = _block_rows(npar, nthreads)
    nblocks = (npar + rows - 1) // rows
    for b in numba.prange(nblocks):
        lo = b * rows
        _loglik_block(code, thetas, lo, min(rows, npar - lo), z0, h, v_node, v_mid, sample_node, v_sample,
                      noise_code, noise_pars, floor, z_obs, first, out)
    return out


@_jit
def simulate_components(code, theta, z0, h, v_node, v_mid, sample_node, v_sample):
    """Simulate one parameter set; return ``(z, z_BW)`` at the samples."""
    nsamp = sample_node.shape[0]
    z = np.empty((1, nsamp))
    zbw = np.empty((1, nsamp))
    _simulate_block(code, theta.reshape((1, theta.shape[0])), z0, h, v_node, v_mid, sample_node, v_sample, z, zbw)
    return z[0], zbw[0]

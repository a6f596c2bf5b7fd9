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
straddles it is only second-order accurate.

A parameter set whose state leaves the finite range returns NaN from the first
bad sample on; no exception is raised, so that a sampler can reject it.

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

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _sign(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@_jit
def _bw_rate(v, z, alpha, beta, gamma, n):
    """Right-hand side of Eq. 2 at velocity ``v`` and state ``z``.

    ``|z|^(n-1) z`` is written ``sgn(z) |z|^n`` so that it stays finite at
    ``z = 0`` for ``n < 1``; ``|z|^n = exp(n log|z|)``.
    """
    az = abs(z)
    if az > 0.0:
        p = math.exp(n * math.log(az))
        sz = 1.0 if z > 0.0 else -1.0
    else:
        p = 0.0
        sz = 0.0
    return alpha * v - (beta * abs(v) * sz + gamma * v) * p


@_jit
def _damping(v, c, m):
    """The m-th power velocity damping force ``c |v|^m sgn(v)`` (Eq. 3)."""
    av = abs(v)
    if av == 0.0:
        return 0.0
    return c * av**m * _sign(v)


#: Parameter sets integrated together in one time loop. Their Runge--Kutta
#: chains are independent, so the processor overlaps their exp/log latencies
#: (measured 1.4x faster per simulation than one set at a time).
LANES = 8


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
    """
    nl = thetas.shape[0]
    nsamp = sample_node.shape[0]
    c = np.empty(nl)
    m = np.empty(nl)
    alpha = np.empty(nl)
    beta = np.empty(nl)
    gamma = np.empty(nl)
    n = np.empty(nl)
    w = np.empty(nl)
    for i in range(nl):
        c[i] = 0.0 if code == BOUC_WEN else thetas[i, 0]
        m[i] = 1.0 if code == BOUC_WEN else thetas[i, 1]
        alpha[i] = thetas[i, 2]
        beta[i] = thetas[i, 3]
        gamma[i] = thetas[i, 4]
        n[i] = thetas[i, 5]
        w[i] = z0
        zbw_out[i, 0] = z0
    coupled = code == COUPLED
    j = 1  # next sample to write
    for k in range(h.shape[0]):
        hk = h[k]
        v0 = v_node[k]
        vh = v_mid[k]
        v1 = v_node[k + 1]
        write = j < nsamp and sample_node[j] == k + 1
        for i in range(nl):
            wi = w[i]
            if coupled:
                d0 = _damping(v0, c[i], m[i])
                dh = _damping(vh, c[i], m[i])
                d1 = _damping(v1, c[i], m[i])
            else:
                d0 = 0.0
                dh = 0.0
                d1 = 0.0
            a_, b_, g_, n_ = alpha[i], beta[i], gamma[i], n[i]
            k1 = _bw_rate(v0, wi + d0, a_, b_, g_, n_)
            k2 = _bw_rate(vh, wi + dh + 0.5 * hk * k1, a_, b_, g_, n_)
            k3 = _bw_rate(vh, wi + dh + 0.5 * hk * k2, a_, b_, g_, n_)
            k4 = _bw_rate(v1, wi + d1 + hk * k3, a_, b_, g_, n_)
            wi = wi + hk / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            if not (abs(wi) < BLOWUP):
                wi = np.nan  # stays NaN from here on
            w[i] = wi
            if write:
                zbw_out[i, j] = wi
        if write:
            j += 1
    for i in range(nl):
        for s in range(nsamp):
            z_out[i, s] = zbw_out[i, s] + _damping(v_sample[s], c[i], m[i])


@numba.njit(cache=True, nogil=True, parallel=True)
def simulate_batch(code, thetas, z0, h, v_node, v_mid, sample_node, v_sample):
    """Simulate many parameter sets, in parallel over blocks of ``LANES`` rows.

    Returns an array of shape ``(P, N)`` with the total z of each row.
    """
    npar = thetas.shape[0]
    nsamp = sample_node.shape[0]
    z = np.empty((npar, nsamp))
    nblocks = (npar + LANES - 1) // LANES
    for b in numba.prange(nblocks):
        lo = b * LANES
        hi = min(npar, lo + LANES)
        zbw = np.empty((hi - lo, nsamp))
        _simulate_block(code, thetas[lo:hi], z0, h, v_node, v_mid, sample_node, v_sample, z[lo:hi], zbw)
    return z


@_jit
def simulate_components(code, theta, z0, h, v_node, v_mid, sample_node, v_sample):
    """Simulate one parameter set; return ``(z, z_BW)`` at the samples."""
    nsamp = sample_node.shape[0]
    z = np.empty((1, nsamp))
    zbw = np.empty((1, nsamp))
    _simulate_block(code, theta.reshape((1, theta.shape[0])), z0, h, v_node, v_mid, sample_node, v_sample, z, zbw)
    return z[0], zbw[0]

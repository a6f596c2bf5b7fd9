"""Shared helpers of the gamma-bias study: the record, the filter's states, the particle-filter reference."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _eiv_kernels_v2 as kv2  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic  # noqa: E402
from bayes_bw.likelihood._pf import pf_log_likelihood  # noqa: E402

TRUTH = np.array(list(CANONICAL_TRUTH.values()))


def record(seed: int, noise: float = 0.02, duration: float = 20.0):
    return synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, duration, 200.0), noise=noise, seed=seed)


def ckf_states(lik, coords, q=None):
    """The filter of ``lik`` with its per-sample terms and filtered states.

    Returns ``(total (P,), pointwise (P, N), mu (P, N, 4), P (P, N, 4, 4))``.
    """
    th, eps = lik._split(coords)
    qq = np.full(len(th), lik.q if q is None else q, dtype=float)
    with np.errstate(all="ignore"):
        tot, ll = kv2.filter_batch(lik.model.code, th, eps, qq, lik._F, lik._Q, lik._x, lik._z, lik.dt, lik.mu0,
                                   lik.P0, lik.sigma0_x, lik.sigma0, lik._xi_p, lik._w_p, lik._xi_u, lik._w_u,
                                   lik.iterations, True)
    n = ll.shape[1]
    return tot, ll[:, :, 0], ll[:, :, 5:9], ll[:, :, 9:25].reshape(len(th), n, 4, 4)


def ckf_and_pf(lik, coords, k0=40, npart=4000, seeds=0, q=None, jitter=0.0):
    """CKF and PF log-likelihoods of samples k0+1..N, both from the CKF's filtering distribution at k0.

    Returns ``(ckf (P,), pf (P,), min ESS (P,))``.
    """
    coords = np.atleast_2d(coords)
    _, pw, mu, P = ckf_states(lik, coords, q)
    ckf = pw[:, k0 + 1:].sum(axis=1)
    pf, ess = pf_log_likelihood(lik, coords, npart=npart, seeds=seeds, q=q, start=(k0, mu[:, k0], P[:, k0]),
                                jitter=jitter)
    return ckf, pf, ess[:, k0 + 1:].min(axis=1)

"""Least-squares plumbing shared by stages 1--3 of the estimator.

The scipy call (bounded trust-region reflective or plain Levenberg--Marquardt),
the bounds and their feasible start, the optimiser's status texts, the
sanitising of residual vectors, the Jacobian covariance and the per-stage
record that :attr:`~bayes_bw.estimate.EstimateResult.stages` keeps.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy import optimize

#: Entries of a residual vector are clipped to this magnitude (a parameter set
#: whose terms overflow gives a huge but finite cost, so the step is rejected).
_HUGE = 1.0e50

_STATUS = {
    -1: "improper input to the optimiser",
    0: "maximum number of function evaluations reached",
    1: "gradient tolerance met",
    2: "cost tolerance met",
    3: "step tolerance met",
    4: "cost and step tolerances met",
}


def _sanitize(a: np.ndarray, fill: float = _HUGE) -> np.ndarray:
    """Replace NaN by ``fill`` and clip to ``[-_HUGE, _HUGE]`` (no warnings)."""
    a = np.where(np.isnan(a), fill, a)
    return np.clip(a, -_HUGE, _HUGE)


def _bounds_arrays(model, bounds):
    """``(lo, hi)`` arrays in the model's parameter order; None for ``bounds="none"``."""
    names = model.param_names
    if bounds is None:
        bounds = model.default_bounds
    if bounds == "none":
        return None
    try:
        lo = np.array([float(bounds[k][0]) for k in names])
        hi = np.array([float(bounds[k][1]) for k in names])
    except (KeyError, TypeError, IndexError, ValueError):
        raise ValueError(
            f"bounds must map every parameter ({', '.join(names)}) to (lo, hi), or be None or 'none'; "
            f"got {bounds!r}"
        ) from None
    if np.any(~(lo < hi)):
        i = int(np.flatnonzero(~(lo < hi))[0])
        raise ValueError(f"bounds for {names[i]} must satisfy lo < hi, got ({lo[i]}, {hi[i]})")
    return lo, hi


def _inside(x, lo, hi):
    """Clip ``x`` strictly inside ``[lo, hi]`` (trust-region methods need a feasible start)."""
    margin = 1e-6 * (hi - lo)
    return np.clip(x, lo + margin, hi - margin)


def _solve(residual, jacobian, x0, bnd, ls_kw):
    """:func:`scipy.optimize.least_squares`: Levenberg--Marquardt when ``bnd`` is None, else bounded TRF."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if bnd is None:
            return optimize.least_squares(residual, x0, jac=jacobian, method="lm", x_scale="jac", **ls_kw)
        return optimize.least_squares(residual, _inside(x0, *bnd), jac=jacobian, method="trf",
                                      bounds=bnd, x_scale="jac", **ls_kw)


def _covariance(J, r):
    """``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (K - k)``; None if J is rank deficient."""
    K, k = J.shape
    if K <= k or not np.all(np.isfinite(J)):
        return None
    s2 = float(r @ r) / (K - k)
    # scale the columns for a well-conditioned inverse
    d = np.sqrt(np.sum(J * J, axis=0))
    if np.any(d == 0):
        return None
    Js = J / d
    u, sv, vt = np.linalg.svd(Js, full_matrices=False)
    if sv[-1] <= 1e-10 * sv[0]:
        return None
    inv = (vt.T / sv**2) @ vt
    return s2 * inv / np.outer(d, d)


def _params_or_none(model, theta):
    try:
        return model.params(np.asarray(theta, dtype=float))
    except ValueError:
        return None


def _stage_record(model, stage: str, sol, t0: float) -> dict:
    """The entry of ``EstimateResult.stages`` for an optimiser run ``sol`` started at ``t0``."""
    return {"stage": stage, "params": _params_or_none(model, sol.x), "cost": float(sol.cost),
            "nfev": int(sol.nfev), "status": int(sol.status), "message": _STATUS.get(sol.status, sol.message),
            "seconds": time.perf_counter() - t0}

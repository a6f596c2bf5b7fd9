"""Multi-start of the estimator from a grid of initial exponents ``(m0, n0)``.

The paper's Table 4 starts (:data:`TABLE4_GRID`), their validation
(:func:`start_pairs`) and :func:`multistart`, which keeps the converged fit
with the smallest E_z (Eq. 16).
"""

from __future__ import annotations

import warnings

from .._validation import as_float
from ..data import Dataset
from ..exceptions import ConvergenceWarning
from ..input_model import input_model
from ..models import get_model
from .estimator import _check_data, estimate
from .results import MultistartResult

__all__ = ["TABLE4_GRID", "start_pairs", "multistart"]

#: The initial ``(m0, n0)`` pairs of the paper's Table 4 (the default multi-start grid).
TABLE4_GRID: tuple[tuple[float, float], ...] = (
    (0.6, 1.0), (0.6, 2.0), (0.6, 5.0), (0.6, 8.0),
    (0.3, 3.0), (0.5, 3.0), (0.7, 3.0), (0.8, 3.0),
)


def start_pairs(grid=None) -> list[tuple[float, float]]:
    """Validated ``(m0, n0)`` starts; ``None`` gives the paper's Table 4 grid."""
    pairs = []
    for item in list(TABLE4_GRID if grid is None else grid):
        try:
            m0, n0 = item
        except (TypeError, ValueError):
            raise ValueError(f"grid entries must be (m0, n0) pairs, got {item!r}") from None
        pairs.append((as_float("m0", m0, positive=True), as_float("n0", n0, positive=True)))
    return pairs


def multistart(data: Dataset, model="present", grid=None, **kwargs) -> MultistartResult:
    """Run :func:`estimate` from a grid of initial ``(m0, n0)``; keep the best converged fit.

    Parameters
    ----------
    data : Dataset
    model : str or HysteresisModel
    grid : sequence of (m0, n0), optional
        Default :data:`TABLE4_GRID`, the starts of the paper's Table 4.
    **kwargs
        Passed to :func:`estimate` (``form``, ``refine``, ``paper``, ...).

    Returns
    -------
    MultistartResult
        ``best`` is the converged fit with the smallest E_z (Eq. 16); every
        start's result is kept in ``results``.

    Notes
    -----
    The paper remarks that several initial values of m are needed in practice
    (Section 3.4, Table 4). The input model is built once and shared.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
    >>> from bayes_bw.estimate import multistart
    >>> data = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.01, seed=1)
    >>> ms = multistart(data)
    >>> len(ms.results), ms.converged
    (8, True)
    """
    model = get_model(model)
    pairs = start_pairs(grid)
    if not pairs:
        raise ValueError("grid must hold at least one (m0, n0) pair")
    if kwargs.get("excitation") is None:
        _check_data(data, None)
        kwargs["excitation"] = input_model(data)
    results = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for m0, n0 in pairs:
            results.append(estimate(data, model, m0=m0, n0=n0, **kwargs))
    ok = [r for r in results if r.converged]
    best = min(ok, key=lambda r: r.E_z) if ok else None
    if best is None:
        warnings.warn("multistart: no start converged", ConvergenceWarning, stacklevel=2)
    return MultistartResult(best=best, results=results, grid=pairs)

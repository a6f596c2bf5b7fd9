"""Binomial acceptance bands and the collection of batch rows, shared by the calibration tests.

Each test module states its own family-wise false-alarm rate and derives its
bands from it (see their module notes); the arithmetic is here once.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import binom

#: Interval levels whose coverage is counted.
LEVELS = (0.5, 0.9)
#: The relaxed stopping rule of the calibration tests (``tests/test_calibration_table6.py`` gives the
#: argument: coverage needs unbiased intervals, and 300 effective draws put an empirical 90 % interval's
#: mass at 0.894, far inside the bands), capped at 3000 steps.
RELAXED_RUN = dict(n_walkers=32, max_steps=3000, check_every=100, n_tau=30.0, tau_rtol=0.05,
                   max_rhat=None, min_ess=300.0, log_likelihood=False)


def band(n_rep: int, p: float, alpha_cell: float) -> tuple[int, int]:
    """Acceptance band ``[lo, hi]`` of a Binomial(n_rep, p) count at two-sided level ``alpha_cell``."""
    return int(binom.ppf(alpha_cell / 2, n_rep, p)), int(binom.isf(alpha_cell / 2, n_rep, p))


def outside_band(hits: np.ndarray, alpha_family: float) -> np.ndarray:
    """Int (ndim, levels): -1 below its band, +1 above, 0 inside (Bonferroni over all cells)."""
    n_rep, ndim, _ = hits.shape
    a = alpha_family / (ndim * len(LEVELS))
    out = np.zeros((ndim, len(LEVELS)), dtype=int)
    for j, level in enumerate(LEVELS):
        lo, hi = band(n_rep, level, a)
        k = hits[:, :, j].sum(axis=0)
        out[:, j] = np.where(k < lo, -1, np.where(k > hi, 1, 0))
    return out


def coverage_table(hits: np.ndarray, names, title: str, alpha_family: float) -> str:
    """Counts per cell beside their bands, one line per level."""
    n_rep = hits.shape[0]
    a = alpha_family / (len(names) * len(LEVELS))
    lines = [f"{title}: R = {n_rep}, per-cell alpha = {a:.3g}"]
    for j, level in enumerate(LEVELS):
        lo, hi = band(n_rep, level, a)
        cells = " ".join(f"{n}={hits[:, i, j].sum()}" for i, n in enumerate(names))
        lines.append(f"  {int(level * 100)} %: band [{lo}, {hi}]  {cells}")
    return "\n".join(lines)


def collect(rows, names) -> tuple[np.ndarray, dict]:
    """Hits (n_rep, ndim, levels) and diagnostics of the batch rows of one setting.

    Returns ``hits`` (bool) and ``info`` with ``names``, ``ess_min``,
    ``converged`` and ``wall_s`` (arrays over the records). A failed record
    fails the test.
    """
    failed = [(r["name"], r["reason"]) for r in rows if r["status"] == "failed"]
    assert not failed, failed
    hits = np.zeros((len(rows), len(names), len(LEVELS)), dtype=bool)
    for i, r in enumerate(rows):
        cov = r["analysis"]["coverage"]
        assert tuple(cov["names"]) == names
        for j, level in enumerate(LEVELS):
            hits[i, :, j] = [cov["hits"][f"{level:g}"][k] for k in names]
    info = dict(names=names, ess_min=np.array([r["ess_bulk_min"] for r in rows]),
                converged=np.array([r["status"] == "converged" for r in rows]),
                wall_s=np.array([r["wall_s"] for r in rows]))
    return hits, info

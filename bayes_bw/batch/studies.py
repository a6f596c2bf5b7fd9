"""Per-record analyses of calibration studies, run in the record's task next to its posterior.

Each analysis reads the record's posterior and the truth carried by its
(synthetic) data and returns a small JSON dict, stored in the row's
``analysis`` field, so that a study needs the run directories only for
inspection:

``coverage``
    For each central credible level (``levels``, default 0.5 and 0.9), whether
    the interval of posterior quantiles ``(1 - level) / 2`` and
    ``(1 + level) / 2`` of the kept draws contains the truth, per coordinate
    (``hits``); the standardised error ``(mean - truth) / sd`` (``z``); the
    posterior CDF at the truth, the fraction of kept draws below it (``pit``:
    uniform on (0, 1) over records drawn from the prior, and the finest
    summary of where the truth falls at a fixed truth). With ``hdi=True``
    also the hits of the highest-density intervals of the same levels
    (``hits_hdi``: the shortest interval holding ``ceil(level * n)`` of the n
    sorted draws of that coordinate).
``sbc``
    The rank of the truth among ``L`` kept draws (thinned again by ``thin``,
    picked at random without replacement -- with replacement, flagged
    ``resampled``, when fewer are kept), per coordinate (Talts et al. 2018).
    The pick is seeded by the record's ``meta["rank_seed"]`` (a list of ints
    for :func:`numpy.random.default_rng`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = ["ANALYSES", "truth_vector", "coverage", "sbc_ranks", "hdi_interval"]


def truth_vector(names, data) -> np.ndarray | None:
    """The true value of each sampled coordinate (model parameters, then ``eps``), or None."""
    truth = getattr(data, "truth", None)
    if not truth or "params" not in truth:
        return None
    vals = []
    for k in names:
        if k == "eps":
            if truth.get("eps") is None:
                return None
            vals.append(float(truth["eps"]))
        elif k in truth["params"]:
            vals.append(float(truth["params"][k]))
        else:
            return None
    return np.array(vals)


def hdi_interval(values, level: float) -> tuple[float, float]:
    """The shortest interval holding ``ceil(level * n)`` of the ``n`` draws ``values`` (a sample HDI).

    Examples
    --------
    >>> hdi_interval([0.0, 1.0, 1.1, 1.2, 5.0], 0.6)
    (1.0, 1.2)
    """
    x = np.sort(np.asarray(values, dtype=float))
    n = x.size
    k = min(n, max(1, math.ceil(float(level) * n)))
    widths = x[k - 1:] - x[:n - k + 1]
    i = int(np.argmin(widths))
    return float(x[i]), float(x[i + k - 1])


def coverage(result, data, options: Mapping, meta: Mapping) -> dict:
    """Hits of the central intervals and standardised errors (see the module notes)."""
    names = tuple(result.names)
    true = truth_vector(names, data)
    if true is None:
        raise ValueError("coverage needs data with a truth for every sampled coordinate (synthetic records)")
    flat = result.flat_samples()
    hits = {}
    for level in options.get("levels", (0.5, 0.9)):
        q = (1 - float(level)) / 2
        lo, hi = np.quantile(flat, [q, 1 - q], axis=0)
        hits[f"{float(level):g}"] = {k: bool(a <= t <= b) for k, a, t, b in zip(names, lo, true, hi)}
    mean = flat.mean(axis=0)
    sd = flat.std(axis=0)
    out = {"names": list(names), "hits": hits,
           "z": {k: float((m - t) / s) if s > 0 else None for k, m, t, s in zip(names, mean, true, sd)},
           "pit": {k: float(v) for k, v in zip(names, (flat < true).mean(axis=0))}}
    if options.get("hdi", False):
        out["hits_hdi"] = {}
        for level in options.get("levels", (0.5, 0.9)):
            ivs = [hdi_interval(flat[:, i], float(level)) for i in range(flat.shape[1])]
            out["hits_hdi"][f"{float(level):g}"] = {k: bool(a <= t <= b) for k, (a, b), t in zip(names, ivs, true)}
    return out


def sbc_ranks(result, data, options: Mapping, meta: Mapping) -> dict:
    """SBC ranks of the truth among ``L`` draws (see the module notes)."""
    names = tuple(result.names)
    true = truth_vector(names, data)
    if true is None:
        raise ValueError("sbc needs data with a truth for every sampled coordinate (synthetic records)")
    L = int(options.get("L", 99))
    thin = int(options.get("thin", 2))
    draws = result.draws[:, ::thin, :]  # (walkers, draws, ndim)
    flat = draws.reshape(-1, draws.shape[-1])
    rng = np.random.default_rng(meta.get("rank_seed", 0))
    short = flat.shape[0] < L
    pick = rng.choice(flat.shape[0], L, replace=short)
    ranks = (flat[pick] < true).sum(axis=0)
    return {"L": L, "thin": thin, "ranks": {k: int(r) for k, r in zip(names, ranks)},
            "n_kept": int(flat.shape[0]), "resampled": bool(short)}


#: name -> function(result, data, options, meta) -> JSON dict.
ANALYSES = {"coverage": coverage, "sbc": sbc_ranks}

"""Sensitivity of the estimate and the posterior to the initial m (the paper's Table 4).

The paper remarks (Section 3.4, Table 4) that the two-stage estimator depends
on the initial exponents: from ``(m0, n0) = (0.8, 3)`` at 1 % noise its
Levenberg--Marquardt stage ended at beta = 94, gamma = -94, n = 46.
:func:`initial_m_sensitivity` repeats that study and carries it on to the
posterior. For every start ``(m0, n0)`` of :data:`bayes_bw.estimate.TABLE4_GRID`
(plus larger m0 at n0 = 3) it runs

* the paper's two stages (``estimate(..., paper=True)``: derivative form of
  Eq. 7, unbounded Levenberg--Marquardt), where a start can fail;
* the default estimate (``refine=True``: integral form, bounded stage 2,
  output-error stage 3);
* the posterior (:func:`bayes_bw.sampler.sample`) started from each of the two
  estimates -- a ball scaled by the estimate's covariance, or prior draws
  when the estimate failed;

and compares the posteriors across starts: the largest standardised
difference of posterior means over all pairs of starts and all coordinates,
whether every pair of 90 % HDIs overlaps, and the rank-normalised split R-hat
of the starts, each start's kept draws forming one chain.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np

from ._validation import as_float, as_int
from .data import Dataset
from .diagnostics import across_start_rhat
from .estimate import estimate, start_pairs
from .exceptions import ConvergenceWarning
from .input_model import input_model
from .likelihood import default_sigma0
from .models import get_model

__all__ = ["initial_m_sensitivity", "SensitivityResult", "sensitivity_plot", "across_start_rhat", "MODES"]

#: Estimator modes of the study: label -> keyword arguments of :func:`~bayes_bw.estimate.estimate`.
MODES: dict[str, dict[str, Any]] = {
    "paper": {"paper": True},
    "refined": {"refine": True},
}

#: Credible mass of the intervals compared across starts.
HDI_PROB = 0.9


def _agreement(summaries: list, names, chains: list, converged: list) -> dict[str, Any]:
    """Across-start comparison of posterior summaries (DataFrames indexed by name)."""
    out: dict[str, Any] = {"n_starts": len(summaries), "n_converged": int(sum(bool(c) for c in converged))}
    if len(summaries) < 2:
        out.update(max_z=None, max_z_param=None, max_z_pair=None, hdi_overlap=None, r_hat=None, r_hat_max=None)
        return out
    best = (-1.0, None, None)
    overlap = True
    for i, j in combinations(range(len(summaries)), 2):
        a, b = summaries[i], summaries[j]
        for k in names:
            pooled = math.sqrt(0.5 * (a.loc[k, "sd"] ** 2 + b.loc[k, "sd"] ** 2))
            zk = abs(a.loc[k, "mean"] - b.loc[k, "mean"]) / pooled if pooled > 0 else math.inf
            if zk > best[0]:
                best = (zk, k, (i, j))
            if a.loc[k, "hdi_high"] < b.loc[k, "hdi_low"] or b.loc[k, "hdi_high"] < a.loc[k, "hdi_low"]:
                overlap = False
    rh = across_start_rhat(chains)
    out.update(max_z=float(best[0]), max_z_param=best[1], max_z_pair=list(best[2]), hdi_overlap=overlap,
               r_hat={k: float(v) for k, v in zip(names, rh)}, r_hat_max=float(np.max(rh)))
    return out


@dataclass(eq=False)
class SensitivityResult:
    """Result of :func:`initial_m_sensitivity`.

    Attributes
    ----------
    grid : list of (m0, n0)
        The starts, in order.
    estimates : dict
        ``mode -> list of EstimateResult`` (one per start), modes of :data:`MODES`.
    posteriors : dict
        ``mode -> list of PosteriorResult`` (one per start); empty lists for
        modes whose posterior was not run.
    summaries : dict
        ``mode -> list of DataFrame`` (posterior summary per start).
    agreement : dict
        ``mode -> dict``: ``max_z`` (largest ``|mean_i - mean_j| / sqrt((sd_i^2
        + sd_j^2) / 2)`` over pairs of starts and coordinates), ``max_z_param``,
        ``max_z_pair`` (indices into ``grid``), ``hdi_overlap`` (every pair
        of 90 % HDIs overlaps, for every coordinate), ``r_hat`` (name -> R-hat
        across starts, :func:`across_start_rhat`), ``r_hat_max``, ``n_starts``,
        ``n_converged`` (posteriors that met the sampler's stopping rule; a
        diffuse unconverged posterior overlaps every interval, so read
        ``hdi_overlap`` and ``max_z`` together with it and with R-hat).
    names : tuple of str
        Sampled coordinates (model parameters, then ``eps`` unless fixed).
    param_names : tuple of str
    truth : dict or None
        True values (with ``eps``) for synthetic data.
    data_name : str or None
    seconds : float
    """

    grid: list
    estimates: dict
    posteriors: dict
    summaries: dict
    agreement: dict
    names: tuple
    param_names: tuple
    truth: dict | None = None
    data_name: str | None = None
    seconds: float = 0.0
    hdi_prob: float = HDI_PROB
    sample_kwargs: dict = field(default_factory=dict)

    @property
    def modes(self) -> tuple[str, ...]:
        return tuple(self.estimates)

    @property
    def posterior_modes(self) -> tuple[str, ...]:
        return tuple(m for m, p in self.posteriors.items() if p)

    def failed_starts(self, mode: str = "paper") -> list[tuple[float, float]]:
        """The ``(m0, n0)`` whose estimate in ``mode`` did not converge."""
        return [g for g, r in zip(self.grid, self.estimates[mode]) if not r.converged]

    def agreement_for(self, mode: str, starts=None) -> dict[str, Any]:
        """The across-start comparison of :attr:`agreement` over a subset of the starts.

        Parameters
        ----------
        mode : str
            A posterior mode (``"paper"`` or ``"refined"``).
        starts : sequence of (m0, n0), optional
            Default: every start.
        """
        if mode not in self.posterior_modes:
            raise ValueError(f"mode must be one of {', '.join(map(repr, self.posterior_modes))}, got {mode!r}")
        idx = list(range(len(self.grid)))
        if starts is not None:
            want = [(float(a), float(b)) for a, b in starts]
            missing = [g for g in want if g not in self.grid]
            if missing:
                raise ValueError(f"starts {missing!r} are not in the grid {self.grid!r}")
            idx = [self.grid.index(g) for g in want]
        out = _agreement([self.summaries[mode][i] for i in idx], self.names,
                         [self.posteriors[mode][i].draws for i in idx],
                         [self.posteriors[mode][i].converged for i in idx])
        if out.get("max_z_pair") is not None:
            out["max_z_pair"] = [idx[i] for i in out["max_z_pair"]]
        return out

    def table(self):
        """One row per start, a pandas DataFrame.

        Columns: ``m0, n0``; per estimator mode ``<mode>_converged``,
        ``<mode>_reason`` (empty when converged), ``<mode>_<param>``,
        ``<mode>_E_z``; per posterior (started from the ``<mode>`` estimate)
        ``post_<mode>_start`` (``estimate`` or ``prior``),
        ``post_<mode>_converged``, ``post_<mode>_<name>_{mean,sd,hdi_low,hdi_high}``,
        ``post_<mode>_r_hat_max``, ``post_<mode>_ess_min``, ``post_<mode>_sigma0``,
        ``post_<mode>_n_steps``, ``post_<mode>_wall_s``.
        """
        import pandas as pd

        rows = []
        for i, (m0, n0) in enumerate(self.grid):
            row: dict[str, Any] = {"m0": m0, "n0": n0}
            for mode, ests in self.estimates.items():
                r = ests[i]
                row[f"{mode}_converged"] = bool(r.converged)
                row[f"{mode}_reason"] = "" if r.converged else r.message
                for k in self.param_names:
                    row[f"{mode}_{k}"] = float(r.params[k])
                row[f"{mode}_E_z"] = float(r.E_z)
            for mode in self.posterior_modes:
                p, s = self.posteriors[mode][i], self.summaries[mode][i]
                pre = f"post_{mode}"
                row[f"{pre}_start"] = p.start_source
                row[f"{pre}_converged"] = bool(p.converged)
                for k in self.names:
                    for col in ("mean", "sd", "hdi_low", "hdi_high"):
                        row[f"{pre}_{k}_{col}"] = float(s.loc[k, col])
                row[f"{pre}_r_hat_max"] = float(s["r_hat"].max())
                row[f"{pre}_ess_min"] = float(s["ess_bulk"].min())
                row[f"{pre}_sigma0"] = float(p.log_posterior.sigma0)
                row[f"{pre}_n_steps"] = int(p.n_steps)
                row[f"{pre}_wall_s"] = float(p.wall_s)
            rows.append(row)
        return pd.DataFrame(rows)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable record: the table's rows, the agreement, the setup."""
        rows = self.table().to_dict(orient="records")
        for r in rows:
            for k, v in r.items():
                if isinstance(v, float) and not math.isfinite(v):
                    r[k] = None
                elif isinstance(v, (np.floating, np.integer, np.bool_)):
                    r[k] = v.item()
        return {
            "data": self.data_name,
            "grid": [list(g) for g in self.grid],
            "modes": {m: dict(MODES[m]) for m in self.modes},
            "posterior_modes": list(self.posterior_modes),
            "names": list(self.names),
            "truth": self.truth,
            "hdi_prob": self.hdi_prob,
            "failed": {m: [list(g) for g in self.failed_starts(m)] for m in self.modes},
            "agreement": self.agreement,
            "rows": rows,
            "sample_kwargs": {k: v for k, v in self.sample_kwargs.items() if isinstance(v, (int, float, str, bool))},
            "seconds": self.seconds,
        }

    def format(self) -> str:
        """A plain-text report: estimates per start, posterior means, agreement."""
        lines = []
        names = self.param_names
        for mode in self.modes:
            lines.append(f"two-stage estimate, {mode} mode ({MODES[mode]}):")
            lines.append("    m0    n0  " + "  ".join(f"{k:>9s}" for k in names) + "  status")
            for (m0, n0), r in zip(self.grid, self.estimates[mode]):
                vals = "  ".join(f"{r.params[k]:9.4g}" for k in names)
                lines.append(f"  {m0:4.2f} {n0:5.2f}  {vals}  {'ok' if r.converged else 'FAILED: ' + r.message}")
        for mode in self.posterior_modes:
            lines.append(f"posterior started from the {mode} estimate: mean (sd)")
            lines.append("    m0    n0  " + "  ".join(f"{k:>17s}" for k in self.names) + "  start  R-hat")
            for (m0, n0), p, s in zip(self.grid, self.posteriors[mode], self.summaries[mode]):
                vals = "  ".join(f"{s.loc[k, 'mean']:.4g} ({s.loc[k, 'sd']:.1e})".rjust(17) for k in self.names)
                lines.append(f"  {m0:4.2f} {n0:5.2f}  {vals}  {p.start_source:>5s}  {s['r_hat'].max():.4f}")
            a = self.agreement.get(mode, {})
            if a.get("max_z") is not None:
                lines.append(f"  across {a['n_starts']} starts: max |mean_i - mean_j| / pooled sd = {a['max_z']:.3f} "
                             f"({a['max_z_param']}); 90 % HDIs all overlap: {a['hdi_overlap']}; "
                             f"R-hat across starts max = {a['r_hat_max']:.4f}")
        return "\n".join(lines)


def _parse_grid(grid, m0_extra):
    pairs = start_pairs(grid)
    for m0 in m0_extra or ():
        p = (as_float("m0_extra", m0, positive=True), 3.0)
        if p not in pairs:
            pairs.append(p)
    if not pairs:
        raise ValueError("grid and m0_extra give no (m0, n0) start")
    return pairs


def initial_m_sensitivity(data: Dataset, model="present", grid=None, *, m0_extra=(0.9, 1.0),
                          sample_kwargs: Mapping | None = None, seed: int = 0,
                          posterior_from=("paper", "refined")) -> SensitivityResult:
    """Estimate and sample from every initial ``(m0, n0)`` of the paper's Table 4.

    Parameters
    ----------
    data : Dataset
        The record (Table 4 is at 1 % noise: ``load_dataset("harmonic_3hz_1pct")``).
    model : {"present", "coupled", "bw"} or HysteresisModel
    grid : sequence of (m0, n0), optional
        Starts; default :data:`bayes_bw.estimate.TABLE4_GRID`.
    m0_extra : sequence of float
        Further initial m, each with ``n0 = 3`` (default 0.9 and 1.0, beyond
        the grid's 0.8), appended unless already in the grid.
    sample_kwargs : mapping, optional
        Keyword arguments of :func:`bayes_bw.sampler.sample` (e.g.
        ``max_steps``, ``n_walkers``); ``start``, ``seed`` and ``excitation``
        are set here. Default ``progress=False, log_likelihood=False`` and one
        variance floor ``sigma0`` for every start (see Notes).
    seed : int
        Start ``i`` of the grid samples with seed ``seed + i`` for the posterior
        from the paper-mode estimate and ``seed + 1000 + i`` from the refined
        one, so that the starts' chains are independent.
    posterior_from : sequence of {"paper", "refined"}
        Which estimates to start a posterior from (empty: estimates only).

    Returns
    -------
    SensitivityResult

    Notes
    -----
    The estimator modes are those of :data:`MODES`. A failed estimate (not
    converged, e.g. beta = 94 as in Table 4) starts the posterior from prior
    draws (see :func:`bayes_bw.sampler.initial_positions`); the table records
    the start used. The input model (:func:`bayes_bw.estimate.input_model`)
    is built once and shared by every fit and posterior. Unless
    ``sample_kwargs`` fixes ``sigma0`` or ``eps``, every posterior uses the
    same variance floor, :func:`bayes_bw.likelihood.default_sigma0` at the
    median noise estimate (``EstimateResult.sigma``) of the converged refined
    fits: the sampler's own default depends on the start's centre, which
    would make posteriors from different starts target different densities.

    Examples
    --------
    >>> from bayes_bw.datasets import load_dataset
    >>> from bayes_bw.sensitivity import initial_m_sensitivity
    >>> data = load_dataset("harmonic_3hz_1pct")
    >>> res = initial_m_sensitivity(data, grid=[(0.6, 1.0), (0.8, 3.0)], m0_extra=(), posterior_from=())
    >>> len(res.table()), res.failed_starts("paper")
    (2, [])
    """
    t_start = time.perf_counter()
    model = get_model(model)
    pairs = _parse_grid(grid, m0_extra)
    seed = as_int("seed", seed, minimum=0)
    posterior_from = _check_posterior_from(posterior_from)
    kw = _sample_options(sample_kwargs)
    if not isinstance(data, Dataset):
        raise TypeError(f"data must be a bayes_bw.Dataset, got {type(data).__name__}")
    exc = input_model(data)
    estimates = _estimates(data, model, pairs, exc)
    if posterior_from and kw.get("sigma0") is None and kw.get("eps") is None:
        kw = _with_shared_floor(kw, data, estimates["refined"])
    posteriors, summaries = _posteriors(data, model, estimates, posterior_from, exc, kw, seed)
    names = next((p[0].names for p in posteriors.values() if p), tuple(model.param_names))
    agreement = {mode: _agreement(summaries[mode], names, [p.draws for p in posteriors[mode]],
                                  [p.converged for p in posteriors[mode]])
                 for mode in posterior_from}
    return SensitivityResult(
        grid=pairs, estimates=estimates, posteriors=posteriors, summaries=summaries, agreement=agreement,
        names=tuple(names), param_names=tuple(model.param_names), truth=_truth(data, model), data_name=data.name,
        seconds=time.perf_counter() - t_start, sample_kwargs=dict(kw),
    )


def _check_posterior_from(posterior_from) -> tuple:
    posterior_from = tuple(posterior_from)
    bad = [m for m in posterior_from if m not in MODES]
    if bad:
        raise ValueError(f"posterior_from must hold modes from {', '.join(map(repr, MODES))}, got {bad!r}")
    return posterior_from


def _sample_options(sample_kwargs) -> dict:
    """Keyword arguments of every posterior: quiet, no pointwise log-likelihood, the caller's."""
    kw = {"progress": False, "log_likelihood": False}
    if sample_kwargs is not None:
        if not isinstance(sample_kwargs, Mapping):
            raise TypeError(f"sample_kwargs must be a mapping or None, got {type(sample_kwargs).__name__}")
        reserved = {"start", "seed", "excitation"} & set(sample_kwargs)
        if reserved:
            raise ValueError(f"sample_kwargs must not set {', '.join(sorted(reserved))} (set per start here)")
        kw.update(sample_kwargs)
    return kw


def _estimates(data: Dataset, model, pairs: list, exc) -> dict[str, list]:
    """``mode -> [estimate from each start]`` (their convergence warnings silenced: failures are the point)."""
    estimates: dict[str, list] = {m: [] for m in MODES}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for m0, n0 in pairs:
            for mode, opts in MODES.items():
                estimates[mode].append(estimate(data, model, m0=m0, n0=n0, excitation=exc, **opts))
    return estimates


def _with_shared_floor(kw: dict, data: Dataset, refined: list) -> dict:
    """One variance floor for every start.

    sample() derives its default sigma0 from the noise level at the start's
    centre, so posteriors started from different estimates would otherwise
    target different distributions (a paper-mode estimate with E_z = 2.7 % at
    1 % noise gives a floor 2.7 times that of the refined estimate). The floor
    is the default one at the median noise level of the converged refined
    estimates (stage-3 relative rms).
    """
    refs = [r.sigma for r in refined if r.converged and r.sigma is not None]
    if refs:
        kw = dict(kw, sigma0=default_sigma0(data.z, float(np.median(refs))))
    return kw


def _posteriors(data: Dataset, model, estimates: dict, posterior_from: tuple, exc, kw: dict,
                seed: int) -> tuple[dict, dict]:
    """``(mode -> [posterior per start], mode -> [its summary])``, each start with its own seed."""
    from .sampler import sample

    posteriors: dict[str, list] = {m: [] for m in MODES}
    summaries: dict[str, list] = {m: [] for m in MODES}
    offsets = {"paper": 0, "refined": 1000}
    for mode in posterior_from:
        for i, est in enumerate(estimates[mode]):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                post = sample(data, model, start=est, seed=seed + offsets[mode] + i, excitation=exc, **kw)
            posteriors[mode].append(post)
            summaries[mode].append(post.summary(HDI_PROB))
    return posteriors, summaries


def _truth(data: Dataset, model) -> dict | None:
    """True values (with eps) of a synthetic record of this model."""
    if not (data.truth and data.truth.get("model") == model.name):
        return None
    truth = {k: float(v) for k, v in data.truth["params"].items()}
    if data.truth.get("eps") is not None:
        truth["eps"] = float(data.truth["eps"])
    return truth


def sensitivity_plot(result: SensitivityResult, path=None):
    """Per coordinate: estimates per start (markers) and posterior 90 % HDIs (bars).

    Parameters
    ----------
    result : SensitivityResult
    path : path, optional
        Write the figure there (PNG, PDF, ... by suffix).

    Returns
    -------
    matplotlib.figure.Figure
        One panel per sampled coordinate; rows are the starts ``(m0, n0)``.
        Squares: paper-mode (two-stage LM) estimates; circles: refined
        estimates; red crosses: failed estimates, drawn at the panel's edge
        (with their value) when outside it; bars: posterior 90 % HDI with a
        tick at the mean, started from the paper-mode (upper) and refined
        (lower) estimate; dashed line: the truth. The x range covers the
        converged posteriors and estimates; a posterior that did not converge
        is clipped at the edge.
    """
    from .plots import DisplayFigure

    if not isinstance(result, SensitivityResult):
        raise TypeError(f"result must be a SensitivityResult, got {type(result).__name__}")
    names = result.names
    ncol = 4 if len(names) > 4 else len(names)
    nrow = math.ceil(len(names) / ncol)
    fig = DisplayFigure(figsize=(3.2 * ncol, 0.35 * len(result.grid) * nrow + 1.6 * nrow))
    axes = fig.subplots(nrow, ncol, sharey=True, squeeze=False)
    any_failed = False
    y = np.arange(len(result.grid))[::-1].astype(float)
    labels = [f"({m0:g}, {n0:g})" for m0, n0 in result.grid]
    colors = {"paper": "tab:orange", "refined": "tab:blue"}
    markers = {"paper": "s", "refined": "o"}
    offs = {"paper": 0.18, "refined": -0.18}
    for ax, k in zip(axes.ravel(), names):
        lo, hi = _axis_range(result, k)
        for mode in result.posterior_modes:
            for yi, s in zip(y, result.summaries[mode]):
                ax.plot([s.loc[k, "hdi_low"], s.loc[k, "hdi_high"]], [yi + offs[mode]] * 2, color=colors[mode],
                        lw=2.2, alpha=0.6, solid_capstyle="butt")
                ax.plot(s.loc[k, "mean"], yi + offs[mode], "|", color=colors[mode], ms=8)
        if k in result.param_names:
            for mode in result.modes:
                for yi, r in zip(y, result.estimates[mode]):
                    v = float(r.params[k])
                    if r.converged:
                        ax.plot(v, yi + offs.get(mode, 0), markers[mode], mfc="none", mec=colors[mode], ms=6)
                    else:
                        any_failed = True
                        inside = math.isfinite(v) and lo <= v <= hi
                        xv = v if inside else (hi if (not math.isfinite(v) or v > hi) else lo)
                        ax.plot(xv, yi + offs.get(mode, 0), "x", color="red", ms=8, mew=2)
                        if not inside:
                            ax.annotate(f"{v:.3g}", (xv, yi + offs.get(mode, 0)), fontsize=7, color="red",
                                        ha="right" if xv == hi else "left", va="bottom")
        if result.truth and k in result.truth:
            ax.axvline(result.truth[k], color="k", ls="--", lw=1)
        ax.set_xlim(lo, hi)
        ax.set_title(k)
        ax.tick_params(axis="x", labelsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_yticks(y)
        ax.set_yticklabels(labels, fontsize=8)
        ax.set_ylabel("start (m0, n0)")
    _legend(fig, result, colors, markers, any_failed=any_failed)
    title = "Sensitivity to the initial (m0, n0) (Table 4)"
    if result.data_name:
        title += f": {result.data_name}"
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.08, 1, 0.97))
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _axis_range(result: SensitivityResult, k: str) -> tuple[float, float]:
    """x range of coordinate ``k``'s panel: the posterior intervals and the converged estimates.

    A posterior that did not converge (e.g. from prior draws after a failed
    fit) is clipped at the edge rather than setting the scale.
    """
    vals = []
    for mode in result.posterior_modes:
        pairs = list(zip(result.posteriors[mode], result.summaries[mode]))
        conv = [s for p, s in pairs if p.converged] or [s for _, s in pairs]
        for s in conv:
            vals += [s.loc[k, "hdi_low"], s.loc[k, "hdi_high"]]
    if k in result.param_names:
        for mode in result.modes:
            vals += [float(r.params[k]) for r in result.estimates[mode] if r.converged]
    if result.truth and k in result.truth:
        vals.append(result.truth[k])
    vals = [v for v in vals if math.isfinite(v)]
    lo, hi = (min(vals), max(vals)) if vals else (0.0, 1.0)
    pad = 0.08 * (hi - lo) if hi > lo else 0.05 * max(abs(lo), 1e-3)
    return lo - pad, hi + pad


def _legend(fig, result: SensitivityResult, colors: dict, markers: dict, *, any_failed: bool) -> None:
    """Legend entries for the series that are drawn (a failed estimate only when one failed)."""
    from matplotlib.lines import Line2D

    handles = []
    for mode in result.modes:
        handles.append(Line2D([], [], ls="none", marker=markers[mode], mfc="none", mec=colors[mode],
                              label=f"{mode} estimate"))
    if any_failed:  # only series that are drawn get a legend entry
        handles.append(Line2D([], [], ls="none", marker="x", color="red", mew=2, label="failed estimate"))
    for mode in result.posterior_modes:
        handles.append(Line2D([], [], color=colors[mode], lw=2.2, alpha=0.6,
                              label=f"posterior {int(100 * result.hdi_prob)} % HDI (from {mode})"))
    if result.truth and any(k in result.truth for k in result.names):
        handles.append(Line2D([], [], color="k", ls="--", lw=1, label="truth"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=8, frameon=False)

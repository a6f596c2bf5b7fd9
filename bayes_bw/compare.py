"""Compare the Bouc--Wen, coupled and present models on the same record.

:func:`compare_models` fits each model twice -- the two-stage estimate of
Section 3.3 (:func:`bayes_bw.estimate.estimate`) and the posterior
(:func:`bayes_bw.sampler.sample`, started at that estimate) -- and ranks them
by two measures:

* **E_z** (Eq. 16), the relative error of the simulated restoring force, of
  the two-stage estimate and of the posterior-mean parameters. This is the
  measure of the reference paper (Section 4: Bouc--Wen against the present
  model on the swept-sine experiment).
* **PSIS-LOO** (arviz ``compare``): the expected log pointwise predictive
  density of the Eq. 15 likelihood, estimated by Pareto-smoothed importance
  sampling from the pointwise log-likelihood of the posterior draws.

Limits of LOO for a hysteresis record
-------------------------------------
Pointwise LOO treats the N samples as exchangeable: leaving out sample k and
predicting it from the others. For a time series the neighbours of sample k
carry almost all of its information, and the residuals of a misspecified
model (the Bouc--Wen loop cannot follow the rate-dependent stick-slip part)
are strongly autocorrelated, so the N pointwise terms are not N independent
pieces of evidence. The standard error of the ``elpd`` difference assumes
they are, so LOO *over-states* the evidence: ``elpd_diff / dse`` is too large
by about the square root of the integrated autocorrelation time of the
pointwise terms. It remains a consistent ranking signal when the gap is large
(many ``dse``). Many Pareto k above 0.7 (:attr:`ModelFit.pareto_k_bad`), or a
``p_loo`` far above the number of parameters, flag that the importance
sampling itself is unreliable -- typically with short chains. The rigorous
alternatives are leave-future-out or blocked cross-validation (refits on
contiguous blocks), which cost one posterior per fold and are not done here.
The lag-1 autocorrelation of the residuals of each posterior-mean fit is
reported (:attr:`ModelFit.residual_acf1`) so the reader can judge.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _arviz
from ._io import dumps_json
from .data import relative_error_Ez
from .likelihood import as_dataset
from .models import get_model

__all__ = ["compare_models", "ComparisonResult", "ModelFit", "LOO_NOTE"]

#: One-paragraph note printed with every comparison.
LOO_NOTE = (
    "LOO treats the samples of the record as exchangeable; the residuals of a hysteresis model are "
    "autocorrelated (lag-1 autocorrelation in the table), so elpd_diff/dse over-states the evidence. "
    "A large gap is still a consistent ranking; blocked or leave-future-out cross-validation would be "
    "the rigorous test."
)


@dataclass(eq=False)
class ModelFit:
    """One model's fits in a :class:`ComparisonResult`.

    Attributes
    ----------
    model : str
    estimate : EstimateResult
        The two-stage estimate.
    posterior : PosteriorResult
        The posterior, started at the estimate.
    Ez_estimate : float
        Eq. 16 of the simulation at the two-stage estimate (a fraction).
    Ez_posterior : float
        Eq. 16 of the simulation at the posterior mean of theta (a fraction).
    elpd_loo, se_loo, p_loo : float
        PSIS-LOO estimate, its standard error, the effective number of parameters.
    pareto_k_bad : int
        Samples with Pareto k > 0.7 (unreliable importance weights).
    residual_acf1 : float
        Lag-1 autocorrelation of ``z - z(posterior mean)``.
    """

    model: str
    estimate: Any
    posterior: Any
    Ez_estimate: float
    Ez_posterior: float
    elpd_loo: float
    se_loo: float
    p_loo: float
    pareto_k_bad: int
    residual_acf1: float

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "Ez_estimate": self.Ez_estimate,
            "Ez_posterior": self.Ez_posterior,
            "elpd_loo": self.elpd_loo,
            "se_loo": self.se_loo,
            "p_loo": self.p_loo,
            "pareto_k_bad": self.pareto_k_bad,
            "residual_acf1": self.residual_acf1,
            "estimate": dict(self.estimate.params.to_dict()) if self.estimate.params is not None else None,
            "posterior_mean": dict(self.posterior.posterior_mean().to_dict()),
            "converged": bool(self.posterior.converged),
            "n_steps": int(self.posterior.n_steps),
        }


@dataclass(eq=False)
class ComparisonResult:
    """Result of :func:`compare_models`.

    Attributes
    ----------
    fits : dict
        ``model name -> ModelFit``, in the order requested.
    loo_table : pandas.DataFrame
        arviz ``compare`` (LOO), best first: ``rank, elpd_loo, p_loo,
        elpd_diff, weight, se, dse, warning, scale``.
    data_name : str
    note : str
        The caveat on LOO for autocorrelated records (:data:`LOO_NOTE`).
    """

    fits: dict
    loo_table: Any
    data_name: str = ""
    note: str = LOO_NOTE
    seed: int | None = None
    extra: dict = field(default_factory=dict)

    @property
    def rank_Ez(self) -> list[str]:
        """Model names, lowest E_z of the posterior mean first."""
        return sorted(self.fits, key=lambda k: self.fits[k].Ez_posterior)

    @property
    def rank_loo(self) -> list[str]:
        """Model names, highest elpd_loo first."""
        return list(self.loo_table.index)

    def table(self):
        """One row per model (best LOO first): E_z of both fits (%), LOO and its difference to the best.

        Returns
        -------
        pandas.DataFrame
            Columns ``Ez_estimate_pct, Ez_posterior_pct, elpd_loo, se, elpd_diff,
            dse, p_loo, pareto_k_bad, residual_acf1``.
        """
        import pandas as pd

        rows = []
        for name in self.rank_loo:
            f = self.fits[name]
            rows.append({
                "model": name,
                "Ez_estimate_pct": 100 * f.Ez_estimate,
                "Ez_posterior_pct": 100 * f.Ez_posterior,
                "elpd_loo": float(self.loo_table.loc[name, "elpd_loo"]),
                "se": float(self.loo_table.loc[name, "se"]),
                "elpd_diff": float(self.loo_table.loc[name, "elpd_diff"]),
                "dse": float(self.loo_table.loc[name, "dse"]),
                "p_loo": float(self.loo_table.loc[name, "p_loo"]),
                "pareto_k_bad": f.pareto_k_bad,
                "residual_acf1": f.residual_acf1,
            })
        return pd.DataFrame(rows).set_index("model")

    def to_dict(self) -> dict:
        return {
            "data": self.data_name,
            "rank_Ez": self.rank_Ez,
            "rank_loo": self.rank_loo,
            "models": {k: f.to_dict() for k, f in self.fits.items()},
            "loo_diff": {k: {"elpd_diff": float(self.loo_table.loc[k, "elpd_diff"]),
                             "dse": float(self.loo_table.loc[k, "dse"])} for k in self.rank_loo},
            "note": self.note,
            "seed": self.seed,
        }

    def format(self) -> str:
        """The table as plain text, with the note."""
        df = self.table()
        lines = [f"model comparison{' on ' + self.data_name if self.data_name else ''} "
                 "(E_z: Eq. 16; LOO: PSIS, arviz compare; best LOO first)",
                 f"{'model':<8} {'E_z est %':>9} {'E_z post %':>10} {'elpd_loo':>11} {'se':>8} "
                 f"{'elpd_diff':>10} {'dse':>8} {'p_loo':>7} {'k>0.7':>6} {'acf1':>6}"]
        for name, r in df.iterrows():
            lines.append(f"{name:<8} {r.Ez_estimate_pct:9.3f} {r.Ez_posterior_pct:10.3f} {r.elpd_loo:11.1f} "
                         f"{r.se:8.1f} {r.elpd_diff:10.1f} {r.dse:8.1f} {r.p_loo:7.1f} "
                         f"{int(r.pareto_k_bad):6d} {r.residual_acf1:6.2f}")
        lines.append(f"rank by E_z: {' > '.join(self.rank_Ez)}; rank by LOO: {' > '.join(self.rank_loo)}")
        lines.append("note: " + self.note)
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.format()

    def save(self, directory) -> dict[str, Path]:
        """Write ``comparison.json``, ``comparison.csv`` and one run directory per model.

        Each ``DIR/<model>/`` is a run directory (:meth:`PosteriorResult.save`)
        that ``bayes-bw report`` can render.
        """
        from ._io import write_text_atomic

        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise ValueError(f"output directory {str(directory)!r} exists and is not a directory")
        directory.mkdir(parents=True, exist_ok=True)
        out = {
            "json": write_text_atomic(directory / "comparison.json", dumps_json(self.to_dict(), indent=2) + "\n"),
            "csv": write_text_atomic(directory / "comparison.csv", self.table().to_csv(float_format="%.10g")),
        }
        for name, f in self.fits.items():
            f.posterior.save(directory / name, plots=False)
            out[name] = directory / name
        return out


def _acf1(r: np.ndarray) -> float:
    r = r - r.mean()
    den = float(np.dot(r, r))
    return float(np.dot(r[:-1], r[1:]) / den) if den > 0 else math.nan


def compare_models(data, models: Sequence = ("bw", "coupled", "present"), *, sample_kwargs: Mapping | None = None,
                   estimate_kwargs: Mapping | None = None, seed: int | None = 0,
                   on_model: Callable[[int, ModelFit], None] | None = None) -> ComparisonResult:
    """Fit several models to one record and rank them by E_z (Eq. 16) and PSIS-LOO.

    Parameters
    ----------
    data : Dataset or path
        The record (``t, x, z``); a CSV path is read with :func:`bayes_bw.read_csv`.
    models : sequence
        Model names or instances (at least two, distinct): ``"bw"`` (Eq. 2),
        ``"coupled"`` (Eq. 5), ``"present"`` (Eq. 6).
    sample_kwargs : mapping, optional
        Keyword arguments of :func:`bayes_bw.sampler.sample` (e.g. ``max_steps``,
        ``max_rhat=None``); ``seed`` and ``log_likelihood`` are set here.
    estimate_kwargs : mapping, optional
        Keyword arguments of :func:`bayes_bw.estimate.estimate`.
    seed : int or None
        Seed of every posterior run.
    on_model : callable, optional
        Called as ``on_model(i, fit)`` after the ``i``-th model (from 0) is
        fitted, e.g. to report progress.

    Returns
    -------
    ComparisonResult

    Notes
    -----
    Every model is fitted with the same input model (built once from the data),
    so the comparison differs only in the hysteresis law. ``E_z`` of the
    posterior is that of the simulation at the posterior mean of theta, Eq. 16
    ``||z - z_hat|| / ||z||``. See the module notes for the limits of LOO.

    Examples
    --------
    >>> from bayes_bw import load_dataset
    >>> from bayes_bw.compare import compare_models
    >>> res = compare_models(load_dataset("table5_3hz"), sample_kwargs={"max_steps": 200})  # doctest: +SKIP
    >>> print(res)                                                                          # doctest: +SKIP
    """
    from .estimate import estimate
    from .input_model import input_model
    from .sampler import sample

    data = as_dataset(data)
    if isinstance(models, str) or not isinstance(models, Sequence):
        raise TypeError(f"models must be a sequence of model names, got {models!r}")
    resolved = [get_model(m) for m in models]
    names = [m.name for m in resolved]
    if len(names) < 2 or len(set(names)) != len(names):
        raise ValueError(f"models must name at least two distinct models, got {names}")
    skw = dict(sample_kwargs or {})
    for bad in ("seed", "log_likelihood", "start", "excitation"):
        if bad in skw:
            raise ValueError(f"sample_kwargs must not set {bad!r}; compare_models sets it")
    skw.setdefault("progress", False)
    ekw = dict(estimate_kwargs or {})
    exc = input_model(data)
    fits: dict[str, ModelFit] = {}
    for i, model in enumerate(resolved):
        est = estimate(data, model=model, excitation=exc, **ekw)
        post = sample(data, model, excitation=exc, start=est, seed=seed, log_likelihood=True, **skw)
        theta = post.posterior_mean().to_array()
        z_hat = post.log_posterior.simulate(theta[None, :])[0]
        ez_post = relative_error_Ez(data.z, z_hat) if np.all(np.isfinite(z_hat)) else math.inf
        ez_est = float(est.E_z) if est.converged else math.inf
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Estimated shape parameter", category=UserWarning)
            # the Pareto fit of an extreme tail overflows; its k is then inf and counted in pareto_k_bad
            warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning,
                                    module="arviz")
            loo = _arviz.loo(post.idata)
        k = np.asarray(loo.pareto_k)
        fits[model.name] = ModelFit(
            model=model.name, estimate=est, posterior=post, Ez_estimate=ez_est, Ez_posterior=float(ez_post),
            elpd_loo=float(loo.elpd_loo), se_loo=float(loo.se), p_loo=float(loo.p_loo),
            pareto_k_bad=int(np.sum(k > 0.7)),
            residual_acf1=_acf1(data.z - z_hat) if np.all(np.isfinite(z_hat)) else math.nan,
        )
        if on_model is not None:
            on_model(i, fits[model.name])
    table = _arviz.compare({k: f.posterior.idata for k, f in fits.items()})
    return ComparisonResult(fits=fits, loo_table=table, data_name=getattr(data, "name", "") or "", seed=seed)


"""Compare the Bouc--Wen, coupled and present models on the same record.

:func:`compare_models` fits each model twice -- the two-stage estimate of
Section 3.3 (:func:`bayes_bw.estimate.estimate`) and the posterior
(:func:`bayes_bw.sampler.sample`, started at that estimate) -- and ranks them
by two measures:

* **E_z** (Eq. 16), the relative error of the simulated restoring force, of
  the two-stage estimate and of the posterior-mean parameters. This is the
  measure of the reference paper (Section 4: Bouc--Wen against the present
  model on the swept-sine experiment). Under either likelihood the
  simulation runs along the input model built from the *measured* x
  (:func:`bayes_bw.input_model.input_model`) and is compared with the
  measured z, so E_z means the same in both. Under the errors-in-variables
  likelihood :attr:`ModelFit.Ez_filter` adds the filter's own version: the
  one-step-ahead prediction ``E[z_k | x~_<k, z~_<k]`` at the posterior mean
  against the measured z (the filter's estimate of the input, not the
  measured x).
* **An out-of-sample log score**, one per comparison (:attr:`ComparisonResult.criterion`),
  set by the likelihood of the record (``likelihood=``, resolved as
  :func:`bayes_bw.sampler.sample` does, :func:`~bayes_bw.likelihood.selection.choose_likelihood`):

  - ``"loo"`` under the conditional likelihood: PSIS-LOO (arviz ``compare``),
    the expected log pointwise predictive density estimated by
    Pareto-smoothed importance sampling from the pointwise log-likelihood of
    the posterior draws (conditionally independent terms given theta);
  - ``"lfo"`` under the errors-in-variables likelihood: approximate
    one-step-ahead leave-future-out cross-validation
    (:mod:`bayes_bw.lfo`; Bürkner, Gabry & Vehtari 2020), each sample
    predicted from the posterior of the samples before it. The filter's
    terms ``log p(x~_k, z~_k | past, theta)`` condition on the past, so
    PSIS-LOO on them would not be leave-one-out; LFO is what they estimate
    exactly. The log score is of ``(x~, z~)`` jointly, so its numbers are
    not comparable with those of LOO (a log score of z~ only): compare
    models within one criterion.

  A comparison never mixes criteria (:class:`ComparisonResult` refuses fits
  of different criteria or likelihoods). A model that the errors-in-variables
  filter does not implement (the coupled model, Eq. 5) is left out of an
  errors-in-variables comparison, with the reason in
  :attr:`ComparisonResult.excluded` and in the printed table (``"auto"``), or
  refused (``likelihood="eiv"``); ``likelihood="conditional"`` compares all
  three by LOO.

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
sampling itself is unreliable -- typically with short chains. The lag-1
autocorrelation of the residuals of each posterior-mean fit is reported
(:attr:`ModelFit.residual_acf1`) so the reader can judge. The LFO criterion
reports its ``dse`` with the pointwise differences' autocorrelation time
(:func:`bayes_bw.lfo.elpd_difference`).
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
from .lfo import LFO_REFERENCE, elpd_difference
from .likelihood import as_dataset
from .likelihood.selection import check_likelihood, choose_likelihood, eiv_unsupported
from .models import get_model

__all__ = ["compare_models", "ComparisonResult", "ModelFit", "LOO_NOTE", "LFO_NOTE", "CRITERIA"]

#: One-paragraph note printed with every LOO comparison.
LOO_NOTE = (
    "LOO treats the samples of the record as exchangeable; the residuals of a hysteresis model are "
    "autocorrelated (lag-1 autocorrelation in the table), so elpd_diff/dse over-states the evidence. "
    "A large gap is still a consistent ranking. Leave-future-out cross-validation is the rigorous test; "
    "compare_models uses it under the errors-in-variables likelihood (likelihood='eiv', the default on a "
    "non-periodic record with noise on x)."
)
#: One-paragraph note printed with every LFO comparison.
LFO_NOTE = (
    "LFO: approximate one-step-ahead leave-future-out cross-validation (" + LFO_REFERENCE + "): every sample "
    "after the first L is predicted from the posterior of the samples before it (PSIS from the last refit, "
    "a refit where Pareto k > 0.7). The score is of (x~, z~) jointly under the errors-in-variables filter; "
    "dse includes the autocorrelation time of the pointwise differences (dse_iid without it)."
)
#: The criteria: ``name -> (likelihood it belongs to, one-line description)``.
CRITERIA = {
    "loo": ("conditional", "PSIS-LOO of the conditional likelihood's pointwise terms (arviz compare)"),
    "lfo": ("eiv", "approximate one-step-ahead leave-future-out of the errors-in-variables filter's terms"),
}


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
        Eq. 16 of the simulation at the posterior mean of theta (a fraction), along the input model
        built from the measured x.
    elpd_loo, se_loo, p_loo : float
        PSIS-LOO estimate, its standard error, the effective number of parameters (NaN under LFO).
    pareto_k_bad : int
        Samples with Pareto k > 0.7 (unreliable importance weights; LOO) or, under LFO, predicted
        samples whose weights stayed above the threshold (only past the refit cap).
    residual_acf1 : float
        Lag-1 autocorrelation of ``z - z(posterior mean)``.
    criterion : {"loo", "lfo"}
    likelihood : {"conditional", "eiv"}
    lfo : LFOResult or None
        The leave-future-out result (criterion ``"lfo"``).
    Ez_filter : float
        Under the errors-in-variables likelihood, ``||z~ - E[z_k | past]|| / ||z~||`` of the filter's
        one-step-ahead prediction at the posterior mean (NaN otherwise).
    """

    model: str
    estimate: Any
    posterior: Any
    Ez_estimate: float
    Ez_posterior: float
    elpd_loo: float = math.nan
    se_loo: float = math.nan
    p_loo: float = math.nan
    pareto_k_bad: int = 0
    residual_acf1: float = math.nan
    criterion: str = "loo"
    likelihood: str = "conditional"
    lfo: Any = None
    Ez_filter: float = math.nan

    @property
    def elpd(self) -> float:
        """The elpd of the criterion used."""
        return self.lfo.elpd if self.criterion == "lfo" else self.elpd_loo

    @property
    def se(self) -> float:
        return self.lfo.se if self.criterion == "lfo" else self.se_loo

    def to_dict(self) -> dict:
        d = {
            "model": self.model,
            "criterion": self.criterion,
            "likelihood": self.likelihood,
            "Ez_estimate": self.Ez_estimate,
            "Ez_posterior": self.Ez_posterior,
            "Ez_filter": self.Ez_filter,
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
        if self.lfo is not None:
            d["lfo"] = self.lfo.to_dict()
        return d


@dataclass(eq=False)
class ComparisonResult:
    """Result of :func:`compare_models`.

    Attributes
    ----------
    fits : dict
        ``model name -> ModelFit``, in the order requested (all of one criterion and one likelihood).
    loo_table : pandas.DataFrame or None
        arviz ``compare`` (LOO), best first: ``rank, elpd_loo, p_loo,
        elpd_diff, weight, se, dse, warning, scale``; None under LFO.
    data_name : str
    note : str
        The caveat of the criterion (:data:`LOO_NOTE` or :data:`LFO_NOTE`).
    criterion : {"loo", "lfo"}
        The one criterion of every fit (:data:`CRITERIA`).
    likelihood_choice : dict
        The record's likelihood, as requested and why (:class:`~bayes_bw.likelihood.selection.LikelihoodChoice`).
    excluded : dict
        ``model name -> reason`` of requested models left out (those the filter does not implement).

    Raises
    ------
    ValueError
        Fits of different criteria or likelihoods (a comparison never mixes them).
    """

    fits: dict
    loo_table: Any
    data_name: str = ""
    note: str = LOO_NOTE
    seed: int | None = None
    extra: dict = field(default_factory=dict)
    criterion: str = "loo"
    likelihood_choice: dict = field(default_factory=dict)
    excluded: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {', '.join(map(repr, CRITERIA))}, got {self.criterion!r}")
        lik = CRITERIA[self.criterion][0]
        odd = {k: (f.criterion, f.likelihood) for k, f in self.fits.items()
               if f.criterion != self.criterion or f.likelihood != lik}
        if odd:
            raise ValueError(f"a comparison by {self.criterion!r} needs every fit under the {lik} likelihood and "
                             f"that criterion; these are not: {odd} (criteria are never mixed)")
        if self.criterion == "loo" and self.loo_table is None:
            raise ValueError("a LOO comparison needs its loo_table")
        if self.criterion == "lfo":
            Ls = {k: f.lfo.L if f.lfo is not None else None for k, f in self.fits.items()}
            if None in Ls.values() or len(set(Ls.values())) != 1:
                raise ValueError(f"an LFO comparison needs every fit's LFO result with one L, got {Ls}")

    @property
    def rank(self) -> list[str]:
        """Model names, highest elpd of the criterion first."""
        if self.criterion == "loo":
            return list(self.loo_table.index)
        return sorted(self.fits, key=lambda k: -self.fits[k].elpd)

    @property
    def rank_Ez(self) -> list[str]:
        """Model names, lowest E_z of the posterior mean first."""
        return sorted(self.fits, key=lambda k: self.fits[k].Ez_posterior)

    @property
    def rank_loo(self) -> list[str]:
        """Model names, highest elpd_loo first (a LOO comparison only)."""
        if self.criterion != "loo":
            raise ValueError(f"this comparison used criterion {self.criterion!r}, not LOO; use .rank")
        return self.rank

    def differences(self) -> dict:
        """``model -> {"elpd_diff", "dse", ...}`` against the best model of the criterion (0 for the best)."""
        if self.criterion == "loo":
            return {k: {"elpd_diff": float(self.loo_table.loc[k, "elpd_diff"]),
                        "dse": float(self.loo_table.loc[k, "dse"])} for k in self.rank}
        best = self.fits[self.rank[0]].lfo
        return {k: elpd_difference(best, self.fits[k].lfo) for k in self.rank}

    def table(self):
        """One row per model (best first by the criterion): E_z (%), the criterion's elpd and its difference.

        Returns
        -------
        pandas.DataFrame
            LOO: columns ``Ez_estimate_pct, Ez_posterior_pct, elpd_loo, se, elpd_diff, dse, p_loo,
            pareto_k_bad, residual_acf1``. LFO: ``Ez_estimate_pct, Ez_posterior_pct, Ez_filter_pct,
            elpd_lfo, se, elpd_diff, dse, dse_iid, refits, k_max, pareto_k_bad, residual_acf1``
            (``pareto_k_bad``: predicted samples left with Pareto k > 0.7 once the refit cap is reached).
        """
        import pandas as pd

        diffs = self.differences()
        rows = []
        for name in self.rank:
            f = self.fits[name]
            row = {"model": name, "Ez_estimate_pct": 100 * f.Ez_estimate, "Ez_posterior_pct": 100 * f.Ez_posterior}
            if self.criterion == "loo":
                row.update({
                    "elpd_loo": float(self.loo_table.loc[name, "elpd_loo"]),
                    "se": float(self.loo_table.loc[name, "se"]),
                    "elpd_diff": diffs[name]["elpd_diff"], "dse": diffs[name]["dse"],
                    "p_loo": float(self.loo_table.loc[name, "p_loo"]),
                    "pareto_k_bad": f.pareto_k_bad,
                })
            else:
                row.update({
                    "Ez_filter_pct": 100 * f.Ez_filter, "elpd_lfo": f.lfo.elpd, "se": f.lfo.se,
                    "elpd_diff": diffs[name]["elpd_diff"], "dse": diffs[name]["dse"],
                    "dse_iid": diffs[name]["dse_iid"], "refits": len(f.lfo.refits), "k_max": f.lfo.k_max,
                    "pareto_k_bad": f.lfo.n_bad_k,
                })
            row["residual_acf1"] = f.residual_acf1
            rows.append(row)
        return pd.DataFrame(rows).set_index("model")

    def to_dict(self) -> dict:
        d = {
            "data": self.data_name,
            "criterion": self.criterion,
            "criterion_description": CRITERIA[self.criterion][1],
            "likelihood": CRITERIA[self.criterion][0],
            "likelihood_choice": self.likelihood_choice,
            "excluded": self.excluded,
            "rank": self.rank,
            "rank_Ez": self.rank_Ez,
            "models": {k: f.to_dict() for k, f in self.fits.items()},
            "diff": self.differences(),
            "note": self.note,
            "seed": self.seed,
        }
        if self.criterion == "loo":
            d["rank_loo"] = self.rank
            d["loo_diff"] = d["diff"]
        return d

    def _header(self) -> list[str]:
        on = f" on {self.data_name}" if self.data_name else ""
        lines = []
        if self.criterion == "loo":
            lines.append(f"model comparison{on} (E_z: Eq. 16; LOO: PSIS, arviz compare; best LOO first)")
        else:
            f0 = next(iter(self.fits.values())).lfo
            lines.append(f"model comparison{on} (E_z: Eq. 16 along the measured x; E_z filter: one-step-ahead; "
                         f"LFO: approximate leave-future-out, 1 step ahead, from sample {f0.L} of "
                         f"{f0.pointwise.size}; best LFO first)")
        if self.likelihood_choice:
            how = "chosen automatically" if self.likelihood_choice.get("requested") == "auto" else "requested"
            lines.append(f"likelihood: {self.likelihood_choice.get('name')} ({how}: "
                         f"{self.likelihood_choice.get('reason')})")
        for name, why in self.excluded.items():
            lines.append(f"left out: {name}: {why}")
        return lines

    def format(self) -> str:
        """The table as plain text, with the likelihood, the models left out and the note."""
        df = self.table()
        lines = self._header()
        if self.criterion == "loo":
            lines.append(f"{'model':<8} {'E_z est %':>9} {'E_z post %':>10} {'elpd_loo':>11} {'se':>8} "
                         f"{'elpd_diff':>10} {'dse':>8} {'p_loo':>7} {'k>0.7':>6} {'acf1':>6}")
            for name, r in df.iterrows():
                lines.append(f"{name:<8} {r.Ez_estimate_pct:9.3f} {r.Ez_posterior_pct:10.3f} {r.elpd_loo:11.1f} "
                             f"{r.se:8.1f} {r.elpd_diff:10.1f} {r.dse:8.1f} {r.p_loo:7.1f} "
                             f"{int(r.pareto_k_bad):6d} {r.residual_acf1:6.2f}")
        else:
            lines.append(f"{'model':<8} {'E_z est %':>9} {'E_z post %':>10} {'E_z filt %':>10} {'elpd_lfo':>11} "
                         f"{'se':>8} {'elpd_diff':>10} {'dse':>8} {'dse_iid':>8} {'refits':>6} {'k_max':>6} "
                         f"{'k>0.7':>6} {'acf1':>6}")
            for name, r in df.iterrows():
                lines.append(f"{name:<8} {r.Ez_estimate_pct:9.3f} {r.Ez_posterior_pct:10.3f} "
                             f"{r.Ez_filter_pct:10.3f} {r.elpd_lfo:11.1f} {r.se:8.1f} {r.elpd_diff:10.1f} "
                             f"{r.dse:8.1f} {r.dse_iid:8.1f} {int(r.refits):6d} {r.k_max:6.2f} "
                             f"{int(r.pareto_k_bad):6d} {r.residual_acf1:6.2f}")
        lines.append(f"rank by E_z: {' > '.join(self.rank_Ez)}; rank by {self.criterion.upper()}: "
                     f"{' > '.join(self.rank)}")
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


def _resolve(data, resolved: list, likelihood: str, exc) -> tuple[Any, dict]:
    """The record's likelihood choice and the models left out of it (``name -> reason``)."""
    likelihood = check_likelihood(likelihood)
    unsupported = {m.name: eiv_unsupported(m) for m in resolved}
    unsupported = {k: v for k, v in unsupported.items() if v}
    if likelihood == "eiv" and unsupported:
        raise ValueError(f"likelihood='eiv': {'; '.join(unsupported.values())}; leave "
                         f"{', '.join(map(repr, unsupported))} out of models, or use likelihood='conditional' "
                         "(LOO for every model)")
    supported = next((m for m in resolved if m.name not in unsupported), get_model("present"))
    choice = choose_likelihood(likelihood, data, supported, exc)
    if choice.name != "eiv":
        return choice, {}
    excluded = {k: f"{v}; likelihood='conditional' compares it by LOO" for k, v in unsupported.items()}
    for name, why in excluded.items():
        warnings.warn(f"compare_models: model {name!r} left out of the errors-in-variables comparison: {why}",
                      UserWarning, stacklevel=3)
    return choice, excluded


def _start_of(est):
    """The start of an errors-in-variables posterior: the estimate, or its parameters where it did not converge."""
    if est.converged or est.params is None:
        return est
    start = dict(est.params.to_dict())
    if est.sigma is not None and np.isfinite(est.sigma) and est.sigma > 0:
        start["eps"] = float(est.sigma)
    return start


def _fit_loo(post) -> dict:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Estimated shape parameter", category=UserWarning)
        # the Pareto fit of an extreme tail overflows; its k is then inf and counted in pareto_k_bad
        warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning, module="arviz")
        loo = _arviz.loo(post.idata)
    k = np.asarray(loo.pareto_k)
    return {"elpd_loo": float(loo.elpd_loo), "se_loo": float(loo.se), "p_loo": float(loo.p_loo),
            "pareto_k_bad": int(np.sum(k > 0.7)), "criterion": "loo", "likelihood": "conditional"}


def _fit_lfo(post, lfo_options: dict, seed) -> dict:
    from .lfo import eiv_lfo

    lfo = eiv_lfo(post, seed=seed, **lfo_options)
    elp = post.log_posterior
    mean = np.array([float(post.idata.posterior[name].mean()) for name in elp.names])  # theta and eps
    inn = elp.filter.innovations(mean)
    z = post.log_posterior.z
    ez_f = float(np.linalg.norm(inn["z"]) / np.linalg.norm(z)) if np.all(np.isfinite(inn["z"])) else math.inf
    return {"lfo": lfo, "Ez_filter": ez_f, "criterion": "lfo", "likelihood": "eiv",
            "pareto_k_bad": lfo.n_bad_k}


def compare_models(data, models: Sequence = ("bw", "coupled", "present"), *, likelihood: str = "auto",
                   sample_kwargs: Mapping | None = None, estimate_kwargs: Mapping | None = None,
                   lfo_options: Mapping | None = None, seed: int | None = 0,
                   on_model: Callable[[int, ModelFit], None] | None = None) -> ComparisonResult:
    """Fit several models to one record and rank them by E_z (Eq. 16) and an out-of-sample log score.

    Parameters
    ----------
    data : Dataset or path
        The record (``t, x, z``); a CSV path is read with :func:`bayes_bw.read_csv`.
    models : sequence
        Model names or instances (at least two, distinct): ``"bw"`` (Eq. 2),
        ``"coupled"`` (Eq. 5), ``"present"`` (Eq. 6).
    likelihood : {"auto", "conditional", "eiv"}
        The record's likelihood, as in :func:`bayes_bw.sampler.sample`
        (``"auto"``: errors-in-variables on a non-periodic record with noise
        on x). It sets the criterion: LOO under the conditional likelihood,
        leave-future-out (LFO) under the errors-in-variables one (module
        notes). Under ``"auto"`` a model the filter does not implement is left
        out of an errors-in-variables comparison (with a warning, the reason
        in ``excluded``); under ``"eiv"`` it is an error.
    sample_kwargs : mapping, optional
        Keyword arguments of :func:`bayes_bw.sampler.sample` (e.g. ``max_steps``,
        ``max_rhat=None``); ``seed``, ``log_likelihood``, ``start``,
        ``excitation`` and ``likelihood`` are set here.
    estimate_kwargs : mapping, optional
        Keyword arguments of :func:`bayes_bw.estimate.estimate`.
    lfo_options : mapping, optional
        Keyword arguments of :func:`bayes_bw.lfo.eiv_lfo`: ``L`` (default a
        quarter of the record), ``refit_steps`` (1000), ``k_threshold`` (0.7).
    seed : int or None
        Seed of every posterior run (and of the LFO refits).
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
    posterior is that of the simulation at the posterior mean of theta along
    that input model, Eq. 16 ``||z - z_hat|| / ||z||``. See the module notes for the
    limits of LOO and the definition of LFO.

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
    for bad in ("seed", "log_likelihood", "start", "excitation", "likelihood"):
        if bad in skw:
            raise ValueError(f"sample_kwargs must not set {bad!r}; compare_models sets it")
    skw.setdefault("progress", False)
    ekw = dict(estimate_kwargs or {})
    lkw = dict(lfo_options or {})
    exc = input_model(data)
    choice, excluded = _resolve(data, resolved, likelihood, exc)
    use = [m for m in resolved if m.name not in excluded]
    if len(use) < 2:
        raise ValueError(f"models: the errors-in-variables comparison needs at least two models it implements, got "
                         f"{[m.name for m in use]} ({'; '.join(excluded.values())}); add 'present' or 'bw', or "
                         "use likelihood='conditional'")
    eiv = choice.name == "eiv"
    fits: dict[str, ModelFit] = {}
    for i, model in enumerate(use):
        est = estimate(data, model=model, excitation=exc, **ekw)
        if eiv:
            post = sample(data, model, start=_start_of(est), seed=seed, likelihood="eiv", **skw)
        else:
            post = sample(data, model, excitation=exc, start=est, seed=seed, log_likelihood=True,
                          likelihood="conditional", **skw)
        theta = post.posterior_mean().to_array()
        z_hat = post.log_posterior.simulate(theta[None, :])[0]
        finite = bool(np.all(np.isfinite(z_hat)))
        score = _fit_lfo(post, lkw, seed) if eiv else _fit_loo(post)
        fits[model.name] = ModelFit(
            model=model.name, estimate=est, posterior=post, Ez_estimate=float(est.E_z) if est.converged else math.inf,
            Ez_posterior=float(relative_error_Ez(data.z, z_hat)) if finite else math.inf,
            residual_acf1=_acf1(data.z - z_hat) if finite else math.nan, **score)
        if on_model is not None:
            on_model(i, fits[model.name])
    table = None if eiv else _arviz.compare({k: f.posterior.idata for k, f in fits.items()})
    return ComparisonResult(fits=fits, loo_table=table, data_name=getattr(data, "name", "") or "", seed=seed,
                            note=LFO_NOTE if eiv else LOO_NOTE, criterion="lfo" if eiv else "loo",
                            likelihood_choice=choice.to_dict(), excluded=excluded)

"""A self-contained HTML report of a posterior run directory.

:func:`write_report` reads a run directory written by
:meth:`bayes_bw.sampler.PosteriorResult.save` (``bayes-bw sample`` or
``bayes-bw fit``) and writes ``report.html``: one file, every figure embedded
as a base64 PNG, no script, no external style sheet or font, so it opens in any
browser and can be mailed or archived as it is. Its sections:

1. the data (name, samples, rate, duration, input model; a time and a z--x plot);
2. the two-stage estimate of Section 3.3 (``estimate.json``, when present);
3. the posterior summary table;
4. diagnostics, with a plain-language warning for every check that fails
   (:func:`diagnose`);
5. the corner plot and 6. the walker traces;
7. the hysteresis loop with the 90 % posterior-predictive band, the fit over
   time and E_z (Eq. 16) of the posterior-mean prediction;
8. the truth and its coverage, when the data carry a truth;
9. the run: versions, seed, wall time, priors, files.

The checks of :func:`diagnose` and their thresholds:

* **ESS**: bulk and tail effective sample size at least ``MIN_ESS`` (400) per
  coordinate, the value below which the Monte Carlo error of the interval ends
  is no longer small against the posterior sd (Vehtari et al. 2021 recommend
  ESS > 400 for reliable R-hat and tail quantiles).
* **R-hat**: rank-normalised split R-hat at most ``MAX_RHAT`` (1.01).
* **Walkers**: no walker with an acceptance fraction below ``STUCK_RATIO``
  (0.2) times the ensemble median, and none whose kept draws never change.
* **Prior bounds**: a coordinate is *piled at a bound* when its 90 % HDI ends
  closer to the bound than ``BOUND_EDGE`` (5 %) of the HDI width. For a
  Gaussian posterior (HDI = mean +- 1.645 sd) that means the bound is within
  1.81 sd of the mean, where the prior cuts away more than 3.5 % of the mass
  the likelihood alone would put there.
* **Chain length**: at least ``MIN_TAU_MULTIPLE`` (50) autocorrelation times
  (the rule of thumb of emcee's documentation for a trustworthy tau).
* **Sampler stopping rule** and **two-stage estimate**: as recorded by the run.
* **Predictive coverage**: at least ``MIN_PREDICTIVE_COVERAGE`` (80 %) of the
  measured z inside the 90 % posterior-predictive band. For a correct model
  the fraction is about 0.9 with sd ``sqrt(0.09 / N)`` (0.012 for N = 667),
  so 80 % is far outside sampling variability: the model or the noise model
  does not describe the data.

Examples
--------
>>> from bayes_bw.report import write_report
>>> path = write_report("run")                 # doctest: +SKIP
>>> path.name                                  # doctest: +SKIP
'report.html'
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import json
import math
import platform
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from . import _arviz
from ._io import write_text_atomic
from .data import Dataset, read_csv, relative_error_Ez
from .models import get_model

__all__ = ["write_report", "render_report", "load_run", "diagnose", "Diagnostic", "RunRecord", "REPORT_FILE"]

#: File name written by :func:`write_report` inside the run directory.
REPORT_FILE = "report.html"
#: Smallest acceptable bulk and tail ESS per coordinate.
MIN_ESS = 400.0
#: Largest acceptable rank-normalised split R-hat.
MAX_RHAT = 1.01
#: A walker is stuck below this fraction of the ensemble's median acceptance.
STUCK_RATIO = 0.2
#: The chain should be at least this many autocorrelation times long.
MIN_TAU_MULTIPLE = 50.0
#: A 90 % HDI ending closer than this fraction of its width to a prior bound is "piled at the bound".
BOUND_EDGE = 0.05
#: Warn when fewer measured z than this lie inside the 90 % predictive band.
MIN_PREDICTIVE_COVERAGE = 0.8
#: Posterior draws simulated for the predictive band and its statistics.
N_PREDICTIVE = 400

_LABELS = {"c": "c", "m": "m", "alpha": "α", "beta": "β", "gamma": "γ", "n": "n", "eps": "ε"}
_FIG_DPI = 110


# --------------------------------------------------------------------------
# Loading a run directory
# --------------------------------------------------------------------------
@dataclass(eq=False)
class RunRecord:
    """A run directory, read back: everything :func:`write_report` shows.

    Attributes
    ----------
    directory : Path
    idata : arviz.InferenceData
        ``posterior.nc``.
    attrs : dict
        Run metadata (model, names, tau, burn, thin, acceptance per walker, seed, ...).
    names : tuple of str
        Sampled coordinates (the model's parameters, then ``eps`` unless fixed).
    model : HysteresisModel
    summary : dict
        ``summary.json`` (recomputed from ``posterior.nc`` when absent).
    estimate : dict or None
        ``estimate.json`` (written by ``bayes-bw fit``).
    data : Dataset
        The record the run conditioned on.
    data_source : str
        Where ``data`` came from (the run directory, or a dataset checked to
        hold the same t, x, z).
    draws : ndarray, shape (n_walkers, n_draws, ndim)
        Kept draws.
    result : PosteriorResult or None
        The run rebuilt for simulation (None when its input model cannot be
        rebuilt from the run directory; ``note`` says why).
    note : str
    """

    directory: Path
    idata: Any
    attrs: dict
    names: tuple
    model: Any
    summary: dict
    estimate: dict | None
    data: Dataset
    data_source: str
    draws: np.ndarray
    result: Any = None
    note: str = ""
    files: dict = field(default_factory=dict)
    _predictive: Any = field(default=None, repr=False)

    def predictive_stats(self) -> dict | None:
        """Posterior-predictive statistics (E_z, band, coverage), computed once; None without an input model."""
        if self._predictive is None:
            self._predictive = _predictive_stats(self) or {}
        return self._predictive or None

    @property
    def truth(self) -> np.ndarray | None:
        """True values of the sampled coordinates (``eps``: NaN when unknown), or None."""
        p = self.data.true_params(self.model) if self.data.truth else None
        if p is None:
            return None
        vals = list(p.to_array())
        if "eps" in self.names:
            e = self.data.truth.get("eps")
            vals.append(float(e) if e else np.nan)
        return np.array(vals, dtype=float)

    def prior_bounds(self) -> dict[str, tuple[float, float, str]]:
        """``name -> (low, high, kind)`` of the prior of every sampled coordinate."""
        bounds = (self.attrs.get("prior") or {}).get("bounds") or {}
        out = {}
        for name in self.names:
            b = bounds.get(name)
            if b is not None:
                out[name] = (float(b["low"]), float(b["high"]), str(b.get("kind", "uniform")))
        return out


def _as_scalar(v):
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return v.item()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{str(path)!r} is not valid JSON: {exc}") from None


def _same_record(data: Dataset, t, x, z) -> bool:
    """Same t, x, z to 12 significant digits (a regenerated record may differ in the last bit)."""
    if data.n_samples != t.size:
        return False
    return all(np.allclose(a, b, rtol=1e-12, atol=1e-12 * max(float(np.max(np.abs(b))), 1e-300))
               for a, b in ((data.t, t), (data.x, x), (data.z, z)))


def _match_data(data, attrs, t, x, z) -> tuple[Dataset, str]:
    """The Dataset of the run: the one given (checked), a bundled one of the same name and values, or bare."""
    name = str(attrs.get("data_name") or "")
    if data is not None:
        if isinstance(data, (str, Path)):
            data = read_csv(data)
        if not isinstance(data, Dataset):
            raise TypeError(f"data must be a Dataset or the path of a CSV file, got {type(data).__name__}")
        if not _same_record(data, t, x, z):
            raise ValueError(f"data {data.name or '(unnamed)'!r} do not match the record of the run "
                             f"(t, x or z differ); pass the dataset the run was sampled on")
        return data, f"{data.name or 'the given dataset'} (checked: same t, x, z as the run)"
    if name:
        from .datasets import list_datasets, load_dataset

        if name in list_datasets():
            bundled = load_dataset(name)
            if _same_record(bundled, t, x, z):
                return bundled, f"bundled dataset {name} (checked: same t, x, z as the run)"
            return (Dataset(t=t, x=x, z=z, name=name),
                    f"the run directory; the bundled dataset {name} holds other values, so its truth is not shown")
    return Dataset(t=t, x=x, z=z, name=name), "the run directory (no truth or units recorded there)"


def _rebuild_input_model(data: Dataset, info: dict, x_model):
    """The excitation the run conditioned on, rebuilt from ``input_model`` info; None if it cannot be."""
    from .excitation import measured

    if info.get("kind") != "measured":
        return None, f"input model of kind {info.get('kind')!r} cannot be rebuilt from the run directory"
    if info.get("xdot") == "measured" and data.xdot is None:
        return None, "the run used a measured velocity column that the run directory does not hold"
    opts: dict[str, Any] = {"method": info.get("method", "savgol")}
    for key in ("window", "polyorder", "harmonics", "smoothing"):
        if info.get(key) is not None:
            opts[key] = info[key]
    if opts["method"] == "fourier":
        opts["fundamental"] = info.get("fundamental")
    try:
        exc = measured(data.t, data.x, data.xdot if info.get("xdot") else None,
                       data.xddot if info.get("xddot") else None, **opts)
    except (TypeError, ValueError) as err:
        return None, f"the input model could not be rebuilt ({err})"
    if x_model is not None:
        scale = max(float(np.max(np.abs(x_model))), 1e-300)
        if not np.allclose(exc.x, x_model, rtol=0, atol=1e-9 * scale):
            return None, "the rebuilt input model differs from the one stored in the run"
    exc.info.update({k: v for k, v in info.items() if k not in exc.info})
    return exc, ""


def _rebuild_result(run: RunRecord, x_model):
    """A PosteriorResult for the plots and the predictive (chain and start are not stored)."""
    from .likelihood import LogPosterior, Prior
    from .sampler import PosteriorResult

    a = run.attrs
    exc, note = _rebuild_input_model(run.data, dict(a.get("input_model") or {}), x_model)
    if exc is None:
        return None, note
    prior_d = a.get("prior") or {}
    bounds = {k: (v["low"], v["high"], v.get("kind", "uniform")) for k, v in (prior_d.get("bounds") or {}).items()}
    eps_fixed = _as_scalar(a.get("eps_fixed"))
    try:
        prior = Prior(run.model, priors=bounds, constraints=list(prior_d.get("constraints") or []),
                      eps=eps_fixed)
        lp = LogPosterior(run.model, exc, run.data.z, prior, sigma0=float(a["sigma0"]),
                          z0=float(a.get("z0", 0.0) or 0.0))
    except (KeyError, TypeError, ValueError) as err:
        return None, f"the log-posterior could not be rebuilt ({err})"
    if tuple(lp.names) != tuple(run.names):
        return None, f"the rebuilt prior samples {lp.names}, the run {run.names}"
    acc = np.asarray(a.get("acceptance", []), dtype=float)
    res = PosteriorResult(
        idata=run.idata, names=tuple(run.names), model=run.model, log_posterior=lp, chain=None, log_prob=None,
        tau=np.asarray(a.get("tau", [np.nan] * len(run.names)), dtype=float), burn=int(a.get("burn", 0)),
        thin=int(a.get("thin", 1)), n_steps=int(a.get("n_steps", 0)), n_walkers=int(a.get("n_walkers", 0)),
        acceptance=acc, converged=bool(a.get("converged", False)), message=str(a.get("message", "")),
        wall_s=float(a.get("wall_s", float("nan"))), start=None, start_source=str(a.get("start", "")),
        seed=_as_scalar(a.get("seed")), data=run.data,
    )
    return res, ""


def load_run(run_dir, data=None) -> RunRecord:
    """Read a run directory written by ``bayes-bw sample`` / ``bayes-bw fit``.

    Parameters
    ----------
    run_dir : str or Path
        Directory holding ``posterior.nc`` (and usually ``summary.json``,
        ``estimate.json`` and the PNG plots).
    data : Dataset or path, optional
        The record the run was sampled on, for its truth and units; it must
        hold the same t, x and z as the run. Default: the bundled dataset of
        the run's data name when it holds the same values, else the bare record
        stored in the run.

    Returns
    -------
    RunRecord

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` or its ``posterior.nc`` does not exist.
    ValueError
        If a file of the run cannot be read, or ``data`` is not the run's record.
    """
    directory = Path(run_dir)
    if not directory.exists():
        raise FileNotFoundError(f"run directory not found: {str(directory)!r}")
    if not directory.is_dir():
        raise ValueError(f"RUN_DIR must be a directory written by `bayes-bw sample` or `bayes-bw fit`, "
                         f"got the file {str(directory)!r}")
    nc = directory / "posterior.nc"
    if not nc.is_file():
        raise FileNotFoundError(f"{str(directory)!r} has no posterior.nc; write a run directory with "
                                "`bayes-bw sample DATA.csv -o RUN_DIR` or `bayes-bw fit -o RUN_DIR`")
    try:
        idata = _arviz.from_netcdf(nc)
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{str(nc)!r} is not a readable posterior file: {err}") from None
    attrs = {k: _as_scalar(v) for k, v in _arviz.attrs(idata).items()}
    for key in ("names", "model"):
        if key not in attrs:
            raise ValueError(f"{str(nc)!r} lacks the run attribute {key!r}; it was not written by bayes_bw")
    names = tuple(attrs["names"])
    model = get_model(attrs["model"])
    t = _arviz.constant(idata, "t")
    x = _arviz.constant(idata, "x")
    z = _arviz.constant(idata, "z")
    if t is None or x is None or z is None:
        raise ValueError(f"{str(nc)!r} lacks the record t, x, z (constant_data / observed_data)")
    dataset, source = _match_data(data, attrs, np.asarray(t, float), np.asarray(x, float), np.asarray(z, float))
    draws = _arviz.posterior_array(idata, names)
    summ_path = directory / "summary.json"
    if summ_path.is_file():
        summary = _read_json(summ_path)
    else:
        hdi = float(attrs.get("hdi_prob", 0.9))
        df = _arviz.summary(idata, names, hdi_prob=hdi)
        tau = np.asarray(attrs.get("tau", [np.nan] * len(names)), dtype=float)
        summary = {
            "params": {n: {**{k: float(df.loc[n, k]) for k in df.columns}, "tau": float(tau[i])}
                       for i, n in enumerate(names)},
            "hdi_prob": hdi,
            "acceptance": float(np.mean(attrs.get("acceptance", [np.nan]))),
        }
    est_path = directory / "estimate.json"
    estimate = _read_json(est_path) if est_path.is_file() else None
    files = {p.name: p.stat().st_size for p in sorted(directory.iterdir())
             if p.is_file() and not p.name.startswith(".")}
    run = RunRecord(directory=directory, idata=idata, attrs=attrs, names=names, model=model, summary=summary,
                    estimate=estimate, data=dataset, data_source=source, draws=draws, files=files)
    run.result, run.note = _rebuild_result(run, _arviz.constant(idata, "x_model"))
    return run


# --------------------------------------------------------------------------
# Diagnostics
# --------------------------------------------------------------------------
@dataclass
class Diagnostic:
    """One check of a run.

    Attributes
    ----------
    check : str
        Short name ("ESS", "R-hat", "walkers", "prior bounds", "chain length", ...).
    ok : bool
        The check passed.
    value : str
        What was measured, briefly.
    threshold : str
        The rule.
    message : str
        Plain-language explanation (and what to do, for a failed check).
    params : list of str
        The coordinates concerned.
    """

    check: str
    ok: bool
    value: str
    threshold: str
    message: str
    params: list = field(default_factory=list)


def _row(run: RunRecord, name: str) -> dict:
    return run.summary["params"][name]


def _label(name: str) -> str:
    return _LABELS.get(name, name)


def _ess_check(run: RunRecord) -> Diagnostic:
    low = []
    for n in run.names:
        r = _row(run, n)
        eb, et = float(r.get("ess_bulk", np.nan)), float(r.get("ess_tail", np.nan))
        if not (eb >= MIN_ESS and (not np.isfinite(et) or et >= MIN_ESS)):
            low.append((n, eb, et))
    worst = min(run.names, key=lambda n: min(float(_row(run, n).get("ess_bulk", np.inf)),
                                             float(_row(run, n).get("ess_tail", np.inf))))
    wr = _row(run, worst)
    value = f"min {min(wr.get('ess_bulk', np.nan), wr.get('ess_tail', np.nan)):.0f} ({worst})"
    if not low:
        return Diagnostic("ESS", True, value, f"bulk and tail ≥ {MIN_ESS:.0f}",
                          "Every coordinate has enough effectively independent draws for its mean, sd and "
                          "90 % interval.")
    parts = ", ".join(f"{n} (bulk {eb:.0f}, tail {et:.0f})" for n, eb, et in low)
    return Diagnostic(
        "ESS", False, value, f"bulk and tail ≥ {MIN_ESS:.0f}",
        f"Low effective sample size for {parts}: fewer than {MIN_ESS:.0f} effectively independent draws, so "
        "the posterior means, standard deviations and above all the ends of the 90 % intervals carry "
        "a large Monte Carlo error. Run the chain longer (raise --max-steps).",
        [n for n, _, _ in low])


def _rhat_check(run: RunRecord) -> Diagnostic:
    rh = {n: float(_row(run, n).get("r_hat", np.nan)) for n in run.names}
    worst = max(rh, key=lambda n: rh[n] if np.isfinite(rh[n]) else np.inf)
    value = f"max {rh[worst]:.3f} ({worst})"
    bad = [n for n in run.names if not rh[n] <= MAX_RHAT]
    if not bad:
        return Diagnostic("R-hat", True, value, f"≤ {MAX_RHAT:g}",
                          "The walkers agree: every coordinate has the same distribution in every walker "
                          "and in both halves of the chain.")
    parts = ", ".join(f"{n} ({rh[n]:.3f})" for n in bad)
    return Diagnostic(
        "R-hat", False, value, f"≤ {MAX_RHAT:g}",
        f"The walkers disagree for {parts}: R-hat above {MAX_RHAT:g} means the walkers have not yet mixed, so "
        "the summary may describe where the walkers started rather than the posterior. Run longer; if it "
        "persists, look for separate modes in the corner plot and the traces.", bad)


def _walker_check(run: RunRecord) -> Diagnostic:
    acc = np.asarray(run.attrs.get("acceptance", []), dtype=float)
    frozen = [int(w) for w in np.flatnonzero(np.all(np.ptp(run.draws, axis=1) == 0, axis=1))] \
        if run.draws.shape[1] > 1 else []
    threshold = f"acceptance ≥ {STUCK_RATIO:g} × median; every walker moves"
    if acc.size == 0:
        return Diagnostic("walkers", not frozen, "acceptance not recorded", threshold,
                          "The per-walker acceptance is not recorded in this run.")
    med = float(np.median(acc))
    low = [int(w) for w in np.flatnonzero(acc < STUCK_RATIO * med)]
    value = f"median {med:.2f}, min {np.min(acc):.2f} (walker {int(np.argmin(acc))})"
    bad = sorted(set(low) | set(frozen))
    if not bad:
        return Diagnostic("walkers", True, value, threshold,
                          f"Every walker accepts proposals at a rate close to the ensemble's (median {_pc(med)}).")
    parts = []
    if low:
        shown = ", ".join(f"{w} ({_pc(acc[w], 1)})" for w in low[:8]) + (", ..." if len(low) > 8 else "")
        parts.append(f"walker{'s' if len(low) > 1 else ''} {shown} accepted far fewer proposals than the "
                     f"ensemble's median {_pc(med, 1)}")
    if frozen:
        shown = ", ".join(str(w) for w in frozen[:8]) + (", ..." if len(frozen) > 8 else "")
        parts.append(f"walker{'s' if len(frozen) > 1 else ''} {shown} did not move over the kept draws")
    return Diagnostic(
        "walkers", False, value, threshold,
        "Stuck walkers: " + "; ".join(parts) + ". A stuck walker keeps returning the same point and biases "
        "the summary toward it (it often sits in a region where the simulation barely stays finite, or in a "
        "separate low-probability mode). Rerun with another --seed or a start closer to the estimate.",
        [f"walker {w}" for w in bad])


def _bound_check(run: RunRecord) -> Diagnostic:
    bounds = run.prior_bounds()
    flat = run.draws.reshape(-1, run.draws.shape[-1])
    hits = []
    for i, n in enumerate(run.names):
        if n not in bounds:
            continue
        lo, hi, _ = bounds[n]
        r = _row(run, n)
        a, b = float(r["hdi_low"]), float(r["hdi_high"])
        w = b - a
        if not (np.isfinite(w) and w > 0):
            continue
        for side, bound, gap in (("lower", lo, a - lo), ("upper", hi, hi - b)):
            if gap < BOUND_EDGE * w:
                near = float(np.mean(np.abs(flat[:, i] - bound) <= BOUND_EDGE * w))
                hits.append((n, side, bound, gap, near, BOUND_EDGE * w))
    threshold = f"90\u202f% HDI ends ≥ {_pc(BOUND_EDGE)} of its width from each bound"
    if not hits:
        return Diagnostic("prior bounds", True, "no bound reached", threshold,
                          "Every 90 % interval lies well inside its prior range: the priors do not cut the "
                          "posterior.")
    parts = [f"{n} at its {side} bound {n} = {_short(bound)} (the 90 % HDI ends {_plain(gap, 2)} from it; "
             f"{_pc(near)} of the draws lie within {_plain(edge, 2)} of it)"
             for n, side, bound, gap, near, edge in hits]
    names = sorted({h[0] for h in hits}, key=run.names.index)
    return Diagnostic(
        "prior bounds", False, f"{len(hits)} bound{'s' if len(hits) > 1 else ''} reached", threshold,
        "Posterior piled at a prior bound: " + "; ".join(parts) + ". The data favour values beyond the "
        "prior, so the interval there reflects the prior, not the data. Widen the prior "
        f"(--prior {names[0]}=LOW:HIGH) if such values are physically possible, or check the model.",
        names)


def _length_check(run: RunRecord) -> Diagnostic:
    tau = np.asarray(run.attrs.get("tau", []), dtype=float)
    n_steps = int(run.attrs.get("n_steps", 0))
    threshold = f"≥ {MIN_TAU_MULTIPLE:g} τ"
    if tau.size == 0 or not np.all(np.isfinite(tau)):
        return Diagnostic("chain length", False, f"{n_steps} steps, tau unknown", threshold,
                          "The autocorrelation time could not be estimated: the chain is far too short. "
                          "Run longer (raise --max-steps).")
    t = float(np.max(tau))
    mult = n_steps / t
    value = f"{n_steps} steps = {mult:.0f} τ (τ = {t:.1f} steps, {run.names[int(np.argmax(tau))]})"
    if mult >= MIN_TAU_MULTIPLE:
        return Diagnostic("chain length", True, value, threshold,
                          "The chain is long enough for a reliable autocorrelation time, burn-in and thinning.")
    return Diagnostic(
        "chain length", False, value, threshold,
        f"The chain ({n_steps} steps) is only {mult:.1f} autocorrelation times τ long (τ = {t:.1f} steps, "
        f"estimated after the burn-in); at least {MIN_TAU_MULTIPLE:g} are needed "
        "before the estimate of tau, and with it the burn-in, the thinning and the ESS, can be trusted (a short "
        "chain usually underestimates tau). Run longer (raise --max-steps).", list(run.names))


def _stopping_check(run: RunRecord) -> Diagnostic:
    ok = bool(run.attrs.get("converged", False))
    msg = str(run.attrs.get("message", ""))
    if ok:
        return Diagnostic("stopping rule", True, "met", "the sampler's rule", f"The sampler stopped because {msg}.")
    return Diagnostic("stopping rule", False, "not met", "the sampler's rule",
                      f"The sampler stopped before its convergence rule was met: {msg}.")


def _estimate_check(run: RunRecord) -> Diagnostic | None:
    est = run.estimate
    start = str(run.attrs.get("start", ""))
    if est is None:
        if start == "prior":
            return Diagnostic("two-stage estimate", False, "walkers started from the prior", "converged",
                              "The walkers started from prior draws (the two-stage estimate failed or was not "
                              "used), so the burn-in may be long; check the traces.")
        return None
    if est.get("converged") and start == "prior":
        return Diagnostic(
            "two-stage estimate", False, "converged; walkers started from the prior", "walkers start at it",
            f"The two-stage estimate converged ({est.get('message', '')}) but the walkers started from prior "
            "draws: the estimate lies outside the prior support (see the prior column of the summary), so the "
            "burn-in may be long and the posterior may sit against a bound. Check the traces, and widen the "
            "prior if the estimate is physically plausible.")
    if est.get("converged"):
        where = {"estimate": "in a ball around it", "point": "around a given point",
                 "walkers": "from given positions", "backend": "from a stored chain"}.get(start, start)
        return Diagnostic("two-stage estimate", True, "converged", "converged",
                          f"The two-stage estimate converged ({est.get('message', '')}); the walkers started "
                          f"{where}.")
    return Diagnostic(
        "two-stage estimate", False, "not converged", "converged",
        f"The two-stage estimate did not converge ({est.get('message', '')}); the walkers started from "
        f"{'prior draws' if start == 'prior' else start}, so check the traces for a long burn-in. Try other "
        "initial values (--m0, --n0).")


def _predictive_check(stats: dict | None) -> Diagnostic | None:
    if not stats or "coverage" not in stats:
        return None
    cov = stats["coverage"]
    threshold = f"≥ {_pc(MIN_PREDICTIVE_COVERAGE)} inside (about 90\u202f% expected)"
    value = f"{_pc(cov, 1)} of {stats['n']} samples inside"
    if cov >= MIN_PREDICTIVE_COVERAGE:
        return Diagnostic("predictive coverage", True, value, threshold,
                          "The measured z lie inside the 90 % posterior-predictive band about as often as the "
                          "noise model predicts.")
    return Diagnostic(
        "predictive coverage", False, value, threshold,
        f"Only {_pc(cov)} of the measured z lie inside the 90 % posterior-predictive band: the model or the "
        "Eq. 15 noise model does not describe these data (look at the residuals over time below).")


def diagnose(run) -> list[Diagnostic]:
    """Check a run: ESS, R-hat, stuck walkers, prior bounds, chain length, stopping rule, two-stage
    estimate and posterior-predictive coverage (see the module notes for the rules).

    Parameters
    ----------
    run : RunRecord or path
        A run loaded with :func:`load_run`, or its directory.

    Returns
    -------
    list of Diagnostic
        Every check, passed or failed; ``[d for d in diags if not d.ok]`` are the warnings.
    """
    if not isinstance(run, RunRecord):
        run = load_run(run)
    out = [_ess_check(run), _rhat_check(run), _walker_check(run), _bound_check(run), _length_check(run),
           _stopping_check(run)]
    for extra in (_estimate_check(run), _predictive_check(run.predictive_stats())):
        if extra is not None:
            out.append(extra)
    return out


# --------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------
def _plain(x, sig: int = 4) -> str:
    """Plain text, ``sig`` significant digits, no exponent for 1e-4 <= |x| < 1e6."""
    if x is None:
        return "n/a"
    x = float(x)
    if not math.isfinite(x):
        return "inf" if x > 0 else ("-inf" if x < 0 else "n/a")
    if x == 0:
        return "0"
    if 1e-4 <= abs(x) < 1e6:
        decimals = max(0, sig - 1 - math.floor(math.log10(abs(x))))
        s = f"{x:.{decimals}f}"
        # rounding may add a digit (9.9996 -> 10.000): trim to sig digits
        if "." in s and len(s.replace("-", "").replace(".", "").lstrip("0")) > sig:
            s = s[:-1]
        return s
    return f"{x:.{sig - 1}e}"


def _num(x, sig: int = 4) -> str:
    """HTML number: ``sig`` significant digits, true minus sign, powers of ten as superscripts."""
    s = _plain(x, sig)
    if s == "n/a":
        return '<span class="na">–</span>'
    if "e" in s and s not in ("inf", "-inf"):
        mant, exp = s.split("e")
        s = f"{mant}×10<sup>{int(exp)}</sup>"
    return s.replace("-", "−")


def _decimals_for(sd) -> int | None:
    """Decimals that show a value to the second significant digit of its sd."""
    if sd is None or not math.isfinite(sd) or sd <= 0:
        return None
    return int(min(12, max(0, 1 - math.floor(math.log10(sd)))))


def _val(x, sd, sig: int = 4) -> str:
    d = _decimals_for(sd)
    if d is None or x is None or not math.isfinite(float(x)):
        return _num(x, sig)
    ax = abs(float(x))
    if ax != 0 and (ax < 1e-4 or ax >= 1e6):
        return _num(x, sig)
    return f"{float(x):.{d}f}".replace("-", "−")


def _pc(x, digits: int = 0) -> str:
    """Plain-text percentage with a narrow no-break space and a true minus sign (``4.7 %``)."""
    if x is None or not math.isfinite(float(x)):
        return "n/a"
    return f"{100 * float(x):.{digits}f}\u202f%".replace("-", "−")


def _pct(x, digits: int = 2) -> str:
    if x is None or not math.isfinite(float(x)):
        return '<span class="na">–</span>'
    return _pc(x, digits)


def _short(x) -> str:
    """Compact number for settings and bounds (``0.05``, ``10``, ``1e-03``), true minus sign."""
    if x is None:
        return "n/a"
    return f"{float(x):g}".replace("-", "−")


def _esc(s) -> str:
    return html.escape(str(s), quote=True)


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"


# --------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------
def _png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_FIG_DPI, metadata={"Software": None})
    return buf.getvalue()


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _data_figure(data: Dataset, x_model) -> Figure:
    t, x, z = data.t, data.x, data.z
    fig = Figure(figsize=(9.4, 3.3), layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=[1.75, 1])
    ax_x = fig.add_subplot(gs[0, 0])
    ax_z = fig.add_subplot(gs[1, 0], sharex=ax_x)
    ax_l = fig.add_subplot(gs[:, 1])
    ms = 2.0 if t.size <= 2000 else 0.8
    ax_x.plot(t, x, ".", ms=ms, color="0.5", label="measured x")
    if x_model is not None:
        ax_x.plot(t, x_model, color="tab:red", lw=0.8, label="input model")
        ax_x.legend(loc="upper right", fontsize="x-small", frameon=False, ncol=2)
    ax_z.plot(t, z, ".", ms=ms, color="0.3")
    ax_x.set_ylabel("x")
    ax_z.set_ylabel("z")
    ax_z.set_xlabel("time t (s)")
    ax_x.tick_params(labelbottom=False)
    ax_l.plot(x, z, ".", ms=ms, color="0.3")
    ax_l.set_xlabel("displacement x")
    ax_l.set_ylabel("restoring force z")
    for ax in (ax_x, ax_z, ax_l):
        ax.tick_params(labelsize="small")
        ax.grid(True, lw=0.3, color="0.85")
    return fig


def _fit_figure(t, z, z_mean, lo, hi, sd_mean) -> Figure:
    fig = Figure(figsize=(9.4, 4.2), layout="constrained")
    ax, ar = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    ms = 2.0 if t.size <= 2000 else 0.8
    ax.fill_between(t, lo, hi, color="tab:red", alpha=0.22, lw=0, label="90 % predictive band")
    ax.plot(t, z, ".", ms=ms, color="0.35", label="measured z")
    ax.plot(t, z_mean, color="tab:red", lw=0.9, label="posterior-mean prediction")
    ax.set_ylabel("z")
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize="x-small", frameon=False, ncol=3,
              borderaxespad=0.1)
    r = z - z_mean
    ar.fill_between(t, -1.645 * sd_mean, 1.645 * sd_mean, color="tab:blue", alpha=0.18, lw=0,
                    label="±1.645 × noise sd (Eq. 15 + floor)")
    ar.plot(t, r, ".", ms=ms, color="0.35")
    ar.axhline(0, color="k", lw=0.5)
    ar.set_ylabel("residual")
    ar.set_xlabel("time t (s)")
    ar.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize="x-small", frameon=False, borderaxespad=0.1)
    for a in (ax, ar):
        a.tick_params(labelsize="small")
        a.grid(True, lw=0.3, color="0.85")
    return fig


def _draws_trace_figure(draws: np.ndarray, names, truths) -> Figure:
    k = draws.shape[2]
    fig = Figure(figsize=(9.4, 1.3 * k + 0.6), layout="constrained")
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    idx = np.arange(draws.shape[1])
    alpha = max(0.05, min(0.4, 4.0 / draws.shape[0]))
    for i, ax in enumerate(axes):
        ax.plot(idx, draws[:, :, i].T, color="k", lw=0.5, alpha=alpha)
        if truths is not None and np.isfinite(truths[i]):
            ax.axhline(truths[i], color="tab:blue", lw=1)
        ax.set_ylabel(_label(names[i]))
        ax.tick_params(labelsize="small")
    axes[-1].set_xlabel("kept draw (after burn-in and thinning)")
    axes[0].set_title(f"{draws.shape[0]} walkers, {draws.shape[1]} kept draws each", fontsize="small")
    return fig


# --------------------------------------------------------------------------
# Posterior-predictive statistics
# --------------------------------------------------------------------------
def _predictive_stats(run: RunRecord, prob: float = 0.9) -> dict | None:
    res = run.result
    if res is None:
        return None
    lp = res.log_posterior
    flat = run.draws.reshape(-1, run.draws.shape[-1])
    mean = flat.mean(axis=0)
    z = run.data.z
    z_mean = lp.simulate(mean[None])[0]
    out: dict[str, Any] = {"n": int(z.size), "z_mean": z_mean}
    if not np.all(np.isfinite(z_mean)):
        out["E_z"] = math.inf
        return out
    out["E_z"] = relative_error_Ez(z, z_mean)
    _, eps = lp.split(mean[None])
    sd = np.sqrt(lp.variance(z_mean, eps[0])[0])
    out["sd_mean"] = sd
    out["E_z_noise"] = math.sqrt(float(np.sum(sd**2)) / float(np.sum(z**2)))
    out["eps_mean"] = float(eps[0])
    if run.data.z_true is not None:
        out["E_z_truth"] = relative_error_Ez(run.data.z_true, z_mean)
    pred = res.predictive(n_draws=N_PREDICTIVE, seed=0)
    pred = pred[np.all(np.isfinite(pred), axis=1)]
    if pred.shape[0] >= 10:
        lo, hi = np.quantile(pred, [0.5 * (1 - prob), 0.5 * (1 + prob)], axis=0)
        out.update(lo=lo, hi=hi, coverage=float(np.mean((z >= lo) & (z <= hi))), n_pred=int(pred.shape[0]))
    return out


# --------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------
_CSS = """
:root { --ink:#1c2330; --muted:#5d6776; --rule:#c8cdd5; --faint:#eef0f3; --accent:#7a1f2b;
        --warn:#a85300; --warnbg:#fff5e6; --ok:#2d6a39; --okbg:#edf6ee; }
* { box-sizing: border-box; }
html { background:#eceef1; }
body { margin:0; color:var(--ink); font:15px/1.5 "Helvetica Neue",Helvetica,Arial,"Liberation Sans",
       "DejaVu Sans",sans-serif; }
main { max-width:1060px; margin:0 auto; background:#fff; padding:2.4rem 3.2rem 3rem;
       border-left:1px solid #dfe2e6; border-right:1px solid #dfe2e6; counter-reset:sec; }
header { border-bottom:3px double var(--ink); padding-bottom:.8rem; margin-bottom:1.2rem; }
h1 { font-size:1.7rem; font-weight:600; margin:0 0 .25rem; letter-spacing:-.01em; }
.subtitle { color:var(--muted); margin:0; }
h2 { font-size:1.18rem; font-weight:600; margin:2.4rem 0 .7rem; padding-bottom:.25rem;
     border-bottom:1.5px solid var(--ink); counter-increment:sec; }
h2::before { content:counter(sec) "\\00a0\\00a0"; color:var(--accent); }
h3 { font-size:1rem; font-weight:600; margin:1.4rem 0 .4rem; }
p { margin:.45rem 0; max-width:52rem; }
.muted, figcaption, caption, .note { color:var(--muted); }
.note { font-size:.9rem; }
code { font-family:"DejaVu Sans Mono",Menlo,Consolas,monospace; font-size:.86em; background:var(--faint);
       padding:.05em .3em; border-radius:3px; }
table { border-collapse:collapse; margin:.5rem 0 1.1rem; font-variant-numeric:tabular-nums lining-nums; }
caption { caption-side:bottom; text-align:left; font-size:.86rem; padding-top:.35rem; }
th, td { padding:.22rem .75rem; vertical-align:baseline; }
thead th { font-weight:600; text-align:left; border-top:1.5px solid var(--ink); border-bottom:1px solid var(--ink);
           white-space:nowrap; }
tbody tr:last-child td, tbody tr:last-child th { border-bottom:1.5px solid var(--ink); }
tbody th { text-align:left; font-weight:normal; white-space:nowrap; }
tbody tr.sep td, tbody tr.sep th { border-top:1px solid var(--rule); }
td.num, th.num { text-align:right; white-space:nowrap; }
td.c, th.c { text-align:center; }
td.bad { color:var(--warn); font-weight:600; }
.param { font-style:italic; font-family:"Times New Roman",Times,"DejaVu Serif",serif; font-size:1.05em; }
.na { color:var(--muted); }
sup, sub { line-height:0; font-size:.72em; }
.eq { font-family:"DejaVu Sans Mono",Menlo,Consolas,monospace; font-size:.84em; }
table.kv th { color:var(--muted); padding-left:0; }
table.kv td, table.kv th { border:0 !important; padding-top:.1rem; padding-bottom:.1rem; }
.glance { display:grid; grid-template-columns:repeat(auto-fit, minmax(150px, 1fr)); gap:.6rem; margin:1rem 0 .4rem; }
.glance div { border:1px solid var(--rule); border-radius:4px; padding:.45rem .7rem; }
.glance .k { display:block; font-size:.8rem; color:var(--muted); }
.glance .v { display:block; font-size:1.2rem; font-variant-numeric:tabular-nums; }
.glance .warnv { color:var(--warn); } .glance .okv { color:var(--ok); }
.finding { border-left:4px solid var(--warn); background:var(--warnbg); padding:.55rem .9rem; margin:.55rem 0;
           max-width:56rem; }
.finding.ok { border-color:var(--ok); background:var(--okbg); }
.finding b { display:block; margin-bottom:.1rem; }
.status { font-weight:600; white-space:nowrap; }
.status.pass { color:var(--ok); } .status.fail { color:var(--warn); }
figure { margin:1rem 0 1.4rem; }
figure img { display:block; max-width:100%; height:auto; border:1px solid #e2e5e9; }
figcaption { font-size:.88rem; margin-top:.35rem; max-width:56rem; }
footer { margin-top:2.5rem; padding-top:.6rem; border-top:1px solid var(--rule); font-size:.82rem;
         color:var(--muted); }
@media print {
  html { background:#fff; } main { border:0; padding:0; max-width:none; }
  section { break-inside:avoid-page; } figure, table { break-inside:avoid; }
}
"""


def _table(head: list[tuple[str, str]], rows: list[list[tuple[str, str]]], caption: str = "",
           row_classes: list[str] | None = None, cls: str = "") -> str:
    """``head``: (html, css class); ``rows``: lists of (html, css class); the first cell of a row is a th."""
    out = [f'<table{f" class={chr(34)}{cls}{chr(34)}" if cls else ""}>']
    if caption:
        out.append(f"<caption>{caption}</caption>")
    out.append("<thead><tr>" + "".join(f'<th class="{c}">{h}</th>' for h, c in head) + "</tr></thead><tbody>")
    for i, row in enumerate(rows):
        rc = (row_classes or [""] * len(rows))[i]
        cells = [f'<th class="{row[0][1]}">{row[0][0]}</th>']
        cells += [f'<td class="{c}">{v}</td>' for v, c in row[1:]]
        out.append(f'<tr class="{rc}">' + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _kv(items: list[tuple[str, str]]) -> str:
    rows = "".join(f"<tr><th>{_esc(k)}</th><td>{v}</td></tr>" for k, v in items)
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


def _figure(png: bytes | None, alt: str, caption: str) -> str:
    if png is None:
        return f'<p class="note">{_esc(alt)}: not available ({caption})</p>'
    return (f'<figure><img src="{_data_uri(png)}" alt="{_esc(alt)}">'
            f"<figcaption>{caption}</figcaption></figure>")


def _plabel(name: str) -> str:
    return f'<span class="param">{_esc(_label(name))}</span>'


def _input_model_text(info: dict) -> str:
    if not info:
        return "not recorded"
    method = info.get("method", info.get("kind", "?"))
    if method == "fourier":
        f0 = info.get("fundamental")
        h = info.get("harmonics")
        how = ", harmonics chosen by the BIC" if info.get("harmonics_selected_by") == "bic" else ""
        det = ", fundamental detected from x" if info.get("fundamental_detected") else ""
        return (f"Fourier series at {_plain(f0)} Hz with {h} harmonic{'s' if h != 1 else ''}{how}{det}")
    if method == "savgol":
        return f"Savitzky–Golay filter, window {info.get('window')}, order {info.get('polyorder')}"
    if method == "spline":
        s = info.get("smoothing")
        return "cubic smoothing spline, " + ("smoothing by generalised cross-validation" if s is None
                                            else f"smoothing {_plain(s)}")
    return _esc(str(method))


def _section_data(run: RunRecord, x_model) -> str:
    d = run.data
    dt = d.dt
    fs = 1.0 / dt
    units = d.units or {}
    prov = d.provenance or {}
    items = [
        ("name", _esc(d.name or "(unnamed)")),
        ("source", _esc(run.data_source)),
        ("samples", f"{d.n_samples}"),
        ("sampling rate", f"{_num(fs, 6)} Hz (Δt = {_num(dt, 4)} s)"),
        ("duration", f"{_num(d.n_samples * dt, 4)} s (t = {_num(d.t[0], 4)} … {_num(d.t[-1], 5)} s)"),
        ("x range", f"{_num(np.min(d.x))} … {_num(np.max(d.x))}" + (f" {_esc(units['x'])}" if "x" in units else "")),
        ("z range", f"{_num(np.min(d.z))} … {_num(np.max(d.z))}" + (f" {_esc(units['z'])}" if "z" in units else "")),
        ("input model", _input_model_text(dict(run.attrs.get("input_model") or {}))),
    ]
    if prov.get("description"):
        items.insert(1, ("description", _esc(prov["description"])))
    exc = prov.get("excitation")
    if isinstance(exc, dict) and exc.get("kind"):
        items.append(("excitation", _esc(", ".join(f"{k}={v}" for k, v in exc.items()))))
    if d.truth:
        items.append(("truth", _esc(f"{d.truth.get('model')} model, Eq. 15 noise eps = {d.truth.get('eps')}")))
    fig = _data_figure(d, x_model)
    png = _png_bytes(fig)
    cap = ("Left: measured displacement x and nonlinear restoring force z against time"
           + (", with the input model the simulation conditions on (red)" if x_model is not None else "")
           + ". Right: the measured hysteresis loop z–x.")
    return ('<section id="data"><h2>Data</h2>' + _kv(items) + _figure(png, "data plot", cap) + "</section>")


def _params_row(names, p: dict | None, label: str, std: dict | None = None):
    if p is None:
        return None
    return [(label, "")] + [(_val(p.get(n), (std or {}).get(n)) if std else _num(p.get(n), 4), "num")
                            for n in names]


def _section_estimate(run: RunRecord) -> str:
    est = run.estimate
    if est is None:
        src = str(run.attrs.get("start", "?"))
        text = {"estimate": "the walkers started around a two-stage estimate that was not saved "
                            "(`bayes-bw fit` writes it to estimate.json)",
                "prior": "the walkers started from prior draws",
                "point": "the walkers started in a ball around a given point",
                "walkers": "the walkers started from given positions",
                "backend": "the chain was resumed from an HDF5 backend"}.get(src, f"start: {src}")
        return ('<section id="estimate"><h2>Two-stage estimate</h2>'
                f"<p>No <code>estimate.json</code> in this run directory; {_esc(text)}.</p></section>")
    names = list(run.model.param_names)
    std = est.get("std") or None
    rows = []
    start = est.get("start") or {}
    if est.get("stage1"):
        rows.append(_params_row(names, est["stage1"], f"stage 1 (m₀ = {_short(start.get('m0'))}, "
                                                      f"n₀ = {_short(start.get('n0'))} fixed)"))
    if est.get("stage2"):
        rows.append(_params_row(names, est["stage2"], "stage 2 (Levenberg–Marquardt)"))
    if est.get("params"):
        rows.append(_params_row(names, est["params"], "final", std))
    if std:
        rows.append([("standard error", "")] + [(_num(std.get(n), 2), "num") for n in names])
    rows = [r for r in rows if r is not None]
    head = [("", "")] + [(_plabel(n), "num") for n in names]
    state = ('<span class="status pass">converged</span>' if est.get("converged")
             else '<span class="status fail">did not converge</span>')
    items = [
        ("status", f"{state} — {_esc(est.get('message', ''))}"),
        ("E_z (Eq. 16)", _pct(est.get("E_z")) + " between the measured z and the simulation at the final estimate"),
        ("form", _esc(f"{est.get('form', '?')} equation error" + (", refined on the output error (stage 3)"
                                                                   if est.get("refined") else ""))),
        ("noise estimate", _num(est.get("sigma"), 3) + " (rms of the relative stage-3 residuals)"
         if est.get("sigma") is not None else '<span class="na">–</span>'),
        ("cost", f"{est.get('nfev', '?')} residual evaluations, {_num(1e3 * float(est.get('seconds', np.nan)), 3)} ms"),
    ]
    final = "the final row" if est.get("refined") else "stage 2"
    return ('<section id="estimate"><h2>Two-stage estimate</h2>'
            "<p>Stage 1 solves the linear least-squares problem of Eqs. 8–9 with m and n fixed; stage 2 runs "
            "Levenberg–Marquardt on all six parameters with the Jacobian of Appendix A (Eqs. 10–14)"
            + (", and stage 3 fits the simulated z to the measured z" if est.get("refined") else "")
            + f". The walkers of the sampler start around {final}.</p>"
            + _table(head, rows, caption="Standard errors from the Jacobian of the last stage, "
                     "s² (JᵀJ)⁻¹; the final row is shown to the second significant digit of its standard error.")
            + _kv(items) + "</section>")


def _section_summary(run: RunRecord) -> str:
    s = run.summary
    hdi = float(s.get("hdi_prob", 0.9))
    bounds = run.prior_bounds()
    head = [("", ""), ("mean", "num"), ("sd", "num"), (f"{_pc(hdi)} HDI", "c"), ("MCSE", "num"),
            ("ESS bulk", "num"), ("ESS tail", "num"), ("R-hat", "num"), ("τ (steps)", "num"), ("prior", "c")]
    rows = []
    for n in run.names:
        r = s["params"][n]
        sd = float(r["sd"])
        eb, et, rh = float(r.get("ess_bulk", np.nan)), float(r.get("ess_tail", np.nan)), float(r.get("r_hat", np.nan))
        b = bounds.get(n)
        prior = "–" if b is None else (f"{'log-' if b[2] == 'loguniform' else ''}U({_short(b[0])}, {_short(b[1])})")
        rows.append([
            (_plabel(n), ""),
            (_val(r["mean"], sd), "num"),
            (_num(sd, 2), "num"),
            (f"{_val(r['hdi_low'], sd)} … {_val(r['hdi_high'], sd)}", "num"),
            (_num(r.get("mcse_mean"), 2), "num"),
            (f"{eb:.0f}" if np.isfinite(eb) else "–", "num bad" if not eb >= MIN_ESS else "num"),
            (f"{et:.0f}" if np.isfinite(et) else "–", "num bad" if not et >= MIN_ESS else "num"),
            (f"{rh:.3f}" if np.isfinite(rh) else "–", "num bad" if not rh <= MAX_RHAT else "num"),
            (f"{float(r.get('tau', np.nan)):.1f}", "num"),
            (prior, "c"),
        ])
    a = run.attrs
    acc = np.asarray(a.get("acceptance", []), dtype=float)
    acc_text = (f"acceptance fraction {np.mean(acc):.2f} (ensemble mean; walkers {np.min(acc):.2f}–{np.max(acc):.2f})"
                if acc.size else "acceptance not recorded")
    n_draws = run.draws.shape[0] * run.draws.shape[1]
    cap = (f"{int(a.get('n_walkers', run.draws.shape[0]))} walkers × {int(a.get('n_steps', 0))} steps; burn-in "
           f"{int(a.get('burn', 0))} steps, thinned by {int(a.get('thin', 1))}: {n_draws} draws; {acc_text}. "
           f"HDI: highest-density interval; MCSE: Monte Carlo standard error of the mean; ESS: effective sample "
           f"size (rank-normalised, walkers as chains); τ: integrated autocorrelation time. Means and intervals "
           f"are shown to the second significant digit of the sd; values failing a check are in colour.")
    eps_note = ""
    if a.get("eps_fixed") is not None:
        eps_note = f"<p>The Eq. 15 noise level was fixed at ε = {_short(a['eps_fixed'])}.</p>"
    return ('<section id="posterior"><h2>Posterior summary</h2>'
            "<p>Posterior of the model parameters and of the Eq. 15 noise level ε under the likelihood "
            "z̃ₖ ~ N(zₖ(θ), ε² zₖ(θ)² + σ₀²), with σ₀ = "
            f"{_num(a.get('sigma0'), 3)} the variance floor.</p>" + eps_note
            + _table(head, rows, caption=cap) + "</section>")


def _section_diagnostics(diags: list[Diagnostic], run: RunRecord) -> str:
    warns = [d for d in diags if not d.ok]
    if warns:
        intro = (f"<p><b>{len(warns)} check{'s' if len(warns) > 1 else ''} failed.</b> "
                 "Read the warnings before using the numbers above.</p>")
        findings = "".join(f'<div class="finding"><b>{_esc(d.check)}</b>{_esc(d.message)}</div>' for d in warns)
    else:
        intro = "<p>Every check passed.</p>"
        findings = ('<div class="finding ok"><b>no warnings</b>The chain is long enough, the walkers mixed and '
                    "agree, and no posterior is cut by a prior bound.</div>")
    head = [("check", ""), ("result", ""), ("measured", ""), ("rule", "")]
    rows = [[(_esc(d.check), ""),
             ('<span class="status pass">pass</span>' if d.ok else '<span class="status fail">warning</span>', ""),
             (_esc(d.value), ""), (_esc(d.threshold), "")] for d in diags]
    note = f'<p class="note">{_esc(run.note)}</p>' if run.note else ""
    return ('<section id="diagnostics"><h2>Diagnostics</h2>' + intro + findings + _table(head, rows) + note
            + "</section>")


def _file_png(run: RunRecord, name: str) -> bytes | None:
    p = run.directory / name
    return p.read_bytes() if p.is_file() else None


def _section_corner(run: RunRecord) -> str:
    from .plots import PLOT_FILES, corner_plot

    png = _file_png(run, PLOT_FILES["corner"])
    made = ""
    if png is None and run.result is not None:
        png = _png_bytes(corner_plot(run.result))
        made = " (drawn for this report: the run directory has no corner.png)"
    truth = " Blue lines: the truth." if run.truth is not None else ""
    cap = ("One- and two-dimensional marginals of the kept draws; dashed lines in the histograms mark the "
           f"5 %, 50 % and 95 % quantiles.{truth}{made}")
    return '<section id="corner"><h2>Corner plot</h2>' + _figure(png, "corner plot", cap) + "</section>"


def _section_trace(run: RunRecord) -> str:
    from .plots import PLOT_FILES

    png = _file_png(run, PLOT_FILES["trace"])
    if png is not None:
        cap = ("Every walker over the whole run; the burn-in (dropped) is shaded."
               + (" Blue: the truth." if run.truth is not None else ""))
    else:
        png = _png_bytes(_draws_trace_figure(run.draws, run.names, run.truth))
        cap = ("The kept draws of every walker (the run directory has no trace.png, and posterior.nc does "
               "not hold the burn-in).")
    return '<section id="traces"><h2>Traces</h2>' + _figure(png, "trace plot", cap) + "</section>"


def _section_loop(run: RunRecord, stats: dict | None) -> str:
    from .plots import PLOT_FILES, loop_plot

    png = _file_png(run, PLOT_FILES["loop"])
    made = ""
    if png is None and run.result is not None:
        png = _png_bytes(loop_plot(run.result, prob=0.9, n_draws=N_PREDICTIVE, seed=0))
        made = " (drawn for this report: the run directory has no loop.png)"
    cap = ("Measured (x, z) as points; the posterior predictive of the measured z (model z of posterior draws "
           "plus the Eq. 15 noise and the floor) against the input model's x: median (line) and central 90 % "
           "band (shaded), branch by branch between velocity reversals."
           + (" Dashed: the noise-free truth." if run.data.z_true is not None else "") + made)
    parts = ['<section id="loop"><h2>Hysteresis loop and posterior predictive</h2>',
             _figure(png, "hysteresis loop", cap)]
    if stats is None:
        parts.append(f'<p class="note">E_z and the predictive band over time are not available: '
                     f"{_esc(run.note)}.</p></section>")
        return "".join(parts)
    items = [("E_z (Eq. 16)", f"<b>{_pct(stats['E_z'])}</b> — posterior-mean parameters, simulated z against "
                              "the measured z")]
    if "E_z_noise" in stats:
        items.append(("noise alone", f"{_pct(stats['E_z_noise'])} — the E_z a perfect model would have with noise "
                                     f"level ε = {_num(stats['eps_mean'], 3)} and the floor σ₀"))
    if "E_z_truth" in stats:
        items.append(("against the truth", f"{_pct(stats['E_z_truth'])} — the same prediction against the "
                                           "noise-free z of the synthetic data"))
    if run.estimate and run.estimate.get("E_z") is not None:
        items.append(("two-stage estimate", f"{_pct(run.estimate['E_z'])} — for comparison"))
    if "coverage" in stats:
        items.append(("predictive coverage", f"{_pc(stats['coverage'], 1)} of the {stats['n']} measured z inside the "
                                             f"90 % band ({stats['n_pred']} posterior draws)"))
    parts.append(_kv(items))
    if "lo" in stats:
        fig = _fit_figure(run.data.t, run.data.z, stats["z_mean"], stats["lo"], stats["hi"], stats["sd_mean"])
        parts.append(_figure(_png_bytes(fig), "fit over time",
                             "Top: measured z, the prediction at the posterior mean and the 90 % posterior-"
                             "predictive band against time. Bottom: residuals with the band the Eq. 15 noise "
                             "model expects (±1.645 sd at the posterior mean); residuals that stay on one side "
                             "for a long stretch point to model error rather than noise."))
    parts.append("</section>")
    return "".join(parts)


def _section_truth(run: RunRecord) -> str:
    d = run.data
    truth = run.truth
    if not d.truth:
        return ""
    if truth is None:
        return ('<section id="truth"><h2>Truth and coverage</h2>'
                f"<p>The data carry a truth for the {_esc(d.truth.get('model'))} model, not for the "
                f"{_esc(run.model.name)} model sampled here: no parameter-wise comparison.</p></section>")
    s = run.summary
    hdi = float(s.get("hdi_prob", 0.9))
    head = [("", ""), ("truth", "num"), ("mean", "num"), ("sd", "num"), ("(mean − truth)/sd", "num"),
            ("rel. error of mean", "num"), (f"in {_pc(hdi)} HDI", "c")]
    rows = []
    inside = 0
    counted = 0
    for i, n in enumerate(run.names):
        r = s["params"][n]
        tv = truth[i]
        if not np.isfinite(tv):
            rows.append([(_plabel(n), ""), ("–", "num"), (_val(r["mean"], r["sd"]), "num"), (_num(r["sd"], 2), "num"),
                         ("–", "num"), ("–", "num"), ("–", "c")])
            continue
        counted += 1
        ok = r["hdi_low"] <= tv <= r["hdi_high"]
        inside += ok
        zsc = (r["mean"] - tv) / r["sd"] if r["sd"] > 0 else np.nan
        rel = (r["mean"] - tv) / abs(tv) if tv != 0 else np.nan
        rows.append([(_plabel(n), ""), (_short(tv), "num"), (_val(r["mean"], r["sd"]), "num"),
                     (_num(r["sd"], 2), "num"), (_num(zsc, 2), "num"), (_pct(rel, 1), "num"),
                     ("yes" if ok else "no", "c" if ok else "c bad")])
    eps_note = (" The truth of ε is the Eq. 15 noise level the data were made with (on x and z; the likelihood "
                "models the noise on z)." if "eps" in run.names else "")
    return ('<section id="truth"><h2>Truth and coverage</h2>'
            f"<p><b>{inside} of {counted}</b> true values lie inside their {_pc(hdi)} highest-density interval. For a "
            f"calibrated posterior each does with probability {_pc(hdi)}; over one run the count says little "
            f"(the coordinates are correlated), so coverage is judged over many datasets.{eps_note}</p>"
            + _table(head, rows) + "</section>")


def _versions() -> list[tuple[str, str]]:
    from importlib.metadata import PackageNotFoundError, version

    out = [("Python", platform.python_version())]
    for pkg in ("bayes_bw", "numpy", "scipy", "numba", "emcee", "arviz", "matplotlib", "corner"):
        try:
            out.append((pkg, version(pkg)))
        except PackageNotFoundError:
            out.append((pkg, "not installed"))
    return out


def _section_run(run: RunRecord) -> str:
    a = run.attrs
    wall = float(a.get("wall_s", np.nan))
    setup = a.get("setup_s")
    moves = a.get("moves") or []
    prior = a.get("prior") or {}
    cons = prior.get("constraints") or []
    items = [
        ("model", _esc(f"{type(run.model).__name__} ({run.model.name}): {run.model.equations}")),
        ("seed", _esc(a.get("seed"))),
        ("start", _esc(a.get("start", "?"))),
        ("moves", _esc(", ".join(str(m) for m in moves) or "not recorded")),
        ("wall time", f"{_num(wall, 3)} s sampling" + (f" + {_num(float(setup), 2)} s set-up" if setup is not None
                                                        else "")),
        ("constraints", _esc(", ".join(cons) or "none")),
        ("stopping rule", _esc(a.get("message", ""))),
        ("sampled with", _esc(f"bayes_bw {a.get('bayes_bw_version', '?')}, arviz {a.get('arviz_version', '?')}"
                              f" on {a.get('created_at', '?')}")),
    ]
    vers = ", ".join(f"{k} {v}" for k, v in _versions())
    files = ", ".join(f"{_esc(k)} ({_size(v)})" for k, v in run.files.items() if k != REPORT_FILE)
    items += [("report made with", _esc(vers)), ("run directory", f"<code>{_esc(run.directory.resolve())}</code>"),
              ("files", files)]
    return '<section id="run"><h2>Run</h2>' + _kv(items) + "</section>"


def _glance(run: RunRecord, diags, stats) -> str:
    warns = sum(not d.ok for d in diags)
    conv = bool(run.attrs.get("converged", False))
    ez = _pct(stats["E_z"]) if stats and "E_z" in stats else "–"
    eps = run.summary["params"].get("eps")
    cells = [
        ("warnings", f'<span class="v {"warnv" if warns else "okv"}">{warns}</span>'),
        ("chain", f'<span class="v {"okv" if conv else "warnv"}">{"converged" if conv else "not converged"}</span>'),
        ("E_z, posterior mean", f'<span class="v">{ez}</span>'),
        ("draws", f'<span class="v">{run.draws.shape[0] * run.draws.shape[1]}</span>'),
    ]
    if eps is not None:
        cells.insert(3, ("noise level ε", f'<span class="v">{_val(eps["mean"], eps["sd"])}</span>'))
    return '<div class="glance">' + "".join(f'<div><span class="k">{k}</span>{v}</div>' for k, v in cells) + "</div>"


def render_report(run: RunRecord) -> str:
    """The report of a loaded run as one HTML string (see :func:`write_report`)."""
    x_model = _arviz.constant(run.idata, "x_model")
    stats = run.predictive_stats()
    diags = diagnose(run)
    name = run.data.name or "data"
    title = f"Posterior report: {name}, {run.model.name} model"
    now = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z").strip()
    body = [
        _section_data(run, x_model),
        _section_estimate(run),
        _section_summary(run),
        _section_diagnostics(diags, run),
        _section_corner(run),
        _section_trace(run),
        _section_loop(run, stats),
        _section_truth(run),
    ]
    body.append(_section_run(run))
    eq = _esc(run.model.equations)
    head = (f"<header><h1>{_esc(title)}</h1><p class=\"subtitle\">{_esc(type(run.model).__name__)}: "
            f"<span class=\"eq\">{eq}</span>"
            f"<br>{run.data.n_samples} samples · {len(run.names)} sampled coordinates · report written {_esc(now)}"
            "</p></header>")
    page = ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<meta name=\"generator\" content=\"bayes_bw {_esc(run.attrs.get('bayes_bw_version', ''))}\">\n"
            f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n<main>\n"
            + head + _glance(run, diags, stats) + "\n".join(s for s in body if s)
            + "<footer>Equation, table and section numbers refer to the paper the models come from, "
              "“Nonlinear rate-dependent stick-slip phenomena: modeling and parameter estimation” (2001). "
              "Written by bayes_bw.</footer>"
            + "\n</main>\n</body>\n</html>\n")
    # "90 %" must not break across lines: narrow no-break space before every percent sign
    page = re.sub(r"(\d) %", "\\1\u202f%", page)
    return re.sub(r"\bE_z\b", "E<sub>z</sub>", page)


_write_atomic = write_text_atomic


def write_report(run_dir, path=None, *, data=None) -> Path:
    """Write the self-contained HTML report of a run directory.

    Parameters
    ----------
    run_dir : str, Path or RunRecord
        A directory written by ``bayes-bw sample`` / ``bayes-bw fit``
        (:meth:`~bayes_bw.sampler.PosteriorResult.save`), or such a directory
        already read with :func:`load_run`.
    path : str or Path, optional
        Output file; default ``run_dir/report.html``. Written atomically (a
        temporary file in the same folder, then ``os.replace``).
    data : Dataset or path, optional
        The record the run was sampled on, for its truth and units (see
        :func:`load_run`).

    Returns
    -------
    Path
        The report.

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` or its ``posterior.nc`` does not exist.
    ValueError
        For an unreadable run, ``data`` that are not the run's record, or a
        ``path`` that is a directory.

    Notes
    -----
    Plots found in the run directory (``corner.png``, ``trace.png``,
    ``loop.png``) are embedded as they are; missing ones are drawn. E_z is
    Eq. 16, ``||z~ - z_hat|| / ||z~||``, with ``z_hat`` simulated at the
    posterior mean of the parameters on the input model the run conditioned on.

    Examples
    --------
    >>> from bayes_bw.report import write_report
    >>> write_report("run")                        # doctest: +SKIP
    PosixPath('run/report.html')
    """
    run = run_dir if isinstance(run_dir, RunRecord) else load_run(run_dir, data=data)
    out = Path(path) if path is not None else run.directory / REPORT_FILE
    if out.is_dir():
        raise ValueError(f"report path {str(out)!r} is a directory; give a file name such as report.html")
    return _write_atomic(out, render_report(run))

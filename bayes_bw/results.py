"""The results of the samplers: :class:`PosteriorResult` and the run directory it writes.

:class:`PosteriorDraws` holds the accessors every posterior result shares
(kept draws, flat samples, posterior mean, the arviz summary); the
single-record result of :func:`bayes_bw.sampler.sample` and the joint result
of :func:`bayes_bw.joint.sample_joint` both build on it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _arviz
from ._io import dumps_json, write_text_atomic
from ._staging import ensure_room, staged_directory
from ._validation import as_float
from .data import Dataset
from .likelihood import LogPosterior
from .models import HysteresisModel, Parameters

__all__ = ["PosteriorResult", "PosteriorDraws", "RUN_FILES", "HDI_PROB", "pointwise_for_storage", "LL_STEP",
           "LL_MAX_VALUES", "LL_MAX_DRAWS"]

#: Default credible mass of the intervals of the summary.
HDI_PROB = 0.9

#: The files of a run directory (:meth:`PosteriorResult.save`, ``bayes-bw fit`` and ``report``).
RUN_FILES = ("posterior.nc", "summary.json", "summary.csv", "estimate.json", "corner.png", "trace.png",
             "loop.png", "report.html")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


_write_text = write_text_atomic


class PosteriorDraws:
    """Accessors shared by the posterior results (needs ``idata``, ``names``, ``model``, ``tau``)."""

    idata: Any
    names: tuple
    model: HysteresisModel
    tau: np.ndarray

    @property
    def ndim(self) -> int:
        return len(self.names)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(self.model.param_names)

    @property
    def draws(self) -> np.ndarray:
        """Kept draws, shape (n_walkers, n_draws, ndim)."""
        return _arviz.posterior_array(self.idata, self.names)

    def flat_samples(self) -> np.ndarray:
        """Kept draws of every walker, shape (n_walkers * n_draws, ndim)."""
        d = self.draws
        return d.reshape(-1, d.shape[-1])

    def posterior_mean(self) -> Parameters:
        """Posterior mean of the model parameters."""
        return self.model.params(self.flat_samples()[:, : len(self.param_names)].mean(axis=0))

    def summary(self, hdi_prob: float = HDI_PROB):
        """arviz summary (pandas DataFrame indexed by coordinate name), with ``tau`` (steps).

        Columns ``mean, sd, hdi_low, hdi_high`` (the ``hdi_prob`` highest
        density interval), ``mcse_mean, mcse_sd, ess_bulk, ess_tail, r_hat``
        (arviz, walkers as chains) and ``tau``.
        """
        df = _arviz.summary(self.idata, self.names, hdi_prob=hdi_prob)
        df["tau"] = self.tau
        return df


@dataclass(eq=False)
class PosteriorResult(PosteriorDraws):
    """Result of :func:`bayes_bw.sampler.sample`.

    Attributes
    ----------
    idata : arviz.InferenceData
        ``posterior`` (burn-in removed, thinned; walkers as chains),
        ``sample_stats`` (``lp``, ``acceptance_rate``), ``observed_data``
        (``z``), ``constant_data`` (``t``, ``x``, ``x_model``),
        and, on request, ``log_likelihood`` (pointwise, float32 rounded to
        2^-14, on every ``attrs["log_likelihood_thin"]``-th kept draw: about
        as many draws as the smallest bulk ESS, at most about 4000; its
        ``draw`` coordinate holds their indices) and ``posterior_predictive``.
    names : tuple of str
        Sampled coordinates: the model's parameters, then the noise parameters
        (``eps`` unless fixed; ``sigma``).
    model : HysteresisModel
    log_posterior : LogPosterior
        The target, with the input model it conditioned on (a
        :class:`~bayes_bw.likelihood.Likelihood`).
    chain : ndarray, shape (n_steps, n_walkers, ndim)
        Every step, burn-in included.
    log_prob : ndarray, shape (n_steps, n_walkers)
    tau : ndarray, shape (ndim,)
        Integrated autocorrelation time (steps) of the whole chain: the run's
        tau, the one its message, summary, ``posterior.nc`` and report quote
        and the last check of the stopping rule computed (the thinning uses
        tau re-estimated on the kept part, attribute ``tau_kept`` of the
        posterior group).
    burn, thin : int
        Steps dropped at the start; thinning of the rest.
    n_steps, n_walkers : int
    acceptance : ndarray, shape (n_walkers,)
        Acceptance fraction of each walker over the whole run.
    converged : bool
        The stopping rule was met (chain longer than ``n_tau`` tau, tau settled).
    message : str
    wall_s : float
        Wall time of the sampling, seconds: the pilot run (default moves) and the chain (of this call, for
        a resumed run).
    start : ndarray, shape (n_walkers, ndim)
        Initial walker positions of the chain (of the first run of a resumed
        chain: the first step's predecessor is not stored, so this is the
        state the run began from). With the default moves, where the pilot
        ended (attribute ``pilot`` of the posterior group).
    start_source : str
        Where the walkers (of the pilot, with the default moves) started:
        ``"estimate"``, ``"point"``, ``"walkers"``, ``"prior"`` or ``"backend"``.
    estimate : object or None
        The two-stage estimate used for the start, when one was run.
    tau_history : list of (int, ndarray)
        ``(iteration, tau)`` at every check.
    seed : int or None
    data : Dataset or None
    resumed : bool
        The run continued a chain found in the HDF5 backend.
    resumed_from : int or None
        The stored chain's length (steps) when this run resumed it.
    removed_stale : list of str
        Files of an earlier run removed by the last :meth:`save`.
    likelihood : str
        Name of the likelihood sampled (:attr:`bayes_bw.likelihood.Likelihood.name`).
    """

    idata: Any
    names: tuple
    model: HysteresisModel
    log_posterior: LogPosterior
    chain: np.ndarray
    log_prob: np.ndarray
    tau: np.ndarray
    burn: int
    thin: int
    n_steps: int
    n_walkers: int
    acceptance: np.ndarray
    converged: bool
    message: str
    wall_s: float
    start: np.ndarray
    start_source: str
    estimate: Any = None
    tau_history: list = field(default_factory=list)
    seed: int | None = None
    data: Dataset | None = None
    resumed: bool = False
    resumed_from: int | None = None
    removed_stale: list = field(default_factory=list)
    likelihood: str = "conditional"

    def summary(self, hdi_prob: float = HDI_PROB):
        """Posterior summary, a pandas DataFrame indexed by coordinate name.

        Columns ``mean, sd, hdi_low, hdi_high`` (the ``hdi_prob`` highest
        density interval), ``mcse_mean, mcse_sd, ess_bulk, ess_tail, r_hat``
        (arviz, walkers as chains), ``tau`` (steps) and ``acceptance`` (mean
        acceptance fraction of the run, the same on every row).
        """
        hdi_prob = as_float("hdi_prob", hdi_prob)
        if not 0 < hdi_prob < 1:
            raise ValueError(f"hdi_prob must be in (0, 1), got {hdi_prob!r}")
        df = super().summary(hdi_prob)
        df["acceptance"] = float(np.mean(self.acceptance))
        return df

    def summary_dict(self, hdi_prob: float = HDI_PROB) -> dict:
        """The summary as a JSON-serialisable dict (the CLI's ``summary.json``)."""
        df = self.summary(hdi_prob)
        keys = ("mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "ess_tail", "r_hat", "mcse_mean", "tau")
        params = {name: {k: float(df.loc[name, k]) for k in keys} for name in self.names}
        return {
            "model": self.model.name,
            "params": params,
            "hdi_prob": hdi_prob,
            "tau": float(np.max(self.tau)),
            "tau_per_param": {n: float(t) for n, t in zip(self.names, self.tau)},
            "n_steps": int(self.n_steps),
            "n_walkers": int(self.n_walkers),
            "burn": int(self.burn),
            "thin": int(self.thin),
            "n_draws": int(self.draws.shape[0] * self.draws.shape[1]),
            "acceptance": float(np.mean(self.acceptance)),
            "converged": bool(self.converged),
            "message": self.message,
            "wall_s": float(self.wall_s),
            "sigma0": float(self.log_posterior.sigma0),
            "eps_fixed": self.log_posterior.prior.eps_fixed,
            "start": self.start_source,
            "seed": self.seed,
            "resumed_from": self.resumed_from,
            "input_model": dict(self.log_posterior.excitation.info),
            "likelihood": self.likelihood,
            "likelihood_choice": _arviz.attrs(self.idata).get("likelihood_choice"),
            "moves": _arviz.attrs(self.idata).get("moves"),
            "pilot": _arviz.attrs(self.idata).get("pilot"),
        }

    def predictive(self, n_draws: int | None = 400, seed: int | None = 0, noise: bool = True) -> np.ndarray:
        """Posterior-predictive z at the samples, shape (n_draws, N).

        Uses the stored ``posterior_predictive`` group when present, else
        simulates a seeded random subset of ``n_draws`` kept draws (all when
        None). ``noise=False`` gives the noise-free model z of the draws.
        """
        stored = _arviz.group_array(self.idata, "posterior_predictive")
        if noise and stored is not None:
            arr = stored.reshape(-1, stored.shape[-1])
            if n_draws is not None and n_draws < arr.shape[0]:
                arr = arr[np.random.default_rng(seed).choice(arr.shape[0], n_draws, replace=False)]
            return arr
        flat = self.flat_samples()
        rng = np.random.default_rng(seed)
        if n_draws is not None and n_draws < flat.shape[0]:
            flat = flat[rng.choice(flat.shape[0], n_draws, replace=False)]
        if noise:
            return self.log_posterior.predictive(flat, rng)
        return self.log_posterior.simulate(flat)

    def to_netcdf(self, path) -> Path:
        """Write the InferenceData to ``path`` atomically.

        The posterior group's attribute ``likelihood`` holds the JSON of the
        likelihood's :meth:`~bayes_bw.likelihood.Likelihood.describe`.
        """
        if self.log_posterior is not None and hasattr(self.log_posterior, "describe"):
            self.idata.posterior.attrs["likelihood"] = json.dumps(self.log_posterior.describe())
        # HDF5 cannot recover from a failed write: make sure the file fits first (arrays + 50 % + 1 MB)
        ensure_room(path, 1.5 * sum(self.idata[g].nbytes for g in self.idata.groups()) + 1e6, str(Path(path).name))
        return _arviz.to_netcdf(self.idata, path)

    def save(self, directory, *, plots: bool = True, estimate: bool = True,
             hdi_prob: float = HDI_PROB, finish=None) -> dict[str, Path]:
        """Write a run directory: ``posterior.nc``, ``summary.json``, ``summary.csv`` and the plots.

        The directory is replaced all at once (:func:`bayes_bw._staging.staged_directory`):
        every file is written into a hidden staging directory beside it, and the
        two are swapped at the end, so an error or Ctrl-C at any point leaves
        either the earlier run complete or the new one complete, never a mix.
        With ``estimate=True``, ``estimate.json`` is added when the result
        holds a two-stage estimate with a ``to_dict`` method.

        A run directory holds one run. Files of an earlier run that this one
        does not write (any of :data:`RUN_FILES`: ``estimate.json``, the
        plots, ``report.html``) are gone after the swap, so that ``bayes-bw
        report`` never shows one run's estimate beside another's posterior;
        their names are in :attr:`removed_stale`. Other files of the directory
        (an HDF5 backend, notes) are kept.

        Parameters
        ----------
        directory : str or Path
        plots, estimate : bool
        hdi_prob : float
        finish : callable, optional
            Called with the staging directory after the run files are written
            and before the swap (``bayes-bw fit`` writes ``report.html`` so);
            it may return ``name -> path`` of files it added.

        Returns
        -------
        dict
            ``name -> path`` of every file written (inside ``directory``).
        """
        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise ValueError(f"output directory {str(directory)!r} exists and is not a directory")
        with staged_directory(directory, RUN_FILES) as staged:
            try:
                out = self._write_files(staged.path, plots=plots, estimate=estimate, hdi_prob=hdi_prob)
                if finish is not None:
                    out.update(finish(staged.path) or {})
            except OSError as exc:  # name the file of the run directory, not of the staging directory
                name = Path(exc.filename).name if exc.filename else ""
                raise OSError(exc.errno, exc.strerror, str(staged.target / name) if name else None) from exc
        self.removed_stale = list(staged.stale)
        return {k: staged.target / Path(p).name for k, p in out.items()}

    def _write_files(self, directory: Path, *, plots: bool, estimate: bool, hdi_prob: float) -> dict[str, Path]:
        out = {"posterior": self.to_netcdf(directory / "posterior.nc")}
        summ = self.summary_dict(hdi_prob)
        out["summary_json"] = _write_text(directory / "summary.json", dumps_json(summ, indent=2) + "\n")
        df = self.summary(hdi_prob)
        df.index.name = "param"
        out["summary_csv"] = _write_text(directory / "summary.csv", df.to_csv(float_format="%.10g"))
        if estimate and self.estimate is not None and hasattr(self.estimate, "to_dict"):
            out["estimate"] = _write_text(directory / "estimate.json",
                                          dumps_json(self.estimate.to_dict(), indent=2, default=_json_default) + "\n")
        if plots:
            from .plots import save_plots

            out.update(save_plots(self, directory))
        return out

    def __repr__(self) -> str:
        return (f"PosteriorResult(model={self.model.name!r}, n_walkers={self.n_walkers}, n_steps={self.n_steps}, "
                f"tau={np.max(self.tau):.1f}, converged={self.converged})")


#: The stored pointwise log-likelihood is rounded to a multiple of this (2^-14, exact in float32 for
#: |value| < 1024): the importance weights of PSIS-LOO, exp(-value), change by at most 3e-5 relative,
#: and zlib compresses the zeroed low bits (canonical case: 11.1 -> 8.3 MB for 4768 x 667 values).
LL_STEP = 2.0**-14
#: At most this many pointwise values are stored (8e6: ~11 MB in posterior.nc at the 1.4 bytes per value
#: that zlib leaves of the rounded float32, 32 MB in memory): a 4000-sample sweep keeps ~2000 draws.
LL_MAX_VALUES = 8_000_000
#: ... and of at most about this many draws (4000, as many as Stan's default four chains of 1000 give PSIS-LOO):
#: with the default moves the kept draws of the canonical case have a bulk ESS of 4000-9000 (the independence
#: proposals make them nearly independent), and their 18,000-odd draws thinned to the ESS alone gave 11 MB.
LL_MAX_DRAWS = 4000


def pointwise_for_storage(lp: LogPosterior, draws: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The pointwise log-likelihood as stored: ``(values (C, D', N) float32, draw indices (D',), thin)``.

    Every ``thin``-th kept draw, ``thin`` the largest of ``floor(C D / min ESS)``
    (about the draws' smallest bulk ESS: the thinned draws carry nearly all
    the information), ``ceil(C D / LL_MAX_DRAWS)`` and ``ceil(C D N /
    LL_MAX_VALUES)`` (bounds on the stored draws and values, hence on the file
    and the memory whatever N), rounded to :data:`LL_STEP`, computed in
    batches of rows.
    """
    from .diagnostics import ess_rhat

    n_chains, n_draws = draws.shape[:2]
    ess, _ = ess_rhat(draws)
    min_ess = float(np.min(ess)) if np.all(np.isfinite(ess)) else float(n_chains * n_draws)
    thin = max(1, int(n_chains * n_draws // max(min_ess, 1.0)), math.ceil(n_chains * n_draws / LL_MAX_DRAWS),
               math.ceil(n_chains * n_draws * lp.n_samples / LL_MAX_VALUES))
    idx = np.arange(0, n_draws, thin)
    sub = draws[:, idx].reshape(-1, draws.shape[-1])
    ll = lp.log_likelihood_pointwise(sub, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        ll = (np.round(ll / np.float32(LL_STEP)) * np.float32(LL_STEP)).astype(np.float32)
    return ll.reshape(n_chains, idx.size, lp.n_samples), idx, thin

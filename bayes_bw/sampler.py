"""The posterior of theta and the noise level, sampled with emcee.

:func:`sample` explores the log-posterior of :mod:`bayes_bw.likelihood` (Eq. 15
output noise, bounded priors) with an affine-invariant ensemble sampler and
returns a :class:`PosteriorResult` holding an arviz ``InferenceData`` and the
diagnostics.

Choices, and the measurements behind them (canonical case: x0 = 1, 3 Hz,
200 Hz, 10 cycles, Section 3.4 truth, eps = 5 % on x and z; 32 walkers,
4000 steps started from the posterior, tau = integrated autocorrelation time
in steps, largest over the seven coordinates):

* **Moves**: ``DEMove`` (80 %) + ``DESnookerMove`` (20 %), the mixture with
  the most effective samples per second among those measured by
  ``benchmarks/bench_posterior.py --compare-moves`` (numbers in the README):
  its tau is about a third of that of emcee's default ``StretchMove``;
  ``KDEMove`` has a slightly lower tau at several times the cost per step.
* **Walkers**: 32 (at least ``2 ndim``). Each red--blue half-step simulates
  16 parameter sets in one compiled call: one block of 8 (the kernel's lanes)
  per core on 2 cores. Fewer walkers leave a core idle, more cost more per
  step, and the R-hat condition below needs about the same number of steps
  whatever the ensemble size.
* **Stopping rule**: the chain is checked every ``check_every`` (100) steps,
  at fixed multiples so that a resumed run checks at the same iterations as
  an uninterrupted one. It stops when it is longer than ``n_tau`` (50)
  autocorrelation times, every tau changed by less than ``tau_rtol`` (5 %)
  since the previous check, and -- on the kept draws -- the rank-normalised
  split R-hat of every coordinate is at most ``max_rhat`` (1.01) and its bulk
  ESS at least ``min_ess`` (1000); or at ``max_steps``. The R-hat condition
  binds: at 50 tau R-hat was 1.014--1.026 on four seeds (the R-hat of an
  ensemble's walkers falls like tau / chain length), and the runs end at
  70--100 tau.
* **Burn-in and thinning**: the first ``2 tau`` steps are dropped, or more
  until the last walker has reached the bulk of the posterior (its
  log-probability at the median of the second half of the chain; the
  stopping rule also asks that this happen in the first half), and the rest
  is thinned by ``tau / 2`` (tau recomputed on the kept part), giving about
  ``2 n_walkers (n_steps / tau - 2)`` stored draws; walkers are the chains
  of the InferenceData.
* **Seeding**: emcee 3.1 copies its random state from numpy's *global*
  generator when the sampler is built (and silently ignores a later
  assignment), so :func:`sample` seeds the global generator just before
  construction and restores the caller's global state afterwards. With an HDF5
  backend the random state is stored with every step and a resumed run
  continues it: an interrupted and resumed run reproduces the uninterrupted
  chain exactly.
"""

from __future__ import annotations

import hashlib
import json
import math
import signal
import sys
import threading
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import emcee
import numpy as np

from . import _arviz
from ._io import write_text_atomic
from ._validation import as_float, as_int
from .data import Dataset
from .exceptions import ConvergenceWarning
from .excitation import Excitation
from .likelihood import LogPosterior, as_dataset, default_sigma0
from .models import HysteresisModel, Parameters, get_model

__all__ = ["sample", "PosteriorResult", "default_moves", "initial_positions", "BufferedHDFBackend", "HDF5_GROUP"]

#: Name of the group emcee's HDF5 backend writes to.
HDF5_GROUP = "bayes_bw"
#: Default credible mass of the intervals of the summary.
HDI_PROB = 0.9


def default_moves():
    """The move mixture chosen by measurement (see the module notes)."""
    return [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]


# --------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------
@dataclass(eq=False)
class PosteriorResult:
    """Result of :func:`sample`.

    Attributes
    ----------
    idata : arviz.InferenceData
        ``posterior`` (burn-in removed, thinned; walkers as chains),
        ``sample_stats`` (``lp``, ``acceptance_rate``), ``observed_data``
        (``z``), ``constant_data`` (``t``, ``x``, ``x_model``),
        ``log_likelihood`` (pointwise, on the kept draws) and, on request,
        ``posterior_predictive``.
    names : tuple of str
        Sampled coordinates: the model's parameters, then ``eps`` unless fixed.
    model : HysteresisModel
    log_posterior : LogPosterior
        The target, with the input model it conditioned on.
    chain : ndarray, shape (n_steps, n_walkers, ndim)
        Every step, burn-in included.
    log_prob : ndarray, shape (n_steps, n_walkers)
    tau : ndarray, shape (ndim,)
        Integrated autocorrelation time (steps) of the kept part of the chain.
    burn, thin : int
        Steps dropped at the start; thinning of the rest.
    n_steps, n_walkers : int
    acceptance : ndarray, shape (n_walkers,)
        Acceptance fraction of each walker over the whole run.
    converged : bool
        The stopping rule was met (chain longer than ``n_tau`` tau, tau settled).
    message : str
    wall_s : float
        Wall time of the sampling, seconds (of this call, for a resumed run).
    start : ndarray, shape (n_walkers, ndim)
        Initial walker positions (of the first run of a resumed chain: the
        first step's predecessor is not stored, so this is the state the run
        began from).
    start_source : str
        ``"estimate"``, ``"point"``, ``"walkers"``, ``"prior"`` or ``"backend"``.
    estimate : object or None
        The two-stage estimate used for the start, when one was run.
    tau_history : list of (int, ndarray)
        ``(iteration, tau)`` at every check.
    seed : int or None
    data : Dataset or None
    resumed : bool
        The run continued a chain found in the HDF5 backend.
    removed_stale : list of str
        Files of an earlier run removed by the last :meth:`save`.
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
    removed_stale: list = field(default_factory=list)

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
        """Posterior summary, a pandas DataFrame indexed by coordinate name.

        Columns ``mean, sd, hdi_low, hdi_high`` (the ``hdi_prob`` highest
        density interval), ``mcse_mean, mcse_sd, ess_bulk, ess_tail, r_hat``
        (arviz, walkers as chains), ``tau`` (steps) and ``acceptance`` (mean
        acceptance fraction of the run, the same on every row).
        """
        hdi_prob = as_float("hdi_prob", hdi_prob)
        if not 0 < hdi_prob < 1:
            raise ValueError(f"hdi_prob must be in (0, 1), got {hdi_prob!r}")
        df = _arviz.summary(self.idata, self.names, hdi_prob=hdi_prob)
        df["tau"] = self.tau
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
            "input_model": dict(self.log_posterior.excitation.info),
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
        """Write the InferenceData to ``path`` atomically."""
        return _arviz.to_netcdf(self.idata, path)

    def save(self, directory, *, plots: bool = True, estimate: bool = True,
             hdi_prob: float = HDI_PROB) -> dict[str, Path]:
        """Write a run directory: ``posterior.nc``, ``summary.json``, ``summary.csv`` and the plots.

        Every file is written to a temporary name in ``directory`` and renamed
        into place, so an interrupted write never leaves a truncated file.
        With ``estimate=True``, ``estimate.json`` is added when the result
        holds a two-stage estimate with a ``to_dict`` method.

        A run directory holds one run. Files of an earlier run that this one
        does not write (any of :data:`RUN_FILES`: ``estimate.json``, the
        plots, ``report.html``) are removed once the new files are in place,
        so that ``bayes-bw report`` never shows one run's estimate beside
        another's posterior; their names are in :attr:`removed_stale`.

        Returns
        -------
        dict
            ``name -> path`` of every file written.
        """
        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise ValueError(f"output directory {str(directory)!r} exists and is not a directory")
        directory.mkdir(parents=True, exist_ok=True)
        out = {"posterior": self.to_netcdf(directory / "posterior.nc")}
        summ = self.summary_dict(hdi_prob)
        out["summary_json"] = _write_text(directory / "summary.json", json.dumps(summ, indent=2) + "\n")
        df = self.summary(hdi_prob)
        df.index.name = "param"
        out["summary_csv"] = _write_text(directory / "summary.csv", df.to_csv(float_format="%.10g"))
        if estimate and self.estimate is not None and hasattr(self.estimate, "to_dict"):
            out["estimate"] = _write_text(directory / "estimate.json",
                                          json.dumps(self.estimate.to_dict(), indent=2, default=_json_default) + "\n")
        if plots:
            from .plots import save_plots

            out.update(save_plots(self, directory))
        written = {p.name for p in out.values()}
        self.removed_stale = []
        for name in RUN_FILES:
            path = directory / name
            if name not in written and path.is_file():
                path.unlink()
                self.removed_stale.append(name)
        return out

    def __repr__(self) -> str:
        return (f"PosteriorResult(model={self.model.name!r}, n_walkers={self.n_walkers}, n_steps={self.n_steps}, "
                f"tau={np.max(self.tau):.1f}, converged={self.converged})")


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


# --------------------------------------------------------------------------
# Starting points
# --------------------------------------------------------------------------
def _noise_start(lp: LogPosterior, theta: np.ndarray) -> tuple[float, float]:
    """Moment estimate of eps at ``theta`` and its rough standard error."""
    zs = lp.simulate(theta[None, :])[0]
    if not np.all(np.isfinite(zs)):
        return 0.05, 0.01
    r2 = (lp.z - zs) ** 2 - lp.sigma0**2
    eps2 = max(float(np.sum(r2) / np.sum(zs**2)), 1e-8)
    eps = math.sqrt(eps2)
    return eps, eps / math.sqrt(2.0 * lp.n_samples)


def initial_positions(lp: LogPosterior, start, n_walkers: int, rng: np.random.Generator,
                      scale: float = 1.0) -> tuple[np.ndarray, str]:
    """Initial walker positions for :func:`sample`.

    Parameters
    ----------
    lp : LogPosterior
    start : object
        * an estimate result (attributes ``params``, ``cov``, ``converged``):
          a Gaussian ball ``N(params, scale^2 cov)`` when it converged with a
          covariance, a ball of 1 % of each value when the covariance is
          missing, prior draws when the fit failed;
        * :class:`~bayes_bw.models.Parameters`, a mapping or an array of shape
          (k,) / (ndim,): a ball of 1 % around that point;
        * an array of shape (n_walkers, ndim): these positions;
        * ``"prior"``: draws from the prior.
        ``eps`` starts at its moment estimate at the centre unless given.
    n_walkers : int
    rng : numpy.random.Generator
    scale : float
        Multiplies the ball's standard deviations.

    Returns
    -------
    positions : ndarray, shape (n_walkers, ndim)
        Every row inside the support with a finite log-posterior.
    source : str
        ``"estimate"``, ``"point"``, ``"walkers"`` or ``"prior"``.
    """
    k = len(lp.prior.param_names)
    ndim = lp.ndim
    sample_eps = lp.prior.eps_fixed is None
    lo, hi = lp.prior.low, lp.prior.high
    if isinstance(start, str):
        if start != "prior":
            raise ValueError(f"start must be an estimate, a point, walker positions or 'prior', got {start!r}")
        return _finite_prior_draws(lp, n_walkers, rng), "prior"
    if isinstance(start, np.ndarray) and start.ndim == 2:
        pos = np.asarray(start, dtype=float)
        if pos.shape != (n_walkers, ndim):
            raise ValueError(f"start positions must have shape ({n_walkers}, {ndim}) "
                             f"(n_walkers, {', '.join(lp.names)}), got {pos.shape}")
        vals = lp(pos)
        if not np.all(np.isfinite(vals)):
            bad = int(np.flatnonzero(~np.isfinite(vals))[0])
            raise ValueError(f"start position {bad} has a log-posterior of -inf (outside the prior support "
                             "or the simulation blows up)")
        return pos, "walkers"
    cov = None
    if hasattr(start, "params") and hasattr(start, "converged"):
        params = start.params
        if not start.converged or params is None:
            warnings.warn(f"the two-stage estimate did not converge ({getattr(start, 'message', '')}); "
                          "starting the walkers from prior draws", ConvergenceWarning, stacklevel=3)
            return _finite_prior_draws(lp, n_walkers, rng), "prior"
        centre = lp.model.params(params).to_array()
        cov = getattr(start, "cov", None)
        source = "estimate"
    else:
        if isinstance(start, (Parameters, Mapping)):
            centre = lp.model.params(start).to_array()
        else:
            centre = np.asarray(start, dtype=float).ravel()
            if centre.shape not in ((k,), (ndim,)):
                raise ValueError(f"start point must have {k} values ({', '.join(lp.prior.param_names)})"
                                 f"{' or ' + str(ndim) + ' with eps' if sample_eps else ''}, got {centre.shape}")
        source = "point"
    eps0 = None
    if centre.size == ndim and sample_eps:
        eps0 = float(centre[k])
        centre = centre[:k]
    if not lp.prior.in_support(np.r_[centre, [eps0 if eps0 is not None else 0.5 * (lo[-1] + hi[-1])]
                                     if sample_eps else []])[0]:
        warnings.warn("the starting point lies outside the prior support; starting the walkers from prior draws",
                      ConvergenceWarning, stacklevel=3)
        return _finite_prior_draws(lp, n_walkers, rng), "prior"
    if cov is not None:
        cov = np.asarray(cov, dtype=float)
        if cov.shape != (k, k) or not np.all(np.isfinite(cov)):
            cov = None
    if cov is not None:
        cov = 0.5 * (cov + cov.T)
        # an ill-conditioned fit can report huge variances: cap each sd at 5 % of the prior width
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        cap = 0.05 * (hi[:k] - lo[:k])
        f = np.where(sd > cap, cap / np.where(sd > 0, sd, 1.0), 1.0)
        cov = cov * np.outer(f, f)
        w, v = np.linalg.eigh(cov)
        if np.any(w <= 0):
            cov = None
        else:
            root = v * np.sqrt(w)
    if cov is None:
        root = np.diag(0.01 * np.maximum(np.abs(centre), 1e-3 * (hi[:k] - lo[:k])))
    if sample_eps:
        e_hat, e_sd = _noise_start(lp, centre)
        if eps0 is not None:
            e_hat = eps0
        e_hat = float(np.clip(e_hat, lo[k] * 1.01, hi[k] * 0.99))
    pos = np.empty((n_walkers, ndim))
    filled = 0
    for _ in range(100):
        need = n_walkers - filled
        th = centre + scale * rng.standard_normal((need, k)) @ root.T
        if sample_eps:
            ep = e_hat + scale * e_sd * rng.standard_normal(need)
            cand = np.column_stack([th, ep])
        else:
            cand = th
        cand = cand[np.isfinite(lp(cand))]
        take = min(need, cand.shape[0])
        pos[filled : filled + take] = cand[:take]
        filled += take
        if filled == n_walkers:
            return pos, source
    if filled >= 2:  # the ball is mostly outside the support: fill with jittered copies
        base = pos[:filled]
        while filled < n_walkers:
            need = n_walkers - filled
            cand = base[rng.integers(0, base.shape[0], need)]
            cand = cand * (1 + 1e-4 * rng.standard_normal(cand.shape))
            cand = cand[np.isfinite(lp(cand))]
            take = min(need, cand.shape[0])
            pos[filled : filled + take] = cand[:take]
            filled += take
        return pos, source
    warnings.warn("no finite log-posterior near the starting point; starting the walkers from prior draws",
                  ConvergenceWarning, stacklevel=3)
    return _finite_prior_draws(lp, n_walkers, rng), "prior"


def _finite_prior_draws(lp: LogPosterior, n_walkers: int, rng: np.random.Generator) -> np.ndarray:
    out = np.empty((0, lp.ndim))
    for _ in range(200):
        draw = lp.prior.sample(rng, 4 * n_walkers)
        out = np.vstack([out, draw[np.isfinite(lp(draw))]])
        if out.shape[0] >= n_walkers:
            return out[:n_walkers]
    raise ValueError("fewer than n_walkers prior draws have a finite log-posterior; narrow the priors")


# --------------------------------------------------------------------------
# Backend helpers
# --------------------------------------------------------------------------
def _problem_fingerprint(lp: LogPosterior, n_walkers: int) -> dict:
    h = hashlib.sha256()
    for arr in (lp.excitation.t, lp.excitation.x, lp.excitation.xdot, lp.z):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    return {
        "model": lp.model.name,
        "names": list(lp.names),
        "n_walkers": int(n_walkers),
        "sigma0": float(lp.sigma0),
        "variance": lp.VARIANCE,
        "prior": lp.prior.to_dict(),
        "data_sha256": h.hexdigest(),
    }


class BufferedHDFBackend(emcee.backends.HDFBackend):
    """emcee's ``HDFBackend``, writing the steps in batches.

    emcee's backend opens the file and rewrites the random state at every step,
    which costs about 4 ms per step on this kind of machine -- more than a
    compiled step of the canonical case. This subclass keeps the steps in
    memory and writes ``flush_every`` of them (with the random state after the
    last one) in one go, and before anything reads the file. The file always
    holds a consistent chain; :func:`sample` flushes at every convergence check,
    on Ctrl-C and on any error, so an interrupted run loses no completed step
    (only a hard kill loses the steps since the last flush). The file format is
    emcee's: ``emcee.backends.HDFBackend(path, name="bayes_bw")`` reads it.
    """

    def __init__(self, filename, name: str = HDF5_GROUP, flush_every: int = 100, **kwargs):
        super().__init__(filename, name=name, **kwargs)
        self.flush_every = int(flush_every)
        self._buffer: list = []

    def save_step(self, state, accepted):
        if state.blobs is not None:
            raise ValueError("BufferedHDFBackend does not store blobs")
        self._buffer.append((np.array(state.coords, dtype=float), np.array(state.log_prob, dtype=float),
                             np.array(accepted, dtype=bool), state.random_state))
        if len(self._buffer) >= self.flush_every:
            self.flush()

    def flush(self):
        """Write the buffered steps."""
        if not self._buffer:
            return
        buf, self._buffer = self._buffer, []
        n = len(buf)
        with self.open("a") as f:
            g = f[self.name]
            it = int(g.attrs["iteration"])
            if g["chain"].shape[0] < it + n:
                g["chain"].resize(it + n, axis=0)
                g["log_prob"].resize(it + n, axis=0)
            g["chain"][it : it + n] = np.stack([b[0] for b in buf])
            g["log_prob"][it : it + n] = np.stack([b[1] for b in buf])
            g["accepted"][:] += np.sum([b[2] for b in buf], axis=0)
            for i, v in enumerate(buf[-1][3]):
                g.attrs[f"random_state_{i}"] = v
            g.attrs["iteration"] = it + n

    def reset(self, nwalkers, ndim):
        self._buffer = []
        super().reset(nwalkers, ndim)

    def grow(self, ngrow, blobs):
        self.flush()
        super().grow(ngrow, blobs)

    def get_value(self, name, flat=False, thin=1, discard=0):
        self.flush()
        return super().get_value(name, flat=flat, thin=thin, discard=discard)

    @property
    def iteration(self):
        return super().iteration + len(self._buffer)

    @property
    def accepted(self):
        self.flush()
        return super().accepted

    @property
    def random_state(self):
        self.flush()
        return super().random_state


def _check_backend_path(path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"backend must be an HDF5 file ending in .h5 or .hdf5, got {str(path)!r}")
    return path


def _stored_problem(path) -> dict | None:
    """The problem description of a chain stored at ``path``, or None (no file, or no step yet)."""
    path = _check_backend_path(path)
    if not path.is_file():
        return None
    backend = emcee.backends.HDFBackend(str(path), name=HDF5_GROUP, read_only=True)
    try:
        if not backend.initialized or backend.iteration == 0:
            return None
        with backend.open() as f:
            stored = f[HDF5_GROUP].attrs.get("bayes_bw_problem")
    except (OSError, KeyError):
        raise ValueError(f"backend {str(path)!r} is not an HDF5 chain written by bayes_bw; delete it or choose "
                         "another file") from None
    return json.loads(stored) if stored is not None else {}


def _with_sigma0(lp: LogPosterior, sigma0: float) -> LogPosterior:
    return LogPosterior(lp.model, lp.excitation, lp.z, lp.prior, sigma0=sigma0, z0=lp.z0, substeps=lp.substeps)


def _eps_reference(lp: LogPosterior, start) -> float | None:
    """A rough noise level for the default floor: eps's moment estimate at the start's centre."""
    k = len(lp.prior.param_names)
    centre = None
    if isinstance(start, str):
        return None
    if isinstance(start, np.ndarray) and start.ndim == 2:
        if start.shape[1] == lp.ndim and lp.prior.eps_fixed is None:
            return float(np.median(start[:, k]))
        return None
    try:
        if hasattr(start, "params") and hasattr(start, "converged"):
            if not start.converged or start.params is None:
                return None
            centre = lp.model.params(start.params).to_array()
        elif isinstance(start, (Parameters, Mapping)):
            centre = lp.model.params(start).to_array()
        else:
            arr = np.asarray(start, dtype=float).ravel()
            if arr.size == lp.ndim and lp.prior.eps_fixed is None:
                return float(arr[k])
            centre = arr[:k] if arr.size >= k else None
    except (TypeError, ValueError):
        return None  # initial_positions reports a bad start
    if centre is None or centre.size != k:
        return None
    zs = lp.simulate(centre[None, :])[0]
    if not np.all(np.isfinite(zs)) or not np.any(zs):
        return None
    eps = math.sqrt(float(np.sum((lp.z - zs) ** 2) / np.sum(zs**2)))
    return eps if math.isfinite(eps) and eps > 0 else None


def _open_backend(path, lp: LogPosterior, n_walkers: int):
    """An emcee HDFBackend at ``path``; returns ``(backend, resumed)``."""
    path = _check_backend_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    backend = BufferedHDFBackend(str(path), name=HDF5_GROUP)
    fp = _problem_fingerprint(lp, n_walkers)
    if path.is_file() and backend.initialized and backend.iteration > 0:
        with backend.open() as f:
            stored = f[HDF5_GROUP].attrs.get("bayes_bw_problem")
        stored = json.loads(stored) if stored is not None else None
        if stored != fp:
            what = "unknown" if stored is None else ", ".join(k for k in fp if stored.get(k) != fp[k])
            raise ValueError(f"backend {str(path)!r} holds a chain of a different problem (differs in: {what}); "
                             "delete it or choose another file")
        return backend, True
    backend.reset(n_walkers, lp.ndim)
    with backend.open("a") as f:
        f[HDF5_GROUP].attrs["bayes_bw_problem"] = json.dumps(fp)
    return backend, False


# --------------------------------------------------------------------------
# Diagnostics
# --------------------------------------------------------------------------
def _tau(chain: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per coordinate of ``chain`` (steps, walkers, ndim)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(emcee.autocorr.integrated_time(chain, c=5, tol=0, quiet=True), dtype=float)


def _first_in_bulk(log_prob: np.ndarray) -> np.ndarray:
    """Per walker, the first step at which it reaches the bulk of the posterior.

    The bulk: log-probabilities at or above the median of the ensemble over
    the second half of the chain. A walker that starts far out (a start
    from a biased estimate, say) and arrives late keeps its early, far-off
    draws inside a burn-in of ``2 tau``, where they widen the posterior of
    a few coordinates without moving R-hat much (measured: one of 32 walkers
    83 kept draws late tripled the sd of c, R-hat 1.009). ``n_steps`` for a
    walker that never arrives; all zero for a chain shorter than 2 steps.
    """
    n = log_prob.shape[0]
    if n < 2:
        return np.zeros(log_prob.shape[1], dtype=int)
    reached = log_prob >= float(np.median(log_prob[n // 2:]))
    return np.where(reached.any(axis=0), np.argmax(reached, axis=0), n)


def _arrival(log_prob: np.ndarray) -> int:
    """Steps until the last walker reaches the bulk (see :func:`_first_in_bulk`)."""
    return int(np.max(_first_in_bulk(log_prob)))


def _late_walkers(log_prob: np.ndarray) -> list[int]:
    """Walkers that reach the bulk only in the second half of the chain, or never."""
    return [int(w) for w in np.flatnonzero(_first_in_bulk(log_prob) > log_prob.shape[0] // 2)]


def _kept_part(chain: np.ndarray, tau_all: np.ndarray, arrival: int = 0) -> tuple[int, np.ndarray, int]:
    """``(burn, tau, thin)``: drop ``2 tau`` steps, and at least the ``arrival`` of the
    last walker in the bulk (:func:`_arrival`); recompute tau on the rest, thin by
    ``tau / 2``. The burn-in is at most half the chain."""
    n_steps = chain.shape[0]
    if not np.all(np.isfinite(tau_all)):
        burn = n_steps // 2
    else:
        burn = int(min(n_steps // 2, max(math.ceil(2 * np.max(tau_all)), arrival)))
    tau = _tau(chain[burn:]) if n_steps - burn >= 2 else tau_all
    thin = max(1, int(np.max(tau) / 2)) if np.all(np.isfinite(tau)) else 1
    return burn, tau, thin


def _check(chain: np.ndarray, tau_prev, n_tau: float, tau_rtol: float, max_rhat, min_ess,
           log_prob: np.ndarray | None = None):
    """Convergence check at the end of ``chain``; returns ``(done, tau_all, diagnostics)``.

    With ``log_prob``, every walker must also have reached the bulk of the
    posterior (:func:`_arrival`) in the first half of the chain.
    """
    n = chain.shape[0]
    tau_all = _tau(chain)
    diag: dict = {}
    if tau_prev is None or not np.all(np.isfinite(tau_all)):
        return False, tau_all, diag
    if not (n > n_tau * np.max(tau_all) and np.all(np.abs(tau_all - tau_prev) < tau_rtol * tau_all)):
        return False, tau_all, diag
    arrival = 0 if log_prob is None else _arrival(log_prob)
    if log_prob is not None:
        diag["arrival"] = arrival
        if arrival > n // 2:
            return False, tau_all, diag
    if max_rhat is None and min_ess is None:
        return True, tau_all, diag
    burn, _, thin = _kept_part(chain, tau_all, arrival)
    ess, rh = _arviz.ess_rhat(np.transpose(chain[burn::thin], (1, 0, 2)))
    diag.update(ess_bulk=float(np.min(ess)), r_hat=float(np.max(rh)))
    ok = (max_rhat is None or np.max(rh) <= max_rhat) and (min_ess is None or np.min(ess) >= min_ess)
    return bool(ok), tau_all, diag


def _step_acceptance(chain: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Whether each walker moved at each step, shape (n_steps, n_walkers).

    A proposal equal to the current position has probability zero, so a
    changed position means an accepted proposal.
    """
    prev = np.concatenate([start[None], chain[:-1]], axis=0)
    return np.any(chain != prev, axis=2)


# --------------------------------------------------------------------------
# sample
# --------------------------------------------------------------------------
class _DeferredInterrupt:
    """Turn the first Ctrl-C (SIGINT) into a flag checked after every step.

    The step in progress is completed (and saved by a backend) and
    :func:`sample` then raises ``KeyboardInterrupt`` at a step boundary, instead
    of inside the likelihood (where emcee would print the whole ensemble). A
    second Ctrl-C interrupts at once. Only installed in the main thread.
    """

    def __init__(self):
        self.requested = False
        self._old = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def install(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)

    def restore(self):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


def _progress_bar(progress, total: int, initial: int):
    if progress is None:
        progress = bool(getattr(sys.stderr, "isatty", lambda: False)())
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc="sampling", unit="step", dynamic_ncols=True, leave=True)


def sample(data, model="present", *, priors: Mapping | None = None, constraints="physical",
           eps: float | None = None, sigma0: float | None = None, excitation: Excitation | None = None,
           z0: float = 0.0, start=None, estimate_options: Mapping | None = None, n_walkers: int = 32,
           moves=None, seed: int | None = 0, max_steps: int = 20000, check_every: int = 100,
           n_tau: float = 50.0, tau_rtol: float = 0.05, max_rhat: float | None = 1.01,
           min_ess: float | None = 1000.0, backend=None, progress: bool | None = None,
           log_likelihood: bool = True, posterior_predictive: bool = False,
           hdi_prob: float = HDI_PROB) -> PosteriorResult:
    """Sample the posterior of the model parameters and the noise level.

    Parameters
    ----------
    data : Dataset or path
        The record (``t, x, z``); a CSV path is read with :func:`bayes_bw.read_csv`.
    model : {"present", "coupled", "bw"} or HysteresisModel
    priors : mapping, optional
        ``name -> (low, high)`` overrides of the uniform priors on
        ``model.default_bounds`` (see :class:`~bayes_bw.likelihood.Prior`).
    constraints : "physical", sequence or None
        Physical constraints (default ``alpha > 0``, ``beta + gamma > 0``).
    eps : float, optional
        Fix the Eq. 15 noise level instead of sampling it (> 0).
    sigma0 : float, optional
        Variance floor of the likelihood. Default
        :func:`~bayes_bw.likelihood.default_sigma0`: 6 % of the noise sd at the
        rms of z, the noise level being the fixed ``eps`` or eps's moment
        estimate at the start's centre (0.3 % of rms z at eps = 5 %).
    excitation : Excitation, optional
        Input model. Default: that of the two-stage estimator
        (:func:`bayes_bw.estimate.input_model`: :meth:`Dataset.excitation`
        with the number of Fourier harmonics chosen by the BIC).
    z0 : float
        Initial Bouc--Wen state.
    start : optional
        Where the walkers start (see :func:`initial_positions`): an estimate
        result, a point, walker positions or ``"prior"``. Default: run
        :func:`bayes_bw.estimate.estimate` (with ``estimate_options``) and start
        in a ball around it scaled by its covariance.
    estimate_options : mapping, optional
        Keyword arguments of :func:`~bayes_bw.estimate.estimate` (e.g. ``m0``, ``n0``).
    n_walkers : int
        Ensemble size, at least ``2 ndim``.
    moves : list, optional
        emcee moves (default :func:`default_moves`).
    seed : int or None
        Seeds the start ball, emcee and the posterior predictive. None: fresh entropy.
    max_steps : int
        Cap on the chain length (steps, a resumed chain included).
    check_every : int
        Steps between convergence checks.
    n_tau : float
        The chain must be longer than ``n_tau`` autocorrelation times.
    tau_rtol : float
        ... and every tau must have changed by less than this fraction since
        the previous check.
    max_rhat : float or None
        ... and the rank-normalised split R-hat of every coordinate (walkers
        as chains, burn-in removed, thinned) must be at most this (None: no
        R-hat condition).
    min_ess : float or None
        ... and the bulk ESS of every coordinate at least this.
    backend : path, optional
        HDF5 file (``.h5``) in emcee's ``HDFBackend`` format
        (:class:`BufferedHDFBackend`: written every 100 steps, on Ctrl-C and at
        the end). If the file holds a chain of the same problem, the run
        resumes it (same random state: the result equals an uninterrupted
        run's); a chain of another problem is an error.
    progress : bool, optional
        tqdm progress bar; default on when stderr is a terminal.
    log_likelihood : bool
        Store the pointwise log-likelihood of the kept draws (for LOO).
    posterior_predictive : bool
        Store posterior-predictive draws of z (one per kept draw).
    hdi_prob : float
        Credible mass of the summary intervals stored in the attributes.

    Returns
    -------
    PosteriorResult

    Raises
    ------
    ValueError, TypeError
        Before any sampling, for non-finite data, a prior with ``low >= high``,
        ``eps <= 0``, fewer than ``2 ndim`` walkers, and other bad arguments.
    KeyboardInterrupt
        Re-raised after an interruption; with a backend, every completed step
        is on disk and calling :func:`sample` again with the same arguments
        resumes.

    Warns
    -----
    ConvergenceWarning
        When the stopping rule was not met within ``max_steps``, or the walkers
        started from the prior because the two-stage fit failed.

    Notes
    -----
    The target is :class:`~bayes_bw.likelihood.LogPosterior` (Eq. 15 with
    a variance floor). Walkers are started in a ball around the two-stage
    estimate of Section 3.3, so the burn-in is short. See the module notes for
    the move mixture, the stopping rule, burn-in and thinning, and seeding.

    Examples
    --------
    >>> from bayes_bw import synthetic, harmonic, CANONICAL_TRUTH
    >>> from bayes_bw.sampler import sample
    >>> data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    >>> res = sample(data, start=CANONICAL_TRUTH, max_steps=300, progress=False)  # doctest: +SKIP
    >>> res.summary()[["mean", "sd", "ess_bulk", "r_hat"]]                        # doctest: +SKIP
    """
    t_setup = time.perf_counter()
    model = get_model(model)
    data = as_dataset(data)
    n_walkers = as_int("n_walkers", n_walkers, minimum=1)
    max_steps = as_int("max_steps", max_steps, minimum=1)
    check_every = as_int("check_every", check_every, minimum=1)
    n_tau = as_float("n_tau", n_tau, positive=True)
    tau_rtol = as_float("tau_rtol", tau_rtol, positive=True)
    if max_rhat is not None:
        max_rhat = as_float("max_rhat", max_rhat)
        if max_rhat <= 1:
            raise ValueError(f"max_rhat must be > 1 (or None), got {max_rhat!r}")
    if min_ess is not None:
        min_ess = as_float("min_ess", min_ess, positive=True)
    hdi_prob = as_float("hdi_prob", hdi_prob)
    if not 0 < hdi_prob < 1:
        raise ValueError(f"hdi_prob must be in (0, 1), got {hdi_prob!r}")
    if seed is not None:
        seed = as_int("seed", seed, minimum=0)
    if excitation is None:
        from .input_model import input_model

        excitation = input_model(data)
    lp = LogPosterior.from_data(data, model, priors=priors, constraints=constraints, eps=eps, sigma0=sigma0,
                                excitation=excitation, z0=z0)
    ndim = lp.ndim
    if n_walkers < 2 * ndim:
        raise ValueError(f"n_walkers must be at least 2 * ndim = {2 * ndim} for {ndim} sampled coordinates "
                         f"({', '.join(lp.names)}), got {n_walkers}")
    if moves is None:
        moves = default_moves()
    ss = np.random.SeedSequence(seed)
    ss_start, ss_emcee, ss_pred = ss.spawn(3)

    stored = _stored_problem(backend) if backend is not None else None
    resumed = stored is not None
    est = None
    if resumed:
        if sigma0 is None and eps is None:  # the floor the chain was run with
            lp = _with_sigma0(lp, float(stored.get("sigma0", lp.sigma0)))
        be, _ = _open_backend(backend, lp, n_walkers)
        p0 = None
        source = "backend"
    else:
        from .estimate import estimate

        default_est = None
        if start is None:
            est = estimate(data, model=model, excitation=excitation, z0=z0, **dict(estimate_options or {}))
            start = est
            if not estimate_options:
                default_est = est
        elif hasattr(start, "params") and hasattr(start, "converged"):
            est = start
        if sigma0 is None and eps is None:
            # The floor must depend on the data only, not on where the walkers start
            # (otherwise posteriors from different starts differ in width): take the
            # noise level at the default estimate; the start's only if that fit fails.
            if default_est is None:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    default_est = estimate(data, model=model, excitation=excitation, z0=z0)
            eps_ref = _eps_reference(lp, default_est)
            if eps_ref is None:
                eps_ref = _eps_reference(lp, start)
            if eps_ref is not None:
                lp = _with_sigma0(lp, default_sigma0(lp.z, eps_ref))
        be = _open_backend(backend, lp, n_walkers)[0] if backend is not None else None
        p0, source = initial_positions(lp, start, n_walkers, np.random.default_rng(ss_start))
        if be is not None:
            with be.open("a") as f:
                f[HDF5_GROUP].attrs["bayes_bw_start"] = p0
                f[HDF5_GROUP].attrs["bayes_bw_start_source"] = source

    # emcee copies numpy's global random state when the sampler is built.
    saved = np.random.get_state()  # noqa: NPY002 -- emcee reads the legacy global generator
    try:
        np.random.seed(ss_emcee.generate_state(1, dtype=np.uint32)[0])  # noqa: NPY002
        sampler = emcee.EnsembleSampler(n_walkers, ndim, lp, moves=moves, vectorize=True, backend=be)
    finally:
        np.random.set_state(saved)  # noqa: NPY002

    it = int(sampler.iteration)
    if resumed:
        state = sampler.get_last_sample()
        with be.open() as f:
            start_pos = np.array(f[HDF5_GROUP].attrs["bayes_bw_start"])
            source = str(f[HDF5_GROUP].attrs["bayes_bw_start_source"])
    else:
        state = emcee.State(p0)
        start_pos = p0
    # The checks happen at fixed multiples of ``check_every``; for a resumed
    # chain the state of the last check is recomputed from the stored steps,
    # so that both runs take the same decisions at the same iterations.
    crit = dict(n_tau=n_tau, tau_rtol=tau_rtol, max_rhat=max_rhat, min_ess=min_ess)
    tau_prev = None
    history: list = []
    done = False
    last_check = (it // check_every) * check_every
    if resumed and last_check >= check_every:
        full = sampler.get_chain()
        prev2 = last_check - check_every
        tp2 = _tau(full[:prev2]) if prev2 >= check_every else None
        done_at_last, tau_prev, _ = _check(full[:last_check], tp2, **crit,
                                           log_prob=sampler.get_log_prob()[:last_check])
        done = done_at_last and last_check == it
    setup_s = time.perf_counter() - t_setup
    t0 = time.perf_counter()
    bar = _progress_bar(progress, max_steps, it)
    diag: dict = {}
    interrupt = _DeferredInterrupt()
    try:
        interrupt.install()
        while not done and it < max_steps:
            target = min(max_steps, (it // check_every + 1) * check_every)
            for new_state in sampler.sample(state, iterations=target - it, progress=False,
                                            skip_initial_state_check=it > 0):
                state = new_state
                if bar is not None:
                    bar.update(1)
                if interrupt.requested:
                    raise KeyboardInterrupt
            it = target
            if it % check_every == 0:
                done, tau_now, diag = _check(sampler.get_chain(), tau_prev, **crit, log_prob=sampler.get_log_prob())
                history.append((it, tau_now))
                if bar is not None:
                    bar.set_postfix_str(f"tau={np.max(tau_now):.1f} ({it / np.max(tau_now):.0f} tau)")
                tau_prev = tau_now
    finally:
        interrupt.restore()
        if be is not None:
            be.flush()
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0

    chain = sampler.get_chain()
    log_prob = sampler.get_log_prob()
    n_steps = chain.shape[0]
    tau_all = _tau(chain)
    burn, tau, thin = _kept_part(chain, tau_all, _arrival(log_prob))
    converged = bool(done)
    extra = []
    if max_rhat is not None:
        extra.append(f"R-hat <= {max_rhat:g}")
    if min_ess is not None:
        extra.append(f"ESS bulk >= {min_ess:g}")
    rule = (f"> {n_tau:g} tau, tau settled to {tau_rtol:.0%}, every walker in the bulk by half way"
            + "".join(", " + e for e in extra))
    late = _late_walkers(log_prob)
    if converged:
        message = (f"converged: {n_steps} steps = {n_steps / np.max(tau_all):.0f} tau "
                   f"(tau = {np.max(tau_all):.1f}); {rule}")
    else:
        message = (f"not converged within max_steps={max_steps}: {n_steps} steps = "
                   f"{n_steps / np.max(tau_all):.1f} tau (tau = {np.max(tau_all):.1f}); the rule is {rule}; "
                   + (f"walker(s) {', '.join(map(str, late))} did not reach the bulk of the posterior by half way "
                      "(another mode, or a start far out); " if late else "")
                   + "increase max_steps")
        warnings.warn(message, ConvergenceWarning, stacklevel=2)

    kept = chain[burn::thin]  # (D, W, ndim)
    draws = np.transpose(kept, (1, 0, 2))
    lp_draws = log_prob[burn::thin].T
    acc_step = _step_acceptance(chain, start_pos).astype(float)
    idx = np.arange(burn, n_steps, thin)
    lo_idx = np.maximum(idx - thin + 1, 0)
    csum = np.concatenate([np.zeros((1, n_walkers)), np.cumsum(acc_step, axis=0)])
    acc_draws = ((csum[idx + 1] - csum[lo_idx]) / (idx + 1 - lo_idx)[:, None]).T
    flat = draws.reshape(-1, ndim)
    ll = None
    if log_likelihood:
        ll = lp.log_likelihood_pointwise(flat).reshape(n_walkers, -1, lp.n_samples)
    pp = None
    if posterior_predictive:
        pp = lp.predictive(flat, np.random.default_rng(ss_pred)).reshape(n_walkers, -1, lp.n_samples)
    from . import __version__

    attrs = {
        "bayes_bw_version": __version__,
        "model": model.name,
        "names": list(lp.names),
        "tau": tau,
        "burn": burn,
        "thin": thin,
        "n_steps": n_steps,
        "n_walkers": n_walkers,
        "acceptance": sampler.acceptance_fraction,
        "converged": converged,
        "message": message,
        "wall_s": wall,
        "setup_s": setup_s,
        "sigma0": lp.sigma0,
        "z0": lp.z0,
        "eps_fixed": lp.prior.eps_fixed,
        "prior": lp.prior.to_dict(),
        "input_model": lp.excitation.info,
        "start": source,
        "seed": seed,
        "moves": [f"{type(m).__name__}:{w:g}" for m, w in _moves_with_weights(moves)],
        "hdi_prob": hdi_prob,
        "data_name": data.name,
    }
    idata = _arviz.build_inference_data(
        names=lp.names, draws=draws, log_prob=lp_draws, acceptance=acc_draws, z_obs=lp.z, t=data.t, x=data.x,
        x_model=lp.excitation.x, log_likelihood=ll, posterior_predictive=pp, attrs=attrs,
    )
    return PosteriorResult(
        idata=idata, names=tuple(lp.names), model=model, log_posterior=lp, chain=chain, log_prob=log_prob,
        tau=tau, burn=burn, thin=thin, n_steps=n_steps, n_walkers=n_walkers,
        acceptance=np.asarray(sampler.acceptance_fraction, dtype=float), converged=converged, message=message,
        wall_s=wall, start=np.asarray(start_pos), start_source=source, estimate=est, tau_history=history,
        seed=seed, data=data, resumed=resumed,
    )


def _moves_with_weights(moves):
    if isinstance(moves, emcee.moves.Move):
        return [(moves, 1.0)]
    out = []
    for m in moves:
        if isinstance(m, tuple):
            out.append((m[0], float(m[1])))
        else:
            out.append((m, 1.0))
    return out

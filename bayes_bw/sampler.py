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

Layout: :func:`sample` is a sequence of named steps -- validate the options,
build the log-posterior (:mod:`bayes_bw.likelihood`), choose the start (the
two-stage estimate, the variance floor, :func:`initial_positions`) or resume
the HDF5 backend (:mod:`bayes_bw._backend`), run until the stopping rule
(:mod:`bayes_bw._run`, :mod:`bayes_bw.diagnostics`), burn-in and thinning,
and the result (:mod:`bayes_bw.results`).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _arviz
from ._backend import (  # noqa: F401 -- the private names are re-exported for older imports
    HDF5_GROUP,
    BufferedHDFBackend,
    open_backend,
    read_start,
    record_start,
    stored_problem,
)
from ._backend import check_backend_path as _check_backend_path  # noqa: F401
from ._backend import open_backend as _open_backend  # noqa: F401
from ._backend import problem_fingerprint as _problem_fingerprint  # noqa: F401
from ._backend import stored_problem as _stored_problem  # noqa: F401
from ._run import DeferredInterrupt as _DeferredInterrupt  # noqa: F401
from ._run import KeptDraws, RunLog, default_moves, kept_draws, moves_with_weights, run_until_rule, seeded_ensemble
from ._run import moves_with_weights as _moves_with_weights  # noqa: F401
from ._run import progress_bar as _progress_bar  # noqa: F401
from ._validation import as_float, as_int
from .data import Dataset
from .diagnostics import StoppingRule, late_walkers
from .diagnostics import arrival as _arrival  # noqa: F401
from .diagnostics import check_convergence as _check  # noqa: F401
from .diagnostics import first_in_bulk as _first_in_bulk  # noqa: F401
from .diagnostics import integrated_time as _tau  # noqa: F401
from .diagnostics import kept_part as _kept_part  # noqa: F401
from .diagnostics import late_walkers as _late_walkers  # noqa: F401
from .diagnostics import step_acceptance as _step_acceptance  # noqa: F401
from .exceptions import ConvergenceWarning
from .excitation import Excitation
from .likelihood import LogPosterior, as_dataset, default_sigma0
from .models import HysteresisModel, Parameters, get_model
from .results import HDI_PROB, RUN_FILES, PosteriorResult, _json_default, _write_text  # noqa: F401

__all__ = ["sample", "PosteriorResult", "default_moves", "initial_positions", "BufferedHDFBackend", "HDF5_GROUP",
           "RUN_FILES"]


# --------------------------------------------------------------------------
# Starting points
# --------------------------------------------------------------------------
def _noise_start(lp: LogPosterior, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment estimates of the sampled noise parameters at ``theta`` and their rough standard errors."""
    zs = lp.simulate(theta[None, :])[0]
    k = len(lp.prior.param_names)
    if not np.all(np.isfinite(zs)):  # the prior's geometric centre
        vals = np.sqrt(lp.prior.low[k:] * lp.prior.high[k:])
        return vals, 0.2 * vals
    vals, sds = lp.noise.moment_start(lp.z[lp.first :], zs[lp.first :])
    names = lp.noise.param_names
    keep = [i for i, n in enumerate(names) if not (n == "eps" and lp.prior.eps_fixed is not None)]
    return vals[keep], sds[keep]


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
        The noise parameters start at their moment estimates at the centre unless given.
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
    if isinstance(start, str):
        if start != "prior":
            raise ValueError(f"start must be an estimate, a point, walker positions or 'prior', got {start!r}")
        return _finite_prior_draws(lp, n_walkers, rng), "prior"
    if isinstance(start, np.ndarray) and start.ndim == 2:
        return _given_walkers(lp, start, n_walkers), "walkers"
    centre, why = _start_centre(lp, start)
    if centre is not None:
        pos = _fill_ball(lp, centre, n_walkers, rng, scale)
        if pos is not None:
            return pos, centre.source
        why = "no finite log-posterior near the starting point"
    warnings.warn(f"{why}; starting the walkers from prior draws", ConvergenceWarning, stacklevel=3)
    return _finite_prior_draws(lp, n_walkers, rng), "prior"


def _given_walkers(lp: LogPosterior, start: np.ndarray, n_walkers: int) -> np.ndarray:
    """Walker positions given by the caller, checked: right shape, finite log-posterior."""
    pos = np.asarray(start, dtype=float)
    if pos.shape != (n_walkers, lp.ndim):
        raise ValueError(f"start positions must have shape ({n_walkers}, {lp.ndim}) "
                         f"(n_walkers, {', '.join(lp.names)}), got {pos.shape}")
    vals = lp(pos)
    if not np.all(np.isfinite(vals)):
        bad = int(np.flatnonzero(~np.isfinite(vals))[0])
        raise ValueError(f"start position {bad} has a log-posterior of -inf (outside the prior support "
                         "or the simulation blows up)")
    return pos


@dataclass
class _Centre:
    """Centre of the start ball: theta (k,), the noise parameters (or None: moment estimates), covariance, source."""

    theta: np.ndarray
    noise: np.ndarray | None
    cov: Any
    source: str


def _start_centre(lp: LogPosterior, start) -> tuple[_Centre | None, str]:
    """The centre of the start ball, or ``(None, why)`` when the walkers must start from the prior."""
    k = len(lp.prior.param_names)
    ndim = lp.ndim
    noise_names = lp.prior.noise_names
    lo, hi = lp.prior.low, lp.prior.high
    cov = None
    if hasattr(start, "params") and hasattr(start, "converged"):
        if not start.converged or start.params is None:
            return None, f"the two-stage estimate did not converge ({getattr(start, 'message', '')})"
        centre = lp.model.params(start.params).to_array()
        cov = getattr(start, "cov", None)
        source = "estimate"
    else:
        if isinstance(start, (Parameters, Mapping)):
            centre = lp.model.params(start).to_array()
        else:
            centre = np.asarray(start, dtype=float).ravel()
            if centre.shape not in ((k,), (ndim,)):
                with_noise = f" or {ndim} with {', '.join(noise_names)}" if noise_names else ""
                raise ValueError(f"start point must have {k} values ({', '.join(lp.prior.param_names)})"
                                 f"{with_noise}, got {centre.shape}")
        source = "point"
    noise0 = None
    if centre.size == ndim and noise_names:
        noise0 = centre[k:].copy()
        centre = centre[:k]
    probe = noise0 if noise0 is not None else np.sqrt(lo[k:] * hi[k:])
    if not lp.prior.in_support(np.r_[centre, probe])[0]:
        return None, "the starting point lies outside the prior support"
    return _Centre(centre, noise0, cov, source), ""


def _ball_root(lp: LogPosterior, centre: np.ndarray, cov) -> np.ndarray:
    """Square root of the start ball's covariance (the estimate's, capped; else 1 % of each value)."""
    k = centre.size
    lo, hi = lp.prior.low, lp.prior.high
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
        if np.all(w > 0):
            return v * np.sqrt(w)
    return np.diag(0.01 * np.maximum(np.abs(centre), 1e-3 * (hi[:k] - lo[:k])))


def _fill_ball(lp: LogPosterior, centre: _Centre, n_walkers: int, rng: np.random.Generator,
               scale: float) -> np.ndarray | None:
    """Draws of the start ball with a finite log-posterior (None when fewer than 2 in 100 tries)."""
    k = centre.theta.size
    n_noise = lp.ndim - k
    root = _ball_root(lp, centre.theta, centre.cov)
    if n_noise:
        e_hat, e_sd = _noise_start(lp, centre.theta)
        if centre.noise is not None:
            e_hat = centre.noise
        e_hat = np.clip(e_hat, lp.prior.low[k:] * 1.01, lp.prior.high[k:] * 0.99)

    def draw(need):
        th = centre.theta + scale * rng.standard_normal((need, k)) @ root.T
        if n_noise:
            return np.column_stack([th, e_hat + scale * e_sd * rng.standard_normal((need, n_noise))])
        return th

    pos = np.empty((n_walkers, lp.ndim))
    filled = 0
    for _ in range(100):
        filled = _take_finite(lp, pos, filled, draw(n_walkers - filled))
        if filled == n_walkers:
            return pos
    if filled < 2:
        return None
    base = pos[:filled]  # the ball is mostly outside the support: fill with jittered copies
    while filled < n_walkers:
        cand = base[rng.integers(0, base.shape[0], n_walkers - filled)]
        filled = _take_finite(lp, pos, filled, cand * (1 + 1e-4 * rng.standard_normal(cand.shape)))
    return pos


def _take_finite(lp: LogPosterior, pos: np.ndarray, filled: int, cand: np.ndarray) -> int:
    """Copy the candidates with a finite log-posterior into ``pos[filled:]``; the new fill count."""
    cand = cand[np.isfinite(lp(cand))]
    take = min(pos.shape[0] - filled, cand.shape[0])
    pos[filled : filled + take] = cand[:take]
    return filled + take


def _finite_prior_draws(lp: LogPosterior, n_walkers: int, rng: np.random.Generator) -> np.ndarray:
    out = np.empty((0, lp.ndim))
    for _ in range(200):
        draw = lp.prior.sample(rng, 4 * n_walkers)
        out = np.vstack([out, draw[np.isfinite(lp(draw))]])
        if out.shape[0] >= n_walkers:
            return out[:n_walkers]
    raise ValueError("fewer than n_walkers prior draws have a finite log-posterior; narrow the priors")


# --------------------------------------------------------------------------
# The variance floor
# --------------------------------------------------------------------------
def _with_sigma0(lp: LogPosterior, sigma0: float) -> LogPosterior:
    return lp.with_sigma0(sigma0)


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



# --------------------------------------------------------------------------
# The steps of sample
# --------------------------------------------------------------------------
def _validate_options(n_walkers, hdi_prob, seed, **rule) -> tuple[int, StoppingRule, float, int | None]:
    """``(n_walkers, stopping rule, hdi_prob, seed)`` checked (the error names the argument)."""
    n_walkers = as_int("n_walkers", n_walkers, minimum=1)
    rule = StoppingRule.validated(**rule)
    hdi_prob = as_float("hdi_prob", hdi_prob)
    if not 0 < hdi_prob < 1:
        raise ValueError(f"hdi_prob must be in (0, 1), got {hdi_prob!r}")
    if seed is not None:
        seed = as_int("seed", seed, minimum=0)
    return n_walkers, rule, hdi_prob, seed


def _build_log_posterior(data: Dataset, model: HysteresisModel, n_walkers: int, *, excitation, **kw) -> LogPosterior:
    """The target with the estimator's input model (default), enough walkers for its coordinates."""
    if excitation is None:
        from .input_model import input_model

        excitation = input_model(data)
    lp = LogPosterior.from_data(data, model, excitation=excitation, **kw)
    if n_walkers < 2 * lp.ndim:
        raise ValueError(f"n_walkers must be at least 2 * ndim = {2 * lp.ndim} for {lp.ndim} sampled coordinates "
                         f"({', '.join(lp.names)}), got {n_walkers}")
    return lp


@dataclass
class _Start:
    """Where the chain starts: the target (with its floor), the backend, positions and their source."""

    lp: LogPosterior
    backend: Any
    positions: np.ndarray | None  # None: continue the backend's chain
    source: str
    estimate: Any = None
    resumed: bool = False


def _resume(lp: LogPosterior, backend, stored: dict, n_walkers: int, default_floor: bool) -> _Start:
    """Continue the chain stored in ``backend`` (with the floor it was run with, unless one is given)."""
    if default_floor:
        lp = lp.with_sigma0(float(stored.get("sigma0", lp.sigma0)))
    be, _ = open_backend(backend, lp, n_walkers)
    return _Start(lp=lp, backend=be, positions=None, source="backend", resumed=True)


def _begin(lp: LogPosterior, data: Dataset, start, *, estimate_options, default_floor: bool, backend,
           n_walkers: int, seed_seq) -> _Start:
    """A new chain: the two-stage estimate (default start), the default floor, the start ball, the backend."""
    from .estimate import estimate

    est = default_est = None
    fit = dict(model=lp.model, excitation=lp.excitation, z0=lp.z0, noise=lp.noise.name)
    if start is None:
        est = start = estimate(data, **{**fit, **dict(estimate_options or {})})
        if not estimate_options:
            default_est = est
    elif hasattr(start, "params") and hasattr(start, "converged"):
        est = start
    if default_floor and lp.noise.name == "eq15":
        # The floor must depend on the data only, not on where the walkers start
        # (otherwise posteriors from different starts differ in width): take the
        # noise level at the default estimate; the start's only if that fit fails.
        if default_est is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                default_est = estimate(data, **fit)
        eps_ref = _eps_reference(lp, default_est)
        if eps_ref is None:
            eps_ref = _eps_reference(lp, start)
        if eps_ref is not None:
            lp = lp.with_sigma0(default_sigma0(lp.z, eps_ref))
    be = open_backend(backend, lp, n_walkers)[0] if backend is not None else None
    p0, source = initial_positions(lp, start, n_walkers, np.random.default_rng(seed_seq))
    if be is not None:
        record_start(be, p0, source)
    return _Start(lp=lp, backend=be, positions=p0, source=source, estimate=est)


def _initial_state(sampler, start: _Start):
    """``(emcee state, start positions, source)``; a resumed chain's come from the backend."""
    import emcee

    if start.resumed:
        positions, source = read_start(start.backend)
        return sampler.get_last_sample(), positions, source
    return emcee.State(start.positions), start.positions, start.source


def _run_attrs(lp: LogPosterior, data: Dataset, kept: KeptDraws, sampler, *, converged: bool, message: str,
               log: RunLog, setup_s: float, source: str, seed, moves, hdi_prob: float) -> dict:
    """The posterior group's attributes: what was run, how, and how it ended."""
    from ._version import __version__

    return {
        "bayes_bw_version": __version__,
        "model": lp.model.name,
        "names": list(lp.names),
        "tau": kept.tau,
        "burn": kept.burn,
        "thin": kept.thin,
        "n_steps": kept.n_steps,
        "n_walkers": int(kept.chain.shape[1]),
        "acceptance": sampler.acceptance_fraction,
        "converged": converged,
        "message": message,
        "wall_s": log.wall_s,
        "setup_s": setup_s,
        "sigma0": lp.sigma0,
        "noise": lp.noise.name,
        "z0": lp.z0,
        "warmup": lp.warmup,
        "eps_fixed": lp.prior.eps_fixed,
        "prior": lp.prior.to_dict(),
        "input_model": lp.excitation.info,
        "likelihood": lp.describe(),
        "start": source,
        "seed": seed,
        "moves": [f"{type(m).__name__}:{w:g}" for m, w in moves_with_weights(moves)],
        "hdi_prob": hdi_prob,
        "data_name": data.name,
    }


#: The stored pointwise log-likelihood is rounded to a multiple of this (2^-14, exact in float32 for
#: |value| < 1024): the importance weights of PSIS-LOO, exp(-value), change by at most 3e-5 relative,
#: and zlib compresses the zeroed low bits (canonical case: 11.1 -> 8.3 MB for 4768 x 667 values).
LL_STEP = 2.0**-14
#: At most this many pointwise values are stored (8e6: ~11 MB in posterior.nc at the 1.4 bytes per value
#: that zlib leaves of the rounded float32, 32 MB in memory): a 4000-sample sweep keeps ~2000 draws.
LL_MAX_VALUES = 8_000_000


def pointwise_for_storage(lp: LogPosterior, draws: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The pointwise log-likelihood as stored: ``(values (C, D', N) float32, draw indices (D',), thin)``.

    Every ``thin``-th kept draw, ``thin`` the larger of ``floor(C D / min ESS)``
    (about the draws' smallest bulk ESS: the thinned draws carry nearly all
    the information) and ``ceil(C D N / LL_MAX_VALUES)`` (a bound on the
    stored values, hence on the file and the memory whatever N), rounded to
    :data:`LL_STEP`, computed in batches of rows.
    """
    from .diagnostics import ess_rhat

    n_chains, n_draws = draws.shape[:2]
    ess, _ = ess_rhat(draws)
    min_ess = float(np.min(ess)) if np.all(np.isfinite(ess)) else float(n_chains * n_draws)
    thin = max(1, int(n_chains * n_draws // max(min_ess, 1.0)),
               math.ceil(n_chains * n_draws * lp.n_samples / LL_MAX_VALUES))
    idx = np.arange(0, n_draws, thin)
    sub = draws[:, idx].reshape(-1, draws.shape[-1])
    ll = lp.log_likelihood_pointwise(sub, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        ll = (np.round(ll / np.float32(LL_STEP)) * np.float32(LL_STEP)).astype(np.float32)
    return ll.reshape(n_chains, idx.size, lp.n_samples), idx, thin


def _build_result(lp: LogPosterior, data: Dataset, start: _Start, sampler, kept: KeptDraws, log: RunLog, *,
                  start_pos, source: str, message: str, seed, pred_seq, log_likelihood: bool,
                  posterior_predictive: bool, attrs: dict) -> PosteriorResult:
    """The InferenceData (with the pointwise log-likelihood and predictive on request) and the result."""
    n_walkers = kept.chain.shape[1]
    ll = pp = ll_draws = None
    if log_likelihood:
        ll, ll_draws, ll_thin = pointwise_for_storage(lp, kept.draws)
        attrs = {**attrs, "log_likelihood_thin": ll_thin, "log_likelihood_step": LL_STEP}
    if posterior_predictive:
        pp = lp.predictive(kept.flat, np.random.default_rng(pred_seq)).reshape(n_walkers, -1, lp.n_samples)
    idata = _arviz.build_inference_data(
        names=lp.names, draws=kept.draws, log_prob=kept.lp_draws, acceptance=kept.acceptance(start_pos),
        z_obs=lp.z, t=data.t, x=data.x, x_model=lp.excitation.x, log_likelihood=ll, posterior_predictive=pp,
        attrs=attrs, log_likelihood_draws=ll_draws,
    )
    return PosteriorResult(
        idata=idata, names=tuple(lp.names), model=lp.model, log_posterior=lp, chain=kept.chain,
        log_prob=kept.log_prob, tau=kept.tau, burn=kept.burn, thin=kept.thin, n_steps=kept.n_steps,
        n_walkers=n_walkers, acceptance=np.asarray(sampler.acceptance_fraction, dtype=float),
        converged=log.done, message=message, wall_s=log.wall_s, start=np.asarray(start_pos),
        start_source=source, estimate=start.estimate, tau_history=log.history, seed=seed, data=data,
        resumed=start.resumed, likelihood=lp.name,
    )


# --------------------------------------------------------------------------
# sample
# --------------------------------------------------------------------------
def sample(data, model="present", *, priors: Mapping | None = None, constraints="physical",
           eps: float | None = None, sigma0: float | None = None, excitation: Excitation | None = None,
           z0: float = 0.0, start=None, estimate_options: Mapping | None = None, n_walkers: int = 32,
           moves=None, seed: int | None = 0, max_steps: int = 20000, check_every: int = 100,
           n_tau: float = 50.0, tau_rtol: float = 0.05, max_rhat: float | None = 1.01,
           min_ess: float | None = 1000.0, backend=None, progress: bool | None = None,
           log_likelihood: bool = False, posterior_predictive: bool = False,
           hdi_prob: float = HDI_PROB, noise="eq15", warmup: float = 0.0) -> PosteriorResult:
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
        Fix the noise level eps (> 0) of ``"eq15"`` or ``"mixed"`` instead of sampling it.
    noise : {"eq15", "additive", "mixed"} or NoiseModel
        The noise model (:mod:`bayes_bw.likelihood.noise`): Eq. 15's relative
        noise with a variance floor (default, the paper's), additive noise of
        constant sd ``sigma``, or both (``eps^2 z^2 + sigma^2``). The noise
        parameters are sampled (log-uniform priors, sigma's scaled by the rms
        of z); the two-stage start uses the matching stage-3 weights. Choose
        by the residuals against |z| (the report plots them).
    sigma0 : float, optional
        Variance floor of the likelihood. Default
        :func:`~bayes_bw.likelihood.default_sigma0`: 6 % of the noise sd at the
        rms of z, the noise level being the fixed ``eps`` or eps's moment
        estimate at the start's centre (0.3 % of rms z at eps = 5 %).
    excitation : Excitation, optional
        Input model. Default: that of the two-stage estimator
        (:func:`bayes_bw.input_model.input_model`: :meth:`Dataset.excitation`
        with the number of Fourier harmonics chosen by the BIC).
    z0 : float
        Initial Bouc--Wen state.
    warmup : float
        Seconds at the start of the record simulated from ``z0`` but left out
        of the likelihood (default 0), for a record whose initial hysteretic
        state is unknown. The simulated state forgets ``z0`` geometrically:
        on the canonical case the gap between two initial states shrinks about
        24-fold per cycle (2e-6 of rms z after four cycles).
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
        Store the pointwise log-likelihood of the kept draws (for LOO; float32,
        computed in batches). Off by default: it is most of ``posterior.nc``
        (N values per draw); :func:`bayes_bw.compare.compare_models` asks for it.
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
    model, data = get_model(model), as_dataset(data)
    n_walkers, rule, hdi_prob, seed = _validate_options(
        n_walkers, hdi_prob, seed, max_steps=max_steps, check_every=check_every, n_tau=n_tau, tau_rtol=tau_rtol,
        max_rhat=max_rhat, min_ess=min_ess)
    lp = _build_log_posterior(data, model, n_walkers, priors=priors, constraints=constraints, eps=eps,
                              sigma0=sigma0, excitation=excitation, z0=z0, noise=noise, warmup=warmup)
    moves = default_moves() if moves is None else moves
    ss_start, ss_emcee, ss_pred = np.random.SeedSequence(seed).spawn(3)
    default_floor = sigma0 is None and eps is None
    stored = stored_problem(backend) if backend is not None else None
    if stored is not None:
        begun = _resume(lp, backend, stored, n_walkers, default_floor)
    else:
        begun = _begin(lp, data, start, estimate_options=estimate_options, default_floor=default_floor,
                       backend=backend, n_walkers=n_walkers, seed_seq=ss_start)
    lp = begun.lp
    sampler = seeded_ensemble(n_walkers, lp, moves, ss_emcee, backend=begun.backend)
    state, start_pos, source = _initial_state(sampler, begun)
    done, tau_prev = rule.state_at(sampler.get_chain(), sampler.get_log_prob()) if begun.resumed else (False, None)
    setup_s = time.perf_counter() - t_setup
    log = run_until_rule(sampler, state, rule, done=done, tau_prev=tau_prev, progress=progress,
                         backend=begun.backend)
    kept = kept_draws(sampler)
    message = rule.message(log.done, kept.n_steps, kept.tau_all, late_walkers(kept.log_prob))
    if not log.done:
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
    attrs = _run_attrs(lp, data, kept, sampler, converged=log.done, message=message, log=log, setup_s=setup_s,
                       source=source, seed=seed, moves=moves, hdi_prob=hdi_prob)
    return _build_result(lp, data, begun, sampler, kept, log, start_pos=start_pos, source=source, message=message,
                         seed=seed, pred_seq=ss_pred, log_likelihood=log_likelihood,
                         posterior_predictive=posterior_predictive, attrs=attrs)

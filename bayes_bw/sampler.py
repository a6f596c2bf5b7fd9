"""The posterior of theta and the noise level, sampled with emcee.

:func:`sample` explores the log-posterior of :mod:`bayes_bw.likelihood` (Eq. 15
output noise, bounded priors) with an affine-invariant ensemble sampler and
returns a :class:`PosteriorResult` holding an arviz ``InferenceData`` and the
diagnostics.

Size: :func:`sample` is about 225 lines, of which about 180 are its numpydoc
docstring (some 25 keyword arguments, each with its default and its effect);
its body is some 45 lines of named steps, the functions of this module. The
module is about 820 lines for the same reason (with these notes, about 250
lines of documentation); the pointwise log-likelihood's storage lives in
:mod:`bayes_bw.results`.

Choices, and the measurements behind them (canonical case: x0 = 1, 3 Hz,
200 Hz, 10 cycles, Section 3.4 truth, eps = 5 % on x and z; 32 walkers,
4000 steps started from the posterior, tau = integrated autocorrelation time
in steps, largest over the seven coordinates):

* **Pilot and independence move** (default, ``moves="auto"``): 200 steps
  of the ensemble moves below from the start; a multivariate t (10 degrees
  of freedom, the covariance of the pilot's second half) judged by
  Pareto-smoothed importance sampling; when it fits, 80 % of the chain's
  steps propose from it independently of the walker (Metropolis--Hastings
  with the density ratio), the rest are the ensemble moves
  (:mod:`bayes_bw._independence`). On the canonical case tau fell from 28
  to 4-5 and the sampling (pilot included) from 3.4-5.6 s to about 0.5-1 s
  (README, "Sampler"). Where the t does not fit (a curved ridge, a start
  far out), the ensemble moves run alone, as with ``moves="ensemble"``.
* **Ensemble moves**: ``DEMove`` (80 %) + ``DESnookerMove`` (20 %), the mixture with
  the most effective samples per second among those measured by
  ``benchmarks/bench_posterior.py --compare-moves`` (numbers in the README):
  its tau is about a third of that of emcee's default ``StretchMove``;
  ``KDEMove`` has a slightly lower tau at several times the cost per step.
  The snooker is ter Braak & Vrugt's (:class:`bayes_bw._run.DESnookerMove`):
  emcee 3.1.6's own class, used until then, contracted the ensemble
  (posterior sds 6-13 % too small on the Table 6 records, variances 0.82 of
  the true ones on a 7-d Gaussian); the tau figures above and in the README
  were measured with it (on that Gaussian the corrected mixture's tau is
  25 steps against 23).
* **Coordinates**: the walkers move in the sampling coordinates of
  :mod:`bayes_bw.likelihood.coordinates` (default ``"scale-free"``: log of the
  damping force at the rms velocity, log alpha, dimensionless beta and gamma,
  log eps), the prior of the paper's parameters with its exact log-Jacobian;
  results are mapped back. Tau, burn-in and thinning are those of the
  sampling coordinates. On the Table 6 set at 3 Hz tau fell from 370 to 26.
* **Walkers**: 32 (at least ``2 ndim``). Each red--blue half-step simulates
  16 parameter sets: one SIMD block of 16 rows, one thread's work (two
  blocks of 8 on 2 threads were 5 % faster at best, an 8-row block costing
  1.5 times more per row). More walkers cost more per step, and the R-hat
  condition below needs about the same number of steps whatever the
  ensemble size.
* **Steps in compiled blocks**: with the ensemble moves alone (the pilot,
  ``moves="ensemble"``, a chain whose t did not fit) and a compiled
  log-density, the steps up to the next check run as one compiled loop
  (:mod:`bayes_bw._run`, "compiled blocks of steps"): the random numbers are
  drawn first by emcee's calls in emcee's order, then the DE half-steps --
  proposal, log-density, accept/reject -- run without returning to Python,
  and the snooker proposals compiled as well (where the compiled dot is
  numpy's, checked at run time), their ``log`` in numpy. The chain is the
  step-by-step loop's bit for bit (emcee's ``EnsembleSampler`` with emcee's
  ``DEMove`` and the corrected snooker); most of the Python per half-step is gone (sampling
  CPU time of the canonical case 0.79-0.87 of the step-by-step loop's,
  ``benchmarks/results/bench_posterior_blocks.txt``). The kernel is still
  called through its parallel region, whose one block runs while the calling
  thread waits: on the calling thread alone the CPU time was the same and
  the wall time 2-3 times longer on the busy 2 cores (load average 30-50: a
  process that never sleeps gets a smaller share of busy cores).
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

* **Likelihood** (``likelihood=``): conditional on the input model, or
  errors-in-variables (:class:`~bayes_bw.likelihood.eiv_target.EIVPosterior`,
  the input latent), chosen by
  :func:`~bayes_bw.likelihood.selection.choose_likelihood`; both run through
  the same steps below. An errors-in-variables chain starts in the ball
  ``N(maximum, cov / 4)`` around the filter's maximum (Powell from the
  two-stage estimate) with its Laplace covariance, so that its burn-in is as
  short as the conditional chain's; its filter settings (``q``, the floors)
  are stored with the backend and reused on resume.

Layout: :func:`sample` is a sequence of named steps -- validate the options,
build the log-posterior (:mod:`bayes_bw.likelihood`) and choose the likelihood, choose the start (the
two-stage estimate, the variance floor, :func:`initial_positions`) or resume
the HDF5 backend (:mod:`bayes_bw._backend`), run until the stopping rule
(:mod:`bayes_bw._run`, :mod:`bayes_bw.diagnostics`), burn-in and thinning,
and the result (:mod:`bayes_bw.results`).
"""

from __future__ import annotations

import dataclasses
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
    read_pilot,
    read_seed,
    read_start,
    record_pilot,
    record_start,
    stored_problem,
)
from ._backend import check_backend_path as _check_backend_path  # noqa: F401
from ._backend import open_backend as _open_backend  # noqa: F401
from ._backend import problem_fingerprint as _problem_fingerprint  # noqa: F401
from ._backend import stored_problem as _stored_problem  # noqa: F401
from ._run import DeferredInterrupt as _DeferredInterrupt  # noqa: F401
from ._run import (
    KeptDraws,
    RunLog,
    default_moves,
    in_parameters,
    kept_draws,
    moves_with_weights,
    run_until_rule,
    seeded_ensemble,
)
from ._run import moves_with_weights as _moves_with_weights  # noqa: F401
from ._run import progress_bar as _progress_bar  # noqa: F401
from ._validation import MAX_SEED, as_float, as_int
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
from .likelihood import (
    DEFAULT_CONSTRAINTS,
    Coordinates,
    LogPosterior,
    SampledTarget,
    as_dataset,
    default_coordinates,
    default_sigma0,
)
from .likelihood.eiv_target import EIVPosterior
from .likelihood.selection import LikelihoodChoice, check_likelihood, choose_likelihood
from .models import HysteresisModel, Parameters, get_model
from .results import (  # noqa: F401  # noqa: F401 -- stored with the result
    HDI_PROB,
    LL_MAX_DRAWS,
    LL_MAX_VALUES,
    LL_STEP,
    RUN_FILES,
    PosteriorResult,
    _json_default,
    _write_text,
    pointwise_for_storage,
)

__all__ = ["sample", "PosteriorResult", "default_moves", "initial_positions", "BufferedHDFBackend", "HDF5_GROUP",
           "RUN_FILES"]


from ._start import (  # noqa: F401
    EIVEstimate,
    _Centre,
    _fill_ball,
    _finite_prior_draws,
    _noise_start,
    _start_centre,
    initial_positions,
)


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
        seed = as_int("seed", seed, minimum=0, maximum=MAX_SEED - 1)
    return n_walkers, rule, hdi_prob, seed


def _check_truth(data: Dataset, model: HysteresisModel) -> None:
    """The truth recorded with the data must be usable (the plots and the report read it after sampling)."""
    truth = data.truth
    if not truth:
        return
    expected = "expected {'model': NAME, 'params': {NAME: number, ...}, 'eps': number >= 0}"
    try:
        if not isinstance(truth, Mapping):
            raise TypeError(f"not an object but {type(truth).__name__}")
        if not isinstance(truth.get("model"), str) or not isinstance(truth.get("params"), Mapping):
            raise TypeError("'model' must be a model name and 'params' an object")
        get_model(truth["model"])
        p = data.true_params(model)
        if p is not None and not np.all(np.isfinite(p.to_array())):
            raise ValueError(f"params {p.to_dict()} are not all finite")
        e = truth.get("eps")
        if e is not None and not (isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e)
                                  and e >= 0):
            raise ValueError(f"eps is {e!r}")
    except (KeyError, TypeError, ValueError) as err:
        where = f" of {data.name!r}" if data.name else ""
        raise ValueError(f"the truth recorded with the data{where} (sidecar field 'truth') is not usable: "
                         f"{err}; {expected}") from None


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
    positions: np.ndarray | None  # None: continue the backend's chain (in the paper's parameters)
    source: str
    estimate: Any = None
    resumed: bool = False
    resumed_from: int | None = None  # the stored chain's length when this run resumed it
    seed: Any = "given"  # the chain's seed: "given" (this call's) or the stored one of a resumed chain
    note: str = ""  # why the walkers started from the prior (the violated bound or constraint), if they did
    eiv_start: dict = dataclasses.field(default_factory=dict)  # the errors-in-variables maximum, when used
    sampling_positions: np.ndarray | None = None  # the positions in sampling coordinates, when known exactly


def _check_stored_likelihood(stored: dict, choice: LikelihoodChoice, backend) -> None:
    """A stored chain is continued only under the likelihood it was run with."""
    had = stored.get("likelihood", "conditional")  # chains stored before the choice existed are conditional
    if had != choice.name:
        raise ValueError(f"backend {str(backend)!r} holds a chain of the {had} likelihood, but this run uses the "
                         f"{choice.name} likelihood ({choice.line()}); pass likelihood={had!r} to resume it, "
                         "or choose another backend file")


def _resume(lp: LogPosterior, backend, stored: dict, n_walkers: int, default_floor: bool, coordinates,
            data: Dataset | None = None, choice: LikelihoodChoice | None = None) -> _Start:
    """Continue the chain stored in ``backend`` (with the floor it was run with, unless one is given)."""
    if default_floor:
        lp = lp.with_sigma0(float(stored.get("sigma0", lp.sigma0)))
    if choice is not None and choice.name == "eiv":  # the same filter: the stored q, floors and q's origin
        q_info = stored.get("q_info") if isinstance(stored.get("q_info"), dict) else {}
        at = q_info.get("at")
        if at is None or "q" not in stored or "sigma0_x" not in stored:
            raise ValueError(f"backend {str(backend)!r} holds an errors-in-variables chain without its filter "
                             "settings (q, sigma0_x); delete it or choose another file")
        lp = EIVPosterior.build(lp, data, start=np.asarray(at, dtype=float), q=float(stored["q"]), q_info=q_info,
                                sigma0_x=float(stored["sigma0_x"]))
    be, _ = open_backend(backend, SampledTarget(lp, _coordinates_of(lp, coordinates)), n_walkers)
    seed = read_seed(be)
    return _Start(lp=lp, backend=be, positions=None, source="backend", resumed=True,
                  resumed_from=int(be.iteration), seed="given" if seed == "unknown" else seed)


def two_stage_and_floor(lp: LogPosterior, data: Dataset, start, *, estimate_options=None,
                        default_floor: bool = True) -> tuple[LogPosterior, Any, Any, float | None]:
    """``(lp with its floor, start, two-stage estimate or None, eps_ref)`` of a new chain.

    The two-stage estimate is computed when ``start`` is None (and is then the
    start); with ``default_floor`` the floor of z follows the noise level at the
    default two-stage estimate (the start's only if that fit fails), so that it
    depends on the data only. ``eps_ref`` is that noise level (or the fixed eps).
    Shared by :func:`sample` and :func:`bayes_bw.eiv_posterior.eiv_estimate`.
    """
    from .estimate import estimate

    est = default_est = None
    fit = dict(model=lp.model, excitation=lp.excitation, z0=lp.z0, noise=lp.noise.name)
    if lp.prior.scaled:  # the estimator's box follows the record's units like the prior's (its outer box)
        fit["bounds"] = estimate_bounds(lp.prior)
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
    else:
        eps_ref = lp.prior.eps_fixed
    return lp, start, est, eps_ref


def _begin(lp: LogPosterior, data: Dataset, start, *, estimate_options, default_floor: bool, backend,
           n_walkers: int, seed_seq, coordinates, seed=None, choice: LikelihoodChoice | None = None) -> _Start:
    """A new chain: the two-stage estimate (default start), the default floor, the start ball, the backend."""
    lp, start, est, eps_ref = two_stage_and_floor(lp, data, start, estimate_options=estimate_options,
                                                  default_floor=default_floor)
    if choice is not None and choice.name == "eiv":
        return _begin_eiv(lp, data, start, est, eps_ref, backend=backend, n_walkers=n_walkers, seed_seq=seed_seq,
                          coordinates=coordinates, seed=seed)
    target = SampledTarget(lp, _coordinates_of(lp, coordinates))
    be = open_backend(backend, target, n_walkers)[0] if backend is not None else None
    p0, source = initial_positions(lp, start, n_walkers, np.random.default_rng(seed_seq),
                                   coordinates=target.coordinates)
    if be is not None:
        record_start(be, target.to_sampling(p0), source, seed)
    note = _start_centre(lp, start)[1] if source == "prior" and not isinstance(start, (str, np.ndarray)) else ""
    return _Start(lp=lp, backend=be, positions=p0, source=source, estimate=est, note=note)


def _begin_eiv(lp: LogPosterior, data: Dataset, start, est, eps_ref, *, backend, n_walkers: int, seed_seq,
               coordinates, seed) -> _Start:
    """A new errors-in-variables chain: the filter (q by maximum marginal likelihood at the two-stage
    estimate), then its maximum and the Laplace ball (:func:`bayes_bw._start.eiv_start`)."""
    from ._start import eiv_start

    ref = est if est is not None else start
    if isinstance(ref, EIVEstimate):  # the filter is fitted at the estimate's own two-stage start
        ref = ref.two_stage
    if ref is None or isinstance(ref, str) or (isinstance(ref, np.ndarray) and ref.ndim == 2):
        raise ValueError("likelihood='eiv' fits the filter's q at a starting estimate: give start=None (the "
                         "two-stage estimate), an estimate result or a point, not walker positions or 'prior'")
    if hasattr(ref, "converged") and (not ref.converged or ref.params is None):
        raise ValueError(f"likelihood='eiv': the two-stage estimate did not converge ({ref.message}); give a "
                         "starting point (start=)")
    if isinstance(ref, Parameters):
        ref = ref.to_dict()
    elp = EIVPosterior.build(lp, data, start=ref, eps_ref=eps_ref)
    target = SampledTarget(elp, _coordinates_of(elp, coordinates))
    be = open_backend(backend, target, n_walkers)[0] if backend is not None else None
    p0, source, info = eiv_start(elp, start, est, n_walkers, np.random.default_rng(seed_seq),
                                 coordinates=target.coordinates)
    if be is not None:
        record_start(be, target.to_sampling(p0), source, seed)
    return _Start(lp=elp, backend=be, positions=p0, source=source, estimate=est, eiv_start=info)


def estimate_bounds(prior) -> dict:
    """The two-stage estimator's box for a prior: the outer box of its support (``prior.low``, ``prior.high``)."""
    lo, hi = prior.low, prior.high
    return {name: (float(lo[i]), float(hi[i])) for i, name in enumerate(prior.param_names)}


def _coordinates_of(lp: LogPosterior, coordinates) -> Coordinates:
    """The sampling coordinates of ``lp``: a name of :data:`~bayes_bw.likelihood.COORDINATE_CHOICES` or given."""
    if isinstance(coordinates, Coordinates):
        if tuple(coordinates.params) != tuple(lp.names):
            raise ValueError(f"coordinates are for {coordinates.params}, the sampled coordinates are {lp.names}")
        return coordinates
    if not isinstance(coordinates, str):
        raise TypeError(f"coordinates must be a name or a Coordinates, got {type(coordinates).__name__}")
    return default_coordinates(lp.prior, lp.data_scale, kind=coordinates)


#: The ``moves`` that are names: the pilot's mixture (default) or the ensemble moves alone.
MOVE_CHOICES = ("auto", "ensemble")


def check_moves(moves) -> None:
    """``ValueError`` for a ``moves`` name that is not one of :data:`MOVE_CHOICES`."""
    if isinstance(moves, str) and moves not in MOVE_CHOICES:
        raise ValueError(f"moves must be one of {', '.join(map(repr, MOVE_CHOICES))}, emcee moves or None, "
                         f"got {moves!r}")


def default_pilot(target, u0: np.ndarray, seed_seq: np.random.SeedSequence):
    """The pilot of the default moves (:func:`bayes_bw._independence.run_pilot`) from walkers ``u0`` (sampling
    coordinates): the ensemble moves, then the judgement of the t, each on its own part of ``seed_seq``."""
    from ._independence import run_pilot

    ss_run, ss_judge = seed_seq.spawn(2)
    return run_pilot(seeded_ensemble(u0.shape[0], target, default_moves(), ss_run), u0, ss_judge)


def _chain_moves(moves, start: _Start, target: SampledTarget, seed_seq, seed):
    """``(moves, pilot)`` of the chain: the caller's moves (pilot None), the ensemble moves alone, or
    (``"auto"``, default) the pilot's mixture -- run here for a new chain (which then starts where the pilot
    ended), read from the backend for a resumed one (a chain stored without a pilot ran the ensemble moves)."""
    from ._independence import Pilot

    if moves is None:
        moves = "auto"
    if not isinstance(moves, str):
        return moves, None
    if moves == "ensemble":
        return default_moves(), None
    if start.resumed:
        stored = read_pilot(start.backend)
        if stored is None:
            return default_moves(), None
        pilot = Pilot.from_dict(stored, target.ndim, what=f"backend {start.backend.filename!r}: the stored pilot")
        return pilot.moves(default_moves()), pilot
    pilot = default_pilot(target, target.to_sampling(start.positions), seed_seq)
    start.positions = target.from_sampling(pilot.positions)
    start.sampling_positions = pilot.positions
    if start.backend is not None:
        record_start(start.backend, pilot.positions, start.source, seed)
        record_pilot(start.backend, pilot.to_dict())
    return pilot.moves(default_moves()), pilot


def _initial_state(sampler, start: _Start, target: SampledTarget):
    """``(emcee state, start positions in sampling coordinates, source)``; a resumed chain's come from the backend."""
    import emcee

    if start.resumed:
        positions, source = read_start(start.backend)
        return sampler.get_last_sample(), positions, source
    u0 = start.sampling_positions if start.sampling_positions is not None else target.to_sampling(start.positions)
    return emcee.State(u0), u0, start.source


def _earlier_checks(chain: np.ndarray, rule: StoppingRule, upto: int) -> list:
    """``(iteration, tau)`` of the checks a resumed chain passed before this run (recomputed from its steps)."""
    from .diagnostics import integrated_time

    return [(k, integrated_time(chain[:k])) for k in range(rule.check_every, upto + 1, rule.check_every)]


def _run_attrs(lp: LogPosterior, data: Dataset, kept: KeptDraws, sampler, *, converged: bool, message: str,
               log: RunLog, setup_s: float, source: str, seed, moves, hdi_prob: float,
               coordinates: Coordinates, note: str = "", resumed_from: int | None = None,
               choice: LikelihoodChoice | None = None, eiv_start: dict | None = None) -> dict:
    """The posterior group's attributes: what was run, how, and how it ended."""
    from ._version import __version__

    return {
        "bayes_bw_version": __version__,
        "model": lp.model.name,
        "names": list(lp.names),
        "sampling_names": list(coordinates.names),
        "coordinates": coordinates.to_dict(),
        "tau": kept.tau,
        "tau_kept": kept.tau_kept,
        "tau_history_step": [int(it) for it, _ in log.history],
        "tau_history": [[float(v) if np.isfinite(v) else None for v in t] for _, t in log.history],
        "resumed_from": resumed_from,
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
        "prior": lp.prior.to_dict(at=np.median(kept.flat, axis=0)),
        "input_model": lp.excitation.info,
        "likelihood": lp.describe(),
        "start": source,
        "start_note": note,
        "constraints": lp.prior.constraint_label,
        "seed": seed,
        "moves": [f"{type(m).__name__}:{w:g}" for m, w in moves_with_weights(moves)],
        "hdi_prob": hdi_prob,
        "data_name": data.name,
        "likelihood_choice": choice.to_dict() if choice is not None else None,
        **_eiv_attrs(lp, kept, eiv_start),
    }


def _eiv_attrs(lp, kept: KeptDraws, eiv_start: dict | None) -> dict:
    """An errors-in-variables run's filter settings, its start and the x- and z-innovations at the posterior mean."""
    if not isinstance(lp, EIVPosterior):
        return {}
    mean = np.mean(kept.flat, axis=0)
    return {"eiv": {"q": lp.filter.q, "q_info": lp.filter.q_info, "sigma0_x": lp.filter.sigma0_x,
                    "start": eiv_start or {}},
            "innovations": {**lp.innovation_stats(mean), "at": "posterior mean"}}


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
        resumed=start.resumed, resumed_from=start.resumed_from, likelihood=lp.name,
    )


# --------------------------------------------------------------------------
# sample
# --------------------------------------------------------------------------
def sample(data, model="present", *, priors: Mapping | None = None, constraints=DEFAULT_CONSTRAINTS,
           eps: float | None = None, sigma0: float | None = None, excitation: Excitation | None = None,
           z0: float = 0.0, start=None, estimate_options: Mapping | None = None, n_walkers: int = 32,
           moves=None, seed: int | None = 0, max_steps: int = 20000, check_every: int = 100,
           n_tau: float = 50.0, tau_rtol: float = 0.05, max_rhat: float | None = 1.01,
           min_ess: float | None = 1000.0, backend=None, progress: bool | None = None,
           log_likelihood: bool = False, posterior_predictive: bool = False,
           hdi_prob: float = HDI_PROB, coordinates="scale-free", prior_scale="data", noise="eq15",
           warmup: float = 0.0, likelihood: str = "auto") -> PosteriorResult:
    """Sample the posterior of the model parameters and the noise level.

    Parameters
    ----------
    data : Dataset or path
        The record (``t, x, z``); a CSV path is read with :func:`bayes_bw.read_csv`.
    model : {"present", "coupled", "bw"} or HysteresisModel
    priors : mapping, optional
        ``name -> (low, high)`` overrides of the uniform priors on
        ``model.default_bounds`` (see :class:`~bayes_bw.likelihood.Prior`).
    constraints : str, sequence or None
        Physical constraints (:data:`~bayes_bw.likelihood.CONSTRAINT_SETS`):
        ``"bounded"`` (default: ``alpha > 0``, and any parameter set whose
        simulated response stays finite), ``"bouc-wen-stable"`` (also
        ``beta + gamma > 0``), ``"none"``, or names and callables.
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
        in a ball around it scaled by its covariance. An errors-in-variables
        estimate (:func:`bayes_bw.eiv_posterior.eiv_estimate`) is an estimate
        result; under ``likelihood="eiv"`` its maximum and Laplace covariance
        are reused when the filter is the same (else the search starts there).
    estimate_options : mapping, optional
        Keyword arguments of :func:`~bayes_bw.estimate.estimate` (e.g. ``m0``, ``n0``).
    n_walkers : int
        Ensemble size, at least ``2 ndim``.
    moves : {"auto", "ensemble"}, emcee moves or None
        ``"auto"`` (default, also None): a pilot of 200 steps of the
        ensemble moves from the start fits a Student t to the posterior; when
        importance sampling judges it good (Pareto k below 0.7, efficiency at
        least 0.2), 80 % of the chain's steps are independence
        Metropolis--Hastings proposals from it and the rest the ensemble
        moves, else the ensemble moves alone (:mod:`bayes_bw._independence`;
        the pilot is stored in ``idata.posterior.attrs["pilot"]`` and in the
        backend, so a resumed chain runs the same moves). The chain starts
        where the pilot ended. ``"ensemble"``: the ensemble moves alone
        (:func:`default_moves`). Or emcee moves (a move, or ``[(move,
        weight), ...]``).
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
    coordinates : {"scale-free", "log", "paper"} or Coordinates
        Where the walkers move (:mod:`bayes_bw.likelihood.coordinates`;
        default ``"scale-free"``: log of the damping force at the rms
        velocity, log alpha and beta, gamma made dimensionless, log eps). The
        prior stays that of the paper's parameters (the exact log-Jacobian is
        added) and every result is in the paper's parameters; the HDF5
        backend stores the sampling coordinates, and a chain is resumed only
        in the same coordinates.
    prior_scale : "data", DataScale or None
        Scales the default priors follow (:class:`~bayes_bw.likelihood.Prior`):
        the record's (default), or None for the default box as it is.
    likelihood : {"auto", "conditional", "eiv"}
        ``"conditional"``: conditioned on the input model built from the
        measured x (:class:`~bayes_bw.likelihood.LogPosterior`); ``"eiv"``:
        errors in variables, the true input latent
        (:class:`~bayes_bw.likelihood.eiv_target.EIVPosterior`; walkers start
        around the filter's maximum in half its Laplace covariance; present
        and Bouc--Wen models, Eq. 15 noise, no warm-up); ``"auto"`` (default):
        conditional when the input is known (a measured xdot column, noise-free
        x, a periodic record), eiv on a non-periodic record with noise on x,
        conditional with the reason when the filter does not support the
        settings (:func:`~bayes_bw.likelihood.selection.choose_likelihood`).
        Stored with the run (attribute ``likelihood_choice``); a chain is
        resumed only under the same likelihood.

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
    check_likelihood(likelihood)
    _check_truth(data, model)
    lp = _build_log_posterior(data, model, n_walkers, priors=priors, constraints=constraints, eps=eps,
                              sigma0=sigma0, excitation=excitation, z0=z0, prior_scale=prior_scale, noise=noise,
                              warmup=warmup)
    _coordinates_of(lp, coordinates)  # a bad choice fails before the estimate
    choice = choose_likelihood(likelihood, data, model, lp.excitation, noise=noise, warmup=warmup,
                               excitation_given=excitation is not None)
    check_moves(moves)
    ss_start, ss_emcee, ss_pred, ss_pilot = np.random.SeedSequence(seed).spawn(4)
    default_floor = sigma0 is None and eps is None
    stored = stored_problem(backend) if backend is not None else None
    if stored is not None:
        _check_stored_likelihood(stored, choice, backend)
        begun = _resume(lp, backend, stored, n_walkers, default_floor, coordinates, data=data, choice=choice)
    else:
        begun = _begin(lp, data, start, estimate_options=estimate_options, default_floor=default_floor,
                       backend=backend, n_walkers=n_walkers, seed_seq=ss_start, coordinates=coordinates, seed=seed,
                       choice=choice)
    lp = begun.lp
    if begun.resumed and begun.seed != "given" and begun.seed != seed:
        # the chain (and its random state) is the first run's: so are its seed and its predictive draws
        warnings.warn(f"the chain in {str(backend)!r} was started with seed={begun.seed}; it continues with its "
                      f"own random state, and the run records seed={begun.seed} (seed={seed} is not used)",
                      UserWarning, stacklevel=2)
        seed = begun.seed
        ss_pred = np.random.SeedSequence(seed).spawn(3)[2]
    target = SampledTarget(lp, _coordinates_of(lp, coordinates))
    rule = dataclasses.replace(rule, view=lambda c: target.from_sampling(c.reshape(-1, c.shape[-1])).reshape(c.shape))
    moves, pilot = _chain_moves(moves, begun, target, ss_pilot, seed)
    sampler = seeded_ensemble(n_walkers, target, moves, ss_emcee, backend=begun.backend)
    state, start_u, source = _initial_state(sampler, begun, target)
    done, tau_prev = rule.state_at(sampler.get_chain(), sampler.get_log_prob()) if begun.resumed else (False, None)
    ran_pilot = pilot is not None and not begun.resumed
    setup_s = time.perf_counter() - t_setup - (pilot.wall_s if ran_pilot else 0.0)
    log = run_until_rule(sampler, state, rule, done=done, tau_prev=tau_prev, progress=progress,
                         backend=begun.backend)
    if ran_pilot:  # the pilot is part of the sampling
        log.wall_s += pilot.wall_s
    kept = kept_draws(sampler)
    message = rule.message(log.done, kept.n_steps, kept.tau, late_walkers(kept.log_prob))
    if begun.resumed:
        log.history = _earlier_checks(kept.chain, rule, begun.resumed_from) + log.history
    kept, start_pos = in_parameters(kept, target), target.from_sampling(start_u)
    if not log.done:
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
    attrs = _run_attrs(lp, data, kept, sampler, converged=log.done, message=message, log=log, setup_s=setup_s,
                       source=source, seed=seed, moves=moves, hdi_prob=hdi_prob, coordinates=target.coordinates,
                       note=begun.note, resumed_from=begun.resumed_from, choice=choice, eiv_start=begun.eiv_start)
    attrs["pilot"] = pilot.describe() if pilot is not None else None
    return _build_result(lp, data, begun, sampler, kept, log, start_pos=start_pos, source=source, message=message,
                         seed=seed, pred_seq=ss_pred, log_likelihood=log_likelihood,
                         posterior_predictive=posterior_predictive, attrs=attrs)

"""The errors-in-variables estimate, and an emcee posterior under that likelihood (:mod:`bayes_bw.likelihood.eiv`).

:func:`eiv_estimate` is the two-stage estimate followed by the filter's
maximum and its Laplace covariance: what :func:`bayes_bw.sampler.sample`
with ``likelihood="eiv"`` starts from, as an estimate of its own (``bayes-bw
estimate --likelihood eiv``), and a start that :func:`~bayes_bw.sampler.sample`
accepts (``start=``) without searching again.

:func:`sample_eiv` runs the ensemble with the moves, the convergence check and
the burn-in/thinning rule of :func:`bayes_bw.sampler.sample`, on an
:class:`~bayes_bw.likelihood.eiv.EIVLikelihood` given as it is (any filter
settings), for the benchmarks of ``docs/eiv.md``. A run with its run directory,
backend, resume and report is ``bayes_bw.sampler.sample(data, likelihood="eiv")``,
which starts the same way (the filter's maximum, the ball ``N(maximum, cov / 4)``
of :func:`bayes_bw._start.laplace_ball`).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import emcee
import numpy as np

from ._run import default_moves
from ._start import EIVEstimate, laplace_ball
from .data import relative_error_Ez
from .diagnostics import arrival, check_convergence, integrated_time, kept_part
from .likelihood import DEFAULT_CONSTRAINTS, LogPosterior
from .likelihood.base import as_dataset
from .likelihood.eiv import EIVLikelihood, laplace
from .likelihood.eiv_target import EIVPosterior
from .likelihood.selection import LikelihoodChoice, check_likelihood, choose_likelihood, eiv_unsupported
from .models import get_model

__all__ = ["eiv_estimate", "EIVEstimate", "sample_eiv", "EIVPosteriorRun"]


def eiv_estimate(data, model="present", *, start=None, priors=None, constraints=DEFAULT_CONSTRAINTS,
                 prior_scale="data", estimate_options=None, choice: LikelihoodChoice | None = None) -> EIVEstimate:
    """The errors-in-variables estimate of a record: the two-stage estimate, then the filter's maximum.

    The steps are those that start ``sample(data, likelihood="eiv")``: the
    conditional two-stage estimate (:func:`bayes_bw.estimate.estimate`), the
    floors of the default rule, the filter
    (:class:`~bayes_bw.likelihood.eiv.EIVLikelihood`) with ``q`` by maximum
    marginal likelihood at the two-stage estimate, Powell's search of its
    maximum from there (:meth:`~bayes_bw.likelihood.eiv.EIVLikelihood.maximize`)
    and the Laplace covariance from the Hessian of the filter's log-likelihood
    (:func:`~bayes_bw.likelihood.eiv.laplace`). On a non-periodic record with
    noise on x the two-stage estimate conditions on an input model whose
    velocity error biases it by many of its own standard errors; the filter's
    maximum treats the input as latent (docs/eiv.md).

    Parameters
    ----------
    data : Dataset or path
    model : {"present", "bw"}
    start : EstimateResult, optional
        A converged two-stage estimate to start from (default: computed with
        ``estimate_options``, as :func:`~bayes_bw.sampler.sample` does).
    priors, constraints, prior_scale
        The prior box the search stays in, as for :func:`~bayes_bw.sampler.sample`.
    estimate_options : mapping, optional
        Options of the two-stage estimate (when ``start`` is not given).
    choice : LikelihoodChoice, optional
        Recorded with the result (default: ``likelihood='eiv'`` requested).

    Returns
    -------
    EIVEstimate
        Also a start for :func:`~bayes_bw.sampler.sample`.

    Raises
    ------
    ValueError
        A model or setting the filter does not support, or a two-stage estimate that did not converge.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
    >>> data = synthetic("present", CANONICAL_TRUTH, swept_sine(1, 8, 5), noise=0.02, seed=0)
    >>> est = eiv_estimate(data)                     # doctest: +SKIP
    >>> est.params["beta"], est.stderr["beta"]       # doctest: +SKIP
    """
    t0 = time.perf_counter()
    from .input_model import input_model
    from .sampler import two_stage_and_floor

    model, data = get_model(model), as_dataset(data)
    why = eiv_unsupported(model)
    if why:
        raise ValueError(f"eiv_estimate: {why}")
    if start is not None and not (hasattr(start, "params") and hasattr(start, "converged")):
        raise ValueError(f"start must be a two-stage estimate (bayes_bw.estimate.estimate), got {type(start).__name__}")
    lp = LogPosterior.from_data(data, model, excitation=input_model(data), priors=priors, constraints=constraints,
                                prior_scale=prior_scale)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lp, _, est, eps_ref = two_stage_and_floor(lp, data, start, estimate_options=estimate_options)
    if est is None or not est.converged or est.params is None:
        raise ValueError("eiv_estimate: the two-stage estimate did not converge "
                         f"({getattr(est, 'message', 'no estimate')}); there is no start for the filter")
    elp = EIVPosterior.build(lp, data, start=est, eps_ref=eps_ref)
    filt = elp.filter
    m = filt.maximize()
    point = np.asarray(m["point"], dtype=float)
    finite = bool(np.isfinite(elp(point)))
    cov_full, why = None, ""
    with np.errstate(all="ignore"):
        try:
            cov_full = laplace(filt.log_likelihood, point)
        except np.linalg.LinAlgError:
            why = "the filter's Hessian at the maximum is singular"
    if cov_full is not None and not (np.all(np.isfinite(cov_full))
                                     and np.all(np.linalg.eigvalsh(0.5 * (cov_full + cov_full.T)) > 0)):
        cov_full, why = None, "the filter's Hessian at the maximum is not negative definite"
    if not m["success"]:
        why = "Powell's search stopped at its evaluation limit"
    elif not finite:
        why = "the maximum lies outside the prior support"
    k = len(model.param_names)
    zsim = lp.simulate(point[None, :])[0]
    ez = relative_error_Ez(lp.z, zsim) if np.all(np.isfinite(zsim)) else float("inf")
    return EIVEstimate(
        model=model, params=model.params(point[:k]), eps=float(point[k]) if filt.ndim > k else None,
        cov=None if cov_full is None else cov_full[:k, :k].copy(), cov_full=cov_full, names=tuple(filt.names),
        point=point, converged=bool(m["success"] and finite and cov_full is not None),
        message=why or "the filter's maximum (Powell from the two-stage estimate); Laplace covariance",
        q=float(filt.q), q_info=dict(filt.q_info), frequency=str(filt.frequency), sigma0=float(filt.sigma0),
        sigma0_x=float(filt.sigma0_x), log_likelihood=float(m["log_likelihood"]), nfev=int(m["nfev"]), E_z=ez,
        two_stage=est, choice=choice or LikelihoodChoice("eiv", "eiv", "likelihood='eiv'"),
        fingerprint=filt.fingerprint(), seconds=time.perf_counter() - t0)


def estimate_with_likelihood(data, model="present", likelihood: str = "auto", *, noise="eq15", start=None,
                             **estimate_options):
    """``(estimate, choice)``: the two-stage estimate, followed by :func:`eiv_estimate` when the likelihood is eiv.

    ``likelihood`` is chosen as for :func:`bayes_bw.sampler.sample`
    (:func:`~bayes_bw.likelihood.selection.choose_likelihood`): ``"auto"``
    gives the two-stage estimate unchanged where the input is known well
    enough (a periodic record, a measured xdot, noise-free x) and the
    errors-in-variables maximum on a non-periodic record with noise on x.
    ``start`` is a two-stage estimate already made (default: computed with
    ``estimate_options``). The estimate is an
    :class:`~bayes_bw.estimate.EstimateResult` or an :class:`EIVEstimate`.
    """
    from .estimate import estimate

    check_likelihood(likelihood)
    model, data = get_model(model), as_dataset(data)
    if start is None:
        start = estimate(data, model, noise=noise, **estimate_options)
    choice = choose_likelihood(likelihood, data, model, start.excitation, noise=noise)
    if choice.name == "conditional" or not start.converged:
        return start, choice
    return eiv_estimate(data, model, start=start, choice=choice), choice


@dataclass(eq=False)
class EIVPosteriorRun:
    """Result of :func:`sample_eiv`: the chain, its diagnostics and the timing."""

    names: tuple
    chain: np.ndarray  # (n_steps, n_walkers, ndim)
    log_prob: np.ndarray
    burn: int
    thin: int
    tau: np.ndarray
    ess_bulk: float
    r_hat: float
    converged: bool
    wall_s: float
    n_steps: int
    likelihood: EIVLikelihood = field(repr=False)
    history: list = field(default_factory=list, repr=False)

    @property
    def draws(self) -> np.ndarray:
        """Kept draws, shape (n_walkers, n_draws, ndim)."""
        return np.transpose(self.chain[self.burn :: self.thin], (1, 0, 2))

    @property
    def flat(self) -> np.ndarray:
        return self.draws.reshape(-1, len(self.names))


def sample_eiv(likelihood, *, start=None, cov=None, n_walkers: int = 32, seed: int = 0,
               max_steps: int = 20000, check_every: int = 100, n_tau: float = 50.0, tau_rtol: float = 0.05,
               max_rhat: float = 1.01, min_ess: float = 1000.0, moves=None) -> EIVPosteriorRun:
    """emcee posterior of an :class:`EIVLikelihood` with the stopping rule of :func:`bayes_bw.sampler.sample`.

    ``likelihood`` is an :class:`EIVLikelihood`, or a record (Dataset or CSV
    path) for which one is built with the defaults (present model, q by
    maximum marginal likelihood at the two-stage estimate).

    Walkers start in a Gaussian ball ``N(start, cov / 4)`` (kept inside the
    support) around ``start`` (default: the likelihood's maximum from its
    starting estimate) with ``cov`` (default: the Laplace covariance there).
    The moves (:func:`bayes_bw.sampler.default_moves`), the convergence check
    and the burn-in/thinning rule are those of the conditional posterior.
    """
    if isinstance(likelihood, EIVLikelihood):
        lik = likelihood
    else:  # a record: the two-stage estimate starts the likelihood (its q and floors)
        from .estimate import estimate

        data = as_dataset(likelihood)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lik = EIVLikelihood(data, start=estimate(data))
    if start is None:
        start = lik.maximize()["point"]
    start = np.asarray(start, dtype=float)
    if cov is None:
        cov = laplace(lik, start)
    rng = np.random.default_rng(seed)
    p0 = laplace_ball(lik, start, cov, n_walkers, rng)  # N(start, cov / 4), the sampler's errors-in-variables start
    if p0 is None:
        raise ValueError(f"start: fewer than {n_walkers} points of the start ball around {start.tolist()} have a "
                         "finite log-posterior (or cov is not positive definite); give a start inside the support "
                         "(and a smaller cov)")
    saved = np.random.get_state()  # noqa: NPY002 -- emcee reads the legacy global generator
    try:
        np.random.seed(int(rng.integers(2**31)))  # noqa: NPY002
        sampler = emcee.EnsembleSampler(n_walkers, lik.ndim, lik, moves=moves or default_moves(), vectorize=True)
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    t0 = time.perf_counter()
    state = emcee.State(p0)
    it = 0
    tau_prev = None
    done = False
    diag: dict = {}
    history = []
    while not done and it < max_steps:
        state = sampler.run_mcmc(state, check_every, progress=False, skip_initial_state_check=it > 0)
        it += check_every
        done, tau_prev, diag = check_convergence(sampler.get_chain(), tau_prev, n_tau, tau_rtol, max_rhat, min_ess,
                                      log_prob=sampler.get_log_prob())
        history.append((it, float(np.max(tau_prev)), diag.get("ess_bulk"), diag.get("r_hat"),
                        time.perf_counter() - t0))
    wall = time.perf_counter() - t0
    chain = sampler.get_chain()
    burn, tau, thin = kept_part(chain, integrated_time(chain), arrival(sampler.get_log_prob()))
    return EIVPosteriorRun(names=lik.names, chain=chain, log_prob=sampler.get_log_prob(), burn=burn, thin=thin,
                           tau=tau, ess_bulk=float(diag.get("ess_bulk", np.nan)),
                           r_hat=float(diag.get("r_hat", np.nan)), converged=bool(done), wall_s=wall,
                           n_steps=it, likelihood=lik, history=history)

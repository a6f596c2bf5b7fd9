"""An emcee posterior under the errors-in-variables likelihood (:mod:`bayes_bw.likelihood.eiv`).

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
from ._start import laplace_ball
from .diagnostics import arrival, check_convergence, integrated_time, kept_part
from .likelihood.base import as_dataset
from .likelihood.eiv import EIVLikelihood, laplace

__all__ = ["sample_eiv", "EIVPosteriorRun"]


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

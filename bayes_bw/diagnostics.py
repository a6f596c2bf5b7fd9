"""Diagnostics of a posterior sample: autocorrelation, R-hat and ESS, the stopping rule, burn-in.

One place that the sampler (:func:`bayes_bw.sampler.sample`), the joint fit
(:func:`bayes_bw.joint.sample_joint`), the sensitivity study
(:mod:`bayes_bw.sensitivity`) and the report use.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import emcee
import numpy as np

from . import _arviz
from ._validation import as_float, as_int

__all__ = [
    "integrated_time",
    "ess_rhat",
    "first_in_bulk",
    "arrival",
    "late_walkers",
    "kept_part",
    "check_convergence",
    "step_acceptance",
    "across_start_rhat",
    "StoppingRule",
]


# ==========================================================================
# Sampler convergence: autocorrelation, stopping rule, burn-in and thinning
# ==========================================================================
def integrated_time(chain: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per coordinate of ``chain`` (steps, walkers, ndim), in steps.

    emcee's estimator with window constant ``c = 5``, without its
    chain-too-short check (short chains give an underestimate, not an error).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(emcee.autocorr.integrated_time(chain, c=5, tol=0, quiet=True), dtype=float)


def ess_rhat(draws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bulk ESS and rank-normalised split R-hat per coordinate of ``draws`` (chains, draws, ndim)."""
    return _arviz.ess_rhat(draws)


def first_in_bulk(log_prob: np.ndarray) -> np.ndarray:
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


def arrival(log_prob: np.ndarray) -> int:
    """Steps until the last walker reaches the bulk (see :func:`first_in_bulk`)."""
    return int(np.max(first_in_bulk(log_prob)))


def late_walkers(log_prob: np.ndarray) -> list[int]:
    """Walkers that reach the bulk only in the second half of the chain, or never."""
    return [int(w) for w in np.flatnonzero(first_in_bulk(log_prob) > log_prob.shape[0] // 2)]


def kept_part(chain: np.ndarray, tau_all: np.ndarray, arrival: int = 0) -> tuple[int, np.ndarray, int]:
    """``(burn, tau, thin)``: drop ``2 tau`` steps, and at least the ``arrival`` of the
    last walker in the bulk (:func:`arrival`); recompute tau on the rest, thin by
    ``tau / 2``. The burn-in is at most half the chain."""
    n_steps = chain.shape[0]
    if not np.all(np.isfinite(tau_all)):
        burn = n_steps // 2
    else:
        burn = int(min(n_steps // 2, max(math.ceil(2 * np.max(tau_all)), arrival)))
    tau = integrated_time(chain[burn:]) if n_steps - burn >= 2 else tau_all
    thin = max(1, int(np.max(tau) / 2)) if np.all(np.isfinite(tau)) else 1
    return burn, tau, thin


def check_convergence(chain: np.ndarray, tau_prev, n_tau: float, tau_rtol: float, max_rhat, min_ess,
                      log_prob: np.ndarray | None = None):
    """Convergence check at the end of ``chain``; returns ``(done, tau_all, diagnostics)``.

    Done when the chain is longer than ``n_tau`` autocorrelation times, every
    tau changed by less than ``tau_rtol`` since ``tau_prev`` (the previous
    check; None: not done), with ``log_prob`` every walker reached the bulk
    of the posterior (:func:`arrival`) in the first half of the chain, and --
    on the kept draws (:func:`kept_part`) -- R-hat ``<= max_rhat`` and bulk ESS
    ``>= min_ess`` (None: no condition).
    """
    n = chain.shape[0]
    tau_all = integrated_time(chain)
    diag: dict = {}
    if tau_prev is None or not np.all(np.isfinite(tau_all)):
        return False, tau_all, diag
    if not (n > n_tau * np.max(tau_all) and np.all(np.abs(tau_all - tau_prev) < tau_rtol * tau_all)):
        return False, tau_all, diag
    arr = 0 if log_prob is None else arrival(log_prob)
    if log_prob is not None:
        diag["arrival"] = arr
        if arr > n // 2:
            return False, tau_all, diag
    if max_rhat is None and min_ess is None:
        return True, tau_all, diag
    burn, _, thin = kept_part(chain, tau_all, arr)
    ess, rh = ess_rhat(np.transpose(chain[burn::thin], (1, 0, 2)))
    diag.update(ess_bulk=float(np.min(ess)), r_hat=float(np.max(rh)))
    ok = (max_rhat is None or np.max(rh) <= max_rhat) and (min_ess is None or np.min(ess) >= min_ess)
    return bool(ok), tau_all, diag


def step_acceptance(chain: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Whether each walker moved at each step, shape (n_steps, n_walkers).

    A proposal equal to the current position has probability zero, so a
    changed position means an accepted proposal.
    """
    prev = np.concatenate([start[None], chain[:-1]], axis=0)
    return np.any(chain != prev, axis=2)


def across_start_rhat(chains: list[np.ndarray]) -> np.ndarray:
    """Rank-normalised split R-hat with each start's draws as one chain.

    Parameters
    ----------
    chains : list of ndarray, each of shape (n_walkers, n_draws, ndim)
        The kept draws of each start's posterior (walkers as chains, as in
        :attr:`bayes_bw.sampler.PosteriorResult.draws`).

    Returns
    -------
    ndarray, shape (ndim,)

    Notes
    -----
    Within a start, the draws are ordered by step (all walkers of the first
    kept step, then of the next, ...), so the two halves of the split R-hat
    are the early and the late half of that start's run. Every start is cut
    to the shortest one. R-hat near 1 says the starts sampled one
    distribution; a start stuck in another mode raises it.
    """
    if len(chains) < 2:
        raise ValueError(f"across-start R-hat needs at least 2 starts, got {len(chains)}")
    seqs = [np.transpose(np.asarray(c, dtype=float), (1, 0, 2)).reshape(-1, c.shape[-1]) for c in chains]
    n = min(s.shape[0] for s in seqs)
    if n < 4:
        raise ValueError(f"across-start R-hat needs at least 4 draws per start, got {n}")
    stacked = np.stack([s[:n] for s in seqs])  # (n_starts, n, ndim)
    _, rh = ess_rhat(stacked)
    return rh


@dataclass(frozen=True)
class StoppingRule:
    """When the sampler stops: the rule of :func:`check_convergence`, checked every ``check_every`` steps.

    The checks happen at fixed multiples of ``check_every``, so that a resumed
    run checks at the same iterations as an uninterrupted one; the chain
    stops at ``max_steps`` at the latest. Build it with :meth:`validated` from
    user input.
    """

    max_steps: int = 20000
    check_every: int = 100
    n_tau: float = 50.0
    tau_rtol: float = 0.05
    max_rhat: float | None = 1.01
    min_ess: float | None = 1000.0

    @classmethod
    def validated(cls, *, max_steps, check_every, n_tau, tau_rtol, max_rhat, min_ess) -> StoppingRule:
        """The rule from user input; ``ValueError``/``TypeError`` naming a bad argument."""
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
        return cls(max_steps=max_steps, check_every=check_every, n_tau=n_tau, tau_rtol=tau_rtol,
                   max_rhat=max_rhat, min_ess=min_ess)

    def next_check(self, iteration: int) -> int:
        """The iteration of the next check (or ``max_steps``) after ``iteration``."""
        return min(self.max_steps, (iteration // self.check_every + 1) * self.check_every)

    def check(self, chain: np.ndarray, tau_prev, log_prob: np.ndarray | None = None):
        """:func:`check_convergence` with this rule: ``(done, tau_all, diagnostics)``."""
        return check_convergence(chain, tau_prev, self.n_tau, self.tau_rtol, self.max_rhat, self.min_ess,
                                 log_prob=log_prob)

    def state_at(self, chain: np.ndarray, log_prob: np.ndarray) -> tuple[bool, np.ndarray | None]:
        """``(done, tau_prev)`` of the last check of a stored chain, recomputed from its steps.

        A resumed run takes the same decisions at the same iterations as an
        uninterrupted one.
        """
        it = chain.shape[0]
        last = (it // self.check_every) * self.check_every
        if last < self.check_every:
            return False, None
        prev2 = last - self.check_every
        tp2 = integrated_time(chain[:prev2]) if prev2 >= self.check_every else None
        done, tau_prev, _ = self.check(chain[:last], tp2, log_prob=log_prob[:last])
        return done and last == it, tau_prev

    def describe(self) -> str:
        """The rule in words (the sampler's message)."""
        extra = []
        if self.max_rhat is not None:
            extra.append(f"R-hat <= {self.max_rhat:g}")
        if self.min_ess is not None:
            extra.append(f"ESS bulk >= {self.min_ess:g}")
        return (f"> {self.n_tau:g} tau, tau settled to {self.tau_rtol:.0%}, every walker in the bulk by half way"
                + "".join(", " + e for e in extra))

    def message(self, converged: bool, n_steps: int, tau_all: np.ndarray, late: list[int]) -> str:
        """What the sampler reports at the end of a run of ``n_steps`` with autocorrelation times ``tau_all``."""
        tau = np.max(tau_all)
        if converged:
            return f"converged: {n_steps} steps = {n_steps / tau:.0f} tau (tau = {tau:.1f}); {self.describe()}"
        return (f"not converged within max_steps={self.max_steps}: {n_steps} steps = "
                f"{n_steps / tau:.1f} tau (tau = {tau:.1f}); the rule is {self.describe()}; "
                + (f"walker(s) {', '.join(map(str, late))} did not reach the bulk of the posterior by half way "
                   "(another mode, or a start far out); " if late else "")
                + "increase max_steps")

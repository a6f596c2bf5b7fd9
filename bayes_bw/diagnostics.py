"""Diagnostics of a posterior sample: autocorrelation, R-hat, ESS, stopping rule, burn-in, run checks.

One place that the sampler (:func:`bayes_bw.sampler.sample`), the joint fit
(:func:`bayes_bw.joint.sample_joint`), the sensitivity study
(:mod:`bayes_bw.sensitivity`) and the report use; it imports none of them.

Sampler convergence
-------------------
:class:`StoppingRule` (more than 50 tau, tau settled, R-hat and ESS targets),
:func:`integrated_time`, :func:`ess_rhat`, the burn-in (:func:`arrival`,
:func:`kept_part`, :func:`late_walkers`) and :func:`across_start_rhat`.

Run checks (:func:`diagnose`)
-----------------------------
:func:`diagnose` runs every check on a run read back from its directory
(:func:`bayes_bw.report.load_run`) and returns one :class:`Diagnostic` each.
The checks and their thresholds:

* **ESS**: bulk and tail effective sample size at least :data:`MIN_ESS` (400)
  per coordinate, the value below which the Monte Carlo error of the interval
  ends is no longer small against the posterior sd (Vehtari et al. 2021
  recommend ESS > 400 for reliable R-hat and tail quantiles).
* **R-hat**: rank-normalised split R-hat at most :data:`MAX_RHAT` (1.01).
* **Walkers**: no walker with an acceptance fraction below :data:`STUCK_RATIO`
  (0.2) times the ensemble median, and none whose kept draws never change.
* **Prior bounds**: a coordinate is *piled at a bound* when its 90 % HDI ends
  closer to the bound than :data:`BOUND_EDGE` (5 %) of the HDI width. For a
  Gaussian posterior (HDI = mean +- 1.645 sd) that means the bound is within
  1.81 sd of the mean, where the prior cuts away more than 3.5 % of the mass
  the likelihood alone would put there.
* **Chain length**: at least :data:`MIN_TAU_MULTIPLE` (50) autocorrelation
  times (the rule of thumb of emcee's documentation for a trustworthy tau).
* **Sampler stopping rule** and **two-stage estimate**: as recorded by the run.
* **Input noise** (conditional likelihood): the noise on x against the sampled
  eps, when the input model does not average it (:func:`_input_noise_check`).
* **x and z predictions** (errors-in-variables likelihood): the filter's
  one-step-ahead predictive band of x and of z, the rule below (:func:`_innovation_check`);
  it replaces the predictive coverage of z for such a run, whose z simulated
  along the input model from the noisy x leaves out the input's uncertainty
  (measured on ``swept_sine_table6``: 74.7 % inside at the eiv posterior, whose
  filter predictions were 90.5 % (x) and 90.7 % (z) inside).
* **Predictive coverage**: at least :data:`MIN_PREDICTIVE_COVERAGE` (80 %) of
  the measured z inside the 90 % posterior-predictive band. For a correct
  model the fraction is about 0.9 with sd ``sqrt(0.09 / N)`` (0.012 for
  N = 667), so 80 % is far outside sampling variability: the model or the
  noise model does not describe the data.

Every number a check quotes comes from the run's files: the summary
(``summary.json``), the run attributes of ``posterior.nc`` (tau, acceptance,
stopping message), its kept draws, and ``estimate.json``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._format import pc, plain, short
from ._validation import as_float, as_int
from .input_model import INPUT_NOISE_FLOOR, relative_input_noise

__all__ = [
    "integrated_time",
    "ess_rhat",
    "first_in_bulk",
    "arrival",
    "late_walkers",
    "stranded_walkers",
    "kept_part",
    "check_convergence",
    "step_acceptance",
    "across_start_rhat",
    "StoppingRule",
    "diagnose",
    "Diagnostic",
    "MIN_ESS",
    "MAX_RHAT",
    "STUCK_RATIO",
    "MIN_TAU_MULTIPLE",
    "BOUND_EDGE",
    "MIN_PREDICTIVE_COVERAGE",
]


# ==========================================================================
# Sampler convergence: autocorrelation, stopping rule, burn-in and thinning
# ==========================================================================
def integrated_time(chain: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per coordinate of ``chain`` (steps, walkers, ndim), in steps.

    emcee's estimator (``emcee.autocorr.integrated_time``) with window
    constant ``c = 5``, without its chain-too-short check (short chains give
    an underestimate, not an error): the autocorrelation function of each
    walker by FFT, averaged over the walkers, summed up to the first lag
    ``M >= c tau(M)``. Computed with one batched real FFT per coordinate
    (scipy.fft, zero-padded to a fast length >= 2N - 1, which gives the same
    linear autocorrelation as emcee's padding to twice the next power of two)
    instead of one complex FFT per walker and coordinate: the same numbers up
    to rounding (2e-16 relative, measured), about 2.5 times faster (the tau
    of the checks of a canonical run was 7.9 s of its 50 s under load).
    """
    from scipy import fft as sfft

    x = np.asarray(chain, dtype=float)
    n = x.shape[0]
    if n < 2:
        return np.full(x.shape[2], np.nan)
    nfft = sfft.next_fast_len(2 * n - 1, real=True)
    out = np.empty(x.shape[2])
    lags = np.arange(n)
    with np.errstate(invalid="ignore", divide="ignore"):
        for d in range(x.shape[2]):
            col = np.ascontiguousarray((x[:, :, d] - x[:, :, d].mean(axis=0)).T)  # (walkers, steps)
            f = sfft.rfft(col, n=nfft, axis=-1)
            acf = sfft.irfft(f.real**2 + f.imag**2, n=nfft, axis=-1)[:, :n]
            acf = (acf / acf[:, :1]).mean(axis=0)
            taus = 2.0 * np.cumsum(acf) - 1.0
            m = lags < 5.0 * taus
            out[d] = taus[np.argmin(m)] if np.any(m) else taus[-1]
    return out


def ess_rhat(draws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bulk ESS and rank-normalised split R-hat per coordinate of ``draws`` (chains, draws, ndim).

    The estimators of arviz's ``ess(method="bulk")`` and ``rhat(method="rank")``
    (Vehtari et al. 2021: split chains, ranks normalised with Blom's offset
    3/8, the larger of the bulk and the folded R-hat; Geyer's initial
    monotone sequence for the ESS), computed for every coordinate at once:
    the ranks of the split chains are taken once (arviz ranks them twice, for
    the ESS and for R-hat, and calls scipy per coordinate), the
    autocovariances in one FFT. The same numbers as arviz's to rounding (4e-15
    relative, ``tests/test_sampler.py``) at about a tenth of the cost (the
    checks of a canonical run call this 16 times). NaN for a coordinate with a
    NaN draw or fewer than 4 draws (and R-hat with fewer than 2 chains), as arviz.
    """
    from scipy import special

    x = np.moveaxis(np.asarray(draws, dtype=float), -1, 0)  # (ndim, chains, draws)
    ndim, n_chain, n_draw = x.shape
    ess = np.full(ndim, np.nan)
    rh = np.full(ndim, np.nan)
    if n_draw < 4 or n_chain < 1:
        return ess, rh
    half = n_draw // 2
    split = np.concatenate([x[:, :, :half], x[:, :, n_draw - half:]], axis=1)  # (ndim, 2 chains, half)
    flat = split.reshape(ndim, -1)
    finite = ~np.isnan(flat).any(axis=1)
    if not finite.any():
        return ess, rh
    flat = flat[finite]
    size = flat.shape[1]
    folded = np.abs(flat - np.median(flat, axis=1, keepdims=True))
    ranks = _average_ranks(np.concatenate([flat, folded]))
    z = special.ndtri((ranks - 0.375) / (size - 0.75 + 1)).reshape(-1, 2 * n_chain, half)
    nf = flat.shape[0]
    with np.errstate(invalid="ignore", divide="ignore"):  # a constant coordinate: R-hat 0 / 0 = NaN
        ess[finite] = _geyer_ess(z[:nf])
        if n_chain >= 2:
            rh[finite] = np.fmax(_split_rhat(z[:nf]), _split_rhat(z[nf:]))
    return ess, rh


def _average_ranks(a: np.ndarray) -> np.ndarray:
    """Ranks 1..n along each row of ``a``, ties given their average (``scipy.stats.rankdata(method="average")``).

    Ties get the same rank whatever the order the sort left them in, so the
    unstable (SIMD) sort gives scipy's numbers; scipy's stable merge sort was
    most of the cost of the checks.
    """
    n = a.shape[1]
    order = np.argsort(a, axis=1)
    srt = np.take_along_axis(a, order, axis=1)
    idx = np.broadcast_to(np.arange(n), a.shape)
    new = np.ones(a.shape, dtype=bool)
    new[:, 1:] = srt[:, 1:] != srt[:, :-1]
    last = np.ones(a.shape, dtype=bool)
    last[:, :-1] = new[:, 1:]
    start = np.maximum.accumulate(np.where(new, idx, 0), axis=1)
    end = np.minimum.accumulate(np.where(last, idx, n)[:, ::-1], axis=1)[:, ::-1]
    ranks = np.empty(a.shape)
    np.put_along_axis(ranks, order, (start + end) / 2.0 + 1.0, axis=1)
    return ranks


def _split_rhat(z: np.ndarray) -> np.ndarray:
    """Potential scale reduction of each (chains, draws) slice of ``z`` (arviz's ``_rhat``)."""
    n = z.shape[2]
    between = n * np.var(np.mean(z, axis=2), axis=1, ddof=1)
    within = np.mean(np.var(z, axis=2, ddof=1), axis=1)
    return np.sqrt((between / within + n - 1) / n)


def _geyer_ess(z: np.ndarray) -> np.ndarray:
    """ESS of each (chains, draws) slice of ``z`` by Geyer's initial monotone sequence (arviz's ``_ess``;
    the number of values for a constant slice)."""
    from scipy.fft import next_fast_len

    ndim, n_chain, n_draw = z.shape
    m = next_fast_len(2 * n_draw)
    c = z - z.mean(axis=2, keepdims=True)
    f = np.fft.rfft(c, n=m, axis=2)
    f *= np.conjugate(f)
    acov = np.fft.irfft(f, n=m, axis=2)[:, :, :n_draw] / n_draw
    mean_acov = acov.mean(axis=1)  # (ndim, n_draw): the mean over chains at every lag
    mean_var = mean_acov[:, 0] * n_draw / (n_draw - 1.0)
    var_plus = mean_var * (n_draw - 1.0) / n_draw
    if n_chain > 1:
        var_plus = var_plus + np.var(z.mean(axis=2), axis=1, ddof=1)
    rho = 1.0 - (mean_var[:, None] - mean_acov) / var_plus[:, None]
    out = np.empty(ndim)
    total = n_chain * n_draw
    for d in range(ndim):
        if np.max(z[d]) - np.min(z[d]) < np.finfo(float).resolution:
            out[d] = z[d].size
            continue
        r = rho[d].tolist()
        rho_t = [0.0] * n_draw
        rho_t[0], rho_t[1] = 1.0, r[1]
        even, odd = 1.0, r[1]
        t = 1
        while t < n_draw - 3 and even + odd > 0.0:  # initial positive sequence
            even, odd = r[t + 1], r[t + 2]
            if even + odd >= 0:
                rho_t[t + 1], rho_t[t + 2] = even, odd
            t += 2
        max_t = t - 2
        if even > 0:
            rho_t[max_t + 1] = even
        t = 1
        while t <= max_t - 2:  # initial monotone sequence
            if rho_t[t + 1] + rho_t[t + 2] > rho_t[t - 1] + rho_t[t]:
                rho_t[t + 1] = rho_t[t + 2] = (rho_t[t - 1] + rho_t[t]) / 2.0
            t += 2
        tau = -1.0 + 2.0 * sum(rho_t[: max_t + 1]) + sum(rho_t[max_t + 1 : max_t + 2])
        out[d] = total / max(tau, 1 / np.log10(total))
    return out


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


def stranded_walkers(log_prob: np.ndarray, gap: float) -> tuple[list[int], float]:
    """Walkers left in a local mode far below the best one, and how far below.

    Each walker's level is its median log-probability over the second half of
    ``log_prob`` (steps, walkers); a walker is stranded when its level lies
    more than ``gap`` below the highest walker's. Returns the stranded walkers
    and the largest gap (highest level minus lowest; 0 for one walker).
    Within one roughly Gaussian mode of d dimensions the levels spread by
    about sqrt(d / 2) (half a chi-square), so a gap of tens of units separates
    modes, not walkers of one mode.
    """
    level = np.median(log_prob[log_prob.shape[0] // 2:], axis=0)
    top = float(np.max(level))
    return [int(w) for w in np.flatnonzero(level < top - gap)], top - float(np.min(level))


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
                      log_prob: np.ndarray | None = None, reported=None):
    """Convergence check at the end of ``chain``; returns ``(done, tau_all, diagnostics)``.

    Done when the chain is longer than ``n_tau`` autocorrelation times, every
    tau changed by less than ``tau_rtol`` since ``tau_prev`` (the previous
    check; None: not done), with ``log_prob`` every walker reached the bulk
    of the posterior (:func:`arrival`) in the first half of the chain, and --
    on the kept draws (:func:`kept_part`) -- R-hat ``<= max_rhat`` and bulk ESS
    ``>= min_ess`` (None: no condition). ``reported``, the same chain in the
    parameters the results are reported in (when the walkers move in other
    coordinates), must meet the R-hat and ESS conditions too: R-hat and ESS
    are not invariant under a change of coordinates, and the summary and the
    report judge the reported parameters. ``reported`` may also be the map
    itself (a chain in, the same chain in the reported parameters out), then
    applied to the kept draws only, when the check gets that far.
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
    kept = chain[burn::thin]
    if reported is not None:  # both in one call: the R-hat and ESS of every coordinate of each
        kept_r = reported(kept) if callable(reported) else reported[burn::thin]
        ess2, rh2 = ess_rhat(np.transpose(np.concatenate([kept, kept_r], axis=2), (1, 0, 2)))
        d = chain.shape[2]
        ess, rh = np.minimum(ess2[:d], ess2[d:]), np.maximum(rh2[:d], rh2[d:])
    else:
        ess, rh = ess_rhat(np.transpose(kept, (1, 0, 2)))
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
    #: Maps a chain (steps, walkers, ndim) in the sampling coordinates to the reported parameters; when
    #: set, R-hat and ESS must meet the rule in both (the report judges the reported parameters).
    view: Any = field(default=None, compare=False, repr=False)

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
                                 log_prob=log_prob, reported=self.view)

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

# ==========================================================================
# Run checks of a finished run (used by the report and `bayes-bw report`)
# ==========================================================================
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
#: Input noise (Eq. 15 level of the noise on x, from its fourth differences) above this fraction of
#: the sampled eps, under the conditional likelihood and an input model that does not average over
#: cycles, is reported: the noise reaches the likelihood as an error in the simulated z.
INPUT_NOISE_FRACTION = 0.25
#: ... and above :data:`~bayes_bw.input_model.INPUT_NOISE_FLOOR` (0.005), the level below which the
#: noise on x is negligible (the likelihood choice of the sampler uses the same level).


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


def _row(run, name: str) -> dict:
    return run.summary["params"][name]


def _ess_check(run) -> Diagnostic:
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


def _rhat_check(run) -> Diagnostic:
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


def _walker_check(run) -> Diagnostic:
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
                          f"Every walker accepts proposals at a rate close to the ensemble's (median {pc(med)}).")
    parts = []
    if low:
        shown = ", ".join(f"{w} ({pc(acc[w], 1)})" for w in low[:8]) + (", ..." if len(low) > 8 else "")
        parts.append(f"walker{'s' if len(low) > 1 else ''} {shown} accepted far fewer proposals than the "
                     f"ensemble's median {pc(med, 1)}")
    if frozen:
        shown = ", ".join(str(w) for w in frozen[:8]) + (", ..." if len(frozen) > 8 else "")
        parts.append(f"walker{'s' if len(frozen) > 1 else ''} {shown} did not move over the kept draws")
    return Diagnostic(
        "walkers", False, value, threshold,
        "Stuck walkers: " + "; ".join(parts) + ". A stuck walker keeps returning the same point and biases "
        "the summary toward it (it often sits in a region where the simulation barely stays finite, or in a "
        "separate low-probability mode). Rerun with another --seed or a start closer to the estimate.",
        [f"walker {w}" for w in bad])


def _bound_check(run) -> Diagnostic:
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
    threshold = f"90\u202f% HDI ends ≥ {pc(BOUND_EDGE)} of its width from each bound"
    if not hits:
        return Diagnostic("prior bounds", True, "no bound reached", threshold,
                          "Every 90 % interval lies well inside its prior range: the priors do not cut the "
                          "posterior.")
    parts = [f"{n} at its {side} bound {n} = {short(bound)} (the 90 % HDI ends {plain(gap, 2)} from it; "
             f"{pc(near)} of the draws lie within {plain(edge, 2)} of it)"
             for n, side, bound, gap, near, edge in hits]
    names = sorted({h[0] for h in hits}, key=run.names.index)
    return Diagnostic(
        "prior bounds", False, f"{len(hits)} bound{'s' if len(hits) > 1 else ''} reached", threshold,
        "Posterior piled at a prior bound: " + "; ".join(parts) + ". The data favour values beyond the "
        "prior, so the interval there reflects the prior, not the data. Widen the prior "
        f"(--prior {names[0]}=LOW:HIGH) if such values are physically possible, or check the model.",
        names)


def _length_check(run) -> Diagnostic:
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


def _stopping_check(run) -> Diagnostic:
    ok = bool(run.attrs.get("converged", False))
    msg = str(run.attrs.get("message", ""))
    if ok:
        return Diagnostic("stopping rule", True, "met", "the sampler's rule", f"The sampler stopped because {msg}.")
    return Diagnostic("stopping rule", False, "not met", "the sampler's rule",
                      f"The sampler stopped before its convergence rule was met: {msg}.")


def _outside_why(run) -> str:
    """Why the estimate was not a start: the violated constraint (named) or prior bound, and the remedy."""
    note = str(run.attrs.get("start_note", "") or "")
    if "constraint " in note:
        active = run.attrs.get("constraints", "")
        other = " (e.g. --constraint bounded)" if active == "bouc-wen-stable" else ""
        return (f"{note[0].lower() + note[1:]}; choose another constraint set{other} if such values are "
                "physically possible")
    if note:
        return f"{note[0].lower() + note[1:]}; widen that prior (--prior NAME=LOW:HIGH) if the estimate is " \
               "physically plausible"
    return ("the estimate lies outside the prior support (see the prior column of the summary); widen the "
            "prior if the estimate is physically plausible")


def _estimate_check(run) -> Diagnostic | None:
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
            f"draws: {_outside_why(run)}, so the burn-in may be long and the posterior may sit against a bound. "
            "Check the traces.")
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
    threshold = f"≥ {pc(MIN_PREDICTIVE_COVERAGE)} inside (about 90\u202f% expected)"
    value = f"{pc(cov, 1)} of {stats['n']} samples inside"
    if cov >= MIN_PREDICTIVE_COVERAGE:
        return Diagnostic("predictive coverage", True, value, threshold,
                          "The measured z lie inside the 90 % posterior-predictive band about as often as the "
                          "noise model predicts.")
    return Diagnostic(
        "predictive coverage", False, value, threshold,
        f"Only {pc(cov)} of the measured z lie inside the 90 % posterior-predictive band: the model or the "
        "Eq. 15 noise model does not describe these data (look at the residuals over time below).")


def _recorded_likelihood_name(attrs: dict) -> str | None:
    raw = attrs.get("likelihood")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return None
    return raw.get("name") if isinstance(raw, dict) and isinstance(raw.get("name"), str) else None


def _input_noise_check(run) -> Diagnostic | None:
    """Noise on x that a conditional likelihood does not propagate (non-periodic input model).

    The conditional likelihood simulates z from one input model built from the
    noisy x. A Fourier input model of a periodic record averages the noise over
    the cycles; a smoothing spline (or Savitzky-Golay filter) of a non-periodic
    record does not, and the remaining velocity error biases the posterior by
    many sd while every convergence check passes (measured: 19 sd in beta on a
    2 % swept sine). The check compares the Eq. 15 level of the noise on x,
    from its fourth differences (:func:`~bayes_bw.input_model.relative_input_noise`),
    with the sampled eps.
    """
    x_model = getattr(run, "x_model", None)
    data = getattr(run, "data", None)
    info = run.attrs.get("input_model")
    if x_model is None or data is None or not isinstance(info, dict):
        return None
    name = _recorded_likelihood_name(run.attrs) or "conditional"
    if name != "conditional":
        return None
    x = np.asarray(data.x, dtype=float)
    x_model = np.asarray(x_model, dtype=float)
    if x.shape != x_model.shape or x.size < 8:
        return None
    eps_x = relative_input_noise(x, x_model)
    row = run.summary.get("params", {}).get("eps") if isinstance(run.summary, dict) else None
    eps = row.get("mean") if isinstance(row, dict) else run.attrs.get("eps_fixed")
    try:
        eps = float(eps)
    except (TypeError, ValueError):
        return None
    method = str(info.get("method", ""))
    averaged = method == "fourier" or info.get("xdot") == "measured"
    threshold = (f"noise on x below {plain(INPUT_NOISE_FRACTION, 2)} eps (or {plain(INPUT_NOISE_FLOOR, 2)}), "
                 "unless the input model averages over cycles (Fourier) or the velocity is measured")
    value = f"noise on x ≈ {plain(eps_x, 3)} (fourth differences), eps = {plain(eps, 3)}, input model {method}"
    if averaged or eps_x < max(INPUT_NOISE_FLOOR, INPUT_NOISE_FRACTION * eps):
        if info.get("xdot") == "measured":
            why = "the velocity is measured"
        elif method == "fourier" and eps_x >= INPUT_NOISE_FLOOR:
            why = "the Fourier input model averages it over the cycles"
        else:
            why = "it is small beside eps"
        return Diagnostic("input noise", True, value, threshold,
                          f"The noise on the measured x does not bias this posterior: {why}.")
    return Diagnostic(
        "input noise", False, value, threshold,
        f"The measured x carries noise of about {plain(eps_x, 2)} (relative), which the conditional likelihood "
        f"does not propagate through this non-periodic ({method}) input model: the velocity error reaches the "
        "simulated z, and the posterior can be many sd from the truth with every other check passing. Treat "
        "the intervals as too narrow and biased; compare with `bayes-bw estimate DATA --bootstrap 20`, or use "
        "the errors-in-variables likelihood (bayes_bw.likelihood.eiv).", ["eps"])


def _innovation_check(run) -> Diagnostic | None:
    """The errors-in-variables run's posterior-predictive check of x and z (one step ahead).

    The filter predicts each ``(x~_k, z~_k)`` from the samples before it; at
    the posterior mean the normalised innovations (innovation over its
    predicted sd) are about independent standard normal when the model, the
    input prior and the Eq. 15 noise on x and z describe the record, so
    about 90 % of them lie within +-1.645, with sd ``sqrt(0.09 / N)`` (0.009
    for N = 1000). The rule is that of the z predictive check: at least
    :data:`MIN_PREDICTIVE_COVERAGE` (80 %) for x and for z.
    """
    raw = run.attrs.get("innovations")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return None
    if not isinstance(raw, dict) or not all(isinstance(raw.get(k), dict) for k in ("x", "z")):
        return None
    try:
        cov = {k: float(raw[k]["coverage"]) for k in ("x", "z")}
        ms = {k: float(raw[k]["mean_square"]) for k in ("x", "z")}
        n = int(raw["z"]["n"])
    except (KeyError, TypeError, ValueError):
        return None
    threshold = (f"≥ {pc(MIN_PREDICTIVE_COVERAGE)} of the x- and of the z-predictions inside their 90 % one-step "
                 "band (about 90 % expected)")
    value = (f"x {pc(cov['x'], 1)}, z {pc(cov['z'], 1)} inside of {n}; mean square of the normalised innovations "
             f"x {plain(ms['x'], 3)}, z {plain(ms['z'], 3)} (1 expected)")
    bad = [k for k in ("x", "z") if not cov[k] >= MIN_PREDICTIVE_COVERAGE]
    if not bad:
        return Diagnostic("x and z predictions", True, value, threshold,
                          "The filter's one-step-ahead predictions of the measured x and z (at the posterior mean) "
                          "miss about as often as the Eq. 15 noise and the input prior predict.")
    return Diagnostic(
        "x and z predictions", False, value, threshold,
        f"The filter's one-step-ahead predictions of {' and '.join(bad)} miss too often: the model, the input "
        "prior or the Eq. 15 noise on x and z does not describe this record.", ["eps"])


def diagnose(run) -> list[Diagnostic]:
    """Check a run: ESS, R-hat, stuck walkers, prior bounds, chain length, stopping rule, two-stage
    estimate and posterior-predictive coverage (see the module notes for the rules).

    Parameters
    ----------
    run : RunRecord
        A run read with :func:`bayes_bw.report.load_run` (``bayes_bw.report.diagnose``
        also takes a run directory). Any object with the same attributes
        serves: ``names``, ``summary`` (``summary.json``), ``attrs`` (the run
        attributes of ``posterior.nc``), ``draws`` (shape (n_walkers, n_draws,
        ndim)), ``estimate`` (``estimate.json`` or None), ``prior_bounds()``
        and ``predictive_stats()``.

    Returns
    -------
    list of Diagnostic
        Every check, passed or failed; ``[d for d in diags if not d.ok]`` are the warnings.
    """
    out = [_ess_check(run), _rhat_check(run), _walker_check(run), _bound_check(run), _length_check(run),
           _stopping_check(run)]
    # An errors-in-variables run's z predictive along the input model built from the noisy x leaves out
    # the input's uncertainty that the run's likelihood carries: its predictive check is the filter's.
    eiv = _recorded_likelihood_name(run.attrs) == "eiv"
    predictive = None if eiv else _predictive_check(run.predictive_stats())
    for extra in (_estimate_check(run), predictive, _input_noise_check(run), _innovation_check(run)):
        if extra is not None:
            out.append(extra)
    return out

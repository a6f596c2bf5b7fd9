"""Convergence of an ensemble chain: autocorrelation time, ESS and R-hat, the stopping rule, burn-in.

Part of :mod:`bayes_bw.diagnostics` (its module notes describe the whole);
the run checks of the report are in :mod:`bayes_bw.diagnostics.checks`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import as_float, as_int

__all__ = ["integrated_time", "ess_rhat", "first_in_bulk", "arrival", "late_walkers", "stranded_walkers",
           "kept_part", "check_convergence", "step_acceptance", "across_start_rhat", "StoppingRule"]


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


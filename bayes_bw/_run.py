"""Running emcee until the stopping rule: the steps :func:`bayes_bw.sampler.sample` and
:func:`bayes_bw.joint.sample_joint` share.

* :func:`seeded_ensemble`: emcee 3.1 copies its random state from numpy's
  *global* generator when the sampler is built (and silently ignores a later
  assignment), so the global generator is seeded just before construction and
  the caller's global state restored afterwards.
* :func:`run_until_rule`: steps to the next check, checks, repeats; Ctrl-C is
  deferred to a step boundary (:class:`DeferredInterrupt`) and a backend is
  flushed on the way out.
* :func:`kept_draws`: burn-in and thinning of the finished chain
  (:func:`bayes_bw.diagnostics.kept_part`) and the draws in arviz's layout;
  :func:`in_parameters` maps them from the sampling coordinates the walkers
  moved in to the paper's parameters (tau, burn-in and thinning stay those
  of the sampling coordinates).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import emcee
import numba
import numpy as np

from .diagnostics import StoppingRule, arrival, integrated_time, kept_part, step_acceptance

__all__ = ["DEMove", "DESnookerMove", "default_moves", "moves_with_weights", "Ensemble", "seeded_ensemble",
           "DeferredInterrupt", "progress_bar", "rule_progress", "RunLog", "run_until_rule", "KeptDraws", "kept_draws",
           "in_parameters"]


class _VectorAcceptance:
    """emcee's red-blue ``propose`` with the accept/reject step done on whole arrays.

    emcee (3.1) loops over the walkers of each sub-ensemble in Python, one
    ``random.rand()`` and one comparison per walker; here the uniforms are
    drawn as one array (the same numbers: ``rand(k)`` takes the generator's
    next ``k`` doubles, as ``k`` calls do), compared in one operation, and the
    accepted rows copied in place as emcee's ``Move.update`` copies them (no
    blobs; with blobs, emcee's ``update``). The split, the proposal and the
    order of the random draws are emcee's. Same seed, same chain, bit for bit
    (``tests/test_sampler.py``).
    """

    def propose(self, model, state):
        nwalkers, ndim = state.coords.shape
        if nwalkers < 2 * ndim and not self.live_dangerously:
            raise RuntimeError("It is unadvisable to use a red-blue move with fewer walkers than twice the number "
                               "of dimensions.")
        self.setup(state.coords)
        accepted = np.zeros(nwalkers, dtype=bool)
        inds = np.arange(nwalkers) % self.nsplits
        if self.randomize_split:
            model.random.shuffle(inds)
        groups = [np.flatnonzero(inds == j) for j in range(self.nsplits)]  # emcee's masks inds == j, as indices
        for split in range(self.nsplits):
            walkers = groups[split]
            coords = state.coords
            others = [coords[g] for j, g in enumerate(groups) if j != split]
            q, factors = self.get_proposal(coords[walkers], others, model.random)
            new_log_probs, new_blobs = model.compute_log_prob_fn(q)
            k = min(walkers.size, len(factors), len(new_log_probs))  # emcee's zip stops at the shortest
            lnpdiff = factors[:k] + new_log_probs[:k] - state.log_prob[walkers[:k]]
            accepted[walkers[:k]] |= lnpdiff > np.log(model.random.rand(k))
            if new_blobs is None and state.blobs is None:
                took = accepted[walkers]  # emcee's update: m1 = S1 & accepted, m2 = accepted[S1]
                state.coords[walkers[took]] = q[took]
                state.log_prob[walkers[took]] = new_log_probs[took]
            else:
                state = self.update(state, emcee.State(q, log_prob=new_log_probs, blobs=new_blobs), accepted,
                                    inds == split)
        return state, accepted


class DEMove(_VectorAcceptance, emcee.moves.DEMove):
    """emcee's ``DEMove`` (differential evolution), accept/reject on arrays (:class:`_VectorAcceptance`).

    The proposal is emcee's with its calls made directly: the pair indices
    as ``randint(0, n_pairs, ns)`` (what ``RandomState.choice`` with
    replacement calls: the same draws) and the difference of the pair's rows
    as ``np.diff`` takes it (second minus first).
    """

    def get_proposal(self, s, c, random):
        c = c[0] if len(c) == 1 else np.concatenate(c, axis=0)
        ns = s.shape[0]
        pairs = _nondiagonal_pairs(c.shape[0])
        pick = pairs[random.randint(0, pairs.shape[0], size=ns)]
        diffs = c[pick[:, 1]] - c[pick[:, 0]]
        gamma = self.g0 * (1 + self.sigma * random.randn(ns, 1))
        return s + gamma * diffs, np.zeros(ns, dtype=np.float64)


def _nondiagonal_pairs(n: int) -> np.ndarray:
    """emcee's ``_get_nondiagonal_pairs`` (the same array, cached there)."""
    from emcee.moves.de import _get_nondiagonal_pairs

    return _get_nondiagonal_pairs(n)


class DESnookerMove(_VectorAcceptance, emcee.moves.DESnookerMove):
    """The DE snooker move of ter Braak & Vrugt (2008), emcee's ``DESnookerMove`` corrected, on arrays.

    emcee 3.1.6 (and earlier) scales the line ``s - z`` by ``1 / sqrt(|s - z|)``
    instead of ``1 / |s - z|`` and weights the acceptance by
    ``((d - 1) / 2) log(|q - z| / |s - z|)`` instead of ``(d - 1) log(...)``
    (corrected upstream in emcee pull request 531): the step along the line
    then grows with the distance from z and the move does not leave the
    target invariant. It contracts the ensemble: on a 7-d Gaussian the
    default 80/20 mixture gave variances 0.82 of the true ones (the snooker
    alone 0.57), and on the Table 6 records at 3 Hz, 3 % (seeds 6100-6103)
    posterior sds 6-13 % below those of an importance sampler of the same
    density (``benchmarks/posterior_vs_importance.py``), which showed as
    50 % intervals holding the truth in 38 % of records. Here the unit
    vector ``e = (s - z) / |s - z|``, the proposal
    ``q = s + gamma e . (z1 - z2) e`` and the factor
    ``(d - 1) log(|q - z| / |s - z|)``.

    emcee draws, walker by walker, three ``randint(n_j)`` (one walker of each
    other sub-ensemble) and one ``shuffle`` of the three: legacy numpy takes
    each from 32-bit words of the Mersenne twister by masked rejection
    (``randint(n)``: ``w & mask`` until it is at most ``n - 1``; the shuffle's
    ``random_interval(i)`` for ``i = 2, 1`` the same with ``i``). Here the
    words are drawn in bulk (``randint(0, 2**32, dtype=uint32)`` returns them
    as they come) and the rejection is replayed (:func:`_snooker_draws`); no
    more words are drawn than emcee's calls consume, so the generator ends
    where emcee's does. The arithmetic is then done for all walkers at once,
    with the same operations in the same order per walker.
    """

    def get_proposal(self, s, c, random):
        ns, ndim = s.shape
        chosen, perm = _snooker_draws(random, ns, [len(cj) for cj in c])
        offsets = np.cumsum([0] + [len(cj) for cj in c])[:-1]
        rows = offsets[perm] + np.take_along_axis(chosen, perm, axis=1)
        picks = np.concatenate(c, axis=0)[rows]  # (ns, 3, ndim): picks[i, k] = c[perm[k]][chosen[perm[k]]]
        z, z1, z2 = picks[:, 0], picks[:, 1], picks[:, 2]
        delta = s - z
        norm = np.sqrt(_row_dots(delta, delta))  # np.linalg.norm of a vector is sqrt(x.dot(x))
        u = delta / norm[:, None]  # the unit vector along s - z (emcee 3.1.6: delta / sqrt(norm))
        q = s + u * self.gammas * (_row_dots(u, z1) - _row_dots(u, z2))[:, None]
        metropolis = np.log(np.sqrt(_row_dots(q - z, q - z))) - np.log(norm)
        return q, (ndim - 1.0) * metropolis  # the Jacobian of the move along the line (emcee 3.1.6: half of it)


def _snooker_draws(random, ns: int, sizes) -> tuple[np.ndarray, np.ndarray]:
    """emcee's snooker draws for ``ns`` walkers: ``(chosen (ns, 3), perm (ns, 3))`` (see :class:`DESnookerMove`).

    The masked rejection replayed (:func:`_replay_snooker`) on 32-bit words
    drawn in bulk: words are drawn only as many as are certainly consumed
    (each draw still to make takes at least one), more when rejections have
    used some up, and the replay repeated on the longer buffer.
    """
    ranges = np.array([int(n) - 1 for n in sizes] + [2, 1], dtype=np.int64)  # randint(n_j); random_interval(2), (1)
    words = random.randint(0, 2**32, size=ns * int(np.count_nonzero(ranges > 0)), dtype=np.uint32)
    while True:
        chosen, perm, left = _replay_snooker(words, ranges, ns)
        if left == 0:
            return chosen, perm
        if left < 0:  # cannot happen: every word drawn is one a draw takes
            raise RuntimeError("snooker draws: more words drawn than consumed")
        words = np.concatenate([words, random.randint(0, 2**32, size=left, dtype=np.uint32)])


@numba.njit(cache=True, nogil=True)
def _replay_snooker(words, ranges, ns):
    """Replay emcee's snooker draws on ``words``: ``(chosen, perm, left)``, ``left`` the draws still to make
    when the words ran out (0: done, every word consumed; -1: words left over, which cannot happen)."""
    chosen = np.zeros((ns, 3), dtype=np.intp)
    perm = np.zeros((ns, 3), dtype=np.intp)
    masks = np.empty(5, dtype=np.int64)
    per_walker = 0
    for st in range(5):
        m = 0
        while m < ranges[st]:  # numpy's gen_mask: the smallest 2^k - 1 >= the range
            m = 2 * m + 1
        masks[st] = m
        per_walker += ranges[st] > 0
    pos = 0
    for i in range(ns):
        p0, p1, p2 = 0, 1, 2
        for st in range(5):
            rng = ranges[st]
            val = 0
            if rng > 0:
                while True:
                    if pos == words.shape[0]:
                        left = (ns - i - 1) * per_walker
                        for q in range(st, 5):
                            left += ranges[q] > 0
                        return chosen, perm, left
                    val = np.int64(words[pos]) & masks[st]
                    pos += 1
                    if val <= rng:
                        break
            if st < 3:
                chosen[i, st] = val
            elif st == 3:  # the shuffle: item 2 swapped with a drawn position <= 2, then item 1 with one <= 1
                if val == 0:
                    p0, p2 = p2, p0
                elif val == 1:
                    p1, p2 = p2, p1
            elif val == 0:
                p0, p1 = p1, p0
        perm[i, 0], perm[i, 1], perm[i, 2] = p0, p1, p2
    return chosen, perm, 0 if pos == words.shape[0] else -1


def _row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a[i].dot(b[i])`` for every row: the BLAS dot emcee calls, whose rounding (fused multiply-adds in
    order) ``einsum`` does not reproduce (measured: half of 1e5 random 7-vectors differ in the last bit)."""
    return np.array([x.dot(y) for x, y in zip(a, b)])


def default_moves():
    """The move mixture chosen by measurement (see the notes of :mod:`bayes_bw.sampler`): emcee's DE (80 %)
    and DE snooker (20 %) moves, in the array versions of this module (DE: emcee's chain, less Python per
    step; snooker: emcee's draws with its proposal and acceptance corrected, see :class:`DESnookerMove`)."""
    return [(DEMove(), 0.8), (DESnookerMove(), 0.2)]


def moves_with_weights(moves) -> list[tuple]:
    """``[(move, weight), ...]`` of emcee's ``moves`` argument."""
    if isinstance(moves, emcee.moves.Move):
        return [(moves, 1.0)]
    out = []
    for m in moves:
        if isinstance(m, tuple):
            out.append((m[0], float(m[1])))
        else:
            out.append((m, 1.0))
    return out


class Ensemble(emcee.EnsembleSampler):
    """emcee's ``EnsembleSampler`` with less Python per step, the same chains.

    * ``compute_log_prob`` takes a vectorized log-density's (W,) array as it
      is; emcee's (3.1) tries each of its W values as a sequence of blobs and
      converts them one by one. The same checks (no infinite or NaN position,
      no NaN log-probability); any other return (blobs) goes through emcee's
      own code.
    * ``sample`` (the plain case: no tuning, thinning, pool, progress bar or
      deprecated arguments; otherwise emcee's) is emcee's loop with two costs
      taken out: the move is drawn as ``RandomState.choice(moves, p=weights)``
      draws it (one uniform against the cumulative weights) without the
      argument checks of every call, and the generator's state (a copy of its
      624 words, ~50 us) is read into the step's ``State`` only where
      something keeps it: at every step for a file backend (it writes the
      state of the last step of each batch), at the last step of the call for
      emcee's in-memory one (which keeps only the last). A ``State`` without
      it continues the generator where it is, which is the same state.
    """

    def sample(self, initial_state, log_prob0=None, rstate0=None, blobs0=None, iterations=1, tune=False,
               skip_initial_state_check=False, thin_by=1, thin=None, store=True, progress=False,
               progress_kwargs=None):
        plain = (log_prob0 is None and rstate0 is None and blobs0 is None and not tune and thin_by == 1
                 and thin is None and store and not progress and iterations is not None and self.pool is None)
        if not plain:
            yield from super().sample(initial_state, log_prob0=log_prob0, rstate0=rstate0, blobs0=blobs0,
                                      iterations=iterations, tune=tune,
                                      skip_initial_state_check=skip_initial_state_check, thin_by=thin_by,
                                      thin=thin, store=store, progress=progress, progress_kwargs=progress_kwargs)
            return
        from emcee.ensemble import walkers_independent
        from emcee.model import Model

        state = emcee.State(initial_state, copy=True)
        if np.shape(state.coords) != (self.nwalkers, self.ndim):
            raise ValueError(f"incompatible input dimensions {np.shape(state.coords)}")
        if not skip_initial_state_check and not walkers_independent(state.coords):
            raise ValueError("Initial state has a large condition number. Make sure that your walkers are linearly "
                             "independent for the best performance")
        self.random_state = state.random_state
        if state.log_prob is None:
            state.log_prob, state.blobs = self.compute_log_prob(state.coords)
        if np.shape(state.log_prob) != (self.nwalkers,):
            raise ValueError("incompatible input dimensions")
        if np.any(np.isnan(state.log_prob)):
            raise ValueError("The initial log_prob was NaN")
        self.backend.grow(iterations, state.blobs)
        model = Model(self.log_prob_fn, self.compute_log_prob, map, self._random)
        cdf = np.cumsum(self._weights, dtype=float)
        cdf /= cdf[-1]
        every_step = type(self.backend) is not emcee.backends.Backend
        for i in range(int(iterations)):
            move = self._moves[int(cdf.searchsorted(self._random.random_sample(), side="right"))]
            state, accepted = move.propose(model, state)
            state.random_state = self.random_state if every_step or i == iterations - 1 else None
            self.backend.save_step(state, accepted)
            yield state

    def compute_log_prob(self, coords):
        if not (self.vectorize and not self.params_are_named):
            return super().compute_log_prob(coords)
        if not np.isfinite(coords).all():  # one pass in the usual case; then emcee's messages
            if np.any(np.isinf(coords)):
                raise ValueError("At least one parameter value was infinite")
            raise ValueError("At least one parameter value was NaN")
        out = self.log_prob_fn(coords)
        if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == (len(coords),)):
            return super().compute_log_prob(coords)
        if np.isnan(out).any():
            raise ValueError("Probability function returned NaN")
        return out, None


def seeded_ensemble(n_walkers: int, log_density, moves, seed_seq: np.random.SeedSequence,
                    backend=None) -> emcee.EnsembleSampler:
    """An :class:`Ensemble` (vectorized) whose random state comes from ``seed_seq``."""
    saved = np.random.get_state()  # noqa: NPY002 -- emcee reads the legacy global generator
    try:
        np.random.seed(seed_seq.generate_state(1, dtype=np.uint32)[0])  # noqa: NPY002
        return Ensemble(n_walkers, log_density.ndim, log_density, moves=moves, vectorize=True, backend=backend)
    finally:
        np.random.set_state(saved)  # noqa: NPY002


class DeferredInterrupt:
    """Turn the first Ctrl-C (SIGINT) into a flag checked after every step.

    The step in progress is completed (and saved by a backend) and the run
    then raises ``KeyboardInterrupt`` at a step boundary, instead of inside
    the likelihood (where emcee would print the whole ensemble). A second
    Ctrl-C interrupts at once. Only installed in the main thread.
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


def progress_bar(progress, max_steps: int, initial: int):
    """A tqdm bar (None when off; ``progress=None``: on when stderr is a terminal).

    The bar has no total: when the chain stops depends on the stopping rule,
    not on ``max_steps`` (a converged run ends at a few per cent of it), so a
    percentage or an ETA would be wrong. It counts steps and shows, after
    every check, how far the rule is (:func:`rule_progress`); ``max_steps``
    is in its label.
    """
    if progress is None:
        progress = bool(getattr(sys.stderr, "isatty", lambda: False)())
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=None, initial=initial, desc=f"sampling (at most {max_steps} steps)", unit="step",
                dynamic_ncols=True, leave=True)


def rule_progress(rule: StoppingRule, it: int, tau, diag: dict, done: bool) -> str:
    """The progress bar's postfix after a check: tau, the chain length in tau against the rule's, R-hat, ESS."""
    tau_max = float(np.max(tau))
    parts = [f"tau={tau_max:.1f}", f"{it / tau_max:.0f}/{rule.n_tau:g} tau" if np.isfinite(tau_max) and tau_max > 0
             else "tau not yet estimated"]
    if "r_hat" in diag:
        parts.append(f"R-hat {diag['r_hat']:.3f}" + (f"/{rule.max_rhat:g}" if rule.max_rhat is not None else ""))
    if "ess_bulk" in diag:
        parts.append(f"ESS {diag['ess_bulk']:.0f}" + (f"/{rule.min_ess:g}" if rule.min_ess is not None else ""))
    if done:
        parts.append("converged")
    elif it >= rule.max_steps:
        parts.append("max_steps reached")
    return ", ".join(parts)


@dataclass
class RunLog:
    """What :func:`run_until_rule` did: the rule met, ``(iteration, tau)`` at every check, seconds."""

    done: bool
    history: list = field(default_factory=list)
    wall_s: float = 0.0


def run_until_rule(sampler: emcee.EnsembleSampler, state, rule: StoppingRule, *, done: bool = False,
                   tau_prev=None, progress=False, backend=None) -> RunLog:
    """Step ``sampler`` from ``state`` until ``rule`` is met or ``max_steps`` reached.

    ``done`` and ``tau_prev`` are the state of the last check of a resumed
    chain (:meth:`~bayes_bw.diagnostics.StoppingRule.state_at`).
    """
    it = int(sampler.iteration)
    log = RunLog(done=done)
    t0 = time.perf_counter()
    bar = progress_bar(progress, rule.max_steps, it)
    interrupt = DeferredInterrupt()
    try:
        interrupt.install()
        while not log.done and it < rule.max_steps:
            target = rule.next_check(it)
            for new_state in sampler.sample(state, iterations=target - it, progress=False,
                                            skip_initial_state_check=it > 0):
                state = new_state
                if bar is not None:
                    bar.update(1)
                if interrupt.requested:
                    raise KeyboardInterrupt
            it = target
            if it % rule.check_every == 0:
                log.done, tau_now, diag = rule.check(sampler.get_chain(), tau_prev, log_prob=sampler.get_log_prob())
                log.history.append((it, tau_now))
                if bar is not None:
                    bar.set_postfix_str(rule_progress(rule, it, tau_now, diag, log.done), refresh=False)
                tau_prev = tau_now
        if bar is not None and not log.done and it >= rule.max_steps and it % rule.check_every:
            bar.set_postfix_str("max_steps reached (no check at this step)", refresh=False)
    finally:
        interrupt.restore()
        if backend is not None:
            backend.flush()
        if bar is not None:
            bar.close()
    log.wall_s = time.perf_counter() - t0
    return log


@dataclass
class KeptDraws:
    """The finished chain and its kept part (burn-in removed, thinned), walkers first.

    ``tau`` is *the* autocorrelation time of the run, reported everywhere
    (message, summary, ``posterior.nc``, report): that of the whole chain,
    the estimate the stopping rule's last check computed (a run stops at a
    check, so the two are the same number) and the unit of the burn-in (2 tau)
    and of the rule (50 tau). ``tau_kept``, re-estimated on the kept part, only
    sets the thinning (tau_kept / 2).
    """

    chain: np.ndarray  # (n_steps, n_walkers, ndim), every step
    log_prob: np.ndarray  # (n_steps, n_walkers)
    tau: np.ndarray  # tau of the whole chain: the run's tau
    tau_kept: np.ndarray  # tau of the kept part (the thinning)
    burn: int
    thin: int
    draws: np.ndarray  # (n_walkers, n_draws, ndim)
    lp_draws: np.ndarray  # (n_walkers, n_draws)

    @property
    def n_steps(self) -> int:
        return int(self.chain.shape[0])

    @property
    def tau_all(self) -> np.ndarray:
        """The same as ``tau`` (the whole chain's)."""
        return self.tau

    @property
    def flat(self) -> np.ndarray:
        """Kept draws of every walker, shape (n_walkers * n_draws, ndim)."""
        return self.draws.reshape(-1, self.draws.shape[-1])

    def acceptance(self, start: np.ndarray) -> np.ndarray:
        """Per walker and kept draw, the fraction of accepted proposals since the previous kept draw."""
        acc_step = step_acceptance(self.chain, start).astype(float)
        n_walkers = self.chain.shape[1]
        idx = np.arange(self.burn, self.n_steps, self.thin)
        lo_idx = np.maximum(idx - self.thin + 1, 0)
        csum = np.concatenate([np.zeros((1, n_walkers)), np.cumsum(acc_step, axis=0)])
        return ((csum[idx + 1] - csum[lo_idx]) / (idx + 1 - lo_idx)[:, None]).T


def kept_draws(sampler: emcee.EnsembleSampler) -> KeptDraws:
    """Burn-in and thinning of the sampler's chain (:func:`~bayes_bw.diagnostics.kept_part`)."""
    chain = sampler.get_chain()
    log_prob = sampler.get_log_prob()
    tau_all = integrated_time(chain)
    burn, tau_kept, thin = kept_part(chain, tau_all, arrival(log_prob))
    return KeptDraws(chain=chain, log_prob=log_prob, tau=tau_all, tau_kept=tau_kept, burn=burn, thin=thin,
                     draws=np.transpose(chain[burn::thin], (1, 0, 2)), lp_draws=log_prob[burn::thin].T)


def in_parameters(kept: KeptDraws, target) -> KeptDraws:
    """``kept`` (in the sampling coordinates of ``target``, a ``SampledTarget``) in the paper's parameters.

    The chain and the draws are mapped by ``target.from_sampling`` and the
    log-probabilities become those of the paper's parameters (the
    log-Jacobian subtracted); repeated rows stay equal, so acceptance counts
    are unchanged.
    """
    def conv(a):
        return target.from_sampling(a.reshape(-1, a.shape[-1])).reshape(a.shape)

    return KeptDraws(chain=conv(kept.chain), log_prob=target.log_theta_density(kept.chain, kept.log_prob),
                     tau=kept.tau, tau_kept=kept.tau_kept, burn=kept.burn, thin=kept.thin, draws=conv(kept.draws),
                     lp_draws=target.log_theta_density(kept.draws, kept.lp_draws))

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

Compiled blocks of steps
------------------------
:class:`Ensemble` runs its steps in blocks (:func:`run_block`) when it can
(:func:`block_plan`): its moves are this module's DE and DE snooker moves and
its log-density a compiled one
(:class:`~bayes_bw.likelihood._compiled.CompiledDensity`). For a block of up
to :data:`BLOCK` steps,

1. every random number the steps consume is drawn first, by the same
   ``RandomState`` calls in the same order as emcee's loop makes them (the
   move of each step, the shuffle into sub-ensembles, the DE pair indices and
   scale factors or the snooker draws, the uniforms of the accept/reject
   step, whose ``log`` numpy takes as in emcee): none depends on a
   log-density, so drawing them ahead leaves the generator where emcee's
   loop leaves it;
2. one compiled call (:func:`_advance`) runs the DE half-steps: the proposal
   (emcee's operations, no fused multiply-add), the log-density
   (:func:`~bayes_bw.likelihood._compiled.density_one_grid`: the same numbers
   as the Python call), the accept/reject comparison and the update;
3. it hands back to Python a DE half-step whose log-density needs the Python
   path (a row outside the support, rows on different grids, a blow-up to
   retry; when all rows need one other grid, the half-step is re-run compiled
   on it), and every snooker step: its four sub-ensembles' proposals are
   compiled (:func:`_snooker_q`; its dots in order with fused multiply-adds,
   which is numpy's BLAS ``dot`` for short vectors here, checked at run time
   by :func:`_fma_dot_matches`, else :class:`DESnookerMove`'s numpy), the
   ``log`` of their metropolis term taken by numpy (its SIMD ``log`` and the
   C library's differ in the last bit), the log-density and accept/reject
   compiled (:func:`_accept_compiled`).

Same seed, same chain as emcee's ``EnsembleSampler`` with emcee's ``DEMove``
and the corrected snooker move (:class:`DESnookerMove`; emcee 3.1.6's own
snooker does not leave the target invariant), bit for bit, log-probabilities,
acceptances and final random state included (``tests/test_sampler.py``). What it saves is the Python of every half-step:
before, numpy calls and emcee's bookkeeping took about half as much CPU time
as the kernel's 16 rows (0.35 ms on the canonical case). The kernel is called
through its parallel region (:data:`PARALLEL_KERNEL`), as before. A Ctrl-C
during a block stops the run at the block's first step (every step's random
state is kept for a file backend, so a resumed run continues the same chain).

Size: about 900 lines, the run loop and the compiled blocks of steps; the
blocks replay the moves' own draws and arithmetic, which live here.
"""

from __future__ import annotations

import functools
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import emcee
import numba
import numpy as np

from .diagnostics import StoppingRule, arrival, integrated_time, kept_part, step_acceptance
from .likelihood import SampledTarget
from .likelihood._compiled import CompiledDensity, density_one_grid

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
        chosen, perm = _snooker_draws(random, s.shape[0], [len(cj) for cj in c])
        return _snooker_proposal(s, c, chosen, perm, self.gammas)


def _snooker_proposal(s, c, chosen, perm, gammas):
    """The snooker proposal and its log factor from the draws ``(chosen, perm)`` of :func:`_snooker_draws`."""
    ndim = s.shape[1]
    offsets = np.cumsum([0] + [len(cj) for cj in c])[:-1]
    rows = offsets[perm] + np.take_along_axis(chosen, perm, axis=1)
    picks = np.concatenate(c, axis=0)[rows]  # (ns, 3, ndim): picks[i, k] = c[perm[k]][chosen[perm[k]]]
    z, z1, z2 = picks[:, 0], picks[:, 1], picks[:, 2]
    delta = s - z
    norm = np.sqrt(_row_dots(delta, delta))  # np.linalg.norm of a vector is sqrt(x.dot(x))
    u = delta / norm[:, None]  # the unit vector along s - z (emcee 3.1.6: delta / sqrt(norm))
    q = s + u * gammas * (_row_dots(u, z1) - _row_dots(u, z2))[:, None]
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
      it continues the generator where it is, which is the same state. Where
      :func:`block_plan` applies, the steps run in compiled blocks (see the
      module notes), each step still saved and yielded.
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
        plan = block_plan(self, state)
        if plan is not None:
            yield from self._blocks(plan, state, int(iterations), every_step)
            return
        for i in range(int(iterations)):
            move = self._moves[int(cdf.searchsorted(self._random.random_sample(), side="right"))]
            state, accepted = move.propose(model, state)
            state.random_state = self.random_state if every_step or i == iterations - 1 else None
            self.backend.save_step(state, accepted)
            yield state

    def _blocks(self, plan, state, iterations: int, every_step: bool):
        """The steps of ``sample`` in compiled blocks (:mod:`bayes_bw._steps`): the same chain, states and
        backend records as the step-by-step loop."""
        coords = np.array(state.coords, dtype=float)
        log_prob = np.array(state.log_prob, dtype=float)
        done = 0
        while done < iterations:
            n = min(BLOCK, iterations - done)
            chain, lps, acc, states = run_block(plan, coords, log_prob, n, every_step)
            for i in range(n):
                last = done + i == iterations - 1
                rs = states[i] if every_step else (self.random_state if last else None)
                step = emcee.State(chain[i], log_prob=lps[i], random_state=rs)
                self.backend.save_step(step, acc[i])
                yield step
            done += n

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


# --------------------------------------------------------------------------
# Compiled blocks of steps
# --------------------------------------------------------------------------
# (see the module notes)
_SAMPLED_CALL = SampledTarget.__call__

#: Whether a block's kernel calls go through the kernel's parallel region (as the Python path's do) or run on
#: the calling thread: the same numbers either way. The parallel region: under a load average of 30-50 on the
#: 2 cores about the same CPU time and 0.3-0.5 of the calling thread's wall time (a process that never sleeps
#: gets a smaller share of busy cores; ``benchmarks/results/bench_posterior_blocks.txt``).
PARALLEL_KERNEL = True

#: Steps drawn and run per compiled call (at most; the run loop asks for the steps to its next check).
BLOCK = 100

#: The kind of a step in a block: DE (compiled) or a step Python takes (the snooker move).
_DE, _PYTHON_STEP = 0, 1
#: Why :func:`_advance` stopped at a half-step (a positive value: the substeps of the grid its rows need).
_WHY_STEP, _WHY_NONFINITE, _WHY_DENSITY = -3, -2, -1


class BlockPlan:
    """What the blocks of an :class:`Ensemble` need: its moves, generator and compiled density.

    Built by :func:`block_plan`; holds the move mixture's cumulative weights,
    the sub-ensemble layout of each move, the DE pair tables, work arrays and
    the arguments of :func:`~bayes_bw.likelihood._compiled.density_one_grid`
    for the current grid.
    """

    def __init__(self, sampler, density: CompiledDensity, coords: np.ndarray):
        self.sampler = sampler
        self.random = sampler._random
        self.density = density
        self.moves = list(sampler._moves)
        self.cdf = np.cumsum(sampler._weights, dtype=float)
        self.cdf /= self.cdf[-1]
        nw, nd = coords.shape
        self.is_de = [type(m) is DEMove for m in self.moves]
        self.inds = [np.arange(nw) % m.nsplits for m in self.moves]
        for m, de in zip(self.moves, self.is_de):
            if de:
                m.setup(coords)  # emcee sets g0 at every step, from ndim only
        self.nsz = np.array([np.count_nonzero(np.arange(nw) % 2 == j) for j in range(2)], dtype=np.int64)
        self.pairs = [_nondiagonal_pairs(int(self.nsz[1 - j])) for j in range(2)]
        ns_max = int(self.nsz.max())
        self.q = np.empty((ns_max, nd))
        self.out = np.empty(ns_max)
        self.fma_dot = _fma_dot_matches(nd)
        self.grid_s = density.substeps_of(coords)
        self.dargs = density.one_grid_args(self.grid_s, PARALLEL_KERNEL)

    def use_grid(self, s: int) -> None:
        self.grid_s = int(s)
        self.dargs = self.density.one_grid_args(self.grid_s, PARALLEL_KERNEL)

    def log_prob(self, q: np.ndarray) -> np.ndarray:
        """Log-density of rows ``q``: compiled on the current grid, else the sampler's own call (which also
        raises emcee's errors for a non-finite position)."""
        q = np.ascontiguousarray(q)
        out = np.empty(q.shape[0])
        if q.shape[0] and np.isfinite(q).all():
            res = density_one_grid(q, *self.dargs, out)
            if res > 0:
                self.use_grid(res)
                res = density_one_grid(q, *self.dargs, out)
            if res == 0:
                return out
        return self.sampler.compute_log_prob(q)[0]


def block_plan(sampler, state) -> BlockPlan | None:
    """The plan of compiled blocks for ``sampler`` (an :class:`Ensemble`) at ``state``, or None
    where its steps keep the step-by-step loop: a move other than this package's DE and DE snooker moves, DE
    with other than two sub-ensembles, too few walkers for a move (emcee's error), blobs, named parameters or
    a log-density without a compiled form."""
    from emcee.ensemble import _FunctionWrapper

    fn = sampler.log_prob_fn
    if not (sampler.vectorize and not sampler.params_are_named and state.blobs is None
            and isinstance(fn, _FunctionWrapper) and not fn.args and not fn.kwargs):
        return None
    nw, nd = np.shape(state.coords)
    for m in sampler._moves:
        if type(m) not in (DEMove, DESnookerMove) or (type(m) is DEMove and m.nsplits != 2):
            return None
        if nw < 2 * nd and not m.live_dangerously:
            return None
    if not any(type(m) is DEMove for m in sampler._moves):
        return None
    if type(fn.f) is not SampledTarget or SampledTarget.__call__ is not _SAMPLED_CALL:  # (a replaced call: its own)
        return None
    density = fn.f.compiled
    if not isinstance(density, CompiledDensity) or density.ndim != nd:
        return None
    return BlockPlan(sampler, density, np.asarray(state.coords, dtype=float))


def _draw(plan: BlockPlan, n: int, every_step: bool):
    """The random draws of ``n`` steps, in emcee's order (see the notes above); the arithmetic on them (the
    sub-ensembles, the pairs' walkers, DE's scale factors, the log of the uniforms) is done on the whole block
    afterwards, element by element as emcee does it."""
    random = plan.random
    nw = plan.inds[0].size
    n0, n1 = int(plan.nsz[0]), int(plan.nsz[1])
    ns_max = plan.q.shape[0]
    kinds = np.zeros(n, dtype=np.int64)
    shuffled = np.zeros((n, nw), dtype=np.int64)
    raw = np.zeros((n, 2, ns_max), dtype=np.int64)
    normal = np.zeros((n, 2, ns_max))
    uniform = np.ones((n, 2, ns_max))
    g0, sigma = np.zeros(n), np.zeros(n)
    python_steps: dict = {}
    states = [] if every_step else None
    for i in range(n):
        k = int(plan.cdf.searchsorted(random.random_sample(), side="right"))
        move = plan.moves[k]
        inds = plan.inds[k].copy()
        if move.randomize_split:
            random.shuffle(inds)
        if plan.is_de[k]:
            shuffled[i] = inds
            g0[i], sigma[i] = move.g0, move.sigma
            for j, ns in ((0, n0), (1, n1)):
                raw[i, j, :ns] = random.randint(0, plan.pairs[j].shape[0], size=ns)
                normal[i, j, :ns] = random.randn(ns)  # emcee's randn(ns, 1): the same draws
                uniform[i, j, :ns] = random.rand(ns)
        else:
            kinds[i] = _PYTHON_STEP
            groups = [np.flatnonzero(inds == j) for j in range(move.nsplits)]
            draws = []
            for split, walkers in enumerate(groups):
                sizes = [g.size for j, g in enumerate(groups) if j != split]
                chosen, perm = _snooker_draws(random, walkers.size, sizes)
                draws.append((chosen, perm, np.log(random.rand(walkers.size))))
            python_steps[i] = (move, groups, draws)
        if every_step:
            states.append(random.get_state())
    order = np.argsort(shuffled, axis=1, kind="stable")  # the walkers of inds == 0, then of 1, each increasing
    grp = np.zeros((n, 2, ns_max), dtype=np.int64)
    grp[:, 0, :n0], grp[:, 1, :n1] = order[:, :n0], order[:, n0:]
    pick = np.zeros((n, 2, ns_max, 2), dtype=np.int64)
    for j, ns in ((0, n0), (1, n1)):
        others = grp[:, 1 - j, :(n1 if j == 0 else n0)]
        pk = plan.pairs[j][raw[:, j, :ns]]  # (n, ns, 2): rows of the other sub-ensemble
        pick[:, j, :ns, 0] = np.take_along_axis(others, pk[:, :, 0], axis=1)
        pick[:, j, :ns, 1] = np.take_along_axis(others, pk[:, :, 1], axis=1)
    gam = g0[:, None, None] * (1 + sigma[:, None, None] * normal)
    return kinds, grp, pick, gam, np.log(uniform), python_steps, states


def _accept(plan, coords, log_prob, acc_row, walkers, q, factors, logu):
    """emcee's accept/reject of a sub-ensemble (as :class:`_VectorAcceptance`), in place."""
    new = plan.log_prob(q)
    took = factors + new - log_prob[walkers] > logu
    acc_row[walkers] = took
    coords[walkers[took]] = q[took]
    log_prob[walkers[took]] = new[took]


def _python_de_half(plan, i, j, coords, log_prob, acc, grp, pick, gam, logu):
    """A DE half-step in numpy (:class:`DEMove`'s operations) from the drawn numbers."""
    ns = int(plan.nsz[j])
    walkers = grp[i, j, :ns]
    q = coords[walkers] + gam[i, j, :ns, None] * (coords[pick[i, j, :ns, 1]] - coords[pick[i, j, :ns, 0]])
    _accept(plan, coords, log_prob, acc[i], walkers, q, np.zeros(ns), logu[i, j, :ns])


def _python_snooker_step(plan, i, step, coords, log_prob, acc):
    """A DE-snooker step as :class:`DESnookerMove` takes it, from the drawn numbers: the proposal compiled
    where the compiled dot is numpy's (:func:`_fma_dot_matches`), its ``log`` in numpy, the log-density and
    the accept/reject compiled; else all as :class:`DESnookerMove`."""
    move, groups, draws = step
    nd = coords.shape[1]
    for split, walkers in enumerate(groups):
        chosen, perm, logu = draws[split]
        if not plan.fma_dot:
            others = [coords[g] for j, g in enumerate(groups) if j != split]
            q, factors = _snooker_proposal(coords[walkers], others, chosen, perm, move.gammas)
            _accept(plan, coords, log_prob, acc[i], walkers, q, factors, logu)
            continue
        others = [g for j, g in enumerate(groups) if j != split]
        offsets = np.cumsum([0] + [g.size for g in others])[:-1]
        zrows = np.concatenate(others)[offsets[perm] + np.take_along_axis(chosen, perm, axis=1)]  # z, z1, z2
        ns = walkers.size
        q, a, b = plan.q[:ns], np.empty(ns), np.empty(ns)
        _snooker_q(coords, walkers, zrows, float(move.gammas), q, a, b)
        factors = (nd - 1.0) * (np.log(a) - np.log(b))  # the metropolis term, numpy's log as the numpy move's
        res = _accept_compiled(coords, log_prob, acc[i], walkers, q, factors, logu, *plan.dargs)
        if res > 0 and res != plan.grid_s:
            plan.use_grid(res)
            res = _accept_compiled(coords, log_prob, acc[i], walkers, q, factors, logu, *plan.dargs)
        if res != 0:
            _accept(plan, coords, log_prob, acc[i], walkers, q.copy(), factors, logu)


@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def _fma_dot(x, y):
    """``x.dot(y)`` as BLAS takes it for short vectors: in order, each term a fused multiply-add."""
    acc = 0.0
    for j in range(x.shape[0]):
        acc += x[j] * y[j]
    return acc


@numba.njit(cache=True, nogil=True)
def _fma_dots(a, b):
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        out[i] = _fma_dot(a[i], b[i])
    return out


@functools.cache
def _fma_dot_matches(nd: int) -> bool:
    """Whether :func:`_fma_dot` gives numpy's ``dot`` (the BLAS of this machine) for ``nd``-vectors, bit for
    bit, on 2000 random pairs of mixed scales (where it does not, the snooker proposal stays in numpy)."""
    rng = np.random.default_rng(20261215)
    x = rng.standard_normal((2000, nd)) * np.exp(rng.uniform(-8, 8, (2000, nd)))
    y = rng.standard_normal((2000, nd)) * np.exp(rng.uniform(-8, 8, (2000, nd)))
    return bool(np.array_equal(_fma_dots(x, y), _row_dots(x, y)) and np.array_equal(_fma_dots(x, x), _row_dots(x, x)))


@numba.njit(cache=True, nogil=True)
def _snooker_q(coords, walkers, zrows, gammas, q, a, b):
    """:func:`_snooker_proposal`'s arithmetic for the walkers ``walkers`` with the chosen walkers ``zrows``
    (ns, 3): ``q``, and the two norms of the metropolis term (``|q - z|`` into ``a``, ``|s - z|`` into ``b``);
    the same operations in the same order (the dots by :func:`_fma_dot`)."""
    nd = coords.shape[1]
    delta = np.empty(nd)
    u = np.empty(nd)
    w = np.empty(nd)
    for i in range(walkers.shape[0]):
        s, z, z1, z2 = coords[walkers[i]], coords[zrows[i, 0]], coords[zrows[i, 1]], coords[zrows[i, 2]]
        for d in range(nd):
            delta[d] = s[d] - z[d]
        norm = math.sqrt(_fma_dot(delta, delta))
        for d in range(nd):
            u[d] = delta[d] / norm  # the unit vector along s - z
        t = _fma_dot(u, z1) - _fma_dot(u, z2)
        for d in range(nd):
            q[i, d] = s[d] + u[d] * gammas * t
        for d in range(nd):
            w[d] = q[i, d] - z[d]
        a[i] = math.sqrt(_fma_dot(w, w))
        b[i] = norm


@numba.njit(cache=True, nogil=True)
def _accept_compiled(coords, log_prob, acc_row, walkers, q, factors, logu, args, code, z0, h, v_node, v_mid,
                     sample_node, v_sample, noise_code, floor, z_obs, first, grid_s, fixed, nthreads, parallel):
    """:func:`_accept` with the log-density of :func:`~bayes_bw.likelihood._compiled.density_one_grid`;
    returns its code (nothing changed unless 0)."""
    ns = walkers.shape[0]
    for a in range(ns):
        for d in range(q.shape[1]):
            if not np.isfinite(q[a, d]):
                return -1
    out = np.empty(ns)
    res = density_one_grid(q, args, code, z0, h, v_node, v_mid, sample_node, v_sample, noise_code, floor, z_obs,
                           first, grid_s, fixed, nthreads, parallel, out)
    if res != 0:
        return res
    for a in range(ns):
        wk = walkers[a]
        took = factors[a] + out[a] - log_prob[wk] > logu[a]
        acc_row[wk] = took
        if took:
            for d in range(q.shape[1]):
                coords[wk, d] = q[a, d]
            log_prob[wk] = out[a]
    return 0


def run_block(plan: BlockPlan, coords: np.ndarray, log_prob: np.ndarray, n: int, every_step: bool):
    """``n`` steps from ``coords``, ``log_prob`` (updated in place): ``(chain (n, W, D), log_prob (n, W),
    accepted (n, W), random states of every step or None)``."""
    kinds, grp, pick, gam, logu, python_steps, states = _draw(plan, n, every_step)
    nw, nd = coords.shape
    chain = np.empty((n, nw, nd))
    lps = np.empty((n, nw))
    acc = np.zeros((n, nw), dtype=bool)
    h = 0
    while h < 2 * n:
        h, why = _advance(h, coords, log_prob, kinds, grp, plan.nsz, pick, gam, logu, acc, chain, lps, plan.q,
                          plan.out, *plan.dargs)
        if h == 2 * n:
            break
        i, j = divmod(h, 2)
        if why > 0 and why != plan.grid_s:  # every row needs another grid: run the half-step again on it
            plan.use_grid(why)
            continue
        if kinds[i] == _PYTHON_STEP:
            _python_snooker_step(plan, i, python_steps[i], coords, log_prob, acc)
            h += 2
        else:  # _WHY_DENSITY or _WHY_NONFINITE (the sampler's call raises emcee's error)
            _python_de_half(plan, i, j, coords, log_prob, acc, grp, pick, gam, logu)
            h += 1
        if h % 2 == 0:
            chain[i] = coords
            lps[i] = log_prob
    return chain, lps, acc, states


@numba.njit(cache=True, nogil=True)
def _advance(h0, coords, log_prob, kinds, grp, nsz, pick, gam, logu, acc, chain, lps, q, out, args, code, z0,
             h, v_node, v_mid, sample_node, v_sample, noise_code, floor, z_obs, first, grid_s, fixed, nthreads,
             parallel):
    """Run half-steps ``h0, h0 + 1, ...`` (step ``h // 2``, sub-ensemble ``h % 2``) of DE steps in place.

    Returns ``(half-step, why)``: ``(2 n, 0)`` when the block is done, else
    the half-step Python must take and why: a step of another move
    (``_WHY_STEP``), a non-finite proposal, the log-density's Python path,
    or the substeps (> 0) of the grid every row needs. The proposal is
    emcee's: ``s + gamma (c[p1] - c[p0])``, and the acceptance ``(0 + lp_new)
    - lp_old > log u``.
    """
    n = kinds.shape[0]
    nd = coords.shape[1]
    for hh in range(h0, 2 * n):
        i = hh // 2
        j = hh - 2 * i
        if kinds[i] != _DE:
            return hh, _WHY_STEP
        ns = nsz[j]
        qq = q[:ns]
        for a in range(ns):
            wk, p0, p1, g = grp[i, j, a], pick[i, j, a, 0], pick[i, j, a, 1], gam[i, j, a]
            for d in range(nd):
                v = coords[wk, d] + g * (coords[p1, d] - coords[p0, d])
                if not np.isfinite(v):
                    return hh, _WHY_NONFINITE
                qq[a, d] = v
        oo = out[:ns]
        res = density_one_grid(qq, args, code, z0, h, v_node, v_mid, sample_node, v_sample, noise_code, floor,
                               z_obs, first, grid_s, fixed, nthreads, parallel, oo)
        if res != 0:
            return hh, res
        for a in range(ns):
            wk = grp[i, j, a]
            if (0.0 + oo[a]) - log_prob[wk] > logu[i, j, a]:
                acc[i, wk] = True
                for d in range(nd):
                    coords[wk, d] = qq[a, d]
                log_prob[wk] = oo[a]
        if j == 1:
            chain[i] = coords
            lps[i] = log_prob
    return 2 * n, 0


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

"""An independence Metropolis--Hastings move for emcee's ensemble: every walker proposes from one fixed
multivariate Student t.

Where the posterior is close to a known Gaussian (the Laplace approximation
of a least-squares fit, as for the force-driven oscillators), a proposal
drawn from that Gaussian's heavier-tailed relative, independently of the
walker's position, is accepted most of the time and gives draws that are
nearly uncorrelated from step to step, while the ensemble's differential
evolution moves need tens of steps per independent draw in seven or eight
dimensions.

The move: each walker ``x`` draws ``y ~ q``, the multivariate t with ``dof``
degrees of freedom, location ``mean`` and scale matrix ``scale`` (so its
covariance is ``dof / (dof - 2) * scale``), and accepts it with probability

.. math:: \\min\\left(1, \\frac{p(y)\\, q(x)}{p(x)\\, q(y)}\\right),

the Metropolis--Hastings ratio of a proposal that does not depend on ``x``
(Tierney 1994, "Markov chains for exploring posterior distributions",
Ann. Statist. 22). Each walker's update leaves the target invariant on its
own (the others are not used), so the product of the walkers' targets is
invariant too and the move can be mixed with the ensemble's moves
(:func:`independence_moves`). The chain is uniformly ergodic when
``p / q`` is bounded, which the t's polynomial tails give against a target
with Gaussian tails; where ``p / q`` is large (the target wider than the
proposal) the walkers stick and the ensemble's moves take over.

Random numbers come from the ensemble's own generator (emcee's
``model.random``, a ``RandomState``), so a seeded run is reproducible.

The pilot (the hysteresis sampler's default)
--------------------------------------------
:func:`run_pilot` gives the proposal of :func:`bayes_bw.sampler.sample` where
no Laplace approximation is good enough: the ensemble moves run
:data:`PILOT_STEPS` steps from the start; the t is fitted to the draws of the
second half (mean and covariance, all walkers pooled); and the fit is judged
by Pareto-smoothed importance sampling of the target against it
(:data:`PSIS_DRAWS` draws from the t; Vehtari et al. 2024, "Pareto smoothed
importance sampling", JMLR 25): when the Pareto shape ``k_hat`` is below
:data:`K_HAT_MAX` (``p / q`` has a finite variance in practice) and the
importance-sampling efficiency is at least :data:`MIN_ESS_FRACTION` (the t not
much wider than the target), the independence move joins the mixture at
:data:`INDEPENDENCE_WEIGHT`; otherwise
(a pilot still far from the posterior, a curved or multimodal posterior the t
does not cover) the ensemble moves run alone. The chain then starts afresh
from the pilot's last positions. The pilot's draws are not part of the chain:
the proposal is fixed before the chain begins, so the chain is a
time-homogeneous Markov chain and every diagnostic applies to it unchanged.
On the canonical case the autocorrelation time falls from about 28 steps
to 3-6 (README, "Sampler").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import emcee
import numpy as np

__all__ = ["IndependenceMove", "independence_moves", "INDEPENDENCE_WEIGHT", "T_DOF", "Pilot", "run_pilot",
           "PILOT_STEPS", "PSIS_DRAWS", "K_HAT_MAX", "MIN_ESS_FRACTION", "pilot_line"]

#: Degrees of freedom of the proposal: heavier tails than the Gaussian, covariance 1.25 times the scale.
T_DOF = 10.0
#: Share of the steps that use the independence move in :func:`independence_moves`.
INDEPENDENCE_WEIGHT = 0.8
#: Steps of the pilot run whose second half the proposal is fitted to (canonical case: tau 3.3-4.5 of the
#: chain after a pilot of 200 steps against 5.3-5.7 after 100; 300 gained little more).
PILOT_STEPS = 200
#: Draws from the fitted proposal that judge it (PSIS of the target against it).
PSIS_DRAWS = 400
#: The independence move is used when the Pareto shape of the importance ratios is below this (Vehtari
#: et al.'s threshold beyond which importance-sampling estimates are unreliable).
K_HAT_MAX = 0.7
#: ... and when the importance-sampling efficiency (ESS / draws of the smoothed weights) is at least this:
#: a proposal much wider than the target (a pilot still spread over the prior) has a small k_hat but accepts
#: rarely.
MIN_ESS_FRACTION = 0.2


class IndependenceMove(emcee.moves.Move):
    """Independence Metropolis--Hastings with a multivariate Student t proposal (see the module notes).

    Parameters
    ----------
    mean : array_like, shape (k,)
        Location of the proposal.
    scale : array_like, shape (k, k)
        Scale matrix, symmetric positive definite (for ``dof = 10`` the
        proposal's covariance is 1.25 times it).
    dof : float
        Degrees of freedom, > 2.
    """

    def __init__(self, mean, scale, dof: float = T_DOF):
        mean = np.asarray(mean, dtype=float)
        scale = np.asarray(scale, dtype=float)
        if mean.ndim != 1 or mean.size == 0 or not np.all(np.isfinite(mean)):
            raise ValueError(f"mean must be a finite 1-d array, got shape {mean.shape}")
        k = mean.size
        if scale.shape != (k, k) or not np.all(np.isfinite(scale)):
            raise ValueError(f"scale must be a finite ({k}, {k}) matrix, got shape {scale.shape}")
        if not np.allclose(scale, scale.T, rtol=1e-10, atol=0.0):
            raise ValueError("scale must be symmetric")
        try:
            self.chol = np.linalg.cholesky(scale)
        except np.linalg.LinAlgError:
            raise ValueError("scale must be positive definite") from None
        dof = float(dof)
        if not (math.isfinite(dof) and dof > 2):
            raise ValueError(f"dof must be a finite number > 2, got {dof!r}")
        self.mean, self.scale, self.dof = mean, scale, dof
        self.ndim = k
        self._chol_inv = np.linalg.inv(self.chol)
        self._log_norm = (math.lgamma(0.5 * (dof + k)) - math.lgamma(0.5 * dof) - 0.5 * k * math.log(dof * math.pi)
                          - float(np.sum(np.log(np.diag(self.chol)))))

    def log_density(self, x) -> np.ndarray:
        """``log q(x)`` of rows ``x`` (normalised)."""
        w = (np.atleast_2d(x) - self.mean) @ self._chol_inv.T
        return self._log_norm - 0.5 * (self.dof + self.ndim) * np.log1p(np.sum(w * w, axis=1) / self.dof)

    def draw(self, n: int, random) -> np.ndarray:
        """``n`` proposal rows from ``random`` (a ``RandomState``: ``randn``, then ``chisquare``)."""
        z = random.randn(n, self.ndim)
        g = random.chisquare(self.dof, size=n) / self.dof
        return self.mean + (z @ self.chol.T) / np.sqrt(g)[:, None]

    def propose(self, model, state):
        nwalkers, ndim = state.coords.shape
        if ndim != self.ndim:
            raise ValueError(f"the proposal has {self.ndim} coordinates, the walkers {ndim}")
        q = self.draw(nwalkers, model.random)
        new_log_probs, new_blobs = model.compute_log_prob_fn(q)
        with np.errstate(invalid="ignore"):  # -inf - -inf: both outside the prior, rejected below
            lnpdiff = (new_log_probs - state.log_prob) + (self.log_density(state.coords) - self.log_density(q))
        accepted = np.log(model.random.rand(nwalkers)) < np.where(np.isnan(lnpdiff), -np.inf, lnpdiff)
        new_state = emcee.State(q, log_prob=new_log_probs, blobs=new_blobs)
        return self.update(state, new_state, accepted), accepted


def independence_moves(mean, scale, others, dof: float = T_DOF, weight: float = INDEPENDENCE_WEIGHT) -> list[tuple]:
    """The independence move (share ``weight`` of the steps) mixed with ``others``.

    ``others`` is ``[(move, weight), ...]`` (the package's default DE and
    snooker moves, :func:`bayes_bw._run.default_moves`, for the oscillator
    posterior), rescaled to share ``1 - weight`` in their proportions: moves
    that adapt to the ensemble where the proposal fits the posterior badly.
    """
    weight = float(weight)
    if not 0 < weight <= 1:
        raise ValueError(f"weight must be in (0, 1], got {weight!r}")
    moves = [(IndependenceMove(mean, scale, dof), weight)]
    total = float(sum(w for _, w in others))
    if weight < 1:
        if not total > 0:
            raise ValueError("others must hold at least one move of positive weight when weight < 1")
        moves += [(m, (1 - weight) * w / total) for m, w in others]
    return moves


@dataclass
class Pilot:
    """What :func:`run_pilot` found: where the chain starts, and the proposal (when it is used).

    Attributes
    ----------
    positions : ndarray, shape (n_walkers, ndim)
        The pilot's last positions (sampling coordinates): the chain's start.
    mean, scale : ndarray or None
        Location and scale matrix of the fitted t (None when the fit failed).
    k_hat : float
        Pareto shape of the importance ratios target / proposal (nan when not computed).
    steps : int
        Steps of the pilot run.
    used : bool
        The independence move is in the chain's mixture (``k_hat < K_HAT_MAX`` and
        ``ess_fraction >= MIN_ESS_FRACTION``).
    ess_fraction : float
        Importance-sampling efficiency of the proposal: ESS of the smoothed weights / draws.
    wall_s : float
        Seconds the pilot took (its run and the judgement of the proposal).
    """

    positions: np.ndarray
    mean: np.ndarray | None
    scale: np.ndarray | None
    k_hat: float
    steps: int
    used: bool
    dof: float = T_DOF
    weight: float = INDEPENDENCE_WEIGHT
    ess_fraction: float = float("nan")
    wall_s: float = 0.0

    def moves(self, ensemble) -> list[tuple]:
        """The chain's move mixture: ``ensemble`` (``[(move, weight), ...]``), with the independence move
        when it is used."""
        if not self.used:
            return list(ensemble)
        return independence_moves(self.mean, self.scale, ensemble, dof=self.dof, weight=self.weight)

    def describe(self) -> dict:
        """The pilot in a run's attributes (JSON types)."""
        k = float(self.k_hat)
        e = float(self.ess_fraction)
        return {"steps": int(self.steps), "k_hat": k if math.isfinite(k) else None, "k_hat_max": K_HAT_MAX,
                "ess_fraction": e if math.isfinite(e) else None, "min_ess_fraction": MIN_ESS_FRACTION,
                "independence": bool(self.used), "dof": float(self.dof), "weight": float(self.weight),
                "wall_s": float(self.wall_s)}

    def to_dict(self) -> dict:
        """Everything a resumed chain needs to rebuild the same moves (JSON types)."""
        out = self.describe()
        out["mean"] = None if self.mean is None else [float(v) for v in self.mean]
        out["scale"] = None if self.scale is None else [[float(v) for v in row] for row in self.scale]
        return out

    @classmethod
    def from_dict(cls, d, ndim: int, what: str = "the stored pilot") -> Pilot:
        """The pilot of :meth:`to_dict` read back from an untrusted source: ``ValueError`` naming ``what``."""
        if not isinstance(d, dict):
            raise ValueError(f"{what} is not a mapping")
        used = d.get("independence")
        if not isinstance(used, bool):
            raise ValueError(f"{what}: 'independence' must be true or false, got {used!r}")
        try:
            steps = int(d.get("steps", 0))
            dof = float(d.get("dof", T_DOF))
            weight = float(d.get("weight", INDEPENDENCE_WEIGHT))
            k_hat = float("nan") if d.get("k_hat") is None else float(d["k_hat"])
            ess = float("nan") if d.get("ess_fraction") is None else float(d["ess_fraction"])
        except (TypeError, ValueError):
            raise ValueError(f"{what}: steps, dof, weight and k_hat must be numbers") from None
        mean = scale = None
        if used:
            try:
                mean = np.asarray(d.get("mean"), dtype=float)
                scale = np.asarray(d.get("scale"), dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{what}: mean and scale must be numeric arrays") from None
            if mean.shape != (ndim,) or scale.shape != (ndim, ndim):
                raise ValueError(f"{what}: mean and scale must have shapes ({ndim},) and ({ndim}, {ndim}), "
                                 f"got {mean.shape} and {scale.shape}")
            if not 0 < weight <= 1:
                raise ValueError(f"{what}: weight must be in (0, 1], got {weight!r}")
            try:
                IndependenceMove(mean, scale, dof)
            except ValueError as err:
                raise ValueError(f"{what}: {err}") from None
        return cls(positions=np.empty((0, ndim)), mean=mean, scale=scale, k_hat=k_hat, steps=steps, used=used,
                   dof=dof, weight=weight, ess_fraction=ess)


def run_pilot(sampler, u0: np.ndarray, seed_seq: np.random.SeedSequence, steps: int = PILOT_STEPS) -> Pilot:
    """The pilot run and the proposal fitted to it (see the module notes).

    Parameters
    ----------
    sampler : emcee.EnsembleSampler
        A new, vectorized sampler of the target (log-density of rows in the
        sampling coordinates) with the ensemble moves the pilot runs (and the
        chain mixes in), e.g. :func:`bayes_bw._run.seeded_ensemble` with
        :func:`bayes_bw._run.default_moves`.
    u0 : ndarray, shape (n_walkers, ndim)
        Start positions, every one with a finite log-density.
    seed_seq : numpy.random.SeedSequence
        Seeds the draws that judge the proposal.
    steps : int
    """
    import time

    t0 = time.perf_counter()
    state = sampler.run_mcmc(emcee.State(np.asarray(u0, dtype=float)), steps, progress=False)
    last = np.array(state.coords, dtype=float)
    draws = sampler.get_chain()[steps // 2 :].reshape(-1, u0.shape[1])
    mean, cov = draws.mean(axis=0), np.cov(draws.T)
    scale = np.atleast_2d(cov) * (T_DOF - 2) / T_DOF  # the t's covariance is the draws'
    try:
        move = IndependenceMove(mean, scale, T_DOF)
    except ValueError:
        return Pilot(last, None, None, float("nan"), steps, False, wall_s=time.perf_counter() - t0)
    from ._arviz import psislw

    q = move.draw(PSIS_DRAWS, np.random.RandomState(seed_seq.generate_state(1, dtype=np.uint32)[0]))
    with np.errstate(invalid="ignore", over="ignore"):
        lr = np.asarray(sampler.log_prob_fn(q), dtype=float) - move.log_density(q)
    lr = np.where(np.isfinite(lr), lr, -np.inf)
    if np.count_nonzero(np.isfinite(lr)) < PSIS_DRAWS // 2:
        return Pilot(last, mean, scale, float("inf"), steps, False, wall_s=time.perf_counter() - t0)
    lw, k_hat = psislw(np.where(np.isfinite(lr), lr, np.min(lr[np.isfinite(lr)]) - 50.0))
    k_hat, ess = float(k_hat), float(1.0 / np.sum(np.exp(2.0 * lw)) / PSIS_DRAWS)
    return Pilot(last, mean, scale, k_hat, steps, bool(k_hat < K_HAT_MAX and ess >= MIN_ESS_FRACTION),
                 ess_fraction=ess, wall_s=time.perf_counter() - t0)


def pilot_line(pilot) -> str:
    """One line on a run's pilot (the dict of :meth:`Pilot.describe`, or its JSON text), for the command line
    and the report; ``""`` when there is none or it cannot be read."""
    import json

    if isinstance(pilot, str):
        try:
            pilot = json.loads(pilot)
        except ValueError:
            return ""
    if not isinstance(pilot, dict) or not isinstance(pilot.get("independence"), bool):
        return ""

    def num(key, fmt):
        v = pilot.get(key)
        return format(v, fmt) if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"

    judged = f"k_hat {num('k_hat', '.2f')}, efficiency {num('ess_fraction', '.2f')}"
    steps = pilot.get("steps", "?")
    if pilot["independence"]:
        w = pilot.get("weight", INDEPENDENCE_WEIGHT)
        w = w if isinstance(w, (int, float)) else INDEPENDENCE_WEIGHT
        return (f"pilot of {steps} steps; its Student t fits ({judged}): {100 * w:.0f} % independence "
                f"proposals, the rest the ensemble moves")
    return f"pilot of {steps} steps; its Student t does not fit ({judged}): the ensemble moves alone"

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
"""

from __future__ import annotations

import math

import emcee
import numpy as np

__all__ = ["IndependenceMove", "independence_moves", "INDEPENDENCE_WEIGHT", "T_DOF"]

#: Degrees of freedom of the proposal: heavier tails than the Gaussian, covariance 1.25 times the scale.
T_DOF = 10.0
#: Share of the steps that use the independence move in :func:`independence_moves`.
INDEPENDENCE_WEIGHT = 0.8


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

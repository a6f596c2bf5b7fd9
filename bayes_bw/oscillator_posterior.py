"""The posterior of a force-driven oscillator's parameters, sampled with emcee.

Likelihood: the record's y is the simulated response from rest plus white
Gaussian noise of known sd (the period-to-period estimate of
:func:`bayes_bw.oscillator_fit.fit_oscillator`),

.. math:: \\log p(y | \\theta) = -\\frac{1}{2 \\sigma^2} \\sum_i (y_i - y_i(\\theta))^2
          - N \\log \\sigma - \\frac{N}{2} \\log 2\\pi;

prior: uniform on the model's bounds (or the ones given). The log-posterior
is a picklable callable vectorized over walkers: one
:meth:`~bayes_bw.models.Oscillator.simulate_batch` call per ensemble step. A
simulation that blows up gets ``-inf``.

The walkers start from the fit's Gaussian (Laplace) approximation. On the
benchmark the posterior is nearly Gaussian (standard errors of a few tenths
of a percent), so the chain mostly checks that approximation; a run costs
one simulation of the record per walker and step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validation import as_int
from .force_record import ForceRecord
from .models.oscillator import get_oscillator
from .oscillator_fit import OscillatorFit

__all__ = ["OscillatorLogPosterior", "OscillatorChain", "sample_oscillator"]


class OscillatorLogPosterior:
    """``log p(theta | y)`` up to a constant, for rows of free parameters.

    Parameters
    ----------
    record : ForceRecord
    model : str
    free : sequence of str
        Names of the sampled parameters (columns of ``thetas``).
    fixed : dict
        Values of the others.
    bounds : dict
        ``name -> (lo, hi)`` of the uniform prior of each free parameter.
    noise_sd : float
    sim_kw : dict
        ``interpolation``, ``upsample``, ``substeps`` of the simulation.
    """

    def __init__(self, record: ForceRecord, model, free, fixed, bounds, noise_sd, sim_kw):
        self.record = record
        self.osc = get_oscillator(model)
        self.free = tuple(free)
        self.fixed = dict(fixed)
        self.lo = np.array([bounds[k][0] for k in self.free])
        self.hi = np.array([bounds[k][1] for k in self.free])
        self.noise_sd = float(noise_sd)
        self.sim_kw = dict(sim_kw)
        n = record.n_samples
        self._const = -n * math.log(self.noise_sd) - 0.5 * n * math.log(2 * math.pi)

    def full_rows(self, thetas) -> np.ndarray:
        th = np.atleast_2d(thetas)
        rows = np.empty((th.shape[0], self.osc.n_params))
        for j, k in enumerate(self.osc.param_names):
            rows[:, j] = self.fixed[k] if k in self.fixed else th[:, self.free.index(k)]
        return rows

    def __call__(self, thetas) -> np.ndarray:
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        out = np.full(th.shape[0], -np.inf)
        ok = np.all((th >= self.lo) & (th <= self.hi), axis=1)
        if not ok.any():
            return out
        y = self.osc.simulate_batch(self.full_rows(th[ok]), self.record.u, self.record.dt, **self.sim_kw)
        r = y - self.record.y[None]
        ll = -0.5 * np.sum(r * r, axis=1) / self.noise_sd**2 + self._const
        out[ok] = np.where(np.isfinite(ll), ll, -np.inf)
        return out


@dataclass(frozen=True)
class OscillatorChain:
    """Result of :func:`sample_oscillator`.

    Attributes
    ----------
    names : tuple of str
        The sampled parameters.
    chain : ndarray, shape (steps, walkers, k)
    log_prob : ndarray, shape (steps, walkers)
    acceptance : float
        Mean acceptance fraction.
    """

    names: tuple
    chain: np.ndarray
    log_prob: np.ndarray
    acceptance: float

    def draws(self, burn: int = 0) -> np.ndarray:
        """The draws after ``burn`` steps, shape ``(n, k)``."""
        return self.chain[burn:].reshape(-1, self.chain.shape[2])

    def interval(self, name: str, level: float = 0.9, burn: int = 0) -> tuple[float, float]:
        """The central ``level`` credible interval of ``name``."""
        d = self.draws(burn)[:, self.names.index(name)]
        q = (1 - level) / 2
        return float(np.quantile(d, q)), float(np.quantile(d, 1 - q))


def sample_oscillator(record: ForceRecord, fit: OscillatorFit, *, walkers: int = 16, steps: int = 500,
                      seed: int = 0, bounds: dict | None = None) -> OscillatorChain:
    """Sample the posterior with emcee, the walkers started from the fit's Laplace approximation.

    Parameters
    ----------
    record : ForceRecord
        The record the fit was made on.
    fit : OscillatorFit
        With a covariance (a fit whose Jacobian was singular has none).
    walkers, steps : int
    seed : int
        Seeds the start and emcee (through numpy's global generator, which
        emcee 3.1 copies when the sampler is built).
    bounds : dict, optional
        Uniform prior bounds (default the model's).
    """
    import emcee

    if fit.covariance is None:
        raise ValueError("the fit has no covariance (singular Jacobian); cannot start the walkers")
    walkers = as_int("walkers", walkers, minimum=2)
    steps = as_int("steps", steps, minimum=1)
    osc = get_oscillator(fit.model)
    free = tuple(fit.stderr)
    b = dict(osc.default_bounds)
    b.update(bounds or {})
    sim_kw = {k: fit.settings[k] for k in ("interpolation", "upsample", "substeps") if k in fit.settings}
    logp = OscillatorLogPosterior(record, osc, free, fit.fixed, b, fit.noise_sd, sim_kw)
    if walkers < 2 * len(free):
        raise ValueError(f"walkers must be at least twice the {len(free)} free parameters, got {walkers}")
    rng = np.random.default_rng(seed)
    mean = np.array([fit.params[k] for k in free])
    p0 = rng.multivariate_normal(mean, np.asarray(fit.covariance), size=walkers)
    # emcee copies numpy's global random state when the sampler is built: seed it there, then restore it
    saved = np.random.get_state()  # noqa: NPY002 -- emcee reads the legacy global generator
    try:
        np.random.seed(seed)  # noqa: NPY002
        sampler = emcee.EnsembleSampler(walkers, len(free), logp, vectorize=True,
                                        moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)])
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    sampler.run_mcmc(p0, steps, progress=False)
    return OscillatorChain(names=free, chain=sampler.get_chain(), log_prob=sampler.get_log_prob(),
                           acceptance=float(np.mean(sampler.acceptance_fraction)))

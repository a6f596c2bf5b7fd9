"""The posterior of a force-driven oscillator's parameters, sampled with emcee.

Likelihood: the record's y is the simulated response from rest plus
independent Gaussian noise whose model is chosen with ``noise=``:

* ``"fixed"``: white noise of known sd, the period-to-period estimate of
  :func:`bayes_bw.oscillator_fit.fit_oscillator`,

  .. math:: \\log p(y | \\theta) = -\\frac{1}{2 \\sigma^2} \\sum_i (y_i - y_i(\\theta))^2
            - N \\log \\sigma - \\frac{N}{2} \\log 2\\pi

  (the default of :func:`sample_oscillator`, whose chains it keeps);
* ``"additive"`` (the default of :func:`sample_oscillator_posterior` and
  ``bayes-bw fit``): the same with sigma sampled, log-uniform prior on
  ``[1e-4, 1] rms(y)``;
* ``"mixed"``: variance ``eps^2 y_i(theta)^2 + sigma^2``, both sampled;
* ``"eq15"``: variance ``max(eps^2 y_i(theta)^2, sigma0^2)``, eps sampled, the
  package's floor ``sigma0 = 0.06 eps_ref rms(y)`` with ``eps_ref`` the fit's
  noise sd over rms(y).

The sampled noise models are those of :mod:`bayes_bw.likelihood.noise` applied
to y (their densities, priors, moment starts and predictive draws); their
parameters are the last coordinates. ``drop_periods=K`` leaves the first K
whole periods out of the likelihood, the response still simulated from rest:
for a record that does not start at rest. A record that does (the benchmark's
estimation records) is best compared whole: see the README for the measured
difference.

Prior: uniform on the model's bounds (or the ones given). The log-posterior
is a picklable callable vectorized over walkers: one
:meth:`~bayes_bw.models.Oscillator.simulate_batch` call per ensemble step. A
simulation that blows up gets ``-inf``.

The walkers start from the fit's Gaussian (Laplace) approximation, the noise
parameters from their moment estimates at the fit (spread by their rough
sds, e.g. ``sigma / sqrt(2N)``). On the
benchmark the posterior is nearly Gaussian (standard errors of a few tenths
of a percent), so the chain mostly checks that approximation; a run costs
one simulation of the record per walker and step.

Two entry points: :func:`sample_oscillator` runs a fixed number of steps and
returns the bare chain (:class:`OscillatorChain`); :func:`sample_oscillator_posterior`
runs until the package's stopping rule (:class:`bayes_bw.diagnostics.StoppingRule`:
more than 50 tau, tau settled, R-hat and bulk ESS targets) or ``max_steps``,
drops the burn-in and thins as the hysteresis sampler does, and returns an
:class:`OscillatorPosterior` whose :meth:`~OscillatorPosterior.save` writes a
run directory (``bayes-bw fit --model oscillator-bw``). :func:`predictive_band`
is the 90 % posterior-predictive band of y for any input: the simulated y of
posterior draws plus the noise of the likelihood, drawn with each draw's
sampled noise parameters (or the fixed sd).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._io import dumps_json, write_text_atomic
from ._staging import ensure_room, staged_directory
from ._validation import as_int
from .force_record import ForceRecord
from .models.oscillator import get_oscillator
from .oscillator_fit import OscillatorFit
from .results import HDI_PROB, PosteriorDraws

__all__ = ["OscillatorLogPosterior", "OscillatorChain", "sample_oscillator", "sample_oscillator_posterior",
           "laplace_proposal",
           "OscillatorPosterior", "predictive_band", "OSCILLATOR_RUN_FILES", "N_PREDICTIVE", "OSCILLATOR_NOISE",
           "oscillator_noise_model"]


#: Noise models of the oscillator likelihood (``noise=``, ``--noise``): ``fixed`` keeps the sd of the fit.
OSCILLATOR_NOISE = ("additive", "fixed", "mixed", "eq15")


def oscillator_noise_model(noise, y, noise_sd: float):
    """The :class:`~bayes_bw.likelihood.noise.NoiseModel` of ``noise`` for a measured ``y`` (None for ``fixed``).

    ``additive`` and ``mixed`` scale the log-uniform prior of ``sigma`` to
    the rms of y; ``eq15`` (``eps |y|``) takes the package's variance floor,
    ``SIGMA0_NOISE_REL eps_ref rms(y)`` with ``eps_ref = noise_sd / rms(y)``
    (:func:`~bayes_bw.likelihood.noise.default_sigma0`).
    """
    from .likelihood.noise import NOISE_MODELS, NoiseModel, default_sigma0

    if isinstance(noise, NoiseModel):
        return noise
    if noise is None or noise == "fixed":
        return None
    if not isinstance(noise, str) or noise not in OSCILLATOR_NOISE:
        raise ValueError(f"noise must be one of {', '.join(map(repr, OSCILLATOR_NOISE))}, got {noise!r}")
    rms = float(np.sqrt(np.mean(np.asarray(y, dtype=float) ** 2)))
    if not (math.isfinite(rms) and rms > 0):
        raise ValueError("the record's y is all zero: no noise scale for the prior of the noise parameters")
    if noise == "eq15":
        return NOISE_MODELS["eq15"](default_sigma0(y, float(noise_sd) / rms))
    return NOISE_MODELS[noise](rms)


class OscillatorLogPosterior:
    """``log p(theta | y)`` up to a constant, for rows of sampled coordinates.

    Parameters
    ----------
    record : ForceRecord
    model : str
    free : sequence of str
        Names of the sampled model parameters (the first columns of ``thetas``).
    fixed : dict
        Values of the others.
    bounds : dict
        ``name -> (lo, hi)`` of the uniform prior of each free parameter.
    noise_sd : float
        The sd of the ``fixed`` noise (and the noise level the ``eq15`` floor is scaled to).
    sim_kw : dict
        ``interpolation``, ``upsample``, ``substeps`` of the simulation.
    noise : str or NoiseModel, optional
        ``None``/``"fixed"`` (default): white noise of sd ``noise_sd``;
        ``"additive"``, ``"mixed"``, ``"eq15"``: the noise models of
        :mod:`bayes_bw.likelihood.noise` applied to y, their parameters
        (:attr:`noise_names`) sampled as the last columns of ``thetas`` with
        the models' log-uniform priors.
    drop_periods : int
        Whole periods at the start of the record left out of the likelihood
        (the response is still simulated from rest over the whole record):
        for a record whose start is not the rest state the model assumes.
    """

    def __init__(self, record: ForceRecord, model, free, fixed, bounds, noise_sd, sim_kw, *, noise=None,
                 drop_periods: int = 0):
        self.record = record
        self.osc = get_oscillator(model)
        self.free = tuple(free)
        self.fixed = dict(fixed)
        self.noise_sd = float(noise_sd)
        self.sim_kw = dict(sim_kw)
        self.drop_periods = as_int("drop_periods", drop_periods, minimum=0)
        self.skip = 0
        if self.drop_periods:
            ps = record.period_samples
            if not ps or record.n_periods <= self.drop_periods:
                raise ValueError(f"drop_periods={self.drop_periods} needs a periodic record of more whole periods, "
                                 f"got {record.n_periods} (period_samples {ps})")
            self.skip = self.drop_periods * int(ps)
        self.noise = oscillator_noise_model(noise, record.y, self.noise_sd)
        self.noise_name = "fixed" if self.noise is None else self.noise.name
        self.noise_names = () if self.noise is None else tuple(self.noise.param_names)
        self.noise_priors = {} if self.noise is None else self.noise.default_priors()
        self.coords = self.free + self.noise_names
        self.lo = np.array([bounds[k][0] for k in self.free] + [self.noise_priors[k][0] for k in self.noise_names])
        self.hi = np.array([bounds[k][1] for k in self.free] + [self.noise_priors[k][1] for k in self.noise_names])
        self._y = record.y[self.skip:]
        n = self._y.size
        self._const = -n * math.log(self.noise_sd) - 0.5 * n * math.log(2 * math.pi)

    @property
    def ndim(self) -> int:
        return len(self.coords)

    @property
    def n_compared(self) -> int:
        """Samples of the record in the likelihood."""
        return int(self._y.size)

    def full_rows(self, thetas) -> np.ndarray:
        th = np.atleast_2d(thetas)
        rows = np.empty((th.shape[0], self.osc.n_params))
        for j, k in enumerate(self.osc.param_names):
            rows[:, j] = self.fixed[k] if k in self.fixed else th[:, self.free.index(k)]
        return rows

    def noise_pars(self, thetas) -> np.ndarray:
        """The noise-parameter columns of ``thetas``, shape (W, p) (p = 0 for ``fixed``)."""
        return np.atleast_2d(thetas)[:, len(self.free):len(self.coords)]

    def __call__(self, thetas) -> np.ndarray:
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        out = np.full(th.shape[0], -np.inf)
        ok = np.all((th >= self.lo) & (th <= self.hi), axis=1)
        if not ok.any():
            return out
        y = self.osc.simulate_batch(self.full_rows(th[ok]), self.record.u, self.record.dt, **self.sim_kw)
        y = y[:, self.skip:]
        if self.noise is None:
            r = y - self._y[None]
            ll = -0.5 * np.sum(r * r, axis=1) / self.noise_sd**2 + self._const
        else:
            pars = self.noise_pars(th[ok])
            with np.errstate(invalid="ignore", over="ignore"):
                ll = np.sum(self.noise.log_density(self._y, y, pars), axis=1)
            ll = ll - np.sum(np.log(pars), axis=1)  # log-uniform priors of the noise parameters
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


def _setup(record: ForceRecord, fit: OscillatorFit, walkers, bounds, noise=None, drop_periods: int = 0):
    """The log-posterior of the fit's free parameters (and the noise's) and the checked walker count."""
    if not isinstance(record, ForceRecord):
        raise TypeError(f"record must be a ForceRecord (columns t, u, y), got {type(record).__name__}")
    if not isinstance(fit, OscillatorFit):
        raise TypeError(f"fit must be an OscillatorFit (from fit_oscillator), got {type(fit).__name__}")
    if fit.covariance is None:
        raise ValueError("the fit has no covariance (singular Jacobian); cannot start the walkers")
    walkers = as_int("walkers", walkers, minimum=2)
    osc = get_oscillator(fit.model)
    free = tuple(fit.stderr)
    b = dict(osc.default_bounds)
    b.update(bounds or {})
    unknown = [k for k in b if k not in osc.param_names]
    if unknown:
        raise ValueError(f"bounds: {unknown[0]!r} is not a parameter of {osc.name} ({', '.join(osc.param_names)})")
    for k in free:
        lo, hi = (float(v) for v in b[k])
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"bounds of {k!r} must be finite with low < high, got {b[k]!r}")
    sim_kw = {k: fit.settings[k] for k in ("interpolation", "upsample", "substeps") if k in fit.settings}
    logp = OscillatorLogPosterior(record, osc, free, fit.fixed, b, fit.noise_sd, sim_kw, noise=noise,
                                  drop_periods=drop_periods)
    if walkers < 2 * logp.ndim:
        raise ValueError(f"walkers must be at least twice the {logp.ndim} sampled coordinates, got {walkers}")
    return logp, walkers


def _noise_moments(fit: OscillatorFit, logp: OscillatorLogPosterior) -> tuple[np.ndarray, np.ndarray]:
    """The noise parameters' moment estimates at the fit (inside their priors) and their rough sds."""
    if logp.noise is None:
        return np.empty(0), np.empty(0)
    y = logp.osc.simulate(logp.osc.params(fit.params), logp.record.u, logp.record.dt, **logp.sim_kw).y[logp.skip:]
    value, sd = logp.noise.moment_start(logp._y, y)
    k = len(logp.free)
    return np.clip(value, logp.lo[k:] * 1.01, logp.hi[k:] / 1.01), np.asarray(sd, dtype=float)


def _noise_start(fit: OscillatorFit, logp: OscillatorLogPosterior, walkers: int, rng) -> np.ndarray:
    """Start columns of the noise parameters: their moment estimates at the fit, spread by their rough sds."""
    if logp.noise is None:
        return np.empty((walkers, 0))
    value, sd = _noise_moments(fit, logp)
    k = len(logp.free)
    lo, hi = logp.lo[k:], logp.hi[k:]
    return np.clip(value[None] + sd[None] * rng.standard_normal((walkers, value.size)), lo * 1.001, hi / 1.001)


def laplace_proposal(fit: OscillatorFit, logp: OscillatorLogPosterior) -> tuple[np.ndarray, np.ndarray]:
    """Location and scale matrix of the independence proposal: the fit's Laplace approximation.

    The free parameters at the fit with its covariance; the noise parameters
    (last coordinates) at their moment estimates with their rough variances,
    independent of the others (block diagonal).
    """
    value, sd = _noise_moments(fit, logp)
    mean = np.concatenate([[fit.params[k] for k in logp.free], value])
    scale = np.zeros((mean.size, mean.size))
    k = len(logp.free)
    scale[:k, :k] = np.asarray(fit.covariance, dtype=float)
    scale[k:, k:] = np.diag(sd**2)
    return mean, scale


def _laplace_start(fit: OscillatorFit, free, walkers: int, rng, logp) -> np.ndarray:
    """Walkers drawn from the fit's Gaussian approximation (redrawn, a few times, where the prior is zero)."""
    mean = np.array([fit.params[k] for k in free])
    k = len(free)
    lo, hi = logp.lo[:k], logp.hi[:k]
    p0 = rng.multivariate_normal(mean, np.asarray(fit.covariance), size=walkers)
    for _ in range(20):
        bad = ~np.all((p0 >= lo) & (p0 <= hi), axis=1)
        if not bad.any():
            break
        p0[bad] = rng.multivariate_normal(mean, np.asarray(fit.covariance), size=int(bad.sum()))
    return np.column_stack([np.clip(p0, lo, hi), _noise_start(fit, logp, walkers, rng)])


def sample_oscillator(record: ForceRecord, fit: OscillatorFit, *, walkers: int = 16, steps: int = 500,
                      seed: int = 0, bounds: dict | None = None, noise="fixed",
                      drop_periods: int = 0) -> OscillatorChain:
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
    noise : str
        ``"fixed"`` (default here): white noise of the fit's sd ``fit.noise_sd``;
        ``"additive"``, ``"mixed"``, ``"eq15"``: sampled noise parameters (the
        last columns of the chain), see :class:`OscillatorLogPosterior`.
    drop_periods : int
        Whole periods at the start left out of the likelihood.
    """
    import emcee

    from ._run import default_moves

    steps = as_int("steps", steps, minimum=1)
    logp, walkers = _setup(record, fit, walkers, bounds, noise, drop_periods)
    free = logp.free
    rng = np.random.default_rng(seed)
    mean = np.array([fit.params[k] for k in free])
    p0 = rng.multivariate_normal(mean, np.asarray(fit.covariance), size=walkers)
    p0 = np.column_stack([p0, _noise_start(fit, logp, walkers, rng)])
    # emcee copies numpy's global random state when the sampler is built: seed it there, then restore it
    saved = np.random.get_state()  # noqa: NPY002 -- emcee reads the legacy global generator
    try:
        np.random.seed(seed)  # noqa: NPY002
        # the package's DE and corrected snooker moves (emcee 3.1.6's own snooker is not invariant)
        sampler = emcee.EnsembleSampler(walkers, logp.ndim, logp, vectorize=True, moves=default_moves())
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    sampler.run_mcmc(p0, steps, progress=False)
    return OscillatorChain(names=logp.coords, chain=sampler.get_chain(), log_prob=sampler.get_log_prob(),
                           acceptance=float(np.mean(sampler.acceptance_fraction)))


# --------------------------------------------------------------------------
# Until the stopping rule: the run directory's posterior
# --------------------------------------------------------------------------
#: The files of an oscillator run directory (:meth:`OscillatorPosterior.save`, ``bayes-bw fit``).
OSCILLATOR_RUN_FILES = ("posterior.nc", "summary.json", "summary.csv", "estimate.json", "corner.png", "trace.png",
                        "predictive.png", "loop.png", "report.html")
#: Posterior draws simulated for a predictive band.
N_PREDICTIVE = 400
#: Loops drawn (posterior draws) in the loop plot.
N_LOOP_DRAWS = 20


def likelihood_record(logp) -> dict:
    """The likelihood as the report shows it (``name``, ``formula``, ``noise``) of an :class:`OscillatorLogPosterior`.

    (A float is read as the sd of ``fixed`` noise on the whole record.)
    """
    if not isinstance(logp, OscillatorLogPosterior):
        noise, sd, skip, drop = None, float(logp), 0, 0
    else:
        noise, sd, skip, drop = logp.noise, logp.noise_sd, logp.skip, logp.drop_periods
    where = ("y(t; theta) simulated from rest" + (f"; the first {drop} period(s) ({skip} samples) left out of the "
                                                  "likelihood" if drop else ", every sample compared"))
    if noise is None:
        return {"name": "additive, known sd",
                "formula": f"y_i = y(t_i; theta) + e_i, e_i ~ N(0, sigma^2) independent, sigma = {sd:.4g} fixed "
                           f"(the period-to-period estimate of the fit); {where}",
                "noise": "fixed"}
    priors = "; ".join(f"{k} log-uniform on [{lo:.3g}, {hi:.3g}]" for k, (lo, hi, _) in noise.default_priors().items())
    floor = f", sigma0 = {noise.sigma0:.4g}" if noise.name == "eq15" else ""
    names = {"additive": "additive, sd sampled", "mixed": "mixed (relative and additive), sampled",
             "eq15": "relative (Eq. 15) with a floor, eps sampled"}
    return {"name": names[noise.name], "formula": f"{noise.formula('y')} independent{floor}; {priors}; {where}",
            "noise": noise.name}


def predictive_band(osc, rows, u, dt, noise_sd, *, periodic: bool = False, sim_kw: dict | None = None,
                    seed: int | None = 0, prob: float = 0.9, noise: bool = True, noise_model=None,
                    noise_pars=None):
    """The posterior-predictive band of y for the input ``u``.

    Parameters
    ----------
    osc : Oscillator
    rows : ndarray, shape (P, k)
        Full parameter rows (``osc.param_names`` order) of posterior draws.
    u : ndarray, shape (N,)
        Input force (with ``periodic``, one period of a periodic input).
    dt : float
    noise_sd : float or ndarray, shape (P,)
        Sd of the additive noise of the likelihood, added to every simulated
        y (``noise=False``: the band of the noise-free response); one per row
        for a sampled sd.
    noise_model, noise_pars : NoiseModel and ndarray (P, p), optional
        A sampled noise model and the noise parameters of each row: the noise
        of each draw is drawn from it (``noise_sd`` is then not used).
    periodic : bool
        Band of the periodic steady state instead of the response from rest.
    sim_kw : dict
        ``interpolation``, ``upsample``, ``substeps``.
    seed : int, optional
        Seed of the noise draws.
    prob : float
        Central mass of the band.

    Returns
    -------
    (lo, hi, n_finite) : (ndarray, ndarray, int)
        The ``(1 - prob)/2`` and ``(1 + prob)/2`` quantiles at every sample,
        and the number of draws whose simulation stayed finite (the others are
        left out).
    """
    from .oscillator_fit import periodic_steady_state_batch

    if not 0 < prob < 1:
        raise ValueError(f"prob must be in (0, 1), got {prob!r}")
    kw = dict(sim_kw or {})
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    if periodic:
        ys = periodic_steady_state_batch(osc, rows, u, dt, **kw)
    else:
        ys = osc.simulate_batch(rows, u, dt, **kw)
    finite = np.all(np.isfinite(ys), axis=1)
    ys = ys[finite]
    if ys.shape[0] < 10:
        raise ValueError(f"only {ys.shape[0]} of {rows.shape[0]} posterior draws give a finite response to this "
                         "input; no predictive band")
    if noise and noise_model is not None:
        pars = np.atleast_2d(np.asarray(noise_pars, dtype=float))[finite]
        ys = noise_model.draw(ys, pars, np.random.default_rng(seed))
    elif noise:
        sd = np.asarray(noise_sd, dtype=float)
        sd = sd[finite][:, None] if sd.ndim else float(sd)
        ys = ys + sd * np.random.default_rng(seed).standard_normal(ys.shape)
    lo, hi = np.quantile(ys, [0.5 * (1 - prob), 0.5 * (1 + prob)], axis=0)
    return lo, hi, int(ys.shape[0])


@dataclass(eq=False)
class OscillatorPosterior(PosteriorDraws):
    """Result of :func:`sample_oscillator_posterior`.

    Attributes
    ----------
    idata : arviz.InferenceData
        ``posterior`` (burn-in removed, thinned; walkers as chains, in the
        oscillator's parameter names), ``sample_stats`` (``lp``,
        ``acceptance_rate``), ``observed_data`` (``y``), ``constant_data``
        (``t``, ``u``); the run's settings in the attributes of the posterior
        group.
    names : tuple of str
        The sampled (free) parameters.
    model : Oscillator
    log_posterior : OscillatorLogPosterior
    chain, log_prob : ndarray
        Every step, burn-in included: shapes (n_steps, n_walkers, k) and (n_steps, n_walkers).
    tau : ndarray
        Integrated autocorrelation time of each parameter (steps), of the whole chain.
    burn, thin, n_steps, n_walkers : int
    acceptance : ndarray, shape (n_walkers,)
    converged : bool
        The stopping rule was met.
    message : str
    wall_s : float
    record : ForceRecord
    fit : OscillatorFit
        The estimate the walkers started from (``estimate.json``).
    """

    idata: object
    names: tuple
    model: object
    log_posterior: OscillatorLogPosterior
    chain: np.ndarray
    log_prob: np.ndarray
    tau: np.ndarray
    burn: int
    thin: int
    n_steps: int
    n_walkers: int
    acceptance: np.ndarray
    converged: bool
    message: str
    wall_s: float
    record: ForceRecord
    fit: OscillatorFit
    seed: int | None = None
    tau_history: list = field(default_factory=list)
    removed_stale: list = field(default_factory=list)
    #: No Dataset: the plots' truth lines come from the record (:meth:`truth_vector`).
    data: object = None

    def posterior_mean(self):
        """Posterior mean of every parameter (the fixed ones at their values), as Parameters."""
        return self.model.params(self.log_posterior.full_rows(self.flat_samples().mean(axis=0))[0])

    def truth_vector(self) -> np.ndarray | None:
        """True values of the sampled coordinates when the record carries a truth of this model, else None."""
        return truth_of(self.record.truth, self.model.name, self.names, self.log_posterior.noise_name)

    def summary(self, hdi_prob: float = HDI_PROB):
        """arviz summary of the sampled parameters with ``tau`` and ``acceptance`` columns."""
        df = super().summary(hdi_prob)
        df["acceptance"] = float(np.mean(self.acceptance))
        return df

    def summary_dict(self, hdi_prob: float = HDI_PROB) -> dict:
        """The summary as a JSON-serialisable dict (``summary.json``)."""
        df = self.summary(hdi_prob)
        keys = ("mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "ess_tail", "r_hat", "mcse_mean", "tau")
        return {
            "kind": "oscillator-posterior", "model": self.model.name,
            "params": {n: {k: float(df.loc[n, k]) for k in keys} for n in self.names},
            "fixed": dict(self.log_posterior.fixed), "hdi_prob": hdi_prob, "tau": float(np.max(self.tau)),
            "n_steps": int(self.n_steps), "n_walkers": int(self.n_walkers), "burn": int(self.burn),
            "thin": int(self.thin), "n_draws": int(self.draws.shape[0] * self.draws.shape[1]),
            "acceptance": float(np.mean(self.acceptance)), "converged": bool(self.converged),
            "message": self.message, "wall_s": float(self.wall_s), "noise_sd": float(self.log_posterior.noise_sd),
            "seed": self.seed, "simulation": dict(self.log_posterior.sim_kw), "data": self.record.name,
            "noise": noise_attrs(self.log_posterior), "drop_periods": int(self.log_posterior.drop_periods),
        }

    def draw_subset(self, n_draws: int | None = N_PREDICTIVE, seed: int | None = 0) -> np.ndarray:
        """A seeded random subset of ``n_draws`` kept draws (all when None), rows of every sampled coordinate."""
        flat = self.flat_samples()
        if n_draws is not None and n_draws < flat.shape[0]:
            flat = flat[np.random.default_rng(seed).choice(flat.shape[0], n_draws, replace=False)]
        return flat

    def parameter_rows(self, n_draws: int | None = N_PREDICTIVE, seed: int | None = 0) -> np.ndarray:
        """Full parameter rows of a seeded random subset of ``n_draws`` kept draws (all when None)."""
        return self.log_posterior.full_rows(self.draw_subset(n_draws, seed))

    def save(self, directory, *, plots: bool = True, hdi_prob: float = HDI_PROB, finish=None) -> dict:
        """Write the run directory: posterior.nc, summary.json/.csv, estimate.json and the plots.

        Written as :meth:`bayes_bw.results.PosteriorResult.save` writes a run:
        into a staging directory swapped in at the end (nothing half-written;
        run files of an earlier run that this one does not write are removed,
        other files kept). ``finish`` is called with the staging directory
        before the swap (``bayes-bw fit`` writes report.html so) and may
        return ``name -> path`` of files it added.
        """
        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise ValueError(f"output directory {str(directory)!r} exists and is not a directory")
        with staged_directory(directory, OSCILLATOR_RUN_FILES) as staged:
            try:
                out = self._write_files(staged.path, plots=plots, hdi_prob=hdi_prob)
                if finish is not None:
                    out.update(finish(staged.path) or {})
            except OSError as exc:
                name = Path(exc.filename).name if exc.filename else ""
                raise OSError(exc.errno, exc.strerror, str(staged.target / name) if name else None) from exc
        self.removed_stale = list(staged.stale)
        return {k: staged.target / Path(p).name for k, p in out.items()}

    def _write_files(self, directory: Path, *, plots: bool, hdi_prob: float) -> dict:
        from . import _arviz

        nc = directory / "posterior.nc"
        ensure_room(nc, 1.5 * sum(self.idata[g].nbytes for g in self.idata.groups()) + 1e6, nc.name)
        out = {"posterior": _arviz.to_netcdf(self.idata, nc)}
        out["summary_json"] = write_text_atomic(directory / "summary.json",
                                                dumps_json(self.summary_dict(hdi_prob), indent=2) + "\n")
        df = self.summary(hdi_prob)
        df.index.name = "param"
        out["summary_csv"] = write_text_atomic(directory / "summary.csv", df.to_csv(float_format="%.10g"))
        est = dict(self.fit.to_dict(), data=self.record.name)
        out["estimate"] = write_text_atomic(directory / "estimate.json", dumps_json(est, indent=2) + "\n")
        if plots:
            out.update(self._write_plots(directory))
        return out

    def _write_plots(self, directory: Path, dpi: int = 110) -> dict:
        from .plots import corner_plot, force_loop_plot, force_predictive_plot, save_figure, trace_plot

        truths = self.truth_vector()
        lp = self.log_posterior
        rec = self.record
        y_mean = self.model.simulate(self.posterior_mean(), rec.u, rec.dt, **lp.sim_kw).y
        sub = self.draw_subset()
        lo, hi, _ = predictive_band(self.model, lp.full_rows(sub), rec.u, rec.dt, lp.noise_sd, sim_kw=lp.sim_kw,
                                    seed=0, noise_model=lp.noise, noise_pars=lp.noise_pars(sub))  # as the report
        loops = loop_curves(self.model, self.parameter_rows(N_LOOP_DRAWS, seed=1), rec, lp.sim_kw)
        mean_loop = loop_curves(self.model, lp.full_rows(self.flat_samples().mean(axis=0)), rec, lp.sim_kw)[0]
        figs = {"corner": ("corner.png", corner_plot(self, truths=truths)),
                "trace": ("trace.png", trace_plot(self, truths=truths)),
                "predictive": ("predictive.png", force_predictive_plot(rec.t, rec.y, y_mean, lo, hi,
                                                                       title=f"{self.model.name}: {rec.name}")),
                "loop": ("loop.png", force_loop_plot(mean_loop, loops, title=f"{self.model.name}: {rec.name}"))}
        return {k: save_figure(fig, directory / name, dpi) for k, (name, fig) in figs.items()}

    def __repr__(self) -> str:
        return (f"OscillatorPosterior(model={self.model.name!r}, n_walkers={self.n_walkers}, "
                f"n_steps={self.n_steps}, tau={np.max(self.tau):.1f}, converged={self.converged})")


def truth_of(truth, model: str, names, noise: str) -> np.ndarray | None:
    """The truth of the coordinates ``names`` from a record's ``truth`` (NaN where it gives none), or None.

    The sigma of ``additive`` noise is the truth's ``noise_sd`` (of white noise
    on y); the noise parameters of ``mixed`` and ``eq15`` have no true value
    under that noise and are NaN.
    """
    truth = truth if isinstance(truth, dict) else {}
    params = truth.get("params")
    if truth.get("model") != model or not isinstance(params, dict):
        return None
    out = []
    for k in names:
        if k not in params and k not in ("sigma", "eps"):
            return None
        v = params.get(k, truth.get("noise_sd") if (k == "sigma" and noise == "additive") else math.nan)
        try:
            out.append(float(v))
        except (TypeError, ValueError):
            return None
    return np.array(out)


def loop_curves(osc, rows, record: ForceRecord, sim_kw: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(y, z)`` of each parameter row: the simulated response and ``z = u - m y'' - c y' - k y`` from it.

    z is reconstructed from the simulated displacement, velocity and
    acceleration with the row's own mass, damping and stiffness (the force
    balance of the oscillator), for the loop plot; rows that blow up are left out.
    """
    out = []
    for row in np.atleast_2d(rows):
        sim = osc.simulate(osc.params(row), record.u, record.dt, **sim_kw)
        if not sim.finite:
            continue
        p = dict(zip(osc.param_names, row))
        z = record.u - p["mass"] * sim.yddot - p["damping"] * sim.ydot - p["stiffness"] * sim.y
        out.append((sim.y, z))
    return out


def noise_attrs(logp: OscillatorLogPosterior) -> dict:
    """The noise model of a run as stored (``noise`` of posterior.nc and summary.json)."""
    out = {"name": logp.noise_name, "parameters": list(logp.noise_names)}
    if logp.noise is None:
        out["sd"] = float(logp.noise_sd)
    else:
        out["priors"] = {k: {"low": float(lo), "high": float(hi), "kind": kind}
                         for k, (lo, hi, kind) in logp.noise_priors.items()}
        out["scale" if logp.noise.name != "eq15" else "sigma0"] = float(
            logp.noise.sigma0 if logp.noise.name == "eq15" else logp.noise.scale)
    return out


def _run_attrs(logp: OscillatorLogPosterior, fit: OscillatorFit, kept, sampler, log, rule, *, converged: bool,
               message: str, seed, hdi_prob: float) -> dict:
    from ._version import __version__

    rec = logp.record
    return {
        "kind": "oscillator-posterior", "bayes_bw_version": __version__, "model": logp.osc.name,
        "names": list(logp.free), "fixed": dict(logp.fixed), "tau": kept.tau, "tau_kept": kept.tau_kept,
        "tau_history_step": [int(it) for it, _ in log.history],
        "tau_history": [[float(v) if np.isfinite(v) else None for v in t] for _, t in log.history],
        "burn": kept.burn, "thin": kept.thin, "n_steps": kept.n_steps, "n_walkers": int(kept.chain.shape[1]),
        "acceptance": np.asarray(sampler.acceptance_fraction, dtype=float), "converged": converged,
        "message": message, "wall_s": log.wall_s, "noise_sd": logp.noise_sd, "simulation": dict(logp.sim_kw),
        "prior": {"bounds": {k: {"low": float(lo), "high": float(hi),
                                 "kind": "uniform" if k in logp.free else "loguniform"}
                             for k, lo, hi in zip(logp.coords, logp.lo, logp.hi)}, "constraints": []},
        "likelihood": likelihood_record(logp), "noise": noise_attrs(logp), "noise_names": list(logp.noise_names),
        "drop_periods": logp.drop_periods, "start": "estimate", "seed": seed,
        "hdi_prob": hdi_prob, "data_name": rec.name, "period_samples": rec.period_samples, "truth": rec.truth,
        "units": rec.units, "stopping_rule": rule.describe(), "fit_success": bool(fit.success),
    }


def sample_oscillator_posterior(record: ForceRecord, fit: OscillatorFit, *, walkers: int = 32,
                                max_steps: int = 20000, seed: int = 0, bounds: dict | None = None,
                                check_every: int = 100, n_tau: float = 50.0, tau_rtol: float = 0.05,
                                max_rhat: float | None = 1.01, min_ess: float | None = 1000.0,
                                progress=False, hdi_prob: float = HDI_PROB, noise="additive",
                                drop_periods: int = 0, moves: str = "independence") -> OscillatorPosterior:
    """Sample the posterior until the stopping rule is met (or ``max_steps``), walkers from the fit's Laplace
    approximation.

    Parameters
    ----------
    record : ForceRecord
        The record the fit was made on.
    fit : OscillatorFit
        With a covariance.
    walkers : int
        At least twice the free parameters.
    max_steps, check_every, n_tau, tau_rtol, max_rhat, min_ess
        The stopping rule (:class:`bayes_bw.diagnostics.StoppingRule`),
        checked every ``check_every`` steps.
    seed : int
        Seeds the start and emcee.
    bounds : dict, optional
        Uniform prior bounds ``name -> (lo, hi)`` (default the model's).
    progress : bool or None
        A progress bar (None: when stderr is a terminal).
    noise : str
        ``"additive"`` (default): white noise whose sd ``sigma`` is sampled
        (log-uniform on ``[1e-4, 1] rms(y)``); ``"fixed"``: sd fixed at the
        fit's period-to-period estimate; ``"mixed"``: variance
        ``eps^2 y^2 + sigma^2``; ``"eq15"``: ``max(eps^2 y^2, sigma0^2)``
        (see :class:`OscillatorLogPosterior`).
    drop_periods : int
        Whole periods at the start left out of the likelihood.
    moves : {"independence", "ensemble"}
        ``"independence"`` (default): 80 % of the steps an independence
        Metropolis--Hastings move, every walker proposing from a Student t
        (10 degrees of freedom) on the fit's Laplace approximation
        (:func:`laplace_proposal`, :class:`bayes_bw._independence.IndependenceMove`),
        the rest the ensemble's DE (80 %) and snooker (20 %) moves;
        ``"ensemble"``: the ensemble's moves only (the hysteresis sampler's).

    Returns
    -------
    OscillatorPosterior
        ``converged`` says whether the rule was met.
    """
    from . import _arviz
    from ._independence import independence_moves
    from ._run import default_moves, kept_draws, run_until_rule, seeded_ensemble
    from .diagnostics import StoppingRule, late_walkers

    rule = StoppingRule.validated(max_steps=max_steps, check_every=check_every, n_tau=n_tau, tau_rtol=tau_rtol,
                                  max_rhat=max_rhat, min_ess=min_ess)
    logp, walkers = _setup(record, fit, walkers, bounds, noise, drop_periods)
    seed = as_int("seed", seed, minimum=0)
    ss_start, ss_emcee = np.random.SeedSequence(seed).spawn(2)
    p0 = _laplace_start(fit, logp.free, walkers, np.random.default_rng(ss_start), logp)
    if moves == "independence":
        moves = independence_moves(*laplace_proposal(fit, logp), default_moves())
    elif moves == "ensemble":
        moves = default_moves()
    else:
        raise ValueError(f"moves must be 'independence' or 'ensemble', got {moves!r}")
    sampler = seeded_ensemble(walkers, logp, moves, ss_emcee)
    log = run_until_rule(sampler, p0, rule, progress=progress)
    kept = kept_draws(sampler)
    message = rule.message(log.done, kept.n_steps, kept.tau, late_walkers(kept.log_prob))
    attrs = _run_attrs(logp, fit, kept, sampler, log, rule, converged=log.done, message=message, seed=seed,
                       hdi_prob=hdi_prob)
    attrs["moves"] = [f"{type(m).__name__}:{w:g}" for m, w in moves]
    idata = _arviz.build_force_inference_data(names=logp.coords, draws=kept.draws, log_prob=kept.lp_draws,
                                              acceptance=kept.acceptance(p0), y_obs=record.y, t=record.t,
                                              u=record.u, attrs=attrs)
    return OscillatorPosterior(
        idata=idata, names=logp.coords, model=logp.osc, log_posterior=logp, chain=kept.chain,
        log_prob=kept.log_prob, tau=kept.tau, burn=kept.burn, thin=kept.thin, n_steps=kept.n_steps,
        n_walkers=walkers, acceptance=np.asarray(sampler.acceptance_fraction, dtype=float), converged=log.done,
        message=message, wall_s=log.wall_s, record=record, fit=fit, seed=seed, tau_history=log.history)

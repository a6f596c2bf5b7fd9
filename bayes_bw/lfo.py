"""Approximate leave-future-out cross-validation of one record (one-step-ahead).

Under the errors-in-variables likelihood (:mod:`bayes_bw.likelihood.eiv`)
the record's log-likelihood is a sum of one-step-ahead terms
``log p(y_i | y_<i, theta)`` with ``y_i = (x~_i, z~_i)`` (the prediction-error
decomposition of the Kalman filter). The terms are not conditionally
independent given theta -- each one conditions on the past -- so PSIS-LOO on
them is not leave-one-out: leaving out sample i would change every later term.
What they do give exactly is the quantity of leave-future-out (LFO)
cross-validation: the predictive density of the next sample from the past only,

.. math:: \\mathrm{elpd}_{\\mathrm{LFO}} = \\sum_{i=L}^{N-1}
          \\log \\int p(y_i \\mid y_{<i}, \\theta)\\, p(\\theta \\mid y_{<i})\\, d\\theta ,

i.e. each sample predicted by the posterior of the samples before it (no
sample is used to predict itself or anything before it). :func:`psis_lfo` is
the approximate LFO of Bürkner, Gabry & Vehtari (2020, *Approximate
leave-future-out cross-validation for Bayesian time series models*, J. Stat.
Comput. Simul. 90(14), 2499--2523), forward variant, one step ahead: draws of
``p(theta | y_<i*)`` (a refit on the first ``i*`` samples) are reweighted to
``p(theta | y_<i)`` for ``i > i*`` with the importance ratios
``prod_{j=i*}^{i-1} p(y_j | y_<j, theta)`` -- exactly the filter's terms, since
the likelihood of a prefix is the sum of its terms -- smoothed by PSIS (Vehtari
et al. 2024); when the Pareto k of a ratio exceeds ``k_threshold`` (0.7, the
paper's choice) the posterior is refitted on the first ``i`` samples and the
reweighting restarts there. The first fit is on the first ``L`` samples.

:func:`eiv_lfo` does this for a posterior of :func:`bayes_bw.sampler.sample`
under ``likelihood="eiv"``: each refit is an emcee run (the same moves) of the
same filter -- same q, input prior, floors and initial state, set from the
whole record as constants of the likelihood -- on the first ``i`` samples
(:meth:`~bayes_bw.likelihood.eiv.EIVLikelihood.first`).

Standard errors
---------------
The per-sample terms of a model, and the per-sample differences between two
models, are serially correlated when the models are misspecified. The
standard error of a sum is reported twice: ``se_iid`` (``sqrt(n) sd``, as LOO's
``se``) and ``se`` = ``se_iid * sqrt(tau)`` with ``tau`` the integrated
autocorrelation time of the terms (:func:`emcee.autocorr.integrated_time`),
the standard error of the sum of a stationary correlated series. Ranking
decisions should use the second (:func:`elpd_difference`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import emcee
import numpy as np

from . import _arviz
from ._run import default_moves, in_parameters, kept_draws, run_until_rule, seeded_ensemble
from ._validation import as_float, as_int
from .diagnostics import StoppingRule
from .likelihood import SampledTarget
from .likelihood.eiv_target import EIVPosterior

__all__ = ["LFOResult", "psis_lfo", "eiv_lfo", "elpd_difference", "K_THRESHOLD", "LFO_REFERENCE"]

#: Pareto k above which the posterior is refitted (Bürkner, Gabry & Vehtari 2020).
K_THRESHOLD = 0.7
#: The method's reference, printed with every comparison that uses it.
LFO_REFERENCE = ("Buerkner, Gabry & Vehtari (2020), Approximate leave-future-out cross-validation for Bayesian "
                 "time series models, J. Stat. Comput. Simul. 90(14)")
#: Fits at most in one LFO (the first included).
MAX_REFITS = 30
#: Default first fit: the first quarter of the record.
DEFAULT_L_FRACTION = 0.25
#: Steps of each refit's chain (its burn-in is cut by the usual rule, the draws thinned by tau / 2).
DEFAULT_REFIT_STEPS = 1000


def _logmeanexp(a: np.ndarray, axis=0) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(m, axis=axis) + np.log(np.mean(np.exp(a - m), axis=axis))


def _tau(a: np.ndarray) -> float:
    """Integrated autocorrelation time of a series (>= 1; 1 for a series too short or constant)."""
    a = np.asarray(a, dtype=float)
    if a.size < 20 or not np.all(np.isfinite(a)) or np.std(a) == 0:
        return 1.0
    return max(1.0, float(emcee.autocorr.integrated_time(a, c=5, tol=0, quiet=True)[0]))


@dataclass
class LFOResult:
    """Approximate one-step-ahead leave-future-out of one record (:func:`psis_lfo`).

    Attributes
    ----------
    pointwise : ndarray, shape (N,)
        ``elpd_i`` of every predicted sample ``i >= L`` (NaN for ``i < L``).
    L : int
        Samples of the first fit (samples ``0 .. L-1`` are not predicted).
    pareto_k : ndarray, shape (N,)
        Pareto k of the importance ratios (NaN where the value is from a refit or ``i < L``).
    refits : list of int
        ``i`` of every fit, the first being ``L``: the posterior of the first ``i`` samples.
    k_threshold : float
    n_draws : list of int
        Draws of each fit.
    """

    pointwise: np.ndarray
    L: int
    pareto_k: np.ndarray
    refits: list
    k_threshold: float = K_THRESHOLD
    n_draws: list = field(default_factory=list)

    @property
    def predicted(self) -> np.ndarray:
        return self.pointwise[self.L:]

    @property
    def elpd(self) -> float:
        """``sum_i elpd_i`` over the predicted samples."""
        return float(np.sum(self.predicted))

    @property
    def tau(self) -> float:
        """Integrated autocorrelation time of the pointwise terms."""
        return _tau(self.predicted)

    @property
    def se_iid(self) -> float:
        """``sqrt(n) sd(elpd_i)`` (the terms taken as independent)."""
        p = self.predicted
        return float(math.sqrt(p.size) * np.std(p, ddof=1)) if p.size > 1 else math.nan

    @property
    def se(self) -> float:
        """``se_iid * sqrt(tau)``: the standard error with the terms' serial correlation."""
        return self.se_iid * math.sqrt(self.tau)

    @property
    def n_bad_k(self) -> int:
        """Predicted samples whose weights had Pareto k above the threshold (only past ``max_refits``)."""
        return int(np.sum(self.pareto_k > self.k_threshold))

    @property
    def k_max(self) -> float:
        k = self.pareto_k[np.isfinite(self.pareto_k)]
        return float(np.max(k)) if k.size else math.nan

    def to_dict(self) -> dict:
        return {"criterion": "lfo", "elpd_lfo": self.elpd, "se": self.se, "se_iid": self.se_iid, "tau": self.tau,
                "L": int(self.L), "n_predicted": int(self.predicted.size), "refits": [int(i) for i in self.refits],
                "k_threshold": self.k_threshold, "k_max": self.k_max, "n_bad_k": self.n_bad_k,
                "n_draws": [int(n) for n in self.n_draws],
                "reference": LFO_REFERENCE}


def _finite_rows(ll: np.ndarray) -> np.ndarray:
    """The terms of the draws whose filter ran (a draw with a failed filter has posterior density 0)."""
    ok = np.all(np.isfinite(ll), axis=1)
    if not np.any(ok):
        raise ValueError("the filter failed at every draw of a fit; no one-step-ahead terms to weight")
    return ll[ok]


def psis_lfo(pointwise_of: Callable[[np.ndarray], np.ndarray], refit: Callable[[int, np.ndarray | None], np.ndarray],
             n_samples: int, L: int, *, k_threshold: float = K_THRESHOLD, chunk: int = 256,
             max_refits: int = MAX_REFITS) -> LFOResult:
    """Approximate one-step-ahead LFO (forward, with refits; module notes).

    Parameters
    ----------
    pointwise_of : callable
        ``pointwise_of(draws)`` -> the one-step-ahead terms ``log p(y_j | y_<j, theta_s)`` of every
        sample, shape (S, N), for draws of shape (S, ndim).
    refit : callable
        ``refit(i, previous_draws)`` -> draws (S, ndim) of ``p(theta | y_<i)`` (the first ``i`` samples);
        ``previous_draws`` are those of the last fit (None at the first), e.g. to start its walkers.
    n_samples : int
        N.
    L : int
        The first fit's samples, ``1 <= L < N``.
    k_threshold : float
        Refit when the Pareto k of the ratios exceeds it.
    chunk : int
        Samples whose ratios are smoothed in one call.
    max_refits : int
        Fits at most (the first included); past it the reweighting goes on with Pareto k above the
        threshold, counted in :attr:`LFOResult.n_bad_k`.
    """
    n = as_int("n_samples", n_samples, minimum=2)
    L = as_int("L", L, minimum=1, maximum=n - 1)
    k_threshold = as_float("k_threshold", k_threshold, positive=True)
    elpd = np.full(n, np.nan)
    kk = np.full(n, np.nan)
    draws = refit(L, None)
    ll = _finite_rows(np.asarray(pointwise_of(draws), dtype=float))
    refits, n_draws = [L], [int(ll.shape[0])]
    elpd[L] = _logmeanexp(ll[:, L])
    i_fit, i = L, L + 1
    while i < n:
        hi = min(n, i + chunk)
        # log ratios for predicting samples i .. hi-1: sum of the terms i_fit .. i'-1
        cum = np.cumsum(ll[:, i_fit:hi], axis=1)  # column c: terms i_fit .. i_fit + c
        lr = cum[:, i - 1 - i_fit: hi - 1 - i_fit].T  # row r: ratio for sample i + r
        lw, k = _arviz.psislw(lr)
        bad = np.flatnonzero(~(k <= k_threshold)) if len(refits) < max_refits else np.array([], dtype=int)
        stop = i + (int(bad[0]) if bad.size else hi - i)
        r = np.arange(stop - i)
        if r.size:
            kk[i:stop] = k[r]
            with np.errstate(divide="ignore", invalid="ignore"):
                terms = lw[r] + ll[:, i:stop].T
                mx = np.max(terms, axis=1, keepdims=True)
                elpd[i:stop] = np.squeeze(mx, 1) + np.log(np.sum(np.exp(terms - mx), axis=1))
        if bad.size:
            draws = refit(stop, draws)
            ll = _finite_rows(np.asarray(pointwise_of(draws), dtype=float))
            refits.append(stop)
            n_draws.append(int(ll.shape[0]))
            elpd[stop] = _logmeanexp(ll[:, stop])
            i_fit, i = stop, stop + 1
        else:
            i = stop
    return LFOResult(pointwise=elpd, L=L, pareto_k=kk, refits=refits, k_threshold=k_threshold, n_draws=n_draws)


def _prefix_draws(elp: EIVPosterior, coordinates, n: int, p0: np.ndarray, *, steps: int,
                  seed_seq: np.random.SeedSequence, moves) -> np.ndarray:
    """Posterior draws of the filter on the first ``n`` samples: an emcee run of ``steps`` from ``p0``."""
    sub = EIVPosterior(elp.conditional, elp.filter.first(n))
    target = SampledTarget(sub, coordinates)
    sampler = seeded_ensemble(p0.shape[0], target, moves, seed_seq)
    rule = StoppingRule.validated(max_steps=steps, check_every=min(100, steps), n_tau=50, tau_rtol=0.05,
                                  max_rhat=None, min_ess=None)
    rule = dataclasses.replace(rule, view=lambda c: target.from_sampling(c.reshape(-1, c.shape[-1])).reshape(c.shape))
    run_until_rule(sampler, emcee.State(target.to_sampling(p0)), rule)
    return in_parameters(kept_draws(sampler), target).flat


def eiv_lfo(post, *, L: int | None = None, refit_steps: int = DEFAULT_REFIT_STEPS, seed: int | None = 0,
            k_threshold: float = K_THRESHOLD, on_refit: Callable[[int], None] | None = None) -> LFOResult:
    """Approximate one-step-ahead LFO of a posterior under the errors-in-variables likelihood.

    Parameters
    ----------
    post : PosteriorResult
        Of :func:`bayes_bw.sampler.sample` with ``likelihood="eiv"`` (its filter and coordinates are reused).
    L : int, optional
        Samples of the first fit (default a quarter of the record, :data:`DEFAULT_L_FRACTION`).
    refit_steps : int
        Steps of each refit's emcee chain (walkers as in ``post``, started at its draws or the last fit's).
    seed : int or None
        Seeds every refit (in order) and the choice of its starting draws.
    k_threshold : float
    on_refit : callable, optional
        Called as ``on_refit(i)`` before each fit.
    """
    elp = post.log_posterior
    if not isinstance(elp, EIVPosterior):
        raise ValueError(f"eiv_lfo needs a posterior of the errors-in-variables likelihood, got the "
                         f"{getattr(elp, 'name', type(elp).__name__)} likelihood")
    n = elp.n_samples
    L = int(round(DEFAULT_L_FRACTION * n)) if L is None else as_int("L", L, minimum=8, maximum=n - 1)
    refit_steps = as_int("refit_steps", refit_steps, minimum=20)
    coords = _coordinates(post, elp)
    ss = np.random.SeedSequence(seed)
    rng = np.random.default_rng(ss.spawn(1)[0])
    full = post.idata.posterior
    flat = np.column_stack([np.asarray(full[name].values, dtype=float).ravel() for name in elp.names])
    moves = default_moves()
    n_walkers = int(post.n_walkers)

    def refit(i: int, previous):
        if on_refit is not None:
            on_refit(i)
        # distinct starting rows: the snooker move divides by the distance between walkers
        pool = np.unique(flat if previous is None else previous, axis=0)
        p0 = pool[rng.choice(pool.shape[0], size=n_walkers, replace=pool.shape[0] < n_walkers)]
        if pool.shape[0] < n_walkers:
            p0 = p0 * (1 + 1e-6 * rng.standard_normal(p0.shape))
        return _prefix_draws(elp, coords, i, p0, steps=refit_steps, seed_seq=ss.spawn(1)[0], moves=moves)

    return psis_lfo(elp.filter.pointwise, refit, n, L, k_threshold=k_threshold)


def _coordinates(post, elp):
    """The sampling coordinates of the run (its stored name), else the default ones of the likelihood."""
    from .likelihood import COORDINATE_CHOICES, default_coordinates

    stored = post.idata.posterior.attrs.get("coordinates")
    if isinstance(stored, str):
        import json

        try:
            stored = json.loads(stored)
        except ValueError:
            stored = None
    kind = stored.get("name") if isinstance(stored, dict) else None
    return default_coordinates(elp.prior, elp.data_scale, kind=kind if kind in COORDINATE_CHOICES else "scale-free")


def elpd_difference(a: LFOResult, b: LFOResult) -> dict:
    """``elpd(a) - elpd(b)`` over the samples both predict, with its standard errors.

    Returns ``{"elpd_diff", "dse", "dse_iid", "tau", "n"}``: ``dse_iid = sqrt(n) sd(d_i)`` of the
    pointwise differences, ``dse = dse_iid sqrt(tau)`` with ``tau`` their integrated autocorrelation time.
    """
    if a.L != b.L or a.pointwise.shape != b.pointwise.shape:
        raise ValueError(f"the two LFO results predict different samples (L = {a.L} and {b.L}, N = "
                         f"{a.pointwise.size} and {b.pointwise.size}); compare results of one record and one L")
    d = a.predicted - b.predicted
    ok = np.isfinite(d)
    d = d[ok]
    if d.size < 2:
        return {"elpd_diff": float(np.sum(d)), "dse": math.nan, "dse_iid": math.nan, "tau": math.nan,
                "n": int(d.size)}
    dse_iid = float(math.sqrt(d.size) * np.std(d, ddof=1))
    tau = _tau(d)
    return {"elpd_diff": float(np.sum(d)), "dse": dse_iid * math.sqrt(tau), "dse_iid": dse_iid, "tau": tau,
            "n": int(d.size)}

"""Starting points of the posterior sampler: the ball around the two-stage estimate, or prior draws.

:func:`initial_positions` places the walkers of :func:`bayes_bw.sampler.sample`:
a Gaussian ball around a converged estimate (its covariance capped and mapped
into the sampling coordinates), a given point or walkers, or draws from the
prior when the estimate failed; every position has a finite log-posterior.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .exceptions import ConvergenceWarning
from .likelihood import Coordinates, LogPosterior
from .models import HysteresisModel, Parameters

__all__ = ["initial_positions", "EIVEstimate"]


def _noise_start(lp: LogPosterior, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment estimates of the sampled noise parameters at ``theta`` and their rough standard errors."""
    zs = lp.simulate(theta[None, :])[0]
    k = len(lp.prior.param_names)
    if not np.all(np.isfinite(zs)):  # the prior's geometric centre
        vals = np.sqrt(lp.prior.low[k:] * lp.prior.high[k:])
        return vals, 0.2 * vals
    vals, sds = lp.noise.moment_start(lp.z[lp.first :], zs[lp.first :])
    names = lp.noise.param_names
    keep = [i for i, n in enumerate(names) if not (n == "eps" and lp.prior.eps_fixed is not None)]
    return vals[keep], sds[keep]


def initial_positions(lp: LogPosterior, start, n_walkers: int, rng: np.random.Generator,
                      scale: float = 1.0, coordinates: Coordinates | None = None) -> tuple[np.ndarray, str]:
    """Initial walker positions for :func:`sample`.

    Parameters
    ----------
    lp : LogPosterior
    start : object
        * an estimate result (attributes ``params``, ``cov``, ``converged``):
          a Gaussian ball ``N(params, scale^2 cov)`` when it converged with a
          covariance, a ball of 1 % of each value when the covariance is
          missing, prior draws when the fit failed;
        * :class:`~bayes_bw.models.Parameters`, a mapping or an array of shape
          (k,) / (ndim,): a ball of 1 % around that point;
        * an array of shape (n_walkers, ndim): these positions;
        * ``"prior"``: draws from the prior.
        The noise parameters start at their moment estimates at the centre unless given.
    n_walkers : int
    rng : numpy.random.Generator
    scale : float
        Multiplies the ball's standard deviations.
    coordinates : Coordinates, optional
        Draw the ball in these sampling coordinates: a Gaussian in ``u`` with
        the covariance mapped by the Jacobian at the centre (so a log-sampled
        c is log-normal around the estimate and no walker starts next to c = 0,
        where m is not identified). Default: a Gaussian in the parameters.

    Returns
    -------
    positions : ndarray, shape (n_walkers, ndim)
        Every row inside the support with a finite log-posterior.
    source : str
        ``"estimate"``, ``"point"``, ``"walkers"`` or ``"prior"``.
    """
    if isinstance(start, str):
        if start != "prior":
            raise ValueError(f"start must be an estimate, a point, walker positions or 'prior', got {start!r}")
        return _finite_prior_draws(lp, n_walkers, rng), "prior"
    if isinstance(start, np.ndarray) and start.ndim == 2:
        return _given_walkers(lp, start, n_walkers), "walkers"
    centre, why = _start_centre(lp, start)
    if centre is not None:
        pos = _fill_ball(lp, centre, n_walkers, rng, scale, coordinates)
        if pos is not None:
            return pos, centre.source
        why = "no finite log-posterior near the starting point"
    warnings.warn(f"{why}; starting the walkers from prior draws", ConvergenceWarning, stacklevel=3)
    return _finite_prior_draws(lp, n_walkers, rng), "prior"


def _given_walkers(lp: LogPosterior, start: np.ndarray, n_walkers: int) -> np.ndarray:
    """Walker positions given by the caller, checked: right shape, finite log-posterior."""
    pos = np.asarray(start, dtype=float)
    if pos.shape != (n_walkers, lp.ndim):
        raise ValueError(f"start positions must have shape ({n_walkers}, {lp.ndim}) "
                         f"(n_walkers, {', '.join(lp.names)}), got {pos.shape}")
    vals = lp(pos)
    if not np.all(np.isfinite(vals)):
        bad = int(np.flatnonzero(~np.isfinite(vals))[0])
        raise ValueError(f"start position {bad} has a log-posterior of -inf (outside the prior support "
                         "or the simulation blows up)")
    return pos


@dataclass
class _Centre:
    """Centre of the start ball: theta (k,), the noise parameters (or None: moment estimates), covariance, source."""

    theta: np.ndarray
    noise: np.ndarray | None
    cov: Any
    source: str


def _start_centre(lp: LogPosterior, start) -> tuple[_Centre | None, str]:
    """The centre of the start ball, or ``(None, why)`` when the walkers must start from the prior."""
    k = len(lp.prior.param_names)
    ndim = lp.ndim
    noise_names = lp.prior.noise_names
    lo, hi = lp.prior.low, lp.prior.high
    cov = None
    if hasattr(start, "params") and hasattr(start, "converged"):
        if not start.converged or start.params is None:
            return None, f"the two-stage estimate did not converge ({getattr(start, 'message', '')})"
        centre = lp.model.params(start.params).to_array()
        cov = getattr(start, "cov", None)
        source = "estimate"
    else:
        if isinstance(start, (Parameters, Mapping)):
            centre = lp.model.params(start).to_array()
        else:
            centre = np.asarray(start, dtype=float).ravel()
            if centre.shape not in ((k,), (ndim,)):
                with_noise = f" or {ndim} with {', '.join(noise_names)}" if noise_names else ""
                raise ValueError(f"start point must have {k} values ({', '.join(lp.prior.param_names)})"
                                 f"{with_noise}, got {centre.shape}")
        source = "point"
    noise0 = None
    if centre.size == ndim and noise_names:
        noise0 = centre[k:].copy()
        centre = centre[:k]
    probe = noise0 if noise0 is not None else np.sqrt(lo[k:] * hi[k:])
    point = np.r_[centre, probe]
    if not lp.prior.in_support(point)[0]:
        why = "; ".join(lp.prior.violations(point)) or "outside the prior support"
        return None, f"the starting point ({source}) violates {why}"
    return _Centre(centre, noise0, cov, source), ""


def _ball_root(lp: LogPosterior, centre: np.ndarray, cov) -> np.ndarray:
    """Square root of the start ball's covariance (the estimate's, capped; else 1 % of each value)."""
    k = centre.size
    lo, hi = lp.prior.low, lp.prior.high
    if cov is not None:
        cov = np.asarray(cov, dtype=float)
        if cov.shape != (k, k) or not np.all(np.isfinite(cov)):
            cov = None
    if cov is not None:
        cov = 0.5 * (cov + cov.T)
        # an ill-conditioned fit can report huge variances: cap each sd at 5 % of the prior width
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        cap = 0.05 * (hi[:k] - lo[:k])
        f = np.where(sd > cap, cap / np.where(sd > 0, sd, 1.0), 1.0)
        cov = cov * np.outer(f, f)
        w, v = np.linalg.eigh(cov)
        if np.all(w > 0):
            return v * np.sqrt(w)
    return np.diag(0.01 * np.maximum(np.abs(centre), 1e-3 * (hi[:k] - lo[:k])))


def _fill_ball(lp: LogPosterior, centre: _Centre, n_walkers: int, rng: np.random.Generator,
               scale: float, coordinates: Coordinates | None = None) -> np.ndarray | None:
    """Draws of the start ball with a finite log-posterior (None when fewer than 2 in 100 tries)."""
    k = centre.theta.size
    n_noise = lp.ndim - k
    root = _ball_root(lp, centre.theta, centre.cov)
    full, full_root = centre.theta, root
    if n_noise:
        e_hat, e_sd = _noise_start(lp, centre.theta)
        if centre.noise is not None:
            e_hat = centre.noise
        e_hat = np.clip(e_hat, lp.prior.low[k:] * 1.01, lp.prior.high[k:] * 0.99)
        full = np.r_[centre.theta, e_hat]
        full_root = np.zeros((k + n_noise, k + n_noise))
        full_root[:k, :k] = root
        full_root[k:, k:] = np.diag(np.broadcast_to(e_sd, (n_noise,)))
    if coordinates is not None and not coordinates.is_identity:
        full = _off_log_bounds(lp, coordinates, full)
    u_root = _root_in(coordinates, full, full_root) if coordinates is not None and not coordinates.is_identity \
        else None

    def draw(need):
        if u_root is not None:
            u = coordinates.to_sampling(full[None])[0] + scale * rng.standard_normal((need, full.size)) @ u_root.T
            return coordinates.from_sampling(u)
        th = centre.theta + scale * rng.standard_normal((need, k)) @ root.T
        if n_noise:
            return np.column_stack([th, e_hat + scale * e_sd * rng.standard_normal((need, n_noise))])
        return th

    pos = np.empty((n_walkers, lp.ndim))
    filled = 0
    for _ in range(100):
        filled = _take_finite(lp, pos, filled, draw(n_walkers - filled))
        if filled == n_walkers:
            return pos
    if filled < 2:
        return None
    base = pos[:filled]  # the ball is mostly outside the support: fill with jittered copies
    while filled < n_walkers:
        cand = base[rng.integers(0, base.shape[0], n_walkers - filled)]
        filled = _take_finite(lp, pos, filled, cand * (1 + 1e-4 * rng.standard_normal(cand.shape)))
    return pos


#: A ball centre closer than this fraction of the prior's width to the lower bound of a parameter sampled in
#: log (c, alpha, eps) is moved up to it: at the bound the log is -inf, the Jacobian zero, and the ball's
#: spread in the log unbounded (a two-stage estimate that ended at c = 2.9e-17 put every walker at c = 0).
LOG_BOUND_MARGIN = 1e-3


def _off_log_bounds(lp: LogPosterior, coordinates: Coordinates, full: np.ndarray) -> np.ndarray:
    """``full`` (theta and the noise parameters) with every log-sampled coordinate at least
    :data:`LOG_BOUND_MARGIN` of the prior's width above its lower bound."""
    lo, hi = lp.prior.low, lp.prior.high
    out = np.array(full, dtype=float)
    for i, t in enumerate(coordinates.transforms[: out.size]):
        if t.kind == "log":
            floor = lo[i] + LOG_BOUND_MARGIN * (hi[i] - lo[i])
            if np.isfinite(floor) and out[i] < floor:
                out[i] = floor
    return out


def _root_in(coordinates: Coordinates, centre: np.ndarray, root: np.ndarray) -> np.ndarray | None:
    """The ball's root in sampling coordinates: ``J^-1 root`` with ``J = d theta / d u`` at the centre."""
    u0 = coordinates.to_sampling(centre[None])[0]
    if not np.all(np.isfinite(u0)):
        return None
    h = 1e-6 * np.maximum(1.0, np.abs(u0))
    jac = np.empty((u0.size, u0.size))
    for j in range(u0.size):
        du = np.zeros(u0.size)
        du[j] = h[j]
        jac[:, j] = (coordinates.from_sampling((u0 + du)[None])[0] - coordinates.from_sampling((u0 - du)[None])[0]) \
            / (2 * h[j])
    try:
        out = np.linalg.solve(jac, root)
    except np.linalg.LinAlgError:
        return None
    return out if np.all(np.isfinite(out)) else None


def _take_finite(lp: LogPosterior, pos: np.ndarray, filled: int, cand: np.ndarray) -> int:
    """Copy the candidates with a finite log-posterior into ``pos[filled:]``; the new fill count."""
    cand = cand[np.isfinite(lp(cand))]
    take = min(pos.shape[0] - filled, cand.shape[0])
    pos[filled : filled + take] = cand[:take]
    return filled + take


def _finite_prior_draws(lp: LogPosterior, n_walkers: int, rng: np.random.Generator) -> np.ndarray:
    out = np.empty((0, lp.ndim))
    for _ in range(200):
        draw = lp.prior.sample(rng, 4 * n_walkers)
        out = np.vstack([out, draw[np.isfinite(lp(draw))]])
        if out.shape[0] >= n_walkers:
            return out[:n_walkers]
    raise ValueError("fewer than n_walkers prior draws have a finite log-posterior; narrow the priors")




# --------------------------------------------------------------------------
# The start of an errors-in-variables chain
# --------------------------------------------------------------------------
#: The errors-in-variables start ball is ``N(maximum, (LAPLACE_BALL_SCALE)^2 cov)`` with ``cov`` the
#: Laplace covariance: half the posterior sd, so that the walkers start inside the bulk.
LAPLACE_BALL_SCALE = 0.5


def laplace_ball(lp, point: np.ndarray, cov: np.ndarray, n_walkers: int, rng: np.random.Generator,
                 coordinates: Coordinates | None = None) -> np.ndarray | None:
    """Walkers drawn from ``N(point, 0.25 cov)`` (in the sampling coordinates through the Jacobian at
    ``point``), each with a finite log-posterior; None when ``cov`` is not positive definite or the ball
    is mostly outside the support."""
    point = np.asarray(point, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (point.size, point.size) or not np.all(np.isfinite(cov)):
        return None
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    if not np.all(w > 0):
        return None
    root = LAPLACE_BALL_SCALE * v * np.sqrt(w)
    u_root = _root_in(coordinates, point, root) if coordinates is not None and not coordinates.is_identity \
        else None
    pos = np.empty((n_walkers, point.size))
    filled = 0
    for _ in range(100):
        z = rng.standard_normal((n_walkers - filled, point.size))
        if u_root is not None:
            cand = coordinates.from_sampling(coordinates.to_sampling(point[None])[0] + z @ u_root.T)
        else:
            cand = point + z @ root.T
        filled = _take_finite(lp, pos, filled, cand)
        if filled == n_walkers:
            return pos
    return None


def eiv_start(lp, start, est, n_walkers: int, rng: np.random.Generator,
              coordinates: Coordinates | None = None) -> tuple[np.ndarray, str, dict]:
    """``(positions, source, info)`` of an errors-in-variables chain (``lp`` an ``EIVPosterior``).

    With the default start (None) or an estimate result the walkers start in
    a ball around the filter's maximum (Powell from the filter's starting
    estimate, :meth:`~bayes_bw.likelihood.eiv.EIVLikelihood.maximize`) scaled
    by half its Laplace covariance (:func:`~bayes_bw.likelihood.eiv.laplace`);
    when that covariance is not positive definite, in the ball that
    :func:`initial_positions` draws around the maximum as a point. An
    :class:`EIVEstimate` of the same filter (same fingerprint) gives its
    maximum and covariance without a new search; of another filter, the
    search starts at its maximum. Any other start (a point, walkers,
    ``"prior"``) is used as :func:`initial_positions` uses it.
    """
    import time

    from .likelihood.eiv import laplace

    if not (start is None or (hasattr(start, "params") and hasattr(start, "converged"))):
        pos, source = initial_positions(lp, start, n_walkers, rng, coordinates=coordinates)
        return pos, source, {}
    t0 = time.perf_counter()
    if isinstance(start, EIVEstimate) and start.converged and start.fingerprint == lp.filter.fingerprint():
        # the maximum of this very filter: its point and Laplace covariance are reused
        point = np.asarray(start.point, dtype=float)
        info = {"from": [float(v) for v in lp.filter.start], "maximum": [float(v) for v in point],
                "log_likelihood": start.log_likelihood, "nfev": 0, "success": True, "reused": "eiv_estimate"}
        pos = laplace_ball(lp, point, start.cov_full, n_walkers, rng, coordinates) \
            if np.isfinite(lp(point)) and start.cov_full is not None else None
        if pos is not None:
            info["seconds"] = time.perf_counter() - t0
            return pos, "eiv-maximum", info
    m = lp.filter.maximize(start.point if isinstance(start, EIVEstimate) else None)
    point = np.asarray(m["point"], dtype=float)
    info = {"from": [float(v) for v in lp.filter.start], "maximum": [float(v) for v in point],
            "log_likelihood": m["log_likelihood"], "nfev": m["nfev"], "success": m["success"]}
    if not np.isfinite(lp(point)):
        warnings.warn("the errors-in-variables maximum is outside the support; starting around the two-stage "
                      "estimate", ConvergenceWarning, stacklevel=3)
        pos, source = initial_positions(lp, est, n_walkers, rng, coordinates=coordinates)
        return pos, source, info
    with np.errstate(all="ignore"):
        try:
            cov = laplace(lp, point)
        except np.linalg.LinAlgError:
            cov = None
    pos = laplace_ball(lp, point, cov, n_walkers, rng, coordinates) if cov is not None else None
    source = "eiv-maximum"
    if pos is None:
        info["laplace"] = "not positive definite: a 1 % ball around the maximum"
        pos, _ = initial_positions(lp, point, n_walkers, rng, coordinates=coordinates)
    info["seconds"] = time.perf_counter() - t0
    return pos, source, info


@dataclass(eq=False)
class EIVEstimate:
    """The errors-in-variables estimate: the filter's maximum after the two-stage estimate.

    Made by :func:`bayes_bw.eiv_posterior.eiv_estimate`; a start of
    :func:`bayes_bw.sampler.sample` (``start=``) like an estimate result: under
    ``likelihood="eiv"`` the walkers start in the ball ``N(point, cov_full / 4)``
    without a new search when the sampler builds the same filter (same
    ``fingerprint``), under ``likelihood="conditional"`` in the ball
    ``N(params, cov)``.

    Attributes
    ----------
    model : HysteresisModel
    params : Parameters
        The model's parameters at the filter's maximum.
    eps : float or None
        Eq. 15 noise level at the maximum (None when fixed); also ``sigma``.
    cov : ndarray (k, k) or None
        Laplace covariance of the model's parameters: the block of ``cov_full``.
    cov_full : ndarray (ndim, ndim) or None
        ``(-H)^-1`` with ``H`` the Hessian of the filter's log-likelihood at
        the maximum (central differences), in the coordinates ``names``; None
        when ``-H`` is not positive definite.
    names : tuple of str
        The model's parameters, then ``eps`` unless fixed.
    point : ndarray (ndim,)
    converged : bool
        Powell's search ended normally, the maximum has a finite log-posterior
        and ``cov_full`` exists; ``message`` says why not.
    message : str
    q, q_info : float, dict
        The input-prior intensity and how it was set (maximum marginal
        likelihood at the two-stage estimate).
    frequency : str
        The resonator's local frequency (``EIVLikelihood.frequency``).
    sigma0, sigma0_x : float
        Variance floors of z and x.
    log_likelihood : float
        The filter's log-likelihood at the maximum.
    nfev : int
        Filter evaluations of the search.
    E_z : float
        Eq. 16 between the measured z and the simulation at ``params`` along the input model.
    two_stage : EstimateResult
        The conditional two-stage estimate the search started from.
    choice : LikelihoodChoice or None
        Why this likelihood was used.
    fingerprint : str
        The filter's :meth:`~bayes_bw.likelihood.eiv.EIVLikelihood.fingerprint`.
    seconds : float
        Wall time of the filter's part (q, search, Hessian).
    """

    model: HysteresisModel
    params: Parameters
    eps: float | None
    cov: np.ndarray | None
    cov_full: np.ndarray | None
    names: tuple
    point: np.ndarray
    converged: bool
    message: str
    q: float
    q_info: dict
    frequency: str
    sigma0: float
    sigma0_x: float
    log_likelihood: float
    nfev: int
    E_z: float
    two_stage: Any = None
    choice: Any = None
    fingerprint: str = ""
    seconds: float = 0.0

    likelihood = "eiv"

    @property
    def sigma(self) -> float | None:
        """The noise level (the name of the two-stage estimate's attribute)."""
        return self.eps

    @property
    def excitation(self):
        """The input model built from the measured x (the two-stage estimate's)."""
        return self.two_stage.excitation

    @property
    def stderr(self) -> dict[str, float] | None:
        """Laplace standard errors by name (the model's parameters and eps), or None."""
        if self.cov_full is None:
            return None
        return dict(zip(self.names, np.sqrt(np.diag(self.cov_full)).tolist()))

    @property
    def std(self) -> dict[str, float] | None:
        """Laplace standard errors of the model's parameters by name (as the two-stage estimate's ``std``)."""
        se = self.stderr
        return None if se is None else {k: se[k] for k in self.model.param_names}

    def likelihood_block(self) -> dict[str, Any]:
        """The ``"likelihood"`` block of :meth:`to_dict`: the choice, the filter and the two-stage estimate."""
        ts = self.two_stage
        se = self.stderr
        return {
            **(self.choice.to_dict() if self.choice is not None else {"name": "eiv"}),
            "eps": self.eps, "eps_std": None if se is None or "eps" not in se else se["eps"],
            "names": list(self.names), "cov": None if self.cov_full is None else self.cov_full.tolist(),
            "q": self.q, "q_info": self.q_info, "frequency": self.frequency, "sigma0": self.sigma0,
            "sigma0_x": self.sigma0_x, "log_likelihood": self.log_likelihood, "nfev": self.nfev,
            "converged": bool(self.converged), "message": self.message, "seconds": self.seconds,
            "two_stage": None if ts is None else {k: ts.to_dict()[k] for k in
                                                  ("params", "std", "cov", "sigma", "E_z", "converged", "message")},
        }

    def to_dict(self) -> dict[str, Any]:
        """The two-stage estimate's :meth:`~bayes_bw.estimate.EstimateResult.to_dict` with this estimate's
        ``params``, ``cov``, ``std``, ``sigma`` (eps), ``E_z``, ``converged`` and ``message``, and a
        ``"likelihood"`` block (:meth:`likelihood_block`); ``stage1``, ``stage2``, ``stages``, ``nfev``
        and ``residual_norm`` stay those of the two-stage fit."""
        out = self.two_stage.to_dict() if self.two_stage is not None else {"model": self.model.name}
        out.update({
            "params": {k: float(v) for k, v in self.params.items()},
            "cov": None if self.cov is None else self.cov.tolist(), "std": self.std, "sigma": self.eps,
            "E_z": float(self.E_z) if np.isfinite(self.E_z) else None,
            "converged": bool(self.converged), "message": self.message,
            "seconds": float(out.get("seconds", 0.0)) + self.seconds,
            "likelihood": self.likelihood_block(),
        })
        return out

    def summary(self) -> str:
        """A few lines: the maximum, its standard errors, eps, q and the search."""
        se = self.stderr or {}
        lines = [f"errors-in-variables maximum (cubature Kalman filter, latent input): "
                 f"{'converged' if self.converged else 'FAILED'} -- {self.message}"]
        if self.choice is not None:
            lines.append(f"  likelihood: {self.choice.line()}")
        lines.append("  " + "  ".join(f"{k:>10s}" for k in ("", *self.names)))
        if self.two_stage is not None and self.two_stage.params is not None:
            ts = [*self.two_stage.params.to_array().tolist(), self.two_stage.sigma]
            lines.append("  " + f"{'two-stage':>10s}  " + "  ".join(
                f"{v:10.5g}" if v is not None else f"{'-':>10s}" for v in ts[: len(self.names)]))
        lines.append("  " + f"{'eiv':>10s}  " + "  ".join(f"{v:10.5g}" for v in self.point))
        if se:
            lines.append("  " + f"{'std err':>10s}  " + "  ".join(f"{se[k]:10.3g}" for k in self.names))
        ez = f"{100 * self.E_z:.3f} %" if np.isfinite(self.E_z) else "inf"
        corner = self.q_info.get("corner") or (self.q_info.get("prior_choice") or {}).get("corner")
        order = "second-order " if self.q_info.get("order") == 2 else ""
        forcing = f", {order}low-pass forcing, corner {corner / (2 * np.pi):.3g} Hz" if corner else ""
        lines.append(f"  q = {self.q:.4g} (input prior, {self.q_info.get('method', '')}); frequency: "
                     f"{self.frequency}{forcing}; log-likelihood {self.log_likelihood:.2f}; {self.nfev} filter "
                     f"evaluations; E_z (Eq. 16, along the input model) = {ez}; {self.seconds:.1f} s")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()

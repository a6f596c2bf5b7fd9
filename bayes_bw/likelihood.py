"""Priors and the Eq. 15 likelihood: the log-posterior the sampler explores.

The measurement model is Eq. 15 of the reference paper applied to the output,
``z~_k = z_k + eps |z_k| n2_k`` with standard normal ``n2_k``. Given the
simulated restoring force ``z_k(theta)`` of a model, each measured sample is
therefore

.. math:: \\tilde z_k \\sim \\mathcal N\\bigl(z_k(\\theta),\\;
          \\max(\\varepsilon^2 z_k(\\theta)^2, \\sigma_0^2)\\bigr),

independently over ``k``. The floor ``sigma0`` is not part of Eq. 15: without
it the variance is zero wherever the simulated ``z`` crosses zero and a single
sample next to a crossing decides the whole posterior (canonical case at
eps = 5 %: chi^2/N of the truth 22 without a floor, 1.0 with a floor of
0.3 % of rms z). It also covers the input-model error next to the crossings
(next paragraph). The floor replaces the Eq. 15 variance only where that is
smaller (3 % of the samples of the canonical case), so the noise level is
learnt from samples whose variance is exactly that of Eq. 15. A floor *added*
to it, ``eps^2 z^2 + sigma0^2``, puts variance into every sample that the data
do not have, and the likelihood answers with a smaller eps: at the true
theta, over 40 records of the canonical case with noise on x and z, the
maximum-likelihood eps is 0.36 posterior sd below the truth with an added
floor and 0.12 sd above it with this one (the same at eps = 1, 3, 5 and
10 %); with the floor left out it is 17--23 sd above, from the input-model
error next to the crossings. The default floor (:func:`default_sigma0`) is
6 % of the noise standard deviation at the rms of z, ``0.06 eps_ref rms(z)``,
with ``eps_ref`` the fixed eps or a moment estimate of it at the starting
point (:func:`bayes_bw.sampler.sample`), and ``0.3 % rms(z)`` when no noise
level is known. Chosen by measurement on the canonical case at 5 % (six
seeds, with the floor added): a floor of 0.1 % of rms z doubles the
autocorrelation time (tau 50--61 steps against 33--41), 1 % biases eps low
(posterior mean 2.4 sd below the truth on average). A floor fixed at 0.3 % of
rms z biased eps low at eps = 1 % (the truth 1.2--4.1 sd above the posterior
mean on five seeds, theta unaffected), hence the scaling with the noise
level.

Input noise
-----------
Eq. 15 perturbs the displacement as well, ``x~_k = x_k + eps |x_k| n1_k``, and
the simulation needs the input *velocity* between samples. The likelihood
conditions on an input model built once from the data,
:meth:`bayes_bw.data.Dataset.excitation`: a Fourier series at the fundamental
for a periodic record (the fundamental from the JSON sidecar, or detected from
x when the record passes the periodicity check -- so the CSV alone is enough),
a smoothing spline chosen by generalised cross-validation otherwise, and a
measured ``xdot`` column as is. The error of that input model is not
propagated: on the canonical case at 5 % noise (one Fourier harmonic, chosen by
the BIC of :func:`bayes_bw.excitation.select_harmonics`) it changes the simulated z at
the truth by 0.08--0.48 % of the rms of z (six seeds), against an output noise
of 5 % of |z|, and by 0.04--0.37 % next to the zero crossings of z, where
``sigma0`` covers it.

Parameters and support
----------------------
The sampled vector is the model's parameters in the paper's order followed by
``eps`` unless ``eps`` is fixed. Each parameter has an independent bounded
prior (:class:`BoundedPrior`: uniform by default, log-uniform on request);
``eps`` has a log-uniform (scale-invariant, Jeffreys) prior on
``DEFAULT_EPS_BOUNDS``. Optional physical constraints cut the support (by
default ``alpha > 0`` and ``beta + gamma > 0``, which keep the Bouc--Wen loop
bounded on loading). Outside the support, or where the simulation blows up,
the log-posterior is ``-inf`` -- never NaN, which emcee rejects.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._validation import as_float
from .data import Dataset, read_csv
from .excitation import Excitation
from .input_model import input_model
from .models import get_model

__all__ = [
    "BoundedPrior",
    "Prior",
    "LogPosterior",
    "CONSTRAINTS",
    "DEFAULT_EPS_BOUNDS",
    "SIGMA0_REL",
    "SIGMA0_NOISE_REL",
    "default_sigma0",
    "as_dataset",
]

#: Bounds of the log-uniform prior on the noise level eps of Eq. 15.
DEFAULT_EPS_BOUNDS = (1.0e-3, 1.0)
#: Default variance floor ``sigma0`` as a fraction of the rms of the measured z
#: (when no noise level is known; equal to the rule below at eps = 5 %).
SIGMA0_REL = 0.003
#: Default floor when a rough noise level ``eps_ref`` is known (as in
#: :func:`bayes_bw.sampler.sample`): ``SIGMA0_NOISE_REL * eps_ref * rms(z)``.
SIGMA0_NOISE_REL = 0.06
#: Simulated |z| above this counts as a blow-up (keeps z**2 finite).
_Z_MAX = 1.0e100
#: Rows simulated per call when computing pointwise values for many draws.
_BATCH = 512
_LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------
# Priors
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class BoundedPrior:
    """A bounded prior on one parameter: uniform or log-uniform on ``[low, high]``.

    Parameters
    ----------
    low, high : float
        Support, ``low < high`` (``low > 0`` for ``kind="loguniform"``).
    kind : {"uniform", "loguniform"}
        Density constant in the value, or in its logarithm (scale invariant).

    Examples
    --------
    >>> p = BoundedPrior(1.0, 6.0)
    >>> float(p.logpdf(2.0)) == -np.log(5.0)
    True
    """

    low: float
    high: float
    kind: str = "uniform"

    def __post_init__(self):
        lo = as_float("prior low", self.low)
        hi = as_float("prior high", self.high)
        if self.kind not in ("uniform", "loguniform"):
            raise ValueError(f"prior kind must be 'uniform' or 'loguniform', got {self.kind!r}")
        if not lo < hi:
            raise ValueError(f"prior bounds must satisfy low < high, got ({lo!r}, {hi!r})")
        if self.kind == "loguniform" and lo <= 0:
            raise ValueError(f"a log-uniform prior needs low > 0, got ({lo!r}, {hi!r})")
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    def logpdf(self, x) -> np.ndarray:
        """Log density (normalised); ``-inf`` outside ``[low, high]``."""
        x = np.asarray(x, dtype=float)
        inside = (x >= self.low) & (x <= self.high)
        if self.kind == "uniform":
            val = np.full(x.shape, -math.log(self.high - self.low))
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                val = -np.log(np.where(inside, x, 1.0)) - math.log(math.log(self.high / self.low))
        return np.where(inside, val, -np.inf)

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` independent draws."""
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, size)
        return np.exp(rng.uniform(math.log(self.low), math.log(self.high), size))

    def to_dict(self) -> dict:
        return {"low": self.low, "high": self.high, "kind": self.kind}


def _alpha_positive(p):
    return p["alpha"] > 0


def _beta_plus_gamma_positive(p):
    return p["beta"] + p["gamma"] > 0


#: Named physical constraints: name -> (function of a dict of column arrays, parameters needed).
CONSTRAINTS: dict[str, tuple[Callable, tuple[str, ...]]] = {
    "alpha>0": (_alpha_positive, ("alpha",)),
    "beta+gamma>0": (_beta_plus_gamma_positive, ("beta", "gamma")),
}


def _as_prior(name: str, spec) -> BoundedPrior:
    if isinstance(spec, BoundedPrior):
        return spec
    if isinstance(spec, Sequence) and not isinstance(spec, str) and len(spec) in (2, 3):
        try:
            return BoundedPrior(*spec)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"prior of {name!r}: {exc}") from None
    raise TypeError(f"prior of {name!r} must be (low, high), (low, high, kind) or a BoundedPrior, got {spec!r}")


class Prior:
    """Joint prior: independent bounded priors, optional constraints, and eps.

    Parameters
    ----------
    model : HysteresisModel or str
    priors : mapping, optional
        ``name -> (low, high)`` (uniform), ``(low, high, "loguniform")`` or a
        :class:`BoundedPrior`, overriding the uniform prior on
        ``model.default_bounds`` for those parameters; ``"eps"`` overrides the
        log-uniform prior of the noise level.
    constraints : "physical", sequence or None
        ``"physical"`` (default): ``alpha > 0`` and ``beta + gamma > 0``; a
        sequence of names from :data:`CONSTRAINTS` and/or picklable callables
        taking a dict ``name -> array`` and returning a boolean array; None or
        ``()`` for none.
    eps : float, optional
        Fixed noise level of Eq. 15 (> 0). Default: eps is sampled.

    Attributes
    ----------
    names : tuple of str
        The sampled coordinates: the model's parameters, then ``"eps"`` if sampled.
    param_names : tuple of str
    bounds : dict
        ``name -> BoundedPrior`` for every sampled coordinate.

    Examples
    --------
    >>> prior = Prior("present", priors={"n": (1, 6)})
    >>> prior.names
    ('c', 'm', 'alpha', 'beta', 'gamma', 'n', 'eps')
    """

    def __init__(self, model="present", priors: Mapping | None = None, constraints="physical",
                 eps: float | None = None):
        self.model = get_model(model)
        self.param_names = tuple(self.model.param_names)
        if priors is None:
            priors = {}
        if not isinstance(priors, Mapping):
            raise TypeError(f"priors must be a mapping name -> (low, high), got {type(priors).__name__}")
        allowed = set(self.param_names) | ({"eps"} if eps is None else set())
        unknown = [k for k in priors if k not in allowed]
        if unknown:
            raise ValueError(
                f"priors: unknown parameter {unknown[0]!r}; expected names {', '.join(sorted(allowed))}"
            )
        if eps is not None:
            eps = as_float("eps", eps)
            if eps <= 0:
                raise ValueError(f"eps must be > 0 (a fixed Eq. 15 noise level, e.g. 0.05), got {eps!r}")
        self.eps_fixed = eps
        bounds: dict[str, BoundedPrior] = {}
        for name in self.param_names:
            spec = priors.get(name, self.model.default_bounds[name])
            bp = _as_prior(name, spec)
            if name in ("m", "n") and bp.low <= 0:
                raise ValueError(f"prior of {name!r} must have low > 0 (the exponent must be positive), "
                                 f"got ({bp.low!r}, {bp.high!r})")
            bounds[name] = bp
        if eps is None:
            bounds["eps"] = _as_prior("eps", priors.get("eps", (*DEFAULT_EPS_BOUNDS, "loguniform")))
            if bounds["eps"].low <= 0:
                raise ValueError(f"prior of 'eps' must have low > 0, got ({bounds['eps'].low!r}, "
                                 f"{bounds['eps'].high!r})")
        self.bounds = bounds
        self.names = tuple(bounds)
        self.constraints = self._check_constraints(constraints)
        self._lo = np.array([b.low for b in bounds.values()])
        self._hi = np.array([b.high for b in bounds.values()])

    def _check_constraints(self, constraints) -> tuple:
        if constraints is None:
            return ()
        if isinstance(constraints, str):
            if constraints == "physical":
                return tuple(k for k, (_, need) in CONSTRAINTS.items() if set(need) <= set(self.param_names))
            constraints = (constraints,)
        out = []
        for c in constraints:
            if isinstance(c, str):
                if c not in CONSTRAINTS:
                    raise ValueError(f"unknown constraint {c!r}; expected 'physical', one of "
                                     f"{', '.join(CONSTRAINTS)}, or a callable")
                need = CONSTRAINTS[c][1]
                if not set(need) <= set(self.param_names):
                    raise ValueError(f"constraint {c!r} needs parameters {need} that model "
                                     f"{self.model.name!r} does not have")
            elif not callable(c):
                raise TypeError(f"a constraint must be a name or a callable, got {c!r}")
            out.append(c)
        return tuple(out)

    @property
    def ndim(self) -> int:
        return len(self.names)

    @property
    def low(self) -> np.ndarray:
        return self._lo.copy()

    @property
    def high(self) -> np.ndarray:
        return self._hi.copy()

    def satisfies_constraints(self, coords) -> np.ndarray:
        """Boolean array, shape (W,): every constraint holds."""
        coords = np.atleast_2d(coords)
        cols = {name: coords[:, i] for i, name in enumerate(self.names)}
        ok = np.ones(coords.shape[0], dtype=bool)
        for c in self.constraints:
            fn = CONSTRAINTS[c][0] if isinstance(c, str) else c
            ok &= np.asarray(fn(cols), dtype=bool)
        return ok

    def in_support(self, coords) -> np.ndarray:
        """Boolean array, shape (W,): inside the bounds and the constraints."""
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        ok = np.all(np.isfinite(coords), axis=1)
        ok &= np.all((coords >= self._lo) & (coords <= self._hi), axis=1)
        if self.constraints and np.any(ok):
            ok[ok] = self.satisfies_constraints(coords[ok])
        return ok

    def __call__(self, coords) -> np.ndarray:
        """Log prior density, shape (W,) (up to the constant of the constraint truncation)."""
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        lp = np.zeros(coords.shape[0])
        for i, bp in enumerate(self.bounds.values()):
            lp += bp.logpdf(coords[:, i])
        lp[~self.in_support(coords)] = -np.inf
        return lp

    def sample(self, rng: np.random.Generator, size: int, max_tries: int = 1000) -> np.ndarray:
        """``size`` draws from the prior (rejection for the constraints), shape (size, ndim)."""
        out = np.empty((0, self.ndim))
        for _ in range(max_tries):
            draw = np.column_stack([bp.sample(rng, size) for bp in self.bounds.values()])
            out = np.vstack([out, draw[self.in_support(draw)]])
            if out.shape[0] >= size:
                return out[:size]
        raise ValueError("the constraints exclude (almost) all of the prior box; check priors and constraints")

    def to_dict(self) -> dict:
        """JSON-serialisable description."""
        return {
            "bounds": {k: v.to_dict() for k, v in self.bounds.items()},
            "constraints": [c if isinstance(c, str) else getattr(c, "__name__", repr(c)) for c in self.constraints],
            "eps_fixed": self.eps_fixed,
        }

    def __repr__(self) -> str:
        parts = [f"{k}~{'U' if v.kind == 'uniform' else 'logU'}({v.low:g}, {v.high:g})" for k, v in self.bounds.items()]
        if self.eps_fixed is not None:
            parts.append(f"eps={self.eps_fixed:g} fixed")
        return f"Prior({', '.join(parts)}; constraints={list(self.to_dict()['constraints'])})"


# --------------------------------------------------------------------------
# Log-posterior
# --------------------------------------------------------------------------
def default_sigma0(z, eps_ref: float | None = None) -> float:
    """The default variance floor for measured ``z``.

    ``SIGMA0_NOISE_REL * eps_ref * rms(z)`` when a rough noise level
    ``eps_ref`` is known, else ``SIGMA0_REL * rms(z)`` (the same at 5 %).
    Scaling with the noise keeps the floor's share of the variance, and so its
    effect on the posterior, the same at every noise level.
    """
    rms = float(np.sqrt(np.mean(np.asarray(z, dtype=float) ** 2)))
    if rms == 0:
        raise ValueError("data.z is all zero: there is no restoring force to identify")
    if eps_ref is None or not np.isfinite(eps_ref) or eps_ref <= 0:
        return SIGMA0_REL * rms
    return SIGMA0_NOISE_REL * float(eps_ref) * rms


def as_dataset(data) -> Dataset:
    """A :class:`Dataset` from a Dataset or a CSV path; re-checks that x and z are finite."""
    if isinstance(data, (str, Path)):
        data = read_csv(data)
    if not isinstance(data, Dataset):
        raise TypeError(f"data must be a Dataset or the path of a CSV file, got {type(data).__name__}")
    for col in ("t", "x", "z"):
        arr = np.asarray(getattr(data, col), dtype=float)
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"data.{col} has {bad.size} non-finite value(s) (first at index {bad[0]}); "
                             "remove or fill them before sampling")
    return data


class LogPosterior:
    """Vectorized, picklable log-posterior of Eq. 15 for emcee (``vectorize=True``).

    Parameters
    ----------
    model : HysteresisModel or str
    excitation : Excitation
        The input model the simulation conditions on (see the module notes).
    z : array_like, shape (N,)
        Measured nonlinear restoring force at ``excitation.t``.
    prior : Prior
        Must be for the same model.
    sigma0 : float
        Variance floor (> 0), in the units of z.
    z0 : float
        Initial Bouc--Wen state.
    substeps : int, optional
        Runge--Kutta steps per sample interval (default from the excitation).

    Notes
    -----
    For coordinates ``(theta, eps)`` (eps omitted when fixed):

    .. math:: \\log p = \\log\\pi(\\theta, \\varepsilon) - \\frac12 \\sum_k \\Bigl[
              \\log 2\\pi v_k + \\frac{(\\tilde z_k - z_k(\\theta))^2}{v_k}\\Bigr],
              \\qquad v_k = \\max(\\varepsilon^2 z_k(\\theta)^2, \\sigma_0^2),

    the Eq. 15 output model with the *simulated* ``z_k``. One call simulates
    all in-support rows with one :meth:`~bayes_bw.models.HysteresisModel.simulate_batch`
    call; rows outside the support are not simulated.

    Examples
    --------
    >>> from bayes_bw import GeneralizedBoucWen, harmonic, synthetic, CANONICAL_TRUTH
    >>> data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    >>> lp = LogPosterior.from_data(data)
    >>> coords = np.array([[0.05, 0.6, 1.0, 0.8, 0.2, 3.0, 0.05]])
    >>> bool(np.isfinite(lp(coords))[0])
    True
    """

    def __init__(self, model, excitation: Excitation, z, prior: Prior, *, sigma0: float,
                 z0: float = 0.0, substeps: int | None = None):
        self.model = get_model(model)
        if not isinstance(excitation, Excitation):
            raise TypeError(f"excitation must be an Excitation, got {type(excitation).__name__}")
        if not isinstance(prior, Prior):
            raise TypeError(f"prior must be a bayes_bw.likelihood.Prior, got {type(prior).__name__}")
        if prior.model != self.model:
            raise ValueError(f"prior is for model {prior.model.name!r}, not {self.model.name!r}")
        z = np.asarray(z, dtype=float)
        if z.shape != (excitation.n_samples,):
            raise ValueError(f"z must have shape ({excitation.n_samples},) like the excitation, got {z.shape}")
        if not np.all(np.isfinite(z)):
            raise ValueError("z has non-finite values; remove or fill them before sampling")
        sigma0 = as_float("sigma0", sigma0)
        if sigma0 <= 0:
            raise ValueError(f"sigma0 must be > 0 (the variance floor of the Eq. 15 likelihood), got {sigma0!r}")
        self.excitation = excitation
        self.z = z
        self.prior = prior
        self.sigma0 = sigma0
        self.z0 = as_float("z0", z0)
        self.substeps = substeps
        self._k = len(prior.param_names)

    @classmethod
    def from_data(cls, data, model="present", *, priors: Mapping | None = None, constraints="physical",
                  eps: float | None = None, sigma0: float | None = None, excitation: Excitation | None = None,
                  z0: float = 0.0, substeps: int | None = None, eps_ref: float | None = None) -> LogPosterior:
        """Build the log-posterior of a dataset with the default input model.

        Parameters
        ----------
        data : Dataset or path
        model, priors, constraints, eps
            See :class:`Prior`.
        sigma0 : float, optional
            Variance floor; default :func:`default_sigma0` (with ``eps_ref``,
            or the fixed ``eps``).
        excitation : Excitation, optional
            Input model; default :func:`~bayes_bw.input_model.input_model`.
        z0, substeps
            See :class:`LogPosterior`.
        eps_ref : float, optional
            A rough noise level setting the default ``sigma0``.
        """
        data = as_dataset(data)
        prior = Prior(model, priors=priors, constraints=constraints, eps=eps)
        if excitation is None:
            excitation = input_model(data)
        elif not isinstance(excitation, Excitation):
            raise TypeError(f"excitation must be an Excitation, got {type(excitation).__name__}")
        if excitation.n_samples != data.n_samples:
            raise ValueError(f"excitation has {excitation.n_samples} samples, data has {data.n_samples}")
        if sigma0 is None:
            sigma0 = default_sigma0(data.z, eps if eps is not None else eps_ref)
        return cls(prior.model, excitation, data.z, prior, sigma0=sigma0, z0=z0, substeps=substeps)

    # -- coordinates --------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return self.prior.names

    @property
    def ndim(self) -> int:
        return self.prior.ndim

    @property
    def n_samples(self) -> int:
        return int(self.z.size)

    def split(self, coords) -> tuple[np.ndarray, np.ndarray]:
        """``(thetas (W, k), eps (W,))`` from coordinates of shape (W, ndim)."""
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        th = coords[:, : self._k]
        eps = np.full(coords.shape[0], self.prior.eps_fixed) if self.prior.eps_fixed is not None else coords[:, self._k]
        return th, eps

    # -- pieces -------------------------------------------------------------
    def simulate(self, coords) -> np.ndarray:
        """Simulated z of each row, shape (W, N); NaN rows where the state blows up.

        ``coords`` may have ``ndim`` columns or only the model's ``k`` parameters.
        """
        th = np.atleast_2d(np.asarray(coords, dtype=float))[:, : self._k]
        out = np.empty((th.shape[0], self.n_samples))
        for lo in range(0, th.shape[0], _BATCH):
            out[lo : lo + _BATCH] = self.model.simulate_batch(
                th[lo : lo + _BATCH], self.excitation, z0=self.z0, substeps=self.substeps
            )
        return out

    #: The noise-variance model (recorded with a stored chain, so that a chain
    #: of another likelihood is not resumed).
    VARIANCE = "max(eps^2 z^2, sigma0^2)"

    def variance(self, zsim, eps) -> np.ndarray:
        """Noise variance of each sample, ``max((eps z_sim)^2, sigma0^2)``, shape (W, N).

        ``zsim`` of shape (W, N) (or (N,)) and ``eps`` of shape (W,) (or a float).
        """
        zsim = np.atleast_2d(np.asarray(zsim, dtype=float))
        eps = np.atleast_1d(np.asarray(eps, dtype=float))
        with np.errstate(over="ignore", invalid="ignore"):
            return np.maximum((eps[:, None] * zsim) ** 2, self.sigma0**2)

    def _pointwise(self, zsim: np.ndarray, eps: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            v = self.variance(zsim, eps)
            ll = -0.5 * (_LOG_2PI + np.log(v) + (self.z - zsim) ** 2 / v)
        bad = ~np.all(np.isfinite(zsim) & (np.abs(np.nan_to_num(zsim, nan=np.inf)) < _Z_MAX), axis=1)
        ll[bad] = -np.inf
        return ll

    def log_likelihood_pointwise(self, coords) -> np.ndarray:
        """Log-likelihood of every sample, shape (W, N) (``-inf`` rows for blow-ups)."""
        _, eps = self.split(coords)
        return self._pointwise(self.simulate(coords), eps)

    def log_likelihood(self, coords) -> np.ndarray:
        """Total log-likelihood, shape (W,)."""
        return np.sum(self.log_likelihood_pointwise(coords), axis=1)

    def predictive(self, coords, rng: np.random.Generator) -> np.ndarray:
        """Posterior-predictive draws of the measured z (Eq. 15 noise plus floor), shape (W, N)."""
        _, eps = self.split(coords)
        zsim = self.simulate(coords)
        sd = np.sqrt(self.variance(zsim, eps))
        return zsim + sd * rng.standard_normal(zsim.shape)

    # -- the callable -------------------------------------------------------
    def __call__(self, coords):
        """Log-posterior of each row of ``coords`` (shape (W, ndim) -> (W,); (ndim,) -> float)."""
        arr = np.asarray(coords, dtype=float)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        if arr.shape[1] != self.ndim:
            raise ValueError(f"coords must have {self.ndim} columns ({', '.join(self.names)}), got {arr.shape[1]}")
        lp = self.prior(arr)
        ok = np.isfinite(lp)
        if np.any(ok):
            th, eps = self.split(arr[ok])
            zsim = self.model.simulate_batch(th, self.excitation, z0=self.z0, substeps=self.substeps)
            ll = np.sum(self._pointwise(zsim, eps), axis=1)
            lp[ok] = lp[ok] + ll
        lp[~np.isfinite(lp)] = -np.inf
        return float(lp[0]) if single else lp

    def __repr__(self) -> str:
        return (f"LogPosterior(model={self.model.name!r}, n_samples={self.n_samples}, "
                f"sigma0={self.sigma0:.3g}, {self.prior!r})")


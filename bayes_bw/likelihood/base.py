"""The interface every likelihood implements, and the priors of its coordinates.

A *log-posterior* here is a plain, picklable callable that emcee evaluates
vectorized over walkers (``vectorize=True``): rows of coordinates in, one
log-density per row out. :class:`LogDensity` holds the one implementation of
that call (shape checks, prior first, the likelihood only on the rows inside
the support, ``-inf`` never NaN); subclasses supply :meth:`LogDensity.log_prior`
and :meth:`LogDensity._add_log_likelihood`.

:class:`Likelihood` is the interface of the likelihood of one record that
the sampler, the report and the model comparison call: the conditional
likelihood of :mod:`bayes_bw.likelihood.conditional` today, an
errors-in-variables likelihood (latent input) beside it later. Coordinates
are the model's parameters followed by the noise parameters, all with
bounded priors (:class:`Prior`). A likelihood

* evaluates ``log_likelihood(coords) -> (W,)`` and
  ``pointwise(coords) -> (W, N)`` (the pointwise values feed LOO);
* simulates the noise-free output and posterior-predictive draws;
* describes itself: :meth:`Likelihood.describe` (a JSON-serialisable dict with
  at least ``name``, ``formula`` -- the plain text of exactly what the code
  computes -- and ``noise``), stored with every run and shown by the report;
* fingerprints the problem it defines (:meth:`Likelihood.fingerprint`), so
  that a stored chain is resumed only by the same problem.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .._validation import as_float
from ..data import Dataset, read_csv
from ..models import get_model
from .noise import NoiseModel

__all__ = ["BoundedPrior", "Prior", "CONSTRAINTS", "LogDensity", "Likelihood", "as_dataset"]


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
    >>> bool(float(p.logpdf(2.0)) == -np.log(5.0))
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
    """Joint prior: independent bounded priors, optional constraints, and the noise parameters.

    Parameters
    ----------
    model : HysteresisModel or str
    priors : mapping, optional
        ``name -> (low, high)`` (uniform), ``(low, high, "loguniform")`` or a
        :class:`BoundedPrior`, overriding the uniform prior on
        ``model.default_bounds`` for those parameters; a noise parameter
        (``"eps"``, ``"sigma"``) overrides its default prior.
    constraints : "physical", sequence or None
        ``"physical"`` (default): ``alpha > 0`` and ``beta + gamma > 0``; a
        sequence of names from :data:`CONSTRAINTS` and/or picklable callables
        taking a dict ``name -> array`` and returning a boolean array; None or
        ``()`` for none.
    eps : float, optional
        Fixed noise level eps (> 0) of a noise model that has one. Default: eps is sampled.
    noise : NoiseModel, optional
        The noise model whose parameters (:attr:`NoiseModel.param_names`) follow
        the model's, with its default priors
        (:meth:`~bayes_bw.likelihood.noise.NoiseModel.default_priors`).
        Default: Eq. 15 (``eps``, log-uniform on ``DEFAULT_EPS_BOUNDS``).

    Attributes
    ----------
    names : tuple of str
        The sampled coordinates: the model's parameters, then the noise
        parameters (``"eps"`` unless fixed; ``"sigma"``).
    noise_names : tuple of str
        The sampled noise parameters.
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
                 eps: float | None = None, noise: NoiseModel | None = None):
        self.model = get_model(model)
        self.param_names = tuple(self.model.param_names)
        if priors is None:
            priors = {}
        if not isinstance(priors, Mapping):
            raise TypeError(f"priors must be a mapping name -> (low, high), got {type(priors).__name__}")
        if noise is None:
            from .noise import Eq15Noise

            noise_priors = Eq15Noise(1.0).default_priors()
            self.noise_model = "eq15"
        elif isinstance(noise, NoiseModel):
            noise_priors = noise.default_priors()
            self.noise_model = noise.name
        else:
            raise TypeError(f"noise must be a bayes_bw.likelihood.NoiseModel, got {type(noise).__name__}")
        if eps is not None and "eps" not in noise_priors:
            raise ValueError(f"eps={eps!r} is fixed, but the {self.noise_model!r} noise model has no eps "
                             f"(its parameters: {', '.join(noise_priors)})")
        noise_priors = {k: v for k, v in noise_priors.items() if not (k == "eps" and eps is not None)}
        allowed = set(self.param_names) | set(noise_priors)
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
        for name, default in noise_priors.items():
            bounds[name] = _as_prior(name, priors.get(name, default))
            if bounds[name].low <= 0:
                raise ValueError(f"prior of {name!r} must have low > 0 (a noise scale), got ({bounds[name].low!r}, "
                                 f"{bounds[name].high!r})")
        self.bounds = bounds
        self.names = tuple(bounds)
        self.noise_names = tuple(noise_priors)
        self.constraints = self._check_constraints(constraints)
        self._lo = np.array([b.low for b in bounds.values()])
        self._hi = np.array([b.high for b in bounds.values()])
        # the log density's constant, and the columns whose log it subtracts (see __call__)
        self._log_cols = np.array([i for i, b in enumerate(bounds.values()) if b.kind == "loguniform"], dtype=int)
        self._log_const = -sum(math.log(b.high - b.low) if b.kind == "uniform" else math.log(math.log(b.high / b.low))
                               for b in bounds.values())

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
        """Log prior density, shape (W,) (up to the constant of the constraint truncation).

        The sum of the :meth:`BoundedPrior.logpdf` of every coordinate, with
        the normalising constants summed once: ``const - sum log x`` over the
        log-uniform coordinates, on the rows inside the support (the
        sampler calls this at every half-step).
        """
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        ok = self.in_support(coords)
        lp = np.full(coords.shape[0], -np.inf)
        if np.any(ok):
            val = np.full(int(np.count_nonzero(ok)), self._log_const)
            if self._log_cols.size:
                val -= np.sum(np.log(coords[np.ix_(ok, self._log_cols)]), axis=1)
            lp[ok] = val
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
            "noise": self.noise_model,
        }

    def __repr__(self) -> str:
        parts = [f"{k}~{'U' if v.kind == 'uniform' else 'logU'}({v.low:g}, {v.high:g})" for k, v in self.bounds.items()]
        if self.eps_fixed is not None:
            parts.append(f"eps={self.eps_fixed:g} fixed")
        return f"Prior({', '.join(parts)}; constraints={list(self.to_dict()['constraints'])})"


# --------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------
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


# --------------------------------------------------------------------------
# The interface
# --------------------------------------------------------------------------
class LogDensity(ABC):
    """A vectorized, picklable log-posterior for emcee (``vectorize=True``).

    Subclasses define :attr:`names` (the coordinates), :meth:`log_prior` and
    :meth:`_add_log_likelihood`; the call (shape checks, the likelihood only
    where the prior is finite, ``-inf`` never NaN) is this class's.
    """

    names: tuple[str, ...]

    @property
    def ndim(self) -> int:
        return len(self.names)

    @abstractmethod
    def log_prior(self, coords: np.ndarray) -> np.ndarray:
        """Log prior of each row of ``coords`` (shape (W, ndim)), shape (W,); ``-inf`` outside the support."""

    @abstractmethod
    def _add_log_likelihood(self, lp: np.ndarray, coords: np.ndarray) -> np.ndarray:
        """``lp`` plus the total log-likelihood of ``coords`` (rows inside the support), shape (W,)."""

    def __call__(self, coords):
        """Log-posterior of each row of ``coords`` (shape (W, ndim) -> (W,); (ndim,) -> float)."""
        arr = np.asarray(coords, dtype=float)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        if arr.shape[1] != self.ndim:
            raise ValueError(f"coords must have {self.ndim} columns ({', '.join(self.names)}), got {arr.shape[1]}")
        lp = self.log_prior(arr)
        ok = np.isfinite(lp)
        if np.any(ok):
            lp[ok] = self._add_log_likelihood(lp[ok], arr[ok])
        lp[~np.isfinite(lp)] = -np.inf
        return float(lp[0]) if single else lp


class Likelihood(LogDensity):
    """The likelihood of one record under a model, with the prior of its coordinates.

    Implementations set :attr:`name` and define :meth:`pointwise`,
    :meth:`simulate`, :meth:`predictive`, :meth:`describe` and
    :meth:`fingerprint`; they hold ``model``, ``prior`` (a :class:`Prior`
    whose names are the coordinates) and the measured ``z``. Calling the
    object gives the log-posterior (:class:`LogDensity`).
    """

    #: Short name stored with a run (``"conditional"``, ...).
    name: ClassVar[str] = ""

    model: object
    prior: Prior
    z: np.ndarray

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

    def log_prior(self, coords) -> np.ndarray:
        return self.prior(coords)

    # -- the likelihood -----------------------------------------------------
    @abstractmethod
    def pointwise(self, coords) -> np.ndarray:
        """Log-likelihood of every sample, shape (W, N) (``-inf`` rows for blow-ups)."""

    def log_likelihood_pointwise(self, coords) -> np.ndarray:
        """Same as :meth:`pointwise`."""
        return self.pointwise(coords)

    def log_likelihood(self, coords) -> np.ndarray:
        """Total log-likelihood, shape (W,)."""
        return np.sum(self.pointwise(coords), axis=1)

    def _add_log_likelihood(self, lp, coords) -> np.ndarray:
        return lp + self.log_likelihood(coords)

    @abstractmethod
    def simulate(self, coords) -> np.ndarray:
        """Noise-free model output of each row, shape (W, N)."""

    @abstractmethod
    def predictive(self, coords, rng: np.random.Generator) -> np.ndarray:
        """Posterior-predictive draws of the measured output, shape (W, N)."""

    # -- what it is ---------------------------------------------------------
    @abstractmethod
    def describe(self) -> dict:
        """JSON-serialisable description: ``name``, ``formula``, ``noise`` and the settings."""

    @abstractmethod
    def fingerprint(self) -> dict:
        """JSON-serialisable identity of the problem (data hash, model, prior, noise settings)."""

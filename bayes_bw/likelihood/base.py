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
from ..models.units import PRIOR_UNITS
from .noise import NoiseModel

__all__ = ["BoundedPrior", "Prior", "CONSTRAINTS", "CONSTRAINT_SETS", "DEFAULT_CONSTRAINTS", "PRIOR_UNITS",
           "LogDensity", "Likelihood", "as_dataset"]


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

#: Named sets of constraints (``constraints=`` of :class:`Prior`, ``--constraint`` on the command line):
#:
#: * ``"bounded"`` (default): ``alpha > 0`` only; every parameter set whose simulated
#:   response stays finite over the record is admitted (a blow-up gives the
#:   likelihood ``-inf``), e.g. the softening Noel--Schoukens set with
#:   beta + gamma < 0, n = 1;
#: * ``"bouc-wen-stable"``: also ``beta + gamma > 0`` (the loop is bounded on
#:   loading for any displacement); ``"physical"`` is an older name of it;
#: * ``"none"``: no constraint.
CONSTRAINT_SETS: dict[str, tuple[str, ...]] = {
    "bounded": ("alpha>0",),
    "bouc-wen-stable": ("alpha>0", "beta+gamma>0"),
    "physical": ("alpha>0", "beta+gamma>0"),
    "none": (),
}
DEFAULT_CONSTRAINTS = "bounded"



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
        :class:`BoundedPrior`, overriding the default prior of those
        parameters (in the record's units, as given); a noise parameter
        (``"eps"``, ``"sigma"``) overrides its default prior.
    constraints : str, sequence or None
        A name of :data:`CONSTRAINT_SETS` (default ``"bounded"``: ``alpha > 0``;
        ``"bouc-wen-stable"``: also ``beta + gamma > 0``; ``"none"``), or a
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
    scale : DataScale, optional
        The record's scales. With it, the default prior of alpha, c, beta and
        gamma follows the record's units (:data:`PRIOR_UNITS`): the box
        ``model.default_bounds`` applies to ``theta / f``, e.g. alpha to
        ``alpha x_rms / z_rms`` -- uniform in ``theta`` given the exponents, with
        bounds that depend on m (for c) and n (for beta, gamma). Without it
        (or with all scales 1) the box applies to theta itself.

    Attributes
    ----------
    names : tuple of str
        The sampled coordinates: the model's parameters, then the noise
        parameters (``"eps"`` unless fixed; ``"sigma"``).
    noise_names : tuple of str
        The sampled noise parameters.
    param_names : tuple of str
    bounds : dict
        ``name -> BoundedPrior`` for every sampled coordinate (of ``theta / f``
        for the parameters in :attr:`scaled`).
    scaled : dict
        ``name -> (const, slope, partner)``: ``log f = const + slope * partner``.

    Examples
    --------
    >>> prior = Prior("present", priors={"n": (1, 6)})
    >>> prior.names
    ('c', 'm', 'alpha', 'beta', 'gamma', 'n', 'eps')
    """

    def __init__(self, model="present", priors: Mapping | None = None, constraints=DEFAULT_CONSTRAINTS,
                 eps: float | None = None, scale=None, noise: NoiseModel | None = None):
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
            if not 0 < eps <= 10:
                raise ValueError(f"eps must be in (0, 10] (a fixed Eq. 15 noise level, e.g. 0.05), got {eps!r}")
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
        self.scale = scale
        self.scaled = self._scaled(scale, set(priors))
        self.noise_names = tuple(noise_priors)
        self.constraints = self._check_constraints(constraints)
        self._idx = {n: i for i, n in enumerate(self.names)}
        self._lo = np.array([b.low for b in bounds.values()])
        self._hi = np.array([b.high for b in bounds.values()])
        self._is_log = np.array([b.kind == "loguniform" for b in bounds.values()])
        self._log_const = -sum(math.log(math.log(b.high / b.low)) if b.kind == "loguniform"
                               else math.log(b.high - b.low) for b in bounds.values())
        self._outer()

    def _scaled(self, scale, given: set) -> dict:
        """``name -> (const, slope, partner)`` of the default priors that follow the record's units."""
        if scale is None:
            return {}
        lx, lz = math.log(scale.x), math.log(scale.z)
        out = {}
        for name, (a, b, partner, da, db) in PRIOR_UNITS.items():
            if name not in self.param_names or name in given:
                continue
            part = partner if partner in self.param_names else None
            const, slope = a * lz + b * lx, (da * lz + db * lx) if part else 0.0
            if const != 0.0 or slope != 0.0:
                out[name] = (const, slope, part)
        return out

    def _outer(self):
        """The outer box of the support (bounds of theta over the partners' ranges): :attr:`low`, :attr:`high`."""
        self._olo, self._ohi = self._lo.copy(), self._hi.copy()
        for name, (const, slope, partner) in self.scaled.items():
            i = self._idx[name]
            pb = self.bounds[partner] if partner else None
            fs = [math.exp(const + slope * v) for v in ((pb.low, pb.high) if pb else (0.0,))]
            cands = [self._lo[i] * f for f in fs] + [self._hi[i] * f for f in fs]
            self._olo[i], self._ohi[i] = min(cands), max(cands)

    def _log_f(self, coords: np.ndarray) -> np.ndarray:
        """``log f`` of every column (0 for the unscaled ones), shape (W, ndim)."""
        out = np.zeros(coords.shape)
        for name, (const, slope, partner) in self.scaled.items():
            out[:, self._idx[name]] = const + (slope * coords[:, self._idx[partner]] if partner else 0.0)
        return out

    def reduced(self, coords) -> np.ndarray:
        """``theta / f``: the values the boxes of :attr:`bounds` apply to, shape (W, ndim)."""
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        if not self.scaled:
            return coords
        with np.errstate(over="ignore", invalid="ignore"):
            return coords * np.exp(-self._log_f(coords))

    def _check_constraints(self, constraints) -> tuple:
        if constraints is None:
            return ()
        if isinstance(constraints, str):
            if constraints in CONSTRAINT_SETS:
                return tuple(k for k in CONSTRAINT_SETS[constraints] if set(CONSTRAINTS[k][1]) <= set(self.param_names))
            if constraints not in CONSTRAINTS:
                raise ValueError(f"unknown constraint {constraints!r}; expected one of {', '.join(CONSTRAINT_SETS)}, "
                                 f"{', '.join(CONSTRAINTS)}, or a sequence of these and callables")
            constraints = (constraints,)
        out = []
        for c in constraints:
            if isinstance(c, str):
                if c not in CONSTRAINTS:
                    raise ValueError(f"unknown constraint {c!r}; expected one of {', '.join(CONSTRAINTS)} "
                                     f"(or a set: {', '.join(CONSTRAINT_SETS)}), or a callable")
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
        """Lower bounds of the support's outer box (of theta; the same as the bounds unless :attr:`scaled`)."""
        return self._olo.copy()

    @property
    def high(self) -> np.ndarray:
        """Upper bounds of the support's outer box."""
        return self._ohi.copy()

    def _constraint_columns(self, coords) -> dict:
        return {name: coords[:, i] for i, name in enumerate(self.names)}

    def satisfies_constraints(self, coords) -> np.ndarray:
        """Boolean array, shape (W,): every constraint holds."""
        coords = np.atleast_2d(coords)
        cols = self._constraint_columns(coords)
        ok = np.ones(coords.shape[0], dtype=bool)
        for c in self.constraints:
            fn = CONSTRAINTS[c][0] if isinstance(c, str) else c
            ok &= np.asarray(fn(cols), dtype=bool)
        return ok

    def violations(self, point) -> list[str]:
        """What a single point violates: ``"c outside [0, 0.3]"``, ``"constraint beta+gamma>0"``, ..."""
        row = np.atleast_2d(np.asarray(point, dtype=float))[:1]
        out = []
        red = self.reduced(row)[0]
        for i, (name, bp) in enumerate(self.bounds.items()):
            if not (np.isfinite(red[i]) and bp.low <= red[i] <= bp.high):
                if name in self.scaled:
                    f = float(row[0, i] / red[i]) if red[i] not in (0.0,) and np.isfinite(red[i]) else float("nan")
                    out.append(f"{name} = {row[0, i]:.4g} outside its prior [{bp.low * f:.4g}, {bp.high * f:.4g}] "
                               "(the default prior in the record's units)")
                else:
                    out.append(f"{name} = {row[0, i]:.4g} outside its prior [{bp.low:.4g}, {bp.high:.4g}]")
        cols = self._constraint_columns(row)
        for c in self.constraints:
            fn = CONSTRAINTS[c][0] if isinstance(c, str) else c
            if not bool(np.asarray(fn(cols), dtype=bool)[0]):
                label = c if isinstance(c, str) else getattr(c, "__name__", repr(c))
                out.append(f"constraint {label} (constraints={self.constraint_label!r})")
        return out

    @property
    def constraint_label(self) -> str:
        """The name of the active constraint set (or the constraints joined by commas)."""
        named = [c if isinstance(c, str) else getattr(c, "__name__", repr(c)) for c in self.constraints]
        for key, val in CONSTRAINT_SETS.items():
            if tuple(named) == tuple(k for k in val if set(CONSTRAINTS[k][1]) <= set(self.param_names)) \
                    and key != "physical":
                return key
        return ",".join(named)

    def in_support(self, coords) -> np.ndarray:
        """Boolean array, shape (W,): inside the bounds and the constraints."""
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        ok = np.all(np.isfinite(coords), axis=1)
        red = self.reduced(coords)
        with np.errstate(invalid="ignore"):
            ok &= np.all((red >= self._lo) & (red <= self._hi), axis=1)
        if self.constraints and np.any(ok):
            ok[ok] = self.satisfies_constraints(coords[ok])
        return ok

    def __call__(self, coords) -> np.ndarray:
        """Log prior density of theta, shape (W,) (up to the constant of the constraint truncation)."""
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        log_f = self._log_f(coords) if self.scaled else None
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            red = coords * np.exp(-log_f) if self.scaled else coords
            ok = np.all((red >= self._lo) & (red <= self._hi), axis=1)  # False for NaN
            if self.constraints and ok.all():  # the sampler's usual case: no copies of the rows
                ok = self.satisfies_constraints(coords)
            elif self.constraints and ok.any():
                ok[ok] = self.satisfies_constraints(coords[ok])
            # uniform: -log(width); log-uniform: -log(x) - log(log(high / low)); 1 / f from d(theta / f) / d theta
            lp = self._log_const - np.sum(np.log(np.abs(red[:, self._is_log])), axis=1)
            if self.scaled:
                lp -= np.sum(log_f, axis=1)
        return np.where(ok & np.isfinite(lp), lp, -np.inf)

    def sample(self, rng: np.random.Generator, size: int, max_tries: int = 1000) -> np.ndarray:
        """``size`` draws from the prior (rejection for the constraints), shape (size, ndim)."""
        out = np.empty((0, self.ndim))
        for _ in range(max_tries):
            draw = np.column_stack([bp.sample(rng, size) for bp in self.bounds.values()])
            if self.scaled:  # the partners (m, n) are unscaled: f from their drawn values
                draw = draw * np.exp(self._log_f(draw))
            out = np.vstack([out, draw[self.in_support(draw)]])
            if out.shape[0] >= size:
                return out[:size]
        raise ValueError("the constraints exclude (almost) all of the prior box; check priors and constraints")

    def bounds_at(self, point) -> dict:
        """``name -> BoundedPrior`` of theta itself, the scaled defaults evaluated at ``point``'s exponents."""
        row = np.atleast_2d(np.asarray(point, dtype=float))[:1]
        f = np.exp(self._log_f(row))[0]
        return {k: (BoundedPrior(v.low * f[i], v.high * f[i], v.kind) if k in self.scaled else v)
                for i, (k, v) in enumerate(self.bounds.items())}

    def to_dict(self, at=None) -> dict:
        """JSON-serialisable description.

        ``bounds`` are those of :attr:`bounds` (of ``theta / f`` for the
        :attr:`scaled` parameters, described under ``scaled``); with a point
        ``at``, those of theta at that point's exponents (``bounds_at``), e.g.
        the posterior median (what a report compares the draws with).
        """
        bounds = self.bounds if at is None else self.bounds_at(at)
        out = {
            "bounds": {k: v.to_dict() for k, v in bounds.items()},
            "constraints": [c if isinstance(c, str) else getattr(c, "__name__", repr(c)) for c in self.constraints],
            "eps_fixed": self.eps_fixed,
            "noise": self.noise_model,
        }
        if self.scaled:
            out["scaled"] = {k: {"log_f": float(c), "slope": float(s), "partner": p}
                             for k, (c, s, p) in self.scaled.items()}
            out["scale"] = self.scale.to_dict()
            if at is not None:
                out["bounds_of"] = "theta at the posterior median of the exponents"
        return out

    def __repr__(self) -> str:
        parts = [f"{k}{'/f' if k in self.scaled else ''}~{'U' if v.kind == 'uniform' else 'logU'}"
                 f"({v.low:g}, {v.high:g})" for k, v in self.bounds.items()]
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
        if ok.all():  # the sampler's usual case: no copies of the rows
            lp = self._add_log_likelihood(lp, arr)
        elif ok.any():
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

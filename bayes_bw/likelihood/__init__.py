"""Likelihoods, noise models and priors: the log-posterior the sampler explores.

* :mod:`~bayes_bw.likelihood.base`: the interface every likelihood implements
  (:class:`Likelihood`: ``log_likelihood``, ``pointwise``, ``simulate``,
  ``predictive``, ``describe``, ``fingerprint``), the vectorized call emcee
  makes (:class:`LogDensity`), and the priors (:class:`Prior`,
  :class:`BoundedPrior`, :data:`CONSTRAINTS`);
* :mod:`~bayes_bw.likelihood.noise`: the noise models (Eq. 15 with a variance
  floor, :class:`Eq15Noise`; additive, :class:`AdditiveNoise`; both,
  :class:`MixedNoise`; by name :func:`noise_model`) and the default floor
  :func:`default_sigma0`;
* :mod:`~bayes_bw.likelihood.coordinates`: the sampling coordinates
  (:class:`Coordinates`, :func:`default_coordinates`) and the log-posterior in
  them with the exact log-Jacobian (:class:`SampledTarget`);
* :mod:`~bayes_bw.likelihood.conditional`: the likelihood conditioned on the
  input model built from the measured x (:class:`LogPosterior`).
"""

from .base import (
    CONSTRAINT_SETS,
    CONSTRAINTS,
    DEFAULT_CONSTRAINTS,
    PRIOR_UNITS,
    BoundedPrior,
    Likelihood,
    LogDensity,
    Prior,
    as_dataset,
)
from .conditional import LogPosterior
from .coordinates import COORDINATE_CHOICES, Coordinates, DataScale, SampledTarget, Transform, default_coordinates
from .noise import (
    DEFAULT_EPS_BOUNDS,
    DEFAULT_SIGMA_REL_BOUNDS,
    NOISE_MODELS,
    SIGMA0_NOISE_REL,
    SIGMA0_REL,
    AdditiveNoise,
    Eq15Noise,
    MixedNoise,
    NoiseModel,
    default_sigma0,
    noise_model,
)

__all__ = [
    "BoundedPrior",
    "Prior",
    "LogPosterior",
    "Likelihood",
    "LogDensity",
    "Eq15Noise",
    "AdditiveNoise",
    "MixedNoise",
    "NoiseModel",
    "NOISE_MODELS",
    "noise_model",
    "DEFAULT_SIGMA_REL_BOUNDS",
    "CONSTRAINTS",
    "CONSTRAINT_SETS",
    "DEFAULT_CONSTRAINTS",
    "PRIOR_UNITS",
    "COORDINATE_CHOICES",
    "Coordinates",
    "DataScale",
    "SampledTarget",
    "Transform",
    "default_coordinates",
    "DEFAULT_EPS_BOUNDS",
    "SIGMA0_REL",
    "SIGMA0_NOISE_REL",
    "default_sigma0",
    "as_dataset",
]

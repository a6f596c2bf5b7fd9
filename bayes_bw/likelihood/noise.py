"""Noise models: the variance of each measured sample given the simulated one.

Today one model, :class:`Eq15Noise`: Eq. 15 of the reference paper applied to
the output, ``z~_k = z_k + eps |z_k| n2_k`` with standard normal ``n2_k``, with
a variance floor,

.. math:: \\tilde z_k \\sim \\mathcal N\\bigl(z_k(\\theta),\\;
          \\max(\\varepsilon^2 z_k(\\theta)^2, \\sigma_0^2)\\bigr),

independently over ``k``. The floor ``sigma0`` is not part of Eq. 15: without
it the variance is zero wherever the simulated ``z`` crosses zero and a single
sample next to a crossing decides the whole posterior (canonical case at
eps = 5 %: chi^2/N of the truth 22 without a floor, 1.0 with a floor of
0.3 % of rms z). It also covers the input-model error next to the crossings
(:mod:`bayes_bw.likelihood.conditional`). The floor replaces the Eq. 15
variance only where that is smaller (3 % of the samples of the canonical
case), so the noise level is learnt from samples whose variance is exactly
that of Eq. 15. A floor *added* to it, ``eps^2 z^2 + sigma0^2``, puts variance
into every sample that the data do not have, and the likelihood answers with
a smaller eps: at the true theta, over 40 records of the canonical case with
noise on x and z, the maximum-likelihood eps is 0.36 posterior sd below the
truth with an added floor and 0.12 sd above it with this one (the same at
eps = 1, 3, 5 and 10 %); with the floor left out it is 17--23 sd above, from
the input-model error next to the crossings. The default floor
(:func:`default_sigma0`) is 6 % of the noise standard deviation at the rms of
z, ``0.06 eps_ref rms(z)``, with ``eps_ref`` the fixed eps or a moment
estimate of it at the starting point (:func:`bayes_bw.sampler.sample`), and
``0.3 % rms(z)`` when no noise level is known. Chosen by measurement on the
canonical case at 5 % (six seeds, with the floor added): a floor of 0.1 % of
rms z doubles the autocorrelation time (tau 50--61 steps against 33--41), 1 %
biases eps low (posterior mean 2.4 sd below the truth on average). A floor
fixed at 0.3 % of rms z biased eps low at eps = 1 % (the truth 1.2--4.1 sd
above the posterior mean on five seeds, theta unaffected), hence the scaling
with the noise level.

A noise model has a ``name`` (stored with a run), the names of the noise
parameters it reads from the coordinates (``("eps",)`` here), a
:meth:`~Eq15Noise.variance`, the pointwise Gaussian log density
:meth:`~Eq15Noise.log_density` and a :meth:`~Eq15Noise.describe`.
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import as_float

__all__ = ["Eq15Noise", "DEFAULT_EPS_BOUNDS", "SIGMA0_REL", "SIGMA0_NOISE_REL", "default_sigma0"]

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
_LOG_2PI = math.log(2.0 * math.pi)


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


class Eq15Noise:
    """Eq. 15 output noise with a variance floor: ``v_k = max(eps^2 z_k^2, sigma0^2)``.

    Parameters
    ----------
    sigma0 : float
        Variance floor (> 0), in the units of z.
    """

    name = "eq15"
    #: The noise parameters, in the order they follow the model's parameters.
    param_names = ("eps",)
    #: The variance, as recorded with a stored chain (a chain of another noise model is not resumed).
    VARIANCE = "max(eps^2 z^2, sigma0^2)"

    def __init__(self, sigma0: float):
        sigma0 = as_float("sigma0", sigma0)
        if sigma0 <= 0:
            raise ValueError(f"sigma0 must be > 0 (the variance floor of the Eq. 15 likelihood), got {sigma0!r}")
        self.sigma0 = sigma0

    def formula(self, output: str = "z") -> str:
        """Plain text of the observation model of ``output`` (``z~_k ~ N(z_k(theta), ...)``)."""
        return f"{output}~_k ~ N({output}_k(theta), max(eps^2 {output}_k^2, sigma0^2))"

    def variance(self, zsim, eps) -> np.ndarray:
        """Noise variance of each sample, ``max((eps z_sim)^2, sigma0^2)``, shape (W, N).

        ``zsim`` of shape (W, N) (or (N,)) and ``eps`` of shape (W,) (or a float).
        """
        zsim = np.atleast_2d(np.asarray(zsim, dtype=float))
        eps = np.atleast_1d(np.asarray(eps, dtype=float))
        with np.errstate(over="ignore", invalid="ignore"):
            return np.maximum((eps[:, None] * zsim) ** 2, self.sigma0**2)

    def log_density(self, z, zsim: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """Gaussian log density of measured ``z`` (N,) given ``zsim`` (W, N), shape (W, N).

        Rows where the simulation blew up (non-finite or ``|z| >= 1e100``) are ``-inf``.
        """
        with np.errstate(over="ignore", invalid="ignore"):
            v = self.variance(zsim, eps)
            ll = -0.5 * (_LOG_2PI + np.log(v) + (z - zsim) ** 2 / v)
        bad = ~np.all(np.isfinite(zsim) & (np.abs(np.nan_to_num(zsim, nan=np.inf)) < _Z_MAX), axis=1)
        ll[bad] = -np.inf
        return ll

    def draw(self, zsim: np.ndarray, eps: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Measured values drawn around ``zsim`` (W, N) with this noise."""
        sd = np.sqrt(self.variance(zsim, eps))
        return zsim + sd * rng.standard_normal(zsim.shape)

    def describe(self) -> dict:
        return {"noise": self.name, "variance": self.VARIANCE, "sigma0": self.sigma0}

    def __repr__(self) -> str:
        return f"Eq15Noise(sigma0={self.sigma0:.3g})"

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

Other noise
-----------
Real records often carry additive sensor noise instead (a force computed as
``u - m xddot - c xdot - k x``, an LVDT with a noise floor): a standard
deviation that does not scale with ``|z|``. Under the relative weighting of
Eq. 15 such a record is fitted as if the samples near the peaks were the
noisiest, and the estimate is biased. Three noise models are therefore
offered (:data:`NOISE_MODELS`, ``noise=`` of :func:`bayes_bw.sampler.sample`
and :func:`bayes_bw.estimate.estimate`, ``--noise`` on the command line):

* ``"eq15"`` (default, the paper's): ``v_k = max(eps^2 z_k^2, sigma0^2)``;
* ``"additive"``: ``v_k = sigma^2``, sigma sampled with a log-uniform prior
  on ``[1e-4, 1] rms(z)`` (data-scaled: the same prior in any unit of z);
* ``"mixed"``: ``v_k = eps^2 z_k^2 + sigma^2``, both sampled (eps as in
  ``eq15``, sigma as in ``additive``), for a record with both kinds.

How to choose: plot the residuals of a fit against ``|z|`` (the report does,
"residuals vs |z|"). Under Eq. 15 their spread grows in proportion to ``|z|``
from (nearly) zero; under additive noise it is flat; a spread that grows from
a non-zero value is ``mixed``. ``mixed`` contains both others, at the price of
one more coordinate.

A noise model has a ``name`` (stored with a run and in the resume
fingerprint), the names of the noise parameters it reads from the coordinates
(:attr:`NoiseModel.param_names`), their default priors
(:meth:`NoiseModel.default_priors`), a :meth:`~NoiseModel.variance`, the
pointwise Gaussian log density :meth:`~NoiseModel.log_density`,
posterior-predictive draws :meth:`~NoiseModel.draw`, its formula and a
:meth:`~NoiseModel.describe`; :meth:`~NoiseModel.kernel_args` gives the
integer code and parameters of the same density in the compiled kernel
(:func:`bayes_bw.models._kernels.loglik_batch`).
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import as_float

__all__ = ["NoiseModel", "Eq15Noise", "AdditiveNoise", "MixedNoise", "NOISE_MODELS", "noise_model",
           "DEFAULT_EPS_BOUNDS", "DEFAULT_SIGMA_REL_BOUNDS", "SIGMA0_REL", "SIGMA0_NOISE_REL", "default_sigma0"]

#: Bounds of the log-uniform prior on the noise level eps of Eq. 15.
DEFAULT_EPS_BOUNDS = (1.0e-3, 1.0)
#: Bounds of the log-uniform prior on an additive noise sd ``sigma``, as fractions of the rms of the
#: measured z (a data-scaled prior: the same in any unit of z).
DEFAULT_SIGMA_REL_BOUNDS = (1.0e-4, 1.0)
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


def _rms(z) -> float:
    rms = float(np.sqrt(np.mean(np.asarray(z, dtype=float) ** 2)))
    if not rms > 0 or not math.isfinite(rms):
        raise ValueError("data.z is all zero: there is no restoring force to identify")
    return rms


def _as_pars(pars, p: int) -> np.ndarray:
    """Noise parameters as an array of shape (W, p) (a (W,) array or a float for one parameter)."""
    arr = np.asarray(pars, dtype=float)
    if arr.ndim < 2:
        arr = arr.reshape(-1, p)
    return arr


class NoiseModel:
    """The interface of a noise model (see the module notes); subclasses define the variance."""

    name: str = ""
    #: The noise parameters, in the order they follow the model's parameters.
    param_names: tuple[str, ...] = ()
    #: The variance, as recorded with a stored chain (a chain of another noise model is not resumed).
    VARIANCE: str = ""
    #: Integer code of this density in the compiled kernel.
    KERNEL_CODE: int = -1
    #: Variance floor (only Eq. 15 has one; 0 otherwise).
    sigma0: float = 0.0

    def default_priors(self) -> dict:
        """``name -> (low, high, kind)`` of every noise parameter."""
        raise NotImplementedError

    def with_sigma0(self, sigma0: float) -> NoiseModel:
        """The same noise model with another variance floor (no floor: itself)."""
        return self

    def formula(self, output: str = "z") -> str:
        """Plain text of the observation model of ``output`` (``z~_k ~ N(z_k(theta), ...)``)."""
        v = self.VARIANCE.replace(" z^2", f" {output}_k^2").replace("(z)", f"({output})")
        return f"{output}~_k ~ N({output}_k(theta), {v})"

    def variance(self, zsim, pars) -> np.ndarray:
        """Noise variance of each sample, shape (W, N), for ``zsim`` (W, N) and ``pars`` (W, p)."""
        raise NotImplementedError

    def kernel_args(self, pars) -> tuple[int, np.ndarray, float]:
        """``(code, params (W, 2), floor)`` of this density for :func:`~bayes_bw.models._kernels.loglik_batch`."""
        raise NotImplementedError

    def log_density(self, z, zsim: np.ndarray, pars) -> np.ndarray:
        """Gaussian log density of measured ``z`` (N,) given ``zsim`` (W, N), shape (W, N).

        Rows where the simulation blew up (non-finite or ``|z| >= 1e100``) are ``-inf``.
        """
        zsim = np.atleast_2d(np.asarray(zsim, dtype=float))
        with np.errstate(over="ignore", invalid="ignore"):
            v = self.variance(zsim, pars)
            ll = -0.5 * (_LOG_2PI + np.log(v) + (z - zsim) ** 2 / v)
        bad = ~np.all(np.isfinite(zsim) & (np.abs(np.nan_to_num(zsim, nan=np.inf)) < _Z_MAX), axis=1)
        ll[bad] = -np.inf
        return ll

    def draw(self, zsim: np.ndarray, pars, rng: np.random.Generator) -> np.ndarray:
        """Measured values drawn around ``zsim`` (W, N) with this noise."""
        sd = np.sqrt(self.variance(zsim, pars))
        return zsim + sd * rng.standard_normal(np.shape(zsim))

    def moment_start(self, z, zsim) -> tuple[np.ndarray, np.ndarray]:
        """Moment estimates of the noise parameters from residuals at ``zsim`` (N,), and rough sds."""
        raise NotImplementedError

    def describe(self) -> dict:
        return {"noise": self.name, "variance": self.VARIANCE, "parameters": list(self.param_names)}


class Eq15Noise(NoiseModel):
    """Eq. 15 output noise with a variance floor: ``v_k = max(eps^2 z_k^2, sigma0^2)``.

    Parameters
    ----------
    sigma0 : float
        Variance floor (> 0), in the units of z.
    """

    name = "eq15"
    param_names = ("eps",)
    VARIANCE = "max(eps^2 z^2, sigma0^2)"
    KERNEL_CODE = 0

    def __init__(self, sigma0: float):
        sigma0 = as_float("sigma0", sigma0)
        if sigma0 <= 0:
            raise ValueError(f"sigma0 must be > 0 (the variance floor of the Eq. 15 likelihood), got {sigma0!r}")
        self.sigma0 = sigma0

    def default_priors(self) -> dict:
        return {"eps": (*DEFAULT_EPS_BOUNDS, "loguniform")}

    def with_sigma0(self, sigma0: float) -> Eq15Noise:
        return Eq15Noise(sigma0)

    def formula(self, output: str = "z") -> str:
        return f"{output}~_k ~ N({output}_k(theta), max(eps^2 {output}_k^2, sigma0^2))"

    def variance(self, zsim, eps) -> np.ndarray:
        """Noise variance of each sample, ``max((eps z_sim)^2, sigma0^2)``, shape (W, N).

        ``zsim`` of shape (W, N) (or (N,)) and ``eps`` of shape (W,) or (W, 1) (or a float).
        """
        zsim = np.atleast_2d(np.asarray(zsim, dtype=float))
        eps = _as_pars(eps, 1)[:, 0]
        with np.errstate(over="ignore", invalid="ignore"):
            return np.maximum((eps[:, None] * zsim) ** 2, self.sigma0**2)

    def kernel_args(self, pars):
        eps = _as_pars(pars, 1)[:, 0]
        return self.KERNEL_CODE, np.column_stack([eps, np.zeros_like(eps)]), self.sigma0

    def moment_start(self, z, zsim):
        r2 = (np.asarray(z) - zsim) ** 2 - self.sigma0**2
        eps = math.sqrt(max(float(np.sum(r2) / np.sum(zsim**2)), 1e-8))
        return np.array([eps]), np.array([eps / math.sqrt(2.0 * zsim.size)])

    def describe(self) -> dict:
        return {"noise": self.name, "variance": self.VARIANCE, "sigma0": self.sigma0, "parameters": ["eps"]}

    def __repr__(self) -> str:
        return f"Eq15Noise(sigma0={self.sigma0:.3g})"


class AdditiveNoise(NoiseModel):
    """Additive Gaussian noise of constant sd: ``v_k = sigma^2``.

    Parameters
    ----------
    scale : float
        The rms of the measured z (> 0): the default prior of ``sigma`` is
        log-uniform on ``DEFAULT_SIGMA_REL_BOUNDS`` times it.
    """

    name = "additive"
    param_names = ("sigma",)
    VARIANCE = "sigma^2"
    KERNEL_CODE = 1

    def __init__(self, scale: float):
        scale = as_float("scale", scale)
        if not scale > 0:
            raise ValueError(f"scale must be > 0 (the rms of z), got {scale!r}")
        self.scale = scale

    def default_priors(self) -> dict:
        lo, hi = DEFAULT_SIGMA_REL_BOUNDS
        return {"sigma": (lo * self.scale, hi * self.scale, "loguniform")}

    def variance(self, zsim, pars) -> np.ndarray:
        zsim = np.atleast_2d(np.asarray(zsim, dtype=float))
        sigma = _as_pars(pars, 1)[:, 0]
        return np.broadcast_to((sigma**2)[:, None], zsim.shape).copy()

    def kernel_args(self, pars):
        sigma = _as_pars(pars, 1)[:, 0]
        return self.KERNEL_CODE, np.column_stack([np.zeros_like(sigma), sigma]), 0.0

    def moment_start(self, z, zsim):
        sigma = max(math.sqrt(float(np.mean((np.asarray(z) - zsim) ** 2))), 1.01 * DEFAULT_SIGMA_REL_BOUNDS[0]
                    * self.scale)
        return np.array([sigma]), np.array([sigma / math.sqrt(2.0 * zsim.size)])

    def describe(self) -> dict:
        return {"noise": self.name, "variance": self.VARIANCE, "scale": self.scale, "parameters": ["sigma"]}

    def __repr__(self) -> str:
        return f"AdditiveNoise(scale={self.scale:.3g})"


class MixedNoise(AdditiveNoise):
    """Relative and additive noise together: ``v_k = eps^2 z_k^2 + sigma^2``, both sampled.

    Parameters
    ----------
    scale : float
        The rms of the measured z (the prior of ``sigma`` as in :class:`AdditiveNoise`).
    """

    name = "mixed"
    param_names = ("eps", "sigma")
    VARIANCE = "eps^2 z^2 + sigma^2"
    KERNEL_CODE = 2

    def default_priors(self) -> dict:
        return {"eps": (*DEFAULT_EPS_BOUNDS, "loguniform"), **super().default_priors()}

    def variance(self, zsim, pars) -> np.ndarray:
        zsim = np.atleast_2d(np.asarray(zsim, dtype=float))
        pars = _as_pars(pars, 2)
        with np.errstate(over="ignore", invalid="ignore"):
            return (pars[:, :1] * zsim) ** 2 + pars[:, 1:2] ** 2

    def kernel_args(self, pars):
        return self.KERNEL_CODE, np.ascontiguousarray(_as_pars(pars, 2)), 0.0

    def moment_start(self, z, zsim):
        # r^2 = sigma^2 + eps^2 z^2 in the mean: least squares on (1, z^2), each kept inside its prior
        r2 = (np.asarray(z) - zsim) ** 2
        coef = np.linalg.lstsq(np.column_stack([np.ones_like(zsim), zsim**2]), r2, rcond=None)[0]
        s_lo = 1.01 * DEFAULT_SIGMA_REL_BOUNDS[0] * self.scale
        sigma = math.sqrt(max(float(coef[0]), s_lo**2))
        eps = math.sqrt(max(float(coef[1]), (1.01 * DEFAULT_EPS_BOUNDS[0]) ** 2))
        n = math.sqrt(0.5 * zsim.size)
        return np.array([eps, sigma]), np.array([eps, sigma]) / n

    def __repr__(self) -> str:
        return f"MixedNoise(scale={self.scale:.3g})"


#: The noise models by name (``noise=`` of :func:`~bayes_bw.sampler.sample`, ``--noise``).
NOISE_MODELS = {"eq15": Eq15Noise, "additive": AdditiveNoise, "mixed": MixedNoise}


def noise_model(noise, z, sigma0: float | None = None) -> NoiseModel:
    """The noise model named ``noise`` for measured ``z`` (a :class:`NoiseModel` is returned as is).

    ``sigma0`` is the variance floor of ``"eq15"`` (default :func:`default_sigma0`);
    the other models take the rms of ``z`` as the scale of their prior.
    """
    if isinstance(noise, NoiseModel):
        return noise
    if noise is None:
        noise = "eq15"
    if not isinstance(noise, str) or noise not in NOISE_MODELS:
        raise ValueError(f"noise must be one of {', '.join(map(repr, NOISE_MODELS))} or a NoiseModel, "
                         f"got {noise!r}")
    if noise == "eq15":
        return Eq15Noise(default_sigma0(z) if sigma0 is None else sigma0)
    return NOISE_MODELS[noise](_rms(z))

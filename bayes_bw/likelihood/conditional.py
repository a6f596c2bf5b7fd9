"""The likelihood conditioned on the input model: the log-posterior the sampler explores.

Given the simulated restoring force ``z_k(theta)`` of a model driven by an
input model built once from the data, each measured sample is Gaussian with
the variance of the chosen noise model (:mod:`bayes_bw.likelihood.noise`: by
default Eq. 15 with its floor, :class:`~bayes_bw.likelihood.noise.Eq15Noise`;
or additive, or both), independently over ``k``. The sampler's hot path
simulates and reduces to the log-likelihood in one compiled call
(:meth:`~bayes_bw.models.HysteresisModel.loglik_batch`); the pointwise values
(for LOO) are computed in numpy, in batches.

Input noise
-----------
Eq. 15 perturbs the displacement as well, ``x~_k = x_k + eps |x_k| n1_k``, and
the simulation needs the input *velocity* between samples. This likelihood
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
the noise model's parameters (``eps`` unless fixed; ``sigma``). Each parameter has an independent bounded
prior (:class:`~bayes_bw.likelihood.base.BoundedPrior`: uniform by default,
log-uniform on request); ``eps`` has a log-uniform (scale-invariant, Jeffreys)
prior on ``DEFAULT_EPS_BOUNDS``. Optional physical constraints cut the support
(:data:`~bayes_bw.likelihood.base.CONSTRAINT_SETS`: by default ``"bounded"``,
``alpha > 0`` only; ``"bouc-wen-stable"`` adds ``beta + gamma > 0``, which keeps
the Bouc--Wen loop bounded on loading for any displacement). Outside the support, or where the simulation blows
up, the log-posterior is ``-inf`` -- never NaN, which emcee rejects.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

import numpy as np

from .._validation import as_float
from ..excitation import Excitation
from ..input_model import input_model
from ..models import get_model
from .base import DEFAULT_CONSTRAINTS, Likelihood, Prior, as_dataset
from .coordinates import DataScale
from .noise import Eq15Noise, NoiseModel, default_sigma0, noise_model

__all__ = ["LogPosterior"]

#: Rows simulated per call when computing pointwise values for many draws.
_BATCH = 512


class LogPosterior(Likelihood):
    """Vectorized, picklable log-posterior of Eq. 15 for emcee (``vectorize=True``).

    The likelihood conditioned on the input model (``name = "conditional"``).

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
        Variance floor (> 0) of the Eq. 15 noise, in the units of z.
    z0 : float
        Initial Bouc--Wen state.
    substeps : int, optional
        Runge--Kutta steps per sample interval (default from the excitation).
    noise : NoiseModel, optional
        The noise model (default :class:`~bayes_bw.likelihood.noise.Eq15Noise`
        with floor ``sigma0``); ``prior`` must hold its parameters.
    warmup : float
        Seconds at the start of the record that are simulated (from ``z0``)
        but left out of the likelihood, so that an unknown initial hysteretic
        state has decayed before the data count (default 0: every sample
        counts). The pointwise log-likelihood of those samples is 0.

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

    name = "conditional"
    #: The noise-variance model (recorded with a stored chain, so that a chain
    #: of another likelihood is not resumed).
    VARIANCE = Eq15Noise.VARIANCE

    def __init__(self, model, excitation: Excitation, z, prior: Prior, *, sigma0: float | None = None,
                 z0: float = 0.0, substeps: int | None = None, noise: NoiseModel | None = None,
                 warmup: float = 0.0):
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
        if noise is None:
            if sigma0 is None:
                raise TypeError("LogPosterior needs sigma0 (the Eq. 15 variance floor) or a noise model")
            noise = Eq15Noise(sigma0)
        elif not isinstance(noise, NoiseModel):
            raise TypeError(f"noise must be a bayes_bw.likelihood.NoiseModel, got {type(noise).__name__}")
        elif sigma0 is not None:
            noise = noise.with_sigma0(sigma0)
        if prior.noise_model != noise.name:
            raise ValueError(f"prior is for the {prior.noise_model!r} noise model, not {noise.name!r}")
        self.noise = noise
        self.excitation = excitation
        self.z = z
        self.prior = prior
        self.z0 = as_float("z0", z0)
        self.substeps = substeps
        self._k = len(prior.param_names)
        self.warmup = as_float("warmup", warmup)
        t = np.asarray(excitation.t, dtype=float)
        duration = float(t[-1] - t[0]) if t.size else 0.0
        if not 0.0 <= self.warmup < 0.9 * duration:
            raise ValueError(f"warmup must be >= 0 seconds and leave at least 10 % of the record "
                             f"({duration:.4g} s), got {warmup!r}")
        #: Index of the first sample in the likelihood.
        self.first = int(np.searchsorted(t - t[0], self.warmup, side="left")) if self.warmup > 0 else 0

    @classmethod
    def from_data(cls, data, model="present", *, priors: Mapping | None = None, constraints=DEFAULT_CONSTRAINTS,
                  eps: float | None = None, sigma0: float | None = None, excitation: Excitation | None = None,
                  z0: float = 0.0, substeps: int | None = None, eps_ref: float | None = None,
                  prior_scale="data", noise="eq15", warmup: float = 0.0) -> LogPosterior:
        """Build the log-posterior of a dataset with the default input model.

        Parameters
        ----------
        data : Dataset or path
        model, priors, constraints, eps
            See :class:`~bayes_bw.likelihood.Prior`.
        sigma0 : float, optional
            Variance floor; default :func:`~bayes_bw.likelihood.default_sigma0`
            (with ``eps_ref``, or the fixed ``eps``).
        excitation : Excitation, optional
            Input model; default :func:`~bayes_bw.input_model.input_model`.
        z0, substeps
            See :class:`LogPosterior`.
        eps_ref : float, optional
            A rough noise level setting the default ``sigma0``.
        prior_scale : "data", DataScale or None
            Scales the default priors follow (:class:`~bayes_bw.likelihood.Prior`):
            ``"data"`` (default) the record's (rms of x, of the input velocity
            and of z); None: the default box as it is, in any units.
        noise : {"eq15", "additive", "mixed"} or NoiseModel
            The noise model (:data:`~bayes_bw.likelihood.noise.NOISE_MODELS`).
        warmup : float
            See :class:`LogPosterior`.
        """
        data = as_dataset(data)
        noise = noise_model(noise, data.z, sigma0=1.0)
        if excitation is None:
            excitation = input_model(data)
        elif not isinstance(excitation, Excitation):
            raise TypeError(f"excitation must be an Excitation, got {type(excitation).__name__}")
        if isinstance(prior_scale, str):
            if prior_scale != "data":
                raise ValueError(f"prior_scale must be 'data', a DataScale or None, got {prior_scale!r}")
            prior_scale = DataScale.of(excitation.x, excitation.xdot, data.z)
        elif prior_scale is not None and not isinstance(prior_scale, DataScale):
            raise TypeError(f"prior_scale must be 'data', a DataScale or None, got {type(prior_scale).__name__}")
        prior = Prior(model, priors=priors, constraints=constraints, eps=eps, scale=prior_scale, noise=noise)
        if excitation.n_samples != data.n_samples:
            raise ValueError(f"excitation has {excitation.n_samples} samples, data has {data.n_samples}")
        if sigma0 is None:
            sigma0 = default_sigma0(data.z, eps if eps is not None else eps_ref)
        return cls(prior.model, excitation, data.z, prior, sigma0=sigma0, z0=z0, substeps=substeps, noise=noise,
                   warmup=warmup)

    def with_sigma0(self, sigma0: float) -> LogPosterior:
        """The same log-posterior with another variance floor (of the Eq. 15 noise; else the same)."""
        return LogPosterior(self.model, self.excitation, self.z, self.prior, z0=self.z0, substeps=self.substeps,
                            noise=self.noise.with_sigma0(sigma0), warmup=self.warmup)

    @property
    def data_scale(self) -> DataScale:
        """The record's scales (rms of the input model's x and xdot, and of the measured z)."""
        return DataScale.of(self.excitation.x, self.excitation.xdot, self.z)

    @property
    def sigma0(self) -> float:
        """Variance floor of the noise model (0 for a model without one)."""
        return self.noise.sigma0

    def split(self, coords) -> tuple[np.ndarray, np.ndarray]:
        """``(thetas (W, k), noise parameters (W, p))`` from coordinates of shape (W, ndim).

        The noise parameters are those of ``noise.param_names`` (a fixed eps filled in).
        """
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        th = coords[:, : self._k]
        cols = []
        j = self._k
        for name in self.noise.param_names:
            if name == "eps" and self.prior.eps_fixed is not None:
                cols.append(np.full(coords.shape[0], self.prior.eps_fixed))
            else:
                cols.append(coords[:, j])
                j += 1
        return th, np.column_stack(cols)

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

    def variance(self, zsim, pars) -> np.ndarray:
        """Noise variance of each sample (e.g. ``max((eps z_sim)^2, sigma0^2)``), shape (W, N).

        ``zsim`` of shape (W, N) (or (N,)) and the noise parameters of shape
        (W, p) (for one parameter also (W,) or a float).
        """
        return self.noise.variance(zsim, pars)

    def pointwise(self, coords, dtype=float) -> np.ndarray:
        """Log-likelihood of every sample, shape (W, N) (``-inf`` rows for blow-ups).

        Computed in batches of ``_BATCH`` rows (the memory of one batch's
        simulation at a time) and stored as ``dtype`` (e.g. ``numpy.float32``).
        """
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        out = np.empty((coords.shape[0], self.n_samples), dtype=dtype)
        for lo in range(0, coords.shape[0], _BATCH):
            part = coords[lo : lo + _BATCH]
            _, pars = self.split(part)
            out[lo : lo + _BATCH] = self.noise.log_density(self.z, self.simulate(part), pars)
        if self.first:
            finite = np.isfinite(out[:, self.first :]).all(axis=1)
            out[:, : self.first] = np.where(finite, 0.0, -np.inf)[:, None]
        return out

    def log_likelihood_pointwise(self, coords, dtype=float) -> np.ndarray:
        """Same as :meth:`pointwise`."""
        return self.pointwise(coords, dtype=dtype)

    def log_likelihood(self, coords) -> np.ndarray:
        """Total log-likelihood, shape (W,), simulated and summed in the compiled kernel."""
        th, pars = self.split(coords)
        code, kpars, floor = self.noise.kernel_args(pars)
        return self.model.loglik_batch(th, self.excitation, self.z, code, kpars, floor, z0=self.z0,
                                       substeps=self.substeps, first=self.first)

    def predictive(self, coords, rng: np.random.Generator) -> np.ndarray:
        """Posterior-predictive draws of the measured z (the model's noise), shape (W, N)."""
        _, pars = self.split(coords)
        return self.noise.draw(self.simulate(coords), pars, rng)

    def _add_log_likelihood(self, lp, coords) -> np.ndarray:
        # one compiled call for every in-support row, simulated and reduced there (the sampler's hot path)
        return lp + self.log_likelihood(coords)

    # -- what it is ---------------------------------------------------------
    def describe(self) -> dict:
        """``name``, ``formula`` (what the code computes), ``noise`` and the settings.

        Examples
        --------
        >>> from bayes_bw import harmonic, synthetic, CANONICAL_TRUTH
        >>> lp = LogPosterior.from_data(synthetic("present", CANONICAL_TRUTH, harmonic(), noise=0.05, seed=1))
        >>> lp.describe()["formula"]
        'z~_k ~ N(z_k(theta), max(eps^2 z_k^2, sigma0^2))'
        """
        eps = self.prior.eps_fixed
        out = {
            "name": self.name,
            "formula": self.noise.formula("z"),
            "noise": self.noise.name,
            "variance": self.noise.VARIANCE,
            "sigma0": float(self.sigma0),
            "noise_parameters": list(self.noise.param_names),
            "eps": "sampled" if eps is None else float(eps),
            "input": "conditioned on the input model built from the measured x (its error is not propagated)",
            "input_model": str(self.excitation.info.get("method", self.excitation.kind)),
            "z0": float(self.z0),
            "warmup_s": float(self.warmup),
            "warmup_samples": int(self.first),
            "model": self.model.name,
        }
        if "eps" not in self.noise.param_names:
            del out["eps"]
        if self.noise.name != "eq15":
            del out["sigma0"]
        return out

    def fingerprint(self) -> dict:
        """Data hash, model, coordinates, floor, variance model and prior (resume checks)."""
        h = hashlib.sha256()
        for arr in (self.excitation.t, self.excitation.x, self.excitation.xdot, self.z):
            h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
        return {
            "model": self.model.name,
            "names": list(self.names),
            "sigma0": float(self.sigma0),
            "variance": self.noise.VARIANCE,
            "noise": self.noise.name,
            "warmup_samples": int(self.first),
            "prior": self.prior.to_dict(),
            "data_sha256": h.hexdigest(),
        }

    def __repr__(self) -> str:
        return (f"LogPosterior(model={self.model.name!r}, n_samples={self.n_samples}, noise={self.noise!r}, "
                f"{self.prior!r})")

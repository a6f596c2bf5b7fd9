"""Parametric bootstrap of the estimator: the uncertainty with the noise on the input.

:func:`bootstrap` redraws records from the estimate and its input model with
Eq. 15 noise on x and z at the levels found in the data and refits each one;
:class:`BootstrapResult` holds the draws, their bias, spread and the factor by
which the Jacobian standard errors understate them.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_int
from ..data import Dataset
from ..exceptions import ConvergenceWarning, InputNoiseWarning
from ..input_model import relative_input_noise
from ..models import get_model
from .estimator import estimate
from .results import EstimateResult

__all__ = ["bootstrap", "BootstrapResult", "INPUT_NOISE_FACTOR"]

#: :func:`bootstrap` warns when its root-mean-square error exceeds the Jacobian
#: standard error by more than this factor for some parameter.
INPUT_NOISE_FACTOR = 2.0


def _relative_noise(measured, fitted) -> float:
    """The Eq. 15 level ``eps`` that explains ``measured - fitted``: ``|r| / |fitted|``."""
    den = float(np.sum(np.asarray(fitted, dtype=float) ** 2))
    return math.sqrt(float(np.sum((np.asarray(measured) - fitted) ** 2)) / den) if den > 0 else 0.0


@dataclass(eq=False)
class BootstrapResult:
    """Result of :func:`bootstrap`.

    Attributes
    ----------
    estimate : EstimateResult
        The estimate from the data.
    draws : ndarray, shape (B_ok, k)
        The estimates from the converged replicates.
    n_failed : int
        Replicates whose estimate did not converge (left out of ``draws``).
    eps_x, eps_z : float
        The Eq. 15 noise levels of the replicates, from the residuals of the
        input model and of the fit.
    bias, std, rmse : dict
        ``mean(draws) - estimate``, the standard deviation of the draws and
        ``sqrt(bias^2 + std^2)``, by parameter name.
    cov : ndarray, shape (k, k)
        Covariance of the draws.
    """

    estimate: EstimateResult
    draws: np.ndarray
    n_failed: int
    eps_x: float
    eps_z: float
    seed: int | None

    @property
    def names(self) -> tuple[str, ...]:
        return self.estimate.model.param_names

    def _stat(self, values) -> dict[str, float]:
        return dict(zip(self.names, np.asarray(values, dtype=float).tolist()))

    @property
    def bias(self) -> dict[str, float]:
        return self._stat(self.draws.mean(axis=0) - self.estimate.params.to_array())

    @property
    def std(self) -> dict[str, float]:
        return self._stat(self.draws.std(axis=0, ddof=1))

    @property
    def rmse(self) -> dict[str, float]:
        return {k: math.hypot(self.bias[k], self.std[k]) for k in self.names}

    @property
    def cov(self) -> np.ndarray:
        return np.cov(self.draws, rowvar=False)

    def understatement(self) -> dict[str, float] | None:
        """``rmse / (Jacobian standard error)`` by name; None without a covariance."""
        std = self.estimate.std
        if std is None:
            return None
        return {k: self.rmse[k] / std[k] if std[k] > 0 else math.inf for k in self.names}

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimate": self.estimate.to_dict(),
            "replicates": int(self.draws.shape[0] + self.n_failed),
            "n_failed": int(self.n_failed),
            "eps_x": self.eps_x,
            "eps_z": self.eps_z,
            "seed": self.seed,
            "bias": self.bias,
            "std": self.std,
            "rmse": self.rmse,
            "cov": self.cov.tolist(),
            "understatement": self.understatement(),
        }

    def summary(self) -> str:
        """The estimate with its Jacobian standard error beside the bootstrap's bias, sd and rmse."""
        names = self.names
        est = self.estimate
        jse = est.std or {}
        ratio = self.understatement() or {}
        lines = [f"parametric bootstrap of the {est.model.name} estimate: {self.draws.shape[0]} replicates "
                 f"({self.n_failed} failed), Eq. 15 noise eps_x = {self.eps_x:.3g} on x, eps_z = {self.eps_z:.3g} on z"]
        lines.append("  " + "  ".join(f"{k:>10s}" for k in ("", *names)))
        rows = [("estimate", est.params), ("std err", jse), ("boot bias", self.bias), ("boot sd", self.std),
                ("boot rmse", self.rmse), ("rmse/se", ratio)]
        for label, row in rows:
            if row:
                lines.append("  " + f"{label:>10s}  " + "  ".join(f"{row[k]:10.4g}" for k in names))
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def bootstrap(data: Dataset, model="present", *, replicates: int = 20, seed: int | None = 0,
              result: EstimateResult | None = None, **estimate_options) -> BootstrapResult:
    """Parametric bootstrap of :func:`estimate`, with the noise on the input as well.

    The standard errors of :attr:`EstimateResult.cov` come from the Jacobian
    of the output error: they treat the input model as exact. With Eq. 15
    noise on the measured ``x`` the input model carries noise of its own,
    which the output error turns into bias and scatter (errors in
    variables). The bootstrap measures both: it takes the estimate and the
    input model as the truth, draws ``replicates`` records from them with
    Eq. 15 noise on x and z at the levels found in the data, and estimates
    each replicate the way the data were estimated.

    Parameters
    ----------
    data : Dataset
    model : str or HysteresisModel
    replicates : int
        Number of bootstrap records (at least 2).
    seed : int or None
        Seed of the replicates' noise.
    result : EstimateResult, optional
        The estimate of ``data`` with the same ``model`` and
        ``estimate_options`` (computed when not given).
    **estimate_options
        Passed to :func:`estimate` for the data and for every replicate. A
        given ``excitation`` is treated as exact: the replicates then carry
        noise on z alone. Measured ``xdot``/``xddot`` columns are kept as
        they are (their noise is not simulated).

    Returns
    -------
    BootstrapResult

    Warns
    -----
    InputNoiseWarning
        When the bootstrap's root-mean-square error of some parameter
        exceeds its Jacobian standard error by more than
        :data:`INPUT_NOISE_FACTOR`.

    Raises
    ------
    ValueError
        If the estimate of ``data`` did not converge, or ``replicates < 2``.

    Notes
    -----
    Measured on the swept sine of the paper's Table 6 (1--10 Hz, 20 s,
    200 Hz, the Table 6 parameters) at 1 % noise on x and z: the estimate of
    beta is 33 Jacobian standard errors from the truth and that of n 24,
    with a smoothing-spline input model. The bootstrap's standard deviations
    are 20 and 31 standard errors. On the harmonic records of Section 3.4
    (a one-harmonic Fourier input model) the two agree within a factor of
    about 1.5.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
    >>> from bayes_bw.estimate import bootstrap
    >>> data = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    >>> boot = bootstrap(data, replicates=10)
    >>> boot.draws.shape
    (10, 6)
    """
    model = get_model(model)
    replicates = as_int("replicates", replicates, minimum=2)
    if result is None:
        result = estimate(data, model, **estimate_options)
    elif not isinstance(result, EstimateResult):
        raise TypeError(f"result must be an EstimateResult, got {type(result).__name__}")
    if not result.converged:
        raise ValueError(f"the estimate of the data did not converge ({result.message}); there is nothing to "
                         "bootstrap")
    exc = result.excitation
    exact_input = estimate_options.get("excitation") is not None
    z_hat = result.z_fit  # the simulation at the estimate (with the estimate's z0)
    eps_z = _relative_noise(data.z, z_hat)
    eps_x = 0.0 if exact_input else relative_input_noise(data.x, exc.x)
    rng = np.random.default_rng(seed)
    draws, failed = _refit_replicates(data, model, result, eps_x, eps_z, rng, replicates, estimate_options)
    if len(draws) < 2:
        raise ValueError(f"only {len(draws)} of {replicates} bootstrap replicates converged")
    out = BootstrapResult(estimate=result, draws=np.array(draws), n_failed=failed, eps_x=eps_x, eps_z=eps_z,
                          seed=seed)
    ratio = out.understatement()
    if ratio is not None:
        worst = max(ratio, key=ratio.get)
        if ratio[worst] > INPUT_NOISE_FACTOR:
            warnings.warn(
                f"bootstrap: the root-mean-square error of {worst} is {ratio[worst]:.1f} times its Jacobian "
                f"standard error (input noise eps_x = {eps_x:.3g}); the estimate's cov understates the "
                "uncertainty -- use the bootstrap's", InputNoiseWarning, stacklevel=2)
    return out


def _refit_replicates(data, model, result, eps_x, eps_z, rng, replicates, estimate_options):
    """Estimates of ``replicates`` records drawn around ``result`` with Eq. 15 noise; and how many failed."""
    exc, z_hat = result.excitation, result.z_fit
    prov = {} if data.fundamental is None else {"fundamental": data.fundamental}
    draws, failed = [], 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for _ in range(replicates):
            n1, n2 = rng.standard_normal((2, data.n_samples))
            x_b = exc.x + eps_x * np.abs(exc.x) * n1
            z_b = z_hat + eps_z * np.abs(z_hat) * n2
            rec = Dataset(t=data.t, x=x_b, z=z_b, xdot=data.xdot, xddot=data.xddot, provenance=prov)
            r = estimate(rec, model, **estimate_options)
            if r.converged:
                draws.append(r.params.to_array())
            else:
                failed += 1
    return draws, failed

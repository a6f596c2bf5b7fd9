"""What one call of :func:`~bayes_bw.estimate.estimate` carries through its stages.

:class:`_Options` holds the validated options, :class:`_Run` the problem, the
log of the stages so far and the :class:`~bayes_bw.estimate.EstimateResult` a
run ends in (converged or not).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..data import Dataset, relative_error_Ez
from ..excitation import Excitation
from ..models import HysteresisModel, Parameters
from ._lsq import _params_or_none
from .results import EstimateResult


@dataclass(frozen=True, eq=False)
class _Options:
    """The validated options of :func:`~bayes_bw.estimate.estimate` (``paper=True`` already applied)."""

    m1: float                   # the m fixed in stage 1 (1.0 for bw, which has no m)
    n0: float
    form: str
    refine: bool
    weights: object             # "relative", "none" or the given array
    wfixed: np.ndarray | None   # the given weights array, or None
    weight_floor: float
    bnd: tuple | None           # (lo, hi) of stages 2-3; None: unbounded Levenberg--Marquardt
    box: tuple                  # (lo, hi) an estimate must lie strictly inside
    z_window: int | None
    z_polyorder: int
    z0: float
    ls_kw: dict                 # extra keyword arguments of scipy.optimize.least_squares
    start: dict                 # EstimateResult.start


@dataclass(eq=False)
class _Run:
    """One fit in progress: the problem, its options and the stages done so far."""

    model: HysteresisModel
    data: Dataset
    exc: Excitation
    opts: _Options
    t_start: float
    stages: list = field(default_factory=list)
    nfev: int = 0
    stage1: Parameters | None = None
    stage2: Parameters | None = None

    def result(self, theta, cov, reason, refined, sigma, zfit, rnorm, ok_message) -> EstimateResult:
        """The result at ``theta``; not converged when ``reason`` is given (or ``theta`` is no parameter set)."""
        params = _params_or_none(self.model, theta)
        if params is None:
            params = self.stage2 if self.stage2 is not None else self.stage1
            reason = reason or "non-finite or non-positive exponent in the estimate"
        E_z = relative_error_Ez(self.data.z, zfit) if np.all(np.isfinite(zfit)) else math.inf
        converged = reason is None
        return EstimateResult(
            model=self.model, params=params, stage1=self.stage1, stage2=self.stage2,
            cov=cov if converged else None, converged=converged, message=ok_message if converged else reason,
            E_z=E_z, residual_norm=rnorm, nfev=self.nfev, form=self.opts.form, refined=refined, sigma=sigma,
            z_fit=zfit, excitation=self.exc, stages=self.stages, start=self.opts.start,
            seconds=time.perf_counter() - self.t_start,
        )

    def failed(self, reason: str) -> EstimateResult:
        """A result that did not converge, at the last finite estimate (or mid-bounds), without a simulation."""
        p = self.stage2 if self.stage2 is not None else self.stage1
        if p is None:
            b = self.model.default_bounds
            p = self.model.params(np.array([b[k][0] + 0.5 * (b[k][1] - b[k][0]) for k in self.model.param_names]))
        return self.result(p.to_array(), None, reason, self.opts.refine, None,
                           np.full(self.data.n_samples, np.nan), math.inf, "")

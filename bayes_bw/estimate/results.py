"""The results of the estimator and the checks that decide whether a fit is an estimate.

:class:`EstimateResult` (one fit) and :class:`MultistartResult` (a grid of
starts), and the failure checks applied to the end point of the last stage:
the optimiser's status, plausibility (inside and off the bounds, finite,
positive exponents), a bounded fit held at a bound, a simulation that blows up
and one that explains too little of z (:data:`MAX_E_Z`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..data import relative_error_Ez
from ..excitation import Excitation
from ..models import HysteresisModel, Parameters
from ._lsq import _STATUS

__all__ = ["EstimateResult", "MultistartResult", "MAX_E_Z", "NEAR_BOUND"]

#: A fit whose E_z (Eq. 16) exceeds this explains too little of z to be an estimate.
MAX_E_Z = 0.5
#: Fraction of a parameter's range within which an end point counts as stuck at a bound.
NEAR_BOUND = 0.01


@dataclass(eq=False)
class EstimateResult:
    """Result of :func:`estimate`.

    Attributes
    ----------
    model : HysteresisModel
    params : Parameters
        The final estimate (stage 3, or stage 2 without refinement).
    stage1, stage2 : Parameters or None
        Estimates after stage 1 (linear least squares with ``m0, n0``) and
        stage 2 (Levenberg--Marquardt on the equation error).
    cov : ndarray, shape (k, k), or None
        Approximate covariance ``s^2 (J^T J)^-1`` from the Jacobian of the last
        stage at the estimate, ``s^2`` the residual variance; None when the
        fit failed or ``J`` is rank deficient.
    converged : bool
        False when the fit failed; ``message`` says why.
    message : str
    E_z : float
        Eq. 16 between the measured z and the simulation at ``params``
        (a fraction; ``inf`` when the simulation blows up).
    residual_norm : float
        Euclidean norm of the residual vector of the last stage.
    nfev : int
        Residual evaluations (iterations) of stages 2 and 3.
    form : str
        Equation-error form of stages 1--2.
    refined : bool
        Whether stage 3 ran.
    sigma : float or None
        Root mean square of the weighted stage-3 residuals: with the default
        relative weights an estimate of the noise level ``eps`` of Eq. 15.
    z_fit : ndarray, shape (N,)
        Simulated z at ``params``.
    excitation : Excitation
        The input model used (reuse it for the posterior).
    stages : list of dict
        Per stage: name, params, cost, nfev, status, message, seconds.
    start : dict
        ``m0``, ``n0`` and the options of the fit.
    seconds : float
    """

    model: HysteresisModel
    params: Parameters
    stage1: Parameters | None
    stage2: Parameters | None
    cov: np.ndarray | None
    converged: bool
    message: str
    E_z: float
    residual_norm: float
    nfev: int
    form: str
    refined: bool
    sigma: float | None
    z_fit: np.ndarray = field(repr=False)
    excitation: Excitation = field(repr=False)
    stages: list = field(default_factory=list, repr=False)
    start: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def std(self) -> dict[str, float] | None:
        """Standard errors ``sqrt(diag(cov))`` by name, or None."""
        if self.cov is None:
            return None
        return dict(zip(self.model.param_names, np.sqrt(np.diag(self.cov)).tolist()))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable summary (no arrays but ``cov``)."""

        def _p(p):
            return None if p is None else {k: float(v) for k, v in p.items()}

        return {
            "model": self.model.name,
            "params": _p(self.params),
            "stage1": _p(self.stage1),
            "stage2": _p(self.stage2),
            "E_z": float(self.E_z) if math.isfinite(self.E_z) else None,
            "converged": bool(self.converged),
            "message": self.message,
            "cov": None if self.cov is None else self.cov.tolist(),
            "std": self.std,
            "residual_norm": float(self.residual_norm) if math.isfinite(self.residual_norm) else None,
            "nfev": int(self.nfev),
            "form": self.form,
            "refined": bool(self.refined),
            "sigma": self.sigma,
            "start": self.start,
            "input_model": dict(self.excitation.info),
            "stages": [
                {k: (v if k != "params" else _p(v)) for k, v in st.items()} for st in self.stages
            ],
            "seconds": self.seconds,
        }

    def summary(self) -> str:
        """A few lines of text: estimate, standard errors, E_z, status."""
        names = self.model.param_names
        std = self.std or {}
        lines = [f"{type(self.model).__name__} ({self.model.name}), form={self.form}, "
                 f"refined={self.refined}: {'converged' if self.converged else 'FAILED'} -- {self.message}"]
        lines.append("  " + "  ".join(f"{k:>10s}" for k in ("", *names)))
        for label, p in (("stage 1", self.stage1), ("stage 2", self.stage2), ("final", self.params)):
            if p is not None:
                lines.append("  " + f"{label:>10s}  " + "  ".join(f"{p[k]:10.5g}" for k in names))
        if std:
            lines.append("  " + f"{'std err':>10s}  " + "  ".join(f"{std[k]:10.3g}" for k in names))
        ez = f"{100 * self.E_z:.3f} %" if math.isfinite(self.E_z) else "inf (simulation blows up)"
        lines.append(f"  E_z (Eq. 16) = {ez}; {self.nfev} residual evaluations; {self.seconds * 1e3:.0f} ms")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


@dataclass(eq=False)
class MultistartResult:
    """Result of :func:`multistart`.

    Attributes
    ----------
    best : EstimateResult or None
        The converged fit with the smallest E_z (None when no start converged).
    results : list of EstimateResult
        One per start, in grid order.
    grid : list of (m0, n0)
    """

    best: EstimateResult | None
    results: list
    grid: list

    @property
    def converged(self) -> bool:
        return self.best is not None

    @property
    def params(self) -> Parameters | None:
        return None if self.best is None else self.best.params

    def table(self) -> str:
        """One line per start: (m0, n0), estimate, E_z, status."""
        if not self.results:
            return ""
        names = self.results[0].model.param_names
        lines = ["   m0    n0  " + "  ".join(f"{k:>9s}" for k in names) + "     E_z %  status"]
        for (m0, n0), r in zip(self.grid, self.results):
            mark = "*" if r is self.best else " "
            vals = "  ".join(f"{r.params[k]:9.4f}" for k in names)
            ez = f"{100 * r.E_z:9.3f}" if math.isfinite(r.E_z) else "      inf"
            lines.append(f"{mark}{m0:5.2f} {n0:5.2f}  {vals}  {ez}  "
                         f"{'ok' if r.converged else 'FAILED: ' + r.message}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "best": None if self.best is None else self.best.to_dict(),
            "best_start": None if self.best is None else list(self.grid[self.results.index(self.best)]),
            "starts": [{"m0": g[0], "n0": g[1], **r.to_dict()} for g, r in zip(self.grid, self.results)],
        }


# --------------------------------------------------------------------------
# is the end point an estimate?
# --------------------------------------------------------------------------
def _plausibility(model, theta, box) -> str | None:
    """Reason why ``theta`` is not an acceptable estimate, or None.

    ``box`` is the (lo, hi) of the fit's bounds, or of the model's default
    bounds for an unbounded fit: an estimate outside it (such as beta = 94 in
    the paper's Table 4) or on its edge is not accepted as converged.
    """
    lo, hi = box
    names = model.param_names
    if not np.all(np.isfinite(theta)):
        return "non-finite parameters"
    for i, k in enumerate(names):
        v = theta[i]
        if k in ("m", "n") and v <= 0:
            return f"{k} = {v:.4g} is not positive"
        if v < lo[i] or v > hi[i]:
            return f"{k} = {v:.5g} lies outside the plausible range [{lo[i]:g}, {hi[i]:g}]"
        tol = 1e-6 * (hi[i] - lo[i])
        if v - lo[i] <= tol or hi[i] - v <= tol:
            edge = lo[i] if v - lo[i] <= tol else hi[i]
            return f"{k} = {v:.5g} is at its bound {edge:g}"
    return None


def _failure_reason(model, oe, sol, box, stage, diverged="", bounded=False):
    """Why the end point of ``stage`` is not an estimate (None if it is), and its simulated z.

    Checked in order: the optimiser's status; the plausibility of the point
    (inside and off ``box``, finite, positive exponents); for a bounded fit,
    whether it stopped next to a bound that its Gauss--Newton step would cross
    (the constrained optimum is on the bound, where trust-region reflective
    steps stall a little inside); the simulation there, and whether it
    explains z at all (E_z <= :data:`MAX_E_Z`).
    """
    th = sol.x
    reason = None
    if sol.status <= 0:
        reason = f"{stage}: {_STATUS.get(sol.status, sol.message)}"
    else:
        why = _plausibility(model, th, box)
        if why is None and bounded:
            why = _stuck_at_bound(model, sol, box)
        if why is not None:
            reason = f"{stage} {diverged}{why}" if diverged else f"{stage}: {why}"
    zfit = oe.simulate(th)[0] if np.all(np.isfinite(th)) else np.full(oe.z.size, np.nan)
    if reason is None and not np.all(np.isfinite(zfit)):
        reason = f"the simulation at the {stage} estimate blows up (non-finite z)"
    if reason is None:
        ez = relative_error_Ez(oe.z, zfit)
        if ez > MAX_E_Z:
            reason = (f"{stage}: the fit explains too little of z (E_z = {ez:.0%} > {MAX_E_Z:.0%}); "
                      "the model does not describe this record")
    return reason, zfit


def _stuck_at_bound(model, sol, box) -> str | None:
    """A parameter within :data:`NEAR_BOUND` of its range from a bound its Gauss--Newton step crosses."""
    lo, hi = box
    J, r = np.asarray(sol.jac, dtype=float), np.asarray(sol.fun, dtype=float)
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        return None
    d = np.sqrt(np.sum(J * J, axis=0))
    d[d == 0] = 1.0
    step = np.linalg.lstsq(J / d, -r, rcond=None)[0] / d
    for i, k in enumerate(model.param_names):
        span = hi[i] - lo[i]
        v, nxt = sol.x[i], sol.x[i] + step[i]
        if v - lo[i] <= NEAR_BOUND * span and nxt < lo[i]:
            return f"{k} = {v:.5g} is held at its bound {lo[i]:g} (the fit would go below it)"
        if hi[i] - v <= NEAR_BOUND * span and nxt > hi[i]:
            return f"{k} = {v:.5g} is held at its bound {hi[i]:g} (the fit would go above it)"
    return None

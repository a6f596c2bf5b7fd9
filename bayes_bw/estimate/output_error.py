"""Stage 3 of the estimator: output-error refinement, its weights and its covariance.

:class:`OutputError` is the weighted residual ``w (z_sim(theta) - z)`` with
the simulation of the model's compiled kernel and a
forward-difference Jacobian batched in one kernel call. :func:`run_stage3`
starts it from both the stage-2 and the stage-1 estimate, keeps the better
acceptable end point, refits it with the relative weights of Eq. 15 and
returns the result with the weighted least-squares covariance and the noise
level ``sigma``.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from ..excitation import Excitation
from ..models import HysteresisModel, _kernels
from ._lsq import _STATUS, _covariance, _inside, _sanitize, _solve, _stage_record
from ._run import _Run
from .results import EstimateResult, _failure_reason, _plausibility

__all__ = ["OutputError", "run_stage3"]


class OutputError:
    """Weighted output error ``w_k (z_sim,k(theta) - z_k)`` and its Jacobian.

    Parameters
    ----------
    model : HysteresisModel
    excitation : Excitation
    z : ndarray, shape (N,)
        Measured restoring force.
    weights : ndarray, shape (N,), optional
        Per-sample weights (default 1).
    z0 : float
        Initial Bouc--Wen state.

    Notes
    -----
    The Jacobian is by forward differences, the ``k`` perturbed parameter sets
    simulated in one :meth:`~bayes_bw.models.HysteresisModel.simulate_batch`
    call (the unperturbed simulation is reused from the last residual). The
    step of parameter ``i`` is ``1e-7 max(|theta_i|, 1e-2)``: the simulation is
    deterministic to about 1e-15, so the error of the quotient is
    ``~1e-7`` relative (step times curvature, plus 1e-15 / 1e-7).
    """

    def __init__(self, model: HysteresisModel, excitation: Excitation, z, weights=None, z0: float = 0.0):
        self.model = model
        self.excitation = excitation
        self.z = np.asarray(z, dtype=float)
        self.w = np.ones_like(self.z) if weights is None else np.asarray(weights, dtype=float)
        self.z0 = float(z0)
        self.nsim = 0
        self._last = (None, None)

    def simulate(self, thetas) -> np.ndarray:
        """Simulated z, shape (P, N), for parameter rows ``thetas`` (P, k).

        A batch of at most ``LANES`` rows is one block of the compiled kernel,
        which one thread integrates whatever the thread count: it runs with a
        single numba thread, so that it never waits for a second thread
        (measured on a loaded 2-core machine: a fit 3-5x faster than with 2).
        """
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        self.nsim += th.shape[0]
        if th.shape[0] > _kernels.LANES:
            return self.model.simulate_batch(th, self.excitation, z0=self.z0)
        prev = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            return self.model.simulate_batch(th, self.excitation, z0=self.z0)
        finally:
            numba.set_num_threads(prev)

    def _base(self, theta):
        th, zs = self._last
        if th is not None and np.array_equal(th, theta):
            return zs
        return None

    def residual(self, theta) -> np.ndarray:
        """``w (z_sim(theta) - z)``, shape (N,)."""
        theta = np.array(theta, dtype=float)
        zs = self._base(theta)
        if zs is None:
            zs = self.simulate(theta)[0]
            self._last = (theta, zs)
        with np.errstate(over="ignore", invalid="ignore"):
            r = self.w * (zs - self.z)
        return _sanitize(r)

    def jacobian(self, theta) -> np.ndarray:
        """``d residual / d theta`` by forward differences, shape (N, k)."""
        th = np.array(theta, dtype=float)
        step = 1e-7 * np.maximum(np.abs(th), 1e-2)
        batch = th + np.diag(step)
        base = self._base(th)
        if base is None:
            zs = self.simulate(np.vstack([th, batch]))
            base, pert = zs[0], zs[1:]
            self._last = (th, base)
        else:
            pert = self.simulate(batch)
        with np.errstate(over="ignore", invalid="ignore"):
            J = (pert - base).T / step * self.w[:, None]
        return _sanitize(J, fill=0.0)


# --------------------------------------------------------------------------
# the stage
# --------------------------------------------------------------------------
def run_stage3(run: _Run, oe: OutputError, th1: np.ndarray, th2: np.ndarray) -> EstimateResult:
    """Stage 3 from whichever of the stage-2 and stage-1 estimates ends better; then the relative weights."""
    candidates = _starts(run, oe, th1, th2)
    if not candidates:
        return run.failed("stage 3: the simulation blows up from both the stage-1 and the stage-2 estimate")
    sol3, from_label = _first_pass(run, oe, candidates)
    sol3 = _reweight(run, oe, sol3, from_label)
    th3 = sol3.x
    reason, zfit = _failure_reason(run.model, oe, sol3, run.opts.box, "stage 3", bounded=run.opts.bnd is not None)
    r3 = oe.residual(th3)
    dof = max(r3.size - len(run.model.param_names), 1)
    sigma = float(np.sqrt(r3 @ r3 / dof)) if reason is None else None
    cov = _covariance(oe.jacobian(th3), r3) if reason is None else None
    return run.result(th3, cov, reason, True, sigma, zfit, float(np.linalg.norm(r3)),
                      f"three stages; stage 3 from the {from_label} estimate ({_STATUS.get(sol3.status, '')})")


def _starts(run: _Run, oe: OutputError, th1, th2) -> list:
    """``(sum of squares, label, theta)`` of the stage-2 and stage-1 estimates that simulate, best first."""
    names = run.model.param_names
    bnd = run.opts.bnd
    candidates = []
    for label, th in (("stage 2", th2), ("stage 1", th1)):
        if not np.all(np.isfinite(th)) or (th[names.index("n")] <= 0) or \
                (run.model.name != "bw" and th[names.index("m")] <= 0):
            continue
        thc = _inside(th, *bnd) if bnd is not None else th
        zs = oe.simulate(thc)[0]
        if np.all(np.isfinite(zs)):
            candidates.append((float(np.sum((zs - run.data.z) ** 2)), label, thc))
    candidates.sort(key=lambda c: c[0])
    return candidates


def _fit_output_error(run: _Run, oe: OutputError, th, w, label: str, from_label: str, t0: float):
    """One least-squares fit of the output error with weights ``w`` (None: 1), logged in ``run``."""
    oe.w = np.ones(run.data.n_samples) if w is None else w
    sol = _solve(oe.residual, oe.jacobian, th, run.opts.bnd, run.opts.ls_kw)
    run.stages.append(_stage_record(run.model, f"3: output error, {label} (from the {from_label} estimate)", sol, t0))
    run.nfev += int(sol.nfev)
    return sol


def _first_pass(run: _Run, oe: OutputError, candidates):
    """Fit from every start; the best acceptable end point (converged, inside and off the bounds, least cost).

    The earlier (better simulating) start is kept unless a later one is
    clearly better.
    """
    wfixed = run.opts.wfixed
    label = "given weights" if wfixed is not None else "unweighted"
    first = []
    for _, from_label, th_start in candidates:
        sol = _fit_output_error(run, oe, th_start, wfixed, label, from_label, time.perf_counter())
        ok = sol.status > 0 and _plausibility(run.model, sol.x, run.opts.box) is None
        first.append((ok, float(sol.cost), from_label, sol))
    best = first[0]
    floor = 1e-14 * float(np.sum((oe.w * run.data.z) ** 2))
    for f in first[1:]:
        if (f[0] and not best[0]) or (f[0] == best[0] and f[1] < best[1] * (1 - 1e-6) - floor):
            best = f
    _, _, from_label, sol = best
    return sol, from_label


def _reweight(run: _Run, oe: OutputError, sol, from_label: str):
    """The refit with the weights of the noise model.

    ``weights="relative"`` (Eq. 15): ``w_k = 1 / max(|z_fit,k|, weight_floor max|z_fit|)``;
    ``"mixed"``: ``w_k = 1 / sqrt(s^2 + e^2 z_fit,k^2)`` with ``(s^2, e^2)`` the
    least-squares fit of the squared unweighted residuals on ``(1, z_fit^2)``
    (each at least ``weight_floor^2`` times its scale); ``"none"``: no refit.
    """
    o = run.opts
    if o.wfixed is not None or o.weights not in ("relative", "mixed") or sol.status <= 0:
        return sol
    t0 = time.perf_counter()
    zs = oe.simulate(sol.x)[0]
    if not np.all(np.isfinite(zs)):
        return sol
    peak = float(np.max(np.abs(zs)))
    if o.weights == "relative":
        w = 1.0 / np.maximum(np.abs(zs), o.weight_floor * peak)
        return _fit_output_error(run, oe, sol.x, w, "relative weights", from_label, t0)
    r2 = (run.data.z - zs) ** 2
    s2, e2 = np.linalg.lstsq(np.column_stack([np.ones_like(zs), zs**2]), r2, rcond=None)[0]
    rms2 = float(np.mean(r2))
    s2 = max(float(s2), o.weight_floor**2 * rms2)
    e2 = max(float(e2), o.weight_floor**2 * rms2 / peak**2)
    w = 1.0 / np.sqrt(s2 + e2 * zs**2)
    return _fit_output_error(run, oe, sol.x, w, "mixed weights", from_label, t0)

"""The public two-stage (with refinement, three-stage) fit :func:`estimate`.

It validates the record and the options, builds the input model
(:func:`bayes_bw.input_model.input_model`) and runs the stages of
:mod:`~bayes_bw.estimate.equation_error` and
:mod:`~bayes_bw.estimate.output_error` in turn.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from .._validation import as_float, as_int
from ..data import Dataset
from ..exceptions import ConvergenceWarning
from ..excitation import Excitation
from ..input_model import input_model
from ..models import HysteresisModel, get_model
from ..models.units import DataScale, scaled_box
from ._lsq import _bounds_arrays
from ._run import _Options, _Run
from .equation_error import FORMS, run_stage1, run_stage2, two_stage_result
from .output_error import OutputError, run_stage3
from .results import EstimateResult

__all__ = ["estimate", "MIN_REVERSALS"]

#: The stage-3 weights of each noise model (``noise=`` of :func:`estimate`).
NOISE_WEIGHTS = {"eq15": "relative", "additive": "none", "mixed": "mixed"}

#: At least this many velocity reversals (one full cycle) are required.
MIN_REVERSALS = 2


def estimate(data: Dataset, model="present", *, m0: float = 0.4, n0: float = 1.0,
             excitation: Excitation | None = None, form: str = "integral", refine: bool = True,
             paper: bool = False, weights=None, weight_floor: float = 0.01, bounds=None,
             z_window: int | None = None, z_polyorder: int = 3, z0: float = 0.0,
             max_nfev: int | None = None, noise: str = "eq15") -> EstimateResult:
    """Estimate the model parameters from a record of x and z (Section 3.3, robust).

    Parameters
    ----------
    data : Dataset
        Measured ``t, x, z`` (z is the nonlinear restoring force of Eq. 1).
    model : {"present", "coupled", "bw"} or HysteresisModel
        Eq. 6 (default), Eq. 5 or Eq. 2.
    m0, n0 : float
        The exponents fixed in stage 1 (the paper's initial guess; m0 is
        unused for ``bw``).
    excitation : Excitation, optional
        The input model: x, xdot, xddot at and between the samples. Default
        :func:`~bayes_bw.input_model.input_model` (a Fourier series
        for a periodic record, a smoothing spline otherwise), with the number
        of harmonics of a Fourier series chosen by the BIC.
    form : {"integral", "derivative"}
        Equation-error form of stages 1--2 (see :mod:`bayes_bw.estimate`).
    refine : bool
        Run stage 3, the output-error refinement.
    paper : bool
        The paper's procedure: derivative form, unbounded Levenberg--Marquardt
        (``method="lm"``), no refinement. Overrides ``form``, ``refine`` and
        ``bounds``. Its converged estimates minimise the paper's residual, which
        the Savitzky--Golay ``zdot`` biases: on the noise-free canonical record
        gamma comes out 48 % high and n 12.5 % low. Use it to compare with the
        paper's tables, not as an estimate.
    weights : {"relative", "none", "mixed"} or array_like, shape (N,), optional
        Stage-3 weights. ``"relative"``: one unweighted fit, then a refit with
        ``w_k = 1 / max(|z_fit,k|, weight_floor max|z_fit|)``, consistent with
        the relative noise of Eq. 15 (noise standard deviation ``eps |z|``);
        ``"none"``: the unweighted fit (additive noise); ``"mixed"``: a refit
        with ``w_k = 1 / sqrt(s^2 + e^2 z_fit,k^2)``, ``(s^2, e^2)`` regressed
        from the squared residuals of the unweighted fit. Default: the
        weights of ``noise``.
    noise : {"eq15", "additive", "mixed"}
        The noise model the stage-3 weights follow when ``weights`` is not
        given: ``"relative"``, ``"none"`` and ``"mixed"`` respectively (see
        :mod:`bayes_bw.likelihood.noise`).
    weight_floor : float
        Floor of ``|z_fit|`` in the relative weights, as a fraction of its peak.
    bounds : mapping, None or "none"
        ``name -> (lo, hi)`` for stages 2--3 (trust-region reflective); None
        uses ``model.default_bounds`` scaled to the record's units
        (:func:`data_scaled_bounds`, the box of the sampler's default prior);
        ``"none"`` runs unbounded Levenberg--Marquardt. An estimate outside
        the bounds or on their edge (those of the data-scaled box for an
        unbounded fit) is reported as not converged.
    z_window, z_polyorder : int
        Savitzky--Golay differentiator of z for the derivative form (default
        window: :func:`default_z_window`).
    z0 : float
        Initial Bouc--Wen state of the simulations of stage 3.
    max_nfev : int, optional
        Evaluation limit per stage (scipy's default when None).

    Returns
    -------
    EstimateResult

    Raises
    ------
    TypeError, ValueError
        For bad input: non-finite data, constant x, all-zero z, fewer than two
        velocity reversals (then beta, gamma and n cannot be told apart),
        unknown model or form, non-positive m0 or n0.

    Notes
    -----
    Stage 1 (Eqs. 8--9) solves the linear least-squares problem for
    ``(c, alpha, beta, gamma)`` with ``z_BW = z``; stage 2 (Eqs. 10--14) runs
    :func:`scipy.optimize.least_squares` on the equation error of
    :class:`~bayes_bw.estimate.EquationError` with its analytic Jacobian (Appendix A); stage 3
    minimises the output error of :class:`~bayes_bw.estimate.OutputError` from whichever of the
    stage-1 and stage-2 estimates simulates closer to the data. The
    covariance comes from the Jacobian of the last stage; after stage 3 with
    relative weights it is that of a weighted least-squares fit with noise
    ``sigma |z|``.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
    >>> from bayes_bw.estimate import estimate
    >>> data = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.01, seed=1)
    >>> res = estimate(data)
    >>> res.converged, round(res.params["n"], 1)
    (True, 3.0)
    """
    t_start = time.perf_counter()
    model = get_model(model)
    if noise not in NOISE_WEIGHTS:
        raise ValueError(f"noise must be one of {', '.join(map(repr, NOISE_WEIGHTS))}, got {noise!r}")
    if weights is None:
        weights = NOISE_WEIGHTS[noise]
    _check_data(data, excitation)
    opts = _options(model, data, m0=m0, n0=n0, form=form, refine=refine, paper=paper, weights=weights,
                    weight_floor=weight_floor, bounds=bounds, z_window=z_window, z_polyorder=z_polyorder,
                    z0=z0, max_nfev=max_nfev)
    exc = input_model(data) if excitation is None else excitation
    _check_reversals(exc)
    if bounds is None or paper:
        opts = _with_data_scaled_box(opts, model, data, exc, bounded=not paper)
    result = _run_stages(_Run(model, data, exc, opts, t_start))
    if not result.converged:
        warnings.warn(f"estimate: {result.message}", ConvergenceWarning, stacklevel=2)
    return result


def _run_stages(run: _Run) -> EstimateResult:
    """Stage 1, stage 2 from its estimate, and stage 3 (when ``refine``) from the better of the two."""
    ee, th1 = run_stage1(run)
    if run.stage1 is None:
        return run.failed("stage 1: the linear least-squares solution is not finite (degenerate regressors)")
    sol2 = run_stage2(run, ee, th1)
    oe = OutputError(run.model, run.exc, run.data.z, z0=run.opts.z0)
    if not run.opts.refine:
        return two_stage_result(run, ee, oe, sol2, th1)
    return run_stage3(run, oe, th1, sol2.x)


def _check_data(data, excitation):
    """TypeError or ValueError for a record (or given input model) that cannot be fitted."""
    if not isinstance(data, Dataset):
        raise TypeError(f"data must be a bayes_bw.Dataset (see bayes_bw.read_csv, synthetic), "
                        f"got {type(data).__name__}")
    for name in ("t", "x", "z"):
        arr = np.asarray(getattr(data, name), dtype=float)
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"data.{name} has {bad.size} non-finite value(s) (first at index {bad[0]}); "
                             "remove or interpolate them before fitting")
    if np.ptp(data.x) == 0:
        raise ValueError("data.x is constant: the excitation has no motion to identify hysteresis from")
    if not np.any(data.z):
        raise ValueError("data.z is all zero: there is no restoring force to identify the model from")
    if excitation is not None:
        if not isinstance(excitation, Excitation):
            raise TypeError(f"excitation must be an Excitation or None, got {type(excitation).__name__}")
        if excitation.n_samples != data.n_samples or not np.allclose(excitation.t, data.t, rtol=0,
                                                                       atol=1e-9 * data.dt):
            raise ValueError(
                f"excitation must have the sample times of data ({data.n_samples} samples from "
                f"t={data.t[0]:g}); got {excitation.n_samples} samples from t={excitation.t[0]:g}"
            )


def _check_reversals(exc: Excitation) -> None:
    grid = exc.integration_grid()
    if grid.n_reversals < MIN_REVERSALS:
        raise ValueError(
            f"the input has {grid.n_reversals} velocity reversal(s); at least {MIN_REVERSALS} (one full cycle) "
            "are needed to tell beta, gamma and n apart"
        )


def _options(model: HysteresisModel, data: Dataset, *, m0, n0, form, refine, paper, weights, weight_floor,
             bounds, z_window, z_polyorder, z0, max_nfev) -> _Options:
    """The validated options of :func:`estimate`; the first bad one raises (``paper=True`` applied)."""
    if model.name != "bw":
        m0 = as_float("m0", m0, positive=True)
    n0 = as_float("n0", n0, positive=True)
    if not isinstance(paper, bool) or not isinstance(refine, bool):
        raise TypeError("paper and refine must be True or False")
    if paper:
        form, refine, bounds = "derivative", False, "none"
    if form not in FORMS:
        raise ValueError(f"form must be one of {', '.join(map(repr, FORMS))}, got {form!r}")
    weight_floor = as_float("weight_floor", weight_floor, positive=True)
    z0 = as_float("z0", z0)
    if max_nfev is not None:
        max_nfev = as_int("max_nfev", max_nfev, minimum=1)
    bnd = _bounds_arrays(model, bounds)
    box = bnd if bnd is not None else _bounds_arrays(model, None)
    wfixed = _weights_array(weights, data.n_samples)
    start = {"m0": m0 if model.name != "bw" else None, "n0": n0, "form": form, "refine": refine,
             "paper": paper, "weights": weights if isinstance(weights, str) else "array",
             "bounds": "none" if bnd is None else "default" if bounds is None else "given", "z0": z0}
    return _Options(m1=m0 if model.name != "bw" else 1.0, n0=n0, form=form, refine=refine, weights=weights,
                    wfixed=wfixed, weight_floor=weight_floor, bnd=bnd, box=box, z_window=z_window,
                    z_polyorder=z_polyorder, z0=z0, ls_kw={} if max_nfev is None else {"max_nfev": max_nfev},
                    start=start)


def data_scaled_bounds(model: HysteresisModel, data: Dataset, exc: Excitation) -> dict:
    """``name -> (lo, hi)``: the outer box of the default prior in the record's units.

    The box of ``model.default_bounds`` applies to the scale-free parameters
    (alpha x_rms / z_rms, c v_rms^m / z_rms, beta x_rms z_rms^(n-1), gamma
    alike; :class:`~bayes_bw.likelihood.Prior` with a
    :class:`~bayes_bw.likelihood.DataScale`), so a record in N and m is
    fitted inside the same physical box as one in kN and mm. The sampler's
    start uses the same box.
    """
    return scaled_box(model, DataScale.of(exc.x, exc.xdot, data.z))


def _with_data_scaled_box(opts: _Options, model, data, exc, *, bounded: bool) -> _Options:
    """``opts`` with the data-scaled box as the plausibility box (and as the bounds when ``bounded``)."""
    box = _bounds_arrays(model, data_scaled_bounds(model, data, exc))
    start = dict(opts.start)
    if bounded:
        start["bounds"] = "data-scaled"
    return dataclasses.replace(opts, bnd=box if bounded else opts.bnd, box=box, start=start)


def _weights_array(weights, n_samples: int) -> np.ndarray | None:
    """The given stage-3 weights as an array, or None for ``"relative"``, ``"none"`` and ``"mixed"``."""
    if isinstance(weights, str):
        if weights not in ("relative", "none", "mixed"):
            raise ValueError(f"weights must be 'relative', 'none', 'mixed' or an array, got {weights!r}")
        return None
    wfixed = np.asarray(weights, dtype=float)
    if wfixed.shape != (n_samples,) or not np.all(np.isfinite(wfixed)) or np.any(wfixed < 0):
        raise ValueError(f"weights must be 'relative', 'none', 'mixed' or a finite non-negative array of shape "
                         f"({n_samples},), got shape {wfixed.shape}")
    return wfixed

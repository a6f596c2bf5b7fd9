"""The two-stage estimator of Section 3.3, made robust, with output-error refinement.

Three stages, each starting from the previous one:

1. **Linear least squares** (Eqs. 8--9). With the exponents ``(m, n)`` fixed
   and ``z_BW`` taken equal to the measured ``z``, the equation error is linear
   in ``(c, alpha, beta, gamma)``; its regressors are I1..I4 of Eq. 8.
2. **Levenberg--Marquardt** on all parameters (Eqs. 7, 10--14), with the
   analytic Jacobian of Appendix A (corrected, see :class:`EquationError`);
   bounded (trust-region reflective) by default, plain LM in the paper mode.
3. **Output-error refinement**: least squares of the simulated ``z`` (the
   compiled kernel of :mod:`bayes_bw.models._kernels`) against the measured ``z``,
   started from both the stage-2 and the stage-1 estimate (the better end
   point is kept), then refitted with weights for the relative noise of Eq. 15.

The equation error of stages 1--2 comes in two forms (``form=``):

``"integral"`` (default)
    The residual of Eq. 7 integrated over each sample interval
    ``[t_k, t_k+1]``. The damping term integrates exactly to a difference of
    ``c |xdot|^m sgn(xdot)``, so the singular regressor
    ``I1 = m |xdot|^(m-1) xddot`` never appears; ``zdot`` is replaced by the
    difference of the measured ``z``, so no differentiator of ``z`` is needed;
    the Bouc--Wen terms are integrated with ``|z_BW|^n`` taken linear in time
    over the interval and the velocity of the input model integrated exactly
    (Simpson's rule on the simulator's grid, split at every reversal).
``"derivative"``
    Eq. 7 as printed, at the samples, with ``zdot`` from a Savitzky--Golay
    differentiator of ``z``. For ``m < 1`` the regressor I1 is unbounded at
    velocity reversals, and the few samples next to ``xdot = 0`` dominate the
    sum of squares (Eqs. 9, 10); samples slower than ``REVERSAL_TOL`` of the
    peak speed, where Eq. 7 holds the delta term of Eq. 5, are dropped. Kept
    to reproduce the paper's procedure.

The equation error treats the noisy ``z`` as exact inside the regressors,
which biases stages 1--2 (errors in variables: at 5 % noise the stage-2 ``n``
is off by 14 % in the median over 20 seeds); the output error of stage 3 has
no such bias. Stage 3 is on by default and off in the paper-reproduction mode
(``paper=True``), which follows the paper's two stages: derivative form,
unbounded Levenberg--Marquardt, no refinement.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from scipy import optimize, signal

from ._validation import as_float, as_int
from .data import Dataset, relative_error_Ez
from .exceptions import ConvergenceWarning, InputNoiseWarning
from .excitation import Excitation, select_harmonics
from .models import HysteresisModel, Parameters, _kernels, get_model

__all__ = [
    "estimate",
    "multistart",
    "bootstrap",
    "EstimateResult",
    "MultistartResult",
    "BootstrapResult",
    "EquationError",
    "OutputError",
    "input_model",
    "select_harmonics",
    "default_z_window",
    "TABLE4_GRID",
    "FORMS",
]

#: The initial ``(m0, n0)`` pairs of the paper's Table 4 (the default multi-start grid).
TABLE4_GRID: tuple[tuple[float, float], ...] = (
    (0.6, 1.0), (0.6, 2.0), (0.6, 5.0), (0.6, 8.0),
    (0.3, 3.0), (0.5, 3.0), (0.7, 3.0), (0.8, 3.0),
)

#: Equation-error forms of stages 1--2.
FORMS = ("integral", "derivative")

#: Entries of a residual vector are clipped to this magnitude (a parameter set
#: whose terms overflow gives a huge but finite cost, so the step is rejected).
_HUGE = 1.0e50

#: In the derivative form, samples with ``|xdot| <= REVERSAL_TOL max|xdot|`` are
#: treated as velocity reversals, where Eq. 7 is undefined, and dropped. At 200
#: Hz and 3 Hz a sample falls on every third reversal; a Fourier input model of
#: noisy x puts its speed at 1e-4..1e-3 of the peak instead of 0, and its I1 row
#: (~1e4) would otherwise decide the fit (measured: n = 1.06 instead of 2.6 at
#: 1 % noise with a threshold of 1e-9).
REVERSAL_TOL = 1.0e-2


# --------------------------------------------------------------------------
# small numerical helpers
# --------------------------------------------------------------------------
def _sanitize(a: np.ndarray, fill: float = _HUGE) -> np.ndarray:
    """Replace NaN by ``fill`` and clip to ``[-_HUGE, _HUGE]`` (no warnings)."""
    a = np.where(np.isnan(a), fill, a)
    return np.clip(a, -_HUGE, _HUGE)


def _powers(z: np.ndarray, n: float):
    """``S = sgn(z)|z|^n``, ``P = |z|^n``, ``dS/dz = n|z|^(n-1)``, ``ln|z|`` (0 at z = 0)."""
    az = np.abs(z)
    nz = az > 0
    lz = np.zeros_like(z)
    lz[nz] = np.log(az[nz])
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        P = np.where(nz, np.exp(np.minimum(n * lz, 700.0)), 0.0)
        dP = np.where(nz, n * np.exp(np.minimum((n - 1.0) * lz, 700.0)), 0.0)
    S = np.sign(z) * P
    return S, P, dP, lz


# --------------------------------------------------------------------------
# the equation error of stages 1-2
# --------------------------------------------------------------------------
class EquationError:
    """The equation-error residual of Eq. 7 and its Jacobian (Appendix A).

    Parameters
    ----------
    model : HysteresisModel
        ``present`` (Eq. 6), ``coupled`` (Eq. 5) or ``bw`` (Eq. 2).
    excitation : Excitation
        The input model (velocity and acceleration at and between samples).
    z : ndarray, shape (N,)
        Measured nonlinear restoring force.
    form : {"integral", "derivative"}
        See the module docstring.
    z_window, z_polyorder : int
        Savitzky--Golay window (odd) and order of the differentiator of ``z``
        in the derivative form.

    Notes
    -----
    Write ``D = |xdot|^m sgn(xdot)``, ``S(u) = |u|^(n-1) u``, ``P(u) = |u|^n``
    and ``u`` for the state the Bouc--Wen terms see: ``u = z - c D`` for the
    present model (Eq. 6a, ``z_BW``), ``u = z`` for the coupled model (Eq. 5)
    and for Bouc--Wen (Eq. 2, where ``c = 0``). The derivative form is Eq. 7,

    .. math:: R_k = c \\dot D_k + \\alpha \\dot x_k - \\beta |\\dot x_k| S(u_k)
              - \\gamma \\dot x_k P(u_k) - \\dot z_k,
              \\qquad \\dot D = m |\\dot x|^{m-1} \\ddot x ;

    the integral form integrates it over ``[t_k, t_k+1]``,

    .. math:: R_k = c (D_{k+1} - D_k) + \\alpha \\Delta x_k
              - \\beta (a_k S_k + b_k S_{k+1}) - \\gamma (a'_k P_k + b'_k P_{k+1})
              - (z_{k+1} - z_k),

    with ``a_k = int |xdot| (1 - tau) dt``, ``b_k = int |xdot| tau dt`` (and
    ``a', b'`` with the signed ``xdot``), ``tau = (t - t_k) / (t_k+1 - t_k)``,
    computed by Simpson's rule on the simulator's integration grid, which is
    split at every reversal (exact for the harmonic input to 1e-10).

    The Jacobian follows Appendix A. For the present model the Bouc--Wen
    terms depend on ``c`` and ``m`` through ``u = z - c D``:
    ``du/dc = -D``, ``du/dm = -c D ln|xdot|``, ``dS/du = n |u|^(n-1)``,
    ``dP/du = n |u|^(n-1) sgn(u)``. (Appendix A prints ``sgn(xdot)`` where
    ``dP/du`` gives ``sgn(z_BW)`` in the gamma part of dR/dc and dR/dm; the
    finite-difference check of the test-suite confirms ``sgn(z_BW)``.)
    """

    def __init__(self, model: HysteresisModel, excitation: Excitation, z: np.ndarray, *,
                 form: str = "integral", z_window: int | None = None, z_polyorder: int = 3):
        if form not in FORMS:
            raise ValueError(f"form must be one of {', '.join(map(repr, FORMS))}, got {form!r}")
        self.model = model
        self.form = form
        self.z = np.asarray(z, dtype=float)
        v = excitation.xdot
        a = excitation.xddot
        self.absv = np.abs(v)
        nzv = self.absv > 0
        self.logv = np.zeros_like(v)
        self.logv[nzv] = np.log(self.absv[nzv])
        self.sgnv = np.sign(v)
        self._nzv = nzv
        self.acc = a
        if form == "derivative":
            dt = excitation.dt
            z_polyorder = as_int("z_polyorder", z_polyorder, minimum=1)
            if z_window is None:
                z_window = default_z_window(excitation)
            z_window = as_int("z_window", z_window, minimum=z_polyorder + 1)
            if z_window % 2 == 0:
                z_window += 1
            if z_window > self.z.size:
                raise ValueError(f"z_window={z_window} exceeds the number of samples ({self.z.size})")
            self.z_window, self.z_polyorder = z_window, z_polyorder
            self.Y = signal.savgol_filter(self.z, z_window, z_polyorder, deriv=1, delta=dt, mode="interp")
            self.X = v
            self.w1 = (self.absv, None)
            self.w2 = (v, None)
            # At a sample with xdot = 0 the residual of Eq. 7 holds the delta term of
            # Eq. 5 and is undefined (I1 -> infinity for m < 1): such rows are dropped.
            self.rows = self.absv > REVERSAL_TOL * max(float(np.max(self.absv)), np.finfo(float).tiny)
        else:
            self.z_window, self.z_polyorder = None, None
            self.Y = np.diff(self.z)
            dX, a1, b1, a2, b2 = _interval_weights(excitation)
            self.X = dX
            self.w1 = (a1, b1)
            self.w2 = (a2, b2)
            self.rows = None

    # ---- pieces -------------------------------------------------------------
    def _select(self, a):
        return a if self.rows is None else a[self.rows]

    @staticmethod
    def _apply(w, u):
        a, b = w
        if b is None:
            return a * u
        return a * u[:-1] + b * u[1:]

    def _damping(self, m):
        """``D = |xdot|^m sgn(xdot)`` and ``D ln|xdot|`` at the samples."""
        with np.errstate(over="ignore", under="ignore"):
            D = np.where(self._nzv, np.exp(np.minimum(m * self.logv, 700.0)), 0.0) * self.sgnv
        return D, D * self.logv

    def _G(self, m):
        """The damping regressor I1 (derivative form) or the difference of D, and d/dm."""
        D, DL = self._damping(m)
        if self.form == "integral":
            return np.diff(D), np.diff(DL), D, DL
        with np.errstate(over="ignore", under="ignore"):
            q = np.where(self._nzv, np.exp(np.minimum((m - 1.0) * self.logv, 700.0)), 0.0) * self.acc
        return m * q, q * (1.0 + m * self.logv), D, DL

    def _full(self, theta):
        th = np.asarray(theta, dtype=float)
        if self.model.name == "bw":
            return 0.0, 1.0, th[0], th[1], th[2], th[3]
        return tuple(th)

    # ---- stage 1 ------------------------------------------------------------
    def regressors(self, m: float, n: float) -> np.ndarray:
        """The Eq. 8 regressors with ``z_BW = z``: columns I1 (not for bw), I2, I3, I4.

        Returns
        -------
        ndarray, shape (K, 4) or (K, 3)
            ``K = N`` (derivative form) or ``N - 1`` (integral form).
        """
        S, P, _, _ = _powers(self.z, n)
        cols = [self.X, -self._apply(self.w1, S), -self._apply(self.w2, P)]
        if self.model.name != "bw":
            G, _, _, _ = self._G(m)
            cols.insert(0, G)
        return self._select(_sanitize(np.column_stack(cols), fill=0.0))

    def stage1(self, m: float, n: float) -> np.ndarray:
        """Linear least squares of Eq. 9 with ``(m, n)`` fixed; returns the model's parameter vector."""
        A = self.regressors(m, n)
        scale = np.sqrt(np.sum(A * A, axis=0))
        scale[scale == 0] = 1.0
        coef, *_ = np.linalg.lstsq(A / scale, self._select(self.Y), rcond=None)
        coef = coef / scale
        if self.model.name == "bw":
            return np.array([coef[0], coef[1], coef[2], n])
        return np.array([coef[0], m, coef[1], coef[2], coef[3], n])

    # ---- stage 2 ------------------------------------------------------------
    def residual(self, theta) -> np.ndarray:
        """Residual vector ``R_k`` (Eq. 11), shape (K,)."""
        c, m, alpha, beta, gamma, n = self._full(theta)
        if self.model.name == "bw":
            G = 0.0
            u = self.z
        else:
            G, _, D, _ = self._G(m)
            u = self.z - c * D if self.model.name == "present" else self.z
        S, P, _, _ = _powers(u, n)
        with np.errstate(over="ignore", invalid="ignore"):
            r = c * G + alpha * self.X - beta * self._apply(self.w1, S) - gamma * self._apply(self.w2, P) - self.Y
        return self._select(_sanitize(r))

    def jacobian(self, theta) -> np.ndarray:
        """Analytic Jacobian ``dR_k / dtheta_i`` (Appendix A), shape (K, k)."""
        c, m, alpha, beta, gamma, n = self._full(theta)
        present = self.model.name == "present"
        if self.model.name == "bw":
            u = self.z
        else:
            G, dG, D, DL = self._G(m)
            u = self.z - c * D if present else self.z
        S, P, dS, lu = _powers(u, n)
        dP = dS * np.sign(u)
        w1, w2 = self.w1, self.w2
        with np.errstate(over="ignore", invalid="ignore"):
            cols = {
                "alpha": self.X,
                "beta": -self._apply(w1, S),
                "gamma": -self._apply(w2, P),
                "n": -beta * self._apply(w1, S * lu) - gamma * self._apply(w2, P * lu),
            }
            if self.model.name != "bw":
                jc = G.copy()
                jm = c * dG
                if present:
                    du_dc = -D
                    du_dm = -c * DL
                    jc = jc - beta * self._apply(w1, dS * du_dc) - gamma * self._apply(w2, dP * du_dc)
                    jm = jm - beta * self._apply(w1, dS * du_dm) - gamma * self._apply(w2, dP * du_dm)
                cols["c"] = jc
                cols["m"] = jm
            J = np.column_stack([cols[k] for k in self.model.param_names])
        return self._select(_sanitize(J, fill=0.0))


def default_z_window(excitation: Excitation) -> int:
    """Savitzky--Golay window for ``zdot`` in the derivative form.

    About a tenth of a period of the dominant frequency (``f_eff``), odd and at
    least 5 samples: 7 samples at 3 Hz and 200 Hz.
    """
    f = excitation.f_eff or 1.0 / (excitation.t[-1] - excitation.t[0])
    w = int(round(0.1 / (f * excitation.dt)))
    w = max(5, w)
    return w + 1 if w % 2 == 0 else w


def _interval_weights(excitation: Excitation):
    """Per sample interval: ``dx``, and the weights ``a, b`` (|xdot|) and ``a', b'`` (xdot).

    Simpson's rule on each step of the integration grid (split at reversals).
    """
    g = excitation.integration_grid()
    h = g.h
    M = h.size
    nodes_t = excitation.t[0] + np.concatenate([[0.0], np.cumsum(h)])
    # snap the sample nodes to the sample times (cumsum rounding)
    nodes_t[g.sample_node] = excitation.t
    interval = np.searchsorted(g.sample_node, np.arange(M), side="right") - 1
    t0 = excitation.t[interval]
    span = excitation.t[interval + 1] - t0
    ta, tb = nodes_t[:-1], nodes_t[1:]
    tm = 0.5 * (ta + tb)
    tau_a, tau_m, tau_b = (ta - t0) / span, (tm - t0) / span, (tb - t0) / span
    va, vm, vb = g.v_node[:-1], g.v_mid, g.v_node[1:]
    K = excitation.n_samples - 1

    def simpson(fa, fm, fb):
        return np.bincount(interval, weights=h / 6.0 * (fa + 4.0 * fm + fb), minlength=K)

    dX = simpson(va, vm, vb)
    a1 = simpson(np.abs(va) * (1 - tau_a), np.abs(vm) * (1 - tau_m), np.abs(vb) * (1 - tau_b))
    b1 = simpson(np.abs(va) * tau_a, np.abs(vm) * tau_m, np.abs(vb) * tau_b)
    a2 = simpson(va * (1 - tau_a), vm * (1 - tau_m), vb * (1 - tau_b))
    b2 = simpson(va * tau_a, vm * tau_m, vb * tau_b)
    return dX, a1, b1, a2, b2


# --------------------------------------------------------------------------
# the output error of stage 3
# --------------------------------------------------------------------------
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
# the input model
# --------------------------------------------------------------------------
def input_model(data: Dataset, **options) -> Excitation:
    """The input model the estimator uses by default: :meth:`Dataset.excitation`.

    A Fourier series for a periodic record, with its number of harmonics
    chosen by the BIC (:func:`~bayes_bw.excitation.select_harmonics`) unless
    ``harmonics`` is given; a smoothing spline otherwise. ``options`` are
    passed to :meth:`Dataset.excitation`.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
    >>> from bayes_bw.estimate import input_model
    >>> data = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    >>> exc = input_model(data)
    >>> exc.info["method"], exc.info["harmonics"]
    ('fourier', 1)
    """
    return data.excitation(**options)


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------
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


# --------------------------------------------------------------------------
# the estimator
# --------------------------------------------------------------------------
_STATUS = {
    -1: "improper input to the optimiser",
    0: "maximum number of function evaluations reached",
    1: "gradient tolerance met",
    2: "cost tolerance met",
    3: "step tolerance met",
    4: "cost and step tolerances met",
}


def _bounds_arrays(model, bounds):
    names = model.param_names
    if bounds is None:
        bounds = model.default_bounds
    if bounds == "none":
        return None
    try:
        lo = np.array([float(bounds[k][0]) for k in names])
        hi = np.array([float(bounds[k][1]) for k in names])
    except (KeyError, TypeError, IndexError, ValueError):
        raise ValueError(
            f"bounds must map every parameter ({', '.join(names)}) to (lo, hi), or be None or 'none'; "
            f"got {bounds!r}"
        ) from None
    if np.any(~(lo < hi)):
        i = int(np.flatnonzero(~(lo < hi))[0])
        raise ValueError(f"bounds for {names[i]} must satisfy lo < hi, got ({lo[i]}, {hi[i]})")
    return lo, hi


def _inside(x, lo, hi):
    """Clip ``x`` strictly inside ``[lo, hi]`` (trust-region methods need a feasible start)."""
    margin = 1e-6 * (hi - lo)
    return np.clip(x, lo + margin, hi - margin)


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


def _check_data(data, excitation):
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


#: At least this many velocity reversals (one full cycle) are required.
MIN_REVERSALS = 2


def estimate(data: Dataset, model="present", *, m0: float = 0.4, n0: float = 1.0,
             excitation: Excitation | None = None, form: str = "integral", refine: bool = True,
             paper: bool = False, weights="relative", weight_floor: float = 0.01, bounds=None,
             z_window: int | None = None, z_polyorder: int = 3, z0: float = 0.0,
             max_nfev: int | None = None) -> EstimateResult:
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
        :func:`input_model` -- :meth:`Dataset.excitation` (a Fourier series
        for a periodic record, a smoothing spline otherwise), with the number
        of harmonics of a Fourier series chosen by the BIC.
    form : {"integral", "derivative"}
        Equation-error form of stages 1--2 (see the module docstring).
    refine : bool
        Run stage 3, the output-error refinement.
    paper : bool
        The paper's procedure: derivative form, unbounded Levenberg--Marquardt
        (``method="lm"``), no refinement. Overrides ``form``, ``refine`` and
        ``bounds``. Its converged estimates minimise the paper's residual, which
        the Savitzky--Golay ``zdot`` biases: on the noise-free canonical record
        gamma comes out 48 % high and n 12.5 % low. Use it to compare with the
        paper's tables, not as an estimate.
    weights : {"relative", "none"} or array_like, shape (N,)
        Stage-3 weights. ``"relative"``: one unweighted fit, then a refit with
        ``w_k = 1 / max(|z_fit,k|, weight_floor max|z_fit|)``, consistent with
        the relative noise of Eq. 15 (noise standard deviation ``eps |z|``).
    weight_floor : float
        Floor of ``|z_fit|`` in the relative weights, as a fraction of its peak.
    bounds : mapping, None or "none"
        ``name -> (lo, hi)`` for stages 2--3 (trust-region reflective); None
        uses ``model.default_bounds``; ``"none"`` runs unbounded
        Levenberg--Marquardt. An estimate outside the bounds or on their
        edge (those of ``model.default_bounds`` for an unbounded fit) is
        reported as not converged.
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
    :class:`EquationError` with its analytic Jacobian (Appendix A); stage 3
    minimises the output error of :class:`OutputError` from whichever of the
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
    _check_data(data, excitation)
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
    wfixed = None
    if isinstance(weights, str):
        if weights not in ("relative", "none"):
            raise ValueError(f"weights must be 'relative', 'none' or an array, got {weights!r}")
    else:
        wfixed = np.asarray(weights, dtype=float)
        if wfixed.shape != (data.n_samples,) or not np.all(np.isfinite(wfixed)) or np.any(wfixed < 0):
            raise ValueError(f"weights must be 'relative', 'none' or a finite non-negative array of shape "
                             f"({data.n_samples},), got shape {wfixed.shape}")
    exc = input_model(data) if excitation is None else excitation
    grid = exc.integration_grid()
    if grid.n_reversals < MIN_REVERSALS:
        raise ValueError(
            f"the input has {grid.n_reversals} velocity reversal(s); at least {MIN_REVERSALS} (one full cycle) "
            "are needed to tell beta, gamma and n apart"
        )
    names = model.param_names
    start = {"m0": m0 if model.name != "bw" else None, "n0": n0, "form": form, "refine": refine,
             "paper": paper, "weights": weights if isinstance(weights, str) else "array",
             "bounds": "none" if bnd is None else "default" if bounds is None else "given", "z0": z0}
    stages: list[dict] = []
    ls_kw = {} if max_nfev is None else {"max_nfev": max_nfev}

    # ---- stage 1 ----------------------------------------------------------
    t0 = time.perf_counter()
    ee = EquationError(model, exc, data.z, form=form, z_window=z_window, z_polyorder=z_polyorder)
    th1 = ee.stage1(m0 if model.name != "bw" else 1.0, n0)
    stage1 = _params_or_none(model, th1)
    r1 = ee.residual(th1)
    stages.append({"stage": "1: linear least squares (Eq. 9)", "params": stage1,
                   "cost": float(0.5 * r1 @ r1), "nfev": 1, "status": 1, "message": "solved",
                   "seconds": time.perf_counter() - t0})
    if stage1 is None:
        return _failed(model, exc, data, stage1, None, "stage 1: the linear least-squares solution is not "
                       "finite (degenerate regressors)", form, refine, stages, start, t_start)

    # ---- stage 2 ----------------------------------------------------------
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if bnd is None:
            sol2 = optimize.least_squares(ee.residual, th1, jac=ee.jacobian, method="lm", x_scale="jac", **ls_kw)
        else:
            sol2 = optimize.least_squares(ee.residual, _inside(th1, *bnd), jac=ee.jacobian, method="trf",
                                          bounds=bnd, x_scale="jac", **ls_kw)
    th2 = sol2.x
    stage2 = _params_or_none(model, th2)
    stages.append({"stage": "2: equation error, " + ("Levenberg-Marquardt" if bnd is None else "bounded TRF")
                   + f" ({form} form)", "params": stage2, "cost": float(sol2.cost), "nfev": int(sol2.nfev),
                   "status": int(sol2.status), "message": _STATUS.get(sol2.status, sol2.message),
                   "seconds": time.perf_counter() - t0})
    nfev = int(sol2.nfev)
    oe = OutputError(model, exc, data.z, z0=z0)

    if not refine:
        reason, zfit = _failure_reason(model, oe, sol2, box, "stage 2", "diverged: ", bounded=bnd is not None)
        cov = None
        if reason is None:
            cov = _covariance(ee.jacobian(th2), ee.residual(th2))
        res = _result(model, exc, data, th2 if stage2 is not None else th1, stage1, stage2, cov, reason, form,
                      False, None, zfit, float(np.linalg.norm(sol2.fun)), nfev, stages, start, t_start,
                      "two stages (" + _STATUS.get(sol2.status, "") + ")")
        return res

    # ---- stage 3 ----------------------------------------------------------
    t0 = time.perf_counter()
    lo3, hi3 = (bnd if bnd is not None else (None, None))
    candidates = []
    for label, th in (("stage 2", th2), ("stage 1", th1)):
        if not np.all(np.isfinite(th)) or (th[names.index("n")] <= 0) or \
                (model.name != "bw" and th[names.index("m")] <= 0):
            continue
        thc = _inside(th, lo3, hi3) if bnd is not None else th
        zs = oe.simulate(thc)[0]
        if np.all(np.isfinite(zs)):
            candidates.append((float(np.sum((zs - data.z) ** 2)), label, thc))
    if not candidates:
        return _failed(model, exc, data, stage1, stage2, "stage 3: the simulation blows up from both the "
                       "stage-1 and the stage-2 estimate", form, refine, stages, start, t_start, nfev=nfev)
    candidates.sort(key=lambda c: c[0])

    def run(th, w, label, from_label):
        oe.w = np.ones(data.n_samples) if w is None else w
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if bnd is None:
                sol = optimize.least_squares(oe.residual, th, jac=oe.jacobian, method="lm", x_scale="jac", **ls_kw)
            else:
                sol = optimize.least_squares(oe.residual, _inside(th, lo3, hi3), jac=oe.jacobian, method="trf",
                                             bounds=bnd, x_scale="jac", **ls_kw)
        stages.append({"stage": f"3: output error, {label} (from the {from_label} estimate)",
                       "params": _params_or_none(model, sol.x), "cost": float(sol.cost), "nfev": int(sol.nfev),
                       "status": int(sol.status), "message": _STATUS.get(sol.status, sol.message),
                       "seconds": time.perf_counter() - t0})
        return sol

    # first pass from every candidate start (stage 2 and stage 1); the best
    # acceptable end point (optimiser converged, inside and off the bounds,
    # smallest cost) goes on
    first = []
    w_first = wfixed
    for _, from_label, th_start in candidates:
        t0 = time.perf_counter()
        sol = run(th_start, w_first, "given weights" if wfixed is not None else "unweighted", from_label)
        nfev += int(sol.nfev)
        ok = sol.status > 0 and _plausibility(model, sol.x, box) is None
        first.append((ok, float(sol.cost), from_label, sol))
    best = first[0]
    floor = 1e-14 * float(np.sum((oe.w * data.z) ** 2))
    for f in first[1:]:  # prefer the earlier start unless it is clearly worse
        if (f[0] and not best[0]) or (f[0] == best[0] and f[1] < best[1] * (1 - 1e-6) - floor):
            best = f
    _, _, from_label, sol3 = best
    th3 = sol3.x
    if wfixed is None and weights == "relative" and sol3.status > 0:
        t0 = time.perf_counter()
        zs = oe.simulate(th3)[0]
        if np.all(np.isfinite(zs)):
            peak = float(np.max(np.abs(zs)))
            w = 1.0 / np.maximum(np.abs(zs), weight_floor * peak)
            sol3 = run(th3, w, "relative weights", from_label)
            nfev += int(sol3.nfev)
            th3 = sol3.x
    reason, zfit = _failure_reason(model, oe, sol3, box, "stage 3", bounded=bnd is not None)
    r3 = oe.residual(th3)
    dof = max(r3.size - len(names), 1)
    sigma = float(np.sqrt(r3 @ r3 / dof)) if reason is None else None
    cov = _covariance(oe.jacobian(th3), r3) if reason is None else None
    return _result(model, exc, data, th3, stage1, stage2, cov, reason, form, True, sigma, zfit,
                   float(np.linalg.norm(r3)), nfev, stages, start, t_start,
                   f"three stages; stage 3 from the {from_label} estimate ({_STATUS.get(sol3.status, '')})")


#: A fit whose E_z (Eq. 16) exceeds this explains too little of z to be an estimate.
MAX_E_Z = 0.5
#: Fraction of a parameter's range within which an end point counts as stuck at a bound.
NEAR_BOUND = 0.01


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


def _params_or_none(model, theta):
    try:
        return model.params(np.asarray(theta, dtype=float))
    except ValueError:
        return None


def _covariance(J, r):
    """``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (K - k)``; None if J is rank deficient."""
    K, k = J.shape
    if K <= k or not np.all(np.isfinite(J)):
        return None
    s2 = float(r @ r) / (K - k)
    # scale the columns for a well-conditioned inverse
    d = np.sqrt(np.sum(J * J, axis=0))
    if np.any(d == 0):
        return None
    Js = J / d
    u, sv, vt = np.linalg.svd(Js, full_matrices=False)
    if sv[-1] <= 1e-10 * sv[0]:
        return None
    inv = (vt.T / sv**2) @ vt
    return s2 * inv / np.outer(d, d)


def _result(model, exc, data, theta, stage1, stage2, cov, reason, form, refined, sigma, zfit, rnorm, nfev,
            stages, start, t_start, ok_message):
    params = _params_or_none(model, theta)
    if params is None:
        params = stage2 if stage2 is not None else stage1
        reason = reason or "non-finite or non-positive exponent in the estimate"
    if np.all(np.isfinite(zfit)):
        E_z = relative_error_Ez(data.z, zfit)
    else:
        E_z = math.inf
    converged = reason is None
    message = ok_message if converged else reason
    if not converged:
        cov = None
        warnings.warn(f"estimate: {message}", ConvergenceWarning, stacklevel=3)
    return EstimateResult(
        model=model, params=params, stage1=stage1, stage2=stage2, cov=cov, converged=converged,
        message=message, E_z=E_z, residual_norm=rnorm, nfev=nfev, form=form, refined=refined, sigma=sigma,
        z_fit=zfit, excitation=exc, stages=stages, start=start, seconds=time.perf_counter() - t_start,
    )


def _failed(model, exc, data, stage1, stage2, reason, form, refine, stages, start, t_start, nfev=0):
    p = stage2 if stage2 is not None else stage1
    if p is None:
        p = model.params(np.array([model.default_bounds[k][0] + 0.5 * (model.default_bounds[k][1] -
                                                                       model.default_bounds[k][0])
                                   for k in model.param_names]))
    theta = p.to_array()
    return _result(model, exc, data, theta, stage1, stage2, None, reason, form, refine, None,
                   np.full(data.n_samples, np.nan), math.inf, nfev, stages, start, t_start, "")


# --------------------------------------------------------------------------
# multi-start
# --------------------------------------------------------------------------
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


def start_pairs(grid=None) -> list[tuple[float, float]]:
    """Validated ``(m0, n0)`` starts; ``None`` gives the paper's Table 4 grid."""
    pairs = []
    for item in list(TABLE4_GRID if grid is None else grid):
        try:
            m0, n0 = item
        except (TypeError, ValueError):
            raise ValueError(f"grid entries must be (m0, n0) pairs, got {item!r}") from None
        pairs.append((as_float("m0", m0, positive=True), as_float("n0", n0, positive=True)))
    return pairs


def multistart(data: Dataset, model="present", grid=None, **kwargs) -> MultistartResult:
    """Run :func:`estimate` from a grid of initial ``(m0, n0)``; keep the best converged fit.

    Parameters
    ----------
    data : Dataset
    model : str or HysteresisModel
    grid : sequence of (m0, n0), optional
        Default :data:`TABLE4_GRID`, the starts of the paper's Table 4.
    **kwargs
        Passed to :func:`estimate` (``form``, ``refine``, ``paper``, ...).

    Returns
    -------
    MultistartResult
        ``best`` is the converged fit with the smallest E_z (Eq. 16); every
        start's result is kept in ``results``.

    Notes
    -----
    The paper remarks that several initial values of m are needed in practice
    (Section 3.4, Table 4). The input model is built once and shared.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
    >>> from bayes_bw.estimate import multistart
    >>> data = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.01, seed=1)
    >>> ms = multistart(data)
    >>> len(ms.results), ms.converged
    (8, True)
    """
    model = get_model(model)
    pairs = start_pairs(grid)
    if not pairs:
        raise ValueError("grid must hold at least one (m0, n0) pair")
    if kwargs.get("excitation") is None:
        _check_data(data, None)
        kwargs["excitation"] = input_model(data)
    results = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for m0, n0 in pairs:
            results.append(estimate(data, model, m0=m0, n0=n0, **kwargs))
    ok = [r for r in results if r.converged]
    best = min(ok, key=lambda r: r.E_z) if ok else None
    if best is None:
        warnings.warn("multistart: no start converged", ConvergenceWarning, stacklevel=2)
    return MultistartResult(best=best, results=results, grid=pairs)


# --------------------------------------------------------------------------
# parametric bootstrap: the uncertainty with the input noise
# --------------------------------------------------------------------------
#: :func:`bootstrap` warns when its root-mean-square error exceeds the Jacobian
#: standard error by more than this factor for some parameter.
INPUT_NOISE_FACTOR = 2.0


def _relative_noise(measured, fitted) -> float:
    """The Eq. 15 level ``eps`` that explains ``measured - fitted``: ``|r| / |fitted|``."""
    den = float(np.sum(np.asarray(fitted, dtype=float) ** 2))
    return math.sqrt(float(np.sum((np.asarray(measured) - fitted) ** 2)) / den) if den > 0 else 0.0


def _relative_noise_differences(x, smooth) -> float:
    """Eq. 15 level of the noise on ``x`` from its fourth differences, whatever the input model.

    For independent noise ``e_k`` the fourth difference has variance
    ``70 var(e)``, while that of a signal sampled well above its frequencies
    is ``(omega dt)^4`` times its own (1 % of it at 10 Hz and 200 Hz). The
    residuals of a smoother would understate the noise by the share the
    smoother absorbs (measured: 0.0078 for 0.01 with a smoothing spline).
    """
    d4 = np.diff(np.asarray(x, dtype=float), 4)
    w = np.asarray(smooth, dtype=float)[2:-2] ** 2
    den = 70.0 * float(np.sum(w))
    return math.sqrt(float(np.sum(d4**2)) / den) if den > 0 else 0.0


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
    eps_x = 0.0 if exact_input else _relative_noise_differences(data.x, exc.x)
    prov = {} if data.fundamental is None else {"fundamental": data.fundamental}
    rng = np.random.default_rng(seed)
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

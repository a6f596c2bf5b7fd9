"""Stages 1 and 2 of the estimator: the equation error of Eq. 7.

:class:`EquationError` holds the residual in its two forms (``"integral"``,
``"derivative"``, see :mod:`bayes_bw.estimate`), the Eq. 8 regressors with
``z_BW = z`` and the analytic Jacobian of Appendix A. :func:`run_stage1`
solves the linear least-squares problem of Eq. 9 with ``(m, n)`` fixed,
:func:`run_stage2` runs Levenberg--Marquardt (or bounded trust-region
reflective) on all parameters (Eqs. 10--14), and :func:`two_stage_result`
ends a fit without the output-error stage.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import signal

from .._validation import as_int
from ..excitation import Excitation
from ..models import HysteresisModel
from ._lsq import _STATUS, _covariance, _params_or_none, _sanitize, _solve, _stage_record
from ._run import _Run
from .results import EstimateResult, _failure_reason

__all__ = ["EquationError", "default_z_window", "FORMS", "REVERSAL_TOL", "run_stage1", "run_stage2",
           "two_stage_result"]

#: Equation-error forms of stages 1--2.
FORMS = ("integral", "derivative")

#: In the derivative form, samples with ``|xdot| <= REVERSAL_TOL max|xdot|`` are
#: treated as velocity reversals, where Eq. 7 is undefined, and dropped. At 200
#: Hz and 3 Hz a sample falls on every third reversal; a Fourier input model of
#: noisy x puts its speed at 1e-4..1e-3 of the peak instead of 0, and its I1 row
#: (~1e4) would otherwise decide the fit (measured: n = 1.06 instead of 2.6 at
#: 1 % noise with a threshold of 1e-9).
REVERSAL_TOL = 1.0e-2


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
        See :mod:`bayes_bw.estimate`.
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
# the stages
# --------------------------------------------------------------------------
def run_stage1(run: _Run) -> tuple[EquationError, np.ndarray]:
    """Stage 1: the equation error of the record and its Eq. 9 solution with ``(m0, n0)`` fixed.

    Logs the stage in ``run`` and sets ``run.stage1`` (None when the solution
    is not finite).
    """
    o = run.opts
    t0 = time.perf_counter()
    ee = EquationError(run.model, run.exc, run.data.z, form=o.form, z_window=o.z_window, z_polyorder=o.z_polyorder)
    th1 = ee.stage1(o.m1, o.n0)
    run.stage1 = _params_or_none(run.model, th1)
    r1 = ee.residual(th1)
    run.stages.append({"stage": "1: linear least squares (Eq. 9)", "params": run.stage1,
                       "cost": float(0.5 * r1 @ r1), "nfev": 1, "status": 1, "message": "solved",
                       "seconds": time.perf_counter() - t0})
    return ee, th1


def run_stage2(run: _Run, ee: EquationError, th1: np.ndarray):
    """Stage 2: least squares of the equation error from ``th1`` with the Appendix A Jacobian.

    Levenberg--Marquardt without bounds, trust-region reflective with them.
    Logs the stage in ``run`` and sets ``run.stage2`` and ``run.nfev``;
    returns scipy's :class:`~scipy.optimize.OptimizeResult`.
    """
    t0 = time.perf_counter()
    bnd = run.opts.bnd
    sol2 = _solve(ee.residual, ee.jacobian, th1, bnd, run.opts.ls_kw)
    method = "Levenberg-Marquardt" if bnd is None else "bounded TRF"
    run.stages.append(_stage_record(run.model, f"2: equation error, {method} ({ee.form} form)", sol2, t0))
    run.stage2 = run.stages[-1]["params"]
    run.nfev = int(sol2.nfev)
    return sol2


def two_stage_result(run: _Run, ee: EquationError, oe, sol2, th1: np.ndarray) -> EstimateResult:
    """The result of a fit without stage 3: the stage-2 end point and the equation-error covariance."""
    o = run.opts
    th2 = sol2.x
    reason, zfit = _failure_reason(run.model, oe, sol2, o.box, "stage 2", "diverged: ", bounded=o.bnd is not None)
    cov = None
    if reason is None:
        cov = _covariance(ee.jacobian(th2), ee.residual(th2))
    return run.result(th2 if run.stage2 is not None else th1, cov, reason, False, None, zfit,
                      float(np.linalg.norm(sol2.fun)), "two stages (" + _STATUS.get(sol2.status, "") + ")")

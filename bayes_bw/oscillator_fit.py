"""Estimation and prediction for force-driven hysteretic oscillators.

Two stages, as for the displacement-driven models:

1. **Equation error** (:func:`equation_error_start`). On a periodic record the
   steady-state periods are averaged (the first period, which holds the
   transient from rest, is dropped) and the average is written as a Fourier
   series on the lines up to the highest excited input line; ``ydot`` and
   ``yddot`` follow from it exactly. With ``n`` fixed, Eq. 2 integrated over
   time is linear in ``(alpha, beta, gamma)`` for given ``(mass, damping,
   stiffness)`` (see :func:`equation_error_start`): those are solved by
   linear least squares inside a nonlinear least-squares search over the
   other three (variable projection), started from the linear fit
   ``u = m yddot + c ydot + k y``.
   The Eq. 6/Eq. 5 oscillators start from the same Bouc--Wen values with
   ``c = 0`` and ``m = 1``.
2. **Output error** (:func:`fit_oscillator`): :func:`scipy.optimize.least_squares`
   on ``y_sim - y`` over the whole record, simulated from rest like the
   record, with every free parameter (any may be fixed). The Jacobian is
   taken by forward differences, all columns in one parallel call of
   :meth:`~bayes_bw.models.Oscillator.simulate_batch`.

The noise sd is estimated from the period-to-period differences of the
steady-state periods, and the standard errors from it and the Jacobian at
the optimum.

Prediction (:func:`predict`) simulates a record from rest or, with
``periodic=True``, the periodic steady state of a one-period input (periods
are simulated until the period-to-period change of y is below a tolerance).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, signal

from ._validation import as_float, as_int
from .force_record import ForceRecord
from .models.oscillator import DEFAULT_UPSAMPLE, INTERPOLATIONS, Oscillator, get_oscillator

__all__ = [
    "OscillatorFit",
    "equation_error_start",
    "fit_oscillator",
    "period_average",
    "predict",
    "periodic_steady_state",
    "rms_error",
]


# --------------------------------------------------------------------------
# Periodic records
# --------------------------------------------------------------------------
def period_average(record: ForceRecord, *, skip: int = 1):
    """Average the whole periods of ``record`` after the first ``skip``.

    Returns
    -------
    u, y : ndarray, shape (period_samples,)
        The averaged input and output.
    noise_sd : float or None
        The output noise sd from the deviations of the periods from their
        average (``sum (y_p - ybar)^2 / (N (P - 1))``, unbiased); None with
        fewer than two periods.
    """
    if not record.period_samples:
        raise ValueError(f"record {record.name!r} has no period_samples; period averaging needs a periodic record")
    n = record.period_samples
    P = record.n_periods - skip
    if P < 1:
        raise ValueError(f"record {record.name!r} has {record.n_periods} whole period(s); need more than {skip}")
    y = record.y[skip * n: (skip + P) * n].reshape(P, n)
    u = record.u[skip * n: (skip + P) * n].reshape(P, n)
    ybar = y.mean(axis=0)
    sd = float(np.sqrt(np.sum((y - ybar) ** 2) / (n * (P - 1)))) if P >= 2 else None
    return u.mean(axis=0), ybar, sd


def _fourier_derivatives(x, dt, f_max, orders):
    """Derivatives of the periodic ``x`` from its Fourier series on ``f <= f_max``."""
    n = x.size
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, dt)
    X[f > f_max] = 0.0
    jw = 2j * np.pi * f
    return [np.fft.irfft(X * jw**k, n) for k in orders]


# --------------------------------------------------------------------------
# Stage 1: equation error
# --------------------------------------------------------------------------
def _antiderivative(x, dt):
    """The zero-mean periodic antiderivative of the periodic ``x`` (its mean is dropped)."""
    n = x.size
    X = np.fft.rfft(x)
    jw = 2j * np.pi * np.fft.rfftfreq(n, dt)
    jw[0] = 1.0
    X = X / jw
    X[0] = 0.0
    return np.fft.irfft(X, n)


def equation_error_start(record: ForceRecord, *, n: float = 1.0, fix: dict | None = None) -> dict[str, float]:
    """Start values of ``mass, damping, stiffness, alpha, beta, gamma`` (and ``n``).

    Parameters
    ----------
    record : ForceRecord
        Periodic, with at least two whole periods (see the module notes).
    n : float
        The fixed exponent of the Bouc--Wen terms.
    fix : dict, optional
        Known values of ``mass``, ``damping``, ``stiffness`` (the others
        are ignored here).

    Returns
    -------
    dict
        ``{"mass", "damping", "stiffness", "alpha", "beta", "gamma", "n"}``.

    Notes
    -----
    Integrated over time (periodic antiderivatives ``I``, by the Fourier
    series), Eq. 2 and the equation of motion give

    .. math:: u - m_L \\ddot y - c_L \\dot y = (k_L + \\alpha) y
              - \\beta I[|\\dot y| |z|^{n-1} z] - \\gamma I[\\dot y |z|^n] + \\mathrm{const},

    with ``z = u - m_L yddot - c_L ydot - k_L y``: linear in
    ``(k_L + alpha, beta, gamma, const)`` for given ``(m_L, c_L, k_L)``,
    which are searched by nonlinear least squares. The integral form needs
    ``yddot`` only; the derivative form would need the third derivative of
    y, whose noise and band-truncation error are far larger. ``k_L`` and
    ``alpha`` are told apart only through the nonlinear terms, so the start
    is rough (tens of percent in ``stiffness, alpha, beta, gamma`` at the
    benchmark's noise); the output-error stage takes it from there.
    """
    fix = dict(fix or {})
    n = as_float("n", n, positive=True)
    u, y, _ = period_average(record)
    dt = record.dt
    U = np.abs(np.fft.rfft(u))
    f = np.fft.rfftfreq(u.size, dt)
    f_max = float(f[U > 1e-6 * U.max()].max())  # the highest excited input line
    y0, y1, y2 = _fourier_derivatives(y, dt, f_max, (0, 1, 2))
    # linear start: u = m yddot + c ydot + k y + const
    A = np.column_stack([y2, y1, y0, np.ones_like(y0)])
    lin, *_ = np.linalg.lstsq(A, u, rcond=None)
    names = ("mass", "damping", "stiffness")
    free = [k for k in names if k not in fix]

    def full(q):
        d = dict(fix)
        d.update(zip(free, q))
        return d["mass"], d["damping"], d["stiffness"]

    def inner(q):
        m, c, k = full(q)
        lhs = u - m * y2 - c * y1
        z = lhs - k * y0
        p = np.abs(z) ** n
        Phi = np.column_stack([y0, -_antiderivative(np.abs(y1) * np.sign(z) * p, dt),
                               -_antiderivative(y1 * p, dt), np.ones_like(y0)])
        theta, *_ = np.linalg.lstsq(Phi, lhs, rcond=None)
        return lhs - Phi @ theta, theta

    start = {"mass": abs(lin[0]), "damping": abs(lin[1]), "stiffness": abs(lin[2])}
    start.update({k: fix[k] for k in names if k in fix})
    q = [start[k] for k in free]
    if "stiffness" in free:
        # the linear fit's stiffness is k_L plus the hysteresis' own: scan the split
        best = None
        for frac in np.linspace(0.05, 0.95, 19):
            trial = [frac * v if k == "stiffness" else v for k, v in zip(free, q)]
            cost = float(np.sum(inner(trial)[0] ** 2))
            if best is None or cost < best[0]:
                best = (cost, trial)
        q = best[1]
    if free:
        scale = np.maximum(np.abs(q), 1e-12)
        sol = optimize.least_squares(lambda s: inner(s * scale)[0], np.ones(len(free)), method="lm")
        q = sol.x * scale
    m, c, k = full(q)
    _, theta = inner(q)
    return {"mass": float(m), "damping": float(c), "stiffness": float(k), "alpha": float(theta[0] - k),
            "beta": float(theta[1]), "gamma": float(theta[2]), "n": n}


# --------------------------------------------------------------------------
# Stage 2: output error
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class OscillatorFit:
    """Result of :func:`fit_oscillator`.

    Attributes
    ----------
    model : str
    params : dict
        Every parameter, fitted or fixed.
    fixed : dict
    stderr : dict
        Standard errors of the free parameters (from the noise sd and the
        Jacobian at the optimum).
    start : dict
        The equation-error start.
    noise_sd : float
        From the period-to-period differences (or the residual rms of a
        non-periodic record).
    rms_residual : float
        rms of ``y_sim - y`` at the optimum.
    """

    model: str
    params: dict
    fixed: dict
    stderr: dict
    start: dict
    noise_sd: float
    rms_residual: float
    success: bool
    nfev: int
    message: str
    settings: dict = field(default_factory=dict)
    #: Covariance of the free parameters (rows and columns in the order of ``stderr``).
    covariance: list | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "oscillator-estimate", "model": self.model, "params": self.params, "fixed": self.fixed,
                "stderr": self.stderr, "start": self.start, "noise_sd": self.noise_sd,
                "rms_residual": self.rms_residual, "success": self.success, "nfev": self.nfev,
                "message": self.message, "settings": self.settings, "covariance": self.covariance}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, d: dict) -> OscillatorFit:
        if d.get("kind") != "oscillator-estimate":
            raise ValueError(f"not an oscillator estimate (kind {d.get('kind')!r}, expected 'oscillator-estimate')")
        keys = ("model", "params", "fixed", "stderr", "start", "noise_sd", "rms_residual", "success", "nfev",
                "message", "settings", "covariance")
        return cls(**{k: d.get(k, {} if k == "settings" else None) for k in keys})


def fit_oscillator(record: ForceRecord, model="oscillator-bw", *, fix: dict | None = None, start: dict | None = None,
                   bounds: dict | None = None, interpolation: str | None = None, upsample: int = DEFAULT_UPSAMPLE,
                   substeps: int = 1, max_nfev: int = 60, rel_step: float = 1e-6) -> OscillatorFit:
    """Fit an oscillator to a force-input record: equation-error start, then output error on y.

    Parameters
    ----------
    record : ForceRecord
        Simulated from rest over its whole length; a periodic record
        (``period_samples``, two periods or more) also gives the start and the
        noise estimate.
    model : str or Oscillator
        ``oscillator-bw`` (default), ``oscillator-present`` or ``oscillator-coupled``.
    fix : dict, optional
        ``name -> value`` of parameters held fixed.
    start : dict, optional
        Start values (default: :func:`equation_error_start`).
    bounds : dict, optional
        ``name -> (lo, hi)``, overriding the model's default bounds.
    interpolation : str, optional
        The input between samples; default ``"fourier"`` for a periodic record
        holding whole periods, else ``"bandlimited"``.
    upsample, substeps : int
        Integration grid (see :meth:`~bayes_bw.models.Oscillator.simulate`).
    max_nfev : int
        Most Jacobian evaluations of the optimizer.
    rel_step : float
        Relative forward-difference step of the Jacobian.

    Returns
    -------
    OscillatorFit
    """
    if not isinstance(record, ForceRecord):
        raise TypeError(f"record must be a ForceRecord (columns t, u, y), got {type(record).__name__}")
    osc: Oscillator = get_oscillator(model)
    fix = dict(fix or {})
    unknown = [k for k in fix if k not in osc.param_names]
    if unknown:
        raise ValueError(f"cannot fix {unknown[0]!r}: not a parameter of {osc.name} ({', '.join(osc.param_names)})")
    fix = {k: as_float(f"fix {k}", v) for k, v in fix.items()}
    max_nfev = as_int("max_nfev", max_nfev, minimum=1)
    if interpolation is None:
        whole = record.period_samples and record.n_samples % record.period_samples == 0
        interpolation = "fourier" if whole else "bandlimited"
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    periodic = bool(record.period_samples) and record.n_periods >= 2
    if start is None:
        if not periodic:
            raise ValueError("give start values: the equation-error start needs a periodic record of two or more "
                             "whole periods (period_samples in the sidecar)")
        bw = equation_error_start(record, n=fix.get("n", 1.0), fix=fix)
        start = {k: bw.get(k, {"c": 0.0, "m": 1.0}.get(k)) for k in osc.param_names}
    start = {k: float(fix.get(k, start[k])) for k in osc.param_names}
    b = dict(osc.default_bounds)
    b.update(bounds or {})
    free = [k for k in osc.param_names if k not in fix]
    lo = np.array([b[k][0] for k in free])
    hi = np.array([b[k][1] for k in free])
    x0 = np.clip(np.array([start[k] for k in free]), lo, hi)
    scale = np.where(np.abs(x0) > 0, np.abs(x0), np.maximum(np.abs(hi - lo) * 1e-3, 1e-12))
    dt = record.dt
    sim_kw = dict(interpolation=interpolation, upsample=upsample, substeps=substeps)

    def rows(xs):
        full = np.empty((xs.shape[0], osc.n_params))
        for j, k in enumerate(osc.param_names):
            full[:, j] = fix[k] if k in fix else xs[:, free.index(k)]
        return full

    cache: dict = {}

    def simulate(xs):
        return osc.simulate_batch(rows(xs), record.u, dt, **sim_kw)

    def resid(s):
        x = s * scale
        key = s.tobytes()
        if key not in cache:
            cache.clear()
            r = simulate(x[None])[0] - record.y
            cache[key] = np.where(np.isfinite(r), r, 1e3 * np.ptp(record.y))
        return cache[key]

    def jac(s):
        x = s * scale
        h = rel_step * np.maximum(np.abs(x), scale * 1e-3)
        # step inward at an upper bound
        h = np.where(x + h > hi, -h, h)
        xs = np.repeat(x[None], len(free), axis=0) + np.diag(h)
        ys = simulate(xs)
        base = resid(s) + record.y
        J = (ys - base[None]).T / (h / scale)[None]
        return np.where(np.isfinite(J), J, 0.0)

    sol = optimize.least_squares(resid, x0 / scale, jac=jac, bounds=(lo / scale, hi / scale), method="trf",
                                 x_scale="jac", max_nfev=max_nfev, xtol=1e-12, ftol=1e-12, gtol=1e-12)
    x = sol.x * scale
    r = resid(sol.x)
    rms = float(np.sqrt(np.mean(r**2)))
    if periodic:
        _, _, sd = period_average(record)
    else:
        sd = None
    sd = rms if sd is None else sd
    J = jac(sol.x) / scale[None]
    try:
        cov = sd**2 * np.linalg.inv(J.T @ J)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        cov = None
        se = np.full(len(free), math.nan)
    params = {k: float(fix[k]) if k in fix else float(x[free.index(k)]) for k in osc.param_names}
    return OscillatorFit(
        model=osc.name, params=params, fixed=fix, stderr={k: float(v) for k, v in zip(free, se)},
        start=start, noise_sd=float(sd), rms_residual=rms, success=bool(sol.success), nfev=int(sol.nfev),
        message=str(sol.message), settings={**sim_kw, "record": record.name, "n_samples": record.n_samples},
        covariance=None if cov is None else cov.tolist(),
    )


# --------------------------------------------------------------------------
# Prediction
# --------------------------------------------------------------------------
def _params_of(estimate, model):
    if isinstance(estimate, OscillatorFit):
        return get_oscillator(estimate.model), estimate.params
    if isinstance(estimate, dict) and "params" in estimate and isinstance(estimate["params"], dict):
        return get_oscillator(estimate.get("model", model)), estimate["params"]
    return get_oscillator(model), estimate


def periodic_steady_state(osc, params, u_period, dt, *, tol: float = 1e-10, max_periods: int = 50, **sim_kw):
    """The periodic steady-state response to one period ``u_period`` of a periodic input.

    Whole periods are simulated, each from the end state of the last, until
    the largest change of y from one period to the next is below ``tol``
    times the range of y. Returns ``(y, periods_used)``.
    """
    tol = as_float("tol", tol, positive=True)
    max_periods = as_int("max_periods", max_periods, minimum=2)
    u_period = np.asarray(u_period, dtype=float)
    if sim_kw.get("interpolation") == "fourier":
        # the period's own band-limited interpolant at the fine grid, closed by
        # the first point of the next period, held linearly in between
        r = as_int("upsample", sim_kw.get("upsample", DEFAULT_UPSAMPLE), minimum=1)
        fine = signal.resample(u_period, u_period.size * r)
        uu, hh, stride = np.append(fine, fine[0]), dt / r, r
        kw = dict(interpolation="linear", upsample=1, substeps=sim_kw.get("substeps", 1))
    else:
        uu, hh, stride = np.append(u_period, u_period[0]), dt, 1
        kw = sim_kw
    state = (0.0, 0.0, 0.0)
    prev = None
    for k in range(1, max_periods + 1):
        sim = osc.simulate(params, uu, hh, state0=state, **kw)
        state = sim.state
        y = sim.y[::stride][:-1]
        if not sim.finite:
            raise ValueError("the simulation blew up (NaN): no periodic steady state for these parameters")
        if prev is not None and np.max(np.abs(y - prev)) <= tol * np.ptp(y):
            return y, k
        prev = y
    raise ValueError(f"no periodic steady state within {max_periods} periods (tolerance {tol:g})")


def periodic_steady_state_batch(osc, rows, u_period, dt, *, tol: float = 1e-10, max_periods: int = 64,
                                **sim_kw) -> np.ndarray:
    """The periodic steady state of many parameter rows at once, shape ``(P, N)``.

    ``K`` whole periods of the input (K = 4, 8, ...) are simulated from rest
    in one batched call (:meth:`~bayes_bw.models.Oscillator.simulate_batch`;
    the tiled input is periodic, so its ``fourier`` interpolation is that of
    one period) and the last period is kept once it differs from the one
    before by at most ``tol`` times its range, for every row that stays
    finite. Rows that blow up are NaN.
    """
    tol = as_float("tol", tol, positive=True)
    max_periods = as_int("max_periods", max_periods, minimum=2)
    u_period = np.asarray(u_period, dtype=float)
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    n = u_period.size
    k = min(4, max_periods)
    while True:
        ys = osc.simulate_batch(rows, np.tile(u_period, k), dt, **sim_kw)
        last, prev = ys[:, -n:], ys[:, -2 * n:-n]
        ok = np.all(np.isfinite(last), axis=1)
        change = np.max(np.abs(last - prev), axis=1)
        settled = change <= tol * np.ptp(last, axis=1)
        if np.all(settled[ok]) or k >= max_periods:
            break
        k = min(2 * k, max_periods)
    if not np.all(settled[ok]):
        raise ValueError(f"no periodic steady state within {max_periods} periods (tolerance {tol:g}) for "
                         f"{int(np.sum(ok & ~settled))} of {rows.shape[0]} parameter sets")
    out = last.copy()
    out[~ok] = np.nan
    return out


def predict(estimate, u, dt, *, periodic: bool = False, model: str = "oscillator-bw",
            interpolation: str | None = None, upsample: int = DEFAULT_UPSAMPLE, substeps: int = 1,
            tol: float = 1e-10) -> np.ndarray:
    """Predicted displacement for the input ``u``.

    Parameters
    ----------
    estimate : OscillatorFit, dict or mapping of parameters
        An estimate (or its ``to_dict()``), or the parameters themselves (then
        ``model`` names the oscillator).
    u : array_like, shape (N,)
        Input force; with ``periodic=True`` one period of a periodic input.
    dt : float
    periodic : bool
        Return the periodic steady state instead of the response from rest.
    interpolation : str, optional
        Default ``"fourier"`` when periodic, else ``"bandlimited"``.
    """
    osc, params = _params_of(estimate, model)
    p = osc.params(params)
    u = np.asarray(u, dtype=float)
    if interpolation is None:
        interpolation = "fourier" if periodic else "bandlimited"
    kw = dict(interpolation=interpolation, upsample=upsample, substeps=substeps)
    if periodic:
        return periodic_steady_state(osc, p, u, dt, tol=tol, **kw)[0]
    return osc.simulate(p, u, dt, **kw).y


def rms_error(y_pred, y_true) -> tuple[float, float]:
    """rms of ``y_pred - y_true`` and the same in dB relative to the rms of ``y_true``."""
    e = np.asarray(y_pred, float) - np.asarray(y_true, float)
    rms = float(np.sqrt(np.mean(e**2)))
    ref = float(np.sqrt(np.mean(np.asarray(y_true, float) ** 2)))
    return rms, float(20 * np.log10(rms / ref)) if rms > 0 and ref > 0 else -math.inf

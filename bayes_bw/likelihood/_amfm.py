"""The AM-FM resonator of the errors-in-variables likelihood's input prior (:mod:`bayes_bw.likelihood.eiv`).

A swept sine is an amplitude- and frequency-modulated sinusoid
``x0 + A(t) cos phi(t)``. The resonator ``d(xddot)/dt = -omega^2 xdot + w``
is exact only for a constant amplitude and frequency; the AM-FM resonator
``d(xddot)/dt = a2(t) xddot + a1(t) xdot + w`` is exact for the fitted
modulation law: :func:`amfm_fit` fits it to the measured x,
:func:`amfm_coefficients` gives ``a1``, ``a2``, and :func:`general_transition`
discretises the prior per sample interval (docs/eiv.md, "The (c, m) bias of
the fast sweep").
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy import optimize

from .._validation import as_int

__all__ = ["AMFM_CYCLES", "AMFM_DEGREE", "SWEEP_LAWS", "amfm_fit", "sweep_fit", "amfm_coefficients",
           "general_transition"]

#: Knot spacing (cycles of the fitted phase) and degree of the splines of :func:`amfm_fit`.
AMFM_CYCLES = 3.0
AMFM_DEGREE = 4


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.asarray(a, dtype=float) ** 2)))


def amfm_fit(x, dt: float, cycles: float = AMFM_CYCLES, degree: int = AMFM_DEGREE, max_nfev: int = 200) -> dict:
    """Least-squares AM-FM model ``x ~ x0 + exp(a(t)) cos(phi(t))`` of a record, ``a`` and ``phi`` splines.

    ``a`` (log amplitude) and ``phi`` (phase) are B-splines of degree
    ``degree`` with interior knots every ``cycles`` cycles of the phase,
    fitted to ``x`` itself (not to its analytic signal, whose phase and
    amplitude are unreliable within about a period of either end) by
    Levenberg--Marquardt with the analytic Jacobian, started from the
    analytic signal's log amplitude and unwrapped phase projected on splines
    of twice the knot spacing and fitted on that coarser basis first.

    Returns a dict: arrays of shape (N,) ``rate = a'``, ``omega = phi'``
    (rad/s) and their first and second derivatives ``drate``, ``domega``,
    ``ddrate``, ``ddomega``; floats ``rms`` (of the residual) and ``x0``.
    On the 8 s, 1--8 Hz sweep at 2 % noise the rms error of ``omega`` is
    about 0.04 % (1.3 % for :func:`bayes_bw.likelihood.eiv.phase_frequency`; docs/eiv.md).
    """
    from scipy.interpolate import BSpline
    from scipy.signal import hilbert

    x = np.asarray(x, dtype=float)
    n = x.size
    k = as_int("degree", degree, minimum=2)
    t = np.arange(n) * float(dt)
    pad = min(200, n - 1)
    xm = float(np.mean(x))
    s = hilbert(np.pad(x - xm, pad, mode="reflect", reflect_type="odd"))[pad : pad + n]
    ph = np.unwrap(np.angle(s))
    la = np.log(np.maximum(np.abs(s), 1e-12 * max(float(np.max(np.abs(s))), 1e-300)))

    def basis(cyc):
        nint = max(1, int((ph[-1] - ph[0]) / (2 * math.pi * cyc)))
        lev = ph[0] + (ph[-1] - ph[0]) * np.arange(1, nint) / nint
        knots = np.r_[[t[0]] * (k + 1), np.interp(lev, ph, t), [t[-1]] * (k + 1)]
        return knots, BSpline.design_matrix(t, knots, k).toarray()

    def fit(B, ca, cp, x0):
        nb = B.shape[1]

        def res(p):
            return p[-1] + np.exp(B @ p[:nb]) * np.cos(B @ p[nb : 2 * nb]) - x

        def jac(p):
            e, P = np.exp(B @ p[:nb]), B @ p[nb : 2 * nb]
            return np.hstack([(e * np.cos(P))[:, None] * B, (-e * np.sin(P))[:, None] * B, np.ones((n, 1))])

        r = optimize.least_squares(res, np.r_[ca, cp, x0], jac=jac, method="lm", max_nfev=max_nfev)
        return r.x[:nb], r.x[nb : 2 * nb], float(r.x[-1]), r.fun

    if n < 4 * (k + 2):
        raise ValueError(f"amfm_fit: x has {n} samples; the AM-FM fit of degree {k} needs at least {4 * (k + 2)}")
    knots, B = basis(2.0 * cycles)
    ca, cp = np.linalg.lstsq(B, la, rcond=None)[0], np.linalg.lstsq(B, ph, rcond=None)[0]
    ca, cp, x0, _ = fit(B, ca, cp, xm)
    a, p = B @ ca, B @ cp
    knots, B = basis(cycles)
    ca, cp = np.linalg.lstsq(B, a, rcond=None)[0], np.linalg.lstsq(B, p, rcond=None)[0]
    ca, cp, x0, fun = fit(B, ca, cp, x0)
    sa, sp = BSpline(knots, ca, k), BSpline(knots, cp, k)
    out = {"x0": x0, "rms": _rms(fun)}
    for j, name in ((1, ""), (2, "d"), (3, "dd")):
        out[name + "rate"] = sa.derivative(j)(t)
        out[name + "omega"] = sp.derivative(j)(t)
    return out


#: Frequency laws of :func:`sweep_fit`.
SWEEP_LAWS = ("linear", "log")


def _sweep_parts(p, t, law):
    """Instantaneous frequency ``f`` (Hz) and its first three derivatives, and the phase, of a sweep law."""
    f0, k = p[4], p[5]
    if law == "linear":
        f = f0 + k * t
        return f, np.full_like(t, k), np.zeros_like(t), np.zeros_like(t), 2 * math.pi * (f0 * t + 0.5 * k * t * t)
    e = np.exp(k * t)
    f = f0 * e
    ph = 2 * math.pi * f0 * (np.expm1(k * t) / k if k != 0 else t)
    return f, k * f, k * k * f, k**3 * f, ph


def sweep_fit(x, dt: float, law: str | None = None, max_nfev: int = 200, spline: Mapping | None = None) -> dict:
    """Least-squares parametric sweep ``x ~ x0 + exp(a0) f(t)^p cos(phi0 + 2 pi int f)`` of a record.

    The laws of :func:`bayes_bw.excitation.swept_sine`: a linear (``f = f0 + k
    t``) or logarithmic (``f = f0 exp(k t)``) frequency law with a power-law
    amplitude ``A ~ f^p`` (a constant slope of the displacement spectrum), six
    parameters ``(x0, a0, p, phi0, f0, k)`` fitted to ``x`` by
    Levenberg--Marquardt from the :func:`amfm_fit` of the record (``f0``, ``k``
    by regression of its frequency, ``p`` of its log amplitude rate, the rest
    linear). ``law=None`` fits both and keeps the one of smaller residual.
    ``spline``: the :func:`amfm_fit` of ``x`` when the caller has it already.
    Returns the dict of :func:`amfm_fit` (``rate``, ``omega`` and their first
    and second derivatives, ``x0``, ``rms``) plus ``law`` and ``params``.
    Where it applies it is exact for the sweep's modulation, where the
    spline fit of :func:`amfm_fit` is only as good as its knot spacing (on the
    4 s, 1--8 Hz sweep the spline's law biases beta by about one sd;
    docs/eiv.md).
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    if law is not None and law not in SWEEP_LAWS:
        raise ValueError(f"law must be one of {', '.join(SWEEP_LAWS)} or None, got {law!r}")
    spl = amfm_fit(x, dt) if spline is None else spline
    if law is None:
        fits = [sweep_fit(x, dt, lw, max_nfev, spl) for lw in SWEEP_LAWS]
        return min(fits, key=lambda f: f["rms"])
    t = np.arange(n) * float(dt)
    fr = np.abs(spl["omega"]) / (2 * math.pi)
    if law == "linear":
        k, f0 = np.polyfit(t, fr, 1)
    else:
        k, lf0 = np.polyfit(t, np.log(np.maximum(fr, 1e-12)), 1)
        f0 = math.exp(lf0)
    with np.errstate(all="ignore"):
        f, fd, _, _, _ = _sweep_parts(np.r_[0, 0, 0, 0, f0, k], t, law)
    if not np.all(f > 0):
        raise ValueError("sweep_fit: the record's frequency does not follow a positive sweep law")
    pw = float(np.median(spl["rate"] * f / fd)) if np.all(fd != 0) else 0.0
    ph = _sweep_parts(np.r_[0, 0, 0, 0, f0, k], t, law)[4]
    A = np.c_[np.ones(n), f**pw * np.cos(ph), -(f**pw) * np.sin(ph)]
    x0, cc, ss = np.linalg.lstsq(A, x, rcond=None)[0]
    p0 = np.r_[x0, math.log(max(math.hypot(cc, ss), 1e-300)), pw, math.atan2(ss, cc), f0, k]

    def res(p):
        f, _, _, _, ph = _sweep_parts(p, t, law)
        with np.errstate(all="ignore"):
            return p[0] + np.exp(p[1] + p[2] * np.log(np.abs(f))) * np.cos(p[3] + ph) - x

    r = optimize.least_squares(res, p0, method="lm", max_nfev=max_nfev * p0.size)
    p = r.x
    with np.errstate(all="ignore"):
        f, f1, f2, f3, _ = _sweep_parts(p, t, law)
    if not (np.all(np.isfinite(r.fun)) and np.all(f > 0)):
        raise ValueError("sweep_fit: the fit left the positive-frequency sweeps")
    pw = p[2]
    return {"x0": float(p[0]), "rms": _rms(r.fun), "law": law, "params": [float(v) for v in p],
            "rate": pw * f1 / f, "drate": pw * (f2 / f - (f1 / f) ** 2),
            "ddrate": pw * (f3 / f - 3 * f1 * f2 / f**2 + 2 * (f1 / f) ** 3),
            "omega": 2 * math.pi * f, "domega": 2 * math.pi * f1, "ddomega": 2 * math.pi * f2}


def amfm_coefficients(fit: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients ``(a1, a2)`` of ``d(xddot)/dt = a2 xddot + a1 xdot`` that an AM-FM signal solves exactly.

    With ``lam = rate + i omega`` (:func:`amfm_fit`) the analytic signal
    ``S = exp(a + i phi)`` has ``S' = lam S``, ``S'' = (lam' + lam^2) S`` and
    ``S''' = (lam'' + 3 lam lam' + lam^3) S``; the real ``a1``, ``a2`` with
    ``S''' = a2 S'' + a1 S'`` solve that complex equation (two real
    equations), and then ``x0 + Re S`` solves it too. A constant ``lam =
    i omega`` gives the resonator (``a1 = -omega^2``, ``a2 = 0``), a constant
    amplitude rate ``r`` the damped one (``a1 = -(r^2 + omega^2)``, ``a2 = 2 r``).
    """
    lam = np.asarray(fit["rate"]) + 1j * np.asarray(fit["omega"])
    dlam = np.asarray(fit["drate"]) + 1j * np.asarray(fit["domega"])
    ddlam = np.asarray(fit["ddrate"]) + 1j * np.asarray(fit["ddomega"])
    u = dlam + lam**2
    v = ddlam + 3.0 * lam * dlam + lam**3
    det = u.real * lam.imag - u.imag * lam.real
    with np.errstate(all="ignore"):
        a2 = (v.real * lam.imag - v.imag * lam.real) / det
        a1 = (u.real * v.imag - u.imag * v.real) / det
    return a1, a2


def general_transition(a1, a2, dt: float, q_scale=None, corner: float | None = None,
                       order: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F_k`` and process noise ``Q_k`` (per unit q) of ``d(xddot)/dt = a2 xddot + a1 xdot + w``.

    The coefficients are held at their values at ``t_k`` over ``[t_k, t_k+1]``;
    ``F`` and ``Q`` from Van Loan's matrix exponential (Särkkä 2013, Sect. 4.3),
    all intervals in one batched call. With ``a2 = 0`` and ``a1 = -omega^2`` it
    equals :func:`transition`. Returns arrays of shape ``(N - 1, 3, 3)``.

    With ``corner`` (rad/s) the forcing is low-pass white noise instead:
    ``d(xddot)/dt = a2 xddot + a1 xdot + f``, ``df/dt = -corner f + w``, and the
    state is ``(x, xdot, xddot, f)`` (arrays of shape ``(N - 1, 4, 4)``). The
    forcing's spectrum ``q / (corner^2 + omega^2)`` falls as ``omega^-2`` above
    the corner, where white forcing keeps its level: the prior of a
    band-limited input.

    With ``order=2`` the low-pass is a second-order Butterworth filter of that
    corner: ``d^2f/dt^2 = -corner^2 f - sqrt(2) corner df/dt + corner w``,
    state ``(x, xdot, xddot, f, df/dt)`` (shape ``(N - 1, 5, 5)``), its
    spectrum ``q corner^2 / (omega^4 + corner^4)`` falling as ``omega^-4``
    above the corner; the factor ``corner`` on ``w`` gives it the first-order
    forcing's level ``q / corner^2`` below the corner, so that ``q`` has the
    same scale for both.
    """
    from scipy.linalg import expm

    a1 = np.asarray(a1, dtype=float)
    a2 = np.asarray(a2, dtype=float)
    n = a1.size - 1
    scale = np.ones(a1.size) if q_scale is None else np.asarray(q_scale, dtype=float)
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2 (the low-pass forcing's order), got {order!r}")
    d = 3 if corner is None else 3 + order
    A = np.zeros((n, d, d))
    A[:, 0, 1] = 1.0
    A[:, 1, 2] = 1.0
    A[:, 2, 1] = a1[:-1]
    A[:, 2, 2] = a2[:-1]
    if corner is not None:
        corner = float(corner)
        if not (math.isfinite(corner) and corner > 0):
            raise ValueError(f"corner must be a finite angular frequency > 0 (rad/s), got {corner!r}")
        A[:, 2, 3] = 1.0
        if order == 1:
            A[:, 3, 3] = -corner
        else:
            A[:, 3, 4] = 1.0
            A[:, 4, 3] = -(corner**2)
            A[:, 4, 4] = -math.sqrt(2.0) * corner
    M = np.zeros((n, 2 * d, 2 * d))
    M[:, :d, :d] = -A
    M[:, d - 1, 2 * d - 1] = 1.0  # the noise enters the last state: G G^T = e_d e_d^T
    M[:, d:, d:] = np.transpose(A, (0, 2, 1))
    E = expm(M * float(dt))
    F = np.transpose(E[:, d:, d:], (0, 2, 1))
    Q = F @ E[:, :d, d:]
    Q = 0.5 * (Q + np.transpose(Q, (0, 2, 1))) * scale[:-1, None, None]
    if corner is not None and order == 2:
        Q *= corner**2  # the noise enters as corner * w
    F[:, 0, 0] = 1.0
    F[:, 1:, 0] = 0.0  # exact: nothing acts on x
    return np.ascontiguousarray(F), np.ascontiguousarray(Q)

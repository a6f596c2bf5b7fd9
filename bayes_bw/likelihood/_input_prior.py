"""The input prior's building blocks of the errors-in-variables filter (:mod:`bayes_bw.likelihood.eiv`).

Sigma-point sets, the resonator's local frequency from the smoothing input model
(:func:`phase_frequency`, :func:`local_frequency`), the closed-form transition of
the resonator over a sample interval (:func:`transition`) and the jerk envelope of
the input-prior intensity (:func:`jerk_envelope`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RULES", "PHASE_CYCLES", "PHASE_EDGE_PERIODS", "ENVELOPE_WINDOW", "point_set", "local_frequency",
           "phase_frequency", "transition", "jerk_envelope"]

#: Sigma-point rules: the spherical-radial cubature rule (degree 3, ``2 d``
#: points) and Gauss--Hermite product rules of order 3 and 5 (``3^d``, ``5^d``).
RULES = ("cubature", "gh3", "gh5")
#: Window of the phase difference of :func:`phase_frequency`, in local periods.
PHASE_CYCLES = 1.0
#: Length, in local periods, of the ends of the record where :func:`phase_frequency`
#: is extrapolated (the analytic signal is not reliable within about a period of an end).
PHASE_EDGE_PERIODS = 1.5
#: Length (s) of the moving window of :func:`jerk_envelope`.
ENVELOPE_WINDOW = 0.5


def point_set(dim: int, rule: str = "cubature") -> tuple[np.ndarray, np.ndarray]:
    """Unit sigma points ``xi`` (shape ``(K, dim)``) and weights ``w`` (``(K,)``).

    ``sum_i w_i xi_i = 0`` and ``sum_i w_i xi_i xi_i^T = I``; the points of a
    Gaussian ``N(mu, L L^T)`` are ``mu + L xi_i``.

    Parameters
    ----------
    dim : int
    rule : {"cubature", "gh3", "gh5"}
        Spherical-radial cubature (``2 dim`` points, exact for polynomials of
        degree 3) or Gauss--Hermite product rules (``p^dim`` points, exact to
        degree ``2 p - 1``).

    Examples
    --------
    >>> xi, w = point_set(3)
    >>> xi.shape, round(float(w.sum()), 12)
    ((6, 3), 1.0)
    """
    if rule == "cubature":
        xi = np.vstack([math.sqrt(dim) * np.eye(dim), -math.sqrt(dim) * np.eye(dim)])
        return np.ascontiguousarray(xi), np.full(2 * dim, 1.0 / (2 * dim))
    if rule in ("gh3", "gh5"):
        p = int(rule[2:])
        x1, w1 = np.polynomial.hermite_e.hermegauss(p)
        w1 = w1 / w1.sum()
        grids = np.meshgrid(*([x1] * dim), indexing="ij")
        wgrids = np.meshgrid(*([w1] * dim), indexing="ij")
        xi = np.column_stack([g.ravel() for g in grids])
        w = np.prod(np.column_stack([g.ravel() for g in wgrids]), axis=1)
        return np.ascontiguousarray(xi), np.ascontiguousarray(w)
    raise ValueError(f"rule must be one of {', '.join(RULES)}, got {rule!r}")


def local_frequency(xdot, xddot, dt: float, window: float = ENVELOPE_WINDOW) -> np.ndarray:
    """Local angular frequency ``sqrt(<xddot^2> / <xdot^2>)`` (moving Hann window), shape (N,)."""
    v2, a2 = _moving_power(xdot, xddot, dt, window)
    return np.sqrt(a2 / np.maximum(v2, 1e-300 + 1e-12 * float(np.mean(v2))))


def _moving_power(xdot, xddot, dt, window):
    k = max(1, int(round(window / dt)))
    ker = np.hanning(k + 2)[1:-1]
    ker /= ker.sum()
    return (np.convolve(np.asarray(xdot, dtype=float) ** 2, ker, mode="same"),
            np.convolve(np.asarray(xddot, dtype=float) ** 2, ker, mode="same"))


def phase_frequency(x, dt: float, cycles: float = PHASE_CYCLES, edge_periods: float = PHASE_EDGE_PERIODS,
                    iterations: int = 3) -> np.ndarray:
    """Local angular frequency as the rate of the phase of the analytic signal of ``x - mean(x)``, shape (N,).

    The phase ``phi`` of ``x + i H[x]`` (Hilbert transform, the record
    extended at both ends by its odd reflection, 200 samples) is
    differenced over a centred window of ``cycles`` local periods,
    ``(phi(t + h) - phi(t - h)) / 2h``; within ``edge_periods`` periods of either
    end the value is extrapolated along a least-squares line through the next
    ``edge_periods`` periods. On the input model of a 2 % linear sweep the
    rms error is 0.2--0.3 % (docs/eiv.md), against 50 % and more for the
    0.5 s window of :func:`local_frequency` at 1 Hz.
    """
    from scipy.signal import hilbert

    x = np.asarray(x, dtype=float)
    n = x.size
    pad = min(200, n - 1)
    xp = np.pad(x - np.mean(x), pad, mode="reflect", reflect_type="odd")
    ph = np.unwrap(np.angle(hilbert(xp)))[pad : pad + n]
    idx = np.arange(n)
    w = np.abs(np.gradient(ph, dt))
    for _ in range(iterations):
        wm = max(float(np.median(w)), 1e-12)
        half = np.clip(np.round(cycles * math.pi / np.maximum(w, 0.2 * wm) / dt), 1, max(1, (n - 1) // 4))
        half = half.astype(int)
        lo = np.clip(idx - half, 0, n - 1)
        hi = np.clip(idx + half, 0, n - 1)
        w = np.abs(ph[hi] - ph[lo]) / ((hi - lo) * dt)
    for head in (True, False):
        end = w[: n // 4] if head else w[-(n // 4):]
        m = int(round(edge_periods * 2 * math.pi / max(float(np.median(end)), 1e-12) / dt))
        if m < 2 or 2 * m > n // 2:
            continue
        seg = idx[m : 2 * m] if head else idx[n - 2 * m : n - m]
        part = slice(0, m) if head else slice(n - m, n)
        coef = np.polyfit(seg, w[seg], 1)
        w[part] = np.maximum(np.polyval(coef, idx[part]), 0.1 * float(w[seg].min()))
    return w


#: Gauss--Legendre rule of the process-noise integral of :func:`transition`
#: (the integrand is analytic; 8 points are exact to rounding for omega dt <= 1).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def transition(omega, dt: float, q_scale=None) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F_k`` and process noise ``Q_k`` (per unit q) of ``(x, xdot, xddot)`` per interval.

    The prior ``d(xddot)/dt = -omega_k^2 xdot + w`` over ``[t_k, t_k+1]``
    (``omega`` held at its value at ``t_k``), in closed form: with
    ``C = cos(omega t)``, ``S1 = sin(omega t) / omega`` and ``S2 = (1 -
    cos(omega t)) / omega^2`` (both written with ``sinc``, so ``omega = 0``
    is the integrated Wiener process), ``F = [[1, S1, S2], [0, C, S1],
    [0, -omega^2 S1, C]]`` at ``dt`` and ``Q = int_0^dt g g^T`` with
    ``g(tau) = (S2, S1, C)(tau)`` (Särkkä 2013, Sect. 4.3; the integral by
    8-point Gauss--Legendre). ``Q_k`` is multiplied by ``q_scale[k]``.
    Returns arrays of shape ``(N - 1, 3, 3)``.
    """
    omega = np.asarray(omega, dtype=float)
    w = omega[:-1]
    n = w.size
    scale = np.ones(omega.size) if q_scale is None else np.asarray(q_scale, dtype=float)

    def parts(tau):
        return (np.cos(w * tau), tau * np.sinc(w * tau / math.pi),
                0.5 * tau**2 * np.sinc(w * tau / (2 * math.pi)) ** 2)

    c, s1, s2 = parts(dt)
    F = np.zeros((n, 3, 3))
    F[:, 0, 0] = 1.0
    F[:, 0, 1] = s1
    F[:, 0, 2] = s2
    F[:, 1, 1] = c
    F[:, 1, 2] = s1
    F[:, 2, 1] = -(w**2) * s1
    F[:, 2, 2] = c
    Q = np.zeros((n, 3, 3))
    for xg, wg in zip(_GL_X, _GL_W):
        cc, a1, a2 = parts(0.5 * dt * (xg + 1.0))
        g = np.stack([a2, a1, cc], axis=1)
        Q += 0.5 * dt * wg * g[:, :, None] * g[:, None, :]
    Q *= scale[:-1, None, None]
    return np.ascontiguousarray(F), np.ascontiguousarray(Q)


def jerk_envelope(xdot, xddot, dt: float, window: float = ENVELOPE_WINDOW) -> np.ndarray:
    """Relative local power of the third derivative of the input, shape (N,), mean 1.

    With ``<.>`` a moving average over ``window`` seconds, a locally sinusoidal
    input of angular frequency ``omega`` has ``omega^2 = <xddot^2> / <xdot^2>``
    and jerk power ``omega^2 <xddot^2> = <xddot^2>^2 / <xdot^2>``. A swept sine
    whose amplitude falls as ``f^-1.5`` has a jerk power growing as ``f^3``
    (500-fold over 1--8 Hz): a constant intensity ``q`` is far too large at the
    start of the sweep, where it lets the latent input follow the x-noise.
    """
    v2, a2 = _moving_power(xdot, xddot, dt, window)
    tiny = 1e-300 + 1e-12 * float(np.mean(v2))
    j2 = a2**2 / np.maximum(v2, tiny)
    j2 = np.maximum(j2, 1e-6 * float(np.mean(j2)))
    return np.ascontiguousarray(j2 / np.mean(j2))

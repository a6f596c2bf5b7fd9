"""The resonator's local frequency omega(t) by maximum marginal likelihood (prototype for the gamma-bias study).

``log omega(t) = log omega_init(t) + sum_j c_j B_j(t)`` with piecewise-linear
hat functions ``B_j`` on nodes equally spaced in the phase of ``omega_init``,
fitted jointly with ``log q`` by Powell's method at the likelihood's starting
point. The transition of ``(x, xdot, xddot)`` over an interval with constant
``omega`` is closed-form (below), so each trial costs one filter pass.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

#: Gauss--Legendre nodes of the process-noise integral (omega dt <= 0.3 here: exact to rounding).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def resonator_transition(omega, dt):
    """``F_k``, ``Q_k`` (per unit q) of ``d(xddot)/dt = -omega_k^2 xdot + w`` over ``[t_k, t_k + dt]``.

    Shapes (N - 1, 3, 3).

    ``x(t) = x0 + v0 S1(t) + a0 S2(t)``, ``v = v0 C(t) + a0 S1(t)``,
    ``a = -omega^2 v0 S1(t) + a0 C(t)`` with ``C = cos(omega t)``,
    ``S1 = sin(omega t) / omega = t sinc``, ``S2 = (1 - cos(omega t)) / omega^2
    = t^2/2 sinc(omega t / 2 pi)^2``; ``Q = int_0^dt g g^T`` with
    ``g(tau) = (S2(tau), S1(tau), C(tau))``.
    """
    w = np.asarray(omega, dtype=float)[:-1]
    n = w.size

    def parts(tau):
        c = np.cos(w * tau)
        s1 = tau * np.sinc(w * tau / np.pi)
        s2 = 0.5 * tau**2 * np.sinc(w * tau / (2 * np.pi)) ** 2
        return c, s1, s2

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
        tau = 0.5 * dt * (xg + 1.0)
        cc, a1, a2 = parts(tau)
        g = np.stack([a2, a1, cc], axis=1)
        Q += 0.5 * dt * wg * g[:, :, None] * g[:, None, :]
    return np.ascontiguousarray(F), np.ascontiguousarray(Q)


def hat_basis(omega_init, dt, cycles_per_node=4.0, min_nodes=3):
    """Hat functions (N, K) on nodes equally spaced in the phase of ``omega_init``."""
    phase = np.concatenate([[0.0], np.cumsum(0.5 * (omega_init[1:] + omega_init[:-1]) * dt)]) / (2 * np.pi)
    k = max(min_nodes, int(round(phase[-1] / cycles_per_node)) + 1)
    nodes = np.linspace(0.0, phase[-1], k)
    B = np.empty((phase.size, k))
    for j in range(k):
        e = np.zeros(k)
        e[j] = 1.0
        B[:, j] = np.interp(phase, nodes, e)
    return B


def fit_omega(lik, omega_init, cycles_per_node=4.0, maxiter=20000):
    """Fit ``omega(t)`` and ``q`` of ``lik`` (in place) by maximum marginal likelihood at ``lik.start``.

    Returns a dict: ``log_likelihood`` before and after, ``q``, ``nodes``, ``nfev``.
    """
    B = hat_basis(omega_init, lik.dt, cycles_per_node)
    lw0 = np.log(np.maximum(omega_init, 1e-6))
    point = np.atleast_2d(lik.start)

    def apply(u):
        lik.omega = np.exp(lw0 + B @ u[1:])
        lik._F, lik._Q = resonator_transition(lik.omega, lik.dt)
        return 10.0 ** u[0]

    def nll(u):
        q = apply(u)
        v = lik._run(point, q=q)[0][0]
        return -v if np.isfinite(v) else 1e300

    u0 = np.r_[np.log10(lik.q), np.zeros(B.shape[1])]
    f0 = -nll(u0)
    res = optimize.minimize(nll, u0, method="Powell",
                            options={"xtol": 1e-4, "ftol": 1e-9, "maxiter": maxiter, "maxfev": maxiter})
    lik.q = apply(res.x)
    lik.q_info = {"method": "maximum marginal likelihood of omega(t) and q at the starting estimate",
                  "log10_q": float(res.x[0])}
    return {"log_likelihood_init": float(f0), "log_likelihood": float(-res.fun), "q": float(lik.q),
            "nodes": int(B.shape[1]), "nfev": int(res.nfev), "coef": res.x[1:].tolist()}

"""Input priors of higher order on the rail profile: which one removes the filter's low eps.

Run ``nice -n 10 python benchmarks/eiv_forcing_candidates.py --reps 4`` (``--help``). Records: those of
``benchmarks/coverage_eiv.py --excitation rail`` (the bundled profile's generator, Section 3.4 truth, Eq. 15
noise ``--noise`` on x and z, noise seeds ``--seed0 + i``). For each record and each candidate input prior,
q by maximum marginal likelihood at the default start (the two-stage estimate), then at the true model
parameters:

* ``ll_start``: the marginal likelihood at the start (what the default's choice compares);
* ``eps_peak``: the maximum over eps (parabola through 0.95--1.05 times the truth) of the x-terms, the
  z-terms and the whole log-likelihood, in units of the true eps;
* ``state_ratio``: the mean of ``(mu - s)^2 / P`` of the filtered x, xdot, xddot and z_BW against the true
  state (1 for a filter whose claimed variances are right).

Candidates (all with the window resonator's ``omega(t)`` where they have one): the four-state priors of
the package (``res_window``: ``d(xddot)/dt = -omega^2 xdot + w``, the default's choice with white forcing;
``wiener3``: white jerk) and five-state ones: ``res_lpK``, the resonator forced by ``df/dt = -lam f + w``
with ``lam = 2 pi K Hz`` (the package's low-pass forcing at a fixed corner); ``wiener4`` (white snap);
``res_jerk`` (``d(jerk)/dt = -omega^2 xddot + w``); ``matern52v_K`` (a Matern-5/2 velocity of scale
``2 pi K``). The filter is the reference of :func:`filter_states` below: the scheme of the package's
kernels for any number of input states, in plain compiled loops, returning the filtered states; with the
four-state priors it equals the package's kernel (checked at start, printed). One JSON line per record and
candidate to ``--out``; the summary (means over the records) is printed at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np
import scipy.linalg as sla
from scipy import optimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_model  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, get_model, synthetic  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.excitation import rail_unevenness  # noqa: E402
from bayes_bw.likelihood._eiv_kernels import _rk4_step, _slope  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood, local_frequency, point_set  # noqa: E402
from bayes_bw.models._kernels import _power  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "eiv_forcing_candidates.jsonl"
TRUTH = np.array(list(CANONICAL_TRUTH.values()))
GRID = np.linspace(0.95, 1.05, 7)


@numba.njit(cache=True)
def _chol(P, piv):
    n = P.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = P[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(max(s, piv[j]))
        for i in range(j + 1, n):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return L


@numba.njit(cache=True)
def filter_states(theta, eps, q, F, Q, xobs, zobs, dt, mu0, P0, sx0, sz0, xi_p, w_p, xi_u, w_u):
    """Total log-likelihood, per-sample (ll, x-innovation, its variance, z-innovation, its variance),
    filtered means (N, D) and variances (N, D), for a state ``(x, xdot, xddot, ..., z_BW)``."""
    d = F.shape[1]
    D = d + 1
    N = xobs.shape[0]
    c, mm, al, be, ga, nn = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5]
    e2 = eps * eps
    mu = mu0.copy()
    P = P0.copy()
    piv = np.empty(D)
    for j in range(D):
        piv[j] = 1e-14 * max(P0[j, j], 1e-300)
    out = np.zeros((N, 5))
    mus = np.zeros((N, D))
    Ps = np.zeros((N, D))
    npp = xi_p.shape[0]
    du = D - 1
    tot = 0.0
    for k in range(N):
        if k > 0:
            Fk = F[k - 1]
            Qk = q * Q[k - 1]
            L = _chol(np.ascontiguousarray(P[1:, 1:]), piv[1:])
            g = np.empty(npp)
            dbar = 0.0
            gbar = 0.0
            for i in range(npp):
                u = mu[1:] + L @ xi_p[i]
                vi = u[0]
                dxt = 0.0
                ve = 0.0
                for j in range(1, d):
                    dxt += Fk[0, j] * u[j - 1]
                    ve += Fk[1, j] * u[j - 1]
                w = u[du - 1]
                s = 1.0 if vi >= 0.0 else -1.0
                dbar += w_p[i] * _slope(w, s, al, be, ga, nn)
                if vi * ve < 0.0:
                    d1 = 0.5 * vi * vi * dt / (vi - ve)
                    g[i] = _rk4_step(_rk4_step(w, d1, s, al, be, ga, nn), dxt - d1, -s, al, be, ga, nn)
                else:
                    g[i] = _rk4_step(w, dxt, s, al, be, ga, nn)
                gbar += w_p[i] * g[i]
            b = np.zeros(du)
            vg = 0.0
            for i in range(npp):
                dd = g[i] - gbar
                b += w_p[i] * dd * xi_p[i]
                vg += w_p[i] * dd * dd
            r = np.linalg.solve(L.T, b)
            cv = np.ascontiguousarray(P[:, 1:]) @ r
            Pn = np.zeros((D, D))
            Pn[:d, :d] = Fk @ np.ascontiguousarray(P[:d, :d]) @ Fk.T + Qk
            cz = Fk @ cv[:d] + dbar * Qk[:, 0]
            Pn[:d, d] = cz
            Pn[d, :d] = cz
            Pn[d, d] = vg + dbar * dbar * Qk[0, 0]
            mun = np.empty(D)
            mun[:d] = Fk @ mu[:d]
            mun[d] = gbar
            mu = mun
            P = Pn
        m0 = mu[0]
        rx = max(e2 * (m0 * m0 + P[0, 0]), sx0 * sx0)
        sxx = P[0, 0] + rx
        inn = xobs[k] - m0
        llx = -0.5 * (math.log(2 * math.pi * sxx) + inn * inn / sxx)
        out[k, 1] = inn
        out[k, 2] = sxx
        kc = P[:, 0].copy()
        mu = mu + kc * (inn / sxx)
        P = P - np.outer(kc, kc) / sxx
        a = math.sqrt(max(P[1, 1], piv[1]))
        cl = P[1, d] / a
        l33 = math.sqrt(max(P[d, d] - cl * cl, piv[d]))
        npu = xi_u.shape[0]
        h = np.empty(npu)
        hbar = 0.0
        rz = 0.0
        for i in range(npu):
            vi = mu[1] + a * xi_u[i, 0]
            hi = mu[d] + cl * xi_u[i, 0] + l33 * xi_u[i, 1] + c * math.copysign(_power(abs(vi), mm), vi)
            h[i] = hi
            hbar += w_u[i] * hi
            rz += w_u[i] * max(e2 * hi * hi, sz0 * sz0)
        b1 = 0.0
        b2 = 0.0
        vg = 0.0
        for i in range(npu):
            dd = h[i] - hbar
            b1 += w_u[i] * dd * xi_u[i, 0]
            b2 += w_u[i] * dd * xi_u[i, 1]
            vg += w_u[i] * dd * dd
        r2 = b2 / l33
        r1 = (b1 - cl * r2) / a
        om = max(vg - (r1 * r1 * P[1, 1] + 2 * r1 * r2 * P[1, d] + r2 * r2 * P[d, d]), 0.0)
        cv = P[:, 1] * r1 + P[:, d] * r2
        szz = r1 * cv[1] + r2 * cv[d] + om + rz
        inn = zobs[k] - hbar
        llz = -0.5 * (math.log(2 * math.pi * szz) + inn * inn / szz)
        mu = mu + cv * (inn / szz)
        P = P - np.outer(cv, cv) / szz
        out[k, 0] = llx + llz
        out[k, 3] = inn
        out[k, 4] = szz
        mus[k] = mu
        for j in range(D):
            Ps[k, j] = P[j, j]
        tot += llx + llz
    return tot, out, mus, Ps


def lti_transition(A_of_k, noise, dt, n):
    """``F_k = expm(A_k dt)`` and ``Q_k`` by Van Loan's exponential, per interval (cached by ``A_k``)."""
    d = noise.size
    F = np.empty((n, d, d))
    Q = np.empty((n, d, d))
    cache = {}
    for k in range(n):
        A = A_of_k(k)
        key = A.tobytes()
        if key not in cache:
            M = np.zeros((2 * d, 2 * d))
            M[:d, :d] = -A
            M[:d, d:] = np.outer(noise, noise)
            M[d:, d:] = A.T
            E = sla.expm(M * dt)
            Fk = E[d:, d:].T
            Qk = Fk @ E[:d, d:]
            cache[key] = (Fk, 0.5 * (Qk + Qk.T))
        F[k], Q[k] = cache[key]
    return F, Q


def candidates(omega, n):
    """name -> (A_k function, noise vector, kind of the fourth input state or None)."""
    e3, e4 = np.array([0, 0, 1.0]), np.array([0, 0, 0, 1.0])
    out = {"res_window": (lambda k: np.array([[0, 1, 0], [0, 0, 1], [0, -omega[k] ** 2, 0]]), e3, None),
           "wiener3": (lambda k: np.diag([1.0, 1.0], 1), e3, None)}
    for f in (5, 10, 20):
        lam = 2 * np.pi * f
        out[f"res_lp{f}"] = (lambda k, lam=lam: np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, -omega[k] ** 2, 0, 1],
                                                           [0, 0, 0, -lam]]), e4, "forcing")
    out["wiener4"] = (lambda k: np.diag([1.0, 1.0, 1.0], 1), e4, "jerk")
    out["res_jerk"] = (lambda k: np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, -omega[k] ** 2, 0]]),
                       e4, "jerk")
    for f in (5, 10, 20):
        lam = 2 * np.pi * f
        out[f"matern52v_{f}"] = (lambda k, lam=lam: np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1],
                                                              [0, -lam**3, -3 * lam**2, -3 * lam]]), e4, "jerk")
    return out


def _peak(values) -> float:
    c = np.polyfit(GRID, values, 2)
    return float(-c[1] / (2 * c[0]))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--seed0", type=int, default=13000)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    exc = rail_unevenness(duration=20, fs=200, band=(0.5, 10), rms=0.5, slope_db_per_decade=-30, seed=11)
    sim = get_model("present").simulate(CANONICAL_TRUTH, exc)
    true_state = np.c_[exc.x, exc.xdot, exc.xddot, sim.z_bw]
    eps = args.noise
    head = {"machine": cpu_model(), "commit": os.popen("git rev-parse --short HEAD").read().strip(), "noise": eps}
    res: dict[str, list] = {}
    for rec in range(args.reps):
        seed = args.seed0 + rec
        t0 = time.process_time()
        data = synthetic("present", CANONICAL_TRUTH, exc, noise=eps, seed=seed)
        lik = EIVLikelihood(data, start=estimate(data), forcing="white")
        ex = data.excitation()
        dt, n = lik.dt, lik.n_samples
        omega = local_frequency(ex.xdot, ex.xddot, dt)
        jerk = np.gradient(ex.xddot, dt)
        start = lik.start
        for name, (A_of_k, noise, kind) in candidates(omega, n).items():
            F, Q = lti_transition(A_of_k, noise, dt, n - 1)
            d = F.shape[1]
            if d == 3:
                mu0, P0 = lik.mu0.copy(), lik.P0.copy()
            else:
                f = jerk + omega**2 * ex.xdot if kind == "forcing" else jerk
                mu0 = np.r_[lik.mu0[:3], f[0], lik.mu0[3]]
                P0 = np.diag(np.r_[np.diag(lik.P0)[:3], (0.2 * np.sqrt(np.mean(f**2))) ** 2, lik.P0[3, 3]])
            xi_p, w_p = point_set(d)

            def run(theta, e, q, F=F, Q=Q, mu0=mu0, P0=P0, xi_p=xi_p, w_p=w_p, lik=lik, dt=dt):
                try:
                    return filter_states(theta, e, q, F, Q, lik._x, lik._z, dt, mu0, P0, lik.sigma0_x, lik.sigma0,
                                         xi_p, w_p, lik._xi_u, lik._w_u)
                except Exception:  # a blown-up state (non-finite Cholesky)
                    return -np.inf, None, None, None

            if name == "res_window" and rec == 0 and lik.frequency == "window":
                ref = lik.log_likelihood(np.r_[TRUTH, eps][None])[0]
                print(f"reference filter against the package's kernel: {run(TRUTH, eps, lik.q)[0]:.6f} "
                      f"vs {ref:.6f}", flush=True)

            def nll(lq, run=run, start=start):
                t = run(start[:6], start[6], math.exp(lq))[0]
                return -t if np.isfinite(t) else 1e300

            lqs = np.linspace(-5, 30, 36)
            i0 = int(np.argmin([nll(v) for v in lqs]))
            r = optimize.minimize_scalar(nll, bounds=(lqs[max(i0 - 1, 0)], lqs[min(i0 + 1, 35)]), method="bounded",
                                         options={"xatol": 1e-3})
            q = math.exp(r.x)
            px, pz = [], []
            for gf in GRID:
                _, out, _, _ = run(TRUTH, eps * gf, q)
                px.append(float(np.sum(-0.5 * (np.log(2 * np.pi * out[1:, 2]) + out[1:, 1] ** 2 / out[1:, 2]))))
                pz.append(float(np.sum(-0.5 * (np.log(2 * np.pi * out[1:, 4]) + out[1:, 3] ** 2 / out[1:, 4]))))
            tot, _, mus, Ps = run(TRUTH, eps, q)
            idx = [0, 1, 2, d]
            ratio = np.mean((mus[1:, idx] - true_state[1:]) ** 2 / Ps[1:, idx], axis=0)
            row = {"seed": seed, "candidate": name, "q": q, "ll_start": float(-r.fun), "ll_truth": float(tot),
                   "eps_peak": {"x": _peak(px), "z": _peak(pz), "total": _peak(np.add(px, pz))},
                   "state_ratio": dict(zip(("x", "xdot", "xddot", "z_bw"), ratio.round(4).tolist())), **head}
            res.setdefault(name, []).append(row)
            with open(args.out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
        print(f"record {seed}: {time.process_time() - t0:.0f} s CPU", flush=True)
    base = np.array([r["ll_start"] for r in res["res_window"]])
    print(f"means over {args.reps} records, noise {eps}: marginal likelihood at the start minus res_window's; "
          "eps peak / truth (x-terms, z-terms, all); (mu - s)^2 / P of x, xdot, xddot, z_BW")
    for name, rows in res.items():
        pk = {k: np.mean([r["eps_peak"][k] for r in rows]) for k in ("x", "z", "total")}
        sr = [np.mean([r["state_ratio"][k] for r in rows]) for k in ("x", "xdot", "xddot", "z_bw")]
        print(f"{name:14s} {np.mean(np.array([r['ll_start'] for r in rows]) - base):+8.1f}  "
              f"{pk['x']:.4f} {pk['z']:.4f} {pk['total']:.4f}  " + " ".join(f"{v:.3f}" for v in sr))


if __name__ == "__main__":
    main()

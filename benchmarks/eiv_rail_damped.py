"""A broadband input prior tried on the rail-profile records: the damped resonator with constant coefficients.

Run ``python benchmarks/eiv_rail_damped.py --seeds 0,1`` (``--help``). Record and protocol of
``benchmarks/eiv_rail.py``. The input prior ``d(xddot)/dt = -a xddot - omega^2 xdot + w(t)`` (white
``w`` of intensity q) has a spectral peak of width ``a`` at ``omega`` instead of the undamped
resonator's line at the local frequency; its transition over ``dt`` is the matrix exponential of the
drift and Van Loan's integral for the noise (the kernel takes any ``F``, ``Q`` whose x row is an
integral, which this is). ``(log omega, log a, log q)`` by maximum marginal likelihood at the
two-stage estimate (Nelder--Mead from the window resonator's median frequency and q), then the
maximum by Powell, Laplace z, gap. One JSON line per seed to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import linalg, optimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eiv_rail import _ms, record  # noqa: E402

from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood, laplace  # noqa: E402


def damped_transition(omega: float, a: float, dt: float, n: int):
    """``F``, ``Q`` (unit intensity), shape (n - 1, 3, 3), of the damped resonator (Van Loan)."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -omega**2, -a]])
    L = np.array([[0.0], [0.0], [1.0]])
    M = np.zeros((6, 6))
    M[:3, :3] = -A
    M[:3, 3:] = L @ L.T
    M[3:, 3:] = A.T
    E = linalg.expm(M * dt)
    F = E[3:, 3:].T
    Q = F @ E[:3, 3:]
    Q = 0.5 * (Q + Q.T)
    F[1:, 0] = 0.0
    F[0, 0] = 1.0
    return (np.ascontiguousarray(np.broadcast_to(F, (n - 1, 3, 3))),
            np.ascontiguousarray(np.broadcast_to(Q, (n - 1, 3, 3))))


def run(seed, noise):
    warnings.simplefilter("ignore")
    data, truth = record("rail", seed, noise)
    est = estimate(data)
    t0 = time.perf_counter()
    lik = EIVLikelihood(data, start=est, frequency="window")
    ll_window = lik.q_info["log_likelihood"]
    n = lik.n_samples
    start = lik.start[None]

    def nll(u):
        w, a, q = np.exp(u)
        lik._F, lik._Q = damped_transition(w, a, lik.dt, n)
        v = lik._run(start, q=q)[0][0]
        return -v if np.isfinite(v) else 1e300

    u0 = np.log([float(np.median(lik.omega)), float(np.median(lik.omega)), lik.q])
    res = optimize.minimize(nll, u0, method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-3, "maxfev": 600})
    w, a, q = np.exp(res.x)
    lik._F, lik._Q = damped_transition(w, a, lik.dt, n)
    lik.q = q
    setup = time.perf_counter() - t0
    m = lik.maximize()
    sd = np.sqrt(np.abs(np.diag(laplace(lik.log_likelihood, m["point"]))))
    ll_truth = float(lik.log_likelihood(truth[None])[0])
    return {"record": "rail", "seed": seed, "noise": noise, "variant": "damped", "truth": truth.tolist(),
            "omega": w, "a": a, "q": q, "ll_start": float(-res.fun), "ll_start_window": ll_window,
            "nfev_fit": int(res.nfev), "max": m["point"].tolist(), "sd": sd.tolist(),
            "rel_err": (m["point"] / truth - 1).tolist(), "z": ((m["point"] - truth) / sd).tolist(),
            "ll_max": m["log_likelihood"], "ll_truth": ll_truth, "gap": m["log_likelihood"] - ll_truth,
            "innov2_truth_xz": _ms(lik.innovations(truth)), "setup_s": setup,
            "seconds": time.perf_counter() - t0, "load": [os.getloadavg()[0]] * 2}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    for s in [int(v) for v in args.seeds.split(",")]:
        line = json.dumps(run(s, args.noise))
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as fh:
                fh.write(line + "\n")


if __name__ == "__main__":
    main()

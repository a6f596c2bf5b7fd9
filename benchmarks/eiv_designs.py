"""Design 2 of docs/eiv.md: the effective-variance likelihood, for comparison with the filter.

The conditional likelihood of :mod:`bayes_bw.likelihood` with each sample's
variance inflated by the input model's error propagated to z to first order
(the effective-variance method for errors in variables: Clutton-Brock 1967,
Orear 1982):

    v_k = max(eps^2 z_k^2, sigma0^2) + Var_b[c |xdot_b,k|^m sgn(xdot_b,k)] + s_k^2 var(x_b,k),

with ``xdot_b``, ``x_b`` the input models (smoothing splines, GCV) refitted to
``B`` records ``x_model + eps_ref |x_model| n`` (parametric bootstrap of the
input model), and ``s_k = dz_BW/dx`` along the simulated path. The damping
term's spread is taken over the refits themselves, so the singular slope
``c m |xdot|^(m-1)`` at reversals never appears. Errors are treated as
independent between samples (the method's known weakness: a smoother's
errors are correlated over its window) and the mean is still the simulation
along the one input model.

Run ``python benchmarks/eiv_designs.py --seeds 0,1`` for the maximum and
Laplace z-scores on the benchmark sweep of ``bench_eiv.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import optimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_eiv import record  # noqa: E402

from bayes_bw import CANONICAL_TRUTH  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.excitation import measured  # noqa: E402
from bayes_bw.likelihood import LogPosterior  # noqa: E402
from bayes_bw.likelihood.eiv import laplace  # noqa: E402

_LOG_2PI = math.log(2 * math.pi)


class EffectiveVariance:
    """Log-likelihood of the effective-variance design (vectorized over rows of (theta, eps))."""

    def __init__(self, data, excitation, eps_ref: float, replicates: int = 30, seed: int = 0):
        self.lp = LogPosterior.from_data(data, excitation=excitation, eps_ref=eps_ref)
        rng = np.random.default_rng(seed)
        xs = excitation.x
        vb, xb = [], []
        for _ in range(replicates):
            e = measured(data.t, xs + eps_ref * np.abs(xs) * rng.standard_normal(xs.size), method="spline")
            vb.append(e.xdot)
            xb.append(e.x)
        self.v_boot = np.array(vb)  # (B, N)
        self.var_x = np.var(np.array(xb), axis=0)
        self.v = excitation.xdot

    def log_likelihood(self, coords):
        coords = np.atleast_2d(coords)
        th, eps = self.lp.split(coords)
        z = self.lp.simulate(coords)
        out = np.empty(len(coords))
        av = np.abs(self.v_boot)
        for i, (c, m, alpha, beta, gamma, n) in enumerate(th):
            zmd_b = c * np.sign(self.v_boot) * av**m
            zbw = z[i] - c * np.sign(self.v) * np.abs(self.v) ** m
            slope = alpha - np.abs(zbw) ** n * (gamma + beta * np.sign(self.v * zbw))
            with np.errstate(all="ignore"):
                var = np.maximum((eps[i] * z[i]) ** 2, self.lp.sigma0**2) + np.var(zmd_b, axis=0) \
                    + slope**2 * self.var_x
                ll = -0.5 * np.sum(_LOG_2PI + np.log(var) + (self.lp.z - z[i]) ** 2 / var)
            out[i] = ll if np.isfinite(ll) else -np.inf
        return out


def run(seed, noise):
    warnings.simplefilter("ignore")
    data = record(seed, noise)
    truth = np.array(list(CANONICAL_TRUTH.values()) + [noise])
    est = estimate(data)
    start = np.r_[est.params.to_array(), est.sigma]
    t0 = time.perf_counter()
    ev = EffectiveVariance(data, est.excitation, est.sigma)
    setup = time.perf_counter() - t0

    def f(u):
        v = ev.log_likelihood((start * (1 + u))[None])[0]
        return -v if np.isfinite(v) else 1e300

    r = optimize.minimize(f, np.zeros(start.size), method="Powell", options={"xtol": 1e-6, "ftol": 1e-10})
    mx = start * (1 + r.x)
    sd = np.sqrt(np.diag(laplace(ev.log_likelihood, mx)))
    rows = truth * (1 + 0.01 * np.random.default_rng(seed).standard_normal((32, truth.size)))
    ev.log_likelihood(rows)
    t0 = time.perf_counter()
    ev.log_likelihood(rows)
    us = (time.perf_counter() - t0) / 32 * 1e6
    t0 = time.perf_counter()
    ev.lp.log_likelihood(rows)
    us_c = (time.perf_counter() - t0) / 32 * 1e6
    return {"seed": seed, "noise": noise, "design": "effective_variance", "setup_s": setup,
            "max": mx.tolist(), "rel_err": (mx / truth - 1).tolist(), "z": ((mx - truth) / sd).tolist(),
            "dll_truth": float(-r.fun - ev.log_likelihood(truth[None])[0]), "us_per_eval": us,
            "cond_us_per_eval": us_c}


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

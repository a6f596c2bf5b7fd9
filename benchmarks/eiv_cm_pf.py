"""Particle-filter reference along the (c, m) ridge of the 8 s sweep, AM-FM resonator.

Does the cubature filter's Gaussian approximation tilt the damping ridge
(``c |xdot|^m`` with m < 1 is least Gaussian at velocity reversals)? Record i
of ``benchmarks/coverage_eiv.py`` (8 s sweep, 2 %, noise seed 11000 + i), the
default filter (``eiv_estimate``: the AM-FM resonator, its q, floors, maximum
and Laplace covariance). Points: the maximum moved along m by ``--steps``
Laplace sd, c (and the other five coordinates) following the Laplace
regression on m (the ridge), and the truth. For each point the cubature
filter's ``log p(y_k0+1..N | y_0..k0)`` and the bootstrap particle filter's
estimate of it (:mod:`bayes_bw.likelihood._pf`, same state space, transitions,
q and floors, Eq. 15 densities exact per particle; both from the cubature
filter's Gaussian at sample k0 = 40), ``--reps`` particle seeds common to all
points. A tilt shows as a trend of pf - ckf along the ridge. One JSON line per
point and seed to ``benchmarks/results/eiv_cm_pf.jsonl``.

Usage: ``python benchmarks/eiv_cm_pf.py --record 0 --reps 2``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _eiv_ref import ckf_and_pf  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic  # noqa: E402
from bayes_bw.eiv_posterior import eiv_estimate  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "eiv_cm_pf.jsonl"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--record", type=int, default=0)
    ap.add_argument("--steps", default="-2,-1,0,1,2")
    ap.add_argument("--npart", type=int, default=4000)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--k0", type=int, default=40)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 8.0, 200.0), noise=0.02,
                     seed=11000 + args.record)
    est = eiv_estimate(data)
    lik = EIVLikelihood(data, start=est.two_stage, q=est.q, sigma0=est.sigma0, sigma0_x=est.sigma0_x,
                        frequency=est.frequency)
    cov = est.cov_full
    slope = cov[:, 1] / cov[1, 1]  # regression of every coordinate on m
    sd_m = float(np.sqrt(cov[1, 1]))
    steps = [float(s) for s in args.steps.split(",")]
    pts = np.array([est.point + s * sd_m * slope for s in steps]
                   + [np.r_[list(CANONICAL_TRUTH.values()), 0.02]])
    for rep in range(args.reps):
        t0 = time.perf_counter()
        ckf, pf, ess = ckf_and_pf(lik, pts, k0=args.k0, npart=args.npart, seeds=2000 + rep)
        for j in range(len(pts)):
            row = {"record": args.record, "frequency": est.frequency, "q": est.q,
                   "at": "truth" if j == len(steps) else f"ridge {steps[j]:+g} sd of m",
                   "point": pts[j].tolist(), "pf_seed": 2000 + rep, "npart": args.npart, "k0": args.k0,
                   "ckf": float(ckf[j]), "pf": float(pf[j]), "pf_minus_ckf": float(pf[j] - ckf[j]),
                   "ess_min": float(ess[j]), "seconds": time.perf_counter() - t0}
            print(json.dumps({k: v for k, v in row.items() if k != "point"}), flush=True)
            with open(OUT, "a") as fh:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()

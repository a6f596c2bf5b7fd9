"""Particle-filter reference for the gamma profile of the errors-in-variables likelihood.

Run ``python benchmarks/eiv_gamma_pf.py --maxima benchmarks/results/eiv_gamma_bias.jsonl``.
Seed 0 of the docs/eiv.md record; for the resonator's default local
frequency (``spline``) and the sweep's true one (``true``), the gamma slice
through the filter's maximum (the other six coordinates held there): the
cubature filter's log-likelihood and the bootstrap particle filter's estimate
(:mod:`bayes_bw.likelihood._pf`, same state-space model, q and floors, the
Eq. 15 densities exact at each particle) of ``log p(y_k0+1..N | y_0..k0)``,
both from the filter's Gaussian at sample ``k0 = 40``; ``--reps`` particle
seeds, common to all gamma values (common random numbers). Also the minimum
effective sample size. One JSON line per (omega, gamma, seed) to ``--out``.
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
from _eiv_ref import TRUTH, ckf_and_pf, record  # noqa: E402
from eiv_gamma_bias import omega_of, set_omega  # noqa: E402

from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maxima", required=True, help="JSON lines of eiv_gamma_bias.py (seed 0 rows)")
    ap.add_argument("--omega", default="true,spline")
    ap.add_argument("--gammas", default="0.15,0.2,0.25,0.3,0.35,0.4")
    ap.add_argument("--npart", type=int, default=4000)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--k0", type=int, default=40)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    rows = [json.loads(v) for v in open(args.maxima) if v.strip()]
    data = record(0)
    est = estimate(data)
    for kind in args.omega.split(","):
        mx = [r for r in rows if r["seed"] == 0 and r["omega"] == kind and r["noise"] == 0.02][-1]
        lik = EIVLikelihood(data, start=est, frequency="window")
        if kind != "spline":
            set_omega(lik, omega_of(kind, data, lik, 2.0))
        gam = [float(g) for g in args.gammas.split(",")]
        pts = np.repeat(np.array(mx["max"])[None], len(gam) + 1, 0)
        pts[: len(gam), 4] = gam
        pts[-1] = np.r_[TRUTH, 0.02]
        for rep in range(args.reps):
            t0 = time.perf_counter()
            ckf, pf, ess = ckf_and_pf(lik, pts, k0=args.k0, npart=args.npart, seeds=1000 + rep)
            for j in range(len(pts)):
                line = json.dumps({"seed": 0, "omega": kind, "q": lik.q, "point": pts[j].tolist(),
                                   "at": "truth" if j == len(gam) else "gamma slice through the maximum",
                                   "gamma": float(pts[j, 4]), "pf_seed": 1000 + rep, "npart": args.npart,
                                   "k0": args.k0, "ckf": float(ckf[j]), "pf": float(pf[j]),
                                   "ess_min": float(ess[j]), "seconds": time.perf_counter() - t0})
                print(line, flush=True)
                if args.out:
                    with open(args.out, "a") as fh:
                        fh.write(line + "\n")


if __name__ == "__main__":
    main()

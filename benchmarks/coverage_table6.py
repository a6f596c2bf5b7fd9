"""Calibration on the paper's Table 6 parameter set: coverage of the truth over replicated records.

The setting of issue "posteriors that converge on every parameter set": the
present model with the Table 6 set (c = 0.0055, m = 0.77, alpha = 0.9614,
beta = 1.1226, gamma = -0.6724, n = 2.8639), a periodic 3 Hz input with
x0 = 2, 10 cycles at 200 Hz, 3 % Eq. 15 noise on x and z. ``R`` records
(seeds ``SEED0 + i``) are each sampled from the default start (the two-stage
estimate) with the sampler's defaults (scale-free sampling coordinates) and
the relaxed stopping rule of ``tests/test_calibration.py`` (n_tau 30,
ESS >= 300, no R-hat condition, at most ``--max-steps`` steps); for every
coordinate the central 50 % and 90 % intervals of the kept draws are checked
for the truth.

The acceptance band is that of ``tests/test_calibration_table6.py`` (which
samples the same records, seeds ``SEED0 + i``, in CI at R = 60): a cell's
count is Binomial(R, p) for calibrated intervals; 7 x 2 = 14 cells share a
family-wise false-alarm rate of 0.01 (Bonferroni: 7.1e-4 per cell, two-sided),
``lo = binom.ppf(a / 2, R, p)``, ``hi = binom.isf(a / 2, R, p)``. At R = 40
the band is [28, 40] for 90 % and [10, 30] for 50 %; at R = 60 [45, 60] and
[17, 43]. (Runs before 2026-12-15T06:30Z used a family-wise rate of 0.02.)
``--noise-on z`` leaves x exact, which separates what the input model's
error (noise on x) does to the intervals from what the sampler does.

The result (one JSON line per run) is
appended to ``benchmarks/results/coverage_table6.jsonl``.

Usage::

    python benchmarks/coverage_table6.py            # R = 40
    python benchmarks/coverage_table6.py --reps 60
    python benchmarks/coverage_table6.py --reps 60 --noise-on z   # x exact
    python benchmarks/coverage_table6.py --reps 60 --seed0 7100   # other records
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
from scipy.stats import binom

from bayes_bw import harmonic, synthetic
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.sampler import sample

TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
LEVELS = (0.5, 0.9)
EPS = 0.03
SEED0 = 6100
ALPHA_FAMILY = 0.01
RUN = dict(n_walkers=32, check_every=100, n_tau=30.0, tau_rtol=0.05, max_rhat=None, min_ess=300.0,
           progress=False, log_likelihood=False)
RESULTS = Path(__file__).resolve().parent / "results" / "coverage_table6.jsonl"


def band(n_rep: int, p: float, alpha_cell: float) -> tuple[int, int]:
    """Acceptance band ``[lo, hi]`` of a Binomial(n_rep, p) count at two-sided level ``alpha_cell``."""
    return int(binom.ppf(alpha_cell / 2, n_rep, p)), int(binom.isf(alpha_cell / 2, n_rep, p))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--max-steps", type=int, default=3000)
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--seed0", type=int, default=SEED0, help="record i has noise seed SEED0 + i")
    ap.add_argument("--noise-on", choices=["both", "z"], default="both",
                    help="where the Eq. 15 noise is added (z: the input x exact, to separate the input model's part)")
    args = ap.parse_args(argv)
    true = np.array([TABLE6[k] for k in NAMES[:6]] + [EPS])
    hits = np.zeros((args.reps, len(NAMES), len(LEVELS)), dtype=bool)
    steps, conv, ess, wall = [], [], [], []
    for i in range(args.reps):
        data = synthetic("present", TABLE6, harmonic(2.0, 3.0), noise=EPS, seed=args.seed0 + i, noise_on=args.noise_on)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            res = sample(data, seed=i, max_steps=args.max_steps, **RUN)
        wall.append(time.perf_counter() - t0)
        flat = res.flat_samples()
        for j, level in enumerate(LEVELS):
            q = (1 - level) / 2
            iv = np.quantile(flat, [q, 1 - q], axis=0).T
            hits[i, :, j] = (iv[:, 0] <= true) & (true <= iv[:, 1])
        steps.append(int(res.n_steps))
        conv.append(bool(res.converged))
        ess.append(float(np.min(res.summary()["ess_bulk"])))
        print(f"record {i:2d}: {res.n_steps} steps, converged {res.converged}, ESS min {ess[-1]:.0f}, "
              f"{wall[-1]:.1f} s, 90 % hits {''.join('x' if h else '.' for h in hits[i, :, 1])}", flush=True)
    a = ALPHA_FAMILY / (len(NAMES) * len(LEVELS))
    cells, ok = {}, True
    for j, level in enumerate(LEVELS):
        lo, hi = band(args.reps, level, a)
        counts = hits[:, :, j].sum(axis=0)
        inside = [bool(lo <= k <= hi) for k in counts]
        ok &= all(inside)
        cells[f"{int(level * 100)}"] = {"band": [lo, hi], "counts": dict(zip(NAMES, map(int, counts))),
                                        "inside": dict(zip(NAMES, inside))}
        print(f"{int(level * 100)} %: band [{lo}, {hi}]  " + " ".join(f"{n}={k}" for n, k in zip(NAMES, counts)))
    print(f"all cells inside the band: {ok}")
    rec = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "reps": args.reps, "seed0": args.seed0,
           "eps": EPS, "noise_on": args.noise_on, "alpha_family": ALPHA_FAMILY, "truth": TABLE6,
           "max_steps": args.max_steps, "run": RUN, "cells": cells,
           "all_inside": bool(ok), "steps": steps, "converged": conv, "ess_min": ess, "wall_s": wall,
           "load": os.getloadavg()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as fh:
        fh.write(json.dumps(rec) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

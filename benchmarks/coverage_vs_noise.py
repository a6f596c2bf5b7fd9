"""Coverage of the 90 % central credible intervals versus the noise level.

For each noise level eps (default 1, 2, 5, 10 %), ``--reps`` records of the
canonical case (Section 3.4 truth, ``harmonic(1.0, 3.0)``) are simulated with
Eq. 15 noise on both x and z and sampled with :func:`bayes_bw.sampler.sample`
(default priors, start at the two-stage estimate, the relaxed stopping rule
of ``tests/test_calibration.py``). Per coordinate the script reports the
fraction of 90 % central intervals (posterior quantiles 0.05 / 0.95) that
contain the truth, with its 95 % Clopper--Pearson interval, and flags a level
where the count is below the one-sided 1 % binomial quantile of a calibrated
sampler (Binomial(R, 0.9)).

The likelihood treats x as known (it conditions on a smoothed model of the
noisy x); the noise on x therefore enters only through the input model. The
table shows at which noise level that stops being adequate.

Every replicate is appended to a JSON-lines file (``--out``) as soon as it is
done, and a rerun skips the replicates already in the file.

Usage::

    python benchmarks/coverage_vs_noise.py --reps 40 --out benchmarks/results/coverage_vs_noise.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import stats

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.sampler import sample

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
RUN = dict(n_walkers=32, max_steps=1500, check_every=100, n_tau=30.0, tau_rtol=0.05, max_rhat=None,
           min_ess=300.0, progress=False, log_likelihood=False)


def one_rep(eps: float, i: int, seed: int) -> dict:
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=eps,
                     seed=int(np.random.default_rng([seed, int(round(eps * 1e4)), i]).integers(2**31)))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, seed=i, **RUN)
    wall = time.perf_counter() - t0
    flat = res.flat_samples()
    lo, hi = np.quantile(flat, [0.05, 0.95], axis=0)
    truth = np.array([CANONICAL_TRUTH[k] for k in NAMES[:6]] + [eps])
    mean = flat.mean(axis=0)
    sd = flat.std(axis=0)
    return {
        "eps": eps, "i": i, "seed": seed,
        "hit90": {k: bool(a <= t <= b) for k, a, t, b in zip(NAMES, lo, truth, hi)},
        "z": {k: float((m - t) / s) for k, m, t, s in zip(NAMES, mean, truth, sd)},
        "ess_bulk_min": float(res.summary()["ess_bulk"].min()), "converged": bool(res.converged),
        "n_steps": int(res.n_steps), "start": res.start_source, "wall_s": wall,
    }


def read_records(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    with open(path) as fh:
        for line in fh:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def table(records: list[dict], levels, reps: int) -> str:
    lines = ["| eps | R | " + " | ".join(NAMES) + " | min ESS (median) |",
             "|---|---|" + "---|" * len(NAMES) + "---|"]
    for eps in levels:
        rec = [r for r in records if r["eps"] == eps and r["i"] < reps]
        if not rec:
            continue
        n = len(rec)
        flag_lo = stats.binom.ppf(0.01, n, 0.9)
        cells = []
        for k in NAMES:
            h = sum(r["hit90"][k] for r in rec)
            ci = stats.binomtest(h, n).proportion_ci(0.95, method="exact")
            mark = " **(low)**" if h < flag_lo else ""
            cells.append(f"{h / n:.2f} [{ci.low:.2f}, {ci.high:.2f}]{mark}")
        ess = np.median([r["ess_bulk_min"] for r in rec])
        lines.append(f"| {eps * 100:g} % | {n} | " + " | ".join(cells) + f" | {ess:.0f} |")
    return "\n".join(lines)


def bias_table(records: list[dict], levels, reps: int) -> str:
    """Mean and sd of the standardised error (posterior mean - truth) / posterior sd."""
    lines = ["| eps | " + " | ".join(NAMES) + " |", "|---|" + "---|" * len(NAMES)]
    for eps in levels:
        rec = [r for r in records if r["eps"] == eps and r["i"] < reps]
        if not rec:
            continue
        cells = []
        for k in NAMES:
            z = np.array([r["z"][k] for r in rec])
            cells.append(f"{z.mean():+.2f} / {z.std(ddof=1):.2f}")
        lines.append(f"| {eps * 100:g} % | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=40, help="replicates per noise level (default 40)")
    p.add_argument("--eps", type=float, nargs="+", default=[0.01, 0.02, 0.05, 0.10],
                   help="noise levels (default 0.01 0.02 0.05 0.10)")
    p.add_argument("--seed", type=int, default=7, help="master seed (default 7)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/coverage_vs_noise.jsonl"))
    p.add_argument("--analyse", action="store_true", help="only print the tables of the existing file")
    args = p.parse_args(argv)
    if args.reps < 1 or any(not 0 < e < 1 for e in args.eps):
        print("coverage_vs_noise.py: --reps must be >= 1 and every --eps in (0, 1)", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    records = [r for r in read_records(args.out) if r["seed"] == args.seed]
    if not args.analyse:
        done = {(r["eps"], r["i"]) for r in records}
        print(f"# {platform.node()}, {os.cpu_count()} cores, load {os.getloadavg()}; "
              f"{len(done)} replicates already in {args.out}", flush=True)
        t_all = time.perf_counter()
        # Interleave the levels so that a stopped run has every level at similar R.
        for i in range(args.reps):
            for eps in args.eps:
                if (eps, i) in done:
                    continue
                rec = one_rep(eps, i, args.seed)
                with open(args.out, "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                records.append(rec)
                print(f"eps {eps:g} rep {i}: misses "
                      f"{[k for k, h in rec['hit90'].items() if not h]} {rec['wall_s']:.1f} s", flush=True)
        print(f"# wall {time.perf_counter() - t_all:.0f} s, load {os.getloadavg()}")
    print("90 % coverage [95 % Clopper-Pearson]; **(low)**: below the 1 % quantile of Binomial(R, 0.9)")
    print(table(records, args.eps, args.reps))
    print()
    print("standardised error (posterior mean - truth) / posterior sd: mean / sd over replicates "
          "(calibrated: about 0 / 1)")
    print(bias_table(records, args.eps, args.reps))
    return 0


if __name__ == "__main__":
    sys.exit(main())

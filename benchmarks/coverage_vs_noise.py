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

The replicates run through :func:`bayes_bw.batch.run_batch`, one dask task
per replicate (``--workers`` local processes or a running ``--scheduler``),
the hits computed in each task (:mod:`bayes_bw.batch.studies`,
``coverage``). Every replicate writes its run directory under ``--runs`` once
it is done, and a rerun skips the replicates already there; the results are
then written to the JSON-lines file ``--out`` (lines of other seeds kept).

Usage::

    python benchmarks/coverage_vs_noise.py --reps 40 --workers 8 --out benchmarks/results/coverage_vs_noise.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

from bayes_bw import CANONICAL_TRUTH
from bayes_bw.batch import run_batch, synthetic_record

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
RUN = dict(n_walkers=32, max_steps=1500, check_every=100, n_tau=30.0, tau_rtol=0.05, max_rhat=None,
           min_ess=300.0, progress=False, log_likelihood=False)


def rep_record(eps: float, i: int, seed: int):
    """Replicate ``i`` at noise level ``eps`` as a batch record (its noise seed; sampler seed i)."""
    return synthetic_record(
        f"cvn_s{seed}_e{int(round(eps * 1e4)):05d}_{i:04d}", CANONICAL_TRUTH,
        {"kind": "harmonic", "amplitude": 1.0, "frequency": 3.0}, noise=eps,
        seed=int(np.random.default_rng([seed, int(round(eps * 1e4)), i]).integers(2**31)),
        options={"seed": i}, meta={"eps": eps, "i": i, "seed": seed})


def row_record(row: dict) -> dict:
    """The JSON-lines record of one replicate from its batch row."""
    cov = row["analysis"]["coverage"]
    return {
        "eps": row["meta"]["eps"], "i": row["meta"]["i"], "seed": row["meta"]["seed"],
        "hit90": cov["hits"]["0.9"], "z": cov["z"], "ess_bulk_min": row["ess_bulk_min"],
        "converged": row["status"] == "converged", "n_steps": row["steps"], "start": row["start"],
        "wall_s": row["wall_s"],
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
    p.add_argument("--runs", type=Path, default=Path("benchmarks/runs/coverage_vs_noise"),
                   help="batch folder of the replicates' run directories (resumable)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="local dask workers (default: one per core; 0: in this process, no dask)")
    where.add_argument("--scheduler", help="address or scheduler file of a running dask scheduler")
    p.add_argument("--analyse", action="store_true", help="only print the tables of the existing file")
    args = p.parse_args(argv)
    if args.reps < 1 or any(not 0 < e < 1 for e in args.eps):
        print("coverage_vs_noise.py: --reps must be >= 1 and every --eps in (0, 1)", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not args.analyse:
        print(f"# {platform.node()}, {os.cpu_count()} cores, load {os.getloadavg()}", flush=True)
        t_all = time.perf_counter()
        # Interleave the levels so that a stopped run has every level at similar R.
        recs = [rep_record(eps, i, args.seed) for i in range(args.reps) for eps in args.eps]
        opts = {k: v for k, v in RUN.items() if k != "progress"}
        res = run_batch(recs, args.runs, mode="sample", sample_options=opts, plots=False, report=False,
                        analyses={"coverage": {"levels": [0.9]}}, workers=args.workers, scheduler=args.scheduler)
        for r in res.rows:
            if r["status"] == "failed":
                print(f"eps {r['meta']['eps']:g} rep {r['meta']['i']} failed: {r['reason']}", file=sys.stderr)
        new = [row_record(r) for r in res.rows if r["status"] != "failed"]
        from bayes_bw._io import write_text_atomic

        keep = [r for r in read_records(args.out) if r.get("seed") != args.seed]
        write_text_atomic(args.out, "".join(json.dumps(r) + "\n" for r in keep + new))
        print(f"# {res.n_run} replicates sampled, {res.n_skipped} already in {args.runs}; "
              f"wall {time.perf_counter() - t_all:.0f} s, load {os.getloadavg()}")
    records = [r for r in read_records(args.out) if r["seed"] == args.seed]
    print("90 % coverage [95 % Clopper-Pearson]; **(low)**: below the 1 % quantile of Binomial(R, 0.9)")
    print(table(records, args.eps, args.reps))
    print()
    print("standardised error (posterior mean - truth) / posterior sd: mean / sd over replicates "
          "(calibrated: about 0 / 1)")
    print(bias_table(records, args.eps, args.reps))
    return 0


if __name__ == "__main__":
    sys.exit(main())

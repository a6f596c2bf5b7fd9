"""Simulation-based calibration (SBC, Talts et al. 2018) of :func:`bayes_bw.sampler.sample`.

For draw ``i``: theta_i (the six parameters and eps) is drawn from a uniform
prior on a box around the canonical truth (``BOX``; every point satisfies the
physical constraints alpha > 0, beta + gamma > 0), a record is simulated on
the canonical input (``harmonic(1.0, 3.0)``: x0 = 1, 3 Hz, 200 Hz, 10
cycles) with Eq. 15 noise at level eps on both x and z, and the posterior is
sampled **with that same box as the prior** (``priors=BOX``, eps uniform on
its interval). The kept draws (already thinned by tau / 2 by the sampler) are
thinned again by ``--thin`` (default 2, so successive draws of a walker are
about one autocorrelation time apart), ``L`` of them are picked at random and
the rank of the truth among them (0..L) is recorded per coordinate. If the
posterior is the exact Bayesian posterior of this generative model, every
rank is uniform on {0, ..., L}.

The generative model puts noise on x, while the likelihood conditions on a
smoothed model of the noisy x (the input model of :func:`bayes_bw.sample`);
SBC therefore also tests whether that treatment of input noise is adequate
at these noise levels (1--5 %).

The draws run through :func:`bayes_bw.batch.run_batch`, one dask task per
draw (a local cluster of ``--workers`` processes, or a running scheduler with
``--scheduler``); the ranks are computed in each task
(:mod:`bayes_bw.batch.studies`, ``sbc``). Every draw writes its run directory
under ``--runs`` once it is done, so a stopped run loses at most the draws in
progress and a rerun with the same arguments continues where it stopped. The
ranks of all draws are then written to the JSON-lines file ``--out`` (lines of
other seeds or L kept). ``--analyse`` only reads that file and writes the plot.

Uniformity is tested per coordinate with a chi-square test on ``--bins``
equal bins of the rank (L + 1 must be a multiple of the number of bins) and
a Kolmogorov--Smirnov test of the randomised ranks ``(rank + U) / (L + 1)``,
U ~ Uniform(0, 1) with a fixed seed, against Uniform(0, 1). The plot shows
the rank histograms with the 99 % band of a bin count under uniformity and
the ECDF difference ``F_hat(u) - u`` with 95 % pointwise and simultaneous
(Bonferroni over the grid) bands.

Usage (one command, resumable; 200 draws take about 8 min on 8 cores)::

    python benchmarks/sbc.py --draws 200 --seed 1 --workers 8 --out benchmarks/results/sbc.jsonl \
        --png docs/sbc.png
    python benchmarks/sbc.py --draws 200 --scheduler tcp://head:8786 --runs /shared/sbc   # on a cluster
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
from _machine import cpu_model  # benchmarks/_machine.py
from scipy import stats

from bayes_bw.batch import run_batch, synthetic_record

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
#: The restricted prior (uniform on each interval), shared by simulation and sampler.
BOX = {
    "c": (0.02, 0.08),
    "m": (0.4, 0.9),
    "alpha": (0.8, 1.2),
    "beta": (0.5, 1.0),
    "gamma": (0.05, 0.35),
    "n": (2.0, 4.0),
    "eps": (0.01, 0.05),
}
#: Relaxed stopping rule (as in tests/test_calibration.py).
RUN = dict(n_walkers=32, check_every=100, n_tau=30.0, tau_rtol=0.05, max_rhat=None,
           min_ess=300.0, progress=False, log_likelihood=False)


def draw_theta(seed: int, i: int) -> dict:
    rng = np.random.default_rng([seed, i, 0])
    return {k: float(rng.uniform(*BOX[k])) for k in NAMES}


def draw_record(seed: int, i: int, L: int, thin: int, max_steps: int):
    """Draw ``i`` as a batch record: theta from the box, the record's noise seed, the sampler's seed.

    The sampler starts from the two-stage estimate moved just inside the box
    when it lies outside (``start="clip"`` of :func:`bayes_bw.batch.run_batch`):
    :func:`sample` would otherwise start from prior draws, which happens here
    whenever the truth is near a face of the box, and a 7-D start from the
    prior needs a long burn-in.
    """
    theta = draw_theta(seed, i)
    params = {k: theta[k] for k in NAMES[:6]}
    return synthetic_record(
        f"sbc_s{seed}_L{L}_t{thin}_{i:04d}", params, {"kind": "harmonic", "amplitude": 1.0, "frequency": 3.0},
        noise=theta["eps"], seed=int(np.random.default_rng([seed, i, 1]).integers(2**31)),
        options={"priors": {k: list(v) for k, v in BOX.items()}, "max_steps": max_steps,
                 "seed": int(np.random.default_rng([seed, i, 2]).integers(2**31))},
        meta={"i": i, "seed": seed, "theta": theta, "rank_seed": [seed, i, 3]})


def row_record(row: dict) -> dict:
    """The JSON-lines record of one draw from its batch row."""
    sbc = row["analysis"]["sbc"]
    clipped = row["start"] == "clipped estimate"
    return {
        "i": row["meta"]["i"], "seed": row["meta"]["seed"], "L": sbc["L"], "thin": sbc["thin"],
        "theta": row["meta"]["theta"], "ranks": sbc["ranks"], "n_kept": sbc["n_kept"], "resampled": sbc["resampled"],
        "ess_bulk_min": row["ess_bulk_min"], "r_hat_max": row["r_hat_max"], "n_steps": row["steps"],
        "converged": row["status"] == "converged", "start": "point" if clipped else row["start"],
        "start_clipped": clipped, "wall_s": row["wall_s"],
    }


def run_draws(args) -> list[dict]:
    """Sample every draw through the batch runner; the draws' records (failed ones reported, left out)."""
    recs = [draw_record(args.seed, i, args.L, args.thin, args.max_steps) for i in range(args.draws)]
    opts = {k: v for k, v in RUN.items() if k != "progress"}
    res = run_batch(recs, args.runs, mode="sample", start="clip", sample_options=opts, plots=False, report=False,
                    analyses={"sbc": {"L": args.L, "thin": args.thin}}, workers=args.workers,
                    scheduler=args.scheduler, progress=None)
    for r in res.rows:
        if r["status"] == "failed":
            print(f"draw {r['meta']['i']} failed: {r['reason']}", file=sys.stderr)
    print(f"# {res.n_run} draws sampled, {res.n_skipped} already in {args.runs}, {res.n_failed} failed; "
          f"batch table {res.table_csv}")
    return [row_record(r) for r in res.rows if r["status"] != "failed"]


def write_records(path: Path, records: list[dict], seed: int, L: int) -> None:
    """Rewrite ``path`` with ``records`` in place of its lines of this (seed, L), atomically."""
    from bayes_bw._io import write_text_atomic

    keep = [r for r in read_records(path) if (r.get("seed"), r.get("L")) != (seed, L)]
    lines = [json.dumps(r) for r in keep + sorted(records, key=lambda r: r["i"])]
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_records(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if line:
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:  # a line cut by a hard kill
                    continue
    return out


def uniformity(records: list[dict], bins: int, seed: int = 0) -> dict:
    L = records[0]["L"]
    if (L + 1) % bins:
        raise ValueError(f"bins must divide L + 1 = {L + 1}, got bins={bins}")
    rng = np.random.default_rng(seed)
    out = {}
    for k in NAMES:
        r = np.array([rec["ranks"][k] for rec in records])
        counts = np.bincount(r * bins // (L + 1), minlength=bins)
        chi2 = stats.chisquare(counts)
        u = (r + rng.uniform(size=r.size)) / (L + 1)
        ks = stats.kstest(u, "uniform")
        out[k] = {"chi2": float(chi2.statistic), "chi2_p": float(chi2.pvalue),
                  "ks": float(ks.statistic), "ks_p": float(ks.pvalue), "counts": counts.tolist()}
    return out


def plot(records: list[dict], bins: int, png: Path, what: str = "bayes_bw.sample") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    L = records[0]["L"]
    N = len(records)
    fig, axes = plt.subplots(2, len(NAMES), figsize=(2.3 * len(NAMES), 5.0), constrained_layout=True)
    lo, hi = stats.binom.ppf([0.005, 0.995], N, 1 / bins)
    grid = np.linspace(0, 1, 101)[1:-1]
    z_pt = stats.norm.ppf(0.975)
    z_sim = stats.norm.ppf(1 - 0.025 / grid.size)
    half = np.sqrt(grid * (1 - grid) / N)
    for j, k in enumerate(NAMES):
        r = np.array([rec["ranks"][k] for rec in records])
        ax = axes[0, j]
        ax.axhspan(lo, hi, color="0.85", label="99 % band")
        ax.axhline(N / bins, color="0.4", lw=0.8)
        ax.hist(r, bins=np.linspace(0, L + 1, bins + 1), color="C0", edgecolor="white")
        ax.set_title(k)
        ax.set_xlabel("rank")
        u = (r + 0.5) / (L + 1)
        ecdf = np.searchsorted(np.sort(u), grid, side="right") / N
        ax = axes[1, j]
        ax.fill_between(grid, -z_sim * half, z_sim * half, color="0.9", label="95 % simultaneous")
        ax.fill_between(grid, -z_pt * half, z_pt * half, color="0.75", label="95 % pointwise")
        ax.plot(grid, ecdf - grid, color="C1")
        ax.axhline(0, color="0.4", lw=0.8)
        ax.set_xlabel("fractional rank")
    axes[0, 0].set_ylabel("count")
    axes[1, 0].set_ylabel("ECDF - uniform")
    axes[1, 0].legend(fontsize=6, loc="lower left")
    fig.suptitle(f"SBC of {what}: N = {N} prior draws, L = {L} posterior draws")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=100, help="number of prior draws (default 100)")
    p.add_argument("--seed", type=int, default=1, help="master seed (default 1)")
    p.add_argument("--L", type=int, default=99, help="posterior draws per rank (default 99)")
    p.add_argument("--thin", type=int, default=2, help="extra thinning of the kept draws (default 2)")
    p.add_argument("--bins", type=int, default=10, help="bins of the chi-square test (default 10)")
    p.add_argument("--max-steps", type=int, default=2000, help="chain length cap (default 2000)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/sbc.jsonl"))
    p.add_argument("--png", type=Path, default=Path("docs/sbc.png"))
    p.add_argument("--runs", type=Path, default=Path("benchmarks/runs/sbc"),
                   help="batch folder of the draws' run directories (resumable; default benchmarks/runs/sbc)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="local dask workers (default: one per core; 0: in this process, no dask)")
    where.add_argument("--scheduler", help="address or scheduler file of a running dask scheduler")
    p.add_argument("--analyse", action="store_true", help="only analyse the existing file")
    args = p.parse_args(argv)
    if args.draws < 1 or args.L < 1 or args.thin < 1:
        print("sbc.py: --draws, --L and --thin must be >= 1", file=sys.stderr)
        return 2
    if (args.L + 1) % args.bins:
        print(f"sbc.py: --bins must divide L + 1 = {args.L + 1}, got {args.bins}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not args.analyse:
        print(f"# {platform.node()} {cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()}", flush=True)
        t_all = time.perf_counter()
        records = run_draws(args)
        write_records(args.out, records, args.seed, args.L)
        print(f"# wall {time.perf_counter() - t_all:.0f} s, load {os.getloadavg()}; wrote {args.out}")
    records = [r for r in read_records(args.out) if r["seed"] == args.seed and r["L"] == args.L]
    records = [r for r in records if r["i"] < args.draws]
    if not records:
        print("sbc.py: no draws to analyse", file=sys.stderr)
        return 2
    res = uniformity(records, args.bins)
    print(f"N = {len(records)} draws, L = {args.L}, thin = {args.thin}, bins = {args.bins}")
    print(f"{'param':6s} {'chi2':>7s} {'p(chi2)':>8s} {'KS':>6s} {'p(KS)':>7s}  counts")
    for k in NAMES:
        u = res[k]
        print(f"{k:6s} {u['chi2']:7.2f} {u['chi2_p']:8.3f} {u['ks']:6.3f} {u['ks_p']:7.3f}  {u['counts']}")
    ess = np.array([r["ess_bulk_min"] for r in records])
    print(f"min bulk ESS per draw: median {np.median(ess):.0f}, min {ess.min():.0f}; "
          f"relaxed rule met {sum(r['converged'] for r in records)}/{len(records)}; "
          f"resampled (fewer than L kept draws) {sum(r['resampled'] for r in records)}; "
          f"started from the prior {sum(r['start'] == 'prior' for r in records)}, "
          f"from a clipped estimate {sum(r.get('start_clipped', False) for r in records)}")
    plot(records, args.bins, args.png)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

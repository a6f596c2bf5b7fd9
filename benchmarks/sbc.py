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

Each finished draw is appended to a JSON-lines file at once (``--out``), so a
stopped run loses at most the draw in progress, and a rerun with the same
arguments continues where it stopped (draws already in the file are
skipped). ``--analyse`` only reads the file and writes the plot.

Uniformity is tested per coordinate with a chi-square test on ``--bins``
equal bins of the rank (L + 1 must be a multiple of the number of bins) and
a Kolmogorov--Smirnov test of the randomised ranks ``(rank + U) / (L + 1)``,
U ~ Uniform(0, 1) with a fixed seed, against Uniform(0, 1). The plot shows
the rank histograms with the 99 % band of a bin count under uniformity and
the ECDF difference ``F_hat(u) - u`` with 95 % pointwise and simultaneous
(Bonferroni over the grid) bands.

Usage::

    python benchmarks/sbc.py --draws 200 --seed 1 --out benchmarks/results/sbc.jsonl \
        --png docs/sbc.png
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

from bayes_bw import harmonic, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.sampler import sample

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


def box_start(data):
    """The two-stage estimate, moved into the box when it lies outside.

    :func:`sample` starts from prior draws when the estimate is outside the
    prior support, which happens here whenever the truth is near a face of
    the box; a 7-D start from the prior needs a long burn-in, so the script
    clips the estimate to just inside the box instead (``start_clipped``).
    """
    est = estimate(data)
    if not est.converged or est.params is None:
        return "prior", False
    p = dict(est.params.to_dict() if hasattr(est.params, "to_dict") else est.params)
    clipped = False
    for k in NAMES[:6]:
        lo, hi = BOX[k]
        pad = 1e-3 * (hi - lo)
        v = min(max(float(p[k]), lo + pad), hi - pad)
        clipped |= v != float(p[k])
        p[k] = v
    return (p if clipped else est), clipped


def one_draw(seed: int, i: int, L: int, thin: int, max_steps: int) -> dict:
    theta = draw_theta(seed, i)
    params = {k: theta[k] for k in NAMES[:6]}
    data = synthetic("present", params, harmonic(1.0, 3.0), noise=theta["eps"],
                     seed=int(np.random.default_rng([seed, i, 1]).integers(2**31)))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        start, clipped = box_start(data)
        res = sample(data, priors=BOX, seed=int(np.random.default_rng([seed, i, 2]).integers(2**31)),
                     max_steps=max_steps, start=start, **RUN)
    wall = time.perf_counter() - t0
    draws = res.draws[:, ::thin, :]  # (walkers, draws, ndim)
    flat = draws.reshape(-1, draws.shape[-1])
    rng = np.random.default_rng([seed, i, 3])
    if flat.shape[0] < L:
        pick = rng.choice(flat.shape[0], L, replace=True)
        short = True
    else:
        pick = rng.choice(flat.shape[0], L, replace=False)
        short = False
    sub = flat[pick]
    truth = np.array([theta[k] for k in NAMES])
    ranks = (sub < truth).sum(axis=0)
    summ = res.summary()
    return {
        "i": i, "seed": seed, "L": L, "thin": thin, "theta": theta,
        "ranks": {k: int(r) for k, r in zip(NAMES, ranks)},
        "n_kept": int(flat.shape[0]), "resampled": short,
        "ess_bulk_min": float(summ["ess_bulk"].min()), "r_hat_max": float(summ["r_hat"].max()),
        "n_steps": int(res.n_steps), "converged": bool(res.converged),
        "start": res.start_source, "start_clipped": clipped, "wall_s": wall,
    }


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


def plot(records: list[dict], bins: int, png: Path) -> None:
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
    fig.suptitle(f"SBC of bayes_bw.sample: N = {N} prior draws, L = {L} posterior draws")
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
    p.add_argument("--analyse", action="store_true", help="only analyse the existing file")
    args = p.parse_args(argv)
    if args.draws < 1 or args.L < 1 or args.thin < 1:
        print("sbc.py: --draws, --L and --thin must be >= 1", file=sys.stderr)
        return 2
    if (args.L + 1) % args.bins:
        print(f"sbc.py: --bins must divide L + 1 = {args.L + 1}, got {args.bins}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    records = [r for r in read_records(args.out) if r["seed"] == args.seed and r["L"] == args.L]
    done = {r["i"] for r in records}
    if not args.analyse:
        print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"load {os.getloadavg()}; {len(done)} draws already in {args.out}", flush=True)
        t_all = time.perf_counter()
        for i in range(args.draws):
            if i in done:
                continue
            rec = one_draw(args.seed, i, args.L, args.thin, args.max_steps)
            with open(args.out, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            records.append(rec)
            print(f"draw {i}: ranks {rec['ranks']} ess_min {rec['ess_bulk_min']:.0f} "
                  f"steps {rec['n_steps']} {rec['wall_s']:.1f} s", flush=True)
        print(f"# wall {time.perf_counter() - t_all:.0f} s, load {os.getloadavg()}")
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

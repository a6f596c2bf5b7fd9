"""Local simulation-based calibration around the paper's Table 6 set, and the fixed-truth coverage beside it.

Why: on records simulated at the Table 6 set (c = 0.0055, m = 0.77,
alpha = 0.9614, beta = 1.1226, gamma = -0.6724, n = 2.8639; periodic input
``harmonic(2.0, 3.0)``, 10 cycles at 200 Hz, 3 % Eq. 15 noise on x and z)
the central 50 % intervals of beta and gamma held the truth in 46 of 120
records each (``tests/test_calibration_table6.py``, seeds 6100-6159, and
``benchmarks/coverage_table6.py``, seeds 7100-7159). A Bayesian interval
need not have its nominal frequentist coverage at one fixed theta; averaged
over the prior it must, whatever the posterior's shape. This script measures
both, so that a shortfall of the sampler (stopping rule, Monte Carlo error of
the interval ends) or of the target (prior, constraints, Jacobian of the
sampling coordinates) is told apart from a property of the exact posterior
at that theta.

Studies (``--study``), every record sampled through
:func:`bayes_bw.batch.run_batch` (in this process, ``--workers 0`` by
default, so that the CPU time is this process's; resumable: a record whose
run directory under ``--runs`` is complete is not sampled again):

``sbc``
    Draw ``i``: theta_i (the six parameters and eps) uniform on :data:`BOX`,
    a box around the Table 6 set about 4-5 posterior sds wide on each side
    (c and m, whose ridge is curved, over [0.001, 0.012] x [0.45, 1.1]); the
    record simulated as in the Table 6 test (the same input, Eq. 15 noise at
    eps_i on x and z); sampled with ``priors=BOX`` (the same box as the
    prior, start at the two-stage estimate moved into the box), the relaxed
    stopping rule of the Table 6 test. Per draw: the SBC rank of the truth
    among L = 99 kept draws (:mod:`bayes_bw.batch.studies`, ``sbc``) and the
    hits of the central and HDI 50 % / 90 % intervals and the posterior CDF
    at the truth (``coverage``). If the sampler draws from the exact
    posterior of this generative model, the ranks are uniform on {0..L} and
    each coverage count is Binomial(N, level).
``sbc-logc``
    Negative control: the same records, sampled with the prior of c
    log-uniform on the same interval instead of uniform -- the error a
    missing Jacobian of the log c coordinate would make (a prior density off
    by 1 / c). At the Table 6 set it moves c's posterior by about
    sd^2 / c = 0.0019^2 / 0.0055 = 0.35 posterior sd; the SBC must see it.
``fixed``
    The Table 6 truth, records of noise seeds ``--seed0 + i`` (sampler seed
    i), default priors, as in the test; ``--rule relaxed`` (the test's: n_tau
    30, bulk ESS >= 300, at most 3000 steps) or ``--rule full`` (the
    sampler's default: n_tau 50, ESS >= 1000, R-hat <= 1.01, at most 20000
    steps). Per record the same ``coverage`` analysis (central and HDI hits,
    posterior CDF at the truth, standardised error).

One JSON line per draw is written to ``benchmarks/results/sbc_table6_draws.jsonl``
(lines of the same study, seed, rule and ``--tag`` replaced), one summary line per run
appended to ``benchmarks/results/sbc_table6.jsonl`` (machine, load before and
after, commit, CPU seconds of this process, the counts with their binomial
bands and p-values, the SBC uniformity tests).

Usage::

    nice -n 10 python benchmarks/sbc_table6.py --study sbc --draws 200
    nice -n 10 python benchmarks/sbc_table6.py --study sbc-logc --draws 100
    nice -n 10 python benchmarks/sbc_table6.py --study fixed --seed0 6100 --reps 60 --rule full
    python benchmarks/sbc_table6.py --study sbc --draws 200 --analyse     # only the summary
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _machine import cpu_model  # benchmarks/_machine.py
from scipy import stats

from bayes_bw.batch import run_batch, synthetic_record

HERE = Path(__file__).resolve().parent
NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
LEVELS = (0.5, 0.9)
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
EPS = 0.03
EXCITATION = {"kind": "harmonic", "amplitude": 2.0, "frequency": 3.0}
#: The local prior (uniform on each interval), shared by the simulation and the sampler. Posterior sds
#: at the Table 6 set (records 6100, 6101): c 0.0019, m 0.08-0.10, alpha 0.0035, beta 0.017-0.020,
#: gamma 0.022-0.026, n 0.033-0.036, eps 0.0008.
BOX = {
    "c": (0.001, 0.012),
    "m": (0.45, 1.10),
    "alpha": (0.945, 0.980),
    "beta": (1.05, 1.20),
    "gamma": (-0.77, -0.58),
    "n": (2.72, 3.00),
    "eps": (0.02, 0.04),
}
RULES = {
    "relaxed": dict(n_walkers=32, max_steps=3000, check_every=100, n_tau=30.0, tau_rtol=0.05, max_rhat=None,
                    min_ess=300.0, log_likelihood=False),
    "full": dict(n_walkers=32, max_steps=20000, check_every=100, n_tau=50.0, tau_rtol=0.05, max_rhat=1.01,
                 min_ess=1000.0, log_likelihood=False),
}
ALPHA_FAMILY = 0.01
L_RANK = 99
THIN = 2
DRAWS = HERE / "results" / "sbc_table6_draws.jsonl"
SUMMARY = HERE / "results" / "sbc_table6.jsonl"


def draw_theta(seed: int, i: int) -> dict:
    rng = np.random.default_rng([seed, i, 0])
    return {k: float(rng.uniform(*BOX[k])) for k in NAMES}


def sbc_record(study: str, seed: int, i: int):
    """Draw ``i`` of the local SBC (its theta, noise seed and sampler seed); ``sbc-logc`` differs in the prior only."""
    theta = draw_theta(seed, i)
    priors = {k: list(v) for k, v in BOX.items()}
    if study == "sbc-logc":
        priors["c"] = [BOX["c"][0], BOX["c"][1], "loguniform"]
    return synthetic_record(
        f"{study}_s{seed}_{i:04d}", {k: theta[k] for k in NAMES[:6]}, EXCITATION, noise=theta["eps"],
        seed=int(np.random.default_rng([seed, i, 1]).integers(2**31)),
        options={"priors": priors, "seed": int(np.random.default_rng([seed, i, 2]).integers(2**31))},
        meta={"i": i, "seed": seed, "theta": theta, "rank_seed": [seed, i, 3]})


def fixed_record(seed0: int, i: int, eps: float = EPS):
    """Record ``i`` of the Table 6 test's setting: noise seed ``seed0 + i``, sampler seed ``i`` (noise ``eps``)."""
    return synthetic_record(f"fixed_{seed0 + i}", TABLE6, EXCITATION, noise=eps, seed=seed0 + i,
                            options={"seed": i}, meta={"i": i, "seed": seed0, "theta": {**TABLE6, "eps": eps}})


def row_line(row: dict, study: str, rule: str, tag: str = "") -> dict:
    cov = row["analysis"]["coverage"]
    out = {"study": study, "rule": rule, "tag": tag, "i": row["meta"]["i"], "seed": row["meta"]["seed"],
           "theta": row["meta"]["theta"], "hits": cov["hits"], "hits_hdi": cov["hits_hdi"], "pit": cov["pit"],
           "z": cov["z"], "mean": {k: v["mean"] for k, v in row["params"].items()},
           "sd": {k: v["sd"] for k, v in row["params"].items()}, "ess_bulk_min": row["ess_bulk_min"],
           "r_hat_max": row["r_hat_max"], "n_steps": row["steps"], "converged": row["status"] == "converged",
           "start": row["start"], "wall_s": row["wall_s"]}
    if "sbc" in row["analysis"]:
        sbc = row["analysis"]["sbc"]
        out.update(L=sbc["L"], thin=sbc["thin"], ranks=sbc["ranks"], n_kept=sbc["n_kept"], resampled=sbc["resampled"])
    return out


def read_lines(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a hard kill
                continue
    return out


def key(study: str, seed: int, rule: str, tag: str = "") -> tuple:
    return (study, seed, rule, tag)


def write_lines(path: Path, lines: list[dict], k: tuple) -> None:
    """Rewrite ``path`` with ``lines`` in place of those of key ``k``, atomically."""
    from bayes_bw._io import write_text_atomic

    keep = [r for r in read_lines(path) if key(r["study"], r["seed"], r["rule"], r.get("tag", "")) != k]
    text = [json.dumps(r) for r in keep + sorted(lines, key=lambda r: r["i"])]
    write_text_atomic(path, "\n".join(text) + "\n")


def band(n: int, p: float, a: float) -> tuple[int, int]:
    return int(stats.binom.ppf(a / 2, n, p)), int(stats.binom.isf(a / 2, n, p))


def coverage_cells(lines: list[dict], field: str) -> dict:
    """Counts of one interval kind per (level, coordinate), with the family-wise band and two-sided p-values."""
    n = len(lines)
    a = ALPHA_FAMILY / (len(NAMES) * len(LEVELS))
    out = {}
    for level in LEVELS:
        lo, hi = band(n, level, a)
        counts = {k: int(sum(r[field][f"{level:g}"][k] for r in lines)) for k in NAMES}
        pv = {k: float(stats.binomtest(c, n, level).pvalue) for k, c in counts.items()}
        out[f"{level:g}"] = {"band": [lo, hi], "counts": counts, "p": pv,
                             "inside": {k: bool(lo <= c <= hi) for k, c in counts.items()}}
    return out


def sbc_tests(lines: list[dict], bins: int = 10, seed: int = 0) -> dict:
    """Chi-square on ``bins`` rank bins and KS of the randomised ranks, per coordinate."""
    L = lines[0]["L"]
    rng = np.random.default_rng(seed)
    out = {}
    for k in NAMES:
        r = np.array([x["ranks"][k] for x in lines])
        counts = np.bincount(r * bins // (L + 1), minlength=bins)
        chi2 = stats.chisquare(counts)
        u = (r + rng.uniform(size=r.size)) / (L + 1)
        ks = stats.kstest(u, "uniform")
        out[k] = {"chi2": float(chi2.statistic), "chi2_p": float(chi2.pvalue), "ks": float(ks.statistic),
                  "ks_p": float(ks.pvalue), "mean_u": float(u.mean()), "counts": counts.tolist()}
    return out


def pit_summary(lines: list[dict]) -> dict:
    """Per coordinate: mean posterior CDF at the truth (0.5 +- its standard error under uniformity), the KS
    test of uniformity, the mean and sd of the standardised error (mean - truth) / sd."""
    n = len(lines)
    out = {}
    for k in NAMES:
        u = np.array([x["pit"][k] for x in lines])
        z = np.array([x["z"][k] for x in lines], dtype=float)
        out[k] = {"mean_pit": float(u.mean()), "se_uniform": float(np.sqrt(1 / 12 / n)),
                  "ks_p": float(stats.kstest(u, "uniform").pvalue), "z_mean": float(z.mean()),
                  "z_sd": float(z.std(ddof=1))}
    return out


def summarise(lines: list[dict]) -> dict:
    out = {"n": len(lines), "central": coverage_cells(lines, "hits"), "hdi": coverage_cells(lines, "hits_hdi"),
           "pit": pit_summary(lines)}
    if "ranks" in lines[0]:
        out["sbc"] = sbc_tests(lines)
        out["resampled"] = int(sum(x["resampled"] for x in lines))
    ess = np.array([x["ess_bulk_min"] for x in lines])
    out.update(ess_min_median=float(np.median(ess)), ess_min_min=float(ess.min()),
               converged=int(sum(x["converged"] for x in lines)),
               steps_median=float(np.median([x["n_steps"] for x in lines])),
               clipped_start=int(sum(x["start"] == "clipped estimate" for x in lines)),
               prior_start=int(sum(x["start"] == "prior" for x in lines)))
    return out


def print_summary(s: dict, title: str) -> None:
    print(f"== {title}: N = {s['n']}, family-wise {ALPHA_FAMILY} over 14 cells; relaxed/full rule met "
          f"{s['converged']}/{s['n']}, median steps {s['steps_median']:.0f}, min bulk ESS median "
          f"{s['ess_min_median']:.0f} (min {s['ess_min_min']:.0f}); clipped starts {s['clipped_start']}, "
          f"prior starts {s['prior_start']}")
    for kind in ("central", "hdi"):
        for level, cell in s[kind].items():
            lo, hi = cell["band"]
            print(f"  {kind:7s} {float(level) * 100:3.0f} % band [{lo}, {hi}]: "
                  + " ".join(f"{k}={c}{'' if cell['inside'][k] else '!'}(p={cell['p'][k]:.3f})"
                             for k, c in cell["counts"].items()))
    print("  posterior CDF at the truth (mean; KS p) and z = (mean - truth) / sd (mean, sd):")
    for k, v in s["pit"].items():
        print(f"    {k:6s} PIT {v['mean_pit']:.3f} +- {v['se_uniform']:.3f}  KS p {v['ks_p']:.3f}   "
              f"z {v['z_mean']:+.2f} sd {v['z_sd']:.2f}")
    if "sbc" in s:
        print(f"  SBC ranks (L = 99, 10 bins; resampled {s['resampled']}):")
        for k, v in s["sbc"].items():
            print(f"    {k:6s} chi2 {v['chi2']:6.2f} p {v['chi2_p']:.3f}  KS p {v['ks_p']:.3f}  "
                  f"mean u {v['mean_u']:.3f}  {v['counts']}")


def commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=HERE,
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", choices=["sbc", "sbc-logc", "fixed"], required=True)
    p.add_argument("--draws", "--reps", dest="n", type=int, default=200, help="prior draws or records")
    p.add_argument("--seed", type=int, default=1, help="master seed of the SBC draws (default 1)")
    p.add_argument("--seed0", type=int, default=6100, help="fixed: record i has noise seed SEED0 + i")
    p.add_argument("--rule", choices=list(RULES), default="relaxed")
    p.add_argument("--eps", type=float, default=EPS, help="fixed: the Eq. 15 noise level (default 0.03, the test's)")
    p.add_argument("--workers", type=int, default=0, help="dask workers (default 0: in this process)")
    p.add_argument("--runs", type=Path, default=HERE / "runs" / "sbc_table6")
    p.add_argument("--results", type=Path, default=HERE / "results",
                   help="folder of sbc_table6_draws.jsonl and sbc_table6.jsonl (default benchmarks/results)")
    p.add_argument("--tag", default="", help="label of the sampler version (kept apart in the results and runs)")
    p.add_argument("--analyse", action="store_true", help="only summarise the stored draws")
    args = p.parse_args(argv)
    if args.n < 1:
        print("sbc_table6.py: --draws must be >= 1", file=sys.stderr)
        return 2
    seed = args.seed0 if args.study == "fixed" else args.seed
    rule = args.rule
    study = args.study if args.study != "fixed" or args.eps == EPS else f"fixed-eps{args.eps:g}"
    k = key(study, seed, rule, args.tag)
    draws_path, summary_path = args.results / DRAWS.name, args.results / SUMMARY.name
    args.results.mkdir(parents=True, exist_ok=True)
    if not args.analyse:
        load0 = os.getloadavg()
        t0, c0 = time.perf_counter(), time.process_time()
        print(f"# {platform.node()} {cpu_model()}, {os.cpu_count()} cores, load {load0}, commit {commit()}", flush=True)
        if args.study == "fixed":
            recs = [fixed_record(args.seed0, i, args.eps) for i in range(args.n)]
            analyses = {"coverage": {"levels": list(LEVELS), "hdi": True}}
        else:
            recs = [sbc_record(args.study, args.seed, i) for i in range(args.n)]
            analyses = {"coverage": {"levels": list(LEVELS), "hdi": True}, "sbc": {"L": L_RANK, "thin": THIN}}
        runs = args.runs / f"{study}_{rule}_s{seed}{'_' + args.tag if args.tag else ''}"
        res = run_batch(recs, runs, mode="sample", start="clip" if args.study != "fixed" else "estimate",
                        sample_options=RULES[rule], plots=False, report=False, posterior=False, batch_report=False,
                        analyses=analyses, workers=args.workers, progress=False)
        failed = [r for r in res.rows if r["status"] == "failed"]
        for r in failed:
            print(f"record {r['name']} failed: {r['reason']}", file=sys.stderr)
        lines = [row_line(r, study, rule, args.tag) for r in res.rows if r["status"] != "failed"]
        write_lines(draws_path, lines, k)
        cpu = time.process_time() - c0
        wall = time.perf_counter() - t0
        print(f"# {res.n_run} sampled, {res.n_skipped} already done, {len(failed)} failed; wall {wall:.0f} s, "
              f"CPU of this process {cpu:.0f} s (workers={args.workers}), load {os.getloadavg()}", flush=True)
    lines = [r for r in read_lines(draws_path)
             if key(r["study"], r["seed"], r["rule"], r.get("tag", "")) == k and r["i"] < args.n]
    if not lines:
        print("sbc_table6.py: no draws to summarise", file=sys.stderr)
        return 2
    s = summarise(lines)
    title = f"{study} (seed {seed}, {rule} rule{', ' + args.tag if args.tag else ''})"
    print_summary(s, title)
    if not args.analyse:
        rec = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "study": study, "seed": seed,
               "tag": args.tag, "rule": rule, "run": RULES[rule], "box": BOX if args.study != "fixed" else None,
               "truth": {**TABLE6, "eps": args.eps} if args.study == "fixed" else None,
               "machine": platform.node(), "cpu": cpu_model(),
               "cores": os.cpu_count(), "load_before": load0, "load_after": os.getloadavg(), "commit": commit(),
               "n_sampled": res.n_run, "n_skipped": res.n_skipped, "failed": len(failed), "wall_s": wall,
               "cpu_s": cpu, "workers": args.workers, "summary": s}
        with open(summary_path, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

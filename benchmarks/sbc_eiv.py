"""Simulation-based calibration (SBC, Talts et al. 2018) of the errors-in-variables posterior on a swept sine.

For draw ``i``: theta_i (the six parameters and eps) is drawn from the uniform
prior on the box ``BOX`` of ``benchmarks/sbc.py`` (around the Section 3.4
set: c in [0.02, 0.08], m in [0.4, 0.9], alpha in [0.8, 1.2], beta in
[0.5, 1.0], gamma in [0.05, 0.35], n in [2, 4], eps in [0.01, 0.05]; every
point satisfies alpha > 0 and beta + gamma > 0), a record is simulated on a
swept sine 1--8 Hz over ``DURATION`` = 4 s at 200 Hz (``swept_sine(1, 8, 4)``:
800 samples, amplitude 1 at 1 Hz falling -30 dB/decade, non-periodic) with
Eq. 15 noise at level eps on both x and z, and the posterior is sampled
with ``likelihood="eiv"`` (:mod:`bayes_bw.likelihood.eiv`, the default on
such a record) **with the same box as the prior** (``priors=BOX``). The
kept draws (thinned by tau / 2 by the sampler) are thinned again by
``--thin`` (default 2), ``L`` of them are picked at random, and the rank of
the truth among them (0..L) is recorded per coordinate. If the posterior is
the exact posterior of this generative model, every rank is uniform on
{0, ..., L}.

Why a 4 s sweep: the filter's cost grows linearly with the record (one
cubature prediction and update per sample): an 8 s sweep costs about 33 s of
CPU per posterior on the shared machine (``benchmarks/coverage_eiv.py``), the
4 s sweep about 5 s, which is what lets a hundred-odd draws fit a budget of
about half an hour of CPU. The first two cycles (1-2 Hz), where gamma's
information is, are kept. What SBC tests here beyond coverage: the filter
treats the input as a Gaussian process (a resonator at the local frequency)
and fits its intensity q by maximum marginal likelihood at the start, while
the generating input is the deterministic sweep; and the filter's Gaussian
approximation of the Bouc-Wen state. Both are approximations that SBC would
expose as non-uniform ranks.

Start: as in ``benchmarks/sbc.py`` (``start="clip"`` of
:func:`bayes_bw.batch.run_batch`): the two-stage estimate, moved just inside
the box when it lies outside; from an estimate inside the box the chain starts
around the filter's maximum (its Laplace ball). A draw whose two-stage
estimate does not converge cannot start an errors-in-variables chain and is
reported as failed (left out of the ranks; the count is printed).

Uniformity test (family-wise)
-----------------------------
Per coordinate, a chi-square test of the counts in ``--bins`` = 10 equal bins
of the rank (L + 1 = 100 ranks, 10 per bin; 9 degrees of freedom; the
expected count N / 10 is at least 5 for N >= 50, where the chi-square
approximation holds) and, for reference, a Kolmogorov-Smirnov test of the
randomised ranks ``(rank + U) / (L + 1)``. Under uniformity each chi-square
p-value is (about) Uniform(0, 1), so rejecting a coordinate when its p-value
is below ``ALPHA_FAMILY / 7`` = 0.05 / 7 = 0.0071 (Bonferroni over the seven
coordinates) keeps the probability that a calibrated posterior has any
coordinate rejected at most 5 %, whatever the dependence between the
coordinates. The verdict is printed per coordinate and stored in the summary.

Runs through :func:`bayes_bw.batch.run_batch` (one dask task per draw, a
local cluster of ``--workers`` processes, one numba thread each); every draw
writes its run directory under ``--runs`` when done, so a stopped run loses
only the draws in progress and a rerun with the same arguments continues.
The ranks are written to ``--out`` (JSON lines, one per draw, lines of other
seeds or L kept), the summary (p-values, verdicts, machine, load, commit) to
``--summary`` and the rank histograms and ECDF differences to ``--png``.

Pre-registration and result
---------------------------
With the sweep-law input prior (commit 45c56ae, the present default): seed 3, N = 120 fixed
before the run, ``--out results/sbc_eiv_sweep.jsonl`` (and ``_summary.json``, ``.png``). 118 done
(draws 4 and 16: no two-stage point to fit the filter's q at). Chi-square p = 0.14 (c), 0.069
(m), 0.23 (alpha), 0.35 (beta), 0.80 (gamma), 0.036 (n), 0.034 (eps): none rejected at 0.0071.
eps's KS p is 0.001 (its ECDF outside the simultaneous band: the posterior a little low); m,
beta, n have KS p 0.012-0.029. The run below, with the AM-FM spline prior, is the one this
replaced as the default's evidence.

Today's code (the default moves with the 200-step pilot and the independence
move, the corrected snooker, the input prior chosen by marginal likelihood):
seed 2; N = 120 (``--draws`` default) fixed from the cost of the first 14
draws (about 6 s of CPU each on one worker) before any of their ranks was
looked at. 119 done (draw 92: the two-stage estimate did not converge). Result
(``results/sbc_eiv_summary.json``, ``results/sbc_eiv.png``; commits 514a116 /
3965a2f, same package code; load 3-7): chi-square p = 0.78 (c), 0.00032 (m),
0.44 (alpha), 1.4e-7 (beta), 0.32 (gamma), 0.0053 (n), 0.020 (eps): m, beta
and n rejected at 0.0071 (eps's KS p is 1.7e-4). The truth ranks high in beta,
n and eps (the posterior about 0.5, 0.3 and 0.35 sd below it) and too rarely
at either end in m (its posterior too wide). ``benchmarks/sbc_eiv_moves.py``
shows the same posteriors under the ensemble moves alone on six of the
records, so the sampler is not the cause (``docs/calibration.md`` section 5).

The earlier run (commit a902348: emcee 3.1.6's snooker, no pilot, the phase
resonator; ``results/sbc_eiv_old_sampler_a902348*``): 160 draws had been
planned from the CPU budget; when the machine's load (18-50 from other jobs)
made the wall time the limit, the number was fixed at 60 before any rank had
been looked at (9 draws were done then). N = 60: chi-square p = 0.0012 (c),
0.0070 (m), 0.50 (alpha), 0.95 (beta), 0.091 (gamma), 0.35 (n), 0.0012 (eps):
c, m and eps rejected. 53 of the 60 two-stage estimates lay outside the box
and were clipped into it; 14 of 60 stopped at 3000 steps without meeting the
relaxed rule (1 of 119 in the new run).

Usage (resumable)::

    nice -n 10 python benchmarks/sbc_eiv.py --workers 1
    python benchmarks/sbc_eiv.py --analyse          # tables and plot only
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
from sbc import BOX, NAMES, RUN, draw_theta, plot, read_records, row_record, uniformity, write_records

from bayes_bw._io import write_text_atomic
from bayes_bw.batch import run_batch, synthetic_record

DURATION = 4.0
EXCITATION = {"kind": "swept", "f_start": 1.0, "f_stop": 8.0, "duration": DURATION, "fs": 200.0}
#: Family-wise false-alarm rate of the uniformity verdicts (Bonferroni over the seven coordinates).
ALPHA_FAMILY = 0.05
HERE = Path(__file__).resolve().parent


def draw_record(seed: int, i: int, L: int, thin: int, max_steps: int):
    """Draw ``i`` as a batch record (theta, noise seed and sampler seed as in ``benchmarks/sbc.py``)."""
    theta = draw_theta(seed, i)
    params = {k: theta[k] for k in NAMES[:6]}
    return synthetic_record(
        f"sbceiv_s{seed}_L{L}_t{thin}_{i:04d}", params, EXCITATION,
        noise=theta["eps"], seed=int(np.random.default_rng([seed, i, 1]).integers(2**31)),
        options={"priors": {k: list(v) for k, v in BOX.items()}, "max_steps": max_steps, "likelihood": "eiv",
                 "seed": int(np.random.default_rng([seed, i, 2]).integers(2**31))},
        meta={"i": i, "seed": seed, "theta": theta, "rank_seed": [seed, i, 3]})


def run_draws(args) -> tuple[list[dict], list[dict]]:
    """Sample every draw through the batch runner; ``(records, failed rows)``."""
    recs = [draw_record(args.seed, i, args.L, args.thin, args.max_steps) for i in range(args.draws)]
    opts = {k: v for k, v in RUN.items() if k != "progress"}
    res = run_batch(recs, args.runs, mode="sample", start="clip", sample_options=opts, plots=False, report=False,
                    posterior=False, batch_report=False,
                    analyses={"sbc": {"L": args.L, "thin": args.thin}}, workers=args.workers, progress=None)
    failed = [r for r in res.rows if r["status"] == "failed"]
    for r in failed:
        print(f"draw {r['meta']['i']} failed: {r['reason']}", file=sys.stderr)
    print(f"# {res.n_run} draws sampled, {res.n_skipped} already in {args.runs}, {res.n_failed} failed")
    return [row_record(r) for r in res.rows if r["status"] != "failed"], failed


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=HERE, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=120,
                   help="number of prior draws (default 120, the pre-registered number; 60 in the old run)")
    p.add_argument("--seed", type=int, default=2, help="master seed (default 2)")
    p.add_argument("--L", type=int, default=99, help="posterior draws per rank (default 99)")
    p.add_argument("--thin", type=int, default=2, help="extra thinning of the kept draws (default 2)")
    p.add_argument("--bins", type=int, default=10, help="bins of the chi-square test (default 10)")
    p.add_argument("--max-steps", type=int, default=3000, help="chain length cap (default 3000)")
    p.add_argument("--out", type=Path, default=HERE / "results" / "sbc_eiv.jsonl")
    p.add_argument("--summary", type=Path, default=HERE / "results" / "sbc_eiv_summary.json")
    p.add_argument("--png", type=Path, default=HERE / "results" / "sbc_eiv.png")
    p.add_argument("--runs", type=Path, default=HERE / "runs" / "sbc_eiv",
                   help="batch folder of the draws' run directories (resumable)")
    p.add_argument("--workers", type=int, default=None,
                   help="local dask workers (default: one per core; 0: in this process, no dask)")
    p.add_argument("--analyse", action="store_true", help="only analyse the existing file")
    args = p.parse_args(argv)
    if args.draws < 1 or args.L < 1 or args.thin < 1:
        print("sbc_eiv.py: --draws, --L and --thin must be >= 1", file=sys.stderr)
        return 2
    if (args.L + 1) % args.bins:
        print(f"sbc_eiv.py: --bins must divide L + 1 = {args.L + 1}, got {args.bins}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    run_info = {}
    if not args.analyse:
        load0 = os.getloadavg()
        print(f"# {platform.node()} {cpu_model()}, {os.cpu_count()} cores, load {load0}", flush=True)
        t_all, c_all = time.perf_counter(), time.process_time()
        records, failed = run_draws(args)
        write_records(args.out, records, args.seed, args.L)
        run_info = {"machine": f"{platform.node()} {cpu_model()}, {os.cpu_count()} cores", "commit": git_commit(),
                    "load_start": list(load0), "load_end": list(os.getloadavg()),
                    "wall_s_this_call": time.perf_counter() - t_all, "failed": [r["meta"]["i"] for r in failed],
                    "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        print(f"# wall {run_info['wall_s_this_call']:.0f} s (main process CPU {time.process_time() - c_all:.0f} s), "
              f"load {os.getloadavg()}; wrote {args.out}")
    records = [r for r in read_records(args.out) if r["seed"] == args.seed and r["L"] == args.L
               and r["i"] < args.draws]
    if not records:
        print("sbc_eiv.py: no draws to analyse", file=sys.stderr)
        return 2
    res = uniformity(records, args.bins)
    cut = ALPHA_FAMILY / len(NAMES)
    print(f"N = {len(records)} of {args.draws} draws, L = {args.L}, thin = {args.thin}, bins = {args.bins}; "
          f"a coordinate is rejected at p(chi2) < {ALPHA_FAMILY} / {len(NAMES)} = {cut:.4f}")
    print(f"{'param':6s} {'chi2':>7s} {'p(chi2)':>8s} {'KS':>6s} {'p(KS)':>7s}  verdict   counts")
    for k in NAMES:
        u = res[k]
        u["rejected"] = bool(u["chi2_p"] < cut)
        print(f"{k:6s} {u['chi2']:7.2f} {u['chi2_p']:8.3f} {u['ks']:6.3f} {u['ks_p']:7.3f}  "
              f"{'REJECTED' if u['rejected'] else 'uniform ':8s}  {u['counts']}")
    ess = np.array([r["ess_bulk_min"] for r in records])
    wall = np.array([r["wall_s"] for r in records])
    diag = {"ess_bulk_min_median": float(np.median(ess)), "ess_bulk_min_min": float(ess.min()),
            "relaxed_rule_met": int(sum(r["converged"] for r in records)),
            "resampled": int(sum(r["resampled"] for r in records)),
            "start_clipped": int(sum(r.get("start_clipped", False) for r in records)),
            "starts": {s: sum(r["start"] == s for r in records) for s in sorted({r["start"] for r in records})},
            "wall_s_median": float(np.median(wall)), "wall_s_sum": float(wall.sum())}
    print(f"min bulk ESS per draw: median {diag['ess_bulk_min_median']:.0f}, min {diag['ess_bulk_min_min']:.0f}; "
          f"relaxed rule met {diag['relaxed_rule_met']}/{len(records)}; resampled {diag['resampled']}; "
          f"starts {diag['starts']} (clipped estimate {diag['start_clipped']}); "
          f"sampling wall per draw median {diag['wall_s_median']:.1f} s")
    summary = {"setting": {"excitation": EXCITATION, "box": {k: list(v) for k, v in BOX.items()},
                           "likelihood": "eiv", "run": {k: v for k, v in RUN.items() if k != "progress"},
                           "max_steps": args.max_steps, "seed": args.seed, "L": args.L, "thin": args.thin,
                           "bins": args.bins, "draws_preregistered": args.draws},
               "N": len(records), "alpha_family": ALPHA_FAMILY, "p_cut": cut, "uniformity": res,
               "any_rejected": any(res[k]["rejected"] for k in NAMES), "diagnostics": diag}
    if run_info:
        summary["last_run"] = run_info
    elif args.summary.is_file():
        summary["last_run"] = json.loads(args.summary.read_text()).get("last_run", {})
    write_text_atomic(args.summary, json.dumps(summary, indent=2) + "\n")
    plot(records, args.bins, args.png, what="the errors-in-variables posterior (4 s sweep)")
    print(f"wrote {args.summary}, {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

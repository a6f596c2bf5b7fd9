"""Benchmark: the errors-in-variables filter kernel, old (one row per thread) against new (SIMD blocks of rows).

Run ``python benchmarks/bench_eiv_kernel.py`` (``--help`` for options). Record:
the swept sine of ``benchmarks/bench_eiv.py`` (1--8 Hz over 20 s at 200 Hz,
4000 samples, Section 3.4 truth, 2 % Eq. 15 noise, seed 0), the likelihood
with its defaults (resonator prior, cubature rules) and ``q`` fixed at the
maximum-marginal-likelihood value of that record (252, ``docs/eiv.md``).
Rows: the truth perturbed by 1 % (fixed seed), in batches of ``--batch``.

Prints the machine and load, then one JSON object (also written to ``--out``):

* ``speed``: microseconds per log-likelihood evaluation per parameter set of
  the frozen old kernel (``benchmarks/_eiv_kernels_v1.py``), the new
  ``filter_batch`` and the conditional likelihood
  (:meth:`bayes_bw.likelihood.LogPosterior.log_likelihood`), the three
  alternated in the same process, best of ``--repeats`` per round over
  ``--rounds`` rounds (on a shared machine only the ratios mean something),
  with ``numba`` threads as set by ``NUMBA_NUM_THREADS`` (wall time), then the
  CPU time on one numba thread (``time.process_time``: less disturbed by the
  other jobs of a shared machine); both in batches and one row at a time
  (the optimiser's calls);
* ``agreement``: the largest relative difference between the old and the new
  kernel's log-likelihoods over the rows;
* ``posterior`` (``--posterior``): wall time of :func:`bayes_bw.sampler.sample`
  (conditional) and of :func:`bayes_bw.eiv_posterior.sample_eiv` on the same
  record, same run, started as in ``bench_eiv.py`` (the filter's maximum and
  its Laplace covariance; ``q`` by maximum marginal likelihood), to the same
  stopping rule, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _eiv_kernels_v1 as v1  # noqa: E402
from bench_posterior import machine  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood import LogPosterior  # noqa: E402
from bayes_bw.likelihood import _eiv_kernels as new  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood, laplace  # noqa: E402

Q_SEED0 = 252.0


def kernel_call(kernel, lik):
    """``rows -> log-likelihoods`` through ``kernel`` with the likelihood's inputs."""
    def f(rows):
        th, eps = lik._split(rows)
        qq = np.full(len(th), lik.q)
        with np.errstate(all="ignore"):
            return kernel(lik.model.code, th, eps, qq, lik._F, lik._Q, lik._x, lik._z, lik.dt, lik.mu0, lik.P0,
                          lik.sigma0_x, lik.sigma0, lik._xi_p, lik._w_p, lik._xi_u, lik._w_u, lik.iterations,
                          False)[0]
    return f


def per_eval_us(fun, rows, repeats, clock=time.perf_counter):
    fun(rows)
    best = np.inf
    for _ in range(repeats):
        t0 = clock()
        fun(rows)
        best = min(best, clock() - t0)
    return best / rows.shape[0] * 1e6


def speed(funs, rows, repeats, rounds, clock=time.perf_counter):
    """Best time per row of each function, alternated over ``rounds``."""
    best = {k: np.inf for k in funs}
    for _ in range(rounds):
        for k, f in funs.items():
            best[k] = min(best[k], per_eval_us(f, rows, repeats, clock))
    return best


def git_commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--posterior", action="store_true")
    ap.add_argument("--out", default=None, help="write the JSON object here")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    print(machine(), flush=True)
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 20.0, 200.0), noise=0.02, seed=args.seed)
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    est = estimate(data)
    lp = LogPosterior.from_data(data, excitation=est.excitation, eps_ref=est.sigma)
    lik = EIVLikelihood(data, start=est, q=Q_SEED0)
    rows = truth * (1 + 0.01 * np.random.default_rng(args.seed).standard_normal((args.batch, truth.size)))
    f_old, f_new = kernel_call(v1.filter_batch, lik), kernel_call(new.filter_batch, lik)
    a, b = f_old(rows), f_new(rows)
    out = {"machine": machine(), "record": "swept_sine(1, 8, 20, 200), Section 3.4 truth, 2 % noise",
           "seed": args.seed, "q": lik.q, "batch": args.batch, "threads": numba.get_num_threads(),
           "agreement": {"max_rel_diff": float(np.max(np.abs(b / a - 1))), "finite": bool(np.all(np.isfinite(b)))}}
    out["commit"] = git_commit()
    funs = {"old": f_old, "new": f_new, "conditional": lp.log_likelihood}
    load0 = os.getloadavg()[0]
    us = speed(funs, rows, args.repeats, args.rounds)
    one = speed(funs, rows[:1], args.repeats, args.rounds)
    # CPU time on one numba thread: the kernels' own cost, less disturbed by the other jobs
    nthreads = numba.get_num_threads()
    numba.set_num_threads(1)
    cpu = speed(funs, rows, args.repeats, args.rounds, time.process_time)
    cpu_one = speed(funs, rows[:1], args.repeats, args.rounds, time.process_time)
    numba.set_num_threads(nthreads)
    ratios = lambda t: {"new_vs_old": t["old"] / t["new"], "old_vs_conditional": t["old"] / t["conditional"],  # noqa: E731
                        "new_vs_conditional": t["new"] / t["conditional"]}
    out["speed"] = {
        "wall_us_per_row": us, "wall_ratios": ratios(us), "wall_one_row_us": one, "wall_one_row_ratios": ratios(one),
        "cpu_1thread_us_per_row": cpu, "cpu_1thread_ratios": ratios(cpu), "cpu_1thread_one_row_us": cpu_one,
        "cpu_1thread_one_row_ratios": ratios(cpu_one), "load": [load0, os.getloadavg()[0]],
    }
    print(json.dumps(out), flush=True)
    if args.posterior:
        from bayes_bw.eiv_posterior import sample_eiv
        from bayes_bw.sampler import sample

        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = sample(data, seed=args.seed, start=est, log_likelihood=False, progress=False)
        c_total = time.perf_counter() - t0
        summ = res.summary()
        t0 = time.perf_counter()
        elik = EIVLikelihood(data, start=est)
        m = elik.maximize()
        ecov = laplace(elik.log_likelihood, m["point"])
        setup = time.perf_counter() - t0
        run_e = sample_eiv(elik, start=m["point"], cov=ecov, seed=args.seed)
        out["posterior"] = {
            "cond_wall_s": res.wall_s, "cond_total_s": c_total, "cond_steps": res.n_steps,
            "cond_ess_min": float(summ["ess_bulk"].min()), "cond_rhat_max": float(summ["r_hat"].max()),
            "eiv_q": elik.q, "eiv_setup_s": setup, "eiv_wall_s": run_e.wall_s, "eiv_steps": run_e.n_steps,
            "eiv_ess_min": run_e.ess_bulk, "eiv_rhat_max": run_e.r_hat, "eiv_converged": run_e.converged,
            "eiv_tau": float(np.max(run_e.tau)), "ratio_wall": run_e.wall_s / res.wall_s,
            "load": [load0, os.getloadavg()[0]],
        }
        print(json.dumps(out["posterior"]), flush=True)
    if args.out:
        from bayes_bw._io import write_text_atomic

        write_text_atomic(args.out, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()

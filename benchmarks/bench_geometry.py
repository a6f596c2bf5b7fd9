"""How well the posterior sampler mixes on three parameter sets, in its current sampling coordinates.

For each case the script simulates (or loads) one record, runs the two-stage
estimate (:func:`bayes_bw.estimate.estimate`) and then
:func:`bayes_bw.sampler.sample` started from it, with a fixed seed and the
sampler's default stopping rule (> 50 tau, tau settled to 5 %, R-hat <= 1.01,
bulk ESS >= 1000), and reports per case:

* steps to the stopping rule (or ``max_steps``), converged or not;
* the integrated autocorrelation time of every coordinate (emcee's
  ``integrated_time`` on the kept part of the chain, as the sampler reports it);
* the minimum bulk ESS and maximum R-hat of the kept draws (arviz);
* the wall time of the sampling and of the estimate;
* the geometry of the (c, m) pair: posterior correlation of (c, m) and of
  (log c, m), and the autocorrelation time of the chain in c and in log c
  (emcee's, on the same kept steps).

The cases (all the present model, Eq. 6a-c, 10 cycles at 200 Hz):

``canonical``
    the bundled ``harmonic_3hz_5pct`` record (Section 3.4 truth, x0 = 1, 3 Hz, 5 % Eq. 15 noise);
``table5_3hz``
    the bundled ``table5_3hz`` record (Table 5 3 Hz set, x0 = 2, 2 % noise);
``table6_3hz``
    the Table 6 set on ``harmonic(2.0, 3.0)`` with 3 % Eq. 15 noise on x and z
    (:func:`bayes_bw.synthetic`, data seed :data:`TABLE6_DATA_SEED`).

Every case is appended as one JSON line to ``--out`` (default
``benchmarks/results/geometry.jsonl``) with a ``--label`` (e.g. ``before`` /
``after`` a change of sampling coordinates), the git commit, the machine and the
load average, so that a later run against new coordinates can be compared
with this one. Timings on a shared machine are only comparable as ratios
within one run; steps and tau do not depend on the load.

Only public API is used: the sampler is free to change its internal
coordinates. The chain columns are read by name: ``c`` or ``log_c`` (any of
``log_c``, ``logc``, ``ln_c``) are both mapped back to c.

Usage::

    python benchmarks/bench_geometry.py --label before
    python benchmarks/bench_geometry.py --label after --quick      # max_steps 3000, for a smoke run
    python benchmarks/bench_geometry.py --cases table6_3hz --seed 1
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import emcee
import numpy as np
from _machine import cpu_model  # benchmarks/_machine.py

import bayes_bw
from bayes_bw import harmonic, load_dataset, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.sampler import sample

#: Table 6 of the paper: the present model identified from the swept-sine experiment.
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
TABLE6_DATA_SEED = 6003
TABLE6_NOISE = 0.03
CASES = ("canonical", "table5_3hz", "table6_3hz")
LOG_C_NAMES = ("log_c", "logc", "ln_c")
RESULTS = Path(__file__).resolve().parent / "results" / "geometry.jsonl"


def make_data(case: str):
    """The record of one case (deterministic)."""
    if case == "canonical":
        return load_dataset("harmonic_3hz_5pct")
    if case == "table5_3hz":
        return load_dataset("table5_3hz")
    if case == "table6_3hz":
        return synthetic("present", TABLE6, harmonic(2.0, 3.0), noise=TABLE6_NOISE, seed=TABLE6_DATA_SEED,
                         noise_on="both", name="table6_3hz_3pct")
    raise ValueError(f"unknown case {case!r}; expected one of {', '.join(CASES)}")


def _column(chain: np.ndarray, names, want: str) -> np.ndarray:
    """Chain column of parameter ``want`` in the paper's units (``c`` also from a log-c column)."""
    names = list(names)
    if want in names:
        return chain[..., names.index(want)]
    if want == "c":
        for alias in LOG_C_NAMES:
            if alias in names:
                return np.exp(chain[..., names.index(alias)])
    raise KeyError(f"no column for {want!r} among the sampled coordinates {names}")


def _tau1(x: np.ndarray) -> float:
    """emcee's integrated autocorrelation time of one coordinate, x of shape (steps, walkers)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(emcee.autocorr.integrated_time(x[:, :, None], c=5, tol=0, quiet=True)[0])


def geometry(res) -> dict:
    """Correlation of (c, m) and (log c, m) over the kept draws; tau in c and log c on the kept steps."""
    kept = res.chain[res.burn:]
    c = _column(kept, res.names, "c")
    m = _column(kept, res.names, "m")
    cf, mf = c[:: res.thin].ravel(), m[:: res.thin].ravel()
    return {
        "corr_c_m": float(np.corrcoef(cf, mf)[0, 1]),
        "corr_logc_m": float(np.corrcoef(np.log(cf), mf)[0, 1]),
        "rel_sd_c": float(cf.std() / cf.mean()),
        "tau_c": _tau1(c),
        "tau_logc": _tau1(np.log(c)),
        "tau_m": _tau1(m),
    }


def run_case(case: str, seed: int, max_steps: int) -> dict:
    data = make_data(case)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = estimate(data)
    t_est = time.perf_counter() - t0
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, start=est, seed=seed, max_steps=max_steps, progress=False, log_likelihood=False)
    t_call = time.perf_counter() - t0
    summ = res.summary()
    truth = data.truth["params"] if data.truth else {}
    return {
        "case": case,
        "data": data.name,
        "n_samples": int(data.n_samples),
        "truth": truth,
        "estimate_converged": bool(est.converged),
        "start": res.start_source,
        "seed": seed,
        "max_steps": max_steps,
        "n_steps": int(res.n_steps),
        "converged": bool(res.converged),
        "names": list(res.names),
        "tau": {k: float(v) for k, v in zip(res.names, res.tau)},
        "tau_max": float(np.max(res.tau)),
        "ess_bulk_min": float(summ["ess_bulk"].min()),
        "r_hat_max": float(summ["r_hat"].max()),
        "burn": int(res.burn),
        "thin": int(res.thin),
        "acceptance": float(np.mean(res.acceptance)),
        "posterior_mean": {k: float(v) for k, v in zip(res.names, summ["mean"])},
        "posterior_sd": {k: float(v) for k, v in zip(res.names, summ["sd"])},
        "geometry": geometry(res),
        "wall_sample_s": float(res.wall_s),
        "wall_sample_call_s": t_call,
        "wall_estimate_s": t_est,
        "load_start": load0,
        "load_end": os.getloadavg(),
        "message": res.message,
    }


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=10)
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", default="before", help="tag of this run in the results file (e.g. before, after)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--seed", type=int, default=0, help="sampler seed (start ball and emcee)")
    ap.add_argument("--max-steps", type=int, default=20000)
    ap.add_argument("--quick", action="store_true", help="max_steps 3000 (a smoke run; not for the record)")
    ap.add_argument("--out", type=Path, default=RESULTS, help="JSON-lines file to append to (default %(default)s)")
    ap.add_argument("--no-save", action="store_true", help="print only")
    args = ap.parse_args(argv)
    max_steps = 3000 if args.quick else args.max_steps

    import numba

    common = {
        "label": args.label,
        "quick": bool(args.quick),
        "commit": _git_commit(),
        "bayes_bw": bayes_bw.__version__,
        "machine": cpu_model(),
        "cpus": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(),
        "emcee": emcee.__version__,
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    print(f"bench_geometry [{args.label}] {common['commit']} on {common['machine']}, {common['cpus']} cpus, "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    print(f"{'case':<12}{'steps':>7}{'conv':>6}{'tau max':>9}{'ESS min':>9}{'R-hat':>8}{'wall s':>8}"
          f"{'corr(c,m)':>11}{'corr(lc,m)':>11}{'tau c':>8}{'tau lc':>8}", flush=True)
    for case in args.cases:
        rec = {**common, **run_case(case, args.seed, max_steps)}
        g = rec["geometry"]
        print(f"{case:<12}{rec['n_steps']:>7}{'yes' if rec['converged'] else 'no':>6}{rec['tau_max']:>9.1f}"
              f"{rec['ess_bulk_min']:>9.0f}{rec['r_hat_max']:>8.3f}{rec['wall_sample_s']:>8.1f}"
              f"{g['corr_c_m']:>11.3f}{g['corr_logc_m']:>11.3f}{g['tau_c']:>8.1f}{g['tau_logc']:>8.1f}", flush=True)
        print("    tau: " + ", ".join(f"{k} {v:.1f}" for k, v in rec["tau"].items()), flush=True)
        if not args.no_save:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            with open(args.out, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

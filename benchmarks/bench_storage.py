"""Benchmark: size of ``posterior.nc`` and peak memory of a posterior run.

Run ``python benchmarks/bench_storage.py`` (``--help`` for options). Each case runs
in its own subprocess (so that ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` is the
peak resident memory of that run alone) and reports: samples N, kept draws,
whether the chain converged, ``posterior.nc`` size, whether the pointwise
log-likelihood was stored (float32, zlib-compressed by arviz's netCDF writer),
peak RSS and wall time. Cases: the canonical Section 3.4 record (667 samples)
with the default output (no pointwise log-likelihood) and with
``log_likelihood=True`` (what ``compare`` asks for), and a 4000-sample swept-sine
record (``--sweep-steps`` caps its chain). Limits checked: canonical <= 10 MB,
sweep <= 40 MB, sweep peak RSS <= 600 MB. Results are appended as JSON lines to
``benchmarks/results/bench_storage.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

LIMITS_MB = {"canonical": 10.0, "sweep": 40.0}
RSS_LIMIT_MB = 600.0
HERE = Path(__file__).resolve().parent


def _child(case: str, log_likelihood: bool, max_steps: int, out: str) -> dict:
    import resource
    import time
    import warnings

    from bayes_bw import CANONICAL_TRUTH, harmonic, swept_sine, synthetic
    from bayes_bw.sampler import sample

    if case == "canonical":
        data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=0)
    else:  # 4000 samples: a 1-5 Hz sweep of 20 s at 200 Hz
        data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 5.0, 20.0, fs=200.0), noise=0.05, seed=0)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sample(data, seed=0, progress=False, max_steps=max_steps, log_likelihood=log_likelihood)
    path = res.to_netcdf(Path(out) / "posterior.nc")
    return {"case": case, "n_samples": int(data.n_samples), "log_likelihood": log_likelihood,
            "converged": bool(res.converged), "n_steps": int(res.n_steps), "n_draws": int(res.flat_samples().shape[0]),
            "file_mb": path.stat().st_size / 1e6,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "wall_s": time.perf_counter() - t0}


def run_case(case: str, log_likelihood: bool, max_steps: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        code = (f"import sys, json; sys.path.insert(0, {str(HERE)!r}); import bench_storage as b; "
                f"print(json.dumps(b._child({case!r}, {log_likelihood!r}, {max_steps!r}, {tmp!r})))")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")]))
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep-steps", type=int, default=20000, help="max_steps of the sweep's chain")
    ap.add_argument("--skip-sweep", action="store_true")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from bench_posterior import machine

    print(machine())
    cases = [("canonical", False, 20000), ("canonical", True, 20000)]
    if not args.skip_sweep:
        cases += [("sweep", False, args.sweep_steps), ("sweep", True, args.sweep_steps)]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
    rows = []
    for case, ll, steps in cases:
        r = run_case(case, ll, steps)
        r["machine"] = machine()
        r["commit"] = commit
        r["limit_mb"] = LIMITS_MB[case]
        r["within"] = r["file_mb"] <= LIMITS_MB[case] and (case != "sweep" or r["peak_rss_mb"] <= RSS_LIMIT_MB)
        rows.append(r)
        print(f"{case:9s} N={r['n_samples']:5d} log_likelihood={str(ll):5s} converged={r['converged']!s:5s} "
              f"steps={r['n_steps']:5d} draws={r['n_draws']:6d} posterior.nc {r['file_mb']:7.2f} MB "
              f"(limit {r['limit_mb']:g}) peak RSS {r['peak_rss_mb']:6.0f} MB wall {r['wall_s']:6.1f} s", flush=True)
    with open(HERE / "results" / "bench_storage.jsonl", "a") as fh:
        for r in rows:
            fh.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()

"""Benchmark: 8 posteriors through the batch runner, 2 local dask workers against one process.

Run ``python benchmarks/bench_batch.py`` (``--help`` for options). In one run
it samples the same 8 records (the Section 3.4 truth, x0 = 1, 3 Hz, 200 Hz,
10 cycles, Eq. 15 noise 2 % on x and z, noise seeds 1..8; sampler seed 0;
32 walkers, ``--max-steps`` steps, no plots or reports) twice, each time
into a fresh batch folder:

1. ``workers=0``: one record after another in this process, numba's parallel
   kernel using every core (what a loop over :func:`bayes_bw.sampler.sample`
   does);
2. ``workers=2``: a local dask cluster of two worker processes, one numba
   thread each (the batch default on two cores); the time includes starting
   the cluster.

With ``--repeats R`` the pair is run R times, in alternating order (one
process first, then the workers first, ...), so that a load that drifts
during the run biases neither side. It prints the machine, the load average
around each run, every wall time, the ratio of each pair and of the summed
wall times, the CPU seconds of each run (this process and the workers, which are
its children), and checks that every run gives the same posterior means (the
records and seeds are the same; only the scheduling differs). With ``--json
FILE`` the numbers are written there. Timings on a shared machine move with
its load: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time

import numpy as np
from _machine import cpu_model  # benchmarks/_machine.py

from bayes_bw import CANONICAL_TRUTH, __version__
from bayes_bw._io import write_text_atomic
from bayes_bw.batch import run_batch, synthetic_records


def _cpu() -> float:
    """User + system CPU seconds of this process and its finished children (the local cluster's workers)."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--records", type=int, default=8, help="number of records (default 8)")
    p.add_argument("--max-steps", type=int, default=1000, help="chain length cap (default 1000)")
    p.add_argument("--workers", type=int, default=2, help="local dask workers of the parallel run (default 2)")
    p.add_argument("--repeats", type=int, default=2, help="runs of each configuration, alternating order (default 2)")
    p.add_argument("--json", help="write the result to this JSON file")
    args = p.parse_args(argv)
    recs = synthetic_records("bench", CANONICAL_TRUTH, {"kind": "harmonic", "amplitude": 1.0, "frequency": 3.0},
                             noise=0.02, seeds=range(1, args.records + 1), sample_seeds=[0] * args.records)
    opts = dict(n_walkers=32, max_steps=args.max_steps, check_every=100)
    import numba

    load0 = os.getloadavg()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
          f"Python {platform.python_version()}, bayes_bw {__version__}; numba threads in this process "
          f"{numba.get_num_threads()}; load average {load0[0]:.1f} at start", flush=True)
    runs = []
    configs = (("one process", 0), (f"{args.workers} workers", args.workers))
    with tempfile.TemporaryDirectory() as tmp:
        # warm the compiled kernels' cache so neither run pays the compilation
        run_batch(recs[:1], os.path.join(tmp, "warm"), mode="sample", workers=0, plots=False, report=False,
                  batch_report=False, progress=False, sample_options=dict(opts, max_steps=100))
        for rep in range(args.repeats):
            for label, workers in (configs if rep % 2 == 0 else configs[::-1]):
                load_before = os.getloadavg()[0]
                cpu0 = _cpu()
                t0 = time.perf_counter()
                res = run_batch(recs, os.path.join(tmp, f"r{rep}w{workers}"), mode="sample", workers=workers,
                                plots=False, report=False, batch_report=False, progress=False, sample_options=opts)
                wall = time.perf_counter() - t0
                cpu = _cpu() - cpu0
                assert res.n_failed == 0, [r["reason"] for r in res.rows]
                means = np.array([[r["params"][k]["mean"] for k in r["params"]] for r in res.rows])
                runs.append({"repeat": rep, "label": label, "workers": workers, "wall_s": wall, "cpu_s": cpu,
                             "steps": [r["steps"] for r in res.rows], "task_wall_s": [r["wall_s"] for r in res.rows],
                             "means": means.tolist(), "load_before": load_before, "load_after": os.getloadavg()[0]})
                print(f"  repeat {rep} {label:12s}: {wall:6.1f} s wall, {cpu:6.1f} s CPU for {len(recs)} records "
                      f"(steps {sum(runs[-1]['steps'])}; load average {load_before:.1f} -> "
                      f"{runs[-1]['load_after']:.1f})", flush=True)
    one = [r for r in runs if r["workers"] == 0]
    par = [r for r in runs if r["workers"] != 0]
    same = all(np.allclose(r["means"], runs[0]["means"], rtol=1e-12, atol=0) for r in runs)
    pairs = [a["wall_s"] / b["wall_s"] for a, b in zip(one, par)]
    ratio = sum(r["wall_s"] for r in one) / sum(r["wall_s"] for r in par)
    print(f"  speed-up of {args.workers} workers over one process: {ratio:.2f}x over all repeats "
          f"(per repeat: {', '.join(f'{x:.2f}' for x in pairs)}); same posterior means in every run: {same}")
    if args.json:
        doc = {"benchmark": "bench_batch", "machine": cpu_model(), "cores": os.cpu_count(),
               "platform": f"{platform.system()} {platform.release()}", "python": platform.python_version(),
               "bayes_bw": __version__, "records": len(recs), "max_steps": args.max_steps,
               "load_average_start": load0[0], "speedup": ratio, "speedup_per_repeat": pairs, "same_means": same,
               "note": "shared 2-core machine under load from other jobs (load average in each run); "
                       "compare the ratios, not the wall times", "runs": runs,
               "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
        write_text_atomic(args.json, json.dumps(doc, indent=1) + "\n")
        print(f"  wrote {args.json}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

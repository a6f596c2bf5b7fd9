"""The LFO criterion's Monte Carlo error: one model fitted to one record with several seeds.

The record and options of ``tests/test_compare_eiv.py`` (``swept_sine(1, 5, 4)``
at 100 Hz, Section 3.4 truth, Eq. 15 noise 2 % on x and z, noise seed 3; the
present model under ``likelihood="eiv"``, 400 steps without the R-hat / ESS
rule, LFO refits of 300 steps). For each seed the posterior and the LFO refits
are seeded with it, so any two seeds give two independent Monte Carlo
estimates of the same elpd_LFO: their difference has mean 0, and
``elpd_diff / dse`` (``bayes_bw.lfo.elpd_difference``) shows whether ``dse``
is a fair yardstick for it. Prints elpd per seed and, for every pair,
``elpd_diff``, ``dse`` and their ratio; one JSON line per seed and a summary
line to ``--out``. ``tests/test_compare_eiv.py`` cites the result (the
negative control of the > 4 dse criterion).

Usage: ``nice -n 10 python benchmarks/lfo_same_model.py --seeds 0,1,2,3,4,5``
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.compare import _start_of
from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.lfo import eiv_lfo, elpd_difference
from bayes_bw.sampler import sample

HERE = Path(__file__).resolve().parent
SHORT = {"max_steps": 400, "max_rhat": None, "min_ess": None}
REFIT_STEPS = 300


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2,3,4,5")
    p.add_argument("--out", type=Path, default=HERE / "results" / "lfo_same_model.jsonl")
    args = p.parse_args(argv)
    seeds = [int(v) for v in args.seeds.split(",")]
    if len(seeds) < 2:
        print("lfo_same_model.py: --seeds needs at least two seeds", file=sys.stderr)
        return 2
    t0, c0, load0 = time.perf_counter(), time.process_time(), os.getloadavg()
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 5.0, 4.0, fs=100.0), noise=0.02, seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = estimate(data, model="present")
    lfo, lines = {}, []
    for s in seeds:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            post = sample(data, "present", start=_start_of(est), seed=s, likelihood="eiv", progress=False, **SHORT)
        lfo[s] = eiv_lfo(post, refit_steps=REFIT_STEPS, seed=s)
        lines.append({"seed": s, "elpd": lfo[s].elpd, "se": lfo[s].se, "refits": lfo[s].refits})
        print(f"seed {s}: elpd {lfo[s].elpd:.3f} (se {lfo[s].se:.1f}), refits {lfo[s].refits}", flush=True)
    pairs = []
    for a, b in itertools.combinations(seeds, 2):
        d = elpd_difference(lfo[a], lfo[b])
        pairs.append({"a": a, "b": b, **d, "ratio": d["elpd_diff"] / d["dse"]})
        print(f"{a} - {b}: elpd_diff {d['elpd_diff']:+.3f}, dse {d['dse']:.3f} (tau {d['tau']:.2f}), "
              f"ratio {pairs[-1]['ratio']:+.2f}")
    elpd = np.array([r["elpd"] for r in lines])
    ratios = np.array([q["ratio"] for q in pairs])
    dse = np.array([q["dse"] for q in pairs])
    summary = {"summary": True, "n_seeds": len(seeds), "elpd_sd": float(np.std(elpd, ddof=1)),
               "sd_of_difference": float(np.sqrt(2) * np.std(elpd, ddof=1)), "dse_range": [float(dse.min()),
               float(dse.max())], "ratio_range": [float(ratios.min()), float(ratios.max())],
               "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "load_start": list(load0),
               "load_end": list(os.getloadavg())}
    print(f"elpd sd {summary['elpd_sd']:.3f} (a difference's sd {summary['sd_of_difference']:.3f}); dse "
          f"{dse.min():.3f}-{dse.max():.3f}; elpd_diff / dse {ratios.min():+.2f} to {ratios.max():+.2f}; "
          f"{summary['cpu_s']:.0f} s CPU")
    with open(args.out, "w") as fh:
        for row in lines + pairs + [summary]:
            fh.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

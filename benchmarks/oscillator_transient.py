"""Transient handling of the oscillator posterior on a two-period benchmark record.

The record: two 8192-sample periods of the benchmark's estimation class
simulated from rest (``hysteretic_benchmark.estimation_record(seed,
periods=2)``, noise sd 8e-6 m), so its first period holds the transient the
model's response from rest also has. The posterior under sampled additive
noise with the whole record in the likelihood (``drop_periods=0``) and with
the first period left out (``drop_periods=1``; the response still simulated
from rest), all seven parameters free, fitted and sampled at 5 integration
points per sample: ``sample_oscillator`` with 16 walkers x 1000 steps, the
first 300 dropped (a fixed length, to keep the study under 5 minutes of CPU
on the shared machine; the stopping rule's 50 tau would need about 1800).
Written per run: posterior means and sds, (mean - truth)/sd, 90 % interval
coverage, tau, CPU and wall time. One JSON line per run in
``results/oscillator_transient.jsonl``.

Usage: ``python benchmarks/oscillator_transient.py [--seed 0]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.diagnostics import integrated_time
from bayes_bw.oscillator_fit import fit_oscillator
from bayes_bw.oscillator_posterior import sample_oscillator

OUT = Path(__file__).parent / "results" / "oscillator_transient.jsonl"
R = 5
BURN = 300


def one(rec, fit, drop: int, seed: int) -> dict:
    c0, w0 = time.process_time(), time.perf_counter()
    chain = sample_oscillator(rec, fit, walkers=16, steps=1000, seed=seed, noise="additive", drop_periods=drop)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    d = chain.draws(burn=BURN)
    truth = dict(rec.truth["params"], sigma=rec.truth["noise_sd"])
    out = {"record": rec.name, "drop_periods": drop, "seed": seed, "steps": 1000, "burn": BURN, "walkers": 16,
           "tau": [float(t) for t in integrated_time(chain.chain[BURN:])], "acceptance": chain.acceptance,
           "cpu_s": cpu, "wall_s": wall, "load": os.getloadavg()[0], "params": {}}
    for j, k in enumerate(chain.names):
        m, sd = float(d[:, j].mean()), float(d[:, j].std())
        lo, hi = chain.interval(k, 0.9, burn=BURN)
        out["params"][k] = {"mean": m, "sd": sd, "truth": truth[k], "z": (m - truth[k]) / sd,
                            "in_90": bool(lo <= truth[k] <= hi)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    c0 = time.process_time()
    rec = hb.estimation_record(args.seed, periods=2)
    fit = fit_oscillator(rec, upsample=R)
    setup = time.process_time() - c0
    for drop in (0, 1):
        row = one(rec, fit, drop, args.seed)
        row["setup_cpu_s"] = setup
        row["fit"] = {k: fit.params[k] for k in fit.stderr}
        with OUT.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        print(json.dumps({k: row[k] for k in ("drop_periods", "cpu_s", "wall_s", "load")}),
              {k: (round(v["z"], 2), v["in_90"]) for k, v in row["params"].items()}, flush=True)


if __name__ == "__main__":
    main()

"""Transient handling of the oscillator posterior on two-period benchmark records.

Two records of the benchmark's estimation class (8192-sample periods,
``hysteretic_benchmark.estimation_record``, noise sd 8e-6 m):

* ``from-rest``: two periods simulated from rest (the record's first period
  holds the transient, as the model's response from rest does);
* ``steady``: periods 2--3 of a three-period record from rest, so the record
  starts in the periodic steady state, not at rest.

On each, the posterior under sampled additive noise with the whole record in
the likelihood (``drop_periods=0``) and with the first period left out
(``drop_periods=1``; the response still simulated from rest), all seven
parameters free, fitted at 5 integration points per sample. Written per run:
posterior means and sds, (mean - truth)/sd, HDI coverage, steps, CPU and wall
time. One JSON line per run in ``results/oscillator_transient.jsonl``.

Usage: ``nice -n 10 python benchmarks/oscillator_transient.py [--seed 0]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.force_record import ForceRecord
from bayes_bw.oscillator_fit import fit_oscillator
from bayes_bw.oscillator_posterior import sample_oscillator_posterior

OUT = Path(__file__).parent / "results" / "oscillator_transient.jsonl"
R = 5


def records(seed: int) -> dict[str, ForceRecord]:
    rest = hb.estimation_record(seed, periods=2)
    three = hb.estimation_record(seed, periods=3)
    p = hb.PERIOD
    steady = ForceRecord(t=three.t[:-p], u=three.u[p:], y=three.y[p:], period_samples=p, truth=three.truth,
                         name=f"hysteretic-steady-{seed}")
    return {"from-rest": rest, "steady": steady}


def one(name: str, rec: ForceRecord, fit, drop: int, seed: int) -> dict:
    c0, w0 = time.process_time(), time.perf_counter()
    res = sample_oscillator_posterior(rec, fit, walkers=16, max_steps=4000, seed=seed, noise="additive",
                                      drop_periods=drop, min_ess=400, max_rhat=1.02)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    s = res.summary_dict()
    truth = res.truth_vector()
    out = {"record": name, "drop_periods": drop, "seed": seed, "converged": res.converged, "n_steps": res.n_steps,
           "tau": s["tau"], "cpu_s": cpu, "wall_s": wall, "load": os.getloadavg()[0], "params": {}}
    for k, tv in zip(res.names, truth):
        r = s["params"][k]
        out["params"][k] = {"mean": r["mean"], "sd": r["sd"], "truth": float(tv),
                            "z": (r["mean"] - tv) / r["sd"], "in_hdi": bool(r["hdi_low"] <= tv <= r["hdi_high"])}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for name, rec in records(args.seed).items():
        fit = fit_oscillator(rec, upsample=R)
        for drop in (0, 1):
            row = one(name, rec, fit, drop, args.seed)
            row["fit"] = {k: fit.params[k] for k in fit.stderr}
            with OUT.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(json.dumps({k: row[k] for k in ("record", "drop_periods", "converged", "n_steps", "cpu_s",
                                                   "wall_s")}),
                  {k: round(v["z"], 2) for k, v in row["params"].items()}, flush=True)


if __name__ == "__main__":
    main()

"""Laplace maxima of the errors-in-variables filter under the default input-prior choice (AM-FM resonator).

The (c, m) bias of the 8 s sweep's calibration (docs/eiv.md, "Calibration")
came with a resonator frequency 1.3 % rms off and q 170--290; the AM-FM
resonator (``frequency="amfm"``) follows the fitted amplitude rate and
frequency drift. For each record: :func:`bayes_bw.eiv_posterior.eiv_estimate`
(the default: the two-stage estimate, the input prior of highest marginal
likelihood among :data:`~bayes_bw.likelihood.eiv.PRIOR_CANDIDATES`, Powell's
maximum, Laplace covariance), z = (maximum - truth) / Laplace sd, the gap
log L(max) - log L(truth), the choice and every candidate's marginal
likelihood and q; with ``--also-phase`` the phase resonator's maximum too.
CPU seconds per record. One JSON line per record and setting to
``benchmarks/results/eiv_calib_amfm.jsonl`` (records already there are skipped).

Usage::

    python benchmarks/eiv_calib_amfm.py --duration 8 --seed0 11000 0 1 2
    python benchmarks/eiv_calib_amfm.py --duration 20 --seed0 0 0 1 2 3 4 5
    python benchmarks/eiv_calib_amfm.py --summary
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "eiv_calib_amfm.jsonl"
NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")


def one(i, duration, seed0, also_phase):
    from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
    from bayes_bw.eiv_posterior import eiv_estimate
    from bayes_bw.likelihood.eiv import EIVLikelihood, laplace

    truth = np.array([CANONICAL_TRUTH[k] for k in NAMES[:6]] + [0.02])
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, duration, 200.0), noise=0.02, seed=seed0 + i)
    rows = []
    c0 = time.process_time()
    est = eiv_estimate(data)
    filt = EIVLikelihood(data, start=est.two_stage, q=est.q, sigma0=est.sigma0, sigma0_x=est.sigma0_x,
                         frequency=est.frequency if est.frequency in ("phase", "window", "amfm") else None,
                         input_prior="wiener" if est.frequency == "none" else "auto")
    llt = float(filt.log_likelihood(truth[None])[0])
    sd = np.sqrt(np.diag(est.cov_full)) if est.cov_full is not None else np.full(7, np.nan)
    ch = est.q_info.get("prior_choice") or {}
    rows.append({"i": i, "duration": duration, "seed0": seed0, "filter": "default", "frequency": est.frequency,
                 "q": est.q, "z": ((est.point - truth) / sd).tolist(), "max": est.point.tolist(),
                 "gap": est.log_likelihood - llt, "converged": est.converged, "message": est.message,
                 "candidates": ch.get("candidates"), "cpu": time.process_time() - c0})
    if also_phase:
        c0 = time.process_time()
        lik = EIVLikelihood(data, start=est.two_stage, frequency="phase", sigma0=est.sigma0, sigma0_x=est.sigma0_x)
        m = lik.maximize()
        with np.errstate(all="ignore"):
            sd = np.sqrt(np.diag(laplace(lik.log_likelihood, m["point"])))
        rows.append({"i": i, "duration": duration, "seed0": seed0, "filter": "phase", "frequency": "phase",
                     "q": lik.q, "z": ((m["point"] - truth) / sd).tolist(), "max": m["point"].tolist(),
                     "gap": m["log_likelihood"] - float(lik.log_likelihood(truth[None])[0]),
                     "cpu": time.process_time() - c0})
    return rows


def summary():
    rows = [json.loads(line) for line in open(OUT)] if OUT.exists() else []
    keys = sorted({(r["duration"], r["seed0"], r["filter"]) for r in rows})
    for key in keys:
        sel = [r for r in rows if (r["duration"], r["seed0"], r["filter"]) == key]
        z = np.array([r["z"] for r in sel], dtype=float)
        freq = {}
        for r in sel:
            freq[r["frequency"]] = freq.get(r["frequency"], 0) + 1
        print(f"duration {key[0]} seed0 {key[1]} {key[2]}: R = {len(sel)}, choice {freq}, "
              f"q median {np.median([r['q'] for r in sel]):.3g}, mean gap {np.mean([r['gap'] for r in sel]):.2f}, "
              f"cpu/record {np.mean([r['cpu'] for r in sel]):.1f} s")
        print("   rms z  " + "  ".join(f"{n} {v:.2f}" for n, v in zip(NAMES, np.sqrt(np.nanmean(z**2, axis=0)))))
        print("   mean z " + "  ".join(f"{n} {v:+.2f}" for n, v in zip(NAMES, np.nanmean(z, axis=0))))
        print(f"   m z > 0 on {int(np.sum(z[:, 1] > 0))} of {len(sel)}; non-finite z rows: "
              f"{int(np.sum(~np.all(np.isfinite(z), axis=1)))}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="*", type=int)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--seed0", type=int, default=11000)
    ap.add_argument("--also-phase", action="store_true")
    ap.add_argument("--summary", action="store_true")
    args = ap.parse_args()
    if args.summary:
        summary()
        return
    warnings.simplefilter("ignore")
    done = set()
    if OUT.exists():
        done = {(r["i"], r["duration"], r["seed0"]) for r in map(json.loads, open(OUT))}
    for i in args.records:
        if (i, args.duration, args.seed0) in done:
            continue
        rows = one(i, args.duration, args.seed0, args.also_phase)
        for r in rows:
            r["load"] = os.getloadavg()[0]
            print(json.dumps({k: (np.round(v, 2).tolist() if k == "z" else v) for k, v in r.items()
                              if k not in ("max", "candidates", "message")}), flush=True)
        with open(OUT, "a") as fh:
            fh.write("".join(json.dumps(r) + "\n" for r in rows))


if __name__ == "__main__":
    main()

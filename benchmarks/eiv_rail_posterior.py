"""Posterior of the bundled ``rail_unevenness`` record with the sampler's defaults (``likelihood="auto"``).

Run ``python benchmarks/eiv_rail_posterior.py [--seed 0] [--out FILE]``. ``bayes_bw.sampler.sample`` with
its defaults takes the errors-in-variables filter on this record (non-periodic, noise on x), whose
input prior is chosen by marginal likelihood at the two-stage estimate. Records the choice, the
wall time, steps, tau, min bulk ESS, max R-hat, which 90 % HDIs cover the truth of the sidecar and
``(posterior mean - truth) / sd``; one JSON line to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_eiv import hdi_covers  # noqa: E402

from bayes_bw.datasets import load_dataset  # noqa: E402
from bayes_bw.sampler import sample  # noqa: E402


def one_prior(data, truth, args, load0, t0):
    from bayes_bw.eiv_posterior import sample_eiv
    from bayes_bw.estimate import estimate
    from bayes_bw.likelihood.eiv import EIVLikelihood, laplace

    kw = {"wiener": dict(input_prior="wiener")}.get(args.prior, dict(frequency=args.prior))
    lik = EIVLikelihood(data, start=estimate(data), **kw)
    m = lik.maximize()
    cov = laplace(lik.log_likelihood, m["point"])
    run = sample_eiv(lik, start=m["point"], cov=cov, seed=args.seed)
    flat = run.draws.reshape(-1, run.draws.shape[-1])
    mean, sd = flat.mean(axis=0), flat.std(axis=0)
    out = {"name": args.name, "seed": args.seed, "likelihood": "eiv", "prior": args.prior, "q": lik.q,
           "wall_s": run.wall_s, "total_s": time.perf_counter() - t0, "steps": run.n_steps,
           "ess_bulk_min": run.ess_bulk, "rhat_max": run.r_hat, "converged": run.converged,
           "cover90": hdi_covers(run.draws, truth), "z": ((mean - truth) / sd).tolist(), "mean": mean.tolist(),
           "sd": sd.tolist(), "truth": truth.tolist(), "load": [load0, os.getloadavg()[0]]}
    line = json.dumps(out, default=str)
    print(line, flush=True)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(line + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--name", default="rail_unevenness")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--prior", default="default", choices=["default", "phase", "window", "wiener"],
                    help="default: sample() as is; otherwise sample_eiv with that input prior, started at its "
                         "maximum with its Laplace covariance")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    data = load_dataset(args.name)
    tr = data.provenance["truth"] if "truth" in data.provenance else None
    if tr is None:
        meta = json.loads((Path(__file__).resolve().parent.parent / "bayes_bw" / "datasets"
                           / f"{args.name}.json").read_text())
        tr = meta["truth"]
    truth = np.r_[list(tr["params"].values()), tr["eps"]]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    if args.prior != "default":
        return one_prior(data, truth, args, load0, t0)
    res = sample(data, seed=args.seed, log_likelihood=False, progress=False)
    total = time.perf_counter() - t0
    summ = res.summary()
    lp = res.log_posterior
    filt = getattr(lp, "filter", None)
    out = {"name": args.name, "seed": args.seed, "likelihood": lp.describe().get("name"),
           "prior_choice": filt.describe()["prior_choice"] if filt is not None else None,
           "q": filt.q if filt is not None else None, "wall_s": res.wall_s, "total_s": total,
           "steps": res.n_steps, "ess_bulk_min": float(summ["ess_bulk"].min()),
           "rhat_max": float(summ["r_hat"].max()), "cover90": hdi_covers(res.draws, truth),
           "z": ((summ["mean"].to_numpy() - truth) / summ["sd"].to_numpy()).tolist(),
           "mean": summ["mean"].tolist(), "sd": summ["sd"].tolist(), "truth": truth.tolist(),
           "load": [load0, os.getloadavg()[0]]}
    line = json.dumps(out, default=str)
    print(line, flush=True)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(line + "\n")


if __name__ == "__main__":
    main()

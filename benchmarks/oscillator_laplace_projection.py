"""Where the oscillator posterior's intervals fall, record by record, without sampling: the projection of
each record's noise on the Jacobian at the truth.

For a record y = y(theta0) + e of the Noël--Schoukens benchmark
(:func:`bayes_bw.hysteretic_benchmark.estimation_record`, ``--periods`` periods,
noise sd 8e-6 m), the output-error estimate to first order in e is
``theta0 + (J'J)^-1 J' e`` with J the Jacobian of the simulated y at the truth
(central differences, step 1e-5 relative, the fit's simulation settings:
``fourier``, 20 points per sample). Its z = (estimate - truth) / se, se the
Laplace standard error ``sigma sqrt(diag (J'J)^-1)``, is exactly N(0, 1) for
Gaussian white e. On these records the posterior is that Laplace
approximation (posterior sds 0.90-1.08 of the fit's standard errors,
posterior means 0.05 se rms from the fit, on the 20 records of
``results/oscillator_mcmc_coverage.jsonl``) and the fit is this projection
(to 0.02 se on the same records), so z says whether the record's 90 %
interval will cover: |z| <= 1.645. The script reports z per record and the
counts, for the seeds given; it costs 15 simulations per record.

Run: ``nice -n 10 python benchmarks/oscillator_laplace_projection.py --seeds 1000 ... --periods 1
[-o results/oscillator_laplace_projection.jsonl]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw._io import write_text_atomic
from bayes_bw.models.oscillator import get_oscillator

Z90, Z50 = 1.6448536269514722, 0.6744897501960817
SIM = {"interpolation": "fourier", "upsample": 20, "substeps": 1}


def projection(seed: int, periods: int) -> dict:
    osc = get_oscillator(hb.MODEL)
    names = osc.param_names
    th = np.array([hb.TRUTH[k] for k in names])
    rec = hb.estimation_record(seed, periods=periods)
    h = 1e-5 * np.abs(th)
    rows = np.concatenate([th[None], th + np.diag(h), th - np.diag(h)])
    y = osc.simulate_batch(rows, rec.u, rec.dt, **SIM)
    e = rec.y - y[0]
    k = len(names)
    J = ((y[1:k + 1] - y[k + 1:]) / (2 * h[:, None])).T
    A = np.linalg.inv(J.T @ J)
    se = np.sqrt(np.diag(A)) * hb.NOISE_SD
    z = (A @ (J.T @ e)) / se
    return {"seed": seed, "periods": periods, "z": dict(zip(names, map(float, z))),
            "se": dict(zip(names, map(float, se)))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--periods", type=int, default=1)
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results"
                                                  / "oscillator_laplace_projection.jsonl"))
    args = ap.parse_args(argv)
    t0 = time.process_time()
    rows = [projection(s, args.periods) for s in args.seeds]
    names = list(rows[0]["z"])
    Z = np.array([[r["z"][k] for k in names] for r in rows])
    n = len(rows)
    summary = {"summary": True, "records": n, "periods": args.periods, "seeds": [args.seeds[0], args.seeds[-1]],
               "covered90": dict(zip(names, map(int, np.sum(np.abs(Z) <= Z90, axis=0)))),
               "covered50": dict(zip(names, map(int, np.sum(np.abs(Z) <= Z50, axis=0)))),
               "z_mean": dict(zip(names, map(float, Z.mean(axis=0)))),
               "z_rms": dict(zip(names, map(float, np.sqrt(np.mean(Z * Z, axis=0))))),
               "cpu_s": round(time.process_time() - t0, 1)}
    write_text_atomic(args.output, "\n".join(json.dumps(r) for r in rows + [summary]) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

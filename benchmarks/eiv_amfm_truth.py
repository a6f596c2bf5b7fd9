"""Which part of the resonator's error biases the 8 s sweep: frequency, amplitude rate, or their drift?

Records of ``benchmarks/coverage_eiv.py`` (8 s, 1--8 Hz sweep, 2 %, noise seed
11000 + i). The filter from the two-stage estimate with four input priors built
from the sweep's *exact* law (``f = 1 + 7 t / 8``, amplitude ``f^-1.5``, rate
``r = -1.5 f' / f``) or from the data:

* ``phase``: the resonator at :func:`~bayes_bw.likelihood.eiv.phase_frequency` (the former default);
* ``true_omega``: the resonator at ``2 pi f(t)``;
* ``true_lam0``: the damped resonator at constant-``lam`` coefficients ``a1 = -(r^2 + omega^2)``,
  ``a2 = 2 r`` (amplitude rate, no drift terms);
* ``true_lam``: the AM-FM resonator of the exact ``lam = r + i omega`` and its derivatives
  (:func:`~bayes_bw.likelihood.eiv.amfm_coefficients`);
* ``amfm``: the AM-FM resonator of :func:`~bayes_bw.likelihood.eiv.amfm_fit` of the measured x.

Each with q by maximum marginal likelihood at the start; marginal likelihood
there and at the truth, Powell's maximum, Laplace z and gap. One JSON line per
record and prior to ``benchmarks/results/eiv_amfm_truth.jsonl``.

Usage: ``python benchmarks/eiv_amfm_truth.py 0 1``
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.likelihood.eiv import EIVLikelihood, amfm_coefficients, general_transition, laplace, transition

OUT = Path(__file__).resolve().parent / "results" / "eiv_amfm_truth.jsonl"


def main(argv):
    warnings.simplefilter("ignore")
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    T = 8.0
    for i in map(int, argv):
        data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, T, 200.0), noise=0.02, seed=11000 + i)
        est = estimate(data)
        t = np.asarray(data.t)
        k = 7.0 / T
        f = 1 + k * t
        w, r = 2 * np.pi * f, -1.5 * k / f
        exact = {"rate": r, "omega": w, "drate": 1.5 * k**2 / f**2, "domega": np.full(t.size, 2 * np.pi * k),
                 "ddrate": -3 * k**3 / f**3, "ddomega": np.zeros(t.size)}
        lik = EIVLikelihood(data, start=est, frequency="phase")
        amfm = EIVLikelihood(data, start=est, frequency="amfm")
        variants = {"phase": (lik._F, lik._Q), "true_omega": transition(w, lik.dt),
                    "true_lam0": general_transition(-(r**2 + w**2), 2 * r, lik.dt),
                    "true_lam": general_transition(*amfm_coefficients(exact), lik.dt),
                    "amfm": (amfm._F, amfm._Q)}
        for name, (F, Q) in variants.items():
            c0 = time.process_time()
            lik._F, lik._Q = F, Q
            lik.q, info = lik.fit_q(lik.start)
            llt = float(lik.log_likelihood(truth[None])[0])
            m = lik.maximize()
            with np.errstate(all="ignore"):
                sd = np.sqrt(np.diag(laplace(lik.log_likelihood, m["point"])))
            row = {"i": i, "prior": name, "q": lik.q, "ll_start": info["log_likelihood"], "ll_truth": llt,
                   "z": ((m["point"] - truth) / sd).tolist(), "gap": m["log_likelihood"] - llt,
                   "max": m["point"].tolist(), "cpu": time.process_time() - c0}
            print(json.dumps({k: (np.round(v, 2).tolist() if k == "z" else v) for k, v in row.items()
                              if k != "max"}), flush=True)
            with open(OUT, "a") as fh:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])

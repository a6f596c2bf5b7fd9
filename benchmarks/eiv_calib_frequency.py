"""Does the (c, m) bias of the 8 s sweep's calibration come from the resonator's frequency?

Records of ``benchmarks/coverage_eiv.py`` (8 s sweep, 2 %, noise seeds
11000 + i): the filter's maximum (Powell from the two-stage estimate, q by
maximum marginal likelihood there) and Laplace z of c and m with the phase
frequency (default) and with the sweep's true ``2 pi f(t)``. One JSON line
per record and frequency to ``benchmarks/results/eiv_calib_frequency.jsonl``.

Usage: ``python benchmarks/eiv_calib_frequency.py 0 1 2 3``
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.likelihood.eiv import EIVLikelihood, laplace

OUT = Path(__file__).resolve().parent / "results" / "eiv_calib_frequency.jsonl"


def main(argv):
    warnings.simplefilter("ignore")
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    for i in map(int, argv):
        data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 8.0, 200.0), noise=0.02, seed=11000 + i)
        est = estimate(data)
        t = np.asarray(data.t)
        for name, freq in (("phase", "phase"), ("true", 2 * np.pi * (1 + 7 * t / 8.0))):
            lik = EIVLikelihood(data, start=est, frequency=freq)
            m = lik.maximize()
            sd = np.sqrt(np.diag(laplace(lik.log_likelihood, m["point"])))
            z = (m["point"] - truth) / sd
            row = {"i": i, "frequency": name, "q": lik.q, "z": z.tolist(), "max": m["point"].tolist()}
            print(json.dumps(row), flush=True)
            with open(OUT, "a") as fh:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])

"""Cost per evaluation of the filter with the AM-FM resonator against the phase resonator, one process.

The kernel is the same (only the per-interval ``F`` and ``Q`` differ), so the
ratio should be 1 up to the reversal splits. Record: the 8 s, 1--8 Hz sweep
of ``benchmarks/coverage_eiv.py`` (noise seed 11000); 16 rows per call (a
walker half), rows drawn around the truth; the two filters alternate, 40
calls each, single numba thread; the median process time per call. Also the
setup (``amfm_fit`` and the transitions). One JSON line to stdout.
"""

from __future__ import annotations

import json
import os
import time
import warnings

import numpy as np

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.likelihood.eiv import EIVLikelihood, amfm_coefficients, amfm_fit, general_transition


def main():
    warnings.simplefilter("ignore")
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 8.0, 200.0), noise=0.02, seed=11000)
    start = dict(CANONICAL_TRUTH, eps=0.02)
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    rows = truth * (1 + 0.01 * np.random.default_rng(0).standard_normal((16, 7)))
    liks = {f: EIVLikelihood(data, start=start, frequency=f, q=0.5 if f == "amfm" else 250.0)
            for f in ("phase", "amfm")}
    for lik in liks.values():
        lik.log_likelihood(rows)
    times = {f: [] for f in liks}
    for _ in range(40):
        for f, lik in liks.items():
            c0 = time.process_time()
            lik.log_likelihood(rows)
            times[f].append(time.process_time() - c0)
    c0 = time.process_time()
    for _ in range(5):
        general_transition(*amfm_coefficients(amfm_fit(data.x, 0.005)), 0.005)
    setup = (time.process_time() - c0) / 5
    med = {f: float(np.median(v)) for f, v in times.items()}
    print(json.dumps({"per_call_s": med, "ratio_amfm_to_phase": med["amfm"] / med["phase"],
                      "amfm_setup_s": setup, "load": os.getloadavg()}))


if __name__ == "__main__":
    main()

"""The first- against the second-order low-pass forcing on rail records, as the sampler builds the filter.

Run ``nice -n 10 python benchmarks/eiv_rail_forcing_order.py [noise] [seed0] [reps]`` (defaults 0.01,
16000, 16: the records of ``benchmarks/coverage_eiv.py --excitation rail``). For each record: the floors
of :func:`bayes_bw.sampler.two_stage_and_floor` and the default filter (``forcing="auto"``: the
first-order low-pass on this profile) against ``forcing="lowpass2"`` (q and the corner by maximum
marginal likelihood at the same two-stage estimate), and the nearly linear reference of
``benchmarks/eiv_rail_eps_sources.py`` (the same input and noise seed, ``beta = gamma = 1e-4``: the eps
peak that sampling noise alone gives). Per filter: the marginal likelihood at the start, the
log-likelihood at the truth, the eps peak at the true model parameters and the mean squared normalised
innovations (``eiv_rail_eps_sources.measure``). Then the means over the records and the paired
differences of the eps peak from the linear reference (results kept in
``benchmarks/results/eiv_rail_forcing_order.txt``).
"""

from __future__ import annotations

import math
import re
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eiv_rail_eps_sources import RAIL, measure  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, synthetic  # noqa: E402
from bayes_bw.excitation import rail_unevenness  # noqa: E402
from bayes_bw.likelihood import LogPosterior  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood  # noqa: E402
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL  # noqa: E402
from bayes_bw.sampler import two_stage_and_floor  # noqa: E402


def _peak(line: str) -> float:
    return float(re.search(r"eps peak ([0-9.]+)", line).group(1))


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    noise = float(argv[0]) if argv else 0.01
    seed0 = int(argv[1]) if len(argv) > 1 else 16000
    reps = int(argv[2]) if len(argv) > 2 else 16
    truth = np.r_[list(CANONICAL_TRUTH.values()), noise]
    exc = rail_unevenness(**RAIL)
    lin = dict(alpha=1.0, beta=1e-4, gamma=1e-4, n=2.0)
    warnings.simplefilter("ignore")
    peaks = {"lowpass": [], "lowpass2": [], "linear": []}
    for seed in range(seed0, seed0 + reps):
        data = synthetic("present", CANONICAL_TRUTH, exc, noise=noise, seed=seed)
        lp, _, est, eps_ref = two_stage_and_floor(LogPosterior.from_data(data), data, None)
        floors = dict(sigma0=lp.sigma0, sigma0_x=SIGMA0_NOISE_REL * eps_ref * float(np.sqrt(np.mean(data.x**2))))
        for forcing in ("auto", "lowpass2"):
            lik = EIVLikelihood(data, start=est, forcing=forcing, **floors)
            line = measure(lik, truth)
            peaks[lik.forcing].append(_peak(line))
            print(f"{seed} {lik.forcing:8s} corner {lik.corner / (2 * math.pi):.2f} Hz q {lik.q:.3g} "
                  f"ll(start) {lik.q_info['log_likelihood']:.1f} {line}", flush=True)
        dl = synthetic("bw", lin, exc, noise=noise, seed=seed)
        llin = EIVLikelihood(dl, "bw", start=dict(lin, eps=noise), sigma0=1e-7, sigma0_x=1e-7)
        line = measure(llin, np.r_[list(lin.values()), noise])
        peaks["linear"].append(_peak(line))
        print(f"{seed} linear   {line}", flush=True)
    ref = np.asarray(peaks["linear"])
    for name, v in peaks.items():
        v = np.asarray(v)
        d = v - ref
        print(f"{name}: eps peak {v.mean():.4f} +- {v.std(ddof=1) / np.sqrt(v.size):.4f}; minus the linear "
              f"reference {d.mean():+.4f} +- {d.std(ddof=1) / np.sqrt(v.size):.4f} ({v.size} records)")


if __name__ == "__main__":
    main()

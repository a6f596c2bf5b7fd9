"""The z-update's rule on swept sines: the cubature rule against the closed-form moments (white forcing).

Run ``nice -n 10 python benchmarks/eiv_update_rule_sweep.py [noise] [seed0] [reps] [duration]``
(defaults 0.02, 0, 12, 4: the 4 s sweep of ``tests/test_calibration_eiv.py`` and
``benchmarks/sbc_eiv.py``, Section 3.4 truth, Eq. 15 noise on x and z, noise seeds ``seed0 + i``).
For each record: the sampler's filter and floors (:func:`bayes_bw.sampler.two_stage_and_floor`, the
default's input prior and forcing, q by maximum marginal likelihood at the two-stage estimate), then
with that same prior and q the log-likelihood at the truth and the peak in eps at the true model
parameters (a parabola through 7 points on 0.95--1.05 times the true eps), for
``update_rule="cubature"`` (the default with white forcing) and ``"moments"``. One line per record,
then the mean eps peak of each rule with its standard error (results kept in
``benchmarks/results/eiv_update_rule_sweep.txt``).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.likelihood import LogPosterior
from bayes_bw.likelihood.eiv import EIVLikelihood
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL
from bayes_bw.sampler import two_stage_and_floor

GRID = np.linspace(0.95, 1.05, 7)
RULES = ("cubature", "moments")


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    noise, seed0, reps, duration = (float(argv[0]) if argv else 0.02, int(argv[1]) if len(argv) > 1 else 0,
                                    int(argv[2]) if len(argv) > 2 else 12, float(argv[3]) if len(argv) > 3 else 4.0)
    truth = np.r_[list(CANONICAL_TRUTH.values()), noise]
    exc = swept_sine(1, 8, duration)
    warnings.simplefilter("ignore")
    peaks = {r: [] for r in RULES}
    for i in range(reps):
        data = synthetic("present", CANONICAL_TRUTH, exc, noise=noise, seed=seed0 + i)
        lp, _, est, eps_ref = two_stage_and_floor(LogPosterior.from_data(data), data, None)
        floors = dict(sigma0=lp.sigma0, sigma0_x=SIGMA0_NOISE_REL * eps_ref * float(np.sqrt(np.mean(data.x**2))))
        base = EIVLikelihood(data, start=est, **floors)
        line = [f"{seed0 + i} {base.forcing} {base.frequency}"]
        for rule in RULES:
            lik = EIVLikelihood(data, start=est, update_rule=rule, q=base.q, input_prior=base.input_prior,
                                frequency=base.frequency, forcing=base.forcing, corner=base.corner, **floors)
            rows = np.tile(truth, (GRID.size, 1))
            rows[:, 6] *= GRID
            ll = lik.log_likelihood(rows)
            c = np.polyfit(GRID, ll, 2)
            peaks[rule].append(-c[1] / (2 * c[0]))
            line.append(f"{rule} eps peak {peaks[rule][-1]:.4f} ll(truth) {ll[GRID.size // 2]:.1f}")
        print(*line, flush=True)
    for rule, v in peaks.items():
        v = np.asarray(v)
        print(f"{rule}: eps peak / truth {v.mean():.4f} +- {v.std(ddof=1) / np.sqrt(v.size):.4f} ({v.size} records)")


if __name__ == "__main__":
    main()

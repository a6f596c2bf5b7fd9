"""The filter's maximum on rail records by forcing and z-update rule (why the low-pass forcing takes gh3).

Run ``nice -n 10 python benchmarks/eiv_rail_update_rule.py 0.02 13001,13002,13003``: noise level,
comma-separated noise seeds and, optionally, comma-separated ``forcing:rule`` settings
(default: all of ``SETTINGS``). Records: those of ``benchmarks/coverage_eiv.py --excitation rail`` (the
bundled profile's generator, Section 3.4 truth, Eq. 15 noise on x and z). The filter is the one the
sampler builds (the floors of :func:`bayes_bw.sampler.two_stage_and_floor`, q and the corner by maximum
marginal likelihood at the two-stage estimate) with the forcing and update rule given; for each, the
maximum of its log-likelihood from the truth (:meth:`~bayes_bw.likelihood.eiv.EIVLikelihood.maximize`),
its log-likelihood minus that at the truth (about 3.5 on average for 7 coordinates, if the maximum is
unbiased) and its offset from the truth in %. One line per record and setting on stdout (kept as
``benchmarks/results/eiv_rail_update_rule.txt``).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from bayes_bw import CANONICAL_TRUTH, synthetic
from bayes_bw.excitation import rail_unevenness
from bayes_bw.likelihood import LogPosterior
from bayes_bw.likelihood.eiv import EIVLikelihood
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL
from bayes_bw.sampler import two_stage_and_floor

SETTINGS = (("white", "cubature"), ("white", "gh5"), ("white", "moments"), ("auto", "cubature"), ("auto", "gh3"),
            ("auto", "gh5"), ("auto", "moments"))


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    noise = float(argv[0]) if argv else 0.02
    seeds = [int(s) for s in argv[1].split(",")] if len(argv) > 1 else [13001, 13002, 13003]
    settings = [tuple(s.split(":")) for s in argv[2].split(",")] if len(argv) > 2 else SETTINGS
    truth = np.r_[list(CANONICAL_TRUTH.values()), noise]
    exc = rail_unevenness(duration=20, fs=200, band=(0.5, 10), rms=0.5, slope_db_per_decade=-30, seed=11)
    warnings.simplefilter("ignore")
    for seed in seeds:
        data = synthetic("present", CANONICAL_TRUTH, exc, noise=noise, seed=seed)
        lp, _, est, eps_ref = two_stage_and_floor(LogPosterior.from_data(data), data, None)
        sigma0_x = SIGMA0_NOISE_REL * eps_ref * float(np.sqrt(np.mean(data.x**2)))
        for forcing, rule in settings:
            lik = EIVLikelihood(data, start=est, sigma0=lp.sigma0, sigma0_x=sigma0_x, update_rule=rule,
                                forcing=forcing)
            m = lik.maximize(start=truth)
            gain = m["log_likelihood"] - lik.log_likelihood(truth[None])[0]
            print(f"{seed} {forcing:6s} {rule:8s} sigma0 {lp.sigma0:.3g} eps_ref {eps_ref:.3g} {lik.forcing} "
                  f"q {lik.q:.3g} ll(max)-ll(truth) {gain:.1f}; max-truth rel % "
                  f"{np.round(100 * (m['point'] / truth - 1), 2)}", flush=True)


if __name__ == "__main__":
    main()

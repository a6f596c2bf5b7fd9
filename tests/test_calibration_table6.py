"""Calibration on the paper's Table 6 parameter set: coverage of the truth over replicated records.

The setting: the present model with the Table 6 set (c = 0.0055, m = 0.77,
alpha = 0.9614, beta = 1.1226, gamma = -0.6724, n = 2.8639), a periodic input
``harmonic(2.0, 3.0)`` (x0 = 2, 3 Hz, 10 cycles at 200 Hz, 667 samples) and
3 % Eq. 15 noise on both x and z. This is the case whose (c, m) posterior is a
curved ridge in c, where the sampler used to stop unconverged and the 90 %
intervals of c, m and alpha missed the truth 3-4 times in 8 records; the
sampler now moves in the scale-free coordinates (log c among them). ``R``
records (noise seeds ``SEED0 + i``, sampler seeds i) are each sampled from
the default start (the two-stage estimate), and for every coordinate
(c, m, alpha, beta, gamma, n, eps) we count the central 50 % and 90 %
intervals (posterior quantiles 0.25/0.75 and 0.05/0.95 of the kept draws)
that contain the truth.

Acceptance band
---------------
For calibrated intervals the count of one cell (coordinate x level) is
Binomial(R, p), p = 0.5 or 0.9 (the records are independent). The 7 x 2 = 14
cells share a family-wise false-alarm rate ``ALPHA_FAMILY`` = 0.01:
Bonferroni gives a per-cell two-sided level a = 0.01 / 14 = 7.14e-4 and the
band ``[lo, hi]`` with ``lo = binom.ppf(a / 2, R, p)`` (P(X < lo) < a / 2)
and ``hi = binom.isf(a / 2, R, p)`` (P(X > hi) <= a / 2). At R = 60 this is
[45, 60] for 90 % and [17, 43] for 50 %. Because the counts are discrete the
exact per-cell rates are 2.0e-4 (90 %) and 3.9e-4 (50 %), so a correct
sampler fails this test with probability at most 1 - (1 - 2.0e-4)^7
(1 - 3.9e-4)^7 = 0.42 % (under independence of the cells; Bonferroni's bound,
which holds whatever their dependence, is 0.83 %). :func:`test_band_power`
recomputes these numbers.

Power (one cell, from ``binom.cdf(lo - 1, R, p_true)``): a true 90 %-interval
coverage of 75 % is flagged with probability 0.43, of 70 % with 0.76 and of
60 % with 0.99; a true 50 %-interval coverage of 25 % with 0.68. So the test
catches intervals too narrow by a factor of about 1.5 or more (a 90 %
interval that holds 70 % of the mass is 0.63 times as wide as it should be);
it does not resolve a shortfall of a few per cent
(``benchmarks/coverage_table6.py`` with more records is the finer tool).

Chain length: the relaxed stopping rule
---------------------------------------
The records are sampled with the relaxed rule of ``tests/test_calibration.py``
(``n_tau = 30``, bulk ESS >= 300, no R-hat condition, at most
``MAX_STEPS`` = 3000 steps) instead of the default (50 tau, ESS >= 1000,
R-hat <= 1.01). Measured on this setting (4 records, one numba thread,
the same run): the default rule took 1900-2800 steps and 6.0-7.3 s of CPU per
record, the relaxed rule 800-1000 steps and 1.9-2.4 s. At the default rule the
budget of about 150 s on two cores holds about 40 records in all, which
leaves R = 30 for the main setting (its 90 % band [20, 30] flags a true
coverage of 70 % with probability 0.27 only) and too few for a negative
control. Coverage needs unbiased intervals, not precise ones: with an ESS of
300 an estimated 5 % quantile carries a Monte Carlo error of
sqrt(0.05 * 0.95 / 300) = 0.013 in probability mass, which spreads the
per-record coverage, while the expected coverage moves by O(1 / ESS) only
(for empirical quantiles of n independent draws the expected mass inside is
about 0.9 (n - 1) / (n + 1) = 0.894 at n = 300), far inside the band, whose
lower edge is 45 / 60 = 0.75. Runs that stop at ``MAX_STEPS`` without meeting
the relaxed rule are kept (dropping them would select on the data) and counted
in the printed table.

Negative control
----------------
``R_NEG`` = 30 of the same records are sampled again with the noise level
fixed at a third of its true value (``eps = EPS / 3``). The likelihood is
then nine times too sharp and the intervals about a third as wide, so the
expected 90 % coverage is about P(|Z| < 1.645 / 3) = 0.42 (less narrowing
near the zero crossings of z, where the variance floor holds, keeps it
somewhat higher). The control's band (6 parameters x 2 levels, a =
0.01 / 12, R = 30) starts at 20 at 90 %; a cell at a true coverage of 0.42
falls below it with probability 0.995, so asserting that *every* parameter's
90 % count falls below its band fails a working test with probability at
most 6 x 0.005 = 3 %. (A third rather than the half used on the canonical
case: at half, the per-cell power at R = 30 is only 0.75.)

Measured
--------
With the corrected DE snooker move (:class:`bayes_bw._run.DESnookerMove`),
on these 60 records every cell is inside its band: at 50 % c 27, m 28,
alpha 25, beta 19, gamma 18, n 28, eps 32 of 60 ([17, 43]); at 90 % 53, 54,
53, 50, 50, 50, 57 ([45, 60]). All 60 met the relaxed rule (median 1000
steps; smallest bulk ESS per record: median 989, lowest 479). The
standardised error (mean - truth) / sd has an sd of 1.07-1.14 over the 60
records for the six model parameters (0.91 for eps; 1.17-1.25 and 0.99
before the correction). Beta and gamma at 50 % are still on the low side
(P(X <= 19) = 0.003 and P(X <= 18) = 0.001 for Binomial(60, 0.5), not
corrected for their having been singled out on these records); the chain
itself is now exact to its Monte Carlo error on the records checked against
importance sampling (below); on the records of seeds 7100-7159 they are 36
and 36 of 60 (every cell inside: 50 % 30-41, 90 % 51-56), 55 and 54 of 120
pooled. The negative control gave 4-13 of 30 at 90 % and 2-6 at 50 %,
every parameter flagged at 90 %.

Why the 50 % cells of beta and gamma used to be low
---------------------------------------------------
Before the correction of the DE snooker move (:class:`bayes_bw._run.DESnookerMove`,
20 % of the default moves) these records gave 15 and 16 of 60 for beta and
gamma at 50 %, below the band, and 46 of 120 each pooled with seeds
7100-7159. Told apart by ``benchmarks/sbc_table6.py`` and
``benchmarks/posterior_vs_importance.py`` (results in ``benchmarks/results/``):

* not the stopping rule or the Monte Carlo error of the interval ends: the
  same 60 records at the default rule (n_tau 50, ESS >= 1000, R-hat <= 1.01;
  median 2200 steps, smallest bulk ESS 1486) gave 16 (beta) and 17
  (gamma) of 60 at 50 %, and HDIs instead of central intervals 18 and 16;
* not the non-Gaussian shape of the posterior (a property of the exact
  posterior at this truth): at eps = 1 % on the same noise realisations
  the standardised errors (mean - truth) / sd correlate with those at 3 %
  with r = 0.995-0.998 (36 records): the posterior is in its linear regime,
  where a flat-prior credible interval is a confidence interval. Their sd
  over the 60 records was 1.17-1.25 for the six model parameters (0.99 for
  eps): intervals about 20 % too narrow on these records;
* the chain's spread itself: against an importance sampler of the same
  density (records 6100-6103, importance ESS 17,000-18,000 of 40,000) the
  kept draws' sds were 0.87-0.94 of the exact ones for every coordinate;
  on a correlated 7-d Gaussian the default mixture gave variances 0.82 of
  the true ones. The move (as in emcee 3.1.6) scaled its
  line by 1 / sqrt(|s - z|) and took half the Jacobian factor, so it did not
  keep the target invariant. With the corrected move the sd ratios are
  0.95-1.03 on records 6100-6106 (0.87-0.94 with the old one on
  6100-6103; the Monte Carlo error of a chain's sd at ESS 2000 is about
  2 %) and the Gaussian's variances 0.99 (``tests/test_sampler.py``).

A local simulation-based calibration with the old move (125 draws from a
box of about 4-5 posterior sds around the Table 6 set, ``sbc_table6.py
--study sbc``) had every cell inside its band and rank chi-square p-values
0.06-0.95; pooled over the seven coordinates its 50 % and 90 % intervals
held the truth in 0.456 and 0.875 of the cases, what intervals 9 % too
narrow give (2 Phi(0.674 / 1.09) - 1 = 0.46, 2 Phi(1.645 / 1.09) - 1 = 0.87),
but per cell at N = 125 such a shortfall is not resolved. The band of this
test flags a 50 % coverage of 0.41 (intervals 0.8 times as wide) with
probability 0.015 per cell only (``binom.cdf(16, 60, 0.41)``); the
importance-sampling comparison is the sharper check of the chain's spread.
With the corrected move the same 125 draws pool to 0.501 and 0.899 (every
cell inside, rank chi-square p 0.026-0.98).

Cost
----
One batch of R + R_NEG = 90 records (:func:`bayes_bw.batch.run_batch`, one
local dask worker per core, one numba thread each, only each record's
summary kept); ``BAYES_BW_CALIBRATION_WORKERS`` and
``BAYES_BW_CALIBRATION_DIR`` act as in ``tests/test_calibration.py``.
Measured per record: 1.9-2.4 s of CPU for the relaxed-rule chain alone
(:func:`bayes_bw.sampler.sample`, 4 records), 3.4 s in the batch (303 s of
CPU for the 90, estimate, coverage and worker overhead included), both at a
load average of 7-20 from other jobs, which inflates CPU time; with the
corrected snooker move 306 s of CPU for the 90 (285 s user, 21 s system, 4
local workers; 22 min wall at a load average of 29-53). On two idle cores
that is about 150 s of wall time (90 x 3.4 s / 2) plus the cluster's start;
idle, it has not been measured (docs/calibration.md, section 4).
"""

import os

import _coverage
import numpy as np
import pytest
from _coverage import band, collect
from scipy.stats import binom, norm

from bayes_bw.batch import run_batch, synthetic_records

pytestmark = pytest.mark.calibration

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
LEVELS = _coverage.LEVELS
#: Paper Table 6 (present model).
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
#: x0 = 2, 3 Hz (10 cycles at 200 Hz, the default of a harmonic excitation).
EXCITATION = {"kind": "harmonic", "amplitude": 2.0, "frequency": 3.0}
#: Eq. 15 noise level (on x and z).
EPS = 0.03
#: Records of the main setting and of the negative control.
R = 60
R_NEG = 30
#: Family-wise false-alarm rate of one setting (Bonferroni over its cells).
ALPHA_FAMILY = 0.01
#: Record seeds are SEED0 + i (those of ``benchmarks/coverage_table6.py``); sampler seeds are i.
SEED0 = 6100
MAX_STEPS = _coverage.RELAXED_RUN["max_steps"]
#: Relaxed stopping rule (see the module notes).
RUN = dict(_coverage.RELAXED_RUN)  # a copy per module


def alpha_cell(n_cells: int) -> float:
    return ALPHA_FAMILY / n_cells


def outside_band(hits: np.ndarray) -> np.ndarray:
    """Int (ndim, levels): -1 below its band, +1 above, 0 inside."""
    return _coverage.outside_band(hits, ALPHA_FAMILY)


def coverage_table(hits: np.ndarray, names, title: str) -> str:
    return _coverage.coverage_table(hits, names, title, ALPHA_FAMILY)


@pytest.fixture(scope="module")
def replicates(tmp_path_factory):
    """Both settings in one batch; ``"table6"`` and ``"eps_third"`` -> ``(hits, info)``."""
    out = os.environ.get("BAYES_BW_CALIBRATION_DIR") or tmp_path_factory.mktemp("calibration_table6")
    workers = os.environ.get("BAYES_BW_CALIBRATION_WORKERS")
    groups = {
        "table6": synthetic_records("table6_3hz", TABLE6, EXCITATION, noise=EPS, seeds=range(SEED0, SEED0 + R)),
        "eps_third": synthetic_records("table6_3hz_eps_third", TABLE6, EXCITATION, noise=EPS,
                                       seeds=range(SEED0, SEED0 + R_NEG), options={"eps": EPS / 3}),
    }
    res = run_batch([rec for recs in groups.values() for rec in recs], out, mode="sample", sample_options=RUN,
                    workers=None if workers is None else int(workers), plots=False, report=False, posterior=False,
                    batch_report=False, progress=False, analyses={"coverage": {"levels": list(LEVELS)}})
    rows = {r["name"]: r for r in res.rows}
    return {key: collect([rows[rec.name] for rec in recs], NAMES if key == "table6" else NAMES[:6])
            for key, recs in groups.items()}


def test_band_power():
    """The bands, false-alarm rates and power statements of the module docstring."""
    a = alpha_cell(14)
    lo90, hi90 = band(R, 0.9, a)
    lo50, hi50 = band(R, 0.5, a)
    assert (lo90, hi90) == (45, 60) and (lo50, hi50) == (17, 43)
    p90 = binom.cdf(lo90 - 1, R, 0.9) + binom.sf(hi90, R, 0.9)
    p50 = binom.cdf(lo50 - 1, R, 0.5) + binom.sf(hi50, R, 0.5)
    assert p90 <= a and p50 <= a
    np.testing.assert_allclose([p90, p50], [2.0e-4, 3.9e-4], rtol=0.03)
    np.testing.assert_allclose(1 - (1 - p90) ** 7 * (1 - p50) ** 7, 0.0042, atol=0.0001)
    assert 7 * (p90 + p50) <= ALPHA_FAMILY
    for p_true, power in ((0.75, 0.43), (0.70, 0.76), (0.60, 0.99)):
        np.testing.assert_allclose(binom.cdf(lo90 - 1, R, p_true), power, atol=0.006)
    np.testing.assert_allclose(binom.cdf(lo50 - 1, R, 0.25) + binom.sf(hi50, R, 0.25), 0.68, atol=0.006)
    # At the default stopping rule only R = 30 fits the budget: 90 % band [20, 30], power 0.27 at 70 %.
    lo30, _ = band(30, 0.9, a)
    assert lo30 == 20
    np.testing.assert_allclose(binom.cdf(lo30 - 1, 30, 0.70), 0.27, atol=0.006)
    # The negative control: intervals a third as wide, band of 6 x 2 cells at R_NEG.
    q_neg = 2 * norm.cdf(norm.ppf(0.95) / 3) - 1
    np.testing.assert_allclose(q_neg, 0.42, atol=0.005)
    lo_neg, _ = band(R_NEG, 0.9, alpha_cell(12))
    assert lo_neg == 20
    assert 6 * binom.sf(lo_neg - 1, R_NEG, q_neg) <= 0.03
    # At half the noise level the control would be flagged per cell with probability 0.75 only.
    q_half = 2 * norm.cdf(norm.ppf(0.95) / 2) - 1
    np.testing.assert_allclose(binom.cdf(lo_neg - 1, R_NEG, q_half), 0.75, atol=0.006)


def test_coverage_table6(replicates):
    """Central 50 % / 90 % intervals on the Table 6 set contain the truth at the nominal rate (binomial band).

    Every one of the 14 cells must lie in its band (module notes: before the DE snooker move was
    corrected the 50 % cells of beta and gamma were below it on these records, 15 and 16 of 60).
    """
    hits, info = replicates["table6"]
    print()
    print(coverage_table(hits, info["names"], "Table 6, 3 Hz, x0 = 2, 3 %"))
    print(f"  min bulk ESS: median {np.median(info['ess_min']):.0f}, min {info['ess_min'].min():.0f}; "
          f"relaxed rule met in {int(info['converged'].sum())}/{R}; sampling wall {info['wall_s'].sum():.0f} s")
    out = outside_band(hits)
    cells = [f"{info['names'][i]}@{int(LEVELS[j] * 100)}%" for i, j in zip(*np.nonzero(out))]
    assert not cells, f"coverage outside the binomial band for {cells}\n" + coverage_table(
        hits, info["names"], "Table 6")


def test_negative_control_eps_third_is_flagged(replicates):
    """Fixing eps at a third of its true value must show as under-coverage of every parameter at 90 %."""
    hits, info = replicates["eps_third"]
    print()
    print(coverage_table(hits, info["names"], "Table 6, eps fixed at eps_true / 3"))
    out = outside_band(hits)
    j90 = LEVELS.index(0.9)
    missed = [n for n, o in zip(info["names"], out[:, j90]) if o != -1]
    assert not missed, f"90 % under-coverage not flagged for {missed}\n" + coverage_table(
        hits, info["names"], "eps_true / 3")

"""Calibration of the errors-in-variables posterior on a short swept sine with noise on x and z.

The setting: the present model with the Section 3.4 truth (``CANONICAL_TRUTH``),
a swept sine 1--8 Hz over ``DURATION`` = 4 s at 200 Hz (``swept_sine(1, 8, 4)``:
800 samples, amplitude 1 at 1 Hz falling -30 dB/decade, a non-periodic record
whose input model is a smoothing spline) and Eq. 15 noise ``EPS`` = 2 % on x
and z. ``R`` records (noise seeds ``SEED0 + i``, sampler seed i) are each
sampled twice from the sampler's default start: with ``likelihood="eiv"`` (the
filter of ``docs/eiv.md``, the default on such a record) and with
``likelihood="conditional"`` (the negative control: the input model built from
the noisy x taken as exact). For every coordinate (c, m, alpha, beta, gamma,
n, eps) we count the central 50 % and 90 % intervals (posterior quantiles
0.25/0.75 and 0.05/0.95 of the kept draws) that contain the truth, and store
``z = (posterior mean - truth) / posterior sd``. This is the CI-sized version
of ``benchmarks/coverage_eiv.py`` (40 records of an 8 s sweep, about 33 s of
CPU per errors-in-variables posterior, results in
``benchmarks/results/coverage_eiv.jsonl`` and ``docs/eiv.md``,
"Calibration"); the 4 s sweep keeps the first two cycles at 1-2 Hz, where
gamma's information is, and halves the filter's cost per step.

The test (the acceptance criteria of the errors-in-variables calibration)
-------------------------------------------------------------------------
1. **Counts in a family-wise binomial band**, as in
   ``tests/test_calibration_table6.py``. For calibrated intervals one cell's
   count (coordinate x level) is Binomial(R, p), p = 0.5 or 0.9 (the records
   are independent). The 7 x 2 = 14 cells of one likelihood share a
   family-wise false-alarm rate ``ALPHA_FAMILY`` = 0.01: Bonferroni gives the
   per-cell two-sided level a = 0.01 / 14 = 7.14e-4 and the band
   ``[lo, hi]``, ``lo = binom.ppf(a / 2, R, p)``, ``hi = binom.isf(a / 2, R, p)``.
   At R = 40: [28, 40] at 90 % and [10, 30] at 50 %. Power of one cell: a
   true 90 %-interval coverage of 70 % is flagged with probability 0.42, of
   60 % with 0.87.
2. **rms z <= 1.3 per coordinate** (``RMS_Z_MAX``). For an unbiased posterior
   whose sd is the sampling sd, z is about standard normal and R rms z^2 is
   about chi2_R: P(rms z > 1.3) = P(chi2_40 > 67.6) = 0.41 % per coordinate
   at R = 40, at most 2.9 % over the seven coordinates (Bonferroni), so a
   correct posterior fails the whole test (1 and 2) with probability at most
   1 % + 2.9 % = 3.9 %. The threshold is the acceptance criterion's, not
   tuned to the number of coordinates. The rms-z test catches a bias the
   counts miss: a mean z of 0.9 (rms z 1.35 at unit spread) moves the 90 %
   coverage only from 0.90 to 0.77, which the 90 % band [28, 40] flags with
   probability 0.12.
:func:`test_band_and_false_alarm_rates` recomputes these numbers.

Asserted coordinates
--------------------
All seven (``ASSERTED``; ``PRINTED`` is empty). Measured on the R = 40
records of this test with the default input prior of 94ea16a (the
resonator of the parametric sweep law, ``frequency="sweep"``), the
corrected snooker and the pilot's moves (band [28, 40] at 90 %, [10, 30]
at 50 %)::

                  c      m  alpha   beta  gamma      n    eps
    90 % count   38     37     35     35     34     36     34
    50 % count   21     25     21     16     15     20     17
    rms z      0.92   0.87   1.10   1.14   1.20   0.97   1.11
    mean z    -0.27  +0.20  -0.10  -0.44  +0.12  -0.28  -0.43

History. With the AM-FM spline's law as input prior (knots every 3 cycles;
de4afd9) beta failed here (rms z 1.43, mean z -1.12, 90 % count 31) and was
printed, not asserted: the spline's modulation law is not exact on this
fast sweep, and the one-step Newton estimate from the truth over 16 of these
records put beta at mean z -1.28 and n at -0.89 with it, -0.11 and -0.11 with
the generator's exact law and with the fitted sweep law
(``benchmarks/eiv_sweep_law.py``, docs/eiv.md). With the phase resonator
before it c, m, beta and gamma all failed (rms z 1.34, 1.37, 1.40, 1.88).
The bands were not widened for any coordinate.

Can the test fail? Run once with the noise level misspecified (the first 10
records sampled with ``OPTIONS["eiv"] = {"likelihood": "eiv", "eps": EPS / 2}``,
eps fixed at half its true value instead of sampled;
family-wise band of R = 10, [5, 10] at 90 %): the assertion fails, alpha rms
z 1.91, n rms z 1.98 and n 4 of 10 at 90 % (c, m, beta, gamma: rms z
2.1-2.8); ``benchmarks/calibration_eiv_misspecified.py`` repeats it.

Negative control
----------------
The first ``R_NEG`` = 20 of the same records are sampled again with the
conditional likelihood, which must fail the same test in every asserted
coordinate (``CONTROL_FLAGGED`` = ``ASSERTED``: a count outside its band --
at R = 20 [12, 20] at 90 % and [3, 17] at 50 % -- or rms z above 1.3). Its
input model's velocity error biases the posterior by many sd (single
records of this sweep: z of beta -21 to -25, of n -18 to -37, of eps +16 to
+33), so a coordinate whose |z| exceeds 1.3 on every record fails the rms-z
criterion with certainty and the assertion does not rest on chance. Measured
on the 20 records: every coordinate flagged, 90 % counts 0-1 of 20 except
gamma 7, rms z 3.9 (alpha), 20.7 (n), 23.9 (eps), 2.3-19.5 for the others.
Twenty records suffice for that and keep the CI cost down (see "Cost").

Chain length: the relaxed stopping rule
---------------------------------------
As in ``tests/test_calibration_table6.py`` (whose docstring gives the
argument): ``n_tau`` 30, bulk ESS >= 300, no R-hat condition, at most
``MAX_STEPS`` = 3000 steps. Coverage needs unbiased intervals, not precise
ones; the expected mass inside an empirical 90 % interval of 300 effective
draws is 0.894, far inside the band. Runs that stop at ``MAX_STEPS`` are
kept (dropping them would select on the data) and counted in the printed
table.

Run diagnostics
---------------
With the default moves and the sweep-law prior of 94ea16a: errors-in-variables
40 of 40 met the relaxed rule (min bulk ESS median 4864, min 2885; 203 s of
sampling wall for the 40, one worker, load 2-3); conditional 17 of 20 (min
bulk ESS median 2973, min 132; 49 s). With the AM-FM spline prior (de4afd9):
40 of 40 (median 5099, min 2740; 219 s).
Before, with the ensemble moves: 37 of 40 (700-3000 steps, median 1100; min
bulk ESS median 1067, min 131) and 12 of 20 (1000-3000 steps, median 1950).

Cost
----
One batch of R + R_NEG = 60 posteriors (:func:`bayes_bw.batch.run_batch`, one
local dask worker per core, one numba thread each, only each record's
summary kept); ``BAYES_BW_CALIBRATION_WORKERS`` and
``BAYES_BW_CALIBRATION_DIR`` act as in ``tests/test_calibration.py``.
Measured: 610 s of CPU for the 60 posteriors (two runs of the batch, the
second resuming the first; both with their numba cache loads and cluster
starts), at a load average of 20-50 from other jobs, which inflates CPU time;
single records at load 3-5 (one numba thread): 4.9-5.1 s of CPU per
errors-in-variables posterior (filter set-up, q fit and maximum included),
1.3-6.3 s per conditional one, about 20 s of numba compilation once. On
two idle cores that is about 40 x 5 s + 20 x 3.5 s = 270 s of CPU, 2.3 min
of wall time plus compilation and the cluster's start; idle, it has not
been measured.
"""

import os

import _coverage
import numpy as np
import pytest
from _coverage import band, collect
from scipy.stats import binom, chi2, norm

from bayes_bw import CANONICAL_TRUTH
from bayes_bw.batch import run_batch, synthetic_records

pytestmark = pytest.mark.calibration

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
LEVELS = _coverage.LEVELS
#: Eq. 15 noise level (on x and z).
EPS = 0.02
DURATION = 4.0
EXCITATION = {"kind": "swept", "f_start": 1.0, "f_stop": 8.0, "duration": DURATION, "fs": 200.0}
#: Records of the errors-in-variables posterior, and the first R_NEG of them sampled again for the control.
R = 40
R_NEG = 20
#: Family-wise false-alarm rate of the counts of one likelihood (Bonferroni over its 14 cells).
ALPHA_FAMILY = 0.01
RMS_Z_MAX = 1.3
#: Record seeds are SEED0 + i (other than those of benchmarks/coverage_eiv.py); sampler seeds are i.
SEED0 = 12000
MAX_STEPS = _coverage.RELAXED_RUN["max_steps"]
#: Relaxed stopping rule (see the module notes).
RUN = dict(_coverage.RELAXED_RUN)  # a copy per module
ASSERTED = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
PRINTED = ()
#: The control must be flagged in every asserted coordinate.
CONTROL_FLAGGED = ASSERTED
#: Options of each likelihood's records (the errors-in-variables posterior's are what a misspecification
#: check replaces, e.g. ``{"likelihood": "eiv", "eps": EPS / 2}``).
OPTIONS = {"eiv": {"likelihood": "eiv"}, "conditional": {"likelihood": "conditional"}}


def records(key: str):
    n_rep = R if key == "eiv" else R_NEG
    return synthetic_records(f"eiv_sweep4_{key}", CANONICAL_TRUTH, EXCITATION, noise=EPS,
                             seeds=range(SEED0, SEED0 + n_rep), options=OPTIONS[key])


def rms_z(rows, names) -> np.ndarray:
    """rms over the records of (posterior mean - truth) / posterior sd, per coordinate."""
    z = np.array([[r["analysis"]["coverage"]["z"][k] for k in names] for r in rows], dtype=float)
    return np.sqrt(np.mean(z**2, axis=0))


def flags(hits: np.ndarray, rmsz: np.ndarray, names) -> dict:
    """``name -> reasons`` for every coordinate the test flags (a count outside its band, rms z too large)."""
    out = _coverage.outside_band(hits, ALPHA_FAMILY)
    n_rep = hits.shape[0]
    a = ALPHA_FAMILY / (len(names) * len(LEVELS))
    res = {}
    for i, k in enumerate(names):
        why = []
        for j, level in enumerate(LEVELS):
            if out[i, j]:
                why.append(f"{int(level * 100)} %: {hits[:, i, j].sum()} outside {list(band(n_rep, level, a))}")
        if rmsz[i] > RMS_Z_MAX:
            why.append(f"rms z {rmsz[i]:.2f} > {RMS_Z_MAX}")
        if why:
            res[k] = why
    return res


def table(hits, rmsz, info, title: str) -> str:
    lines = [_coverage.coverage_table(hits, info["names"], title, ALPHA_FAMILY),
             "  rms z: " + " ".join(f"{k}={v:.2f}" for k, v in zip(info["names"], rmsz)),
             f"  relaxed rule met in {int(info['converged'].sum())}/{len(info['converged'])}; min bulk ESS median "
             f"{np.median(info['ess_min']):.0f}, min {info['ess_min'].min():.0f}; sampling wall "
             f"{info['wall_s'].sum():.0f} s"]
    return "\n".join(lines)


def assert_calibrated(hits, rmsz, info, title: str) -> None:
    """The test of the module notes on the coordinates of ASSERTED present in ``info["names"]``; PRINTED printed."""
    print()
    print(table(hits, rmsz, info, title))
    found = flags(hits, rmsz, info["names"])
    print(f"  flagged, not asserted: { {k: v for k, v in found.items() if k in PRINTED} }")
    bad = {k: v for k, v in found.items() if k in ASSERTED}
    assert not bad, f"errors-in-variables posterior not calibrated: {bad}\n" + table(hits, rmsz, info, title)


@pytest.fixture(scope="module")
def replicates(tmp_path_factory):
    """Both likelihoods in one batch; ``"eiv"`` and ``"conditional"`` -> ``(hits, rms_z, info)``."""
    out = os.environ.get("BAYES_BW_CALIBRATION_DIR") or tmp_path_factory.mktemp("calibration_eiv")
    workers = os.environ.get("BAYES_BW_CALIBRATION_WORKERS")
    groups = {key: records(key) for key in OPTIONS}
    recs = [rec for group in groups.values() for rec in group]
    res = run_batch(recs, out, mode="sample", sample_options=RUN,
                    workers=None if workers is None else int(workers), plots=False, report=False, posterior=False,
                    batch_report=False, progress=False, analyses={"coverage": {"levels": list(LEVELS)}})
    rows = {r["name"]: r for r in res.rows}
    out = {}
    for key, group in groups.items():
        rs = [rows[rec.name] for rec in group]
        hits, info = collect(rs, NAMES)
        out[key] = (hits, rms_z(rs, NAMES), info)
    return out


def test_band_and_false_alarm_rates():
    """The bands, false-alarm rates and power statements of the module docstring."""
    a = ALPHA_FAMILY / 14
    lo90, hi90 = band(R, 0.9, a)
    lo50, hi50 = band(R, 0.5, a)
    assert (lo90, hi90) == (28, 40) and (lo50, hi50) == (10, 30)
    assert binom.cdf(lo90 - 1, R, 0.9) + binom.sf(hi90, R, 0.9) <= a
    assert binom.cdf(lo50 - 1, R, 0.5) + binom.sf(hi50, R, 0.5) <= a
    np.testing.assert_allclose([binom.cdf(lo90 - 1, R, 0.7), binom.cdf(lo90 - 1, R, 0.6)], [0.42, 0.87], atol=0.006)
    p_rms = chi2.sf(R * RMS_Z_MAX**2, R)
    np.testing.assert_allclose(p_rms, 0.0041, atol=0.0001)
    assert len(ASSERTED) * p_rms <= 0.029  # the rms part of the 3.9 % of the module notes
    assert set(ASSERTED) | set(PRINTED) == set(NAMES) and not set(ASSERTED) & set(PRINTED)
    assert set(CONTROL_FLAGGED) <= set(ASSERTED)
    assert band(R_NEG, 0.9, a) == (12, 20) and band(R_NEG, 0.5, a) == (3, 17)
    # a bias of 0.9 sd at unit spread: rms z 1.35, 90 % coverage P(|Z + 0.9| < 1.645) = 0.77, flagged w.p. 0.12
    p_bias = norm.cdf(norm.ppf(0.95) - 0.9) - norm.cdf(-norm.ppf(0.95) - 0.9)
    np.testing.assert_allclose([np.hypot(1, 0.9), p_bias], [1.35, 0.77], atol=0.005)
    np.testing.assert_allclose(binom.cdf(lo90 - 1, R, p_bias), 0.12, atol=0.005)


def test_eiv_posterior_is_calibrated_on_a_short_sweep(replicates):
    """Counts inside the band and rms z <= 1.3 for every coordinate of ASSERTED; PRINTED printed (module notes)."""
    assert_calibrated(*replicates["eiv"], f"EIV, swept sine 1-8 Hz over {DURATION:g} s, {EPS:.0%}")


def test_negative_control_conditional_likelihood_is_flagged(replicates):
    """The conditional likelihood on the same records must fail the same test in every coordinate of CONTROL_FLAGGED."""
    hits, rmsz, info = replicates["conditional"]
    print()
    print(table(hits, rmsz, info, f"conditional (control), swept sine 1-8 Hz over {DURATION:g} s, {EPS:.0%}"))
    found = flags(hits, rmsz, NAMES)
    print(f"  flagged: {found}")
    missed = [k for k in CONTROL_FLAGGED if k not in found]
    assert not missed, f"the negative control is not flagged in {missed}\n" + table(hits, rmsz, info, "conditional")

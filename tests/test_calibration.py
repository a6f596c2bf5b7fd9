"""Calibration of the posterior: coverage of the true values over replicated synthetic records.

For each setting, ``R`` records are simulated from a fixed truth with Eq. 15
noise on both x and z (seeds ``SEED0 + i``), each is sampled with
:func:`bayes_bw.sampler.sample` from its default start (the two-stage
estimate), and for every coordinate (c, m, alpha, beta, gamma, n, eps) we count
how many of the central 50 % and 90 % credible intervals (posterior quantiles
0.25/0.75 and 0.05/0.95 of the kept draws) contain the truth.

Acceptance band
---------------
If the intervals are calibrated, the count of one cell (coordinate x level)
is Binomial(R, p) with p = 0.5 or 0.9 (replicates are independent). Each
setting tests 7 x 2 = 14 cells; with a family-wise false-alarm rate
``ALPHA_FAMILY`` = 0.02 per setting, Bonferroni gives a per-cell two-sided
level a = 0.02 / 14 = 1.43e-3, and the band is ``[lo, hi]`` with
``lo = binom.ppf(a / 2, R, p)`` (so P(X < lo) < a / 2) and
``hi = binom.isf(a / 2, R, p)`` (P(X > hi) <= a / 2), computed in
:func:`band`. At R = 60 this is [46, 60] for 90 % and [18, 42] for 50 %.

What R = 60 can detect (one cell, at that band): a true 90 %-interval
coverage of 75 % is flagged with probability 0.55, of 70 % with 0.84, of
60 % with 0.995; a true 50 %-interval coverage of 25 % with 0.78. (Values from
``binom.cdf(lo - 1, R, p_true)``; :func:`test_band_power` recomputes them.)
So these tests catch gross miscalibration -- intervals too narrow by a
factor of about 1.5 or more, as in the negative control -- not a few
percent of shortfall; the ``benchmarks/coverage_vs_noise.py`` and
``benchmarks/sbc.py`` scripts are the finer tools.

Chain length and Monte Carlo error of the endpoints
---------------------------------------------------
The sampler's stopping rule is relaxed to ``n_tau = 30``, ``min_ess = 300``,
no R-hat condition, ``max_steps = 1500`` (about 900 steps of 32 walkers at
tau ~ 27 on the canonical case). With an effective sample size of 300, an
estimated 5 % quantile carries a Monte Carlo error in probability mass of
sqrt(0.05 * 0.95 / 300) = 0.013, so the mass inside one replicate's 90 %
interval is 0.90 +/- 0.018; this spreads the per-replicate coverage but
shifts its expectation only by O(1 / ESS) (for empirical quantiles of n
independent draws the expected mass is about 0.9 (n - 1) / (n + 1), i.e.
0.894 at n = 300), well inside the band, which at R = 60 reaches down to
46 / 60 = 0.77. Runs that stop at ``max_steps`` without meeting the
relaxed rule are kept (dropping them would select on the data) and counted
in the printed table.

Negative control
----------------
The canonical records are sampled again with the noise level fixed at half
its true value (``eps=EPS / 2``): the likelihood is then too sharp and the
intervals about half as wide, so the expected 90 % coverage is about
P(|Z| < 1.645 / 2) = 0.59 and the 50 % coverage 0.26. The test asserts that
the band flags it (for every parameter at the 90 % level).

Measured cost (2 cores): see ``docs/calibration.md``. The three runs of R
are one batch of 180 records (:func:`bayes_bw.batch.run_batch`, one local
dask worker per core, one numba thread each, keeping only each record's
summary, not its posterior.nc); the coverage of each record is
computed in its task (:mod:`bayes_bw.batch.studies`: posterior quantiles
0.25/0.75 and 0.05/0.95 of the kept draws, as above).
"""

import os
import tempfile

import _coverage
import numpy as np
import pytest
from _coverage import band, collect
from scipy.stats import binom, norm

from bayes_bw import CANONICAL_TRUTH
from bayes_bw.batch import run_batch, synthetic_records

pytestmark = pytest.mark.calibration

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
LEVELS = _coverage.LEVELS
#: Replicates per setting.
R = 60
#: Family-wise false-alarm rate of one setting (14 cells, Bonferroni).
ALPHA_FAMILY = 0.02
#: Noise level of Eq. 15 (on x and z).
EPS = 0.02
#: Record seeds are SEED0 + i; sampler seeds are i.
SEED0 = 5000
#: Relaxed stopping rule (see the module notes).
RUN = dict(n_walkers=32, max_steps=1500, check_every=100, n_tau=30.0, tau_rtol=0.05,
           max_rhat=None, min_ess=300.0, progress=False, log_likelihood=False)

#: Paper Table 5, present model, 3 Hz (experimental identification).
TABLE5_3HZ = dict(c=0.0240, m=0.7973, alpha=0.8300, beta=0.1265, gamma=-0.0352, n=5.1540)

SETTINGS = {
    # Section 3.4 truth, x0 = 1, 3 Hz, 200 Hz sampling, 10 cycles.
    "canonical": (CANONICAL_TRUTH, (1.0, 3.0)),
    # Table 5 at 3 Hz; x0 = 2 so that the loop reaches its slip plateau.
    "table5_3hz": (TABLE5_3HZ, (2.0, 3.0)),
}


def alpha_cell(n_cells: int) -> float:
    return ALPHA_FAMILY / n_cells


def outside_band(hits: np.ndarray) -> np.ndarray:
    """Int (ndim, levels): -1 below its band, +1 above, 0 inside."""
    return _coverage.outside_band(hits, ALPHA_FAMILY)


def coverage_table(hits: np.ndarray, names, title: str) -> str:
    return _coverage.coverage_table(hits, names, title, ALPHA_FAMILY)


def replicate_records(setting: str, n_rep: int, eps_fixed: float | None = None, eps: float = EPS,
                      seed0: int = SEED0) -> list:
    """The ``n_rep`` replicated records of ``setting`` as batch records (record seed ``seed0 + i``, sampler seed i)."""
    truth, (amp, freq) = SETTINGS[setting]
    tag = setting if eps_fixed is None else f"{setting}_eps_fixed"
    return synthetic_records(tag, truth, {"kind": "harmonic", "amplitude": amp, "frequency": freq}, noise=eps,
                             seeds=range(seed0, seed0 + n_rep), options={} if eps_fixed is None else {"eps": eps_fixed})


def run_replicates(setting: str, n_rep: int, eps_fixed: float | None = None, eps: float = EPS,
                   seed0: int = SEED0, run_opts=None, out=None, workers: int | None = None):
    """Sample ``n_rep`` replicated records of ``setting`` through the batch runner; see :func:`collect`.

    ``out`` is the batch folder (default: a new temporary one); a folder of an
    earlier run is resumed.
    """
    opts = dict(RUN)
    opts.update(run_opts or {})
    opts.pop("progress")
    names = NAMES if eps_fixed is None else NAMES[:6]
    res = run_batch(replicate_records(setting, n_rep, eps_fixed, eps, seed0), out or tempfile.mkdtemp(),
                    mode="sample", workers=workers, sample_options=opts, plots=False, report=False, posterior=False,
                    batch_report=False, progress=False, analyses={"coverage": {"levels": list(LEVELS)}})
    return collect(res.rows, names)


#: The three runs of R records: (setting, eps_fixed).
RUNS = (("canonical", None), ("table5_3hz", None), ("canonical", EPS / 2))


@pytest.fixture(scope="module")
def replicates(tmp_path_factory):
    """All 3 R records in one batch (one local cluster, one worker per core); ``(setting, eps_fixed) -> (hits, info)``.

    ``BAYES_BW_CALIBRATION_DIR`` names a batch folder to keep (and resume) instead of a temporary one;
    ``BAYES_BW_CALIBRATION_WORKERS`` sets the number of local workers (0: the records one after another in
    this process, without dask).
    """
    out = os.environ.get("BAYES_BW_CALIBRATION_DIR") or tmp_path_factory.mktemp("calibration")
    workers = os.environ.get("BAYES_BW_CALIBRATION_WORKERS")
    groups = {key: replicate_records(key[0], R, key[1]) for key in RUNS}
    opts = {k: v for k, v in RUN.items() if k != "progress"}
    res = run_batch([rec for recs in groups.values() for rec in recs], out, mode="sample", sample_options=opts,
                    workers=None if workers is None else int(workers),
                    plots=False, report=False, posterior=False, batch_report=False, progress=False,
                    analyses={"coverage": {"levels": list(LEVELS)}})
    rows = {r["name"]: r for r in res.rows}
    return {key: collect([rows[rec.name] for rec in recs], NAMES if key[1] is None else NAMES[:6])
            for key, recs in groups.items()}


def test_band_power():
    """The band and the power statements of the module docstring."""
    a = alpha_cell(14)
    assert band(R, 0.9, a) == (46, 60)
    assert band(R, 0.5, a) == (18, 42)
    lo90, _ = band(R, 0.9, a)
    lo50, _ = band(R, 0.5, a)
    # P(X < lo) for a calibrated cell is below a / 2 (the band's definition).
    assert binom.cdf(lo90 - 1, R, 0.9) <= a / 2
    assert binom.cdf(lo50 - 1, R, 0.5) <= a / 2
    np.testing.assert_allclose(binom.cdf(lo90 - 1, R, 0.75), 0.55, atol=0.005)
    np.testing.assert_allclose(binom.cdf(lo90 - 1, R, 0.70), 0.84, atol=0.005)
    np.testing.assert_allclose(binom.cdf(lo90 - 1, R, 0.60), 0.995, atol=0.005)
    np.testing.assert_allclose(binom.cdf(lo50 - 1, R, 0.25), 0.78, atol=0.005)
    # The negative control's expected coverages (intervals half as wide).
    assert 2 * norm.cdf(norm.ppf(0.95) / 2) - 1 < 0.6
    assert binom.cdf(lo90 - 1, R, 2 * norm.cdf(norm.ppf(0.95) / 2) - 1) > 0.99


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_coverage(setting, replicates):
    """Central 50 % / 90 % intervals contain the truth at the nominal rate (binomial band)."""
    hits, info = replicates[(setting, None)]
    print()
    print(coverage_table(hits, info["names"], setting))
    print(f"  min bulk ESS: median {np.median(info['ess_min']):.0f}, min {info['ess_min'].min():.0f}; "
          f"relaxed rule met in {int(info['converged'].sum())}/{R}; "
          f"wall {info['wall_s'].sum():.0f} s")
    out = outside_band(hits)
    bad = [f"{info['names'][i]}@{int(LEVELS[j] * 100)}%" for i, j in zip(*np.nonzero(out))]
    assert not bad, f"coverage outside the binomial band for {bad}\n" + coverage_table(hits, info["names"], setting)


def test_negative_control_half_eps_is_flagged(replicates):
    """Fixing eps at half its true value must be detected as miscalibrated."""
    hits, info = replicates[("canonical", EPS / 2)]
    print()
    print(coverage_table(hits, info["names"], "canonical, eps fixed at eps_true / 2"))
    print(f"  wall {info['wall_s'].sum():.0f} s")
    out = outside_band(hits)
    assert out.any(), "the negative control was not flagged"
    j90 = LEVELS.index(0.9)
    assert out[:, j90].all(), (f"90 % coverage not flagged for "
                               f"{[n for n, o in zip(info['names'], out[:, j90]) if not o]}")
    # Under-coverage, not over-coverage.
    n_rep = hits.shape[0]
    lo, _ = band(n_rep, 0.9, alpha_cell(len(info["names"]) * len(LEVELS)))
    assert np.all(hits[:, :, j90].sum(axis=0) < lo)

"""The oscillator posterior's noise models (fixed, additive, mixed, eq15) and the transient drop.

Records as in tests/test_oscillator_run.py: periods of a 512-sample multisine
of the benchmark's class simulated at 3.75 kHz (5 integration points per
sample, which the fits use too), white noise of sd 8e-6 m on y.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bayes_bw import _arviz
from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.cli import main
from bayes_bw.force_record import ForceRecord, write_force_csv
from bayes_bw.likelihood.noise import AdditiveNoise
from bayes_bw.models import get_oscillator
from bayes_bw.oscillator_fit import fit_oscillator
from bayes_bw.oscillator_posterior import OscillatorLogPosterior, predictive_band, sample_oscillator
from bayes_bw.report.oscillator import load_oscillator_run

R = 5
PERIOD = 512
FIXED = {"mass": 2.0, "damping": 10.0, "stiffness": 5e4, "n": 1.0}
TRUTH = {"model": "oscillator-bw", "params": dict(hb.TRUTH), "noise_sd": hb.NOISE_SD}
KW = dict(interpolation="fourier", upsample=R, substeps=1)


def _record(noise_seed: int, periods: int = 2, name: str = "est") -> ForceRecord:
    fine = hb.multisine(3, period=PERIOD, upsample=R)
    _, y = hb.simulate_fine(np.append(np.tile(fine, periods), fine[0]), upsample=R)
    n = PERIOD * periods
    y = y[:-1] + hb.NOISE_SD * np.random.default_rng(noise_seed).standard_normal(n)
    return ForceRecord(t=np.arange(n) / hb.FS, u=np.tile(fine[::R], periods), y=y, period_samples=PERIOD,
                       truth=TRUTH, name=name)


@pytest.mark.parametrize("noise, pars", [("additive", [7e-6]), ("mixed", [0.01, 5e-6]), ("eq15", [0.02])])
@pytest.mark.parametrize("drop", [0, 1])
def test_log_posterior_is_the_gaussian_density_of_each_noise_model(noise, pars, drop):
    """Against the density written out here: sum of log N(y_i; ysim_i, v_i) over the compared samples, minus
    log of each noise parameter (their log-uniform priors), v_i the noise model's variance at the simulated y."""
    rec = _record(4)
    osc = get_oscillator("oscillator-bw")
    free = ("alpha", "beta")
    fixed = {k: v for k, v in hb.TRUTH.items() if k not in free}
    lp = OscillatorLogPosterior(rec, osc, free, fixed, osc.default_bounds, 8e-6, KW, noise=noise, drop_periods=drop)
    assert lp.coords == free + (("eps", "sigma") if noise == "mixed" else ("eps",) if noise == "eq15" else ("sigma",))
    row = np.array([[5.01e4, 805.0] + pars])
    ysim = osc.simulate(dict(fixed, alpha=5.01e4, beta=805.0), rec.u, rec.dt, **KW).y[drop * PERIOD:]
    y = rec.y[drop * PERIOD:]
    rms = math.sqrt(float(np.mean(rec.y**2)))
    if noise == "additive":
        v = np.full(y.size, pars[0] ** 2)
    elif noise == "mixed":
        v = (pars[0] * ysim) ** 2 + pars[1] ** 2
    else:  # the package's floor: 0.06 eps_ref rms(y), eps_ref = 8e-6 / rms(y)
        v = np.maximum((pars[0] * ysim) ** 2, (0.06 * 8e-6) ** 2)
    want = float(np.sum(-0.5 * (np.log(2 * np.pi * v) + (y - ysim) ** 2 / v)) - np.sum(np.log(pars)))
    assert lp(row)[0] == pytest.approx(want, rel=1e-10)
    assert lp.hi[-1] == pytest.approx(1.0 if noise == "eq15" else rms)  # prior scaled to the record
    out = lp(np.array([[5.01e4, 805.0] + [-p for p in pars]]))  # outside the noise prior
    assert out[0] == -np.inf


def test_fixed_noise_keeps_the_chain_of_the_fixed_step_sampler():
    """noise="fixed" is the default of sample_oscillator: the same chain with and without naming it."""
    rec = _record(4)
    fit = fit_oscillator(rec, upsample=R, fix=dict(FIXED, gamma=-1100.0))
    a = sample_oscillator(rec, fit, walkers=6, steps=8, seed=3)
    b = sample_oscillator(rec, fit, walkers=6, steps=8, seed=3, noise="fixed")
    assert a.names == ("alpha", "beta")
    np.testing.assert_array_equal(a.chain, b.chain)
    with pytest.raises(ValueError, match="noise must be one of 'additive', 'fixed', 'mixed', 'eq15', got 'x'"):
        sample_oscillator(rec, fit, walkers=6, steps=2, noise="x")
    with pytest.raises(ValueError, match="drop_periods=2 needs a periodic record of more whole periods, got 2"):
        sample_oscillator(rec, fit, walkers=6, steps=2, drop_periods=2)


def test_sigma_posterior_covers_the_true_noise_sd():
    """The sampled sigma of a record with noise sd 8e-6 m (N = 1024 samples).

    At the posterior of theta (se well under the noise), sigma's posterior is
    that of the rms of N residuals: mean within sigma/sqrt(2N) = 2.2 % of
    the truth in sd over noise draws (the p = 3 fitted parameters lower it by
    p/(2N) = 0.15 %); 4 sd = 8.8 % (a miss has probability 6e-5 per record).
    Its sd is sigma/sqrt(2N) as well: with 8 walkers x 250 kept steps at
    tau <= 12 (measured 6-9), at least 160 effective draws, the sd ratio has
    Monte Carlo sd 1/sqrt(2 * 160) = 5.6 %; 0.7-1.3 is more than 5 sd. The
    90 % interval covers the truth (for this seed; 4 sd bound above).
    """
    rec = _record(4)
    fit = fit_oscillator(rec, upsample=R, fix=FIXED)
    chain = sample_oscillator(rec, fit, walkers=8, steps=300, seed=0, noise="additive")
    assert chain.names == ("alpha", "beta", "gamma", "sigma")
    s = chain.draws(burn=50)[:, 3]
    se = hb.NOISE_SD / math.sqrt(2 * rec.n_samples)
    assert abs(s.mean() - hb.NOISE_SD) <= 4 * se, s.mean()
    assert 0.7 < s.std() / se < 1.3, s.std() / se
    lo, hi = chain.interval("sigma", 0.9, burn=50)
    assert lo < hb.NOISE_SD < hi


def test_predictive_band_draws_each_draw_with_its_own_sigma():
    """Noise-free rows all at the truth, half with sigma s1 and half with s2: the band is the quantile of the
    equal mixture of N(0, s1^2) and N(0, s2^2) (not of either), to the sampling error of 4000 draws."""
    rec = _record(4)
    osc = get_oscillator("oscillator-bw")
    rows = np.tile([hb.TRUTH[k] for k in osc.param_names], (4000, 1))
    s1, s2 = 4e-6, 12e-6
    pars = np.repeat([[s1], [s2]], 2000, axis=0)
    y0 = osc.simulate(osc.params(hb.TRUTH), rec.u, rec.dt, **KW).y
    lo, hi, used = predictive_band(osc, rows, rec.u, rec.dt, 1.0, sim_kw=KW, seed=0,
                                   noise_model=AdditiveNoise(1e-3), noise_pars=pars)
    from scipy import optimize, stats

    q = optimize.brentq(lambda x: 0.5 * (stats.norm.cdf(x / s1) + stats.norm.cdf(x / s2)) - 0.95, 0, 1e-4)
    # sd of a 95 % quantile of 4000 draws: sqrt(0.05 * 0.95 / 4000) / density(q), relative ~ 2 %; averaged
    # over 1024 samples (independent draws) about 0.1 %: 2 % is loose and still tells the mixture apart
    # from either component (1.645 s2 = 1.97e-5 against q)
    assert used == 4000 and np.all(lo < hi)
    assert np.mean(hi - y0) == pytest.approx(q, rel=0.02)
    assert np.mean(y0 - lo) == pytest.approx(q, rel=0.02)


@pytest.fixture(scope="module")
def est_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("oscnoise")
    return write_force_csv(_record(4, periods=3), d / "est.csv")


@pytest.mark.parametrize("noise, names, line", [
    ("mixed", ("alpha", "beta", "gamma", "eps", "sigma"), "y~_k ~ N(y_k(theta), eps^2 y_k^2 + sigma^2)"),
    ("eq15", ("alpha", "beta", "gamma", "eps"), "y~_k ~ N(y_k(theta), max(eps^2 y_k^2, sigma0^2))"),
    ("fixed", ("alpha", "beta", "gamma"), "fixed (the period-to-period estimate of the fit)"),
])
def test_noise_choice_round_trips_through_the_run_directory_and_the_report(est_csv, tmp_path, capsys, noise,
                                                                            names, line):
    out = tmp_path / "run"
    rc = main(["fit", str(est_csv), "--model", "oscillator-bw", "--fix", ",".join(f"{k}={v:g}" for k, v in
                                                                                    FIXED.items()),
               "--upsample", str(R), "--walkers", "10", "--max-steps", "20", "--noise", noise, "--drop-periods",
               "1", "--no-plots", "-o", str(out)])
    assert rc == 3
    text = capsys.readouterr().out
    assert f"likelihood ({noise} noise):" in text and "the first 1 period(s) (512 samples) left out" in text
    idata = _arviz.from_netcdf(out / "posterior.nc")
    attrs = _arviz.attrs(idata)
    assert attrs["noise"]["name"] == noise and attrs["drop_periods"] == 1
    assert tuple(idata.posterior.data_vars) == names
    summ = json.loads((out / "summary.json").read_text())
    assert summ["noise"]["name"] == noise and tuple(summ["params"]) == names and summ["drop_periods"] == 1
    r = load_oscillator_run(out)
    assert r.names == names and r.noise_name == noise
    if noise == "fixed":
        assert r.noise is None and summ["noise"]["sd"] == pytest.approx(r.noise_sd)
    html = (out / "report.html").read_text()
    assert line in html and "left out of the likelihood" in html

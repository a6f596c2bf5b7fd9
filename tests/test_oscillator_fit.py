"""Estimation and prediction of force-driven oscillators on Noël--Schoukens records."""

import numpy as np
import pytest

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw import oscillator_fit as of
from bayes_bw.force_record import ForceRecord
from bayes_bw.models import get_oscillator

NAMES = ("alpha", "beta", "gamma", "n")


def _short_record(period=2048, periods=3, noise=hb.NOISE_SD, seed=5):
    """A record of the benchmark's class with a shorter period (for speed)."""
    fine = hb.multisine(seed, period=period, upsample=hb.UPSAMPLE)
    _, y = hb.simulate_fine(np.append(np.tile(fine, periods), fine[0]))
    y = y[:-1] + noise * np.random.default_rng(seed + 1).standard_normal(period * periods)
    u = np.tile(fine[:: hb.UPSAMPLE], periods)
    return ForceRecord(t=np.arange(u.size) / hb.FS, u=u, y=y, period_samples=period, name="short")


def test_period_average_noise_estimate():
    """Noise-only record: the pooled estimate of sd from P = 3 periods of 2048
    has N (P - 1) = 4096 degrees of freedom, relative sd 1/sqrt(2 * 4096) =
    1.1 %, so 5 % is a 4.5-sigma bound."""
    rng = np.random.default_rng(0)
    rec = ForceRecord(t=np.arange(4 * 2048) / 750, u=np.zeros(4 * 2048), y=3e-6 * rng.standard_normal(4 * 2048),
                      period_samples=2048)
    u, y, sd = of.period_average(rec)
    assert y.shape == (2048,) and sd == pytest.approx(3e-6, rel=0.05)


def test_equation_error_start_is_close_enough_to_converge_from():
    """Noise-free, the start is off only by the band truncation of the Fourier
    derivatives and the weak separation of stiffness and alpha (measured: mass
    1.7 %, stiffness 5 %, alpha 8 %, beta 24 %, gamma 13 %); these bounds keep
    that quality. The output-error test below converges from the noisy start."""
    rec = _short_record(noise=0.0)
    st = of.equation_error_start(rec)
    bounds = {"mass": 0.03, "stiffness": 0.1, "alpha": 0.15, "beta": 0.35, "gamma": 0.25}
    for k, tol in bounds.items():
        assert st[k] == pytest.approx(hb.TRUTH[k], rel=tol), k
    assert st["n"] == 1.0


def test_output_error_fit_recovers_truth_within_its_standard_errors():
    """3 periods of 2048 samples, benchmark noise. The estimate is consistent
    and asymptotically normal with the reported standard errors, so each of
    the seven parameters lies within 4 se of the truth (a joint 4-sigma
    bound: P(any of 7 outside) < 7 * 6.3e-5)."""
    rec = _short_record()
    fit = of.fit_oscillator(rec)
    assert fit.success
    for k, v in fit.params.items():
        assert abs(v - hb.TRUTH[k]) <= 4 * fit.stderr[k], (k, v, fit.stderr[k])
    # the residual is the noise: its rms estimate has relative sd 1/sqrt(2 * 6144) < 1 %
    assert fit.rms_residual == pytest.approx(hb.NOISE_SD, rel=0.04)


def test_fixed_parameters_stay_fixed():
    rec = _short_record()
    fit = of.fit_oscillator(rec, fix={"mass": 2.0, "n": 1.0}, max_nfev=10)
    assert fit.params["mass"] == 2.0 and fit.params["n"] == 1.0
    assert set(fit.stderr) == {"damping", "stiffness", "alpha", "beta", "gamma"}
    with pytest.raises(ValueError, match="cannot fix 'c': not a parameter of oscillator-bw"):
        of.fit_oscillator(rec, fix={"c": 1.0})


def test_periodic_steady_state_equals_a_long_simulation():
    """From the 750 Hz samples of one period (FFT interpolation) the steady
    state must equal the generator's, which used the exact multisine at
    15 kHz: the multisine is band-limited, so the two inputs coincide."""
    v = hb.validation_multisine()
    y = of.predict(hb.TRUTH, v.u, v.dt, periodic=True)
    assert np.max(np.abs(y - v.y)) <= 1e-9 * np.ptp(v.y)


@pytest.mark.slow
def test_benchmark_goals_on_a_five_period_record():
    """The goals of the benchmark: on 5 periods of 8192 samples with noise sd
    8e-6 m, alpha, beta, gamma, n within 1 % of the truth; prediction rms on
    the test multisine <= 1.2e-6 m and on the sweep <= 5e-6 m. (Takes about
    a minute on two shared cores: 15 Jacobians of 7 simulations of 40960
    samples at 15 kHz.)"""
    rec = hb.estimation_record(0, periods=5)
    fit = of.fit_oscillator(rec)
    for k in NAMES:
        assert fit.params[k] == pytest.approx(hb.TRUTH[k], rel=0.01), k
    v = hb.validation_multisine()
    assert of.rms_error(of.predict(fit, v.u, v.dt, periodic=True), v.y)[0] <= 1.2e-6
    s = hb.validation_sweep()
    assert of.rms_error(of.predict(fit, s.u, s.dt), s.y)[0] <= 5e-6


def test_predict_accepts_an_estimate_dict_and_rejects_bad_input():
    d = {"kind": "oscillator-estimate", "model": "oscillator-bw", "params": hb.TRUTH}
    u = hb.multisine(0, period=256)
    y1 = of.predict(d, u, 1 / 750)
    y2 = get_oscillator("oscillator-bw").simulate(hb.TRUTH, u, 1 / 750, interpolation="bandlimited").y
    np.testing.assert_array_equal(y1, y2)
    with pytest.raises(TypeError, match="record must be a ForceRecord"):
        of.fit_oscillator({"u": u})
    with pytest.raises(ValueError, match="not an oscillator estimate"):
        of.OscillatorFit.from_dict({"kind": "estimate"})

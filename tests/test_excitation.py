"""Excitations: harmonic, swept sine, rail unevenness, measured input, the RK4 grid."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from scipy import signal, stats

from bayes_bw import (
    CANONICAL_TRUTH,
    Excitation,
    GeneralizedBoucWen,
    detect_fundamental,
    harmonic,
    measured,
    rail_unevenness,
    swept_sine,
)
from bayes_bw.excitation import fourier_fit


def _central_difference_check(func, t, rel=1e-6):
    """func(t, 1) and func(t, 2) are the derivatives of func(t, 0) (5-point stencil)."""
    h = 1e-4
    for deriv in (1, 2):
        d = (-func(t + 2 * h, deriv - 1) + 8 * func(t + h, deriv - 1) - 8 * func(t - h, deriv - 1)
             + func(t - 2 * h, deriv - 1)) / (12 * h)
        scale = np.max(np.abs(func(t, deriv)))
        np.testing.assert_allclose(func(t, deriv), d, rtol=0, atol=rel * scale)


# --------------------------------------------------------------------------
# harmonic
# --------------------------------------------------------------------------
class TestHarmonic:
    def test_canonical_samples(self):
        exc = harmonic(1.0, 3.0)
        assert exc.n_samples == 667 == len(exc)  # round(10 cycles * 200 Hz / 3 Hz)
        np.testing.assert_allclose(exc.t, np.arange(667) / 200.0, rtol=0, atol=1e-15)
        assert exc.fs == pytest.approx(200.0, rel=1e-12)
        assert exc.kind == "harmonic" and exc.fundamental == 3.0 and exc.f_eff == 3.0

    @pytest.mark.parametrize("f, n", [(1.0, 2000), (3.0, 667), (5.0, 400), (7.0, 286)])
    def test_sample_count(self, f, n):
        assert harmonic(1.0, f).n_samples == n

    @pytest.mark.parametrize("x0, f, phase", [(1.0, 3.0, 0.0), (0.3, 7.0, 0.4)])
    def test_analytic_derivatives(self, x0, f, phase):
        exc = harmonic(x0, f, phase=phase)
        w = 2 * np.pi * f
        arg = w * exc.t + phase
        np.testing.assert_allclose(exc.x, x0 * np.sin(arg), rtol=0, atol=1e-15)
        np.testing.assert_allclose(exc.xdot, x0 * w * np.cos(arg), rtol=0, atol=1e-13)
        np.testing.assert_allclose(exc.xddot, -x0 * w * w * np.sin(arg), rtol=0, atol=1e-11)
        tt = np.random.default_rng(0).uniform(0, exc.t[-1], 300)  # between the samples
        np.testing.assert_allclose(exc.velocity(tt), x0 * w * np.cos(w * tt + phase), rtol=0, atol=1e-13)
        _central_difference_check(exc.velocity, tt)

    @pytest.mark.parametrize(
        "kwargs, exc_type, match",
        [
            (dict(amplitude=math.nan), ValueError, "amplitude must be finite"),
            (dict(amplitude=-1.0), ValueError, "amplitude must be > 0"),
            (dict(frequency=math.inf), ValueError, "frequency must be finite"),
            (dict(frequency=0.0), ValueError, "frequency must be > 0"),
            (dict(fs=5.0), ValueError, r"fs must exceed twice the frequency \(6.0 Hz\), got 5.0"),
            (dict(cycles=0.05), ValueError, "cycles=0.05 .* gives 3 samples; need >= 8"),
            (dict(phase=math.nan), ValueError, "phase must be finite"),
            (dict(amplitude="big"), TypeError, "amplitude must be a real number"),
            (dict(frequency=[3.0, 4.0]), TypeError, "frequency must be a real number"),
        ],
    )
    def test_bad_input(self, kwargs, exc_type, match):
        args = dict(amplitude=1.0, frequency=3.0, fs=200.0, cycles=10)
        args.update(kwargs)
        with pytest.raises(exc_type, match=match):
            harmonic(**args)


# --------------------------------------------------------------------------
# swept sine
# --------------------------------------------------------------------------
def _welch_slope(x, fs, band=(2.0, 8.0), nperseg=500):
    """Least-squares slope of 10 log10 PSD against log10 f over ``band`` (dB/decade).

    Welch, Hann segments of 500 samples (2.5 s, 0.4 Hz bins) overlapping by half:
    with 4000 samples the 15 segments end exactly at the record's end (with
    longer segments scipy drops the tail, which for a sweep is the top of the band).
    """
    f, p = signal.welch(x, fs=fs, nperseg=nperseg, noverlap=nperseg // 2)
    sel = (f >= band[0]) & (f <= band[1])
    return np.polyfit(np.log10(f[sel]), 10 * np.log10(p[sel]), 1)[0]


class TestSweptSine:
    @pytest.mark.parametrize("sweep", ["linear", "log"])
    @pytest.mark.parametrize("slope", [-30.0, -20.0, -40.0])
    def test_displacement_spectrum_slope(self, sweep, slope):
        """The Welch PSD of x falls ``slope`` dB/decade over the band (1-10 Hz sweep, 20 s).

        Expectation: by stationary phase a sweep's PSD is A(f)^2 / (2 |df/dt|),
        which the amplitude law makes exactly ``slope`` dB/decade for both laws.
        Tolerance 1.5 dB/decade, from the estimator: (i) the Hann window smooths
        S with a kernel of variance 1/(3 L^2) (L = 2.5 s), a relative bias
        6 sigma^2 / f^2 = 0.32 / f^2 for S ~ f^-3: 0.33 dB at 2 Hz, 0.02 dB at
        8 Hz, i.e. ~0.5 dB/decade over [2, 8] Hz; (ii) the sweep's Fresnel ripple
        and the finite number of segments add comparable scatter (measured
        deviations 0.2-1.2 dB/decade over the six cases). A wrong amplitude law
        is off by >= 10 dB/decade (the log sweep with the linear-sweep exponent
        gives -20 instead of -30; power instead of amplitude gives -60), and the
        -20 and -40 cases show the estimator follows the slope.
        """
        exc = swept_sine(1.0, 10.0, 20.0, sweep=sweep, slope_db_per_decade=slope)
        assert exc.n_samples == 4000
        assert _welch_slope(exc.x, exc.fs) == pytest.approx(slope, abs=1.5)

    @pytest.mark.parametrize("sweep", ["linear", "log"])
    def test_analytic_derivatives_and_band(self, sweep):
        exc = swept_sine(1.0, 10.0, 20.0, amplitude=0.8, sweep=sweep)
        tt = np.random.default_rng(1).uniform(0.01, 19.99, 400)
        _central_difference_check(exc.velocity, tt)
        np.testing.assert_array_equal(exc.x, exc.velocity(exc.t, 0))
        np.testing.assert_array_equal(exc.xdot, exc.velocity(exc.t, 1))
        # x scales with the amplitude; the frequency spans the band (from the reversals)
        np.testing.assert_allclose(exc.x, 0.8 * swept_sine(1.0, 10.0, 20.0, sweep=sweep).x, rtol=1e-14, atol=1e-15)
        crossings = np.flatnonzero(np.diff(np.sign(exc.xdot)) != 0)
        f_inst = 0.5 / np.diff(exc.t[crossings])
        assert f_inst[0] == pytest.approx(1.0, abs=0.2) and f_inst[-1] == pytest.approx(10.0, rel=0.05)
        assert exc.kind == "swept_sine" and exc.fundamental is None and exc.f_eff == 10.0

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            (dict(f_start=5.0, f_stop=2.0), r"f_stop must exceed f_start \(5.0 Hz\), got 2.0"),
            (dict(f_stop=150.0), r"fs must exceed twice f_stop \(300.0 Hz\), got 200.0"),
            (dict(sweep="cubic"), "sweep must be 'linear' or 'log', got 'cubic'"),
            (dict(duration=0.01), "duration=0.01 s at fs=200.0 Hz gives 2 samples; need >= 8"),
            (dict(amplitude=0.0), "amplitude must be > 0"),
            (dict(slope_db_per_decade=math.nan), "slope_db_per_decade must be finite"),
        ],
    )
    def test_bad_input(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            swept_sine(**kwargs)


# --------------------------------------------------------------------------
# rail unevenness
# --------------------------------------------------------------------------
def _component_variances(exc, band, rms, slope):
    """The documented design: v_j ~ f_j^(slope/10) on the grid j / duration in the band, sum = rms^2."""
    T = exc.n_samples * exc.dt
    f = np.arange(math.ceil(band[0] * T - 1e-9), math.floor(band[1] * T + 1e-9) + 1) / T
    v = f ** (slope / 10.0)
    return f, v * rms**2 / v.sum()


def _fourier_coefficients(exc, f):
    """(a_j, b_j) of x = sum a_j cos(w_j t) + b_j sin(w_j t): the record spans whole periods."""
    X = np.fft.rfft(exc.x) / exc.n_samples
    idx = np.rint(f * exc.n_samples * exc.dt).astype(int)
    return 2 * X[idx].real, -2 * X[idx].imag, X


@pytest.fixture(scope="module")
def rail_ensemble():
    """x of 200 seeds, 20 s at fs = 25 Hz (band top 10 Hz < 12.5 Hz keeps them cheap)."""
    return np.array([rail_unevenness(20.0, fs=25.0, band=(0.5, 10.0), rms=0.5, seed=s).x for s in range(200)])


class TestRailUnevenness:
    BAND, RMS = (0.5, 10.0), 0.5

    def test_fourier_coefficients_are_gaussian(self):
        """a_j / sqrt(v_j), b_j / sqrt(v_j) are 382 independent N(0, 1) draws.

        KS test at p > 1e-3 (fixed seed: fails with probability 1e-3 if the
        design holds). A random-phase sum with fixed amplitudes, which is not
        Gaussian, gives sqrt(2) cos(phi): the arcsine law, rejected with p ~ 1e-10.
        No power leaks outside the band (rel. 1e-20).
        """
        exc = rail_unevenness(20.0, fs=200.0, band=self.BAND, rms=self.RMS, seed=7)
        f, v = _component_variances(exc, self.BAND, self.RMS, -30.0)
        a, b, X = _fourier_coefficients(exc, f)
        u = np.concatenate([a, b]) / np.sqrt(np.concatenate([v, v]))
        assert u.size == 382
        assert stats.kstest(u, "norm").pvalue > 1e-3
        power = np.abs(X) ** 2
        inside = np.zeros(power.size, bool)
        inside[np.rint(f * 20.0).astype(int)] = True
        assert power[~inside].sum() < 1e-20 * power[inside].sum()

    def test_marginal_is_gaussian_across_seeds(self, rail_ensemble):
        """x(t0) over 200 seeds is N(0, rms^2) at three times (KS p > 1e-3 each)."""
        for k in (0, 157, 401):
            assert stats.kstest(rail_ensemble[:, k] / self.RMS, "norm").pvalue > 1e-3

    def test_rms_in_expectation(self, rail_ensemble):
        """rms is the ensemble standard deviation.

        Over one record (whole periods) mean(x^2) = sum_j (a_j^2 + b_j^2) / 2
        exactly, with mean sum_j v_j = rms^2 and variance sum_j v_j^2, i.e. a
        relative sd 1/sqrt(n_eff) with n_eff = (sum v)^2 / sum v^2 = 11.9 for the
        f^-3 design (the low frequencies dominate). The mean of 200 seeds then has
        relative sd 0.29 / sqrt(200) = 0.021: tolerance 4 sd. The mean of x is 0.
        """
        assert np.max(np.abs(rail_ensemble.mean(axis=1))) < 1e-12
        vals = np.mean(rail_ensemble**2, axis=1)
        exc = rail_unevenness(20.0, fs=25.0, band=self.BAND, rms=self.RMS, seed=0)
        np.testing.assert_array_equal(exc.x, rail_ensemble[0])
        f, v = _component_variances(exc, self.BAND, self.RMS, -30.0)
        rel_sd = math.sqrt(np.sum(v**2)) / np.sum(v)
        assert rel_sd == pytest.approx(0.29, abs=0.01)
        ratio = np.mean(vals) / self.RMS**2
        assert abs(ratio - 1) < 4 * rel_sd / math.sqrt(200)

    def test_spectral_slope(self):
        """Periodogram slope over the band: -30 dB/decade.

        The record spans whole periods, so the periodogram at f_j is
        v_j E_j with E_j ~ Exp(1) independent. ln P_j = ln v_j + ln E_j, and
        Var(ln E) = pi^2 / 6: the least-squares slope of ln P on ln f has sd
        sqrt(pi^2 / 6 / Sxx), Sxx = sum (ln f_j - mean)^2; times 10 it is in
        dB/decade (0.58 for 100 s: 951 bins). Tolerance 4 sd.
        """
        exc = rail_unevenness(100.0, fs=25.0, band=self.BAND, rms=self.RMS, seed=3)
        f, v = _component_variances(exc, self.BAND, self.RMS, -30.0)
        _, _, X = _fourier_coefficients(exc, f)
        p = np.abs(X[np.rint(f * 100.0).astype(int)]) ** 2
        lf = np.log(f)
        sd = 10 * math.sqrt(math.pi**2 / 6 / np.sum((lf - lf.mean()) ** 2))
        assert sd == pytest.approx(0.58, abs=0.01)
        slope = 10 * np.polyfit(lf, np.log(p), 1)[0]
        assert abs(slope + 30.0) < 4 * sd

    def test_seed_reproducible(self):
        a = rail_unevenness(seed=11)
        b = rail_unevenness(seed=11)
        c = rail_unevenness(seed=12)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.velocity(np.array([0.1234, 5.678])), b.velocity(np.array([0.1234, 5.678])))
        assert np.max(np.abs(a.x - c.x)) > 0.1
        assert a.info["seed"] == 11

    def test_analytic_derivatives(self):
        exc = rail_unevenness(10.0, seed=2)
        _central_difference_check(exc.velocity, np.random.default_rng(0).uniform(0, 10, 200))
        assert exc.f_eff >= 10.0  # the grid resolves the top of the band

    @pytest.mark.parametrize(
        "kwargs, exc_type, match",
        [
            (dict(band=(5.0, 2.0)), ValueError, r"band must satisfy 0 < f_low < f_high < fs/2 = 100.0"),
            (dict(band=(1.0, 150.0)), ValueError, "band must satisfy"),
            (dict(band=3.0), TypeError, r"band must be a pair \(f_low, f_high\)"),
            (dict(band=(1.0, 1.02)), ValueError, "fewer than 2 frequencies"),
            (dict(seed=-1), ValueError, "seed must be >= 0"),
            (dict(seed=1.5), TypeError, "seed must be an integer"),
            (dict(rms=0.0), ValueError, "rms must be > 0"),
            (dict(duration=math.inf), ValueError, "duration must be finite"),
        ],
    )
    def test_bad_input(self, kwargs, exc_type, match):
        with pytest.raises(exc_type, match=match):
            rail_unevenness(**kwargs)


# --------------------------------------------------------------------------
# measured input and the differentiators
# --------------------------------------------------------------------------
W3 = 2 * np.pi * 3.0
EDGE = 17  # a quarter period at 3 Hz and 200 Hz


class TestMeasured:
    @pytest.mark.parametrize(
        "kwargs, tol_interior, tol_all",
        [
            # Fourier series at the known fundamental: exact for a sine (measured 1e-14)
            (dict(method="fourier", fundamental=3.0), 1e-10, 1e-10),
            # ... at the detected fundamental (measured 5.7e-10)
            (dict(method="fourier"), 1e-7, 1e-7),
            # Savitzky-Golay cubic: bias O((w W dt / 2)^4); measured 1.6e-5 / 5.2e-4 (edges)
            (dict(method="savgol", window=7), 1e-4, 2e-3),
            # default window (a quarter period, 17): measured 7.6e-4 / 2.3e-2
            (dict(method="savgol"), 2e-3, 5e-2),
            # smoothing spline, GCV: measured 4.4e-7 / 1.7e-3 (natural end conditions)
            (dict(method="spline"), 1e-5, 5e-3),
        ],
        ids=["fourier_known", "fourier_detected", "savgol_7", "savgol_default", "spline_gcv"],
    )
    def test_noise_free_velocity(self, kwargs, tol_interior, tol_all):
        """Each differentiator recovers the velocity of a noise-free 3 Hz sine, at the
        samples and between them (max error relative to the velocity amplitude)."""
        ref = harmonic(1.0, 3.0)
        exc = measured(ref.t, ref.x, **kwargs)
        err = np.abs(exc.xdot - ref.xdot) / W3
        assert np.max(err[EDGE:-EDGE]) <= tol_interior
        assert np.max(err) <= tol_all
        tt = np.linspace(ref.t[EDGE], ref.t[-EDGE], 3001)
        assert np.max(np.abs(exc.velocity(tt) - W3 * np.cos(W3 * tt))) / W3 <= max(tol_interior, 1e-9)
        assert exc.kind == "measured" and exc.info["method"] == kwargs["method"]

    def test_fourier_velocity_error_at_5_percent_noise(self):
        """Eq. 15 noise at eps = 5 % on x of the canonical input, Fourier series of 5
        harmonics at the known 3 Hz: rms velocity error / rms velocity.

        Derivation: least squares of H harmonics on N samples; the noise
        eps |x| n1 has variance eps^2 x0^2 sin^2. The coefficient errors of
        harmonic h have variance (4/N) eps^2 x0^2 <sin^2 cos^2(h w t)> each,
        summing to 2 eps^2 x0^2 / N per harmonic for every h (also h = 1: 1/8 + 3/8).
        The velocity error h w (da, db) then has mean square
        w^2 eps^2 x0^2 sum_h h^2 / N, and rms(v) = x0 w / sqrt(2), so
        E[ratio^2] = 2 eps^2 sum_h h^2 / N = 110 eps^2 / N -> ratio 2.03 %
        (PAPER-NOTES quotes 1.9 % for one realisation).
        One realisation scatters: ratio^2 is a weighted chi-square with weights
        h^2 (n_eff = (sum w)^2 / sum w^2 = 6.2), relative sd sqrt(2 / 6.2) = 0.57.
        The mean of 20 seeds has relative sd 0.128: tolerance 4 sd = 0.51.
        """
        ref = harmonic(1.0, 3.0)
        eps, N, seeds = 0.05, ref.n_samples, 20
        expected = 110 * eps**2 / N
        r2 = []
        for seed in range(seeds):
            n1 = np.random.default_rng(seed).standard_normal(N)
            exc = measured(ref.t, ref.x + eps * np.abs(ref.x) * n1, method="fourier", fundamental=3.0, harmonics=5)
            r2.append(np.mean((exc.xdot - ref.xdot) ** 2) / np.mean(ref.xdot**2))
        r2 = np.array(r2)
        # measured: 1.88 % for seed 0, sqrt(mean ratio^2) = 2.15 % over 20 seeds (theory 2.03 %)
        assert abs(r2.mean() / expected - 1) < 4 * math.sqrt(2 / 6.18) / math.sqrt(seeds)

    def test_measured_velocity_is_used_as_is(self):
        ref = harmonic(1.0, 3.0)
        exc = measured(ref.t, ref.x, xdot=ref.xdot, method="savgol", window=7)
        np.testing.assert_array_equal(exc.xdot, ref.xdot)
        tt = np.linspace(ref.t[EDGE], ref.t[-EDGE], 2001)
        # cubic spline through the measured velocity: O(dt^4) between samples
        assert np.max(np.abs(exc.velocity(tt) - W3 * np.cos(W3 * tt))) / W3 < 1e-5
        assert exc.info["xdot"] == "measured"
        exc2 = measured(ref.t, ref.x, xdot=ref.xdot, xddot=ref.xddot)
        np.testing.assert_array_equal(exc2.xddot, ref.xddot)

    def test_simulation_on_measured_input_matches_analytic(self):
        """The grid on a measured (Fourier) input gives the simulation on the analytic one.

        Tolerance 1e-8: where a reversal falls on a sample time the velocity there is
        rounding (+-7e-14), and the damping term c |xdot|^0.6 sgn(xdot) turns it into
        +-6e-10 of either sign (measured difference 1.3e-9, at those samples only)."""
        ref = harmonic(1.0, 3.0)
        exc = measured(ref.t, ref.x, method="fourier", fundamental=3.0)
        model = GeneralizedBoucWen()
        a = model.simulate(CANONICAL_TRUTH, ref).z
        b = model.simulate(CANONICAL_TRUTH, exc).z
        assert np.max(np.abs(a - b)) < 1e-8

    @pytest.mark.parametrize(
        "t, x, kwargs, exc_type, match",
        [
            ("ok", "nan", {}, ValueError, r"x has 1 non-finite value\(s\) at index 5"),
            ("ok", "inf", {}, ValueError, r"x has 1 non-finite value\(s\) at index 5"),
            ("nan", "ok", {}, ValueError, r"t has 1 non-finite value\(s\) at index 5"),
            ("ok", "short", {}, ValueError, r"x must have length 100 \(same as t\), got 99"),
            ("decreasing", "ok", {}, ValueError, r"t must be strictly increasing; t\[11\] = .* follows t\[10\]"),
            ("repeated", "ok", {}, ValueError, "t must be strictly increasing"),
            ("uneven", "ok", {}, ValueError, "t must be evenly sampled"),
            ("few", "few", {}, ValueError, "t must have at least 8 samples, got 5"),
            ("ok", "2d", {}, ValueError, r"x must be 1-d, got an array of shape \(100, 1\)"),
            ("2d", "ok", {}, ValueError, r"t must be 1-d"),
            ("ok", "text", {}, TypeError, "x must be a 1-d array of numbers"),
            ("ok", "const", {}, ValueError, "x is constant"),
            ("ok", "ok", dict(method="diff"), ValueError, "method must be 'savgol', 'fourier' or 'spline', got 'diff'"),
            ("ok", "ok", dict(window=201), ValueError, r"window=201 exceeds the number of samples \(100\)"),
            ("ok", "ok", dict(window=3), ValueError, "window must be >= 4"),
            ("ok", "ok", dict(polyorder=1), ValueError, "polyorder must be >= 2"),
            ("ok", "ok", dict(method="fourier", fundamental=-3.0), ValueError, "fundamental must be > 0"),
            ("ok", "ok", dict(method="fourier", fundamental=3.0, harmonics="aic"), ValueError,
             "harmonics must be a positive integer or 'bic', got 'aic'"),
            ("ok", "ok", dict(method="fourier", fundamental=3.0, harmonics=60), ValueError,
             "harmonics=60 needs at least 121 samples, got 100"),
            ("ok", "ok", dict(xdot=np.ones(99)), ValueError, r"xdot must have length 100 \(same as t\), got 99"),
            ("ok", "ok", dict(xddot=np.full(100, np.nan)), ValueError, r"xddot has 100 non-finite value\(s\)"),
        ],
    )
    def test_bad_input(self, t, x, kwargs, exc_type, match):
        tt = np.arange(100) / 200.0
        xx = np.sin(2 * np.pi * 3 * tt)
        ts = {"ok": tt, "nan": np.where(np.arange(100) == 5, np.nan, tt), "few": tt[:5], "2d": tt[:, None],
              "decreasing": np.concatenate([tt[:10], tt[10:][::-1]]),
              "repeated": np.concatenate([tt[:10], tt[9:99]]),
              "uneven": np.concatenate([tt[:50], tt[50:] + 0.001])}[t]
        xs = {"ok": xx, "nan": np.where(np.arange(100) == 5, np.nan, xx),
              "inf": np.where(np.arange(100) == 5, np.inf, xx), "short": xx[:99], "few": xx[:5],
              "2d": xx[:, None], "text": ["a"] * 100, "const": np.ones(100)}[x]
        with pytest.raises(exc_type, match=match):
            measured(ts, xs, **kwargs)


def test_excitation_constructor_validates():
    t = np.arange(20) / 100.0
    with pytest.raises(ValueError, match=r"xdot must have length 20 \(same as t\), got 19"):
        Excitation(t=t, x=np.sin(t), xdot=np.cos(t)[:-1], xddot=-np.sin(t), velocity=None)
    with pytest.raises(ValueError, match=r"xddot has 1 non-finite"):
        Excitation(t=t, x=np.sin(t), xdot=np.cos(t), xddot=np.r_[np.nan, -np.sin(t[1:])], velocity=None)
    with pytest.raises(ValueError, match="factor must be > 0"):
        harmonic().time_scaled(0.0)


def test_fourier_fit_recovers_a_series():
    t = np.arange(400) / 200.0
    x = 0.3 + np.sin(2 * np.pi * 2 * t) + 0.2 * np.cos(2 * np.pi * 6 * t + 0.4)
    s = fourier_fit(t, x, 2.0, harmonics=4)
    np.testing.assert_allclose(s(t, 0), x, atol=1e-12)


# --------------------------------------------------------------------------
# detect_fundamental
# --------------------------------------------------------------------------
class TestDetectFundamental:
    @pytest.mark.parametrize("f, cycles, phase, offset", [(3.0, 10, 0.0, 0.0), (7.3, 12.4, 0.3, 0.2),
                                                          (1.1, 3.3, 1.0, -0.5)])
    def test_noise_free(self, f, cycles, phase, offset):
        exc = harmonic(0.7, f, cycles=cycles, phase=phase)
        assert abs(detect_fundamental(exc.t, exc.x + offset) - f) < 1e-6  # measured <= 5.3e-8

    def test_with_eq15_noise_meets_the_cramer_rao_scale(self):
        """5 % Eq. 15 noise, canonical input, 30 seeds.

        For a sinusoid fitted by least squares the frequency error has variance
        sum J^2 s^2 / (sum J^2)^2 with J = 2 pi A (t - tbar) cos(w t) and
        noise variance s^2 = eps^2 A^2 sin^2(w t): <sin^2 cos^2> / <cos^2>^2 = 1/2
        gives sd = eps sqrt(6 / N) / (2 pi T) = 2.3e-4 Hz (N = 667, T = 3.33 s).
        The rms error of 30 draws has relative sd ~ 1/sqrt(60) = 0.13; tolerance
        [0.5, 1.5] x the prediction (4 sd), and |mean| < 4 sd / sqrt(30).
        """
        exc = harmonic(1.0, 3.0)
        eps, N = 0.05, exc.n_samples
        T = exc.t[-1] - exc.t[0]
        sd = eps * math.sqrt(6 / N) / (2 * math.pi * T)
        errs = np.array([detect_fundamental(exc.t, exc.x + eps * np.abs(exc.x)
                                            * np.random.default_rng(s).standard_normal(N)) - 3.0
                         for s in range(30)])
        assert 0.5 < math.sqrt(np.mean(errs**2)) / sd < 1.5
        assert abs(errs.mean()) < 4 * sd / math.sqrt(30)

    def test_bad_input(self):
        t = np.arange(100) / 100.0
        with pytest.raises(ValueError, match="x is constant"):
            detect_fundamental(t, np.ones(100))
        with pytest.raises(ValueError, match="x must have length 100"):
            detect_fundamental(t, np.ones(10))


# --------------------------------------------------------------------------
# the integration grid
# --------------------------------------------------------------------------
class TestIntegrationGrid:
    def test_canonical_reversals(self):
        """10 cycles at 3 Hz: 20 velocity reversals at t = (2k + 1) / 12, each a grid node
        where the velocity vanishes; the grid ends on the sample times."""
        exc = harmonic(1.0, 3.0)
        g = exc.integration_grid()
        assert g.n_reversals == 20
        assert g.substeps == 2  # phase step 2 pi 3 / 200 / 2 = 0.047 <= 0.06
        nodes = np.concatenate([[0.0], np.cumsum(g.h)])
        np.testing.assert_allclose(nodes[g.sample_node], exc.t, rtol=0, atol=1e-13)
        expected = (2 * np.arange(20) + 1) / 12.0
        # reversals that fall on a sample time give a zero-length step (a no-op)
        rev = nodes[np.flatnonzero(np.abs(g.v_node) < 1e-9)]
        for tr in expected:
            assert np.min(np.abs(rev - tr)) < 1e-12
        assert np.all(g.h >= 0)
        assert g.h.size == (exc.n_samples - 1) * 2 + 20
        np.testing.assert_array_equal(g.v_sample, exc.xdot)
        np.testing.assert_allclose(g.v_mid, exc.velocity(nodes[:-1] + g.h / 2), rtol=0, atol=1e-12)

    @pytest.mark.parametrize("f, s", [(1.0, 1), (3.0, 2), (5.0, 3), (7.0, 4)])
    def test_default_substeps(self, f, s):
        assert harmonic(1.0, f).default_substeps() == s

    def test_cached_and_explicit(self):
        exc = harmonic(1.0, 3.0)
        assert exc.integration_grid() is exc.integration_grid()
        g5 = exc.integration_grid(5)
        assert g5.substeps == 5 and g5.n_reversals == 20
        with pytest.raises(ValueError, match="substeps must be >= 1"):
            exc.integration_grid(0)

    def test_pickle_round_trip(self):
        """Excitations go to worker processes: a pickled copy simulates identically."""
        exc = swept_sine(1.0, 10.0, 4.0)
        exc.integration_grid()
        copy = pickle.loads(pickle.dumps(exc))
        model = GeneralizedBoucWen()
        np.testing.assert_array_equal(model.simulate(CANONICAL_TRUTH, copy).z, model.simulate(CANONICAL_TRUTH, exc).z)

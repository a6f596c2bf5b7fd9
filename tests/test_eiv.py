"""The errors-in-variables likelihood (bayes_bw.likelihood.eiv): the filter against independent truth."""

import warnings

import numpy as np
import pytest
from scipy import integrate, stats

from bayes_bw import CANONICAL_TRUTH, Dataset, swept_sine, synthetic
from bayes_bw.eiv_posterior import sample_eiv
from bayes_bw.likelihood.eiv import EIVLikelihood, point_set


def _linear_record(n=40, dt=0.005, seed=3):
    """Arbitrary observations on a short grid (the density holds for any values)."""
    rng = np.random.default_rng(seed)
    t = dt * np.arange(n)
    x = np.sin(2 * np.pi * 2 * t) + 0.05 * rng.standard_normal(n)
    z = 0.7 * (x - x[0]) + 0.05 * rng.standard_normal(n)
    return Dataset(t=t, x=x, z=z)


def _wiener_cov(ts, q):
    """Cov of X(t) = int_0^t (t - u)^2 / 2 dW(u), E[dW^2] = q du, in closed form.

    For s <= t, with d = t - s and r = s - u:
    q/4 int_0^s r^2 (r + d)^2 dr = q/4 (s^5/5 + d s^4/2 + d^2 s^3/3).
    """
    s = np.minimum.outer(ts, ts)
    d = np.abs(np.subtract.outer(ts, ts))
    return q / 4 * (s**5 / 5 + d * s**4 / 2 + d**2 * s**3 / 3)


def test_wiener_covariance_formula_against_quadrature():
    # the closed form above, checked once against numerical integration
    q, s, t = 3.0, 0.07, 0.19
    num = integrate.quad(lambda u: q * (s - u) ** 2 * (t - u) ** 2 / 4, 0, s, epsabs=1e-16, epsrel=1e-13)[0]
    assert _wiener_cov(np.array([s, t]), q)[0, 1] == pytest.approx(num, rel=1e-10)


@pytest.mark.parametrize("model", ["present", "bw"])
def test_linear_gaussian_case_equals_exact_density(model):
    """alpha only (beta = gamma = c = 0, n = 1) and eps -> 0: the model is linear-Gaussian,

    x(t) = x0 + v0 t + a0 t^2/2 + X(t), z(t) = w0 + alpha (x(t) - x0), observed with
    the constant noise sd of the floors, and the filter's log-likelihood must equal
    the Gaussian log-density of all 2N observations from their joint covariance.
    """
    data = _linear_record()
    alpha, q, sx, sz = 0.7, 2.0e3, 0.03, 0.02
    mu0 = np.array([0.1, 11.0, -3.0, 0.05])
    P0 = np.diag([0.2, 4.0, 900.0, 0.01]) + 0.01 * np.ones((4, 4))
    lik = EIVLikelihood(data, model, eps=1e-12, q=q, start=dict(CANONICAL_TRUTH, eps=0.02), sigma0=sz,
                        sigma0_x=sx, initial_state=(mu0, P0), q_profile="constant",
                        input_prior="wiener")
    theta = {"c": 0.0, "m": 0.6, "alpha": alpha, "beta": 0.0, "gamma": 0.0, "n": 1.0}
    coords = np.array([[theta[k] for k in lik.names]])
    ll = lik.log_likelihood(coords)[0]

    t = data.t - data.t[0]
    n = t.size
    A = np.zeros((2 * n, 4))  # observations as a linear map of (x0, v0, a0, w0) plus X(t)
    A[:n] = np.column_stack([np.ones(n), t, t**2 / 2, np.zeros(n)])
    A[n:] = np.column_stack([np.zeros(n), alpha * t, alpha * t**2 / 2, np.ones(n)])
    B = np.vstack([np.eye(n), alpha * np.eye(n)])  # loadings of X(t_k)
    cov = A @ P0 @ A.T + B @ _wiener_cov(t, q) @ B.T + np.diag(np.r_[np.full(n, sx**2), np.full(n, sz**2)])
    y = np.r_[data.x, data.z]
    exact = stats.multivariate_normal(A @ mu0, cov).logpdf(y)
    assert ll == pytest.approx(exact, abs=1e-7 * abs(exact))


@pytest.fixture(scope="module")
def sweep():
    # the 2 % sweep of the Section 3.4 truth, 1-8 Hz over 10 s at 200 Hz
    return synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 10.0, 200.0), noise=0.02, seed=0)


def test_batch_equals_single_rows(sweep):
    lik = EIVLikelihood(sweep, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02))
    rng = np.random.default_rng(1)
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    rows = truth * (1 + 0.02 * rng.standard_normal((7, 7)))
    batch = lik.log_likelihood(rows)
    single = np.array([lik.log_likelihood(r[None])[0] for r in rows])
    np.testing.assert_array_equal(batch, single)
    pw = lik.pointwise(rows[:2])
    assert pw.shape == (2, sweep.n_samples)
    np.testing.assert_allclose(pw.sum(axis=1), batch[:2], rtol=1e-12)
    assert np.all(np.isfinite(batch))


def test_point_sets_match_the_first_two_moments():
    for dim in (2, 3):
        for rule in ("cubature", "gh3", "gh5"):
            xi, w = point_set(dim, rule)
            np.testing.assert_allclose(w @ xi, 0, atol=1e-14)
            np.testing.assert_allclose((xi * w[:, None]).T @ xi, np.eye(dim), atol=1e-13)
    with pytest.raises(ValueError, match="rule"):
        point_set(2, "ukf")


def test_bad_arguments_are_named(sweep):
    with pytest.raises(ValueError, match="coupled"):
        EIVLikelihood(sweep, "coupled", q=1.0, start=CANONICAL_TRUTH)
    with pytest.raises(ValueError, match="q must be"):
        EIVLikelihood(sweep, q="max", start=CANONICAL_TRUTH)
    with pytest.raises(ValueError, match="frequency must be one of phase, window"):
        EIVLikelihood(sweep, q=1.0, start=CANONICAL_TRUTH, frequency="hann")
    with pytest.raises(ValueError, match=r"array of shape \(2000,\)"):
        EIVLikelihood(sweep, q=1.0, start=CANONICAL_TRUTH, frequency=np.ones(5))
    lik = EIVLikelihood(sweep, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02))
    with pytest.raises(ValueError, match="theta_batch must have 7 columns"):
        lik.log_likelihood(np.ones((2, 6)))


def test_describe_and_fingerprint(sweep):
    lik = EIVLikelihood(sweep, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02))
    d = lik.describe()
    assert {"name", "formula", "noise"} <= set(d) and d["name"] == "eiv"
    other = EIVLikelihood(sweep, q=6e4, start=dict(CANONICAL_TRUTH, eps=0.02))
    assert lik.fingerprint() == EIVLikelihood(sweep, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02)).fingerprint()
    assert lik.fingerprint() != other.fingerprint()


def test_eiv_maximum_is_closer_to_the_truth_than_the_conditional_one(sweep):
    """Fixed seed: the conditional likelihood's maximum (its output-error estimate) is far off
    in beta and n on a sweep with x-noise; the filter's maximum from the same start is closer
    in every one of the shape parameters (alpha, beta, n) and overall."""
    from bayes_bw.estimate import estimate

    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = estimate(sweep)
    cond = np.r_[est.params.to_array(), est.sigma]
    lik = EIVLikelihood(sweep, start=est)
    # the default input prior on a sweep: the resonator of the parametric sweep law, by 1.6 log-units over
    # the AM-FM spline's, 344 over the phase resonator, 422 over the window one and 1686 over the Wiener
    # prior in marginal likelihood at the start (measured on this record)
    assert (lik.input_prior, lik.frequency) == ("resonator", "sweep")
    eiv = lik.maximize()["point"]
    rel_c = np.abs(cond / truth - 1)
    rel_e = np.abs(eiv / truth - 1)
    for k in (2, 3, 5):
        assert rel_e[k] < rel_c[k], (k, rel_e, rel_c)
    assert np.sum(rel_e**2) < 0.25 * np.sum(rel_c**2)


def test_sample_eiv_runs_the_ensemble_inside_the_support():
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 2.0, 200.0), noise=0.02, seed=2)
    lik = EIVLikelihood(data, q=300.0, start=dict(CANONICAL_TRUTH, eps=0.02))
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    cov = np.diag((0.01 * truth) ** 2)
    run = sample_eiv(lik, start=truth, cov=cov, n_walkers=16, seed=0, max_steps=100, check_every=50)
    assert run.chain.shape == (100, 16, 7) and run.n_steps == 100 and not run.converged
    assert np.all(np.isfinite(run.log_prob))
    assert np.all(lik.prior.in_support(run.chain.reshape(-1, 7)))
    # every walker moved (DE moves from a ball of 1 % around the truth are accepted often)
    assert np.all(np.any(run.chain[1:] != run.chain[:1], axis=(0, 2)))


def test_the_likelihood_needs_a_start_and_names_it():
    """The start is the caller's (the estimator sits beside the likelihoods, not below them)."""
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1, 8, 2), noise=0.02, seed=0)
    with pytest.raises(ValueError, match="^start: .*starting estimate"):
        EIVLikelihood(data, q=5e4)


def test_transition_is_the_van_loan_discretisation():
    """The closed-form resonator transition equals Van Loan's matrix exponential (Särkkä 2013, Sect. 4.3),
    computed here independently, for omega = 0 (integrated Wiener), small and large omega dt."""
    from scipy.linalg import expm

    from bayes_bw.likelihood.eiv import transition

    dt = 0.005
    omega = np.array([0.0, 1e-5, 6.3, 50.0, 180.0, 0.0])
    scale = np.array([1.0, 2.0, 0.5, 1.0, 3.0, 1.0])
    F, Q = transition(omega, dt, scale)
    for k in range(omega.size - 1):
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -omega[k] ** 2, 0.0]])
        M = np.zeros((6, 6))
        M[:3, :3] = -A
        M[2, 5] = 1.0
        M[3:, 3:] = A.T
        E = expm(M * dt)
        Fk = E[3:, 3:].T
        Qk = scale[k] * Fk @ E[:3, 3:]
        np.testing.assert_allclose(F[k], Fk, rtol=0, atol=1e-13)
        np.testing.assert_allclose(Q[k], (Qk + Qk.T) / 2, rtol=0, atol=1e-12 * np.abs(Qk).max())


def test_phase_frequency_follows_the_sweep_where_the_window_does_not(sweep):
    """The resonator's local frequency from the smoothing input model of the 2 % sweep against the
    sweep's instantaneous frequency 2 pi (1 + 7 t / 10). The phase difference of a quadratic phase over
    a centred window is exact, so what is left is the input model's own error: 0.2-0.3 % rms on six
    seeds of the 20 s sweep; the bound is 1 % rms over the first 2 s (where the gamma information is)
    and 3 % everywhere but the last second. The 0.5 s window estimator is off there by more than
    50 % at 1 Hz (a window shorter than the period), which is what biased gamma."""
    from bayes_bw.likelihood.eiv import local_frequency, phase_frequency

    exc = sweep.excitation()
    t = np.asarray(sweep.t)
    ref = 2 * np.pi * (1.0 + 7.0 * t / 10.0)
    dt = float(t[1] - t[0])
    rel = phase_frequency(exc.x, dt) / ref - 1
    first, body = t < 2.0, t < 9.0
    assert np.sqrt(np.mean(rel[first] ** 2)) < 0.01
    assert np.max(np.abs(rel[body])) < 0.03
    old = local_frequency(exc.xdot, exc.xddot, dt) / ref - 1
    assert np.max(np.abs(old[first])) > 0.5


@pytest.mark.parametrize("frequency, fits", [("phase", True), ("window", False)])
def test_z_innovations_of_the_first_second_have_unit_variance_at_the_truth(sweep, frequency, fits):
    """At the true parameters the normalised one-step-ahead z-innovations are about independent N(0, 1);
    the mean of n = 200 squares (the first second, the large-amplitude cycles that carry gamma's
    information) then has sd sqrt(2 / n) = 0.1, and it must lie within 4 sd of 1. With the
    0.5 s window frequency the resonator prior mispredicts the first cycles (mean square 1.6 on this
    seed) -- the misfit behind the gamma bias; with the phase frequency it is 0.94."""
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    lik = EIVLikelihood(sweep, start=dict(CANONICAL_TRUTH, eps=0.02), frequency=frequency)
    inn = lik.innovations(truth)
    first = np.asarray(sweep.t) < 1.0
    ms = float(np.mean(inn["z"][first] ** 2 / inn["var_z"][first]))
    bound = 4 * np.sqrt(2 / first.sum())
    assert bool(abs(ms - 1) < bound) is fits, ms


def test_general_transition_is_the_resonator_and_the_exponential_of_its_generator():
    """With a2 = 0 and a1 = -omega^2 the Van Loan transition of d(xddot)/dt = a2 xddot + a1 xdot + w
    equals the closed-form resonator; with a2 != 0, F equals expm(A dt) and Q the integral
    int_0^dt e^(A s) e3 e3^T e^(A^T s) ds by adaptive quadrature (both computed here independently)."""
    from scipy.linalg import expm

    from bayes_bw.likelihood.eiv import general_transition, transition

    dt = 0.005
    omega = np.array([0.0, 6.3, 50.0, 180.0, 0.0])
    scale = np.array([1.0, 2.0, 0.5, 3.0, 1.0])
    F, Q = general_transition(-(omega**2), np.zeros(omega.size), dt, scale)
    F0, Q0 = transition(omega, dt, scale)
    np.testing.assert_allclose(F, F0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Q, Q0, rtol=0, atol=1e-12 * np.abs(Q0).max())
    a1, a2 = np.array([-40.0, -2500.0, -1.0]), np.array([-2.6, 3.0, -40.0])
    F, Q = general_transition(a1, a2, dt)
    for k in range(2):
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, a1[k], a2[k]]])
        np.testing.assert_allclose(F[k], expm(A * dt), rtol=0, atol=1e-13)
        Qk = integrate.quad_vec(lambda s, A=A: expm(A * s)[:, 2:3] @ expm(A * s)[:, 2:3].T, 0.0, dt,
                                epsabs=1e-20, epsrel=1e-11)[0]
        np.testing.assert_allclose(Q[k], Qk, rtol=0, atol=1e-9 * np.abs(Qk).max())


def test_amfm_coefficients_make_the_sweep_a_solution():
    """The AM-FM resonator built from the sweep's exact amplitude rate r = -1.5 f'/f and frequency
    2 pi f(t) carries the noise-free input over 0.5 s (100 steps, from every 50th sample) to within
    3 % of its rms (measured 1.3 % at most, from the coefficients held constant over each step); the
    plain resonator at the true frequency misses the falling amplitude of the first cycles (measured
    12.9 % at most; r / omega = -0.17 at 1 Hz)."""
    from bayes_bw.likelihood.eiv import amfm_coefficients, general_transition, transition

    exc = swept_sine(1.0, 8.0, 10.0, 200.0)
    t = np.asarray(exc.t)
    k, f = 0.7, 1.0 + 0.7 * np.asarray(exc.t)
    lam = {"rate": -1.5 * k / f, "omega": 2 * np.pi * f, "drate": 1.5 * k**2 / f**2,
           "domega": np.full(t.size, 2 * np.pi * k), "ddrate": -3 * k**3 / f**3, "ddomega": np.zeros(t.size)}
    S = np.stack([exc.x, exc.xdot, exc.xddot], axis=1)

    def worst(F):
        errs = []
        for k0 in range(0, t.size - 101, 50):
            s = S[k0].copy()
            for j in range(100):
                s = F[k0 + j] @ s
            errs.append(abs(s[0] - S[k0 + 100, 0]) / np.sqrt(np.mean(S[k0 : k0 + 101, 0] ** 2)))
        return max(errs)

    assert worst(general_transition(*amfm_coefficients(lam), 0.005)[0]) < 0.03
    assert worst(transition(2 * np.pi * f, 0.005)[0]) > 0.10


def test_amfm_fit_follows_the_sweep(sweep):
    """The AM-FM fit of the 2 % sweep's measured x against its instantaneous frequency 2 pi (1 + 7 t / 10)
    and amplitude rate -1.5 f'/f: the frequency within 0.2 % rms and 2 % everywhere (measured 0.044 %
    and 0.45 %; phase_frequency of the input model is 1 % rms at best, 12 % near the end), the
    rate within 0.1 / s rms (measured 0.018; the rate is -1.05 / s at the start)."""
    from bayes_bw.likelihood.eiv import amfm_fit

    t = np.asarray(sweep.t)
    f = 1.0 + 0.7 * t
    fit = amfm_fit(sweep.x, float(t[1] - t[0]))
    rel = fit["omega"] / (2 * np.pi * f) - 1
    assert np.sqrt(np.mean(rel**2)) < 0.002 and np.max(np.abs(rel)) < 0.02
    assert np.sqrt(np.mean((fit["rate"] + 1.05 / f) ** 2)) < 0.1
    with pytest.raises(ValueError, match="amfm_fit: x has 10 samples"):
        amfm_fit(sweep.x[:10], 0.005)


@pytest.mark.parametrize("law", ["linear", "log"])
def test_sweep_fit_recovers_the_generators_law(law):
    """Against the closed form of swept_sine (f = 1 + 7 t / T or 1 * 8^(t / T), amplitude f^-1.5): on the
    noise-free x the amplitude exponent (-1.5 linear, -1.0 log: the -30 dB/decade spectrum) to 1e-6 and the
    frequency to 1e-9 rms (measured 1e-16); with 2 %
    Eq. 15 noise on x the frequency within 1e-3 rms and the exponent within 0.01 (measured 2.4e-5 and
    0.001 on the linear sweep), and the law is chosen by the residual. The point of the fit is to be
    more exact than the AM-FM spline (whose law biased beta on this 4 s sweep, docs/eiv.md), so with
    noise its frequency error must also be below the spline's on the same x (measured 2.4e-5 against
    6.7e-4 on the linear sweep, 3.1e-5 against 5.7e-4 on the log sweep); the 1e-3 bound is a loose
    absolute guard on top of that comparison."""
    from bayes_bw.likelihood.eiv import amfm_coefficients, amfm_fit, sweep_fit

    T = 4.0
    exc = swept_sine(1.0, 8.0, T, 200.0, sweep=law)
    t = np.asarray(exc.t)
    f = 1.0 + 7.0 * t / T if law == "linear" else 8.0 ** (t / T)
    p = -1.5 if law == "linear" else -1.0
    for noise, tol_f, tol_p in ((0.0, 1e-9, 1e-6), (0.02, 1e-3, 0.01)):
        x = synthetic("present", CANONICAL_TRUTH, exc, noise=noise, seed=3).x
        spline = amfm_fit(x, 0.005)
        fit = sweep_fit(x, 0.005)
        assert fit["law"] == law
        err = np.sqrt(np.mean((fit["omega"] / (2 * np.pi * f) - 1) ** 2))
        assert err < tol_f
        if noise:
            assert err < np.sqrt(np.mean((spline["omega"] / (2 * np.pi * f) - 1) ** 2))
        assert sweep_fit(x, 0.005, spline=spline)["params"] == fit["params"]  # a given spline is the same start
        assert fit["params"][2] == pytest.approx(p, abs=tol_p)
        a1, a2 = amfm_coefficients(fit)
        assert np.all(np.isfinite(a1)) and np.all(np.isfinite(a2))
    with pytest.raises(ValueError, match="law must be one of linear, log or None, got 'cubic'"):
        sweep_fit(exc.x, 0.005, law="cubic")

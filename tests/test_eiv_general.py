"""The filter with low-pass forcing (bayes_bw.likelihood._eiv_general): against the four-state kernel, the exact
linear-Gaussian density and closed forms."""

import numpy as np
import pytest
from scipy import integrate, linalg, stats
from test_eiv import _linear_record  # the same arbitrary observations as the four-state linear case

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.excitation import rail_unevenness
from bayes_bw.likelihood import _eiv_general, _eiv_kernels
from bayes_bw.likelihood.eiv import EIVLikelihood, general_transition

TRUTH = np.array(list(CANONICAL_TRUTH.values()) + [0.02])


@pytest.fixture(scope="module")
def sweep():
    return synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 4.0, 200.0), noise=0.02, seed=0)


@pytest.mark.parametrize("iterations", [0, 2])
def test_three_input_states_give_the_four_state_kernel(sweep, iterations):
    """With the white-forcing prior (d = 3) the general kernel computes what the hand-unrolled one does: the
    same scheme with loops instead of unrolled entries, so the two agree to rounding (FMA contraction and
    the order of sums differ: 1e-12 relative is some 100 times the observed 1e-14)."""
    lik = EIVLikelihood(sweep, q=5e4, start=dict(CANONICAL_TRUTH, eps=0.02), iterations=iterations)
    rows = TRUTH * (1 + 0.02 * np.random.default_rng(1).standard_normal((9, 7)))
    th, eps = lik._split(rows)
    args = (lik.model.code, th, eps, np.full(len(th), lik.q), lik._F, lik._Q, lik._x, lik._z, lik.dt, lik.mu0,
            lik.P0, lik.sigma0_x, lik.sigma0, lik._xi_p, lik._w_p, lik._xi_u, lik._w_u, iterations, True)
    fast, fast_ll = _eiv_kernels.filter_batch(*args)
    gen, gen_ll = _eiv_general.filter_batch(*args)
    np.testing.assert_allclose(gen, fast, rtol=1e-12)
    np.testing.assert_allclose(gen_ll, fast_ll, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("order", [1, 2])
def test_lowpass_transition_against_expm_and_quadrature(order):
    """F = expm(A dt) and Q = int_0^dt expm(A s) e e^T expm(A s)^T ds (numerical quadrature, e the last state),
    for the resonator with a low-pass forcing of corner lam: first order (df/dt = -lam f + w) or the
    second-order Butterworth (f'' = -lam^2 f - sqrt(2) lam f' + lam w)."""
    omega, lam, dt = 2 * np.pi * 3.0, 2 * np.pi * 8.0, 0.005
    a1 = np.full(3, -(omega**2))
    a2 = np.full(3, -0.4)
    F, Q = general_transition(a1, a2, dt, corner=lam, order=order)
    d = 3 + order
    assert F.shape == Q.shape == (2, d, d)
    A = np.zeros((d, d))
    A[0, 1] = A[1, 2] = A[2, 3] = 1.0
    A[2, 1], A[2, 2] = -(omega**2), -0.4
    if order == 1:
        A[3, 3] = -lam
    else:
        A[3, 4], A[4, 3], A[4, 4] = 1.0, -(lam**2), -np.sqrt(2.0) * lam
    np.testing.assert_allclose(F[0], linalg.expm(A * dt), rtol=1e-12, atol=1e-15)
    e = np.zeros(d)
    e[-1] = 1.0
    num = integrate.quad_vec(lambda s: np.outer(linalg.expm(A * s) @ e, linalg.expm(A * s) @ e), 0, dt,
                             epsabs=1e-24, epsrel=1e-12)[0]
    if order == 2:
        num *= lam**2  # the noise enters as lam * w (the first-order forcing's level below the corner)
    np.testing.assert_allclose(Q[1], num, rtol=1e-8, atol=1e-22 * lam**2)
    with pytest.raises(ValueError, match="corner must be a finite angular frequency > 0"):
        general_transition(a1, a2, dt, corner=-1.0)
    with pytest.raises(ValueError, match="order must be 1 or 2 .*got 3"):
        general_transition(a1, a2, dt, corner=lam, order=3)


@pytest.mark.parametrize("model,forcing", [("present", "lowpass"), ("bw", "lowpass"), ("present", "lowpass2")])
def test_linear_gaussian_case_equals_exact_density(model, forcing):
    """alpha only (beta = gamma = c = 0, n = 1), eps -> 0, low-pass forcing: the model is linear-Gaussian with
    state s = (x, xdot, xddot, f[, f']), z = w0 + alpha (x - x0), and the filter's log-likelihood must equal
    the Gaussian log-density of all 2N observations from their joint covariance, built here densely from the
    transitions (Cov(s_k, s_l) = F_k-1 ... F_l Cov(s_l)) rather than recursively."""
    data = _linear_record()
    alpha, q, sx, sz, lam = 0.7, 2.0e6, 0.03, 0.02, 2 * np.pi * 10
    order = 2 if forcing == "lowpass2" else 1
    d = 3 + order  # input states
    if order == 1:
        mu0 = np.array([0.1, 11.0, -3.0, 40.0, 0.05])
        P0 = np.diag([0.2, 4.0, 900.0, 1.0e4, 0.01]) + 0.01 * np.ones((5, 5))
    else:
        mu0 = np.array([0.1, 11.0, -3.0, 40.0, -500.0, 0.05])
        P0 = np.diag([0.2, 4.0, 900.0, 1.0e4, 1.0e6, 0.01]) + 0.01 * np.ones((6, 6))
    lik = EIVLikelihood(data, model, eps=1e-12, q=q, start=dict(CANONICAL_TRUTH, eps=0.02), sigma0=sz,
                        sigma0_x=sx, initial_state=(mu0, P0), input_prior="wiener", corner=lam, forcing=forcing)
    assert lik.forcing == forcing and lik._F.shape == (39, d, d)
    theta = {"c": 0.0, "m": 0.6, "alpha": alpha, "beta": 0.0, "gamma": 0.0, "n": 1.0}
    ll = lik.log_likelihood(np.array([[theta[k] for k in lik.names]]))[0]

    n = data.n_samples
    F, Q = general_transition(np.zeros(n), np.zeros(n), lik.dt, corner=lam, order=order)
    # augmented state a = (x, xdot, xddot, f[, f'], w0, x0): w0 and x0 constant
    na = d + 2
    T = np.zeros((na, d + 1))
    T[: d + 1, : d + 1] = np.eye(d + 1)
    T[na - 1, 0] = 1.0
    m = [T @ mu0]
    cov = [T @ P0 @ T.T]
    Fa, Qa = [], []
    for k in range(n - 1):
        fa = np.eye(na)
        fa[:d, :d] = F[k]
        qa = np.zeros((na, na))
        qa[:d, :d] = q * Q[k]
        Fa.append(fa)
        Qa.append(qa)
        m.append(fa @ m[-1])
        cov.append(fa @ cov[-1] @ fa.T + qa)
    big = np.zeros((na * n, na * n))
    for ll_ in range(n):
        phi = np.eye(na)
        for k in range(ll_, n):
            c = phi @ cov[ll_]
            big[na * k : na * k + na, na * ll_ : na * ll_ + na] = c
            big[na * ll_ : na * ll_ + na, na * k : na * k + na] = c.T
            if k < n - 1:
                phi = Fa[k] @ phi
    H = np.zeros((2 * n, na * n))
    for k in range(n):
        H[k, na * k] = 1.0  # x_k
        H[n + k, na * k + d] = 1.0  # w0
        H[n + k, na * k] = alpha  # + alpha x_k
        H[n + k, na * k + d + 1] = -alpha  # - alpha x0
    mean = H @ np.concatenate(m)
    S = H @ big @ H.T + np.diag(np.r_[np.full(n, sx**2), np.full(n, sz**2)])
    exact = stats.multivariate_normal(mean, S).logpdf(np.r_[data.x, data.z])
    assert ll == pytest.approx(exact, abs=1e-7 * abs(exact))


def test_rows_of_a_batch_are_independent_with_lowpass_forcing(sweep):
    lik = EIVLikelihood(sweep, q=1e8, corner=2 * np.pi * 10, start=dict(CANONICAL_TRUTH, eps=0.02))
    assert lik._F.shape[1] == 4 and lik.mu0.shape == (5,)
    rows = TRUTH * (1 + 0.02 * np.random.default_rng(2).standard_normal((11, 7)))
    batch = lik.log_likelihood(rows)
    single = np.array([lik.log_likelihood(r[None])[0] for r in rows])
    np.testing.assert_array_equal(batch, single)
    assert np.all(np.isfinite(batch))
    np.testing.assert_allclose(lik.pointwise(rows[:3]).sum(axis=1), batch[:3], rtol=1e-12)
    short = lik.first(300)
    np.testing.assert_allclose(short.pointwise(rows[:2]), lik.pointwise(rows[:2])[:, :300], rtol=1e-12)


@pytest.fixture(scope="module")
def rail():
    exc = rail_unevenness(duration=10, fs=200, band=(0.5, 10), rms=0.5, slope_db_per_decade=-30, seed=11)
    return synthetic("present", CANONICAL_TRUTH, exc, noise=0.02, seed=13000)


def test_default_takes_the_lowpass_forcing_on_a_band_limited_input(rail, sweep):
    """On the rail profile (band-limited to 10 Hz) the chosen prior refitted with the low-pass forcing has the
    higher marginal likelihood by far more than the price of its corner (log(2N)/2), with the corner (by
    maximum marginal likelihood) near the band's top; on a sweep the two are within that price and the white
    forcing is kept. Both choices are recorded."""
    start = dict(CANONICAL_TRUTH, eps=0.02)
    lik = EIVLikelihood(rail, start=start)
    pc = lik.q_info["prior_choice"]
    assert lik.forcing == pc["forcing"] == "lowpass" and lik.describe()["forcing"] == "lowpass"
    assert lik.update_rule == "moments" and lik._xi_u.shape == (0, 2) and lik._xi_p.shape == (8, 4)
    assert 2 * np.pi * 3 < lik.corner < 2 * np.pi * 30 and lik.corner == pc["corner"]
    white = [c for c in pc["candidates"] if c["forcing"] == "white"]
    lowpass = [c for c in pc["candidates"] if c["forcing"] == "lowpass"]
    assert len(lowpass) == 1
    assert lowpass[0]["log_likelihood"] > max(c["log_likelihood"] for c in white) + lowpass[0]["penalty"]
    assert lik.q_info["log_likelihood"] == pytest.approx(lik.log_likelihood(np.atleast_2d(lik.start))[0])
    on_sweep = EIVLikelihood(sweep, start=start)
    assert on_sweep.forcing == "white" and on_sweep.corner is None and on_sweep._F.shape[1] == 3
    assert on_sweep.update_rule == "cubature" and on_sweep._xi_u.shape == (4, 2)
    kept = on_sweep.q_info["prior_choice"]["candidates"]
    assert kept[-1]["forcing"] == "lowpass"
    assert kept[-1]["log_likelihood"] < on_sweep.q_info["log_likelihood"] + kept[-1]["penalty"]


def test_bad_forcing_arguments_are_named(sweep):
    start = dict(CANONICAL_TRUTH, eps=0.02)
    with pytest.raises(ValueError, match="forcing must be one of auto, white, lowpass, lowpass2, got 'pink'"):
        EIVLikelihood(sweep, q=1.0, start=start, forcing="pink")
    with pytest.raises(ValueError, match="corner=5.0 is the corner of the low-pass forcing; got forcing='white'"):
        EIVLikelihood(sweep, q=1.0, start=start, forcing="white", corner=5.0)
    with pytest.raises(ValueError, match="needs q='ml'; got q=1.0"):
        EIVLikelihood(sweep, q=1.0, start=start, forcing="lowpass")
    with pytest.raises(ValueError, match="update_rule must be 'auto', 'moments' or one of cubature, gh3, gh5, got 'uk"):
        EIVLikelihood(sweep, q=1.0, start=start, update_rule="ukf")
    with pytest.raises(ValueError, match="corner must be"):
        EIVLikelihood(sweep, q=1.0, start=start, corner=-2.0)
    with pytest.raises(ValueError, match=r"initial_state must be \(mean of shape \(5,\)"):
        EIVLikelihood(sweep, q=1.0, start=start, corner=50.0, initial_state=(np.zeros(4), np.eye(4)))


def test_second_order_forcing_on_the_rail_profile(rail):
    """forcing="lowpass2": the chosen white-forced candidate is refitted with the second-order forcing (q and the
    corner by maximum marginal likelihood) and kept, six states in all, the closed-form update, the corner
    recorded; on this band-limited record (a spectrum cut off at 10 Hz) its marginal likelihood at the start is
    above the first-order forcing's."""
    start = dict(CANONICAL_TRUTH, eps=0.02)
    first = EIVLikelihood(rail, start=start)
    second = EIVLikelihood(rail, start=start, forcing="lowpass2")
    pc = second.q_info["prior_choice"]
    assert second.forcing == pc["forcing"] == pc["candidates"][-1]["forcing"] == "lowpass2"
    assert second._F.shape[1:] == (5, 5) and second.mu0.shape == (6,) and second.update_rule == "moments"
    assert 2 * np.pi * 3 < second.corner < 2 * np.pi * 30 and second.describe()["corner"] == second.corner
    assert second.q_info["log_likelihood"] > first.q_info["log_likelihood"]
    assert second.q_info["log_likelihood"] == pytest.approx(second.log_likelihood(np.atleast_2d(second.start))[0])
    # a resumed run rebuilds the same filter from what the run recorded (EIVPosterior.build)
    again = EIVLikelihood(rail, start=start, q=second.q, input_prior=pc["input_prior"], frequency=pc["frequency"],
                          forcing=pc["forcing"], corner=pc["corner"])
    assert again.forcing == "lowpass2" and again._F.shape == second._F.shape
    rows = np.atleast_2d(second.start)
    assert again.log_likelihood(rows)[0] == pytest.approx(second.log_likelihood(rows)[0], rel=1e-12)

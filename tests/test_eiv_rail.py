"""The errors-in-variables filter's choice of input prior (``input_prior="auto"``) on a broadband record."""

import warnings

import numpy as np
import pytest
from scipy import optimize

from bayes_bw import CANONICAL_TRUTH, rail_unevenness, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.likelihood import LogPosterior
from bayes_bw.likelihood.eiv import PRIOR_CANDIDATES, EIVLikelihood
from bayes_bw.likelihood.eiv_target import EIVPosterior

TRUTH = np.array(list(CANONICAL_TRUTH.values()) + [0.02])


@pytest.fixture(scope="module")
def rail():
    """5 s of the bundled rail profile's generator (band 0.5-10 Hz, rms 0.5, -30 dB/decade, profile
    seed 11), Section 3.4 truth, Eq. 15 noise 2 % on x and z, noise seed 0; and its two-stage estimate."""
    exc = rail_unevenness(duration=5.0, fs=200.0, band=(0.5, 10.0), rms=0.5, slope_db_per_decade=-30.0, seed=11)
    data = synthetic("present", CANONICAL_TRUTH, exc, noise=0.02, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = estimate(data)
    return data, est


def test_auto_takes_the_candidate_of_highest_marginal_likelihood_and_beats_the_conditional_maximum(rail):
    """Each candidate built on its own (its own q by maximum marginal likelihood at the same start)
    gives the marginal likelihood the choice recorded; the default takes the highest of them. On a
    broadband input that is the window resonator: measured on this record (seeds 0-2) by 99-106
    log-units over the phase resonator and the Wiener prior (the phase rate of a broadband signal is
    a mean frequency that misses the fast components; docs/eiv.md, "Broadband inputs").

    The maximum from the two-stage estimate is then closer to the truth than the conditional one:
    the conditional maximum's |eps| is +85 to +97 % off on seeds 0-2 (the input model's velocity
    error goes into the z residuals), the filter's -1.4 to -3.8 % (Laplace sd of eps about 1.8 %
    on 5 s: 0.9 % on the 20 s record, times sqrt(4); measured with the white forcing, before the default
    took the low-pass forcing on this record), so |eps| within 10 % (> 5 sd) for the filter
    and above +50 % for the conditional, and a squared relative error summed over the 7 coordinates
    at least 4 times smaller (measured 15-30 times on seeds 0-2)."""
    data, est = rail
    lik = EIVLikelihood(data, start=est)
    choice = lik.describe()["prior_choice"]
    assert choice is not None and choice == lik.q_info["prior_choice"]
    own = {}
    for prior, freq in PRIOR_CANDIDATES:
        kw = {"input_prior": "wiener"} if prior == "wiener" else {"input_prior": prior, "frequency": freq}
        alone = EIVLikelihood(data, start=est, **kw)
        own[(prior, freq)] = (alone.q, alone.q_info["log_likelihood"])
    white = [c for c in choice["candidates"] if c["forcing"] == "white"]
    for c in white:
        q, ll = own[(c["input_prior"], c["frequency"])]
        assert c["q"] == pytest.approx(q, rel=1e-9) and c["log_likelihood"] == pytest.approx(ll, abs=1e-6)
    best = max(own, key=lambda k: own[k][1])
    assert (choice["input_prior"], choice["frequency"]) == best == ("resonator", "window")
    assert (lik.input_prior, lik.frequency) == best
    assert own[best][1] > max(v[1] for k, v in own.items() if k != best) + 50
    # then the chosen candidate with the low-pass forcing (q and corner fitted), kept: the input is band-limited
    (lp,) = [c for c in choice["candidates"] if c["forcing"] == "lowpass"]
    alone = EIVLikelihood(data, start=est, input_prior="resonator", frequency="window", forcing="lowpass")
    assert lp["corner"] == alone.corner and lp["q"] == pytest.approx(alone.q, rel=1e-9)
    assert lp["log_likelihood"] == pytest.approx(alone.q_info["log_likelihood"], abs=1e-6)
    assert lp["log_likelihood"] > own[best][1] + lp["penalty"]
    assert lik.forcing == choice["forcing"] == "lowpass" and lik.q == pytest.approx(alone.q, rel=1e-9)

    eiv = lik.maximize()["point"]
    start = np.r_[est.params.to_array(), est.sigma]
    lp = LogPosterior.from_data(data, excitation=est.excitation, eps_ref=est.sigma)
    res = optimize.minimize(lambda u: -lp.log_likelihood((start * (1 + u))[None])[0], np.zeros(start.size),
                            method="Powell", options={"xtol": 1e-6, "ftol": 1e-10})
    cond = start * (1 + res.x)
    cond[-1] = abs(cond[-1])  # the Eq. 15 likelihood depends on eps^2
    rel_e, rel_c = eiv / TRUTH - 1, cond / TRUTH - 1
    assert abs(rel_e[-1]) < 0.10 and rel_c[-1] > 0.50, (rel_e, rel_c)
    assert np.sum(rel_e**2) < 0.25 * np.sum(rel_c**2), (rel_e, rel_c)


def test_a_resumed_filter_keeps_the_chosen_prior(rail):
    """The sampler resumes a chain with the stored q and q_info: the filter rebuilt from them has
    the input prior the run chose, the same log-likelihood and the same fingerprint."""
    data, est = rail
    lp = LogPosterior.from_data(data, excitation=est.excitation, eps_ref=est.sigma)
    first = EIVPosterior.build(lp, data, start=est, eps_ref=est.sigma)
    f = first.filter
    again = EIVPosterior.build(lp, data, start=f.start, q=f.q, q_info=f.q_info, sigma0_x=f.sigma0_x).filter
    assert (again.input_prior, again.frequency) == (f.input_prior, f.frequency) == ("resonator", "window")
    assert (again.forcing, again.corner) == (f.forcing, f.corner) and f.forcing == "lowpass"
    assert again.fingerprint() == f.fingerprint()
    assert again.log_likelihood(TRUTH[None])[0] == f.log_likelihood(TRUTH[None])[0]

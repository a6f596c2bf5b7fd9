"""The posterior sampler: coverage of the truth, diagnostics, seeding, resuming, results, CLI."""

import json
import math
import os
import signal
import warnings
from types import SimpleNamespace

import emcee
import numpy as np
import pytest
from scipy import stats

from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, _arviz, harmonic, read_csv, synthetic
from bayes_bw.cli import main
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.likelihood import LogPosterior, SampledTarget, default_coordinates
from bayes_bw.sampler import initial_positions, sample

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
TRUTH = np.array([CANONICAL_TRUTH[k] for k in NAMES[:6]] + [0.05])
SHORT = dict(start=CANONICAL_TRUTH, max_steps=200, check_every=100, progress=False)


def canonical(seed, noise=0.05):
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=noise, seed=seed)


def short_run(data, **kw):
    opts = dict(SHORT)
    opts.update(kw)
    with pytest.warns(ConvergenceWarning, match="not converged"):
        return sample(data, **opts)


@pytest.fixture(scope="module")
def data():
    return canonical(21)


@pytest.fixture(scope="module")
def short(data):
    return short_run(data, seed=5, posterior_predictive=True, log_likelihood=True)


# -- what the posterior must show ---------------------------------------------
@pytest.mark.calibration
def test_canonical_posterior_covers_truth_from_csv_alone(tmp_path):
    """Section 3.4 case at eps = 5 % on x and z, 5 seeds, read from CSV without sidecar.

    Checks per seed and coordinate (c, m, alpha, beta, gamma, n, eps): the
    truth within 4 posterior sd of the posterior mean, ESS bulk >= 1000,
    R-hat <= 1.01; and the number of 90 % HDIs covering the truth.

    Coverage band: 5 seeds x 7 coordinates = 35 intervals. If the posterior is
    calibrated each covers its truth with probability 0.9; treating the 35 as
    independent, the count X ~ Binomial(35, 0.9), mean 31.5, sd 1.77, and
    P(X <= 24) = 4.2e-4 (scipy.stats.binom.cdf(24, 35, 0.9)), so X >= 25 is
    required: a calibrated sampler fails this less than once in 2000 runs.
    The coordinates of one seed are correlated (c and m strongly), which
    widens the distribution of X, so the real false-alarm rate is somewhat
    higher. The upper side is no test at this size: P(X = 35) = 0.025, so
    over-coverage cannot be rejected with 35 intervals and X <= 35 is all
    that is asserted there. A |z| > 4 for a calibrated posterior has
    probability 6e-5 per coordinate (2e-3 over all 35).
    """
    assert stats.binom.cdf(24, 35, 0.9) < 1e-3 < stats.binom.cdf(25, 35, 0.9)
    covered = 0
    for s in range(5):
        path = tmp_path / f"canonical_{s}.csv"
        canonical(1000 + s).to_csv(path)
        os.unlink(path.with_suffix(".json"))  # the CSV alone
        data = read_csv(path)
        assert data.truth is None and data.fundamental is None
        res = sample(path, seed=s, progress=False)
        assert res.converged, res.message
        summ = res.summary()
        assert tuple(summ.index) == NAMES
        z = (summ["mean"].to_numpy() - TRUTH) / summ["sd"].to_numpy()
        assert np.all(np.abs(z) < 4), f"seed {s}: z-scores {np.round(z, 2)}"
        assert np.all(summ["ess_bulk"] >= 1000), f"seed {s}: ESS {summ['ess_bulk'].round(0).tolist()}"
        assert np.all(summ["r_hat"] <= 1.01), f"seed {s}: R-hat {summ['r_hat'].round(4).tolist()}"
        covered += int(np.sum((summ["hdi_low"].to_numpy() <= TRUTH) & (TRUTH <= summ["hdi_high"].to_numpy())))
    assert 25 <= covered <= 35, f"{covered}/35 90 % HDIs cover the truth"


# -- bad input -------------------------------------------------------------------
@pytest.fixture
def no_sampling(monkeypatch):
    """Fail loudly if an emcee sampler is ever built."""

    def forbidden(*args, **kwargs):
        raise AssertionError("sampling started")

    monkeypatch.setattr(emcee.EnsembleSampler, "__init__", forbidden)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(priors={"n": (6.0, 1.0)}), "low < high"),
        (dict(eps=0.0), r"eps must be in \(0, 10\]"),
        (dict(eps=-0.01), r"eps must be in \(0, 10\]"),
        (dict(n_walkers=13), "n_walkers must be at least 2 \\* ndim = 14"),
        (dict(n_walkers=10, eps=0.05), "n_walkers must be at least 2 \\* ndim = 12"),
        (dict(max_steps=0), "max_steps must be >= 1"),
        (dict(max_rhat=1.0), "max_rhat must be > 1"),
        (dict(start="middle"), "start must be"),
        (dict(start=np.zeros((32, 5))), "start positions must have shape \\(32, 7\\)"),
        (dict(moves="fast"), "moves must be one of 'auto', 'ensemble', emcee moves or None, got 'fast'"),
    ],
)
def test_bad_arguments_raise_before_sampling(data, no_sampling, kwargs, match):
    opts = dict(start=CANONICAL_TRUTH, progress=False)
    opts.update(kwargs)
    with pytest.raises(ValueError, match=match):
        sample(data, **opts)


def test_nan_data_raise_before_sampling(no_sampling):
    bad = canonical(3)
    bad.x = bad.x.copy()
    bad.x[5] = np.nan
    with pytest.raises(ValueError, match=r"data\.x has 1 non-finite value"):
        sample(bad, start=CANONICAL_TRUTH)


# -- seeding -----------------------------------------------------------------------
def test_same_seed_same_chain_and_global_state_untouched(data):
    np.random.seed(12345)  # noqa: NPY002 -- the caller's global generator
    before = np.random.get_state()  # noqa: NPY002
    a = short_run(data, seed=9, log_likelihood=False)
    after = np.random.get_state()  # noqa: NPY002
    assert before[0] == after[0] and np.array_equal(before[1], after[1]) and before[2:] == after[2:]
    b = short_run(data, seed=9, log_likelihood=False)
    c = short_run(data, seed=10, log_likelihood=False)
    np.testing.assert_array_equal(a.chain, b.chain)
    assert not np.array_equal(a.chain, c.chain)
    assert a.chain.shape == (200, 32, 7)


# -- resuming from an HDF5 backend -----------------------------------------------------
@pytest.mark.parametrize("where", ["log-density call", "compiled block"])
def test_interrupted_and_resumed_run_equals_uninterrupted(data, tmp_path, monkeypatch, where):
    """Ctrl-C in the middle of a step; rerun: one chain, no step lost or repeated. Interrupted in the
    log-density's Python call of the default moves (the pilot's mixture, which the rerun reads back from the
    file), or, with the ensemble moves alone, while a compiled block of steps draws its random numbers (the
    block's steps are run, the first one kept: each step's random state is stored, so the rerun continues
    from there)."""
    from bayes_bw import _independence, _run

    kw = dict(SHORT, seed=4, max_steps=250, log_likelihood=False)
    if where == "compiled block":
        kw["moves"] = "ensemble"  # the compiled blocks run the ensemble moves
    ref = short_run(data, **kw)
    h5 = tmp_path / "chain.h5"
    calls = {"n": 0, "counting": where != "log-density call"}
    if where == "log-density call":
        # the sampler's log-density call after the pilot: the start, then one call per independence step, two
        # per DE step and four per snooker step (1.28 per step on average): in step ~120
        owner, name, nth = SampledTarget, "__call__", 155
        real_pilot = _independence.run_pilot

        def pilot_then_count(*args, **kwargs):
            out = real_pilot(*args, **kwargs)
            calls["counting"] = True
            return out

        monkeypatch.setattr(_independence, "run_pilot", pilot_then_count)
    else:
        owner, name, nth = _run, "_draw", 2  # one call per block: the steps 101-200
    original = getattr(owner, name)

    def interrupting(*args):
        calls["n"] += calls["counting"]
        if calls["n"] == nth:
            os.kill(os.getpid(), signal.SIGINT)
        return original(*args)

    monkeypatch.setattr(owner, name, interrupting)
    with pytest.raises(KeyboardInterrupt):
        sample(data, backend=h5, **kw)
    monkeypatch.setattr(owner, name, original)
    stored = emcee.backends.HDFBackend(str(h5), name="bayes_bw", read_only=True)
    # interrupted between the checks at steps 100 and 200, the completed steps kept
    assert 100 < stored.iteration < 200
    # the backend stores the sampling coordinates; in the paper's parameters they are the reference chain
    co = default_coordinates(ref.log_posterior.prior, ref.log_posterior.data_scale)
    u = stored.get_chain()
    np.testing.assert_array_equal(co.from_sampling(u.reshape(-1, 7)).reshape(u.shape), ref.chain[: stored.iteration])
    res = short_run(data, backend=h5, **kw)
    assert res.resumed and res.chain.shape == ref.chain.shape
    np.testing.assert_array_equal(res.chain, ref.chain)  # nothing lost, nothing repeated
    np.testing.assert_array_equal(res.log_prob, ref.log_prob)
    np.testing.assert_array_equal(res.acceptance, ref.acceptance)
    # a finished chain is not extended by a rerun with the same cap
    again = short_run(data, backend=h5, **kw)
    assert again.n_steps == 250


def test_backend_of_another_problem_is_refused(data, tmp_path):
    h5 = tmp_path / "chain.h5"
    short_run(data, backend=h5, seed=1, max_steps=100, log_likelihood=False)
    with pytest.raises(ValueError, match="different problem"):
        sample(canonical(22), backend=h5, **dict(SHORT, seed=1, max_steps=100))
    with pytest.raises(ValueError, match=r"\.h5"):
        sample(data, backend=tmp_path / "chain.txt", **SHORT)


# -- the pilot -------------------------------------------------------------------------
def _attr_json(res, key):
    v = res.idata.posterior.attrs[key]
    return json.loads(v) if isinstance(v, str) else v


def test_default_moves_run_the_pilot_and_record_it(data):
    """The default: the pilot's t fits the canonical posterior (measured k_hat -0.03 to 0.40, efficiency
    0.59-0.73 on seeds 0-2 of the bundled record), 80 % of the steps are independence proposals, and the
    chain, which starts where the pilot ended, converges within 1000 steps (400-600 measured)."""
    from bayes_bw._independence import K_HAT_MAX, MIN_ESS_FRACTION, PILOT_STEPS

    res = sample(data, start=CANONICAL_TRUTH, progress=False, seed=2, log_likelihood=False, max_steps=1000)
    pilot = _attr_json(res, "pilot")
    assert pilot["independence"] and pilot["steps"] == PILOT_STEPS
    assert pilot["k_hat"] < K_HAT_MAX and pilot["ess_fraction"] >= MIN_ESS_FRACTION
    assert _attr_json(res, "moves") == ["IndependenceMove:0.8", "DEMove:0.16", "DESnookerMove:0.04"]
    assert res.summary_dict()["pilot"] == pilot and res.summary_dict()["moves"] == _attr_json(res, "moves")
    assert res.converged and res.n_steps <= 1000
    # the chain's start is the pilot's end, not the ball around the start point
    assert np.max(np.abs(res.start[:, 0] / CANONICAL_TRUTH["c"] - 1)) > 0.02


def test_ensemble_moves_have_no_pilot(data):
    res = short_run(data, seed=2, max_steps=100, log_likelihood=False, moves="ensemble")
    assert _attr_json(res, "pilot") is None
    assert _attr_json(res, "moves") == ["DEMove:0.8", "DESnookerMove:0.2"]


@pytest.mark.parametrize("stored, match", [
    ("{", "the stored pilot is not valid JSON"),
    (json.dumps({"independence": True, "mean": [0.0] * 7, "scale": [[1.0] * 7] * 7}), "positive definite"),
    (json.dumps({"independence": 1}), "'independence' must be true or false"),
])
def test_tampered_pilot_in_a_backend_is_refused(data, tmp_path, stored, match):
    """A backend file is untrusted: a pilot that does not read back is refused, naming the file."""
    import h5py

    h5 = tmp_path / "chain.h5"
    short_run(data, backend=h5, seed=1, max_steps=100, log_likelihood=False)
    with h5py.File(h5, "a") as f:
        f["bayes_bw"].attrs["bayes_bw_pilot"] = stored
    with pytest.raises(ValueError, match=r"chain\.h5.*" + match):
        sample(data, backend=h5, **dict(SHORT, seed=1, max_steps=200))


# -- results -------------------------------------------------------------------------
def test_inference_data_groups_and_shapes(short, data):
    idata = short.idata
    groups = set(idata.groups())
    assert {"posterior", "sample_stats", "observed_data", "constant_data", "log_likelihood",
            "posterior_predictive"} <= groups
    n_draws = len(range(short.burn, short.n_steps, short.thin))
    assert short.draws.shape == (32, n_draws, 7)
    # the pointwise log-likelihood: every thin-th kept draw, thin = floor(draws / min ESS bulk) or more when
    # the draws would exceed LL_MAX_DRAWS or the values LL_MAX_VALUES
    from bayes_bw.sampler import LL_MAX_DRAWS, LL_MAX_VALUES

    thin = idata.posterior.attrs["log_likelihood_thin"]
    ess = short.summary()["ess_bulk"].min()
    assert thin == max(1, int(32 * n_draws // ess), math.ceil(32 * n_draws / LL_MAX_DRAWS),
                       math.ceil(32 * n_draws * data.n_samples / LL_MAX_VALUES))
    idx = np.arange(0, n_draws, thin)
    assert idata.log_likelihood["z"].shape == (32, idx.size, data.n_samples)
    np.testing.assert_array_equal(idata.log_likelihood["draw"].values, idx)
    assert idata.posterior_predictive["z"].shape == (32, n_draws, data.n_samples)
    np.testing.assert_array_equal(idata.observed_data["z"].values, data.z)
    np.testing.assert_array_equal(idata.constant_data["t"].values, data.t)
    np.testing.assert_array_equal(idata.constant_data["x"].values, data.x)
    # the kept draws are the chain after burn-in, thinned, walkers as chains
    np.testing.assert_array_equal(short.draws, np.transpose(short.chain[short.burn :: short.thin], (1, 0, 2)))
    # log-probability of the draws: log prior + the stored pointwise log-likelihood. Stored as float32
    # rounded to 2^-14: each of the N = 667 values is off by <= 2^-15 (plus float32's 2^-24 relative of
    # |ll_k| <~ 10, 6e-7), so the sum is off by <= 667 * (3.1e-5 + 6e-7) = 0.021; atol 0.03.
    lp = short.log_posterior
    sub = short.draws[:, idx].reshape(-1, 7)
    assert idata.log_likelihood["z"].dtype == np.float32
    ll = idata.log_likelihood["z"].values.astype(float).reshape(-1, data.n_samples).sum(axis=1)
    np.testing.assert_allclose(ll + lp.prior(sub), idata.sample_stats["lp"].values[:, idx].ravel(), rtol=0,
                               atol=0.03)
    acc = idata.sample_stats["acceptance_rate"].values
    # a walker moved <=> its proposal was accepted (a proposal equal to the position has probability 0):
    # emcee's acceptance count is the number of moves, exactly
    prev = np.concatenate([short.start[None], short.chain[:-1]])
    moved = np.any(short.chain != prev, axis=2)  # (n_steps, n_walkers)
    np.testing.assert_allclose(moved.mean(axis=0), short.acceptance, rtol=0, atol=1e-12)
    # the per-draw acceptance is the fraction of moves since the previous kept draw
    idx = np.arange(short.burn, short.n_steps, short.thin)
    expected = np.array([moved[max(i - short.thin + 1, 0) : i + 1].mean(axis=0) for i in idx]).T
    np.testing.assert_allclose(acc, expected, rtol=0, atol=1e-12)


def test_default_floor_follows_the_noise_level(short, data):
    """sigma0 = 0.06 eps_ref rms(z), eps_ref = sqrt(sum (z - z_hat)^2 / sum z_hat^2) at the default two-stage
    estimate (z_hat its simulation on the run's input model), whatever the start: recomputed here."""
    from bayes_bw.estimate import estimate
    from bayes_bw.sampler import estimate_bounds

    lp = short.log_posterior
    # the default estimate searches the prior's outer box (in the record's units), as the sampler's does
    bounds = {"bounds": estimate_bounds(lp.prior)} if lp.prior.scaled else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = estimate(data, model=lp.model, excitation=lp.excitation, z0=lp.z0, noise=lp.noise.name, **bounds)
    z_hat = lp.model.simulate_batch(est.params.to_array()[None, :], lp.excitation)[0]
    eps_ref = np.sqrt(np.sum((data.z - z_hat) ** 2) / np.sum(z_hat**2))
    rms = np.sqrt(np.mean(data.z**2))
    assert lp.sigma0 == pytest.approx(0.06 * eps_ref * rms, rel=1e-9)


def test_summary_table_and_dict(short):
    df = short.summary()
    assert list(df.columns) == ["mean", "sd", "hdi_low", "hdi_high", "mcse_mean", "mcse_sd", "ess_bulk",
                                "ess_tail", "r_hat", "tau", "acceptance"]
    flat = short.flat_samples()
    np.testing.assert_allclose(df["mean"], flat.mean(axis=0), rtol=1e-10)
    np.testing.assert_allclose(df["sd"], flat.std(axis=0, ddof=1), rtol=1e-6)
    # a 90 % HDI holds 90 % of the draws
    inside = np.mean((flat >= df["hdi_low"].to_numpy()) & (flat <= df["hdi_high"].to_numpy()), axis=0)
    assert np.all(np.abs(inside - 0.9) < 0.01)
    d = json.loads(json.dumps(short.summary_dict()))
    assert set(d["params"]) == set(NAMES)
    for name in NAMES:  # every value is the table's
        for key in ("mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "ess_tail", "r_hat", "mcse_mean", "tau"):
            assert d["params"][name][key] == float(df.loc[name, key]), (name, key)
    assert d["hdi_prob"] == 0.9 and d["n_steps"] == 200 and d["tau"] == pytest.approx(short.tau.max())
    assert d["wall_s"] == short.wall_s and d["n_draws"] == flat.shape[0] and d["burn"] == short.burn


def test_pointwise_log_likelihood_supports_loo(short, data):
    with warnings.catch_warnings():  # Pareto-k warnings: 200 steps give noisy k estimates
        warnings.simplefilter("ignore", UserWarning)
        loo = _arviz.loo(short.idata)
    # elpd_loo is close to the summed pointwise log-likelihood at the posterior mean (within the
    # effective number of parameters, about 7, and a few units of Monte Carlo noise)
    lp = short.log_posterior
    at_mean = float(lp.log_likelihood(short.flat_samples().mean(axis=0)[None])[0])
    assert np.isfinite(loo.elpd_loo) and 0 < at_mean - loo.elpd_loo < 20
    assert loo.n_data_points == data.n_samples


def test_netcdf_round_trip_is_atomic(short, tmp_path):
    path = short.to_netcdf(tmp_path / "posterior.nc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["posterior.nc"]  # no temporary file left
    back = _arviz.from_netcdf(path)
    np.testing.assert_array_equal(_arviz.posterior_array(back, NAMES), short.draws)
    attrs = _arviz.attrs(back)
    assert attrs["names"] == list(NAMES) and attrs["n_steps"] == 200 and attrs["model"] == "present"
    np.testing.assert_allclose(attrs["tau"], short.tau)


def test_the_run_records_its_likelihood(short, tmp_path):
    """posterior.nc says which likelihood was sampled, in the likelihood's own words."""
    back = _arviz.attrs(_arviz.from_netcdf(short.to_netcdf(tmp_path / "posterior.nc")))
    assert back["likelihood"] == short.log_posterior.describe()
    assert back["likelihood"]["name"] == short.likelihood == short.summary_dict()["likelihood"] == "conditional"


def test_fixed_eps_drops_the_coordinate(data):
    res = short_run(data, eps=0.05, seed=2, max_steps=100, log_likelihood=False)
    assert res.names == NAMES[:6] and res.chain.shape[2] == 6


def test_bouc_wen_model_samples_its_four_parameters(data):
    res = short_run(data, model="bw", start={"alpha": 1.0, "beta": 0.8, "gamma": 0.2, "n": 3.0}, seed=2,
                    max_steps=100, log_likelihood=False)
    assert res.names == ("alpha", "beta", "gamma", "n", "eps") and res.chain.shape == (100, 32, 5)
    assert np.all(np.isfinite(res.log_prob))


# -- starting points ----------------------------------------------------------------------
def test_start_ball_from_estimate_and_fallback_to_prior(data):
    lp = LogPosterior.from_data(data, excitation=data.excitation())
    rng = np.random.default_rng(0)
    sd = np.array([0.002, 0.02, 0.005, 0.03, 0.03, 0.1])
    est = SimpleNamespace(params=GeneralizedBoucWen().params(CANONICAL_TRUTH), cov=np.diag(sd**2), converged=True)
    pos, source = initial_positions(lp, est, 2000, rng)
    assert source == "estimate" and np.all(np.isfinite(lp(pos)))
    np.testing.assert_allclose(pos[:, :6].std(axis=0), sd, rtol=0.1)  # scaled by the covariance
    np.testing.assert_allclose(pos[:, :6].mean(axis=0), TRUTH[:6], atol=4 * sd.max() / np.sqrt(2000))
    assert abs(np.median(pos[:, 6]) - 0.05) < 0.005  # eps starts at its moment estimate
    failed = SimpleNamespace(params=None, cov=None, converged=False, message="diverged")
    with pytest.warns(ConvergenceWarning, match="did not converge"):
        pos, source = initial_positions(lp, failed, 32, rng)
    assert source == "prior" and np.all(np.isfinite(lp(pos)))
    # prior draws are spread over the prior box, not a ball
    assert np.ptp(pos[:, 5]) > 3.0


# -- command line ------------------------------------------------------------------------
def test_cli_sample_writes_the_run_directory(data, tmp_path, capsys):
    csv = tmp_path / "data.csv"
    data.to_csv(csv)
    out = tmp_path / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        rc = main(["sample", str(csv), "-o", str(out), "--max-steps", "100", "--no-progress", "--seed", "3"])
    assert rc == 3  # stopped at --max-steps without meeting the rule; the files are still written
    # by default no pointwise log-likelihood (N values per draw, most of the file): only on request
    assert "log_likelihood" not in _arviz.from_netcdf(out / "posterior.nc").groups()
    names = sorted(p.name for p in out.iterdir())
    assert names == ["corner.png", "loop.png", "posterior.nc", "summary.csv", "summary.json", "trace.png"]
    summ = json.loads((out / "summary.json").read_text())
    assert set(summ["params"]) == set(NAMES) and summ["n_steps"] == 100 and summ["hdi_prob"] == 0.9
    for key in ("tau", "wall_s"):
        assert isinstance(summ[key], float)
    header = (out / "summary.csv").read_text().splitlines()[0]
    assert header.startswith("param,mean,sd,hdi_low,hdi_high")
    assert "posterior of the present model" in capsys.readouterr().out


def test_cli_fit_without_data_uses_the_bundled_dataset(tmp_path, capsys):
    out = tmp_path / "fit"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        rc = main(["fit", "-o", str(out), "--max-steps", "100", "--no-progress", "--no-plots", "--json"])
    assert rc == 3  # 100 steps: not converged, so exit status 3 -- with every file written
    assert "not converged" in (out / "report.html").read_text()
    est = json.loads((out / "estimate.json").read_text())
    assert est["model"] == "present" and set(est["params"]) == set(NAMES[:6])
    summ = json.loads(capsys.readouterr().out)
    assert summ["start"] == "estimate"
    assert (out / "posterior.nc").is_file() and (out / "summary.json").is_file()


def test_cli_fit_that_converges_exits_0(tmp_path, capsys):
    """The counterpart of the exit status 3 above: a chain that meets its rule exits 0 (about 10 s of sampling)."""
    out = tmp_path / "fit"
    rc = main(["fit", "-o", str(out), "--no-progress", "--no-plots", "--json"])
    summ = json.loads(capsys.readouterr().out)
    assert summ["converged"] is True and rc == 0
    assert "not converged" not in (out / "report.html").read_text()


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--walkers", "6"], "n_walkers must be at least"),
        (["--eps", "-1"], r"eps must be in \(0, 10\]"),
        (["--prior", "n=6:1"], "low < high"),
        (["--prior", "n6"], "NAME=LOW:HIGH"),
    ],
)
def test_cli_bad_input_one_line_exit_2(data, tmp_path, capsys, extra, match):
    csv = tmp_path / "data.csv"
    data.to_csv(csv)
    rc = main(["sample", str(csv), "-o", str(tmp_path / "run"), "--no-progress", *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and match.split()[0] in err


def test_cli_missing_file_exit_2(tmp_path, capsys):
    rc = main(["sample", str(tmp_path / "nope.csv"), "-o", str(tmp_path / "run")])
    assert rc == 2 and "not found" in capsys.readouterr().err


# -- burn-in: walkers that arrive late -----------------------------------------------
def test_arrival_is_the_first_step_of_the_last_walker_in_the_bulk():
    from bayes_bw.sampler import _arrival, _kept_part, _late_walkers

    lp = np.zeros((100, 4))
    lp[:37, 3] = -50.0  # walker 3 reaches the median of the second half (0) at step 37
    assert _arrival(lp) == 37 and _late_walkers(lp) == []
    chain = np.random.default_rng(0).standard_normal((100, 4, 2))
    burn, _, _ = _kept_part(chain, np.array([3.0, 3.0]), _arrival(lp))
    assert burn == 37  # more than 2 tau = 6
    lp[:80, 2] = -50.0  # walker 2 arrives only at step 80: late
    assert _arrival(lp) == 80 and _late_walkers(lp) == [2]
    assert _kept_part(chain, np.array([3.0, 3.0]), _arrival(lp))[0] == 50  # at most half the chain
    lp[:, 1] = -50.0  # walker 1 never arrives
    assert _arrival(lp) == 100 and _late_walkers(lp) == [1, 2]


def test_a_walker_stuck_in_another_mode_is_not_converged():
    # one walker of 32 started at c = 0.079, eps = 0.02 (truth 0.05, 0.01) stays in a secondary mode
    # (c ~ 0.12); the stopping rule must not call that converged, and the message names the walker
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.01, seed=21)
    th = TRUTH.copy()
    th[6] = 0.01
    p0 = th * (1 + 0.002 * np.random.default_rng(0).standard_normal((32, 7)))
    p0[23, 0], p0[23, 6] = 0.079, 0.02
    with pytest.warns(ConvergenceWarning, match=r"walker\(s\) 23 did not reach the bulk"):
        res = sample(data, start=p0, seed=3, progress=False, log_likelihood=False, max_steps=3000)
    assert not res.converged


def _emcee_snooker_corrected():
    """emcee's ``DESnookerMove`` with the correction of emcee pull request 531 (unit vector ``delta / |delta|``,
    acceptance factor ``(d - 1) log(|q - z| / |delta|)``), in emcee's own per-walker loop: the reference of
    the run loop's array version."""
    import emcee

    class Snooker(emcee.moves.DESnookerMove):
        def get_proposal(self, s, c, random):
            Nc = list(map(len, c))
            ndim = s.shape[1]
            q = np.empty_like(s)
            metropolis = np.empty(len(s), dtype=np.float64)
            for i in range(len(s)):
                w = np.array([c[j][random.randint(Nc[j])] for j in range(3)])
                random.shuffle(w)
                z, z1, z2 = w
                delta = s[i] - z
                norm = np.linalg.norm(delta)
                u = delta / norm
                q[i] = s[i] + u * self.gammas * (np.dot(u, z1) - np.dot(u, z2))
                metropolis[i] = np.log(np.linalg.norm(q[i] - z)) - np.log(norm)
            return q, (ndim - 1.0) * metropolis

    return Snooker()


def test_array_moves_give_emcees_chain():
    """The run loop's DE and DE-snooker moves and its Ensemble (arrays instead of emcee's per-walker Python
    loops) against emcee's own classes (independent code; the snooker with the correction of
    :func:`_emcee_snooker_corrected`): same seed, the same chain, log-probabilities and
    acceptances bit for bit, over 400 steps of the default mixture and of each move alone, on a correlated
    7-d Gaussian with a hard wall (-inf outside |x| < 3: rejected proposals) and 32 walkers."""
    import emcee

    from bayes_bw import _run

    rng = np.random.default_rng(2)
    a = rng.standard_normal((7, 7))
    prec = a @ a.T + 7 * np.eye(7)

    def log_density(x):
        lp = -0.5 * np.einsum("ij,jk,ik->i", x, prec, x)
        return np.where(np.all(np.abs(x) < 3, axis=1), lp, -np.inf)

    log_density.ndim = 7
    p0 = 0.1 * rng.standard_normal((32, 7))
    # 26 walkers: sub-ensembles of 7 and 6 walkers (13 for DE), whose randint(n) reject some 32-bit words (the
    # replay of the snooker's masked rejection); with 32 walkers (8 and 16) no word is rejected there
    mixtures = {"default": (_run.default_moves(), [(emcee.moves.DEMove(), 0.8), (_emcee_snooker_corrected(), 0.2)]),
                "DE": (_run.DEMove(), emcee.moves.DEMove()),
                "snooker": (_run.DESnookerMove(), _emcee_snooker_corrected()),
                "snooker, 26 walkers": (_run.DESnookerMove(), _emcee_snooker_corrected()),
                "DE, 26 walkers": (_run.DEMove(), emcee.moves.DEMove())}
    for name, (ours, theirs) in mixtures.items():
        runs = []
        nw = 26 if "26" in name else 32
        for moves, cls in ((ours, _run.Ensemble), (theirs, emcee.EnsembleSampler)):
            saved = np.random.get_state()  # noqa: NPY002
            np.random.seed(11)  # noqa: NPY002
            sampler = cls(nw, 7, log_density, moves=moves, vectorize=True)
            np.random.set_state(saved)  # noqa: NPY002
            state = sampler.run_mcmc(p0[:nw], 150, progress=False)
            sampler.run_mcmc(state, 250, progress=False, skip_initial_state_check=True)  # continued, as the run loop
            runs.append(sampler)
        assert 0.05 < np.mean(runs[1].acceptance_fraction) < 0.95, name
        np.testing.assert_array_equal(runs[0].get_chain(), runs[1].get_chain(), err_msg=name)
        np.testing.assert_array_equal(runs[0].get_log_prob(), runs[1].get_log_prob(), err_msg=name)
        np.testing.assert_array_equal(runs[0].backend.accepted, runs[1].backend.accepted, err_msg=name)
        for a, b in zip(runs[0].random_state, runs[1].random_state):  # the generator ends in the same state
            np.testing.assert_array_equal(a, b)
        for a, b in zip(runs[0].backend.random_state, runs[1].backend.random_state):
            np.testing.assert_array_equal(a, b)


def test_compiled_blocks_give_emcees_chain(data, monkeypatch):
    """The compiled blocks of steps (the DE half-steps, log-density included, in one compiled call; the snooker
    steps and the log-density's Python cases handed back) against emcee's own EnsembleSampler, DE move and
    the corrected snooker of :func:`_emcee_snooker_corrected` (independent code) on the canonical compiled
    log-density: the same chain, log-probabilities, acceptances
    and final random state, bit for bit, over 120 + 180 steps (two calls, as the run loop makes them). The
    cases: 32 walkers near the posterior, the default mixture; 33 walkers (sub-ensembles of 17 and 16), DE
    alone, under a narrow prior on n (proposals outside the support: the Python path of the log-density);
    32 walkers at alpha, beta and gamma three times the truth's (6 substeps per sample, against 2 there), one
    at 3.5 times (7 substeps: the plan starts on the default grid, half-steps switch to the 6-substep grid,
    or need two grids with that walker's row: the Python path). Each case must take the path it is there for
    (counted)."""
    import emcee

    from bayes_bw import _run

    taken = {"python half": 0, "grid": 0, "snooker": 0}

    def counting(fn, key):
        def wrapped(*a, **k):
            taken[key] += 1
            return fn(*a, **k)
        return wrapped

    monkeypatch.setattr(_run, "_python_de_half", counting(_run._python_de_half, "python half"))
    monkeypatch.setattr(_run, "_python_snooker_step", counting(_run._python_snooker_step, "snooker"))
    monkeypatch.setattr(_run.BlockPlan, "use_grid", counting(_run.BlockPlan.use_grid, "grid"))
    fma_check = _run._fma_dot_matches
    cases = {"near, default mixture": (32, None, 0.002, True, "snooker"),
             "near, default mixture, snooker proposal in numpy": (32, None, 0.002, True, "snooker"),
             "narrow n prior, DE, 33 walkers": (33, {"n": (2.95, 3.05)}, 0.002, False, "python half"),
             "other grids, default mixture": (32, None, 0.002, True, "grid")}
    for name, (nw, priors, spread, mixture, path) in cases.items():
        lp = LogPosterior.from_data(data, priors=priors)
        target = SampledTarget(lp, default_coordinates(lp.prior, lp.data_scale))
        assert target.compiled is not None
        rng = np.random.default_rng(3)
        theta = TRUTH * (1 + spread * rng.standard_normal((nw, 7)))
        if priors:
            theta[:, 5] = np.clip(theta[:, 5], 2.96, 3.04)
        if path == "grid":
            theta[:, 2:5] *= 3.0
            theta[0, 2:5] *= 3.5 / 3.0
        p0 = target.to_sampling(theta)
        before = dict(taken)
        # the compiled snooker proposal where the compiled dot is numpy's (checked), else numpy's own
        monkeypatch.setattr(_run, "_fma_dot_matches", (lambda nd: False) if "in numpy" in name else fma_check)
        runs = []
        for cls, moves in ((_run.Ensemble, _run.default_moves() if mixture else _run.DEMove()),
                           (emcee.EnsembleSampler, [(emcee.moves.DEMove(), 0.8), (_emcee_snooker_corrected(), 0.2)]
                            if mixture else emcee.moves.DEMove())):
            saved = np.random.get_state()  # noqa: NPY002
            np.random.seed(17)  # noqa: NPY002
            sampler = cls(nw, 7, target, moves=moves, vectorize=True)
            np.random.set_state(saved)  # noqa: NPY002
            state = sampler.run_mcmc(p0, 120, progress=False)
            sampler.run_mcmc(state, 180, progress=False, skip_initial_state_check=True)
            runs.append(sampler)
        assert taken[path] > before[path], (name, path)
        np.testing.assert_array_equal(runs[0].get_chain(), runs[1].get_chain(), err_msg=name)
        np.testing.assert_array_equal(runs[0].get_log_prob(), runs[1].get_log_prob(), err_msg=name)
        np.testing.assert_array_equal(runs[0].backend.accepted, runs[1].backend.accepted, err_msg=name)
        assert 0 < np.mean(runs[1].acceptance_fraction) < 1, name
        for a, b in zip(runs[0].random_state, runs[1].random_state):
            np.testing.assert_array_equal(a, b)


def test_compiled_snooker_proposal_equals_the_reference():
    """The compiled snooker proposal (_snooker_q, the metropolis term's log in numpy) against
    :func:`_emcee_snooker_corrected` (independent code: emcee's Python loop over walkers with np.dot and
    np.linalg.norm, its unit vector and Jacobian corrected),
    same generator state: the same proposals and log factors bit for bit, for 4 sub-ensembles of 8 and of
    7/6 walkers (26: randint rejections), 7 and 9 coordinates. Only where the compiled in-order fused dot is
    this machine's numpy dot (else the sampler keeps numpy's proposal, and so does this test's subject)."""
    from bayes_bw import _run

    rng = np.random.default_rng(8)
    for nw, nd in ((32, 7), (26, 7), (32, 9)):
        if not _run._fma_dot_matches(nd):
            pytest.skip("the compiled dot is not numpy's dot on this machine: the snooker proposal stays in numpy")
        coords = rng.standard_normal((nw, nd)) * np.exp(rng.uniform(-3, 3, nd))
        groups = [np.arange(j, nw, 4) for j in range(4)]
        for split in range(4):
            walkers = groups[split]
            others = [g for j, g in enumerate(groups) if j != split]
            r1, r2 = np.random.RandomState(split), np.random.RandomState(split)  # noqa: NPY002
            want_q, want_f = _emcee_snooker_corrected().get_proposal(coords[walkers], [coords[g] for g in others], r1)
            chosen, perm = _run._snooker_draws(r2, walkers.size, [g.size for g in others])
            offsets = np.cumsum([0] + [g.size for g in others])[:-1]
            zrows = np.concatenate(others)[offsets[perm] + np.take_along_axis(chosen, perm, axis=1)]
            q, a, b = np.empty((walkers.size, nd)), np.empty(walkers.size), np.empty(walkers.size)
            _run._snooker_q(coords, walkers, zrows, 1.7, q, a, b)
            np.testing.assert_array_equal(q, want_q)
            np.testing.assert_array_equal((nd - 1.0) * (np.log(a) - np.log(b)), want_f)
            assert r1.randint(2**31) == r2.randint(2**31)  # the same draws consumed


@pytest.mark.parametrize("which", ["default", "snooker"])
def test_moves_keep_a_gaussian_invariant(which):
    """The default mixture and the snooker alone sample a correlated 7-d Gaussian with its covariance.

    Whitened by the Cholesky factor of the covariance, every coordinate has variance 1. 32 walkers, 4000
    steps, the first 500 dropped: 112,000 draws at an integrated autocorrelation time of about 25 steps
    (mixture) and 80 (snooker alone), i.e. about 4,500 and 1,400 effective draws, so one variance carries a
    standard error of sqrt(2 / ESS) = 0.021 and 0.038 and the mean of the seven 0.008 and 0.014 (the
    whitened coordinates are independent). The tolerances, 0.05 on the mean and 0.15 on each coordinate, are
    4 to 7 standard errors. emcee 3.1.6's snooker (see :class:`bayes_bw._run.DESnookerMove`) gives a mean
    variance of 0.82 in the mixture and 0.57 alone on this target (seeds as here), far outside.
    """
    from bayes_bw import _run

    rng = np.random.default_rng(2)
    a = rng.standard_normal((7, 7))
    cov = np.linalg.inv(a @ a.T + 7 * np.eye(7))
    chol = np.linalg.cholesky(cov)
    prec = np.linalg.inv(cov)

    def log_density(x):
        return -0.5 * np.einsum("ij,jk,ik->i", x, prec, x)

    moves = _run.default_moves() if which == "default" else _run.DESnookerMove()
    saved = np.random.get_state()  # noqa: NPY002
    np.random.seed(3)  # noqa: NPY002
    try:
        sampler = _run.Ensemble(32, 7, log_density, moves=moves, vectorize=True)
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    sampler.run_mcmc((chol @ rng.standard_normal((7, 32))).T, 4000, progress=False)
    draws = sampler.get_chain(discard=500).reshape(-1, 7)
    var = np.linalg.solve(chol, draws.T).var(axis=1)
    assert abs(var.mean() - 1) < 0.05, var
    np.testing.assert_allclose(var, 1.0, atol=0.15)


def test_ess_rhat_equals_arviz():
    """The checks' vectorised bulk ESS and rank R-hat against arviz's (independent code, one coordinate at a
    time): AR(1) chains (phi 0.3 and 0.95, so Geyer's sequence is cut early and late), rounded values (ties:
    average ranks), a constant coordinate and a NaN draw, odd and even draw counts, 2 and 32 chains. Agreement
    to 1e-12 relative: the same sums in another order (measured 4e-15)."""
    from bayes_bw import _arviz
    from bayes_bw.diagnostics import ess_rhat

    rng = np.random.default_rng(4)
    for n_chain, n_draw in ((2, 4), (2, 37), (32, 150), (32, 301)):
        x = np.zeros((n_chain, n_draw, 5))
        e = rng.standard_normal(x.shape)
        for i in range(1, n_draw):
            x[:, i] = np.array([0.3, 0.95, 0.95, 0.0, 0.3]) * x[:, i - 1] + e[:, i]
        x[:, :, 2] = np.round(x[:, :, 2], 0)
        x[:, :, 3] = 1.5
        x[0, 1, 4] = np.nan
        with np.errstate(invalid="ignore", divide="ignore"):  # arviz: R-hat 0 / 0 for the constant one
            want = _arviz.ess_rhat(x)
        got = ess_rhat(x)
        for w, g in zip(want, got):
            np.testing.assert_array_equal(np.isnan(g), np.isnan(w))
            np.testing.assert_allclose(g[~np.isnan(w)], w[~np.isnan(w)], rtol=1e-12)
        assert np.isnan(got[0][4]) and np.isnan(got[1][4]) and got[0][3] == n_chain * 2 * (n_draw // 2)


def test_integrated_time_equals_emcees_estimator():
    """The batched FFT estimate against emcee's own (independent code: one complex FFT per walker), on AR(1)
    chains of three lengths and a constant coordinate (NaN in both)."""
    import emcee

    from bayes_bw.diagnostics import integrated_time

    rng = np.random.default_rng(0)
    for n in (50, 640, 1500):
        x = np.zeros((n, 8, 3))
        e = rng.standard_normal((n, 8, 3))
        for i in range(1, n):
            x[i] = np.array([0.5, 0.9, 0.97]) * x[i - 1] + e[i]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = emcee.autocorr.integrated_time(x, c=5, tol=0, quiet=True)
        np.testing.assert_allclose(integrated_time(x), ref, rtol=1e-12)
    const = np.ones((100, 8, 1))
    assert np.isnan(integrated_time(const)[0])


def test_point_start_at_the_bound_of_a_log_sampled_parameter_gives_a_full_ball(data):
    """A start at c = 2.9e-17 (where a failed two-stage estimate of a Bouc-Wen record ended): the ball is drawn
    around c moved up to 0.1 % of its prior width, so the walkers span every coordinate (at c itself the log is
    -inf and every walker got c = 0 exactly, which emcee refuses: 'Initial state has a large condition number')."""
    from bayes_bw._start import LOG_BOUND_MARGIN

    lp = LogPosterior.from_data(data, excitation=data.excitation())
    co = default_coordinates(lp.prior, lp.data_scale)
    start = dict(CANONICAL_TRUTH, c=2.9e-17)
    pos, source = initial_positions(lp, start, 32, np.random.default_rng(3), coordinates=co)
    assert source == "point" and np.all(np.isfinite(lp(pos)))
    floor = lp.prior.low[0] + LOG_BOUND_MARGIN * (lp.prior.high[0] - lp.prior.low[0])
    assert np.all(pos[:, 0] > 0) and np.unique(pos[:, 0]).size == 32
    assert 0.9 * floor < np.median(pos[:, 0]) < 1.1 * floor
    u = co.to_sampling(pos)
    assert np.linalg.matrix_rank(u - u.mean(axis=0)) == pos.shape[1]  # the walkers span all seven coordinates

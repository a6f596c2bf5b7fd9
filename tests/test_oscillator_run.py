"""Force-driven oscillators through the main commands: estimate, fit (run directory, report), predict, validate.

The records are two periods of a 512-sample multisine of the benchmark's class
(5-150 Hz, rms 50 N at 750 Hz), simulated at 3.75 kHz (5 integration points
per sample, which the fits use too, for speed) with the benchmark's noise sd
8e-6 m on y. One run directory (three free parameters and the sampled sd of
the default additive noise, 8 walkers, 150 steps: not converged by design,
exit status 3) serves the tests of its files, its reload, the report and the
predictions.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from bayes_bw import _arviz
from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.cli import main
from bayes_bw.force_record import ForceRecord, write_force_csv
from bayes_bw.oscillator_fit import fit_oscillator
from bayes_bw.oscillator_posterior import OSCILLATOR_RUN_FILES, sample_oscillator, sample_oscillator_posterior
from bayes_bw.report.oscillator import load_oscillator_run

R = 5
PERIOD, PERIODS = 512, 2
FIX = "mass=2,damping=10,stiffness=5e4,n=1"
TRUTH = {"model": "oscillator-bw", "params": dict(hb.TRUTH), "noise_sd": hb.NOISE_SD}


def _record(noise_seed: int, name: str, periods: int = PERIODS) -> ForceRecord:
    fine = hb.multisine(3, period=PERIOD, upsample=R)
    _, y = hb.simulate_fine(np.append(np.tile(fine, periods), fine[0]), upsample=R)
    n = PERIOD * periods
    y = y[:-1] + hb.NOISE_SD * np.random.default_rng(noise_seed).standard_normal(n)
    return ForceRecord(t=np.arange(n) / hb.FS, u=np.tile(fine[::R], periods), y=y, period_samples=PERIOD,
                       truth=TRUTH, name=name)


def _read_csv(path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {h: np.array([float(r[i]) for r in rows[1:]]) for i, h in enumerate(rows[0])}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("osc")
    return {"dir": d, "est": write_force_csv(_record(4, "est"), d / "est.csv"),
            "test": write_force_csv(_record(9, "test"), d / "test.csv")}


@pytest.fixture(scope="module")
def run(files):
    out = files["dir"] / "run"
    rc = main(["fit", str(files["est"]), "--model", "oscillator-bw", "--fix", FIX, "--upsample", str(R),
               "--walkers", "8", "--max-steps", "150", "--seed", "1", "-o", str(out), "--json"])
    return out, rc


def test_estimate_through_the_main_command_and_the_alias(files, capsys):
    est = str(files["est"])
    out_json = files["dir"] / "e.json"
    assert main(["estimate", est, "--model", "oscillator-bw", "--upsample", str(R), "--json", "-o",
                 str(out_json)]) == 0
    got = json.loads(capsys.readouterr().out)
    assert set(got["params"]) == {"alpha", "beta", "gamma", "n", "mass", "damping", "stiffness"}
    for k in ("alpha", "beta", "gamma", "n"):  # 4 standard errors: a miss has probability 6e-5 per parameter
        assert abs(got["params"][k] - hb.TRUTH[k]) <= 4 * got["stderr"][k], k
    assert json.loads(out_json.read_text())["params"] == got["params"]
    assert main(["oscillator-estimate", est, "--upsample", str(R), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"] == got["params"]


def test_fit_writes_a_complete_run_directory(run, files):
    out, rc = run
    assert rc == 3  # 150 steps: one check of the rule (step 100), which needs the tau of an earlier check
    assert set(OSCILLATOR_RUN_FILES) <= {p.name for p in out.iterdir()}
    for name in ("corner.png", "trace.png", "predictive.png", "loop.png"):
        assert (out / name).read_bytes().startswith(b"\x89PNG\r\n\x1a\n"), name
    idata = _arviz.from_netcdf(out / "posterior.nc")
    assert set(idata.posterior.data_vars) == {"alpha", "beta", "gamma", "sigma"}
    assert {"lp", "acceptance_rate"} <= set(idata.sample_stats.data_vars)
    rec = _record(4, "est")
    np.testing.assert_array_equal(idata.observed_data["y"].values, rec.y)
    np.testing.assert_array_equal(idata.constant_data["u"].values, rec.u)
    summ = json.loads((out / "summary.json").read_text())
    assert summ["converged"] is False and summ["fixed"] == {"mass": 2.0, "damping": 10.0, "stiffness": 5e4, "n": 1.0}
    assert summ["noise"]["name"] == "additive" and summ["noise"]["parameters"] == ["sigma"]
    draws = _arviz.posterior_array(idata, ["alpha", "beta", "gamma"]).reshape(-1, 3)
    for j, k in enumerate(("alpha", "beta", "gamma")):
        row = summ["params"][k]
        assert row["mean"] == pytest.approx(draws[:, j].mean(), rel=1e-12)
        assert row["hdi_low"] < row["mean"] < row["hdi_high"] and row["ess_bulk"] > 0 and row["r_hat"] > 0.9
    assert [r[0] for r in csv.reader(open(out / "summary.csv"))][1:] == ["alpha", "beta", "gamma", "sigma"]
    est = json.loads((out / "estimate.json").read_text())
    assert est["kind"] == "oscillator-estimate" and est["settings"]["upsample"] == R
    html = (out / "report.html").read_text()
    assert "Posterior predictive of y and the hysteresis loop" in html and "not converged" in html
    assert html.count("data:image/png;base64,") >= 8
    assert "Two-stage estimate</h2>" not in html  # the oscillator's own estimate section
    assert "additive, sd sampled" in html and "y~_k ~ N(y_k(theta), sigma^2)" in html  # the likelihood line


def test_run_directory_reloads_and_reports(run, files, capsys):
    out, _ = run
    r = load_oscillator_run(out)
    idata = _arviz.from_netcdf(out / "posterior.nc")
    assert r.names == ("alpha", "beta", "gamma", "sigma") and r.fixed["mass"] == 2.0 and r.noise_name == "additive"
    np.testing.assert_array_equal(r.draws, _arviz.posterior_array(idata, r.names))
    assert r.sim_kw == {"interpolation": "fourier", "upsample": R, "substeps": 1}
    np.testing.assert_array_equal(r.truth, [hb.TRUTH[k] for k in r.names[:3]] + [hb.NOISE_SD])
    assert main(["report", str(out), "-o", str(files["dir"] / "again.html"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    checks = {c["check"]: c["ok"] for c in rep["checks"]}
    assert checks["stopping rule"] is False and "predictive coverage" in checks


def test_predict_band_is_ordered_and_covers_a_held_out_record(run, files, capsys):
    """The band of a held-out record (same input, new noise) covers about 90 % of its samples.

    The run samples the noise sd (additive noise), and the band draws each
    posterior draw's noise with that draw's sigma. Tolerance: for a correct
    model the fraction inside is binomial, sd sqrt(0.09 / 1024) = 0.0094;
    the posterior of sigma from the 1024 residuals has relative sd
    1/sqrt(2 * 1024) = 0.022 around an estimate off the truth by as much, which
    moves the coverage by 2 * 1.645 * phi(1.645) = 0.34 per unit, sd 0.0075;
    the quantiles of 400 draws per sample add independent errors that average
    out over the samples. Combined sd 0.012: 4 sd = 0.048. The band's mean
    half-width is 1.645 sigma (8e-6 m) within 10 % (4.5 sd of the sigma
    estimate; the spread of the sigma draws and the parameter uncertainty
    widen it by well under 1 %).
    """
    out, _ = run
    pred = files["dir"] / "pred.csv"
    assert main(["predict", str(out), str(files["test"]), "-o", str(pred)]) == 0
    p = _read_csv(pred)
    assert list(p) == ["t", "y", "y_lo", "y_hi"]
    test = _record(9, "test")
    np.testing.assert_array_equal(p["t"], test.t)
    assert np.all(p["y_lo"] <= p["y"]) and np.all(p["y"] <= p["y_hi"])
    inside = float(np.mean((test.y >= p["y_lo"]) & (test.y <= p["y_hi"])))
    assert abs(inside - 0.9) <= 0.048, inside
    half = float(np.mean(p["y_hi"] - p["y_lo"])) / 2
    assert abs(half / (1.645 * hb.NOISE_SD) - 1) < 0.10, half
    assert main(["validate", str(out), str(files["test"]), "--json"]) == 0
    v = json.loads(capsys.readouterr().out)
    assert v["band_coverage"] == pytest.approx(inside, abs=1e-12)  # the same draws and noise (seed 0)
    # rms of 1024 noise samples of sd 8e-6: relative sd 1/sqrt(2048) = 2.2 %; 10 % is 4.5 sd
    assert abs(v["rms"] / hb.NOISE_SD - 1) < 0.10, v["rms"]
    assert main(["predict", str(out / "estimate.json"), str(files["test"]), "-o", str(pred)]) == 0
    assert list(_read_csv(pred)) == ["t", "y"]


def test_predict_periodic_band_from_a_run(run, files):
    out, _ = run
    one = _record(11, "one", periods=1)
    path = write_force_csv(one, files["dir"] / "one.csv")
    pred = files["dir"] / "one_pred.csv"
    assert main(["predict", str(out), str(path), "-o", str(pred), "--periodic", "--draws", "50"]) == 0
    p = _read_csv(pred)
    assert p["y"].size == PERIOD
    assert np.all(p["y_lo"] <= p["y"]) and np.all(p["y"] <= p["y_hi"])
    # the periodic steady state of the truth is inside the band almost everywhere (the measured y adds noise)
    r = load_oscillator_run(out)
    from bayes_bw.oscillator_fit import predict

    y_ss = predict(dict(hb.TRUTH), one.u, one.dt, periodic=True, upsample=R)
    assert np.mean((y_ss >= p["y_lo"]) & (y_ss <= p["y_hi"])) > 0.99
    assert r.model.name == "oscillator-bw"


def test_a_new_run_replaces_the_run_files_and_keeps_foreign_ones(run, files, tmp_path, capsys):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(run[0], out)
    (out / "notes.txt").write_text("mine")
    rc = main(["fit", str(files["est"]), "--model", "oscillator-bw", "--fix", FIX, "--upsample", str(R),
               "--walkers", "8", "--max-steps", "20", "--no-plots", "-o", str(out)])
    assert rc == 3
    text = capsys.readouterr().out
    assert "removed corner.png, trace.png, predictive.png, loop.png of an earlier run" in text
    names = {p.name for p in out.iterdir()}
    assert not names & {"corner.png", "trace.png", "predictive.png", "loop.png"}
    assert {"posterior.nc", "summary.json", "report.html", "notes.txt"} <= names
    assert json.loads((out / "summary.json").read_text())["n_steps"] == 20
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run.")]  # no staging directory left


def test_stopping_rule_ends_the_chain_when_met():
    """Two free parameters, 8 walkers: tau ~ 9 steps (measured), so 50 tau is reached in ~500 steps of 1500."""
    rec = _record(4, "est")
    fit = fit_oscillator(rec, upsample=R, fix={"mass": 2, "damping": 10, "stiffness": 5e4, "n": 1, "gamma": -1100})
    res = sample_oscillator_posterior(rec, fit, walkers=8, max_steps=1500, check_every=50, min_ess=300,
                                      max_rhat=1.05, seed=0)
    assert res.converged and res.n_steps < 1500 and res.n_steps % 50 == 0
    assert res.n_steps > 50 * np.max(res.tau)
    assert res.draws.shape[0] == 8 and res.summary().loc["beta", "ess_bulk"] >= 300
    # the fixed-length sampler keeps its call
    chain = sample_oscillator(rec, fit, walkers=4, steps=5, seed=0)
    assert chain.chain.shape == (5, 4, 2)


def _tampered(run, tmp_path, name, change):
    out, _ = run
    idata = _arviz.from_netcdf(out / "posterior.nc")
    change(idata)
    d = tmp_path / name
    d.mkdir()
    _arviz.to_netcdf(idata, d / "posterior.nc")
    return d


def _set_attr(key, value):
    def f(idata):
        idata.posterior.attrs[key] = value
    return f


def _nan_draw(idata):
    idata.posterior["beta"].values[0, 0] = math.nan


def _negative_sigma(idata):
    idata.posterior["sigma"].values[0, 0] = -1e-6


@pytest.mark.parametrize("change, message", [
    (_set_attr("noise_sd", -1.0), "'noise_sd' must be a finite number > 0"),
    (_set_attr("names", '["alpha", "c"]'), "'names' must list distinct parameters"),
    (_set_attr("simulation", '{"interpolation": "fourier", "upsample": 1000000, "substeps": 1}'), "'simulation'"),
    (_set_attr("fixed", '{"mass": 2}'), "'fixed' must give the values of exactly"),
    (_set_attr("model", "oscillator-xyz"), "unknown oscillator model"),
    (_nan_draw, "the draws must be finite"),
    (_set_attr("noise", '{"name": "gauss", "parameters": []}'), "'noise' must be an object whose name is one of"),
    (_set_attr("noise", '{"name": "mixed", "parameters": ["eps", "sigma"], "scale": 1e-3}'),
     "the mixed noise samples exactly ['eps', 'sigma']"),
    (_set_attr("noise", '{"name": "additive", "parameters": ["sigma"], "scale": -1.0}'),
     "the scale of the additive noise must be a finite number > 0"),
    (_negative_sigma, "the draws of the noise parameters ['sigma'] must be > 0"),
])
def test_untrusted_run_directory_is_refused_in_one_line(run, files, tmp_path, capsys, change, message):
    d = _tampered(run, tmp_path, "bad", change)
    assert main(["predict", str(d), str(files["test"]), "-o", str(tmp_path / "p.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bayes-bw predict: error:" in err and message in err, err
    assert not (tmp_path / "p.csv").exists()


@pytest.mark.parametrize("argv, message", [
    (["estimate", "{est}"], "is a force-input record (columns t, u, y)"),
    (["fit", "{est}", "-o", "{tmp}/r"], "is a force-input record (columns t, u, y)"),
    (["estimate", "harmonic_3hz_5pct", "--model", "oscillator-bw"], "needs a force-input record"),
    (["fit", "harmonic_3hz_5pct", "--model", "oscillator-present", "-o", "{tmp}/r"], "needs a force-input record"),
    (["fit", "{est}", "--model", "oscillator-bw", "--eps", "0.1", "-o", "{tmp}/r"], "--eps does not apply"),
    (["estimate", "{est}", "--model", "oscillator-bw", "--multistart"], "--multistart does not apply"),
    (["estimate", "harmonic_3hz_5pct", "--fix", "m=0.6"], "--fix applies to the oscillator models only"),
    (["fit", "{est}", "--model", "oscillator-bw", "--prior", "c=0:1", "-o", "{tmp}/r"], "'c' is not a parameter"),
    (["fit", "{est}", "--model", "oscillator-bw", "--walkers", "14", "-o", "{tmp}/r"],
     "at least twice the 8 sampled coordinates (7 free parameters, 1 of the additive noise)"),
    (["fit", "{est}", "--model", "oscillator-bw", "--noise", "gauss", "-o", "{tmp}/r"], "--noise: invalid choice"),
    (["fit", "harmonic_3hz_5pct", "--noise", "fixed", "-o", "{tmp}/r"], "--noise fixed applies to the oscillator"),
    (["fit", "{est}", "--model", "oscillator-bw", "--drop-periods", "2", "-o", "{tmp}/r"],
     "--drop-periods 2: needs a periodic record of more than 2 whole periods"),
    (["fit", "harmonic_3hz_5pct", "--drop-periods", "1", "-o", "{tmp}/r"], "--drop-periods applies to the oscillator"),
    (["predict", "{tmp}", "{est}", "-o", "{tmp}/p.csv"], "has no posterior.nc"),
    (["validate", "{est}", "{est}"], "is not valid JSON"),
])
def test_bad_input_is_one_line_exit_2(files, tmp_path, capsys, argv, message):
    fill = dict(est=files["est"], tmp=tmp_path)
    assert main([a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and message in err, err
    assert not (tmp_path / "r").exists()

"""The choice of likelihood (``likelihood=`` / ``--likelihood``) and the errors-in-variables run end to end.

* Selection: every rule of :func:`bayes_bw.likelihood.selection.choose_likelihood`
  on records whose input is known in a different way, and the errors for
  settings the filter does not support (no sampling).
* An errors-in-variables run goes through the sampler's machinery: HDF5
  backend and resume (the stored q and floors, not a refit), the run
  directory, the report (which shows the choice and the x- and z-prediction
  check); a chain is not resumed under the other likelihood.
* Independent truth: on a fixed-seed 5 s sweep with 2 % Eq. 15 noise on x and
  z, the posterior mean under the errors-in-variables likelihood is closer to
  the synthetic data's true beta and n than under the conditional likelihood.

Cost (2 cores at load 11, so about 3x the idle times): the two short chains of
the sweep (16 walkers x 200 steps, 1000 samples) 24 s, shared by the tests of
the run; each bundled record's conditional chain 15-25 s (most of it the
two-stage estimate of 4000 samples and, for one record, the report).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, Dataset, load_dataset, swept_sine, synthetic
from bayes_bw.cli import main
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.input_model import input_model
from bayes_bw.likelihood.selection import choose_likelihood
from bayes_bw.sampler import sample

SWEEP = swept_sine(1.0, 8.0, 5.0, 200.0)
TRUTH = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
SHORT = dict(n_walkers=16, max_steps=200, check_every=100, progress=False, seed=0)


def _sweep(**kw):
    return synthetic("present", CANONICAL_TRUTH, SWEEP, noise=0.02, seed=0, **kw)


def _choose(data, requested="auto", model="present", **kw):
    return choose_likelihood(requested, data, model, input_model(data), **kw)


# --------------------------------------------------------------------------
# Selection
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["swept_sine_table6", "rail_unevenness"])
def test_auto_takes_eiv_on_the_bundled_non_periodic_records(name):
    c = _choose(load_dataset(name))
    assert (c.name, c.requested) == ("eiv", "auto")
    assert "non-periodic" in c.reason and "spline" in c.reason


def test_auto_keeps_conditional_on_a_periodic_record():
    c = _choose(load_dataset("harmonic_3hz_5pct"))
    assert c.name == "conditional" and "periodic" in c.reason and "Fourier" in c.reason


def test_auto_keeps_conditional_with_a_measured_velocity():
    data = _sweep()
    with_xdot = Dataset(t=data.t, x=data.x, z=data.z, xdot=SWEEP.xdot)
    c = _choose(with_xdot)
    assert c.name == "conditional" and "measured xdot" in c.reason


def test_auto_keeps_conditional_when_the_provenance_says_x_is_exact():
    c = _choose(_sweep(noise_on="z"))
    assert c.name == "conditional" and "noise_on='z'" in c.reason


def test_auto_keeps_conditional_when_x_is_measured_without_noise():
    data = _sweep(noise_on="z")
    bare = Dataset(t=data.t, x=data.x, z=data.z)  # no provenance: the fourth differences decide
    c = _choose(bare)
    assert c.name == "conditional" and "negligible" in c.reason


def test_auto_keeps_conditional_with_a_given_input_model():
    c = _choose(_sweep(), excitation_given=True)
    assert c.name == "conditional" and "excitation=" in c.reason


@pytest.mark.parametrize("kw, needle", [({"model": "coupled"}, "model='coupled'"),
                                        ({"noise": "additive"}, "noise='additive'"),
                                        ({"warmup": 0.5}, "warmup=0.5")])
def test_auto_falls_back_with_the_reason_and_eiv_is_refused(kw, needle):
    data = _sweep()
    c = _choose(data, **kw)
    assert c.name == "conditional" and needle in c.reason and "non-periodic" in c.reason
    with pytest.raises(ValueError, match=f"likelihood='eiv' cannot be used: {needle}"):
        _choose(data, "eiv", **kw)


def test_explicit_choices_are_kept():
    data = load_dataset("harmonic_3hz_5pct")
    assert _choose(data, "eiv").name == "eiv"  # asked for: the filter supports the settings
    assert _choose(_sweep(), "conditional").name == "conditional"


def test_bad_likelihood_fails_before_any_work():
    with pytest.raises(ValueError, match=r"likelihood must be one of 'auto', 'conditional', 'eiv', got 'EIV'"):
        sample(_sweep(), likelihood="EIV")


# --------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The conditional and the errors-in-variables posterior of the fixed-seed sweep; the latter
    run in two parts through an HDF5 backend (100 steps, then resumed to 200)."""
    data = _sweep()
    tmp = tmp_path_factory.mktemp("eiv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        cond = sample(data, likelihood="conditional", **SHORT)
        h5 = tmp / "chain.h5"
        first = sample(data, likelihood="eiv", backend=h5, **{**SHORT, "max_steps": 100})
        eiv = sample(data, likelihood="eiv", backend=h5, **SHORT)
    return data, cond, first, eiv, tmp


def test_eiv_resumes_its_own_chain_with_the_stored_filter(runs):
    _, _, first, eiv, _ = runs
    assert eiv.resumed and eiv.resumed_from == 100 and eiv.n_steps == 200
    np.testing.assert_array_equal(eiv.chain[:100], first.chain)
    assert eiv.log_posterior.filter.q == first.log_posterior.filter.q
    assert first.start_source == "eiv-maximum"


def test_resume_refuses_the_other_likelihood(runs):
    data, _, _, _, tmp = runs
    with pytest.raises(ValueError, match="holds a chain of the eiv likelihood, but this run uses the conditional"):
        sample(data, likelihood="conditional", backend=tmp / "chain.h5", **SHORT)


def test_eiv_posterior_mean_is_closer_to_the_truth_in_beta_and_n(runs):
    """Independent truth: the synthetic record's parameters. Conditional: beta -15 %, n -5 % (the
    spline's velocity error; -17.5 and -13.1 sd); eiv: beta -6.5 %, n -1.9 % (-2.0 sd each) (seed 0, measured)."""
    _, cond, _, eiv, _ = runs
    err_c = np.abs(cond.flat_samples().mean(axis=0) / TRUTH - 1)
    err_e = np.abs(eiv.flat_samples().mean(axis=0) / TRUTH - 1)
    for name in ("beta", "n"):
        i = eiv.names.index(name)
        assert err_e[i] < err_c[i], (name, err_e[i], err_c[i])


def test_saved_eiv_run_keeps_its_choice_and_the_report_shows_it(runs):
    from bayes_bw.report import diagnose, load_run, write_report

    data, _, _, eiv, tmp = runs
    eiv.save(tmp / "run", plots=False)
    run = load_run(tmp / "run", data=data)
    assert run.attrs["likelihood_choice"] == {"name": "eiv", "requested": "eiv", "reason": "likelihood='eiv'"}
    assert run.likelihood()[0]["name"] == "eiv"
    assert json.loads((tmp / "run" / "summary.json").read_text())["likelihood_choice"]["name"] == "eiv"
    checks = {d.check: d for d in diagnose(run)}
    assert "input noise" not in checks  # the conditional likelihood's check
    assert "predictive coverage" not in checks  # z along the input model: replaced by the filter's predictions
    pred = checks["x and z predictions"]
    # about 90 % inside at the posterior mean; measured x 91.7 %, z 89.2 % (N = 1000, sd 0.9 %)
    assert pred.ok, pred.value
    html = write_report(run).read_text()
    assert "The eiv likelihood was requested (likelihood=&#39;eiv&#39;)" in html
    assert "x and z predictions" in html


def test_conditional_run_records_its_choice(runs):
    _, cond, _, _, _ = runs
    attrs = json.loads(cond.idata.posterior.attrs["likelihood_choice"])
    assert attrs["name"] == "conditional" and "innovations" not in cond.idata.posterior.attrs


@pytest.mark.parametrize("cov_x, cov_z, ok", [(0.905, 0.907, True), (0.62, 0.90, False), (0.90, 0.79, False)])
def test_prediction_check_fails_when_x_or_z_is_predicted_badly(cov_x, cov_z, ok):
    """The rule: at least 80 % of each within the 90 % band (sd of the fraction 0.5 % at N = 4000,
    so 80 % is 20 sd below the 90 % of a correct filter)."""
    from types import SimpleNamespace

    from bayes_bw.diagnostics import _innovation_check

    inn = {k: {"coverage": c, "mean_square": 1.0, "n": 4000} for k, c in (("x", cov_x), ("z", cov_z))}
    d = _innovation_check(SimpleNamespace(attrs={"innovations": json.dumps(inn)}))
    assert d.ok is ok
    if not ok:
        assert ("x" if cov_x < 0.8 else "z") in d.message.split("predictions of ")[1].split(" miss")[0]
    assert _innovation_check(SimpleNamespace(attrs={})) is None  # a conditional run has no such check


# --------------------------------------------------------------------------
# The input-noise check on conditional runs of the bundled records
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name, flagged", [("swept_sine_table6", True), ("rail_unevenness", True),
                                           ("harmonic_3hz_5pct", False)])
def test_report_flags_a_conditional_run_with_noise_on_x(name, flagged, tmp_path):
    """A short conditional chain on each bundled record (default start), saved and read back as the
    report does: the input-noise check fails on the two non-periodic records (2 % on x; the check
    compares the noise on x, 0.0196 by its fourth differences, with a quarter of the sampled eps), so
    the report cannot say "Every check passed"; the periodic record (negative control) passes it. The
    HTML is written for one record only (the report's figures cost most of a test's time)."""
    from bayes_bw.report import diagnose, load_run, write_report

    data = load_dataset(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, likelihood="conditional", **{**SHORT, "max_steps": 100})
    res.save(tmp_path / "run", plots=False)
    run = load_run(tmp_path / "run")
    check = {d.check: d for d in diagnose(run)}["input noise"]
    assert check.ok is not flagged, check.value
    if name == "swept_sine_table6":
        html = write_report(run).read_text()
        assert "Every check passed" not in html and "does not propagate" in html


# --------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------
@pytest.mark.parametrize("cmd", ["sample", "fit"])
def test_cli_bad_likelihood_is_one_line_exit_2(cmd, tmp_path, capsys):
    assert main([cmd, "harmonic_3hz_5pct", "-o", str(tmp_path / "run"), "--likelihood", "latent"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"bayes-bw {cmd}: error: argument --likelihood: invalid choice")


@pytest.mark.parametrize("cmd", ["sample", "fit"])
def test_cli_eiv_with_the_coupled_model_names_the_argument(cmd, tmp_path, capsys):
    rc = main([cmd, "harmonic_3hz_5pct", "-o", str(tmp_path / "run"), "--likelihood", "eiv", "--model",
               "coupled", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"bayes-bw {cmd}: error: ")
    assert "model='coupled'" in err[0]


def test_cli_prints_the_choice(tmp_path, capsys):
    rc = main(["sample", "harmonic_3hz_5pct", "-o", str(tmp_path / "run"), "--max-steps", "100", "--walkers",
               "16", "--no-plots", "--no-progress"])
    out = capsys.readouterr().out
    assert rc in (0, 3)
    assert "likelihood: conditional (chosen automatically: the record is periodic" in out

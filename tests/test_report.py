"""The HTML report of a run directory: sections, embedded images, no external references, warnings, rendering.

The runs are built cheaply: a 200-step chain (too short on purpose: low ESS,
high R-hat, far fewer than 50 tau) on the Section 3.4 case at eps = 5 %, with
the prior of n cut at the true value n = 3, so that the posterior of n (sd
about 0.09) piles against the upper bound.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import shutil
import subprocess
import warnings
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, _arviz, harmonic, read_csv, relative_error_Ez, synthetic
from bayes_bw.cli import main
from bayes_bw.estimate import estimate, input_model
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.report import REPORT_FILE, diagnose, load_run, write_report
from bayes_bw.sampler import sample

CHROMIUM = Path("/usr/bin/chromium")
SECTIONS = ("data", "estimate", "posterior", "diagnostics", "corner", "traces", "chain", "correlations", "versus",
            "prior", "loop", "residuals", "truth", "run")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def data():
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=7, name="bounded_n")


@pytest.fixture(scope="module")
def run_dir(data, tmp_path_factory):
    """A short run started at the truth, n's prior cut at the truth; estimate.json and the PNG plots.

    (The two-stage estimate of this record has n = 3.23, outside the cut prior, so the walkers start in a
    ball around the truth; the estimate is saved beside the run for the estimate section.)
    """
    est = estimate(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, start=CANONICAL_TRUTH, priors={"n": (1.0, 3.0)}, seed=2, max_steps=200,
                     check_every=100, progress=False, log_likelihood=False)
    res.estimate = est
    out = tmp_path_factory.mktemp("report") / "run"
    res.save(out)
    return out


@pytest.fixture(scope="module")
def report(run_dir, data):
    path = write_report(run_dir, data=data)
    return path, path.read_text(encoding="utf-8")


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.open: list[str] = []
        self.errors: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag not in ("meta", "img", "br", "link", "input", "hr"):
            self.open.append(tag)

    def handle_endtag(self, tag):
        if not self.open or self.open[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.open[-1] if self.open else None}>")
        else:
            self.open.pop()

    def handle_data(self, data):
        self.text.append(data)


def _parse(text: str) -> _Collect:
    p = _Collect()
    p.feed(text)
    p.close()
    return p


# -- structure ------------------------------------------------------------------------------------------------
def test_report_parses_and_has_every_section(report):
    path, text = report
    assert path.name == REPORT_FILE
    p = _parse(text)
    assert p.errors == [] and p.open == []  # every element closed in order
    ids = [a.get("id") for t, a in p.tags if t == "section"]
    assert ids == list(SECTIONS)
    heads = " | ".join(p.text)
    for title in ("Data", "Two-stage estimate", "Posterior summary", "Diagnostics", "Corner plot", "Traces",
                  "Hysteresis loop and posterior predictive", "Truth and coverage", "Run"):
        assert title in heads


def test_images_are_embedded_png_and_nothing_is_external(report):
    _, text = report
    p = _parse(text)
    imgs = [a for t, a in p.tags if t == "img"]
    # data, corner, traces, log-probability and tau, estimate on the marginals, prior and posterior, loop,
    # fit over time, residuals against |z|, residual autocorrelation
    assert len(imgs) == 10
    for a in imgs:
        src = a["src"]
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1], validate=True)[:8] == PNG_MAGIC
        assert a.get("alt")
    assert not [t for t, _ in p.tags if t in ("script", "link", "iframe", "object", "embed", "base")]
    for _, a in p.tags:
        for key in ("href", "src", "srcset", "action", "poster", "data"):
            if key in a:
                assert a[key].startswith(("data:", "#")), (key, a[key][:60])
    lowered = text.lower()
    for needle in ("http:", "https:", "file:", "url(", "@import", "//fonts", "<script"):
        assert needle not in lowered, needle


def test_report_is_written_atomically(run_dir, data, monkeypatch, tmp_path):
    import bayes_bw._io as io_

    target = tmp_path / "r.html"
    target.write_text("previous report")

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(io_.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_report(run_dir, target, data=data)
    assert target.read_text() == "previous report"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html"]  # no temporary file left
    monkeypatch.undo()
    umask = os.umask(0)
    os.umask(umask)
    out = write_report(run_dir, target, data=data)
    assert out == target and target.read_text().startswith("<!DOCTYPE html>")
    assert (target.stat().st_mode & 0o777) == (0o666 & ~umask)


# -- numbers --------------------------------------------------------------------------------------------------
def test_E_z_is_eq16_of_the_posterior_mean_prediction(run_dir, data, report):
    """Recomputed independently: the estimator's input model, the model's own simulate, Eq. 16."""
    run = load_run(run_dir, data=data)
    idata = _arviz.from_netcdf(run_dir / "posterior.nc")
    names = list(run.model.param_names)
    mean = _arviz.posterior_array(idata, names).reshape(-1, len(names)).mean(axis=0)
    z_hat = run.model.simulate(run.model.params(mean), input_model(data)).z
    expected = relative_error_Ez(data.z, z_hat)
    got = run.predictive_stats()["E_z"]
    assert math.isclose(got, expected, rel_tol=1e-9)
    # Eq. 15 at eps = 5 %: E_z of a good fit is about the noise level
    assert 0.03 < got < 0.07
    assert f"{100 * expected:.2f}\u202f%" in report[1]


def test_truth_coverage_counts_the_hdi_hits(run_dir, data, report):
    summ = json.loads((run_dir / "summary.json").read_text())
    truth = {**CANONICAL_TRUTH, "eps": 0.05}
    hits = sum(summ["params"][k]["hdi_low"] <= v <= summ["params"][k]["hdi_high"] for k, v in truth.items())
    assert f"{hits} of 7" in _parse(report[1]).text


def test_summary_table_shows_every_coordinate_with_its_prior(report, run_dir):
    text = report[1]
    summ = json.loads((run_dir / "summary.json").read_text())
    assert "U(1, 3)" in text  # the prior of n
    assert "log-U(0.001, 1)" in text  # eps
    for name, row in summ["params"].items():
        assert f"{row['ess_bulk']:.0f}" in text, name


# -- warnings -------------------------------------------------------------------------------------------------
def test_warnings_fire_for_a_short_chain_and_a_bound_at_the_truth(run_dir, data, report):
    diags = {d.check: d for d in diagnose(load_run(run_dir, data=data))}
    summ = json.loads((run_dir / "summary.json").read_text())
    ess = {k: min(v["ess_bulk"], v["ess_tail"]) for k, v in summ["params"].items()}
    assert min(ess.values()) < 400  # the run is what the test says it is
    assert not diags["ESS"].ok and set(diags["ESS"].params) == {k for k, v in ess.items() if v < 400}
    assert not diags["chain length"].ok
    assert summ["n_steps"] < 50 * max(summ["tau_per_param"].values())
    assert not diags["stopping rule"].ok
    # n is cut at its truth 3 with a posterior sd ~0.09: only n is piled at a bound, and at its upper one
    assert not diags["prior bounds"].ok and diags["prior bounds"].params == ["n"]
    assert "n at its upper bound n = 3" in diags["prior bounds"].message
    rh = {k: v["r_hat"] for k, v in summ["params"].items()}
    assert diags["R-hat"].ok == all(v <= 1.01 for v in rh.values())
    # no false alarm: every walker moves at about the same rate
    assert diags["walkers"].ok
    text = " ".join(_parse(report[1]).text)
    assert "Low effective sample size" in text
    assert "Posterior piled at a prior bound: n at its upper bound" in text
    assert "autocorrelation times" in text


def test_stuck_walker_and_failed_estimate_are_reported(run_dir, data, tmp_path):
    """A copy of the run with walker 3 frozen (acceptance 0) and an estimate.json that did not converge."""
    bad = tmp_path / "stuck"
    shutil.copytree(run_dir, bad)
    idata = _arviz.from_netcdf(bad / "posterior.nc")
    for name in idata.posterior.data_vars:
        vals = idata.posterior[name].values
        vals[3, :] = vals[3, 0]
        idata.posterior[name].values = vals
    acc = np.array(idata.posterior.attrs["acceptance"], dtype=float)
    acc[3] = 0.0
    idata.posterior.attrs["acceptance"] = acc
    _arviz.to_netcdf(idata, bad / "posterior.nc")
    est = json.loads((bad / "estimate.json").read_text())
    est.update(converged=False, message="stage 2 did not converge")
    (bad / "estimate.json").write_text(json.dumps(est))

    diags = {d.check: d for d in diagnose(load_run(bad, data=data))}
    assert not diags["walkers"].ok and diags["walkers"].params == ["walker 3"]
    assert "walker 3 (0.0\u202f%) accepted far fewer" in diags["walkers"].message
    assert "did not move" in diags["walkers"].message
    assert not diags["two-stage estimate"].ok and "stage 2 did not converge" in diags["two-stage estimate"].message
    text = write_report(bad, data=data).read_text()
    assert "Stuck walkers" in text and "did not converge" in text


def test_a_new_run_in_the_same_directory_removes_the_files_of_the_earlier_one(run_dir, tmp_path, capsys):
    """estimate.json, report.html and the plots of an earlier run never sit beside a new posterior."""
    from bayes_bw.sampler import RUN_FILES

    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    write_report(out)
    before = {p.name for p in out.iterdir()}
    assert before == set(RUN_FILES)
    path = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=9).to_csv(tmp_path / "d.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        rc = main(["sample", str(path), "-o", str(out), "--max-steps", "100", "--no-plots", "--seed", "1"])
    assert rc == 3  # 100 steps do not meet the stopping rule: the files are written, the status says so
    assert {p.name for p in out.iterdir()} == {"posterior.nc", "summary.json", "summary.csv"}
    printed = capsys.readouterr().out
    assert f"removed estimate.json, corner.png, trace.png, loop.png, report.html of an earlier run in {out}" in printed
    load_run(out, data=read_csv(path))  # the run directory now describes d.csv alone


# -- loading --------------------------------------------------------------------------------------------------
def test_data_of_another_run_are_refused(run_dir):
    other = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=8)
    with pytest.raises(ValueError, match="do not match the record of the run"):
        load_run(run_dir, data=other)


def test_without_data_and_plots_the_report_draws_them_and_has_no_truth(run_dir, tmp_path):
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(run_dir / "posterior.nc", bare)  # no summary.json, estimate.json or PNGs
    out = write_report(bare)
    p = _parse(out.read_text())
    ids = [a.get("id") for t, a in p.tags if t == "section"]
    assert ids == [s for s in SECTIONS if s != "truth"]
    assert len([t for t, _ in p.tags if t == "img"]) == 9  # no estimate.json: no estimate on the marginals
    text = " ".join("".join(p.text).split())
    assert text.count("drawn for this report") == 2  # corner and loop (the trace shows the kept draws)
    assert "No estimate.json in this run directory" in text
    # the summary recomputed from posterior.nc equals summary.json
    summ = json.loads((run_dir / "summary.json").read_text())
    recomputed = load_run(bare).summary["params"]
    for name, row in summ["params"].items():
        for key in ("mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "r_hat"):
            assert math.isclose(recomputed[name][key], row[key], rel_tol=1e-12), (name, key)


def test_missing_run_directory_and_posterior(tmp_path):
    with pytest.raises(FileNotFoundError, match="run directory not found"):
        write_report(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="has no posterior.nc"):
        write_report(tmp_path)


def test_cli_report_json(run_dir, data, tmp_path, capsys):
    csv = data.to_csv(tmp_path / "bounded_n.csv")
    out = tmp_path / "cli.html"
    assert main(["report", str(run_dir), "-o", str(out), "--data", str(csv), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["report"] == str(out) and out.is_file()
    checks = {c["check"]: c for c in got["checks"]}
    assert got["warnings"] == sum(not c["ok"] for c in got["checks"]) >= 3
    assert not checks["prior bounds"]["ok"] and "n at its upper bound" in checks["prior bounds"]["message"]
    assert 0.03 < got["E_z"] < 0.07


# -- rendering in a browser -----------------------------------------------------------------------------------
@pytest.mark.skipif(not CHROMIUM.exists(), reason="headless rendering check needs /usr/bin/chromium "
                    "(Debian: apt-get install chromium); the HTML checks above run without it")
def test_report_renders_in_headless_chromium(report, tmp_path):
    path, _ = report
    shot = tmp_path / "report.png"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1280,4000",
           path.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    from matplotlib.image import imread

    img = imread(shot)[:, :, :3]
    assert img.shape[:2] == (4000, 1280)
    # the page is drawn: the white report column holds dark text and the (mostly white) embedded figures
    column = img[:, 200:1080]
    dark = np.mean(column.min(axis=2) < 0.4)
    assert 0.005 < dark < 0.5, dark
    # and the figures are not broken-image placeholders: coloured pixels (the red/blue of the plots) exist
    sat = column.max(axis=2) - column.min(axis=2)
    assert np.mean(sat > 0.3) > 1e-3


# -- what the report states, and what a hostile run directory cannot make it do ------------------------------
def _set_posterior_attr(run_dir: Path, key: str, value) -> None:
    idata = _arviz.from_netcdf(run_dir / "posterior.nc")
    if value is None:
        del idata.posterior.attrs[key]
    else:
        idata.posterior.attrs[key] = value
    _arviz.to_netcdf(idata, run_dir / "posterior.nc")


def test_likelihood_line_is_the_one_the_run_recorded(run_dir, data, report, tmp_path):
    """The run stores LogPosterior.describe(); the report prints that text, and says so when a run has none."""
    from bayes_bw.likelihood import LogPosterior

    described = LogPosterior.from_data(data).describe()
    stored = json.loads(str(_arviz.from_netcdf(run_dir / "posterior.nc").posterior.attrs["likelihood"]))
    keys = ("name", "formula", "noise")
    assert {k: stored[k] for k in keys} == {k: described[k] for k in keys}
    text = report[1]
    assert html.escape(described["formula"]) in text and "max(" in described["formula"]
    assert "ε² zₖ(θ)² + σ₀²" not in text  # the hand-typed formula of earlier reports
    old = tmp_path / "old"
    shutil.copytree(run_dir, old)
    _set_posterior_attr(old, "likelihood", None)  # a run written before runs recorded their likelihood
    old_text = " ".join(write_report(old, data=data).read_text().split())
    assert "does not record its likelihood" in old_text
    assert html.escape(described["formula"]) not in old_text


def test_hostile_run_files_are_escaped_and_foreign_files_not_embedded(run_dir, data, tmp_path):
    """Markup in estimate.json and in posterior.nc attributes is shown as text; a corner.png that is a
    symlink to a file outside the run directory is not read (the report draws its own corner plot)."""
    bad = tmp_path / "hostile"
    shutil.copytree(run_dir, bad)
    est = json.loads((bad / "estimate.json").read_text())
    est.update(nfev="<script>alert(1)</script>", message='"><img src=x onerror=alert(2)>')
    (bad / "estimate.json").write_text(json.dumps(est))
    _set_posterior_attr(bad, "likelihood", json.dumps({"name": "<b>bold</b>", "formula": "<script>f</script>",
                                                       "noise": "eq15"}))
    secret = tmp_path / "secret.png"
    secret.write_bytes(PNG_MAGIC + b"private bytes outside the run directory" * 50)
    (bad / "corner.png").unlink()
    (bad / "corner.png").symlink_to(secret)
    text = write_report(bad, data=data).read_text()
    p = _parse(text)
    assert p.errors == [] and p.open == []
    assert "<script" not in text.lower() and "<img src=x" not in text and "<b>bold</b>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "&lt;b&gt;bold&lt;/b&gt;" in text
    assert base64.b64encode(secret.read_bytes())[:200].decode() not in text
    assert "corner.png in the run directory is not a regular file" in " ".join(text.split())
    assert len([t for t, _ in p.tags if t == "img"]) == 10  # the corner plot drawn instead


def test_diagnostics_does_not_import_the_report():
    """The checks are statistics: bayes_bw.diagnostics sits below the report, the sampler and the plots."""
    import ast

    import bayes_bw.diagnostics as diag

    imported = set()
    for path in Path(diag.__file__).parent.glob("*.py"):  # the package's modules
        tree = ast.parse(path.read_text())
        imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert "chains" in imported and "checks" in imported
    assert not {m for m in imported if m.lstrip(".").split(".")[0] in ("report", "sampler", "plots", "cli")}


def test_run_section_shows_the_pilot_and_the_moves(run_dir, data, report, tmp_path):
    """The run's pilot verdict and move mixture, as recorded; a run without a pilot (moves given) says so,
    a hostile pilot attribute is shown as not readable, never as a verdict."""
    from bayes_bw._independence import pilot_line

    pilot = json.loads(str(_arviz.from_netcdf(run_dir / "posterior.nc").posterior.attrs["pilot"]))
    text = " ".join(report[1].split())
    assert html.escape(pilot_line(pilot)) in text and pilot_line(pilot).startswith("pilot of 200 steps")
    assert ("IndependenceMove:0.8, DEMove:0.16, DESnookerMove:0.04" if pilot["independence"]
            else "DEMove:0.8, DESnookerMove:0.2") in text
    given = tmp_path / "given"
    shutil.copytree(run_dir, given)
    _set_posterior_attr(given, "pilot", "null")
    assert "none (the ensemble moves alone, or emcee moves, were chosen)" in " ".join(
        write_report(given, data=data).read_text().split())
    hostile = tmp_path / "hostile"
    shutil.copytree(run_dir, hostile)
    _set_posterior_attr(hostile, "pilot", json.dumps({"independence": "<script>x</script>", "steps": 200}))
    out = write_report(hostile, data=data).read_text()
    assert "<script>x</script>" not in out and "not readable" in " ".join(out.split())

"""The batch runner (bayes_bw.batch): dask task farm, exactly-once run directories, resume, failures, table, CLI.

The records are small synthetic ones (3 cycles of the canonical 3 Hz input
at 100 Hz, 90 samples) sampled with short chains (16 walkers, 100 steps, eps
fixed), so a record takes a few seconds; the checks are about the farm --
which run directories exist, what they hold, which records ran -- not about
the posteriors, which the sampler's own tests cover.

The distributed test starts a real ``dask scheduler`` and two ``dask worker``
processes (one thread each, no nanny, so a SIGKILL really removes a worker),
kills the worker that is running a task as soon as the first result arrives,
and checks that every record has exactly one complete run directory, written
by one attempt. It takes about 30 s (process start-up and 6 short chains on
two workers).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.batch import (
    Record,
    read_marker,
    read_table,
    records_from_inputs,
    run_batch,
    synthetic_record,
    synthetic_records,
)
from bayes_bw.batch.report import render_batch_report
from bayes_bw.batch.runner import MARKER, STAGING, fingerprint
from bayes_bw.batch.table import clean_row, table_csv
from bayes_bw.cli import main

TINY = {"kind": "harmonic", "amplitude": 1.0, "frequency": 3.0, "fs": 100.0, "cycles": 3}
FAST = dict(n_walkers=16, max_steps=100, check_every=50, eps=0.02)
KW = dict(mode="sample", plots=False, batch_report=False, progress=False, sample_options=FAST)


def tiny(n, prefix="r", seed0=10):
    return synthetic_records(prefix, CANONICAL_TRUTH, TINY, noise=0.02, seeds=range(seed0, seed0 + n))


def _dirs(out: Path) -> set[str]:
    return {p.name for p in out.iterdir() if p.is_dir()}


# -- the distributed test ------------------------------------------------------------------------------------
def _wait_for(path: Path, timeout: float, procs) -> None:
    t0 = time.monotonic()
    while not path.exists():
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args[:2]} exited with status {p.returncode}")
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"{path} not written within {timeout} s")
        time.sleep(0.2)


def test_real_scheduler_two_workers_one_killed_every_record_exactly_once(tmp_path):
    distributed = pytest.importorskip("distributed")
    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.exists():
        pytest.skip("the dask command is not installed")
    sched_file = tmp_path / "scheduler.json"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
    procs = []
    logs = []

    def start(*args):
        log = open(tmp_path / f"log{len(procs)}.txt", "w")
        logs.append(log)
        procs.append(subprocess.Popen([str(dask_cli), *args], env=env, stdout=log, stderr=subprocess.STDOUT,
                                      cwd=tmp_path))
        return procs[-1]

    out = tmp_path / "out"
    records = tiny(6)
    killed = {}
    try:
        start("scheduler", "--scheduler-file", str(sched_file), "--host", "127.0.0.1", "--port", "0",
              "--no-dashboard")
        _wait_for(sched_file, 60, procs)
        workers = [start("worker", "--scheduler-file", str(sched_file), "--nthreads", "1", "--no-nanny",
                         "--no-dashboard", "--host", "127.0.0.1", "--death-timeout", "60")
                   for _ in range(2)]
        with distributed.Client(scheduler_file=str(sched_file), timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
            pids = client.run(os.getpid)  # worker address -> pid
            assert sorted(pids.values()) == sorted(w.pid for w in workers)

            def kill_busy_worker(row):
                if killed:
                    return
                busy = {addr: keys for addr, keys in client.processing().items() if keys}
                assert busy, "no task in flight when the first result arrived"
                addr, keys = next(iter(busy.items()))
                names = {k.split("-")[3] for k in keys}  # bayes-bw-batch-NAME-FINGERPRINT
                t0 = time.monotonic()
                while time.monotonic() - t0 < 20:  # until its task has begun writing
                    staged = [p.name for p in (out / STAGING).glob("*") if p.name.split(".")[0] in names]
                    if staged:
                        break
                    time.sleep(0.05)
                os.kill(pids[addr], signal.SIGKILL)
                killed.update(addr=addr, names=names, staged=staged)

            res = run_batch(records, out, client=client, on_result=kill_busy_worker, **KW)
        assert killed, "no worker was killed"
        assert workers[[w.pid for w in workers].index(pids[killed["addr"]])].wait(timeout=10) == -signal.SIGKILL
        # the command line on the same scheduler (its file), with the worker left
        cli_out = tmp_path / "cli"
        assert main(["batch", "table5_3hz", "-o", str(cli_out), "--mode", "estimate", "--scheduler",
                     str(sched_file), "--no-progress"]) == 0
        assert read_table(cli_out)[0]["status"] == "converged"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        for log in logs:
            log.close()
    names = [r.name for r in records]
    assert [r["name"] for r in res.rows] == names
    assert all(r["status"] != "failed" for r in res.rows), [r["reason"] for r in res.rows]
    # exactly one run directory per record, nothing else, no staging left
    assert _dirs(out) == set(names)
    fps = {rec.name: fingerprint(rec, _settings_of(out)) for rec in records}
    for row in res.rows:
        done = read_marker(out / row["name"], row["name"], fps[row["name"]])
        assert done is not None, row["name"]
        assert done["attempt"] == row["attempt"]  # the directory is the returned attempt's, whole
        assert {p.name for p in (out / row["name"]).iterdir()} == {MARKER, "posterior.nc", "summary.json",
                                                                    "summary.csv", "data.csv", "data.json"}
    # the killed worker's task was run again by the other worker: its first attempt's staging folder
    # existed when the worker died, and a different attempt wrote the record's directory
    assert killed["staged"], killed
    for s in killed["staged"]:
        name, attempt = s.split(".")[:2]
        assert res.row(name)["attempt"] != attempt
    assert res.n_run == 6 and res.n_failed == 0
    # rows read back agree with the returned ones
    assert [r["attempt"] for r in read_table(out)] == [r["attempt"] for r in res.rows]


def _settings_of(out: Path) -> dict:
    """The settings run_batch derives from KW (for the fingerprint check)."""
    return {"mode": "sample", "model": "present", "sample": FAST, "estimate": {}, "start": "estimate",
            "plots": False, "report": False, "analyses": {}}


# -- resume, failures, staging -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def done_batch(tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    recs = tiny(2)
    res = run_batch(recs, out, workers=0, **KW)
    return out, recs, res


def test_resume_skips_complete_records_and_reruns_tampered_ones(done_batch, tmp_path):
    out0, recs, res0 = done_batch
    out = tmp_path / "out"
    import shutil

    shutil.copytree(out0, out)
    assert res0.n_run == 2 and res0.n_skipped == 0
    again = run_batch(recs, out, workers=0, **KW)
    assert again.n_run == 0 and again.n_skipped == 2
    assert [r["attempt"] for r in again.rows] == [r["attempt"] for r in res0.rows]
    assert all(r["skipped"] for r in again.rows)
    # one byte appended to a listed file: the marker no longer vouches for the directory
    with open(out / recs[0].name / "summary.json", "a") as fh:
        fh.write(" ")
    third = run_batch(recs, out, workers=0, **KW)
    assert third.n_run == 1 and third.n_skipped == 1
    assert third.rows[0]["attempt"] != res0.rows[0]["attempt"]
    assert third.rows[1]["attempt"] == res0.rows[1]["attempt"]
    assert _dirs(out) == {r.name for r in recs}
    # other settings are another problem: everything runs again
    other = dict(KW, sample_options=dict(FAST, seed=1))
    fourth = run_batch(recs, out, workers=0, **other)
    assert fourth.n_run == 2


@pytest.mark.parametrize("damage", ["no marker", "bad json", "other name", "traversal", "symlinked file",
                                    "huge marker", "failed row"])
def test_incomplete_or_forged_run_directory_is_replaced(done_batch, tmp_path, damage):
    out0, recs, res0 = done_batch
    rec = recs[0]
    fp = fingerprint(rec, _settings_of(out0))
    src = out0 / rec.name
    assert read_marker(src, rec.name, fp) is not None
    import shutil

    out = tmp_path / "out"
    d = out / rec.name
    shutil.copytree(src, d)
    marker = d / MARKER
    doc = json.loads(marker.read_text())
    if damage == "no marker":
        marker.unlink()
    elif damage == "bad json":
        marker.write_text(marker.read_text()[:-20])
    elif damage == "other name":
        doc["name"] = recs[1].name
        marker.write_text(json.dumps(doc))
    elif damage == "traversal":
        doc["files"]["../../etc/passwd"] = {"size": 1, "sha256": "0" * 64}
        marker.write_text(json.dumps(doc))
    elif damage == "symlinked file":
        (d / "summary.json").unlink()
        (d / "summary.json").symlink_to(src / "summary.json")
    elif damage == "huge marker":
        doc["row"]["meta"] = {"pad": "x" * (1 << 20)}
        marker.write_text(json.dumps(doc))
    elif damage == "failed row":
        doc["row"]["status"] = "failed"
        marker.write_text(json.dumps(doc))
    assert read_marker(d, rec.name, fp) is None
    res = run_batch([rec], out, workers=0, **KW)
    assert res.n_run == 1
    assert read_marker(d, rec.name, fp)["attempt"] == res.rows[0]["attempt"]
    assert not (out / STAGING).exists()


def test_a_failing_record_does_not_stop_the_others_and_is_retried(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,z\n0,0,0\n0.01,abc,0.1\n")
    good = tmp_path / "good.csv"
    synthetic("present", CANONICAL_TRUTH, harmonic(fs=100.0, cycles=3), noise=0.02, seed=3).to_csv(good)
    blowup = synthetic_record("blowup", {k: v for k, v in CANONICAL_TRUTH.items() if k != "n"}, TINY, noise=0.02)
    out = tmp_path / "out"
    res = run_batch([str(bad), blowup, str(good)], out, workers=0, **KW)
    by = {r["name"]: r for r in res.rows}
    assert by["bad"]["status"] == "failed" and "line 3 has a non-numeric value" in by["bad"]["reason"]
    assert by["bad"]["reason"].startswith("DataFileError: ")  # a ValueError naming the file and line
    assert by["blowup"]["status"] == "failed" and by["blowup"]["reason"]
    assert by["good"]["status"] in ("converged", "not converged") and by["good"]["run_dir"] == "good"
    assert _dirs(out) == {"good"} and res.n_failed == 2
    # the table has the failures with their reasons
    rows = read_table(out)
    assert [r["status"] for r in rows] == [by[n]["status"] for n in ("bad", "blowup", "good")]
    # repaired input: the next run retries only the failed records
    synthetic("present", CANONICAL_TRUTH, harmonic(fs=100.0, cycles=3), noise=0.02, seed=4).to_csv(bad)
    again = run_batch([str(bad), blowup, str(good)], out, workers=0, **KW)
    assert again.n_skipped == 1 and again.row("good")["skipped"]
    assert again.row("bad")["status"] != "failed" and again.row("blowup")["status"] == "failed"


def test_inputs_names_and_options_are_checked(tmp_path):
    with pytest.raises(FileNotFoundError, match="'nope.csv' is neither a CSV file"):
        records_from_inputs(["nope.csv"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no .csv file"):
        records_from_inputs([tmp_path / "empty"])
    with pytest.raises(ValueError, match="two records are named 'table5_3hz'"):
        records_from_inputs(["table5_3hz", "table5_3hz"])
    for name in ("../x", ".staging", "", "a/b", "x" * 101):
        with pytest.raises(ValueError, match="record name must be"):
            Record(name, "dataset", "table5_3hz")
    with pytest.raises(ValueError, match="sample_options: unknown option 'walkers'"):
        run_batch(["table5_3hz"], tmp_path / "o", sample_options={"walkers": 3}, workers=0)
    with pytest.raises(ValueError, match="mode must be one of fit, sample, estimate, got 'fitt'"):
        run_batch(["table5_3hz"], tmp_path / "o", mode="fitt")
    with pytest.raises(ValueError, match="give at most one of workers, scheduler and client"):
        run_batch(["table5_3hz"], tmp_path / "o", workers=2, scheduler="tcp://127.0.0.1:1")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="exists and is not a directory"):
        run_batch(["table5_3hz"], tmp_path / "file", workers=0)
    assert not (tmp_path / "o").exists()


# -- table and page ------------------------------------------------------------------------------------------
def test_estimate_mode_table_and_page_with_frequency_plot(tmp_path):
    out = tmp_path / "t5"
    res = run_batch(["table5_3hz", "table5_5hz", "table5_7hz"], out, mode="estimate", workers=0, progress=False)
    assert [r["frequency"] for r in res.rows] == [3.0, 5.0, 7.0]
    assert all(r["amplitude"] == 2.0 and r["status"] == "converged" for r in res.rows)
    text = (out / "batch.csv").read_text().splitlines()
    head = text[0].split(",")
    for col in ("name", "status", "reason", "steps", "wall_s", "E_z", "c_mean", "c_sd", "c_hdi_low", "c_hdi_high",
                "n_mean", "n_true"):
        assert col in head, col
    first = dict(zip(head, text[1].split(",")))
    # independent truth: the estimate written to estimate.json and the dataset's sidecar
    est = json.loads((out / "table5_3hz" / "estimate.json").read_text())
    assert float(first["c_mean"]) == pytest.approx(est["params"]["c"], rel=1e-9)
    assert float(first["n_true"]) == 5.154
    page = (out / "batch.html").read_text()
    assert "Parameters against frequency" in page and "data:image/png;base64," in page
    assert page.count('<a href="table5_') == 3


def test_page_escapes_text_and_table_rejects_bad_rows():
    row = clean_row({"name": "a", "status": "failed", "reason": "<script>alert(1)</script> & more"})
    page = render_batch_report([row], title="<b>t</b>")
    assert "<script>alert" not in page and "&lt;script&gt;" in page and "&lt;b&gt;t&lt;/b&gt;" in page
    with pytest.raises(ValueError, match="status must be one of"):
        clean_row({"name": "a", "status": "ok"})
    # untrusted fields of the wrong type are dropped, not passed on
    r = clean_row({"name": "a", "status": "converged", "steps": "100", "E_z": float("nan"),
                   "params": {"c": {"mean": "1"}}, "analysis": [1]})
    assert r["steps"] is None and r["E_z"] is None and r["params"]["c"]["mean"] is None and r["analysis"] == {}
    assert table_csv([r]).splitlines()[0].startswith("name,status,reason,")


# -- studies ------------------------------------------------------------------------------------------------
def test_coverage_analysis_matches_the_draws(done_batch):
    """The in-task coverage analysis against the posterior written to disk."""
    import arviz as az
    import numpy as np

    out, recs, res = done_batch
    a = run_batch(recs[:1], out.parent / "cov", workers=0, analyses={"coverage": {"levels": [0.9], "hdi": True}},
                  **KW).rows[0]
    post = az.from_netcdf(out.parent / "cov" / recs[0].name / "posterior.nc").posterior
    cov = a["analysis"]["coverage"]
    hits = cov["hits"]["0.9"]
    assert set(hits) == set(CANONICAL_TRUTH)
    for k, t in CANONICAL_TRUTH.items():
        v = post[k].values.ravel()
        q = np.quantile(v, [0.05, 0.95])
        assert hits[k] == bool(q[0] <= t <= q[1]), k
        assert cov["pit"][k] == np.mean(v < t), k
        # arviz's HDI holds floor(p n) + 1 draws, the analysis's ceil(0.9 n): p = (ceil(0.9 n) - 0.5) / n
        h = az.hdi(v, hdi_prob=(np.ceil(0.9 * v.size) - 0.5) / v.size)
        assert cov["hits_hdi"]["0.9"][k] == bool(h[0] <= t <= h[1]), k
    assert a["truth"] == CANONICAL_TRUTH


def test_study_without_posterior_keeps_only_the_numbers(done_batch):
    out, recs, res = done_batch
    r = run_batch(recs[:1], out.parent / "nopost", workers=0, posterior=False, analyses={"coverage": {}},
                  **KW).rows[0]
    d = out.parent / "nopost" / recs[0].name
    assert {p.name for p in d.iterdir()} == {MARKER, "summary.json", "data.csv", "data.json"}
    # the same record and seeds as the module's batch: the same posterior summary
    assert r["params"] == res.rows[0]["params"]
    assert set(r["analysis"]["coverage"]["hits"]) == {"0.5", "0.9"}


# -- CLI ----------------------------------------------------------------------------------------------------
def test_cli_batch_runs_and_resumes(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["batch", "table5_3hz", "table5_5hz", "-o", str(out), "--mode", "estimate", "--workers", "0", "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["run"] == 2 and doc["failed"] == 0
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 2
    assert main(argv[:-1]) == 0
    text = capsys.readouterr().out
    assert "0 run, 2 already complete, 0 failed" in text


@pytest.mark.parametrize("args, match", [
    (["nope.csv"], r"input 'nope.csv' is neither a CSV file, a folder nor a bundled dataset"),
    (["table5_3hz", "--workers", "-1"], r"argument --workers: must be an integer in \[0, 256\], got -1"),
    (["table5_3hz", "--workers", "2", "--scheduler", "tcp://x:1"], r"not allowed with argument"),
    (["table5_3hz", "--threads", "0"], r"argument --threads: must be an integer in \[1, 256\], got 0"),
    (["table5_3hz", "--prior", "n=1"], r"--prior: expected NAME=LOW:HIGH"),
    (["table5_3hz", "--eps", "-1"], r"argument --eps: must be in \(0, 10\], got -1"),
    (["table5_3hz", "-o", "FILE"], r"exists and is not a directory"),
    (["table5_3hz", "--scheduler", "tcp://127.0.0.1:9", "--timeout", "1"],
     r"scheduler 'tcp://127.0.0.1:9': no scheduler answered within 1 s"),
])
def test_cli_batch_bad_input_exit_2_one_line(args, match, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    argv = ["batch", *[str(f) if a == "FILE" else a for a in args]]
    if "-o" not in argv:
        argv += ["-o", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bayes-bw batch: error: "), err
    assert re.search(match, err[0]), err[0]
    assert not (tmp_path / "out").exists()


def test_a_finished_record_is_not_reused_by_another_bayes_bw_version(done_batch, monkeypatch):
    """The fingerprint holds the version: after an upgrade a resumed batch reruns the record."""
    import bayes_bw.batch.runner as runner

    out0, recs, _ = done_batch
    rec = recs[0]
    fp = fingerprint(rec, _settings_of(out0))
    assert read_marker(out0 / rec.name, rec.name, fp) is not None
    monkeypatch.setattr(runner, "__version__", runner.__version__ + ".post1")
    fp_new = fingerprint(rec, _settings_of(out0))
    assert fp_new != fp
    assert read_marker(out0 / rec.name, rec.name, fp_new) is None


def test_clipped_start_accepts_a_prior_with_its_kind():
    """``start="clip"`` reads (low, high) and (low, high, kind) priors alike and moves the estimate inside."""
    from bayes_bw.batch.runner import _clipped_start

    data = tiny(1)[0].load()
    lo, hi = 1.5 * CANONICAL_TRUTH["c"], 2.0 * CANONICAL_TRUTH["c"]  # excludes the estimate (near the truth)
    for spec in ([lo, hi], [lo, hi, "loguniform"]):
        start, clipped = _clipped_start(data, "present", {"c": spec, "eps": [0.01, 0.05]}, {})
        assert clipped and lo < start["c"] < hi, spec
        assert abs(start["c"] - lo) <= 2e-3 * (hi - lo), spec

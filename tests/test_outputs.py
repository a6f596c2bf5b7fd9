"""Output locations: a run directory is replaced all or nothing, ``-o`` never replaces a non-regular file,
an unwritable place or a bad sidecar fails before sampling, and a full disk is one line with exit status 2.

The runs are short (200 steps from the truth, no convergence intended): the tests are about files.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import emcee
import pytest

from bayes_bw import CANONICAL_TRUTH, _staging, harmonic, synthetic
from bayes_bw import plots as plots_mod
from bayes_bw.cli import main
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.report import write_report
from bayes_bw.sampler import sample


@pytest.fixture(scope="module")
def data():
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=3, name="outputs")


@pytest.fixture(scope="module")
def results(data):
    """Two short runs with different seeds (an 'old' and a 'new' run of one directory)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return [sample(data, start=CANONICAL_TRUTH, seed=s, max_steps=200, progress=False, log_likelihood=False)
                for s in (1, 2)]


def _snapshot(directory: Path) -> dict:
    """``name -> bytes`` of every entry of a directory (subdirectories by their listing)."""
    out = {}
    for p in sorted(directory.iterdir()):
        out[p.name] = sorted(os.listdir(p)) if p.is_dir() else p.read_bytes()
    return out


def _siblings(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.parent.iterdir() if p.name != directory.name)


@pytest.fixture(scope="module")
def old_run_template(results, tmp_path_factory):
    """A complete run directory (with plots and a report) plus files that are not run files."""
    run = tmp_path_factory.mktemp("template") / "run"
    results[0].save(run)
    write_report(run)
    (run / "notes.txt").write_text("mine\n")
    (run / "extra").mkdir()
    (run / "extra" / "a.txt").write_text("a\n")
    return run


@pytest.fixture
def old_run(old_run_template, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(old_run_template, run)
    return run


# -- item 1: all or nothing ----------------------------------------------------------------------------------
@pytest.mark.parametrize("error", [RuntimeError("plotting failed"), KeyboardInterrupt()], ids=["error", "ctrl-c"])
def test_failure_while_plotting_leaves_the_old_run_complete(results, old_run, monkeypatch, error):
    before, siblings = _snapshot(old_run), _siblings(old_run)

    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr(plots_mod, "trace_plot", broken)  # after posterior.nc, summary.* and corner.png
    with pytest.raises(type(error)):
        results[1].save(old_run)
    assert _snapshot(old_run) == before  # posterior.nc, summaries, PNGs and report.html all the old run's
    assert _siblings(old_run) == siblings  # and no staging directory is left beside it


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_a_successful_save_replaces_the_run_and_keeps_foreign_files(results, old_run, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(_staging, "_exchange", lambda a, b: False)
    old_nc = (old_run / "posterior.nc").read_bytes()
    siblings = _siblings(old_run)
    paths = results[1].save(old_run, plots=False)
    assert sorted(p.name for p in paths.values()) == ["posterior.nc", "summary.csv", "summary.json"]
    assert (old_run / "posterior.nc").read_bytes() != old_nc
    assert json.loads((old_run / "summary.json").read_text())["seed"] == 2
    # the old run's plots and report are gone (never beside another run's posterior); foreign files stay
    assert results[1].removed_stale == ["corner.png", "trace.png", "loop.png", "report.html"]
    assert sorted(os.listdir(old_run)) == ["extra", "notes.txt", "posterior.nc", "summary.csv", "summary.json"]
    assert (old_run / "notes.txt").read_text() == "mine\n" and (old_run / "extra" / "a.txt").read_text() == "a\n"
    assert _siblings(old_run) == siblings


def test_ctrl_c_at_the_swap_leaves_the_old_run(results, old_run, monkeypatch):
    before = _snapshot(old_run)

    def interrupted(a, b):
        raise KeyboardInterrupt

    monkeypatch.setattr(_staging, "_exchange", interrupted)
    with pytest.raises(KeyboardInterrupt):
        results[1].save(old_run, plots=False)
    assert _snapshot(old_run) == before


def test_ctrl_c_during_the_two_rename_swap_is_deferred_to_its_end(results, old_run, monkeypatch):
    """Without renameat2 the swap is two renames; a SIGINT between them lands after the second."""
    monkeypatch.setattr(_staging, "_exchange", lambda a, b: False)
    real_rename = os.rename
    calls = []

    def rename(a, b):
        real_rename(a, b)
        calls.append(b)
        if len(calls) == 1:  # the old run has just moved aside: the worst moment for a Ctrl-C
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(_staging.os, "rename", rename)
    with pytest.raises(KeyboardInterrupt):
        results[1].save(old_run, plots=False)
    monkeypatch.setattr(_staging.os, "rename", real_rename)
    assert json.loads((old_run / "summary.json").read_text())["seed"] == 2  # the new run, complete
    assert (old_run / "extra" / "a.txt").is_file()


def test_bad_truth_in_the_sidecar_fails_before_sampling_and_keeps_the_old_run(data, old_run, tmp_path, capsys,
                                                                               monkeypatch):
    path = data.to_csv(tmp_path / "d.csv")
    side = json.loads(path.with_suffix(".json").read_text())
    side["truth"]["params"]["c"] = "0.05;"
    path.with_suffix(".json").write_text(json.dumps(side))
    before = _snapshot(old_run)

    def forbidden(*args, **kwargs):
        raise AssertionError("sampling started")

    monkeypatch.setattr(emcee.EnsembleSampler, "__init__", forbidden)
    rc = main(["sample", str(path), "-o", str(old_run), "--no-progress"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1, err
    # the sidecar is checked when the record is read, before anything else (the check of sample() itself,
    # for truths set in Python, is the next test)
    assert err[0].startswith("bayes-bw sample: error: sidecar ")
    assert "'truth.params.c' must be a finite number" in err[0]
    assert _snapshot(old_run) == before


@pytest.mark.parametrize("truth", [[1, 2], {"model": "present"}, {"model": "nope", "params": {}},
                                   {"model": "present", "params": dict(CANONICAL_TRUTH), "eps": "5 %"}],
                         ids=["list", "no params", "unknown model", "eps text"])
def test_sample_checks_the_truth_before_sampling(data, truth, monkeypatch):
    bad = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=3)
    bad.truth = truth
    monkeypatch.setattr(emcee.EnsembleSampler, "__init__", lambda *a, **k: pytest.fail("sampling started"))
    with pytest.raises(ValueError, match="truth recorded with the data .* is not usable"):
        sample(bad, start=CANONICAL_TRUTH, max_steps=100, progress=False)


# -- item 2: -o replaces only regular files --------------------------------------------------------------------
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_report_refuses_a_fifo_and_a_symlink(old_run, tmp_path, capsys):
    fifo = tmp_path / "fifo.html"
    os.mkfifo(fifo)
    target = tmp_path / "precious.txt"
    target.write_text("keep\n")
    link = tmp_path / "link.html"
    link.symlink_to(target)
    for path, what in ((fifo, "is a FIFO"), (link, "is a symbolic link")):
        rc = main(["report", str(old_run), "-o", str(path)])
        err = capsys.readouterr().err.splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("bayes-bw report: error: -o/--output: "), err
        assert what in err[0]
    assert fifo.is_fifo() and link.is_symlink() and target.read_text() == "keep\n"
    # a symlinked report.html inside a run directory (which may come from someone else) is refused too
    (old_run / "report.html").unlink()
    (old_run / "report.html").symlink_to(target)
    with pytest.raises(ValueError, match="is a symbolic link"):
        write_report(old_run)
    assert target.read_text() == "keep\n"


def test_device_nodes_are_never_output_files():
    for dev in ("/dev/null", "/dev/full"):
        if os.path.exists(dev):
            with pytest.raises(ValueError, match="is a device"):
                _staging.check_output_file(dev)


# -- item 3: the output location is checked first; a full disk is one line ------------------------------------
def test_unwritable_output_fails_before_sampling(data, tmp_path, capsys, monkeypatch):
    path = data.to_csv(tmp_path / "d.csv")
    monkeypatch.setattr(emcee.EnsembleSampler, "__init__", lambda *a, **k: pytest.fail("sampling started"))
    # under a regular file
    rc = main(["sample", str(path), "-o", str(path / "run"), "--no-progress"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and "it is not a directory" in err[0], err
    # a folder without write permission (simulated: the tests may run as root, who may write anywhere)
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(_staging.os, "access", lambda p, mode: Path(p) != locked and real_access(p, mode))
    rc = main(["sample", str(path), "-o", str(locked / "run"), "--no-progress"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and f"{str(locked)!r} is not writable" in err[0], err
    # permission bits that say yes on a read-only file system: the probe directory cannot be made
    monkeypatch.setattr(_staging.os, "access", real_access)

    def read_only(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(_staging.tempfile, "mkdtemp", read_only)
    rc = main(["sample", str(path), "-o", str(tmp_path / "ro" / "run"), "--no-progress"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and err[0].endswith(f"{str(tmp_path)!r}: Read-only file system"), err


def test_full_disk_while_writing_the_run_is_one_line_and_keeps_the_old_run(data, old_run, tmp_path, capsys,
                                                                           monkeypatch):
    """ENOSPC from a text write (summary.json), simulated by patching the write."""
    import bayes_bw.results as results_mod

    path = data.to_csv(tmp_path / "d.csv")
    before = _snapshot(old_run)

    def full(p, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(p))

    monkeypatch.setattr(results_mod, "_write_text", full)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        rc = main(["sample", str(path), "-o", str(old_run), "--no-progress", "--max-steps", "100", "--no-plots"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0] == f"bayes-bw sample: error: {old_run / 'summary.json'}: No space left on device"
    assert _snapshot(old_run) == before


def test_no_room_for_the_backend_is_refused_before_hdf5_writes(data, tmp_path, capsys, monkeypatch):
    """A full file system (statvfs reports 100 kB free): the chain's first flush is refused cleanly."""
    path = data.to_csv(tmp_path / "d.csv")
    real = os.statvfs

    class Full:
        def __init__(self, st):
            self.f_frsize, self.f_bavail = 4096, 25

    monkeypatch.setattr(_staging.os, "statvfs", lambda p: Full(real(p)))
    rc = main(["sample", str(path), "-o", str(tmp_path / "run"), "--backend", str(tmp_path / "b.h5"),
               "--no-progress", "--max-steps", "100"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"bayes-bw sample: error: {tmp_path / 'b.h5'}: no space left on the device for the "
                             "next 100 steps of the chain")
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE + SIGXFSZ semantics of Linux")
@pytest.mark.parametrize("backend", [True, False], ids=["backend", "posterior.nc"])
def test_real_hdf5_write_beyond_the_file_size_limit_is_one_line_not_a_segfault(data, tmp_path, backend):
    """A real write failure: the process's file size limit (``ulimit -f``) with SIGXFSZ ignored makes
    writes past it fail with EFBIG, which HDF5 treats like a full disk (before the fix: h5py tracebacks,
    then a segmentation fault on closing the file, exit 139)."""
    import resource

    path = data.to_csv(tmp_path / "d.csv")
    limit = 150_000  # the data files are ~40 kB; the chain (100 steps ~ 230 kB) and posterior.nc are larger
    # numba writes its on-disk cache on first compilation, and a cache file can exceed the limit: run the
    # same command once without it, so the limited process only reads the cache (a no-op when warm)
    assert main(["sample", str(path), "-o", str(tmp_path / "warm"), "--no-progress", "--no-plots",
                 "--max-steps", "20"]) in (0, 3)

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    argv = [sys.executable, "-m", "bayes_bw.cli", "sample", str(path), "-o", str(tmp_path / "run"),
            "--no-progress", "--no-plots", "--max-steps", "100"]
    if backend:
        argv += ["--backend", str(tmp_path / "b.h5")]
    env = dict(os.environ, PYTHONWARNINGS="ignore", PYTHONPATH=str(Path(__file__).parents[1]))
    proc = subprocess.run(argv, preexec_fn=limited, capture_output=True, text=True, env=env, timeout=300,
                          cwd=tmp_path)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
    assert "file size limit" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists() and path.is_file()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_simulate_refuses_a_fifo_or_a_symlinked_sidecar(tmp_path, capsys):
    fifo = tmp_path / "d.csv"
    os.mkfifo(fifo)
    rc = main(["simulate", "-o", str(fifo)])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and "is a FIFO" in err[0] and fifo.is_fifo(), err
    target = tmp_path / "precious.txt"
    target.write_text("keep\n")
    (tmp_path / "e.json").symlink_to(target)
    rc = main(["simulate", "-o", str(tmp_path / "e.csv")])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and "its JSON sidecar" in err[0] and "symbolic link" in err[0], err
    assert target.read_text() == "keep\n" and not (tmp_path / "e.csv").exists()


# --------------------------------------------------------------------------
# a writer killed outright leaves its staging directory; the next save removes it
# --------------------------------------------------------------------------
_KILLED_WRITER = r"""
import sys, time
from pathlib import Path
from bayes_bw._staging import staged_directory
with staged_directory(sys.argv[1], run_files=("a.txt",)) as st:
    (Path(st.path) / "a.txt").write_text("half-written run")
    print(st.path, flush=True)
    time.sleep(60)
"""


def test_staging_directory_of_a_killed_writer_is_removed_by_the_next_save(tmp_path):
    target = tmp_path / "run"
    with _staging.staged_directory(target, run_files=("a.txt",)) as st:
        (Path(st.path) / "a.txt").write_text("first run")
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    staging = Path(proc.stdout.readline().strip())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stdout.close()
    assert staging.is_dir() and staging.name.startswith(f".run.new-{proc.pid}@")
    assert (target / "a.txt").read_text() == "first run"  # the killed writer never swapped

    host = _staging._writer_tag().split("@", 1)[1]
    live = tmp_path / f".run.new-{os.getpid()}@{host}-abcdefgh"  # a writer that is still running
    other_host = tmp_path / f".run.new-{proc.pid}@{host}x-abcdefgh"  # a dead pid, but on another host
    other_run = tmp_path / f".runs.new-{proc.pid}@{host}-abcdefgh"  # another target's name
    for d in (live, other_host, other_run):
        d.mkdir()
    with _staging.staged_directory(target, run_files=("a.txt",)) as st:
        (Path(st.path) / "a.txt").write_text("second run")
    assert not staging.exists()
    assert live.is_dir() and other_host.is_dir() and other_run.is_dir()
    assert (target / "a.txt").read_text() == "second run"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".run.")) == sorted(
        [live.name, other_host.name])

"""The ``bayes-bw`` command line: help, version, JSON output, bad input (exit 2, one line), closed pipes.

Every bad-input case fails before any fitting or sampling: the estimator and
the emcee sampler are replaced by functions that fail the test if called.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import emcee
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, list_datasets, synthetic
from bayes_bw.cli import EXIT_BROKEN_PIPE, build_parser, main

SCRIPT = Path(sys.executable).with_name("bayes-bw")
COMMANDS = ("simulate", "datasets", "estimate", "reproduce", "sample", "fit", "report", "compare", "sensitivity",
            "oscillator-estimate", "predict", "validate", "benchmark-data", "batch", "joint")
DATA_COMMANDS = ("estimate", "sample", "fit")


@pytest.fixture
def no_fitting(monkeypatch):
    """Fail the test if the two-stage estimator runs or an emcee sampler is built."""
    import bayes_bw.estimate

    def forbidden(*args, **kwargs):
        raise AssertionError("fitting or sampling started on bad input")

    monkeypatch.setattr(emcee.EnsembleSampler, "__init__", forbidden)
    monkeypatch.setattr(bayes_bw.estimate, "estimate", forbidden)
    monkeypatch.setattr(bayes_bw.estimate, "multistart", forbidden)


@pytest.fixture(scope="module")
def good_csv(tmp_path_factory):
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=4)
    return data.to_csv(tmp_path_factory.mktemp("cli") / "good.csv")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _rows(n: int = 12, nan_lines=()) -> str:
    """A CSV body of ``n`` rows at 200 Hz; rows at the given file line numbers hold a NaN."""
    lines = ["t,x,z"]
    for i in range(n):
        lineno = i + 2  # the header is line 1
        z = "nan" if lineno in nan_lines else f"{0.1 * (i % 5):.3f}"
        lines.append(f"{0.005 * i:.3f},{0.2 * ((i % 7) - 3):.3f},{z}")
    return "\n".join(lines) + "\n"


def _argv(cmd: str, data: str, tmp_path: Path) -> list[str]:
    if cmd == "estimate":
        return [cmd, data]
    return [cmd, data, "-o", str(tmp_path / "run"), "--no-progress"]


def _one_error_line(capsys, cmd: str) -> str:
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"bayes-bw {cmd}: error: "), lines[0]
    return lines[0]


# -- bad input: exit 2 and one line, for every command that reads data -----------------------------------------
BAD_DATA = [
    ("missing file", None, r"data file not found: '.*nope\.csv'"),
    ("unknown column", "t,x,q\n0,0,0\n0.005,0.1,0.1\n", r"good\.csv: unknown column 'q'; expected columns t, x, z"),
    ("missing column", "t,x\n0,0\n0.005,0.1\n", r"missing column 'z'"),
    ("NaN rows", _rows(12, nan_lines=(4, 9)), r"2 row\(s\) with empty, NaN or inf values at line\(s\) 4, 9$"),
    ("non-numeric", "t,x,z\n0,0,0\n0.005,abc,0.1\n", r"line 3 has a non-numeric value"),
    ("empty", "", r"file is empty"),
]


@pytest.mark.parametrize("cmd", DATA_COMMANDS)
@pytest.mark.parametrize("case, text, match", BAD_DATA, ids=[c[0] for c in BAD_DATA])
def test_bad_data_file_exit_2_one_line(cmd, case, text, match, tmp_path, capsys, no_fitting):
    path = tmp_path / ("nope.csv" if text is None else "good.csv")
    if text is not None:
        _write(path, text)
    assert main(_argv(cmd, str(path), tmp_path)) == 2
    line = _one_error_line(capsys, cmd)
    assert re.search(match, line), line
    assert not (tmp_path / "run").exists()  # nothing written


@pytest.mark.parametrize("cmd", DATA_COMMANDS)
def test_unknown_dataset_name_exit_2(cmd, tmp_path, capsys, no_fitting):
    assert main(_argv(cmd, "harmonic_3hz_55pct", tmp_path)) == 2
    line = _one_error_line(capsys, cmd)
    assert "no data file or bundled dataset named 'harmonic_3hz_55pct'" in line
    assert "harmonic_3hz_5pct" in line  # the message lists the available names


@pytest.mark.parametrize("cmd", DATA_COMMANDS)
def test_unknown_model_exit_2(cmd, good_csv, tmp_path, capsys, no_fitting):
    assert main([*_argv(cmd, str(good_csv), tmp_path), "--model", "wen"]) == 2
    line = _one_error_line(capsys, cmd)
    assert "argument --model: invalid choice: 'wen'" in line


def test_fit_without_data_still_rejects_a_bad_model(tmp_path, capsys, no_fitting):
    assert main(["fit", "-o", str(tmp_path / "run"), "--model", "boucwen"]) == 2
    assert "invalid choice: 'boucwen'" in _one_error_line(capsys, "fit")


# the report reads a run directory, and optionally the data of the run
BAD_REPORT = [
    (["RUN_MISSING"], r"run directory not found: '.*nowhere'"),
    (["RUN_EMPTY"], r"has no posterior\.nc; write a run directory with `bayes-bw sample"),
    (["RUN_FILE"], r"RUN_DIR must be a directory"),
    (["RUN_EMPTY", "--data", "DATA_MISSING"], r"data file not found: '.*nope\.csv'"),
    (["RUN_EMPTY", "--data", "DATA_COLUMNS"], r"unknown column 'q'"),
    (["RUN_EMPTY", "--data", "DATA_NAN"], r"1 row\(s\) with empty, NaN or inf values at line\(s\) 6$"),
    (["RUN_EMPTY", "--data", "harmonic_3hz_55pct"], r"no data file or bundled dataset named 'harmonic_3hz_55pct'"),
]


@pytest.mark.parametrize("args, match", BAD_REPORT, ids=[" ".join(a) for a, _ in BAD_REPORT])
def test_report_bad_input_exit_2(args, match, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    subs = {
        "RUN_MISSING": str(tmp_path / "nowhere"),
        "RUN_EMPTY": str(tmp_path / "empty"),
        "RUN_FILE": str(_write(tmp_path / "file.txt", "x")),
        "DATA_MISSING": str(tmp_path / "nope.csv"),
        "DATA_COLUMNS": str(_write(tmp_path / "cols.csv", "t,x,q\n0,0,0\n")),
        "DATA_NAN": str(_write(tmp_path / "nan.csv", _rows(8, nan_lines=(6,)))),
    }
    assert main(["report", *[subs.get(a, a) for a in args]]) == 2
    line = _one_error_line(capsys, "report")
    assert re.search(match, line), line
    assert not (tmp_path / "empty" / "report.html").exists()


def test_usage_errors_raised_by_a_command_carry_its_prefix(capsys):
    assert main(["reproduce", "table2", "--seeds", "0"]) == 2
    assert _one_error_line(capsys, "reproduce").endswith(
        "error: argument --seeds: must be an integer in [1, 10000], got 0")
    assert main(["simulate", "--params", "c0.05"]) == 2
    assert "--params: expected name=value pairs" in _one_error_line(capsys, "simulate")


def test_unknown_command_and_option(capsys):
    assert main(["frobnicate"]) == 2
    _, err = capsys.readouterr()
    assert err.startswith("bayes-bw: error: argument COMMAND: invalid choice: 'frobnicate'") and err.count("\n") == 1
    assert main(["report", "run", "--frobnicate"]) == 2
    _, err = capsys.readouterr()
    assert err == "bayes-bw report: error: unrecognized arguments: --frobnicate\n"


def test_console_script_has_no_traceback(tmp_path):
    proc = subprocess.run([str(SCRIPT), "sample", str(tmp_path / "nope.csv"), "-o", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == f"bayes-bw sample: error: data file not found: '{tmp_path / 'nope.csv'}'\n"


# -- help, version, JSON --------------------------------------------------------------------------------------
def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return parser, action.choices


def test_every_command_is_documented_with_an_example():
    parser, subs = _subparsers()
    assert set(subs) == set(COMMANDS)
    main_help = parser.format_help()
    for cmd in COMMANDS:
        assert re.search(rf"^\s+{cmd}\s", main_help, re.M), f"{cmd} missing from bayes-bw --help"
        text = subs[cmd].format_help()
        assert subs[cmd].description and len(subs[cmd].description) > 40, cmd
        assert "examples:" in text, cmd
        assert re.search(rf"^\s+bayes-bw {cmd}\b", text, re.M), f"no example of bayes-bw {cmd}"
        assert "(default: None)" not in text and "(default: False)" not in text, cmd
        assert max(len(line) for line in text.splitlines()) <= 120, cmd


def test_consistent_option_names():
    _, subs = _subparsers()
    opts = {cmd: {s for a in p._actions for s in a.option_strings} for cmd, p in subs.items()}
    for cmd in COMMANDS:
        assert "--json" in opts[cmd], f"{cmd} has no --json"
    for cmd in ("simulate", "sample", "fit", "report"):
        assert {"-o", "--output"} <= opts[cmd], cmd
    for cmd in ("simulate", "estimate", "sample", "fit"):
        assert "--model" in opts[cmd], cmd
    for cmd in ("simulate", "reproduce", "sample", "fit"):
        assert "--seed" in opts[cmd], cmd


def test_help_and_version_exit_0(capsys):
    from bayes_bw import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"bayes-bw {__version__}\n"
    assert main(["report", "--help"]) == 0
    assert "usage: bayes-bw report" in capsys.readouterr().out
    assert main([]) == 2  # no command: the help, and the usage status
    assert "usage: bayes-bw" in capsys.readouterr().out


def test_datasets_json_is_one_parsable_object(capsys):
    assert main(["datasets", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(list_datasets())


# -- closed pipes -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [["datasets"], ["datasets", "--json"], ["--help"]])
def test_closed_stdout_pipe_gives_no_traceback(args):
    """``bayes-bw datasets | head -0``: the reader is gone before the first write."""
    proc = subprocess.Popen([str(SCRIPT), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # long before the interpreter has started and imported numba
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=120)
    proc.stderr.close()
    assert err == ""
    assert rc in (0, EXIT_BROKEN_PIPE)
    if args[0] == "datasets":
        assert rc == EXIT_BROKEN_PIPE


# -- hostile option values and files: one line naming the option, exit 2, nothing started ------------------------
@pytest.mark.parametrize("cmd", ("sample", "fit"))
@pytest.mark.parametrize("opts, match", [
    (["--eps", "1e300"], r"argument --eps: must be in \(0, 10\], got 1e\+300"),
    (["--eps", "0"], r"argument --eps: must be in \(0, 10\], got 0"),
    (["--seed", str(2**70)], r"argument --seed: must be an integer in \[0, 4294967295\], got 1.18059e\+21"),
    (["--seed", "-1"], r"argument --seed: must be an integer in \[0, 4294967295\], got -1"),
    (["--seed", "1_0"], r"argument --seed: expected an integer in \[0, 4294967295\], got '1_0'"),
    (["--max-steps", "0"], r"argument --max-steps: must be an integer in \[1, 1000000\], got 0"),
    (["--walkers", "1000", "--max-steps", "100000"],
     r"--walkers 1000 x --max-steps 100000 = 1e\+08 walker-steps; at most 2e\+07"),
], ids=["eps_huge", "eps_zero", "seed_huge", "seed_negative", "seed_underscore", "steps", "walker_steps"])
def test_sampler_options_are_bounded(cmd, opts, match, good_csv, tmp_path, capsys, no_fitting, monkeypatch):
    import bayes_bw.sampler

    monkeypatch.setattr(bayes_bw.sampler, "sample", lambda *a, **k: (_ for _ in ()).throw(AssertionError("sampled")))
    assert main([*_argv(cmd, str(good_csv), tmp_path), *opts]) == 2
    line = _one_error_line(capsys, cmd)
    assert re.search(match, line), line
    assert not (tmp_path / "run").exists()


def test_data_path_that_is_a_directory_or_has_a_bad_sidecar(tmp_path, capsys, no_fitting):
    (tmp_path / "d.csv").mkdir()
    assert main(["estimate", str(tmp_path / "d.csv")]) == 2
    assert re.search(r"error: data file '.*d.csv' is a directory", _one_error_line(capsys, "estimate"))
    path = _write(tmp_path / "s.csv", _rows(12))
    path.with_suffix(".json").write_text('{"truth": {"model": "present", "params": {"m": 0.6}}}')
    assert main(["estimate", str(path)]) == 2
    assert re.search(r"error: sidecar '.*s.json': key 'truth.params' lacks 'c', 'alpha'",
                     _one_error_line(capsys, "estimate"))


def test_a_bare_key_error_is_named_as_a_missing_key(capsys, monkeypatch):
    import bayes_bw.cli.records

    def broken(args):
        return {}["frequency"]

    monkeypatch.setattr(bayes_bw.cli.records, "_run_datasets", broken)
    assert main(["datasets"]) == 2
    assert _one_error_line(capsys, "datasets").endswith("error: missing key 'frequency' in the input")


def test_warnings_print_one_line_once_without_source(capsys, monkeypatch):
    import warnings

    import bayes_bw.cli.records
    from bayes_bw.exceptions import ConvergenceWarning

    def warns(args):
        for _ in range(3):
            warnings.warn("the chain is shorter than 50 tau", ConvergenceWarning, stacklevel=1)
        warnings.warn("R-hat  1.02\n  above 1.01", ConvergenceWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(bayes_bw.cli.records, "_run_datasets", warns)
    assert main(["datasets"]) == 0
    out, err = capsys.readouterr()
    assert out == ""
    assert err == ("bayes-bw datasets: warning: the chain is shorter than 50 tau\n"
                   "bayes-bw datasets: warning: R-hat 1.02 above 1.01\n")
    # the printer is local to main: afterwards warnings go through Python's default machinery again
    assert warnings.showwarning is not None and "bayes_bw" not in getattr(warnings.showwarning, "__module__", "")


def test_compare_off_a_terminal_prints_a_line_per_model_and_no_progress_silences_it(good_csv, tmp_path, capsys,
                                                                                      monkeypatch):
    from types import SimpleNamespace

    import bayes_bw.compare

    calls = []

    def fake_compare(data, models, seed, sample_kwargs, on_model, likelihood):
        calls.append((sample_kwargs["progress"], on_model is not None, likelihood))
        for i, name in enumerate(models):
            if on_model is not None:
                on_model(i, SimpleNamespace(model=name, Ez_posterior=0.0123, posterior=SimpleNamespace(n_steps=500)))
        return SimpleNamespace(save=lambda out: None, format=lambda: "table", to_dict=lambda: {"x": float("nan")},
                               fits={m: None for m in models})

    monkeypatch.setattr(bayes_bw.compare, "compare_models", fake_compare)
    argv = ["compare", str(good_csv), "-o", str(tmp_path / "cmp"), "--models", "bw", "present"]
    assert main(argv) == 0  # capsys: stderr is not a terminal
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("bayes-bw compare: [1/2] bw: E_z 1.23 % (posterior mean), 500 steps")
    assert lines[1].startswith("bayes-bw compare: [2/2] present:")
    assert main([*argv, "--no-progress", "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and json.loads(out) == {"x": None}  # valid JSON: NaN is null
    assert calls == [(None, True, "auto"), (False, False, "auto")]


def test_sensitivity_starts_are_bounded(tmp_path, capsys, no_fitting):
    starts = ",".join(f"0.5:{1 + i / 100}" for i in range(101))
    assert main(["sensitivity", "-o", str(tmp_path / "s"), "--starts", starts]) == 2
    assert _one_error_line(capsys, "sensitivity").endswith("error: --starts: 101 starts; at most 100 (each runs an "
                                                           "estimate and posteriors)")
    assert not (tmp_path / "s").exists()


def test_moves_option_and_the_pilot_line(tmp_path, capsys):
    """``--moves``: the default prints the pilot's verdict; ``ensemble`` runs without one; a bad name is one
    error line, exit 2, nothing written."""
    base = ["sample", "harmonic_3hz_5pct", "--max-steps", "100", "--walkers", "16", "--no-plots", "--no-progress"]
    assert main([*base, "-o", str(tmp_path / "a")]) in (0, 3)
    out = capsys.readouterr().out
    assert re.search(r"moves: pilot of 200 steps; its Student t (fits|does not fit) \(k_hat -?\d", out), out
    assert main([*base, "-o", str(tmp_path / "b"), "--moves", "ensemble"]) in (0, 3)
    assert "moves: pilot" not in capsys.readouterr().out
    assert main([*base, "-o", str(tmp_path / "c"), "--moves", "fast"]) == 2
    assert "argument --moves: invalid choice: 'fast'" in _one_error_line(capsys, "sample")
    assert not (tmp_path / "c").exists()

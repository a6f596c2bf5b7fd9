"""Property-based tests of the input boundary: data files, sidecars and command-line options.

One promise per test (STYLE.md 16): whatever bytes, tables or JSON a user
hands over, :func:`bayes_bw.read_csv` returns a Dataset or raises
:class:`bayes_bw.data.DataFileError` (for a path that is not a file:
FileNotFoundError or IsADirectoryError), never another exception; whatever
option values the CLI is given, it exits with a documented status (0, 1 for a
fit that did not converge, 2 for bad input, with one line
``bayes-bw CMD: error: ...``), never a traceback, and writes nothing outside
``-o``. Hypothesis runs derandomized (the same examples on every run, so CI is
reproducible) with a fixed, small number of examples per test so that the
module takes well under a minute.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
import warnings
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, Dataset, harmonic, read_csv, synthetic  # noqa: E402
from bayes_bw.cli import main  # noqa: E402
from bayes_bw.data import OPTIONAL_COLUMNS, REQUIRED_COLUMNS, DataFileError  # noqa: E402


def _fast(n: int):
    """Derandomized (reproducible), no deadline, no example database, ``n`` examples."""
    return settings(max_examples=n, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@contextlib.contextmanager
def _workdir():
    """A fresh directory as the working directory (the CLI's relative paths land in it)."""
    old = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="bayes_bw_fuzz_") as d:
        os.chdir(d)
        try:
            yield Path(d)
        finally:
            os.chdir(old)


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


def _read(path: Path):
    """read_csv's promise: a Dataset or a DataFileError, nothing else."""
    try:
        return read_csv(path)
    except DataFileError as exc:
        text = str(exc)
        assert "\n" not in text and text, text
        return exc


# -- CSV files ---------------------------------------------------------------------------------------------------
@_fast(150)
@given(st.binary(max_size=600))
def test_random_bytes_give_a_dataset_or_a_data_file_error(raw):
    with _workdir() as d:
        path = d / "r.csv"
        path.write_bytes(raw)
        _read(path)


_COLUMNS = st.sampled_from(REQUIRED_COLUMNS + OPTIONAL_COLUMNS + ("q", "T", " x ", "\ufefft", ""))
_FIELD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**20, 10**20).map(str),
    st.sampled_from(["", " ", "1_0", "\u0663", "\uff11", "0x1", "1e", "1e400", "-1e-400", "inf", "-NaN", "1.2.3",
                     '"1"', "# c", "1e150", "1e151", "1e-151", "\x00", "é"]),
    st.text(max_size=6),
)


@st.composite
def _tables(draw):
    header = draw(st.lists(_COLUMNS, min_size=1, max_size=5))
    n = draw(st.integers(0, 14))
    regular = draw(st.booleans())  # a well-formed t column half of the time, so parsing goes further
    lines = [",".join(header)]
    for i in range(n):
        row = [draw(_FIELD) for _ in header]
        if regular and "t" in header:
            row[header.index("t")] = repr(0.005 * i)
        lines.append(",".join(row))
    text = draw(st.sampled_from(["\n", "\r\n"])).join(lines) + "\n"
    return (b"\xef\xbb\xbf" if draw(st.booleans()) else b"") + text.encode("utf-8")


@_fast(200)
@given(_tables())
@example(("t,x,z\n" + "".join(f"{0.005 * i!r},{math.sin(i)!r},{math.cos(i)!r}\n" for i in range(12))).encode())
def test_random_tables_give_a_dataset_or_a_data_file_error(raw):
    with _workdir() as d:
        path = d / "t.csv"
        path.write_bytes(raw)
        got = _read(path)
        if isinstance(got, Dataset):  # what was accepted is what the file says, and finite
            assert got.n_samples >= 8 and all(math.isfinite(v) for v in got.x)


# -- JSON sidecars -----------------------------------------------------------------------------------------------
_JSON = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers(-10**30, 10**30) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
_KEYS = st.sampled_from(["units", "provenance", "truth", "k", "k_n", "name", "format", "version"])
_SUB = st.sampled_from(["excitation", "fundamental", "kind", "frequency", "model", "params", "eps", "x", "z",
                        "c", "m", "alpha", "beta", "gamma", "n"])
_SIDE_VALUE = st.recursive(
    _JSON | st.sampled_from(["harmonic", "present", "bw", "coupled", 3.0, 1.5, 6.0, -1.0]),
    lambda inner: st.dictionaries(_SUB, inner, max_size=6),
    max_leaves=16,
)


@pytest.fixture(scope="module")
def good_csv_text():
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0, cycles=4), noise=0.02, seed=2)
    with tempfile.TemporaryDirectory() as d:
        data.to_csv(Path(d) / "g.csv")
        return (Path(d) / "g.csv").read_text(), json.loads((Path(d) / "g.json").read_text())


@_fast(200)
@given(st.one_of(_JSON, st.dictionaries(_KEYS, _SIDE_VALUE, max_size=6)))
def test_random_sidecars_give_a_dataset_or_a_data_file_error(good_csv_text, meta):
    csv_text, _ = good_csv_text
    with _workdir() as d:
        (d / "g.csv").write_text(csv_text)
        (d / "g.json").write_text(json.dumps(meta))
        got = _read(d / "g.csv")
        if isinstance(got, Dataset):  # whatever was accepted can be used: the fundamental, the truth
            got.fundamental  # noqa: B018
            got.true_params()


@_fast(60)
@given(st.sampled_from(["provenance", "truth", "units"]), _SIDE_VALUE)
def test_random_values_under_the_real_sidecar_keys(good_csv_text, key, value):
    csv_text, side = good_csv_text
    with _workdir() as d:
        (d / "g.csv").write_text(csv_text)
        (d / "g.json").write_text(json.dumps({**side, key: value}))
        got = _read(d / "g.csv")
        if isinstance(got, Dataset):
            got.fundamental  # noqa: B018
            got.true_params()


# -- command-line options ----------------------------------------------------------------------------------------
_VALUES = st.sampled_from(["0", "-1", "1", "2.5", "10", "1e-300", "1e300", "inf", "nan", "-0", "1_0", "\u0663",
                           "abc", "", " 5", "0x10", str(2**70), "4294967296", "1e5", "0.05", "3"])


def _run_cli(argv: list[str], workdir: Path, out: Path) -> tuple[int, str, str]:
    """Run ``main(argv)`` in-process as a user would (default warning filters); check the promises."""
    before = _files(workdir)
    stdout, stderr = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        warnings.simplefilter("default")
        rc = main(argv)
    err = stderr.getvalue()
    assert "Traceback" not in err, err
    new = _files(workdir) - before
    assert all(p == out or out in p.parents for p in new), sorted(map(str, new))
    if rc == 2:
        errors = [ln for ln in err.splitlines() if ": error: " in ln]
        assert len(errors) == 1 and errors[0].startswith(f"bayes-bw {argv[0]}: error: "), err
    return rc, stdout.getvalue(), err


def _options(names: list[str]):
    return st.lists(st.tuples(st.sampled_from(names), _VALUES), max_size=3).map(
        lambda pairs: [part for name, value in pairs for part in (name, value)])


SIMULATE_OPTIONS = ["--amplitude", "--frequency", "--cycles", "--fs", "--f-start", "--f-stop", "--duration",
                    "--slope", "--rms", "--noise", "--seed"]


@_fast(40)
@given(st.sampled_from(["harmonic", "swept", "rail"]), _options(SIMULATE_OPTIONS), st.booleans())
@example("harmonic", ["--cycles", "3", "--noise", "0.05"], True)  # the success path is among the examples
def test_simulate_options_give_exit_0_or_2_and_stay_in_the_output(excitation, opts, as_json):
    with _workdir() as d:
        out = d / "out"
        argv = ["simulate", "--excitation", excitation, *opts, "-o", str(out / "s.csv")] + (["--json"] * as_json)
        rc, stdout, _ = _run_cli(argv, d, out)
        assert rc in (0, 2)
        if rc == 0 and as_json:
            json.loads(stdout, parse_constant=lambda c: pytest.fail(f"bare {c} in --json output"))


@pytest.fixture(scope="module")
def data_file():
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=7)
    d = Path(tempfile.mkdtemp(prefix="bayes_bw_fuzz_data_"))
    data.to_csv(d / "data.csv")
    yield d / "data.csv"
    for p in d.iterdir():
        p.unlink()
    d.rmdir()


@_fast(12)
@given(_options(["--m0", "--n0", "--seed", "--bootstrap"]), st.sampled_from(["present", "bw"]))
@example([], "present")
def test_estimate_options_give_a_documented_exit_status(data_file, opts, model):
    with _workdir() as d:
        rc, _, _ = _run_cli(["estimate", str(data_file), "--model", model, *opts, "--json"], d, d / "nothing")
        assert rc in (0, 1, 2)


@_fast(6)
@given(_options(["--eps", "--seed", "--walkers", "--max-steps"]))
@example([])
@example(["--eps", "0.05", "--walkers", "16"])
def test_sample_options_give_exit_0_2_or_3_and_stay_in_the_output(data_file, opts):
    with _workdir() as d:
        out = d / "run"
        argv = ["sample", str(data_file), "-o", str(out), "--max-steps", "1", *opts, "--no-plots", "--no-progress",
                "--json"]
        rc, stdout, _ = _run_cli(argv, d, out)
        # 3: the chain stopped at --max-steps without meeting the stopping rule (files written, as documented)
        assert rc in (0, 2, 3)
        if rc in (0, 3):
            json.loads(stdout, parse_constant=lambda c: pytest.fail(f"bare {c} in --json output"))

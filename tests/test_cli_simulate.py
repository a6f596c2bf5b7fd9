"""``bayes-bw simulate``: results, files, and bad arguments (one line on stderr, exit 2)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, read_csv, swept_sine, synthetic
from bayes_bw.cli import main

SCRIPT = Path(sys.executable).with_name("bayes-bw")


def test_json_summary_of_the_canonical_case(capsys):
    t0 = time.perf_counter()
    assert main(["simulate", "--json"]) == 0
    wall = time.perf_counter() - t0
    out, err = capsys.readouterr()
    assert err == ""
    s = json.loads(out)
    sim = GeneralizedBoucWen().simulate(CANONICAL_TRUTH, harmonic(1.0, 3.0))
    assert s["model"] == "present" and s["params"] == CANONICAL_TRUTH
    assert (s["n_samples"], s["reversals"], s["substeps"]) == (667, 20, 2)
    assert s["z_max"] == float(sim.z.max()) and s["z_min"] == float(sim.z.min())
    assert s["z_bw_peak"] == pytest.approx(np.max(np.abs(sim.z_bw)), rel=1e-15)
    assert s["z_bw_peak"] <= 1.0  # (alpha / (beta + gamma))^(1/n) = 1
    # the timed part is 5 batches of 64 simulations inside this call: it cannot have taken longer than the call,
    # and each simulation is at least one pass over the 667 x 2 RK4 steps (> 1 ns each on any machine)
    assert 667 * 2 * 1e-3 < s["us_per_simulation"] <= wall * 1e6 / (5 * 64)


def test_human_summary(capsys):
    assert main(["simulate"]) == 0
    out, _ = capsys.readouterr()
    assert "GeneralizedBoucWen (present)" in out
    assert "harmonic, 667 samples at 200 Hz, 20 reversals" in out


def test_output_file_is_the_synthetic_dataset(tmp_path, capsys):
    path = tmp_path / "d.csv"
    assert main(["simulate", "--noise", "0.05", "--seed", "1", "-o", str(path)]) == 0
    assert str(path) in capsys.readouterr().out
    got = read_csv(path)
    want = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    np.testing.assert_array_equal(got.x, want.x)
    np.testing.assert_array_equal(got.z, want.z)
    assert got.truth == want.truth and got.fundamental == 3.0


def test_swept_model_choice(tmp_path, capsys):
    params = "c=0.0055,m=0.77,alpha=0.9614,beta=1.1226,gamma=-0.6724,n=2.8639"
    path = tmp_path / "s.csv"
    assert main(["simulate", "--model", "coupled", "--excitation", "swept", "--duration", "4", "--params", params,
                 "-o", str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["model"] == "coupled" and s["excitation"]["kind"] == "swept_sine"
    got = read_csv(path)
    assert got.truth["model"] == "coupled"
    exc = swept_sine(1.0, 10.0, 4.0)
    np.testing.assert_array_equal(got.x, exc.x)


BAD = [
    (["--model", "wen"], r"--model: invalid choice: 'wen'"),
    (["--params", "c=abc"], r"--params: value of 'c' is not a number: 'abc'"),
    (["--params", "c0.05"], r"--params: expected name=value pairs"),
    (["--params", "c=0.05"], r"missing parameter 'm'"),
    (["--params", "c=0.05,m=0.6,alpha=1,beta=0.8,gamma=0.2,n=3,q=1"], r"unknown parameter 'q'"),
    (["--params", "c=0.05,m=-0.6,alpha=1,beta=0.8,gamma=0.2,n=3"], r"parameter m must be > 0, got -0.6"),
    (["--params", "c=0.05,m=0.6,alpha=1,beta=0.8,gamma=0.2,n=nan"], r"parameter n must be finite"),
    (["--params", "c=0.05,m=0.6,alpha=1,beta=-2,gamma=-2,n=3"], r"the state blows up"),
    (["--model", "bw", "--params", "alpha=1,beta=0.8,gamma=0.2,n=3,c=0.1"], r"unknown parameter 'c'"),
    (["--frequency", "-1"], r"argument --frequency: must be > 0, got -1$"),
    (["--frequency", "abc"], r"argument --frequency: expected a decimal number, got 'abc'"),
    (["--frequency", "1_0"], r"argument --frequency: expected a decimal number, got '1_0'"),
    (["--frequency", "\u0663"], r"argument --frequency: expected a decimal number"),
    (["--cycles", "1e12"], r"--cycles 1e\+12 x --fs 200 / --frequency 3 gives 6.67e\+13 samples; at most 100000"),
    (["--cycles", "1e7"], r"gives 6.67e\+08 samples; at most 100000 are simulated"),
    (["--cycles", "1e308", "--fs", "1e308"], r"gives inf samples; at most 100000"),
    (["--excitation", "swept", "--duration", "1e6"], r"--duration 1e\+06 x --fs 200 gives 2e\+08 samples"),
    (["--excitation", "rail", "--duration", "400"], r"needs 2.88e\+08 samples x frequency lines; at most 2e\+07"),
    (["--amplitude", "1e300"], r"argument --amplitude: must be in \(0, 1e\+06\], got 1e\+300"),
    (["--seed", str(2**70)], r"argument --seed: must be an integer in \[0, 4294967295\], got 1.18059e\+21"),
    (["--seed", str(2**32)], r"argument --seed: must be an integer in \[0, 4294967295\], got 4294967296"),
    (["--fs", "5"], r"fs must exceed twice the frequency"),
    (["--cycles", "0.01"], r"cycles=0.01 .* need >= 8"),
    (["--excitation", "swept", "--f-start", "5", "--f-stop", "2"], r"f_stop must exceed f_start"),
    (["--excitation", "rail", "--f-stop", "200"], r"band must satisfy"),
    (["--excitation", "rail", "--seed", "-1"], r"argument --seed: must be an integer in \[0, 4294967295\], got -1"),
    (["--excitation", "noise"], r"--excitation: invalid choice"),
    (["--noise", "-0.1", "-o", "OUT.csv"], r"argument --noise: must be in \[0, 10\], got -0.1"),
    (["--noise", "inf", "-o", "OUT.csv"], r"argument --noise: expected a decimal number, got 'inf'"),
    (["-o", "OUT.txt"], r"path must end in .csv"),
    (["--bogus"], r"unrecognized arguments: --bogus"),
]


@pytest.mark.parametrize("args, match", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_arguments_one_line_exit_2(tmp_path, capsys, args, match):
    args = [a.replace("OUT", str(tmp_path / "out")) for a in args]
    assert main(["simulate", *args]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert re.search(match, lines[0]), lines[0]
    assert not list(tmp_path.iterdir())  # nothing written


def test_unknown_command(capsys):
    assert main(["frobnicate"]) == 2
    _, err = capsys.readouterr()
    assert len(err.splitlines()) == 1 and "invalid choice: 'frobnicate'" in err


def test_console_script_bad_argument_has_no_traceback():
    """The installed console script: one line on stderr, status 2, no traceback."""
    assert SCRIPT.is_file(), f"console script not installed next to {sys.executable}"
    proc = subprocess.run([str(SCRIPT), "simulate", "--params", "c=0.05,m=0,alpha=1,beta=0.8,gamma=0.2,n=3"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.splitlines() == ["bayes-bw simulate: error: parameter m must be > 0, got 0.0"]
    assert "Traceback" not in proc.stderr

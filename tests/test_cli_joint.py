"""``bayes-bw joint``: the joint fit's run directory and report, and its bad input (exit 2, one line).

Two short records (3 cycles, canonical truth, 3 and 5 Hz, noise on z only) and a 200-step chain:
the checks are about what is written, not about convergence (tests/test_joint.py covers the sampler).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.cli import main


@pytest.fixture(scope="module")
def two_records(tmp_path_factory):
    d = tmp_path_factory.mktemp("joint")
    paths = []
    for f, eps, seed, name in ((3.0, 0.01, 11, "h3<b>"), (5.0, 0.05, 12, "h5")):
        data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, f, cycles=3), noise=eps, seed=seed,
                         noise_on="z", name=name)
        paths.append(str(data.to_csv(d / f"h{int(f)}.csv")))
    return paths


def test_joint_writes_run_directory_and_report(two_records, tmp_path, capsys):
    import arviz as az

    out = tmp_path / "joint"
    assert main(["joint", *two_records, "-o", str(out), "--max-steps", "200", "--json"]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert {p.name for p in out.iterdir()} == {"posterior.nc", "summary.json", "summary.csv", "report.html"}
    assert summ == json.loads((out / "summary.json").read_text())
    assert [r["label"] for r in summ["records"]] == ["h3<b>", "h5"]
    assert [r["frequency"] for r in summ["records"]] == [3.0, 5.0]
    assert summ["names"] == ["c", "m", "alpha", "beta", "gamma", "n", "eps_h3<b>", "eps_h5"]
    # independent of the summary code: the means of the draws in posterior.nc
    post = az.from_netcdf(out / "posterior.nc").posterior
    for k in summ["names"]:
        assert summ["params"][k]["mean"] == pytest.approx(float(np.mean(post[k].values)), rel=1e-12)
    assert all(0 < r["E_z_joint"] < 0.2 for r in summ["records"])
    page = (out / "report.html").read_text()
    assert "h3&lt;b&gt;" in page and "h3<b>" not in page
    assert "data:image/png;base64," in page


@pytest.mark.parametrize("args, match", [
    (["ONE"], r"a joint fit needs at least two records, got 1"),
    (["ONE", "nope.csv"], r"no data file or bundled dataset named 'nope.csv'|data file not found: 'nope.csv'"),
    (["ONE", "ONE", "--max-steps", "0"], r"argument --max-steps: must be an integer in \[1, 1000000\], got 0"),
    (["ONE", "ONE", "--prior", "n=3"], r"--prior: expected NAME=LOW:HIGH"),
])
def test_joint_bad_input_exit_2_one_line(args, match, two_records, tmp_path, capsys):
    import re

    argv = ["joint", *[two_records[0] if a == "ONE" else a for a in args], "-o", str(tmp_path / "j")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bayes-bw joint: error: "), err
    assert re.search(match, err[0]), err[0]
    assert not (tmp_path / "j").exists()

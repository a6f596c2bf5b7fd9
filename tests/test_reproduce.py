"""Tests of the Section 3.4 reproduction (bayes_bw.reproduce) and ``bayes-bw reproduce``."""

import json

import numpy as np
import pytest

from bayes_bw.cli import main
from bayes_bw.estimate import TABLE4_GRID
from bayes_bw.reproduce import (
    METHODS,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PAPER_TABLE4,
    PAPER_TRUTH,
    case_data,
    table2,
    table4,
)


def test_paper_rows_are_the_printed_tables():
    assert list(PAPER_TABLE2) == [0.01, 0.02, 0.05, 0.10]
    assert list(PAPER_TABLE3) == [1.0, 3.0, 5.0, 7.0]
    assert list(PAPER_TABLE4) == list(TABLE4_GRID)
    for table in (PAPER_TABLE2, PAPER_TABLE3, PAPER_TABLE4):
        assert all(len(row) == 6 for row in table.values())
    # spot checks against the printed values: Table 2 at 10 %, Table 4's failed start
    assert PAPER_TABLE2[0.10] == (0.0481, 0.6198, 1.0025, 0.6988, 0.3002, 2.6160)
    assert PAPER_TABLE4[(0.8, 3.0)][3] == 94.192 and PAPER_TABLE4[(0.8, 3.0)][5] == 46.417
    assert PAPER_TRUTH == {"c": 0.05, "m": 0.6, "alpha": 1.0, "beta": 0.8, "gamma": 0.2, "n": 3.0}


def test_case_data_is_the_section_34_record():
    d = case_data(3.0, 0.05, seed=2)
    assert d.n_samples == 667 and d.truth["eps"] == 0.05
    assert d.truth["params"] == PAPER_TRUTH
    assert case_data(1.0, 0.05).n_samples == 2000 and case_data(7.0, 0.05).n_samples == 286
    assert np.max(np.abs(d.x_true)) == pytest.approx(1.0, abs=1e-3)


def test_table2_rows_and_errors():
    t = table2(seeds=2)
    assert [r["setting"]["noise"] for r in t.rows] == [0.01, 0.02, 0.05, 0.10]
    row1 = t.rows[0]
    # the paper's own error at 1 %: gamma 0.2081 against 0.2
    assert row1["paper_error"][4] == pytest.approx(0.0405, abs=1e-4)
    for m in METHODS:
        o = row1["ours"][m]
        assert len(o["one_seed"]) == 6 and len(o["median_error"]) == 6
    # the default estimator at 1 % noise: every median error below 5 % even with 2 seeds
    assert max(row1["ours"]["default"]["median_error"]) < 0.05
    assert row1["ours"]["default"]["failures"] == 0
    text = t.format()
    assert "Table 2" in text and "median |err| default" in text and "paper" in text
    json.dumps(t.to_dict())


def test_table4_sensitivity_and_multistart():
    t = table4(seeds=1, methods=("two-stage", "default"))
    assert [(r["setting"]["m0"], r["setting"]["n0"]) for r in t.rows] == list(TABLE4_GRID)
    ms = t.extra["multistart"]
    assert ms["failures"] == 0 and tuple(ms["best_start"]) in TABLE4_GRID
    # the multi-start fit is one of the per-start default fits of the same seed
    per_start = [r["ours"]["default"]["one_seed"] for r in t.rows]
    assert any(np.allclose(ms["one_seed"], p) for p in per_start)
    # unlike the paper's (0.8, 3) row, no start of ours fails at 1 % noise
    assert all(r["ours"]["default"]["one_seed_converged"] for r in t.rows)
    # insensitive to the start: the range over the 8 starts is far below the
    # statistical error of any parameter at 1 % noise (0.09 % for alpha, Table 2)
    assert max(t.extra["start_spread"]["default"]["max"]) < 1e-4
    assert max(t.extra["start_spread"]["two-stage"]["max"]) < 1e-4
    text = t.format()
    assert "multi-start" in text and "range over the 8 starts" in text


def test_bad_arguments():
    with pytest.raises(ValueError, match="seeds must be >= 1"):
        table2(seeds=0)
    with pytest.raises(ValueError, match="methods must be"):
        table2(seeds=1, methods=("lsq",))


def test_cli_reproduce(capsys):
    assert main(["reproduce", "table3", "--seeds", "1", "--methods", "default", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["table"] == "table3" and [r["setting"]["frequency"] for r in out["rows"]] == [1.0, 3.0, 5.0, 7.0]
    assert main(["reproduce", "table2", "--seeds", "1", "--methods", "default"]) == 0
    assert "Table 2" in capsys.readouterr().out
    assert main(["reproduce", "table5"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main(["reproduce", "table2", "--seeds", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seeds" in err
    assert main(["reproduce", "table2", "--methods", "lsq"]) == 2
    assert "--methods" in capsys.readouterr().err

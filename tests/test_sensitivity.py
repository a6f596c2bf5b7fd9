"""Tests of the Table 4 sensitivity study (bayes_bw.sensitivity).

Truth: the paper-mode failure from an extreme start is checked against the
plausible ranges of the model; the agreement of posteriors started from good
estimates is checked with bounds derived from their effective sample sizes;
the across-start R-hat is checked on independent Gaussian draws, where the
answer is known.
"""

import json
import math
import warnings

import numpy as np
import pytest

from bayes_bw.cli import main
from bayes_bw.datasets import load_dataset
from bayes_bw.sensitivity import SensitivityResult, across_start_rhat, initial_m_sensitivity, sensitivity_plot

#: Two starts of the paper's Table 4 and one far outside it, (m0, n0) = (3, 0.6),
#: from which the paper's two stages diverge on this record (beta ~ 1e5, n ~ 250).
GRID = [(0.6, 1.0), (0.8, 3.0), (3.0, 0.6)]
STEPS = 600


@pytest.fixture(scope="module")
def data():
    return load_dataset("harmonic_3hz_1pct")


@pytest.fixture(scope="module")
def result(data):
    # posteriors from the refined estimates only (converged from every start), short chains
    return initial_m_sensitivity(data, grid=GRID, m0_extra=(), posterior_from=("refined",),
                                 sample_kwargs={"max_steps": STEPS}, seed=3)


def test_one_row_per_start_and_failed_lm_flagged(result):
    df = result.table()
    assert len(df) == len(GRID)
    assert list(zip(df["m0"], df["n0"])) == GRID
    # the paper's two stages diverge from (3, 0.6) and only there; the reason names the culprit
    assert result.failed_starts("paper") == [(3.0, 0.6)]
    assert list(df["paper_converged"]) == [True, True, False]
    reason = df["paper_reason"].iloc[2]
    assert "diverged" in reason and "plausible range" in reason
    assert (df["paper_reason"].iloc[:2] == "").all()
    # the refined estimate converges from every start, to the same optimum: the
    # optimiser's step tolerance (1e-8 relative) makes the end points agree to
    # ~1e-6; 1e-4 relative still distinguishes any other local optimum
    assert result.failed_starts("refined") == []
    for k in result.param_names:
        v = df[f"refined_{k}"].to_numpy()
        assert np.ptp(v) <= 1e-4 * abs(np.mean(v)), k
    # rows hold the posterior summary of every sampled coordinate
    for k in result.names:
        for col in ("mean", "sd", "hdi_low", "hdi_high"):
            assert f"post_refined_{k}_{col}" in df.columns
    assert (df["post_refined_start"] == "estimate").all()
    assert "post_paper_start" not in df.columns


def test_posteriors_from_good_estimates_agree(result):
    a = result.agreement["refined"]
    df = result.table()
    # Precondition of the bounds below: every start's bulk ESS is >= 200, so
    # >= 100 per half of a split chain.
    ess = df["post_refined_ess_min"].to_numpy()
    assert np.all(ess >= 200), ess
    # Agreement of means: for two independent samples of one posterior,
    # (mean_i - mean_j) / sd ~ N(0, 1/ESS_i + 1/ESS_j), sd <= sqrt(2/200) = 0.1.
    # 0.5 is 5 such sd; over 3 pairs x 7 coordinates the chance of exceeding it
    # is below 21 * 6e-7.
    assert a["n_starts"] == 3
    assert a["max_z"] < 0.5, a
    assert a["hdi_overlap"] is True
    # R-hat across starts: 3 starts -> 6 half-chains, each with an effective size
    # nu >= 100; R-hat^2 ~ 1 - 1/n + chi2_5 / (5 nu), and the 0.999 quantile of
    # chi2_5 / 5 is 4.1, so R-hat <= sqrt(1 + 4.1 / 100) = 1.020.
    assert set(a["r_hat"]) == set(result.names)
    assert a["r_hat_max"] <= 1.02, a["r_hat"]
    # the truth lies within 4 posterior sd of the mean (1 % noise, known truth)
    for k in result.names:
        for i in range(len(GRID)):
            m, s = df[f"post_refined_{k}_mean"].iloc[i], df[f"post_refined_{k}_sd"].iloc[i]
            assert abs(m - result.truth[k]) < 4 * s, (k, i, m, s)


def test_across_start_rhat_known_answers():
    rng = np.random.default_rng(11)
    same = [rng.standard_normal((8, 100, 2)) for _ in range(3)]
    # independent N(0,1) draws: 6 halves of 400 draws, R-hat <= sqrt(1 + 4.1 / 400) = 1.005
    assert np.all(across_start_rhat(same) <= 1.005)
    shifted = [same[0], same[1], same[2] + np.array([1.0, 0.0])]
    rh = across_start_rhat(shifted)
    # one start shifted by 1 sd in the first coordinate: between-chain variance
    # of the halves' means ~ 2/9 against a within variance of 1 -> R-hat ~ 1.1
    assert rh[0] > 1.05 and rh[1] <= 1.005
    with pytest.raises(ValueError, match="at least 2 starts"):
        across_start_rhat(same[:1])


def test_to_dict_is_json(result):
    d = json.loads(json.dumps(result.to_dict()))
    assert d["grid"] == [list(g) for g in GRID]
    assert d["failed"]["paper"] == [[3.0, 0.6]]
    assert len(d["rows"]) == len(GRID)
    assert d["agreement"]["refined"]["r_hat_max"] == result.agreement["refined"]["r_hat_max"]
    assert "0.60" in result.format() or "0.6" in result.format()


def test_plot(result, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = sensitivity_plot(result, tmp_path / "s.png")
    try:
        visible = [ax for ax in fig.axes if ax.axison]
        assert [ax.get_title() for ax in visible] == list(result.names)
        # the failed paper-mode start is drawn as a red cross in every parameter panel
        crosses = [ln for ln in visible[0].lines if ln.get_marker() == "x"]
        assert len(crosses) == 1
        assert (tmp_path / "s.png").stat().st_size > 1000
    finally:
        plt.close(fig)
    with pytest.raises(TypeError, match="SensitivityResult"):
        sensitivity_plot("not a result")


def _legend_labels(fig):
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def test_plot_legend_has_only_the_drawn_series(result):
    import dataclasses

    fig = sensitivity_plot(result)
    assert "failed estimate" in _legend_labels(fig)  # (3, 0.6) fails in paper mode
    keep = [i for i, g in enumerate(result.grid) if g != (3.0, 0.6)]
    ok = dataclasses.replace(
        result, grid=[result.grid[i] for i in keep],
        estimates={m: [v[i] for i in keep] for m, v in result.estimates.items()},
        posteriors={m: [v[i] for i in keep] if v else v for m, v in result.posteriors.items()},
        summaries={m: [v[i] for i in keep] if v else v for m, v in result.summaries.items()})
    assert ok.failed_starts("paper") == []
    labels = _legend_labels(sensitivity_plot(ok))
    assert "failed estimate" not in labels and "truth" in labels
    assert "failed estimate" not in _legend_labels(sensitivity_plot(dataclasses.replace(ok, truth=None)))
    assert "truth" not in _legend_labels(sensitivity_plot(dataclasses.replace(ok, truth=None)))


def test_bad_input(data):
    with pytest.raises(ValueError, match="grid entries"):
        initial_m_sensitivity(data, grid=[0.6], posterior_from=())
    with pytest.raises(ValueError, match="m0"):
        initial_m_sensitivity(data, grid=[(-1.0, 3.0)], posterior_from=())
    with pytest.raises(ValueError, match="posterior_from"):
        initial_m_sensitivity(data, grid=GRID[:1], posterior_from=("lm",))
    with pytest.raises(ValueError, match="start"):
        initial_m_sensitivity(data, grid=GRID[:1], sample_kwargs={"start": "prior"})
    with pytest.raises(TypeError, match="Dataset"):
        initial_m_sensitivity("harmonic_3hz_1pct", posterior_from=())


def test_estimates_only(data):
    res = initial_m_sensitivity(data, grid=GRID[:1], m0_extra=(1.0,), posterior_from=())
    assert isinstance(res, SensitivityResult)
    assert res.grid == [(0.6, 1.0), (1.0, 3.0)]
    assert res.posterior_modes == ()
    assert not any(c.startswith("post_") for c in res.table().columns)


def test_cli_tiny_run(tmp_path, capsys):
    out = tmp_path / "sens"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["sensitivity", "-o", str(out), "--starts", "0.6:1,3:0.6", "--no-extra",
                   "--max-steps", "200", "--json"])
    assert rc == 3  # 200 steps meet no stopping rule: every file is written, the status says so
    d = json.loads(capsys.readouterr().out)
    assert d["data"] == "harmonic_3hz_1pct"
    assert d["failed"]["paper"] == [[3.0, 0.6]]
    assert [r["paper_converged"] for r in d["rows"]] == [True, False]
    # the posterior from the failed estimate starts from prior draws
    assert [r["post_paper_start"] for r in d["rows"]] == ["estimate", "prior"]
    # every posterior targets the same density: one variance floor, whatever the start
    floors = {r[f"post_{m}_sigma0"] for r in d["rows"] for m in ("paper", "refined")}
    assert len(floors) == 1
    assert math.isfinite(d["agreement"]["refined"]["r_hat_max"])
    for name in ("sensitivity.csv", "sensitivity.json", "sensitivity.png"):
        assert (out / name).is_file()
    assert len((out / "sensitivity.csv").read_text().strip().splitlines()) == 3


def test_cli_bad_starts(tmp_path, capsys):
    rc = main(["sensitivity", "-o", str(tmp_path), "--starts", "0.6"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--starts" in err and "'0.6'" in err

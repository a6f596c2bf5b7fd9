"""Figures of a posterior: corner with truths, traces, hysteresis loop with the predictive band."""

import math

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.plots import PLOT_FILES, corner_plot, loop_plot, save_plots, trace_plot, truth_vector
from bayes_bw.sampler import sample

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def result():
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=31)
    with pytest.warns(ConvergenceWarning):
        return sample(data, start=CANONICAL_TRUTH, seed=1, max_steps=300, check_every=100, progress=False,
                      log_likelihood=False)


def test_truth_vector(result):
    expected = [CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")] + [0.05]
    np.testing.assert_array_equal(truth_vector(result), expected)


def test_corner_plot_has_a_panel_per_pair_and_the_truth(result):
    fig = corner_plot(result)
    k = len(result.names)
    assert len(fig.axes) == k * k
    # corner draws the truth as a vertical line in every diagonal histogram
    diag = fig.axes[0]
    xs = [line.get_xdata()[0] for line in diag.get_lines() if len(line.get_xdata()) == 2]
    assert any(math.isclose(x, CANONICAL_TRUTH["c"]) for x in xs)


def test_trace_plot_shows_every_walker(result):
    fig = trace_plot(result)
    assert len(fig.axes) == len(result.names)
    lines = fig.axes[0].get_lines()
    walkers = [ln for ln in lines if len(ln.get_xdata()) == result.n_steps]
    assert len(walkers) == result.n_walkers
    truth_lines = [ln for ln in lines if len(ln.get_xdata()) == 2]
    assert truth_lines and math.isclose(truth_lines[0].get_ydata()[0], CANONICAL_TRUTH["c"])


def test_loop_band_covers_about_90_percent_of_the_data(result):
    """The 90 % posterior-predictive band holds ~90 % of the measured z.

    Given theta the N = 667 measured values are independent, each inside its
    central 90 % predictive interval with probability ~0.9 (slightly more,
    because the band also carries the parameter uncertainty, and slightly
    less, because 400 draws estimate the quantiles): the fraction inside has
    sd sqrt(0.9 * 0.1 / 667) = 0.012; 0.84..0.96 is +-5 sd.
    """
    fig = loop_plot(result, prob=0.9, n_draws=400, seed=0)
    ax = fig.axes[0]
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    # one band per branch between velocity reversals: 10 cycles -> 20 reversals -> 21 branches
    assert len(bands) == 21
    pred = result.predictive(n_draws=400, seed=0)
    lo, hi = np.quantile(pred, [0.05, 0.95], axis=0)
    z = result.log_posterior.z
    inside = np.mean((z >= lo) & (z <= hi))
    assert 0.84 <= inside <= 0.96, inside


def test_loop_plot_rejects_bad_prob(result):
    with pytest.raises(ValueError, match="prob must be in"):
        loop_plot(result, prob=1.5)


def test_save_plots_writes_pngs_atomically(result, tmp_path):
    paths = save_plots(result, tmp_path)
    assert set(paths) == set(PLOT_FILES)
    for p in paths.values():
        assert p.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(PLOT_FILES.values())


def test_corner_titles_are_the_summary_mean_and_sd(result):
    """Titles agree with the summary table (mean, sd), lines mark its mean and 90 % HDI."""
    fig = corner_plot(result)
    k = len(result.names)
    summary = result.summary()
    for i, name in enumerate(result.names):
        ax = fig.axes[i * k + i]
        mean, sd = summary.loc[name, "mean"], summary.loc[name, "sd"]
        assert ax.get_title().endswith(f" = {mean:.4g} ± {sd:.3g}"), ax.get_title()
        xs = sorted(line.get_xdata()[0] for line in ax.get_lines()
                    if len(line.get_xdata()) == 2 and line.get_color() == "k")
        np.testing.assert_allclose(xs, sorted([summary.loc[name, "hdi_low"], mean, summary.loc[name, "hdi_high"]]))
    # at most 3 ticks per axis so that the three-decimal beta and gamma labels do not run into each other
    bottom = fig.axes[(k - 1) * k: k * k]
    for ax in bottom:
        lo, hi = ax.get_xlim()
        assert sum(lo <= t <= hi for t in ax.get_xticks()) <= 3


def test_loop_median_stays_visible_under_the_truth(result):
    ax = loop_plot(result).axes[0]
    by_label = {ln.get_label(): ln for ln in ax.get_lines()}
    median, truth = by_label["predictive median"], by_label["truth (noise-free)"]
    assert truth.get_zorder() > median.get_zorder()         # truth on top ...
    assert median.get_linewidth() >= 2 * truth.get_linewidth()  # ... and thin, so the median shows around it
    assert truth.get_linestyle() != "-"


def test_loop_axes_carry_the_data_units_or_none(result):
    ax = loop_plot(result).axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("displacement x", "nonlinear restoring force z")
    assert "length" not in ax.get_xlabel() + ax.get_ylabel()
    result.data.units = {"t": "s", "x": "mm", "z": "mm"}
    try:
        ax = loop_plot(result).axes[0]
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("displacement x [mm]", "nonlinear restoring force z [mm]")
    finally:
        result.data.units = {"t": "s"}


def test_figures_have_a_png_display_hook(result):
    """IPython displays a returned figure via _repr_png_ when pyplot never set a formatter up."""
    for fig in (corner_plot(result), trace_plot(result), loop_plot(result)):
        assert fig._repr_png_().startswith(PNG_MAGIC)


def test_a_returned_figure_displays_in_a_fresh_notebook_kernel(tmp_path):
    """Two cells in a fresh kernel, pyplot never imported: the figure is shown once, as a PNG."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    setup = ("import numpy as np\n"
             "from types import SimpleNamespace\n"
             "from bayes_bw.plots import trace_plot\n"
             "rng = np.random.default_rng(0)\n"
             "r = SimpleNamespace(chain=rng.standard_normal((50, 4, 2)), names=('c', 'm'), burn=10, thin=1,\n"
             "                    n_walkers=4, n_steps=50, tau=np.array([3.0, 4.0]))")
    cell = nbformat.v4.new_code_cell
    # then with pyplot's inline backend set up: its Figure formatter shows the figure, still once
    nb = nbformat.v4.new_notebook(cells=[cell(setup), cell("trace_plot(r, truths=None)"),
                                         cell("%matplotlib inline\nimport matplotlib.pyplot as plt"),
                                         cell("trace_plot(r, truths=None)")])
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert "import matplotlib.pyplot" not in setup
    for i in (1, 3):
        outputs = nb.cells[i].outputs
        pngs = [o for o in outputs if "image/png" in o.get("data", {})]
        assert len(pngs) == 1, outputs

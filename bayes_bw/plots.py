"""Figures of a posterior: corner plot, traces and the hysteresis loop.

Every function takes a :class:`~bayes_bw.sampler.PosteriorResult` and returns a
:class:`matplotlib.figure.Figure` built without pyplot (no global state, no
display needed), so the functions are safe in scripts, tests and the command
line. The figure shows itself when it is the value of a notebook cell (it has
``_repr_png_``), with or without pyplot imported, and is shown once either
way. :func:`save_plots` writes all three as PNG files, atomically.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ._io import atomic_path

__all__ = ["corner_plot", "trace_plot", "loop_plot", "save_plots", "truth_vector", "PLOT_FILES", "DisplayFigure",
           "force_predictive_plot", "force_loop_plot", "save_figure"]

#: File names written by :func:`save_plots`.
PLOT_FILES = {"corner": "corner.png", "trace": "trace.png", "loop": "loop.png"}

_LABELS = {"c": r"$c$", "m": r"$m$", "alpha": r"$\alpha$", "beta": r"$\beta$", "gamma": r"$\gamma$",
           "n": r"$n$", "eps": r"$\varepsilon$"}


class DisplayFigure(Figure):
    """A :class:`~matplotlib.figure.Figure` that a notebook displays as PNG without pyplot.

    A Figure made without pyplot has no display hook until pyplot has set up
    the notebook backend; IPython then shows its text repr. This subclass
    gives IPython ``_repr_png_``. When pyplot's inline backend is active its
    own Figure formatter takes precedence (IPython looks up type formatters
    first), so the figure is never shown twice; it is not managed by pyplot,
    so nothing accumulates in pyplot's figure list.
    """

    def _repr_png_(self) -> bytes:
        buf = io.BytesIO()
        self.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()


def axis_label(what: str, name: str, units: dict | None) -> str:
    """``"displacement x [mm]"`` with the data's unit of ``name``, else ``"displacement x"`` (no unit made up)."""
    unit = (units or {}).get(name)
    return f"{what} {name} [{unit}]" if unit else f"{what} {name}"


def truth_vector(result) -> np.ndarray | None:
    """The true values of the sampled coordinates of synthetic data, or None.

    Known when the dataset records a truth for the sampled model; ``eps`` is
    taken from the truth's noise level (NaN when unknown or when the truth has
    no noise).
    """
    data = result.data
    if data is None or not data.truth:
        return None
    p = data.true_params(result.model)
    if p is None:
        return None
    vals = list(p.to_array())
    if "eps" in result.names:
        e = data.truth.get("eps")
        vals.append(float(e) if e else np.nan)
    return np.array(vals, dtype=float)


def corner_plot(result, truths="auto", *, quantiles=None, fig: Figure | None = None, **kwargs) -> Figure:
    """Corner plot of the kept draws (``corner.corner``), with the truth when known.

    The title of each 1-d histogram is the posterior mean +- sd, as in the
    summary table (:meth:`~bayes_bw.sampler.PosteriorResult.summary`, same
    digits as the ``bayes-bw sample`` table), and dashed lines mark the
    summary's 90 % HDI, a solid line its mean.

    Parameters
    ----------
    result : PosteriorResult
    truths : "auto", array_like or None
        ``"auto"``: :func:`truth_vector` (drawn in blue); None: no truth lines.
    quantiles : sequence of float, optional
        Mark these quantiles instead of the mean and the HDI (``corner``'s own
        dashed lines).
    fig : Figure, optional
    **kwargs
        Passed to ``corner.corner``.
    """
    import corner

    flat = result.flat_samples()
    k = flat.shape[1]
    if isinstance(truths, str) and truths == "auto":
        truths = truth_vector(result)
    if fig is None:
        fig = DisplayFigure(figsize=(1.6 * k + 1, 1.6 * k + 1))
        fig.subplots(k, k)
    labels = [_LABELS.get(n, n) for n in result.names]
    # 3 ticks per axis, labels tilted, kept off the axis labels: beta and gamma ticks
    # (three decimals each) collided at corner's default of 5
    opts = dict(labels=labels, quantiles=list(quantiles or []), show_titles=False, max_n_ticks=3,
                labelpad=0.12, truths=truths, truth_color="tab:blue", bins=30, smooth=1.0)
    opts.update(kwargs)
    corner.corner(flat, fig=fig, **opts)
    axes = np.array(fig.axes).reshape(k, k)
    summary = result.summary()
    for i, name in enumerate(result.names):
        ax = axes[i, i]
        mean, sd = float(summary.loc[name, "mean"]), float(summary.loc[name, "sd"])
        ax.set_title(f"{labels[i]} = {mean:.4g} ± {sd:.3g}", fontsize="medium")
        if quantiles is None:
            ax.axvline(mean, color="k", lw=1.0)
            for edge in ("hdi_low", "hdi_high"):
                ax.axvline(float(summary.loc[name, edge]), color="k", ls="--", lw=1.0)
    return fig


def trace_plot(result, truths="auto", *, max_walkers: int | None = None, fig: Figure | None = None) -> Figure:
    """Walker traces of every coordinate over the whole run, burn-in shaded.

    Parameters
    ----------
    result : PosteriorResult
    truths : "auto", array_like or None
        Horizontal lines at the true values (``"auto"``: :func:`truth_vector`).
    max_walkers : int, optional
        Plot only the first walkers (default: all).
    fig : Figure, optional
    """
    chain = result.chain
    if chain is None or chain.size == 0:
        chain = np.transpose(result.draws, (1, 0, 2))
    if max_walkers is not None:
        chain = chain[:, :max_walkers]
    k = chain.shape[2]
    if isinstance(truths, str) and truths == "auto":
        truths = truth_vector(result)
    if fig is None:
        fig = DisplayFigure(figsize=(9, 1.5 * k + 0.6), layout="constrained")
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    steps = np.arange(chain.shape[0])
    for i, ax in enumerate(axes):
        ax.plot(steps, chain[:, :, i], color="k", alpha=max(0.05, min(0.4, 4.0 / chain.shape[1])), lw=0.5)
        ax.axvspan(0, result.burn, color="tab:orange", alpha=0.15, lw=0)
        if truths is not None and np.isfinite(truths[i]):
            ax.axhline(truths[i], color="tab:blue", lw=1)
        ax.set_ylabel(_LABELS.get(result.names[i], result.names[i]))
    axes[-1].set_xlabel("step")
    axes[0].set_title(f"{result.n_walkers} walkers, {result.n_steps} steps, tau = {np.max(result.tau):.1f} steps, "
                      f"burn-in {result.burn} (shaded), thin {result.thin}", fontsize="small")
    return fig


def _monotone_segments(v: np.ndarray) -> list[slice]:
    """Slices over which the sign of ``v`` does not change (branches of a loop)."""
    s = np.sign(v)
    cut = np.flatnonzero(s[1:] * s[:-1] < 0) + 1
    edges = np.concatenate([[0], cut, [v.size]])
    # overlap one sample so the branches join
    return [slice(max(a - 1, 0), b) for a, b in zip(edges[:-1], edges[1:]) if b - a >= 1]


def loop_plot(result, *, prob: float = 0.9, n_draws: int | None = 400, seed: int | None = 0,
              show_truth: bool = True, ax=None) -> Figure:
    """The hysteresis loop z--x: data, posterior-predictive median and ``prob`` band.

    The measured ``(x, z)`` are drawn as points; the posterior predictive of
    the measured z (model z of the draws plus the Eq. 15 noise and the floor)
    is drawn against the input model's displacement, its median as a line and
    its central ``prob`` interval as a band, filled branch by branch between
    velocity reversals (where z is a function of x). The noise-free truth is
    drawn thin and dashed on top of the (wider) median when known, so both
    stay visible where they agree. Axes carry the data's units when its
    sidecar records them.

    Parameters
    ----------
    result : PosteriorResult
    prob : float
        Mass of the band (default 90 %).
    n_draws : int, optional
        Predictive draws used (a seeded random subset of the kept draws).
    seed : int, optional
    show_truth : bool
    ax : matplotlib Axes, optional
    """
    if not 0 < prob < 1:
        raise ValueError(f"prob must be in (0, 1), got {prob!r}")
    lp = result.log_posterior
    exc = lp.excitation
    pred = result.predictive(n_draws=n_draws, seed=seed)
    q = np.quantile(pred, [0.5 * (1 - prob), 0.5, 0.5 * (1 + prob)], axis=0)
    if ax is None:
        fig = DisplayFigure(figsize=(6.4, 5.0), layout="constrained")
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    x_obs = result.data.x if result.data is not None else exc.x
    # opaque light band under the data: translucent fills of the ~2 branches per cycle
    # would stack into a solid colour over a record of many cycles
    for i, seg in enumerate(_monotone_segments(exc.xdot)):
        ax.fill_between(exc.x[seg], q[0][seg], q[2][seg], color="#f6c3c3", lw=0,
                        label=f"{prob:.0%} predictive band" if i == 0 else None, zorder=1)
    ax.plot(x_obs, lp.z, ".", ms=2.5, color="0.45", label="data", zorder=2)
    ax.plot(exc.x, q[1], color="tab:red", lw=2.2, label="predictive median", zorder=3)
    data = result.data
    if show_truth and data is not None and data.z_true is not None and data.x_true is not None:
        ax.plot(data.x_true, data.z_true, ls=(0, (4, 3)), color="k", lw=0.7, label="truth (noise-free)", zorder=4)
    units = data.units if data is not None else None
    ax.set_xlabel(axis_label("displacement", "x", units))
    ax.set_ylabel(axis_label("nonlinear restoring force", "z", units))
    ax.set_title(f"{result.model.name} model: data and posterior predictive", fontsize="small")
    ax.legend(loc="upper left", fontsize="small", frameon=False)
    return fig


def force_predictive_plot(t, y, y_mean, lo, hi, *, prob: float = 0.9, title: str = "") -> Figure:
    """Measured y of a force-input record, the posterior-mean prediction and the ``prob`` predictive band.

    Bottom panel: the residuals ``y - y_mean`` inside the band's half-widths around zero.
    """
    fig = DisplayFigure(figsize=(9, 5.2), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax1.fill_between(t, lo, hi, color="#f6c3c3", lw=0, label=f"{prob:.0%} posterior-predictive band")
    ax1.plot(t, y, ".", ms=1.5, color="0.45", label="measured y")
    ax1.plot(t, y_mean, color="tab:red", lw=0.8, label="posterior mean")
    ax1.set_ylabel("displacement y")
    ax1.legend(loc="upper right", fontsize="small", frameon=False)
    if title:
        ax1.set_title(title, fontsize="small")
    ax2.fill_between(t, lo - y_mean, hi - y_mean, color="#f6c3c3", lw=0)
    ax2.plot(t, y - y_mean, ".", ms=1.5, color="0.45")
    ax2.axhline(0, color="k", lw=0.5)
    ax2.set_ylabel("y - posterior mean")
    ax2.set_xlabel("t")
    return fig


def force_loop_plot(mean_loop, loops=(), *, title: str = "") -> Figure:
    """The hysteresis loop z--y of a force-driven oscillator: posterior mean (line) and draws (thin).

    ``mean_loop`` and every entry of ``loops`` are ``(y, z)`` pairs, z
    reconstructed from the simulated response (``u - m y'' - c y' - k y``).
    """
    fig = DisplayFigure(figsize=(6.4, 5.0), layout="constrained")
    ax = fig.add_subplot()
    for i, (y, z) in enumerate(loops):
        ax.plot(y, z, color="tab:blue", lw=0.4, alpha=0.35, label="posterior draws" if i == 0 else None)
    ax.plot(mean_loop[0], mean_loop[1], color="tab:red", lw=1.0, label="posterior mean")
    ax.set_xlabel("displacement y")
    ax.set_ylabel("z = u - m y'' - c y' - k y (simulated)")
    if title:
        ax.set_title(title, fontsize="small")
    ax.legend(loc="upper left", fontsize="small", frameon=False)
    return fig


def save_figure(fig: Figure, path, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically; return the path."""
    return _save_atomic(fig, Path(path), dpi)


def _save_atomic(fig: Figure, path: Path, dpi: int) -> Path:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def save_plots(result, directory, *, dpi: int = 110, seed: int | None = 0) -> dict[str, Path]:
    """Write ``corner.png``, ``trace.png`` and ``loop.png`` into ``directory`` (atomically).

    Returns ``name -> path``.

    Examples
    --------
    >>> paths = save_plots(result, "run")          # doctest: +SKIP
    >>> sorted(paths)                              # doctest: +SKIP
    ['corner', 'loop', 'trace']
    """
    directory = Path(directory)
    out = {}
    for name, make in (("corner", lambda: corner_plot(result)), ("trace", lambda: trace_plot(result)),
                       ("loop", lambda: loop_plot(result, seed=seed))):
        out[name] = _save_atomic(make(), directory / PLOT_FILES[name], dpi)
    return out

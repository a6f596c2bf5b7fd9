"""The report's own figures: the data, the fit over time, and the kept draws when a run has no trace.png.

Each returns a :class:`matplotlib.figure.Figure` built without pyplot;
:func:`png_bytes` and :func:`data_uri` turn one into the base64 PNG the page
embeds.
"""

from __future__ import annotations

import base64
import io

import numpy as np
from matplotlib.figure import Figure

from .._format import label

__all__ = ["png_bytes", "data_uri", "data_figure", "fit_figure", "draws_trace_figure", "FIG_DPI"]

#: Resolution of the figures drawn for the report.
FIG_DPI = 110


def png_bytes(fig: Figure) -> bytes:
    """``fig`` as PNG bytes (no software stamp, so equal figures give equal bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=FIG_DPI, metadata={"Software": None})
    return buf.getvalue()


def data_uri(png: bytes) -> str:
    """A ``data:image/png;base64,...`` URI of PNG bytes."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _style(*axes) -> None:
    for ax in axes:
        ax.tick_params(labelsize="small")
        ax.grid(True, lw=0.3, color="0.85")


def data_figure(data, x_model) -> Figure:
    """Measured x (and the input model) and z against time, and the measured z--x loop."""
    t, x, z = data.t, data.x, data.z
    fig = Figure(figsize=(9.4, 3.3), layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=[1.75, 1])
    ax_x = fig.add_subplot(gs[0, 0])
    ax_z = fig.add_subplot(gs[1, 0], sharex=ax_x)
    ax_l = fig.add_subplot(gs[:, 1])
    ms = 2.0 if t.size <= 2000 else 0.8
    ax_x.plot(t, x, ".", ms=ms, color="0.5", label="measured x")
    if x_model is not None:
        ax_x.plot(t, x_model, color="tab:red", lw=0.8, label="input model")
        ax_x.legend(loc="upper right", fontsize="x-small", frameon=False, ncol=2)
    ax_z.plot(t, z, ".", ms=ms, color="0.3")
    ax_x.set_ylabel("x")
    ax_z.set_ylabel("z")
    ax_z.set_xlabel("time t (s)")
    ax_x.tick_params(labelbottom=False)
    ax_l.plot(x, z, ".", ms=ms, color="0.3")
    ax_l.set_xlabel("displacement x")
    ax_l.set_ylabel("restoring force z")
    _style(ax_x, ax_z, ax_l)
    return fig


def fit_figure(t, z, z_mean, lo, hi, sd_mean) -> Figure:
    """Measured z, the posterior-mean prediction and the predictive band; the residuals below."""
    fig = Figure(figsize=(9.4, 4.2), layout="constrained")
    ax, ar = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    ms = 2.0 if t.size <= 2000 else 0.8
    ax.fill_between(t, lo, hi, color="tab:red", alpha=0.22, lw=0, label="90 % predictive band")
    ax.plot(t, z, ".", ms=ms, color="0.35", label="measured z")
    ax.plot(t, z_mean, color="tab:red", lw=0.9, label="posterior-mean prediction")
    ax.set_ylabel("z")
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize="x-small", frameon=False, ncol=3,
              borderaxespad=0.1)
    r = z - z_mean
    ar.fill_between(t, -1.645 * sd_mean, 1.645 * sd_mean, color="tab:blue", alpha=0.18, lw=0,
                    label="±1.645 × noise sd of the noise model")
    ar.plot(t, r, ".", ms=ms, color="0.35")
    ar.axhline(0, color="k", lw=0.5)
    ar.set_ylabel("residual")
    ar.set_xlabel("time t (s)")
    ar.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize="x-small", frameon=False, borderaxespad=0.1)
    _style(ax, ar)
    return fig


def residual_scale_figure(z_mean, residual, sd_mean, noise: str) -> Figure:
    """Residuals against |z| (posterior-mean prediction), with the band the noise model expects.

    The spread of the residuals is the way to choose a noise model: growing in
    proportion to |z| from (nearly) zero under Eq. 15, flat under additive noise,
    growing from a non-zero value under mixed noise.
    """
    fig = Figure(figsize=(9.4, 3.2), layout="constrained")
    ax = fig.subplots()
    az = np.abs(z_mean)
    ms = 2.0 if az.size <= 2000 else 0.8
    ax.plot(az, residual, ".", ms=ms, color="0.35", label="residual (measured - posterior-mean z)")
    order = np.argsort(az)
    ax.plot(az[order], 1.645 * sd_mean[order], color="tab:blue", lw=1.0,
            label=f"±1.645 × noise sd of the {noise} model")
    ax.plot(az[order], -1.645 * sd_mean[order], color="tab:blue", lw=1.0)
    # the spread in bins of |z|: the sd of the residuals per decile
    edges = np.quantile(az, np.linspace(0, 1, 11))
    idx = np.clip(np.searchsorted(edges, az, side="right") - 1, 0, 9)
    centres = [float(np.median(az[idx == b])) for b in range(10) if np.sum(idx == b) > 2]
    spread = [float(np.std(residual[idx == b])) for b in range(10) if np.sum(idx == b) > 2]
    ax.plot(centres, 1.645 * np.asarray(spread), "o-", color="tab:red", ms=3, lw=0.8,
            label="±1.645 × residual sd per decile of |z|")
    ax.plot(centres, -1.645 * np.asarray(spread), "o-", color="tab:red", ms=3, lw=0.8)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("|z| of the posterior-mean prediction")
    ax.set_ylabel("residual")
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize="x-small", frameon=False, ncol=3,
              borderaxespad=0.1)
    _style(ax)
    return fig


def draws_trace_figure(draws: np.ndarray, names, truths) -> Figure:
    """The kept draws of every walker, one panel per coordinate (the truth in blue when known)."""
    k = draws.shape[2]
    fig = Figure(figsize=(9.4, 1.3 * k + 0.6), layout="constrained")
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    idx = np.arange(draws.shape[1])
    alpha = max(0.05, min(0.4, 4.0 / draws.shape[0]))
    for i, ax in enumerate(axes):
        ax.plot(idx, draws[:, :, i].T, color="k", lw=0.5, alpha=alpha)
        if truths is not None and np.isfinite(truths[i]):
            ax.axhline(truths[i], color="tab:blue", lw=1)
        ax.set_ylabel(label(names[i]))
        ax.tick_params(labelsize="small")
    axes[-1].set_xlabel("kept draw (after burn-in and thinning)")
    axes[0].set_title(f"{draws.shape[0]} walkers, {draws.shape[1]} kept draws each", fontsize="small")
    return fig

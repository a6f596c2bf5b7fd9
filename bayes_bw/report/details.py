"""The report's sections on the chain and the fit's assumptions.

* **Chain**: the log-probability of the kept draws of every walker (``sample_stats.lp``
  of ``posterior.nc``) and tau against the chain length at every check of the stopping
  rule (attributes ``tau_history_step`` / ``tau_history``, with the 50-tau line).
* **Estimate against the posterior**: each marginal of the kept draws with the two-stage
  estimate of ``estimate.json`` and its standard error (``std``) drawn on it, and the
  distance in posterior sd.
* **Posterior correlations**: the correlation matrix of the kept draws, as numbers.
* **Residual autocorrelation**: the sample autocorrelation of ``z - z_hat`` at lags
  1..:data:`MAX_LAG` (``z_hat`` simulated at the posterior mean), against the
  ``+-1.96 / sqrt(N)`` band of independent residuals. The likelihood (Eq. 15) and LOO
  treat the residuals as independent; a large lag-1 value says the intervals are too
  narrow and LOO over-states the evidence.
* **Prior and posterior**: each coordinate's prior density (uniform or log-uniform on
  the bounds recorded with the run) beside the histogram of its kept draws, and the
  ratio of posterior to prior sd.

Every number comes from the run directory (or, for the residuals, from the simulation of its
draws on the input model it recorded).
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from .. import _arviz
from .._format import NA, label, num, pc, short
from .figures import _style, data_uri, png_bytes

__all__ = ["build_details", "autocorrelation", "MAX_LAG"]

#: Lags of the residual autocorrelation shown.
MAX_LAG = 10


def autocorrelation(r: np.ndarray, max_lag: int = MAX_LAG) -> np.ndarray:
    """Sample autocorrelation of ``r`` at lags 1..max_lag: ``sum (r_t - m)(r_t+k - m) / sum (r_t - m)^2``."""
    r = np.asarray(r, dtype=float) - float(np.mean(r))
    den = float(r @ r)
    if den == 0:
        return np.full(max_lag, np.nan)
    return np.array([float(r[:-k] @ r[k:]) / den for k in range(1, max_lag + 1)])


def _fig(png_fig, alt: str, caption: str) -> dict:
    return {"uri": data_uri(png_bytes(png_fig)), "alt": alt, "caption": caption}


# -- the chain --------------------------------------------------------------------------------------------------
def _chain_figure(lp: np.ndarray | None, steps: list, taus: list, names, attrs: dict) -> Figure:
    fig = Figure(figsize=(9, 3.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    if lp is not None:
        burn, thin = int(attrs.get("burn", 0)), int(attrs.get("thin", 1))
        x = burn + thin * np.arange(lp.shape[1])
        ax1.plot(x, lp.T, color="k", alpha=max(0.05, min(0.4, 4.0 / lp.shape[0])), lw=0.5)
        ax1.set_xlabel("step (kept draws)")
        ax1.set_ylabel("log-probability")
        ax1.set_title("log-probability of every walker's kept draws", fontsize="small")
    if steps:
        tau = np.array([[np.nan if v is None else v for v in t] for t in taus], dtype=float)
        for j, n in enumerate(names):
            ax2.plot(steps, tau[:, j], lw=1, label=label(n))
        s = np.asarray(steps, dtype=float)
        ax2.plot(s, s / 50.0, "k--", lw=0.8, label="chain length / 50")
        ax2.set_xlabel("chain length (steps)")
        ax2.set_ylabel("tau (steps)")
        ax2.set_title("tau at every check of the stopping rule", fontsize="small")
        ax2.legend(fontsize="x-small", ncol=2, frameon=False)
    _style(ax1, ax2)
    return fig


def _chain(run) -> dict:
    a = run.attrs
    lp = _arviz.group_array(run.idata, "sample_stats", "lp")
    steps, taus = a.get("tau_history_step"), a.get("tau_history")
    ok_hist = isinstance(steps, list) and isinstance(taus, list) and len(steps) == len(taus) and len(steps) > 0 \
        and all(isinstance(t, list) and len(t) == len(run.names) for t in taus)
    if not ok_hist:
        steps, taus = [], []
    cap = ("Left: the log-probability of the kept draws (burn-in removed, thinned); a walker that drifts or "
           "sits apart from the others shows here. Right: the integrated autocorrelation time of each "
           "coordinate at every convergence check; the stopping rule asks for a chain longer than 50 tau "
           "(the dashed line: tau below it) and a tau that no longer changes.")
    note = None if ok_hist else "this run recorded no tau history (written by an older bayes_bw)"
    return {"figure": _fig(_chain_figure(lp, steps, taus, run.names, a), "log-probability and tau", cap),
            "note": note}


# -- the estimate on the marginals -------------------------------------------------------------------------------
def _estimate_figure(flat, names, est: dict | None) -> Figure:
    k = len(names)
    cols = min(k, 4)
    rows = math.ceil(k / cols)
    fig = Figure(figsize=(2.4 * cols, 2.0 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    params = (est or {}).get("params") or {}
    std = (est or {}).get("std") or {}
    for j, name in enumerate(names):
        ax = axes[j]
        ax.hist(flat[:, j], bins=40, density=True, color="0.75")
        v, s = params.get(name), std.get(name) if isinstance(std, dict) else None
        if isinstance(v, (int, float)) and math.isfinite(v):
            if isinstance(s, (int, float)) and math.isfinite(s) and s > 0:
                ax.axvspan(v - s, v + s, color="tab:green", alpha=0.25, lw=0)
            ax.axvline(v, color="tab:green", lw=1.2)
        ax.set_title(label(name), fontsize="small")
        ax.set_yticks([])
        _style(ax)
    for ax in axes[k:]:
        ax.set_visible(False)
    return fig


def _estimate(run, flat) -> dict | None:
    est = run.estimate
    if not isinstance(est, dict) or not isinstance(est.get("params"), dict):
        return None
    params, std = est["params"], est.get("std") if isinstance(est.get("std"), dict) else {}
    mean, sd = flat.mean(axis=0), flat.std(axis=0, ddof=1)
    rows = []
    for j, n in enumerate(run.names):
        v = params.get(n)
        if not isinstance(v, (int, float)):
            continue
        s = std.get(n)
        z = (float(v) - mean[j]) / sd[j] if sd[j] > 0 else float("nan")
        rows.append([label(n), num(v), num(s) if isinstance(s, (int, float)) else NA, num(mean[j]), num(sd[j]),
                     num(z, 2), num(s / sd[j], 2) if isinstance(s, (int, float)) and sd[j] > 0 else NA])
    cap = ("Grey: the marginal posterior of each coordinate (kept draws). Green: the two-stage estimate "
           "(estimate.json), shaded ± its standard error (the Jacobian covariance, which leaves out the noise "
           "on x).")
    return {"figure": _fig(_estimate_figure(flat, run.names, est), "estimate on the marginals", cap),
            "head": ["", "estimate", "std. error", "posterior mean", "posterior sd", "(estimate − mean)/sd",
                     "std. error / sd"],
            "rows": rows}


# -- correlations --------------------------------------------------------------------------------------------------
def _correlations(run, flat) -> dict:
    c = np.corrcoef(flat, rowvar=False)
    strong = [(run.names[i], run.names[j], c[i, j]) for i in range(len(run.names))
              for j in range(i + 1, len(run.names)) if abs(c[i, j]) >= 0.9]
    return {"names": [label(n) for n in run.names],
            "rows": [[label(n)] + [f"{c[i, j]:+.2f}".replace("-", "−") for j in range(len(run.names))]
                     for i, n in enumerate(run.names)],
            "strong": ", ".join(f"{label(a)}–{label(b)} ({v:+.2f})".replace("-", "−").replace("–−", "–−")
                                for a, b, v in strong)}


# -- residual autocorrelation ------------------------------------------------------------------------------------
def _residuals(run, stats) -> dict:
    if not stats or "residual" not in stats or not np.all(np.isfinite(stats["residual"])):
        return {"unavailable": run.note or "the run's input model cannot be rebuilt, so z cannot be simulated"}
    r = stats["residual"]  # the measured z (an oscillator run: y) minus its prediction at the posterior mean
    acf = autocorrelation(r)
    band = 1.96 / math.sqrt(r.size)
    fig = Figure(figsize=(6.4, 2.6), layout="constrained")
    ax = fig.add_subplot()
    lags = np.arange(1, MAX_LAG + 1)
    ax.axhspan(-band, band, color="0.88", lw=0, zorder=0)
    ax.bar(lags, acf, color="tab:purple", width=0.6, zorder=3)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("lag (samples)")
    ax.set_ylabel("autocorrelation")
    ax.set_xticks(lags)
    _style(ax)
    what = stats.get("residual_name", "z − ẑ")
    cap = (f"Sample autocorrelation of the residuals {what} at the posterior mean; grey: ± 1.96/√N = ± "
           f"{band:.3f}, the 95 % band of independent residuals.")
    return {"unavailable": None, "figure": _fig(fig, "residual autocorrelation", cap),
            "acf": [{"lag": int(k), "value": f"{v:+.3f}".replace("-", "−")} for k, v in zip(lags, acf)],
            "lag1": f"{acf[0]:+.2f}".replace("-", "−"), "band": f"{band:.3f}",
            "outside": bool(abs(acf[0]) > band)}


# -- prior against posterior ----------------------------------------------------------------------------------------
def _prior_density(x, lo, hi, kind):
    if kind == "loguniform":
        return 1.0 / (x * math.log(hi / lo))
    return np.full_like(x, 1.0 / (hi - lo))


def _prior_sd(lo, hi, kind) -> float:
    if kind == "loguniform":
        L = math.log(hi / lo)
        m1, m2 = (hi - lo) / L, (hi**2 - lo**2) / (2 * L)
        return math.sqrt(max(m2 - m1**2, 0.0))
    return (hi - lo) / math.sqrt(12.0)


def _prior(run, flat) -> dict | None:
    bounds = run.prior_bounds()
    names = [n for n in run.names if n in bounds]
    if not names:
        return None
    cols = min(len(names), 4)
    rows_n = math.ceil(len(names) / cols)
    fig = Figure(figsize=(2.4 * cols, 2.0 * rows_n), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows_n, cols)).ravel()
    rows = []
    for ax, n in zip(axes, names):
        j = run.names.index(n)
        lo, hi, kind = bounds[n]
        if kind == "loguniform" and lo > 0:
            edges = np.geomspace(lo, hi, 81)
            ax.set_xscale("log")
        else:
            edges = np.linspace(lo, hi, 81)
        ax.hist(flat[:, j], bins=edges, density=True, color="tab:red", alpha=0.7, label="posterior")
        xs = np.geomspace(lo, hi, 200) if kind == "loguniform" and lo > 0 else np.linspace(lo, hi, 200)
        ax.plot(xs, _prior_density(xs, lo, hi, kind), color="tab:blue", lw=1.2, label="prior")
        ax.set_yscale("log")
        ax.set_title(label(n), fontsize="small")
        _style(ax)
        psd = _prior_sd(lo, hi, kind)
        rows.append([label(n), f"{kind} [{short(lo)}, {short(hi)}]", num(psd, 3), num(flat[:, j].std(ddof=1), 3),
                     pc(flat[:, j].std(ddof=1) / psd, 1) if psd > 0 else NA])
    axes[0].legend(fontsize="x-small", frameon=False)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    cap = ("Blue: the prior density on the bounds recorded with the run; red: the posterior (kept draws), "
           "both on the prior's range, log density axis.")
    return {"figure": _fig(fig, "prior and posterior", cap),
            "head": ["", "prior", "prior sd", "posterior sd", "posterior sd / prior sd"], "rows": rows}


def build_details(run, stats) -> dict:
    """The context of the chain, estimate, correlation, residual and prior sections (plain text and figures)."""
    flat = run.draws.reshape(-1, run.draws.shape[-1])
    return {
        "chain": _chain(run),
        "versus": _estimate(run, flat),
        "correlations": _correlations(run, flat),
        "residuals": _residuals(run, stats),
        "prior": _prior(run, flat),
    }

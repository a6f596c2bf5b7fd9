"""The run directory and report of a joint fit (``bayes-bw joint``).

:func:`save_joint` writes, for a :class:`~bayes_bw.joint.JointPosteriorResult`,
``posterior.nc`` (arviz InferenceData), ``summary.csv`` (arviz summary with
tau), ``summary.json`` (the summary, every record's E_z (Eq. 16) at the joint
posterior mean and of its own two-stage estimate, and the run's settings) and
``report.html``, rendered from the Jinja2 template
``bayes_bw/report/templates/joint.html.j2`` (autoescape on) with the hysteresis loops
embedded as a PNG. Every file is written atomically.
"""

from __future__ import annotations

import base64
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._io import atomic_path, write_text_atomic

__all__ = ["save_joint", "joint_summary"]

HDI_PROB = 0.9


def _f(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def joint_summary(result, sources: Sequence[str] | None = None, hdi_prob: float = HDI_PROB) -> dict:
    """The JSON summary of a joint fit (what ``summary.json`` holds)."""
    df = result.summary(hdi_prob)
    lo_col, hi_col = [c for c in df.columns if c.startswith("hdi_")][:2]
    params = {name: {"mean": _f(df.loc[name, "mean"]), "sd": _f(df.loc[name, "sd"]),
                     "hdi_low": _f(df.loc[name, lo_col]), "hdi_high": _f(df.loc[name, hi_col]),
                     "ess_bulk": _f(df.loc[name, "ess_bulk"]), "r_hat": _f(df.loc[name, "r_hat"]),
                     "tau": _f(df.loc[name, "tau"])} for name in result.names}
    ez = result.E_z()
    records = []
    for i, label in enumerate(result.labels):
        data = result.datasets[i] if i < len(result.datasets) else None
        est = result.estimates[i] if i < len(result.estimates) else None
        exc = ((data.provenance or {}).get("excitation") or {}) if data is not None else {}
        records.append({
            "label": str(label), "source": None if sources is None else str(sources[i]),
            "n_samples": None if data is None else int(data.n_samples),
            "frequency": _f(exc.get("frequency")) if exc.get("kind") == "harmonic" else
            (None if data is None else _f(data.fundamental)),
            "amplitude": _f(exc.get("amplitude")) if exc.get("kind") == "harmonic" else None,
            "E_z_joint": _f(ez.get(label)), "E_z_own_estimate": None if est is None else _f(est.E_z),
            "eps": params.get(f"eps_{label}", {}).get("mean"),
            "likelihood": (result.likelihood_choices[i].to_dict() if i < len(result.likelihood_choices) else None),
        })
    return {"model": result.model.name, "names": list(result.names), "params": params, "hdi_prob": hdi_prob,
            "records": records, "n_steps": int(result.n_steps), "n_walkers": int(result.n_walkers),
            "burn": int(result.burn), "thin": int(result.thin), "converged": bool(result.converged),
            "message": result.message, "wall_s": float(result.wall_s), "tau": float(np.max(result.tau))}


def _loops_png(result) -> str | None:
    from matplotlib.figure import Figure

    try:
        theta = result.posterior_mean().to_array()
        sims = result.log_posterior.simulate(theta[None, :])
    except Exception:  # the figure is optional; the numbers are in summary.json
        return None
    n = len(result.labels)
    fig = Figure(figsize=(3.4 * n, 3.0), constrained_layout=True)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, label, data, zs in zip(axes, result.labels, result.datasets, sims):
        ax.plot(data.x, data.z, ".", ms=2, color="0.6")
        ax.plot(data.x, zs[0], "-", lw=1, color="C0")
        ax.set_title(str(label))
        ax.set_xlabel("x")
    axes[0].set_ylabel("z")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def render_joint_report(summary: dict, figure: str | None, title: str = "") -> str:
    """The HTML report of a joint fit from its summary (Jinja2, autoescape on)."""
    import jinja2

    from ._version import __version__

    def g(v, spec=".4g"):
        return "" if v is None else format(v, spec)

    def hdi(p):
        return "" if p["hdi_low"] is None or p["hdi_high"] is None else f"[{p['hdi_low']:.4g}, {p['hdi_high']:.4g}]"

    params = [{"name": k, "mean": g(p["mean"]), "sd": g(p["sd"], ".3g"), "hdi": hdi(p),
               "ess": g(p["ess_bulk"], ".0f"), "rhat": g(p["r_hat"], ".4f"), "tau": g(p["tau"], ".1f")}
              for k, p in summary["params"].items()]
    records = [{"label": r["label"], "source": r["source"] or "", "n_samples": r["n_samples"] or "",
                "frequency": g(r["frequency"], "g"), "amplitude": g(r["amplitude"], "g"),
                "ez_joint": "" if r["E_z_joint"] is None else f"{100 * r['E_z_joint']:.2f}",
                "ez_own": "" if r["E_z_own_estimate"] is None else f"{100 * r['E_z_own_estimate']:.2f}",
                "eps": g(r["eps"])} for r in summary["records"]]
    env = jinja2.Environment(loader=jinja2.PackageLoader("bayes_bw.report", "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined)
    return env.get_template("joint.html.j2").render(
        title=title, model=summary["model"], records=records, params=params, figure=figure,
        hdi_label=f"{100 * summary['hdi_prob']:g} % HDI", converged=summary["converged"],
        message=summary["message"], n_walkers=summary["n_walkers"], n_steps=summary["n_steps"],
        burn=summary["burn"], thin=summary["thin"], wall_s=summary["wall_s"], version=__version__)


def save_joint(result, directory, sources: Sequence[str] | None = None) -> dict[str, Path]:
    """Write the run directory of a joint fit: posterior.nc, summary.json, summary.csv, report.html.

    Parameters
    ----------
    result : JointPosteriorResult
    directory : path
    sources : sequence of str, optional
        Where each record came from (file or dataset name), for the summary.

    Returns
    -------
    dict
        ``name -> path`` of every file written.
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"output directory {str(directory)!r} exists and is not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    out = {}
    with atomic_path(directory / "posterior.nc") as tmp:
        result.idata.to_netcdf(str(tmp))
    out["posterior"] = directory / "posterior.nc"
    summ = joint_summary(result, sources)
    out["summary_json"] = write_text_atomic(directory / "summary.json", json.dumps(summ, indent=2) + "\n")
    df = result.summary(HDI_PROB)
    df.index.name = "coord"
    out["summary_csv"] = write_text_atomic(directory / "summary.csv", df.to_csv(float_format="%.10g"))
    out["report"] = write_text_atomic(directory / "report.html",
                                      render_joint_report(summ, _loops_png(result), title=directory.name))
    return out

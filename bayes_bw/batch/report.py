"""The HTML page of a batch: its table, the parameters against frequency and amplitude, links to each record.

``OUT/batch.html`` is rendered from the Jinja2 template
``bayes_bw/batch/templates/batch.html.j2`` (autoescaping on) fed by a plain
dict built from the table rows. The figure is embedded as a PNG data URI;
the record links are relative (``NAME/report.html``), so the batch folder
can be moved or served as a whole.
"""

from __future__ import annotations

import base64
import io
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .._io import write_text_atomic
from .table import read_table

__all__ = ["write_batch_report", "render_batch_report", "parameter_figure"]

REPORT_NAME = "batch.html"


def _g(v, spec: str = ".4g") -> str:
    return "" if v is None else format(v, spec)


def _coords(rows) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        for k in r.get("params") or {}:
            seen.setdefault(k, None)
    return list(seen)


def parameter_figure(rows: Sequence[Mapping]):
    """Mean and HDI of each parameter against the record's frequency, one colour per amplitude.

    Returns a matplotlib Figure, or None when fewer than two records with a
    frequency and a posterior (or estimate) are in ``rows``.
    """
    use = [r for r in rows if r.get("frequency") is not None and r.get("status") != "failed" and r.get("params")]
    if len(use) < 2:
        return None
    from matplotlib.figure import Figure

    coords = _coords(use)
    amps = sorted({r.get("amplitude") for r in use}, key=lambda a: (a is None, a or 0.0))
    ncol = min(4, len(coords))
    nrow = -(-len(coords) // ncol)
    fig = Figure(figsize=(3.2 * ncol, 2.6 * nrow), constrained_layout=True)
    axes = fig.subplots(nrow, ncol, squeeze=False)
    freqs = sorted({r["frequency"] for r in use})
    step = min(np.diff(freqs)) if len(freqs) > 1 else 1.0
    for j, c in enumerate(coords):
        ax = axes[j // ncol, j % ncol]
        for ia, a in enumerate(amps):
            sel = [r for r in use if r.get("amplitude") == a and c in r["params"]
                   and r["params"][c].get("mean") is not None]
            if not sel:
                continue
            shift = (ia - (len(amps) - 1) / 2) * 0.08 * step
            f = np.array([r["frequency"] for r in sel]) + shift
            m = np.array([r["params"][c]["mean"] for r in sel])
            lo = np.array([r["params"][c].get("hdi_low") if r["params"][c].get("hdi_low") is not None else np.nan
                           for r in sel])
            hi = np.array([r["params"][c].get("hdi_high") if r["params"][c].get("hdi_high") is not None else np.nan
                           for r in sel])
            err = np.vstack([m - lo, hi - m])
            err = np.where(np.isfinite(err), err, 0.0)
            label = "x0 unknown" if a is None else f"x0 = {a:g}"
            ax.errorbar(f, m, yerr=err, fmt="o", ms=4, capsize=3, color=f"C{ia}", label=label)
            tr = [(fr, (r.get("truth") or {}).get(c)) for fr, r in zip(f, sel)]
            tr = [(fr, t) for fr, t in tr if t is not None]
            if tr:
                ax.plot(*zip(*tr), "x", color="k", ms=5)
        ax.set_title(c)
        ax.set_xlabel("frequency, Hz")
    for j in range(len(coords), nrow * ncol):
        axes[j // ncol, j % ncol].set_visible(False)
    if len(amps) > 1:
        axes[0, 0].legend(fontsize=7)
    return fig


def _png_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _context(rows: Sequence[Mapping], title: str) -> dict:
    from .._version import __version__

    coords = _coords(rows)
    probs = {r.get("hdi_prob") for r in rows if r.get("hdi_prob") is not None}
    hdi_label = f"{100 * probs.pop():g} % HDI" if len(probs) == 1 else "HDI"
    out_rows = []
    for r in rows:
        cells = []
        for c in coords:
            st = (r.get("params") or {}).get(c) or {}
            lo, hi = st.get("hdi_low"), st.get("hdi_high")
            cells.append({"mean": _g(st.get("mean")), "sd": _g(st.get("sd"), ".3g"),
                          "hdi": "" if lo is None or hi is None else f"[{lo:.4g}, {hi:.4g}]"})
        ez = r.get("E_z")
        out_rows.append({
            "name": r["name"], "status": r["status"], "reason": r.get("reason", ""),
            "css": {"failed": "failed", "not converged": "notconv"}.get(r["status"], ""),
            "steps": "" if r.get("steps") is None else str(r["steps"]), "wall": _g(r.get("wall_s"), ".1f"),
            "ez": "" if ez is None else f"{100 * ez:.2f}", "frequency": _g(r.get("frequency"), "g"),
            "amplitude": _g(r.get("amplitude"), "g"), "cells": cells,
            "report": r.get("report") or "", "run_dir": r.get("run_dir") or "",
        })
    fig = parameter_figure(rows)
    figure = None
    if fig is not None:
        figure = _png_uri(fig)
    return {
        "title": title, "rows": out_rows, "coords": coords, "hdi_label": hdi_label, "figure": figure,
        "any_truth": any(r.get("truth") for r in rows), "version": __version__,
        "written": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "counts": {"total": len(rows), "converged": sum(r["status"] == "converged" for r in rows),
                   "not_converged": sum(r["status"] == "not converged" for r in rows),
                   "failed": sum(r["status"] == "failed" for r in rows)},
    }


def render_batch_report(rows: Sequence[Mapping], title: str = "") -> str:
    """The HTML text of a batch page (Jinja2, autoescape on)."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("bayes_bw.batch", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined)
    return env.get_template("batch.html.j2").render(**_context(rows, title))


def write_batch_report(directory, rows: Sequence[Mapping] | None = None, path=None) -> Path:
    """Write ``directory/batch.html`` (or ``path``) atomically from ``rows`` (default: ``directory/batch.json``)."""
    directory = Path(directory)
    if rows is None:
        rows = read_table(directory)
    path = Path(path) if path is not None else directory / REPORT_NAME
    return write_text_atomic(path, render_batch_report(rows, title=directory.name))

"""The batch table: one row per record, written as ``batch.csv`` and ``batch.json``.

A row (a plain dict) holds

- ``name``, ``status`` (``"converged"``, ``"not converged"`` or ``"failed"``)
  and ``reason`` (why it did not converge or failed; empty when converged);
- ``mode`` (``"fit"``, ``"sample"`` or ``"estimate"``), ``steps``, ``walkers``,
  ``draws``, ``wall_s`` (the record's task, seconds), ``ess_bulk_min``,
  ``r_hat_max``, ``hdi_prob`` (credible mass of the HDIs);
- ``E_z`` (Eq. 16) of the posterior-mean prediction (of the estimate in
  ``"estimate"`` mode) and ``E_z_estimate`` of the two-stage estimate;
- ``frequency``, ``amplitude`` (of a harmonic input, from the sidecar) and
  ``noise`` (the true eps of synthetic data), when known; ``start`` (where
  the walkers started: ``"estimate"``, ``"clipped estimate"``, ``"prior"``, ...);
- ``params``: ``coordinate -> {"mean", "sd", "hdi_low", "hdi_high"}`` (in
  ``"estimate"`` mode the estimate, its standard error and no HDI);
- ``truth``: ``coordinate -> value`` when the data carry one;
- ``run_dir`` and ``report``: paths relative to the batch folder (empty when
  failed);
- ``analysis`` (JSON only): the output of the study analyses
  (:mod:`bayes_bw.batch.studies`), ``meta`` (the record's), ``attempt`` (the
  id of the task attempt that wrote the run directory) and ``skipped`` (the
  run directory was complete before this batch ran).

``batch.csv`` flattens ``params`` to columns ``<coord>_mean``, ``<coord>_sd``,
``<coord>_hdi_low``, ``<coord>_hdi_high`` and ``truth`` to ``<coord>_true``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from .._io import write_text_atomic

__all__ = ["STATUSES", "TABLE_CSV", "TABLE_JSON", "clean_row", "write_table", "read_table", "table_text"]

STATUSES = ("converged", "not converged", "failed")
TABLE_CSV = "batch.csv"
TABLE_JSON = "batch.json"
#: Scalar columns, in table order.
SCALARS = ("name", "status", "reason", "mode", "steps", "walkers", "draws", "wall_s", "ess_bulk_min", "r_hat_max",
           "hdi_prob", "E_z", "E_z_estimate", "frequency", "amplitude", "noise", "start", "run_dir", "report")
_STR = {"name", "status", "reason", "mode", "start", "run_dir", "report"}
_INT = {"steps", "walkers", "draws"}
STATS = ("mean", "sd", "hdi_low", "hdi_high")
_MAX_TEXT = 2000


def _num(v):
    if v is None or isinstance(v, bool):
        return None
    if isinstance(v, (int, float)) and math.isfinite(float(v)):
        return float(v)
    return None


def clean_row(row: Mapping) -> dict:
    """A row with every field of the schema, of its type; unknown keys dropped.

    Used on rows read back from disk (untrusted): a field of the wrong type
    becomes None (numbers) or "" (text); a row without a valid ``name`` and
    ``status`` raises ValueError.
    """
    if not isinstance(row, Mapping):
        raise ValueError(f"row must be a JSON object, got {type(row).__name__}")
    out: dict = {}
    for key in SCALARS:
        v = row.get(key)
        if key in _STR:
            out[key] = v[:_MAX_TEXT] if isinstance(v, str) else ""
        elif key in _INT:
            out[key] = int(v) if isinstance(v, int) and not isinstance(v, bool) else None
        else:
            out[key] = _num(v)
    if not out["name"]:
        raise ValueError("row has no name")
    if out["status"] not in STATUSES:
        raise ValueError(f"row status must be one of {', '.join(STATUSES)}, got {row.get('status')!r}")
    params = row.get("params")
    out["params"] = {}
    if isinstance(params, Mapping):
        for k, st in params.items():
            if isinstance(k, str) and isinstance(st, Mapping):
                out["params"][k[:50]] = {s: _num(st.get(s)) for s in STATS}
    truth = row.get("truth")
    out["truth"] = ({k[:50]: _num(v) for k, v in truth.items() if isinstance(k, str)}
                    if isinstance(truth, Mapping) else None)
    for key in ("analysis", "meta"):
        v = row.get(key)
        out[key] = json.loads(json.dumps(v)) if isinstance(v, Mapping) else {}
    out["attempt"] = row.get("attempt") if isinstance(row.get("attempt"), str) else ""
    out["skipped"] = bool(row.get("skipped", False)) if isinstance(row.get("skipped", False), bool) else False
    return out


def _coords(rows: Sequence[Mapping]) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        for k in r.get("params") or {}:
            seen.setdefault(k, None)
        for k in r.get("truth") or {}:
            seen.setdefault(k, None)
    return list(seen)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.10g}"
    return str(v)


def table_csv(rows: Sequence[Mapping]) -> str:
    """``batch.csv`` as text (RFC 4180 quoting)."""
    coords = _coords(rows)
    header = list(SCALARS) + [f"{c}_{s}" for c in coords for s in STATS] + [f"{c}_true" for c in coords]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        params = r.get("params") or {}
        truth = r.get("truth") or {}
        line = [_cell(r.get(k)) for k in SCALARS]
        line += [_cell((params.get(c) or {}).get(s)) for c in coords for s in STATS]
        line += [_cell(truth.get(c)) for c in coords]
        w.writerow(line)
    return buf.getvalue()


def write_table(directory, rows: Sequence[Mapping]) -> tuple[Path, Path]:
    """Write ``batch.csv`` and ``batch.json`` (``{"rows": [...]}``) in ``directory``, atomically."""
    directory = Path(directory)
    p_csv = write_text_atomic(directory / TABLE_CSV, table_csv(rows))
    text = json.dumps({"format": "bayes_bw batch table", "version": 1, "rows": list(rows)}, indent=1,
                      allow_nan=False)
    p_json = write_text_atomic(directory / TABLE_JSON, text + "\n")
    return p_csv, p_json


def read_table(directory) -> list[dict]:
    """The rows of ``directory/batch.json``, each checked with :func:`clean_row`."""
    path = Path(directory) / TABLE_JSON
    if not path.is_file():
        raise FileNotFoundError(f"no batch table {str(path)!r}; run `bayes-bw batch` first")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{str(path)!r} is not a batch table: {exc}") from None
    if (not isinstance(doc, dict) or doc.get("format") != "bayes_bw batch table"
            or not isinstance(doc.get("rows"), list)):
        raise ValueError(f"{str(path)!r} is not a batch table (expected an object with format "
                         "'bayes_bw batch table' and rows)")
    return [clean_row(r) for r in doc["rows"]]


def table_text(rows: Sequence[Mapping], max_coords: int = 7) -> str:
    """A plain-text table: name, status, steps, wall time, E_z and each coordinate's mean."""
    coords = _coords(rows)[:max_coords]
    width = max([len(r["name"]) for r in rows] + [4])
    head = f"{'NAME':{width}s}  {'STATUS':13s} {'STEPS':>6s} {'WALL s':>7s} {'E_z %':>6s}  " + " ".join(
        f"{c:>9s}" for c in coords)
    lines = [head]
    for r in rows:
        ez = r.get("E_z")
        means = " ".join(f"{_fmt((r.get('params') or {}).get(c, {}).get('mean')):>9s}" for c in coords)
        lines.append(f"{r['name']:{width}s}  {r['status']:13s} {_fmt(r.get('steps'), 'd'):>6s} "
                     f"{_fmt(r.get('wall_s'), '.1f'):>7s} {_fmt(None if ez is None else 100 * ez, '.2f'):>6s}  {means}")
        if r["status"] == "failed":
            lines.append(f"{'':{width}s}  reason: {r.get('reason', '')}")
    return "\n".join(lines)


def _fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    return format(v, spec)

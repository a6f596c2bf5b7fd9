"""Force-input records: a measured force ``u`` and the response ``y``.

The data of a force-driven oscillator (:mod:`bayes_bw.models.oscillator`):
sample times ``t``, input force ``u``, displacement ``y`` and, when measured,
velocity ``ydot`` and acceleration ``yddot``. A periodic record (a multisine)
says how many samples make one period, which the estimator uses for period
averaging and the predictor for the periodic steady state.

CSV form: columns ``t, u, y`` and optionally ``ydot, yddot``, with a JSON
sidecar ``<name>.json`` holding ``period_samples``, ``truth`` (model and
parameters, for synthetic records), ``units`` and ``provenance``.
:func:`bayes_bw.read_csv` recognises such a file by its columns.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._io import write_text_atomic
from ._validation import as_1d, as_int, as_time

__all__ = ["ForceRecord", "read_force_csv", "write_force_csv", "FORCE_COLUMNS"]

#: Required and optional columns of a force-input CSV.
FORCE_COLUMNS = ("t", "u", "y")
FORCE_OPTIONAL = ("ydot", "yddot")


@dataclass(frozen=True)
class ForceRecord:
    """A force-input record.

    Parameters
    ----------
    t, u, y : ndarray, shape (N,)
        Evenly sampled times, input force, displacement.
    ydot, yddot : ndarray, shape (N,), optional
        Measured velocity and acceleration.
    period_samples : int, optional
        Samples per period of a periodic input (the record need not hold a
        whole number of periods).
    truth : dict, optional
        ``{"model": name, "params": {...}}`` of a synthetic record.
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ydot: np.ndarray | None = None
    yddot: np.ndarray | None = None
    period_samples: int | None = None
    truth: dict | None = None
    units: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    name: str = "record"

    def __post_init__(self):
        t = as_time(self.t)
        object.__setattr__(self, "t", t)
        for c in ("u", "y") + FORCE_OPTIONAL:
            v = getattr(self, c)
            if v is not None or c in ("u", "y"):
                object.__setattr__(self, c, as_1d(c, v, length=t.size))
        if self.period_samples is not None:
            object.__setattr__(self, "period_samples", as_int("period_samples", self.period_samples, minimum=2))

    @property
    def n_samples(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def n_periods(self) -> int:
        """Whole periods in the record (0 for a non-periodic one)."""
        return self.n_samples // self.period_samples if self.period_samples else 0

    def columns(self) -> dict[str, np.ndarray]:
        cols = {"t": self.t, "u": self.u, "y": self.y}
        for c in FORCE_OPTIONAL:
            if getattr(self, c) is not None:
                cols[c] = getattr(self, c)
        return cols

    def sidecar(self) -> dict[str, Any]:
        return {"kind": "force", "name": self.name, "period_samples": self.period_samples, "truth": self.truth,
                "units": self.units or {"t": "s", "u": "N", "y": "m"}, "provenance": self.provenance}

    def __repr__(self) -> str:
        per = f", {self.n_periods} periods of {self.period_samples}" if self.period_samples else ""
        return f"ForceRecord({self.name!r}, {self.n_samples} samples at {1 / self.dt:g} Hz{per})"


def write_force_csv(record: ForceRecord, path) -> Path:
    """Write ``record`` to ``path`` (CSV, 17 significant digits) and its sidecar, atomically."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        raise ValueError(f"path must end in .csv, got {str(path)!r}")
    cols = record.columns()
    arr = np.column_stack(list(cols.values()))
    lines = [",".join(cols)] + [",".join(repr(float(v)) for v in row) for row in arr]
    write_text_atomic(path, "\n".join(lines) + "\n")
    write_text_atomic(path.with_suffix(".json"), json.dumps(record.sidecar(), indent=2) + "\n")
    return path


def read_force_csv(path, *, require_y: bool = True) -> ForceRecord:
    """Read a force-input record written by :func:`write_force_csv` (or by hand).

    With ``require_y=False`` a file of ``t, u`` only (an input to predict
    from) is accepted too; its ``y`` is then all zeros.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        For a missing or unknown column, a non-numeric or non-finite value
        (with its line number) or uneven sampling.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {str(path)!r}")
    meta: dict[str, Any] = {}
    side = path.with_suffix(".json")
    if side.is_file():
        try:
            meta = json.loads(side.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"sidecar {str(side)!r} is not valid JSON: {exc}") from None
    header = None
    rows = []
    with open(path, newline="") as fh:
        for lineno, rec in enumerate(csv.reader(fh), start=1):
            if not rec or not "".join(rec).strip() or rec[0].lstrip().startswith("#"):
                continue
            if header is None:
                header = [h.strip().lower() for h in rec]
                allowed = FORCE_COLUMNS + FORCE_OPTIONAL
                unknown = [h for h in header if h not in allowed]
                if unknown:
                    raise ValueError(f"{path.name}: unknown column {unknown[0]!r} in a force-input record; "
                                     f"expected columns t, u, y and optionally ydot, yddot")
                needed = FORCE_COLUMNS if require_y else ("t", "u")
                missing = [c for c in needed if c not in header]
                if missing:
                    raise ValueError(
                        f"{path.name}: missing column {missing[0]!r}; expected columns {', '.join(needed)}"
                    )
                if len(set(header)) != len(header):
                    raise ValueError(f"{path.name}: a column appears twice in {','.join(header)!r}")
                continue
            if len(rec) != len(header):
                raise ValueError(f"{path.name}: line {lineno} has {len(rec)} fields, header has {len(header)}")
            try:
                vals = [float(v) if v.strip() else math.nan for v in rec]
            except ValueError:
                raise ValueError(f"{path.name}: line {lineno} has a non-numeric value: {','.join(rec)!r}") from None
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"{path.name}: line {lineno} has an empty, NaN or inf value")
            rows.append(vals)
    if header is None:
        raise ValueError(f"{path.name}: file is empty (expected a header line t,u,y)")
    if not rows:
        raise ValueError(f"{path.name}: no data rows after the header")
    arr = np.array(rows)
    cols = {h: arr[:, i] for i, h in enumerate(header)}
    return ForceRecord(
        t=cols["t"], u=cols["u"], y=cols["y"] if "y" in cols else np.zeros_like(cols["t"]),
        ydot=cols.get("ydot"), yddot=cols.get("yddot"),
        period_samples=meta.get("period_samples"), truth=meta.get("truth"), units=meta.get("units", {}),
        provenance=meta.get("provenance", {}), name=meta.get("name") or path.stem,
    )


def is_force_header(header) -> bool:
    """True for a header naming ``u`` and ``y`` and no displacement ``x``."""
    h = {c.strip().lower() for c in header}
    return {"u", "y"} <= h and "x" not in h

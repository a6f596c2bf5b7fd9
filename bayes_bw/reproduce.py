"""The numerical study of Section 3.4: the paper's Tables 2--4 beside ours.

The paper's rows are kept here as data (:data:`PAPER_TABLE2`,
:data:`PAPER_TABLE3`, :data:`PAPER_TABLE4`). Each of them is one noise
realisation, so beside a one-seed row of ours each table also reports the
median absolute relative error per parameter over many seeds.

Settings (Section 3.4): truth ``c=0.05, m=0.6, alpha=1, beta=0.8, gamma=0.2,
n=3`` of the present model (Eq. 6), ``x = x0 sin(2 pi f t)`` with ``x0 = 1``
(the paper does not give x0), 200 Hz sampling, 10 cycles, Eq. 15 noise on x
and z.

* Table 2: 3 Hz, noise 1, 2, 5, 10 %, start ``m0 = 0.4, n0 = 1``;
* Table 3: 1, 3, 5, 7 Hz at 5 % noise, same start;
* Table 4: 3 Hz at 1 % noise, the starts of :data:`bayes_bw.estimate.TABLE4_GRID`,
  and the multi-start fit over that grid.

Three estimators of ours are compared (:data:`METHODS`):

``paper-form``
    The paper's two stages as printed (derivative form of Eq. 7 with a
    Savitzky--Golay ``zdot``, unbounded Levenberg--Marquardt).
``two-stage``
    The same two stages on the integral form of the equation error.
``default``
    :func:`bayes_bw.estimate.estimate` as shipped: integral form, then the
    output-error refinement.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._validation import as_int
from .data import synthetic
from .estimate import TABLE4_GRID, estimate, multistart
from .exceptions import ConvergenceWarning
from .excitation import harmonic
from .input_model import input_model
from .models import GeneralizedBoucWen

__all__ = [
    "PAPER_TRUTH",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "PAPER_TABLE4",
    "METHODS",
    "case_data",
    "table2",
    "table3",
    "table4",
    "ReproTable",
    "TABLES",
]

NAMES = ("c", "m", "alpha", "beta", "gamma", "n")

#: The truth of Section 3.4.
PAPER_TRUTH: dict[str, float] = {"c": 0.05, "m": 0.6, "alpha": 1.0, "beta": 0.8, "gamma": 0.2, "n": 3.0}

#: Table 2: noise level eps -> estimate (c, m, alpha, beta, gamma, n); 3 Hz, start m=0.4, n=1.
PAPER_TABLE2: dict[float, tuple[float, ...]] = {
    0.01: (0.0500, 0.6001, 0.9997, 0.7914, 0.2081, 2.9811),
    0.02: (0.0502, 0.5993, 1.0004, 0.7939, 0.2067, 2.9837),
    0.05: (0.0498, 0.6104, 1.0014, 0.7458, 0.2680, 2.7803),
    0.10: (0.0481, 0.6198, 1.0025, 0.6988, 0.3002, 2.6160),
}

#: Table 3: excitation frequency (Hz) -> estimate; 5 % noise, start m=0.4, n=1.
PAPER_TABLE3: dict[float, tuple[float, ...]] = {
    1.0: (0.0500, 0.6024, 0.9977, 0.7948, 0.2029, 2.9578),
    3.0: (0.0484, 0.6115, 1.0006, 0.7982, 0.2028, 3.0109),
    5.0: (0.0492, 0.6042, 1.0085, 0.7867, 0.2171, 2.9417),
    7.0: (0.0491, 0.6077, 0.9913, 0.7940, 0.2070, 2.9996),
}

#: Table 4: start (m0, n0) -> estimate; 3 Hz, 1 % noise. The (0.8, 3) row is the paper's failure.
PAPER_TABLE4: dict[tuple[float, float], tuple[float, ...]] = {
    (0.6, 1.0): (0.0500, 0.6005, 0.9996, 0.7958, 0.2049, 2.9820),
    (0.6, 2.0): (0.0500, 0.6008, 0.9992, 0.7914, 0.2096, 2.9799),
    (0.6, 5.0): (0.0502, 0.5993, 1.0008, 0.7926, 0.2101, 2.9872),
    (0.6, 8.0): (0.0499, 0.6013, 0.9986, 0.8026, 0.1973, 2.9903),
    (0.3, 3.0): (0.0502, 0.5984, 0.9981, 0.8046, 0.1925, 3.0208),
    (0.5, 3.0): (0.0501, 0.5985, 1.0027, 0.7979, 0.2017, 3.0021),
    (0.7, 3.0): (0.0501, 0.6002, 0.9994, 0.7969, 0.2040, 2.9953),
    (0.8, 3.0): (0.0718, 0.6610, 0.6803, 94.192, -94.175, 46.417),
}

#: Our estimators: name -> (label, keyword arguments of :func:`~bayes_bw.estimate.estimate`).
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper-form": ("paper form (derivative, LM), 2 stages", {"paper": True}),
    "two-stage": ("integral form, 2 stages", {"refine": False}),
    "default": ("default (3 stages)", {}),
}

#: Amplitude x0 of the harmonic input (not given by the paper).
X0 = 1.0
FS = 200.0
CYCLES = 10


def case_data(frequency: float = 3.0, noise: float = 0.01, seed: int = 0):
    """The Section 3.4 record: present model at the truth, harmonic input, Eq. 15 noise.

    Examples
    --------
    >>> from bayes_bw.reproduce import case_data
    >>> case_data(3.0, 0.05, seed=0).n_samples
    667
    """
    exc = harmonic(X0, frequency, fs=FS, cycles=CYCLES)
    return synthetic(GeneralizedBoucWen(), PAPER_TRUTH, exc, noise=noise, seed=seed,
                     name=f"section34_{frequency:g}Hz_{100 * noise:g}pct_seed{seed}")


def _relerr(values) -> np.ndarray:
    truth = np.array([PAPER_TRUTH[k] for k in NAMES])
    return np.abs(np.asarray(values, dtype=float) / truth - 1.0)


@dataclass
class ReproTable:
    """A reproduced table: per setting, the paper's row and ours.

    Attributes
    ----------
    name : str
        ``"table2"``, ``"table3"`` or ``"table4"``.
    title : str
    rows : list of dict
        Per setting: ``setting`` (dict), ``paper`` (6 values), ``paper_error``
        (its absolute relative error), and ``ours``: method -> ``one_seed``
        (6 values of the one-seed fit), ``one_seed_converged``,
        ``median_error`` (6 medians over the seeds of the absolute relative
        error), ``failures`` (seeds whose fit did not converge).
    seeds : int
    seed : int
        Seed of the one-seed rows; the medians use seeds ``seed .. seed + seeds - 1``.
    methods : list of str
    extra : dict
        Table 4: the multi-start result.
    """

    name: str
    title: str
    rows: list
    seeds: int
    seed: int
    methods: list
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"table": self.name, "title": self.title, "seeds": self.seeds, "seed": self.seed,
                "methods": {m: METHODS[m][0] for m in self.methods}, "truth": PAPER_TRUTH,
                "names": list(NAMES), "rows": self.rows, **self.extra}

    def format(self) -> str:
        """The table as text: paper row, our one-seed rows, median errors."""
        head = f"{'':24s}" + "".join(f"{k:>10s}" for k in NAMES)
        out = [self.title, head]
        out.append(f"{'truth':24s}" + "".join(f"{PAPER_TRUTH[k]:10.4f}" for k in NAMES))
        for row in self.rows:
            out.append("")
            out.append(_setting_label(self.name, row["setting"]))
            out.append(f"{'  paper':24s}" + _fmt_values(row["paper"]))
            for m in self.methods:
                o = row["ours"][m]
                tag = "" if o["one_seed_converged"] else "  FAILED"
                out.append(f"{'  ours ' + m:24s}" + _fmt_values(o["one_seed"]) + tag)
            out.append(f"{'  |err| paper':24s}" + _fmt_errors(row["paper_error"]))
            for m in self.methods:
                o = row["ours"][m]
                fails = f"  ({o['failures']}/{self.seeds} failed)" if o["failures"] else ""
                out.append(f"{'  median |err| ' + m:24s}" + _fmt_errors(o["median_error"]) + fails)
        if self.name == "table4" and "start_spread" in self.extra:
            out.append("")
            out.append("sensitivity to the start: range over the 8 starts of each estimate, relative to the truth")
            for m in self.methods:
                sp = self.extra["start_spread"][m]
                out.append(f"{'  median range ' + m:24s}" + _fmt_errors(sp["median"]))
                out.append(f"{'  max range ' + m:24s}" + _fmt_errors(sp["max"]))
        if self.name == "table4" and "multistart" in self.extra:
            ms = self.extra["multistart"]
            out.append("")
            out.append(f"multi-start over the {len(TABLE4_GRID)} starts (default estimator, best converged E_z)")
            out.append(f"{'  ours multistart':24s}" + _fmt_values(ms["one_seed"])
                       + f"   best start (m0, n0) = {tuple(ms['best_start'])}")
            out.append(f"{'  median |err|':24s}" + _fmt_errors(ms["median_error"])
                       + (f"  ({ms['failures']}/{self.seeds} failed)" if ms["failures"] else ""))
        out.append("")
        out.append(f"one-seed rows: seed {self.seed}; medians over seeds {self.seed}..{self.seed + self.seeds - 1}; "
                   + "; ".join(f"{m} = {METHODS[m][0]}" for m in self.methods))
        return "\n".join(out)


def _fmt_values(vals) -> str:
    out = []
    for v in vals:
        if v is None or not math.isfinite(v):
            out.append(f"{'nan':>10s}")
        elif abs(v) >= 1e4:
            out.append(f"{v:10.3g}")
        else:
            out.append(f"{v:10.4f}")
    return "".join(out)


def _fmt_errors(errs) -> str:
    out = []
    for e in errs:
        if e is None or not math.isfinite(e):
            out.append(f"{'nan':>10s}")
        elif e >= 10 or 0 < e < 1e-4:
            out.append(f"{100 * e:9.2g}%")
        else:
            out.append(f"{100 * e:9.2f}%")
    return "".join(out)


def _setting_label(name, setting) -> str:
    if name == "table2":
        return f"noise {100 * setting['noise']:g} %  (3 Hz, m0={setting['m0']:g}, n0={setting['n0']:g})"
    if name == "table3":
        return f"{setting['frequency']:g} Hz  (noise 5 %, m0={setting['m0']:g}, n0={setting['n0']:g})"
    return f"start m0={setting['m0']:g}, n0={setting['n0']:g}  (3 Hz, noise 1 %)"


def _finite_list(values):
    return [float(v) if math.isfinite(v) else None for v in values]


def _check(seeds, seed, methods):
    seeds = as_int("seeds", seeds, minimum=1)
    seed = as_int("seed", seed, minimum=0)
    methods = list(methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"methods must be a non-empty subset of {', '.join(METHODS)}, got {methods!r}")
    return seeds, seed, methods


def _fit(data, method, m0, n0, excitation):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return estimate(data, "present", m0=m0, n0=n0, excitation=excitation, **METHODS[method][1])


def _row(setting, paper, fits_by_method):
    """fits_by_method: method -> list over seeds of EstimateResult (first = one-seed row)."""
    ours = {}
    for m, fits in fits_by_method.items():
        errs = np.array([_relerr(f.params.to_array()) for f in fits])
        ours[m] = {
            "one_seed": _finite_list(fits[0].params.to_array()),
            "one_seed_converged": bool(fits[0].converged),
            "one_seed_E_z": float(fits[0].E_z) if math.isfinite(fits[0].E_z) else None,
            "median_error": _finite_list(np.median(errs, axis=0)),
            "failures": int(sum(not f.converged for f in fits)),
        }
    return {"setting": setting, "paper": list(paper), "paper_error": _relerr(paper).tolist(), "ours": ours}


def _sweep(name, title, settings, seeds, seed, methods):
    rows = []
    for setting, paper in settings:
        fits = {m: [] for m in methods}
        for s in range(seed, seed + seeds):
            data = case_data(setting["frequency"], setting["noise"], s)
            exc = input_model(data)
            for m in methods:
                fits[m].append(_fit(data, m, setting["m0"], setting["n0"], exc))
        rows.append(_row(setting, paper, fits))
    return ReproTable(name=name, title=title, rows=rows, seeds=seeds, seed=seed, methods=methods)


def table2(seeds: int = 20, seed: int = 0, methods=tuple(METHODS)) -> ReproTable:
    """Table 2: noise 1, 2, 5, 10 % at 3 Hz, start ``m0 = 0.4, n0 = 1``.

    Parameters
    ----------
    seeds : int
        Noise realisations for the medians.
    seed : int
        First seed (also the one-seed row).
    methods : sequence of str
        Keys of :data:`METHODS`.
    """
    seeds, seed, methods = _check(seeds, seed, methods)
    settings = [({"noise": eps, "frequency": 3.0, "m0": 0.4, "n0": 1.0}, row) for eps, row in PAPER_TABLE2.items()]
    title = (f"Table 2 -- noise level; 3 Hz, x0={X0:g}, {FS:g} Hz, {CYCLES} cycles, start m0=0.4, n0=1; "
             f"{seeds} seed(s)")
    return _sweep("table2", title, settings, seeds, seed, methods)


def table3(seeds: int = 20, seed: int = 0, methods=tuple(METHODS)) -> ReproTable:
    """Table 3: 1, 3, 5, 7 Hz at 5 % noise, start ``m0 = 0.4, n0 = 1``."""
    seeds, seed, methods = _check(seeds, seed, methods)
    settings = [({"noise": 0.05, "frequency": f, "m0": 0.4, "n0": 1.0}, row) for f, row in PAPER_TABLE3.items()]
    title = (f"Table 3 -- excitation frequency; noise 5 %, x0={X0:g}, {FS:g} Hz, {CYCLES} cycles, "
             f"start m0=0.4, n0=1; {seeds} seed(s)")
    return _sweep("table3", title, settings, seeds, seed, methods)


def table4(seeds: int = 20, seed: int = 0, methods=tuple(METHODS)) -> ReproTable:
    """Table 4: the starts ``(m0, n0)`` of the paper at 1 % noise, 3 Hz, and the multi-start fit.

    The default estimator's per-start fits are those of
    :func:`bayes_bw.estimate.multistart`, whose best converged fit (smallest
    E_z) is reported as the multi-start row.
    """
    seeds, seed, methods = _check(seeds, seed, methods)
    grid = list(PAPER_TABLE4)
    per_start = {g: {m: [] for m in methods} for g in grid}
    ms_params, ms_fail, ms_start = [], 0, None
    for s in range(seed, seed + seeds):
        data = case_data(3.0, 0.01, s)
        exc = input_model(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            ms = multistart(data, "present", grid=grid, excitation=exc)
        for g, r in zip(grid, ms.results):
            for m in methods:
                per_start[g][m].append(r if m == "default" else _fit(data, m, g[0], g[1], exc))
        if ms.best is None:
            ms_fail += 1
            ms_params.append(np.full(len(NAMES), np.nan))
        else:
            ms_params.append(ms.best.params.to_array())
        if s == seed:
            ms_start = None if ms.best is None else list(grid[ms.results.index(ms.best)])
    rows = [_row({"noise": 0.01, "frequency": 3.0, "m0": g[0], "n0": g[1]}, PAPER_TABLE4[g], per_start[g])
            for g in grid]
    errs = np.array([_relerr(p) for p in ms_params])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(errs, axis=0) if np.any(np.isfinite(errs)) else np.full(len(NAMES), np.nan)
    # sensitivity to the start: per seed, the range over the starts of each
    # parameter (relative to the truth); its median and maximum over the seeds
    truth = np.array([PAPER_TRUTH[k] for k in NAMES])
    spread = {}
    for m in methods:
        arr = np.array([[per_start[g][m][i].params.to_array() for g in grid] for i in range(seeds)])
        rng = (arr.max(axis=1) - arr.min(axis=1)) / np.abs(truth)
        spread[m] = {"median": _finite_list(np.median(rng, axis=0)), "max": _finite_list(np.max(rng, axis=0))}
    extra = {"multistart": {"one_seed": _finite_list(ms_params[0]), "best_start": ms_start,
                            "median_error": _finite_list(med), "failures": ms_fail},
             "start_spread": spread}
    title = (f"Table 4 -- initial (m0, n0); 3 Hz, noise 1 %, x0={X0:g}, {FS:g} Hz, {CYCLES} cycles; "
             f"{seeds} seed(s)")
    return ReproTable(name="table4", title=title, rows=rows, seeds=seeds, seed=seed, methods=methods, extra=extra)


#: Table name -> function.
TABLES = {"table2": table2, "table3": table3, "table4": table4}

"""Datasets: measured or Eq. 15 synthetic data, and their CSV + JSON files.

A :class:`Dataset` holds sample times ``t``, the measured displacement ``x``
and nonlinear restoring force ``z`` (Eq. 1), optionally measured velocity,
acceleration and total force, and metadata: units, the Eq. 1 constants ``k``
and ``k_n``, the truth of synthetic data, and provenance.

On disk a dataset is a CSV file with a header line of column names
(``t, x, z`` required; ``xdot, xddot, f, x_true, z_true`` optional) and an
optional JSON sidecar ``FILE.json`` next to ``FILE.csv`` with the metadata.
The CSV alone is enough to fit: the sidecar adds units, truth and the
fundamental frequency of a periodic excitation.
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
from ._validation import as_1d, as_float, as_time
from .excitation import Excitation, detect_fundamental, fourier_fit, measured
from .force_record import ForceRecord, is_force_header, read_force_csv
from .models import get_model, z_from_force

__all__ = ["Dataset", "synthetic", "read_csv", "write_csv", "relative_error_Ez", "periodicity_check"]

REQUIRED_COLUMNS = ("t", "x", "z")
OPTIONAL_COLUMNS = ("xdot", "xddot", "f", "x_true", "z_true")
SIDECAR_VERSION = 1


@dataclass(eq=False)
class Dataset:
    """A record of displacement and nonlinear restoring force.

    Attributes
    ----------
    t, x, z : ndarray, shape (N,)
        Sample times (s, evenly spaced), measured displacement and measured
        nonlinear restoring force z of Eq. 1 (displacement units).
    xdot, xddot, f : ndarray or None
        Measured velocity, acceleration and total force, when recorded.
    x_true, z_true : ndarray or None
        Noise-free displacement and force of synthetic data.
    k, k_n : float or None
        The Eq. 1 constants ``f = k x + k_n z``.
    units : dict
        Units by column name.
    truth : dict or None
        For synthetic data: ``{"model": name, "params": {name: value}, "eps": eps}``.
    provenance : dict
        How the data were made (excitation, seed, version).
    name : str
    """

    t: np.ndarray
    x: np.ndarray
    z: np.ndarray
    xdot: np.ndarray | None = None
    xddot: np.ndarray | None = None
    f: np.ndarray | None = None
    x_true: np.ndarray | None = None
    z_true: np.ndarray | None = None
    k: float | None = None
    k_n: float | None = None
    units: dict = field(default_factory=dict)
    truth: dict | None = None
    provenance: dict = field(default_factory=dict)
    name: str = ""

    def __post_init__(self):
        self.t = as_time(self.t)
        n = self.t.size
        self.x = as_1d("x", self.x, length=n)
        self.z = as_1d("z", self.z, length=n)
        for col in OPTIONAL_COLUMNS:
            val = getattr(self, col)
            if val is not None:
                setattr(self, col, as_1d(col, val, length=n))
        if self.k is not None:
            self.k = as_float("k", self.k)
        if self.k_n is not None:
            self.k_n = as_float("k_n", self.k_n)

    @property
    def n_samples(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def fundamental(self) -> float | None:
        """Fundamental frequency (Hz) of a periodic excitation, if recorded."""
        exc = self.provenance.get("excitation", {})
        if exc.get("kind") == "harmonic":
            return float(exc["frequency"])
        if "fundamental" in self.provenance:
            return float(self.provenance["fundamental"])
        return None

    def true_params(self, model=None):
        """The truth as :class:`~bayes_bw.models.Parameters`, or None."""
        if not self.truth:
            return None
        m = get_model(model if model is not None else self.truth["model"])
        if m.name != self.truth["model"]:
            return None
        return m.params(self.truth["params"])

    def excitation(self, method: str = "auto", **options) -> Excitation:
        """The input model for this record (see :func:`bayes_bw.excitation.measured`).

        Parameters
        ----------
        method : {"auto", "fourier", "savgol", "spline"}
            ``"auto"`` (default): a Fourier series at the fundamental when the
            record is periodic -- the fundamental taken from the sidecar, or
            detected from x when the record passes :func:`periodicity_check`
            -- otherwise a cubic smoothing spline with its smoothing chosen by
            generalised cross-validation (measured on 20 s records at 200 Hz of
            the default sweep and rail profile: velocity error 6 % rms at 2 %
            noise, 8-11 % at 5 %, as good as the best Savitzky--Golay window,
            which changes with the noise level). The number of harmonics of a
            Fourier series is chosen by the BIC unless ``harmonics`` is given.
            A measured ``xdot`` (and ``xddot``) column is used as is in every
            case.
        **options
            Passed to :func:`~bayes_bw.excitation.measured` (``harmonics``,
            ``window``, ``polyorder``, ``fundamental``, ...).
        """
        if method not in ("auto", "fourier", "savgol", "spline"):
            raise ValueError(f"method must be 'auto', 'fourier', 'savgol' or 'spline', got {method!r}")
        if method == "auto":
            if "fundamental" in options and options["fundamental"] not in (None, "detect"):
                method = "fourier"
            elif self.fundamental is not None:
                method = "fourier"
                options["fundamental"] = self.fundamental
            else:
                h = options.get("harmonics", "bic")
                f0, r2 = periodicity_check(self.t, self.x, harmonics=5 if isinstance(h, str) else h)
                if f0 is not None:
                    method = "fourier"
                    options["fundamental"] = f0
                else:
                    method = "spline"
                    options.pop("fundamental", None)
                    options.pop("harmonics", None)
        if method == "fourier" and options.get("fundamental") is None:
            options["fundamental"] = self.fundamental if self.fundamental is not None else "detect"
        return measured(self.t, self.x, self.xdot, self.xddot, method=method, **options)

    def columns(self) -> dict[str, np.ndarray]:
        cols = {"t": self.t, "x": self.x, "z": self.z}
        for col in OPTIONAL_COLUMNS:
            val = getattr(self, col)
            if val is not None:
                cols[col] = val
        return cols

    def sidecar(self) -> dict[str, Any]:
        return {
            "format": "bayes_bw dataset",
            "version": SIDECAR_VERSION,
            "name": self.name,
            "n_samples": self.n_samples,
            "units": self.units,
            "k": self.k,
            "k_n": self.k_n,
            "truth": self.truth,
            "provenance": self.provenance,
        }

    def to_csv(self, path) -> Path:
        """Write ``path`` (CSV) and ``path`` with suffix ``.json`` (sidecar), atomically."""
        return write_csv(self, path)

    @classmethod
    def from_csv(cls, path, *, k: float | None = None, k_n: float | None = None) -> Dataset:
        data = read_csv(path, k=k, k_n=k_n)
        if isinstance(data, ForceRecord):
            raise ValueError(f"{Path(path).name}: a force-input record (columns t, u, y), not a t, x, z dataset; "
                             f"read it with bayes_bw.read_csv")
        return data

    def __repr__(self) -> str:
        extra = [c for c in OPTIONAL_COLUMNS if getattr(self, c) is not None]
        return (f"Dataset(name={self.name!r}, n_samples={self.n_samples}, fs={1 / self.dt:.6g} Hz"
                + (f", columns +{extra}" if extra else "") + (", truth" if self.truth else "") + ")")


#: A record counts as periodic when a Fourier series at the detected
#: fundamental explains at least this fraction of the variance of x. Eq. 15
#: noise at eps leaves about eps^2 of it unexplained (1 % at eps = 10 %), so the
#: threshold accepts harmonic records up to eps of about 20 % and rejects
#: sweeps and random profiles (their best single-fundamental fit explains far
#: less).
PERIODIC_R2 = 0.95
#: ... and covers at least this many periods.
PERIODIC_MIN_CYCLES = 2.0


def periodicity_check(t, x, harmonics: int = 5) -> tuple[float | None, float]:
    """Decide whether ``x`` is periodic; return ``(fundamental or None, R^2)``.

    The fundamental is found by :func:`~bayes_bw.excitation.detect_fundamental`;
    ``R^2`` is the fraction of the variance of ``x`` explained by a Fourier
    series of ``harmonics`` harmonics at it. The record is periodic when
    ``R^2 >= PERIODIC_R2`` and it spans at least ``PERIODIC_MIN_CYCLES`` periods.
    """
    t = as_time(t)
    x = as_1d("x", x, length=t.size)
    try:
        f0 = detect_fundamental(t, x)
    except ValueError:
        return None, 0.0
    series = fourier_fit(t, x, f0, harmonics=min(harmonics, (t.size - 1) // 2))
    resid = x - series(t, 0)
    sst = float(np.sum((x - x.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / sst if sst > 0 else 0.0
    cycles = f0 * (t[-1] - t[0] + (t[1] - t[0]))
    if r2 >= PERIODIC_R2 and cycles >= PERIODIC_MIN_CYCLES:
        return f0, r2
    return None, r2


def relative_error_Ez(z_measured, z_predicted) -> float:
    """The error measure of Eq. 16, ``E_z = ||z - z_hat|| / ||z||``.

    Parameters
    ----------
    z_measured, z_predicted : array_like, shape (N,)
        Measured and predicted restoring force.

    Returns
    -------
    float
        A fraction (multiply by 100 for the paper's percentages).
    """
    zm = as_1d("z_measured", z_measured)
    zp = as_1d("z_predicted", z_predicted, length=zm.size)
    den = float(np.sum(zm * zm))
    if den == 0:
        raise ValueError("z_measured is all zero; E_z (Eq. 16) is undefined")
    return math.sqrt(float(np.sum((zm - zp) ** 2)) / den)


def synthetic(model, params, excitation: Excitation, noise: float = 0.0, seed: int | None = 0, *,
              noise_on: str = "both", z0: float = 0.0, name: str = "") -> Dataset:
    """Simulate a record and add the multiplicative noise of Eq. 15.

    ``x~_k = x_k + eps |x_k| n1_k`` and ``z~_k = z_k + eps |z_k| n2_k`` with
    independent standard normal ``n1, n2``.

    Parameters
    ----------
    model : HysteresisModel or str
    params : Parameters or mapping
    excitation : Excitation
        The noise-free input.
    noise : float
        ``eps`` (e.g. 0.05 for the paper's 5 %), >= 0.
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    noise_on : {"both", "z", "x", "none"}
        Which signals carry Eq. 15 noise (the paper: both).
    z0 : float
        Initial Bouc--Wen state.

    Returns
    -------
    Dataset
        With ``x_true``, ``z_true`` and ``truth`` filled in.

    Examples
    --------
    >>> from bayes_bw import GeneralizedBoucWen, harmonic, synthetic
    >>> model = GeneralizedBoucWen()
    >>> theta = dict(c=0.05, m=0.6, alpha=1.0, beta=0.8, gamma=0.2, n=3.0)
    >>> data = synthetic(model, theta, harmonic(1.0, 3.0), noise=0.05, seed=1)
    >>> data.n_samples
    667
    """
    model = get_model(model)
    p = model.params(params)
    eps = as_float("noise", noise, nonnegative=True)
    if noise_on not in ("both", "z", "x", "none"):
        raise ValueError(f"noise_on must be 'both', 'z', 'x' or 'none', got {noise_on!r}")
    if not isinstance(excitation, Excitation):
        raise TypeError(f"excitation must be an Excitation, got {type(excitation).__name__}")
    sim = model.simulate(p, excitation, z0=z0)
    if not sim.finite:
        raise ValueError(f"the simulation with {p} blows up (non-finite z); choose other parameters")
    rng = np.random.default_rng(seed)
    n1 = rng.standard_normal(excitation.n_samples)
    n2 = rng.standard_normal(excitation.n_samples)
    x = excitation.x.copy()
    z = sim.z.copy()
    if noise_on in ("both", "x"):
        x = x + eps * np.abs(x) * n1
    if noise_on in ("both", "z"):
        z = z + eps * np.abs(z) * n2
    from . import __version__

    provenance = {
        "generator": "bayes_bw.synthetic",
        "bayes_bw_version": __version__,
        "excitation": dict(excitation.info),
        "seed": seed,
        "noise_model": "Eq. 15: x~ = x + eps|x|n1, z~ = z + eps|z|n2",
        "noise_on": noise_on,
        "z0": z0,
    }
    if excitation.fundamental is not None:
        provenance["fundamental"] = excitation.fundamental
    return Dataset(
        t=excitation.t.copy(), x=x, z=z, x_true=excitation.x.copy(), z_true=sim.z.copy(),
        units={"t": "s", "x": "length", "z": "length"},
        truth={"model": model.name, "params": p.to_dict(), "eps": eps},
        provenance=provenance, name=name,
    )


# --------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------
_atomic_write_text = write_text_atomic


def sidecar_path(path) -> Path:
    return Path(path).with_suffix(".json")


def write_csv(data: Dataset, path) -> Path:
    """Write a dataset to ``path`` (CSV) and its sidecar ``path.json``, atomically.

    Values are written with 17 significant digits, so a round trip is exact.
    """
    path = Path(path)
    if path.suffix.lower() != ".csv":
        raise ValueError(f"path must end in .csv, got {str(path)!r}")
    cols = data.columns()
    names = list(cols)
    arr = np.column_stack([cols[c] for c in names])
    lines = [",".join(names)]
    lines += [",".join(repr(float(v)) for v in row) for row in arr]
    _atomic_write_text(path, "\n".join(lines) + "\n")
    _atomic_write_text(sidecar_path(path), json.dumps(data.sidecar(), indent=2) + "\n")
    return path


def read_csv(path, *, k: float | None = None, k_n: float | None = None) -> Dataset | ForceRecord:
    """Read a dataset from a CSV file (and its JSON sidecar, if present).

    Parameters
    ----------
    path : str or Path
        CSV with a header line; columns ``t, x, z`` (or ``t, x, f`` together
        with ``k`` and ``k_n``, from which z follows by Eq. 1), optional
        ``xdot, xddot, f, x_true, z_true``. Lines starting with ``#`` are
        comments. A file with columns ``t, u, y`` (optionally ``ydot,
        yddot``) and no ``x`` is a force-input record: it is read by
        :func:`bayes_bw.force_record.read_force_csv` and returned as a
        :class:`~bayes_bw.force_record.ForceRecord`.
    k, k_n : float, optional
        Eq. 1 constants; override the sidecar's.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        For a missing or unknown column, a non-numeric or non-finite value
        (the message gives its line number) or bad sampling.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {str(path)!r}")
    meta: dict[str, Any] = {}
    side = sidecar_path(path)
    if side.is_file():
        try:
            meta = json.loads(side.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"sidecar {str(side)!r} is not valid JSON: {exc}") from None
    header = None
    rows: list[list[float]] = []
    lines: list[int] = []
    bad: list[str] = []
    with open(path, newline="") as fh:
        for lineno, rec in enumerate(csv.reader(fh), start=1):
            if not rec or not "".join(rec).strip() or rec[0].lstrip().startswith("#"):
                continue
            if header is None:
                header = [h.strip().lower() for h in rec]
                if is_force_header(header):  # a force-input record: t, u, y
                    return read_force_csv(path)
                allowed = set(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
                unknown = [h for h in header if h not in allowed]
                if unknown:
                    raise ValueError(
                        f"{path.name}: unknown column {unknown[0]!r}; expected columns "
                        f"t, x, z and optionally {', '.join(OPTIONAL_COLUMNS)}"
                    )
                dup = {h for h in header if header.count(h) > 1}
                if dup:
                    raise ValueError(f"{path.name}: column {sorted(dup)[0]!r} appears twice")
                continue
            if len(rec) != len(header):
                raise ValueError(f"{path.name}: line {lineno} has {len(rec)} fields, header has {len(header)}")
            try:
                # an empty field is a missing value (pandas writes NaN so): reported with NaN and inf
                vals = [float(v) if v.strip() else math.nan for v in rec]
            except ValueError:
                raise ValueError(f"{path.name}: line {lineno} has a non-numeric value: {','.join(rec)!r}") from None
            if not all(math.isfinite(v) for v in vals):
                bad.append(str(lineno))
            rows.append(vals)
            lines.append(lineno)
    if header is None:
        raise ValueError(f"{path.name}: file is empty (expected a header line t,x,z)")
    if bad:
        shown = ", ".join(bad[:10]) + (", ..." if len(bad) > 10 else "")
        raise ValueError(f"{path.name}: {len(bad)} row(s) with empty, NaN or inf values at line(s) {shown}")
    if not rows:
        raise ValueError(f"{path.name}: no data rows after the header")
    arr = np.array(rows, dtype=float)
    cols = {h: arr[:, i] for i, h in enumerate(header)}
    k = meta.get("k") if k is None else k
    k_n = meta.get("k_n") if k_n is None else k_n
    for req in ("t", "x"):
        if req not in cols:
            raise ValueError(f"{path.name}: missing column {req!r}; expected columns t, x, z")
    if "z" not in cols:
        if "f" in cols and k is not None and k_n is not None:
            cols["z"] = z_from_force(cols["f"], cols["x"], k, k_n)
        else:
            raise ValueError(
                f"{path.name}: missing column 'z'; give z, or f together with k and k_n (Eq. 1)"
            )
    return Dataset(
        t=cols["t"], x=cols["x"], z=cols["z"],
        **{c: cols.get(c) for c in OPTIONAL_COLUMNS},
        k=k, k_n=k_n, units=meta.get("units", {}), truth=meta.get("truth"),
        provenance=meta.get("provenance", {}), name=meta.get("name") or path.stem,
    )


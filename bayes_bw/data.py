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
import io
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._io import dumps_json, write_text_atomic
from ._validation import as_1d, as_float, as_time, check_magnitude
from .exceptions import DataFileError
from .excitation import Excitation
from .force_record import ForceRecord, is_force_header, read_force_csv
from .input_model import PERIODIC_MIN_CYCLES, PERIODIC_R2, input_model, periodicity_check  # noqa: F401 (re-exported)
from .models import MODELS, OSCILLATORS, get_model, get_oscillator, z_from_force

__all__ = ["Dataset", "DataFileError", "synthetic", "read_csv", "write_csv", "relative_error_Ez"]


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
        self.x = check_magnitude("x", as_1d("x", self.x, length=n))
        self.z = check_magnitude("z", as_1d("z", self.z, length=n))
        for col in OPTIONAL_COLUMNS:
            val = getattr(self, col)
            if val is not None:
                setattr(self, col, check_magnitude(col, as_1d(col, val, length=n)))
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
        exc = self.provenance.get("excitation") or {}
        if isinstance(exc, dict) and exc.get("kind") == "harmonic":
            if "frequency" not in exc:
                raise ValueError("provenance['excitation'] is harmonic but has no 'frequency' (Hz)")
            return as_float("provenance['excitation']['frequency']", exc["frequency"], positive=True)
        if self.provenance.get("fundamental") is not None:
            return as_float("provenance['fundamental']", self.provenance["fundamental"], positive=True)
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
        """The input model for this record: :func:`bayes_bw.input_model.input_model`.

        Parameters
        ----------
        method : {"auto", "fourier", "savgol", "spline"}
            ``"auto"`` (default): a Fourier series at the fundamental when the
            record is periodic (harmonics chosen by the BIC unless
            ``harmonics`` is given), a cubic smoothing spline otherwise; a
            measured ``xdot`` (and ``xddot``) column is used as is. See
            :func:`~bayes_bw.input_model.input_model`.
        **options
            Passed to :func:`~bayes_bw.excitation.measured` (``harmonics``,
            ``window``, ``polyorder``, ``fundamental``, ...).
        """
        return input_model(self, method, **options)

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
            raise DataFileError(f"{Path(path).name}: a force-input record (columns t, u, y), not a t, x, z dataset; "
                                f"read it with bayes_bw.read_csv")
        return data

    def __repr__(self) -> str:
        extra = [c for c in OPTIONAL_COLUMNS if getattr(self, c) is not None]
        return (f"Dataset(name={self.name!r}, n_samples={self.n_samples}, fs={1 / self.dt:.6g} Hz"
                + (f", columns +{extra}" if extra else "") + (", truth" if self.truth else "") + ")")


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
    from ._version import __version__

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
        units={"t": "s"},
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
    _atomic_write_text(sidecar_path(path), dumps_json(data.sidecar(), indent=2) + "\n")
    return path


#: A number in a CSV field: ASCII decimal or scientific notation (no ``_``
#: separators, no non-ASCII digits, which :func:`float` would accept), or
#: ``inf``/``nan`` (reported as non-finite rows).
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:inf|infinity|nan)", re.ASCII | re.IGNORECASE)


def _parse_field(text: str) -> float:
    text = text.strip()
    if not text:  # an empty field is a missing value (pandas writes NaN so): reported with NaN and inf
        return math.nan
    if _NUMBER.fullmatch(text) is None:
        raise ValueError(text)
    return float(text)


def _finite_number(value) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value))


def _check_sidecar(meta, side: Path) -> dict[str, Any]:
    """Check the types of the sidecar keys read_csv uses; raise DataFileError naming file and key."""
    where = f"sidecar {str(side)!r}"
    if not isinstance(meta, dict):
        raise DataFileError(f"{where}: expected a JSON object at the top level, got {type(meta).__name__}")
    for key in ("units", "provenance"):
        if key in meta and meta[key] is not None and not isinstance(meta[key], dict):
            raise DataFileError(f"{where}: key {key!r} must be an object, got {type(meta[key]).__name__}")
    units = meta.get("units") or {}
    for col, unit in units.items():
        if not isinstance(unit, str):
            raise DataFileError(f"{where}: key 'units.{col}' must be a string, got {type(unit).__name__}")
    for key in ("k", "k_n"):
        if meta.get(key) is not None and not _finite_number(meta[key]):
            raise DataFileError(f"{where}: key {key!r} must be a finite number or null, got {meta[key]!r:.60}")
    if meta.get("name") is not None and not isinstance(meta["name"], str):
        raise DataFileError(f"{where}: key 'name' must be a string, got {type(meta['name']).__name__}")
    prov = meta.get("provenance") or {}
    if "excitation" in prov:
        exc = prov["excitation"]
        if not isinstance(exc, dict):
            raise DataFileError(f"{where}: key 'provenance.excitation' must be an object, got {type(exc).__name__}")
        if exc.get("kind") == "harmonic":
            f = exc.get("frequency")
            if f is None:
                raise DataFileError(f"{where}: key 'provenance.excitation' is harmonic but has no 'frequency' (Hz)")
            if not _finite_number(f) or f <= 0:
                raise DataFileError(f"{where}: key 'provenance.excitation.frequency' must be a number > 0 (Hz), "
                                    f"got {f!r:.60}")
    if "fundamental" in prov and prov["fundamental"] is not None:
        f = prov["fundamental"]
        if not _finite_number(f) or f <= 0:
            raise DataFileError(f"{where}: key 'provenance.fundamental' must be a number > 0 (Hz), got {f!r:.60}")
    truth = meta.get("truth")
    if truth is not None:
        if not isinstance(truth, dict):
            raise DataFileError(f"{where}: key 'truth' must be an object or null, got {type(truth).__name__}")
        if truth:
            name = truth.get("model")
            try:
                model = get_oscillator(name) if isinstance(name, str) and name in OSCILLATORS else get_model(name)
            except (TypeError, ValueError):
                names = ", ".join(sorted(MODELS) + sorted(OSCILLATORS))
                raise DataFileError(f"{where}: key 'truth.model' must name a model ({names}), "
                                    f"got {name!r:.60}") from None
            params = truth.get("params")
            if not isinstance(params, dict):
                raise DataFileError(f"{where}: key 'truth.params' must be an object of the {model.name} model's "
                                    f"parameters ({', '.join(model.param_names)})")
            missing = [n for n in model.param_names if n not in params]
            if missing:
                raise DataFileError(f"{where}: key 'truth.params' lacks {', '.join(map(repr, missing))} "
                                    f"(the {model.name} model has {', '.join(model.param_names)})")
            for n in model.param_names:
                if not _finite_number(params[n]):
                    raise DataFileError(f"{where}: key 'truth.params.{n}' must be a finite number, "
                                        f"got {params[n]!r:.60}")
            eps = truth.get("eps")
            if eps is not None and (not _finite_number(eps) or eps < 0):
                raise DataFileError(f"{where}: key 'truth.eps' must be a number >= 0 or null, got {eps!r:.60}")
    return meta


#: Largest phase drift (in periods) over the record allowed between a Fourier
#: series at the sidecar's fundamental and one at the fundamental detected
#: from x: ``|f_detected - h f_sidecar| * duration`` for the nearest harmonic
#: number ``h >= 1``. detect_fundamental is accurate to a small fraction of
#: ``1 / duration``; a 1 % error at 3 Hz over 10 cycles already drifts 0.1.
FUNDAMENTAL_DRIFT = 0.05


def _check_fundamental(data: Dataset, side: Path) -> None:
    """Raise DataFileError when the sidecar's fundamental does not fit x (periodic records only)."""
    f_side = data.fundamental
    if f_side is None:
        return
    f0, _ = periodicity_check(data.t, data.x)
    if f0 is None:  # x is not periodic enough to tell
        return
    key = ("provenance.excitation.frequency" if data.provenance.get("excitation", {}).get("kind") == "harmonic"
           else "provenance.fundamental")
    h = round(f0 / f_side)
    duration = data.t[-1] - data.t[0] + data.dt
    drift = abs(f0 - max(h, 1) * f_side) * duration
    if h < 1 or drift > FUNDAMENTAL_DRIFT:
        raise DataFileError(
            f"sidecar {str(side)!r}: key {key!r} = {f_side:.6g} Hz disagrees with the fundamental detected "
            f"in x, {f0:.6g} Hz ({abs(f_side / f0 - 1):.1%} off; a Fourier input model at it would drift "
            f"{abs(f0 - f_side) * duration:.2f} periods over the record); correct the key or remove it"
        )


def _read_sidecar(side: Path) -> dict[str, Any]:
    """The JSON sidecar's keys (checked), or ``{}`` when there is none."""
    if not side.is_file():
        return {}
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DataFileError(f"sidecar {str(side)!r} is not valid JSON: {exc}") from None
    except UnicodeDecodeError as exc:
        raise DataFileError(f"sidecar {str(side)!r} is not UTF-8 text (byte {exc.start})") from None
    except RecursionError:
        raise DataFileError(f"sidecar {str(side)!r} is nested too deeply") from None
    return _check_sidecar(meta, side)


def _csv_text(path: Path) -> str:
    """The CSV file as text: UTF-8 (a byte-order mark skipped), no NUL bytes; errors name the line."""
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise DataFileError(f"{path.name}: line {line} is not UTF-8 text (byte 0x{raw[exc.start]:02x}); "
                            "save the file as UTF-8 CSV") from None
    if "\0" in text:
        line = text.count("\n", 0, text.index("\0")) + 1
        raise DataFileError(f"{path.name}: line {line} contains a NUL byte; is this a binary file?")
    return text


def _check_header(header: list[str], path: Path) -> None:
    allowed = set(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
    unknown = [h for h in header if h not in allowed]
    if unknown:
        raise DataFileError(
            f"{path.name}: unknown column {unknown[0]!r:.60}; expected columns "
            f"t, x, z and optionally {', '.join(OPTIONAL_COLUMNS)}"
        )
    dup = {h for h in header if header.count(h) > 1}
    if dup:
        raise DataFileError(f"{path.name}: column {sorted(dup)[0]!r} appears twice")


def read_csv(path, *, k: float | None = None, k_n: float | None = None) -> Dataset | ForceRecord:
    """Read a dataset from a CSV file (and its JSON sidecar, if present).

    Parameters
    ----------
    path : str or Path
        CSV (UTF-8, a byte-order mark is skipped) with a header line; columns
        ``t, x, z`` (or ``t, x, f`` together with ``k`` and ``k_n``, from
        which z follows by Eq. 1), optional ``xdot, xddot, f, x_true,
        z_true``. Lines starting with ``#`` are comments. Values are ASCII
        decimal or scientific numbers (``1_0`` and non-ASCII digits are
        refused). A file with columns ``t, u, y`` (optionally ``ydot,
        yddot``) and no ``x`` is a force-input record: it is read by
        :func:`bayes_bw.force_record.read_force_csv` and returned as a
        :class:`~bayes_bw.force_record.ForceRecord`.
    k, k_n : float, optional
        Eq. 1 constants; override the sidecar's.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    IsADirectoryError
        If ``path`` is a directory.
    DataFileError
        (a ``ValueError``) For a file that is not UTF-8 text, a missing or
        unknown column, a non-numeric or non-finite value (the message gives
        its line number), bad sampling, or a sidecar that is not a JSON
        object of the expected keys (the message names the key), or whose
        fundamental frequency disagrees with x.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"data file {str(path)!r} is a directory; give a CSV file with columns t, x, z")
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {str(path)!r}")
    side = sidecar_path(path)
    meta = _read_sidecar(side)
    text = _csv_text(path)
    header = None
    rows: list[list[float]] = []
    bad: list[str] = []
    reader = csv.reader(io.StringIO(text, newline=""))
    while True:
        try:
            rec = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            raise DataFileError(f"{path.name}: line {reader.line_num}: {exc}") from None
        lineno = reader.line_num
        if not rec or not "".join(rec).strip() or rec[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [h.strip().lower() for h in rec]
            if is_force_header(header):  # a force-input record: t, u, y
                return read_force_csv(path)
            _check_header(header, path)
            continue
        if len(rec) != len(header):
            raise DataFileError(f"{path.name}: line {lineno} has {len(rec)} fields, header has {len(header)}")
        try:
            vals = [_parse_field(v) for v in rec]
        except ValueError as exc:
            row = ",".join(rec)
            row = repr(row) if len(row) <= 60 else repr(row[:57]) + "..."
            raise DataFileError(f"{path.name}: line {lineno} has a non-numeric value: {row} (field "
                                f"{str(exc)[:40]!r}; expected decimal numbers such as 0.25 or -1.5e-3)") from None
        if not all(math.isfinite(v) for v in vals):
            bad.append(str(lineno))
        rows.append(vals)
    if header is None:
        raise DataFileError(f"{path.name}: file is empty (expected a header line t,x,z)")
    if bad:
        shown = ", ".join(bad[:10]) + (", ..." if len(bad) > 10 else "")
        raise DataFileError(f"{path.name}: {len(bad)} row(s) with empty, NaN or inf values at line(s) {shown}")
    if not rows:
        raise DataFileError(f"{path.name}: no data rows after the header")
    arr = np.array(rows, dtype=float)
    cols = {h: arr[:, i] for i, h in enumerate(header)}
    k = meta.get("k") if k is None else k
    k_n = meta.get("k_n") if k_n is None else k_n
    for req in ("t", "x"):
        if req not in cols:
            raise DataFileError(f"{path.name}: missing column {req!r}; expected columns t, x, z")
    try:
        if "z" not in cols:
            if "f" in cols and k is not None and k_n is not None:
                cols["z"] = z_from_force(cols["f"], cols["x"], k, k_n)
            else:
                raise DataFileError(
                    f"{path.name}: missing column 'z'; give z, or f together with k and k_n (Eq. 1)"
                )
        data = Dataset(
            t=cols["t"], x=cols["x"], z=cols["z"],
            **{c: cols.get(c) for c in OPTIONAL_COLUMNS},
            k=k, k_n=k_n, units=meta.get("units") or {}, truth=meta.get("truth"),
            provenance=meta.get("provenance") or {}, name=meta.get("name") or path.stem,
        )
    except DataFileError:
        raise
    except (TypeError, ValueError) as exc:
        raise DataFileError(f"{path.name}: {exc}") from None
    _check_fundamental(data, side)
    return data

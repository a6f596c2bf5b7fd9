"""Input checks shared by the public functions.

Public functions validate at the boundary and raise ``ValueError`` or
``TypeError`` with a message naming the argument, the bad value and what was
expected; the compiled kernels trust their inputs.
"""

from __future__ import annotations

import numbers

import numpy as np

#: Smallest number of samples accepted for a time series.
MIN_SAMPLES = 8


def _preview(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def as_float(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Return ``value`` as a finite float, or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be a real number, got {_preview(value)}") from None
        if arr.ndim != 0:
            raise TypeError(f"{name} must be a real number, got an array of shape {arr.shape}")
        value = float(arr)
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonnegative and value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


#: Seeds are integers in [0, MAX_SEED): numpy's legacy seed range, stored
#: exactly in netCDF/HDF5 integer attributes and read exactly by every JSON
#: reader (JavaScript's numbers are exact only below 2**53).
MAX_SEED = 2**32


def as_int(name: str, value, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """Return ``value`` as an int (no silent truncation of floats), optionally bounded."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, numbers.Real) and float(value).is_integer():
            value = int(value)
        else:
            raise TypeError(f"{name} must be an integer, got {_preview(value)}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return value


def as_1d(name: str, values, *, length: int | None = None, min_length: int = 1) -> np.ndarray:
    """Return a finite 1-d float array, or raise naming ``name``.

    Non-finite entries are reported with their (0-based) indices.
    """
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a 1-d array of numbers, got {_preview(values)}") from None
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-d, got an array of shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have length {length} (same as t), got {arr.shape[0]}")
    if arr.shape[0] < min_length:
        raise ValueError(f"{name} must have at least {min_length} samples, got {arr.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        shown = ", ".join(str(i) for i in bad[:5]) + (", ..." if bad.size > 5 else "")
        raise ValueError(f"{name} has {bad.size} non-finite value(s) at index {shown}")
    return arr


def as_time(t) -> np.ndarray:
    """Check a sample-time vector: finite, strictly increasing, evenly spaced."""
    t = as_1d("t", t, min_length=MIN_SAMPLES)
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise ValueError(
            f"t must be strictly increasing; t[{i + 1}] = {float(t[i + 1])!r} follows t[{i}] = {float(t[i])!r}"
        )
    step = (t[-1] - t[0]) / (t.size - 1)
    dev = np.max(np.abs(dt - step)) / step
    if dev > 1e-6:
        i = int(np.argmax(np.abs(dt - step)))
        raise ValueError(
            f"t must be evenly sampled; step t[{i + 1}] - t[{i}] = {float(dt[i])!r} differs from the "
            f"mean step {float(step)!r} by {dev:.2%}"
        )
    return t


#: Largest and smallest usable magnitude (largest |value|) of a measured
#: signal. Sums of N squares of values up to 1e150 stay finite for N < 1e8
#: (1e8 * 1e300 < 1.8e308), and squares of values down to 1e-150 stay above
#: the smallest normal double (2.2e-308), so norms such as E_z (Eq. 16) and
#: the Eq. 15 variances are computed without overflow or underflow.
MAX_MAGNITUDE = 1e150
MIN_MAGNITUDE = 1e-150


def check_magnitude(name: str, arr: np.ndarray) -> np.ndarray:
    """Raise ValueError when the largest |value| of a non-zero ``arr`` is outside the usable range."""
    peak = float(np.max(np.abs(arr))) if arr.size else 0.0
    if peak > MAX_MAGNITUDE:
        raise ValueError(f"{name} reaches |{name}| = {peak:.3g}, above the largest usable magnitude "
                         f"({MAX_MAGNITUDE:g}); rescale the record (e.g. other units)")
    if 0 < peak < MIN_MAGNITUDE:
        raise ValueError(f"{name} is below the smallest usable magnitude (largest |{name}| = {peak:.3g} < "
                         f"{MIN_MAGNITUDE:g}); rescale the record (e.g. other units)")
    return arr

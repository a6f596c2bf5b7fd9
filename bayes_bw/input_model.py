"""The input model of a record: x, xdot and xddot at and between its samples.

This module owns the choice the estimator, the likelihood and the sampler all
condition on: a Fourier series at the fundamental for a periodic record (the
fundamental from the sidecar, given, or detected by :func:`periodicity_check`),
its number of harmonics chosen by the BIC; a cubic smoothing spline otherwise;
a measured ``xdot`` (and ``xddot``) column used as is in every case. The
differentiators themselves live in :func:`bayes_bw.excitation.measured`.
:meth:`bayes_bw.Dataset.excitation` and :func:`bayes_bw.estimate.input_model`
are this function.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ._validation import as_1d, as_time
from .excitation import Excitation, detect_fundamental, fourier_fit, measured

if TYPE_CHECKING:  # the records it reads; data itself builds on this module
    from .data import Dataset

__all__ = ["input_model", "rebuild_input_model", "relative_input_noise", "INPUT_NOISE_FLOOR", "periodicity_check",
           "PERIODIC_R2", "PERIODIC_MIN_CYCLES", "METHODS"]

#: The values of ``method`` of :func:`input_model`.
METHODS = ("auto", "fourier", "savgol", "spline")

#: A record counts as periodic when a Fourier series at the detected
#: fundamental explains at least this fraction of the variance of x. Eq. 15
#: noise at eps leaves about eps^2 of it unexplained (1 % at eps = 10 %), so the
#: threshold accepts harmonic records up to eps of about 20 % and rejects
#: sweeps and random profiles (their best single-fundamental fit explains far
#: less).
PERIODIC_R2 = 0.95
#: ... and covers at least this many periods.
PERIODIC_MIN_CYCLES = 2.0


def input_model(data: Dataset, method: str = "auto", **options) -> Excitation:
    """The input model for a record (see :func:`bayes_bw.excitation.measured`).

    Parameters
    ----------
    data : Dataset
        The record; its ``t``, ``x`` and, when present, ``xdot`` and ``xddot``
        columns are used, and the fundamental of its sidecar.
    method : {"auto", "fourier", "savgol", "spline"}
        ``"auto"`` (default): a Fourier series at the fundamental when the
        record is periodic -- the fundamental taken from the sidecar, or
        detected from x when the record passes :func:`periodicity_check`
        -- otherwise a cubic smoothing spline with its smoothing chosen by
        generalised cross-validation (measured on 20 s records at 200 Hz of
        the default sweep and rail profile: velocity error 6 % rms at 2 %
        noise, 8-11 % at 5 %, as good as the best Savitzky--Golay window,
        which changes with the noise level). The number of harmonics of a
        Fourier series is chosen by the BIC
        (:func:`~bayes_bw.excitation.select_harmonics`) unless ``harmonics``
        is given. A measured ``xdot`` (and ``xddot``) column is used as is in
        every case.
    **options
        Passed to :func:`~bayes_bw.excitation.measured` (``harmonics``,
        ``window``, ``polyorder``, ``fundamental``, ...).

    Returns
    -------
    Excitation
        Its ``info`` records the method and its settings.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
    >>> from bayes_bw.input_model import input_model
    >>> data = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=1)
    >>> exc = input_model(data)
    >>> exc.info["method"], exc.info["harmonics"]
    ('fourier', 1)
    """
    if method not in METHODS:
        raise ValueError(f"method must be 'auto', 'fourier', 'savgol' or 'spline', got {method!r}")
    if method == "auto":
        method = _auto_method(data, options)
    if method == "fourier" and options.get("fundamental") is None:
        options["fundamental"] = data.fundamental if data.fundamental is not None else "detect"
    return measured(data.t, data.x, data.xdot, data.xddot, method=method, **options)


def _auto_method(data: Dataset, options: dict) -> str:
    """``"fourier"`` for a periodic record, ``"spline"`` otherwise; sets ``options`` to match (in place)."""
    if "fundamental" in options and options["fundamental"] not in (None, "detect"):
        return "fourier"
    if data.fundamental is not None:
        options["fundamental"] = data.fundamental
        return "fourier"
    h = options.get("harmonics", "bic")
    f0, _ = periodicity_check(data.t, data.x, harmonics=5 if isinstance(h, str) else h)
    if f0 is not None:
        options["fundamental"] = f0
        return "fourier"
    options.pop("fundamental", None)
    options.pop("harmonics", None)
    return "spline"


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


def rebuild_input_model(data: Dataset, info: dict) -> Excitation:
    """The input model a run conditioned on, rebuilt from its recorded ``info`` and the record.

    A run directory stores the input model's description (``Excitation.info``:
    method, harmonics, fundamental, window, ...), not the model itself; this is
    the inverse of that description, so that the report and anything else reading
    a run rebuild the model the same way :func:`input_model` built it.

    Parameters
    ----------
    data : Dataset
        The record the run was fitted to.
    info : dict
        The run's ``input_model`` attribute (untrusted: read from a file).

    Raises
    ------
    ValueError
        When the description is not of a measured input model, names a velocity
        column the record does not hold, or its options are rejected.
    """
    if not isinstance(info, dict) or info.get("kind") != "measured":
        kind = info.get("kind") if isinstance(info, dict) else None
        raise ValueError(f"input model of kind {kind!r} cannot be rebuilt from the run directory")
    if info.get("xdot") == "measured" and data.xdot is None:
        raise ValueError("the run used a measured velocity column that the run directory does not hold")
    opts: dict = {"method": info.get("method", "savgol")}
    for key in ("window", "polyorder", "harmonics", "smoothing"):
        if info.get(key) is not None:
            opts[key] = info[key]
    if opts["method"] == "fourier":
        opts["fundamental"] = info.get("fundamental")
    try:
        exc = measured(data.t, data.x, data.xdot if info.get("xdot") else None,
                       data.xddot if info.get("xddot") else None, **opts)
    except (TypeError, ValueError) as err:
        raise ValueError(f"the input model could not be rebuilt ({err})") from None
    exc.info.update({k: v for k, v in info.items() if k not in exc.info})
    return exc


#: Eq. 15 level of the noise on x (:func:`relative_input_noise`) below which x counts as noise-free:
#: the fourth differences of a noise-free record sampled at 20+ points per cycle leak at most
#: ~0.1-0.5 % of the signal.
INPUT_NOISE_FLOOR = 0.005


def relative_input_noise(x, smooth) -> float:
    """Eq. 15 level of the noise on ``x`` from its fourth differences, whatever the input model.

    For independent noise ``e_k`` the fourth difference has variance
    ``70 var(e)``, while that of a signal sampled well above its frequencies
    is ``(omega dt)^4`` times its own (1 % of it at 10 Hz and 200 Hz). The
    residuals of a smoother would understate the noise by the share the
    smoother absorbs (measured: 0.0078 for 0.01 with a smoothing spline).
    """
    d4 = np.diff(np.asarray(x, dtype=float), 4)
    w = np.asarray(smooth, dtype=float)[2:-2] ** 2
    den = 70.0 * float(np.sum(w))
    return math.sqrt(float(np.sum(d4**2)) / den) if den > 0 else 0.0

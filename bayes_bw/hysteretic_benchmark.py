"""The Noël--Schoukens hysteretic benchmark: its records, made and loaded.

The benchmark (Noël and Schoukens, *Hysteretic benchmark with a dynamic
nonlinearity*, Workshop on Nonlinear System Identification Benchmarks, 2016)
is the Bouc--Wen oscillator ``oscillator-bw`` with

    mass = 2 kg, damping = 10 N s/m, stiffness = 5e4 N/m,
    alpha = 5e4 N/m, beta = 800 m^-1, gamma = -1100 m^-1, n = 1

(the benchmark's ``beta = 1e3, gamma = 0.8, delta = -1.1, nu = 1`` in Eq. 2
notation: ``beta = 1e3 * 0.8``, ``gamma = 1e3 * -1.1``), sampled at 750 Hz.

Made here (:func:`estimation_record`, :func:`validation_multisine`,
:func:`validation_sweep`) with this package's simulator from the benchmark's public
description: a random-phase multisine with a flat amplitude spectrum on the
lines of 750/8192 Hz from 5 to 150 Hz, rms 50 N, 8192 samples per period,
simulated at 15 kHz (20 times the sample rate) and kept at every 20th sample;
the estimation record carries additive white output noise of sd 8e-6 m. The
input is the multisine itself at the 15 kHz points (computed exactly by an
inverse FFT), held linearly between them, which is what
``interpolation="fourier", upsample=20`` rebuilds from the 750 Hz samples, so
a model fitted to these records simulates them with the same input.

The sweep's frequency range is not part of the public description this
module was written from: :func:`validation_sweep` takes it as arguments (default a
linear sweep 5 to 150 Hz, amplitude 40 N, i.e. rms 28.3 N, 153,000 samples).

Loaded (:func:`load_official`): the official ``.mat`` files, from a directory
you name or from the cache of the ``nonlinear-benchmarks`` package
(``~/.nonlinear_benchmarks/BoucWen/BoucWenFiles/Test signals/Validation
signals`` on Linux; ``~/Library/Application Support/nonlinear_benchmarks/``
on macOS, ``%LOCALAPPDATA%/nonlinear_benchmarks/`` on Windows). bayes_bw does
not depend on that package and downloads nothing.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from scipy import io as sio

from ._validation import as_float, as_int
from .force_record import ForceRecord
from .models.oscillator import get_oscillator

__all__ = [
    "TRUTH",
    "FS",
    "UPSAMPLE",
    "PERIOD",
    "NOISE_SD",
    "multisine",
    "sine_sweep",
    "simulate_fine",
    "estimation_record",
    "noise_stream",
    "validation_multisine",
    "validation_sweep",
    "load_official",
    "official_cache_dir",
    "OFFICIAL_VARIABLES",
]

#: The benchmark's system in this package's notation (``oscillator-bw``).
TRUTH = {"mass": 2.0, "damping": 10.0, "stiffness": 5.0e4, "alpha": 5.0e4, "beta": 800.0, "gamma": -1100.0,
         "n": 1.0}
MODEL = "oscillator-bw"
FS = 750.0
UPSAMPLE = 20
PERIOD = 8192
NOISE_SD = 8.0e-6
BAND = (5.0, 150.0)
RMS = 50.0

#: Variables of the official files: record name -> (input, output).
OFFICIAL_VARIABLES = {
    "multisine": ("uval_multisine", "yval_multisine"),
    "sinesweep": ("uval_sinesweep", "yval_sinesweep"),
    "estimation": ("u", "y"),
}


def multisine(seed=0, *, period: int = PERIOD, fs: float = FS, band=BAND, rms: float = RMS,
              upsample: int = 1) -> np.ndarray:
    """One period of a random-phase multisine with a flat amplitude spectrum.

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Phases uniform on ``[0, 2 pi)``.
    period : int
        Samples per period at ``fs``; the lines are the multiples of
        ``fs / period`` inside ``band``.
    fs : float
    band : (float, float)
        Lowest and highest excited frequency, Hz.
    rms : float
        Root mean square of the signal (exact: ``amplitude * sqrt(lines / 2)``).
    upsample : int
        Return the signal at ``upsample * fs`` (same lines, computed exactly).

    Returns
    -------
    ndarray, shape (period * upsample,)
    """
    period = as_int("period", period, minimum=8)
    upsample = as_int("upsample", upsample, minimum=1)
    fs = as_float("fs", fs, positive=True)
    rms = as_float("rms", rms, positive=True)
    lo, hi = (as_float("band[0]", band[0], positive=True), as_float("band[1]", band[1], positive=True))
    if not lo < hi < fs / 2:
        raise ValueError(f"band must satisfy 0 < low < high < fs/2 = {fs / 2:g}, got {tuple(band)!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    f0 = fs / period
    k = np.arange(int(np.ceil(lo / f0 - 1e-9)), int(np.floor(hi / f0 + 1e-9)) + 1)
    phases = rng.uniform(0.0, 2 * np.pi, k.size)
    amp = rms / np.sqrt(k.size / 2)
    nfine = period * upsample
    spec = np.zeros(nfine // 2 + 1, dtype=complex)
    spec[k] = amp * np.exp(1j * phases) * nfine / 2  # irfft of this is sum amp cos(2 pi k t / T + phase)
    return np.fft.irfft(spec, nfine)


def sine_sweep(n: int = 153_000, *, fs: float = FS, f_start: float = 5.0, f_end: float = 150.0,
               amplitude: float = 40.0, upsample: int = 1) -> np.ndarray:
    """A linear sine sweep ``amplitude sin(2 pi (f_start t + (f_end - f_start) t^2 / (2 T)))``.

    ``T = n / fs``; returned at ``upsample * fs``, ``(n - 1) * upsample + 1`` samples.
    """
    n = as_int("n", n, minimum=8)
    upsample = as_int("upsample", upsample, minimum=1)
    fs = as_float("fs", fs, positive=True)
    f_start = as_float("f_start", f_start, nonnegative=True)
    f_end = as_float("f_end", f_end, nonnegative=True)
    amplitude = as_float("amplitude", amplitude)
    T = n / fs
    t = np.arange((n - 1) * upsample + 1) / (fs * upsample)
    return amplitude * np.sin(2 * np.pi * (f_start * t + (f_end - f_start) * t**2 / (2 * T)))


def simulate_fine(u_fine, upsample: int = UPSAMPLE, *, fs: float = FS, params=None, model: str = MODEL,
                  state0=(0.0, 0.0, 0.0)):
    """Simulate on the fine grid (input held linearly between its points) and
    keep every ``upsample``-th sample, as the benchmark does.

    Returns the :class:`~bayes_bw.models.OscillatorSimulation` on the fine grid
    and the displacement at ``fs`` (``len(u_fine)`` must be ``(N - 1) * upsample + 1``).
    """
    osc = get_oscillator(model)
    p = osc.params(TRUTH if params is None else params)
    sim = osc.simulate(p, u_fine, 1.0 / (fs * upsample), interpolation="linear", upsample=1, state0=state0)
    return sim, sim.y[::upsample]


def _periodic_fine(one_period_fine, periods):
    """``periods`` copies and the first point of the next period (the end node)."""
    u = np.tile(one_period_fine, periods)
    return np.append(u, one_period_fine[0])


def noise_stream(seed: int) -> np.random.Generator:
    """The generator of the default noise of :func:`estimation_record` ``(seed)``.

    ``SeedSequence(seed).spawn(1)[0]``: numpy pads a spawned sequence's
    entropy before appending its spawn key, so the child's state differs
    from that of ``SeedSequence(k)`` (what ``default_rng(k)`` uses) for every
    integer ``k``. (Before this, the noise of record ``seed`` came from
    ``default_rng(seed + 1)``, the generator of the phases of record
    ``seed + 1``: consecutive records shared their random numbers.)
    """
    seed = as_int("seed", seed, minimum=0)
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])


def estimation_record(seed=0, *, periods: int = 5, noise_sd: float = NOISE_SD, params=None,
                      noise_seed=None) -> ForceRecord:
    """A multi-period estimation record from rest (the first period holds the transient).

    Parameters
    ----------
    seed : int
        Seed of the multisine phases.
    periods : int
        Periods of 8192 samples.
    noise_sd : float
        Sd of the additive white noise on y, m.
    params : mapping, optional
        System parameters (default :data:`TRUTH`).
    noise_seed : int, optional
        Seed of the noise. Default: the first child of
        ``numpy.random.SeedSequence(seed)`` (:func:`noise_stream`), a stream
        of its own: not the stream ``default_rng(k)`` of any integer ``k``,
        so the noise of one record shares no random numbers with the phases
        (or noise) of another, and the records of a study over consecutive
        seeds are independent.
    """
    periods = as_int("periods", periods, minimum=1)
    noise_sd = as_float("noise_sd", noise_sd, nonnegative=True)
    fine = multisine(seed, upsample=UPSAMPLE)
    sim, y = simulate_fine(_periodic_fine(fine, periods), params=params)
    u = fine[::UPSAMPLE]
    u = np.tile(u, periods)
    y = y[:-1]
    rng = noise_stream(seed) if noise_seed is None else np.random.default_rng(noise_seed)
    y_noisy = y + noise_sd * rng.standard_normal(y.size)
    truth = {"model": MODEL, "params": dict(TRUTH if params is None else params), "noise_sd": noise_sd}
    return ForceRecord(t=np.arange(u.size) / FS, u=u, y=y_noisy, period_samples=PERIOD, truth=truth,
                       provenance={"generator": "bayes_bw.hysteretic_benchmark.estimation_record", "seed": seed,
                                   "noise_seed": "SeedSequence(seed).spawn(1)[0]" if noise_seed is None
                                   else noise_seed, "periods": periods, "simulated_at_hz": FS * UPSAMPLE},
                       name=f"hysteretic-estimation-{seed}")


def validation_multisine(seed=11, *, params=None, tol: float = 1e-12, max_periods: int = 20) -> ForceRecord:
    """One period of the periodic steady state under a multisine of the estimation class.

    Periods are simulated from rest until the period-to-period change of y is
    below ``tol`` times its range (at most ``max_periods``); no noise.
    """
    fine = multisine(seed, upsample=UPSAMPLE)
    state = (0.0, 0.0, 0.0)
    prev = None
    for _ in range(max_periods):
        sim, y = simulate_fine(np.append(fine, fine[0]), params=params, state0=state)
        state = sim.state
        y = y[:-1]
        if prev is not None and np.max(np.abs(y - prev)) <= tol * np.ptp(y):
            break
        prev = y
    else:
        raise RuntimeError(f"no periodic steady state within {max_periods} periods")
    return ForceRecord(t=np.arange(PERIOD) / FS, u=fine[::UPSAMPLE], y=y, period_samples=PERIOD,
                       truth={"model": MODEL, "params": dict(TRUTH if params is None else params)},
                       provenance={"generator": "bayes_bw.hysteretic_benchmark.validation_multisine", "seed": seed},
                       name=f"hysteretic-test-multisine-{seed}")


def validation_sweep(n: int = 153_000, *, f_start: float = 5.0, f_end: float = 150.0, amplitude: float = 40.0,
               params=None) -> ForceRecord:
    """The response to :func:`sine_sweep` from rest; no noise."""
    fine = sine_sweep(n, f_start=f_start, f_end=f_end, amplitude=amplitude, upsample=UPSAMPLE)
    _, y = simulate_fine(fine, params=params)
    return ForceRecord(t=np.arange(n) / FS, u=fine[::UPSAMPLE], y=y,
                       truth={"model": MODEL, "params": dict(TRUTH if params is None else params)},
                       provenance={"generator": "bayes_bw.hysteretic_benchmark.validation_sweep", "f_start": f_start,
                                   "f_end": f_end, "amplitude": amplitude},
                       name="hysteretic-test-sweep")


# --------------------------------------------------------------------------
# The official files
# --------------------------------------------------------------------------
def official_cache_dir() -> Path:
    """Where the ``nonlinear-benchmarks`` package keeps the benchmark's validation files."""
    if sys.platform == "darwin":
        base = Path("~/Library/Application Support/nonlinear_benchmarks").expanduser()
    elif sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA", "~")).expanduser() / "nonlinear_benchmarks"
    else:
        base = Path("~/.nonlinear_benchmarks").expanduser()
    return base / "BoucWen" / "BoucWenFiles" / "Test signals" / "Validation signals"


def _vector(name, value, path):
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or arr.ndim != 2 or 1 not in arr.shape or arr.size < 2:
        raise ValueError(
            f"{path.name}: variable {name!r} must be a numeric 1 x N array, got dtype {arr.dtype} shape {arr.shape}"
        )
    arr = arr.astype(float).ravel()
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{path.name}: variable {name!r} has {bad.size} non-finite value(s), first at {bad[0]}")
    return arr


def load_official(directory=None) -> dict[str, ForceRecord]:
    """Load the benchmark's ``.mat`` files.

    Parameters
    ----------
    directory : str or Path, optional
        A directory holding ``.mat`` files with the variables
        ``uval_multisine``, ``yval_multisine``, ``uval_sinesweep``,
        ``yval_sinesweep`` (the official test records) and/or ``u``, ``y``
        (an estimation record), each 1 x N, in any split over files. Default:
        :func:`official_cache_dir`.

    Returns
    -------
    dict
        ``"multisine"``, ``"sinesweep"`` and ``"estimation"`` -> :class:`ForceRecord`
        at 750 Hz, for those present (the test multisine with ``period_samples = 8192``).

    Raises
    ------
    FileNotFoundError
        If the directory does not exist or holds no ``.mat`` file.
    ValueError
        For a file that is not a MATLAB file, a variable that is not 1 x N,
        an input without its output (or the reverse), or lengths that differ.
    """
    d = official_cache_dir() if directory is None else Path(directory)
    if not d.is_dir():
        hint = " (the nonlinear-benchmarks cache; pass the directory of the .mat files)" if directory is None else ""
        raise FileNotFoundError(f"benchmark directory not found: {str(d)!r}{hint}")
    files = sorted(p for p in d.iterdir() if p.suffix.lower() == ".mat")
    if not files:
        raise FileNotFoundError(f"no .mat files in {str(d)!r}")
    wanted = {v for pair in OFFICIAL_VARIABLES.values() for v in pair}
    found: dict[str, np.ndarray] = {}
    where: dict[str, Path] = {}
    for path in files:
        try:
            content = sio.loadmat(path)
        except Exception as exc:  # scipy raises several types for a corrupt or foreign file
            raise ValueError(f"{path.name}: not a readable MATLAB .mat file ({type(exc).__name__}: {exc})") from None
        for name in wanted & set(content):
            if name in found:
                raise ValueError(f"variable {name!r} appears in both {where[name].name} and {path.name}")
            found[name] = _vector(name, content[name], path)
            where[name] = path
    out = {}
    for rec, (uname, yname) in OFFICIAL_VARIABLES.items():
        if uname not in found and yname not in found:
            continue
        if uname not in found or yname not in found:
            have, miss = (uname, yname) if uname in found else (yname, uname)
            raise ValueError(f"{where[have].name} holds {have!r} but no file in {str(d)!r} holds {miss!r}")
        u, y = found[uname], found[yname]
        if u.size != y.size:
            raise ValueError(f"{uname!r} has {u.size} samples but {yname!r} has {y.size}")
        out[rec] = ForceRecord(t=np.arange(u.size) / FS, u=u, y=y,
                               period_samples=PERIOD if rec == "multisine" else None,
                               provenance={"source": str(where[uname]), "variables": [uname, yname]},
                               name=f"official-{rec}")
    if not out:
        raise ValueError(f"no benchmark variables ({', '.join(sorted(wanted))}) in the .mat files of {str(d)!r}")
    return out

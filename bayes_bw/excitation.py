"""Displacement excitations and the input model between samples.

An :class:`Excitation` carries the sample times ``t`` and the displacement
``x``, velocity ``xdot`` and acceleration ``xddot`` at those times, plus a
velocity function that can be evaluated *between* samples. The simulator needs
that function: it integrates the Bouc--Wen state with the velocity at the
midpoints of its steps and splits every step at a velocity reversal
(:meth:`Excitation.integration_grid`).

Constructors
------------
harmonic
    ``x = x0 sin(2 pi f t)``, analytic derivatives (Section 3.4).
swept_sine
    A sine sweep whose amplitude follows a displacement power spectrum falling
    a given number of dB per decade (Section 4, Fig. 12).
rail_unevenness
    A seeded Gaussian random displacement with a power-law spectrum over a band
    (Section 4, Fig. 11).
measured
    Sampled displacement (optionally measured velocity and acceleration), with
    a documented differentiator: Savitzky--Golay, a Fourier series at a known
    or detected fundamental, or a smoothing spline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from scipy import interpolate, optimize, signal

from ._validation import as_1d, as_float, as_int, as_time

__all__ = [
    "Excitation",
    "IntegrationGrid",
    "harmonic",
    "swept_sine",
    "rail_unevenness",
    "measured",
    "detect_fundamental",
    "fourier_fit",
    "select_harmonics",
]

#: Largest phase advance ``2 pi f_eff h`` of one Runge--Kutta step chosen by
#: default (:meth:`Excitation.default_substeps`). On its own it keeps max |dz|
#: below 1e-6 against LSODA for the Section 3.4 truth and the Table 5 and 6
#: sets at x0 = 1; larger amplitudes need :data:`MAX_STICK_STEP` as well.
MAX_PHASE_STEP = 0.06
#: Largest displacement increment of one Runge--Kutta step as a fraction of the
#: model's stick length (:meth:`Excitation.substeps_for`). Measured against
#: LSODA (rtol 1e-10) for the present model on the Section 3.4 truth and the
#: Table 5 and Table 6 sets at x0 = 0.5-2 and 1-7 Hz, 200 Hz sampling: the
#: worst case (Table 6, x0 = 1, 5 Hz) needs 1/18.0 for max |dz| <= 1e-6 at z of
#: order 1; 1/20 leaves a factor 1.5 on the error (fourth order: (20/18)^4).
MAX_STICK_STEP = 0.05
#: Cap on the substeps per sample interval of any rule.
MAX_SUBSTEPS = 32


class IntegrationGrid(NamedTuple):
    """The grid on which the kernels integrate (see :mod:`bayes_bw.models._kernels`)."""

    h: np.ndarray  # (M,) step lengths
    v_node: np.ndarray  # (M + 1,) velocity at the nodes
    v_mid: np.ndarray  # (M,) velocity at the step midpoints
    sample_node: np.ndarray  # (N,) node index of each sample
    v_sample: np.ndarray  # (N,) velocity at the samples
    substeps: int
    n_reversals: int


# --------------------------------------------------------------------------
# Velocity functions (picklable callables of t)
# --------------------------------------------------------------------------
class _Harmonic:
    def __init__(self, amplitude, omega, phase, offset=0.0):
        self.amplitude, self.omega, self.phase, self.offset = amplitude, omega, phase, offset

    def __call__(self, t, deriv=1):
        arg = self.omega * np.asarray(t, dtype=float) + self.phase
        a, w = self.amplitude, self.omega
        if deriv == 0:
            return self.offset + a * np.sin(arg)
        if deriv == 1:
            return a * w * np.cos(arg)
        return -a * w * w * np.sin(arg)


class _FourierSeries:
    """``a0 + sum_h a_h cos(h w t) + b_h sin(h w t)``."""

    def __init__(self, omega, a0, a, b, t0=0.0):
        self.omega, self.a0, self.a, self.b, self.t0 = omega, a0, np.asarray(a), np.asarray(b), t0

    def __call__(self, t, deriv=1):
        t = np.asarray(t, dtype=float) - self.t0
        k = np.arange(1, self.a.size + 1) * self.omega
        arg = np.multiply.outer(t, k)
        c, s = np.cos(arg), np.sin(arg)
        if deriv == 0:
            return self.a0 + c @ self.a + s @ self.b
        if deriv == 1:
            return s @ (-k * self.a) + c @ (k * self.b)
        return c @ (-k * k * self.a) + s @ (-k * k * self.b)


class _Sweep:
    """``x = A(t) sin(phi(t))`` with a power-law amplitude in the instantaneous frequency."""

    def __init__(self, x_ref, f0, f1, duration, power, law):
        self.x_ref, self.f0, self.f1, self.T, self.p, self.law = x_ref, f0, f1, duration, power, law

    def _parts(self, t):
        t = np.asarray(t, dtype=float)
        f0, f1, T, p = self.f0, self.f1, self.T, self.p
        if self.law == "linear":
            rate = (f1 - f0) / T
            f = f0 + rate * t
            phi = 2 * np.pi * (f0 * t + 0.5 * rate * t * t)
            dphi = 2 * np.pi * f
            ddphi = 2 * np.pi * rate * np.ones_like(t)
            g = rate / f  # f'/f
            dg = -g * g  # d/dt (f'/f)
        else:
            kappa = math.log(f1 / f0) / T
            f = f0 * np.exp(kappa * t)
            phi = 2 * np.pi * f0 * np.expm1(kappa * t) / kappa
            dphi = 2 * np.pi * f
            ddphi = 2 * np.pi * kappa * f
            g = kappa * np.ones_like(t)
            dg = np.zeros_like(t)
        amp = self.x_ref * (f / f0) ** p
        damp = amp * p * g
        ddamp = amp * (p * p * g * g + p * dg)
        return phi, dphi, ddphi, amp, damp, ddamp

    def __call__(self, t, deriv=1):
        phi, dphi, ddphi, a, da, dda = self._parts(t)
        s, c = np.sin(phi), np.cos(phi)
        if deriv == 0:
            return a * s
        if deriv == 1:
            return da * s + a * dphi * c
        return dda * s + 2 * da * dphi * c + a * ddphi * c - a * dphi * dphi * s


class _SumOfSines:
    """``sum_j a_j cos(w_j t) + b_j sin(w_j t)`` (random-phase Gaussian process)."""

    def __init__(self, omega, a, b):
        self.omega, self.a, self.b = np.asarray(omega), np.asarray(a), np.asarray(b)

    def __call__(self, t, deriv=1):
        t = np.asarray(t, dtype=float)
        w = self.omega
        out = np.empty(t.shape)
        flat = t.ravel()
        res = np.empty(flat.size)
        for lo in range(0, flat.size, 4096):  # bound the (len(t), n_components) temporary
            arg = np.multiply.outer(flat[lo : lo + 4096], w)
            c, s = np.cos(arg), np.sin(arg)
            if deriv == 0:
                res[lo : lo + 4096] = c @ self.a + s @ self.b
            elif deriv == 1:
                res[lo : lo + 4096] = s @ (-w * self.a) + c @ (w * self.b)
            else:
                res[lo : lo + 4096] = c @ (-w * w * self.a) + s @ (-w * w * self.b)
        out[...] = res.reshape(t.shape)
        return out


class _PiecewisePolynomial:
    """Velocity from a scipy PPoly of the displacement."""

    def __init__(self, ppoly):
        self.x = ppoly
        self.v = ppoly.derivative(1)
        self.a = ppoly.derivative(2)

    def __call__(self, t, deriv=1):
        return (self.x, self.v, self.a)[deriv](np.asarray(t, dtype=float))


# --------------------------------------------------------------------------
# The excitation
# --------------------------------------------------------------------------
@dataclass(eq=False)
class Excitation:
    """A displacement history and the velocity between its samples.

    Build one with :func:`harmonic`, :func:`swept_sine`, :func:`rail_unevenness`
    or :func:`measured` rather than directly.

    Attributes
    ----------
    t, x, xdot, xddot : ndarray, shape (N,)
        Sample times (s, evenly spaced) and displacement, velocity and
        acceleration at those times (``x`` is the displacement the model sees,
        e.g. the smoothed one for measured data).
    kind : str
        ``"harmonic"``, ``"swept_sine"``, ``"rail_unevenness"`` or ``"measured"``.
    fundamental : float or None
        Fundamental frequency in Hz of a periodic excitation.
    f_eff : float
        Effective frequency ``rms(xddot) / (2 pi rms(xdot))`` in Hz (the top
        frequency for a sweep); it sets the default number of substeps.
    info : dict
        How the excitation was made (JSON-serialisable), kept in provenance.
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray
    velocity: Any = field(repr=False)
    kind: str = "measured"
    fundamental: float | None = None
    f_eff: float | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = as_time(self.t)
        n = self.t.size
        self.x = as_1d("x", self.x, length=n)
        self.xdot = as_1d("xdot", self.xdot, length=n)
        self.xddot = as_1d("xddot", self.xddot, length=n)
        if self.f_eff is None:
            vr = np.sqrt(np.mean(self.xdot**2))
            ar = np.sqrt(np.mean(self.xddot**2))
            self.f_eff = float(ar / (2 * np.pi * vr)) if vr > 0 else 0.0
        self._grids: dict[int, IntegrationGrid] = {}
        # array constants of the substep rule, used on every simulate_batch call (f_eff may
        # still be raised after construction, so the phase rule is not cached)
        self._max_increment = float(np.max(np.abs(self.xdot)) * self.dt) if n > 1 else 0.0
        self._x_range = float(np.max(self.x) - np.min(self.x))

    @property
    def n_samples(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def fs(self) -> float:
        return 1.0 / self.dt

    def __len__(self) -> int:
        return self.n_samples

    def default_substeps(self) -> int:
        """Substeps per sample interval so that ``2 pi f_eff h <= MAX_PHASE_STEP``.

        The floor of :meth:`substeps_for`, which the models use; this phase
        rule alone is the grid of :meth:`integration_grid` without arguments.
        """
        phase = 2 * np.pi * (self.f_eff or 0.0) * self.dt
        return int(min(MAX_SUBSTEPS, max(1, math.ceil(phase / MAX_PHASE_STEP))))

    @property
    def max_increment(self) -> float:
        """Largest displacement increment of one sample interval, ``max |xdot| dt``."""
        return self._max_increment

    @property
    def x_range(self) -> float:
        """Peak-to-peak displacement ``max x - min x``."""
        return self._x_range

    def substeps_for(self, length) -> np.ndarray:
        """Substeps per sample interval for responses that bend on the displacement scale ``length``.

        Parameters
        ----------
        length : array_like, shape (P,)
            Per parameter set, the displacement over which its state changes
            by its own size (for the Bouc--Wen models the stick length
            ``z_bound / alpha``, :meth:`~bayes_bw.models.HysteresisModel.substeps_for`);
            ``inf`` or NaN where there is none.

        Returns
        -------
        ndarray of int, shape (P,)
            ``max(default_substeps(), ceil(max_increment / (MAX_STICK_STEP L)))``
            with ``L = min(length, x_range)``, capped at ``MAX_SUBSTEPS``.

        Notes
        -----
        The Bouc--Wen state is a function of the displacement path (rate
        independence), so the error of a Runge--Kutta step is set by the
        displacement it covers in units of the length on which that function
        bends, not by the time step: at x0 = 2 the Table 6 set needs 5-6
        substeps at 5-7 Hz where the phase rule gives 3-4. A response cannot
        bend on a scale longer than the displacement range, whence the
        ``min``; the velocity peaks where the state bends for a large
        amplitude, whence ``max_increment``. Both rules are invariant under a
        change of the units of x and z and of time.
        """
        # called on every simulate_batch: a few array operations, no temporaries beyond two
        length = np.asarray(length, dtype=float)
        floor = self.default_substeps()
        if not self._max_increment > 0:
            return np.full(length.shape, floor, dtype=np.int64)
        scale = np.fmin(length, self._x_range)  # fmin: a NaN length gives the range
        scale *= MAX_STICK_STEP / self._max_increment
        with np.errstate(divide="ignore"):
            need = np.reciprocal(scale, out=scale)  # 0 -> inf, capped below
        need[need < 0] = MAX_SUBSTEPS  # a negative length: no scale, take the most
        np.ceil(need, out=need)
        np.clip(need, floor, MAX_SUBSTEPS, out=need)
        return need.astype(np.int64)

    def integration_grid(self, substeps: int | None = None) -> IntegrationGrid:
        """The Runge--Kutta grid: ``substeps`` steps per sample, split at reversals.

        Parameters
        ----------
        substeps : int, optional
            Steps per sample interval; default :meth:`default_substeps`.

        Returns
        -------
        IntegrationGrid
            Cached per ``substeps``.
        """
        s = self.default_substeps() if substeps is None else as_int("substeps", substeps, minimum=1)
        if s in self._grids:
            return self._grids[s]
        t = self.t
        n = t.size
        fine = np.linspace(t[0], t[-1], (n - 1) * s + 1)
        fine[::s] = t
        vf = np.asarray(self.velocity(fine), dtype=float)
        cross = np.flatnonzero(vf[:-1] * vf[1:] < 0)
        roots = np.empty(cross.size)
        vel = self.velocity
        for i, j in enumerate(cross):
            a, b = fine[j], fine[j + 1]
            roots[i] = optimize.brentq(lambda tt: float(vel(tt)), a, b, xtol=1e-14 * max(1.0, abs(b)))
        # Roots lie strictly inside their fine step: insert each after node j.
        nodes = np.insert(fine, cross + 1, roots)
        fine_pos = np.arange(fine.size) + np.searchsorted(cross + 1, np.arange(fine.size), side="right")
        sample_node = fine_pos[::s].astype(np.int64)
        h = np.diff(nodes)  # a root on a node gives h = 0: a no-op step
        v_node = np.asarray(vel(nodes), dtype=float)
        v_node[sample_node] = self.xdot
        v_mid = np.asarray(vel(nodes[:-1] + 0.5 * h), dtype=float)
        grid = IntegrationGrid(
            h=np.ascontiguousarray(h),
            v_node=np.ascontiguousarray(v_node),
            v_mid=np.ascontiguousarray(v_mid),
            sample_node=np.ascontiguousarray(sample_node, dtype=np.int64),
            v_sample=np.ascontiguousarray(self.xdot),
            substeps=s,
            n_reversals=int(cross.size),
        )
        self._grids[s] = grid
        return grid

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_grids"] = {}
        return state

    def time_scaled(self, factor: float) -> Excitation:
        """The same displacement path played ``factor`` times faster.

        ``x_new(t) = x(factor t)`` sampled at ``t / factor``; useful to check
        that the Bouc--Wen part is rate independent.
        """
        lam = as_float("factor", factor, positive=True)
        vel = _TimeScaled(self.velocity, lam)
        return Excitation(
            t=self.t / lam,
            x=self.x.copy(),
            xdot=self.xdot * lam,
            xddot=self.xddot * lam * lam,
            velocity=vel,
            kind=self.kind,
            fundamental=None if self.fundamental is None else self.fundamental * lam,
            f_eff=self.f_eff * lam,
            info={**self.info, "time_scaled": lam},
        )


class _TimeScaled:
    def __init__(self, base, lam):
        self.base, self.lam = base, lam

    def __call__(self, t, deriv=1):
        return self.base(np.asarray(t) * self.lam, deriv) * self.lam**deriv


def _sample_times(fs, n):
    return np.arange(n) / fs


def _from_function(func, t, kind, fundamental=None, f_eff=None, info=None):
    return Excitation(
        t=t,
        x=func(t, 0),
        xdot=func(t, 1),
        xddot=func(t, 2),
        velocity=func,
        kind=kind,
        fundamental=fundamental,
        f_eff=f_eff,
        info=info or {},
    )


# --------------------------------------------------------------------------
# Constructors
# --------------------------------------------------------------------------
def harmonic(amplitude: float = 1.0, frequency: float = 3.0, fs: float = 200.0, cycles: float = 10,
             phase: float = 0.0) -> Excitation:
    """Harmonic displacement ``x = x0 sin(2 pi f t + phase)`` (Section 3.4).

    Parameters
    ----------
    amplitude : float
        ``x0`` (> 0), in the units of x.
    frequency : float
        ``f`` in Hz (> 0).
    fs : float
        Sampling rate in Hz (> 2 f).
    cycles : float
        Number of periods; ``round(cycles fs / f)`` samples are taken from t = 0.
    phase : float
        Phase in radians.

    Examples
    --------
    >>> from bayes_bw import harmonic
    >>> exc = harmonic(1.0, 3.0)          # the canonical Section 3.4 input
    >>> exc.n_samples
    667
    """
    x0 = as_float("amplitude", amplitude, positive=True)
    f = as_float("frequency", frequency, positive=True)
    fs = as_float("fs", fs, positive=True)
    cycles = as_float("cycles", cycles, positive=True)
    phase = as_float("phase", phase)
    if fs <= 2 * f:
        raise ValueError(f"fs must exceed twice the frequency ({2 * f} Hz), got {fs}")
    n = int(round(cycles * fs / f))
    if n < 8:
        raise ValueError(f"cycles={cycles} at fs={fs} Hz and frequency={f} Hz gives {n} samples; need >= 8")
    func = _Harmonic(x0, 2 * np.pi * f, phase)
    info = {"kind": "harmonic", "amplitude": x0, "frequency": f, "fs": fs, "cycles": cycles, "phase": phase}
    return _from_function(func, _sample_times(fs, n), "harmonic", fundamental=f, f_eff=f, info=info)


def swept_sine(f_start: float = 1.0, f_stop: float = 10.0, duration: float = 20.0, fs: float = 200.0,
               amplitude: float = 1.0, slope_db_per_decade: float = -30.0, sweep: str = "linear") -> Excitation:
    """Sine sweep whose amplitude follows a power-law displacement spectrum.

    The displacement power spectrum of the sweep falls ``slope_db_per_decade``
    dB per decade between ``f_start`` and ``f_stop`` -- the multi-frequency
    design of Section 4 (Fig. 12) that mimics rail unevenness (about -30 dB
    per decade, Fig. 11b).

    Parameters
    ----------
    f_start, f_stop : float
        Band edges in Hz, ``0 < f_start < f_stop < fs / 2``.
    duration : float
        Length in s.
    fs : float
        Sampling rate in Hz.
    amplitude : float
        Displacement amplitude at ``f_start``.
    slope_db_per_decade : float
        Slope of the displacement power spectrum (negative for a decay).
    sweep : {"linear", "log"}
        Frequency law.

    Notes
    -----
    A sweep's power spectral density at frequency ``f`` is proportional to
    ``A(f)^2 / |df/dt|``. With ``S(f) ~ f^(s/10)`` (s the slope in dB/decade),
    the amplitude law is ``A = A0 (f / f0)^p`` with ``p = s / 20`` for a linear
    sweep (``df/dt`` constant) and ``p = s / 20 + 1/2`` for a logarithmic one
    (``df/dt ~ f``). Derivatives are analytic.
    """
    f0 = as_float("f_start", f_start, positive=True)
    f1 = as_float("f_stop", f_stop, positive=True)
    T = as_float("duration", duration, positive=True)
    fs = as_float("fs", fs, positive=True)
    x_ref = as_float("amplitude", amplitude, positive=True)
    slope = as_float("slope_db_per_decade", slope_db_per_decade)
    if sweep not in ("linear", "log"):
        raise ValueError(f"sweep must be 'linear' or 'log', got {sweep!r}")
    if f1 <= f0:
        raise ValueError(f"f_stop must exceed f_start ({f0} Hz), got {f1}")
    if fs <= 2 * f1:
        raise ValueError(f"fs must exceed twice f_stop ({2 * f1} Hz), got {fs}")
    p = slope / 20.0 + (0.5 if sweep == "log" else 0.0)
    n = int(round(T * fs))
    if n < 8:
        raise ValueError(f"duration={T} s at fs={fs} Hz gives {n} samples; need >= 8")
    func = _Sweep(x_ref, f0, f1, T, p, sweep)
    info = {"kind": "swept_sine", "f_start": f0, "f_stop": f1, "duration": T, "fs": fs, "amplitude": x_ref,
            "slope_db_per_decade": slope, "sweep": sweep}
    return _from_function(func, _sample_times(fs, n), "swept_sine", f_eff=f1, info=info)


def rail_unevenness(duration: float = 20.0, fs: float = 200.0, band: tuple[float, float] = (0.5, 10.0),
                    rms: float = 0.5, slope_db_per_decade: float = -30.0, seed: int = 0) -> Excitation:
    """Seeded Gaussian random displacement with a power-law spectrum.

    A model of the rail-unevenness input of Section 4 (Fig. 11): a stationary
    Gaussian process whose one-sided power spectral density is
    ``S(f) ~ f^(slope/10)`` on ``band`` and zero outside, scaled so that its
    standard deviation is ``rms``.

    Notes
    -----
    The process is synthesised as ``sum_j a_j cos(w_j t) + b_j sin(w_j t)``
    on the frequency grid ``f_j = j / duration`` inside the band, with
    independent ``a_j, b_j ~ N(0, S(f_j) df)``: exactly Gaussian, periodic over
    ``duration``, and with analytic derivatives.
    """
    T = as_float("duration", duration, positive=True)
    fs = as_float("fs", fs, positive=True)
    s = as_float("rms", rms, positive=True)
    slope = as_float("slope_db_per_decade", slope_db_per_decade)
    seed = as_int("seed", seed, minimum=0)
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise TypeError(f"band must be a pair (f_low, f_high) in Hz, got {band!r}") from None
    if not (0 < lo < hi < fs / 2):
        raise ValueError(f"band must satisfy 0 < f_low < f_high < fs/2 = {fs / 2}, got {band!r}")
    df = 1.0 / T
    freqs = np.arange(math.ceil(lo / df), math.floor(hi / df) + 1) * df
    if freqs.size < 2:
        raise ValueError(f"band {band!r} holds fewer than 2 frequencies at resolution 1/duration = {df} Hz")
    psd = freqs ** (slope / 10.0)
    var = psd * df
    var *= s * s / var.sum()
    rng = np.random.default_rng(seed)
    a = rng.normal(size=freqs.size) * np.sqrt(var)
    b = rng.normal(size=freqs.size) * np.sqrt(var)
    func = _SumOfSines(2 * np.pi * freqs, a, b)
    n = int(round(T * fs))
    info = {"kind": "rail_unevenness", "duration": T, "fs": fs, "band": [lo, hi], "rms": s,
            "slope_db_per_decade": slope, "seed": seed}
    exc = _from_function(func, _sample_times(fs, n), "rail_unevenness", info=info)
    exc.f_eff = max(exc.f_eff, hi)  # resolve the top of the band
    return exc


def detect_fundamental(t, x, *, fmin: float | None = None, fmax: float | None = None) -> float:
    """Fundamental frequency (Hz) of a periodic signal.

    The peak of the zero-padded periodogram is refined by minimising the
    residual sum of squares of a sinusoid (plus offset) fitted by least
    squares, searching one resolution bin ``1 / duration`` either side of the
    peak; the result is accurate to a small fraction of ``1 / duration``
    even with Eq. 15 noise.
    """
    t = as_time(t)
    x = as_1d("x", x, length=t.size)
    dt = (t[-1] - t[0]) / (t.size - 1)
    xc = x - x.mean()
    if not np.any(xc):
        raise ValueError("x is constant; it has no fundamental frequency")
    nfft = 1 << int(math.ceil(math.log2(t.size * 8)))
    spec = np.abs(np.fft.rfft(xc * np.hanning(t.size), nfft)) ** 2
    freqs = np.fft.rfftfreq(nfft, dt)
    lo = fmin if fmin is not None else 1.5 / (t[-1] - t[0])
    hi = fmax if fmax is not None else 0.5 / dt
    sel = (freqs >= lo) & (freqs <= hi)
    if not np.any(sel):
        raise ValueError(f"no frequency between fmin={lo} and fmax={hi} Hz")
    f_peak = freqs[sel][np.argmax(spec[sel])]
    width = 1.0 / (t[-1] - t[0])

    def rss(f):
        w = 2 * np.pi * f * (t - t[0])
        A = np.column_stack([np.ones_like(t), np.cos(w), np.sin(w)])
        coef, *_ = np.linalg.lstsq(A, x, rcond=None)
        r = x - A @ coef
        return float(r @ r)

    res = optimize.minimize_scalar(rss, bounds=(max(lo, f_peak - width), f_peak + width),
                                   method="bounded", options={"xatol": 1e-9 * f_peak})
    return float(res.x)


def fourier_fit(t, x, fundamental: float, harmonics: int = 5):
    """Least-squares Fourier series of ``x`` at a fundamental frequency.

    Returns the fitted series as a callable ``s(t, deriv)`` (deriv 0, 1, 2).
    """
    t = as_time(t)
    x = as_1d("x", x, length=t.size)
    f0 = as_float("fundamental", fundamental, positive=True)
    H = as_int("harmonics", harmonics, minimum=1)
    if 2 * H + 1 > t.size:
        raise ValueError(f"harmonics={H} needs at least {2 * H + 1} samples, got {t.size}")
    w = 2 * np.pi * f0
    tt = t - t[0]
    k = np.arange(1, H + 1) * w
    A = np.column_stack([np.ones_like(tt), np.cos(np.multiply.outer(tt, k)), np.sin(np.multiply.outer(tt, k))])
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    return _FourierSeries(w, coef[0], coef[1 : H + 1], coef[H + 1 :], t0=t[0])


#: Largest number of harmonics tried by :func:`select_harmonics`.
MAX_HARMONICS = 10


def select_harmonics(t, x, fundamental: float, max_harmonics: int = MAX_HARMONICS) -> int:
    """Number of harmonics of a Fourier input model, chosen by the BIC.

    ``BIC(H) = N ln(RSS_H / N) + (2H + 1) ln N`` for the least-squares Fourier
    series with ``H`` harmonics of ``fundamental``; the smallest BIC wins.

    Notes
    -----
    Every harmonic fitted to pure noise adds its share of the noise to the
    derivatives, weighted by its order: the five harmonics of the plain default
    give a velocity error about 7 times that of one harmonic when the input is
    a sine with Eq. 15 noise. Measured on the Section 3.4 input (20 seeds each):
    the BIC picks one harmonic at 1, 5 and 10 % noise, and three when a 1 %
    third harmonic is added at 5 % noise.
    """
    t = as_time(t)
    x = as_1d("x", x, length=t.size)
    fundamental = as_float("fundamental", fundamental, positive=True)
    max_harmonics = as_int("max_harmonics", max_harmonics, minimum=1)
    N = t.size
    hmax = int(max(1, min(max_harmonics, (N - 1) // 2 - 1)))
    # nested models: one QR of [1, cos w t, sin w t, cos 2w t, ...]; the residual
    # sum of squares of the first 2H + 1 columns follows from Q^T x
    w = 2 * np.pi * float(fundamental) * (t - t[0])
    cols = [np.ones(N)]
    for h in range(1, hmax + 1):
        cols += [np.cos(h * w), np.sin(h * w)]
    q, _ = np.linalg.qr(np.column_stack(cols))
    proj = (q.T @ x) ** 2
    total = float(x @ x)
    floor = max(1e-30 * float(np.sum((x - x.mean()) ** 2)), np.finfo(float).tiny)
    best, best_h = math.inf, 1
    for H in range(1, hmax + 1):
        rss = max(total - float(np.sum(proj[: 2 * H + 1])), floor)
        bic = N * math.log(rss / N) + (2 * H + 1) * math.log(N)
        if bic < best - 1e-9:
            best, best_h = bic, H
    return best_h


def measured(t, x, xdot=None, xddot=None, *, method: str = "savgol", window: int | None = None,
             polyorder: int = 3, fundamental: float | str | None = None, harmonics: int | str = "bic",
             smoothing: float | None = None) -> Excitation:
    """An excitation from sampled (possibly noisy) displacement.

    Parameters
    ----------
    t, x : array_like, shape (N,)
        Evenly spaced sample times (s) and measured displacement.
    xdot, xddot : array_like, shape (N,), optional
        Measured velocity and acceleration. When ``xdot`` is given it is used
        as is (a cubic spline through it gives the velocity between samples)
        and ``method`` only smooths ``x``.
    method : {"savgol", "fourier", "spline"}
        Differentiator for x (see Notes).
    window : int, optional
        Savitzky--Golay window (odd, > polyorder). Default: the odd number
        nearest a quarter of the samples per period of the dominant frequency,
        at least ``polyorder + 2``.
    polyorder : int
        Savitzky--Golay polynomial order.
    fundamental : float or "detect", optional
        Fundamental frequency in Hz for ``method="fourier"``; ``"detect"`` (or
        None) estimates it with :func:`detect_fundamental`.
    harmonics : int or "bic"
        Number of harmonics of the Fourier series; ``"bic"`` (default) chooses
        it with :func:`select_harmonics`.
    smoothing : float, optional
        ``lam`` of :func:`scipy.interpolate.make_smoothing_spline`; default
        chosen by generalised cross-validation.

    Notes
    -----
    With Eq. 15 noise on x (``x~ = x + eps |x| n1``) plain finite differences
    amplify the noise by ``~1/h``. The three differentiators trade bias for
    variance differently:

    * ``"savgol"`` fits a local polynomial in a sliding window (Savitzky and
      Golay 1964), giving x, xdot and xddot at the samples; between samples the
      velocity of the cubic Hermite interpolant of (x, xdot) is used.
    * ``"fourier"`` fits ``harmonics`` harmonics of a known fundamental by
      least squares: for a periodic input it averages the noise over the
      whole record and its derivatives are analytic.
    * ``"spline"`` fits a cubic smoothing spline (GCV by default).
    """
    t = as_time(t)
    x = as_1d("x", x, length=t.size)
    if method not in ("savgol", "fourier", "spline"):
        raise ValueError(f"method must be 'savgol', 'fourier' or 'spline', got {method!r}")
    if np.ptp(x) == 0:
        raise ValueError("x is constant: the excitation has no motion to identify hysteresis from")
    dt = (t[-1] - t[0]) / (t.size - 1)
    info: dict[str, Any] = {"kind": "measured", "method": method}
    fund = None
    if method == "fourier":
        if fundamental is None or (isinstance(fundamental, str) and fundamental == "detect"):
            fund = detect_fundamental(t, x)
            info["fundamental_detected"] = True
        else:
            fund = as_float("fundamental", fundamental, positive=True)
        if isinstance(harmonics, str):
            if harmonics != "bic":
                raise ValueError(f"harmonics must be a positive integer or 'bic', got {harmonics!r}")
            harmonics = select_harmonics(t, x, fund)
            info["harmonics_selected_by"] = "bic"
        harmonics = as_int("harmonics", harmonics, minimum=1)
        info.update(fundamental=fund, harmonics=harmonics)
        series = fourier_fit(t, x, fund, harmonics)
        func = series
        xs, vs, acc = series(t, 0), series(t, 1), series(t, 2)
    elif method == "savgol":
        polyorder = as_int("polyorder", polyorder, minimum=2)
        if window is None:
            try:
                f_dom = detect_fundamental(t, x)
            except ValueError:
                f_dom = 1.0 / (t[-1] - t[0])
            window = int(round(0.25 / (f_dom * dt)))
            window = max(window, polyorder + 2)
        window = as_int("window", window, minimum=polyorder + 1)
        if window % 2 == 0:
            window += 1
        if window > t.size:
            raise ValueError(f"window={window} exceeds the number of samples ({t.size})")
        info.update(window=window, polyorder=polyorder)
        xs = signal.savgol_filter(x, window, polyorder, deriv=0, mode="interp")
        vs = signal.savgol_filter(x, window, polyorder, deriv=1, delta=dt, mode="interp")
        acc = signal.savgol_filter(x, window, polyorder, deriv=2, delta=dt, mode="interp")
        func = _PiecewisePolynomial(interpolate.CubicHermiteSpline(t, xs, vs))
    else:
        # Fit in sample units u = (t - t0) / dt: scipy's GCV searches lam on a
        # linear scale in (0, N), which misses the optimum when t is in seconds
        # (measured: velocity 100 % wrong for a noise-free 3 Hz sine at 200 Hz).
        # lam in s^3 becomes lam / dt^3 in sample units.
        u = (t - t[0]) / dt
        lam_u = None if smoothing is None else as_float("smoothing", smoothing, nonnegative=True) / dt**3
        pu = interpolate.PPoly.from_spline(interpolate.make_smoothing_spline(u, x, lam=lam_u))
        powers = np.arange(pu.c.shape[0] - 1, -1, -1)[:, None]
        pp = interpolate.PPoly(pu.c / dt**powers, t[0] + pu.x * dt)
        func = _PiecewisePolynomial(pp)
        xs, vs, acc = func(t, 0), func(t, 1), func(t, 2)
        info["smoothing"] = smoothing
    if xdot is not None:
        vs = as_1d("xdot", xdot, length=t.size)
        func = _PiecewisePolynomial(interpolate.CubicSpline(t, vs).antiderivative())
        info["xdot"] = "measured"
        if xddot is None:
            acc = func(t, 2)
    if xddot is not None:
        acc = as_1d("xddot", xddot, length=t.size)
        info["xddot"] = "measured"
    exc = Excitation(t=t, x=xs, xdot=vs, xddot=acc, velocity=func, kind="measured",
                     fundamental=fund, info=info)
    return exc

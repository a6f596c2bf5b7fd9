"""Force-driven hysteretic oscillators.

A single-degree-of-freedom oscillator loaded by a measured force ``u``,

.. math:: m_L \\ddot y + c_L \\dot y + k_L y + z(y, \\dot y) = u,

with the restoring force ``z`` of one of the hysteresis models of
:mod:`bayes_bw.models.hysteresis`, driven by the oscillator's own velocity
(Eq. 2, Eq. 5 or Eq. 6a--c with ``xdot`` replaced by ``ydot``). Here ``z`` has
the units of force.

* :class:`BoucWenOscillator` (``oscillator-bw``) --
  ``(mass, damping, stiffness, alpha, beta, gamma, n)``;
* :class:`GeneralizedBoucWenOscillator` (``oscillator-present``) and
  :class:`CoupledBoucWenOscillator` (``oscillator-coupled``) -- the same with
  ``c, m`` inserted before ``alpha``.

They simulate through the compiled kernels of
:mod:`bayes_bw.models._oscillator_kernels`. The displacement-driven estimator
and sampler do not take them; they are looked up with :func:`get_oscillator`
(registry :data:`OSCILLATORS`), not :func:`~bayes_bw.models.get_model`, and
fitted by :mod:`bayes_bw.oscillator_fit`.

The input between samples
-------------------------
The simulator integrates on a grid ``upsample * substeps`` times finer than
the samples and needs the force between samples. ``interpolation`` says how:

``"linear"``
    piecewise linear between the samples (any record);
``"zoh"``
    held constant over each sample interval (a zero-order hold);
``"fourier"``
    the band-limited periodic interpolant (FFT resampling by ``upsample``),
    exact for a multisine whose period divides the record, such as the
    Noël--Schoukens records; the kernel then holds it linearly between the
    upsampled points, as a simulation at ``upsample`` times the rate;
``"bandlimited"``
    the band-limited interpolant of a non-periodic record (polyphase FIR
    resampling, :func:`scipy.signal.resample_poly`), for a sweep.

Parameter bounds
----------------
The default bounds are scaled to a structure of a few kilograms and tens of
kN/m (the Noël--Schoukens benchmark: ``mass = 2``, ``stiffness = 5e4``,
``alpha = 5e4``, ``beta = 800``, ``gamma = -1100``, ``n = 1``). Unlike the
Eq. 2 bounds of the hysteresis models there is no constraint on
``beta + gamma``: the benchmark has ``beta + gamma < 0`` (a stiffening
loop). Give your own bounds for other structures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .._validation import as_1d, as_float, as_int
from . import _kernels
from . import _oscillator_kernels as _ok
from .hysteresis import BoucWen, CoupledBoucWen, GeneralizedBoucWen, HysteresisModel, Parameters

__all__ = [
    "Oscillator",
    "BoucWenOscillator",
    "GeneralizedBoucWenOscillator",
    "CoupledBoucWenOscillator",
    "OscillatorSimulation",
    "OSCILLATORS",
    "INTERPOLATIONS",
    "get_oscillator",
    "upsample_input",
]

#: Parameters of the linear part, in front of the hysteresis model's own.
LINEAR_NAMES = ("mass", "damping", "stiffness")
#: Accepted values of ``interpolation``.
INTERPOLATIONS = ("linear", "zoh", "fourier", "bandlimited")
#: Default integration steps per sample interval (the Noël--Schoukens
#: benchmark integrates at 20 times its 750 Hz sample rate).
DEFAULT_UPSAMPLE = 20

_BOUNDS = {
    "mass": (0.1, 20.0),
    "damping": (0.0, 1.0e3),
    "stiffness": (1.0e3, 1.0e6),
    "c": (0.0, 1.0e3),
    "m": (0.05, 3.0),
    "alpha": (1.0e2, 1.0e6),
    "beta": (-1.0e4, 1.0e4),
    "gamma": (-1.0e4, 1.0e4),
    "n": (0.5, 5.0),
}


@dataclass(frozen=True)
class OscillatorSimulation:
    """Result of :meth:`Oscillator.simulate`, at the sample times.

    Attributes
    ----------
    t, u, y, ydot, yddot, z : ndarray, shape (N,)
        Time, input force, displacement, velocity, acceleration and the
        total hysteretic restoring force.
    finite : bool
        False when the state blew up (NaN from then on).
    state : tuple of float
        ``(y, ydot, w)`` at the last sample (``w`` the Bouc--Wen state), to
        continue a simulation.
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ydot: np.ndarray
    yddot: np.ndarray
    z: np.ndarray
    finite: bool
    state: tuple


def upsample_input(u, factor: int, interpolation: str) -> tuple[np.ndarray, int]:
    """The input on a grid ``factor`` times finer, and the kernel's hold.

    Parameters
    ----------
    u : ndarray, shape (N,)
    factor : int
    interpolation : {"linear", "zoh", "fourier", "bandlimited"}

    Returns
    -------
    u_fine : ndarray, shape ((N - 1) * factor + 1,) or (N,)
        For ``linear`` and ``zoh`` the samples themselves (the kernel
        interpolates); otherwise the band-limited interpolant at the fine grid.
    hold : int
        ``HOLD_LINEAR`` or ``HOLD_ZERO``.
    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    if interpolation == "linear":
        return u, _ok.HOLD_LINEAR
    if interpolation == "zoh":
        return u, _ok.HOLD_ZERO
    n = u.shape[0]
    if factor == 1:
        return u, _ok.HOLD_LINEAR
    if interpolation == "fourier":
        fine = signal.resample(u, n * factor)
    else:
        fine = signal.resample_poly(u, factor, 1)
    return np.ascontiguousarray(fine[: (n - 1) * factor + 1]), _ok.HOLD_LINEAR


class Oscillator:
    """Base class: a force-driven oscillator specification. Use a subclass."""

    name: str = ""
    hysteresis: type[HysteresisModel] = HysteresisModel
    param_names: tuple[str, ...] = ()
    default_bounds: dict[str, tuple[float, float]] = {}
    equations: str = ""

    @property
    def code(self) -> int:
        return self.hysteresis.code

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def params(self, values=None, /, **kwargs) -> Parameters:
        """A validated :class:`~bayes_bw.models.Parameters` (mapping, array or keywords).

        ``mass`` must be > 0 and ``damping``, ``stiffness`` finite, besides the
        hysteresis model's own checks (``m, n > 0``).
        """
        if values is None:
            values = kwargs
        elif kwargs:
            raise TypeError("give either values or keyword arguments, not both")
        if isinstance(values, Parameters) and values.names != self.param_names:
            values = values.to_dict()
        p = Parameters(self.param_names, values)
        if p["mass"] <= 0:
            raise ValueError(f"parameter mass must be > 0, got {p['mass']!r}")
        return p

    def kernel_theta(self, thetas) -> np.ndarray:
        """Rows in ``param_names`` order to the kernel's nine columns
        ``(mass, damping, stiffness, c, m, alpha, beta, gamma, n)``."""
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        if self.code == _kernels.BOUC_WEN:
            cm = np.column_stack([np.zeros(th.shape[0]), np.ones(th.shape[0])])
            th = np.column_stack([th[:, :3], cm, th[:, 3:]])
        return np.ascontiguousarray(th)

    def _grid(self, u, dt, upsample, substeps, interpolation):
        u = as_1d("u", u, min_length=2)
        dt = as_float("dt", dt, positive=True)
        upsample = as_int("upsample", upsample, minimum=1)
        substeps = as_int("substeps", substeps, minimum=1)
        fine, hold = upsample_input(u, upsample, interpolation)
        if fine.shape[0] == u.shape[0]:  # the kernel interpolates: substeps on the sample grid
            return u, fine, dt, upsample * substeps, 1, hold
        return u, fine, dt / upsample, substeps, upsample, hold

    def simulate(self, params, u, dt, *, t0: float = 0.0, interpolation: str = "linear",
                 upsample: int = DEFAULT_UPSAMPLE, substeps: int = 1, state0=(0.0, 0.0, 0.0)) -> OscillatorSimulation:
        """Simulate the response to the force ``u`` for one parameter set.

        Parameters
        ----------
        params : Parameters or mapping
        u : array_like, shape (N,)
            Input force at the samples.
        dt : float
            Sample interval.
        t0 : float
            Time of the first sample.
        interpolation : {"linear", "zoh", "fourier", "bandlimited"}
            The input between samples (see the module notes).
        upsample, substeps : int
            The integration step is ``dt / (upsample * substeps)``; with
            ``fourier``/``bandlimited`` the input is interpolated to
            ``dt / upsample`` and held linearly between those points.
        state0 : (float, float, float)
            Initial ``(y, ydot, w)``.

        Returns
        -------
        OscillatorSimulation

        Examples
        --------
        >>> import numpy as np
        >>> from bayes_bw.models import get_oscillator
        >>> osc = get_oscillator("oscillator-bw")
        >>> p = osc.params(mass=2, damping=10, stiffness=5e4, alpha=5e4, beta=800, gamma=-1100, n=1)
        >>> t = np.arange(200) / 750
        >>> sim = osc.simulate(p, 50 * np.sin(2 * np.pi * 20 * t), 1 / 750)
        >>> sim.y.shape, sim.finite
        ((200,), True)
        """
        p = self.params(params)
        u, fine, h, steps, stride, hold = self._grid(u, dt, upsample, substeps, interpolation)
        s0 = [as_float(f"state0[{i}]", v) for i, v in enumerate(state0)]
        theta = self.kernel_theta(p.to_array())[0]
        y, v, z, a = _ok.simulate_components(self.code, theta, fine, h, steps, stride, hold, *s0)
        w_last = z[-1] - (0.0 if self.code == _kernels.BOUC_WEN else
                          float(p["c"] * np.sign(v[-1]) * abs(v[-1]) ** p["m"]))
        t = as_float("t0", t0) + dt * np.arange(u.shape[0])
        return OscillatorSimulation(t=t, u=u, y=y, ydot=v, yddot=a, z=z, finite=bool(np.all(np.isfinite(y))),
                                    state=(float(y[-1]), float(v[-1]), float(w_last)))

    def simulate_batch(self, thetas, u, dt, *, interpolation: str = "linear", upsample: int = DEFAULT_UPSAMPLE,
                       substeps: int = 1, state0=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Simulate many parameter sets in one compiled, parallel call.

        Parameters
        ----------
        thetas : array_like, shape (P, k)
            One parameter set per row, columns in ``param_names`` order; rows
            are not validated (a row that blows up gives NaN).
        u, dt, interpolation, upsample, substeps, state0
            As in :meth:`simulate`.

        Returns
        -------
        ndarray, shape (P, N)
            The displacement y of each parameter set.
        """
        try:
            th = np.asarray(thetas, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"thetas must be a numeric array of shape (P, {self.n_params})") from None
        if th.ndim != 2 or th.shape[1] != self.n_params:
            raise ValueError(
                f"thetas must have shape (P, {self.n_params}) with columns ({', '.join(self.param_names)}), "
                f"got shape {th.shape}"
            )
        u, fine, h, steps, stride, hold = self._grid(u, dt, upsample, substeps, interpolation)
        s0 = [as_float(f"state0[{i}]", v) for i, v in enumerate(state0)]
        return _ok.simulate_batch(self.code, self.kernel_theta(th), fine, h, steps, stride, hold, *s0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))


class BoucWenOscillator(Oscillator):
    """Oscillator with the Bouc--Wen restoring force of Eq. 2 (the Noël--Schoukens system)."""

    name = "oscillator-bw"
    hysteresis = BoucWen
    param_names = LINEAR_NAMES + BoucWen.param_names
    default_bounds = {k: _BOUNDS[k] for k in param_names}
    equations = ("mass yddot + damping ydot + stiffness y + z = u,  "
                 "zdot = alpha ydot - beta |ydot| |z|^(n-1) z - gamma ydot |z|^n        (Eq. 2)")


class GeneralizedBoucWenOscillator(Oscillator):
    """Oscillator with the restoring force of the present model, Eq. 6a--c."""

    name = "oscillator-present"
    hysteresis = GeneralizedBoucWen
    param_names = LINEAR_NAMES + GeneralizedBoucWen.param_names
    default_bounds = {k: _BOUNDS[k] for k in param_names}
    equations = "mass yddot + damping ydot + stiffness y + z = u,  z from Eq. 6a-c driven by ydot"


class CoupledBoucWenOscillator(Oscillator):
    """Oscillator with the restoring force of Eq. 5."""

    name = "oscillator-coupled"
    hysteresis = CoupledBoucWen
    param_names = LINEAR_NAMES + CoupledBoucWen.param_names
    default_bounds = {k: _BOUNDS[k] for k in param_names}
    equations = "mass yddot + damping ydot + stiffness y + z = u,  z from Eq. 5 driven by ydot"


#: Oscillators by command-line name.
OSCILLATORS: dict[str, type[Oscillator]] = {
    "oscillator-bw": BoucWenOscillator,
    "oscillator-present": GeneralizedBoucWenOscillator,
    "oscillator-coupled": CoupledBoucWenOscillator,
}


def get_oscillator(model) -> Oscillator:
    """An oscillator from an instance, a class or a name (``oscillator-bw``, ...)."""
    if isinstance(model, Oscillator):
        return model
    if isinstance(model, type) and issubclass(model, Oscillator):
        return model()
    if isinstance(model, str):
        key = model.strip().lower()
        if key in OSCILLATORS:
            return OSCILLATORS[key]()
        raise ValueError(f"unknown oscillator model {model!r}; expected one of {', '.join(OSCILLATORS)}")
    raise TypeError(f"model must be an Oscillator or one of {', '.join(OSCILLATORS)}, got {model!r}")


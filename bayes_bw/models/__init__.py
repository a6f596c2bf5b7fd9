"""Models of the restoring force and the compiled kernels that simulate them.

* :mod:`bayes_bw.models.hysteresis` -- the paper's hysteresis models (Eqs. 2, 5,
  6a--c), their parameters and bounds, driven by a displacement input;
* :mod:`bayes_bw.models._kernels` -- the compiled RK4 kernels they simulate
  through, batched over parameter sets.

* :mod:`bayes_bw.models.oscillator` -- force-driven oscillators
  ``mass yddot + damping ydot + stiffness y + z = u`` with z from each
  hysteresis model, and their kernels :mod:`bayes_bw.models._oscillator_kernels`.
  They take a force input, not a displacement, so they have their own registry
  (:data:`OSCILLATORS`, :func:`get_oscillator`) and are not in :data:`MODELS`
  (whose names the displacement-driven estimator and sampler accept).
"""

from . import _kernels, _oscillator_kernels
from .hysteresis import (
    MODELS,
    POSITIVE,
    RETRY_FACTOR,
    BoucWen,
    CoupledBoucWen,
    GeneralizedBoucWen,
    HysteresisModel,
    Parameters,
    Simulation,
    get_model,
    restoring_force,
    z_from_force,
)
from .oscillator import (
    OSCILLATORS,
    BoucWenOscillator,
    CoupledBoucWenOscillator,
    GeneralizedBoucWenOscillator,
    Oscillator,
    OscillatorSimulation,
    get_oscillator,
)

__all__ = [
    "Parameters",
    "HysteresisModel",
    "BoucWen",
    "CoupledBoucWen",
    "GeneralizedBoucWen",
    "Simulation",
    "get_model",
    "MODELS",
    "POSITIVE",
    "RETRY_FACTOR",
    "restoring_force",
    "z_from_force",
    "_kernels",
    "Oscillator",
    "BoucWenOscillator",
    "GeneralizedBoucWenOscillator",
    "CoupledBoucWenOscillator",
    "OscillatorSimulation",
    "OSCILLATORS",
    "get_oscillator",
    "_oscillator_kernels",
]

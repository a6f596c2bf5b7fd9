"""Models of the restoring force and the compiled kernels that simulate them.

* :mod:`bayes_bw.models.hysteresis` -- the paper's hysteresis models (Eqs. 2, 5,
  6a--c), their parameters and bounds, driven by a displacement input;
* :mod:`bayes_bw.models._kernels` -- the compiled RK4 kernels they simulate
  through, batched over parameter sets.

A new model family (for example a force-driven oscillator) goes in a module of
its own beside :mod:`~bayes_bw.models.hysteresis`, with its kernels beside
:mod:`~bayes_bw.models._kernels`, and registers its names in :data:`MODELS`.
"""

from . import _kernels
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
]

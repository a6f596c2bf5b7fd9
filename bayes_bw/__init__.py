"""bayes_bw: Bayesian parameter estimation of rate-dependent stick-slip hysteresis.

Models (Eqs. 2, 5, 6 of the reference paper), excitations, Eq. 15 synthetic
data and a compiled simulator; see the README for the estimator, the
posterior sampler and the command line ``bayes-bw``.
"""

import os

# The simulation kernels run in numba's OpenMP thread pool. With OpenMP's default
# (active) wait policy the idle workers spin between the sampler's short kernel
# calls; on a machine that is also running anything else that spinning costs
# ~7 ms per call (measured at load 2.9 on 2 cores: 8.0 ms -> 0.64 ms per call of
# 32 simulations with PASSIVE). Must be set before the OpenMP runtime loads; a
# value set by the user wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from ._version import __version__  # noqa: E402
from .data import Dataset, read_csv, relative_error_Ez, synthetic, write_csv
from .datasets import list_datasets, load_dataset
from .estimate import EstimateResult, MultistartResult, multistart  # bayes_bw.estimate.estimate: the fit
from .excitation import Excitation, detect_fundamental, harmonic, measured, rail_unevenness, swept_sine
from .models import (
    BoucWen,
    CoupledBoucWen,
    GeneralizedBoucWen,
    HysteresisModel,
    Parameters,
    get_model,
    restoring_force,
    z_from_force,
)

#: The canonical truth of Section 3.4.
CANONICAL_TRUTH = {"c": 0.05, "m": 0.6, "alpha": 1.0, "beta": 0.8, "gamma": 0.2, "n": 3.0}

__all__ = [
    "__version__",
    "CANONICAL_TRUTH",
    "multistart",
    "EstimateResult",
    "MultistartResult",
    "BoucWen",
    "CoupledBoucWen",
    "GeneralizedBoucWen",
    "HysteresisModel",
    "Parameters",
    "get_model",
    "restoring_force",
    "z_from_force",
    "Excitation",
    "harmonic",
    "swept_sine",
    "rail_unevenness",
    "measured",
    "detect_fundamental",
    "Dataset",
    "synthetic",
    "read_csv",
    "write_csv",
    "relative_error_Ez",
    "load_dataset",
    "list_datasets",
]

"""bayes_bw: Bayesian parameter estimation of rate-dependent stick-slip hysteresis.

Models (Eqs. 2, 5, 6 of the reference paper), excitations, Eq. 15 synthetic
data and a compiled simulator; see the README for the estimator, the
posterior sampler and the command line ``bayes-bw``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bayes_bw")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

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

"""Every call into arviz, in one module (written against arviz 0.23).

The rest of bayes_bw builds and reads :class:`arviz.InferenceData` only
through these functions, so a move to arviz 1.x (which reorganises the
package and renames summary columns) touches this file alone. The functions
take and return plain numpy arrays, pandas objects and dicts; the summary
columns are renamed to stable names (``hdi_low``, ``hdi_high``).

arviz 0.23 prints a ``FutureWarning`` about its coming refactor on import; it
is silenced here.
"""

from __future__ import annotations

import contextlib
import json
import warnings
from pathlib import Path

import numpy as np

from ._io import atomic_path, dumps_json

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    import arviz as az

__all__ = [
    "az",
    "InferenceData",
    "build_inference_data",
    "build_force_inference_data",
    "summary",
    "to_netcdf",
    "from_netcdf",
    "posterior_array",
    "loo",
    "compare",
    "psislw",
]

InferenceData = az.InferenceData

#: Summary columns, renamed from arviz's ``hdi_5%`` / ``hdi_95%`` style.
SUMMARY_COLUMNS = ("mean", "sd", "hdi_low", "hdi_high", "mcse_mean", "mcse_sd", "ess_bulk", "ess_tail", "r_hat")


def _jsonable_attrs(attrs: dict) -> dict:
    """netCDF attributes must be numbers, strings or 1-d arrays: encode the rest as JSON."""
    out = {}
    for k, v in attrs.items():
        if v is None:
            out[k] = "null"
        elif isinstance(v, (bool, np.bool_)):
            out[k] = int(v)
        elif isinstance(v, (int, float, str, np.integer, np.floating)):
            out[k] = v
        elif isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype.kind in "fiu":
            out[k] = v
        else:
            out[k] = dumps_json(v)
    return out


def build_inference_data(*, names, draws, log_prob, acceptance, z_obs, t, x, x_model=None,
                         log_likelihood=None, posterior_predictive=None, attrs=None, log_likelihood_draws=None):
    """Assemble an InferenceData from arrays shaped ``(chain, draw, ...)``.

    Parameters
    ----------
    names : sequence of str
        Names of the sampled coordinates (one posterior variable each).
    draws : ndarray, shape (C, D, len(names))
        Posterior draws; walkers are chains.
    log_prob : ndarray, shape (C, D)
        Log-posterior of each draw (``sample_stats.lp``).
    acceptance : ndarray, shape (C, D)
        Fraction of accepted proposals of each walker over the steps since the
        previous kept draw (``sample_stats.acceptance_rate``).
    z_obs : ndarray, shape (N,)
        Measured restoring force (``observed_data.z``).
    t, x : ndarray, shape (N,)
        Sample times and measured displacement (``constant_data``).
    x_model : ndarray, shape (N,), optional
        Displacement of the input model (``constant_data.x_model``).
    log_likelihood : ndarray, shape (C, D, N) or (C, len(log_likelihood_draws), N), optional
        Pointwise log-likelihood of ``z`` (``log_likelihood.z``).
    log_likelihood_draws : array of int, optional
        The draws (indices into D) ``log_likelihood`` holds, when it holds a
        thinned subset; its ``draw`` coordinate is then these indices.
    posterior_predictive : ndarray, shape (C, D, N), optional
        Predictive draws of the measured z (``posterior_predictive.z``).
    attrs : dict, optional
        Metadata; non-scalar values are stored as JSON strings.
    """
    draws = np.asarray(draws, dtype=float)
    posterior = {name: draws[:, :, i] for i, name in enumerate(names)}
    n = len(z_obs)
    coords = {"time": np.arange(n)}
    dims = {"z": ["time"], "t": ["time"], "x": ["time"], "x_model": ["time"]}
    constant = {"t": np.asarray(t, dtype=float), "x": np.asarray(x, dtype=float)}
    if x_model is not None:
        constant["x_model"] = np.asarray(x_model, dtype=float)
    kwargs = dict(
        posterior=posterior,
        sample_stats={"lp": np.asarray(log_prob, dtype=float), "acceptance_rate": np.asarray(acceptance, dtype=float)},
        observed_data={"z": np.asarray(z_obs, dtype=float)},
        constant_data=constant,
        coords=coords,
        dims=dims,
    )
    if log_likelihood is not None and log_likelihood_draws is None:
        kwargs["log_likelihood"] = {"z": np.asarray(log_likelihood)}
    if posterior_predictive is not None:
        kwargs["posterior_predictive"] = {"z": np.asarray(posterior_predictive)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        # walkers are the chains: a short run may have more chains than draws
        warnings.filterwarnings("ignore", message="More chains", category=UserWarning)
        idata = az.from_dict(**kwargs)
    if log_likelihood is not None and log_likelihood_draws is not None:
        import xarray as xr

        ll = np.asarray(log_likelihood)
        idata.add_groups({"log_likelihood": xr.Dataset(
            {"z": (("chain", "draw", "time"), ll)},
            coords={"chain": np.arange(ll.shape[0]), "draw": np.asarray(log_likelihood_draws, dtype=int),
                    "time": np.arange(n)})})
    idata.posterior.attrs.update(_jsonable_attrs(attrs or {}))
    return idata


def build_force_inference_data(*, names, draws, log_prob, acceptance, y_obs, t, u, attrs=None):
    """The InferenceData of a force-input record: ``observed_data.y``, ``constant_data`` ``t, u``.

    ``names``, ``draws``, ``log_prob``, ``acceptance`` and ``attrs`` as in
    :func:`build_inference_data`.
    """
    draws = np.asarray(draws, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.filterwarnings("ignore", message="More chains", category=UserWarning)
        idata = az.from_dict(
            posterior={name: draws[:, :, i] for i, name in enumerate(names)},
            sample_stats={"lp": np.asarray(log_prob, dtype=float),
                          "acceptance_rate": np.asarray(acceptance, dtype=float)},
            observed_data={"y": np.asarray(y_obs, dtype=float)},
            constant_data={"t": np.asarray(t, dtype=float), "u": np.asarray(u, dtype=float)},
            coords={"time": np.arange(len(y_obs))}, dims={"y": ["time"], "t": ["time"], "u": ["time"]})
    idata.posterior.attrs.update(_jsonable_attrs(attrs or {}))
    return idata


def add_group(idata, group: str, values: dict, dims: dict | None = None):
    """Add a group (e.g. ``posterior_predictive``) of ``(chain, draw, ...)`` arrays in place."""
    extra = az.from_dict(**{group: values}, coords={"time": idata.observed_data["time"].values},
                         dims=dims or {k: ["time"] for k in values})
    idata.extend(extra)
    return idata


@contextlib.contextmanager
def _without_numba():
    """arviz's numpy code path inside the block (its numba path is restored afterwards).

    arviz compiles its numba variance kernel (no cache) at the first ESS of
    a process: 0.6--2 s measured, inside the first convergence check that
    reaches R-hat and ESS, while its numpy path is as fast on arrays of this
    size (0.09 s against 0.10 s for the seven coordinates of a canonical
    check) and gives identical numbers.
    """
    flag = bool(getattr(az.Numba, "numba_flag", False))
    if flag:
        az.Numba.disable_numba()
    try:
        yield
    finally:
        if flag:
            az.Numba.enable_numba()


def summary(idata, names, hdi_prob: float = 0.9):
    """Posterior summary as a pandas DataFrame indexed by parameter name.

    Columns ``mean, sd, hdi_low, hdi_high, mcse_mean, mcse_sd, ess_bulk,
    ess_tail, r_hat`` (rank-normalised split R-hat and bulk/tail ESS of
    Vehtari et al. 2021, computed by arviz with each walker as a chain).
    """
    with warnings.catch_warnings(), _without_numba():
        warnings.simplefilter("ignore", FutureWarning)
        df = az.summary(idata, var_names=list(names), hdi_prob=hdi_prob, kind="all", round_to="none")
    lo = [c for c in df.columns if c.startswith("hdi_")]
    df = df.rename(columns={lo[0]: "hdi_low", lo[1]: "hdi_high"})
    return df[list(SUMMARY_COLUMNS)].astype(float)


def ess_bulk(idata, names) -> np.ndarray:
    """Bulk ESS per name."""
    e = az.ess(idata, var_names=list(names), method="bulk")
    return np.array([float(e[k]) for k in names])


def rhat(idata, names) -> np.ndarray:
    """Rank-normalised split R-hat per name."""
    r = az.rhat(idata, var_names=list(names))
    return np.array([float(r[k]) for k in names])


def ess_rhat(draws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bulk ESS and rank-normalised split R-hat of each coordinate.

    ``draws`` has shape ``(chain, draw, ndim)``; returns two arrays of shape (ndim,).
    """
    draws = np.asarray(draws, dtype=float)
    with warnings.catch_warnings(), _without_numba():
        warnings.filterwarnings("ignore", message="More chains", category=UserWarning)
        ess = np.array([float(az.ess(draws[:, :, i], method="bulk")) for i in range(draws.shape[2])])
        rh = np.array([float(az.rhat(draws[:, :, i])) for i in range(draws.shape[2])])
    return ess, rh


def posterior_array(idata, names) -> np.ndarray:
    """Posterior draws as an array of shape ``(chain, draw, len(names))``."""
    post = idata.posterior
    return np.stack([post[k].values for k in names], axis=-1)


def group_array(idata, group: str, var: str = "z"):
    """``idata.<group>.<var>`` as a numpy array, or None when absent."""
    if group not in idata.groups():
        return None
    return getattr(idata, group)[var].values


def constant(idata, var: str):
    """A ``constant_data`` / ``observed_data`` variable as a numpy array, or None."""
    for g in ("constant_data", "observed_data"):
        if g in idata.groups() and var in getattr(idata, g):
            return getattr(idata, g)[var].values
    return None


def attrs(idata) -> dict:
    """The posterior group's attributes, JSON strings decoded."""
    out = {}
    for k, v in idata.posterior.attrs.items():
        if isinstance(v, str):
            try:
                out[k] = json.loads(v)
                continue
            except json.JSONDecodeError:
                pass
        out[k] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def _loo_view(idata):
    """The posterior and the pointwise log-likelihood of ``idata`` in float64 (stored as float32; the sums of
    PSIS-LOO over N samples need double precision)."""
    return az.InferenceData(posterior=idata.posterior, log_likelihood=idata.log_likelihood.astype(float))


def loo(idata, pointwise: bool | None = None):
    """PSIS-LOO of ``log_likelihood.z`` (arviz ``loo``; ``pointwise=None``: arviz's default, which
    keeps ``loo_i`` and ``pareto_k``), computed in float64."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return az.loo(_loo_view(idata), var_name="z", pointwise=pointwise)


def compare(idatas: dict, ic: str = "loo"):
    """arviz ``compare`` of several fits (``name -> InferenceData`` with ``log_likelihood.z``).

    Returns arviz's DataFrame, best model first (columns ``rank, elpd_loo,
    p_loo, elpd_diff, weight, se, dse, warning, scale``).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.filterwarnings("ignore", message="Estimated shape parameter", category=UserWarning)
        # the model weights take log(0) / exp(large) when the elpd gaps are large (weights 0 and 1)
        warnings.filterwarnings("ignore", message="divide by zero", category=RuntimeWarning)
        warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning)
        return az.compare({k: _loo_view(v) for k, v in idatas.items()}, ic=ic, var_name="z")


def psislw(log_ratios: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pareto-smoothed importance sampling (arviz ``psislw``, ``reff=1``) of log ratios of shape (..., S).

    Returns the normalised smoothed log weights (same shape) and the Pareto k of each row (shape (...)).
    """
    lr = np.asarray(log_ratios, dtype=float)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.filterwarnings("ignore", message="Estimated shape parameter", category=UserWarning)
        warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning)
        lw, k = az.psislw(lr - np.max(lr, axis=-1, keepdims=True))
    return np.asarray(lw, dtype=float), np.asarray(k, dtype=float)


def to_netcdf(idata, path) -> Path:
    """Write ``idata`` to ``path`` atomically (temporary file in the same folder, then ``os.replace``)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        idata.to_netcdf(str(tmp))
    return path


def from_netcdf(path):
    """Read an InferenceData written by :func:`to_netcdf` (loaded into memory)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"posterior file not found: {str(path)!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        idata = az.from_netcdf(path)
        idata.load() if hasattr(idata, "load") else None
    return idata

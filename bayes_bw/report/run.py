"""Reading a run directory back: :func:`load_run` and :class:`RunRecord`.

A run directory may come from someone else, so every file is treated as
untrusted: JSON files must hold objects of the expected shape, the record
must be complete, only regular PNG files inside the directory are embedded,
and the likelihood the run recorded is validated before it is shown.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _arviz
from ..data import Dataset, read_csv, relative_error_Ez
from ..models import get_model

__all__ = ["RunRecord", "load_run", "N_PREDICTIVE"]

#: Posterior draws simulated for the predictive band and its statistics.
N_PREDICTIVE = 400
#: The first bytes of every PNG file.
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: Largest PNG embedded from the run directory (bytes).
MAX_PNG_BYTES = 50_000_000
#: Longest likelihood field shown (characters).
MAX_LIKELIHOOD_TEXT = 500
#: Fields of the likelihood record (``LogPosterior.describe()``, attribute ``likelihood`` of posterior.nc).
LIKELIHOOD_KEYS = ("name", "formula", "noise")


@dataclass(eq=False)
class RunRecord:
    """A run directory, read back: everything the report shows.

    Attributes
    ----------
    directory : Path
    idata : arviz.InferenceData
        ``posterior.nc``.
    attrs : dict
        Run metadata (model, names, tau, burn, thin, acceptance per walker, seed, ...).
    names : tuple of str
        Sampled coordinates (the model's parameters, then ``eps`` unless fixed).
    model : HysteresisModel
    summary : dict
        ``summary.json`` (recomputed from ``posterior.nc`` when absent).
    estimate : dict or None
        ``estimate.json`` (written by ``bayes-bw fit``).
    data : Dataset
        The record the run conditioned on.
    data_source : str
        Where ``data`` came from (the run directory, or a dataset checked to
        hold the same t, x, z).
    draws : ndarray, shape (n_walkers, n_draws, ndim)
        Kept draws.
    result : PosteriorResult or None
        The run rebuilt for simulation (None when its input model cannot be
        rebuilt from the run directory; ``note`` says why).
    note : str
    files : dict
        ``name -> size in bytes`` of the regular files of the directory.
    shown_as : Path or None
        The directory named in the report (default ``directory``; ``bayes-bw
        fit`` reads the run from its staging directory before moving it here).
    """

    directory: Path
    idata: Any
    attrs: dict
    names: tuple
    model: Any
    summary: dict
    estimate: dict | None
    data: Dataset
    data_source: str
    draws: np.ndarray
    result: Any = None
    note: str = ""
    files: dict = field(default_factory=dict)
    shown_as: Path | None = None
    x_model: Any = None
    _predictive: Any = field(default=None, repr=False)

    def predictive_stats(self) -> dict | None:
        """Posterior-predictive statistics (E_z, band, coverage), computed once; None without an input model."""
        if self._predictive is None:
            self._predictive = _predictive_stats(self) or {}
        return self._predictive or None

    @property
    def truth(self) -> np.ndarray | None:
        """True values of the sampled coordinates (``eps``: NaN when unknown), or None."""
        p = self.data.true_params(self.model) if self.data.truth else None
        if p is None:
            return None
        vals = list(p.to_array())
        if "eps" in self.names:
            e = self.data.truth.get("eps")
            vals.append(float(e) if e else np.nan)
        return np.array(vals, dtype=float)

    def prior_bounds(self) -> dict[str, tuple[float, float, str]]:
        """``name -> (low, high, kind)`` of the prior of every sampled coordinate."""
        prior = self.attrs.get("prior")
        bounds = (prior.get("bounds") if isinstance(prior, dict) else None) or {}
        out = {}
        for name in self.names:
            b = bounds.get(name) if isinstance(bounds, dict) else None
            if isinstance(b, dict):
                try:
                    out[name] = (float(b["low"]), float(b["high"]), str(b.get("kind", "uniform")))
                except (KeyError, TypeError, ValueError):
                    continue
        return out

    def likelihood(self) -> tuple[dict | None, str]:
        """The likelihood the run recorded (``name``, ``formula``, ``noise``), or ``(None, why not)``.

        Read from the ``likelihood`` attribute of ``posterior.nc`` (the JSON of
        ``LogPosterior.describe()``), validated: an object whose three fields
        are strings of at most :data:`MAX_LIKELIHOOD_TEXT` characters.
        """
        raw = self.attrs.get("likelihood")
        if raw is None:
            return None, "this run does not record its likelihood (it was written before runs stored it)"
        if isinstance(raw, str):
            try:
                raw = json.loads(raw)
            except json.JSONDecodeError:
                return None, "the likelihood recorded by this run is not valid JSON"
        if not isinstance(raw, dict):
            return None, "the likelihood recorded by this run is not an object"
        out = {}
        for key in LIKELIHOOD_KEYS:
            v = raw.get(key)
            if not isinstance(v, str) or not v.strip() or len(v) > MAX_LIKELIHOOD_TEXT:
                return None, f"the likelihood recorded by this run has no valid {key!r} field"
            out[key] = v.strip()
        return out, ""

    def png(self, name: str) -> tuple[bytes | None, str]:
        """The bytes of the PNG file ``name`` of the run directory, or ``(None, why not)``.

        Only a regular file (not a symlink) directly inside the directory,
        starting with the PNG signature and at most :data:`MAX_PNG_BYTES` long,
        is read.
        """
        p = self.directory / name
        if not p.exists() and not p.is_symlink():
            return None, f"the run directory has no {name}"
        if p.is_symlink() or not p.is_file() or p.resolve().parent != self.directory.resolve():
            return None, f"{name} in the run directory is not a regular file, so it is not embedded"
        if p.stat().st_size > MAX_PNG_BYTES:
            return None, f"{name} in the run directory is larger than {MAX_PNG_BYTES // 1_000_000} MB"
        data = p.read_bytes()
        if not data.startswith(PNG_MAGIC):
            return None, f"{name} in the run directory is not a PNG file, so it is not embedded"
        return data, ""


def _as_scalar(v):
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return v.item()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _read_json_object(path: Path) -> dict:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{str(path)!r} is not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{str(path)!r} must hold a JSON object, got {type(obj).__name__}")
    return obj


def _check_summary(summary: dict, names, path: Path) -> dict:
    params = summary.get("params")
    if not isinstance(params, dict):
        raise ValueError(f"{str(path)!r} lacks the object 'params' of a bayes_bw summary")
    for n in names:
        row = params.get(n)
        if not isinstance(row, dict):
            raise ValueError(f"{str(path)!r} has no summary of the sampled coordinate {n!r}")
        for key in ("mean", "sd", "hdi_low", "hdi_high", "mcse_mean", "ess_bulk", "ess_tail", "r_hat", "tau"):
            v = row.get(key)
            if v is None:  # null (a NaN written as valid JSON) or absent
                row[key] = math.nan
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{str(path)!r}: params.{n}.{key} must be a number, got {v!r}")
    return summary


def _same_record(data: Dataset, t, x, z) -> bool:
    """Same t, x, z to 12 significant digits (a regenerated record may differ in the last bit)."""
    if data.n_samples != t.size:
        return False
    return all(np.allclose(a, b, rtol=1e-12, atol=1e-12 * max(float(np.max(np.abs(b))), 1e-300))
               for a, b in ((data.t, t), (data.x, x), (data.z, z)))


def _match_data(data, attrs, t, x, z) -> tuple[Dataset, str]:
    """The Dataset of the run: the one given (checked), a bundled one of the same name and values, or bare."""
    name = str(attrs.get("data_name") or "")
    if data is not None:
        if isinstance(data, (str, Path)):
            data = read_csv(data)
        if not isinstance(data, Dataset):
            raise TypeError(f"data must be a Dataset or the path of a CSV file, got {type(data).__name__}")
        if not _same_record(data, t, x, z):
            raise ValueError(f"data {data.name or '(unnamed)'!r} do not match the record of the run "
                             f"(t, x or z differ); pass the dataset the run was sampled on")
        return data, f"{data.name or 'the given dataset'} (checked: same t, x, z as the run)"
    if name:
        from ..datasets import list_datasets, load_dataset

        if name in list_datasets():
            bundled = load_dataset(name)
            if _same_record(bundled, t, x, z):
                return bundled, f"bundled dataset {name} (checked: same t, x, z as the run)"
            return (Dataset(t=t, x=x, z=z, name=name),
                    f"the run directory; the bundled dataset {name} holds other values, so its truth is not shown")
    return Dataset(t=t, x=x, z=z, name=name), "the run directory (no truth or units recorded there)"


def _rebuild_input_model(data: Dataset, info: dict, x_model):
    """The excitation the run conditioned on, rebuilt from ``input_model`` info; None if it cannot be."""
    from ..input_model import rebuild_input_model

    try:
        exc = rebuild_input_model(data, info)
    except (TypeError, ValueError) as err:
        return None, str(err)
    if x_model is not None:
        scale = max(float(np.max(np.abs(x_model))), 1e-300)
        if not np.allclose(exc.x, x_model, rtol=0, atol=1e-9 * scale):
            return None, "the rebuilt input model differs from the one stored in the run"
    return exc, ""


def _rebuild_result(run: RunRecord, x_model):
    """A PosteriorResult for the plots and the predictive (chain and start are not stored)."""
    from ..likelihood import LogPosterior, Prior, noise_model
    from ..sampler import PosteriorResult

    a = run.attrs
    info = a.get("input_model")
    exc, note = _rebuild_input_model(run.data, dict(info) if isinstance(info, dict) else {}, x_model)
    if exc is None:
        return None, note
    prior_d = a.get("prior") if isinstance(a.get("prior"), dict) else {}
    eps_fixed = _as_scalar(a.get("eps_fixed"))
    try:
        bounds = {k: (v["low"], v["high"], v.get("kind", "uniform"))
                  for k, v in (prior_d.get("bounds") or {}).items()}
        noise_name = str(a.get("noise", prior_d.get("noise", "eq15")) or "eq15")
        sigma0 = float(a["sigma0"]) if noise_name == "eq15" else None
        noise = noise_model(noise_name, run.data.z, sigma0=sigma0)
        prior = Prior(run.model, priors=bounds, constraints=list(prior_d.get("constraints") or []),
                      eps=eps_fixed, noise=noise)
        lp = LogPosterior(run.model, exc, run.data.z, prior, z0=float(a.get("z0", 0.0) or 0.0), noise=noise,
                          warmup=float(a.get("warmup", 0.0) or 0.0))
        acc = np.asarray(a.get("acceptance", []), dtype=float)
        tau = np.asarray(a.get("tau", [np.nan] * len(run.names)), dtype=float)
        res = PosteriorResult(
            idata=run.idata, names=tuple(run.names), model=run.model, log_posterior=lp, chain=None, log_prob=None,
            tau=tau, burn=int(a.get("burn", 0)), thin=int(a.get("thin", 1)), n_steps=int(a.get("n_steps", 0)),
            n_walkers=int(a.get("n_walkers", 0)), acceptance=acc, converged=bool(a.get("converged", False)),
            message=str(a.get("message", "")), wall_s=float(a.get("wall_s", float("nan"))), start=None,
            start_source=str(a.get("start", "")), seed=_as_scalar(a.get("seed")), data=run.data,
        )
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        return None, f"the log-posterior could not be rebuilt ({err})"
    if tuple(lp.names) != tuple(run.names):
        return None, f"the rebuilt prior samples {lp.names}, the run {run.names}"
    return res, ""


def _summary_from_posterior(idata, attrs, names) -> dict:
    """The summary of ``summary.json``, recomputed from ``posterior.nc`` (same function, same draws)."""
    hdi = float(attrs.get("hdi_prob", 0.9))
    df = _arviz.summary(idata, names, hdi_prob=hdi)
    tau = np.asarray(attrs.get("tau", [np.nan] * len(names)), dtype=float)
    return {
        "params": {n: {**{k: float(df.loc[n, k]) for k in df.columns}, "tau": float(tau[i])}
                   for i, n in enumerate(names)},
        "hdi_prob": hdi,
        "acceptance": float(np.mean(attrs.get("acceptance", [np.nan]))),
    }


def _read_posterior(directory: Path):
    nc = directory / "posterior.nc"
    if not nc.is_file():
        raise FileNotFoundError(f"{str(directory)!r} has no posterior.nc; write a run directory with "
                                "`bayes-bw sample DATA.csv -o RUN_DIR` or `bayes-bw fit -o RUN_DIR`")
    try:
        idata = _arviz.from_netcdf(nc)
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{str(nc)!r} is not a readable posterior file: {err}") from None
    attrs = {k: _as_scalar(v) for k, v in _arviz.attrs(idata).items()}
    if attrs.get("kind") == "oscillator-posterior":  # read by report.oscillator
        return idata, attrs, (), None
    for key in ("names", "model"):
        if key not in attrs:
            raise ValueError(f"{str(nc)!r} lacks the run attribute {key!r}; it was not written by bayes_bw")
    names = attrs["names"]
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{str(nc)!r}: the run attribute 'names' must be a list of coordinate names")
    record = [_arviz.constant(idata, v) for v in ("t", "x", "z")]
    if any(r is None for r in record):
        raise ValueError(f"{str(nc)!r} lacks the record t, x, z (constant_data / observed_data)")
    return idata, attrs, tuple(names), [np.asarray(r, float) for r in record]


def load_run(run_dir, data=None, *, shown_as=None) -> RunRecord:
    """Read a run directory written by ``bayes-bw sample`` / ``bayes-bw fit``.

    An oscillator run (``bayes-bw fit --model oscillator-*``) is read by
    :func:`bayes_bw.report.oscillator.load_oscillator_run`.

    Parameters
    ----------
    run_dir : str or Path
        Directory holding ``posterior.nc`` (and usually ``summary.json``,
        ``estimate.json`` and the PNG plots).
    data : Dataset or path, optional
        The record the run was sampled on, for its truth and units; it must
        hold the same t, x and z as the run. Default: the bundled dataset of
        the run's data name when it holds the same values, else the bare record
        stored in the run.
    shown_as : str or Path, optional
        The directory the report names (default ``run_dir``).

    Returns
    -------
    RunRecord

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` or its ``posterior.nc`` does not exist.
    ValueError
        If a file of the run cannot be read, or ``data`` is not the run's record.
    """
    directory = Path(run_dir)
    if not directory.exists():
        raise FileNotFoundError(f"run directory not found: {str(directory)!r}")
    if not directory.is_dir():
        raise ValueError(f"RUN_DIR must be a directory written by `bayes-bw sample` or `bayes-bw fit`, "
                         f"got the file {str(directory)!r}")
    idata, attrs, names, record = _read_posterior(directory)
    if record is None:
        if data is not None:
            raise ValueError(f"{str(directory)!r} is an oscillator run, which stores its own record; "
                             "data cannot be given")
        from .oscillator import load_oscillator_run

        return load_oscillator_run(directory, shown_as=shown_as)
    t, x, z = record
    try:
        model = get_model(attrs["model"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"{str(directory / 'posterior.nc')!r}: unknown model: {err}") from None
    dataset, source = _match_data(data, attrs, t, x, z)
    try:
        draws = _arviz.posterior_array(idata, names)
    except KeyError as err:
        raise ValueError(f"{str(directory / 'posterior.nc')!r} lacks the draws of {err}") from None
    summ_path = directory / "summary.json"
    if summ_path.is_file():
        summary = _check_summary(_read_json_object(summ_path), names, summ_path)
    else:
        summary = _summary_from_posterior(idata, attrs, names)
    est_path = directory / "estimate.json"
    estimate = _read_json_object(est_path) if est_path.is_file() else None
    files = {p.name: p.lstat().st_size for p in sorted(directory.iterdir())
             if p.is_file() and not p.is_symlink() and not p.name.startswith(".")}
    run = RunRecord(directory=directory, idata=idata, attrs=attrs, names=names, model=model, summary=summary,
                    estimate=estimate, data=dataset, data_source=source, draws=draws, files=files,
                    shown_as=Path(shown_as) if shown_as is not None else None)
    run.x_model = _arviz.constant(idata, "x_model")
    run.result, run.note = _rebuild_result(run, run.x_model)
    return run


def _predictive_stats(run: RunRecord, prob: float = 0.9) -> dict | None:
    """E_z (Eq. 16) of the posterior-mean prediction, the noise it expects, and the predictive band."""
    res = run.result
    if res is None:
        return None
    lp = res.log_posterior
    flat = run.draws.reshape(-1, run.draws.shape[-1])
    mean = flat.mean(axis=0)
    z = run.data.z
    z_mean = lp.simulate(mean[None])[0]
    out: dict[str, Any] = {"n": int(z.size), "z_mean": z_mean}
    if not np.all(np.isfinite(z_mean)):
        out["E_z"] = math.inf
        return out
    out["E_z"] = relative_error_Ez(z, z_mean)
    _, pars = lp.split(mean[None])
    sd = np.sqrt(lp.variance(z_mean, pars)[0])
    out["sd_mean"] = sd
    out["E_z_noise"] = math.sqrt(float(np.sum(sd**2)) / float(np.sum(z**2)))
    out["noise"] = lp.noise.name
    out["noise_mean"] = {name: float(v) for name, v in zip(lp.noise.param_names, pars[0])}
    out["eps_mean"] = out["noise_mean"].get("eps")
    out["residual"] = z - z_mean
    if run.data.z_true is not None:
        out["E_z_truth"] = relative_error_Ez(run.data.z_true, z_mean)
    pred = res.predictive(n_draws=N_PREDICTIVE, seed=0)
    pred = pred[np.all(np.isfinite(pred), axis=1)]
    if pred.shape[0] >= 10:
        lo, hi = np.quantile(pred, [0.5 * (1 - prob), 0.5 * (1 + prob)], axis=0)
        out.update(lo=lo, hi=hi, coverage=float(np.mean((z >= lo) & (z <= hi))), n_pred=int(pred.shape[0]))
    return out

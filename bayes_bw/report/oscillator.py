"""Run directories of force-driven oscillators: reading one back, and its report.

``bayes-bw fit DATA --model oscillator-bw -o RUN`` writes a run directory with
:meth:`bayes_bw.oscillator_posterior.OscillatorPosterior.save`. :func:`load_oscillator_run`
reads it back into an :class:`OscillatorRunRecord` (a :class:`~bayes_bw.report.RunRecord`,
so the diagnostics and the report's sections work on it unchanged), treating
every file as untrusted: the run attributes of ``posterior.nc`` must name a
known oscillator, its sampled and fixed parameters, a positive noise sd, a
known noise model (``fixed``, ``additive``, ``mixed``, ``eq15``) with exactly
its parameters and a positive prior scale or floor, and valid simulation
settings (a run written before runs stored their noise model is read as
``fixed``); the draws and the record must be finite arrays of
the right shapes. :func:`build_oscillator_context` fills the report's template
(``templates/report.html.j2``, the same page as every run) with the
oscillator's data, estimate, predictive band of y and z--y loop; the summary,
diagnostics, corner plot, traces, chain, correlation, prior and run sections
are the hysteresis report's own.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .. import _arviz
from .._format import NA, label, num, pc, short, val
from ..force_record import ForceRecord
from .context import _cell, _corner, _diagnostics, _figure, _kv, _run, _summary, _table, _traces, _truth
from .details import build_details
from .figures import _style, png_bytes
from .run import RunRecord, _as_scalar, _check_summary, _read_json_object, _summary_from_posterior

__all__ = ["OscillatorRunRecord", "load_oscillator_run", "build_oscillator_context", "is_oscillator_run",
           "RUN_KIND", "MAX_UPSAMPLE", "MAX_SUBSTEPS"]

#: ``kind`` attribute of an oscillator run's posterior.nc.
RUN_KIND = "oscillator-posterior"
#: Largest integration settings accepted from a run directory.
MAX_UPSAMPLE = 1000
MAX_SUBSTEPS = 100
#: Prediction band mass.
PROB = 0.9


@dataclass(eq=False)
class OscillatorRunRecord(RunRecord):
    """An oscillator run directory, read back (``data`` is the :class:`~bayes_bw.force_record.ForceRecord`).

    Extra attributes: ``fixed`` (values of the parameters not sampled),
    ``noise_sd`` (the sd of ``fixed`` noise; the fit's estimate otherwise),
    ``noise`` (the :class:`~bayes_bw.likelihood.noise.NoiseModel` whose
    parameters, the last of ``names``, were sampled, or None for ``fixed``),
    ``sim_kw`` (``interpolation``, ``upsample``, ``substeps``) and ``fit``
    (``estimate.json`` as written, or None).
    """

    fixed: dict | None = None
    noise_sd: float = math.nan
    sim_kw: dict | None = None
    fit: dict | None = None
    noise: object = None

    @property
    def noise_name(self) -> str:
        return "fixed" if self.noise is None else self.noise.name

    @property
    def n_theta(self) -> int:
        """Sampled model parameters (the first of ``names``)."""
        return len(self.names) - (0 if self.noise is None else len(self.noise.param_names))

    @property
    def truth(self) -> np.ndarray | None:
        from ..oscillator_posterior import truth_of

        return truth_of(self.data.truth, self.model.name, self.names, self.noise_name)

    def sigma_shown(self) -> float:
        """The noise sd to show: the posterior mean of a sampled ``sigma``, else the fixed (or estimated) sd."""
        if "sigma" in self.names:
            return float(np.mean(self.draws[..., self.names.index("sigma")]))
        return self.noise_sd

    def full_rows(self, flat: np.ndarray) -> np.ndarray:
        """Rows of every parameter (``model.param_names`` order) from rows of the sampled ones."""
        flat = np.atleast_2d(flat)
        rows = np.empty((flat.shape[0], self.model.n_params))
        for j, k in enumerate(self.model.param_names):
            rows[:, j] = self.fixed[k] if k in self.fixed else flat[:, self.names.index(k)]
        return rows

    def posterior_mean_params(self):
        """The posterior mean of the sampled parameters with the fixed ones, as validated Parameters."""
        return self.model.params(self.full_rows(self.draws.reshape(-1, len(self.names)).mean(axis=0))[0])

    def draw_subset(self, n_draws: int | None = 400, seed: int | None = 0) -> np.ndarray:
        """A seeded random subset of ``n_draws`` kept draws (all when None), rows of every sampled coordinate."""
        flat = self.draws.reshape(-1, len(self.names))
        if n_draws is not None and n_draws < flat.shape[0]:
            flat = flat[np.random.default_rng(seed).choice(flat.shape[0], n_draws, replace=False)]
        return flat

    def parameter_rows(self, n_draws: int | None = 400, seed: int | None = 0) -> np.ndarray:
        """Full rows of a seeded random subset of ``n_draws`` kept draws (all when None)."""
        return self.full_rows(self.draw_subset(n_draws, seed))

    def predict(self, u, dt, *, periodic: bool = False, interpolation: str | None = None,
                n_draws: int | None = 400, seed: int | None = 0, prob: float = PROB):
        """``(y, lo, hi, n_used)``: y at the posterior mean and the ``prob`` posterior-predictive band
        (simulated y of ``n_draws`` kept draws plus the likelihood's noise: drawn with each draw's sampled
        noise parameters, or of sd ``noise_sd`` when it was fixed)."""
        from ..oscillator_fit import predict
        from ..oscillator_posterior import predictive_band

        kw = dict(self.sim_kw)
        if interpolation is not None:
            kw["interpolation"] = interpolation
        elif periodic:
            kw["interpolation"] = "fourier"
        y = predict(self.posterior_mean_params(), u, dt, periodic=periodic, model=self.model.name,
                    interpolation=kw["interpolation"], upsample=kw["upsample"], substeps=kw["substeps"])
        sub = self.draw_subset(n_draws, seed)
        lo, hi, used = predictive_band(self.model, self.full_rows(sub), u, dt, self.noise_sd, periodic=periodic,
                                       sim_kw=kw, seed=seed, prob=prob, noise_model=self.noise,
                                       noise_pars=sub[:, self.n_theta:])
        return y, lo, hi, used

    def predictive_stats(self) -> dict | None:
        """The band on the run's own record: coverage of the measured y, residuals of the posterior mean."""
        if self._predictive is None:
            rec = self.data
            try:
                y, lo, hi, used = self.predict(rec.u, rec.dt)
            except ValueError as err:
                self.note = f"the posterior predictive could not be simulated ({err})"
                self._predictive = {}
                return None
            r = rec.y - y
            self._predictive = {"n": int(rec.n_samples), "y_mean": y, "lo": lo, "hi": hi, "n_pred": used,
                                "coverage": float(np.mean((rec.y >= lo) & (rec.y <= hi))), "residual": r,
                                "rms": float(np.sqrt(np.mean(r**2))), "residual_name": "y − ŷ"}
        return self._predictive or None


def is_oscillator_run(attrs: dict) -> bool:
    """Whether the run attributes of a posterior.nc are those of an oscillator run."""
    return attrs.get("kind") == RUN_KIND


def _finite_vector(name: str, v, n: int | None, path) -> np.ndarray:
    a = np.asarray(v, dtype=float) if v is not None else None
    if a is None or a.ndim != 1 or a.size < 2 or (n is not None and a.size != n) or not np.all(np.isfinite(a)):
        raise ValueError(f"{str(path)!r}: the record's {name} must be a finite 1-d array"
                         + (f" of {n} samples" if n is not None else " of at least 2 samples"))
    return a


def _check_settings(attrs: dict, model, path) -> tuple[tuple, dict, float, dict]:
    """Validated names, fixed values, noise sd and simulation settings of the run attributes."""
    from ..models.oscillator import INTERPOLATIONS

    names = attrs.get("names")
    if (not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names)
            or len(set(names)) != len(names) or any(n not in model.param_names for n in names)):
        raise ValueError(f"{str(path)!r}: 'names' must list distinct parameters of {model.name} "
                         f"({', '.join(model.param_names)}), got {names!r:.200}")
    fixed = attrs.get("fixed") if isinstance(attrs.get("fixed"), dict) else None
    rest = [k for k in model.param_names if k not in names]
    if fixed is None or sorted(fixed) != sorted(rest):
        raise ValueError(f"{str(path)!r}: 'fixed' must give the values of exactly {rest}, got {fixed!r:.200}")
    for k, v in fixed.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{str(path)!r}: fixed value of {k!r} must be a finite number, got {v!r}")
    sd = _as_scalar(attrs.get("noise_sd"))
    if isinstance(sd, bool) or not isinstance(sd, (int, float)) or not (math.isfinite(sd) and sd > 0):
        raise ValueError(f"{str(path)!r}: 'noise_sd' must be a finite number > 0, got {sd!r}")
    sim = attrs.get("simulation")
    ok = (isinstance(sim, dict) and sim.get("interpolation") in INTERPOLATIONS
          and all(isinstance(sim.get(k), int) and not isinstance(sim.get(k), bool) and 1 <= sim[k] <= hi
                  for k, hi in (("upsample", MAX_UPSAMPLE), ("substeps", MAX_SUBSTEPS))))
    if not ok:
        raise ValueError(f"{str(path)!r}: 'simulation' must hold interpolation (one of {', '.join(INTERPOLATIONS)}), "
                         f"upsample (1-{MAX_UPSAMPLE}) and substeps (1-{MAX_SUBSTEPS}), got {sim!r:.200}")
    sim_kw = {"interpolation": sim["interpolation"], "upsample": sim["upsample"], "substeps": sim["substeps"]}
    return tuple(names), {k: float(v) for k, v in fixed.items()}, float(sd), sim_kw


def _check_noise(attrs: dict, names: tuple, path):
    """The validated noise model of the run attributes (None for ``fixed``) and the names of its parameters."""
    from ..likelihood.noise import NOISE_MODELS
    from ..oscillator_posterior import OSCILLATOR_NOISE

    raw = attrs.get("noise")
    if raw is None and "noise_names" not in attrs:
        return None, ()  # written before runs stored their noise model: the fixed sd
    if not isinstance(raw, dict) or raw.get("name") not in OSCILLATOR_NOISE:
        raise ValueError(f"{str(path)!r}: 'noise' must be an object whose name is one of "
                         f"{', '.join(OSCILLATOR_NOISE)}, got {raw!r:.200}")
    name = raw["name"]
    expected = [] if name == "fixed" else list(NOISE_MODELS[name].param_names)
    if raw.get("parameters") != expected or attrs.get("noise_names") != expected:
        raise ValueError(f"{str(path)!r}: the {name} noise samples exactly {expected}, got parameters "
                         f"{raw.get('parameters')!r:.100} and noise_names {attrs.get('noise_names')!r:.100}")
    if set(expected) & set(names):
        raise ValueError(f"{str(path)!r}: 'names' must not hold the noise parameters {expected}")
    if name == "fixed":
        return None, ()
    key = "sigma0" if name == "eq15" else "scale"
    v = raw.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise ValueError(f"{str(path)!r}: the {key} of the {name} noise must be a finite number > 0, got {v!r:.100}")
    return NOISE_MODELS[name](float(v)), tuple(expected)


def _read_record(idata, attrs: dict, nc: Path) -> ForceRecord:
    t = _finite_vector("t", _arviz.constant(idata, "t"), None, nc)
    u = _finite_vector("u", _arviz.constant(idata, "u"), t.size, nc)
    y = _finite_vector("y", _arviz.constant(idata, "y"), t.size, nc)
    ps = _as_scalar(attrs.get("period_samples"))
    if ps is not None and (isinstance(ps, bool) or not isinstance(ps, int) or ps < 2):
        raise ValueError(f"{str(nc)!r}: 'period_samples' must be an integer >= 2 or null, got {ps!r}")
    truth = attrs.get("truth") if isinstance(attrs.get("truth"), dict) else None
    units = attrs.get("units") if isinstance(attrs.get("units"), dict) else {}
    try:
        return ForceRecord(t=t, u=u, y=y, period_samples=ps, truth=truth, units=units,
                           name=str(attrs.get("data_name") or "record")[:200])
    except ValueError as err:
        raise ValueError(f"{str(nc)!r}: the stored record is not valid: {err}") from None


def _read_estimate(directory: Path, names) -> tuple[dict | None, dict | None]:
    """``(estimate.json as written, its view for the report's sections)``; both None when absent."""
    path = directory / "estimate.json"
    if not path.is_file():
        return None, None
    raw = _read_json_object(path)
    if raw.get("kind") != "oscillator-estimate" or not isinstance(raw.get("params"), dict):
        raise ValueError(f"{str(path)!r} is not an oscillator estimate (expected kind 'oscillator-estimate' "
                         "and an object 'params')")
    se = raw.get("stderr") if isinstance(raw.get("stderr"), dict) else {}
    view = {"params": {k: v for k, v in raw["params"].items() if isinstance(v, (int, float))},
            "std": {k: v for k, v in se.items() if isinstance(v, (int, float))},
            "converged": bool(raw.get("success")), "message": str(raw.get("message", ""))[:500]}
    return raw, view


def load_oscillator_run(run_dir, *, shown_as=None) -> OscillatorRunRecord:
    """Read an oscillator run directory (``bayes-bw fit DATA --model oscillator-* -o RUN_DIR``).

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` or its ``posterior.nc`` does not exist.
    ValueError
        If a file of the run is not what an oscillator run writes (named, with what was expected).
    """
    from ..models.oscillator import get_oscillator

    directory = Path(run_dir)
    if not directory.exists():
        raise FileNotFoundError(f"run directory not found: {str(directory)!r}")
    if not directory.is_dir():
        raise ValueError(f"RUN_DIR must be a run directory, got the file {str(directory)!r}")
    nc = directory / "posterior.nc"
    if not nc.is_file():
        raise FileNotFoundError(f"{str(directory)!r} has no posterior.nc; write an oscillator run with "
                                "`bayes-bw fit DATA.csv --model oscillator-bw -o RUN_DIR`")
    try:
        idata = _arviz.from_netcdf(nc)
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{str(nc)!r} is not a readable posterior file: {err}") from None
    attrs = {k: _as_scalar(v) for k, v in _arviz.attrs(idata).items()}
    if not is_oscillator_run(attrs):
        raise ValueError(f"{str(nc)!r} is not an oscillator run (attribute kind {attrs.get('kind')!r}, expected "
                         f"{RUN_KIND!r}); give a run directory written by `bayes-bw fit --model oscillator-*`")
    try:
        model = get_oscillator(attrs.get("model"))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{str(nc)!r}: unknown oscillator model: {err}") from None
    names, fixed, sd, sim_kw = _check_settings(attrs, model, nc)
    noise, noise_names = _check_noise(attrs, names, nc)
    names = names + noise_names
    try:
        draws = np.asarray(_arviz.posterior_array(idata, names), dtype=float)
    except KeyError as err:
        raise ValueError(f"{str(nc)!r} lacks the draws of {err}") from None
    if draws.ndim != 3 or min(draws.shape) < 1 or draws.shape[2] != len(names) or not np.all(np.isfinite(draws)):
        raise ValueError(f"{str(nc)!r}: the draws must be finite, shape (walkers, draws, {len(names)}), "
                         f"got shape {draws.shape}")
    if noise_names and not np.all(draws[..., len(names) - len(noise_names):] > 0):
        raise ValueError(f"{str(nc)!r}: the draws of the noise parameters {list(noise_names)} must be > 0")
    record = _read_record(idata, attrs, nc)
    summ_path = directory / "summary.json"
    summary = (_check_summary(_read_json_object(summ_path), names, summ_path) if summ_path.is_file()
               else _summary_from_posterior(idata, attrs, names))
    fit, view = _read_estimate(directory, names)
    files = {p.name: p.lstat().st_size for p in sorted(directory.iterdir())
             if p.is_file() and not p.is_symlink() and not p.name.startswith(".")}
    return OscillatorRunRecord(directory=directory, idata=idata, attrs=attrs, names=names, model=model,
                               summary=summary, estimate=view, data=record, data_source="the run directory",
                               draws=draws, files=files, shown_as=Path(shown_as) if shown_as is not None else None,
                               fixed=fixed, noise_sd=sd, sim_kw=sim_kw, fit=fit, noise=noise)


# --------------------------------------------------------------------------
# The report's sections for an oscillator run
# --------------------------------------------------------------------------
def _data_figure(rec: ForceRecord) -> Figure:
    fig = Figure(figsize=(9.4, 3.3), layout="constrained")
    ax_u, ax_y = fig.subplots(2, 1, sharex=True)
    ax_u.plot(rec.t, rec.u, lw=0.5, color="0.3")
    ax_y.plot(rec.t, rec.y, lw=0.5, color="0.3")
    ax_u.set_ylabel("force u")
    ax_y.set_ylabel("displacement y")
    ax_y.set_xlabel("time t (s)")
    _style(ax_u, ax_y)
    return fig


def _data(run: OscillatorRunRecord) -> dict:
    rec = run.data
    dt = rec.dt
    unit = {k: f" {rec.units[k]}" if k in rec.units else "" for k in ("u", "y")}
    items = [
        _kv("name", rec.name), _kv("source", run.data_source), _kv("samples", rec.n_samples),
        _kv("sampling rate", f"{num(1.0 / dt, 6)} Hz (Δt = {num(dt, 4)} s)"),
        _kv("duration", f"{num(rec.n_samples * dt, 4)} s"),
        _kv("u range", f"{num(np.min(rec.u))} … {num(np.max(rec.u))}{unit['u']}"),
        _kv("y range", f"{num(np.min(rec.y))} … {num(np.max(rec.y))}{unit['y']}"),
        _kv("period", f"{rec.period_samples} samples ({rec.n_periods} whole periods in the record)"
            if rec.period_samples else "not periodic"),
        _kv("input between samples", f"{run.sim_kw['interpolation']}, {run.sim_kw['upsample']} integration points "
                                     f"per sample × {run.sim_kw['substeps']} substeps"),
    ]
    if rec.truth:
        items.append(_kv("truth", f"{rec.truth.get('model')} model, noise sd {rec.truth.get('noise_sd')}"))
    cap = "The measured force u (top) and displacement y (bottom) against time."
    return {"facts": items, "figure": _figure(png_bytes(_data_figure(rec)), "data plot", cap)}


def _estimate(run: OscillatorRunRecord) -> dict:
    fit = run.fit
    intro = ("The walkers start around the estimate of estimate.json: an equation-error start from the period "
             "average (variable projection, the Bouc–Wen terms linear at fixed n), then output error on y, "
             "the simulated displacement against the measured one.")
    if fit is None:
        return {"missing": "the walkers started around an estimate that was not saved", "intro": intro}
    names = list(run.model.param_names)
    se = run.estimate.get("std", {})
    start = fit.get("start") if isinstance(fit.get("start"), dict) else {}
    params = run.estimate["params"]
    rows = [[_cell("equation-error start")] + [_cell(num(start.get(n), 4), "num") for n in names],
            [_cell("output error (final)")] + [_cell(val(params.get(n), se.get(n)) if n in se else
                                                     num(params.get(n), 6), "num") for n in names],
            [_cell("standard error")] + [_cell(num(se.get(n), 2) if n in se else "fixed", "num") for n in names]]
    head = [_cell("")] + [_cell(label(n), "num", param=True) for n in names]
    items = [
        _kv("status", f"— {run.estimate.get('message', '')}",
            status=("pass", "converged") if run.estimate.get("converged") else ("fail", "did not converge")),
        _kv("noise sd", f"{num(fit.get('noise_sd'), 3)} (period-to-period estimate; "
            + ("the likelihood's sd)" if run.noise is None else f"the {run.noise_name} noise is sampled)")),
        _kv("rms residual", f"{num(fit.get('rms_residual'), 3)} (simulated y against the measured y)"),
        _kv("cost", f"{fit.get('nfev', '?')} Jacobian evaluations"),
    ]
    cap = "Standard errors from the noise sd and the Jacobian of the output error at the optimum."
    return {"missing": None, "intro": intro, "refined": True, "final": "the output-error estimate",
            "table": _table(head, rows, cap), "facts": items}


def _loop(run: OscillatorRunRecord, stats: dict | None) -> dict:
    png, why = run.png("loop.png")
    loop = _figure(png, "hysteresis loop", "The loop z–y: z = u − m ÿ − c ẏ − k y reconstructed from the "
                   "simulated response at the posterior mean (red) and at 20 posterior draws (blue)"
                   if png is not None else why)
    out = {"figure": loop, "unavailable": None, "facts": [], "fit": None, "residual_scale": None}
    if stats is None:
        out["unavailable"] = run.note or "the posterior predictive could not be simulated"
        return out
    out["facts"] = [
        _kv("rms residual", f"— measured y against y at the posterior mean (noise sd {num(run.sigma_shown(), 3)}"
                            f"{'' if run.noise is None else ', posterior mean'})",
            strong=num(stats["rms"], 3)),
        _kv("predictive coverage", f"{pc(stats['coverage'], 1)} of the {stats['n']} measured y inside the 90 % "
                                   f"band ({stats['n_pred']} posterior draws, noise included)"),
    ]
    png, why = run.png("predictive.png")
    out["fit"] = _figure(png, "posterior predictive of y",
                         "Top: measured y, y at the posterior mean and the 90 % posterior-predictive band (simulated "
                         "y of posterior draws plus the likelihood's noise). Bottom: residuals against the band."
                         if png is not None else why)
    return out


def _glance(run: OscillatorRunRecord, diags, stats) -> list[dict]:
    warns = sum(not d.ok for d in diags)
    conv = bool(run.attrs.get("converged", False))
    return [
        {"k": "warnings", "v": str(warns), "cls": "warnv" if warns else "okv"},
        {"k": "chain", "v": "converged" if conv else "not converged", "cls": "okv" if conv else "warnv"},
        {"k": "rms residual of y", "v": num(stats["rms"], 3) if stats else NA, "cls": ""},
        {"k": "noise sd" if "sigma" in run.names or run.noise is None else "noise",
         "v": num(run.sigma_shown(), 3) if "sigma" in run.names or run.noise is None else run.noise_name, "cls": ""},
        {"k": "draws", "v": str(run.draws.shape[0] * run.draws.shape[1]), "cls": ""},
    ]


def build_oscillator_context(run: OscillatorRunRecord, diags) -> dict:
    """The report template's context for an oscillator run (see the module notes)."""
    stats = run.predictive_stats()
    fixed = ", ".join(f"{k} = {short(v)}" for k, v in run.fixed.items())
    return {
        "title": f"Posterior report: {run.data.name}, {run.model.name} model",
        "generator": f"bayes_bw {run.attrs.get('bayes_bw_version', '')}",
        "model_class": type(run.model).__name__,
        "equations": run.model.equations + (f"; fixed: {fixed}" if fixed else ""),
        "n_samples": run.data.n_samples,
        "n_coords": len(run.names),
        "written": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z").strip(),
        "headings": {"estimate": "Estimate", "loop": "Posterior predictive of y and the hysteresis loop"},
        "glance": _glance(run, diags, stats),
        "data": _data(run),
        "estimate": _estimate(run),
        "summary": _summary(run),
        "diagnostics": _diagnostics(run, diags),
        "corner": _corner(run),
        "traces": _traces(run),
        "loop": _loop(run, stats),
        "truth": _truth(run),
        "details": build_details(run, stats),
        "run": _run(run),
    }

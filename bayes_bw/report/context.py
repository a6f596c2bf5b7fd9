"""A loaded run as a plain dict of already-formatted text for the report template.

:func:`build_context` is the only place that decides what the report says;
the template (``templates/report.html.j2``) only lays it out and escapes it.
Every value is plain text (numbers formatted by :mod:`bayes_bw._format`),
a list or dict of such text, or a figure as a ``data:`` URI. Every number comes
from the run's files: ``summary.json``, ``estimate.json``, the attributes,
record and draws of ``posterior.nc``; the posterior-predictive statistics are
simulated from those draws on the input model the run recorded.
"""

from __future__ import annotations

import datetime as _dt
import platform

import numpy as np

from .. import _arviz
from .._format import NA, count, label, num, pc, pct, plain, short, size, val
from .._independence import pilot_line
from ..diagnostics import MAX_RHAT, MIN_ESS
from .details import build_details
from .figures import data_figure, data_uri, draws_trace_figure, fit_figure, png_bytes, residual_scale_figure
from .run import MAX_LIKELIHOOD_TEXT, N_PREDICTIVE, RunRecord

__all__ = ["build_context"]

_REPORT_FILE = "report.html"


# --------------------------------------------------------------------------
# Building blocks the template knows how to lay out
# --------------------------------------------------------------------------
def _cell(text, cls: str = "", *, param: bool = False, status: str | None = None) -> dict:
    """A table cell; ``param``: a coordinate symbol (italic serif); ``status``: "pass" or "fail"."""
    return {"text": str(text), "cls": cls, "param": param, "status": status}


def _pcell(name: str) -> dict:
    return _cell(label(name), param=True)


def _kv(key: str, value="", *, strong: str | None = None, code: bool = False, status: tuple | None = None) -> dict:
    """A key--value row: ``status`` (class, text) and ``strong`` are shown before ``value``."""
    return {"key": key, "value": str(value), "strong": strong, "code": code,
            "status": None if status is None else {"cls": status[0], "text": status[1]}}


def _table(head: list[dict], rows: list[list[dict]], caption: str = "") -> dict:
    """``head`` and each row are lists of cells; the first cell of a row is its header."""
    return {"head": head, "rows": rows, "caption": caption}


def _figure(png: bytes | None, alt: str, caption: str) -> dict:
    """A figure, or (``png`` None) a note that it is not available."""
    return {"uri": data_uri(png) if png is not None else None, "alt": alt, "caption": caption}


# --------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------
def _input_model_text(info) -> str:
    if not isinstance(info, dict) or not info:
        return "not recorded"
    method = info.get("method", info.get("kind", "?"))
    if method == "fourier":
        h = info.get("harmonics")
        how = ", harmonics chosen by the BIC" if info.get("harmonics_selected_by") == "bic" else ""
        det = ", fundamental detected from x" if info.get("fundamental_detected") else ""
        return (f"Fourier series at {plain(info.get('fundamental'))} Hz with {h} harmonic{'s' if h != 1 else ''}"
                f"{how}{det}")
    if method == "savgol":
        return f"Savitzky–Golay filter, window {info.get('window')}, order {info.get('polyorder')}"
    if method == "spline":
        s = info.get("smoothing")
        return "cubic smoothing spline, " + ("smoothing by generalised cross-validation" if s is None
                                            else f"smoothing {plain(s)}")
    return str(method)


def _data(run: RunRecord, x_model) -> dict:
    d = run.data
    dt = d.dt
    units = d.units if isinstance(d.units, dict) else {}
    prov = d.provenance if isinstance(d.provenance, dict) else {}
    unit = {k: f" {units[k]}" if k in units else "" for k in ("x", "z")}
    items = [
        _kv("name", d.name or "(unnamed)"),
        _kv("source", run.data_source),
        _kv("samples", d.n_samples),
        _kv("sampling rate", f"{num(1.0 / dt, 6)} Hz (Δt = {num(dt, 4)} s)"),
        _kv("duration", f"{num(d.n_samples * dt, 4)} s (t = {num(d.t[0], 4)} … {num(d.t[-1], 5)} s)"),
        _kv("x range", f"{num(np.min(d.x))} … {num(np.max(d.x))}{unit['x']}"),
        _kv("z range", f"{num(np.min(d.z))} … {num(np.max(d.z))}{unit['z']}"),
        _kv("input model", _input_model_text(run.attrs.get("input_model"))),
    ]
    if prov.get("description"):
        items.insert(1, _kv("description", prov["description"]))
    exc = prov.get("excitation")
    if isinstance(exc, dict) and exc.get("kind"):
        items.append(_kv("excitation", ", ".join(f"{k}={v}" for k, v in exc.items())))
    if d.truth:
        items.append(_kv("truth", f"{d.truth.get('model')} model, Eq. 15 noise eps = {d.truth.get('eps')}"))
    cap = ("Left: measured displacement x and nonlinear restoring force z against time"
           + (", with the input model the simulation conditions on (red)" if x_model is not None else "")
           + ". Right: the measured hysteresis loop z–x.")
    return {"facts": items, "figure": _figure(png_bytes(data_figure(d, x_model)), "data plot", cap)}


def _params_row(names, p, head: str, std=None) -> list[dict] | None:
    if not isinstance(p, dict):
        return None
    std = std if isinstance(std, dict) else None
    return [_cell(head)] + [_cell(val(p.get(n), std.get(n)) if std else num(p.get(n), 4), "num") for n in names]


_START_TEXT = {"estimate": "the walkers started around a two-stage estimate that was not saved "
                           "(`bayes-bw fit` writes it to estimate.json)",
               "prior": "the walkers started from prior draws",
               "point": "the walkers started in a ball around a given point",
               "walkers": "the walkers started from given positions",
               "backend": "the chain was resumed from an HDF5 backend"}


def _estimate(run: RunRecord) -> dict:
    est = run.estimate
    if est is None:
        src = str(run.attrs.get("start", "?"))
        return {"missing": _START_TEXT.get(src, f"start: {src}")}
    names = list(run.model.param_names)
    std = est.get("std") if isinstance(est.get("std"), dict) else None
    start = est.get("start") if isinstance(est.get("start"), dict) else {}
    rows = [
        _params_row(names, est.get("stage1"), f"stage 1 (m₀ = {short(start.get('m0'))}, "
                                              f"n₀ = {short(start.get('n0'))} fixed)"),
        _params_row(names, est.get("stage2"), "stage 2 (Levenberg–Marquardt)"),
        _params_row(names, est.get("params"), "final", std),
        [_cell("standard error")] + [_cell(num(std.get(n), 2), "num") for n in names] if std else None,
    ]
    head = [_cell("")] + [_cell(label(n), "num", param=True) for n in names]
    refined = bool(est.get("refined"))
    sigma = est.get("sigma")
    items = [
        _kv("status", f"— {est.get('message', '')}",
            status=("pass", "converged") if est.get("converged") else ("fail", "did not converge")),
        _kv("E_z (Eq. 16)", f"{pct(est.get('E_z'))} between the measured z and the simulation at the final estimate"),
        _kv("form", f"{est.get('form', '?')} equation error"
            + (", refined on the output error (stage 3)" if refined else "")),
        _kv("noise estimate", f"{num(sigma, 3)} (rms of the relative stage-3 residuals)" if sigma is not None else NA),
        _kv("cost", f"{est.get('nfev', '?')} residual evaluations, {num(_ms(est.get('seconds')), 3)} ms"),
    ]
    cap = ("Standard errors from the Jacobian of the last stage, s² (JᵀJ)⁻¹; the final row is shown to the second "
           "significant digit of its standard error.")
    return {"missing": None, "refined": refined, "final": "the final row" if refined else "stage 2",
            "table": _table(head, [r for r in rows if r is not None], cap), "facts": items}


def _ms(seconds):
    try:
        return 1e3 * float(seconds)
    except (TypeError, ValueError):
        return None


def _prior_text(b) -> str:
    if b is None:
        return NA
    return f"{'log-' if b[2] == 'loguniform' else ''}U({short(b[0])}, {short(b[1])})"


def _summary_row(name: str, r: dict, bound) -> list[dict]:
    sd = float(r["sd"])
    eb, et, rh = (float(r.get(k, np.nan)) for k in ("ess_bulk", "ess_tail", "r_hat"))
    return [
        _pcell(name),
        _cell(val(r["mean"], sd), "num"),
        _cell(num(sd, 2), "num"),
        _cell(f"{val(r['hdi_low'], sd)} … {val(r['hdi_high'], sd)}", "num"),
        _cell(num(r.get("mcse_mean"), 2), "num"),
        _cell(count(eb), "num bad" if not eb >= MIN_ESS else "num"),
        _cell(count(et), "num bad" if not et >= MIN_ESS else "num"),
        _cell(f"{rh:.3f}" if np.isfinite(rh) else NA, "num bad" if not rh <= MAX_RHAT else "num"),
        _cell(f"{float(r.get('tau', np.nan)):.1f}", "num"),
        _cell(_prior_text(bound), "c"),
    ]


def _choice_text(raw) -> str | None:
    """How the run's likelihood was chosen (attribute ``likelihood_choice``), one sentence; None if not recorded."""
    if not isinstance(raw, dict):
        return None
    vals = [raw.get(k) for k in ("name", "requested", "reason")]
    if not all(isinstance(v, str) and v.strip() and len(v) <= MAX_LIKELIHOOD_TEXT for v in vals):
        return None
    name, requested, reason = (v.strip() for v in vals)
    how = "chosen automatically (likelihood='auto')" if requested == "auto" else f"requested (likelihood={requested!r})"
    return f"The {name} likelihood was {how}: {reason}."


def _summary(run: RunRecord) -> dict:
    s = run.summary
    hdi = float(s.get("hdi_prob", 0.9))
    bounds = run.prior_bounds()
    head = [_cell(""), _cell("mean", "num"), _cell("sd", "num"), _cell(f"{pc(hdi)} HDI", "c"), _cell("MCSE", "num"),
            _cell("ESS bulk", "num"), _cell("ESS tail", "num"), _cell("R-hat", "num"), _cell("τ (steps)", "num"),
            _cell("prior", "c")]
    rows = [_summary_row(n, s["params"][n], bounds.get(n)) for n in run.names]
    a = run.attrs
    acc = np.asarray(a.get("acceptance", []), dtype=float)
    acc_text = (f"acceptance fraction {np.mean(acc):.2f} (ensemble mean; walkers {np.min(acc):.2f}–{np.max(acc):.2f})"
                if acc.size else "acceptance not recorded")
    n_draws = run.draws.shape[0] * run.draws.shape[1]
    cap = (f"{int(a.get('n_walkers', run.draws.shape[0]))} walkers × {int(a.get('n_steps', 0))} steps; burn-in "
           f"{int(a.get('burn', 0))} steps, thinned by {int(a.get('thin', 1))}: {n_draws} draws; {acc_text}. "
           "HDI: highest-density interval; MCSE: Monte Carlo standard error of the mean; ESS: effective sample "
           "size (rank-normalised, walkers as chains); τ: integrated autocorrelation time. Means and intervals "
           "are shown to the second significant digit of the sd; values failing a check are in colour.")
    likelihood, why = run.likelihood()
    return {"likelihood": likelihood, "likelihood_missing": why, "choice": _choice_text(a.get("likelihood_choice")),
            "sigma0": num(a.get("sigma0"), 3),
            "eps_fixed": short(a["eps_fixed"]) if a.get("eps_fixed") is not None else None,
            "table": _table(head, rows, cap)}


def _diagnostics(run: RunRecord, diags) -> dict:
    warns = [d for d in diags if not d.ok]
    rows = [[_cell(d.check), _cell("pass" if d.ok else "warning", status="pass" if d.ok else "fail"),
             _cell(d.value), _cell(d.threshold)] for d in diags]
    head = [_cell("check"), _cell("result"), _cell("measured"), _cell("rule")]
    return {"n_warnings": len(warns), "findings": [{"check": d.check, "message": d.message} for d in warns],
            "table": _table(head, rows), "note": run.note}


def _corner(run: RunRecord) -> dict:
    from ..plots import PLOT_FILES, corner_plot

    png, why = run.png(PLOT_FILES["corner"])
    made = ""
    if png is None and run.result is not None:
        png = png_bytes(corner_plot(run.result))
        made = f" (drawn for this report: {why})"
    truth = " Blue lines: the truth." if run.truth is not None else ""
    cap = ("One- and two-dimensional marginals of the kept draws; the titles give the posterior mean ± sd, "
           "a solid line in each histogram marks the mean and dashed lines the ends of the 90 % HDI."
           f"{truth}{made}")
    return _figure(png, "corner plot", cap)


def _traces(run: RunRecord) -> dict:
    from ..plots import PLOT_FILES

    png, why = run.png(PLOT_FILES["trace"])
    if png is not None:
        cap = ("Every walker over the whole run; the burn-in (dropped) is shaded."
               + (" Blue: the truth." if run.truth is not None else ""))
    else:
        png = png_bytes(draws_trace_figure(run.draws, run.names, run.truth))
        cap = f"The kept draws of every walker ({why}, and posterior.nc does not hold the burn-in)."
    return _figure(png, "trace plot", cap)


def _loop_items(run: RunRecord, stats: dict) -> list[dict]:
    items = [_kv("E_z (Eq. 16)", "— posterior-mean parameters, simulated z against the measured z",
                 strong=pct(stats["E_z"]))]
    if "E_z_noise" in stats:
        pars = ", ".join(f"{'ε' if k == 'eps' else 'σ'} = {num(v, 3)}" for k, v in stats["noise_mean"].items())
        floor = " and the floor σ₀" if stats.get("noise") == "eq15" else ""
        items.append(_kv("noise alone", f"{pct(stats['E_z_noise'])} — the E_z a perfect model would have with "
                                        f"the {stats.get('noise')} noise at {pars}{floor}"))
    if "E_z_truth" in stats:
        items.append(_kv("against the truth", f"{pct(stats['E_z_truth'])} — the same prediction against the "
                                              "noise-free z of the synthetic data"))
    if run.estimate and run.estimate.get("E_z") is not None:
        items.append(_kv("two-stage estimate", f"{pct(run.estimate['E_z'])} — for comparison"))
    if "coverage" in stats:
        eiv = (run.likelihood()[0] or {}).get("name") == "eiv"
        note = ("; the model z along the input model built from the noisy x, without the input's uncertainty "
                "that the errors-in-variables likelihood carries: its check is the x and z predictions under "
                "Diagnostics") if eiv else ""
        items.append(_kv("predictive coverage", f"{pc(stats['coverage'], 1)} of the {stats['n']} measured z inside "
                                                f"the 90 % band ({stats['n_pred']} posterior draws){note}"))
    return items


def _loop(run: RunRecord, stats: dict | None) -> dict:
    from ..plots import PLOT_FILES, loop_plot

    png, why = run.png(PLOT_FILES["loop"])
    made = ""
    if png is None and run.result is not None:
        png = png_bytes(loop_plot(run.result, prob=0.9, n_draws=N_PREDICTIVE, seed=0))
        made = f" (drawn for this report: {why})"
    cap = ("Measured (x, z) as points; the posterior predictive of the measured z (model z of posterior draws "
           "plus the Eq. 15 noise and the floor) against the input model's x: median (line) and central 90 % "
           "band (shaded), branch by branch between velocity reversals."
           + (" Dashed: the noise-free truth." if run.data.z_true is not None else "") + made)
    out = {"figure": _figure(png, "hysteresis loop", cap), "unavailable": None, "facts": [], "fit": None,
           "residual_scale": None}
    if stats is None:
        out["unavailable"] = run.note
        return out
    out["facts"] = _loop_items(run, stats)
    if "lo" in stats:
        fig = fit_figure(run.data.t, run.data.z, stats["z_mean"], stats["lo"], stats["hi"], stats["sd_mean"])
        out["fit"] = _figure(png_bytes(fig), "fit over time",
                             "Top: measured z, the prediction at the posterior mean and the 90 % posterior-"
                             "predictive band against time. Bottom: residuals with the band the noise "
                             "model expects (±1.645 sd at the posterior mean); residuals that stay on one side "
                             "for a long stretch point to model error rather than noise.")
    if "residual" in stats:
        fig = residual_scale_figure(stats["z_mean"], stats["residual"], stats["sd_mean"], stats.get("noise", "eq15"))
        out["residual_scale"] = _figure(
            png_bytes(fig), "residuals against |z|",
            f"Choosing the noise model (this run: {stats.get('noise', 'eq15')}). Residuals of the posterior-mean "
            "prediction against |z|, the band this run's noise model expects (blue) and the residuals' own spread "
            "per decile of |z| (red). A spread growing in proportion to |z| from near zero is the relative noise "
            "of Eq. 15 (noise eq15); a flat spread is additive sensor noise (noise additive: the Eq. 15 weighting "
            "then biases the estimate); a spread growing from a non-zero value is both (noise mixed). Where the "
            "red points leave the blue band, rerun with the other noise model (sample/fit --noise).")
    return out


def _truth_row(name: str, r: dict, tv: float, hdi_ok: bool | None) -> list[dict]:
    if hdi_ok is None:
        return [_pcell(name), _cell(NA, "num"), _cell(val(r["mean"], r["sd"]), "num"), _cell(num(r["sd"], 2), "num"),
                _cell(NA, "num"), _cell(NA, "num"), _cell(NA, "c")]
    zsc = (r["mean"] - tv) / r["sd"] if r["sd"] > 0 else np.nan
    rel = (r["mean"] - tv) / abs(tv) if tv != 0 else np.nan
    return [_pcell(name), _cell(short(tv), "num"), _cell(val(r["mean"], r["sd"]), "num"),
            _cell(num(r["sd"], 2), "num"), _cell(num(zsc, 2), "num"), _cell(pct(rel, 1), "num"),
            _cell("yes" if hdi_ok else "no", "c" if hdi_ok else "c bad")]


def _truth(run: RunRecord) -> dict | None:
    d = run.data
    if not d.truth:
        return None
    truth = run.truth
    if truth is None:
        return {"other_model": str(d.truth.get("model")), "model": run.model.name}
    s = run.summary
    hdi = float(s.get("hdi_prob", 0.9))
    rows, inside, counted = [], 0, 0
    for i, n in enumerate(run.names):
        r = s["params"][n]
        ok = bool(r["hdi_low"] <= truth[i] <= r["hdi_high"]) if np.isfinite(truth[i]) else None
        counted += ok is not None
        inside += bool(ok)
        rows.append(_truth_row(n, r, truth[i], ok))
    head = [_cell(""), _cell("truth", "num"), _cell("mean", "num"), _cell("sd", "num"),
            _cell("(mean − truth)/sd", "num"), _cell("rel. error of mean", "num"), _cell(f"in {pc(hdi)} HDI", "c")]
    return {"other_model": None, "inside": inside, "counted": counted, "hdi": pc(hdi), "eps": "eps" in run.names,
            "table": _table(head, rows)}


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version

    out = [f"Python {platform.python_version()}"]
    for pkg in ("bayes_bw", "numpy", "scipy", "numba", "emcee", "arviz", "matplotlib", "corner", "jinja2"):
        try:
            out.append(f"{pkg} {version(pkg)}")
        except PackageNotFoundError:
            out.append(f"{pkg} not installed")
    return ", ".join(out)


def _pilot_text(a: dict) -> str:
    """The run's pilot in one line: its verdict, none (moves given or ensemble), or why it is not shown."""
    if "pilot" not in a:
        return "not recorded"
    v = a.get("pilot")
    if v is None or v == "null":
        return "none (the ensemble moves alone, or emcee moves, were chosen)"
    return pilot_line(v) or "not readable"


def _run(run: RunRecord) -> list[dict]:
    a = run.attrs
    setup = a.get("setup_s")
    moves = a.get("moves") if isinstance(a.get("moves"), list) else []
    prior = a.get("prior") if isinstance(a.get("prior"), dict) else {}
    cons = prior.get("constraints") if isinstance(prior.get("constraints"), list) else []
    return [
        _kv("model", f"{type(run.model).__name__} ({run.model.name}): {run.model.equations}"),
        _kv("seed", a.get("seed")),
        _kv("resumed", f"from step {a['resumed_from']} of the chain in its HDF5 backend (the seed is its first run's)"
            if isinstance(a.get("resumed_from"), int) else "no" if "resumed_from" in a else "not recorded"),
        _kv("start", a.get("start", "?")),
        _kv("moves", ", ".join(str(m) for m in moves) or "not recorded"),
        _kv("pilot", _pilot_text(a)),
        _kv("wall time", f"{num(a.get('wall_s'), 3)} s sampling" + (f" + {num(setup, 2)} s set-up"
                                                                     if setup is not None else "")),
        _kv("constraints", ", ".join(str(c) for c in cons) or "none"),
        _kv("stopping rule", a.get("message", "")),
        _kv("sampled with", f"bayes_bw {a.get('bayes_bw_version', '?')}, arviz {a.get('arviz_version', '?')}"
                            f" on {a.get('created_at', '?')}"),
        _kv("report made with", _versions()),
        _kv("run directory", (run.shown_as or run.directory).resolve(), code=True),
        _kv("files", ", ".join(f"{k} ({size(v)})" for k, v in run.files.items() if k != _REPORT_FILE)),
    ]


def _glance(run: RunRecord, diags, stats) -> list[dict]:
    warns = sum(not d.ok for d in diags)
    conv = bool(run.attrs.get("converged", False))
    cells = [
        {"k": "warnings", "v": str(warns), "cls": "warnv" if warns else "okv"},
        {"k": "chain", "v": "converged" if conv else "not converged", "cls": "okv" if conv else "warnv"},
        {"k": "E_z, posterior mean", "v": pct(stats["E_z"]) if stats and "E_z" in stats else NA, "cls": ""},
        {"k": "draws", "v": str(run.draws.shape[0] * run.draws.shape[1]), "cls": ""},
    ]
    eps = run.summary["params"].get("eps")
    if isinstance(eps, dict):
        cells.insert(3, {"k": "noise level ε", "v": val(eps.get("mean"), eps.get("sd")), "cls": ""})
    return cells


def build_context(run: RunRecord, diags) -> dict:
    """Everything the template shows, as plain text, lists and dicts (see the module notes).

    Parameters
    ----------
    run : RunRecord
    diags : list of Diagnostic
        :func:`bayes_bw.diagnostics.diagnose` of ``run``.
    """
    x_model = _arviz.constant(run.idata, "x_model")
    stats = run.predictive_stats()
    name = run.data.name or "data"
    return {
        "title": f"Posterior report: {name}, {run.model.name} model",
        "generator": f"bayes_bw {run.attrs.get('bayes_bw_version', '')}",
        "model_class": type(run.model).__name__,
        "equations": run.model.equations,
        "n_samples": run.data.n_samples,
        "n_coords": len(run.names),
        "written": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z").strip(),
        "glance": _glance(run, diags, stats),
        "data": _data(run, x_model),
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

"""``bayes-bw oscillator-estimate``, ``predict``, ``validate`` and ``benchmark-data``: force-driven oscillators."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .._io import dumps_json
from .._version import __version__
from ._common import _SEED, _SEED_HELP, UsageError, _Formatter, _int_type, _load_data

# --------------------------------------------------------------------------
# force-driven oscillators: oscillator-estimate, predict, validate
# --------------------------------------------------------------------------
OSCILLATOR_EPILOG = """\
examples:
  bayes-bw benchmark-data -o bench                  # the Noel-Schoukens records as t,u,y CSV
  bayes-bw estimate bench/estimation.csv --model oscillator-bw -o est.json
  bayes-bw estimate est.csv --model oscillator-bw --fix mass=2,n=1 --json
  bayes-bw fit bench/estimation.csv --model oscillator-bw -o run     # posterior, plots, run/report.html
  bayes-bw fit est.csv --model oscillator-bw --noise fixed -o run    # noise sd fixed at the estimate's
  bayes-bw fit est.csv --model oscillator-bw --drop-periods 1 -o run # a record that does not start at rest
  bayes-bw predict est.json test.csv -o pred.csv --periodic          # t, y
  bayes-bw predict run test.csv -o pred.csv --periodic               # t, y, y_lo, y_hi (90 % band)
  bayes-bw validate run test.csv --plot error.png
  bayes-bw oscillator-estimate est.csv -o est.json  # the same as estimate --model oscillator-bw
"""

#: Band of ``predict`` / ``validate`` from a run directory.
BAND_HELP = ("y is the response at the posterior mean and y_lo, y_hi the 5 %% and 95 %% quantiles of the "
             "posterior predictive: the simulated y of --draws posterior draws plus the likelihood's noise, "
             "drawn with each draw's sampled noise parameters (or the run's fixed sd), the band a new "
             "measurement falls in")


def _add_oscillator_commands(sub):
    from ..models.oscillator import INTERPOLATIONS, OSCILLATORS

    p = sub.add_parser(
        "oscillator-estimate", help="fit a force-driven oscillator to a t,u,y record",
        description="Fit mass yddot + damping ydot + stiffness y + z = u (z from a hysteresis model) to a "
        "force-input record (CSV columns t, u, y): equation-error start from the period average, then output "
        "error on y. Writes the estimate as JSON.",
        epilog=OSCILLATOR_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", help="CSV with columns t, u, y (sidecar with period_samples for a periodic record)")
    p.add_argument("--model", default="oscillator-bw", choices=sorted(OSCILLATORS), help="oscillator model")
    add_oscillator_fit_options(p)
    p.add_argument("-o", "--output", default=None, help="write the estimate to this JSON file")
    p.add_argument("--json", action="store_true", help="print the estimate as one JSON object")
    p.set_defaults(func=_run_oscillator_estimate)

    b = sub.add_parser(
        "benchmark-data", help="write the Noel-Schoukens hysteretic benchmark records as CSV",
        description="Simulate the Noel-Schoukens hysteretic benchmark from its public description (multisine "
        "5-150 Hz, rms 50 N, 8192 samples per period at 750 Hz, simulated at 15 kHz; noise sd 8e-6 m on the "
        "estimation record) and write estimation.csv, test_multisine.csv and test_sweep.csv with sidecars.",
        epilog=OSCILLATOR_EPILOG, formatter_class=_Formatter,
    )
    b.add_argument("-o", "--output", required=True, help="directory to write the records to")
    b.add_argument("--seed", type=_SEED, default=0, help="seed of the estimation multisine and its noise" + _SEED_HELP)
    b.add_argument("--periods", type=_int_type(1, 100), default=5, help="periods of the estimation record")
    b.add_argument("--no-sweep", action="store_true", help="skip the 153,000-sample sweep")
    b.add_argument("--json", action="store_true", help="print the written paths as one JSON object")
    b.set_defaults(func=_run_benchmark_data)

    for name, helptext in (("predict", "predict y of a force-driven oscillator for an input"),
                           ("validate", "rms error of a force-driven oscillator's prediction on a t,u,y record")):
        q = sub.add_parser(name, help=helptext, description=helptext + ".", epilog=OSCILLATOR_EPILOG,
                           formatter_class=_Formatter)
        q.add_argument("estimate", metavar="EST_OR_RUN",
                       help="an estimate JSON (estimate --model oscillator-*) or a run directory (fit --model "
                            "oscillator-*)")
        q.add_argument("data", help="CSV with columns t, u" + (", y" if name == "validate" else " (y ignored)"))
        q.add_argument("--periodic", action="store_true",
                       help="the input is one period of a periodic signal: predict the periodic steady state "
                            "(validate: default when the sidecar's period_samples equals the record length)")
        q.add_argument("--interpolation", default=None, choices=INTERPOLATIONS,
                       help="input between samples (default fourier when periodic, else bandlimited)")
        q.add_argument("--draws", type=_int_type(10, 100_000), default=400,
                       help="posterior draws simulated for the band (run directory only)")
        q.add_argument("--seed", type=_SEED, default=0, help="seed of the draws and the noise of the band" + _SEED_HELP)
        if name == "predict":
            q.add_argument("-o", "--output", required=True,
                           help="output CSV: columns t, y from an estimate; t, y, y_lo, y_hi from a run directory, "
                                "where " + BAND_HELP)
            q.add_argument("--json", action="store_true", help="print a one-object JSON summary")
            q.set_defaults(func=_run_predict)
        else:
            q.add_argument("--plot", default=None, help="write a plot of y and its error to this PNG")
            q.add_argument("--json", action="store_true", help="print one JSON object")
            q.set_defaults(func=_run_validate)


def add_oscillator_fit_options(p, *, only: str = ""):
    """``--fix``, ``--upsample``, ``--max-nfev`` of the oscillator fit (``only``: a note for shared parsers)."""
    p.add_argument("--fix", default=None, metavar="NAME=VALUE,...", help="parameters held fixed" + only)
    p.add_argument("--upsample", type=_int_type(1, 200), default=None,
                   help="integration points per sample (default 20)" + only)
    p.add_argument("--max-nfev", type=_int_type(1, 10_000), default=None,
                   help="most Jacobian evaluations of the output-error fit (default 60)" + only)


def parse_fix(text) -> dict[str, float]:
    """``"mass=2,n=1"`` -> ``{"mass": 2.0, "n": 1.0}``."""
    fix = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise UsageError(f"--fix: expected name=value pairs separated by commas, got {item.strip()!r}")
        k, v = item.split("=", 1)
        try:
            fix[k.strip()] = float(v)
        except ValueError:
            raise UsageError(f"--fix: value of {k.strip()!r} is not a number: {v.strip()!r}") from None
    return fix


def is_oscillator_model(name) -> bool:
    from ..models.oscillator import OSCILLATORS

    return name in OSCILLATORS


def check_record_for_model(data, model: str, spec) -> None:
    """A force-input record needs an oscillator model and a t,x,z record a hysteresis model (one-line errors)."""
    from ..force_record import ForceRecord

    force = isinstance(data, ForceRecord)
    if force and not is_oscillator_model(model):
        raise UsageError(f"{spec} is a force-input record (columns t, u, y), which the hysteresis model {model!r} "
                         "cannot fit; give --model oscillator-bw, oscillator-present or oscillator-coupled")
    if not force and is_oscillator_model(model):
        what = spec or "the default dataset"
        raise UsageError(f"--model {model} needs a force-input record (columns t, u, y); {what} holds t, x, z "
                         "(fit it with --model bw, present or coupled)")


def reject_options(args, defaults: dict, why: str) -> None:
    """A one-line error for the first option of ``defaults`` (dest -> default) given another value."""
    for dest, default in defaults.items():
        if getattr(args, dest, default) != default:
            raise UsageError(f"--{dest.replace('_', '-')} {why}")


def _oscillator_fit(args, rec, bounds=None):
    from ..oscillator_fit import fit_oscillator

    return fit_oscillator(rec, args.model, fix=parse_fix(args.fix), bounds=bounds,
                          upsample=args.upsample or 20, max_nfev=args.max_nfev or 60)


def _read_estimate(path):
    from ..oscillator_fit import OscillatorFit

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"estimate file not found: {str(path)!r}")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UsageError(f"estimate {str(path)!r} is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise UsageError(f"estimate {str(path)!r} must hold a JSON object")
    return OscillatorFit.from_dict(d)


def _predict_record(est, rec, args):
    from ..oscillator_fit import predict

    periodic = _is_periodic(args, rec)
    y = predict(est, rec.u, rec.dt, periodic=periodic, interpolation=args.interpolation,
                upsample=est.settings.get("upsample", 20), substeps=est.settings.get("substeps", 1))
    return y, periodic


def _run_oscillator_estimate(args, rec=None) -> int:
    from .._io import write_text_atomic

    if rec is None:
        rec = _load_data(args.data)
    check_record_for_model(rec, args.model, args.data)
    if args.output:
        from .._staging import check_output_file

        check_output_file(args.output)
    fit = _oscillator_fit(args, rec)
    out = fit.to_dict()
    out["data"] = str(args.data)
    if args.output:
        write_text_atomic(Path(args.output), dumps_json(out, indent=2) + "\n")
    if args.json:
        print(dumps_json(out))
    else:
        print(f"bayes_bw {__version__} -- {fit.model} fitted to {args.data} ({rec.n_samples} samples)")
        for k, v in fit.params.items():
            se = fit.stderr.get(k)
            print(f"  {k:<10} {v:>14.6g}" + (f"  +- {se:.3g}" if se is not None else "  (fixed)"))
        print(f"  rms residual {fit.rms_residual:.3g}, noise sd {fit.noise_sd:.3g}; {fit.message}")
    return 0 if fit.success else 1


def _run_benchmark_data(args) -> int:
    from .. import hysteretic_benchmark as hb
    from ..force_record import write_force_csv

    if args.periods < 2:
        raise UsageError(f"--periods: the estimation record needs at least 2 periods, got {args.periods}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o: {str(out)!r} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    written = {"estimation": str(write_force_csv(hb.estimation_record(args.seed, periods=args.periods),
                                                 out / "estimation.csv")),
               "test_multisine": str(write_force_csv(hb.validation_multisine(), out / "test_multisine.csv"))}
    if not args.no_sweep:
        written["test_sweep"] = str(write_force_csv(hb.validation_sweep(), out / "test_sweep.csv"))
    if args.json:
        print(dumps_json(written))
    else:
        for k, v in written.items():
            print(f"{k:15} {v}")
    return 0


def _load_source(spec):
    """An estimate (OscillatorFit) from a JSON file, or a run (OscillatorRunRecord) from a run directory."""
    path = Path(spec)
    if path.is_dir():
        from ..report.oscillator import load_oscillator_run

        return load_oscillator_run(path)
    return _read_estimate(path)


def _is_periodic(args, rec) -> bool:
    return bool(args.periodic or (getattr(args, "command", "") == "validate" and rec.period_samples is not None
                                  and rec.period_samples == rec.n_samples))


def _prediction(src, rec, args):
    """``(y, lo, hi, periodic)``; ``lo, hi`` None for an estimate."""
    from ..oscillator_fit import OscillatorFit

    if isinstance(src, OscillatorFit):
        y, periodic = _predict_record(src, rec, args)
        return y, None, None, periodic
    periodic = _is_periodic(args, rec)
    y, lo, hi, _ = src.predict(rec.u, rec.dt, periodic=periodic, interpolation=args.interpolation,
                               n_draws=args.draws, seed=args.seed)
    return y, lo, hi, periodic


def _run_predict(args) -> int:
    from .._io import write_text_atomic
    from .._staging import check_output_file
    from ..force_record import read_force_csv

    out = Path(args.output)
    if out.suffix.lower() != ".csv":
        raise UsageError(f"-o: output must end in .csv, got {str(out)!r}")
    check_output_file(out, "-o/--output")
    src = _load_source(args.estimate)
    rec = read_force_csv(args.data, require_y=False)
    y, lo, hi, periodic = _prediction(src, rec, args)
    if lo is None:
        lines = ["t,y"] + [f"{t!r},{v!r}" for t, v in zip(rec.t.tolist(), y.tolist())]
    else:
        lines = ["t,y,y_lo,y_hi"] + [f"{t!r},{v!r},{a!r},{b!r}" for t, v, a, b in
                                      zip(rec.t.tolist(), y.tolist(), lo.tolist(), hi.tolist())]
    write_text_atomic(out, "\n".join(lines) + "\n")
    if args.json:
        print(dumps_json({"output": str(out), "n_samples": rec.n_samples, "periodic": periodic,
                          "model": src.model if isinstance(src.model, str) else src.model.name,
                          "estimate": str(args.estimate), "band": lo is not None,
                          "draws": args.draws if lo is not None else None}))
    return 0


def _error_plot(path, rec, y, lo, hi, rms, db) -> None:
    from .._io import atomic_path
    from ..plots import DisplayFigure

    fig = DisplayFigure(figsize=(8, 5), layout="constrained")
    ax = fig.subplots(2, 1, sharex=True)
    ax[0].plot(rec.t, rec.y, lw=0.6, label="measured")
    ax[0].plot(rec.t, y, lw=0.6, label="predicted")
    ax[0].set_ylabel("y")
    ax[0].legend(loc="upper right")
    if lo is not None:
        ax[1].fill_between(rec.t, lo - y, hi - y, color="#f6c3c3", lw=0, label="90 % predictive band")
        ax[1].legend(loc="upper right", fontsize="small", frameon=False)
    ax[1].plot(rec.t, rec.y - y, lw=0.6, color="C3")
    ax[1].set_ylabel("measured - predicted")
    ax[1].set_xlabel("t")
    ax[1].set_title(f"rms {rms:.3g} ({db:.1f} dB)", fontsize=9)
    with atomic_path(Path(path), suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def _run_validate(args) -> int:
    from ..force_record import read_force_csv
    from ..oscillator_fit import rms_error

    if args.plot:
        from .._staging import check_output_file

        check_output_file(args.plot, "--plot")
    src = _load_source(args.estimate)
    rec = read_force_csv(args.data)
    y, lo, hi, periodic = _prediction(src, rec, args)
    rms, db = rms_error(y, rec.y)
    inside = None if lo is None else float(np.mean((rec.y >= lo) & (rec.y <= hi)))
    if args.plot:
        _error_plot(args.plot, rec, y, lo, hi, rms, db)
    if args.json:
        print(dumps_json({"rms": rms, "db": db, "periodic": periodic, "n_samples": rec.n_samples,
                          "data": str(args.data), "estimate": str(args.estimate), "band_coverage": inside}))
    else:
        mode = "periodic steady state" if periodic else "from rest"
        what = "posterior-mean prediction" if lo is not None else "prediction"
        print(f"{rec.name}: rms error of the {what} of y {rms:.4g} ({db:.1f} dB re rms of y), "
              f"{rec.n_samples} samples, {mode}")
        if inside is not None:
            print(f"  {100 * inside:.1f} % of the measured y inside the 90 % posterior-predictive band "
                  f"({args.draws} draws, noise included; about 90 % expected)")
    return 0


# --------------------------------------------------------------------------
# fit --model oscillator-*: estimate, posterior until the stopping rule, run directory, report
# --------------------------------------------------------------------------
#: Options of ``fit`` that the oscillator models do not take: dest -> default.
HYSTERESIS_FIT_OPTIONS = {"eps": None, "backend": None, "predictive": False, "warmup": 0.0,
                          "constraint": "bounded", "no_constraints": False, "coordinates": "scale-free",
                          "m0": 0.4, "n0": 1.0}


def _oscillator_bounds(args, model) -> dict:
    from ..models.oscillator import get_oscillator
    from .posterior import _parse_priors

    osc = get_oscillator(model)
    bounds = _parse_priors(args.prior)
    for k, (lo, hi) in bounds.items():
        if k not in osc.param_names:
            raise UsageError(f"--prior: {k!r} is not a parameter of {osc.name} ({', '.join(osc.param_names)})")
        if not lo < hi:
            raise UsageError(f"--prior: the bounds of {k!r} must satisfy LOW < HIGH, got {lo:g}:{hi:g}")
    return bounds


def _likelihood_line(res) -> str:
    from ..oscillator_posterior import likelihood_record

    return likelihood_record(res.log_posterior)["formula"]


def run_oscillator_fit(args, rec) -> int:
    """``bayes-bw fit DATA --model oscillator-*``: the estimate, the posterior, the run directory and its report."""
    from .._staging import check_output_dir
    from ..models.oscillator import get_oscillator
    from ..oscillator_posterior import sample_oscillator_posterior
    from ._common import EXIT_NOT_CONVERGED
    from .posterior import _check_chain_size, _fit_report

    reject_options(args, HYSTERESIS_FIT_OPTIONS, f"does not apply to the oscillator model {args.model}")
    _check_chain_size(args)
    out = check_output_dir(args.output)
    bounds = _oscillator_bounds(args, args.model)
    fix = parse_fix(args.fix)
    noise = args.noise or "additive"
    n_noise = {"fixed": 0, "additive": 1, "eq15": 1, "mixed": 2}[noise]
    n_free = get_oscillator(args.model).n_params - len(fix)
    if args.walkers < 2 * (n_free + n_noise):
        raise UsageError(f"--walkers must be at least twice the {n_free + n_noise} sampled coordinates ({n_free} "
                         f"free parameters, {n_noise} of the {noise} noise), got {args.walkers}")
    drop = int(getattr(args, "drop_periods", 0) or 0)
    if drop and (not rec.period_samples or rec.n_periods <= drop):
        raise UsageError(f"--drop-periods {drop}: needs a periodic record of more than {drop} whole periods, "
                         f"{args.data} holds {rec.n_periods} (period_samples {rec.period_samples})")
    fit = _oscillator_fit(args, rec, bounds)
    if not args.json:
        state = "converged" if fit.success else f"did not converge ({fit.message})"
        print(f"output-error estimate {state}: " + ", ".join(f"{k}={v:.5g}" for k, v in fit.params.items())
              + f"; noise sd {fit.noise_sd:.3g}")
    res = sample_oscillator_posterior(rec, fit, walkers=args.walkers, max_steps=args.max_steps, seed=args.seed,
                                      bounds=bounds, progress=False if args.no_progress else None, noise=noise,
                                      drop_periods=drop)
    report_rc: list = []
    paths = res.save(out, plots=not args.no_plots, finish=lambda staging: _fit_report(args, None, staging, out,
                                                                                        report_rc))
    rc = (0 if res.converged else EXIT_NOT_CONVERGED) or max(report_rc, default=0)
    summary = res.summary_dict()
    if args.json:
        print(dumps_json(summary))
        return rc
    print(f"bayes_bw {__version__} -- posterior of the {res.model.name} model, {rec.n_samples} samples ({rec.name})")
    print(f"  {res.message}")
    print(f"  likelihood ({res.log_posterior.noise_name} noise): {_likelihood_line(res)}")
    print(f"  {res.n_walkers} walkers x {res.n_steps} steps in {res.wall_s:.1f} s; burn-in {res.burn}, thin "
          f"{res.thin}, {summary['n_draws']} draws; acceptance {summary['acceptance']:.2f}")
    print(f"  {'':10s} {'mean':>12s} {'sd':>10s} {'90% HDI':>27s} {'ESS bulk':>9s} {'R-hat':>7s}")
    for name, row in summary["params"].items():
        print(f"  {name:10s} {row['mean']:12.6g} {row['sd']:10.3g} [{row['hdi_low']:12.6g}, {row['hdi_high']:12.6g}]"
              f" {row['ess_bulk']:9.0f} {row['r_hat']:7.4f}")
    print(f"  wrote {', '.join(sorted(p.name for p in paths.values()))} in {out}")
    if res.removed_stale:
        print(f"  removed {', '.join(res.removed_stale)} of an earlier run in {out}")
    if not res.converged:
        print(f"bayes-bw fit: warning: the chain stopped without meeting the stopping rule; the files are written, "
              f"but do not use the posterior (exit status {EXIT_NOT_CONVERGED})", file=sys.stderr)
    return rc

"""The ``bayes-bw`` command line.

Every subcommand reports bad input as one line on stderr and exits with
status 2 (no traceback); results are written atomically.

Size: the parser, help text, examples and runner of every subcommand live
together so that one file is the whole command-line contract; each runner is
short and calls the library.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from . import CANONICAL_TRUTH, __version__
from .excitation import harmonic, rail_unevenness, swept_sine
from .models import MODELS, get_model

EXIT_USAGE = 2
#: Exit status when a sampler stopped at --max-steps without meeting its stopping rule (the files
#: are written; the run directory and the report say so).
EXIT_NOT_CONVERGED = 3
#: Exit status when stdout is closed by its reader (128 + SIGPIPE, as the shell reports it).
EXIT_BROKEN_PIPE = 141


class UsageError(Exception):
    """Bad command-line input: printed as one line ``bayes-bw CMD: error: MESSAGE``, exit status 2.

    ``prog`` is the command the message belongs to; when None, :func:`main`
    uses the subcommand being run.
    """

    def __init__(self, message: str, prog: str | None = None):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        raise UsageError(message, prog=self.prog)


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Wraps prose paragraphs, keeps example blocks (indented lines) as written, shows only real defaults."""

    def _fill_text(self, text, width, indent):
        paras = []
        for para in text.strip("\n").split("\n\n"):
            lines = para.splitlines()
            if any(line.startswith(" ") for line in lines[1:]):
                paras.append("\n".join(indent + line for line in lines))
            else:
                paras.append(super()._fill_text(para, width, indent))
        return "\n\n".join(paras) + "\n"

    def _get_help_string(self, action):
        if action.default is None or action.default is False or "%(default)" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def _parse_params(text: str | None, model) -> dict[str, float]:
    """``"c=0.05,m=0.6,..."`` -> dict; defaults to the canonical truth."""
    if text is None:
        if model.name == "bw":
            return {k: CANONICAL_TRUTH[k] for k in model.param_names}
        return dict(CANONICAL_TRUTH)
    out: dict[str, float] = {}
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise UsageError(f"--params: expected name=value pairs separated by commas, got {item.strip()!r}")
        key, val = item.split("=", 1)
        try:
            out[key.strip()] = float(val)
        except ValueError:
            raise UsageError(f"--params: value of {key.strip()!r} is not a number: {val.strip()!r}") from None
    return out


# --------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------
SIMULATE_EPILOG = """\
examples:
  bayes-bw simulate                                 # canonical Section 3.4 case, summary only
  bayes-bw simulate --noise 0.05 --seed 1 -o data.csv
  bayes-bw simulate --excitation swept --f-start 1 --f-stop 10 --duration 20 \\
      --params c=0.0055,m=0.77,alpha=0.9614,beta=1.1226,gamma=-0.6724,n=2.8639 -o sweep.csv
"""


def _add_simulate(sub):
    p = sub.add_parser(
        "simulate", help="simulate a model and write Eq. 15 synthetic data",
        description="Simulate the nonlinear restoring force z of a model for a given input, optionally add the "
        "multiplicative noise of Eq. 15 to x and z, and write the record as CSV + JSON sidecar.",
        epilog=SIMULATE_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--params", help="name=value pairs, comma separated (default: the Section 3.4 truth)")
    p.add_argument("--excitation", default="harmonic", choices=["harmonic", "swept", "rail"], help="input signal")
    p.add_argument("--amplitude", type=float, default=1.0, help="displacement amplitude (harmonic; sweep at f-start)")
    p.add_argument("--frequency", type=float, default=3.0, help="harmonic frequency, Hz")
    p.add_argument("--cycles", type=float, default=10.0, help="harmonic cycles")
    p.add_argument("--fs", type=float, default=200.0, help="sampling rate, Hz")
    p.add_argument("--f-start", type=float, default=1.0, help="sweep / rail band start, Hz")
    p.add_argument("--f-stop", type=float, default=10.0, help="sweep / rail band stop, Hz")
    p.add_argument("--duration", type=float, default=20.0, help="sweep / rail duration, s")
    p.add_argument("--slope", type=float, default=-30.0, help="displacement spectrum slope, dB/decade")
    p.add_argument("--rms", type=float, default=0.5, help="rail profile standard deviation")
    p.add_argument("--noise", type=float, default=0.0, help="Eq. 15 noise level eps (0.05 = 5 %%)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise (and of the rail profile)")
    p.add_argument("-o", "--output", help="write FILE.csv (+ FILE.json sidecar)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=_run_simulate)


def _make_excitation(args):
    if args.excitation == "harmonic":
        return harmonic(args.amplitude, args.frequency, fs=args.fs, cycles=args.cycles)
    if args.excitation == "swept":
        return swept_sine(args.f_start, args.f_stop, args.duration, fs=args.fs, amplitude=args.amplitude,
                          slope_db_per_decade=args.slope)
    return rail_unevenness(args.duration, fs=args.fs, band=(args.f_start, args.f_stop), rms=args.rms,
                           slope_db_per_decade=args.slope, seed=args.seed)


def _run_simulate(args) -> int:
    from .data import synthetic

    model = get_model(args.model)
    params = model.params(_parse_params(args.params, model))
    exc = _make_excitation(args)
    sim = model.simulate(params, exc)
    if not sim.finite:
        raise UsageError(f"the state blows up for {params}; choose other parameters")
    th = params.to_array()[None, :].repeat(64, axis=0)
    model.simulate_batch(th, exc)  # compile before timing
    reps = 5
    t0 = time.perf_counter()
    for _ in range(reps):
        model.simulate_batch(th, exc)
    us = (time.perf_counter() - t0) / (reps * th.shape[0]) * 1e6
    summary = {
        "model": model.name,
        "params": params.to_dict(),
        "excitation": exc.info,
        "n_samples": exc.n_samples,
        "substeps": exc.integration_grid().substeps,
        "reversals": exc.integration_grid().n_reversals,
        "z_min": float(np.min(sim.z)),
        "z_max": float(np.max(sim.z)),
        "z_bw_peak": float(np.max(np.abs(sim.z_bw))),
        "z_md_peak": float(np.max(np.abs(sim.z_md))),
        "us_per_simulation": us,
    }
    if args.output:
        data = synthetic(model, params, exc, noise=args.noise, seed=args.seed, name=Path(args.output).stem)
        path = data.to_csv(args.output)
        summary["output"] = str(path)
        summary["noise"] = args.noise
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"bayes_bw {__version__} -- {type(model).__name__} ({model.name})")
    print("  " + model.equations)
    print("  params:     " + ", ".join(f"{k}={v:g}" for k, v in params.items()))
    print(f"  excitation: {exc.kind}, {exc.n_samples} samples at {exc.fs:g} Hz, "
          f"{summary['reversals']} reversals, {summary['substeps']} RK4 substeps/sample")
    print(f"  z in [{summary['z_min']:.4f}, {summary['z_max']:.4f}]; peak |z_BW| {summary['z_bw_peak']:.4f}, "
          f"peak |z_MD| {summary['z_md_peak']:.4f}")
    print(f"  simulate_batch: {us:.1f} us per simulation (64 parameter sets)")
    if args.output:
        print(f"  wrote {summary['output']} (+ .json sidecar), Eq. 15 noise eps={args.noise:g}, seed={args.seed}")
    return 0


# --------------------------------------------------------------------------
# datasets
# --------------------------------------------------------------------------
DATASETS_EPILOG = """\
examples:
  bayes-bw datasets                  # names, sizes and descriptions of the bundled datasets
  bayes-bw datasets --json           # the same as a JSON list (with file paths, truth and noise level)
"""


def _add_datasets(sub):
    p = sub.add_parser(
        "datasets", help="list the bundled datasets",
        description="List the datasets installed with bayes_bw: Eq. 15 synthetic records of the present model "
        "with known truth (Section 3.4 harmonic cases, Table 5 and Table 6 parameter sets, a random "
        "rail-unevenness input). Load one in Python with bayes_bw.load_dataset(NAME).",
        epilog=DATASETS_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("--json", action="store_true", help="print a JSON list of objects, one per dataset")
    p.set_defaults(func=_run_datasets)


def _run_datasets(args) -> int:
    from .datasets import DEFAULT_DATASET, dataset_info, dataset_path, list_datasets

    rows = []
    for name, description in list_datasets().items():
        info = dataset_info(name)
        rows.append({
            "name": name,
            "default": name == DEFAULT_DATASET,
            "n_samples": info.get("n_samples"),
            "description": description,
            "truth": info.get("truth"),
            "path": str(dataset_path(name)),
        })
    if args.json:
        print(json.dumps(rows))
        return 0
    width = max([len(r["name"]) for r in rows] + [4])
    print(f"{'NAME':{width}s}  SAMPLES  DESCRIPTION")
    for r in rows:
        print(f"{r['name']:{width}s}  {r['n_samples']:7d}  {r['description']}")
    print(f"default for `bayes-bw fit`: {DEFAULT_DATASET}; load in Python with bayes_bw.load_dataset(NAME)")
    return 0


# --------------------------------------------------------------------------
# sample, fit
# --------------------------------------------------------------------------
SAMPLE_EPILOG = """\
examples:
  bayes-bw sample data.csv -o run                  # posterior.nc, summary.json/.csv, corner/trace/loop.png
  bayes-bw sample data.csv -o run --eps 0.05       # noise level known: fix it
  bayes-bw sample data.csv -o run --noise additive # constant-sd sensor noise instead of Eq. 15's relative noise
  bayes-bw sample data.csv -o run --prior n=1:6 --backend run/chain.h5   # resumable after Ctrl-C

exit status: 0 converged, 3 the chain stopped at --max-steps without meeting the stopping rule (files written,
the summary and the report say so), 2 bad input.
"""

FIT_EPILOG = """\
examples:
  bayes-bw fit -o run                              # the bundled default dataset: estimate, posterior, report
  bayes-bw fit data.csv -o run --m0 0.6 --n0 2     # two-stage start from another initial guess
  bayes-bw fit table5_3hz -o run --json            # a bundled dataset; summary.json on stdout

exit status: 0 converged, 3 the chain stopped at --max-steps without meeting the stopping rule (files written,
the summary and the report say so), 2 bad input.
"""

REPORT_EPILOG = """\
examples:
  bayes-bw report run                              # writes run/report.html; open it in a browser
  bayes-bw report run -o lab/report_3hz.html       # somewhere else
  bayes-bw report run --data data.csv              # show the truth recorded in the data's JSON sidecar
  bayes-bw report run --json                       # the path and every check as one JSON object
"""


def _parse_priors(items) -> dict[str, tuple[float, float]]:
    """``["n=1:6", "c=0:0.5"]`` -> ``{"n": (1.0, 6.0), ...}``."""
    out: dict[str, tuple[float, float]] = {}
    for item in items or []:
        if "=" not in item or ":" not in item.split("=", 1)[1]:
            raise UsageError(f"--prior: expected NAME=LOW:HIGH (e.g. n=1:6), got {item!r}")
        key, rng = item.split("=", 1)
        lo, hi = rng.split(":", 1)
        try:
            out[key.strip()] = (float(lo), float(hi))
        except ValueError:
            raise UsageError(f"--prior: bounds of {key.strip()!r} are not numbers: {rng!r}") from None
    return out


def _add_noise_option(p):
    p.add_argument("--noise", default="eq15", choices=["eq15", "additive", "mixed"],
                   help="noise model: eq15 = the paper's relative noise, variance max(eps^2 z^2, sigma0^2); "
                   "additive = constant sd sigma (sensor noise); mixed = eps^2 z^2 + sigma^2. Choose by the "
                   "residuals against |z| in the report")


def _add_posterior_options(p):
    p.add_argument("-o", "--output", required=True, metavar="RUN_DIR", help="directory for the results")
    p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start ball, the sampler and the predictive")
    p.add_argument("--eps", type=float, default=None, metavar="FIXED",
                   help="fix the Eq. 15 noise level (default: sample it, log-uniform prior)")
    p.add_argument("--max-steps", type=int, default=20000, help="cap on the chain length (steps)")
    p.add_argument("--walkers", type=int, default=32, help="ensemble size (>= 2 x number of sampled coordinates)")
    p.add_argument("--prior", action="append", metavar="NAME=LOW:HIGH",
                   help="uniform prior bounds of one parameter (repeatable); default: the model's bounds")
    p.add_argument("--no-constraints", action="store_true",
                   help="drop the physical constraints alpha > 0, beta + gamma > 0")
    p.add_argument("--backend", metavar="FILE.h5",
                   help="save every step to this HDF5 file; rerunning the same command resumes the chain")
    p.add_argument("--predictive", action="store_true", help="store posterior-predictive draws in posterior.nc")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: on a terminal only)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of a table")
    _add_noise_option(p)
    p.add_argument("--warmup", type=float, default=0.0, metavar="SECONDS",
                   help="simulate the first SECONDS of the record but leave them out of the likelihood (an "
                   "unknown initial hysteretic state; 0: the state starts at z0 = 0 and every sample counts)")


def _add_sample(sub):
    p = sub.add_parser(
        "sample", help="sample the posterior of the parameters and the noise level (emcee)",
        description="Sample the posterior of theta and the noise parameters (the Eq. 15 noise level eps by default; "
        "see --noise) for a record of x and z "
        "(CSV with columns t,x,z; a JSON sidecar is optional) with an emcee ensemble, started around the "
        "two-stage estimate, until the chain is longer than 50 autocorrelation times with R-hat <= 1.01 and "
        "ESS >= 1000. Writes posterior.nc (arviz InferenceData), summary.json, summary.csv and the plots "
        "corner.png, trace.png, loop.png into RUN_DIR.",
        epilog=SAMPLE_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", metavar="DATA", help="CSV file with columns t, x, z (or a bundled dataset name)")
    _add_posterior_options(p)
    p.set_defaults(func=_run_sample)


def _add_fit(sub):
    from .datasets import DEFAULT_DATASET

    p = sub.add_parser(
        "fit", help="two-stage estimate, then the posterior, in one go",
        description="Run the two-stage estimator (Section 3.3) and sample the posterior started from its "
        "result; writes estimate.json, everything `bayes-bw sample` writes, and the self-contained HTML report "
        "report.html (see `bayes-bw report`). Without DATA, fits the bundled default dataset (see "
        "`bayes-bw datasets`).",
        epilog=FIT_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", nargs="?", metavar="DATA",
                   help=f"CSV file with columns t, x, z, or a bundled dataset name (default: {DEFAULT_DATASET})")
    p.add_argument("--m0", type=float, default=0.4, help="initial m of the two-stage estimator (Table 2)")
    p.add_argument("--n0", type=float, default=1.0, help="initial n of the two-stage estimator (Table 2)")
    _add_posterior_options(p)
    p.set_defaults(func=_run_fit)


def _posterior_run(args, data, start) -> int:
    from .sampler import sample

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output {str(out)!r} exists and is not a directory")
    priors = _parse_priors(args.prior)
    try:
        res = sample(data, args.model, priors=priors or None, constraints=None if args.no_constraints else "physical",
                     eps=args.eps, start=start, n_walkers=args.walkers, seed=args.seed, max_steps=args.max_steps,
                     noise=args.noise, warmup=args.warmup,
                     backend=args.backend, progress=False if args.no_progress else None,
                     posterior_predictive=args.predictive)
    except KeyboardInterrupt:
        if args.backend:
            print(f"bayes-bw {args.command}: interrupted; every completed step is in {args.backend}; "
                  "run the same command again to resume", file=sys.stderr)
        raise
    paths = res.save(out, plots=not args.no_plots, estimate=args.command == "fit")
    summary = res.summary_dict()
    rc = 0 if res.converged else EXIT_NOT_CONVERGED
    if args.json:
        print(json.dumps(summary))
        return rc
    print(f"bayes_bw {__version__} -- posterior of the {res.model.name} model, {data.n_samples} samples "
          f"({data.name or 'data'})")
    print(f"  {res.message}")
    print(f"  {res.n_walkers} walkers x {res.n_steps} steps in {res.wall_s:.1f} s; burn-in {res.burn}, thin "
          f"{res.thin}, {summary['n_draws']} draws; acceptance {summary['acceptance']:.2f}")
    print(f"  {'':6s} {'mean':>10s} {'sd':>10s} {'90% HDI':>23s} {'ESS bulk':>9s} {'R-hat':>7s}")
    for name, row in summary["params"].items():
        print(f"  {name:6s} {row['mean']:10.4g} {row['sd']:10.3g} [{row['hdi_low']:10.4g}, {row['hdi_high']:10.4g}]"
              f" {row['ess_bulk']:9.0f} {row['r_hat']:7.4f}")
    print(f"  wrote {', '.join(sorted(p.name for p in paths.values()))} in {out}")
    if res.removed_stale:
        print(f"  removed {', '.join(res.removed_stale)} of an earlier run in {out}")
    if not res.converged:
        print(f"bayes-bw {args.command}: warning: the chain stopped without meeting the stopping rule; "
              f"the files are written, but do not use the posterior (exit status {EXIT_NOT_CONVERGED})",
              file=sys.stderr)
    return rc


def _run_sample(args) -> int:
    data = _load_data(args.data)
    return _posterior_run(args, data, start=None)


def _run_fit(args) -> int:
    from .estimate import estimate

    if args.data is None:
        from .datasets import DEFAULT_DATASET, load_dataset

        data = load_dataset(DEFAULT_DATASET)
    else:
        data = _load_data(args.data)
    est = estimate(data, model=args.model, m0=args.m0, n0=args.n0, noise=args.noise)
    if not args.json:
        state = "converged" if est.converged else f"did not converge ({est.message})"
        print(f"two-stage estimate {state}: " + ", ".join(f"{k}={v:.4g}" for k, v in est.params.items())
              + (f"; E_z = {100 * est.E_z:.2f} %" if np.isfinite(est.E_z) else ""))
    rc = _posterior_run(args, data, start=est)
    report_rc = _fit_report(args, data)
    return rc if rc else report_rc


def _add_report(sub):
    p = sub.add_parser(
        "report", help="write the self-contained HTML report of a run directory",
        description="Read a run directory written by `bayes-bw sample` or `bayes-bw fit` and write one HTML file "
        "with every plot embedded (no external files, scripts or network): the data, the two-stage estimate, "
        "the posterior summary (mean, sd, 90 % HDI, MCSE, ESS, R-hat, tau), diagnostics with plain-language "
        "warnings (low ESS, high R-hat, stuck walkers, posterior piled at a prior bound, short chain), corner "
        "plot, traces, the hysteresis loop with the 90 % posterior-predictive band, E_z (Eq. 16) of the "
        "posterior-mean prediction, and the truth with its coverage when the data carry one.",
        epilog=REPORT_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="directory with posterior.nc (from `sample` or `fit`)")
    p.add_argument("-o", "--output", metavar="FILE", help="report file (default: RUN_DIR/report.html)")
    p.add_argument("--data", metavar="DATA",
                   help="the record the run was sampled on (CSV or bundled dataset name), for its truth and "
                   "units; must hold the same t, x, z (default: the bundled dataset of the run's data name)")
    p.add_argument("--json", action="store_true", help="print the report path and the checks as one JSON object")
    p.set_defaults(func=_run_report)


def _run_report(args) -> int:
    from .report import diagnose, load_run, write_report

    data = _load_data(args.data) if args.data else None
    run = load_run(args.run_dir, data=data)
    out = Path(args.output) if args.output else None
    if out is not None and out.is_dir():
        raise UsageError(f"-o/--output {str(out)!r} is a directory; give a file name such as report.html")
    path = write_report(run, out)
    checks = diagnose(run)
    stats = run.predictive_stats()
    warnings_ = [c for c in checks if not c.ok]
    if args.json:
        print(json.dumps({
            "report": str(path),
            "run_dir": str(run.directory),
            "warnings": len(warnings_),
            "E_z": None if not stats or not np.isfinite(stats.get("E_z", np.nan)) else float(stats["E_z"]),
            "checks": [{"check": c.check, "ok": c.ok, "value": c.value, "rule": c.threshold, "message": c.message}
                       for c in checks],
        }))
        return 0
    print(f"bayes_bw {__version__} -- report of {run.directory} ({run.data.name or 'data'}, "
          f"{run.model.name} model)")
    for c in checks:
        print(f"  {'ok  ' if c.ok else 'WARN'}  {c.check:20s} {c.value}")
    print(f"  wrote {path}" + (f" ({len(warnings_)} warning{'s' if len(warnings_) != 1 else ''})" if warnings_
                               else ""))
    return 0


def _fit_report(args, data) -> int:
    """Write RUN_DIR/report.html after ``fit``; 1 (with a one-line warning) if that fails."""
    from .report import write_report

    try:
        path = write_report(args.output, data=data)
    except Exception as exc:  # the posterior is saved: say so instead of a traceback
        print(f"bayes-bw fit: warning: report.html not written ({type(exc).__name__}: {_one_line(exc)}); "
              f"the run directory is complete, retry with `bayes-bw report {args.output}`", file=sys.stderr)
        return 1
    if not args.json:
        print(f"  report: {path}")
    return 0


# --------------------------------------------------------------------------
# estimate
# --------------------------------------------------------------------------
ESTIMATE_EPILOG = """\
examples:
  bayes-bw simulate --noise 0.05 --seed 1 -o data.csv && bayes-bw estimate data.csv
  bayes-bw estimate data.csv --json                   # one JSON object: model, params, stage1, E_z, cov, ...
  bayes-bw estimate data.csv --multistart             # the Table 4 grid of (m0, n0), best converged fit
  bayes-bw estimate data.csv --paper                  # the paper's two stages only (derivative form)
  bayes-bw estimate harmonic_3hz_5pct                 # a bundled dataset (bayes-bw datasets)
  bayes-bw estimate swept_sine_table6 --bootstrap 20  # uncertainty with the input noise (non-periodic input)

exit status: 0 converged, 1 the fit did not converge (the reason is printed), 2 bad input.
"""


def _add_estimate(sub):
    p = sub.add_parser(
        "estimate", help="two-stage estimate (Section 3.3) with output-error refinement",
        description="Estimate the model parameters from a record of x and z: stage 1 linear least squares "
        "with (m0, n0) fixed (Eqs. 8-9), stage 2 Levenberg-Marquardt on the equation error with the "
        "Appendix A Jacobian (Eqs. 10-14), stage 3 least squares of the simulated z against the measured z.",
        epilog=ESTIMATE_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", metavar="DATA", help="CSV file with columns t, x, z (or a bundled dataset name)")
    p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--m0", type=float, default=0.4, help="m fixed in stage 1")
    p.add_argument("--n0", type=float, default=1.0, help="n fixed in stage 1")
    p.add_argument("--form", default="integral", choices=["integral", "derivative"],
                   help="equation-error form of stages 1-2")
    p.add_argument("--no-refine", action="store_true", help="skip stage 3 (output-error refinement)")
    p.add_argument("--paper", action="store_true",
                   help="the paper's procedure: derivative form, unbounded LM, no refinement "
                        "(biased: gamma +48 %% and n -12.5 %% on the noise-free canonical record; "
                        "for comparison with the paper)")
    p.add_argument("--weights", default=None, choices=["relative", "none", "mixed"],
                   help="stage-3 weights (default: those of --noise: relative, none, mixed)")
    _add_noise_option(p)
    p.add_argument("--multistart", action="store_true",
                   help="run from every (m0, n0) of the paper's Table 4 and keep the best converged fit")
    p.add_argument("--bootstrap", type=int, default=0, metavar="B",
                   help="also run a parametric bootstrap with B replicates (Eq. 15 noise on x and z): "
                        "the uncertainty with the input noise, which the standard errors leave out")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap replicates")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_estimate)


def _load_data(spec: str):
    """A CSV file, or a bundled dataset by name (``bayes-bw datasets``)."""
    from .data import read_csv

    path = Path(spec)
    if not path.exists() and path.suffix == "":
        from .datasets import list_datasets, load_dataset

        names = list_datasets()
        if spec in names:
            return load_dataset(spec)
        raise FileNotFoundError(f"no data file or bundled dataset named {spec!r}; give a CSV file with columns "
                                f"t, x, z or one of the bundled datasets: {', '.join(names)}")
    return read_csv(path)


def _run_estimate(args) -> int:
    import warnings

    from .estimate import estimate, multistart
    from .exceptions import ConvergenceWarning, InputNoiseWarning

    data = _load_data(args.data)
    kw = dict(form=args.form, refine=not args.no_refine, paper=args.paper, weights=args.weights, noise=args.noise)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        if args.multistart:
            ms = multistart(data, args.model, **kw)
            res = ms.best if ms.best is not None else min(ms.results, key=lambda r: r.E_z)
        else:
            ms = None
            res = estimate(data, args.model, m0=args.m0, n0=args.n0, **kw)
    boot = None
    if args.bootstrap:
        if args.bootstrap < 2:
            raise UsageError(f"--bootstrap: needs at least 2 replicates, got {args.bootstrap}")
        if not res.converged:
            raise UsageError("--bootstrap: the estimate did not converge; there is nothing to bootstrap")
        from .estimate import bootstrap

        m0, n0 = (args.m0, args.n0) if ms is None else ms.grid[ms.results.index(res)]
        opts = dict(kw, m0=m0, n0=n0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", InputNoiseWarning)
            boot = bootstrap(data, args.model, replicates=args.bootstrap, seed=args.seed, result=res, **opts)
        for w in caught:
            if issubclass(w.category, InputNoiseWarning):
                print(f"bayes-bw estimate: warning: {_one_line(w.message)}", file=sys.stderr)
    if args.json:
        out = res.to_dict()
        out["data"] = str(args.data)
        if boot is not None:
            out["bootstrap"] = {k: v for k, v in boot.to_dict().items() if k != "estimate"}
        if ms is not None:
            out["multistart"] = [
                {"m0": g[0], "n0": g[1], "params": r.to_dict()["params"], "E_z": r.to_dict()["E_z"],
                 "converged": r.converged, "message": r.message}
                for g, r in zip(ms.grid, ms.results)
            ]
        print(json.dumps(out))
    else:
        print(f"bayes_bw {__version__} -- estimate from {args.data} ({data.n_samples} samples, "
              f"input model: {res.excitation.info.get('method', res.excitation.kind)})")
        if ms is not None:
            print(ms.table())
            print("best converged start:" if ms.best is not None else "no start converged; smallest E_z:")
        print(res.summary())
        if boot is not None:
            print(boot.summary())
    return 0 if res.converged else 1


# --------------------------------------------------------------------------
# reproduce
# --------------------------------------------------------------------------
REPRODUCE_EPILOG = """\
examples:
  bayes-bw reproduce table2                 # noise 1/2/5/10 %: paper row, ours, median errors over 20 seeds
  bayes-bw reproduce table3 --seeds 5       # 1/3/5/7 Hz at 5 %
  bayes-bw reproduce table4 --json          # the (m0, n0) starts and the multi-start fit, as JSON
"""


def _add_reproduce(sub):
    p = sub.add_parser(
        "reproduce", help="the paper's Tables 2-4 beside ours",
        description="Reproduce the numerical study of Section 3.4 (truth c=0.05, m=0.6, alpha=1, beta=0.8, "
        "gamma=0.2, n=3; x = sin(2 pi f t); 200 Hz; 10 cycles; Eq. 15 noise on x and z): for every setting the "
        "paper's row, a one-seed row of each of our estimators, and the median absolute relative error per "
        "parameter over the seeds.",
        epilog=REPRODUCE_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("table", choices=["table2", "table3", "table4"], help="which table")
    p.add_argument("--seeds", type=int, default=20, help="noise realisations for the medians")
    p.add_argument("--seed", type=int, default=0, help="first seed (the one-seed rows)")
    p.add_argument("--methods", default="paper-form,two-stage,default",
                   help="comma-separated estimators: paper-form, two-stage, default")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_reproduce)


def _run_reproduce(args) -> int:
    from .reproduce import METHODS, TABLES

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UsageError(f"--methods: expected a comma-separated subset of {', '.join(METHODS)}, "
                         f"got {args.methods!r}")
    if args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    t0 = time.perf_counter()
    table = TABLES[args.table](seeds=args.seeds, seed=args.seed, methods=methods)
    if args.json:
        out = table.to_dict()
        out["seconds"] = time.perf_counter() - t0
        print(json.dumps(out))
        return 0
    print(table.format())
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0


# --------------------------------------------------------------------------
# sensitivity to the initial m (Table 4)
# --------------------------------------------------------------------------
SENSITIVITY_EPILOG = """\
examples:
  bayes-bw sensitivity -o sens                         # harmonic_3hz_1pct, the Table 4 grid + m0 = 0.9, 1.0
  bayes-bw sensitivity data.csv -o sens --json         # your record; print the result as one JSON object
  bayes-bw sensitivity -o sens --starts 0.6:1,0.8:3 --max-steps 2000   # a quick look

exit status: 0 every posterior converged, 3 at least one stopped at --max-steps without meeting the stopping
rule (files written), 2 bad input.
"""


def _parse_starts(text: str) -> list[tuple[float, float]]:
    """``"0.6:1,0.8:3"`` -> ``[(0.6, 1.0), (0.8, 3.0)]``."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        parts = item.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            out.append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise UsageError(f"--starts: expected M0:N0 pairs separated by commas (e.g. 0.6:1,0.8:3), "
                             f"got {item!r}") from None
    if not out:
        raise UsageError(f"--starts: no M0:N0 pair in {text!r}")
    return out


def _add_sensitivity(sub):
    p = sub.add_parser(
        "sensitivity", help="estimate and posterior from every initial (m0, n0) of the paper's Table 4",
        description="For every start (m0, n0) of the paper's Table 4 (plus m0 = 0.9 and 1.0 at n0 = 3) run the "
        "paper's two stages (derivative form, Levenberg-Marquardt), the default refined estimate, and the "
        "posterior started from each; compare the posteriors across starts (standardised differences of the "
        "means, overlap of the 90 % HDIs, R-hat with each start as a chain). Writes sensitivity.csv, "
        "sensitivity.json and sensitivity.png into DIR.",
        epilog=SENSITIVITY_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", metavar="DATA", nargs="?", default="harmonic_3hz_1pct",
                   help="CSV file with columns t, x, z, or a bundled dataset name (Table 4 is at 1 %% noise)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the results")
    p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--starts", metavar="M0:N0,...", default=None,
                   help="starts instead of the Table 4 grid (m0 = 0.9 and 1.0 at n0 = 3 are added unless "
                   "--no-extra)")
    p.add_argument("--no-extra", action="store_true", help="do not add m0 = 0.9 and 1.0 (n0 = 3)")
    p.add_argument("--seed", type=int, default=0, help="first seed of the posteriors (one per start)")
    p.add_argument("--max-steps", type=int, default=20000, help="cap on each chain's length (steps)")
    p.add_argument("--no-posterior", action="store_true", help="estimates only")
    p.add_argument("--json", action="store_true", help="print sensitivity.json to stdout instead of a table")
    p.set_defaults(func=_run_sensitivity)


def _run_sensitivity(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .sampler import _write_text
    from .sensitivity import initial_m_sensitivity, sensitivity_plot

    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    grid = _parse_starts(args.starts) if args.starts is not None else None
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output: {str(out)!r} exists and is not a directory")
    data = _load_data(args.data)
    t0 = time.perf_counter()
    res = initial_m_sensitivity(data, args.model, grid, m0_extra=() if args.no_extra else (0.9, 1.0),
                                sample_kwargs={"max_steps": args.max_steps}, seed=args.seed,
                                posterior_from=() if args.no_posterior else ("paper", "refined"))
    out.mkdir(parents=True, exist_ok=True)
    d = res.to_dict()
    d["data"] = str(args.data)
    d["seconds"] = time.perf_counter() - t0
    _write_text(out / "sensitivity.csv", res.table().to_csv(index=False, float_format="%.10g"))
    text = json.dumps(d, indent=2) + "\n"
    _write_text(out / "sensitivity.json", text)
    fig = sensitivity_plot(res, out / "sensitivity.png")
    plt.close(fig)
    unconverged = [(mode, g) for mode in res.posterior_modes for g, p in zip(res.grid, res.posteriors[mode])
                   if not p.converged]
    rc = EXIT_NOT_CONVERGED if unconverged else 0
    if args.json:
        print(json.dumps(d))
        return rc
    print(res.format())
    print(f"wrote {out / 'sensitivity.csv'}, {out / 'sensitivity.json'}, {out / 'sensitivity.png'} "
          f"({d['seconds']:.1f} s)")
    if unconverged:
        starts = ", ".join(f"{mode} m0={g[0]:g} n0={g[1]:g}" for mode, g in unconverged)
        print(f"bayes-bw sensitivity: warning: {len(unconverged)} posterior(s) stopped without meeting the "
              f"stopping rule ({starts}); their intervals are not comparable (exit status "
              f"{EXIT_NOT_CONVERGED})", file=sys.stderr)
    return rc


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------
MAIN_EPILOG = """\
examples:
  bayes-bw fit -o run                            # the bundled default dataset: estimate, posterior, run/report.html
  bayes-bw fit data.csv -o run                   # your record (CSV with columns t, x, z)
  bayes-bw report run                            # (re)write run/report.html from a run directory
  bayes-bw estimate data.csv --json              # two-stage estimate only, as JSON
  bayes-bw simulate --noise 0.05 -o data.csv     # Eq. 15 synthetic data
  bayes-bw datasets                              # the bundled datasets
  bayes-bw COMMAND --help                        # options and examples of one command

exit status: 0 success, 1 a fit did not converge (estimate) or the report could not be written (fit),
3 a sampler stopped at --max-steps without meeting its stopping rule (sample, fit, sensitivity: the files
are written and say so), 2 bad input (one line on stderr: "bayes-bw COMMAND: error: ..."), 130 interrupted,
141 the reader of the output went away (e.g. `| head`).
"""


# --------------------------------------------------------------------------
# compare
# --------------------------------------------------------------------------
COMPARE_EPILOG = """\
examples:
  bayes-bw compare swept_sine_table6 -o cmp            # Bouc-Wen vs coupled vs present
  bayes-bw compare data.csv -o cmp --models bw present --max-steps 2000 --json
"""


def _add_compare(sub):
    p = sub.add_parser(
        "compare", help="fit several models to one record and rank them by E_z (Eq. 16) and LOO",
        description="Fit the Bouc-Wen (Eq. 2), coupled (Eq. 5) and present (Eq. 6) models to the same record "
        "(two-stage estimate, then the posterior started there) and rank them by E_z (Eq. 16) of the estimate "
        "and of the posterior mean, and by PSIS-LOO (arviz compare). LOO treats the samples as exchangeable; "
        "for an autocorrelated record it over-states the evidence (see bayes_bw.compare). Writes "
        "comparison.json, comparison.csv and one run directory per model into DIR.",
        epilog=COMPARE_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", metavar="DATA", help="CSV file with columns t, x, z (or a bundled dataset name)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the results")
    p.add_argument("--models", nargs="+", default=["bw", "coupled", "present"], choices=sorted(MODELS),
                   help="models to compare (at least two)")
    p.add_argument("--seed", type=int, default=0, help="seed of every posterior run")
    p.add_argument("--max-steps", type=int, default=20000, help="cap on each chain's length (steps)")
    p.add_argument("--json", action="store_true", help="print comparison.json to stdout instead of a table")
    p.set_defaults(func=_run_compare)


def _run_compare(args) -> int:
    from .compare import compare_models

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output {str(out)!r} exists and is not a directory")
    if len(set(args.models)) < 2:
        raise UsageError(f"--models: need at least two distinct models, got {' '.join(args.models)}")
    data = _load_data(args.data)
    res = compare_models(data, models=tuple(dict.fromkeys(args.models)), seed=args.seed,
                         sample_kwargs={"max_steps": args.max_steps})
    res.save(out)
    if args.json:
        print(json.dumps(res.to_dict()))
    else:
        print(res.format())
        print(f"wrote comparison.json, comparison.csv and {', '.join(res.fits)}/ in {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="bayes-bw",
        description="Bayesian parameter estimation of rate-dependent stick-slip hysteresis "
        "(generalized Bouc-Wen models).",
        epilog=MAIN_EPILOG, formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"bayes-bw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_simulate(sub)
    _add_datasets(sub)
    _add_estimate(sub)
    _add_reproduce(sub)
    _add_sample(sub)
    _add_fit(sub)
    _add_report(sub)
    _add_sensitivity(sub)
    _add_compare(sub)
    return parser


def _prog(args) -> str:
    cmd = getattr(args, "command", None)
    return f"bayes-bw {cmd}" if cmd else "bayes-bw"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv=None) -> int:
    parser = build_parser()
    args = None
    try:
        try:
            args, extra = parser.parse_known_args(argv)
            if extra:  # name the subcommand they were given to
                raise UsageError(f"unrecognized arguments: {' '.join(extra)}", prog=_prog(args))
        except SystemExit as exc:  # --help, --version: flush here so a closed pipe is handled below
            sys.stdout.flush()
            return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
        if getattr(args, "func", None) is None:
            parser.print_help()
            sys.stdout.flush()
            return EXIT_USAGE
        rc = int(args.func(args) or 0)
        sys.stdout.flush()
        return rc
    except UsageError as exc:
        print(f"{exc.prog or _prog(args)}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, TypeError, FileNotFoundError, IsADirectoryError, PermissionError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        print(f"{_prog(args)}: error: {_one_line(msg)}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader went away (``bayes-bw datasets | head -1``): stop quietly like other
        # command-line tools; point stdout at /dev/null so the final flush cannot fail again
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print(f"{_prog(args)}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

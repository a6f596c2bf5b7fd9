"""``bayes-bw sample``, ``fit`` and ``report``: the posterior, its run directory and its report."""

from __future__ import annotations

import json
import sys

from .._independence import pilot_line
from .._io import dumps_json
from .._version import __version__
from ..models import MODELS
from ._common import (
    _REAL,
    _SEED,
    _SEED_HELP,
    EXIT_NOT_CONVERGED,
    MAX_EPS,
    MAX_STEPS,
    MAX_WALKER_STEPS,
    MAX_WALKERS,
    Path,
    UsageError,
    _float_type,
    _Formatter,
    _int_type,
    _load_data,
    _one_line,
    np,
)

# --------------------------------------------------------------------------
# sample, fit
# --------------------------------------------------------------------------
SAMPLE_EPILOG = """\
examples:
  bayes-bw sample data.csv -o run                  # posterior.nc, summary.json/.csv, corner/trace/loop.png
  bayes-bw sample data.csv -o run --eps 0.05       # noise level known: fix it
  bayes-bw sample data.csv -o run --noise additive # constant-sd sensor noise instead of Eq. 15's relative noise
  bayes-bw sample sweep.csv -o run --likelihood eiv # noise on x of a non-periodic record: the input is latent
  bayes-bw sample data.csv -o run --prior n=1:6 --backend run/chain.h5   # resumable after Ctrl-C

exit status: 0 converged, 3 the chain stopped at --max-steps without meeting the stopping rule (files written,
the summary and the report say so), 2 bad input.
"""

FIT_EPILOG = """\
examples:
  bayes-bw fit -o run                              # the bundled default dataset: estimate, posterior, report
  bayes-bw fit data.csv -o run --m0 0.6 --n0 2     # two-stage start from another initial guess
  bayes-bw fit table5_3hz -o run --json            # a bundled dataset; summary.json on stdout
  bayes-bw fit est.csv --model oscillator-bw -o run   # a force-input record (t, u, y); predictive.png, loop.png
  bayes-bw fit est.csv --model oscillator-bw --noise mixed -o run   # noise eps^2 y^2 + sigma^2 (default additive)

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


def _add_noise_option(p, oscillators: bool = False):
    if not oscillators:
        p.add_argument("--noise", default="eq15", choices=["eq15", "additive", "mixed"],
                       help="noise model: eq15 = the paper's relative noise, variance max(eps^2 z^2, sigma0^2); "
                       "additive = constant sd sigma (sensor noise); mixed = eps^2 z^2 + sigma^2. Choose by the "
                       "residuals against |z| in the report")
        return
    p.add_argument("--noise", default=None, choices=["eq15", "additive", "mixed", "fixed"],
                   help="noise model (default eq15; additive for the oscillator models): eq15 = the paper's "
                   "relative noise, variance max(eps^2 z^2, sigma0^2); additive = constant sd sigma (sensor noise), "
                   "sampled; mixed = eps^2 z^2 + sigma^2; fixed (oscillator models only) = white noise of the "
                   "estimate's period-to-period sd, not sampled. Choose by the residuals against |z| in the report")


def _add_posterior_options(p, oscillators: bool = False):
    from ..models import OSCILLATORS

    p.add_argument("-o", "--output", required=True, metavar="RUN_DIR",
                   help="directory for the results, replaced all at once at the end (other files in it are kept)")
    if oscillators:
        p.add_argument("--model", default="present", choices=sorted(MODELS) + sorted(OSCILLATORS),
                       help="model (Eq. 6, Eq. 5 or Eq. 2); oscillator-*: a force-driven oscillator on a t, u, y "
                       "record (posterior under --noise applied to y; --eps, --backend, "
                       "--warmup, --constraint, --coordinates, --predictive, --m0, --n0 do not apply)")
        from .oscillator import add_oscillator_fit_options

        add_oscillator_fit_options(p, only=" (oscillator models)")
        p.add_argument("--drop-periods", type=_int_type(0, 1000), default=0, metavar="K",
                       help="leave the first K whole periods of a periodic record out of the likelihood (the "
                       "response is still simulated from rest): for a record that does not start at rest "
                       "(oscillator models)")
    else:
        p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--seed", type=_SEED, default=0,
                   help="seed of the start ball, the sampler and the predictive (a resumed chain keeps its own)"
                   + _SEED_HELP)
    p.add_argument("--eps", type=_float_type(0.0, MAX_EPS, lo_open=True), default=None, metavar="FIXED",
                   help=f"fix the Eq. 15 noise level, in (0, {MAX_EPS:g}] (default: sample it, log-uniform prior)")
    p.add_argument("--max-steps", type=_int_type(1, MAX_STEPS), default=20000,
                   help=f"cap on the chain length (steps), in [1, {MAX_STEPS}]")
    p.add_argument("--walkers", type=_int_type(2, MAX_WALKERS), default=32,
                   help=f"ensemble size (>= 2 x number of sampled coordinates, <= {MAX_WALKERS}; walkers x "
                   f"max-steps <= {MAX_WALKER_STEPS:.0e})")
    p.add_argument("--prior", action="append", metavar="NAME=LOW:HIGH",
                   help="uniform prior bounds of one parameter (repeatable); default: the model's bounds")
    p.add_argument("--constraint", default="bounded", choices=["bounded", "bouc-wen-stable", "none"],
                   help="admissible parameter sets: 'bounded' (alpha > 0 and a finite simulated response over "
                   "the record), 'bouc-wen-stable' (also beta + gamma > 0), 'none'")
    p.add_argument("--no-constraints", action="store_true", help="the same as --constraint none")
    p.add_argument("--coordinates", default="scale-free", choices=["scale-free", "log", "paper"],
                   help="where the walkers move (results are always in the paper's parameters)")
    p.add_argument("--backend", metavar="FILE.h5",
                   help="save every step to this HDF5 file; rerunning the same command resumes the chain")
    p.add_argument("--predictive", action="store_true", help="store posterior-predictive draws in posterior.nc")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: on a terminal only)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of a table")
    _add_noise_option(p, oscillators)
    p.add_argument("--likelihood", default="auto", choices=["auto", "conditional", "eiv"],
                   help="conditional = given the input model built from the measured x; eiv = errors in "
                   "variables, the true input latent (present and bw models, eq15 noise); auto = conditional when "
                   "the input is known (measured xdot column, noise-free x, periodic record), eiv on a "
                   "non-periodic record with noise on x")
    p.add_argument("--moves", default="auto", choices=["auto", "ensemble"],
                   help="auto = a 200-step pilot fits a Student t to the posterior and, where it fits, 80 %% of "
                   "the steps are independence proposals from it; ensemble = the DE and snooker moves alone")
    p.add_argument("--warmup", type=_float_type(0.0, None), default=0.0, metavar="SECONDS",
                   help="simulate the first SECONDS of the record but leave them out of the likelihood (an "
                   "unknown initial hysteretic state; 0: the state starts at z0 = 0 and every sample counts)")


def _add_sample(sub):
    p = sub.add_parser(
        "sample", help="sample the posterior of the parameters and the noise level (emcee)",
        description="Sample the posterior of theta and the noise parameters (the Eq. 15 noise level eps by "
        "default; see --noise) for a record of x and z "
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
    from ..datasets import DEFAULT_DATASET

    p = sub.add_parser(
        "fit", help="two-stage estimate, then the posterior, in one go",
        description="Run the two-stage estimator (Section 3.3) and sample the posterior started from its "
        "result; writes estimate.json, everything `bayes-bw sample` writes, and the self-contained HTML report "
        "report.html (see `bayes-bw report`). Without DATA, fits the bundled default dataset (see "
        "`bayes-bw datasets`).",
        epilog=FIT_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", nargs="?", metavar="DATA",
                   help=f"CSV file with columns t, x, z, or a bundled dataset name (default: {DEFAULT_DATASET}); "
                   "a force-input record with columns t, u, y for the oscillator models")
    p.add_argument("--m0", type=_REAL, default=0.4, help="initial m of the two-stage estimator (Table 2)")
    p.add_argument("--n0", type=_REAL, default=1.0, help="initial n of the two-stage estimator (Table 2)")
    _add_posterior_options(p, oscillators=True)
    p.set_defaults(func=_run_fit)


def _check_chain_size(args) -> None:
    if args.walkers * args.max_steps > MAX_WALKER_STEPS:
        raise UsageError(f"--walkers {args.walkers} x --max-steps {args.max_steps} = "
                         f"{args.walkers * args.max_steps:.3g} walker-steps; at most {MAX_WALKER_STEPS:.0e} "
                         "(the chain is held in memory)")


def _posterior_run(args, data, start) -> int:
    from .._staging import check_output_dir, check_output_file
    from ..sampler import sample

    out = check_output_dir(args.output)  # before sampling: a run never ends in an unwritable place
    if args.backend:
        backend = Path(args.backend)
        check_output_file(backend.resolve() if backend.is_symlink() else backend, "--backend")
    priors = _parse_priors(args.prior)
    _check_chain_size(args)
    constraints = "none" if args.no_constraints else args.constraint
    res = sample(data, args.model, priors=priors or None, constraints=constraints, coordinates=args.coordinates,
                 eps=args.eps, start=start, n_walkers=args.walkers, seed=args.seed, max_steps=args.max_steps,
                 noise=args.noise, warmup=args.warmup, backend=args.backend, likelihood=args.likelihood,
                 moves=args.moves, progress=False if args.no_progress else None,
                 posterior_predictive=args.predictive)
    report_rc = []
    finish = (lambda staging: _fit_report(args, data, staging, out, report_rc)) if args.command == "fit" else None
    paths = res.save(out, plots=not args.no_plots, estimate=args.command == "fit", finish=finish)
    summary = res.summary_dict()
    rc = 0 if res.converged else EXIT_NOT_CONVERGED
    if args.json:
        print(dumps_json(summary))
        return rc or max(report_rc, default=0)
    print(f"bayes_bw {__version__} -- posterior of the {res.model.name} model, {data.n_samples} samples "
          f"({data.name or 'data'})")
    choice = res.idata.posterior.attrs.get("likelihood_choice")
    if isinstance(choice, str):
        from ..likelihood.selection import LikelihoodChoice

        print(f"  likelihood: {LikelihoodChoice(**json.loads(choice)).line()}")
    if res.resumed:
        print(f"  resumed the chain in {args.backend} at step {res.resumed_from} (seed {res.seed} of its first run)")
    moves_line = pilot_line(res.idata.posterior.attrs.get("pilot"))
    if moves_line:
        print(f"  moves: {moves_line}")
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
    return rc or max(report_rc, default=0)


def _run_sample(args) -> int:
    _check_chain_size(args)
    data = _load_data(args.data)
    return _posterior_run(args, data, start=None)


def _run_fit(args) -> int:
    from ..estimate import estimate
    from .oscillator import check_record_for_model, is_oscillator_model, reject_options, run_oscillator_fit

    _check_chain_size(args)
    _parse_priors(args.prior)  # bad --prior before the estimate, not after
    if not is_oscillator_model(args.model):
        if args.noise == "fixed":
            raise UsageError(f"--noise fixed applies to the oscillator models only, not to {args.model} "
                             "(choose eq15, additive or mixed)")
        args.noise = args.noise or "eq15"
    if args.likelihood == "eiv":  # settings the filter does not support, before the estimate
        from ..likelihood.selection import eiv_unsupported

        why = eiv_unsupported(args.model, noise=args.noise, warmup=args.warmup)
        if why:
            raise UsageError(f"--likelihood eiv cannot be used: {why}; use --likelihood conditional")
    if args.data is None:
        from ..datasets import DEFAULT_DATASET, load_dataset

        data = load_dataset(DEFAULT_DATASET)
    else:
        data = _load_data(args.data)
    check_record_for_model(data, args.model, args.data)
    if is_oscillator_model(args.model):
        return run_oscillator_fit(args, data)
    reject_options(args, {"fix": None, "upsample": None, "max_nfev": None, "drop_periods": 0},
                   f"applies to the oscillator models only, not to {args.model}")
    est = estimate(data, model=args.model, m0=args.m0, n0=args.n0, noise=args.noise)
    if not args.json:
        state = "converged" if est.converged else f"did not converge ({est.message})"
        print(f"two-stage estimate {state}: " + ", ".join(f"{k}={v:.4g}" for k, v in est.params.items())
              + (f"; E_z = {100 * est.E_z:.2f} %" if np.isfinite(est.E_z) else ""))
    return _posterior_run(args, data, start=est)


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
    p.add_argument("-o", "--output", metavar="FILE",
                   help="report file (default: RUN_DIR/report.html); a regular file or a new name: a symbolic "
                   "link, FIFO or device is refused, not written through")
    p.add_argument("--data", metavar="DATA",
                   help="the record the run was sampled on (CSV or bundled dataset name), for its truth and "
                   "units; must hold the same t, x, z (default: the bundled dataset of the run's data name)")
    p.add_argument("--json", action="store_true", help="print the report path and the checks as one JSON object")
    p.set_defaults(func=_run_report)


def _run_report(args) -> int:
    from ..report import diagnose, load_run, write_report

    data = _load_data(args.data) if args.data else None
    run = load_run(args.run_dir, data=data)
    out = Path(args.output) if args.output else None
    if out is not None and out.is_dir() and not out.is_symlink():
        raise UsageError(f"-o/--output {str(out)!r} is a directory; give a file name such as report.html")
    if out is not None:
        from .._staging import check_output_file

        check_output_file(out)
    path = write_report(run, out)
    checks = diagnose(run)
    stats = run.predictive_stats()
    warnings_ = [c for c in checks if not c.ok]
    if args.json:
        print(dumps_json({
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


def _fit_report(args, data, staging: Path, target: Path, rc: list) -> dict:
    """Write report.html into the staging directory of ``fit``; on failure a one-line warning and exit status 1."""
    from ..report import REPORT_FILE, load_run, write_report

    try:
        path = write_report(load_run(staging, data=data, shown_as=target), staging / REPORT_FILE)
    except Exception as exc:  # the posterior is saved: say so instead of a traceback
        print(f"bayes-bw fit: warning: report.html not written ({type(exc).__name__}: {_one_line(exc)}); "
              f"the run directory is complete, retry with `bayes-bw report {args.output}`", file=sys.stderr)
        rc.append(1)
        return {}
    if not args.json:
        print(f"  report: {target / path.name}")
    return {"report": path}

"""``bayes-bw batch`` and ``bayes-bw joint``: many records at once, and one parameter set over several."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._io import dumps_json
from .._version import __version__
from ..models import MODELS
from ._common import (
    _POSITIVE,
    _REAL,
    _SEED,
    _SEED_HELP,
    MAX_EPS,
    MAX_STEPS,
    MAX_WALKERS,
    UsageError,
    _float_type,
    _Formatter,
    _int_type,
    _load_data,
)
from .posterior import _parse_priors

# --------------------------------------------------------------------------
# batch
# --------------------------------------------------------------------------
BATCH_EPILOG = """\
examples:
  bayes-bw batch table5_3hz table5_5hz table5_7hz -o t5        # 3 bundled records on a local cluster
  bayes-bw batch records/ -o out --workers 4 --max-steps 5000  # every CSV of a folder, 4 worker processes
  bayes-bw batch records/*.csv -o out --scheduler tcp://head:8786   # on a running dask scheduler
  bayes-bw batch records/ -o out --mode estimate --json        # two-stage estimates only

Run the same command again to resume: complete records are skipped, failed ones are tried again.

exit status: 0 every record ran (converged or not), 1 some record failed (see the reason column),
2 bad input.
"""


def _add_batch(sub):
    p = sub.add_parser(
        "batch", help="estimate / sample / fit many records at once on dask.distributed",
        description="Run `bayes-bw fit` (or sample, or estimate) over many records, one dask.distributed task "
        "per record: on a local cluster of --workers processes by default, or on a running scheduler "
        "(--scheduler; start it with `dask scheduler` and workers with `dask worker ADDRESS`). Writes one run "
        "directory per record under OUT/, and OUT/batch.csv, OUT/batch.json (one row per record: status, "
        "steps, wall time, each parameter's mean, sd and HDI, E_z) and OUT/batch.html (the table, the "
        "parameters against frequency and amplitude, links to each record's report). OUT must be on a file "
        "system every worker can write.",
        epilog=BATCH_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="CSV files with columns t, x, z, folders of them, or bundled dataset names")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="batch folder")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_int_type(0, 256), default=None, metavar="N",
                       help="local cluster of N worker processes (default: cores / threads; 0: no dask, "
                       "one record after another in this process)")
    where.add_argument("--scheduler", metavar="ADDR",
                       help="address of a running dask scheduler (tcp://host:8786) or its scheduler file")
    p.add_argument("--timeout", type=_POSITIVE, default=60.0, metavar="SECONDS",
                   help="wait this long for --scheduler to answer and for its first worker")
    p.add_argument("--mode", default="fit", choices=["fit", "sample", "estimate"],
                   help="per record: estimate + posterior + report.html, posterior only, or estimate only")
    p.add_argument("--threads", type=_int_type(1, 256), default=1, help="numba threads per record")
    p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of every record's posterior" + _SEED_HELP)
    p.add_argument("--eps", type=_float_type(0.0, MAX_EPS, lo_open=True), default=None, metavar="FIXED",
                   help="fix the Eq. 15 noise level (default: sample it, log-uniform prior)")
    p.add_argument("--max-steps", type=_int_type(1, MAX_STEPS), default=20000,
                   help=f"cap on each chain's length (steps), in [1, {MAX_STEPS}]")
    p.add_argument("--walkers", type=_int_type(2, MAX_WALKERS), default=32,
                   help=f"ensemble size (>= 2 x number of sampled coordinates, <= {MAX_WALKERS})")
    p.add_argument("--prior", action="append", metavar="NAME=LOW:HIGH",
                   help="uniform prior bounds of one parameter (repeatable); default: the model's bounds")
    p.add_argument("--no-constraints", action="store_true",
                   help="drop the physical constraints alpha > 0, beta + gamma > 0")
    p.add_argument("--m0", type=_REAL, default=0.4, help="initial m of the two-stage estimator (Table 2)")
    p.add_argument("--n0", type=_REAL, default=1.0, help="initial n of the two-stage estimator (Table 2)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots of each record")
    p.add_argument("--no-report", action="store_true", help="skip each record's report.html (fit)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: on a terminal only)")
    p.add_argument("--json", action="store_true", help="print batch.json to stdout instead of a table")
    p.set_defaults(func=_run_batch)


def _run_batch(args) -> int:
    from ..batch import run_batch

    if args.workers is not None and args.workers < 0:
        raise UsageError(f"--workers must be >= 0, got {args.workers}")
    if args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    if not (np.isfinite(args.timeout) and args.timeout > 0):
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.walkers < 1:
        raise UsageError(f"--walkers must be >= 1, got {args.walkers}")
    if args.eps is not None and not (np.isfinite(args.eps) and args.eps > 0):
        raise UsageError(f"--eps must be a positive number, got {args.eps}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output {str(out)!r} exists and is not a directory")
    priors = _parse_priors(args.prior)
    opts = {"seed": args.seed, "max_steps": args.max_steps, "n_walkers": args.walkers}
    if args.eps is not None:
        opts["eps"] = args.eps
    if priors:
        opts["priors"] = {k: list(v) for k, v in priors.items()}
    if args.no_constraints:
        opts["constraints"] = None
    res = run_batch(args.inputs, out, mode=args.mode, model=args.model, workers=args.workers,
                    scheduler=args.scheduler, threads_per_task=args.threads,
                    sample_options=None if args.mode == "estimate" else opts,
                    estimate_options={"m0": args.m0, "n0": args.n0}, plots=not args.no_plots,
                    report=not args.no_report, progress=False if args.no_progress else None,
                    worker_timeout=args.timeout)
    if args.json:
        print(dumps_json({"directory": str(res.directory), "rows": res.rows, "run": res.n_run,
                          "skipped": res.n_skipped, "failed": res.n_failed, "seconds": res.wall_s}))
    else:
        print(f"bayes_bw {__version__} -- batch of {len(res.rows)} records in {out} ({args.mode}, "
              + (f"scheduler {res.scheduler}" if res.scheduler else
                 "this process" if res.workers == 0 else f"{res.workers} local workers" if res.workers
                 else "nothing to run") + ")")
        print(res.table())
        print(f"  {res.n_run} run, {res.n_skipped} already complete, {res.n_failed} failed; wrote batch.csv, "
              f"batch.json, batch.html in {out} ({res.wall_s:.1f} s)")
    return 1 if res.n_failed else 0


# --------------------------------------------------------------------------
# joint
# --------------------------------------------------------------------------
JOINT_EPILOG = """\
examples:
  bayes-bw joint table5_3hz table5_5hz table5_7hz -o joint     # one theta over the Table 5 records
  bayes-bw joint a.csv b.csv -o joint --max-steps 4000 --json  # summary.json on stdout
"""


def _add_joint(sub):
    p = sub.add_parser(
        "joint", help="one parameter set over several records (joint posterior)",
        description="Sample the joint posterior of several records that share one parameter set theta, each "
        "with its own Eq. 15 noise level eps (bayes_bw.joint.sample_joint), started at the per-record two-stage "
        "estimate that serves all records best. Writes posterior.nc, summary.json (with every record's E_z at "
        "the joint posterior mean and of its own estimate), summary.csv and report.html into DIR.",
        epilog=JOINT_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("records", nargs="+", metavar="RECORD",
                   help="CSV files with columns t, x, z or bundled dataset names (at least two)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the results")
    p.add_argument("--model", default="present", choices=sorted(MODELS), help="model (Eq. 6, Eq. 5 or Eq. 2)")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of the start ball and the sampler" + _SEED_HELP)
    p.add_argument("--max-steps", type=_int_type(1, MAX_STEPS), default=20000,
                   help=f"cap on the chain length (steps), in [1, {MAX_STEPS}]")
    p.add_argument("--walkers", type=_int_type(2, MAX_WALKERS), default=None,
                   help="ensemble size (default: max(32, 2 x coordinates) rounded up to a multiple of 16)")
    p.add_argument("--prior", action="append", metavar="NAME=LOW:HIGH",
                   help="uniform prior bounds of one parameter (repeatable); an eps prior applies to every record")
    p.add_argument("--no-constraints", action="store_true",
                   help="drop the physical constraints alpha > 0, beta + gamma > 0")
    p.add_argument("--likelihood", default="auto", choices=["auto", "conditional", "eiv"],
                   help="each record's likelihood: auto (errors-in-variables on a non-periodic record with noise on "
                   "x, conditional otherwise, per record), conditional or eiv (every record)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of a table")
    p.set_defaults(func=_run_joint)


def _run_joint(args) -> int:
    import warnings

    from ..exceptions import ConvergenceWarning
    from ..joint import sample_joint
    from ..joint_run import save_joint

    if len(args.records) < 2:
        raise UsageError(f"RECORD: a joint fit needs at least two records, got {len(args.records)}")
    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.walkers is not None and args.walkers < 1:
        raise UsageError(f"--walkers must be >= 1, got {args.walkers}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output {str(out)!r} exists and is not a directory")
    if args.likelihood == "eiv":  # settings the filter does not support, before any estimate
        from ..likelihood.selection import eiv_unsupported

        why = eiv_unsupported(args.model)
        if why:
            raise UsageError(f"--likelihood eiv cannot be used: {why}; use --likelihood conditional")
    priors = _parse_priors(args.prior)
    data = [_load_data(r) for r in args.records]
    labels = [d.name or Path(r).stem for d, r in zip(data, args.records)]
    if len(set(labels)) != len(labels):
        labels = [str(i + 1) for i in range(len(data))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample_joint(data, args.model, labels=labels, priors=priors or None,
                           constraints=None if args.no_constraints else "physical", n_walkers=args.walkers,
                           seed=args.seed, max_steps=args.max_steps, likelihood=args.likelihood)
    paths = save_joint(res, out, sources=args.records)
    summ = json.loads(paths["summary_json"].read_text())
    if args.json:
        print(dumps_json(summ))
        return 0
    print(f"bayes_bw {__version__} -- joint posterior of the {res.model.name} model over {len(data)} records")
    print(f"  {res.message}")
    for line in res.likelihood_lines():
        print(f"  likelihood of {line}")
    print(f"  {'record':14s} {'E_z joint':>10s} {'E_z own':>9s} {'eps':>8s}")
    for r in summ["records"]:
        ez_j = "-" if r["E_z_joint"] is None else f"{100 * r['E_z_joint']:.2f} %"
        ez_o = "-" if r["E_z_own_estimate"] is None else f"{100 * r['E_z_own_estimate']:.2f} %"
        eps = "-" if r["eps"] is None else format(r["eps"], ".4g")
        print(f"  {r['label']:14s} {ez_j:>10s} {ez_o:>9s} {eps:>8s}")
    print(f"  {'':6s} {'mean':>10s} {'sd':>10s} {'90% HDI':>23s} {'R-hat':>7s}")
    for name, row in summ["params"].items():
        if name.startswith("eps_"):
            continue
        print(f"  {name:6s} {row['mean']:10.4g} {row['sd']:10.3g} [{row['hdi_low']:10.4g}, {row['hdi_high']:10.4g}]"
              f" {row['r_hat']:7.4f}")
    print(f"  wrote {', '.join(sorted(p.name for p in paths.values()))} in {out}")
    return 0

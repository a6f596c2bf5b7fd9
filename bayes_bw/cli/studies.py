"""``bayes-bw estimate``, ``reproduce``, ``sensitivity`` and ``compare``: estimates and studies."""

from __future__ import annotations

import sys
import time

from .._io import dumps_json
from .._version import __version__
from ..models import MODELS, OSCILLATORS
from ._common import (
    _REAL,
    _SEED,
    _SEED_HELP,
    EXIT_NOT_CONVERGED,
    MAX_REPLICATES,
    MAX_SEED,
    MAX_STARTS,
    MAX_STEPS,
    Path,
    UsageError,
    _Formatter,
    _int_type,
    _load_data,
    _one_line,
)
from .oscillator import (
    _run_oscillator_estimate,
    add_oscillator_fit_options,
    check_record_for_model,
    is_oscillator_model,
    reject_options,
)
from .posterior import _add_noise_option

#: Options of ``estimate`` that the oscillator models do not take: dest -> default.
HYSTERESIS_ESTIMATE_OPTIONS = {"m0": 0.4, "n0": 1.0, "form": "integral", "no_refine": False, "paper": False,
                               "weights": None, "noise": "eq15", "multistart": False, "bootstrap": 0,
                               "likelihood": "auto"}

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
  bayes-bw estimate swept_sine_table6 --likelihood eiv -o est.json  # then the errors-in-variables maximum
  bayes-bw estimate est.csv --model oscillator-bw --json   # a force-input record (t, u, y): m, c, k and z's parameters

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
    p.add_argument("data", metavar="DATA", help="CSV file with columns t, x, z (or a bundled dataset name), or a "
                   "force-input record with columns t, u, y (the oscillator models)")
    p.add_argument("--model", default="present", choices=sorted(MODELS) + sorted(OSCILLATORS),
                   help="model (Eq. 6, Eq. 5 or Eq. 2); oscillator-*: mass yddot + damping ydot + stiffness y + z = u "
                   "on a t, u, y record (the options of stages 1-3 below do not apply to them)")
    add_oscillator_fit_options(p, only=" (oscillator models)")
    p.add_argument("-o", "--output", default=None, help="write the estimate to this JSON file (as --json prints it)")
    p.add_argument("--m0", type=_REAL, default=0.4, help="m fixed in stage 1")
    p.add_argument("--n0", type=_REAL, default=1.0, help="n fixed in stage 1")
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
    p.add_argument("--bootstrap", type=_int_type(0, MAX_REPLICATES), default=0, metavar="B",
                   help="also run a parametric bootstrap with B replicates (Eq. 15 noise on x and z): "
                        "the uncertainty with the input noise, which the standard errors leave out")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of the bootstrap replicates" + _SEED_HELP)
    p.add_argument("--likelihood", default="auto", choices=["auto", "conditional", "eiv"],
                   help="conditional = the two-stage estimate, given the input model built from the measured x; "
                   "eiv = then the maximum of the errors-in-variables filter (the true input latent; present and "
                   "bw models, eq15 noise) with its Laplace standard errors; auto = as for sample: conditional "
                   "when the input is known (measured xdot, noise-free x, periodic record), eiv on a non-periodic "
                   "record with noise on x. --bootstrap stays of the two-stage estimate")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_estimate)



def _run_estimate(args) -> int:
    import warnings

    from ..estimate import estimate, multistart
    from ..exceptions import ConvergenceWarning, InputNoiseWarning

    data = _load_data(args.data)
    check_record_for_model(data, args.model, args.data)
    if is_oscillator_model(args.model):
        reject_options(args, HYSTERESIS_ESTIMATE_OPTIONS, f"does not apply to the oscillator model {args.model}")
        return _run_oscillator_estimate(args, data)
    reject_options(args, {"fix": None, "upsample": None, "max_nfev": None},
                   f"applies to the oscillator models only, not to {args.model}")
    if args.likelihood == "eiv":  # settings the filter does not support, before the estimate
        from ..likelihood.selection import eiv_unsupported

        why = eiv_unsupported(args.model, noise=args.noise)
        if why:
            raise UsageError(f"--likelihood eiv cannot be used: {why}; use --likelihood conditional")
    if args.output:
        from .._staging import check_output_file

        check_output_file(args.output)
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
        from ..estimate import bootstrap

        m0, n0 = (args.m0, args.n0) if ms is None else ms.grid[ms.results.index(res)]
        opts = dict(kw, m0=m0, n0=n0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", InputNoiseWarning)
            boot = bootstrap(data, args.model, replicates=args.bootstrap, seed=args.seed, result=res, **opts)
        for w in caught:
            if issubclass(w.category, InputNoiseWarning):
                print(f"bayes-bw estimate: warning: {_one_line(w.message)}", file=sys.stderr)
    final, lik, line = _with_likelihood(args, data, res)
    if args.json or args.output:
        out = final.to_dict()
        out.setdefault("likelihood", lik)
        out["data"] = str(args.data)
        if boot is not None:
            out["bootstrap"] = {k: v for k, v in boot.to_dict().items() if k != "estimate"}
            out["bootstrap"]["likelihood"] = "conditional"  # replicates of the two-stage estimate
        if ms is not None:
            out["multistart"] = [
                {"m0": g[0], "n0": g[1], "params": r.to_dict()["params"], "E_z": r.to_dict()["E_z"],
                 "converged": r.converged, "message": r.message}
                for g, r in zip(ms.grid, ms.results)
            ]
    if args.output:
        from .._io import write_text_atomic

        write_text_atomic(Path(args.output), dumps_json(out, indent=2) + "\n")
    if args.json:
        print(dumps_json(out))
    else:
        print(f"bayes_bw {__version__} -- estimate from {args.data} ({data.n_samples} samples, "
              f"input model: {res.excitation.info.get('method', res.excitation.kind)})")
        if ms is not None:
            print(ms.table())
            print("best converged start:" if ms.best is not None else "no start converged; smallest E_z:")
        print(res.summary())
        print(final.summary() if final is not res else f"likelihood: {line}")
        if boot is not None:
            print(("bootstrap of the two-stage estimate (conditional): " if final is not res else "") + boot.summary())
        if args.output:
            print(f"wrote {args.output}")
    return 0 if final.converged else 1


def _with_likelihood(args, data, res):
    """``(estimate, likelihood block, one line)``: the two-stage estimate, or the errors-in-variables maximum
    after it (:func:`bayes_bw.eiv_posterior.estimate_with_likelihood`)."""
    from ..eiv_posterior import estimate_with_likelihood

    try:
        final, choice = estimate_with_likelihood(data, args.model, args.likelihood, noise=args.noise, start=res)
    except ValueError as err:
        raise UsageError(f"--likelihood {args.likelihood}: {_one_line(err)}") from None
    lik = choice.to_dict()
    if choice.name == "eiv" and final is res:
        lik["message"] = "the filter's maximum was not searched: the two-stage estimate did not converge"
    return final, lik, choice.line()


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
    p.add_argument("--seeds", type=_int_type(1, MAX_REPLICATES), default=20,
                   help=f"noise realisations for the medians, in [1, {MAX_REPLICATES}]")
    p.add_argument("--seed", type=_int_type(0, MAX_SEED - 1 - MAX_REPLICATES), default=0,
                   help="first seed (the one-seed rows); the medians use SEED ... SEED + SEEDS - 1")
    p.add_argument("--methods", default="paper-form,two-stage,default",
                   help="comma-separated estimators: paper-form, two-stage, default")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_reproduce)


def _run_reproduce(args) -> int:
    from ..reproduce import METHODS, TABLES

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
        print(dumps_json(out))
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
    if len(out) > MAX_STARTS:
        raise UsageError(f"--starts: {len(out)} starts; at most {MAX_STARTS} (each runs an estimate and posteriors)")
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
                   help=f"starts instead of the Table 4 grid, at most {MAX_STARTS} (m0 = 0.9 and 1.0 at n0 = 3 "
                   "are added unless --no-extra)")
    p.add_argument("--no-extra", action="store_true", help="do not add m0 = 0.9 and 1.0 (n0 = 3)")
    p.add_argument("--seed", type=_int_type(0, MAX_SEED - 1 - 1000), default=0,
                   help="first seed of the posteriors (one per start), in [0, 2**32 - 1001]")
    p.add_argument("--max-steps", type=_int_type(1, MAX_STEPS), default=20000,
                   help=f"cap on each chain's length (steps), in [1, {MAX_STEPS}]")
    p.add_argument("--no-posterior", action="store_true", help="estimates only")
    p.add_argument("--json", action="store_true", help="print sensitivity.json to stdout instead of a table")
    p.set_defaults(func=_run_sensitivity)


def _run_sensitivity(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..sampler import _write_text
    from ..sensitivity import initial_m_sensitivity, sensitivity_plot

    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    grid = _parse_starts(args.starts) if args.starts is not None else None
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output: {str(out)!r} exists and is not a directory")
    from .._staging import check_output_dir

    check_output_dir(out)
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
    text = dumps_json(d, indent=2) + "\n"
    _write_text(out / "sensitivity.json", text)
    fig = sensitivity_plot(res, out / "sensitivity.png")
    plt.close(fig)
    unconverged = [(mode, g) for mode in res.posterior_modes for g, p in zip(res.grid, res.posteriors[mode])
                   if not p.converged]
    rc = EXIT_NOT_CONVERGED if unconverged else 0
    if args.json:
        print(dumps_json(d))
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
# compare
# --------------------------------------------------------------------------
COMPARE_EPILOG = """\
examples:
  bayes-bw compare swept_sine_table6 -o cmp            # Bouc-Wen vs coupled vs present
  bayes-bw compare data.csv -o cmp --models bw present --max-steps 2000 --json
  bayes-bw compare swept_sine_table6 -o cmp --likelihood conditional   # all three models by LOO
"""


def _add_compare(sub):
    p = sub.add_parser(
        "compare", help="fit several models to one record and rank them by E_z (Eq. 16) and LOO",
        description="Fit the Bouc-Wen (Eq. 2), coupled (Eq. 5) and present (Eq. 6) models to the same record "
        "(two-stage estimate, then the posterior started there) and rank them by E_z (Eq. 16) of the estimate "
        "and of the posterior mean, and by one out-of-sample log score: PSIS-LOO (arviz compare) under the "
        "conditional likelihood, approximate one-step-ahead leave-future-out cross-validation (Buerkner, Gabry & "
        "Vehtari 2020) under the errors-in-variables likelihood (--likelihood auto takes it on a non-periodic record "
        "with noise on x, and leaves out the coupled model, which the filter does not implement; see "
        "bayes_bw.compare). Writes comparison.json, comparison.csv and one run directory per model into DIR.",
        epilog=COMPARE_EPILOG, formatter_class=_Formatter,
    )
    p.add_argument("data", metavar="DATA", help="CSV file with columns t, x, z (or a bundled dataset name)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the results")
    p.add_argument("--models", nargs="+", default=["bw", "coupled", "present"], choices=sorted(MODELS),
                   help="models to compare (at least two)")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of every posterior run" + _SEED_HELP)
    p.add_argument("--max-steps", type=_int_type(1, MAX_STEPS), default=20000,
                   help=f"cap on each chain's length (steps), in [1, {MAX_STEPS}]")
    p.add_argument("--likelihood", default="auto", choices=["auto", "conditional", "eiv"],
                   help="the record's likelihood; it sets the criterion: conditional -> LOO, eiv -> leave-future-out")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar on a terminal and no line per model elsewhere")
    p.add_argument("--json", action="store_true", help="print comparison.json to stdout instead of a table")
    p.set_defaults(func=_run_compare)


def _run_compare(args) -> int:
    from ..compare import compare_models

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output {str(out)!r} exists and is not a directory")
    if len(set(args.models)) < 2:
        raise UsageError(f"--models: need at least two distinct models, got {' '.join(args.models)}")
    from .._staging import check_output_dir

    check_output_dir(out)
    data = _load_data(args.data)
    tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
    models = tuple(dict.fromkeys(args.models))
    t0 = time.perf_counter()

    def report_model(i, fit):  # off a terminal there is no bar: one line per model instead
        print(f"bayes-bw compare: [{i + 1}/{len(models)}] {fit.model}: E_z {100 * fit.Ez_posterior:.2f} % "
              f"(posterior mean), {fit.posterior.n_steps} steps, {time.perf_counter() - t0:.0f} s",
              file=sys.stderr, flush=True)

    if args.likelihood == "eiv":
        from ..likelihood.selection import eiv_unsupported

        why = [w for w in (eiv_unsupported(m) for m in models) if w]
        if why:
            raise UsageError(f"--likelihood eiv cannot be used: {why[0]}; leave it out of --models or use "
                             "--likelihood conditional")
    res = compare_models(data, models=models, seed=args.seed, likelihood=args.likelihood,
                         sample_kwargs={"max_steps": args.max_steps,
                                        "progress": False if args.no_progress else None},
                         on_model=None if (args.no_progress or tty) else report_model)
    res.save(out)
    if args.json:
        print(dumps_json(res.to_dict()))
    else:
        print(res.format())
        print(f"wrote comparison.json, comparison.csv and {', '.join(res.fits)}/ in {out}")
    return 0

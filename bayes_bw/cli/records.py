"""``bayes-bw simulate`` and ``bayes-bw datasets``: records to fit."""

from __future__ import annotations

import math
import time

from .._io import dumps_json
from .._version import __version__
from ..excitation import harmonic, rail_unevenness, swept_sine
from ..models import MODELS, get_model
from ._common import (
    _POSITIVE,
    _SEED,
    _SEED_HELP,
    MAX_EPS,
    MAX_RAIL_TERMS,
    MAX_SIMULATE_SAMPLES,
    Path,
    UsageError,
    _float_type,
    _Formatter,
    _parse_params,
    np,
)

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
    p.add_argument("--amplitude", type=_float_type(0.0, 1e6, lo_open=True), default=1.0,
                   help="displacement amplitude (harmonic; sweep at f-start), in (0, 1e6]")
    p.add_argument("--frequency", type=_POSITIVE, default=3.0, help="harmonic frequency, Hz")
    p.add_argument("--cycles", type=_POSITIVE, default=10.0,
                   help=f"harmonic cycles (cycles x fs / frequency <= {MAX_SIMULATE_SAMPLES} samples)")
    p.add_argument("--fs", type=_POSITIVE, default=200.0, help="sampling rate, Hz")
    p.add_argument("--f-start", type=_POSITIVE, default=1.0, help="sweep / rail band start, Hz")
    p.add_argument("--f-stop", type=_POSITIVE, default=10.0, help="sweep / rail band stop, Hz")
    p.add_argument("--duration", type=_POSITIVE, default=20.0,
                   help=f"sweep / rail duration, s (duration x fs <= {MAX_SIMULATE_SAMPLES} samples; rail also "
                   f"samples x duration x (f-stop - f-start) <= {MAX_RAIL_TERMS:.0e})")
    p.add_argument("--slope", type=_float_type(-200.0, 200.0), default=-30.0,
                   help="displacement spectrum slope, dB/decade, in [-200, 200]")
    p.add_argument("--rms", type=_float_type(0.0, 1e6, lo_open=True), default=0.5,
                   help="rail profile standard deviation, in (0, 1e6]")
    p.add_argument("--noise", type=_float_type(0.0, MAX_EPS), default=0.0,
                   help=f"Eq. 15 noise level eps (0.05 = 5 %%), in [0, {MAX_EPS:g}]")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of the noise (and of the rail profile)" + _SEED_HELP)
    p.add_argument("-o", "--output", help="write FILE.csv (+ FILE.json sidecar)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=_run_simulate)


def _check_simulate_size(args) -> None:
    """Refuse a record larger than MAX_SIMULATE_SAMPLES (or a rail profile over MAX_RAIL_TERMS) before making it."""
    if args.excitation == "harmonic":
        n = args.cycles * args.fs / args.frequency
        what = f"--cycles {args.cycles:g} x --fs {args.fs:g} / --frequency {args.frequency:g}"
    else:
        n = args.duration * args.fs
        what = f"--duration {args.duration:g} x --fs {args.fs:g}"
    if not math.isfinite(n) or n > MAX_SIMULATE_SAMPLES:
        raise UsageError(f"{what} gives {n:.3g} samples; at most {MAX_SIMULATE_SAMPLES} are simulated")
    if args.excitation == "rail":
        terms = n * args.duration * max(args.f_stop - args.f_start, 0.0)
        if terms > MAX_RAIL_TERMS:
            raise UsageError(
                f"--duration {args.duration:g} s at --fs {args.fs:g} Hz over the band {args.f_start:g}-"
                f"{args.f_stop:g} Hz needs {terms:.3g} samples x frequency lines; at most {MAX_RAIL_TERMS:.0e} "
                "(shorten the duration or narrow the band)")


def _make_excitation(args):
    _check_simulate_size(args)
    if args.excitation == "harmonic":
        return harmonic(args.amplitude, args.frequency, fs=args.fs, cycles=args.cycles)
    if args.excitation == "swept":
        return swept_sine(args.f_start, args.f_stop, args.duration, fs=args.fs, amplitude=args.amplitude,
                          slope_db_per_decade=args.slope)
    return rail_unevenness(args.duration, fs=args.fs, band=(args.f_start, args.f_stop), rms=args.rms,
                           slope_db_per_decade=args.slope, seed=args.seed)


def _run_simulate(args) -> int:
    from ..data import synthetic

    model = get_model(args.model)
    params = model.params(_parse_params(args.params, model))
    if args.output:  # before simulating: a FIFO, device or symlink is never replaced
        from .._staging import check_output_file

        check_output_file(args.output)
        check_output_file(Path(args.output).with_suffix(".json"), "-o/--output (its JSON sidecar)")
    exc = _make_excitation(args)
    sim = model.simulate(params, exc)
    if not sim.finite:
        raise UsageError(f"the state blows up for {params}; choose other parameters")
    # 64 parameter sets for records up to 4000 samples, fewer for longer ones (the timing stays ~fixed)
    th = params.to_array()[None, :].repeat(int(np.clip(64 * 4000 // exc.n_samples, 2, 64)), axis=0)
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
        print(dumps_json(summary))
        return 0
    print(f"bayes_bw {__version__} -- {type(model).__name__} ({model.name})")
    print("  " + model.equations)
    print("  params:     " + ", ".join(f"{k}={v:g}" for k, v in params.items()))
    print(f"  excitation: {exc.kind}, {exc.n_samples} samples at {exc.fs:g} Hz, "
          f"{summary['reversals']} reversals, {summary['substeps']} RK4 substeps/sample")
    print(f"  z in [{summary['z_min']:.4f}, {summary['z_max']:.4f}]; peak |z_BW| {summary['z_bw_peak']:.4f}, "
          f"peak |z_MD| {summary['z_md_peak']:.4f}")
    print(f"  simulate_batch: {us:.1f} us per simulation ({th.shape[0]} parameter sets)")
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
    from ..datasets import DEFAULT_DATASET, dataset_info, dataset_path, list_datasets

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
        print(dumps_json(rows))
        return 0
    width = max([len(r["name"]) for r in rows] + [4])
    print(f"{'NAME':{width}s}  SAMPLES  DESCRIPTION")
    for r in rows:
        print(f"{r['name']:{width}s}  {r['n_samples']:7d}  {r['description']}")
    print(f"default for `bayes-bw fit`: {DEFAULT_DATASET}; load in Python with bayes_bw.load_dataset(NAME)")
    return 0

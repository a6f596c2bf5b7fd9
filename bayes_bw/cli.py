"""The ``bayes-bw`` command line.

Every subcommand reports bad input as one line on stderr and exits with
status 2 (no traceback); results are written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import CANONICAL_TRUTH, __version__
from .excitation import harmonic, rail_unevenness, swept_sine
from .models import MODELS, get_model

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        raise UsageError(f"{self.prog}: {message}")


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    pass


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
        raise UsageError(f"simulate: the state blows up for {params}; choose other parameters")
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
# entry point
# --------------------------------------------------------------------------
MAIN_EPILOG = """\
examples:
  bayes-bw simulate --noise 0.05 -o data.csv     # Eq. 15 synthetic data
  bayes-bw --version
"""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="bayes-bw",
        description="Bayesian parameter estimation of rate-dependent stick-slip hysteresis "
        "(generalized Bouc-Wen models).",
        epilog=MAIN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"bayes-bw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_simulate(sub)
    _add_datasets(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = None
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help()
            return EXIT_USAGE
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, TypeError, FileNotFoundError, IsADirectoryError, PermissionError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        cmd = getattr(args, "command", None)
        print(f"bayes-bw{' ' + cmd if cmd else ''}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("bayes-bw: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

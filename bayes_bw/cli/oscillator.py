"""``bayes-bw oscillator-estimate``, ``predict``, ``validate`` and ``benchmark-data``: force-driven oscillators."""

from __future__ import annotations

import json
from pathlib import Path

from .._io import dumps_json
from .._version import __version__
from ._common import _SEED, _SEED_HELP, UsageError, _Formatter, _int_type, _load_data

# --------------------------------------------------------------------------
# force-driven oscillators: oscillator-estimate, predict, validate
# --------------------------------------------------------------------------
OSCILLATOR_EPILOG = """\
examples:
  bayes-bw benchmark-data -o bench                  # the Noel-Schoukens records as t,u,y CSV
  bayes-bw oscillator-estimate bench/estimation.csv -o est.json
  bayes-bw oscillator-estimate est.csv --model oscillator-bw -o est.json
  bayes-bw oscillator-estimate est.csv --fix mass=2,n=1 --json
  bayes-bw predict est.json test.csv -o pred.csv --periodic
  bayes-bw validate est.json test.csv --plot error.png
"""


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
    p.add_argument("--fix", default=None, metavar="NAME=VALUE,...", help="parameters held fixed")
    p.add_argument("--max-nfev", type=_int_type(1, 10_000), default=60, help="most Jacobian evaluations")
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
        q.add_argument("estimate", help="an estimate JSON written by oscillator-estimate")
        q.add_argument("data", help="CSV with columns t, u" + (", y" if name == "validate" else " (y ignored)"))
        q.add_argument("--periodic", action="store_true",
                       help="the input is one period of a periodic signal: predict the periodic steady state "
                            "(validate: default when the sidecar's period_samples equals the record length)")
        q.add_argument("--interpolation", default=None, choices=INTERPOLATIONS,
                       help="input between samples (default fourier when periodic, else bandlimited)")
        if name == "predict":
            q.add_argument("-o", "--output", required=True, help="output CSV with columns t, y")
            q.add_argument("--json", action="store_true", help="print a one-object JSON summary")
            q.set_defaults(func=_run_predict)
        else:
            q.add_argument("--plot", default=None, help="write a plot of y and its error to this PNG")
            q.add_argument("--json", action="store_true", help="print one JSON object")
            q.set_defaults(func=_run_validate)


def _read_estimate(path):
    from ..oscillator_fit import OscillatorFit

    path = Path(path)
    if path.is_dir():
        raise UsageError(f"estimate {str(path)!r} is a directory; give the JSON written by oscillator-estimate")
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

    periodic = args.periodic or (getattr(args, "command", "") == "validate" and rec.period_samples is not None
                                 and rec.period_samples == rec.n_samples)
    y = predict(est, rec.u, rec.dt, periodic=periodic, interpolation=args.interpolation,
                upsample=est.settings.get("upsample", 20), substeps=est.settings.get("substeps", 1))
    return y, periodic


def _run_oscillator_estimate(args) -> int:
    from .._io import write_text_atomic
    from ..force_record import ForceRecord
    from ..oscillator_fit import fit_oscillator

    rec = _load_data(args.data)
    if not isinstance(rec, ForceRecord):
        raise UsageError(f"{args.data} is not a force-input record; expected columns t, u, y")
    fix = {}
    if args.fix:
        for item in args.fix.split(","):
            if "=" not in item:
                raise UsageError(f"--fix: expected name=value pairs separated by commas, got {item.strip()!r}")
            k, v = item.split("=", 1)
            try:
                fix[k.strip()] = float(v)
            except ValueError:
                raise UsageError(f"--fix: value of {k.strip()!r} is not a number: {v.strip()!r}") from None
    fit = fit_oscillator(rec, args.model, fix=fix, max_nfev=args.max_nfev)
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


def _run_predict(args) -> int:
    from .._io import write_text_atomic
    from ..force_record import read_force_csv

    est = _read_estimate(args.estimate)
    rec = read_force_csv(args.data, require_y=False)
    out = Path(args.output)
    if out.suffix.lower() != ".csv":
        raise UsageError(f"-o: output must end in .csv, got {str(out)!r}")
    y, periodic = _predict_record(est, rec, args)
    lines = ["t,y"] + [f"{t!r},{v!r}" for t, v in zip(rec.t.tolist(), y.tolist())]
    write_text_atomic(out, "\n".join(lines) + "\n")
    if args.json:
        print(dumps_json({"output": str(out), "n_samples": rec.n_samples, "periodic": periodic,
                          "model": est.model, "estimate": str(args.estimate)}))
    return 0


def _run_validate(args) -> int:
    from ..force_record import read_force_csv
    from ..oscillator_fit import rms_error

    est = _read_estimate(args.estimate)
    rec = read_force_csv(args.data)
    y, periodic = _predict_record(est, rec, args)
    rms, db = rms_error(y, rec.y)
    if args.plot:
        import matplotlib

        from .._io import atomic_path

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        ax[0].plot(rec.t, rec.y, lw=0.6, label="measured")
        ax[0].plot(rec.t, y, lw=0.6, label="predicted")
        ax[0].set_ylabel("y")
        ax[0].legend(loc="upper right")
        ax[1].plot(rec.t, y - rec.y, lw=0.6, color="C3")
        ax[1].set_ylabel("error")
        ax[1].set_xlabel("t")
        ax[1].set_title(f"rms {rms:.3g} ({db:.1f} dB)", fontsize=9)
        with atomic_path(Path(args.plot), suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=110)
        plt.close(fig)
    if args.json:
        print(dumps_json({"rms": rms, "db": db, "periodic": periodic, "n_samples": rec.n_samples,
                          "data": str(args.data), "estimate": str(args.estimate)}))
    else:
        mode = "periodic steady state" if periodic else "from rest"
        print(f"{rec.name}: rms error of y {rms:.4g} ({db:.1f} dB re rms of y), {rec.n_samples} samples, {mode}")
    return 0

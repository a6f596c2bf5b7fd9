"""The ``bayes-bw`` command line.

Every subcommand reports bad input as one line on stderr and exits with
status 2 (no traceback); results are written atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import warnings

from .._version import __version__
from ._common import EXIT_BROKEN_PIPE, EXIT_USAGE, UsageError, _Formatter, _one_line, _Parser
from .batch import _add_batch, _add_joint
from .oscillator import _add_oscillator_commands
from .posterior import _add_fit, _add_report, _add_sample
from .records import _add_datasets, _add_simulate
from .studies import _add_compare, _add_estimate, _add_reproduce, _add_sensitivity

__all__ = ["main", "build_parser", "UsageError", "EXIT_USAGE", "EXIT_BROKEN_PIPE"]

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
  bayes-bw batch a.csv b.csv c.csv -o out        # many records at once (dask), out/batch.html
  bayes-bw joint a.csv b.csv -o joint            # one parameter set over several records
  bayes-bw COMMAND --help                        # options and examples of one command

exit status: 0 success, 1 a fit did not converge (estimate), the report could not be written (fit) or a
record failed (batch), 3 a sampler stopped at --max-steps without meeting its stopping rule (sample, fit,
sensitivity: the files are written and say so), 2 bad input or an output that cannot be written, e.g. a full
disk (one line on stderr: "bayes-bw COMMAND: error: ..."; earlier files intact), 130 interrupted,
141 the reader of the output went away (e.g. `| head`).
"""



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
    _add_batch(sub)
    _add_joint(sub)
    _add_oscillator_commands(sub)
    return parser


def _prog(args) -> str:
    cmd = getattr(args, "command", None)
    return f"bayes-bw {cmd}" if cmd else "bayes-bw"


def _warning_printer(prog: str):
    """A ``warnings.showwarning`` printing ``PROG: warning: MESSAGE`` once per message (no source line)."""
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None):
        text = f"{prog}: warning: {_one_line(message)}"
        if text in seen:
            return
        seen.add(text)
        print(text, file=sys.stderr if file is None else file)

    return show


def _arviz_logger(command):
    """arviz's logger (a ``Logger`` made outside ``logging.getLogger``) for the commands that use arviz."""
    if command not in ("sample", "fit", "compare", "sensitivity", "report"):
        return logging.getLogger("arviz")
    import arviz

    return getattr(arviz, "_log", logging.getLogger("arviz"))


@contextlib.contextmanager
def _once_per_message(logger):
    """Drop repeats of a log message (arviz logs one shape warning per call) while the command runs."""
    seen: set[str] = set()

    def once(record) -> bool:
        text = record.getMessage()
        if text in seen:
            return False
        seen.add(text)
        return True

    logger.addFilter(once)
    try:
        yield
    finally:
        logger.removeFilter(once)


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
        with warnings.catch_warnings(), _once_per_message(_arviz_logger(args.command)):
            warnings.showwarning = _warning_printer(_prog(args))
            rc = int(args.func(args) or 0)
        sys.stdout.flush()
        return rc
    except UsageError as exc:
        print(f"{exc.prog or _prog(args)}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, TypeError, FileNotFoundError, IsADirectoryError, PermissionError, KeyError) as exc:
        msg = str(exc)
        if isinstance(exc, KeyError) and exc.args:  # a bare key says nothing: name it as a missing key
            key = exc.args[0]
            msg = key if isinstance(key, str) and " " in key else f"missing key {key!r} in the input"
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
    except OSError as exc:  # a full disk, a read-only place: one line, nothing half-written
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"{_prog(args)}: error: {where}{_one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        backend = getattr(args, "backend", None)
        hint = (f"; every completed step is in {backend}; run the same command again to resume"
                if backend and getattr(args, "command", None) in ("sample", "fit") else "")
        print(f"{_prog(args)}: interrupted{hint}", file=sys.stderr)
        return 130



"""What every subcommand shares: exit codes, the one-line usage error, parsers, strict option types."""


from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

from .. import CANONICAL_TRUTH
from .._validation import MAX_SEED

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
# option values: strict numbers with stated bounds
# --------------------------------------------------------------------------
#: Largest record ``simulate`` makes (samples; 500 s at 200 Hz). Its
#: benchmark of ``simulate_batch`` stays within seconds at this size.
MAX_SIMULATE_SAMPLES = 100_000
#: Largest samples x frequency lines of a rail profile (each sample sums
#: every line of the band: e.g. 100 s at 200 Hz over a 1-10 Hz band, about
#: half a minute of simulation).
MAX_RAIL_TERMS = 20_000_000
#: Largest chain: --max-steps, --walkers and their product (the chain is held
#: in memory: 20e6 walker-steps of 7 coordinates are 1.1 GB).
MAX_STEPS = 1_000_000
MAX_WALKERS = 1000
MAX_WALKER_STEPS = 20_000_000
#: Largest fixed noise level --eps and --noise (Eq. 15; 1 is 100 %).
MAX_EPS = 10.0
#: Largest --bootstrap replicates and reproduce --seeds.
MAX_REPLICATES = 10_000
#: Largest number of sensitivity --starts.
MAX_STARTS = 100

_INT = re.compile(r"[+-]?\d+", re.ASCII)
_FLOAT = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)


def _bounds_text(lo, hi, lo_open: bool) -> str:
    if hi is None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]"


def _int_type(lo: int, hi: int):
    """argparse type: a decimal integer in [lo, hi] (no ``1_0``, no non-ASCII digits)."""
    def parse(text: str) -> int:
        if _INT.fullmatch(text.strip()) is None:
            raise argparse.ArgumentTypeError(f"expected an integer in [{lo}, {hi}], got {text!r:.60}")
        value = int(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {value:.6g}"
                                             if abs(value) > 10**12 else
                                             f"must be an integer in [{lo}, {hi}], got {value}")
        return value
    parse.__name__ = "integer"
    return parse


def _float_type(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False):
    """argparse type: a finite decimal number, optionally in a range."""
    def parse(text: str) -> float:
        if _FLOAT.fullmatch(text.strip()) is None:
            raise argparse.ArgumentTypeError(f"expected a decimal number, got {text!r:.60}")
        value = float(text)
        if not np.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r:.60}")
        if lo is not None and (value < lo or (lo_open and value == lo) or (hi is not None and value > hi)):
            raise argparse.ArgumentTypeError(f"must be {_bounds_text(lo, hi, lo_open)}, got {value:g}")
        return value
    parse.__name__ = "number"
    return parse


_SEED = _int_type(0, MAX_SEED - 1)
_REAL = _float_type()
_POSITIVE = _float_type(0.0, None, lo_open=True)
_SEED_HELP = " (an integer in [0, 2**32 - 1])"


def _load_data(spec: str):
    """A CSV file, or a bundled dataset by name (``bayes-bw datasets``)."""
    from ..data import read_csv

    path = Path(spec)
    if not path.exists() and path.suffix == "":
        from ..datasets import list_datasets, load_dataset

        names = list_datasets()
        if spec in names:
            return load_dataset(spec)
        raise FileNotFoundError(f"no data file or bundled dataset named {spec!r}; give a CSV file with columns "
                                f"t, x, z or one of the bundled datasets: {', '.join(names)}")
    return read_csv(path)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())

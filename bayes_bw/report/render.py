"""Rendering the report: the Jinja2 template, with autoescape, fed by :func:`~bayes_bw.report.context.build_context`."""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

import jinja2
from markupsafe import Markup, escape

from .._io import write_text_atomic
from .._staging import check_output_file
from ..diagnostics import diagnose as _diagnose
from .context import build_context
from .run import RunRecord, load_run

__all__ = ["render_report", "write_report", "REPORT_FILE"]

#: File name written by :func:`write_report` inside the run directory.
REPORT_FILE = "report.html"
_TEMPLATE = "report.html.j2"


def _typeset(value) -> Markup:
    """Every value the template prints: escaped, then two fixed typographic touches.

    A narrow no-break space keeps "90 %" on one line, and E_z (Eq. 16) is set
    with a subscript. Both act on the text after escaping and insert only
    fixed markup, so no value can add markup of its own.
    """
    if isinstance(value, Markup):  # a macro's output, already escaped
        return value
    text = re.sub(r"(\d) %", "\\1\u202f%", "" if value is None else str(value))
    return Markup(re.sub(r"\bE_z\b", "E<sub>z</sub>", str(escape(text))))


@lru_cache(maxsize=1)
def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("bayes_bw.report", "templates"),
        autoescape=True,
        finalize=_typeset,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )


def render_report(run: RunRecord) -> str:
    """The report of a loaded run as one HTML string (see :func:`write_report`)."""
    from .oscillator import OscillatorRunRecord, build_oscillator_context

    build = build_oscillator_context if isinstance(run, OscillatorRunRecord) else build_context
    context = build(run, _diagnose(run))
    return _environment().get_template(_TEMPLATE).render(context)


def write_report(run_dir, path=None, *, data=None) -> Path:
    """Write the self-contained HTML report of a run directory.

    Parameters
    ----------
    run_dir : str, Path or RunRecord
        A directory written by ``bayes-bw sample`` / ``bayes-bw fit``
        (:meth:`~bayes_bw.sampler.PosteriorResult.save`), or such a directory
        already read with :func:`load_run`.
    path : str or Path, optional
        Output file; default ``run_dir/report.html``. Written atomically (a
        temporary file in the same folder, then ``os.replace``). Only a
        regular file is replaced: a symbolic link, a FIFO, a device node or a
        directory at ``path`` is refused (``ValueError``), and so is a folder
        that cannot be written (``PermissionError``), before anything is drawn.
    data : Dataset or path, optional
        The record the run was sampled on, for its truth and units (see
        :func:`load_run`).

    Returns
    -------
    Path
        The report.

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` or its ``posterior.nc`` does not exist.
    ValueError
        For an unreadable run, ``data`` that are not the run's record, or a
        ``path`` that is not a regular file.

    Notes
    -----
    Plots found in the run directory (``corner.png``, ``trace.png``,
    ``loop.png``) are embedded as they are when they are regular PNG files;
    missing ones are drawn. E_z is Eq. 16, ``||z~ - z_hat|| / ||z~||``, with
    ``z_hat`` simulated at the posterior mean of the parameters on the input
    model the run conditioned on. The likelihood line is the one the run
    recorded (``LogPosterior.describe()``); a run that recorded none is said
    to.

    Examples
    --------
    >>> from bayes_bw.report import write_report
    >>> write_report("run")                        # doctest: +SKIP
    PosixPath('run/report.html')
    """
    if path is not None:
        check_output_file(path, "report path")
    run = run_dir if isinstance(run_dir, RunRecord) else load_run(run_dir, data=data)
    out = check_output_file(Path(path) if path is not None else run.directory / REPORT_FILE, "report path")
    return write_text_atomic(out, render_report(run))

"""A self-contained HTML report of a posterior run directory.

:func:`write_report` reads a run directory written by
:meth:`bayes_bw.sampler.PosteriorResult.save` (``bayes-bw sample`` or
``bayes-bw fit``) and writes ``report.html``: one file, every figure embedded
as a base64 PNG, no script, no external style sheet or font, so it opens in any
browser and can be mailed or archived as it is. Its sections:

1. the data (name, samples, rate, duration, input model; a time and a z--x plot);
2. the two-stage estimate of Section 3.3 (``estimate.json``, when present);
3. the posterior summary table, under the likelihood the run recorded;
4. diagnostics, with a plain-language warning for every check that fails
   (:func:`bayes_bw.diagnostics.diagnose`, where the checks and their
   thresholds are described);
5. the corner plot and 6. the walker traces;
7. the hysteresis loop with the 90 % posterior-predictive band, the fit over
   time and E_z (Eq. 16) of the posterior-mean prediction;
8. the truth and its coverage, when the data carry a truth;
9. the run: versions, seed, wall time, priors, files.

The package is split by job: :mod:`~bayes_bw.report.run` reads a run directory
(every file treated as untrusted) into a :class:`RunRecord`;
:mod:`~bayes_bw.report.context` turns it into plain formatted text;
:mod:`~bayes_bw.report.figures` draws the report's own figures; the page is the
Jinja2 template ``templates/report.html.j2`` (autoescape on) with the style
sheet ``templates/report.css`` inlined; :mod:`~bayes_bw.report.render`
renders and writes it.

Examples
--------
>>> from bayes_bw.report import write_report
>>> path = write_report("run")                 # doctest: +SKIP
>>> path.name                                  # doctest: +SKIP
'report.html'
"""

from __future__ import annotations

from ..diagnostics import Diagnostic
from ..diagnostics import diagnose as _diagnose
from .render import REPORT_FILE, render_report, write_report
from .run import RunRecord, load_run

__all__ = ["write_report", "render_report", "load_run", "diagnose", "Diagnostic", "RunRecord", "REPORT_FILE"]


def diagnose(run) -> list[Diagnostic]:
    """:func:`bayes_bw.diagnostics.diagnose` of a run, given loaded or as its directory.

    Parameters
    ----------
    run : RunRecord or path
        A run loaded with :func:`load_run`, or its directory.

    Returns
    -------
    list of Diagnostic
    """
    return _diagnose(run if isinstance(run, RunRecord) else load_run(run))

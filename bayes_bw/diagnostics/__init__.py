"""Diagnostics of a posterior sample: autocorrelation, R-hat, ESS, stopping rule, burn-in, run checks.

The package holds :mod:`~bayes_bw.diagnostics.chains` (convergence of a
chain) and :mod:`~bayes_bw.diagnostics.checks` (the checks of a finished run).
One place that the sampler (:func:`bayes_bw.sampler.sample`), the joint fit
(:func:`bayes_bw.joint.sample_joint`), the sensitivity study
(:mod:`bayes_bw.sensitivity`) and the report use; it imports none of them.

Sampler convergence
-------------------
:class:`StoppingRule` (more than 50 tau, tau settled, R-hat and ESS targets),
:func:`integrated_time`, :func:`ess_rhat`, the burn-in (:func:`arrival`,
:func:`kept_part`, :func:`late_walkers`) and :func:`across_start_rhat`.

Run checks (:func:`diagnose`)
-----------------------------
:func:`diagnose` runs every check on a run read back from its directory
(:func:`bayes_bw.report.load_run`) and returns one :class:`Diagnostic` each.
The checks and their thresholds:

* **ESS**: bulk and tail effective sample size at least :data:`MIN_ESS` (400)
  per coordinate, the value below which the Monte Carlo error of the interval
  ends is no longer small against the posterior sd (Vehtari et al. 2021
  recommend ESS > 400 for reliable R-hat and tail quantiles).
* **R-hat**: rank-normalised split R-hat at most :data:`MAX_RHAT` (1.01).
* **Walkers**: no walker with an acceptance fraction below :data:`STUCK_RATIO`
  (0.2) times the ensemble median, and none whose kept draws never change.
* **Prior bounds**: a coordinate is *piled at a bound* when its 90 % HDI ends
  closer to the bound than :data:`BOUND_EDGE` (5 %) of the HDI width. For a
  Gaussian posterior (HDI = mean +- 1.645 sd) that means the bound is within
  1.81 sd of the mean, where the prior cuts away more than 3.5 % of the mass
  the likelihood alone would put there.
* **Chain length**: at least :data:`MIN_TAU_MULTIPLE` (50) autocorrelation
  times (the rule of thumb of emcee's documentation for a trustworthy tau).
* **Sampler stopping rule** and **two-stage estimate**: as recorded by the run.
* **Input noise** (conditional likelihood): the noise on x against the sampled
  eps, when the input model does not average it (:func:`_input_noise_check`).
* **x and z predictions** (errors-in-variables likelihood): the filter's
  one-step-ahead predictive band of x and of z, the rule below (:func:`_innovation_check`);
  it replaces the predictive coverage of z for such a run, whose z simulated
  along the input model from the noisy x leaves out the input's uncertainty
  (measured on ``swept_sine_table6``: 74.7 % inside at the eiv posterior, whose
  filter predictions were 90.5 % (x) and 90.7 % (z) inside).
* **Predictive coverage**: at least :data:`MIN_PREDICTIVE_COVERAGE` (80 %) of
  the measured z inside the 90 % posterior-predictive band. For a correct
  model the fraction is about 0.9 with sd ``sqrt(0.09 / N)`` (0.012 for
  N = 667), so 80 % is far outside sampling variability: the model or the
  noise model does not describe the data.

Every number a check quotes comes from the run's files: the summary
(``summary.json``), the run attributes of ``posterior.nc`` (tau, acceptance,
stopping message), its kept draws, and ``estimate.json``.
"""

from __future__ import annotations

from .chains import (
    StoppingRule,
    across_start_rhat,
    arrival,
    check_convergence,
    ess_rhat,
    first_in_bulk,
    integrated_time,
    kept_part,
    late_walkers,
    step_acceptance,
    stranded_walkers,
)
from .checks import (
    BOUND_EDGE,
    INPUT_NOISE_FRACTION,
    MAX_RHAT,
    MIN_ESS,
    MIN_PREDICTIVE_COVERAGE,
    MIN_TAU_MULTIPLE,
    STUCK_RATIO,
    Diagnostic,
    diagnose,
)
from .checks import _estimate_check as _estimate_check  # not advertised; the test-suite uses them
from .checks import _innovation_check as _innovation_check
from .checks import _input_noise_check as _input_noise_check

__all__ = [
    "integrated_time",
    "ess_rhat",
    "first_in_bulk",
    "arrival",
    "late_walkers",
    "stranded_walkers",
    "kept_part",
    "check_convergence",
    "step_acceptance",
    "across_start_rhat",
    "StoppingRule",
    "diagnose",
    "Diagnostic",
    "MIN_ESS",
    "MAX_RHAT",
    "STUCK_RATIO",
    "MIN_TAU_MULTIPLE",
    "BOUND_EDGE",
    "MIN_PREDICTIVE_COVERAGE",
    "INPUT_NOISE_FRACTION",
]



"""The two-stage estimator of Section 3.3, made robust, with output-error refinement.

Three stages, each starting from the previous one:

1. **Linear least squares** (Eqs. 8--9). With the exponents ``(m, n)`` fixed
   and ``z_BW`` taken equal to the measured ``z``, the equation error is linear
   in ``(c, alpha, beta, gamma)``; its regressors are I1..I4 of Eq. 8.
2. **Levenberg--Marquardt** on all parameters (Eqs. 7, 10--14), with the
   analytic Jacobian of Appendix A (corrected, see :class:`EquationError`);
   bounded (trust-region reflective) by default, plain LM in the paper mode.
3. **Output-error refinement**: least squares of the simulated ``z`` (the
   model's compiled kernel) against the measured ``z``,
   started from both the stage-2 and the stage-1 estimate (the better end
   point is kept), then refitted with weights for the relative noise of Eq. 15.

The equation error of stages 1--2 comes in two forms (``form=``):

``"integral"`` (default)
    The residual of Eq. 7 integrated over each sample interval
    ``[t_k, t_k+1]``. The damping term integrates exactly to a difference of
    ``c |xdot|^m sgn(xdot)``, so the singular regressor
    ``I1 = m |xdot|^(m-1) xddot`` never appears; ``zdot`` is replaced by the
    difference of the measured ``z``, so no differentiator of ``z`` is needed;
    the Bouc--Wen terms are integrated with ``|z_BW|^n`` taken linear in time
    over the interval and the velocity of the input model integrated exactly
    (Simpson's rule on the simulator's grid, split at every reversal).
``"derivative"``
    Eq. 7 as printed, at the samples, with ``zdot`` from a Savitzky--Golay
    differentiator of ``z``. For ``m < 1`` the regressor I1 is unbounded at
    velocity reversals, and the few samples next to ``xdot = 0`` dominate the
    sum of squares (Eqs. 9, 10); samples slower than ``REVERSAL_TOL`` of the
    peak speed, where Eq. 7 holds the delta term of Eq. 5, are dropped. Kept
    to reproduce the paper's procedure.

The equation error treats the noisy ``z`` as exact inside the regressors,
which biases stages 1--2 (errors in variables: at 5 % noise the stage-2 ``n``
is off by 14 % in the median over 20 seeds); the output error of stage 3 has
no such bias. Stage 3 is on by default and off in the paper-reproduction mode
(``paper=True``), which follows the paper's two stages: derivative form,
unbounded Levenberg--Marquardt, no refinement.

Where each part lives:

* :mod:`~bayes_bw.estimate.estimator` -- :func:`estimate`: validation and the sequence of stages;
* :mod:`~bayes_bw.estimate.equation_error` -- stages 1--2 (:class:`EquationError`);
* :mod:`~bayes_bw.estimate.output_error` -- stage 3 (:class:`OutputError`), covariance and ``sigma``;
* :mod:`~bayes_bw.estimate.results` -- :class:`EstimateResult`, :class:`MultistartResult` and the
  checks that decide whether an end point is an estimate (:data:`MAX_E_Z`);
* :mod:`~bayes_bw.estimate.multistart` -- :func:`multistart`, :data:`TABLE4_GRID`;
* :mod:`~bayes_bw.estimate.bootstrap` -- :func:`bootstrap`, :class:`BootstrapResult`;
* the input model all of them use: :func:`bayes_bw.input_model.input_model`, re-exported here as
  :func:`input_model`.
"""

from ..excitation import select_harmonics
from ..input_model import input_model
from .bootstrap import INPUT_NOISE_FACTOR, BootstrapResult, bootstrap
from .equation_error import FORMS, REVERSAL_TOL, EquationError, default_z_window
from .estimator import MIN_REVERSALS, data_scaled_bounds, estimate
from .multistart import TABLE4_GRID, multistart, start_pairs
from .output_error import OutputError
from .results import MAX_E_Z, NEAR_BOUND, EstimateResult, MultistartResult
from .results import _failure_reason as _failure_reason  # not advertised; the test-suite uses it

__all__ = [
    "estimate",
    "data_scaled_bounds",
    "multistart",
    "bootstrap",
    "EstimateResult",
    "MultistartResult",
    "BootstrapResult",
    "EquationError",
    "OutputError",
    "input_model",
    "select_harmonics",
    "default_z_window",
    "start_pairs",
    "TABLE4_GRID",
    "FORMS",
    "REVERSAL_TOL",
    "MIN_REVERSALS",
    "MAX_E_Z",
    "NEAR_BOUND",
    "INPUT_NOISE_FACTOR",
]



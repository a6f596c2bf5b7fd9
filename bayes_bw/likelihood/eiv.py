"""Errors-in-variables likelihood: the true input path is latent.

Eq. 15 puts noise on the measured displacement ``x~`` as well as on the
restoring force ``z~``. The conditional likelihood of
:mod:`bayes_bw.likelihood` simulates ``z`` along one input model built from
``x~`` and treats it as exact; on non-periodic records (swept sine, rail
profile) that input model's velocity error biases the posterior by many
posterior standard deviations. Here the input is a state of a Gaussian
state-space model and both ``x~`` and ``z~`` inform it.

The state-space model
---------------------
State ``s = (x, xdot, xddot, z_BW)``.

* Input prior: the resonator ``d(xddot)/dt = -omega(t)^2 xdot + w(t)`` with
  white noise of intensity ``q`` and ``omega(t)`` the local frequency of the
  smoothing input model (:func:`phase_frequency` or :func:`local_frequency`),
  or the integrated Wiener process (``omega = 0``; Särkkä 2013, Sect. 4.3 and
  6.6); by default the one of highest marginal likelihood at the start
  (:data:`PRIOR_CANDIDATES`). Over a sample interval ``dt`` the input part is
  linear-Gaussian (:func:`transition`).
* ``z_BW`` follows Eq. 2 / Eq. 6b along the input path. Over one interval the
  path of a sigma point is ``xdot(t) = xdot + xddot t``; since the Bouc--Wen
  part is rate independent, ``z_BW`` is integrated in the displacement
  (``dz_BW/dx = alpha - |z_BW|^n (gamma + beta sgn(xdot z_BW))``, one RK4
  step per monotone piece, split at a reversal inside the interval). The
  process noise of the displacement is carried into ``z_BW`` by the mean slope
  ``dz_BW/dx`` (exact for the linear case ``beta = gamma = 0``, ``n = 1``).
* Observations (Eq. 15): ``x~_k = x_k + eps |x_k| n1``,
  ``z~_k = z_BW,k + c |xdot_k|^m sgn(xdot_k) + eps |z_k| n2`` (present model,
  Eq. 6a; ``c = 0`` for Bouc--Wen, Eq. 2). The state-dependent variances are
  averaged over the state: ``max(eps^2 (mu_x^2 + P_xx), sigma0_x^2)`` for x,
  the sigma-point mean of ``max(eps^2 z^2, sigma0^2)`` for z, with floors like
  those of the conditional likelihood (:func:`bayes_bw.likelihood.default_sigma0`).

The filter
----------
A sigma-point (cubature) Kalman filter (Arasaratnam & Haykin 2009; Särkkä
2013, Ch. 6) gives the marginal likelihood by the prediction-error
decomposition

.. math:: \\log p(\\tilde x, \\tilde z \\mid \\theta, \\varepsilon, q)
          = \\sum_k \\log \\mathcal N(y_k;\\, \\hat y_{k|k-1},\\, S_k).

Sigma points are spent only where the model is nonlinear: in ``(xdot,
xddot, z_BW)`` for the prediction and in ``(xdot, z_BW)`` for the update
with z; the update with x is an exact linear update. The cross-covariances
with the other state components follow from the statistical linear
regression on those points (exact for a Gaussian state). The compiled kernel
is :mod:`bayes_bw.likelihood._eiv_kernels`: SIMD blocks of parameter sets, in parallel over the blocks.

The input-prior intensity ``q`` is set by maximum marginal likelihood at the
starting estimate and recorded (:attr:`EIVLikelihood.q`).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import time
from collections.abc import Mapping

import numpy as np
from scipy import optimize

from .._validation import as_float, as_int
from ..input_model import relative_input_noise
from ..models import _kernels, get_model
from . import _eiv_general, _eiv_kernels
from ._amfm import AMFM_CYCLES, AMFM_DEGREE, amfm_coefficients, amfm_fit, general_transition, sweep_fit
from ._input_prior import RULES, jerk_envelope, local_frequency, phase_frequency, point_set, transition
from .base import Prior, as_dataset
from .noise import SIGMA0_NOISE_REL, default_sigma0

__all__ = ["EIVLikelihood", "point_set", "jerk_envelope", "local_frequency", "phase_frequency",
           "amfm_fit", "sweep_fit", "amfm_coefficients", "transition", "general_transition", "RULES", "Q_PROFILES",
           "INPUT_PRIORS", "PRIOR_CANDIDATES", "FREQUENCIES", "FORCINGS", "UPDATE_RULES", "laplace", "AMFM_CYCLES",
           "AMFM_DEGREE"]

#: Input priors: ``d(xddot)/dt = -omega(t)^2 xdot + w(t)`` with ``omega`` the
#: local angular frequency of the smoothing input model ("resonator": a
#: sinusoid of the local frequency costs nothing), or ``omega = 0`` (the
#: integrated Wiener process, "wiener").
INPUT_PRIORS = ("auto", "resonator", "wiener")
#: The candidates of ``input_prior="auto"`` (with ``q="ml"``): the generalised
#: resonator of the parametric sweep law, that of the AM-FM spline fit, the
#: resonator with the phase frequency, the resonator with the window frequency,
#: the Wiener prior; the one of highest marginal likelihood at the starting
#: estimate (each with its own maximum-marginal-likelihood q) is used. On the
#: swept sines of :func:`bayes_bw.excitation.swept_sine` that is mostly the sweep law (the AM-FM
#: spline on a few records, where the two are within a log-unit);
#: on broadband (rail-profile) records the window resonator (docs/eiv.md,
#: "Broadband inputs", "The beta and n bias of the fast sweep"). A candidate that does
#: not apply to a record (a sweep law that does not fit) is skipped.
PRIOR_CANDIDATES = (("resonator", "sweep"), ("resonator", "amfm"), ("resonator", "phase"), ("resonator", "window"),
                    ("wiener", "none"))
#: What drives the input prior: white noise, or white noise through a first-order low-pass
#: (:func:`general_transition` with ``corner``; "lowpass2": a second-order Butterworth low-pass,
#: ``order=2``; "auto": white or first-order, chosen by marginal likelihood).
FORCINGS = ("auto", "white", "lowpass", "lowpass2")
#: Corners tried by the maximum-marginal-likelihood fit of the low-pass forcing, as fractions of
#: the sampling rate (Hz; then refined between the neighbours of the best).
LOWPASS_CORNERS = (1 / 160, 1 / 80, 1 / 40, 1 / 20, 1 / 10)
#: The update rule of ``update_rule="auto"``: with white forcing, with the low-pass forcing
#: ("moments": the damping term's moments in closed form, no points).
UPDATE_RULES = ("cubature", "moments")
#: Time profiles of the input-prior intensity: constant, or following the
#: local jerk power of the smoothing input model (:func:`jerk_envelope`).
Q_PROFILES = ("constant", "envelope")
#: The resonator's local frequency ``omega(t)``, from the smoothing input model:
#: the rate of the phase of its analytic signal (:func:`phase_frequency`,
#: "phase", the default), or ``sqrt(<xddot^2> / <xdot^2>)`` over a 0.5 s
#: window (:func:`local_frequency`, "window"; up to 2.6 times too high at 1 Hz,
#: where the window is shorter than the period, which biased gamma: docs/eiv.md),
#: or "amfm": the generalised resonator ``d(xddot)/dt = a2(t) xddot + a1(t) xdot + w``
#: whose noise-free paths include the AM-FM signal ``x0 + A(t) cos phi(t)`` fitted
#: to the measured x (:func:`amfm_fit`, :func:`amfm_coefficients`: the amplitude's
#: rate and the frequency's drift, which the plain resonator leaves to the white noise),
#: or "sweep": the same with the modulation of a linear or logarithmic sweep with
#: a power-law amplitude fitted to x (:func:`sweep_fit`; six parameters, exact
#: for such a sweep where the spline's knot spacing is not).
FREQUENCIES = ("phase", "window", "amfm", "sweep")
#: Bounds of the maximum-marginal-likelihood search for ``q`` (input prior intensity).
Q_BOUNDS = (1.0e-2, 1.0e12)
#: Prior standard deviations of the initial input state, relative to the rms of
#: the input model's x, xdot, xddot (the data dominate within a few samples).
_INIT_SD_REL = (0.05, 0.2, 0.2)
#: Prior standard deviation of the initial z_BW (z0 is known), relative to rms z.
_INIT_SD_ZBW_REL = 1.0e-6


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.asarray(a, dtype=float) ** 2)))


class EIVLikelihood:
    """Errors-in-variables log-likelihood ``log p(x~, z~ | theta, eps)`` by a cubature Kalman filter.

    Parameters
    ----------
    data : Dataset or path
        Record with noisy ``x`` and ``z`` at evenly spaced ``t``.
    model : {"present", "bw"} or HysteresisModel
        Eq. 6 or Eq. 2 (the coupled model of Eq. 5 is not supported).
    priors, constraints, eps
        As for :class:`bayes_bw.likelihood.Prior`; with ``eps`` given it is fixed.
    q : float or "ml"
        Intensity of the white noise driving ``d(xddot)/dt`` (units of x^2 / s^5).
        ``"ml"`` (default): maximum marginal likelihood at ``start``.
    start : EstimateResult, mapping or array
        Starting estimate for ``q`` and for the noise floors, e.g. the
        two-stage estimate :func:`bayes_bw.estimate.estimate` of the record
        (:func:`bayes_bw.sampler.sample` and
        :func:`bayes_bw.eiv_posterior.sample_eiv` compute it when not given).
    sigma0, sigma0_x : float, optional
        Variance floors of the z and x observations. Default
        ``SIGMA0_NOISE_REL eps_ref rms(.)`` with ``eps_ref`` the noise level of
        the starting estimate.
    z0 : float
        Initial Bouc--Wen state (known).
    prediction_rule : {"cubature", "gh3", "gh5"}
        Sigma points of the prediction (in 3 dimensions, 4 with the low-pass
        forcing, 5 with the second-order one), see :func:`point_set`.
    update_rule : {"auto", "moments", "cubature", "gh3", "gh5"}
        The update with z~: ``"moments"`` takes the mean, variance and state
        covariance of the damping term ``c |xdot|^m sgn(xdot)`` under the
        Gaussian velocity in closed form (:mod:`bayes_bw.likelihood._gauss_moments`;
        the Eq. 15 variance is floored as ``max(eps^2 E[h^2], sigma0^2)``);
        the others use sigma points in ``(xdot, z_BW)``. ``"auto"``
        (default): :data:`UPDATE_RULES`, the cubature rule with white forcing
        (where it is calibrated, with the hand-unrolled four-state kernel) and
        the closed form with the low-pass forcing, whose filtered velocity is
        precise enough for every point set's error in ``E[c |xdot|^m]`` near
        velocity reversals to put spurious maxima on some rail records
        (docs/eiv.md, "Low-pass forcing"). ``"moments"`` with white forcing
        runs in the general kernel (about twice as slow).
    input_prior : {"auto", "resonator", "wiener"}
        The input prior (:data:`INPUT_PRIORS`). ``"auto"`` (default): with
        ``q="ml"`` and no ``frequency`` given, the candidate of
        :data:`PRIOR_CANDIDATES` of highest marginal likelihood at ``start``
        (each with its own maximum-marginal-likelihood q), recorded in
        ``q_info["prior_choice"]`` and ``describe()["prior_choice"]``; with a
        ``frequency`` given, the resonator at that frequency; with a given
        ``q``, the phase resonator.
    frequency : {"phase", "window", "amfm", "sweep"}, array of shape (N,) or None
        The resonator's local angular frequency ``omega(t)`` (rad/s):
        :func:`phase_frequency` of the smoothing input model (the default of
        ``input_prior="resonator"``), :func:`local_frequency` over 0.5 s
        (biased at low frequencies on sweeps), or given; or the generalised
        resonator of the AM-FM spline fit (:func:`amfm_fit`) or of the
        parametric sweep law (:func:`sweep_fit`) of x (:data:`FREQUENCIES`).
        Ignored with ``input_prior="wiener"``.
    forcing : {"auto", "white", "lowpass", "lowpass2"}
        What drives the input prior (:data:`FORCINGS`): white noise of
        intensity ``q`` (state ``(x, xdot, xddot, z_BW)``), or white noise
        through a first-order low-pass of corner ``corner`` (a fifth state, the
        forcing ``f``: ``d(xddot)/dt = ... + f``, ``df/dt = -corner f + w``;
        :func:`general_transition`), whose spectrum falls above the corner as
        that of a band-limited input does. ``"auto"`` (default): with the
        automatic choice of ``input_prior``, the chosen candidate is refitted
        with the low-pass forcing (``q`` and ``corner`` by maximum marginal
        likelihood) and kept if its marginal likelihood is higher by more than
        ``log(2 N) / 2`` (the Bayesian information criterion's price of its
        extra parameter, the corner, with ``2 N`` observations), as on the
        band-limited rail profile (about 100 log-units); on the swept sines the
        two are within a log-unit and the white forcing is kept. The choice is
        recorded in ``q_info["prior_choice"]``. Otherwise white.
        ``"lowpass2"``: the forcing through a second-order Butterworth low-pass
        of corner ``corner`` (two more states, ``f`` and ``df/dt``; spectrum
        falling as ``omega^-4``), fitted as the first-order one; not chosen by
        ``"auto"`` (docs/eiv.md, "Low-pass forcing").
    corner : float or None
        Corner angular frequency (rad/s) of the low-pass forcing; ``None``: by
        maximum marginal likelihood at ``start`` together with ``q`` (needs
        ``q="ml"``).

    Attributes
    ----------
    names : tuple of str
        Sampled coordinates (the model's parameters, then ``eps`` unless fixed).
    q : float
        The input-prior intensity used.
    q_info : dict
        How ``q`` was set.
    prior : Prior

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
    >>> data = synthetic("present", CANONICAL_TRUTH, swept_sine(1, 8, 4), noise=0.02, seed=0)
    >>> lik = EIVLikelihood(data, q=5e4, start=CANONICAL_TRUTH)
    >>> coords = np.array([[0.05, 0.6, 1.0, 0.8, 0.2, 3.0, 0.02]])
    >>> lik.log_likelihood(coords).shape
    (1,)
    """

    name = "eiv"

    def __init__(self, data, model="present", *, priors: Mapping | None = None, constraints="physical",
                 eps: float | None = None, q="ml", start=None, sigma0: float | None = None,
                 sigma0_x: float | None = None, z0: float = 0.0, prediction_rule: str = "cubature",
                 update_rule: str = "auto", initial_state=None, q_profile: str = "constant",
                 input_prior: str = "auto", iterations: int = 0, frequency=None,
                 prior: Prior | None = None, forcing: str = "auto", corner: float | None = None):
        self.data = data = as_dataset(data)
        self.model = model = get_model(model)
        if model.code == _kernels.COUPLED:
            raise ValueError("model 'coupled' (Eq. 5) is not supported by the errors-in-variables "
                             "likelihood; use 'present' or 'bw'")
        if prior is None:
            prior = Prior(model, priors=priors, constraints=constraints, eps=eps)
        elif not isinstance(prior, Prior) or prior.model != model or prior.noise_model != "eq15":
            raise ValueError(f"prior must be an Eq. 15 bayes_bw.likelihood.Prior of model {model.name!r}, "
                             f"got {prior!r}")
        self.prior = prior
        self._k = len(model.param_names)
        self.z0 = as_float("z0", z0)
        self.iterations = as_int("iterations", iterations, minimum=0)
        self.prediction_rule = prediction_rule
        if update_rule != "auto" and update_rule not in RULES + ("moments",):
            raise ValueError(f"update_rule must be 'auto', 'moments' or one of {', '.join(RULES)}, "
                             f"got {update_rule!r}")
        self._update_rule = update_rule
        if forcing not in FORCINGS:
            raise ValueError(f"forcing must be one of {', '.join(FORCINGS)}, got {forcing!r}")
        if corner is not None:
            corner = as_float("corner", corner, positive=True)
            if forcing == "white":
                raise ValueError(f"corner={corner!r} is the corner of the low-pass forcing; got forcing='white'")
            forcing = "lowpass" if forcing == "auto" else forcing
        elif forcing in ("lowpass", "lowpass2") and not (isinstance(q, str) and q == "ml"):
            raise ValueError(f"forcing={forcing!r} with corner=None fits the corner with q by maximum marginal "
                             f"likelihood and needs q='ml'; got q={q!r} (give corner=)")
        if initial_state is not None and forcing == "auto":
            forcing = "white"  # the initial state given is that of the four-state filter
        self.forcing = forcing
        self._order = 2 if forcing == "lowpass2" else 1  # of the low-pass forcing
        self.corner = self._corner_given = corner
        t = np.asarray(data.t, dtype=float)
        if data.n_samples < 8:
            raise ValueError(f"data has {data.n_samples} samples; the filter needs at least 8")
        steps = np.diff(t)
        if np.max(np.abs(steps - steps.mean())) > 1e-6 * steps.mean():
            raise ValueError("data.t must be evenly spaced for the errors-in-variables likelihood")
        self.dt = float(steps.mean())
        self._x = np.ascontiguousarray(data.x, dtype=float)
        self._z = np.ascontiguousarray(data.z, dtype=float)
        # initial state from the smoothing input model (a constant of the likelihood)
        exc = data.excitation()
        self._initial_state = None
        if initial_state is not None:
            mu0, P0 = initial_state
            mu0 = np.ascontiguousarray(mu0, dtype=float)
            P0 = np.ascontiguousarray(P0, dtype=float)
            dim = {"lowpass": 5, "lowpass2": 6}.get(forcing, 4)
            names = {4: "(x, xdot, xddot, z_BW)", 5: "(x, xdot, xddot, f, z_BW)",
                     6: "(x, xdot, xddot, f, df/dt, z_BW)"}[dim]
            if mu0.shape != (dim,) or P0.shape != (dim, dim) or not np.all(np.isfinite(P0)):
                raise ValueError(f"initial_state must be (mean of shape ({dim},), covariance of shape ({dim}, {dim}))"
                                 f" of {names}, got shapes {mu0.shape} and {P0.shape}")
            if np.any(np.linalg.eigvalsh((P0 + P0.T) / 2) <= 0):
                raise ValueError("initial_state covariance must be positive definite")
            self._initial_state = (mu0, P0)
        if q_profile not in Q_PROFILES:
            raise ValueError(f"q_profile must be one of {', '.join(Q_PROFILES)}, got {q_profile!r}")
        self.q_profile = q_profile
        self.q_scale = jerk_envelope(exc.xdot, exc.xddot, self.dt) if q_profile == "envelope" else np.ones(t.size)
        if input_prior not in INPUT_PRIORS:
            raise ValueError(f"input_prior must be one of {', '.join(INPUT_PRIORS)}, got {input_prior!r}")
        choose = input_prior == "auto" and frequency is None and isinstance(q, str) and q == "ml"
        if input_prior == "auto":
            input_prior = "resonator"
        if forcing == "auto" and not choose:
            self.forcing = forcing = "white"
        self._set_input_prior(input_prior, "phase" if frequency is None else frequency, exc,
                              None if self.forcing == "auto" else self.corner)
        # the starting point: floors and q
        self.start = self._start_point(start)
        eps_ref = float(self.start[-1]) if self.prior.eps_fixed is None else self.prior.eps_fixed
        if not np.isfinite(eps_ref) or eps_ref <= 0:
            eps_ref = relative_input_noise(data.x, exc.x)
        self.eps_ref = eps_ref
        self.sigma0 = as_float("sigma0", sigma0) if sigma0 is not None else default_sigma0(data.z, eps_ref)
        self.sigma0_x = (as_float("sigma0_x", sigma0_x) if sigma0_x is not None
                         else SIGMA0_NOISE_REL * eps_ref * _rms(data.x))
        if self.sigma0 <= 0 or self.sigma0_x <= 0:
            raise ValueError(f"sigma0 and sigma0_x must be > 0, got {self.sigma0!r}, {self.sigma0_x!r}")
        if isinstance(q, str):
            if q != "ml":
                raise ValueError(f"q must be a positive float or 'ml', got {q!r}")
            if choose:
                self._choose_input_prior(exc)
            elif self.forcing in ("lowpass", "lowpass2") and self.corner is None:
                self.q, self.q_info = self._fit_lowpass(self.start, exc)
            else:
                self.q, self.q_info = self.fit_q(self.start)
        else:
            self.q = as_float("q", q, positive=True)
            self.q_info = {"method": "fixed"}

    def _set_input_prior(self, input_prior: str, frequency, exc, corner=None) -> None:
        """Set the input prior, ``omega``, the interval transitions ``_F``, ``_Q`` and the initial state.

        ``corner``: the low-pass forcing's corner (rad/s); ``None``: white forcing.
        """
        self.input_prior = input_prior
        self.frequency = self._initial_frequency(frequency, exc, self._x.size)
        if self.frequency in ("amfm", "sweep"):
            a1, a2 = self._amfm_coef
        else:
            a1, a2 = -np.square(self.omega), np.zeros(self.omega.size)
        if corner is not None:
            self._F, self._Q = general_transition(a1, a2, self.dt, self.q_scale, corner=corner, order=self._order)
        elif self.frequency in ("amfm", "sweep"):
            self._F, self._Q = general_transition(a1, a2, self.dt, self.q_scale)
        else:
            self._F, self._Q = transition(self.omega, self.dt, self.q_scale)
        self.corner = corner
        dim = self._F.shape[1]
        self._xi_p, self._w_p = point_set(dim, self.prediction_rule)
        self.update_rule = self._update_rule if self._update_rule != "auto" else UPDATE_RULES[corner is not None]
        if self.update_rule == "moments":  # no points: the kernels' closed-form branch
            self._xi_u, self._w_u = np.zeros((0, 2)), np.zeros(0)
        else:
            self._xi_u, self._w_u = point_set(2, self.update_rule)
        if self._initial_state is not None and self._initial_state[0].size == dim + 1:
            self.mu0, self.P0 = self._initial_state
            return
        # from the smoothing input model (a constant of the likelihood)
        mu = [exc.x[0], exc.xdot[0], exc.xddot[0]]
        sd = [r * _rms(a) for r, a in zip(_INIT_SD_REL, (exc.x, exc.xdot, exc.xddot))]
        if corner is not None:  # the forcing f = xddot' - a2 xddot - a1 xdot of the input model
            f = np.gradient(exc.xddot, self.dt) - a2 * exc.xddot - a1 * exc.xdot
            mu.append(f[0])
            sd.append(_INIT_SD_REL[2] * _rms(f))
            if self._order == 2:
                fd = np.gradient(f, self.dt)
                mu.append(fd[0])
                sd.append(_INIT_SD_REL[2] * _rms(fd))
        mu.append(self.z0)
        sd.append(_INIT_SD_ZBW_REL * _rms(self.data.z))
        self.mu0 = np.array(mu, dtype=float)
        self.P0 = np.diag(np.square(sd))

    def _choose_input_prior(self, exc) -> None:
        """The candidate of :data:`PRIOR_CANDIDATES` of highest marginal likelihood at the start, with its q."""
        found = []
        for prior, freq in PRIOR_CANDIDATES:
            try:
                self._set_input_prior(prior, freq if prior == "resonator" else "phase", exc)
            except ValueError:  # a candidate that does not apply to this record (a degenerate AM-FM fit)
                found.append((-np.inf, prior, freq, float("nan"), {}))
                continue
            q, info = self.fit_q(self.start)
            found.append((info["log_likelihood"], prior, freq, q, info))
        ll = [f[0] if np.isfinite(f[0]) else -np.inf for f in found]
        best, prior, freq, q, info = found[int(np.argmax(ll))]
        candidates = [{"input_prior": p, "frequency": f, "forcing": "white", "q": qq if np.isfinite(v) else None,
                       "log_likelihood": v if np.isfinite(v) else None} for v, p, f, qq, _ in found]
        corner = None
        if self.forcing != "white":  # the chosen candidate with low-pass forcing
            given = self._corner_given
            self._set_input_prior(prior, freq if prior == "resonator" else "phase", exc, given)
            if given is None:
                q_lp, info_lp = self._fit_lowpass(self.start, exc)
            else:
                q_lp, info_lp = self.fit_q(self.start)
                info_lp["corner"] = given
            v = info_lp["log_likelihood"]
            candidates.append({"input_prior": prior, "frequency": freq, "forcing": "lowpass2" if self._order == 2
                               else "lowpass",
                               "corner": info_lp["corner"], "q": q_lp if np.isfinite(v) else None,
                               "log_likelihood": v if np.isfinite(v) else None})
            penalty = 0.5 * math.log(2 * self._x.size)  # BIC's price of the corner (2N observations)
            candidates[-1]["penalty"] = penalty
            if self.forcing in ("lowpass", "lowpass2") or (np.isfinite(v) and v > best + penalty):
                best, q, info, corner = v, q_lp, info_lp, info_lp["corner"]
        self.forcing = "white" if corner is None else ("lowpass2" if self._order == 2 else "lowpass")
        self._set_input_prior(prior, freq if prior == "resonator" else "phase", exc, corner)
        self.q = q
        self.q_info = {**info, "prior_choice": {
            "method": "maximum marginal likelihood at the starting estimate, each candidate with its own q",
            "input_prior": prior, "frequency": freq, "forcing": self.forcing, "corner": corner,
            "candidates": candidates}}

    def _initial_frequency(self, frequency, exc, n) -> str:
        """Set ``self.omega`` (the resonator's local frequency, rad/s); return the method's name."""
        if self.input_prior == "wiener":
            self.omega = np.zeros(n)
            return "none"
        if isinstance(frequency, str):
            if frequency not in FREQUENCIES:
                raise ValueError(f"frequency must be one of {', '.join(FREQUENCIES)} or an array of shape "
                                 f"({n},), got {frequency!r}")
            if frequency in ("amfm", "sweep"):
                if getattr(self, "_spline", None) is None:  # one spline fit for both candidates
                    self._spline = amfm_fit(self._x, self.dt)
                fit = self._spline if frequency == "amfm" else sweep_fit(self._x, self.dt, spline=self._spline)
                a1, a2 = amfm_coefficients(fit)
                if not (np.all(np.isfinite(a1)) and np.all(np.isfinite(a2))):
                    raise ValueError(f"frequency={frequency!r}: the fit of x gives a degenerate oscillator "
                                     "(non-finite coefficients); use 'phase' or 'window'")
                self._amfm_coef = (a1, a2)
                self.omega = np.ascontiguousarray(np.abs(fit["omega"]))
                return frequency
            self.omega = (local_frequency(exc.xdot, exc.xddot, self.dt) if frequency == "window"
                          else phase_frequency(exc.x, self.dt))
            return frequency
        omega = np.asarray(frequency, dtype=float)
        if omega.shape != (n,) or not np.all(np.isfinite(omega)) or np.any(omega < 0):
            raise ValueError(f"frequency must be one of {', '.join(FREQUENCIES)} or an array of shape ({n},) "
                             f"of finite values >= 0 (rad/s), got shape {omega.shape}")
        self.omega = np.ascontiguousarray(omega)
        return "given"

    # -- setup helpers --------------------------------------------------------
    def _start_point(self, start) -> np.ndarray:
        """Coordinates (``ndim``,) of the starting estimate."""
        if start is None:
            raise ValueError("start: the errors-in-variables likelihood needs a starting estimate (for q and the "
                             "noise floors), e.g. start=bayes_bw.estimate.estimate(data); got None")
        if hasattr(start, "params") and hasattr(start, "sigma"):  # an EstimateResult
            if start.params is None:
                raise ValueError(f"the starting estimate failed: {start.message}")
            theta = np.asarray(start.params.to_array(), dtype=float)
            eps = start.sigma if start.sigma is not None else np.nan
        elif isinstance(start, Mapping):
            theta = np.array([float(start[k]) for k in self.model.param_names])
            eps = float(start.get("eps", np.nan))
        else:
            arr = np.asarray(start, dtype=float).ravel()
            if arr.size not in (self._k, self._k + 1):
                raise ValueError(f"start must have {self._k} or {self._k + 1} values "
                                 f"({', '.join(self.model.param_names)}[, eps]), got {arr.size}")
            theta = arr[: self._k]
            eps = arr[self._k] if arr.size > self._k else np.nan
        if self.prior.eps_fixed is not None:
            return theta
        if not np.isfinite(eps) or eps <= 0:

            eps = relative_input_noise(self.data.x, self.data.excitation().x)
        return np.concatenate([theta, [eps]])

    # -- coordinates ----------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return self.prior.names

    @property
    def ndim(self) -> int:
        return self.prior.ndim

    @property
    def n_samples(self) -> int:
        return int(self._z.size)

    def _split(self, coords):
        coords = np.atleast_2d(np.asarray(coords, dtype=float))
        if coords.shape[1] != self.ndim:
            raise ValueError(f"theta_batch must have {self.ndim} columns ({', '.join(self.names)}), "
                             f"got {coords.shape[1]}")
        th = coords[:, : self._k]
        if self.model.code == _kernels.BOUC_WEN:
            th = np.column_stack([np.zeros(len(th)), np.ones(len(th)), th])
        eps = (np.full(len(coords), self.prior.eps_fixed) if self.prior.eps_fixed is not None
               else coords[:, self._k])
        return np.ascontiguousarray(th), np.ascontiguousarray(eps)

    def _run(self, coords, q=None, pointwise=False):
        th, eps = self._split(coords)
        qq = np.full(len(th), self.q if q is None else q, dtype=float)
        kernel = _eiv_kernels if self._F.shape[1] == 3 and self._xi_u.shape[0] else _eiv_general
        with np.errstate(all="ignore"):
            return kernel.filter_batch(self.model.code, th, eps, qq, self._F, self._Q, self._x, self._z, self.dt,
                                       self.mu0, self.P0, self.sigma0_x, self.sigma0, self._xi_p, self._w_p,
                                       self._xi_u, self._w_u, self.iterations, pointwise)

    # -- the interface --------------------------------------------------------
    def log_likelihood(self, theta_batch, *, q: float | None = None) -> np.ndarray:
        """``log p(x~, z~ | theta, eps, q)`` of each row, shape (n,) (``-inf`` where the filter fails).

        ``theta_batch`` has shape ``(n, ndim)`` (columns :attr:`names`).
        """
        ll = self._run(theta_batch, q)[0]
        ll[~np.isfinite(ll)] = -np.inf
        return ll

    def pointwise(self, theta_batch) -> np.ndarray:
        """One-step-ahead log predictive density of every sample, shape (n, N).

        ``log p(x~_k, z~_k | x~_<k, z~_<k, theta)``; the rows sum to
        :meth:`log_likelihood` (prequential terms, not leave-one-out).
        """
        th = np.atleast_2d(np.asarray(theta_batch, dtype=float))
        out = np.empty((th.shape[0], self.n_samples))
        for lo in range(0, th.shape[0], 256):
            tot, ll = self._run(th[lo : lo + 256], pointwise=True)
            ll = ll[:, :, 0]
            ll[~np.isfinite(tot)] = -np.inf
            out[lo : lo + 256] = ll
        return out

    def first(self, n: int) -> EIVLikelihood:
        """The same filter on the first ``n`` samples only (same q, input prior, floors and initial state).

        The filter is causal, so its pointwise terms are those of the first
        ``n`` samples of the whole record and its log-likelihood is their sum,
        ``log p(x~_1..n, z~_1..n | theta)`` (for leave-future-out refits).
        """
        n = as_int("n", n, minimum=8, maximum=self.n_samples)
        out = copy.copy(self)
        out._x, out._z = np.ascontiguousarray(self._x[:n]), np.ascontiguousarray(self._z[:n])
        out._spline = None  # the whole record's AM-FM fit, not the prefix's
        out._F, out._Q = np.ascontiguousarray(self._F[: n - 1]), np.ascontiguousarray(self._Q[: n - 1])
        return out

    def innovations(self, theta) -> dict:
        """One-step-ahead innovations of x~ and z~ and their predicted variances at one point.

        Returns a dict of arrays, shape (N,): ``x``, ``var_x``, ``z``, ``var_z``.
        Under the model, ``x / sqrt(var_x)`` and ``z / sqrt(var_z)`` are
        approximately independent standard normal: a check of the input prior
        and of the x-noise model as well as of the output.
        """
        _, ll = self._run(np.atleast_2d(np.asarray(theta, dtype=float))[:1], pointwise=True)
        r = ll[0]
        return {"x": r[:, 1].copy(), "var_x": r[:, 2].copy(), "z": r[:, 3].copy(), "var_z": r[:, 4].copy()}

    def log_prior(self, theta_batch) -> np.ndarray:
        return self.prior(theta_batch)

    def __call__(self, coords):
        """Log-posterior (prior + likelihood) of each row; emcee's ``vectorize=True`` target."""
        arr = np.asarray(coords, dtype=float)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        lp = self.prior(arr)
        ok = np.isfinite(lp)
        if np.any(ok):
            lp[ok] = lp[ok] + self.log_likelihood(arr[ok])
        lp[~np.isfinite(lp)] = -np.inf
        return float(lp[0]) if single else lp

    def describe(self) -> dict:
        """Name, formula and noise model (JSON-serialisable)."""
        return {
            "name": self.name,
            "formula": (f"log p(x~, z~ | theta, eps, q) by a sigma-point Kalman filter (prediction: "
                        f"{self.prediction_rule} points; update with z~: "
                        + ("the damping term's Gaussian moments in closed form" if self.update_rule == "moments"
                           else f"{self.update_rule} points") + ") on the state "
                        "(x, xdot, xddot, z_BW); input prior d(xddot)/dt = -omega(t)^2 xdot + white noise of "
                        "intensity q (omega = 0 for the Wiener prior), or + f with df/dt = -corner f + white "
                        "noise (low-pass forcing, a fifth state f; lowpass2: f'' = -corner^2 f - sqrt(2) corner f' "
                        "+ corner white noise, two states f, f'); "
                        "z = z_BW + c |xdot|^m sgn(xdot)"),
            "noise": ("Eq. 15 on x and z: x~ = x + eps|x|n1, z~ = z + eps|z|n2; variances "
                      "max(eps^2 E[x^2], sigma0_x^2) and "
                      + ("max(eps^2 E[z^2], sigma0^2) (the damping term's moments in closed form)"
                         if self.update_rule == "moments" else "E[max(eps^2 z^2, sigma0^2)]")
                      + " over the filter's state"),
            "model": self.model.name,
            "q": self.q,
            "q_info": self.q_info,
            "q_profile": self.q_profile,
            "input_prior": self.input_prior,
            "frequency": self.frequency,
            "forcing": self.forcing,
            "corner": self.corner,
            "prior_choice": (self.q_info or {}).get("prior_choice"),
            "sigma0": self.sigma0,
            "sigma0_x": self.sigma0_x,
            "prediction_rule": self.prediction_rule,
            "update_rule": self.update_rule,
            "iterations": self.iterations,
            "z0": self.z0,
        }

    def fingerprint(self) -> str:
        """SHA-256 of everything that defines the likelihood (data, settings, prior)."""
        h = hashlib.sha256()
        for a in (self.data.t, self._x, self._z, self.mu0, self.P0, self._F, self._Q):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        h.update(json.dumps({**self.describe(), "prior": self.prior.to_dict()}, sort_keys=True,
                            default=str).encode())
        return h.hexdigest()

    # -- q ------------------------------------------------------------------------
    def fit_q(self, point) -> tuple[float, dict]:
        """Maximum-marginal-likelihood ``q`` at ``point`` (coordinates), searched in log q."""
        point = np.atleast_2d(np.asarray(point, dtype=float))

        def nll(lq):
            v = self._run(point, q=10.0**lq)[0][0]
            return -v if np.isfinite(v) else 1e300

        grid = np.arange(math.log10(Q_BOUNDS[0]), math.log10(Q_BOUNDS[1]) + 1e-9, 1.0)
        # the whole grid in one batch (one row per q; each row's value is that of a single-row call)
        v = self._run(np.repeat(point[:1], grid.size, axis=0), q=10.0**grid)[0]
        vals = np.where(np.isfinite(v), -v, 1e300)
        i = int(np.argmin(vals))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        res = optimize.minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
        q = float(10.0**res.x)
        return q, {"method": "maximum marginal likelihood at the starting estimate", "log10_q": float(res.x),
                   "log_likelihood": float(-res.fun), "at": [float(v) for v in point[0]]}

    def _fit_lowpass(self, point, exc) -> tuple[float, dict]:
        """``q`` and the low-pass corner by maximum marginal likelihood at ``point``; sets the transitions.

        The corner is searched in log-frequency: on :data:`LOWPASS_CORNERS` times the sampling rate,
        then by a bounded search between the neighbours of the best, each corner with its own
        maximum-marginal-likelihood q (:meth:`fit_q`).
        """
        prior, freq = self.input_prior, self.frequency
        fs = 1.0 / self.dt
        fits = {}

        def at(log_corner):
            corner = float(2 * math.pi * fs * 10.0**log_corner)
            self._set_input_prior(prior, freq if prior == "resonator" else "phase", exc, corner)
            q, info = self.fit_q(point)
            fits[log_corner] = (q, info, corner)
            v = info["log_likelihood"]
            return -v if np.isfinite(v) else 1e300

        grid = np.log10(LOWPASS_CORNERS)
        vals = [at(g) for g in grid]
        i = int(np.argmin(vals))
        if i < grid.size - 1:  # at the highest corner the forcing is as good as white: no refinement
            lo, hi = grid[max(i - 1, 0)], grid[i + 1]
            optimize.minimize_scalar(at, bounds=(lo, hi), method="bounded", options={"xatol": 0.01})
        best = min(fits, key=lambda g: -fits[g][1]["log_likelihood"] if np.isfinite(fits[g][1]["log_likelihood"])
                   else np.inf)
        q, info, corner = fits[best]
        self._set_input_prior(prior, freq if prior == "resonator" else "phase", exc, corner)
        return q, {**info, "method": "maximum marginal likelihood at the starting estimate (q and the low-pass "
                                     "corner)", "corner": corner, "corner_hz": corner / (2 * math.pi),
                "order": self._order}

    # -- the maximum ---------------------------------------------------------------
    def maximize(self, start=None, *, maxiter: int = 4000) -> dict:
        """Maximum-likelihood coordinates by Powell's method (bounded by the prior box).

        Returns a dict with ``point`` (ndim,), ``log_likelihood``, ``nfev``, ``seconds``.
        """
        x0 = np.asarray(self.start if start is None else start, dtype=float)
        lo, hi = self.prior.low, self.prior.high
        scale = np.maximum(np.abs(x0), 1e-3)

        def f(u):
            x = x0 + u * scale
            if not np.all((x >= lo) & (x <= hi)):
                return 1e300
            v = self._run(x[None, :])[0][0]
            return -v if np.isfinite(v) else 1e300

        t0 = time.perf_counter()
        res = optimize.minimize(f, np.zeros_like(x0), method="Powell",
                                options={"xtol": 1e-6, "ftol": 1e-10, "maxiter": maxiter, "maxfev": 20 * maxiter})
        x = x0 + res.x * scale
        return {"point": x, "log_likelihood": float(-res.fun), "nfev": int(res.nfev),
                "seconds": time.perf_counter() - t0, "success": bool(res.success)}

    def __repr__(self) -> str:
        corner = "" if self.corner is None else f", corner={self.corner:.4g}"
        return (f"EIVLikelihood(model={self.model.name!r}, n_samples={self.n_samples}, q={self.q:.3g}, "
                f"input_prior={self.input_prior!r}, frequency={self.frequency!r}, forcing={self.forcing!r}{corner}, "
                f"rules=({self.prediction_rule}, {self.update_rule}))")


def laplace(fun, point, rel_step: float = 1e-3, lower=None, upper=None) -> np.ndarray:
    """Covariance ``(-H)^-1`` of a log-density ``fun`` (vectorized over rows) at ``point``.

    The Hessian by central differences with steps ``rel_step * max(|point|, 1e-2)``;
    all ``2 d^2 + 1`` evaluations in one batch.
    """
    x = np.asarray(point, dtype=float)
    d = x.size
    h = rel_step * np.maximum(np.abs(x), 1e-2)
    rows = [x]
    for i in range(d):
        for j in range(i, d):
            for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                y = x.copy()
                y[i] += si * h[i]
                y[j] += sj * h[j]
                rows.append(y)
    vals = np.asarray(fun(np.array(rows)), dtype=float)
    H = np.empty((d, d))
    k = 1
    for i in range(d):
        for j in range(i, d):
            f_pp, f_pm, f_mp, f_mm = vals[k : k + 4]
            k += 4
            H[i, j] = H[j, i] = (f_pp - f_pm - f_mp + f_mm) / (4 * h[i] * h[j])
    return np.linalg.inv(-H)

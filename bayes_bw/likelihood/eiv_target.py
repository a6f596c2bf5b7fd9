"""The errors-in-variables likelihood as the target of the posterior sampler.

:class:`EIVPosterior` puts :class:`~bayes_bw.likelihood.eiv.EIVLikelihood` (the
cubature Kalman filter with a latent input) behind the
:class:`~bayes_bw.likelihood.Likelihood` interface that
:func:`bayes_bw.sampler.sample`, the HDF5 backend, the run directory and the
report use. It shares with the conditional likelihood of the same record

* the prior (in the record's units, :class:`~bayes_bw.likelihood.Prior`) and
  the variance floor ``sigma0`` of z;
* the input model built from the measured x
  (:func:`~bayes_bw.input_model.input_model`): it gives the two-stage start,
  the ``x_model`` stored with the run and the report's plots; the filter
  itself takes from it only its initial state and the local frequency of the
  resonator prior.

What differs: the log-likelihood and its pointwise terms are the filter's
(one-step-ahead predictive densities of ``(x~_k, z~_k)``, summing to the
marginal likelihood -- prequential terms, not leave-one-out ones);
:meth:`simulate` and :meth:`predictive` are the model's z along the input
model (for plots; the check of the x- and z-predictions is
:meth:`innovation_stats`). The fingerprint holds the filter's settings (``q``
and how it was set, both floors, the rules), so a stored chain is resumed only
by the same filter.
"""

from __future__ import annotations

import math

import numpy as np

from .base import Likelihood
from .conditional import LogPosterior
from .eiv import EIVLikelihood
from .noise import SIGMA0_NOISE_REL, Eq15Noise

__all__ = ["EIVPosterior", "INNOVATION_BAND"]

#: Half-width of the central 90 % interval of a standard normal: the one-step-ahead predictive band
#: of a normalised innovation.
INNOVATION_BAND = 1.6448536269514722


class EIVPosterior(Likelihood):
    """The errors-in-variables log-posterior of one record (``name = "eiv"``).

    Parameters
    ----------
    conditional : LogPosterior
        The conditional log-posterior of the same record (Eq. 15 noise, no
        warm-up): its prior, floor, input model and z are shared.
    filt : EIVLikelihood
        The filter, built with ``conditional.prior``.

    Use :meth:`build` to make both from a conditional log-posterior.
    """

    name = "eiv"
    VARIANCE = Eq15Noise.VARIANCE

    def __init__(self, conditional: LogPosterior, filt: EIVLikelihood):
        if not isinstance(conditional, LogPosterior) or not isinstance(filt, EIVLikelihood):
            raise TypeError("EIVPosterior needs a LogPosterior and an EIVLikelihood")
        if filt.prior is not conditional.prior:
            raise ValueError("the filter must be built with the conditional log-posterior's prior")
        self.conditional = conditional.with_sigma0(filt.sigma0)
        self.filter = filt
        self.model = conditional.model
        self.prior = conditional.prior
        self.z = conditional.z
        self.excitation = conditional.excitation
        self.noise = self.conditional.noise
        self.z0 = conditional.z0
        self.warmup = 0.0
        self.first = 0

    @classmethod
    def build(cls, conditional: LogPosterior, data, *, start, eps_ref: float | None = None, q="ml",
              q_info: dict | None = None, sigma0_x: float | None = None) -> EIVPosterior:
        """The filter of ``data`` with ``conditional``'s prior and floor.

        ``start`` (an estimate result, a point or a mapping) is where ``q`` is
        fitted (``q="ml"``) unless ``q`` is given (with the ``q_info`` of the run
        that fitted it, when resuming). ``sigma0_x`` defaults to the floor of
        the conditional likelihood's rule, ``0.06 eps_ref rms(x)``.
        """
        if conditional.noise.name != "eq15" or conditional.first:
            raise ValueError("the errors-in-variables likelihood needs the Eq. 15 noise model and no warm-up")
        if sigma0_x is None and eps_ref is not None and eps_ref > 0:
            sigma0_x = SIGMA0_NOISE_REL * float(eps_ref) * math.sqrt(float(np.mean(np.square(data.x))))
        chosen = (q_info or {}).get("prior_choice") or {}  # resuming: the input prior the run chose
        kind = {"input_prior": chosen["input_prior"]} if "input_prior" in chosen else {}
        if chosen.get("frequency") in ("phase", "window", "amfm", "sweep"):
            kind["frequency"] = chosen["frequency"]
        if q != "ml" and chosen.get("forcing") in ("lowpass", "lowpass2"):  # the corner the run fitted with q
            kind["corner"] = chosen.get("corner")
            kind["forcing"] = chosen["forcing"]
        filt = EIVLikelihood(data, conditional.model, prior=conditional.prior, start=start,
                             sigma0=conditional.sigma0, sigma0_x=sigma0_x, z0=conditional.z0, q=q, **kind)
        if q_info is not None:
            filt.q_info = dict(q_info)
        return cls(conditional, filt)

    def with_sigma0(self, sigma0: float) -> EIVPosterior:
        """The same filter (same q) with another floor of z."""
        cond = self.conditional.with_sigma0(sigma0)
        f = self.filter
        return EIVPosterior.build(cond, f.data, start=f.start, q=f.q, q_info=f.q_info, sigma0_x=f.sigma0_x)

    # -- shared with the conditional likelihood -------------------------------
    @property
    def sigma0(self) -> float:
        return float(self.filter.sigma0)

    @property
    def data_scale(self):
        return self.conditional.data_scale

    def split(self, coords):
        return self.conditional.split(coords)

    def variance(self, zsim, pars):
        return self.conditional.variance(zsim, pars)

    def simulate(self, coords) -> np.ndarray:
        """The model's z along the input model built from the measured x (for plots), shape (W, N)."""
        return self.conditional.simulate(coords)

    def predictive(self, coords, rng: np.random.Generator) -> np.ndarray:
        """Draws of z~ around :meth:`simulate` with the Eq. 15 noise, shape (W, N)."""
        return self.conditional.predictive(coords, rng)

    # -- the filter -----------------------------------------------------------
    def log_likelihood(self, coords) -> np.ndarray:
        return self.filter.log_likelihood(coords)

    def _add_log_likelihood(self, lp, coords) -> np.ndarray:
        return lp + self.filter.log_likelihood(coords)

    def pointwise(self, coords, dtype=float) -> np.ndarray:
        """One-step-ahead log predictive density of every sample, shape (W, N) (they sum to the total)."""
        return self.filter.pointwise(coords).astype(dtype, copy=False)

    def log_likelihood_pointwise(self, coords, dtype=float) -> np.ndarray:
        return self.pointwise(coords, dtype=dtype)

    def innovation_stats(self, point) -> dict:
        """The x- and z-predictions checked at ``point``: normalised one-step-ahead innovations.

        Under the model each ``r_k = innovation_k / sqrt(predicted variance_k)``
        is standard normal and they are independent (Särkkä 2013, Ch. 6), so
        the fraction with ``|r_k| <= 1.645`` is about 0.9 (sd ``sqrt(0.09 / N)``)
        and the mean square about 1 (sd ``sqrt(2 / N)``). Returns
        ``{"x": {...}, "z": {...}}`` with ``coverage``, ``mean_square``, ``n``
        and the ``band`` (1.645).
        """
        inn = self.filter.innovations(np.asarray(point, dtype=float)[None, :])
        out = {}
        for key in ("x", "z"):
            with np.errstate(divide="ignore", invalid="ignore"):
                r = inn[key] / np.sqrt(inn[f"var_{key}"])
            r = r[np.isfinite(r)]
            out[key] = {"coverage": float(np.mean(np.abs(r) <= INNOVATION_BAND)) if r.size else float("nan"),
                        "mean_square": float(np.mean(r**2)) if r.size else float("nan"), "n": int(r.size),
                        "band": INNOVATION_BAND}
        return out

    # -- what it is -----------------------------------------------------------
    def describe(self) -> dict:
        """The filter's description, with ``noise`` the noise model's name as for the conditional likelihood."""
        d = self.filter.describe()
        return {
            **d,
            "name": self.name,
            "noise": "eq15",
            "noise_formula": d["noise"],
            "variance": self.VARIANCE,
            "eps": "sampled" if self.prior.eps_fixed is None else float(self.prior.eps_fixed),
            "input": "latent: the true input path is a state of the filter, informed by x~ and z~",
            "input_model": str(self.excitation.info.get("method", self.excitation.kind)),
            "pointwise": "one-step-ahead log predictive densities of (x~_k, z~_k) (prequential, not leave-one-out)",
        }

    def fingerprint(self) -> dict:
        """The conditional likelihood's fingerprint with the filter's settings (resume checks)."""
        fp = self.conditional.fingerprint()
        f = self.filter
        fp.update({"likelihood": self.name, "sigma0": float(f.sigma0), "sigma0_x": float(f.sigma0_x),
                   "q": float(f.q), "q_info": f.q_info, "filter_sha256": f.fingerprint()})
        return fp

    def __repr__(self) -> str:
        return f"EIVPosterior({self.filter!r}, {self.prior!r})"

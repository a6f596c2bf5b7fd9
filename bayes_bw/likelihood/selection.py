"""Which likelihood a record gets: conditional on the input model, or errors-in-variables.

:func:`choose_likelihood` resolves ``likelihood=`` of :func:`bayes_bw.sampler.sample`
(``--likelihood`` of ``bayes-bw sample`` and ``fit``):

* ``"conditional"`` (:class:`~bayes_bw.likelihood.LogPosterior`): always possible;
* ``"eiv"`` (:class:`~bayes_bw.likelihood.eiv_target.EIVPosterior`): only for
  what the filter implements -- the present and Bouc--Wen models, the Eq. 15
  noise model, no warm-up, no input model given by the caller; anything else
  is a ``ValueError`` naming the argument;
* ``"auto"`` (default): the conditional likelihood when the input is known
  well enough that its error does not reach the posterior, the
  errors-in-variables likelihood otherwise. The input counts as known when
  (in this order) the caller gives the input model (``excitation=``); the
  record has a measured ``xdot`` column; its sidecar's provenance says x is
  noise-free (``noise_on`` ``"z"`` or ``"none"``, as :func:`bayes_bw.synthetic`
  writes); the record is periodic (the Fourier input model averages the
  noise on x over the cycles: on the canonical 3 Hz record at 5 % it changes
  the simulated z by at most 0.5 % of rms z, against 5 % output noise); or
  the Eq. 15 level of the noise on x, from its fourth differences
  (:func:`~bayes_bw.input_model.relative_input_noise`), is below
  :data:`~bayes_bw.input_model.INPUT_NOISE_FLOOR` (0.005). A non-periodic
  record with noise on x gets the errors-in-variables likelihood, unless the
  filter does not support the settings: then the conditional one, with the
  reason recorded.

The choice and its reason are stored with the run (attribute ``likelihood_choice``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..input_model import INPUT_NOISE_FLOOR, relative_input_noise
from ..models import _kernels, get_model

__all__ = ["LIKELIHOOD_CHOICES", "LikelihoodChoice", "choose_likelihood", "check_likelihood", "eiv_unsupported"]

#: Accepted values of ``likelihood=`` / ``--likelihood``.
LIKELIHOOD_CHOICES = ("auto", "conditional", "eiv")


@dataclass(frozen=True)
class LikelihoodChoice:
    """The likelihood a run uses: ``name`` (``"conditional"`` or ``"eiv"``), what was ``requested``, and why."""

    name: str
    requested: str
    reason: str

    def to_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        """One line for the command line and the report."""
        how = "chosen automatically" if self.requested == "auto" else "requested"
        return f"{self.name} ({how}: {self.reason})"


def check_likelihood(likelihood) -> str:
    """``likelihood`` checked against :data:`LIKELIHOOD_CHOICES` (the error names the argument)."""
    if not isinstance(likelihood, str) or likelihood not in LIKELIHOOD_CHOICES:
        raise ValueError(f"likelihood must be one of {', '.join(map(repr, LIKELIHOOD_CHOICES))}, got {likelihood!r}")
    return likelihood


def eiv_unsupported(model, *, noise="eq15", warmup: float = 0.0, excitation_given: bool = False) -> str | None:
    """Why the errors-in-variables filter cannot run these settings (naming the argument), or None."""
    model = get_model(model)
    if model.code == _kernels.COUPLED:
        return (f"model={model.name!r} (Eq. 5) is not supported by the errors-in-variables filter "
                "(it implements 'present' and 'bw')")
    name = noise if isinstance(noise, str) else getattr(noise, "name", type(noise).__name__)
    if name != "eq15":
        return f"noise={name!r}: the errors-in-variables filter implements the Eq. 15 noise model only"
    if warmup:
        return f"warmup={warmup!r}: the errors-in-variables filter starts at the first sample (no warm-up)"
    if excitation_given:
        return ("excitation= is given: the likelihood then conditions on that input, while the "
                "errors-in-variables likelihood treats the true input as unknown")
    return None


def _input_known(data, excitation, excitation_given: bool) -> str | None:
    """Why the input counts as known exactly (or well enough), or None."""
    if excitation_given:
        return "the input model is given (excitation=)"
    if data.xdot is not None:
        return "the record has a measured xdot column: the velocity is known"
    noise_on = data.provenance.get("noise_on") if isinstance(data.provenance, dict) else None
    if noise_on in ("z", "none"):
        return f"the record's provenance says x is noise-free (noise_on={noise_on!r})"
    method = str(excitation.info.get("method", ""))
    if method == "fourier":
        return "the record is periodic: the Fourier input model averages the noise on x over the cycles"
    eps_x = relative_input_noise(data.x, excitation.x)
    if eps_x < INPUT_NOISE_FLOOR:
        return (f"the noise on x is negligible (Eq. 15 level {eps_x:.3g} from its fourth differences, "
                f"below {INPUT_NOISE_FLOOR:g})")
    return None


def choose_likelihood(requested: str, data, model, excitation, *, noise="eq15", warmup: float = 0.0,
                      excitation_given: bool = False) -> LikelihoodChoice:
    """The likelihood for a record (see the module notes).

    Parameters
    ----------
    requested : {"auto", "conditional", "eiv"}
    data : Dataset
    model : str or HysteresisModel
    excitation : Excitation
        The input model the conditional likelihood would use (its ``info["method"]`` tells a periodic record).
    noise, warmup
        As given to :func:`bayes_bw.sampler.sample`.
    excitation_given : bool
        The caller gave the input model.

    Raises
    ------
    ValueError
        ``requested="eiv"`` with settings the filter does not support (the message names the argument).
    """
    requested = check_likelihood(requested)
    why_not = eiv_unsupported(model, noise=noise, warmup=warmup, excitation_given=excitation_given)
    if requested == "conditional":
        return LikelihoodChoice("conditional", requested, "likelihood='conditional'")
    if requested == "eiv":
        if why_not:
            raise ValueError(f"likelihood='eiv' cannot be used: {why_not}; use likelihood='conditional'")
        return LikelihoodChoice("eiv", requested, "likelihood='eiv'")
    known = _input_known(data, excitation, excitation_given)
    if known:
        return LikelihoodChoice("conditional", requested, known)
    eps_x = relative_input_noise(data.x, excitation.x)
    method = str(excitation.info.get("method", excitation.kind))
    if why_not:
        return LikelihoodChoice("conditional", requested,
                                f"non-periodic record with noise on x ({eps_x:.3g}), but {why_not}; the "
                                "posterior can be biased by the input model's error")
    return LikelihoodChoice("eiv", requested,
                            f"non-periodic record ({method} input model) with noise on x of Eq. 15 level "
                            f"{eps_x:.3g} (fourth differences)")

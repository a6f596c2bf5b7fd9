"""Warning and error classes of bayes_bw, in one place."""

__all__ = ["BayesBWWarning", "ConvergenceWarning", "PriorBoundWarning", "InputNoiseWarning", "DataFileError"]


class BayesBWWarning(UserWarning):
    """Base class of the warnings bayes_bw issues."""


class ConvergenceWarning(BayesBWWarning):
    """An optimiser or a chain did not converge (fit failed, chain shorter than 50 tau, R-hat high)."""


class PriorBoundWarning(BayesBWWarning):
    """The posterior piles up against a prior bound."""


class InputNoiseWarning(BayesBWWarning):
    """The input-noise treatment may not be adequate for these data."""


class DataFileError(ValueError):
    """A data file or its JSON sidecar cannot be read; the message names the file, and the line or key."""

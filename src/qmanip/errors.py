"""Errors and warnings raised by qmanip."""

__all__ = ["ProblemError", "PublishedError", "ApproximateBoundsWarning", "TerminalValuesWarning", "StoreError"]


class ProblemError(ValueError):
    """Invalid reward-adaptation problem: the message names the field and the first bad index."""


class PublishedError(ProblemError):
    """A folder is not a clone of the authors' repository, or lacks or garbles a file the stored runs
    need (the message names its path)."""


class ApproximateBoundsWarning(UserWarning):
    """Bounds come from an approximate initialisation (nonlinear combination): not proven sound."""


class TerminalValuesWarning(UserWarning):
    """User-supplied Q-variants held values other than 0 at terminal states, where every value is 0 by
    definition; they were read as 0 (the message names the first such row)."""


class StoreError(RuntimeError):
    """A file in a result store is not a qmanip result (the message names it)."""

"""The errors RAVEN raises for expected user mistakes and damaged inputs.

Every one of them is a :class:`UserError` (a ``ValueError``): the command-line scripts print its
message on one line, without a traceback (``--debug`` shows one, see :mod:`raven.cli`). A message
names the file, field or argument, what was expected, and what to do.
"""

from __future__ import annotations

__all__ = ["UserError", "DatasetError", "RunMismatchError", "NonFiniteLossError", "WorkerError"]


class UserError(ValueError):
    """A mistake in the command, the config or the inputs, with a message that says how to fix it."""


class DatasetError(UserError):
    """A dataset or one of its episode files is missing, damaged or holds bad values.

    Attributes:
        path: the file (or directory) at fault, when known.
    """

    def __init__(self, message: str, path: object = None) -> None:
        super().__init__(message)
        self.path = path


class RunMismatchError(UserError):
    """A run directory was made with another dataset or config than the one given now."""


class NonFiniteLossError(UserError):
    """Training produced a non-finite loss; the message names the step and the batch's episodes."""


class WorkerError(RuntimeError):
    """A worker process failed; ``detail`` holds its traceback (shown with ``--debug``)."""

    def __init__(self, message: str, detail: str = "") -> None:
        super().__init__(message)
        self.detail = detail


class WorkerUserError(WorkerError, UserError):
    """A worker process stopped on an expected user error (printed on one line by the scripts)."""

"""Run a command-line script's ``main`` so that expected user errors print one line, not a traceback.

Usage (at the bottom of every script under ``examples/raven/``)::

    if __name__ == "__main__":
        run_main(main)

``run_main`` removes ``--debug`` from ``sys.argv``; without it a :class:`raven.errors.UserError`
(and the other ``ValueError``/``OSError`` family of bad-input errors) is printed as
``error: <message>`` on stderr and the script exits with status 2. With ``--debug`` the exception
propagates with its traceback (and a worker's traceback is printed too).
"""

from __future__ import annotations

import sys
from typing import Any, Callable

from raven.errors import WorkerError

__all__ = ["EXPECTED_ERRORS", "run_main"]

#: Exceptions that mean "bad input or command" rather than a bug: printed on one line.
EXPECTED_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError,
                                                    IsADirectoryError, PermissionError)


def run_main(main: Callable[..., Any], argv: list[str] | None = None) -> Any:
    """Call ``main(argv)`` (``argv`` defaults to ``sys.argv[1:]`` without ``--debug``) with one-line errors.

    Returns what ``main`` returns; exits with status 2 on an expected error, 130 on Ctrl-C.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    try:
        return main(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except EXPECTED_ERRORS as exc:
        if debug:
            if isinstance(exc, WorkerError) and exc.detail:
                print(exc.detail, file=sys.stderr)
            raise
        print(f"error: {exc} (run with --debug for a traceback)", file=sys.stderr)
        sys.exit(2)

"""The harness's errors: one base class, a subclass per kind, and the exit status of each.

The command line maps an error to its exit status in one place (:func:`exit_status`); code
raises the subclass that says what went wrong, with a message naming the file, key, value and
allowed range.
"""

from __future__ import annotations

#: Exit statuses of ``sbw-fusion``: done; a run stopped early (rows so far written, flagged
#: incomplete); bad input (nothing run, nothing written); interrupted (Ctrl-C); terminated
#: (SIGTERM). The last two are the shell's 128 + the signal.
EXIT_OK, EXIT_INCOMPLETE, EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143
#: An internal error (an exception that is none of the project's own: a bug, not bad input)
#: ends the command as a failed run does: it did not do its work.
EXIT_INTERNAL_ERROR = EXIT_INCOMPLETE


class HarnessError(Exception):
    """Base class of every error the harness reports to its user."""

    exit_status = EXIT_BAD_INPUT


class InputError(HarnessError, ValueError):
    """Bad input found before any work: a system, scenario, sweep, parameter, archive or output
    path. Nothing has been run or written."""


class RunError(HarnessError):
    """A run that started and could not complete."""

    exit_status = EXIT_INCOMPLETE


def exit_status(exc: BaseException) -> int | None:
    """The exit status for ``exc``, or None if it is not one of the harness's errors."""
    if isinstance(exc, HarnessError):
        return exc.exit_status
    if isinstance(exc, KeyboardInterrupt):  # SIGTERM too (interrupts.Interrupted says which)
        return getattr(exc, "exit_status", EXIT_INTERRUPTED)
    return None

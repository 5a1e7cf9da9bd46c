"""Ctrl-C (SIGINT) and SIGTERM while FMUs run in this process: acted on between FMU calls only.

Python runs a signal handler in the main thread at the next bytecode, wherever that is. While a
pythonfmu FMU is hosted in the process, that may be the FMU's own Python code, called by
pythonfmu's C++ wrapper (the constructor during fmi2Instantiate, ``do_step``, a getter): the
handler's ``KeyboardInterrupt`` is then raised inside the FMU. The wrapper reports it as a failed
call ("Failed to instantiate model", "Fatal py exception encountered: [doStep] ...
KeyboardInterrupt()": the run stopped early, exit 1), and its exception handler drops a reference
each to the slave, its class and its log queue that it does not own (fmu_src/runtime/pythonfmu_070.py);
the slave's base class gives them back before its own exceptions, but an interrupt raised
between two of its bytecodes is not one of those. A later garbage collection then frees them
while in use: a segfault (seen at 0.35-0.65 s after start, while the FMUs start and step).

So the handlers here never raise while FMU calls can be under way (inside :func:`deferred`): they
remember the signal, and the code between FMU calls (:func:`check`: between two instantiations,
between two chunks of steps) raises :class:`Interrupted` there, a ``KeyboardInterrupt``, so the
run stops as for Ctrl-C anywhere else: the instances are freed, nothing is written as a result,
the lock is released. The same deferral keeps a result's renames together (a CSV and its
metadata, a result folder swapped in).

- :func:`handling` (the command line): SIGINT and SIGTERM raise :class:`Interrupted` (exit status
  130 and 143, ``128 + signal``) outside :func:`deferred` and are remembered inside it; once the
  process is stopping, a repeated signal is remembered and does not cut its clean-up short; the
  third signal ends the process at once, by the signal's default action (for an FMU call that
  never returns; a lock held by a dead process blocks nothing).
- :func:`deferred` without :func:`handling` (the engine used as a library): if SIGINT has Python's
  default handler, it is deferred the same way for the duration; SIGTERM is left as it is.

A signal that arrives before the command line has installed its handlers (the first few tens
of milliseconds, while Python starts) is Python's: the process ends by that signal (a shell
reports 130 or 143 all the same) or, while Python imports its ``site`` module, with Python's own
"init_import_site" error (exit 1); either way having written nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator

from .errors import EXIT_INTERRUPTED, EXIT_TERMINATED

#: the signals handled, and the exit status of a command each one stops (128 + the signal)
SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_STATUS = {signal.SIGINT: EXIT_INTERRUPTED, signal.SIGTERM: EXIT_TERMINATED}
NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}
#: the number of signals after which the process ends at once, by the signal's default action
FORCE_AFTER = 3


class Interrupted(KeyboardInterrupt):
    """A SIGINT or SIGTERM stopped the command (``signum``; ``exit_status`` 130 or 143)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"interrupted ({NAMES.get(signum, signal.Signals(signum).name)})")
        self.signum = signum
        self.exit_status = EXIT_STATUS.get(signum, 128 + signum)


class _State:
    """Counters only, never a value read and then cleared: a handler runs between any two
    bytecodes, also those of :func:`check`, and a signal must not fall between them."""

    depth = 0  # nesting of deferred()
    first: int | None = None  # the first signal the process got (its exit status)
    count = 0  # signals received
    acted = 0  # count when the last Interrupted was raised (count > acted: one is pending)
    handling = False  # handling() is in force (the command line)
    stopping = False  # the command line raised an Interrupted: the process is on its way out


_state = _State()


def _handler(signum: int, frame) -> None:
    _state.count += 1
    if _state.first is None:
        _state.first = signum
    if _state.handling and _state.count >= FORCE_AFTER:
        sys.stderr.write(f"sbw-fusion: {NAMES.get(signum, signum)} again: stopping at once\n")
        sys.stderr.flush()
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    if _state.depth == 0:
        _raise(signum, acted=False)


def _raise(signum: int, acted: bool = True) -> None:
    """Raise the :class:`Interrupted` of the signals received so far (none again while the
    command line is stopping: its clean-up runs to the end). ``acted``: the signals count as
    acted on; not so for the handler's own raise, which the interpreter may swallow (below)."""
    stopping = _state.stopping
    if acted:
        _state.acted = _state.count
    if stopping:
        return
    _state.stopping = _state.handling
    raise Interrupted(signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def received() -> int | None:
    """The first SIGINT or SIGTERM this process got while the handlers were installed, or None."""
    return _state.first


def check() -> None:
    """Raise :class:`Interrupted` for a signal that came inside :func:`deferred` (call it where no
    FMU call is under way). Off the main thread it does nothing: signals are the main thread's.

    Also for one whose handler raised where the interpreter swallows exceptions: the handler runs
    at whatever bytecode comes next, which may be a weakref callback or a finalizer (importlib's
    module-lock callback during an import: "Exception ignored in ..."; the command then ran to
    its end and exited 0). Such a signal is not counted as acted on; reached here in normal flow
    (no exception being handled: a clean-up in an ``except`` or ``finally`` is not cut short), it
    is raised again."""
    if not _main_thread() or _state.count <= _state.acted:
        return
    if _state.stopping and sys.exc_info()[0] is None:
        _state.stopping = False  # the handler's raise did not propagate: the process is not stopping
    _raise(_state.first or signal.SIGINT)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Remember SIGINT and SIGTERM instead of raising them for the duration (FMU calls, renames
    that belong together); raise :class:`Interrupted` at the end for one that came. Off the main
    thread (where Python runs no handler) it does nothing."""
    if not _main_thread():
        yield
        return
    installed = None
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # a library's caller
        installed = signal.signal(signal.SIGINT, _handler)
    _state.depth += 1
    try:
        yield
    except BaseException as exc:
        if _state.depth == 1 and not isinstance(exc, KeyboardInterrupt):
            check_after(exc)  # a signal came: it is what stops the command, whatever failed meanwhile
        raise
    finally:
        _state.depth -= 1
        if installed is not None:
            signal.signal(signal.SIGINT, installed)
    if _state.depth == 0:
        check()


def check_after(exc: BaseException) -> None:
    """:func:`check`, the :class:`Interrupted` chained to ``exc`` (what failed meanwhile)."""
    try:
        check()
    except Interrupted as interrupted:
        raise interrupted from exc


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """The command line's handlers for SIGINT and SIGTERM for the duration (see the module
    docstring). A signal the process ignores (SIG_IGN, e.g. ``nohup``) stays ignored."""
    if not _main_thread():
        yield
        return
    previous = {}
    for signum in SIGNALS:
        if signal.getsignal(signum) not in (signal.SIG_IGN, None):
            previous[signum] = signal.signal(signum, _handler)
    was = _state.handling
    _state.handling = True
    try:
        yield
    finally:
        _state.handling = was
        for signum, handler in previous.items():
            signal.signal(signum, handler)


__all__ = ["EXIT_STATUS", "FORCE_AFTER", "Interrupted", "SIGNALS", "check", "deferred", "handling", "received"]

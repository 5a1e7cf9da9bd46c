"""Ending a process that has loaded pythonfmu FMUs.

pythonfmu 0.7.0's binary cannot be unloaded (``dlclose`` leaves it mapped: it is a C++
library with unique symbols), so its ELF destructor ``finalizePythonInterpreter`` runs at
process exit, after the C++ static destructors have already freed the shared ``PyState``
it resets: a use-after-free that writes into freed heap memory (valgrind: "Invalid read of
size 4 ... in finalizePythonInterpreter ... block of size 128 free'd"). Depending on the
heap layout the process then aborts with "corrupted double-linked list" in a later
``free`` (seen with the plant demo of the first bench). A process that hosted such FMUs
therefore leaves through :func:`exit_now`, which flushes Python's streams and skips the
C exit handlers. Everything it writes is already closed (result files are written to a
temporary name and renamed).

The bench's own FMUs no longer need it: their shim (``fmu_src/runtime/shim/fmi2_shim.c``) releases
pythonfmu's state from an exit handler while it is alive, and a process that hosted them exits
normally (``tests/test_fmu_shim.py`` checks it; the test session itself exits normally). The
commands keep leaving through :func:`exit_now` as a guard for an FMU built with pythonfmu's own
binary, which has no shim.
"""

from __future__ import annotations

import os
import sys
from typing import NoReturn


def exit_now(code: int) -> NoReturn:
    """Run Python's exit handlers (``atexit``: e.g. removing extracted FMUs), flush stdout and
    stderr and end the process with ``code``, skipping the C exit handlers."""
    import atexit

    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run_then_exit(main, *, usage_status: int = 1, crash_status: int = 1) -> NoReturn:
    """Run ``main()`` (returns an exit status) and leave through :func:`exit_now`: a
    ``SystemExit`` (argparse) keeps its code, or ``usage_status`` if it has none that is an int;
    a ``KeyboardInterrupt`` ends with 130 (its ``exit_status``: 143 for SIGTERM); any other
    exception is printed and ends with ``crash_status``."""
    try:
        status = main()
    except SystemExit as exc:  # argparse: --help, bad arguments
        status = exc.code if isinstance(exc.code, int) else usage_status
    except KeyboardInterrupt as exc:  # a signal after main() returned: 130 (143 for SIGTERM)
        status = getattr(exc, "exit_status", 130)
    except BaseException:  # noqa: BLE001 - report, then still leave through exit_now
        import traceback

        traceback.print_exc()
        status = crash_status
    exit_now(status)

"""One error base class for the harness, its exit statuses mapped in one place."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import signal

import sim_harness
from sim_harness.cosim.errors import EXIT_BAD_INPUT, EXIT_INCOMPLETE, HarnessError, InputError, RunError, exit_status
from sim_harness.cosim.interrupts import Interrupted


def public_exceptions() -> dict[str, type]:
    found = {}
    for info in pkgutil.walk_packages(sim_harness.__path__, "sim_harness."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == info.name
                    and not name.startswith("_")):
                found[f"{info.name}.{name}"] = obj
    return found


def test_every_public_error_of_the_harness_is_a_harness_error() -> None:
    errors = public_exceptions()
    assert len(errors) >= 8, errors  # the engine's and the studies' (SystemDefinitionError, ScenarioError, ...)
    # a signal is no error: interrupts.Interrupted is a KeyboardInterrupt, so that every
    # `except Exception` lets it through and every `except KeyboardInterrupt` catches it
    assert [n for n, cls in errors.items() if not issubclass(cls, (HarnessError, KeyboardInterrupt))] == []
    assert [n for n, cls in errors.items() if issubclass(cls, KeyboardInterrupt)] == \
        ["sim_harness.cosim.interrupts.Interrupted"]


def test_exit_statuses() -> None:
    assert exit_status(InputError("x")) == EXIT_BAD_INPUT == 2
    assert exit_status(RunError("x")) == EXIT_INCOMPLETE == 1
    assert exit_status(KeyboardInterrupt()) == 130
    assert exit_status(Interrupted(signal.SIGINT)) == 130 and exit_status(Interrupted(signal.SIGTERM)) == 143
    assert exit_status(RuntimeError("a bug")) is None  # not ours: a bug, its traceback, exit 1 (internal error)
    assert isinstance(InputError("x"), ValueError)  # callers that catch ValueError still do

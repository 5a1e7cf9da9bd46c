"""Workarounds for pythonfmu 0.7.0's C++ wrapper (``libpythonfmu-export``), all in one module.

Delete this module, and its few call sites, when pythonfmu fixes them. Found by experiment and
by reading the wrapper's source (``PySlaveInstance.cpp`` of that release):

- **References dropped on exceptions.** ``handle_py_exception`` drops one reference each to the
  instance, its class and its log queue, which it does not own; after a couple of failed calls
  they are freed while in use and the host dies. The project's C shim holds a reference to each
  and gives them back after every failed call, whatever raised (``fmu_src/runtime/fast_path.py`` links
  the slave to it); without the shim (a host that loads pythonfmu's binary itself)
  :func:`balance_exception_references` gives them back before the base class raises.
- **Every Python exception is fmi2Fatal**, never fmi2Error (the project's C shim turns it into
  fmi2Error for a live instance); ``do_step`` returning False becomes fmi2Discard. The log queue
  is fetched once per instance (never rebind ``log_queue``) and flushed before an exception is
  reported.
- **``fmi2Reset`` constructs a new Python instance** instead of calling ``reset``.
- **The loader leaks on every fmi2Instantiate** (``findClass``): it executes the FMU's entry
  module again in a fresh namespace, and for every class in that namespace leaks the list of
  its MRO and the ``repr`` of each MRO entry (and its UTF-8 copy); it also drops a borrowed
  reference to the entry module's ``__dict__``. With a model class defined in the entry module
  that is a new class object per instance, about 10 KB, which is also what kept the module's
  dict alive. So the FMU's entry module is a stub (:func:`entry_module_source`): in the
  loader's namespace it binds one tiny, long-lived :class:`_LoaderMarker` whose MRO the loader
  sees as two entries with cached one-line reprs, it gives the module dict its reference back,
  and the model class lives in a module of its own; the MRO list the loader leaks for the
  marker is freed by :func:`release_loader_leaks`. What is left is one 53-byte bytes object
  per instantiation (the UTF-8 copy of the marker's second repr), which no Python code can
  reach: about 50 KB per 1000 instantiations, against 10 MB before.
- **``sys.path`` grows by one entry per instance** (the resources folder, inserted again on
  every instantiation, with a leaked reference): :func:`dedupe_sys_path`.
"""

from __future__ import annotations

import ctypes
import importlib
import sys
from typing import Any

import pythonfmu

#: pythonfmu versions these workarounds are for.
VERSIONS = frozenset({"0.7.0"})
ACTIVE = pythonfmu.__version__ in VERSIONS

#: The entry-module name the loader binds the marker to: one character, so that the UTF-8
#: copy of it the loader leaks is CPython's cached one-byte string.
ENTRY_NAME = "M"


def _incref(obj: Any) -> None:
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def _decref(obj: Any) -> None:
    ctypes.pythonapi.Py_DecRef(ctypes.py_object(obj))


def balance_exception_references(slave: Any) -> None:
    """Give the wrapper the references its exception handler is about to drop (call only from a
    method the wrapper called, just before raising). Behind the project's shim, which holds the
    slave's references and gives them back itself after every failed call, this does nothing."""
    if ACTIVE and slave._sbw_wrapped and not slave.__dict__.get("_sbw_shim_holds"):
        for obj in (slave, type(slave), slave.log_queue):
            _incref(obj)


def dedupe_sys_path(resources: str | None) -> None:
    """Remove the duplicate ``resources`` entries the wrapper inserted into ``sys.path`` (one per
    instantiation), and free the strings it leaked with them."""
    if not resources or sys.path.count(resources) < 2:
        return
    first = sys.path.index(resources)
    extra = [p for p in sys.path[first + 1:] if p == resources]
    sys.path[first + 1:] = [p for p in sys.path[first + 1:] if p != resources]
    if not ACTIVE:
        return
    for entry in extra:
        # held by `extra`, this loop's name and getrefcount's argument, and the leaked reference
        if sys.getrefcount(entry) == 4:
            _decref(entry)
    del entry


class _Repr:
    """An object whose repr is one fixed string (returned, not built: no allocation)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


#: What the loader sees as the marker's MRO: the loader requires an entry whose repr matches
#: ``<class '....Fmi2Slave'`` after the first. The first repr has one character (a cached bytes
#: object); the second is the shortest the loader accepts.
_FAKE_MRO = (_Repr("M"), _Repr("<class 'a.Fmi2Slave'"))


class _LoaderMeta(type):
    """Metaclass of the loader's marker: its ``__mro__`` attribute (what the loader reads; the
    interpreter's own method resolution is untouched) and repr are fixed objects."""

    @property
    def __mro__(cls) -> tuple:  # type: ignore[override]
        return _FAKE_MRO

    def __repr__(cls) -> str:
        return "M"


class _LoaderMarker(metaclass=_LoaderMeta):
    """Bound in the loader's namespace instead of the model class (never instantiated)."""


def release_loader_leaks() -> None:
    """Free the MRO list the loader has just leaked for the marker (call first thing in the
    constructor, which the loader calls next: the list is still among the youngest objects)."""
    if not ACTIVE:
        return
    import gc

    first, second = _FAKE_MRO
    for obj in gc.get_objects(generation=0):
        # referenced by the loop name and getrefcount's argument, the objects list, and the leak
        if (type(obj) is list and len(obj) == 2 and obj[0] is first and obj[1] is second
                and sys.getrefcount(obj) == 4):
            _decref(obj)
    del obj


def entry_point(namespace: dict[str, Any], local: dict[str, Any], module: str, name: str) -> None:
    """The body of an FMU's entry module (see :func:`entry_module_source`).

    Imported as a module (the loader's first import, the builder): binds the model class
    ``module.name`` as :data:`ENTRY_NAME` and ``name``. Executed again by the loader in a fresh
    namespace ``local``: binds the marker there and gives the module dict the reference the
    loader will drop.
    """
    if local is namespace:
        cls = getattr(importlib.import_module(module), name)
        namespace[ENTRY_NAME] = namespace[name] = cls
        return
    if ACTIVE:
        _incref(namespace)
    local[ENTRY_NAME] = _LoaderMarker


def entry_module_source(model: str, module: str, name: str, bundled: tuple[str, ...] = ()) -> str:
    """The source of the entry module of FMU ``model`` whose class is ``module.name``.

    ``bundled``: the top-level packages and modules in its ``resources/``. All pythonfmu FMUs of a
    process share one copy of each module, imported from the first FMU that needed it; a host
    that unpacks each FMU anew and deletes the folder after the run (``fmpy.simulate_fmu``) leaves
    those modules pointing at files that are gone, and the next FMU that imports a submodule or
    reads package data from them fails to instantiate. So the stub first forgets every bundled
    package whose file is gone and that another FMU's extraction held (each FMU records its
    ``resources/`` folder as its own), and this FMU's own copy is imported; the instances of the earlier FMU
    are freed by then (their folder is deleted), and a live one keeps the modules it holds. The
    same FMU extracted anew keeps the copy it imported, which has what it needs: a loop of one
    FMU's runs imports its modules once. Compiled extension modules stay: they cannot be
    unloaded, their code is in memory, and importing this FMU's copy would map one more library
    per extraction.
    """
    return (
        f'"""Entry module of {model}.fmu for pythonfmu\'s loader, written by fmu_src.builder.python_fmus.\n\n'
        f"The model is {module}.{name}; this stub keeps the loader from leaking a class object\n"
        f'per instance (see fmu_src/runtime/pythonfmu_070.py)."""\n\n'
        "def _forget_deleted(names, model):  # (the loader runs this with locals apart from globals)\n"
        "    import sys\n"
        "    from os.path import dirname, exists\n\n"
        "    def resources_of(file):  # the resources/ folder a bundled package or module came from\n"
        "        return dirname(dirname(file)) if file.endswith('__init__.py') else dirname(file)\n\n"
        "    owners = sys.__dict__.setdefault('_sbw_fmu_resources', {})  # resources folder -> model\n"
        "    owners[sys.path[0]] = model  # (the wrapper puts this FMU's resources/ first)\n"
        "    for top in names:  # another FMU's package, its extraction since deleted: import this FMU's\n"
        "        file = getattr(sys.modules.get(top), '__file__', None)\n"
        "        if file is None or exists(file):\n"
        "            continue\n"
        "        if owners.get(resources_of(file)) != model:\n"
        "            for name, sub in list(sys.modules.items()):\n"
        "                if (name == top or name.startswith(top + '.')) and not str(\n"
        "                        getattr(sub, '__file__', '')).endswith(('.so', '.pyd')):\n"
        "                    del sys.modules[name]  # (compiled modules stay: their code is loaded)\n"
        "    held = {resources_of(getattr(sys.modules.get(top), '__file__', None) or '') for top in names}\n"
        "    for folder in [f for f in owners if f not in held and not exists(f)]:\n"
        "        del owners[folder]  # (one entry per extraction otherwise)\n\n\n"
        f"_forget_deleted({tuple(bundled)!r}, {model!r})\n"
        "del _forget_deleted\n\n"
        "from fmu_src.runtime.pythonfmu_070 import entry_point  # noqa: E402\n\n"
        f"entry_point(globals(), locals(), {module!r}, {name!r})\n"
    )

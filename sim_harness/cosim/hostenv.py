"""The environment a host without Python of its own needs to load the bench's FMUs.

A host such as Simulink on Linux is a C/C++ program that ``dlopen``\\ s the FMU's
``binaries/linux64/<id>.so`` (our C shim, see ``fmu_src/runtime/shim/fmi2_shim.c``). The shim forwards
to pythonfmu's binary, which calls into libpython without linking it, and the FMU's Python
code imports numpy, scipy and filterpy. Such a host therefore needs, in its environment:

``LD_PRELOAD``
    The shared libpython of the Python that built the FMUs and owns their packages (the one
    running this code), so that its symbols are in the process. The shim then initialises that
    interpreter itself and keeps it until the process exits.
``PYTHONHOME``
    ``sys.base_prefix``: where that libpython's standard library is. Without it the embedded
    interpreter looks for ``python3`` on ``PATH`` to find its home, and may pick up another
    installation's standard library (or none).
``PYTHONPATH``
    The site-packages directories of the running environment (the venv), plus the directories
    their ``.pth`` files name, so that numpy, scipy, filterpy and pythonfmu are found.
    ``.pth`` lines that run code (``import ...``, e.g. editable installs) have no equivalent.
``PYTHONNOUSERSITE``
    ``1``: packages in ``~/.local`` must not shadow the environment's.

Everything comes from the running interpreter (``sys``, ``sysconfig``, ``site``), not from
whichever ``python3`` is first on ``PATH``.
"""

from __future__ import annotations

import os
import shlex
import site
import sys
import sysconfig
from collections.abc import Mapping
from pathlib import Path

from .errors import HarnessError

__all__ = ["HostEnvironmentError", "format_environment", "host_environment", "shared_libpython"]

_ET_DYN = 3  # ELF e_type of a shared object


class HostEnvironmentError(HarnessError, RuntimeError):
    """The running Python cannot serve a host without Python (no shared libpython)."""


def _is_shared_object(path: Path) -> bool:
    """Whether ``path`` is an ELF shared object (e_type ET_DYN), read from its header."""
    try:
        with path.open("rb") as file:
            header = file.read(18)
    except OSError:
        return False
    if len(header) < 18 or header[:4] != b"\x7fELF":
        return False
    byteorder = "little" if header[5] == 1 else "big"
    return int.from_bytes(header[16:18], byteorder) == _ET_DYN


def shared_libpython() -> Path:
    """The shared libpython of the running interpreter: ``LIBDIR/LDLIBRARY`` from sysconfig.

    If ``LDLIBRARY`` (the development link, e.g. ``libpython3.11.so``) is missing but the
    runtime library ``LIBDIR/INSTSONAME`` (``libpython3.11.so.1.0``) exists, that is returned.

    Raises
    ------
    HostEnvironmentError
        If this Python has no shared libpython (built without ``--enable-shared``: LDLIBRARY
        is a static ``.a``), or the file is missing or is not an ELF shared object. The
        message names the path.
    """
    libdir = sysconfig.get_config_var("LIBDIR")
    ldlibrary = sysconfig.get_config_var("LDLIBRARY")
    if not libdir or not ldlibrary:
        raise HostEnvironmentError(
            f"{sys.executable}: sysconfig has no LIBDIR/LDLIBRARY, so its libpython cannot be "
            f"found (LIBDIR={libdir!r}, LDLIBRARY={ldlibrary!r})"
        )
    library = Path(libdir) / ldlibrary
    how_to_fix = (f"a host without Python needs a Python built with --enable-shared "
                  f"(with pyenv: PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install "
                  f"{sys.version.split()[0]}), and the FMUs' packages installed for it")
    if ".so" not in library.name:
        raise HostEnvironmentError(
            f"{library} is not a shared library: {sys.executable} was built without "
            f"--enable-shared (Py_ENABLE_SHARED={sysconfig.get_config_var('Py_ENABLE_SHARED')}); "
            f"{how_to_fix}"
        )
    if not library.exists():
        soname = sysconfig.get_config_var("INSTSONAME")
        runtime = Path(libdir) / soname if soname else None
        if runtime is not None and _is_shared_object(runtime):
            return runtime
        raise HostEnvironmentError(f"the shared libpython {library} of {sys.executable} "
                                   f"does not exist; {how_to_fix}")
    if not _is_shared_object(library):
        raise HostEnvironmentError(f"{library} is not an ELF shared library; {how_to_fix}")
    return library


def _site_directories() -> list[str]:
    """The running environment's site-packages directories and the paths their .pth add."""
    directories: list[str] = []

    def add(path: str) -> None:
        if os.path.isdir(path) and path not in directories:
            directories.append(path)

    for sitedir in site.getsitepackages():
        if not os.path.isdir(sitedir):
            continue
        add(sitedir)
        for pth in sorted(Path(sitedir).glob("*.pth")):
            try:
                lines = pth.read_text(encoding="utf-8").splitlines()
            except (OSError, UnicodeDecodeError):
                continue
            for line in lines:  # as site.addpackage does, without the "import" lines
                line = line.rstrip()
                if line and not line.startswith(("#", "import ", "import\t")):
                    add(os.path.abspath(os.path.join(sitedir, line)))
    return directories


def host_environment() -> dict[str, str]:
    """The environment variables a host without Python needs to load the bench's FMUs.

    Returns
    -------
    dict
        ``LD_PRELOAD`` (:func:`shared_libpython`), ``PYTHONHOME`` (``sys.base_prefix``, or
        ``base_prefix:base_exec_prefix`` if they differ), ``PYTHONPATH`` (the running
        environment's site-packages directories, ``os.pathsep``-separated) and
        ``PYTHONNOUSERSITE=1``. Set all of them, and nothing else from another Python, in the
        environment the host is started with.

    Raises
    ------
    HostEnvironmentError
        If the running Python has no shared libpython, or no site-packages directory.
    """
    libpython = shared_libpython()
    home = sys.base_prefix
    if sys.base_exec_prefix != sys.base_prefix:
        home = f"{sys.base_prefix}{os.pathsep}{sys.base_exec_prefix}"
    directories = _site_directories()
    if not directories:
        raise HostEnvironmentError(f"{sys.executable} has no site-packages directory "
                                   f"({site.getsitepackages()})")
    return {
        "LD_PRELOAD": str(libpython),
        "PYTHONHOME": home,
        "PYTHONPATH": os.pathsep.join(directories),
        "PYTHONNOUSERSITE": "1",
    }


_SHELLS = ("sh", "bash", "zsh", "dash", "ksh")


def format_environment(env: Mapping[str, str], shell: str = "sh") -> str:
    """``env`` as POSIX shell ``export NAME=value`` lines (values quoted with shlex.quote).

    The output starts with a comment that says how to use it; it ends with a newline.

    Raises
    ------
    ValueError
        For a shell other than sh, bash, zsh, dash or ksh, or a name that is not a valid
        environment variable name.
    """
    if shell not in _SHELLS:
        raise ValueError(f"unsupported shell {shell!r}: use one of {', '.join(_SHELLS)}")
    lines = [
        "# Environment for loading the sbw-fusion FMUs into a host without Python of its own",
        "# (a C/C++ program that dlopens binaries/linux64/<model>.so, e.g. Simulink on Linux).",
        f"# Written for the Python of {sys.executable} ({sys.version.split()[0]}).",
        "# Source it in the shell that starts the host, e.g.:",
        "#     sbw-fusion host-env > fmu-host-env.sh && . ./fmu-host-env.sh && <start the host>",
        "# LD_PRELOAD loads that Python's libpython into the host; it replaces an LD_PRELOAD",
        "# you already had (join both with a space to keep it).",
    ]
    for name, value in env.items():
        if not name or not (name[0].isalpha() or name[0] == "_") or \
                not all(c.isalnum() or c == "_" for c in name) or not name.isascii():
            raise ValueError(f"not an environment variable name: {name!r}")
        lines.append(f"export {name}={shlex.quote(str(value))}")
    return "\n".join(lines) + "\n"

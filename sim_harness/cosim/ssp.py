"""Read an SSP 1.0 system (``.ssp`` archive or ``.ssd`` file) into a checked :class:`System`.

What is read: the top-level ``System``'s ``Component`` elements (FMUs, in document order, which
is the Gauss-Seidel stepping order), their ``Connectors`` (kind, type, unit), their
``ParameterBindings`` (inline ``ssv:ParameterSet`` values or a ``source`` ``.ssv`` file), the
``Connections`` between component connectors, and the ``DefaultExperiment``.

Everything is checked before any FMU is instantiated, and every problem found is reported at
once in one :class:`SystemDefinitionError`, each line naming the file, the line in it and the
element: the document against the SSP 1.0 schema (the XSDs fmpy ships), FMU files that do not
exist or whose archive entries escape their folder (zip slip), FMU sources outside the system
(:func:`source_problem`: an ``.ssp`` loads FMUs only from inside itself, an ``.ssd`` only from its
folder and below, or from :data:`TRUSTED_FMU_DIRS`), parameter files (``.ssv``) outside the system
(the same rule, the same trusted folders, lifted by the same flag), connectors the FMU does not have
or declares with another causality, type or unit, connections to unknown components or
connectors, from an input or into an output, between different types or units (no unit
conversion is done), an input connected twice, and parameters the FMU does not have or whose
value does not parse as the FMU's type.

Not supported (refused with a message rather than ignored): nested systems, connections to the
system's own connectors, signal dictionaries, parameter mappings, parameter bindings of a type
other than an SSP parameter set or with a source inside the FMU (``sourceBase="component"``), and
transformations on connections.

:mod:`sim_harness.cosim.pack` packs an ``.ssd`` and its files into an ``.ssp``.

The reading is in :mod:`~sim_harness.cosim.ssp_read` (the ``.ssd``'s XML),
:mod:`~sim_harness.cosim.ssp_check` (against the FMUs), :mod:`~sim_harness.cosim.ssp_sources`
(where FMUs and parameter files may come from) and :mod:`~sim_harness.cosim.ssp_model` (what a
system is); this module resolves a path to an ``.ssd`` (an ``.ssp`` is checked and extracted
first) and loads it, and every name stays importable from here.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from .archive import UnsafeArchiveError, check_archive, safe_extract
from .fmus import variable_unit
from .ssp_model import KIND_CAUSALITY, NS, SSV_TYPE, TYPES, ComponentSpec, Connector, System, parameter_values
from .ssp_read import _read_ssd
from .ssp_sources import (
    ALLOW_OUTSIDE_ENV,
    FMU_DIRS_ENV,
    TRUSTED_FMU_DIRS,
    _env_allows_outside,
    source_problem,
    trusted_fmu_dirs,
)
from .system import SystemDefinitionError

# --- reading ------------------------------------------------------------------------------

def load_system(path: str | Path, *, check_fmus: bool = True, allow_outside_sources: bool | None = None) -> System:
    """Read and check an SSP system from an ``.ssp`` archive or an ``.ssd`` file.

    Component sources are resolved relative to the ``.ssd`` file's folder (for an archive: its
    root, where ``SystemStructure.ssd`` is). With ``check_fmus`` (default), every FMU's
    modelDescription is read and the connectors, connections and parameters are checked
    against it.

    FMU sources, and the parameter files of ``ParameterBinding`` sources, must stay inside the
    archive (``.ssp``) or inside the ``.ssd``'s folder and below, or lie in a trusted folder (bare
    ``.ssd`` only: :data:`TRUSTED_FMU_DIRS`, replaced by the environment variable
    ``SBW_FMU_DIRS``): an absolute path, ``..`` above the top or a symlink out is a problem naming
    the component, the source and the line (and the file is not read), unless
    ``allow_outside_sources`` is true (None: true if the environment variable
    ``SBW_ALLOW_OUTSIDE_FMUS`` is ``1``). See :func:`source_problem`.

    Raises
    ------
    SystemDefinitionError
        Listing every problem found, each with file, line and element.
    FileNotFoundError
        If ``path`` does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"system file {path} does not exist")
    if allow_outside_sources is None:
        allow_outside_sources = _env_allows_outside()
    tmpdir = None
    if path.suffix.lower() == ".ssp":
        try:
            check_archive(path)
            tmpdir = tempfile.TemporaryDirectory(prefix="sbw_ssp_")
            safe_extract(path, tmpdir.name)
        except UnsafeArchiveError as exc:
            if tmpdir is not None:
                tmpdir.cleanup()
            raise SystemDefinitionError([str(exc)]) from None
        ssd_file = Path(tmpdir.name) / "SystemStructure.ssd"
        if not ssd_file.is_file():
            tmpdir.cleanup()
            raise SystemDefinitionError([f"{path}: the archive has no SystemStructure.ssd at its root"])
        label = f"{path}!SystemStructure.ssd"
    else:
        ssd_file, label = path, str(path)
    trusted = () if tmpdir is not None else trusted_fmu_dirs()
    try:
        system = _read_ssd(ssd_file, label, check_fmus, None if allow_outside_sources else trusted,
                           archive=tmpdir is not None)
    except BaseException:
        if tmpdir is not None:
            tmpdir.cleanup()
        raise
    system.path = path
    system._tmpdir = tmpdir
    return system


__all__ = [
    "ALLOW_OUTSIDE_ENV", "FMU_DIRS_ENV", "KIND_CAUSALITY", "NS", "SSV_TYPE", "TRUSTED_FMU_DIRS", "TYPES",
    "ComponentSpec", "Connector", "System", "SystemDefinitionError", "UnsafeArchiveError",
    "check_archive", "load_system", "parameter_values", "safe_extract", "source_problem",
    "trusted_fmu_dirs", "variable_unit",
]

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
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from .archive import UnsafeArchiveError, check_archive, safe_extract
from .errors import InputError
from .fmus import read_fmu_description, variable_unit
from .system import Connection, SystemDefinitionError, link_problems

#: environment variable: "1" lets every system load FMUs from anywhere (the command line's
#: ``--allow-outside-fmus`` sets it, so worker processes see it too)
ALLOW_OUTSIDE_ENV = "SBW_ALLOW_OUTSIDE_FMUS"
#: environment variable: folders (``os.pathsep``-separated) a bare ``.ssd`` may also load FMUs from,
#: replacing the default :data:`TRUSTED_FMU_DIRS`
FMU_DIRS_ENV = "SBW_FMU_DIRS"
#: the folder ``sbw-fusion build`` writes this checkout's FMUs to (``systems/*.ssd`` use
#: ``../build/fmus/``): FMUs built from this repository's own sources
TRUSTED_FMU_DIRS = (Path(__file__).resolve().parents[2] / "build" / "fmus",)

NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
#: the MIME type of an SSP parameter set (.ssv), the one kind of parameter binding read
SSV_TYPE = "application/x-ssp-parameter-set"
#: SSP connector kind -> the FMI 2.0 causality it must match
KIND_CAUSALITY = {
    "input": "input",
    "output": "output",
    "parameter": "parameter",
    "calculatedParameter": "calculatedParameter",
}


@dataclass(frozen=True)
class Connector:
    """A component connector: ``kind`` is input/output/parameter/calculatedParameter."""

    name: str
    kind: str
    type: str | None
    unit: str | None
    line: int | None = None


@dataclass(frozen=True)
class ComponentSpec:
    """One FMU component of a system, its connectors and parameter values."""

    name: str
    fmu: Path
    connectors: dict[str, Connector]
    parameters: dict[str, Any]
    line: int | None = None


@dataclass
class System:
    """A checked SSP system: components in stepping order and the connections between them."""

    name: str
    path: Path
    components: list[ComponentSpec]
    connections: list[Connection]
    start_time: float | None = None
    stop_time: float | None = None
    _tmpdir: Any = field(default=None, repr=False)  # keeps an extracted .ssp alive

    def component(self, name: str) -> ComponentSpec:
        for comp in self.components:
            if comp.name == name:
                return comp
        raise KeyError(f"{self.path}: no component '{name}' (have {', '.join(self.names)})")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.components]

    def close(self) -> None:
        """Remove the folder an ``.ssp`` archive was extracted to (no-op for an ``.ssd``)."""
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    def __enter__(self) -> System:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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


def _env_allows_outside() -> bool:
    text = os.environ.get(ALLOW_OUTSIDE_ENV, "").strip()
    if text not in ("", "0", "1"):
        raise InputError(f"environment variable {ALLOW_OUTSIDE_ENV}={text!r}: allowed 1 (allow FMUs from "
                         "outside the system), 0 or unset (do not)")
    return text == "1"


def trusted_fmu_dirs() -> tuple[Path, ...]:
    """Folders a bare ``.ssd`` may load FMUs from besides its own: ``SBW_FMU_DIRS`` if set
    (``os.pathsep``-separated; empty: none), else :data:`TRUSTED_FMU_DIRS`."""
    text = os.environ.get(FMU_DIRS_ENV)
    if text is None:
        return TRUSTED_FMU_DIRS
    return tuple(Path(p).resolve() for p in text.split(os.pathsep) if p.strip())


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def source_problem(source: str, base: Path, trusted: tuple[Path, ...] = (), *, archive: bool = False,
                   what: str = "FMUs") -> str | None:
    """Why the FMU ``source`` (as written in the ``.ssd`` in folder ``base``) must not be loaded,
    as the rest of a sentence (None if it may): it is outside ``base`` (for an archive: outside
    the archive), by an absolute path, a drive letter or URI scheme, ``..`` above ``base``, or a
    symlink resolving out of it; and it is not inside one of the ``trusted`` folders. ``what``
    the message calls the files (a ``ParameterBinding``'s source: "parameter files")."""
    where = "the archive" if archive else f"the folder of the .ssd ({base})"
    target = (base / source).resolve()
    if any(_inside(target, Path(t).resolve()) for t in trusted):
        return None
    parts = PurePosixPath(source.replace("\\", "/")).parts
    reason = None
    if source.startswith(("/", "\\")) or Path(source).is_absolute():
        reason = "an absolute path"
    elif parts and ":" in parts[0]:
        reason = "a drive letter or URI scheme"
    else:
        depth = 0
        for part in parts:
            depth += -1 if part == ".." else (0 if part == "." else 1)
            if depth < 0:
                reason = "'..' above the top"
                break
    if reason is None and not _inside(target, base.resolve()):
        reason = f"it resolves to {target} through a symlink"
    if reason is None:
        return None
    allowed = (f"an .ssp loads {what} only from inside itself" if archive else
               f"an .ssd loads {what} only from its folder and below"
               + (f" or from {', '.join(map(str, trusted))} ({FMU_DIRS_ENV})" if trusted else ""))
    return (f"is outside {where} ({reason}); {allowed}; to load it anyway pass allow_outside_sources=True "
            f"(command line: --allow-outside-fmus)")


def _schema():
    from fmpy.ssp import ssd as fmpy_ssd
    from lxml import etree

    xsd = Path(fmpy_ssd.__file__).parent / "schema" / "SystemStructureDescription.xsd"
    return etree.XMLSchema(file=str(xsd))


def _where(label: str, el) -> str:
    """Where element ``el`` of the file ``label`` is: ``label:line``."""
    return f"{label}:{el.sourceline}"


def _read_ssd(ssd_file: Path, label: str, check_fmus: bool, trusted: tuple[Path, ...] | None, *,
              archive: bool = False) -> System:
    """``trusted``: None lets FMU sources point anywhere; else the folders a bare ``.ssd``'s
    sources may also point into (empty for an archive: ``archive``, extracted to ``ssd_file``'s folder)."""
    from lxml import etree

    problems: list[str] = []
    try:
        tree = etree.parse(str(ssd_file))
    except etree.XMLSyntaxError as exc:
        raise SystemDefinitionError([f"{label}: not well-formed XML: {exc}"]) from None
    schema = _schema()
    if not schema.validate(tree):
        raise SystemDefinitionError(
            [f"{label}:{e.line}: SSP 1.0 schema: {e.message}" for e in schema.error_log])
    root = tree.getroot()
    system_el = root.find("ssd:System", NS)
    base = ssd_file.parent

    for tag, what in (("ssd:Elements/ssd:System", "nested systems"),
                      ("ssd:Elements/ssd:SignalDictionaryReference", "signal dictionary references"),
                      ("ssd:SignalDictionaries", "signal dictionaries")):
        for el in system_el.findall(tag, NS):
            problems.append(f"{_where(label, el)}: {what} are not supported")

    components, outside = _read_components(system_el, label, base, trusted, archive, problems)
    connections = _read_connections(system_el, label, {c.name: c for c in components}, problems)

    start_time = stop_time = None
    exp = root.find("ssd:DefaultExperiment", NS)
    if exp is not None:
        start_time = float(exp.get("startTime")) if exp.get("startTime") else None
        stop_time = float(exp.get("stopTime")) if exp.get("stopTime") else None

    if check_fmus:
        for comp in components:
            if comp.name not in outside:
                problems.extend(_check_against_fmu(comp, label))
    if problems:
        raise SystemDefinitionError(problems)
    return System(system_el.get("name"), ssd_file, components, connections, start_time, stop_time)


def _read_components(system_el, label: str, base: Path, trusted: tuple[Path, ...] | None, archive: bool,
                     problems: list[str]) -> tuple[list[ComponentSpec], set[str]]:
    """The system's components with their connectors and parameter bindings, and the names of
    those whose FMU source is refused (``trusted``, as :func:`_read_ssd`); problems appended."""
    components: list[ComponentSpec] = []
    seen: set[str] = set()
    outside: set[str] = set()  # components whose FMU is refused: not read at all
    for el in system_el.findall("ssd:Elements/ssd:Component", NS):
        name = el.get("name")
        ctype = el.get("type", "application/x-fmu-sharedlibrary")
        if name in seen:
            problems.append(f"{_where(label, el)}: component name '{name}' is used twice")
            continue
        seen.add(name)
        if ctype != "application/x-fmu-sharedlibrary":
            problems.append(f"{_where(label, el)}: component '{name}' has type '{ctype}': only FMUs "
                            "(application/x-fmu-sharedlibrary) are supported")
            continue
        connectors: dict[str, Connector] = {}
        for c in el.findall("ssd:Connectors/ssd:Connector", NS):
            cname = c.get("name")
            ctyp, unit = None, None
            for t in TYPES:
                te = c.find(f"ssc:{t}", NS)
                if te is not None:
                    ctyp, unit = t, te.get("unit")
            if cname in connectors:
                problems.append(f"{_where(label, c)}: component '{name}': connector '{cname}' is declared twice")
            connectors[cname] = Connector(cname, c.get("kind"), ctyp, unit, c.sourceline)
        parameters = _read_bindings(el, name, base, label, problems, trusted, archive)
        source = el.get("source")
        if trusted is not None:
            problem = source_problem(source, base, trusted, archive=archive)
            if problem:
                problems.append(f"{_where(label, el)}: component '{name}': FMU source '{source}' {problem}")
                outside.add(name)
        components.append(ComponentSpec(name, (base / source).resolve(), connectors, parameters, el.sourceline))
    return components, outside


def _read_connections(system_el, label: str, by_name: dict[str, ComponentSpec],
                      problems: list[str]) -> list[Connection]:
    """The system's connections between the connectors of ``by_name``; problems appended."""
    connections: list[Connection] = []
    driven: dict[tuple[str, str], int] = {}
    for el in system_el.findall("ssd:Connections/ssd:Connection", NS):
        start, sc = el.get("startElement"), el.get("startConnector")
        end, ec = el.get("endElement"), el.get("endConnector")
        text = f"connection {start}.{sc} -> {end}.{ec}"
        if start is None or end is None:
            problems.append(f"{_where(label, el)}: {text}: connections to the system's own connectors "
                            "are not supported")
            continue
        if len(el):
            problems.append(f"{_where(label, el)}: {text}: transformations on connections are not supported")
        ok = True
        ends = []
        for elem, conn in ((start, sc), (end, ec)):
            comp = by_name.get(elem)
            if comp is None:
                problems.append(f"{_where(label, el)}: {text}: unknown component '{elem}' (have "
                                f"{', '.join(by_name) or 'none'})")
                ok = False
            elif conn not in comp.connectors:
                problems.append(f"{_where(label, el)}: {text}: component '{elem}' has no connector '{conn}'")
                ok = False
            else:
                ends.append(comp.connectors[conn])
        if not ok:
            continue
        src, dst = ends
        problems.extend(f"{_where(label, el)}: {text}: {p}" for p in link_problems(
            (src.kind, src.type, src.unit), (dst.kind, dst.type, dst.unit)))
        key = (end, ec)
        if key in driven:
            problems.append(f"{_where(label, el)}: {text}: input {end}.{ec} is already connected "
                            f"(line {driven[key]})")
        driven[key] = el.sourceline
        connections.append(Connection(start, sc, end, ec))
    return connections


def _parse_value(typ: str, text: str | None) -> Any:
    if text is None:
        raise InputError("no value attribute")
    if typ == "Real":
        return float(text)
    if typ in ("Integer", "Enumeration"):
        return int(text)
    if typ == "Boolean":
        if text in ("true", "1"):
            return True
        if text in ("false", "0"):
            return False
        raise InputError(f"'{text}' is not a Boolean (true/false)")
    return text


def _read_bindings(el, comp: str, base: Path, label: str, problems: list[str], trusted: tuple[Path, ...] | None,
                   archive: bool) -> dict[str, Any]:
    """The component's parameter values; a ``source`` parameter file is confined as FMU sources
    are (:func:`source_problem`, ``trusted`` as :func:`_read_ssd`'s): one outside is not read."""
    from lxml import etree

    values: dict[str, Any] = {}
    for b in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        line = f"{label}:{b.sourceline}"
        if b.find("ssd:ParameterMapping", NS) is not None:
            problems.append(f"{line}: component '{comp}': parameter mappings are not supported")
        if b.get("type", SSV_TYPE) != SSV_TYPE:
            problems.append(f"{line}: component '{comp}': parameter binding of type '{b.get('type')}': only "
                            f"SSP parameter sets ({SSV_TYPE}) are supported")
            continue
        if b.get("sourceBase", "SSD") != "SSD":
            problems.append(f"{line}: component '{comp}': parameter binding with sourceBase='{b.get('sourceBase')}' "
                            "(a file inside the FMU) is not supported; allowed: a source relative to the .ssd")
            continue
        sets = list(b.findall("ssd:ParameterValues/ssv:ParameterSet", NS))
        src_label = label
        if b.get("source"):
            source = b.get("source")
            problem = None if trusted is None else source_problem(source, base, trusted, archive=archive,
                                                                  what="parameter files")
            if problem:
                problems.append(f"{line}: component '{comp}': parameter file source '{source}' {problem}")
                continue
            ssv = base / source
            if not ssv.is_file():
                problems.append(f"{line}: component '{comp}': parameter file {ssv} does not exist")
                continue
            try:
                sets.append(etree.parse(str(ssv)).getroot())
            except etree.XMLSyntaxError as exc:
                problems.append(f"{ssv}: not well-formed XML: {exc}")
                continue
            src_label = str(ssv)
        for ps in sets:
            for p in ps.findall("ssv:Parameters/ssv:Parameter", NS):
                name = p.get("name")
                if b.get("prefix"):
                    name = name.removeprefix(b.get("prefix"))
                for t in TYPES:
                    te = p.find(f"ssv:{t}", NS)
                    if te is None:
                        continue
                    try:
                        values[name] = _ParameterValue(t, _parse_value(t, te.get("value")), te.get("unit"),
                                                       f"{src_label}:{p.sourceline}")
                    except ValueError as exc:
                        problems.append(f"{src_label}:{p.sourceline}: component '{comp}': parameter "
                                        f"'{name}': {exc}")
                    break
    return values


@dataclass(frozen=True)
class _ParameterValue:
    type: str
    value: Any
    unit: str | None
    where: str


def _check_against_fmu(comp: ComponentSpec, label: str) -> list[str]:
    problems: list[str] = []
    md, problem = read_fmu_description(comp.fmu)
    if problem:
        return [f"{label}:{comp.line}: component '{comp.name}': {problem}"]
    variables = {v.name: v for v in md.modelVariables}
    for c in comp.connectors.values():
        at = f"{label}:{c.line}: connector {comp.name}.{c.name}"
        v = variables.get(c.name)
        if v is None:
            problems.append(f"{at}: {comp.fmu.name} has no variable '{c.name}'")
            continue
        want = KIND_CAUSALITY.get(c.kind)
        if want is None:
            problems.append(f"{at}: kind '{c.kind}' is not supported for an FMU "
                            f"(allowed: {', '.join(KIND_CAUSALITY)})")
        elif v.causality != want:
            problems.append(f"{at}: kind '{c.kind}' but the FMU declares causality '{v.causality}'")
        if c.type is not None and c.type != v.type:
            problems.append(f"{at}: type {c.type} but the FMU declares {v.type}")
        fmu_unit = variable_unit(v)
        if c.unit is not None and c.unit != fmu_unit:
            problems.append(f"{at}: unit '{c.unit}' but the FMU declares '{fmu_unit}'")
    for name, pv in comp.parameters.items():
        at = f"{pv.where}: parameter {comp.name}.{name}"
        v = variables.get(name)
        if v is None:
            problems.append(f"{at}: {comp.fmu.name} has no variable '{name}'")
            continue
        if v.causality not in ("parameter", "input") or v.variability == "constant":
            problems.append(f"{at}: causality '{v.causality}', variability '{v.variability}' "
                            "cannot be set")
        if pv.type != v.type:
            problems.append(f"{at}: type {pv.type} but the FMU declares {v.type}")
        elif pv.type == "Real" and not math.isfinite(pv.value):
            problems.append(f"{at}: value {pv.value} is not finite")
        if pv.unit is not None and pv.unit != variable_unit(v):
            problems.append(f"{at}: unit '{pv.unit}' but the FMU declares '{variable_unit(v)}'")
    return problems


def parameter_values(comp: ComponentSpec) -> dict[str, Any]:
    """``name -> value`` of a component's parameter bindings."""
    return {name: pv.value for name, pv in comp.parameters.items()}


__all__ = [
    "ComponentSpec", "Connector", "System", "SystemDefinitionError", "UnsafeArchiveError",
    "check_archive", "load_system", "parameter_values", "safe_extract", "source_problem",
    "trusted_fmu_dirs", "variable_unit",
]

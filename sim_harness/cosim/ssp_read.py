"""Read an ``.ssd`` file's XML into a :class:`~sim_harness.cosim.ssp_model.System`: the schema,
the components with their connectors and parameter bindings, the connections, and the default
experiment. Every problem found is collected, each naming the file, the line and the element,
and raised at once in one :class:`SystemDefinitionError` (see :mod:`sim_harness.cosim.ssp`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import InputError
from .ssp_check import _check_against_fmu
from .ssp_model import NS, SSV_TYPE, TYPES, ComponentSpec, Connector, System, _ParameterValue
from .ssp_sources import source_problem
from .system import Connection, SystemDefinitionError, link_problems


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

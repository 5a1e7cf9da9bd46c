"""The modelDescription of an :class:`~fmu_src.runtime.slave_base.SbwSlave`: what stock pythonfmu 0.7.0
writes, completed.

- a ``unit`` on every Real variable and their ``UnitDefinitions`` (:mod:`fmu_src.runtime.units`);
- ``ModelStructure/Outputs`` with ``dependencies`` and ``InitialUnknowns``;
- start values written with ``repr`` (pythonfmu's ``{:.16g}`` does not round-trip every double);
- a GUID that is a hash of the FMU's sources, so an unchanged model keeps its GUID across
  builds, and ``generationDateAndTime`` from ``SOURCE_DATE_EPOCH`` when it is set;
- the capability flags of the base class (FMU state get/set and serialisation).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import uuid
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from fmu_src.runtime.units import unit_element


def complete(slave: Any, root: Element) -> Element:
    """Complete pythonfmu's modelDescription ``root`` of ``slave`` in place; return it."""
    info_of = slave._sbw_info
    root.set("guid", stable_guid(slave))
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch is not None:
        import datetime

        date = datetime.datetime.fromtimestamp(int(epoch), datetime.UTC)
        root.set("generationDateAndTime", date.isoformat(timespec="seconds"))

    units = sorted({i.unit for i in info_of.values() if i.kind is float and i.unit})
    if units:
        unit_defs = Element("UnitDefinitions")
        for unit in units:
            unit_defs.append(unit_element(unit))
        position = list(root).index(root.find("CoSimulation")) + 1
        root.insert(position, unit_defs)

    index = {}
    for i, node in enumerate(root.find("ModelVariables"), start=1):
        name = node.get("name")
        index[name] = i
        info = info_of[name]
        real = node.find("Real")
        if info.kind is float and info.unit:
            real.set("unit", info.unit)
        if real is not None and real.get("start") is not None:
            real.set("start", repr(float(getattr(slave, name))))

    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [i for i in info_of.values() if i.causality == "output"]
    parameters = [index[i.name] for i in info_of.values() if i.causality == "parameter"]
    if outputs:
        outputs_node = SubElement(structure, "Outputs")
        initial_node = Element("InitialUnknowns")
        for info in outputs:
            inputs = []
            for dep in info.depends_on:
                if dep not in info_of or info_of[dep].causality != "input":
                    raise ValueError(f"output {info.name!r} depends_on {dep!r}, not an input")
                inputs.append(index[dep])
            SubElement(outputs_node, "Unknown", index=str(index[info.name]),
                       dependencies=" ".join(map(str, sorted(inputs))))
            # Initial values come from the parameters (and the declared inputs).
            deps = sorted(parameters + inputs)
            SubElement(initial_node, "Unknown", index=str(index[info.name]),
                       dependencies=" ".join(map(str, deps)))
        structure.append(initial_node)
    return root


def stable_guid(slave: Any) -> str:
    """A GUID from the model's sources, so an unchanged FMU keeps its GUID across builds."""
    digest = hashlib.sha256(type(slave).__name__.encode())
    root = Path(slave.resources) if slave.resources else None
    if root is not None and root.is_dir():
        for path in sorted(root.rglob("*")):
            # compiled extensions are left out: their sources (.c) are bundled and hashed,
            # and the binaries' bytes change with the build directory (debug info)
            if (path.is_file() and "__pycache__" not in path.parts
                    and path.suffix not in (".pyc", ".so", ".pyd")):
                digest.update(path.relative_to(root).as_posix().encode())
                digest.update(path.read_bytes())
    else:
        import inspect

        digest.update(inspect.getsource(type(slave)).encode())
    for info in slave._sbw_info.values():
        digest.update(repr(dataclasses.astuple(info)).encode())
    return str(uuid.UUID(bytes=digest.digest()[:16], version=4))


def guid_of_unzipped(resources: str | None) -> str | None:
    """The GUID in the ``modelDescription.xml`` next to an extracted FMU's ``resources`` folder,
    or None if there is none to read."""
    if not resources:
        return None
    return _read_guid(str(Path(resources).parent / "modelDescription.xml"))


_GUIDS: dict[tuple[str, int], str | None] = {}


def _read_guid(path: str) -> str | None:
    try:
        key = (path, os.stat(path).st_mtime_ns)  # a folder extracted again is read again
    except OSError:
        return None
    if key not in _GUIDS:
        from xml.etree.ElementTree import parse

        try:
            _GUIDS[key] = parse(path).getroot().get("guid")
        except (OSError, SyntaxError):
            _GUIDS[key] = None
    return _GUIDS[key]

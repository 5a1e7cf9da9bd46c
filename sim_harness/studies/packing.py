"""``sbw-fusion pack``: one of the project's systems as a self-contained SSP archive, with the
estimator's tables also as CSV files for hosts that cannot carry them as Strings.

:func:`pack_system` packs with :func:`sim_harness.cosim.pack.pack_ssp` and adds what the project's
FMUs call for:

- **Tables.** The estimator keeps two tables in String parameters, ``keq_table`` (``"|a_y|:k_eq,
  ..."``) and ``grip_table`` (``"util:ratio, ..."``). A host that passes parameters through CSV
  files splits such a String at its commas. So the archive also carries each of them, for every
  component whose FMU has it, as ``resources/tables/<component>.<parameter>.csv``: a header line
  naming the two columns with their units (:data:`TABLES`), then one row per point, each number
  written so that it reads back as the same double. The table is the one the component runs
  with: its binding in the ``.ssd`` if there is one, else the FMU's default. The String
  bindings stay as they are: the CSV files are a second form of the same numbers, for the
  tools that need one, and the archive's results are those of the ``.ssd``.
- **Files named by parameters.** A String parameter whose name ends in ``_path`` or ``_file``
  (``driver.csv_path``, ``vehicle.tire_file``) names a file the FMU opens on the host's file
  system, which an archive cannot carry: an ``.ssd`` that binds one to a non-empty value is
  refused (set it in the run instead: a scenario's ``[parameters]``, or ``simulate --set``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from sbw_estimator.params import parse_grip_table, parse_keq_table

from ..cosim.fmus import read_fmu_description
from ..cosim.pack import PackedArchive, PackError, pack_ssp, safe_entry_name
from ..cosim.ssp import System

#: String parameter -> (its parser, the header of its CSV file's two columns, "name [unit]")
TABLES: dict[str, tuple[Callable[[str], tuple[tuple[float, ...], tuple[float, ...]]], tuple[str, str]]] = {
    "keq_table": (parse_keq_table, ("abs_lateral_accel [m/s2]", "keq [N/rad]")),
    "grip_table": (parse_grip_table, ("front_grip_utilization [1]", "trail_ratio [1]")),
}
#: endings of the String parameters that name a file of the host's (scenario.py reads them so too)
FILE_PARAMETER_ENDINGS = ("_path", "_file")


def table_entry(component: str, parameter: str) -> str:
    """The archive entry of a component's table parameter."""
    return f"resources/tables/{safe_entry_name(component)}.{parameter}.csv"


def table_csv(xs, ys, header: tuple[str, str]) -> bytes:
    """Two columns with a header; every number as ``repr`` writes it (it reads back the same)."""
    lines = [",".join(header)] + [f"{float(x)!r},{float(y)!r}" for x, y in zip(xs, ys, strict=True)]
    return ("\n".join(lines) + "\n").encode("ascii")


def table_files(system: System) -> dict[str, bytes]:
    """The CSV files of the tables of every component of ``system`` (see the module docstring)."""
    files: dict[str, bytes] = {}
    for comp in system.components:
        md, problem = read_fmu_description(comp.fmu)
        if problem:  # load_system has refused it already
            raise PackError(problem)
        variables = {v.name: v for v in md.modelVariables}
        for name, (parse, header) in TABLES.items():
            v = variables.get(name)
            if v is None or v.type != "String":
                continue
            bound = comp.parameters.get(name)
            text = bound.value if bound is not None else (v.start or "")
            where = bound.where if bound is not None else f"the default of {comp.fmu.name}"
            try:
                xs, ys = parse(text)
            except ValueError as exc:
                raise PackError(f"{where}: parameter {comp.name}.{name}: {exc}") from None
            files[table_entry(comp.name, name)] = table_csv(xs, ys, header)
    return files


def file_parameter_problems(system: System) -> list[str]:
    """The bindings of ``system`` that name a file of the host's (see the module docstring)."""
    problems = []
    for comp in system.components:
        for name, pv in comp.parameters.items():
            if pv.type == "String" and pv.value and name.endswith(FILE_PARAMETER_ENDINGS):
                problems.append(
                    f"{pv.where}: parameter {comp.name}.{name} = {pv.value!r} names a file the FMU opens on the "
                    "host's file system, which an archive cannot carry; allowed: no binding (or an empty one) in "
                    "the .ssd, with the file set in the run (a scenario's [parameters], or simulate --set)")
    return problems


def archive_resources(system: System) -> Mapping[str, bytes]:
    """What :func:`pack_system` adds to the archive, after refusing what it cannot carry."""
    problems = file_parameter_problems(system)
    if problems:
        raise PackError("the system cannot be packed into a self-contained archive; nothing was written:\n  "
                        + "\n  ".join(problems))
    return table_files(system)


def pack_system(ssd: str | Path, dest: str | Path, *, allow_outside_sources: bool | None = None) -> PackedArchive:
    """Pack ``ssd`` into the SSP archive ``dest``, with the tables as CSV files (module docstring)."""
    return pack_ssp(ssd, dest, resources=archive_resources, allow_outside_sources=allow_outside_sources)


__all__ = ["FILE_PARAMETER_ENDINGS", "TABLES", "archive_resources", "file_parameter_problems", "pack_system",
           "table_csv", "table_entry", "table_files"]

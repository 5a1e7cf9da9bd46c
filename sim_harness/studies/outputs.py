"""Whose result a folder or file holds, for the commands that write them (``run``, ``paper``,
``sweep``, ``simulate``), and their :class:`~sim_harness.cosim.outdir.ResultFolder`.

A result folder written since output folders are marked says whose it is in its
``.sbw-fusion.json``; the ``recognise_*`` functions read it from the files of one written before
(the metadata of ``result.parquet``, ``runs.json``, ``metrics.parquet``, a sweep's time series), so
an existing result or an interrupted sweep is still "a previous result of the same run".
"""

from __future__ import annotations

import json
from pathlib import Path

from ..cosim.outdir import ResultFile, ResultFolder
from ..cosim.results import result_metadata

PAPER_IDENTITY = "the paper's evaluation"
#: what a sweep writes into its folder, in place (checked before it starts)
SWEEP_FILES, SWEEP_FOLDERS = ("metrics.parquet", "report.md"), ("runs", "timeseries")


def run_identity(name: str) -> str:
    return f"the run of scenario '{name}'"


def sweep_identity(name: str) -> str:
    return f"the sweep '{name}'"


def simulation_identity(system: str | Path) -> str:
    return f"a simulation of {Path(system).resolve()}"


def recognise_run(folder: Path) -> str | None:
    """The identity of the ``sbw-fusion run`` result in ``folder`` (from its result's metadata)."""
    for name in ("result.parquet", "result.csv"):
        meta = result_metadata(folder / name)
        scenario = (meta or {}).get("scenario") or {}
        if scenario.get("name"):
            return run_identity(scenario["name"])
    return None


def recognise_paper(folder: Path) -> str | None:
    """:data:`PAPER_IDENTITY` if ``folder`` holds a paper evaluation (``runs.json`` and ``metrics.csv``)."""
    try:
        runs = json.loads((folder / "runs.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return PAPER_IDENTITY if isinstance(runs, dict) and "runs" in runs and (folder / "metrics.csv").is_file() else None


def recognise_sweep(folder: Path) -> str | None:
    """The identity of the sweep in ``folder``: the name in ``metrics.parquet``, else in the
    metadata of one of its runs' time series (an interrupted sweep has no metrics yet)."""
    try:
        import pyarrow.parquet as pq

        meta = pq.read_schema(folder / "metrics.parquet").metadata or {}
        if meta.get(b"sweep"):
            return sweep_identity(meta[b"sweep"].decode())
    except Exception:  # noqa: BLE001 - missing or not Parquet: look at the runs
        pass
    for data in sorted((folder / "timeseries").glob("run_id=*/data.parquet"))[:1]:
        sweep = ((result_metadata(data) or {}).get("sweep") or {})
        if sweep.get("name"):
            return sweep_identity(sweep["name"])
    return None


def sweep_foreign(folder: Path) -> list[str]:
    """The entries of a sweep's folder that a sweep does not write (relative paths, sorted): its
    own are ``runs/<id>.json``, ``timeseries/run_id=<id>/data.parquet``, ``metrics.parquet``,
    ``report.md``, its PNG plots, the mark and the lock, and the temporary ``.*.part`` of each;
    a symbolic link is never its own."""
    def own(p: Path, files: tuple[str, ...], patterns: tuple[str, ...] = ()) -> bool:
        if p.is_symlink() or not p.is_file():
            return False
        return p.name in files or any(p.match(pat) for pat in (*patterns, ".*.part"))

    out = []
    for p in sorted(folder.iterdir()):
        if p.name in (".sbw-fusion.lock", ".sbw-fusion.json"):
            continue
        if p.name in SWEEP_FOLDERS and p.is_dir() and not p.is_symlink():
            for q in sorted(p.iterdir()):
                if p.name == "timeseries" and q.name.startswith("run_id=") and q.is_dir() and not q.is_symlink():
                    out += [str(f.relative_to(folder)) for f in sorted(q.iterdir()) if not own(f, ("data.parquet",))]
                elif p.name == "timeseries" or not own(q, (), ("*.json",)):
                    out.append(str(q.relative_to(folder)))
        elif not own(p, SWEEP_FILES, ("rmse_vs_*.png", "heatmap_*.png")):
            out.append(p.name)
    return out


def run_folder(scenario_name: str, out: str | Path, *, force: bool = False) -> ResultFolder:
    """The result folder of ``sbw-fusion run`` (written beside ``out`` and swapped in)."""
    return ResultFolder(out, identity=run_identity(scenario_name), force=force, recognise=recognise_run)


def paper_folder(out: str | Path, *, force: bool = False) -> ResultFolder:
    """The result folder of ``sbw-fusion paper`` (written beside ``out`` and swapped in)."""
    return ResultFolder(out, identity=PAPER_IDENTITY, force=force, recognise=recognise_paper)


def sweep_folder(sweep_name: str, out: str | Path, *, force: bool = False) -> ResultFolder:
    """The result folder of a sweep: written in place, so that an interrupted sweep resumes
    (:func:`sim_harness.studies.sweep.run_sweep` skips its complete runs); the hook a caller of
    ``run_sweep`` (the command line) wraps it in. A previous result of the same sweep that holds
    anything a sweep does not write (:func:`sweep_foreign`) is refused unless ``force``."""
    return ResultFolder(out, identity=sweep_identity(sweep_name), force=force, recognise=recognise_sweep,
                        in_place=True, files=SWEEP_FILES, folders=SWEEP_FOLDERS, foreign=sweep_foreign)


def simulation_file(path: str | Path, system: str | Path, *, force: bool = False) -> ResultFile:
    """The result file of ``sbw-fusion simulate`` (and a CSV's ``.meta.json``): overwritten
    only if it holds a simulation of the same system, or with ``force``."""
    from ..cosim.results import meta_path

    path = Path(path)
    identity = simulation_identity(system)

    def recognise(p: Path) -> str | None:
        meta = result_metadata(p)
        return simulation_identity(meta["system"]) if meta and meta.get("system") else None

    also = [meta_path(path)] if path.suffix.lower() == ".csv" else []
    return ResultFile(path, identity=identity, force=force, recognise=recognise, also=also)


def archive_identity(system_name: str) -> str:
    return f"an SSP archive of system '{system_name}'"


def _system_name(ssd: Path) -> str:
    """The name of the system of ``ssd`` (its file name if it cannot be read: then the command refuses it)."""
    from lxml import etree

    from ..cosim.ssp import NS

    try:
        system = etree.parse(str(ssd)).getroot().find("ssd:System", NS)
    except (OSError, etree.XMLSyntaxError):
        system = None
    return system.get("name") if system is not None and system.get("name") else ssd.name


def archive_file(path: str | Path, ssd: str | Path, *, force: bool = False) -> ResultFile:
    """The archive ``sbw-fusion pack`` writes: overwritten only if it holds an archive packed of
    the same system (the system's name in the archive's comment), or with ``force``."""
    from ..cosim.pack import archive_identity as packed_system

    def recognise(p: Path) -> str | None:
        name = packed_system(p)
        return archive_identity(name) if name is not None else None

    return ResultFile(path, identity=archive_identity(_system_name(Path(ssd))), force=force, recognise=recognise,
                      option="archive")


__all__ = ["PAPER_IDENTITY", "archive_file", "archive_identity", "paper_folder", "recognise_paper", "recognise_run",
           "recognise_sweep", "run_folder", "run_identity", "simulation_file", "simulation_identity", "sweep_folder",
           "sweep_foreign", "sweep_identity"]

"""Result files of a run: Parquet or CSV, with the run's metadata, written atomically.

- ``.parquet``: one float64 column per signal (``time`` first); the metadata is JSON in the
  schema's key-value metadata under ``sbw_fusion.run``, so the file is self-describing.
- ``.csv``: a header line ``time,component.variable,...`` and rows of ``%.17g`` numbers (exact
  round trip); the metadata goes beside it, to ``<name>.meta.json`` (``result.csv`` ->
  ``result.meta.json``).

Every file is written to a temporary name in the same folder (random, created with
``O_EXCL``) and renamed, data first and metadata last (both written before either is renamed,
and the renames not cut apart by Ctrl-C), so a reader never sees a half-written file. A run that stopped early is still
written (the rows it has), with ``"complete": false`` and the error in its metadata; readers
(:func:`read_result`, the report) check that flag.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

META_KEY = b"sbw_fusion.run"
FORMATS = (".csv", ".parquet")


@dataclass
class RunResult:
    """Recorded signals of a run: ``time`` and one column per ``component.variable``.

    ``metadata`` describes the run (FMU hashes, parameters, seeds, package versions, grid,
    algorithm, completeness, log); see :func:`simulate`.
    """

    columns: dict[str, np.ndarray]
    complete: bool
    log: list[str]
    error: str | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def to_csv(self, path: str | Path) -> None:
        """Write the columns to a CSV file and the metadata beside it (see :mod:`.results`)."""
        write_result(self, Path(path))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if math.isfinite(value) else str(value)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def metadata_json(metadata: dict[str, Any]) -> str:
    return json.dumps(_jsonable(metadata), indent=2, sort_keys=False)


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp)`` on a new temporary file beside ``path`` (``.<name>.XXXXXXXX.part``,
    :func:`~sim_harness.cosim.outdir.private_temp`: created with ``O_EXCL`` under a random name),
    then rename it to ``path``; on failure the temporary file is removed and ``path`` is left as
    it was."""
    atomic_write_all([(Path(path), write)])


def atomic_write_all(items) -> None:
    """:func:`atomic_write` of several ``(path, write)`` together: every file is written to its
    temporary name first, then all are renamed, with SIGINT and SIGTERM held until the last
    rename (a CSV and its metadata: never the new data beside the old metadata)."""
    from . import interrupts
    from .outdir import private_temp

    temps: list[Path] = []
    try:
        for path, write in items:
            temps.append(private_temp(path))
            write(temps[-1])
        with interrupts.deferred():
            for (path, _), tmp in zip(items, temps, strict=True):
                os.replace(tmp, path)
    finally:
        for tmp in temps:
            tmp.unlink(missing_ok=True)


def meta_path(path: str | Path) -> Path:
    """Where the metadata of a CSV result file goes."""
    path = Path(path)
    return path.with_name(path.stem + ".meta.json")


def write_result(result, path: str | Path) -> Path:
    """Write a :class:`~sim_harness.cosim.master.RunResult` to ``path`` (format by extension).

    Raises
    ------
    InputError
        For an extension other than ``.csv`` or ``.parquet`` (a ValueError too).
    """
    path = Path(path)
    fmt = path.suffix.lower()
    if fmt not in FORMATS:
        raise InputError(f"output file {path}: extension '{path.suffix}' is not supported; "
                         f"allowed {', '.join(FORMATS)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(result.columns)
    meta = dict(result.metadata)
    meta.setdefault("complete", result.complete)
    meta.setdefault("error", result.error)
    meta["columns"] = names
    text = metadata_json(meta)
    if fmt == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({n: np.asarray(result.columns[n], dtype=np.float64) for n in names})
        table = table.replace_schema_metadata({META_KEY: text.encode()})
        atomic_write(path, lambda tmp: pq.write_table(table, tmp))
    else:
        data = np.column_stack([np.asarray(result.columns[n], dtype=np.float64) for n in names]) \
            if names else np.empty((0, 0))

        def write_csv(tmp: Path) -> None:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(",".join(names) + "\n")
                np.savetxt(fh, data, delimiter=",", fmt="%.17g")

        atomic_write_all([(path, write_csv),
                          (meta_path(path), lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))])
    return path


def result_metadata(path: str | Path) -> dict[str, Any] | None:
    """The metadata of a result file written by :func:`write_result`, read without its data
    (Parquet: the schema; CSV: ``<name>.meta.json``), or None if ``path`` is not one."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            raw = (pq.read_schema(path).metadata or {}).get(META_KEY)
            meta = json.loads(raw) if raw else None
        elif path.suffix.lower() == ".csv":
            meta = json.loads(meta_path(path).read_text(encoding="utf-8"))
        else:
            return None
    except (OSError, ValueError, ImportError):
        return None
    except Exception:  # noqa: BLE001 - pyarrow raises its own errors for a file that is not Parquet
        return None
    return meta if isinstance(meta, dict) and "columns" in meta else None


def read_result(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(columns, metadata)`` of a result file written by :func:`write_result`; InputError for
    a file of another extension or one that cannot be read as such a result (damaged, or not one)."""
    path = Path(path)
    fmt = path.suffix.lower()
    if fmt not in FORMATS:
        raise InputError(f"result file {path}: extension '{path.suffix}' is not supported; "
                         f"allowed {', '.join(FORMATS)}")
    try:
        return _read_result(path, fmt)
    except ValueError as exc:  # pyarrow's ArrowInvalid, numpy's and json's errors: the file, not the code
        raise InputError(str(exc)) from exc


def _read_result(path: Path, fmt: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    if fmt == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        raw = (table.schema.metadata or {}).get(META_KEY)
        meta = json.loads(raw) if raw else {}
        return {n: table.column(n).to_numpy() for n in table.column_names}, meta
    lines = path.read_text(encoding="utf-8").splitlines()  # .csv
    names = lines[0].split(",") if lines else []
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.empty((0, len(names)))
    mp = meta_path(path)
    meta = json.loads(mp.read_text(encoding="utf-8")) if mp.is_file() else {}
    return {n: data[:, j] for j, n in enumerate(names)}, meta

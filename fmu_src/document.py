"""Markdown tables of every FMU variable, from the built FMUs' modelDescription.

``python -m fmu_src.document [--fmus build/fmus] [--check FILE | --write FILE]``
prints the tables, checks that a Markdown file holds them unchanged, or rewrites its block
between the markers ``<!-- fmu-tables:begin -->`` and ``<!-- fmu-tables:end -->``. The file is
``docs/fmu-reference.md``: ``python -m fmu_src.document --write docs/fmu-reference.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import fmpy

from fmu_src.build import FMU_SCRIPTS

BEGIN, END = "<!-- fmu-tables:begin -->", "<!-- fmu-tables:end -->"
ORDER = ("input", "output", "parameter")
FMUS = tuple(FMU_SCRIPTS)


def variable_tables(fmu_dir: str | Path, names=FMUS) -> str:
    """One Markdown table per FMU: name, causality, type, unit, start, meaning."""
    parts = []
    for name in names:
        path = Path(fmu_dir) / f"{name}.fmu"
        if not path.exists():
            continue
        md = fmpy.read_model_description(str(path))
        parts.append(f"#### {name}.fmu\n")
        parts.append("| name | causality | type | unit | start | meaning |")
        parts.append("|---|---|---|---|---|---|")
        for causality in ORDER:
            for v in md.modelVariables:
                if v.causality != causality:
                    continue
                start = "" if v.start is None else str(v.start)
                desc = (v.description or "").replace("|", "/")
                parts.append(f"| `{v.name}` | {causality} | {v.type} | {v.unit or '-'} | {start} | {desc} |")
        parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def _split(text: str) -> tuple[str, str, str]:
    try:
        head, rest = text.split(BEGIN, 1)
        body, tail = rest.split(END, 1)
    except ValueError:
        raise ValueError(f"no {BEGIN} ... {END} block") from None
    return head, body, tail


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", default="build/fmus")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--check", metavar="FILE")
    group.add_argument("--write", metavar="FILE")
    args = parser.parse_args(argv)
    tables = variable_tables(args.fmus)
    if args.check or args.write:
        path = Path(args.check or args.write)
        head, body, tail = _split(path.read_text())
        if args.check:
            if body.strip() != tables.strip():
                print(f"{path}: FMU variable tables are stale; run python -m fmu_src.document --write {path}")
                return 1
            return 0
        tmp = path.with_suffix(".tmp")
        tmp.write_text(f"{head}{BEGIN}\n{tables}{END}{tail}")
        tmp.replace(path)
        return 0
    sys.stdout.write(tables)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Markdown tables of every FMU variable, from the built FMUs' modelDescription.

``sbw-fusion fmu-tables [--fmus build/fmus] [--check FILE | --write FILE]`` prints the tables,
checks that a Markdown file holds them unchanged, or rewrites its block between the markers
``<!-- fmu-tables:begin -->`` and ``<!-- fmu-tables:end -->``. The file is
``docs/fmu-reference.md``: ``sbw-fusion fmu-tables --write docs/fmu-reference.md``.
"""

from __future__ import annotations

from pathlib import Path

import fmpy

from fmu_src.builder.python_fmus import FMU_SCRIPTS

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


def split_block(text: str) -> tuple[str, str, str]:
    """``text`` as (before the tables' block, the block, after it); ValueError without one."""
    try:
        head, rest = text.split(BEGIN, 1)
        body, tail = rest.split(END, 1)
    except ValueError:
        raise ValueError(f"no {BEGIN} ... {END} block") from None
    return head, body, tail

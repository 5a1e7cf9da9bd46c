"""Compile C sources of the native bench into a throw-away shared library for a test.

The plant's C models (``vehicle_models/csrc``) are checked against their Python references by
calling them through ctypes: :func:`build_library` compiles the named sources with the flags of
the native FMUs (C99, no fused multiply-add, no fast-math, pow kept a call) and loads the result.
"""

from __future__ import annotations

import ctypes
import re
import subprocess
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CSRC = REPO / "vehicle_models" / "csrc"
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow",
          "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared")


def build_library(out_dir: Path, sources: Sequence[Path | str], name: str = "native_test",
                  include_dirs: Sequence[Path | str] = (CSRC,), extra: Sequence[str] = ()) -> ctypes.CDLL:
    """Compile ``sources`` (paths, or names in ``vehicle_models/csrc``) into ``out_dir/lib<name>.so``
    and load it. The library stays mapped for the rest of the process (ctypes never unloads), so
    build it once per module (a module-scoped fixture)."""
    paths = [Path(s) if Path(s).is_absolute() else CSRC / s for s in sources]
    out = Path(out_dir) / f"lib{name}.so"
    command = ["gcc", *CFLAGS, *extra, *(f"-I{d}" for d in include_dirs), "-o", str(out),
               *map(str, paths), "-lm"]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {', '.join(p.name for p in paths)} failed:\n{done.stderr}")
    return ctypes.CDLL(str(out))


#: the mutable globals a native FMU may hold: the registry of live instances and states and its lock
REGISTRY = {"LIVE", "LIVE_LOCK"}


def mutable_globals(objdump_table: str) -> set[str]:
    """The objects in .data, .bss or common of an ``objdump -t`` listing."""
    return {line.split()[-1] for line in objdump_table.splitlines()
            if re.search(r"\sO\s+(\.data(?!\.rel\.ro)\S*|\.bss\S*|\*COM\*)\s", line)}

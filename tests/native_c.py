"""Compile C sources of the native bench for a test: a throw-away shared library, or a C host
linked with an FMU's sources under the sanitizers.

The plant's C models (``vehicle_models/csrc``) are checked against their Python references by
calling them through ctypes: :func:`build_library` compiles the named sources with the flags of
the native FMUs (C99, no fused multiply-add, no fast-math, pow kept a call) and loads the result.
:func:`sanitized_host` compiles a C host together with a native FMU's shipped sources under
AddressSanitizer and UndefinedBehaviorSanitizer, and :func:`run_sanitized` runs it in a child
process (tests/test_native_host_misuse.py, tests/test_native_fuzz.py).
"""

from __future__ import annotations

import ctypes
import re
import subprocess
import zipfile
from collections.abc import Mapping, Sequence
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


# --- a C host built with an FMU's shipped sources under the sanitizers ---------------------

#: AddressSanitizer and UndefinedBehaviorSanitizer, the first report ends the run
SANITIZERS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer")
#: the environment of a sanitized host: a report on stderr, the exit status non-zero
SANITIZER_ENV = {"PATH": "/usr/bin:/bin", "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0",
                 "UBSAN_OPTIONS": "print_stacktrace=1"}


def sanitized_host(fmu: Path, host: Path, out_dir: Path, flags: Sequence[str] = ("-std=gnu99",)) -> Path:
    """Compile the C host ``host`` together with the shipped sources of ``fmu`` (its sources/
    folder, extracted into ``out_dir``) under :data:`SANITIZERS`, -g -O1 and ``flags``; return the
    executable (``out_dir/<host's stem>``). Raises CalledProcessError on a compiler error."""
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(out_dir, [n for n in zf.namelist() if n.startswith("sources/")])
    sources = Path(out_dir) / "sources"
    exe = Path(out_dir) / Path(host).stem
    subprocess.run(["gcc", *flags, "-g", "-O1", *SANITIZERS, "-I", str(sources), "-o", str(exe), str(host),
                    *map(str, sorted(sources.glob("*.c"))), "-lm"], check=True, capture_output=True, text=True,
                   timeout=300)
    return exe


def run_sanitized(exe: Path, args: Sequence[str], timeout: float = 60,
                  env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run a sanitized host in a child process with :data:`SANITIZER_ENV` (updated by ``env``)."""
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout,
                          env={**SANITIZER_ENV, **(env or {})})

"""The temporary file a result is written to, then renamed over the result (so a reader never
sees a half-written file): :func:`private_temp`, created with ``O_EXCL`` under a random name.
:mod:`sim_harness.cosim.outdir` re-exports it (and the writers look it up there)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def private_temp(path: Path, suffix: str = ".part") -> Path:
    """A new, empty file beside ``path`` for it to be written to and renamed over ``path``:
    ``.<name>.XXXXXXXX<suffix>``, created with ``O_EXCL`` under a random name (``mkstemp``: no
    file, symbolic link or other process's temporary file is ever written through), with the
    permissions a new file gets (the umask's, not mkstemp's 0600)."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
    finally:
        os.close(fd)
    return Path(name)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()

"""Zip bombs: an archive that would inflate past the size or ratio limits is refused from its
central directory, before anything is extracted; extraction itself counts what it writes."""

from __future__ import annotations

import os
import random
import struct
import time
import zipfile
from pathlib import Path

import pytest

from sim_harness.cosim.archive import (
    MAX_BYTES_ENV,
    MAX_ENTRIES_ENV,
    MAX_RATIO_ENV,
    UnsafeArchiveError,
    check_archive,
    safe_extract,
)
from sim_harness.cosim.errors import InputError
from sim_harness.cosim.ssp import SystemDefinitionError, load_system

MiB = 1024**2
SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="bomb"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription">
  <ssd:System name="bomb"/>
</ssd:SystemStructureDescription>
"""


def zeros_zip(path: Path, entries: dict[str, int], *, ssd: bool = False) -> Path:
    """A deflated zip of ``name -> size`` entries of zero bytes (about 1000:1)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        if ssd:
            zf.writestr("SystemStructure.ssd", SSD)
        for name, size in entries.items():
            with zf.open(name, "w", force_zip64=True) as fh:
                for _ in range(size // MiB):
                    fh.write(bytes(MiB))
                fh.write(bytes(size % MiB))
    return path


def random_zip(path: Path, size: int) -> Path:
    """One entry of ``size`` incompressible (but seeded) bytes: ratio about 1:1."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("resources/noise.bin", random.Random(0).randbytes(size))
    return path


def test_a_bomb_ssp_is_refused_before_anything_is_extracted(tmp_path):
    ssp = zeros_zip(tmp_path / "bomb.ssp", {"resources/zeros.bin": 50 * MiB}, ssd=True)
    assert ssp.stat().st_size < 200_000  # 50 MB of zeros in well under 1 % of it
    with pytest.raises(UnsafeArchiveError) as info:
        check_archive(ssp)
    msg = str(info.value)
    assert msg.startswith(f"{ssp}: archive entry 'resources/zeros.bin' inflates ")
    assert f"to {50 * MiB} bytes (50 MiB), a compression ratio of " in msg
    assert "above the limit of 100:1" in msg and MAX_RATIO_ENV in msg and "max_ratio=" in msg
    with pytest.raises(UnsafeArchiveError, match="compression ratio"):
        safe_extract(ssp, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemDefinitionError, match=r"bomb\.ssp: archive entry 'resources/zeros.bin' inflates"):
        load_system(ssp)


def test_the_total_size_limit_names_the_size_and_the_limit(tmp_path):
    archive = random_zip(tmp_path / "big.fmu", 3 * MiB)  # ratio 1:1, only the total is too big
    with pytest.raises(UnsafeArchiveError) as info:
        safe_extract(archive, tmp_path / "out", max_bytes=2 * MiB)
    assert str(info.value) == (f"{archive}: the archive inflates to {3 * MiB} bytes (3 MiB), above the limit of "
                               f"{2 * MiB} bytes (2 MiB); refusing to extract (raise the limit with max_bytes= "
                               f"or the environment variable {MAX_BYTES_ENV})")
    assert not (tmp_path / "out").exists()
    assert safe_extract(archive, tmp_path / "out", max_bytes=4 * MiB) == tmp_path / "out"  # raised: extracted
    assert (tmp_path / "out" / "resources" / "noise.bin").stat().st_size == 3 * MiB


def test_the_ratio_of_the_whole_archive_counts_too(tmp_path):
    # 24 entries of 1 MiB zeros: each within the small-entry allowance, the whole 24 MiB at ~1000:1
    archive = zeros_zip(tmp_path / "many.fmu", {f"resources/{i}.bin": MiB for i in range(24)})
    with pytest.raises(UnsafeArchiveError) as info:
        check_archive(archive)
    assert f"{archive}: the archive inflates " in str(info.value)
    assert f"to {24 * MiB} bytes (24 MiB) in 24 entries, a compression ratio of " in str(info.value)
    assert "above the limit of 100:1" in str(info.value)


def test_small_compressible_files_are_fine(tmp_path):
    archive = zeros_zip(tmp_path / "small.fmu", {"modelDescription.xml": 4096, "resources/table.bin": MiB // 2})
    assert check_archive(archive) == ["modelDescription.xml", "resources/table.bin"]


def test_the_limits_can_be_raised_by_argument_or_environment(tmp_path, monkeypatch):
    bomb = zeros_zip(tmp_path / "bomb.fmu", {"resources/zeros.bin": 20 * MiB})
    with pytest.raises(UnsafeArchiveError):
        check_archive(bomb)
    assert check_archive(bomb, max_ratio=1e5) == ["resources/zeros.bin"]
    monkeypatch.setenv(MAX_RATIO_ENV, "100000")
    assert check_archive(bomb) == ["resources/zeros.bin"]
    monkeypatch.setenv(MAX_BYTES_ENV, str(MiB))
    with pytest.raises(UnsafeArchiveError, match=r"above the limit of 1048576 bytes \(1 MiB\)"):
        check_archive(bomb)
    monkeypatch.setenv(MAX_BYTES_ENV, "lots")
    with pytest.raises(InputError, match=rf"environment variable {MAX_BYTES_ENV}='lots': allowed an integer >= 1"):
        check_archive(bomb)


def _lie_about_size(path: Path, name: str, declared: int) -> None:
    """Rewrite the uncompressed size of entry ``name`` in its local header and the central
    directory to ``declared`` (the data and the CRC stay those of the real content)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(name)
    struct.pack_into("<I", data, info.header_offset + 22, declared)  # local file header
    central = data.rfind(b"PK\x01\x02")  # the only entry's central directory record
    assert data[central + 46: central + 46 + len(name)] == name.encode()
    struct.pack_into("<I", data, central + 24, declared)
    path.write_bytes(bytes(data))


def test_an_entry_that_inflates_past_its_declared_size_is_refused_and_removed(tmp_path):
    archive = tmp_path / "liar.fmu"
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("resources/data.bin", random.Random(1).randbytes(300_000))
    _lie_about_size(archive, "resources/data.bin", 1000)
    assert check_archive(archive) == ["resources/data.bin"]  # the central directory looks harmless
    with pytest.raises(UnsafeArchiveError, match=r"liar\.fmu: archive entry 'resources/data\.bin' "):
        safe_extract(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # what was written is gone


def empty_entries_zip(path: Path, n: int) -> Path:
    """``n`` empty files, ``e/<i>`` (stored: a few dozen bytes each)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        for i in range(n):
            zf.writestr(f"e/{i}", b"")
    return path


def test_an_archive_of_60000_empty_entries_is_refused_before_extracting_one(tmp_path):
    """60,000 empty entries passed the size limits (they inflate to nothing)
    and took 11 s to extract. The entry count is limited (10,000) and read from the central
    directory: refused at once, naming the archive, the count and the limit."""
    archive = empty_entries_zip(tmp_path / "many.fmu", 60_000)
    began = time.perf_counter()
    with pytest.raises(UnsafeArchiveError) as info:
        safe_extract(archive, tmp_path / "out")
    assert time.perf_counter() - began < 3.0  # reading the central directory only (about 0.2 s)
    assert str(info.value) == (f"{archive}: the archive has 60000 entries, above the limit of 10000 entries; "
                               f"refusing to extract (raise the limit with max_entries= or the environment "
                               f"variable {MAX_ENTRIES_ENV})")
    assert not (tmp_path / "out").exists()


def test_the_entry_limit_can_be_raised_by_argument_or_environment(tmp_path, monkeypatch):
    archive = empty_entries_zip(tmp_path / "eleven.fmu", 11)
    with pytest.raises(UnsafeArchiveError, match="has 11 entries, above the limit of 10 entries"):
        check_archive(archive, max_entries=10)
    assert len(check_archive(archive, max_entries=11)) == 11
    monkeypatch.setenv(MAX_ENTRIES_ENV, "10")
    with pytest.raises(UnsafeArchiveError, match="above the limit of 10 entries"):
        safe_extract(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert safe_extract(archive, tmp_path / "out", max_entries=11) == tmp_path / "out"
    assert len(list((tmp_path / "out" / "e").iterdir())) == 11
    monkeypatch.setenv(MAX_ENTRIES_ENV, "0")
    with pytest.raises(InputError, match=rf"environment variable {MAX_ENTRIES_ENV}='0': allowed an integer >= 1$"):
        check_archive(archive)


@pytest.mark.parametrize(("name", "message"), [
    ("resources/" + "n" * 300, "has a name part of 300 bytes ('" + "n" * 40 + "...'), over the limit of 255 bytes "
                               "a file system stores"),
    ("resources/" + "\u00e9" * 128, "has a name part of 256 bytes ('" + "\u00e9" * 40 + "...'), over the limit of "
                                     "255 bytes a file system stores"),  # 128 characters, 2 bytes each in UTF-8
    ("/".join(["abcdefgh"] * 120), "has a name of 1079 bytes, over the limit of 1024 bytes"),
    ("/".join(["d"] * 90) + "/f", "lies 90 folders deep, over the limit of 32 levels"),
    ("/".join(["d"] * 33) + "/", "lies 33 folders deep, over the limit of 32 levels"),
    ("x/y", "lies in a folder 'x' that an earlier entry is a file of (allowed: a name is a file or a folder, "
            "not both)"),
])
def test_entries_no_file_system_extracts_are_refused_with_the_limit(tmp_path, name, message):
    archive = tmp_path / "shape.fmu"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("x", b"a file")
        zf.writestr(name, b"")
    with pytest.raises(UnsafeArchiveError) as info:
        check_archive(archive)
    assert str(info.value) == f"{archive}: archive entry '{name}' {message}; refusing to extract"


def test_a_file_after_a_folder_of_its_name_is_refused_whatever_the_order(tmp_path):
    for entries, bad in ((["a/b/c", "a/b"], "a/b"), (["a/", "a"], "a"), (["a/b/", "a/b/c", "a/b/c/d"], "a/b/c/d")):
        archive = tmp_path / "order.fmu"
        with zipfile.ZipFile(archive, "w") as zf:
            for entry in entries:
                zf.writestr(entry, b"")
        with pytest.raises(UnsafeArchiveError, match=f"archive entry '{bad}' "):
            check_archive(archive)
    ok = tmp_path / "ok.fmu"
    with zipfile.ZipFile(ok, "w") as zf:
        for entry in ("a/", "a/b/", "a/b/c", "a/bc", "ab"):  # folders declared, files beside: fine
            zf.writestr(entry, b"")
    assert check_archive(ok) == ["a/", "a/b/", "a/b/c", "a/bc", "ab"]
    assert (safe_extract(ok, tmp_path / "out") / "a" / "b" / "c").is_file()


def test_an_entry_the_file_system_refuses_is_an_archive_error_and_nothing_is_left(tmp_path, monkeypatch):
    """Past every check, the file system may still refuse an entry's name (a shorter name limit,
    a case-insensitive clash): an UnsafeArchiveError naming the entry, not an OSError a caller
    would take for an FMU's failure, and what was written is removed. A full disk stays an OSError."""
    import builtins
    import errno

    archive = tmp_path / "fs.fmu"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("modelDescription.xml", b"<x/>")
        zf.writestr("resources/full.bin", b"data")
    real_open = builtins.open

    refused = []

    def refusing_open(file, mode="r", *args, **kwargs):
        if str(file).endswith("full.bin"):
            raise OSError(refused[-1], os.strerror(refused[-1]), str(file))
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refusing_open)
    refused.append(errno.ENAMETOOLONG)
    with pytest.raises(UnsafeArchiveError) as info:
        safe_extract(archive, tmp_path / "out")
    assert str(info.value) == (f"{archive}: archive entry 'resources/full.bin' cannot be extracted to "
                               f"{tmp_path / 'out'} (File name too long); refusing to extract")
    assert not (tmp_path / "out").exists()
    refused.append(errno.ENOSPC)
    with pytest.raises(OSError, match="No space left on device") as info:
        safe_extract(archive, tmp_path / "out")
    assert not isinstance(info.value, UnsafeArchiveError)
    assert not (tmp_path / "out").exists()

"""One archive check for every command: ``sbw-fusion validate`` refuses exactly the FMU
archives that ``sbw-fusion simulate`` (and the extraction it uses) refuses, with the same message."""

from __future__ import annotations

import stat
import warnings
import zipfile
from pathlib import Path

import pytest
from session_systems import system_on
from test_cli import cli

from sim_harness.cosim.archive import UnsafeArchiveError, safe_extract

BUILT = Path(__file__).resolve().parents[2] / "build" / "fmus"
PLANT = ("Driver", "SbwRackActuator", "VehiclePlant")

pytestmark = pytest.mark.skipif(not all((BUILT / f"{n}.fmu").is_file() for n in PLANT),
                                reason="build/fmus has not been built (sbw-fusion build)")


def copy_with(src: Path, dst: Path, name: str | None = None, *, symlink: bool = False) -> Path:
    """``src``'s entries written to ``dst``, plus one entry ``name`` (a symlink if asked)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item))
        if name is not None:
            info = zipfile.ZipInfo(name)
            if symlink:
                info.create_system = 3
                info.external_attr = (stat.S_IFLNK | 0o777) << 16
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # zipfile warns of a duplicate name
                zout.writestr(info, "/etc/passwd" if symlink else "gotcha")
    return dst


BAD = {
    "dotdot": ("../evil.txt", False),
    "deep_dotdot": ("resources/../../evil.txt", False),
    "absolute": ("/abs.txt", False),
    "drive": ("C:/evil.txt", False),
    "drive_relative": ("C:evil.txt", False),
    "backslash": ("resources\\..\\..\\evil.txt", False),
    "symlink": ("resources/passwd", True),
    "duplicate": ("modelDescription.xml", False),
    "duplicate_after_normalising": ("resources/x/../../modelDescription.xml", False),
    # shapes no file system extracts: each once exited 1 at instantiation
    # after writing an empty result, and validate said valid
    "file_beside_its_folder": ("modelDescription.xml/y", False),  # a file x, then an entry x/y
    "folder_beside_a_file": ("resources", False),  # entries resources/..., then a file resources
    "long_name": ("resources/" + "n" * 300, False),  # over the 255 bytes of a name
    "deep": ("/".join(["d"] * 90) + "/f", False),  # 90 levels of folders
}


@pytest.fixture(params=sorted(BAD))
def bad_fmu(request, tmp_path) -> tuple[Path, str]:
    name, symlink = BAD[request.param]
    return copy_with(BUILT / "Driver.fmu", tmp_path / "Driver.fmu", name, symlink=symlink), name


def refusal(text: str, fmu: Path, name: str) -> str:
    """The one line of ``text`` that refuses ``fmu``'s entry ``name``."""
    lines = [ln.strip().removeprefix("- ") for ln in text.splitlines() if f"{fmu}: archive entry '{name}'" in ln]
    assert lines, f"no line naming {fmu} and entry {name!r} in:\n{text}"
    return lines[0].split("component 'driver': ")[-1]


def test_validate_and_simulate_refuse_a_bad_archive_with_the_same_message(bad_fmu, tmp_path):
    fmu, name = bad_fmu
    done = cli("validate", fmu)
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"{fmu}: valid" not in done.stdout
    message = refusal(done.stdout + done.stderr, fmu, name)

    fmus = {n: BUILT / f"{n}.fmu" for n in PLANT} | {"Driver": fmu}
    ssd = system_on("sbw_plant_python.ssd", fmus, tmp_path)  # the bad Driver.fmu beside it, as source="Driver.fmu"
    done = cli("simulate", ssd, "--stop-time", "0.01", "--output", tmp_path / "r.csv")
    assert done.returncode == 2, done.stdout + done.stderr
    assert refusal(done.stderr, fmu, name) == message
    assert not (tmp_path / "r.csv").exists()

    with pytest.raises(UnsafeArchiveError) as exc:
        safe_extract(fmu, tmp_path / "out")
    assert str(exc.value) == message
    assert not (tmp_path / "out").exists() and not (tmp_path / "evil.txt").exists()


def test_validate_keeps_checking_the_other_fmus_and_still_refuses(bad_fmu):
    fmu, name = bad_fmu
    done = cli("validate", BUILT / "VehiclePlant.fmu", fmu)
    assert done.returncode == 2
    assert f"{BUILT / 'VehiclePlant.fmu'}: valid" in done.stdout
    assert f"{fmu}: valid" not in done.stdout
    refusal(done.stdout, fmu, name)


def test_good_fmus_still_validate(tmp_path):
    copy = copy_with(BUILT / "Driver.fmu", tmp_path / "Driver.fmu")  # the entries rewritten, unchanged
    done = cli("validate", BUILT, copy)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count(": valid") == len(list(BUILT.glob("*.fmu"))) + 1
    assert safe_extract(copy, tmp_path / "out") == tmp_path / "out"
    assert (tmp_path / "out" / "modelDescription.xml").is_file()


def test_an_archive_refused_only_while_extracting_is_bad_input_with_nothing_written(tmp_path):
    """An entry whose central directory understates its size passes the check before the run
    and is caught while extracting: that is still bad input (exit 2, nothing written), not an
    FMU that failed to instantiate (it was exit 1 with an empty result written)."""
    import random
    import struct

    fmu = tmp_path / "Driver.fmu"
    with zipfile.ZipFile(BUILT / "Driver.fmu") as zin, zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item))
        zout.writestr("resources/data.bin", random.Random(2).randbytes(300_000))  # the last entry
    data = bytearray(fmu.read_bytes())
    with zipfile.ZipFile(fmu) as zf:
        offset = zf.getinfo("resources/data.bin").header_offset
    central = data.rfind(b"PK\x01\x02")  # the last entry's central directory record
    for at in (offset + 22, central + 24):  # its uncompressed size, local header and central directory
        struct.pack_into("<I", data, at, 1000)
    fmu.write_bytes(bytes(data))
    assert cli("validate", fmu).returncode == 0  # the central directory looks harmless

    fmus = {n: BUILT / f"{n}.fmu" for n in PLANT} | {"Driver": fmu}
    ssd = system_on("sbw_plant_python.ssd", fmus, tmp_path)
    done = cli("simulate", ssd, "--stop-time", "0.01", "--output", tmp_path / "r.csv")
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"{fmu}: archive entry 'resources/data.bin' does not inflate to its declared size and CRC" in done.stderr
    assert "instantiating" not in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Driver.fmu", "fmus", "sbw_plant_python.ssd"]

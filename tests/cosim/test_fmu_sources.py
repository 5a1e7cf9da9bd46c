"""FMU sources stay inside the system: an ``.ssp`` loads FMUs only from inside itself, a bare
``.ssd`` only from its folder and below (or the checkout's build/fmus); an absolute path, ``..``
above the top or a symlink out is refused, naming the component, the source and the line, unless
the caller allows it (``allow_outside_sources=True``, ``--allow-outside-fmus``)."""

from __future__ import annotations

import os
import re
import tempfile
import zipfile
from pathlib import Path

import pytest
from session_systems import SYSTEMS, link_fmu
from test_cli import cli

from sim_harness.cosim.ssp import ALLOW_OUTSIDE_ENV, FMU_DIRS_ENV, SystemDefinitionError, load_system

SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="one"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription">
  <ssd:System name="one">
    <ssd:Elements>
      <ssd:Component name="driver" type="application/x-fmu-sharedlibrary" source="{source}"/>
    </ssd:Elements>
  </ssd:System>
</ssd:SystemStructureDescription>
"""
LINE = 6  # the Component element's line in SSD


def ssd_with(folder: Path, source: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "one.ssd"
    path.write_text(SSD.format(source=source), encoding="utf-8")
    return path


def ssp_with(path: Path, source: str) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", SSD.format(source=source))
    return path


def refusal(path: Path, **kwargs) -> str:
    with pytest.raises(SystemDefinitionError) as info:
        load_system(path, **kwargs)
    (msg,) = info.value.problems
    return msg


@pytest.fixture
def driver(plant_fmus, tmp_path) -> Path:
    """A Driver FMU outside the systems' folders (``tmp_path/elsewhere``)."""
    return link_fmu(plant_fmus["Driver"], tmp_path / "elsewhere")


def simulate_refused_unless_allowed(ssd: Path, message: str, out: Path) -> None:
    """``sbw-fusion simulate`` refuses ``ssd`` (exit 2, ``message``, nothing written) and runs it
    with ``--allow-outside-fmus``."""
    done = cli("simulate", ssd, "--stop-time", "0.01", "--output", out)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr
    assert not out.exists()
    done = cli("simulate", ssd, "--stop-time", "0.01", "--output", out, "--allow-outside-fmus")
    assert done.returncode == 0, done.stderr
    assert out.is_file()


def test_an_ssp_pointing_outside_itself_is_refused(driver, tmp_path):
    above = "../" + os.path.relpath(driver, tempfile.gettempdir())  # from the folder it is extracted to
    for source, reason in ((str(driver), "an absolute path"), (above, "'..' above the top")):
        ssp = ssp_with(tmp_path / "evil.ssp", source)
        msg = refusal(ssp)
        assert msg == (f"{ssp}!SystemStructure.ssd:{LINE}: component 'driver': FMU source '{source}' is outside the "
                       f"archive ({reason}); an .ssp loads FMUs only from inside itself; to load it anyway pass "
                       "allow_outside_sources=True (command line: --allow-outside-fmus)")
        with load_system(ssp, allow_outside_sources=True) as system:  # asked for: loaded
            assert system.component("driver").fmu == driver.resolve()


def test_an_ssd_pointing_above_its_folder_is_refused(driver, tmp_path, monkeypatch):
    folder = tmp_path / "system"
    for source, reason in (("../elsewhere/Driver.fmu", "'..' above the top"),
                           ("fmus/../../elsewhere/Driver.fmu", "'..' above the top"),
                           (str(driver), "an absolute path"), ("file:///etc/x.fmu", "a drive letter or URI scheme")):
        ssd = ssd_with(folder, source)
        msg = refusal(ssd)
        assert msg.startswith(f"{ssd}:{LINE}: component 'driver': FMU source '{source}' is outside the folder of "
                              f"the .ssd ({folder}) ({reason}); an .ssd loads FMUs only from its folder and below")
        assert "allow_outside_sources=True" in msg and "--allow-outside-fmus" in msg
    ssd = ssd_with(folder, "../elsewhere/Driver.fmu")
    assert load_system(ssd, allow_outside_sources=True).component("driver").fmu == driver.resolve()
    monkeypatch.setenv(ALLOW_OUTSIDE_ENV, "1")  # what --allow-outside-fmus sets for run, paper, sweep
    assert load_system(ssd).component("driver").fmu == driver.resolve()


def test_a_symlink_out_of_the_folder_is_refused(driver, tmp_path):
    folder = tmp_path / "system"
    folder.mkdir()
    (folder / "fmus").symlink_to(driver.parent)
    msg = refusal(ssd_with(folder, "fmus/Driver.fmu"))
    assert f"FMU source 'fmus/Driver.fmu' is outside the folder of the .ssd ({folder}) (it resolves to {driver} " \
           "through a symlink)" in msg


def test_sources_inside_the_folder_are_fine(driver, tmp_path):
    folder = tmp_path / "system"
    link_fmu(driver, folder / "fmus")
    for source in ("fmus/Driver.fmu", "./fmus/../fmus/Driver.fmu"):
        assert load_system(ssd_with(folder, source)).component("driver").fmu == folder / "fmus" / "Driver.fmu"


def test_no_fmu_outside_is_even_read(driver, tmp_path):
    """A refused FMU is not opened: a broken file outside gives only the refusal."""
    (tmp_path / "elsewhere" / "Broken.fmu").write_bytes(b"not a zip")
    msg = refusal(ssd_with(tmp_path / "system", "../elsewhere/Broken.fmu"))
    assert "is outside the folder" in msg and "zip" not in msg


def test_the_repository_systems_load_from_the_trusted_build_folder(monkeypatch):
    system = load_system(SYSTEMS / "sbw_plant.ssd", check_fmus=False)  # ../build/fmus: the checkout's own
    assert system.component("driver").fmu == (SYSTEMS.parent / "build" / "fmus" / "DriverNative.fmu").resolve()
    monkeypatch.setenv(FMU_DIRS_ENV, "")  # trust no folder: ../build/fmus is then outside
    with pytest.raises(SystemDefinitionError) as info:
        load_system(SYSTEMS / "sbw_plant.ssd", check_fmus=False)
    assert len(info.value.problems) == 3
    assert all(re.search(r"sbw_plant\.ssd:\d+: component '\w+': FMU source '\.\./build/fmus/\w+\.fmu' is outside", m)
               for m in info.value.problems), info.value.problems


def test_cli_refuses_an_outside_fmu_unless_allowed(driver, tmp_path):
    ssd = ssd_with(tmp_path / "system", "../elsewhere/Driver.fmu")
    simulate_refused_unless_allowed(ssd, f"{ssd}:{LINE}: component 'driver': FMU source '../elsewhere/Driver.fmu' "
                                    "is outside", tmp_path / "r.csv")

    scenario = tmp_path / "s.toml"
    scenario.write_text(f'name = "outside"\nsystem = "{ssd}"\nstop_time = 0.01\n', encoding="utf-8")
    done = cli("run", scenario, "--out", tmp_path / "run", "--no-report")
    assert done.returncode == 2 and "FMU source '../elsewhere/Driver.fmu' is outside" in done.stderr
    done = cli("run", scenario, "--out", tmp_path / "run", "--no-report", "--allow-outside-fmus")
    assert done.returncode == 0, done.stderr


# ------------------------------------------------------------- parameter files

BOUND = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="one"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription">
  <ssd:System name="one">
    <ssd:Elements>
      <ssd:Component name="driver" type="application/x-fmu-sharedlibrary" source="{source}">
        <ssd:ParameterBindings>
          <ssd:ParameterBinding source="{ssv}"/>
        </ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
  </ssd:System>
</ssd:SystemStructureDescription>
"""
BINDING_LINE = 8  # the ParameterBinding element's line in BOUND
SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet version="1.0" name="speed" xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">
  <ssv:Parameters>
    <ssv:Parameter name="target_speed"><ssv:Real value="{speed}"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
"""


def bound_ssd(folder: Path, driver: Path, ssv: str) -> Path:
    """An .ssd in ``folder`` with ``driver`` linked beside it and a binding to ``ssv``."""
    link_fmu(driver, folder / "fmus")
    path = folder / "one.ssd"
    path.write_text(BOUND.format(source="fmus/Driver.fmu", ssv=ssv), encoding="utf-8")
    return path


def write_ssv(path: Path, speed: float = 12.5) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(SSV.format(speed=speed), encoding="utf-8")
    return path


def test_a_parameter_file_outside_the_system_is_refused_and_not_read(driver, tmp_path):
    """A ParameterBinding's source read any file (/etc/passwd, ../../x.ssv) while FMU sources
    were confined: it is confined the same way, and a refused file is not opened."""
    folder = tmp_path / "system"
    outside = write_ssv(tmp_path / "x.ssv")
    for ssv, reason in (("/etc/passwd", "an absolute path"), ("../x.ssv", "'..' above the top"),
                        ("params/../../x.ssv", "'..' above the top"),
                        ("file:///etc/passwd", "a drive letter or URI scheme")):
        ssd = bound_ssd(folder, driver, ssv)
        msg = refusal(ssd)
        assert msg == (f"{ssd}:{BINDING_LINE}: component 'driver': parameter file source '{ssv}' is outside the folder "
                       f"of the .ssd ({folder}) ({reason}); an .ssd loads parameter files only from its folder and "
                       f"below or from {Path(__file__).resolve().parents[2] / 'build' / 'fmus'} (SBW_FMU_DIRS); to "
                       "load it anyway pass allow_outside_sources=True (command line: --allow-outside-fmus)")
        assert "not well-formed" not in msg  # /etc/passwd was not parsed
    ssd = bound_ssd(folder, driver, "../x.ssv")
    with load_system(ssd, allow_outside_sources=True) as system:  # asked for: read
        assert system.component("driver").parameters["target_speed"].value == 12.5
    assert outside.is_file()


def test_a_parameter_file_through_a_symlink_out_is_refused(driver, tmp_path):
    folder = tmp_path / "system"
    write_ssv(tmp_path / "elsewhere" / "x.ssv")
    (folder / "params").parent.mkdir(parents=True, exist_ok=True)
    (folder / "params").symlink_to(tmp_path / "elsewhere")
    msg = refusal(bound_ssd(folder, driver, "params/x.ssv"))
    assert f"parameter file source 'params/x.ssv' is outside the folder of the .ssd ({folder}) (it resolves to " \
           f"{tmp_path / 'elsewhere' / 'x.ssv'} through a symlink)" in msg


def test_parameter_files_inside_the_system_or_a_trusted_folder_are_read(driver, tmp_path, monkeypatch):
    folder = tmp_path / "system"
    write_ssv(folder / "params" / "p.ssv", 14.0)
    for ssv in ("params/p.ssv", "./params/../params/p.ssv"):
        with load_system(bound_ssd(folder, driver, ssv)) as system:
            assert system.component("driver").parameters["target_speed"].value == 14.0
    write_ssv(tmp_path / "trusted" / "t.ssv", 16.0)
    monkeypatch.setenv(FMU_DIRS_ENV, str(tmp_path / "trusted"))  # the FMUs' trusted folders: the same
    with load_system(bound_ssd(folder, driver, str(tmp_path / "trusted" / "t.ssv"))) as system:
        assert system.component("driver").parameters["target_speed"].value == 16.0
    monkeypatch.setenv(ALLOW_OUTSIDE_ENV, "1")  # the FMUs' flag: the same
    monkeypatch.setenv(FMU_DIRS_ENV, "")
    with load_system(bound_ssd(folder, driver, str(tmp_path / "trusted" / "t.ssv"))) as system:
        assert system.component("driver").parameters["target_speed"].value == 16.0


def test_an_ssp_reads_parameter_files_only_from_inside_itself(driver, tmp_path):
    outside = write_ssv(tmp_path / "x.ssv")
    ssp = tmp_path / "bound.ssp"
    with zipfile.ZipFile(ssp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", BOUND.format(source="resources/Driver.fmu", ssv=str(outside)))
        zf.write(driver, "resources/Driver.fmu")
        zf.writestr("resources/p.ssv", SSV.format(speed=15.0))
    msg = refusal(ssp)
    assert msg == (f"{ssp}!SystemStructure.ssd:{BINDING_LINE}: component 'driver': parameter file source "
                   f"'{outside}' is outside the archive (an absolute path); an .ssp loads parameter files only from "
                   "inside itself; to load it anyway pass allow_outside_sources=True (command line: "
                   "--allow-outside-fmus)")
    with zipfile.ZipFile(ssp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", BOUND.format(source="resources/Driver.fmu", ssv="resources/p.ssv"))
        zf.write(driver, "resources/Driver.fmu")
        zf.writestr("resources/p.ssv", SSV.format(speed=15.0))
    with load_system(ssp) as system:
        assert system.component("driver").parameters["target_speed"].value == 15.0


def test_cli_refuses_an_outside_parameter_file_unless_allowed(driver, tmp_path):
    write_ssv(tmp_path / "x.ssv")
    ssd = bound_ssd(tmp_path / "system", driver, "../x.ssv")
    simulate_refused_unless_allowed(ssd, f"{ssd}:{BINDING_LINE}: component 'driver': parameter file source '../x.ssv' "
                                    "is outside", tmp_path / "r.csv")

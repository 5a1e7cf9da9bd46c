"""Packing an .ssd into an .ssp (sim_harness.cosim.pack): the archive's layout against SSP 1.0's
rules, its references, and how it is written (whole or not at all).

The system is systems/sbw_plant_python.ssd on this session's FMUs (``plant_ssd``). What the archive
must be is checked against the SSP 1.0 text ("System Structure Package"): a zip archive with
``SystemStructure.ssd`` at its root, entries stored or deflated, no encryption, nothing that
needs a zip reader newer than version 2.0, the referenced files under ``resources/`` with
relative URIs to them; and against the files themselves (each FMU entry byte for byte the file).
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path

import pytest
from lxml import etree
from session_systems import link_fmu, variant_of

import sim_harness.cosim.pack as pack
from sim_harness.cosim.pack import PackError, archive_identity, pack_ssp, partial_files, safe_entry_name
from sim_harness.cosim.ssp import NS, SystemDefinitionError, load_system, parameter_values

RACK_BINDING = """<ssd:ParameterBinding>
            <ssd:ParameterValues>
              <ssv:ParameterSet version="1.0" name="rack_seeds">
                <ssv:Parameters>
                  <ssv:Parameter name="noise_seed"><ssv:Integer value="2"/></ssv:Parameter>
                </ssv:Parameters>
              </ssv:ParameterSet>
            </ssd:ParameterValues>
          </ssd:ParameterBinding>"""
SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet version="1.0" name="{name}" xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">
  <ssv:Parameters>
    <ssv:Parameter name="{parameter}"><ssv:Integer value="{value}"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
"""


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def ssd_of(archive: Path):
    with zipfile.ZipFile(archive) as zf:
        return etree.fromstring(zf.read("SystemStructure.ssd"))


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture
def with_ssv_files(plant_ssd, tmp_path) -> Path:
    """sbw_plant.ssd with the rack's seed in an .ssv file (params/a/seeds.ssv) and an extra binding of
    the vehicle's road seed in another file of the same name (params/b/seeds.ssv), after its inline one."""
    folder = tmp_path / "system"
    for sub, name, parameter, value in (("a", "rack_seeds", "noise_seed", 2), ("b", "road", "road_seed", 7)):
        (folder / "params" / sub).mkdir(parents=True)
        (folder / "params" / sub / "seeds.ssv").write_text(SSV.format(name=name, parameter=parameter, value=value),
                                                           encoding="utf-8")
    text = plant_ssd.read_text(encoding="utf-8")
    assert RACK_BINDING in text
    text = text.replace(RACK_BINDING, '<ssd:ParameterBinding source="params/a/seeds.ssv"/>')
    inline_vehicle_end = "</ssd:ParameterBinding>\n        </ssd:ParameterBindings>"
    assert text.count(inline_vehicle_end) == 1
    text = text.replace(inline_vehicle_end, '</ssd:ParameterBinding>\n          '
                        '<ssd:ParameterBinding source="params/b/seeds.ssv"/>\n        </ssd:ParameterBindings>')
    return variant_of(plant_ssd, folder, text, "with_ssv.ssd")


# --- the archive ------------------------------------------------------------------------------

def test_the_archive_follows_the_ssp_packaging_rules(plant_ssd, plant_fmus, tmp_path):
    packed = pack_ssp(plant_ssd, tmp_path / "plant.ssp")
    with zipfile.ZipFile(packed.path) as zf:
        infos = zf.infolist()
        names = [i.filename for i in infos]
        assert names[0] == "SystemStructure.ssd"
        assert sorted(names[1:]) == ["resources/Driver.fmu", "resources/SbwRackActuator.fmu",
                                     "resources/VehiclePlant.fmu"]
        for info in infos:
            assert info.compress_type in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED), info.filename
            assert info.extract_version <= 20, info.filename  # "version needed to extract" at most 2.0
            assert not info.flag_bits & 0x1, info.filename  # not encrypted
            assert info.filename.isascii() and not info.flag_bits & 0x800, info.filename  # ASCII names, EFS clear
        for name in names[1:]:  # every FMU byte for byte, stored (an FMU is a zip already)
            assert zf.getinfo(name).compress_type == zipfile.ZIP_STORED
            assert sha256(zf.read(name)) == sha256(plant_fmus[Path(name).stem].read_bytes())
        assert zf.comment == b"sbw-fusion pack: system 'sbw_plant_python'"
    assert packed.system == "sbw_plant_python" and [n for n, _ in packed.entries] == names
    assert archive_identity(packed.path) == "sbw_plant_python" and archive_identity(plant_ssd) is None


def test_the_archive_holds_the_ssd_with_its_sources_pointing_into_it(plant_ssd, tmp_path):
    """Only the sources change: the rest of the document (bindings, connections, experiment) is the .ssd's."""
    packed = pack_ssp(plant_ssd, tmp_path / "plant.ssp")
    root = ssd_of(packed.path)
    sources = {c.get("name"): c.get("source") for c in root.iter(f"{{{NS['ssd']}}}Component")}
    assert sources == {"driver": "resources/Driver.fmu", "rack": "resources/SbwRackActuator.fmu",
                       "vehicle": "resources/VehiclePlant.fmu"}
    original = etree.parse(str(plant_ssd)).getroot()
    for el in (root, original):
        for c in el.iter(f"{{{NS['ssd']}}}Component"):
            c.set("source", "-")
        for comment in list(el.iter(etree.Comment)):
            comment.getparent().remove(comment)
    assert etree.tostring(root, method="c14n") == etree.tostring(original, method="c14n")


def test_the_archive_runs_with_the_ssd_s_parameters_and_its_own_fmus(plant_ssd, tmp_path):
    packed = pack_ssp(plant_ssd, tmp_path / "plant.ssp")
    with load_system(packed.path) as archive, load_system(plant_ssd) as ssd:
        assert archive.names == ssd.names and archive.connections == ssd.connections
        assert archive.stop_time == ssd.stop_time == 8.0
        for a, b in zip(archive.components, ssd.components, strict=True):
            assert parameter_values(a) == parameter_values(b)
            assert a.fmu.read_bytes() == b.fmu.read_bytes()
            assert a.fmu.parent.name == "resources" and archive._tmpdir.name in str(a.fmu)


def test_parameter_files_are_packed_once_each_and_their_bindings_point_at_them(with_ssv_files, tmp_path):
    packed = pack_ssp(with_ssv_files, tmp_path / "plant.ssp")
    names = [n for n, _ in packed.entries]
    assert "resources/seeds.ssv" in names and "resources/vehicle/seeds.ssv" in names  # same name, two files
    root = ssd_of(packed.path)
    bindings = {c.get("name"): [b.get("source") for b in c.iter(f"{{{NS['ssd']}}}ParameterBinding")]
                for c in root.iter(f"{{{NS['ssd']}}}Component")}
    assert bindings == {"driver": [], "rack": ["resources/seeds.ssv"], "vehicle": [None, "resources/vehicle/seeds.ssv"]}
    with zipfile.ZipFile(packed.path) as zf:
        assert zf.read("resources/seeds.ssv") == (with_ssv_files.parent / "params/a/seeds.ssv").read_bytes()
        assert zf.read("resources/vehicle/seeds.ssv") == (with_ssv_files.parent / "params/b/seeds.ssv").read_bytes()
    with load_system(packed.path) as archive:
        assert parameter_values(archive.component("rack")) == {"noise_seed": 2}
        # SSP: a later binding takes priority over an earlier one of the same parameter
        assert parameter_values(archive.component("vehicle")) == {"sensor_seed": 1, "road_seed": 7}


def test_one_fmu_used_twice_is_packed_once_and_two_of_one_name_apart(plant_ssd, plant_fmus, tmp_path):
    """Two components of the same FMU file share its entry; another file of the same name (compared without
    case) goes under the component's name."""
    folder = tmp_path / "system"
    other = link_fmu(plant_fmus["Driver"], folder / "other")
    other.rename(other.with_name("driver.FMU"))
    text = plant_ssd.read_text(encoding="utf-8").replace('source="fmus/Driver.fmu"', 'source="other/driver.FMU"')
    ssd = variant_of(plant_ssd, folder, text, "two.ssd")
    packed = pack_ssp(ssd, tmp_path / "two.ssp")
    fmus = [n for n, _ in packed.entries if n.lower().endswith(".fmu")]
    assert fmus == ["resources/driver.FMU", "resources/SbwRackActuator.fmu", "resources/VehiclePlant.fmu"]
    # a third component on the vehicle's FMU, and a Driver.fmu beside the driver.FMU entry
    text = plant_ssd.read_text(encoding="utf-8")
    second = text.split('<ssd:Component name="vehicle"', 1)[1].split("</ssd:Component>", 1)[0]
    text = text.replace("</ssd:Elements>", f'<ssd:Component name="vehicle2"{second}</ssd:Component>\n'
                        '      <ssd:Component name="driver2" type="application/x-fmu-sharedlibrary" '
                        'source="other/driver.FMU"/>\n    </ssd:Elements>')
    ssd = variant_of(plant_ssd, folder, text, "three.ssd")
    packed = pack_ssp(ssd, tmp_path / "three.ssp")
    fmus = [n for n, _ in packed.entries if n.lower().endswith(".fmu")]
    assert fmus == ["resources/Driver.fmu", "resources/SbwRackActuator.fmu", "resources/VehiclePlant.fmu",
                    "resources/driver2/driver.FMU"]
    sources = {c.get("name"): c.get("source") for c in ssd_of(packed.path).iter(f"{{{NS['ssd']}}}Component")}
    assert sources["vehicle2"] == sources["vehicle"] == "resources/VehiclePlant.fmu"
    with load_system(packed.path) as archive:
        assert archive.names == ["driver", "rack", "vehicle", "vehicle2", "driver2"]


def test_entry_names_read_the_same_as_paths_and_uris():
    assert safe_entry_name("My Plant (v2)%.fmu") == "My_Plant__v2__.fmu"
    assert safe_entry_name("..") == "_" and safe_entry_name("a.b-c_1") == "a.b-c_1"
    assert safe_entry_name("Größe.fmu") == "Gr__e.fmu"


def test_packing_twice_gives_the_same_bytes(plant_ssd, tmp_path):
    a = pack_ssp(plant_ssd, tmp_path / "a.ssp").path.read_bytes()
    b = pack_ssp(plant_ssd, tmp_path / "b.ssp").path.read_bytes()
    assert a == b


def test_resources_of_the_caller_are_added_and_checked(plant_ssd, tmp_path):
    seen = []

    def resources(system):
        seen.append(system.names)
        return {"resources/tables/x.csv": b"a,b\n1,2\n"}

    packed = pack_ssp(plant_ssd, tmp_path / "plant.ssp", resources=resources)
    assert seen == [["driver", "rack", "vehicle"]]
    with zipfile.ZipFile(packed.path) as zf:
        assert zf.read("resources/tables/x.csv") == b"a,b\n1,2\n"
    for name in ("tables/x.csv", "resources/../x.csv", "resources/a b.csv", "resources"):
        with pytest.raises(PackError, match="allowed resources/<name>"):
            pack_ssp(plant_ssd, tmp_path / "bad.ssp", resources={name: b""})
    with pytest.raises(ValueError, match="given twice"):  # one file where the names differ only in case
        pack_ssp(plant_ssd, tmp_path / "bad.ssp", resources={"resources/a.csv": b"", "resources/A.csv": b""})
    packed = pack_ssp(plant_ssd, tmp_path / "aside.ssp", resources={"resources/Driver.fmu": b"mine"})
    assert "resources/driver/Driver.fmu" in [n for n, _ in packed.entries]  # the FMU steps aside
    assert not (tmp_path / "bad.ssp").exists() and leftovers(tmp_path) == []


# --- bad input: refused, nothing written ----------------------------------------------------------

def test_bad_input_is_refused_before_anything_is_written(plant_ssd, tmp_path):
    with pytest.raises(PackError, match=r"plant\.ssp: allowed an \.ssd file \(an \.ssp archive is packed already\)"):
        pack_ssp(tmp_path / "plant.ssp", tmp_path / "out.ssp")
    with pytest.raises(PackError, match=r"out\.zip: the archive's name must end in \.ssp"):
        pack_ssp(plant_ssd, tmp_path / "out.zip")
    with pytest.raises(FileNotFoundError, match="nowhere.ssd does not exist"):
        pack_ssp(tmp_path / "nowhere.ssd", tmp_path / "out.ssp")
    text = plant_ssd.read_text(encoding="utf-8").replace('source="fmus/Driver.fmu"', 'source="fmus/Drver.fmu"')
    with pytest.raises(SystemDefinitionError, match="Drver.fmu does not exist"):
        pack_ssp(variant_of(plant_ssd, tmp_path / "bad", text), tmp_path / "out.ssp")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad"]


# --- written whole or not at all -------------------------------------------------------------------

@pytest.fixture
def previous(tmp_path) -> Path:
    path = tmp_path / "out" / "plant.ssp"
    path.parent.mkdir()
    path.write_bytes(b"the previous archive")
    return path


@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()])
def test_a_failed_write_leaves_the_previous_archive_and_no_temporary_file(plant_ssd, previous, monkeypatch, error):
    real = pack._write_archive

    def fail_midway(fh, *args):
        real(fh, *args)
        fh.flush()
        assert fh.tell() > 1_000_000  # most of the archive is on disk
        raise error

    monkeypatch.setattr(pack, "_write_archive", fail_midway)
    with pytest.raises(type(error)):
        pack_ssp(plant_ssd, previous)
    assert previous.read_bytes() == b"the previous archive"
    assert sorted(p.name for p in previous.parent.iterdir()) == ["plant.ssp"]


def test_an_archive_that_does_not_read_back_as_the_system_is_not_renamed(plant_ssd, previous, monkeypatch):
    monkeypatch.setattr(pack, "_same_system", lambda packed, original, label: [f"{label}: the connections differ"])
    with pytest.raises(PackError, match=r"does not read back as the system it was packed from; nothing was "
                                        r"written:\n  .*plant\.ssp!SystemStructure\.ssd: the connections differ"):
        pack_ssp(plant_ssd, previous)
    assert previous.read_bytes() == b"the previous archive"
    assert sorted(p.name for p in previous.parent.iterdir()) == ["plant.ssp"]


def test_the_temporary_file_is_new_and_never_a_symlink_planted_at_its_name(plant_ssd, previous, monkeypatch,
                                                                            tmp_path):
    """O_CREAT | O_EXCL | O_NOFOLLOW: a symlink (or file) at the temporary name is not written through;
    the next name is taken instead."""
    victim = tmp_path / "victim"
    victim.write_bytes(b"not to be overwritten")
    names = iter(["aaaaaaaaaaaa", "bbbbbbbbbbbb", "cccccccccccc"])
    monkeypatch.setattr(pack.secrets, "token_hex", lambda n: next(names))
    planted = previous.parent / ".plant.ssp.aaaaaaaaaaaa.partial.ssp"
    os.symlink(victim, planted)
    (previous.parent / ".plant.ssp.bbbbbbbbbbbb.partial.ssp").write_bytes(b"someone else's")
    packed = pack_ssp(plant_ssd, previous)
    assert victim.read_bytes() == b"not to be overwritten"
    assert planted.is_symlink() and (previous.parent / ".plant.ssp.bbbbbbbbbbbb.partial.ssp").read_bytes() == \
        b"someone else's"
    assert not (previous.parent / ".plant.ssp.cccccccccccc.partial.ssp").exists()  # renamed to the archive
    assert zipfile.is_zipfile(packed.path)
    assert partial_files(previous) == sorted([planted, previous.parent / ".plant.ssp.bbbbbbbbbbbb.partial.ssp"])


def test_a_symlink_at_the_destination_is_replaced_not_followed(plant_ssd, tmp_path):
    victim = tmp_path / "victim"
    victim.write_bytes(b"not to be overwritten")
    dest = tmp_path / "plant.ssp"
    os.symlink(victim, dest)
    pack_ssp(plant_ssd, dest)
    assert not dest.is_symlink() and zipfile.is_zipfile(dest)
    assert victim.read_bytes() == b"not to be overwritten"

"""SSP systems: reading systems/sbw_plant.ssd and .ssp archives, and refusing bad ones.

Every bad system must be refused before any FMU is instantiated, with a message that names the
file (and line) and the element; ``no_instances`` makes instantiation fail the test.
"""

from __future__ import annotations

import re
import stat
import zipfile
from pathlib import Path

import numpy as np
import pytest
from session_systems import SYSTEMS, variant_of

import sim_harness.cosim.instances as instances
from sim_harness.cosim.archive import UnsafeArchiveError, check_archive, safe_extract
from sim_harness.cosim.master import Component, Connection, SystemDefinitionError, simulate, simulate_system
from sim_harness.cosim.pack import pack_ssp
from sim_harness.cosim.ssp import load_system
from sim_harness.studies.bench import PLANT_CONNECTIONS, run_plant

SEEDS = {"rack": {"noise_seed": 2}, "vehicle": {"sensor_seed": 1, "road_seed": 3}}


@pytest.fixture
def no_instances(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("an FMU was instantiated")

    monkeypatch.setattr(instances.Instance, "__init__", refuse)


def variant(plant_ssd: Path, tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = plant_ssd.read_text(encoding="utf-8")
    assert text.count(old) >= count, old
    return variant_of(plant_ssd, tmp_path, text.replace(old, new, count))


def problems_of(path: Path) -> list[str]:
    with pytest.raises(SystemDefinitionError) as info:
        load_system(path)
    return info.value.problems


# --- the bench's system -------------------------------------------------------------------

def test_bench_system_reads_as_the_interface_document_says():
    system = load_system(SYSTEMS / "sbw_plant.ssd", check_fmus=False)
    assert system.names == ["driver", "rack", "vehicle"]  # signal-flow (stepping) order
    assert {(c.source, c.source_variable, c.target, c.target_variable) for c in system.connections} == {
        ("driver", "handwheel_angle", "rack", "handwheel_angle"),
        ("vehicle", "rack_force", "rack", "rack_force"),
        ("rack", "steer_angle", "vehicle", "steer_angle"),
        ("driver", "accel_cmd", "vehicle", "accel_cmd"),
        ("vehicle", "x", "driver", "x"), ("vehicle", "y", "driver", "y"),
        ("vehicle", "yaw", "driver", "yaw"), ("vehicle", "vehicle_speed", "driver", "vehicle_speed"),
    }  # docs/fmu-reference.md  # fmt: skip
    assert tuple(system.connections) == PLANT_CONNECTIONS
    assert system.component("vehicle").connectors["feedback_torque_true"].unit == "N.m"
    assert {k: v.value for k, v in system.component("vehicle").parameters.items()} == SEEDS["vehicle"]
    assert system.stop_time == 8.0


def test_bench_system_checks_against_the_built_fmus(plant_ssd):
    system = load_system(plant_ssd)
    assert all(c.fmu.is_file() for c in system.components)


def test_system_run_equals_the_same_bench_built_by_hand(plant_ssd, plant_fmus):
    """simulate_system on the .ssd == simulate on the same components and seeds."""
    with load_system(plant_ssd) as system:
        a = simulate_system(system, 0.3, 1e-3, record=["vehicle.feedback_torque_true", "rack.motor_current"],
                            parameters={"driver.maneuver": "sine", "driver.sine_amplitude": 0.5})
    b = run_plant(plant_fmus["VehiclePlant"].parent, 0.3, 1e-3, driver={"maneuver": "sine", "sine_amplitude": 0.5},
                  record=["vehicle.feedback_torque_true", "rack.motor_current"], **SEEDS)
    assert a.complete and b.complete
    for k in b.columns:
        np.testing.assert_array_equal(a.columns[k], b.columns[k])
    assert a.metadata["seeds"] == {"rack.noise_seed": 2, "vehicle.sensor_seed": 1, "vehicle.road_seed": 3}
    assert a.metadata["system"] == str(plant_ssd)


def test_ssp_archive_runs_like_the_ssd(plant_ssd, tmp_path):
    ssp = pack_ssp(plant_ssd, tmp_path / "sbw_hil.ssp").path
    with zipfile.ZipFile(ssp) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd", "resources/Driver.fmu",
                                         "resources/SbwRackActuator.fmu", "resources/VehiclePlant.fmu"]
    rec = ["vehicle.yaw_rate", "rack.steer_angle"]
    with load_system(ssp) as system:
        extracted = system.components[0].fmu.parent
        a = simulate_system(system, 0.1, 1e-3, record=rec)
    assert not extracted.exists()  # the archive's folder is removed on close
    with load_system(plant_ssd) as system:
        b = simulate_system(system, 0.1, 1e-3, record=rec)
    for k in rec:
        np.testing.assert_array_equal(a.columns[k], b.columns[k])


# --- bad systems, refused before instantiation --------------------------------------------

def test_unknown_component_in_a_connection(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, 'startElement="driver" startConnector="handwheel_angle"',
                   'startElement="drivr" startConnector="handwheel_angle"')
    (msg,) = problems_of(path)
    assert re.search(rf"{re.escape(str(path))}:\d+: connection drivr.handwheel_angle -> rack.handwheel_angle: "
                     r"unknown component 'drivr'", msg), msg


def test_unknown_connector_in_a_connection(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, 'startConnector="rack_force" endElement="rack"',
                   'startConnector="rack_forc" endElement="rack"')
    (msg,) = problems_of(path)
    assert str(path) in msg and "component 'vehicle' has no connector 'rack_forc'" in msg


def test_connector_the_fmu_does_not_have(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, '<ssd:Connector name="motor_current" kind="output">',
                   '<ssd:Connector name="motor_currant" kind="output">')
    (msg,) = problems_of(path)
    assert str(path) in msg and "connector rack.motor_currant" in msg and "has no variable 'motor_currant'" in msg


def test_mismatched_types(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path,
                   '<ssd:Connector name="handwheel_angle" kind="input"><ssc:Real unit="rad"/>',
                   '<ssd:Connector name="handwheel_angle" kind="input"><ssc:Integer/>')
    msgs = problems_of(path)
    assert any("connector rack.handwheel_angle: type Integer but the FMU declares Real" in m for m in msgs), msgs
    assert any("driver.handwheel_angle -> rack.handwheel_angle: types differ (Real -> Integer)" in m
               for m in msgs), msgs
    assert all(str(path) in m for m in msgs)


def test_mismatched_units(plant_ssd, tmp_path, no_instances):
    # the connector says kN where the FMU says N: both the connector and the connection are wrong
    text = plant_ssd.read_text(encoding="utf-8").replace(
        '<ssc:Unit name="N"><ssc:BaseUnit kg="1" m="1" s="-2"/></ssc:Unit>',
        '<ssc:Unit name="N"><ssc:BaseUnit kg="1" m="1" s="-2"/></ssc:Unit>'
        '<ssc:Unit name="kN"><ssc:BaseUnit kg="1" m="1" s="-2" factor="1000"/></ssc:Unit>')
    text = text.replace('<ssd:Connector name="rack_force" kind="input"><ssc:Real unit="N"/>',
                        '<ssd:Connector name="rack_force" kind="input"><ssc:Real unit="kN"/>')
    path = variant_of(plant_ssd, tmp_path, text, "units.ssd")
    msgs = problems_of(path)
    assert any("connector rack.rack_force: unit 'kN' but the FMU declares 'N'" in m for m in msgs), msgs
    assert any("vehicle.rack_force -> rack.rack_force: units differ ('N' -> 'kN')" in m for m in msgs), msgs


def test_input_connected_twice(plant_ssd, tmp_path, no_instances):
    extra = ('<ssd:Connection startElement="vehicle" startConnector="x" endElement="rack" '
             'endConnector="rack_force"/>\n    </ssd:Connections>')
    path = variant(plant_ssd, tmp_path, "</ssd:Connections>", extra)
    msgs = problems_of(path)  # (and the units differ: m -> N)
    (msg,) = [m for m in msgs if "already connected" in m]
    assert msg.startswith(str(path)) and "connection vehicle.x -> rack.rack_force: input rack.rack_force" in msg
    assert re.search(r"\(line \d+\)", msg)


def test_connection_into_an_output(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, 'endElement="driver" endConnector="x"',
                   'endElement="rack" endConnector="steer_angle"')
    msgs = problems_of(path)
    assert any("rack.steer_angle: target has causality 'output', not input" in m for m in msgs), msgs


def test_missing_fmu_file(plant_ssd, plant_fmus, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, 'source="fmus/Driver.fmu"', 'source="nowhere/Driver.fmu"')
    (msg,) = problems_of(path)
    assert str(path) in msg and "component 'driver'" in msg
    assert f"FMU file {tmp_path}/nowhere/Driver.fmu does not exist" in msg


def test_unknown_parameter_and_bad_value(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, '<ssv:Parameter name="road_seed"><ssv:Integer value="3"/>',
                   '<ssv:Parameter name="road_sead"><ssv:Integer value="3"/>')
    (msg,) = problems_of(path)
    assert "parameter vehicle.road_sead" in msg and "has no variable 'road_sead'" in msg
    path = variant(plant_ssd, tmp_path, '<ssv:Parameter name="road_seed"><ssv:Integer value="3"/>',
                   '<ssv:Parameter name="road_seed"><ssv:Real value="3.5"/>')
    (msg,) = problems_of(path)
    assert "parameter vehicle.road_seed: type Real but the FMU declares Integer" in msg


@pytest.mark.parametrize("attribute, message", [
    ('type="text/csv"', "parameter binding of type 'text/csv': only SSP parameter sets "
                        "(application/x-ssp-parameter-set) are supported"),
    ('sourceBase="component"', "parameter binding with sourceBase='component' (a file inside the FMU) is not "
                               "supported; allowed: a source relative to the .ssd"),
])
def test_bindings_the_reader_cannot_read_faithfully_are_refused(plant_ssd, tmp_path, no_instances, attribute,
                                                                message):
    """A binding of another file type, or resolved against the FMU, is refused, not read as an .ssv
    beside the .ssd."""
    path = variant(plant_ssd, tmp_path, "<ssd:ParameterBinding>", f"<ssd:ParameterBinding {attribute}>")
    (msg,) = problems_of(path)
    assert re.search(rf"{re.escape(str(path))}:\d+: component 'rack': {re.escape(message)}", msg), msg


def test_schema_violation_names_the_line(plant_ssd, tmp_path, no_instances):
    path = variant(plant_ssd, tmp_path, 'kind="input"', 'kind="sideways"')
    msgs = problems_of(path)
    assert msgs and all(re.match(rf"{re.escape(str(path))}:\d+: SSP 1.0 schema: ", m) for m in msgs), msgs


def test_all_problems_are_reported_at_once(plant_ssd, tmp_path, no_instances):
    text = plant_ssd.read_text(encoding="utf-8")
    text = text.replace('endConnector="handwheel_angle"/>', 'endConnector="handwheel_angl"/>')
    text = text.replace('startConnector="yaw" endElement="driver"', 'startConnector="yaww" endElement="driver"')
    path = variant_of(plant_ssd, tmp_path, text, "many.ssd")
    assert len(problems_of(path)) == 2


def test_master_checks_connections_parameters_and_records_before_instantiating(plant_fmus, no_instances):
    comps = [Component("vehicle", plant_fmus["VehiclePlant"], {"mu": "slippery", "nope": 1}),
             Component("rack", plant_fmus["SbwRackActuator"])]
    conns = [Connection("vehicle", "rack_force", "rack", "rack_force"),
             Connection("vehicle", "x", "rack", "rack_force"),  # driven twice
             Connection("rack", "steer_angle", "vehicle", "rack_force"),  # into an output
             Connection("vehicle", "yaw", "rack", "steer_angle")]  # into an output, units differ
    with pytest.raises(SystemDefinitionError) as info:
        simulate(comps, conns, 1.0, 1e-3, record=["vehicle.nothing", "rack"], where="bench.py")
    msgs = info.value.problems
    expected = [
        "bench.py: connection vehicle.x -> rack.rack_force: input rack.rack_force is already driven by "
        "vehicle.rack_force -> rack.rack_force",
        "bench.py: connection rack.steer_angle -> vehicle.rack_force: target has causality 'output', not input",
        "bench.py: connection rack.steer_angle -> vehicle.rack_force: units differ ('rad' -> 'N'); "
        "no unit conversion is done",
        "bench.py: connection vehicle.x -> rack.rack_force: units differ ('m' -> 'N'); no unit conversion is done",
        "bench.py: connection vehicle.yaw -> rack.steer_angle: target has causality 'output', not input",
        "bench.py: parameter vehicle.mu (Real): 'slippery' is not a number",
        "bench.py: parameter vehicle.nope: component 'vehicle' (VehiclePlant) has no variable 'nope'",
        "bench.py: record 'vehicle.nothing': component 'vehicle' (VehiclePlant) has no variable 'nothing'",
        "bench.py: record 'rack': not of the form component.variable",
    ]
    assert sorted(msgs) == sorted(expected), msgs


# --- archives -----------------------------------------------------------------------------

def evil_zip(path: Path, name: str, symlink: bool = False) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
        info = zipfile.ZipInfo(name)
        if symlink:
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(info, "/etc/passwd" if symlink else "gotcha")
    return path


@pytest.mark.parametrize("name", ["../escape.txt", "resources/../../escape.txt", "/abs/escape.txt",
                                  "C:/escape.txt", "resources\\..\\..\\escape.txt"])
def test_zip_slip_is_refused(tmp_path, name):
    fmu = evil_zip(tmp_path / "evil.fmu", name)
    with pytest.raises(UnsafeArchiveError, match=re.escape(f"{fmu}: archive entry '{name}' escapes")):
        check_archive(fmu)
    with pytest.raises(UnsafeArchiveError):
        safe_extract(fmu, tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (tmp_path / "escape.txt").exists()


def test_symlink_entries_are_refused(tmp_path):
    fmu = evil_zip(tmp_path / "link.fmu", "resources/passwd", symlink=True)
    with pytest.raises(UnsafeArchiveError, match="symlink"):
        check_archive(fmu)


def test_inner_dotdot_that_stays_inside_is_fine(tmp_path):
    fmu = evil_zip(tmp_path / "ok.fmu", "resources/a/../b.txt")
    assert "resources/a/../b.txt" in check_archive(fmu)


def test_zip_slip_fmu_in_a_system_is_refused_before_instantiation(plant_ssd, plant_fmus, tmp_path, no_instances):
    evil = tmp_path / "Driver.fmu"
    with zipfile.ZipFile(plant_fmus["Driver"]) as src, zipfile.ZipFile(evil, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr("resources/../../../pwned.py", "raise SystemExit")
    path = variant(plant_ssd, tmp_path, 'source="fmus/Driver.fmu"', 'source="Driver.fmu"')  # evil, beside it
    (msg,) = problems_of(path)
    assert "component 'driver'" in msg and "archive entry 'resources/../../../pwned.py' escapes" in msg
    with pytest.raises(SystemDefinitionError, match="escapes"):
        simulate([Component("driver", evil)], [], 1.0, 1e-3)


def test_zip_slip_ssp_archive_is_refused(tmp_path):
    ssp = evil_zip(tmp_path / "evil.ssp", "../../SystemStructure.ssd")
    with pytest.raises(SystemDefinitionError, match=r"evil\.ssp: archive entry '../../SystemStructure.ssd' escapes"):
        load_system(ssp)

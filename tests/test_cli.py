"""The ``sbw-fusion`` command line, run as a user runs it (a subprocess), and its result files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from session_systems import source_for, variant_of

from sim_harness.cosim.master import file_sha256
from sim_harness.cosim.results import read_result

REPO = Path(__file__).resolve().parents[1]
ENTRY = Path(sys.executable).parent / "sbw-fusion"


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    command = [str(ENTRY)] if ENTRY.is_file() else [sys.executable, "-m", "sim_harness.cli"]
    done = subprocess.run(command + [str(a) for a in args], capture_output=True, text=True, timeout=300,
                          cwd=cwd or REPO)
    print(done.stdout, done.stderr)
    assert done.returncode >= 0, f"killed by signal {-done.returncode}"
    return done


def test_entry_point_is_installed():
    assert ENTRY.is_file(), "pip install -e . should install the sbw-fusion script"


def test_simulate_writes_csv_and_parquet_with_metadata(plant_ssd, plant_fmus, tmp_path):
    rec = ["vehicle.yaw_rate", "rack.steer_angle", "driver.handwheel_angle"]
    args = ["simulate", plant_ssd, "--stop-time", "0.2", "--step", "0.001", "--record", *rec,
            "--set", "driver.maneuver=sine", "--set", "driver.sine_amplitude=0.5", "--set", "driver.sine_start_time=0"]
    done = cli(*args, "--output", tmp_path / "r.csv")
    assert done.returncode == 0
    assert "201 rows, 0.2 s simulated" in done.stdout
    assert (tmp_path / "r.csv").read_text().splitlines()[0] == "time," + ",".join(rec)
    csv_cols, meta = read_result(tmp_path / "r.csv")
    assert meta["complete"] is True and meta["error"] is None
    assert meta["columns"] == ["time", *rec]
    assert meta["units"]["vehicle.yaw_rate"] == "rad/s" and meta["units"]["time"] == "s"
    assert meta["seeds"] == {"rack.noise_seed": 2, "vehicle.sensor_seed": 1, "vehicle.road_seed": 3}
    assert meta["components"]["driver"]["parameters"] == {"maneuver": "sine", "sine_amplitude": 0.5,
                                                          "sine_start_time": 0.0}
    for name, fmu in (("vehicle", "VehiclePlant"), ("rack", "SbwRackActuator"), ("driver", "Driver")):
        assert meta["components"][name]["sha256"] == file_sha256(plant_fmus[fmu])
    assert {"fmpy", "numpy", "pythonfmu", "python"} <= set(meta["versions"])
    np.testing.assert_array_equal(csv_cols["time"], np.arange(201) * 1e-3)

    done = cli(*args, "--output", tmp_path / "r.parquet")
    assert done.returncode == 0
    pq_cols, pq_meta = read_result(tmp_path / "r.parquet")
    assert list(pq_cols) == ["time", *rec]
    for k in pq_cols:  # same inputs and seeds -> the same numbers, and CSV keeps all 17 digits
        np.testing.assert_array_equal(pq_cols[k], csv_cols[k])
    assert np.ptp(pq_cols["driver.handwheel_angle"]) > 0.1
    assert pq_meta["components"] == meta["components"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.meta.json", "r.parquet"]  # no temp files


def test_simulate_defaults_come_from_the_system_and_the_fmus(plant_ssd, tmp_path):
    done = cli("simulate", plant_ssd, "--stop-time", "0.05", "--output", tmp_path / "r.parquet")
    assert done.returncode == 0
    cols, meta = read_result(tmp_path / "r.parquet")
    assert meta["step_size"] == 0.001  # the FMUs' default experiment step
    assert "vehicle.feedback_torque_true" in cols and "rack.motor_current" in cols  # every output
    assert len(cols["time"]) == 51


@pytest.mark.parametrize("args, message", [
    (["--output", "r.txt"], "--output r.txt: extension '.txt' is not supported; allowed .csv, .parquet"),
    (["--output", "r.csv", "--step", "0"], "step_size = 0.0 s: allowed (0, inf) s"),
    (["--output", "r.csv", "--stop-time", "0.0105"], "is not a positive multiple of step_size"),
    (["--output", "r.csv", "--set", "vehicle.mu=-1"],
     "sbw_plant_python.ssd: parameter vehicle.mu (Real): -1.0 is outside the range the FMU declares for it: "
     "allowed (0.0, 1.5]"),
    (["--output", "r.csv", "--set", "vehicle.mu=99"], "parameter vehicle.mu (Real): 99.0 is outside the range"),
    (["--output", "r.csv", "--set", "vehicle.road_class=7"],
     "parameter vehicle.road_class (Integer): 7 is outside the range the FMU declares for it: allowed one of 0, 1, 2"),
    (["--output", "r.csv", "--set", "driver.maneuver=zigzag"],
     "parameter driver.maneuver (String): 'zigzag' is outside the range the FMU declares for it: allowed one of 'dlc'"),
    (["--output", "r.csv", "--set", "vehicle.mu"], "--set 'vehicle.mu': write component.variable=VALUE"),
    (["--output", "r.csv", "--record", "vehicle.nothing"], "record 'vehicle.nothing': component 'vehicle'"),
])  # fmt: skip
def test_simulate_bad_input_is_a_message_and_exit_2(plant_ssd, tmp_path, args, message):
    done = cli("simulate", plant_ssd, "--stop-time", "0.02", *args, cwd=tmp_path)
    assert done.returncode == 2, done.stderr  # a parameter outside its FMU's range too: refused before any run
    assert message in done.stderr
    assert not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize("args, message", [
    (["--step", "1e-12"], "stop_time = 0.02 s, step_size = 1e-12 s: 20000000000 steps, over the limit of 100000000 "
                          "steps; raise the limit with --max-steps N"),
    (["--stop-time", "1e9"], "stop_time = 1000000000.0 s, step_size = 0.001 s: 1e+12 steps, over the limit"),
    (["--stop-time", "1e308", "--step", "1e-12"], "inf steps, over the limit"),
    (["--max-record-mb", "0.001"], "a record of 21 rows x 44 columns x 8 bytes = 7.22 KiB, over the limit of "
                                   "0.001 MiB; record fewer signals or a longer output interval, or raise the "
                                   "limit with --max-record-mb MB"),  # 44: time and the 43 outputs of the plant's FMUs
    (["--max-steps", "19"], "20 steps, over the limit of 19 steps"),
    (["--max-steps", "0"], "--max-steps 0.0: allowed a number > 0"),
])  # fmt: skip
def test_a_run_over_the_size_limits_is_refused_before_any_work(plant_ssd, tmp_path, args, message):
    """``--step 1e-12`` once ended in a 7.28 TiB allocation traceback: the record (rows x columns
    x 8 bytes) and the step count are estimated first, and the limits can be raised."""
    done = cli("simulate", plant_ssd, "--stop-time", "0.02", "--output", "r.csv", *args, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr
    assert not list(tmp_path.iterdir())


def test_raised_limits_let_the_run_through(plant_ssd, tmp_path):
    done = cli("simulate", plant_ssd, "--stop-time", "0.02", "--output", "r.csv", "--max-steps", "20",
               "--max-record-mb", "0.02", "--record", "vehicle.yaw_rate", cwd=tmp_path)
    assert done.returncode == 0 and "21 rows" in done.stdout


def scenario_file(folder: Path, plant_ssd: Path, extra: str = "", stop_time: str = "0.02") -> Path:
    path = folder / "sc.toml"
    path.write_text(f'name = "limits"\nsystem = "{plant_ssd}"\nstop_time = {stop_time}\n{extra}', encoding="utf-8")
    return path


def test_run_refuses_a_scenario_parameter_outside_its_range_and_writes_nothing(plant_ssd, tmp_path):
    """``vehicle.mu = 99`` once ran, failed at the FMU's initialisation and left 0-row result files."""
    scenario = scenario_file(tmp_path, plant_ssd, '[parameters]\n"vehicle.mu" = 99\n')
    done = cli("run", scenario, "--out", tmp_path / "out")
    assert done.returncode == 2, done.stderr
    assert (f"{scenario.resolve()}: {plant_ssd}: parameter vehicle.mu (Real): 99.0 is outside the range the FMU "
            "declares for it: allowed (0.0, 1.5]") in done.stderr
    assert not (tmp_path / "out").exists()


def test_run_refuses_a_scenario_too_large_naming_its_file_and_keys(plant_ssd, tmp_path):
    """``stop_time = 1e300`` once gave numpy's "Maximum allowed dimension exceeded"."""
    scenario = scenario_file(tmp_path, plant_ssd, stop_time="1e300")
    done = cli("run", scenario, "--out", tmp_path / "out")
    assert done.returncode == 2, done.stderr
    assert (f"{scenario.resolve()}: stop_time = 1e+300 s (key 'stop_time'), step_size = 0.001 s (key 'step_size'): "
            "1e+303 steps, over the limit of 100000000 steps; raise the limit with --max-steps N") in done.stderr
    assert not (tmp_path / "out").exists()
    done = cli("run", scenario_file(tmp_path, plant_ssd, stop_time="0.05"), "--out", tmp_path / "out",
               "--no-report", "--max-steps", "10")
    assert done.returncode == 2 and "50 steps, over the limit of 10 steps" in done.stderr


def test_bad_system_names_the_file_and_writes_nothing(plant_ssd, tmp_path):
    bad = variant_of(plant_ssd, tmp_path,
                     plant_ssd.read_text().replace('endConnector="rack_force"', 'endConnector="rack_farce"'), "bad.ssd")
    done = cli("simulate", bad, "--stop-time", "0.01", "--output", tmp_path / "r.csv")
    assert done.returncode == 2
    assert f"{bad}:" in done.stderr and "component 'rack' has no connector 'rack_farce'" in done.stderr
    assert not (tmp_path / "r.csv").exists()


def test_missing_system_file(tmp_path):
    done = cli("simulate", tmp_path / "absent.ssd", "--output", tmp_path / "r.csv")
    assert done.returncode == 2 and f"system file {tmp_path}/absent.ssd does not exist" in done.stderr


def test_fmu_error_mid_run_keeps_the_rows_and_marks_them_incomplete(cfmus, tmp_path):
    """A C ramp FMU fails deliberately in the step from 0.05 s: 51 rows (0 ... 0.05 s) stay."""
    ssd = tmp_path / "fail.ssd"  # the FMUs beside it: a system loads FMUs from its folder and below
    ssd.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="fail"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">
  <ssd:System name="fail">
    <ssd:Elements>
      <ssd:Component name="src" source="{source_for(cfmus['ramp'], tmp_path)}">
        <ssd:Connectors><ssd:Connector name="y" kind="output"><ssc:Real unit="1"/></ssd:Connector></ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
            <ssv:Parameter name="fail_at"><ssv:Real value="0.0505"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="lag" source="{source_for(cfmus['first_order'], tmp_path)}">
        <ssd:Connectors><ssd:Connector name="u" kind="input"><ssc:Real unit="1"/></ssd:Connector></ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="src" startConnector="y" endElement="lag" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:Units><ssc:Unit name="1"><ssc:BaseUnit/></ssc:Unit></ssd:Units>
</ssd:SystemStructureDescription>
""")
    for out in ("r.csv", "r.parquet"):
        done = cli("simulate", ssd, "--stop-time", "1", "--step", "0.001", "--output", tmp_path / out)
        assert done.returncode == 1
        assert "the run stopped early" in done.stderr and "deliberate failure" in done.stderr
        cols, meta = read_result(tmp_path / out)
        assert meta["complete"] is False and meta["rows"] == 51
        assert len(cols["time"]) == 51 and cols["time"][-1] == pytest.approx(0.05)
        np.testing.assert_allclose(cols["src.y"], cols["time"], rtol=0, atol=1e-15)  # slope 1
        assert "the step from t = 0.05 s" in meta["error"] and "deliberate failure" in meta["error"]
        assert any("src: deliberate failure at t = " in m for m in meta["log"]), meta["log"]


@pytest.fixture(scope="module")
def cfmus(tmp_path_factory):
    from cfmu_builder import CFmuBuildError, build_block_fmu

    dest = tmp_path_factory.mktemp("cfmu_cli")
    try:
        return {k: build_block_fmu(k, dest) for k in ("ramp", "first_order")}
    except CFmuBuildError as exc:
        pytest.skip(str(exc))


def test_run_and_report(plant_ssd, tmp_path):
    scenario = tmp_path / "sc.toml"
    scenario.write_text(f"""name = "cli_sine"
description = "a short open-loop sine"
system = "{plant_ssd}"
stop_time = 0.4
output_interval = 0.01
[parameters]
"driver.maneuver" = "sine"
"driver.sine_amplitude" = 0.5
"driver.sine_start_time" = 0.0
[seeds]
"vehicle.sensor_seed" = 11
[metrics]
truth = "vehicle.feedback_torque_true"
settle_time = 0.1
""")
    out = tmp_path / "run"
    done = cli("run", scenario, "--out", out)
    assert done.returncode == 0
    assert {"result.parquet", "result.csv", "result.meta.json", "scenario.toml", "report.md", "signals.png"} <= \
        {p.name for p in out.iterdir()}
    cols, meta = read_result(out / "result.parquet")
    assert meta["scenario"]["name"] == "cli_sine" and meta["seeds"]["vehicle.sensor_seed"] == 11
    assert meta["output_interval"] == pytest.approx(0.01) and len(cols["time"]) == 41
    report = (out / "report.md").read_text()
    assert report.startswith("# Run report: cli_sine") and "vehicle.sensor_seed = 11" in report
    assert "INCOMPLETE" not in report
    (out / "report.md").unlink()
    done = cli("report", out)
    assert done.returncode == 0 and (out / "report.md").read_text() == report


def test_report_of_a_folder_without_results(tmp_path):
    done = cli("report", tmp_path)
    assert done.returncode == 2 and "no result.parquet or result.csv" in done.stderr


def test_validate(plant_fmus, tmp_path):
    done = cli("validate", plant_fmus["VehiclePlant"].parent)
    assert done.returncode == 0
    assert done.stdout.count(": valid") == len(plant_fmus)
    broken = tmp_path / "Broken.fmu"
    broken.write_bytes(b"not a zip")
    done = cli("validate", broken)
    assert done.returncode == 2 and "Broken.fmu: 1 problem(s)" in done.stdout  # refused as simulate does
    assert f"{broken}: not a readable zip archive" in done.stdout and ": valid" not in done.stdout


def test_metadata_json_is_valid_json(plant_ssd, tmp_path):
    done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", tmp_path / "r.csv")
    assert done.returncode == 0
    meta = json.loads((tmp_path / "r.meta.json").read_text())
    assert meta["algorithm"] == "gauss-seidel" and meta["rows"] == 11


def test_host_env_prints_what_host_environment_returns():
    from sim_harness.cosim.hostenv import host_environment

    done = cli("host-env")
    assert done.returncode == 0
    for name, value in host_environment().items():
        assert f"export {name}=" in done.stdout and value in done.stdout
    assert done.stdout.lstrip().startswith("#")  # a usage header

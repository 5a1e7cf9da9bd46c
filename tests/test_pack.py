"""``sbw-fusion pack``: the bench's systems as self-contained SSP 1.0 archives, run by our master,
by libcosim and, FMU by FMU, by a C host with nothing installed.

- systems/sbw_hil.ssd and systems/sbw_hil_native.ssd (on this session's FMUs) packed by the
  command line: our master records bit for bit the same run from the archive as from the .ssd;
  libcosim reads the archive itself (``from_ssp_file`` on the ``.ssp``) and agrees with our Jacobi
  master on the .ssd within the tolerance of tests/cosim/test_libcosim_interop.py (1e-9 relative,
  against a floor of 1e-3 of each signal's peak).
- The estimator's tables travel as CSV files too: the numbers of its String parameters, bound or
  default, read here from the FMU's modelDescription with a parser of the test's own.
- An archive of the native FMUs alone (today the estimator; the native plant FMUs too once they
  are built): each FMU, taken out of the archive, runs in tests/native_host/fmu_host.c with an empty
  environment (``env -i``) and gives the package's outputs (sbw_estimator) on a stored reference run.
- Bad input is refused with exit 2 and a message naming it; nothing is written.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from native_host_tools import (
    REFERENCE_DIR,
    Host,
    Interface,
    ToolMissingError,
    compile_host,
    package_outputs,
    read_outputs,
    reference_inputs,
    unzip_fmu,
    worst_deviation,
    write_inputs,
)
from session_systems import system_on, variant_of
from test_cli import cli

from sim_harness.cosim.master import simulate_system
from sim_harness.cosim.ssp import load_system

SYSTEMS = ("sbw_hil.ssd", "sbw_hil_native.ssd")
H = 1e-3
STOP = 2.0  # s: the lane change has not begun (it steers from about 2 s), the estimator runs from rest
LIBCOSIM_STOP = 3.0  # s: into the lane change
RTOL, FLOOR = 1e-9, 1e-3  # tests/cosim/test_libcosim_interop.py
LIBCOSIM_RECORD = ("estimator.torque_fusion", "estimator.torque_do", "estimator.torque_dr",
                   "estimator.torque_fusion_paper", "estimator.front_grip_utilization", "rack.steer_angle",
                   "rack.motor_current", "vehicle.lateral_accel", "vehicle.yaw_rate", "driver.handwheel_angle")


@pytest.fixture(scope="module")
def ssds(plant_fmus, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("systems")
    return {name: system_on(name, plant_fmus, folder) for name in SYSTEMS}


@pytest.fixture(scope="module")
def archives(ssds, tmp_path_factory) -> dict[str, Path]:
    """Each system packed by the command line."""
    folder = tmp_path_factory.mktemp("archives")
    out = {}
    for name, ssd in ssds.items():
        archive = folder / name.replace(".ssd", ".ssp")
        done = cli("pack", ssd, archive)
        assert done.returncode == 0, done.stderr
        assert done.stdout.startswith(f"wrote {archive}: system '{name[:-4]}', 7 entries, ")
        out[name] = archive
    return out


def table_of(text: str) -> np.ndarray:
    """A String table ``"x:y, x:y, ..."`` as rows (x, y): the test's own reading of its syntax."""
    return np.array([[float(v) for v in item.split(":")] for item in text.split(",")])


# --- the archive runs as the .ssd does -------------------------------------------------------------

@pytest.mark.parametrize("name", SYSTEMS)
def test_our_master_records_the_same_run_from_the_archive_as_from_the_ssd(ssds, archives, name):
    runs = []
    for path in (archives[name], ssds[name]):
        with load_system(path) as system:
            result = simulate_system(system, STOP, H)  # every output of every FMU
        assert result.complete, result.error
        runs.append(result)
    archive, ssd = runs
    assert list(archive.columns) == list(ssd.columns) and len(archive.columns) > 20
    for column in ssd.columns:
        assert np.array_equal(archive.columns[column], ssd.columns[column]), column
    assert archive.metadata["seeds"] == ssd.metadata["seeds"] == {
        "rack.noise_seed": 2, "vehicle.sensor_seed": 1, "vehicle.road_seed": 3}
    assert {c: m["sha256"] for c, m in archive.metadata["components"].items()} == \
        {c: m["sha256"] for c, m in ssd.metadata["components"].items()}
    assert np.max(np.abs(ssd.columns["estimator.torque_do"])) > 0.0


def test_simulate_on_the_command_line_writes_the_same_result_from_the_archive(ssds, archives, tmp_path):
    from sim_harness.cosim.results import read_result

    name = "sbw_hil_native.ssd"
    results = []
    for path, out in ((archives[name], tmp_path / "archive.parquet"), (ssds[name], tmp_path / "ssd.parquet")):
        done = cli("simulate", path, "--stop-time", "0.5", "--output", out)
        assert done.returncode == 0, done.stderr
        results.append(read_result(out)[0])
    assert list(results[0]) == list(results[1])
    for column in results[1]:
        assert np.array_equal(results[0][column], results[1][column]), column


@pytest.mark.parametrize("name", SYSTEMS)
def test_libcosim_reads_the_archive_itself_and_agrees_with_our_jacobi_master(ssds, archives, name):
    pytest.importorskip("libcosimpy")
    from sim_harness.cosim.libcosim import run_libcosim

    theirs = run_libcosim(archives[name], LIBCOSIM_STOP, H, LIBCOSIM_RECORD)
    with load_system(ssds[name]) as system:
        ours = simulate_system(system, LIBCOSIM_STOP, H, record=LIBCOSIM_RECORD, algorithm="jacobi").columns
    assert theirs["time"].shape == ours["time"].shape == (round(LIBCOSIM_STOP / H) + 1,)
    for signal in LIBCOSIM_RECORD:
        b = ours[signal]
        scale = np.maximum(np.abs(b), FLOOR * np.max(np.abs(b)))
        worst = float(np.max(np.abs(theirs[signal] - b) / np.where(scale > 0.0, scale, np.inf)))
        assert worst <= RTOL, f"{signal}: relative difference {worst:.3g} > {RTOL}"
    assert np.max(np.abs(ours["estimator.torque_fusion"])) > 0.1  # the loop is excited: it steers
    if name == "sbw_hil_native.ssd":  # an annotated copy of the archive (numWorkerThreads): the same run
        calling_thread = run_libcosim(archives[name], LIBCOSIM_STOP, H, LIBCOSIM_RECORD, worker_threads=0)
        for signal in ("time", *LIBCOSIM_RECORD):
            assert np.array_equal(calling_thread[signal], theirs[signal]), signal


# --- the tables ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SYSTEMS)
def test_the_estimator_s_tables_travel_as_csv_beside_their_strings(plant_fmus, archives, name):
    import fmpy

    fmu = "SbwTorqueEstimatorNative" if "native" in name else "SbwTorqueEstimator"
    starts = {v.name: v.start for v in fmpy.read_model_description(str(plant_fmus[fmu])).modelVariables}
    headers = {"keq_table": "abs_lateral_accel [m/s2],keq [N/rad]",
               "grip_table": "front_grip_utilization [1],trail_ratio [1]"}
    with zipfile.ZipFile(archives[name]) as zf:
        assert sorted(n for n in zf.namelist() if n.startswith("resources/tables/")) == [
            "resources/tables/estimator.grip_table.csv", "resources/tables/estimator.keq_table.csv"]
        for parameter, header in headers.items():
            text = zf.read(f"resources/tables/estimator.{parameter}.csv").decode("ascii")
            assert text.splitlines()[0] == header
            rows = np.loadtxt(text.splitlines()[1:], delimiter=",", ndmin=2)
            expected = table_of(starts[parameter])
            assert rows.shape == expected.shape and rows.shape[0] >= 10
            assert np.array_equal(rows, expected), parameter  # every number exactly


def test_a_bound_table_is_packed_as_bound_and_keeps_its_string_binding(ssds, tmp_path):
    from sim_harness.cosim.ssp import parameter_values

    table = "0:150000, 3.5:120000.5, 8:9000"
    binding = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
               '<ssv:ParameterSet version="1.0" name="tables"><ssv:Parameters>'
               f'<ssv:Parameter name="keq_table"><ssv:String value="{table}"/></ssv:Parameter>'
               '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
               '</ssd:ParameterBindings>\n      </ssd:Component>\n    </ssd:Elements>')
    ssd = ssds["sbw_hil_native.ssd"]
    text = ssd.read_text(encoding="utf-8")
    assert text.count("</ssd:Component>\n    </ssd:Elements>") == 1  # the estimator is the last component
    variant = variant_of(ssd, tmp_path / "bound", text.replace("</ssd:Component>\n    </ssd:Elements>", binding))
    done = cli("pack", variant, tmp_path / "bound.ssp")
    assert done.returncode == 0, done.stderr
    with zipfile.ZipFile(tmp_path / "bound.ssp") as zf:
        csv = zf.read("resources/tables/estimator.keq_table.csv").decode("ascii")
    rows = np.loadtxt(csv.splitlines()[1:], delimiter=",", ndmin=2)
    assert np.array_equal(rows, table_of(table))
    with load_system(tmp_path / "bound.ssp") as system:
        assert parameter_values(system.component("estimator")) == {"keq_table": table}

    bad = variant_of(ssd, tmp_path / "bad", text.replace("</ssd:Component>\n    </ssd:Elements>",
                                                          binding.replace(table, "0:150000, 3.5:-1")))
    done = cli("pack", bad, tmp_path / "bad.ssp")
    assert done.returncode == 2
    assert re.search(r"sbw-fusion pack: error: .*bad/variant\.ssd:\d+: parameter estimator\.keq_table: .*"
                     r"k > 0 N/rad", done.stderr), done.stderr
    assert not (tmp_path / "bad.ssp").exists()


# --- the native FMUs in a C host with nothing installed ---------------------------------------------

NATIVE_SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="native_fmus"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription">
  <ssd:System name="native_fmus">
    <ssd:Elements>
{components}
    </ssd:Elements>
  </ssd:System>
</ssd:SystemStructureDescription>
"""


def native_fmus(plant_fmus) -> dict[str, Path]:
    """This session's FMUs compiled from C: SbwTorqueEstimatorNative, and the native plant FMUs if built."""
    return {name: path for name, path in plant_fmus.items() if name.endswith("Native")}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the host is built and run on Linux")
def test_the_archive_s_native_fmus_run_in_a_c_host_with_an_empty_environment(plant_fmus, tmp_path):
    fmus = native_fmus(plant_fmus)
    assert "SbwTorqueEstimatorNative" in fmus
    try:
        exe = compile_host(tmp_path, "linux64")
    except ToolMissingError as error:
        pytest.skip(str(error))
    host = Host(exe, {})  # env -i: no PATH, no PYTHONHOME, nothing preloaded
    folder = tmp_path / "system"
    components = "\n".join(
        f'      <ssd:Component name="{name.removesuffix("Native").lower()}" '
        f'type="application/x-fmu-sharedlibrary" source="fmus/{path.name}"/>' for name, path in fmus.items())
    (folder / "fmus").mkdir(parents=True)
    for path in fmus.values():
        shutil.copy2(path, folder / "fmus" / path.name)
    ssd = folder / "native_fmus.ssd"
    ssd.write_text(NATIVE_SSD.format(components=components), encoding="utf-8")
    done = cli("pack", ssd, tmp_path / "native_fmus.ssp")
    assert done.returncode == 0, done.stderr

    unpacked = tmp_path / "unpacked"
    with zipfile.ZipFile(tmp_path / "native_fmus.ssp") as zf:
        zf.extractall(unpacked)
    packed = sorted((unpacked / "resources").glob("*.fmu"))
    assert [p.name for p in packed] == sorted(p.name for p in fmus.values())
    scenario = sorted(p.stem for p in REFERENCE_DIR.glob("*.csv"))[0]
    for fmu in packed:
        assert fmu.read_bytes() == fmus[fmu.stem].read_bytes()
        fmu_folder = unzip_fmu(fmu, tmp_path / "fmus")
        interface = Interface.of(fmu_folder)
        so = fmu_folder / "binaries" / "linux64" / f"{interface.model_id}.so"
        needed = needed_libraries(so)
        if needed is not None:
            assert set(needed) <= {"libc.so.6", "libm.so.6"}, f"{fmu.name} needs {needed}"
        if fmu.stem == "SbwTorqueEstimatorNative":
            time, columns = reference_inputs(scenario, H)
            names = [*interface.reals, *interface.booleans]
            expected = package_outputs(columns, H, names)
        else:  # a native plant FMU: at rest, its inputs at 0, for a second
            time = np.arange(1000) * H
            columns = {name: np.zeros_like(time) for name in interface.inputs}
            expected = None
        inputs = write_inputs(tmp_path / f"{fmu.stem}.in.csv", time, columns)
        out = tmp_path / f"{fmu.stem}.out.csv"
        vrs = interface.vr_options(list(columns))
        run = host.run(host.command("run", fmu_folder, interface, inputs, out, H, *vrs))
        assert run.returncode == 0 and "fmu_host: ok" in run.stderr, run.explain()
        got = read_outputs(out, interface)
        assert got["time"].shape == time.shape
        for name in interface.reals:
            assert np.all(np.isfinite(got[name])), f"{fmu.name}: {name}"
            if expected is not None:
                worst = worst_deviation(got[name], expected[name])
                assert worst is None, f"{fmu.name}: {name}: {worst}"
        for name in interface.booleans:
            if expected is not None:
                assert np.array_equal(got[name], expected[name]), name


def needed_libraries(so: Path) -> list[str] | None:
    """The DT_NEEDED entries of a shared library (readelf), or None without readelf."""
    readelf = shutil.which("readelf")
    if readelf is None:
        return None
    dynamic = subprocess.run([readelf, "-d", str(so)], capture_output=True, text=True, check=True).stdout
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dynamic)


# --- bad input ------------------------------------------------------------------------------------

def test_bad_input_is_refused_with_exit_2_and_nothing_is_written(ssds, tmp_path):
    ssd = ssds["sbw_hil_native.ssd"]
    cases = [
        ((tmp_path / "nowhere.ssd", tmp_path / "a.ssp"), "system file .*nowhere.ssd does not exist"),
        ((ssd, tmp_path / "a.zip"), r"a\.zip: the archive's name must end in \.ssp"),
        ((tmp_path / "a.ssp", tmp_path / "b.ssp"),
         r"a\.ssp: allowed an \.ssd file \(an \.ssp archive is packed already\)"),
        ((ssd, tmp_path / "folder.ssp"), r"folder\.ssp: is an existing folder, where the result file goes"),
        ((ssd, tmp_path / "blocker" / "a.ssp"), r"blocker is a file, in the way of the folder .*blocker"),
    ]
    (tmp_path / "folder.ssp").mkdir()
    (tmp_path / "blocker").write_text("mine\n", encoding="utf-8")
    text = ssd.read_text(encoding="utf-8")
    assert text.index('<ssd:Component name="driver"') < text.index("</ssd:Connectors>\n      </ssd:Component>") \
        < text.index('<ssd:Component name="rack"')  # the driver's component has no bindings
    csv_path = text.replace("</ssd:Connectors>\n      </ssd:Component>", (
        "</ssd:Connectors>\n        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>"
        '<ssv:ParameterSet version="1.0" name="trace"><ssv:Parameters>'
        '<ssv:Parameter name="csv_path"><ssv:String value="traces/steer.csv"/></ssv:Parameter>'
        "</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"
        "\n      </ssd:Component>"), 1)
    cases.append(((variant_of(ssd, tmp_path / "csv", csv_path), tmp_path / "a.ssp"),
                  r"variant\.ssd:\d+: parameter driver\.csv_path = 'traces/steer\.csv' names a file the FMU opens "
                  r"on the host's file system, which an archive cannot carry"))
    missing = text.replace('source="fmus/DriverNative.fmu"', 'source="fmus/Drver.fmu"')
    cases.append(((variant_of(ssd, tmp_path / "missing", missing), tmp_path / "a.ssp"),
                  r"component 'driver': FMU file .*Drver\.fmu does not exist"))
    for args, message in cases:
        done = cli("pack", *args)
        assert done.returncode == 2, (args, done.stdout, done.stderr)
        assert done.stderr.startswith("sbw-fusion pack: error: ") and re.search(message, done.stderr), done.stderr
        assert "Traceback" not in done.stderr
    assert not (tmp_path / "a.ssp").exists() and not (tmp_path / "b.ssp").exists()
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_an_archive_of_another_system_or_another_file_is_replaced_only_with_force(ssds, archives, tmp_path):
    target = tmp_path / "bench.ssp"
    shutil.copyfile(archives["sbw_hil.ssd"], target)
    again = cli("pack", ssds["sbw_hil.ssd"], target)  # the same system: replaced
    assert again.returncode == 0, again.stderr
    other = cli("pack", ssds["sbw_hil_native.ssd"], target)
    assert other.returncode == 2
    assert "exists and is not a previous result of an SSP archive of system 'sbw_hil_native' (it is a result of " \
           "an SSP archive of system 'sbw_hil'); refusing to overwrite it: pass --force" in other.stderr
    notes = tmp_path / "notes.ssp"
    notes.write_text("my notes", encoding="utf-8")
    refused = cli("pack", ssds["sbw_hil.ssd"], notes)
    assert refused.returncode == 2 and "it is not a result of sbw-fusion" in refused.stderr
    assert notes.read_text(encoding="utf-8") == "my notes"
    (tmp_path / ".bench.ssp.0123456789ab.partial.ssp").write_bytes(b"left by a killed pack")
    forced = cli("pack", ssds["sbw_hil_native.ssd"], target, "--force")
    assert forced.returncode == 0, forced.stderr
    with zipfile.ZipFile(target) as zf:
        assert zf.comment == b"sbw-fusion pack: system 'sbw_hil_native'"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bench.ssp", "notes.ssp"]  # the leftover removed


def test_a_second_pack_into_the_same_archive_is_refused_while_the_first_writes(ssds, tmp_path):
    from sim_harness.cosim.outdir import Lock

    target = tmp_path / "bench.ssp"
    with Lock(tmp_path / ".bench.ssp.lock", what=f"archive {target}", command="sbw-fusion pack (the first)"):
        done = cli("pack", ssds["sbw_hil.ssd"], target)
    assert done.returncode == 2
    assert f"archive {target} is in use by another sbw-fusion process (pid " in done.stderr
    assert "sbw-fusion pack (the first)" in done.stderr
    assert not target.exists()

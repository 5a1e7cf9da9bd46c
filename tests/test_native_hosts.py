"""SbwTorqueEstimatorNative.fmu, the estimator ported to C99, in hosts written in C against the
FMI 2.0 API alone (tests/native_host/fmu_host.c; helpers in tests/native_host_tools.py):

* linux64, with nothing in the environment but PATH (no Python, no LD_PRELOAD): the eight stored
  reference runs give the package's outputs, a saved and serialised state restores bit for bit,
  100 load-step-free-unload rounds, and the .so needs nothing but libc and libm;
* the same process under valgrind's memcheck: no error and no definite or indirect leak;
* win64: the host cross-compiled with MinGW-w64 and run under Wine on the FMU's DLL: the same.

"The package's outputs" are sbw_estimator.estimator.FusionEstimator's on the same inputs (row k:
``step(h, inputs of row k)``, what the FMU's outputs are after ``doStep(t_k, h)``), within
|a - b| <= max(1e-12 |b|, 1e-9); Booleans equal. The inputs are the stored reference runs
(tests/reference/<scenario>.csv) at 1 ms: see :func:`native_host_tools.reference_inputs`.

The host itself is checked first, on the C test blocks of tests/cfmu (which need no native
estimator): it passes doubles through bit for bit, on linux64 and under Wine.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from cfmu_builder import build_block_fmu, compile_command
from native_host_tools import (
    ESTIMATOR_INPUTS,
    MINGW_GCC,
    MINGW_OBJDUMP,
    REFERENCE_DIR,
    Host,
    Interface,
    ToolMissingError,
    compile_host,
    cross_compile_block,
    find_wine,
    find_wineserver,
    package_outputs,
    read_outputs,
    reference_inputs,
    unzip_fmu,
    wine_environment,
    worst_deviation,
    write_inputs,
)

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the hosts are built and run on Linux")

NATIVE_ID = "SbwTorqueEstimatorNative"
H = 1e-3
#: the whole environment of the linux64 host: no Python home or path, nothing preloaded
EMPTY_ENV = {"PATH": "/usr/bin:/bin"}
SCENARIOS = sorted(p.stem for p in REFERENCE_DIR.glob("*.csv"))
#: the scenario of the state tests: it saturates the front tires (the logic's channel 2)
STATE_SCENARIO = "dlc_low_mu"
RELOADS = 100
VALGRIND = ["valgrind", "--error-exitcode=99", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect"]
#: FMI 2.0's common and co-simulation functions: a co-simulation binary exports them all
FMI2_FUNCTIONS = (
    "fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance "
    "fmi2SetupExperiment fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate fmi2Reset "
    "fmi2GetReal fmi2GetInteger fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger fmi2SetBoolean "
    "fmi2SetString fmi2GetFMUstate fmi2SetFMUstate fmi2FreeFMUstate fmi2SerializedFMUstateSize "
    "fmi2SerializeFMUstate fmi2DeSerializeFMUstate fmi2GetDirectionalDerivative fmi2SetRealInputDerivatives "
    "fmi2GetRealOutputDerivatives fmi2DoStep fmi2CancelStep fmi2GetStatus fmi2GetRealStatus "
    "fmi2GetIntegerStatus fmi2GetBooleanStatus fmi2GetStringStatus").split()
#: what a win64 DLL may import: Windows' own DLLs (not MinGW's libgcc_s, libwinpthread, ...)
WINDOWS_DLLS = re.compile(r"(kernel32|msvcrt|ucrtbase|api-ms-win-crt-[a-z0-9-]+)\.dll", re.IGNORECASE)


# --- fixtures ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def linux_host(tmp_path_factory) -> Host:
    """fmu_host compiled with gcc, run with EMPTY_ENV."""
    try:
        exe = compile_host(tmp_path_factory.mktemp("linux64_host"), "linux64")
    except ToolMissingError as error:
        pytest.skip(str(error))
    return Host(exe, EMPTY_ENV)


@pytest.fixture(scope="session")
def wine_host(tmp_path_factory):
    """fmu_host.exe cross-compiled with MinGW-w64, run under Wine in a prefix of this session's
    (created by the first run, ~10 s; shared by every Wine test)."""
    try:
        wine = find_wine()
        folder = tmp_path_factory.mktemp("win64_host")
        exe = compile_host(folder, "win64")
    except ToolMissingError as error:
        pytest.skip(f"{error}: the win64 tests need MinGW-w64 and Wine")
    env = wine_environment(folder / "wineprefix")
    yield Host(exe, env, wine)
    server = find_wineserver(wine)
    if server is not None:  # end this prefix's wineserver now rather than when it idles out
        subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60, check=False)


@pytest.fixture(scope="module")
def native(plant_fmus, tmp_path_factory) -> tuple[Path, Interface]:
    """The native FMU of this session's build, extracted, and its interface."""
    folder = unzip_fmu(plant_fmus[NATIVE_ID], tmp_path_factory.mktemp("native"))
    return folder, Interface.of(folder)


@dataclass(frozen=True)
class Reference:
    """A stored reference run as the host's inputs file, and the package's outputs on it."""

    inputs: Path
    time: np.ndarray
    columns: dict[str, np.ndarray]
    expected: dict[str, np.ndarray]


@pytest.fixture(scope="module")
def references(native, tmp_path_factory) -> dict[str, Reference]:
    _, interface = native
    folder = tmp_path_factory.mktemp("reference_inputs")
    names = [*interface.reals, *interface.booleans]
    out = {}
    for scenario in SCENARIOS:
        time, columns = reference_inputs(scenario, H)
        out[scenario] = Reference(write_inputs(folder / f"{scenario}.csv", time, columns), time, columns,
                                  package_outputs(columns, H, names))
    return out


# --- helpers ----------------------------------------------------------------------------------

def assert_ok(run, *expected: str) -> None:
    assert run.returncode == 0, run.explain()
    for text in expected:
        assert text in run.stderr, run.explain()


def assert_package_outputs(got: dict[str, np.ndarray], time: np.ndarray, expected: dict[str, np.ndarray],
                           interface: Interface, what: str) -> None:
    """The host's outputs are the package's: each Real within max(1e-12 |b|, 1e-9), each Boolean equal."""
    assert np.allclose(got["time"], time + H, rtol=0.0, atol=1e-9), f"{what}: the output times"
    problems = []
    for name in interface.reals:
        worst = worst_deviation(got[name], expected[name])
        if worst is not None:
            problems.append(f"{name}: {worst}")
    for name in interface.booleans:
        differ = np.flatnonzero(got[name] != expected[name])
        if differ.size:
            k = int(differ[0])
            problems.append(f"{name}: {differ.size} rows differ, the first at t = {time[k] + H:.3f} s: "
                            f"{bool(got[name][k])}, expected {bool(expected[name][k])}")
    assert not problems, f"{what}:\n" + "\n".join(problems)


def largest_relative_deviation(got: dict[str, np.ndarray], expected: dict[str, np.ndarray],
                               interface: Interface) -> float:
    return max(float(np.max(np.abs(got[n] - expected[n]) / np.maximum(np.abs(expected[n]), 1e-3)))
               for n in interface.reals)


def state_window(saturated: np.ndarray) -> tuple[int, int]:
    """(N, M) for the state test: saved 100 steps into the first stretch of >= 200 steps in the
    logic's channel 2, continued 300 steps past its end (so the restored run changes mode)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], saturated.astype(np.int8), [0]))))
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        if end - start >= 200 and end + 300 <= len(saturated):
            return int(start) + 100, int(end - start) - 100 + 300
    raise AssertionError("the state scenario never saturates for 200 steps: choose another")


def block_folder(kind: str, tmp_path: Path) -> tuple[Path, Interface]:
    fmu = build_block_fmu(kind, tmp_path)
    folder = unzip_fmu(fmu, tmp_path / "unzipped")
    return folder, Interface.of(folder)


def special_doubles() -> np.ndarray:
    """Doubles that a text round trip gets wrong if anything is: signed zeros, subnormals, the
    extremes, 17-digit values, and (seeded) random ones of every magnitude."""
    rng = np.random.default_rng(20261217)
    fixed = [0.0, -0.0, 5e-324, -2.2250738585072014e-308, 2.2250738585072009e-308, 1.7976931348623157e308,
             -1e-300, 0.1, 1.0 / 3.0, 2.0 / 3.0, 9007199254740993.0, 0.30000000000000004, 123456789.12345678]
    rand = rng.standard_normal(400) * 10.0 ** rng.integers(-300, 300, 400).astype(float)
    bits = rng.integers(0, 2**62, 200, dtype=np.int64).view(np.float64)  # arbitrary bit patterns
    values = np.concatenate((fixed, rand, bits[np.isfinite(bits)]))
    return values


def assert_passed_through(folder: Path, interface: Interface, out: Path, time: np.ndarray, u: np.ndarray) -> None:
    got = read_outputs(out, interface)
    assert np.array_equal(got["time"], time + H)
    assert np.array_equal(got["y"].view(np.uint64), u.view(np.uint64)), "y(t + h) is u, bit for bit"


# --- the host itself, on the C test blocks ----------------------------------------------------

def test_host_passes_doubles_through_bit_for_bit_and_reports_failures(linux_host, tmp_path) -> None:
    """passthrough: y(t + h) = u set before doStep(t, h). The host's CSV files carry every double
    exactly, it reloads the block 100 times, and a failed call is its exit code and a message."""
    folder, interface = block_folder("passthrough", tmp_path)
    u = special_doubles()
    time = np.arange(len(u)) * H
    inputs = write_inputs(tmp_path / "in.csv", time, {"u": u})
    out = tmp_path / "out.csv"
    vrs = interface.vr_options()
    run = linux_host.run(linux_host.command("run", folder, interface, inputs, out, H, *vrs),
                         linux_host.command("reload", folder, interface, RELOADS, inputs, *vrs, "--expect-unload"))
    assert_ok(run, "run: 1 input file(s) stepped", f"reload: {RELOADS} rounds", "fmu_host: ok")
    assert_passed_through(folder, interface, out, time, u)

    no_state = linux_host.run(linux_host.command("state", folder, interface, inputs, 5, 5, H, *vrs))
    assert no_state.returncode == 3, no_state.explain()
    assert "fmi2GetFMUstate after 5 steps" in no_state.stderr and "returned fmi2Error (3)" in no_state.stderr
    assert "canGetAndSetFMUstate is false" in no_state.stderr  # the FMU's logger message

    wrong = Interface(interface.model_id, "{not-the-guid}", interface.inputs, interface.reals, interface.booleans)
    refused = linux_host.run(linux_host.command("run", folder, wrong, inputs, out, H, *vrs))
    assert refused.returncode == 4, refused.explain()
    assert "returned NULL" in refused.stderr and "does not match" in refused.stderr

    bad_vr = linux_host.run(linux_host.command("run", folder, interface, inputs, out, H, "--inputs", "99"))
    assert bad_vr.returncode == 3, bad_vr.explain()
    assert "fmi2SetReal of the inputs of row 0" in bad_vr.stderr


def test_host_sees_a_library_that_stays_loaded(linux_host, tmp_path) -> None:
    """reload --expect-unload checks that dlclose unloaded the library: a block linked with
    ``-z nodelete`` stays loaded, and the reload fails (exit 7) saying so."""
    folder, interface = block_folder("passthrough", tmp_path)
    so = folder / "binaries" / "linux64" / "passthrough.so"
    subprocess.run([*compile_command("passthrough", so), "-Wl,-z,nodelete"], check=True, capture_output=True)
    vrs = interface.vr_options()
    strict = linux_host.run(linux_host.command("reload", folder, interface, 3, *vrs, "--expect-unload"))
    assert strict.returncode == 7, strict.explain()
    assert "is still loaded after it was unloaded" in strict.stderr
    lenient = linux_host.run(linux_host.command("reload", folder, interface, 3, *vrs))
    assert_ok(lenient, "(the library stays loaded)")


def test_host_under_wine_passes_doubles_through_bit_for_bit(wine_host, tmp_path) -> None:
    """The same on win64: the host and the block cross-compiled, LoadLibrary and FreeLibrary, and
    MinGW's strtod and printf carrying every double exactly."""
    folder, interface = block_folder("passthrough", tmp_path)
    cross_compile_block("passthrough", folder)
    u = special_doubles()
    time = np.arange(len(u)) * H
    inputs = write_inputs(tmp_path / "in.csv", time, {"u": u})
    out = tmp_path / "out.csv"
    vrs = interface.vr_options()
    run = wine_host.run(wine_host.command("run", folder, interface, inputs, out, H, *vrs),
                        wine_host.command("reload", folder, interface, RELOADS, inputs, *vrs, "--expect-unload"))
    assert_ok(run, "run: 1 input file(s) stepped", f"reload: {RELOADS} rounds", "fmu_host: ok")
    assert_passed_through(folder, interface, out, time, u)


# --- the native FMU: its files ------------------------------------------------------------------

def test_native_so_needs_only_libc_and_libm(native) -> None:
    folder, _ = native
    so = folder / "binaries" / "linux64" / f"{NATIVE_ID}.so"
    assert so.is_file(), f"the FMU has no binaries/linux64/{so.name}"
    if shutil.which("readelf") is None or shutil.which("ldd") is None:
        pytest.skip("readelf or ldd is not installed (binutils, libc-bin)")
    dynamic = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[(.+?)\]", dynamic)
    assert set(needed) <= {"libc.so.6", "libm.so.6", "ld-linux-x86-64.so.2"}, needed
    linked = subprocess.run(["ldd", str(so)], capture_output=True, text=True, check=True).stdout
    names = [line.split()[0] for line in linked.splitlines() if line.strip()]
    assert "not found" not in linked, linked
    assert all(re.fullmatch(r"(linux-vdso\.so\.1|libc\.so\.6|libm\.so\.6|/lib(64|/x86_64-linux-gnu)/"
                            r"ld-linux-x86-64\.so\.2)", n) for n in names), linked


def test_native_so_exports_the_fmi2_functions_and_nothing_else(native) -> None:
    """Every FMI 2.0 common and co-simulation function, and no other function: a host that loads
    several FMUs into one namespace must not have one FMU's internals bind to another's."""
    folder, _ = native
    so = folder / "binaries" / "linux64" / f"{NATIVE_ID}.so"
    if shutil.which("nm") is None:
        pytest.skip("nm is not installed (binutils)")
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True,
                             check=True).stdout
    functions = {line.split()[-1] for line in symbols.splitlines() if line.split()[-2:-1] in (["T"], ["W"])}
    assert set(FMI2_FUNCTIONS) <= functions, sorted(set(FMI2_FUNCTIONS) - functions)
    assert functions - set(FMI2_FUNCTIONS) - {"_init", "_fini"} == set(), "exported besides the fmi2 functions"


def test_native_dll_imports_only_windows_dlls(native) -> None:
    """The win64 DLL exports the FMI 2.0 functions and imports only Windows' own DLLs: no MinGW
    runtime DLL (libgcc_s_seh-1, libwinpthread-1), which a Windows machine does not have."""
    folder, _ = native
    dll = folder / "binaries" / "win64" / f"{NATIVE_ID}.dll"
    if not dll.is_file() and shutil.which(MINGW_GCC) is None:
        pytest.skip(f"the FMU has no binaries/win64/{dll.name}, and {MINGW_GCC} is not installed to build it")
    assert dll.is_file(), f"the FMU has no binaries/win64/{dll.name}"
    if shutil.which(MINGW_OBJDUMP) is None:
        pytest.skip(f"{MINGW_OBJDUMP} is not installed (binutils-mingw-w64-x86-64)")
    headers = subprocess.run([MINGW_OBJDUMP, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    imported = re.findall(r"DLL Name: (\S+)", headers)
    assert imported and all(WINDOWS_DLLS.fullmatch(name) for name in imported), imported
    exported = set(re.findall(r"^\s*\[\s*\d+\]\s+(fmi2\w+)$", headers, re.MULTILINE))
    assert set(FMI2_FUNCTIONS) <= exported, sorted(set(FMI2_FUNCTIONS) - exported)


# --- the native FMU on linux64, in an empty environment -----------------------------------------

def test_native_in_an_empty_environment_gives_the_packages_outputs(linux_host, native, references, tmp_path) -> None:
    """The eight stored reference runs in one process (one instance each), environment PATH only."""
    folder, interface = native
    pairs = [x for s in SCENARIOS for x in (references[s].inputs, tmp_path / f"{s}.out.csv")]
    run = linux_host.run(linux_host.command("run", folder, interface, *pairs, H,
                                            *interface.vr_options(ESTIMATOR_INPUTS)))
    assert_ok(run, f"run: {len(SCENARIOS)} input file(s) stepped", "fmu_host: ok")
    deviations = {}
    for s in SCENARIOS:
        got = read_outputs(tmp_path / f"{s}.out.csv", interface)
        assert_package_outputs(got, references[s].time, references[s].expected, interface, f"linux64, {s}")
        deviations[s] = largest_relative_deviation(got, references[s].expected, interface)
    print("largest relative deviation from the package:", deviations)
    # the runs exercise the estimator: it saturates and never faults
    assert any(references[s].expected["saturation_active"].any() for s in SCENARIOS)
    assert not any(references[s].expected["input_fault"].any() for s in SCENARIOS)


def test_native_state_restores_bit_for_bit_in_an_empty_environment(linux_host, native, references, tmp_path) -> None:
    """Saved in the saturation logic's channel 2, serialised; the next M steps, then again after
    fmi2SetFMUstate in the same instance and after deserialising into a second one: bit-identical
    (the host compares), and the package's outputs."""
    folder, interface = native
    ref = references[STATE_SCENARIO]
    n, m = state_window(ref.expected["saturation_active"])
    out = tmp_path / "state.out.csv"
    run = linux_host.run(linux_host.command("state", folder, interface, ref.inputs, n, m, H, out,
                                            *interface.vr_options(ESTIMATOR_INPUTS)))
    assert_ok(run, "bit-identical", "fmu_host: ok")
    window = slice(n, n + m)
    got = read_outputs(out, interface)
    assert_package_outputs(got, ref.time[window], {k: v[window] for k, v in ref.expected.items()}, interface,
                           f"linux64, state, {STATE_SCENARIO} rows {n}..{n + m - 1}")
    assert got["saturation_active"][0] and not got["saturation_active"].all()  # the mode changes after restoring


def test_native_reloads_100_times_in_an_empty_environment(linux_host, native, references) -> None:
    """Load, instantiate, 10 steps, free, dlclose: 100 times, the same outputs each time, every
    block from allocateMemory freed, the library really unloaded."""
    folder, interface = native
    run = linux_host.run(linux_host.command("reload", folder, interface, RELOADS, references[STATE_SCENARIO].inputs,
                                            "--steps", 10, "--step", H, "--expect-unload",
                                            *interface.vr_options(ESTIMATOR_INPUTS)))
    assert_ok(run, f"reload: {RELOADS} rounds", "fmu_host: ok")


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_native_is_valgrind_clean(linux_host, native, references, tmp_path) -> None:
    """memcheck: a 2 s run (2000 steps of 1 ms, from 4 s into the saturating lane change), the
    state saved and restored on it, and three reloads, in the empty environment."""
    folder, interface = native
    ref = references[STATE_SCENARIO]
    window = slice(4000, 6000)
    columns = {k: v[window] for k, v in ref.columns.items()}
    inputs = write_inputs(tmp_path / "2s.csv", ref.time[window], columns)
    out = tmp_path / "2s.out.csv"
    vrs = interface.vr_options(ESTIMATOR_INPUTS)
    run = linux_host.run(linux_host.command("run", folder, interface, inputs, out, H, *vrs),
                         linux_host.command("state", folder, interface, inputs, 1000, 1000, H, *vrs),
                         linux_host.command("reload", folder, interface, 3, inputs, *vrs),
                         tool=VALGRIND, timeout=600)
    assert_ok(run, "ERROR SUMMARY: 0 errors", "fmu_host: ok")
    expected = package_outputs(columns, H, [*interface.reals, *interface.booleans])
    assert_package_outputs(read_outputs(out, interface), ref.time[window], expected, interface,
                           "linux64 under valgrind, 2 s")


# --- the native FMU on win64, under Wine --------------------------------------------------------

def test_native_under_wine_gives_the_packages_outputs(wine_host, native, references, tmp_path) -> None:
    """One Wine process: the eight reference runs, the state test and 100 LoadLibrary-FreeLibrary
    rounds on the FMU's win64 DLL."""
    folder, interface = native
    dll = folder / "binaries" / "win64" / f"{NATIVE_ID}.dll"
    assert dll.is_file(), f"the FMU has no binaries/win64/{dll.name}"
    vrs = interface.vr_options(ESTIMATOR_INPUTS)
    pairs = [x for s in SCENARIOS for x in (references[s].inputs, tmp_path / f"{s}.out.csv")]
    ref = references[STATE_SCENARIO]
    n, m = state_window(ref.expected["saturation_active"])
    state_out = tmp_path / "state.out.csv"
    run = wine_host.run(wine_host.command("run", folder, interface, *pairs, H, *vrs),
                        wine_host.command("state", folder, interface, ref.inputs, n, m, H, state_out, *vrs),
                        wine_host.command("reload", folder, interface, RELOADS, ref.inputs, "--steps", 10,
                                          "--expect-unload", *vrs),
                        timeout=600)
    assert_ok(run, f"run: {len(SCENARIOS)} input file(s) stepped", "bit-identical", f"reload: {RELOADS} rounds",
              "fmu_host: ok")
    deviations = {}
    for s in SCENARIOS:
        got = read_outputs(tmp_path / f"{s}.out.csv", interface)
        assert_package_outputs(got, references[s].time, references[s].expected, interface, f"win64, {s}")
        deviations[s] = largest_relative_deviation(got, references[s].expected, interface)
    print("largest relative deviation from the package (win64):", deviations)
    window = slice(n, n + m)
    assert_package_outputs(read_outputs(state_out, interface), ref.time[window],
                           {k: v[window] for k, v in ref.expected.items()}, interface, "win64, state")

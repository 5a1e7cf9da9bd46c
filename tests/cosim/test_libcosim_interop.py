"""Our master against libcosim on systems/sbw_plant.ssd, and Gauss-Seidel against Jacobi.

Both masters run a byte-identical copy of ``systems/sbw_plant.ssd`` laid out next to freshly
built FMUs (``<tmp>/systems/sbw_plant.ssd`` with ``../build/fmus/*.fmu``), so libcosim resolves
the ``../`` sources exactly as it does in the repository. Same step (1 ms), same seeds (the
ssd's parameter bindings), 6 s: long enough for the double lane change to steer (the driver
starts turning at about 2.03 s), so the whole closed loop is excited.

Agreement criterion: a sample ``a`` of libcosim matches our ``b`` if
``|a - b| <= 1e-9 max(|b|, floor)``, where ``floor`` is 1e-3 of the signal's peak ``max |b|``
over the run: near a zero crossing an error is judged against a thousandth of the signal's
scale instead of a value that tends to zero.

Difference by design, pinned below: libcosim keeps time as integer nanoseconds and passes
``fmi2DoStep`` the communication point ``t_n = n h_ns / 1e9`` and the step size
``t_{n+1} - t_n`` computed in doubles (``to_double_duration`` in libcosim's ``time.hpp``), which
differs from ``h`` by an ulp from the step at 8 ms on (0.0009999999999999992 s,
0.0010000000000000009 s, ...). Our master passes ``h`` itself every step (``t_n = t0 + n h``
from a step counter). The FMUs integrate over the step size they are given, so the plant
differs by ~1e-15 relative. (The rack's current sensor used to rebuild its coloured-noise
filter, resetting it, whenever the sample period changed in any bit, which made
``rack.motor_current`` differ under libcosim; it now treats steps equal to a relative 1e-9 as
the same step, ``vehicle_models.sensors.GaussMarkov.same_step``.)
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sim_harness.cosim.libcosim import run_libcosim
from sim_harness.cosim.master import simulate_system
from sim_harness.cosim.ssp import FMU_DIRS_ENV, load_system

SSD = Path(__file__).resolve().parents[2] / "systems" / "sbw_plant.ssd"
STOP, H = 6.0, 1e-3
RTOL = 1e-9
FLOOR = 1e-3  # of each signal's peak
RECORD = (
    "vehicle.x", "vehicle.y", "vehicle.yaw", "vehicle.vehicle_speed", "vehicle.yaw_rate",
    "vehicle.lateral_accel", "vehicle.rack_force", "vehicle.feedback_torque_true",
    "vehicle.vehicle_speed_true", "vehicle.yaw_rate_true", "vehicle.lateral_accel_true",
    "rack.steer_angle", "rack.rack_position", "rack.motor_current", "rack.motor_current_true",
    "driver.handwheel_angle", "driver.accel_cmd", "driver.path_lateral_reference",
)  # fmt: skip
#: the closed-loop lateral signals and the longitudinal ones, for Gauss-Seidel vs Jacobi
LATERAL = ("vehicle.y", "vehicle.yaw", "vehicle.yaw_rate", "vehicle.lateral_accel", "vehicle.rack_force",
           "rack.steer_angle", "driver.handwheel_angle")
LONGITUDINAL = ("vehicle.x", "vehicle.vehicle_speed_true")


@pytest.fixture(scope="module")
def ssd(plant_fmus, tmp_path_factory) -> Iterator[Path]:
    """A byte-identical copy of systems/sbw_plant.ssd with the session's FMUs at ../build/fmus."""
    root = tmp_path_factory.mktemp("sbw_plant")
    (root / "systems").mkdir()
    fmus = root / "build" / "fmus"
    fmus.mkdir(parents=True)
    for path in plant_fmus.values():
        shutil.copy2(path, fmus / path.name)
    copy = root / "systems" / SSD.name
    shutil.copyfile(SSD, copy)
    assert copy.read_bytes() == SSD.read_bytes()
    with pytest.MonkeyPatch.context() as mp:  # its ../build/fmus trusted as the checkout's build/fmus is
        mp.setenv(FMU_DIRS_ENV, str(fmus))
        yield copy


@pytest.fixture(scope="module")
def libcosim(ssd) -> dict[str, np.ndarray]:
    return run_libcosim(ssd, STOP, H, RECORD)


def ours(ssd: Path, algorithm: str, step_size: float = H, output_interval: float | None = None):
    result = simulate_system(load_system(ssd), STOP, step_size, record=RECORD, algorithm=algorithm,
                             output_interval=output_interval)
    assert result.complete, result.error
    return result.columns


@pytest.fixture(scope="module")
def jacobi(ssd) -> dict[str, np.ndarray]:
    return ours(ssd, "jacobi")


@pytest.fixture(scope="module")
def gauss_seidel(ssd) -> dict[str, np.ndarray]:
    return ours(ssd, "gauss-seidel")


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max(|b|, FLOOR * max|b|); 0 for two identically zero signals."""
    scale = np.maximum(np.abs(b), FLOOR * np.max(np.abs(b)))
    diff = np.abs(a - b)
    if not np.any(diff):
        return 0.0
    return float(np.max(diff / np.where(scale > 0.0, scale, np.inf)))


def test_the_loop_is_excited(jacobi) -> None:
    """Otherwise agreement would prove little: the lane change steers within the run."""
    for name in LATERAL:
        assert np.max(np.abs(jacobi[name])) > 0.0, name
    assert np.max(np.abs(jacobi["driver.handwheel_angle"])) > 0.5  # rad
    assert np.max(np.abs(jacobi["vehicle.y"])) > 3.0  # m, into the offset lane


def test_libcosim_matches_our_jacobi_master(libcosim, jacobi) -> None:
    n = round(STOP / H) + 1
    assert libcosim["time"].shape == jacobi["time"].shape == (n,)
    assert np.max(np.abs(libcosim["time"] - jacobi["time"])) <= 1e-15  # a few ulps of t
    errors = {name: relative_error(libcosim[name], jacobi[name]) for name in RECORD}
    worst = max(errors, key=errors.get)
    assert errors[worst] <= RTOL, f"{worst}: relative difference {errors[worst]:.3g} > {RTOL}"


def test_initialisation_and_first_steps_are_bit_identical(libcosim, jacobi) -> None:
    """Both masters propagate the connections in Initialization Mode, libcosim as N Jacobi
    iterations (set inputs, get outputs, transfer; N = 3 FMUs), ours as N passes in the listed
    order; with these FMUs that changes nothing, as they compute their outputs at
    fmi2ExitInitializationMode from parameters only. Until the first step where libcosim's
    step size differs from h (the step from 8 ms), every signal, the noisy current included,
    is bit for bit the same."""
    first = first_odd_step(libcosim["time"])
    assert first == 8
    for name in RECORD:
        assert np.array_equal(libcosim[name][: first + 1], jacobi[name][: first + 1]), name


def first_odd_step(times: np.ndarray) -> int:
    """Index of the first step whose double step size ``t[n+1] - t[n]`` is not ``H``."""
    return int(np.flatnonzero(np.diff(times) != H)[0])


def test_libcosim_step_sizes_are_differences_of_nanosecond_time_points(libcosim) -> None:
    """The pinned difference: what libcosim passes to fmi2DoStep (time.hpp: to_double_time_point
    = ns / 1e9, to_double_duration(d, t) = double(t + d) - double(t))."""
    n = np.arange(round(STOP / H) + 1)
    assert np.array_equal(libcosim["time"], n * 1_000_000 / 1e9)
    h = np.diff(libcosim["time"])
    assert h[8] == 0.0009999999999999992 and h[9] == 0.0010000000000000009
    assert np.all(np.abs(h - H) <= np.spacing(libcosim["time"][1:]))  # within an ulp of t
    assert np.count_nonzero(h != H) > 0.9 * h.size  # almost every step from 8 ms on


def test_gauss_seidel_and_jacobi_differ_by_a_small_first_order_delay_error(ssd, jacobi, gauss_seidel) -> None:
    """Jacobi feeds each FMU the previous step's outputs: one extra step (1 ms) of delay on the
    driver -> rack, rack -> vehicle and driver -> vehicle connections compared with the
    Gauss-Seidel order driver, rack, vehicle (the rack reads the last rack force and the
    driver the last pose in both), so 3 ms instead of 1 ms around the driver-rack-vehicle loop.
    Measured at 1 ms over this run, as a fraction of each signal's peak: lateral loop at most
    1.6 % (rack force 1.56 %, lateral acceleration 1.48 %, steer angle 1.47 %, yaw rate
    1.41 %, handwheel 1.22 %, yaw 0.78 %, y 0.21 %), true motor current 4.8 % (the fast
    current loop), x 6.4 mm, speed 3.5 mm/s (1.8e-4); and it halves with the step size
    (first order in h), so it is a discretisation error that vanishes as h -> 0."""

    def peak_fraction(a, b, names):
        return {n: float(np.max(np.abs(a[n] - b[n])) / np.max(np.abs(b[n]))) for n in names}

    lateral = peak_fraction(gauss_seidel, jacobi, LATERAL)
    assert 0.005 < max(lateral.values()) <= 0.02, lateral
    assert peak_fraction(gauss_seidel, jacobi, ["rack.motor_current_true"])["rack.motor_current_true"] <= 0.06
    assert peak_fraction(gauss_seidel, jacobi, ["vehicle.vehicle_speed_true"])["vehicle.vehicle_speed_true"] <= 5e-4
    assert np.max(np.abs(gauss_seidel["vehicle.x"] - jacobi["vehicle.x"])) <= 0.01  # m

    coarse = {alg: ours(ssd, alg, 2 * H, output_interval=10 * H) for alg in ("jacobi", "gauss-seidel")}
    fine = {alg: {n: v[::10] for n, v in run.items()} for alg, run in (("jacobi", jacobi),
                                                                       ("gauss-seidel", gauss_seidel))}
    for name in LATERAL + LONGITUDINAL:
        d_fine = np.max(np.abs(fine["gauss-seidel"][name] - fine["jacobi"][name]))
        d_coarse = np.max(np.abs(coarse["gauss-seidel"][name] - coarse["jacobi"][name]))
        assert 1.7 < d_coarse / d_fine < 2.3, (name, d_coarse / d_fine)


def test_run_libcosim_options(ssd, libcosim) -> None:
    """output_interval subsamples, worker_threads=0 (an annotated copy of the .ssd, FMUs
    stepped in the calling thread) changes nothing, parameters override the ssd's bindings as
    in our master."""
    names = ["vehicle.x", "rack.motor_current", "driver.handwheel_angle"]
    sub = run_libcosim(ssd, 0.2, H, names, output_interval=10 * H, worker_threads=0)
    assert sub["time"].size == 21
    for name in ["time", *names]:
        assert np.array_equal(sub[name], libcosim[name][:201:10]), name

    overrides = {"vehicle.speed_init": 15.0, "rack.noise_seed": 7}
    record = ["vehicle.vehicle_speed_true", "rack.motor_current"]
    theirs = run_libcosim(ssd, 0.05, H, record, parameters=overrides)
    mine = simulate_system(load_system(ssd), 0.05, H, record=record, algorithm="jacobi", parameters=overrides)
    assert theirs["vehicle.vehicle_speed_true"][0] == 15.0
    assert relative_error(theirs["vehicle.vehicle_speed_true"], mine.columns["vehicle.vehicle_speed_true"]) <= RTOL
    assert relative_error(theirs["rack.motor_current"], mine.columns["rack.motor_current"]) <= RTOL
    assert not np.array_equal(theirs["rack.motor_current"][:9], libcosim["rack.motor_current"][:9])  # seed 7


def test_run_libcosim_reports_bad_input(ssd, tmp_path) -> None:
    with pytest.raises(FileNotFoundError):
        run_libcosim(tmp_path / "missing.ssd", 0.01, H, [])
    with pytest.raises(KeyError, match="no variable 'nope'"):
        run_libcosim(ssd, 0.01, H, ["vehicle.nope"])
    with pytest.raises(KeyError, match="no component 'car'"):
        run_libcosim(ssd, 0.01, H, ["car.x"])
    with pytest.raises(ValueError, match="nanoseconds"):
        run_libcosim(ssd, 0.01, 1e-10 / 3, [])
    lonely = tmp_path / "elsewhere" / SSD.name  # ../build/fmus does not exist from here
    lonely.parent.mkdir()
    shutil.copyfile(SSD, lonely)
    with pytest.raises(RuntimeError, match="cannot load"):
        run_libcosim(lonely, 0.01, H, [])


def test_initialisation_failure_in_the_calling_thread_is_an_error(ssd) -> None:
    with pytest.raises(RuntimeError, match=r"rack: fmi2ExitInitializationMode: .*'noise_seed' = -1 is invalid"):
        run_libcosim(ssd, 0.01, H, ["vehicle.x"], parameters={"rack.noise_seed": -1}, worker_threads=0)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one CPU: libcosim's pool has no threads")
def test_initialisation_failure_on_a_pool_thread_aborts_the_process(ssd, tmp_path) -> None:
    """Pinned libcosim 0.11.2 hazard: fixed_step_algorithm::initialize runs setup and
    exitInitializationMode as thread-pool tasks without a try block, so an FMU error there is
    an uncaught exception on a worker thread: std::terminate, the whole process aborts. Only
    fmi2DoStep tasks catch. With worker_threads=0 it is an ordinary error (test above)."""
    script = (
        "import sys\n"
        "from sim_harness.cosim.libcosim import run_libcosim\n"
        "from sim_harness.cosim.process import exit_now\n"
        "try:\n"
        f"    run_libcosim({str(ssd)!r}, 0.01, 1e-3, ['vehicle.x'], parameters={{'rack.noise_seed': -1}})\n"
        "except Exception as exc:\n"
        "    print('CAUGHT', exc)\n"
        "    exit_now(3)\n"
        "exit_now(0)\n"
    )
    env = dict(os.environ, TMPDIR=str(tmp_path))  # libcosim's unpacked FMUs, left by the abort
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[2], env=env)
    assert done.returncode == -signal.SIGABRT, (done.returncode, done.stdout, done.stderr[-2000:])
    assert "terminate called after throwing an instance of 'cosim::error'" in done.stderr

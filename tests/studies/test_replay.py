"""``sbw-fusion replay``: the estimator open loop over a log must give what the closed loop gave.

A bench run (sine_1hz, 3 s, this session's FMUs) records the estimator's six inputs and its
outputs. Its inputs are written to MDF4 with asammdf in non-SI units (deg, km/h, deg/s, g, mm)
and on two rasters (two channel groups, each with its own time array); the replay through each
estimator FMU must equal the closed loop's recorded outputs to 1e-12 where the rasters coincide
with the FMU's step. A log whose second raster is offset by half a step is replayed too, and the
difference the resampling causes reported (and bounded). Bad input: a clear message, exit 2,
nothing written.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim_harness.studies.replay import ReplayError, load_map, read_log, replay

REPO = Path(__file__).resolve().parents[2]
IMU = {"vehicle.vehicle_speed": ("VehSpd", "km/h", 3.6), "vehicle.yaw_rate": ("YawRate", "deg/s", 180 / math.pi),
       "vehicle.lateral_accel": ("LatAcc", "g", 1 / 9.80665)}
RACK = {"rack.steer_angle": ("RoadWhlAng", "deg", 180 / math.pi), "rack.motor_current": ("MotCurr", "A", 1.0),
        "rack.rack_position": ("RackPos", "mm", 1e3)}
INPUT_OF = {"rack.steer_angle": "steer_angle", "vehicle.vehicle_speed": "vehicle_speed",
            "vehicle.yaw_rate": "yaw_rate", "vehicle.lateral_accel": "lateral_accel",
            "rack.motor_current": "motor_current", "rack.rack_position": "rack_position"}
MAP = "step = 0.001\n[inputs]\n" + "".join(
    f'{INPUT_OF[k]} = {{ channel = "{c}", unit = "{u}" }}\n' for k, (c, u, _) in {**IMU, **RACK}.items()) + \
    '[reference]\nchannel = "ColTrq"\nunit = "N.m"\n'


@pytest.fixture(scope="module")
def bench_run(plant_fmus, tmp_path_factory) -> dict[str, np.ndarray]:
    from session_systems import system_on

    from sim_harness.cosim.results import read_result
    from sim_harness.studies.scenario import load_scenario, run_scenario

    folder = tmp_path_factory.mktemp("replay_bench")
    ssd = system_on("sbw_hil.ssd", plant_fmus, folder / "systems")
    text = (REPO / "scenarios" / "evaluation" / "sine_1hz.toml").read_text(encoding="utf-8").split("\n[acceptance]")[0]
    text = "\n".join(f'system = "{ssd}"' if x.startswith("system = ") else
                     "stop_time = 3.0" if x.startswith("stop_time = ") else x for x in text.splitlines())
    (folder / "s.toml").write_text(text + "\n", encoding="utf-8")
    run_scenario(load_scenario(folder / "s.toml"), folder / "run", formats=(".parquet",))
    columns, _ = read_result(folder / "run" / "result.parquet")
    return {k: np.asarray(v, dtype=float) for k, v in columns.items()}


def write_mdf(path: Path, c: dict[str, np.ndarray], rack_shift: float = 0.0) -> None:
    """The bench's inputs in non-SI units: the IMU group on the run's time, the rack group on its own
    time array (the same instants, or shifted by ``rack_shift`` s), and the true torque as the reference."""
    from asammdf import MDF, Signal

    t = c["time"]
    mdf = MDF(version="4.10")
    mdf.append([Signal(c[k] * f, t, name=n, unit=u) for k, (n, u, f) in IMU.items()]
               + [Signal(c["vehicle.feedback_torque_true"], t, name="ColTrq", unit="N.m")])
    tr = t + rack_shift
    mdf.append([Signal(np.interp(tr, t, c[k]) * f, tr, name=n, unit=u) for k, (n, u, f) in RACK.items()])
    mdf.save(str(path), overwrite=True)
    mdf.close()


@pytest.mark.parametrize("fmu", ["SbwTorqueEstimator", "SbwTorqueEstimatorNative"])
def test_the_replay_of_a_bench_log_equals_the_closed_loop(bench_run, plant_fmus, tmp_path, fmu) -> None:
    log, map_path = tmp_path / "bench.mf4", tmp_path / "map.toml"
    write_mdf(log, bench_run)
    map_path.write_text(MAP, encoding="utf-8")
    got = replay(log, map_path, plant_fmus[fmu])
    assert got.time.size == bench_run["time"].size and np.abs(got.time - bench_run["time"]).max() < 1e-12
    for name in ("torque_dr", "torque_do", "torque_fusion", "torque_fusion_paper", "front_grip_utilization"):
        closed = bench_run[f"estimator.{name}"]
        assert np.abs(got.outputs[name] - closed).max() <= 1e-12 * max(1.0, np.abs(closed).max()), name
    assert got.nan_counts == dict.fromkeys(got.nan_counts, 0)
    rows = {r["method"]: r for r in got.metrics}
    assert rows["fusion"]["rmse"] < rows["dr"]["rmse"]  # scored against the log's reference channel


def test_a_log_on_rasters_that_do_not_coincide_is_resampled_and_the_difference_reported(
        bench_run, plant_fmus, tmp_path, capsys) -> None:
    log, map_path = tmp_path / "shifted.mf4", tmp_path / "map.toml"
    write_mdf(log, bench_run, rack_shift=0.0005)  # the rack's raster half a step after the IMU's
    map_path.write_text(MAP, encoding="utf-8")
    got = replay(log, map_path, plant_fmus["SbwTorqueEstimator"])
    # the grid starts where both rasters have begun; the rack channels are interpolated on it
    assert got.time[0] == pytest.approx(bench_run["time"][0] + 0.0005, abs=1e-12)
    t, closed = bench_run["time"], bench_run["estimator.torque_fusion"]
    difference = np.abs(got.outputs["torque_fusion"] - np.interp(got.time, t, closed))
    with capsys.disabled():
        print(f"\nresampling a raster offset by half a step: torque_fusion differs from the closed loop by "
              f"{difference.max():.3g} N.m at most, {np.sqrt(np.mean(difference ** 2)):.3g} N.m RMS")
    assert 0.0 < difference.max() < 0.5  # not equal, and not far: the interpolation of a 1 ms raster


def test_csv_and_parquet_logs_read_as_the_mdf_does(bench_run, tmp_path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = bench_run["time"][:50]
    v = bench_run["rack.motor_current"][:50].copy()
    v[7] = np.nan
    (tmp_path / "log.csv").write_text("time,MotCurr\n" + "".join(
        f"{float(a)!r},{'' if np.isnan(b) else repr(float(b))}\n" for a, b in zip(t, v, strict=True)), encoding="utf-8")
    pq.write_table(pa.table({"time": t, "MotCurr": v}), tmp_path / "log.parquet")
    for name in ("log.csv", "log.parquet"):
        (tt, vv), = read_log(tmp_path / name, ["MotCurr"]).values()
        assert np.array_equal(tt, t) and np.array_equal(np.isnan(vv), np.isnan(v))
        assert np.array_equal(vv[~np.isnan(v)], v[~np.isnan(v)])


def test_bad_logs_and_maps_are_refused_naming_what_is_wrong(bench_run, plant_fmus, tmp_path, capsys) -> None:
    from sim_harness.cli import main

    good_map = tmp_path / "map.toml"
    good_map.write_text(MAP, encoding="utf-8")
    log = tmp_path / "bench.mf4"
    write_mdf(log, bench_run)
    cases = []
    bad_unit = tmp_path / "unit.toml"
    bad_unit.write_text(MAP.replace('unit = "km/h"', 'unit = "mph"'), encoding="utf-8")
    cases.append(([str(log), "--map", str(bad_unit)], "unknown unit 'mph' for channel 'VehSpd'; allowed: m/s, km/h"))
    missing = tmp_path / "missing.toml"
    missing.write_text(MAP.replace('channel = "YawRate"', 'channel = "YawRat"'), encoding="utf-8")
    cases.append(([str(log), "--map", str(missing)], "no channel 'YawRat' (the map names it)"))
    short = tmp_path / "short.csv"
    short.write_text("time,a\n0.0,1\n0.0005,2\n", encoding="utf-8")
    one = tmp_path / "one.toml"
    one.write_text("\n".join(x.replace('"VehSpd"', '"a"').replace('"YawRate"', '"a"').replace('"LatAcc"', '"a"')
                             .replace('"RoadWhlAng"', '"a"').replace('"MotCurr"', '"a"').replace('"RackPos"', '"a"')
                             for x in MAP.split("[reference]")[0].splitlines()), encoding="utf-8")
    cases.append(([str(short), "--map", str(one)], "less than one step of 0.001 s"))
    back = tmp_path / "back.csv"
    back.write_text("time,a\n0.0,1\n0.002,2\n0.001,3\n", encoding="utf-8")
    cases.append(([str(back), "--map", str(one)], "the time base of channel 'a' does not increase strictly"))
    partial = tmp_path / "partial.toml"
    partial.write_text(MAP.split("rack_position")[0], encoding="utf-8")
    cases.append(([str(log), "--map", str(partial)], "[inputs] must name exactly steer_angle"))
    cases.append(([str(tmp_path / "nope.mf4"), "--map", str(good_map)], "does not exist"))
    cases.append(([str(good_map), "--map", str(good_map)], "unknown format '.toml'"))
    cases.append(([str(log), "--map", str(good_map), "--fmu", str(good_map)], "allowed: an FMI 2.0 co-simulation FMU"))
    out = tmp_path / "out"
    for argv, words in cases:
        fmu = [] if "--fmu" in argv else ["--fmu", str(plant_fmus["SbwTorqueEstimatorNative"])]
        assert main(["replay", *argv, "--out", str(out), *fmu]) == 2
        err = capsys.readouterr().err
        assert words in err, err
        assert not out.exists()  # nothing half-written
    with pytest.raises(ReplayError, match="step must be a number of seconds in"):
        bad_step = tmp_path / "step.toml"
        bad_step.write_text(MAP.replace("step = 0.001", "step = 0"), encoding="utf-8")
        load_map(bad_step)
    # and a good one writes the whole folder
    assert main(["replay", str(log), "--map", str(good_map), "--out", str(out),
                 "--fmu", str(plant_fmus["SbwTorqueEstimatorNative"])]) == 0
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "estimates.parquet", "estimates.png", "report.md"]
    assert "| fusion |" in (out / "report.md").read_text(encoding="utf-8")

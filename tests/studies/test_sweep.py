"""Sweeps on Dask (sim_harness.studies.sweep): the file, the expansion, kept FMU instances, a real
scheduler with two worker processes, an invalid grid point, a sweep killed mid-way and resumed.

The co-simulations are the bench of ``systems/sbw_hil.ssd`` on this session's FMUs, over the
2 Hz sine scenario cut to 1 s of simulated time, so that each run takes well under a second.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from session_systems import system_on

from sim_harness.cosim import master
from sim_harness.cosim.instances import POOL
from sim_harness.studies.sweep import SweepError, expand, fingerprint, load_sweep, run_sweep

REPO = Path(__file__).resolve().parents[2]
QUIET = dict(log=lambda *_: None, progress=lambda *_: None)


@pytest.fixture(scope="session")
def bench(plant_fmus, tmp_path_factory) -> Path:
    """``root/systems/sbw_hil.ssd`` on this session's FMUs and ``root/scenarios/sine_2hz.toml``."""
    root = tmp_path_factory.mktemp("sweep_bench")
    system_on("sbw_hil.ssd", plant_fmus, root / "systems")
    (root / "scenarios").mkdir()
    scenario = (REPO / "scenarios" / "evaluation" / "sine_2hz.toml").read_text(encoding="utf-8")
    scenario = scenario.replace('"../../systems/sbw_hil.ssd"', '"../systems/sbw_hil.ssd"')
    (root / "scenarios" / "sine_2hz.toml").write_text(scenario, encoding="utf-8")
    return root


def sweep_file(folder: Path, name: str, body: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenario = "scenarios/sine_2hz.toml"\nseed = 7\ntimeout = 60.0\n{body}',
                    encoding="utf-8")
    return path


SMALL = """
[grid]
"stop_time" = [1.0]
"vehicle.mu" = [0.5, 0.8, -1.0]
[random]
draws = 2
"vehicle.sensor_seed" = { integers = [0, 100000] }
"""


def table(path: Path) -> dict[str, list]:
    t = pq.read_table(path).to_pydict()
    order = sorted(range(len(t["run_id"])), key=lambda i: (t["run_id"][i], str(t["method"][i])))
    return {k: [v[i] for i in order] for k, v in t.items() if k != "wall_time_s"}


# ------------------------------------------------------------- the file and its runs


@pytest.mark.parametrize(("body", "message"), [
    ('colour = "red"\n', "unknown key.*colour"),
    ('[grid]\n"vehicle.mu" = []\n', r"\[grid\] vehicle.mu must be a non-empty list"),
    ('[grid]\nmu = [0.5]\n', r"name 'mu': allowed 'component.variable'"),
    ('[random]\n"vehicle.mu" = { beta = [1, 2] }\n', r"\[random\] vehicle.mu must be one of"),
    ('[random]\n"vehicle.mu" = { uniform = [0.8, 0.2] }\n', "low < high"),
    ('[random]\ndraws = 0\n', "draws must be an integer >= 1"),
    # a section that is not a table (a Python error before)
    ('grid = 5\n', r"bad.toml: 'grid' must be a table of 'component.variable' = \[values\], found 5$"),
    ('random = [1]\n', r"'random' must be a table of draws = N and 'component.variable' = "
                       r"\{ distribution = \[a, b\] \}, found \[1\]$"),
    ('same = "x"\n', r"'same' must be a table of 'component.variable' = 'another.parameter', found 'x'$"),
    ('[grid]\n"vehicle.mu" = [0.5]\n[random]\n"vehicle.mu" = { uniform = [0.1, 0.2] }\n', "more than one of"),
    # the values' types, against the FMUs' variables: refused at load, not in every run
    ('[grid]\n"vehicle.mu" = [0.5, "0.8"]\n', r"\[grid\] vehicle.mu = '0.8': '0.8' is not a number: allowed a number "
                                            r"\(vehicle.mu is a Real parameter of VehiclePlantNative\)"),
    ('[grid]\n"vehicle.road_class" = [0, 2.5]\n', r"\[grid\] vehicle.road_class = 2.5: 2.5 is not an integer"),
    ('[grid]\n"driver.maneuver" = ["dlc", 3]\n', r"driver.maneuver = 3: 3 is not a string: allowed a string"),
    ('[grid]\n"stop_time" = [1.0, "2"]\n', r"\[grid\] stop_time = '2' \(str\): allowed a number of seconds"),
    ('[grid]\n"step_size" = [0]\n', r"\[grid\] step_size = 0 \(int\): allowed a number of seconds in \(0, inf\)"),
    ('[grid]\n"vehicle.muu" = [0.5]\n', r"\[grid\] vehicle.muu: the scenario's system .* has no such variable"),
    ('[grid]\n"vehicle.yaw_rate" = [0.5]\n', r"vehicle.yaw_rate: an output of VehiclePlantNative, not a parameter"),
    ('[random]\n"vehicle.road_class" = { uniform = [0, 3] }\n',
     r"\[random\] vehicle.road_class: uniform draws are not values of an Integer parameter of VehiclePlantNative: "
     r"allowed \{ integers = \[low, high\) \}"),
    ('[same]\n"vehicle.mu" = "driver.maneuver"\n', r"\[same\] vehicle.mu = 'sine': 'sine' is not a number"),
    ('[same]\n"vehicle.mu" = "vehicle.nothing"\n', r"vehicle.nothing is neither swept nor set by the scenario"),
    # draws checked against numpy's bounds, the variable's type and its declared range
    ('[random]\n"vehicle.sensor_seed" = { integers = [0, 1e30] }\n',
     r"bad.toml:6: \[random\] vehicle.sensor_seed: the highest draw of \{ integers = \[0, 1e\+30\] \}, "
     r"1000000000000000019884624838655: 1000000000000000019884624838655 is outside the 32-bit range of an FMI "
     r"Integer: allowed an integer \(vehicle.sensor_seed is an Integer parameter of VehiclePlantNative\)$"),
    ('[random]\n"vehicle.road_class" = { integers = [2, 9] }\n',
     r"the highest draw of \{ integers = \[2, 9\] \}, 8: 8 is outside the range the FMU declares for it: "
     r"allowed one of 0, 1, 2, 3, 4, 5 \(vehicle.road_class is an Integer"),
    ('[random]\n"vehicle.mass" = { integers = [1000, 1e30] }\n', r"the highest draw .* is outside the range the "
                                                                  r"FMU declares for it: allowed \[1.0, 100000.0\] kg"),
    ('[random]\n"vehicle.sensor_seed" = { integers = [0.2, 0.5] }\n',
     r"bad.toml:6: \[random\] vehicle.sensor_seed = \{ integers = \[0.2, 0.5\] \}: no integer lies"),
    ('[random]\n"vehicle.mu" = { uniform = [0.0, 0.5] }\n',
     r"vehicle.mu: the lowest draw of \{ uniform = \[0, 0.5\] \}, 0.0: 0.0 is outside the range the FMU declares "
     r"for it: allowed \(0.0, 1.5\] \(vehicle.mu is a Real parameter of VehiclePlantNative\)$"),
    ('[random]\n"vehicle.mu" = { uniform = [0.5, 1.6] }\n', r"vehicle.mu: the highest, just below high, draw of "
                                                             r"\{ uniform = \[0.5, 1.6\] \}, 1.59"),
    ('[random]\n"vehicle.mass" = { normal = [-5.0, 1.0] }\n',
     r"vehicle.mass: the mean draw of \{ normal = \[-5, 1\] \}"),
    ('[random]\n"stop_time" = { uniform = [-1e308, 1e308] }\n',
     r"stop_time = \{ uniform = \[-1e\+308, 1e\+308\] \}: a width of inf: allowed high - low below 1.798e\+308"),
    ('[random]\n"stop_time" = { uniform = [0.0, 1.0] }\n', r"draws 0 s or less: allowed a number of seconds in "
                                                            r"\(0, inf\)"),
    ('[random]\n"vehicle.mu" = { uniform = [0.5, 0.8] }\n[same]\n"vehicle.sensor_seed" = "vehicle.mu"\n',
     r"\[same\] vehicle.sensor_seed: uniform draws are not values of an Integer"),
    ('[random]\n"vehicle.speed_init" = { uniform = [50.0, 150.0] }\n'
     '[same]\n"driver.target_speed" = "vehicle.speed_init"\n',
     r"\[random\] vehicle.speed_init: the highest, just below high, draw"),
    # a value twice in a grid (as the variable's type) is refused, naming the line
    ('[grid]\n"vehicle.mu" = [0.5, 0.5]\n',
     r"bad.toml:6: \[grid\] vehicle.mu lists 0.5 twice \(values 1 and 2 of 2\): every run would be made twice, "
     r"with one run id; allowed: distinct values \(remove the repeat\)$"),
    ('[grid]\n"vehicle.mu" = [0.8, 1, 0.5, 1.0]\n', r"bad.toml:6: \[grid\] vehicle.mu lists 1 and 1.0, one value "
                                                     r"\(values 2 and 4 of 4\)"),
    ('[grid]\n"vehicle.road_class" = [0, 2, 2.0]\n', r"vehicle.road_class lists 2 and 2.0, one value"),
    ('[grid]\n"stop_time" = [1, 2.0, 1.0]\n', r"\[grid\] stop_time lists 1 and 1.0, one value \(values 1 and 3"),
    ('[grid]\n"driver.maneuver" = ["dlc", "sine", "dlc"]\n', r"driver.maneuver lists 'dlc' twice \(values 1 and 3"),
    ('[grid]\n"vehicle.mu" = [\n  0.4,\n  0.6,\n]\n"driver.target_speed" = [20, 20]\n',
     r"bad.toml:10: \[grid\] driver.target_speed lists 20 twice"),
])
def test_a_bad_sweep_file_is_refused_with_what_is_allowed(bench, body: str, message: str) -> None:
    with pytest.raises(SweepError, match=message):
        load_sweep(sweep_file(bench, "bad", body))


def test_draws_within_the_declared_range_are_fine(bench) -> None:
    sweep = load_sweep(sweep_file(bench, "ok", '[random]\n"vehicle.mu" = { uniform = [0.5, 1.5] }\n'
                                              '"vehicle.sensor_seed" = { integers = [0, 2147483648] }\n'))
    assert sweep.random == {"vehicle.mu": ("uniform", 0.5, 1.5), "vehicle.sensor_seed": ("integers", 0.0, 2.0**31)}


def test_a_sweep_file_that_is_not_utf8_is_refused_naming_the_file_and_the_line(bench) -> None:
    """A sweep file in Latin-1 gave a bare UnicodeDecodeError, no file named."""
    path = bench / "latin1.toml"
    path.write_bytes(b'name = "latin1"\nscenario = "scenarios/sine_2hz.toml"\ndescription = "\xb5 = 0.5"\n')
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    assert str(info.value) == (f"{path}:3: not UTF-8 text (byte 0xb5 at offset 68): allowed a TOML file in UTF-8")


def test_the_runs_are_the_grid_times_numpys_seeded_draws(bench) -> None:
    path = sweep_file(bench, "grid", """
[grid]
"vehicle.mu" = [0.5, 0.8]
"driver.target_speed" = [18.0, 20.0, 22.0]
[random]
draws = 3
"vehicle.sensor_seed" = { integers = [0, 1000] }
"rack.current_noise" = { uniform = [0.4, 0.8] }
[same]
"vehicle.speed_init" = "driver.target_speed"
""")
    sweep = load_sweep(path)
    runs = expand(sweep, fingerprint(sweep))
    assert len(runs) == 2 * 3 * 3
    draws = []
    for d in range(3):
        rng = np.random.default_rng([7, d])
        draws.append((int(rng.integers(0, 1000)), float(rng.uniform(0.4, 0.8))))
    k = 0
    for mu in (0.5, 0.8):
        for speed in (18.0, 20.0, 22.0):
            for seed, noise in draws:
                assert runs[k].params == {"vehicle.mu": mu, "driver.target_speed": speed, "vehicle.sensor_seed": seed,
                                          "rack.current_noise": noise, "vehicle.speed_init": speed}
                k += 1
    assert len({r.run_id for r in runs}) == len(runs)
    assert [r.run_id for r in expand(load_sweep(path), fingerprint(sweep))] == [r.run_id for r in runs]
    # another identity (a changed scenario or FMU) gives other ids
    assert not {r.run_id for r in expand(sweep, "other")} & {r.run_id for r in runs}


def test_kept_instances_reset_between_runs_give_the_runs_of_fresh_ones(bench) -> None:
    """fmi2Reset brings parameters back to their defaults: a parameter set in one run must not
    leak into the next. Three different runs in a row on kept instances equal fresh ones."""
    from sim_harness.cosim.ssp import load_system
    from sim_harness.studies.scenario import load_scenario

    scenario = load_scenario(bench / "scenarios" / "sine_2hz.toml")
    variants = [{**scenario.overrides, "vehicle.mu": 0.5}, {"driver.maneuver": "dlc", "vehicle.speed_init": 20.0},
                {**scenario.overrides, "estimator.measurement_noise": 3.0}]
    record = ["vehicle.feedback_torque_true", "estimator.torque_fusion_paper", "rack.motor_current"]

    def runs() -> list[dict[str, np.ndarray]]:
        out = []
        with load_system(scenario.system) as system:
            for params in variants:
                result = master.simulate_system(system, 0.6, 0.001, record=record, parameters=params)
                assert result.complete, result.error
                out.append(result.columns)
        return out

    fresh = runs()
    POOL.keep()
    try:
        kept = runs()
        first_instances = dict(POOL.kept)
        again = runs()
        assert len(first_instances) == 4 and all(POOL.kept[k] is v for k, v in first_instances.items())
    finally:
        POOL.release()
    assert POOL.kept is None
    for a, b, c in zip(fresh, kept, again, strict=True):
        for name in a:
            assert np.array_equal(a[name], b[name]) and np.array_equal(a[name], c[name]), name
    # (R, measurement_noise, is the paper filter's: it shows in torque_fusion_paper)
    assert not np.array_equal(fresh[0]["estimator.torque_fusion_paper"], fresh[2]["estimator.torque_fusion_paper"])


def test_a_run_over_its_wall_time_limit_stops_with_a_timeout(bench) -> None:
    from sim_harness.cosim.ssp import load_system

    with load_system(bench / "systems" / "sbw_hil.ssd") as system:
        result = master.simulate_system(system, 5.0, 0.001, record=["vehicle.yaw_rate"], timeout=1e-6)
    assert not result.complete
    assert result.error.startswith("timeout: the run took longer than its wall-time limit")
    assert len(result.columns["time"]) >= 1


# ------------------------------------------------------------- sweeps on a cluster


@pytest.fixture(scope="session")
def embedded(bench, tmp_path_factory):
    out = tmp_path_factory.mktemp("embedded") / "out"
    return run_sweep(sweep_file(bench, "small", SMALL), out, workers=2, **QUIET)


def test_an_invalid_grid_point_is_reported_and_the_others_complete(embedded) -> None:
    result = embedded
    assert len(result.runs) == 6
    failed = result.failed
    assert sorted(r["params"]["vehicle.mu"] for r in failed) == [-1.0, -1.0]
    for rec in failed:  # refused before the FMUs are instantiated, with the range they declare
        assert "parameter vehicle.mu (Real): -1.0 is outside the range the FMU declares for it: allowed (0.0, 1.5]" \
            in rec["error"]
    t = pq.read_table(result.out / "metrics.parquet").to_pydict()
    assert len(t["run_id"]) == 4 * 4 + 2  # dr, do, fusion_paper, fusion per complete run
    assert sorted(set(t["method"]) - {None}) == ["do", "dr", "fusion", "fusion_paper"]
    ok = [i for i, s in enumerate(t["status"]) if s == "ok"]
    assert all(np.isfinite(t["rmse"][i]) and t["rmse"][i] > 0 for i in ok)
    assert {t["vehicle.mu"][i] for i in ok} == {0.5, 0.8}
    report = (result.out / "report.md").read_text(encoding="utf-8")
    assert "## Failed runs" in report and report.count("-1.0 is outside the range the FMU declares") == 2
    assert (result.out / "rmse_vs_vehicle_mu.png").read_bytes()[:4] == b"\x89PNG"
    # the time series of each complete run, as one Hive-partitioned dataset
    import pyarrow.dataset as ds

    data = ds.dataset(result.out / "timeseries", partitioning="hive")
    assert sorted(set(data.to_table(columns=["run_id"]).column("run_id").to_pylist())) == sorted(
        r.run_id for r in result.runs if result.records[r.run_id]["status"] == "ok")


def _fusion_over_best(run: dict, metric: str) -> float:
    e = {row["method"]: row[metric] for row in run["rows"]}
    return e["fusion"] / min(e["dr"], e["do"])


def _quantile(ordered: list[float], q: float) -> float:
    """The q-quantile of sorted values, linear between the two nearest ranks (numpy's default)."""
    at = q * (len(ordered) - 1)
    low = int(at)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (at - low) * (ordered[high] - ordered[low])


def test_the_win_shares_and_worst_runs_are_the_runs_metrics(embedded) -> None:
    """The report's win shares of the fusion against DR, DO and both, and its worst runs, recomputed
    from the per-run records (runs/<id>.json, plain json) without the report's code."""
    runs = [json.loads(p.read_text(encoding="utf-8")) for p in (embedded.out / "runs").glob("*.json")]
    ok = [r for r in runs if r["status"] == "ok"]
    assert len(ok) == 4
    text = (embedded.out / "report.md").read_text(encoding="utf-8")
    section = text.split("## Where the fusion wins", 1)[1]
    assert f"Complete runs with DR, DO and fusion: {len(ok)}." in section
    lines = {c[0]: c for c in ([x.strip() for x in line.strip().strip("|").split("|")]
                               for line in section.splitlines() if line.startswith("| "))}
    margins = {}
    for metric, label in (("rmse", "RMSE"), ("max_error", "maximum error")):
        below = {"dr": 0, "do": 0, "both": 0}
        for r in ok:
            e = {row["method"]: row[metric] for row in r["rows"]}
            below["dr"] += e["fusion"] < e["dr"]
            below["do"] += e["fusion"] < e["do"]
            below["both"] += e["fusion"] < e["dr"] and e["fusion"] < e["do"]
            margins.setdefault(metric, []).append((e["fusion"] - min(e["dr"], e["do"]), r["run_id"]))
        n = len(ok)
        assert lines[label][1:] == [f"{below[k]} of {n} ({100.0 * below[k] / n:.1f} %)" for k in ("dr", "do", "both")]
        # the fusion's error over the better input's: median, 90th percentile (linear interpolation) and worst
        ratios = sorted(_fusion_over_best(r, metric) for r in ok)
        assert [float(x) for x in lines[f"{label} ratio"][1:]] == pytest.approx(
            [_quantile(ratios, 0.5), _quantile(ratios, 0.9), ratios[-1]], abs=5e-4)
        heading = f"### The {n} worst runs by fusion {label} minus the better of DR and DO"
        rows = [[c.strip() for c in x.strip().strip("|").split("|")]
                for x in text.split(heading, 1)[1].split("\n\n", 2)[1].splitlines()[2:]]
        expected = dict((i, m) for m, i in margins[metric])
        assert sorted(c[0] for c in rows) == sorted(expected)  # all 4 listed (at most 10 are)
        shown = [float(c[1]) for c in rows]
        assert shown == pytest.approx([expected[c[0]] for c in rows], abs=5e-4)
        assert shown == sorted(shown, reverse=True)  # the worst first
        assert all(c[2:] for c in rows)  # the runs' parameters beside them


def test_a_rerun_skips_complete_runs_and_retries_failed_ones(bench, embedded) -> None:
    before = {p.name: p.stat().st_mtime_ns for p in (embedded.out / "timeseries").rglob("*.parquet")}
    again = run_sweep(sweep_file(bench, "small", SMALL), embedded.out, workers=1, **QUIET)
    assert again.skipped == 4 and len(again.failed) == 2
    assert {p.name: p.stat().st_mtime_ns for p in (embedded.out / "timeseries").rglob("*.parquet")} == before
    assert table(again.out / "metrics.parquet") == table(embedded.out / "metrics.parquet")


def test_cli_sweep_exit_status_and_bad_input(bench, embedded, tmp_path, capsys) -> None:
    from sim_harness.cli import main

    path = sweep_file(bench, "small", SMALL)
    assert main(["sweep", str(path), "--out", str(embedded.out), "--workers", "1"]) == 1  # two runs fail
    done = capsys.readouterr()
    assert "FAILED run" in done.err
    assert "sweep small: 6 runs (1 stop_time x 3 vehicle.mu x 2 draws)\n" in done.out  # before any run
    assert main(["sweep", str(path), "--out", str(tmp_path / "x"), "--workers", "0"]) == 2
    assert main(["sweep", str(path), "--out", str(tmp_path / "x"), "--workers", "1",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert main(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--workers 0: allowed an integer >= 1" in err and "no such sweep file" in err
    assert not (tmp_path / "x").exists()


def test_a_value_twice_in_a_grid_is_refused_before_anything_is_written(bench, tmp_path, capsys) -> None:
    """``vehicle.mu = [0.5, 0.5]`` ran, then exited 2 with only a run id as
    the message and wrote no metrics. Now refused before the planning, naming the line, the key
    and the value, with nothing written."""
    from sim_harness.cli import main

    path = sweep_file(bench, "twice", '[grid]\n"stop_time" = [1.0]\n"vehicle.mu" = [0.5, 0.5]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 2
    done = capsys.readouterr()
    assert (f"sbw-fusion sweep: error: {path}:7: [grid] vehicle.mu lists 0.5 twice (values 1 and 2 of 2): every run "
            "would be made twice, with one run id; allowed: distinct values (remove the repeat)") in done.err
    assert "runs (" not in done.out  # refused before the planning
    assert not out.exists()


def test_draws_beyond_the_variables_type_are_refused_before_the_planning(bench, tmp_path, capsys) -> None:
    """``integers = [0, 1e30]`` failed after the planning with numpy's
    'high is out of bounds for int64'."""
    from sim_harness.cli import main

    out = tmp_path / "out"
    for body, message in (('"vehicle.sensor_seed" = { integers = [0, 1e30] }', "is outside the 32-bit range of an "
                                                                               "FMI Integer: allowed an integer"),
                          ('"vehicle.mass" = { integers = [1000, 1e30] }', "allowed [1.0, 100000.0] kg"),
                          ('"vehicle.mu" = { uniform = [0, 1] }', "allowed (0.0, 1.5]")):
        path = sweep_file(bench, "huge_draws", f"[grid]\n\"stop_time\" = [1.0]\n[random]\n{body}\n")
        assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 2
        done = capsys.readouterr()
        assert f"sbw-fusion sweep: error: {path}:8: [random] " in done.err and message in done.err, done.err
        assert "runs (" not in done.out and "int64" not in done.err
        assert not out.exists()


def test_draws_that_repeat_are_runs_of_their_own_and_a_rerun_counts_each(bench, tmp_path) -> None:
    """Two draws of the same values (integers from a range of one) are two runs of a Monte Carlo
    sample: each has its own run id (the first keeps the id it always had), so each is run,
    recorded and counted once; a rerun skips both. A record copied over another run's is not
    taken for that run's."""
    import hashlib

    from sim_harness.studies.sweep import _completed

    path = sweep_file(bench, "repeat", '[grid]\n"stop_time" = [1.0]\n[random]\ndraws = 2\n'
                                       '"vehicle.sensor_seed" = { integers = [5, 6] }\n')
    sweep = load_sweep(path)
    identity = fingerprint(sweep)
    runs = expand(sweep, identity)
    params = {"stop_time": 1.0, "vehicle.sensor_seed": 5}
    assert [r.params for r in runs] == [params, params]
    first = json.dumps({"identity": identity, "params": params}, sort_keys=True)
    assert runs[0].run_id == hashlib.sha256(first.encode()).hexdigest()[:16]
    assert runs[1].run_id != runs[0].run_id
    out = tmp_path / "out"
    result = run_sweep(path, out, workers=1, **QUIET)
    assert not result.failed and len(result.records) == 2
    assert sorted(pq.read_table(out / "metrics.parquet").column("run_id").to_pylist()) == sorted(
        [r.run_id for r in runs] * 4)
    assert run_sweep(path, out, workers=1, **QUIET).skipped == 2
    # the record of run 0 under run 1's name: run 1 is not complete
    (out / "runs" / f"{runs[1].run_id}.json").write_bytes((out / "runs" / f"{runs[0].run_id}.json").read_bytes())
    assert list(_completed(out, runs)) == [runs[0].run_id]


def test_an_unreachable_scheduler_is_a_clear_error(bench, tmp_path) -> None:
    with pytest.raises(SweepError, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_sweep(sweep_file(bench, "small", SMALL), tmp_path / "out", scheduler="tcp://127.0.0.1:9",
                  connect_timeout=2.0, **QUIET)
    assert not list((tmp_path / "out" / "runs").glob("*"))


def test_the_runs_are_counted_from_the_grid_and_a_million_are_refused_before_expanding(
        bench, tmp_path, monkeypatch, capsys) -> None:
    """A sweep of 1,000,000 runs was accepted silently (the client grew to 700 MB, the first run
    started after 26 s): the runs are counted from the grid sizes, none expanded, and more than
    the limit (10,000 unless --max-runs allows more) are refused with nothing written."""
    import sim_harness.studies.sweep as sweep_module
    import sim_harness.studies.sweep.runner as sweep_runner
    from sim_harness.cli import main

    values = ", ".join(f"{0.1 + i * 1e-3:.3f}" for i in range(1000))
    path = sweep_file(bench, "million", f'[grid]\n"vehicle.mu" = [{values}]\n'
                                        f'"vehicle.sensor_seed" = [{", ".join(map(str, range(1000)))}]\n')
    monkeypatch.setattr(sweep_runner, "expand", lambda *a, **k: pytest.fail("runs expanded before the check"))
    assert sweep_module.count_runs(load_sweep(path)) == 1_000_000
    with pytest.raises(SweepError) as info:
        run_sweep(path, tmp_path / "out", workers=1, **QUIET)
    assert str(info.value) == (f"{path}: 1000000 runs (1000 vehicle.mu x 1000 vehicle.sensor_seed x 1 draw), over the "
                               "limit of 10000 runs: sweep fewer values or draws, or raise the limit with --max-runs N")
    with pytest.raises(SweepError, match="over the limit of 999999 runs"):
        run_sweep(path, tmp_path / "out", max_runs=999_999, **QUIET)
    small = sweep_file(bench, "small", SMALL)
    assert main(["sweep", str(small), "--out", str(tmp_path / "out"), "--max-runs", "5"]) == 2
    assert "6 runs (1 stop_time x 3 vehicle.mu x 2 draws), over the limit of 5 runs" in capsys.readouterr().err
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--max-runs", "0"]) == 2
    assert "--max-runs 0: allowed an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_run_over_the_size_limits_is_refused_before_the_sweep_starts(bench, tmp_path) -> None:
    """Every grid value of stop_time and step_size is sized (rows x columns x 8 bytes, steps)
    against the limits the workers will run under, before anything is written."""
    from sim_harness.cosim.limits import Limits

    path = sweep_file(bench, "huge", '[grid]\n"stop_time" = [1.0, 1e300]\n')
    with pytest.raises(SweepError) as info:
        run_sweep(path, tmp_path / "out", workers=1, **QUIET)
    assert str(info.value) == (f"{path}: stop_time = 1e+300 s ([grid] stop_time), step_size = 0.001 s (the scenario's "
                               "step_size): 1e+303 steps, over the limit of 100000000 steps; raise the limit with "
                               "--max-steps N (Python: sim_harness.cosim.limits.allowing)")
    path = sweep_file(bench, "one", '[grid]\n"stop_time" = [1.0]\n')
    with pytest.raises(SweepError, match=r"stop_time = 1.0 s \(\[grid\] stop_time\), .*: a record of 1001 rows x 6 "
                                         r"columns x 8 bytes = 46.9 KiB, over the limit of 0.01 MiB"):
        run_sweep(path, tmp_path / "out", limits=Limits(max_record_mb=0.01), **QUIET)
    assert not (tmp_path / "out").exists()


def test_ctrl_c_stops_a_sweep_keeps_its_runs_and_the_next_invocation_resumes(bench, tmp_path) -> None:
    """SIGINT to the sweep's process group (what Ctrl-C at a terminal sends) once hung for over
    30 s and ended in a KeyboardInterrupt traceback. Now: exit 130, a message, no traceback, the
    cluster's processes gone, the finished runs kept, and the next invocation skips them."""
    import psutil

    path = sweep_file(bench, "ctrl_c", """
[grid]
"stop_time" = [1.0]
"vehicle.mu" = [0.4, 0.6, 0.8, 1.0]
[random]
draws = 2
"vehicle.sensor_seed" = { integers = [0, 100000] }
""")
    out = tmp_path / "out"
    cli = Path(sys.executable).with_name("sbw-fusion")
    job = subprocess.Popen([str(cli), "sweep", str(path), "--out", str(out), "--workers", "2"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "runs").is_dir() or not list((out / "runs").glob("*.json")):
            assert job.poll() is None and time.monotonic() < deadline, "no run finished"
            time.sleep(0.05)
        family = psutil.Process(job.pid).children(recursive=True)
        assert family, "the cluster's worker processes"
        os.killpg(job.pid, signal.SIGINT)  # the whole group, as a terminal does
        _, stderr = job.communicate(timeout=60)
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
            job.communicate(timeout=30)
    assert job.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    kept = [json.loads(p.read_text(encoding="utf-8")) for p in (out / "runs").glob("*.json")]
    assert kept and all(r["status"] == "ok" for r in kept)
    assert (f"sbw-fusion sweep: {path}: interrupted (Ctrl-C): {len(kept)} of 8 runs complete, kept in {out}; the "
            "workers are stopped. Run the same command again to resume (complete runs are skipped)") in stderr
    _, alive = psutil.wait_procs(family, timeout=30)
    assert not alive, alive
    assert not (out / "metrics.parquet").exists()
    result = run_sweep(path, out, workers=1, **QUIET)
    assert result.skipped == len(kept) and len(result.records) == 8 and not result.failed
    assert not list(out.rglob("*.part"))


def _start(*args: str, **kwargs) -> subprocess.Popen:
    dask = Path(sys.executable).with_name("dask")
    return subprocess.Popen([str(dask), *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **kwargs)


def test_a_real_scheduler_and_two_workers_give_the_embedded_clusters_metrics(bench, embedded, tmp_path) -> None:
    """``dask scheduler`` and two ``dask worker`` processes on loopback, as a user's cluster; the
    sweep through ``--scheduler`` equals the one on the embedded LocalCluster, and both workers
    took runs."""
    address_file = tmp_path / "scheduler.json"
    procs = [_start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                    "--scheduler-file", str(address_file))]
    try:
        deadline = time.monotonic() + 60
        while not address_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(address_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(_start("worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                "--name", f"w{i}"))
        from dask.distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        remote = run_sweep(sweep_file(bench, "small", SMALL), tmp_path / "remote", scheduler=address, **QUIET)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    assert table(remote.out / "metrics.parquet") == table(embedded.out / "metrics.parquet")
    workers = {rec["worker"] for rec in remote.records.values()}
    assert len(workers) == 2


def test_a_sweep_killed_mid_way_completes_on_the_next_run(bench, tmp_path) -> None:
    path = sweep_file(bench, "long", """
[grid]
"stop_time" = [1.5]
"vehicle.mu" = [0.4, 0.6, 0.8, 1.0]
[random]
draws = 3
"vehicle.sensor_seed" = { integers = [0, 100000] }
""")
    out = tmp_path / "out"
    cli = Path(sys.executable).with_name("sbw-fusion")
    job = subprocess.Popen([str(cli), "sweep", str(path), "--out", str(out), "--workers", "2"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120

        def records() -> int:
            return len(list((out / "runs").glob("*.json"))) if (out / "runs").is_dir() else 0

        while records() < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        os.killpg(job.pid, signal.SIGKILL)  # the client and its cluster's processes, mid-way
        job.wait(timeout=30)
    done_before = list((out / "runs").glob("*.json"))
    assert 3 <= len(done_before) < 12, "kill it mid-way: the test needs some runs done and some not"
    # what it left is whole: every record parses and each ok record's time series reads
    for rec_path in done_before:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
        assert rec["status"] == "ok"
        pq.read_table(out / "timeseries" / f"run_id={rec['run_id']}" / "data.parquet")
    assert not (out / "metrics.parquet").exists()  # written only when the sweep finishes
    result = run_sweep(path, out, workers=2, **QUIET)
    assert not result.failed and result.skipped == len(done_before)
    t = pq.read_table(out / "metrics.parquet").to_pydict()
    ids = [r.run_id for r in result.runs]
    assert sorted(t["run_id"]) == sorted(ids * 4)  # every run, each with its four methods, once
    assert sorted(p.stem for p in (out / "runs").glob("*.json")) == sorted(ids)
    assert not list(out.rglob("*.part"))


def test_a_sweep_with_the_oracle_and_the_scenarios_record(bench, tmp_path) -> None:
    """``oracle = true`` adds the oracle's rows (and its estimate to the time series), ``record =
    "scenario"`` keeps the scenario's whole record list; a [same] source may be a value the
    scenario sets (here the driver's target speed) rather than a swept one."""
    path = sweep_file(bench, "oracle", """oracle = true
record = "scenario"
[grid]
"stop_time" = [1.2]
"vehicle.mu" = [0.8]
[same]
"vehicle.speed_init" = "driver.target_speed"
""")
    result = run_sweep(path, tmp_path / "out", workers=1, **QUIET)
    assert not result.failed
    (run,) = result.runs
    assert run.params["vehicle.speed_init"] == 22.22  # the scenario's driver.target_speed
    rows = {r["method"]: r for r in result.records[run.run_id]["rows"]}
    assert sorted(rows) == ["do", "dr", "fusion", "fusion_paper", "oracle"]
    assert rows["oracle"]["rmse"] < 0.2 * min(rows[m]["rmse"] for m in ("dr", "do", "fusion"))
    data = pq.read_table(tmp_path / "out" / "timeseries" / f"run_id={run.run_id}" / "data.parquet")
    from sim_harness.studies.scenario import load_scenario

    scenario = load_scenario(bench / "scenarios" / "sine_2hz.toml")
    assert set(scenario.record) | {"oracle.torque", "time"} <= set(data.column_names)


# ------------------------------------------------------------- the robustness sweeps' acceptance

#: runs of each robustness sweep in the test suite: a seeded sample (sweep.sample_runs); the full
#: sweeps are `make sweeps`, whose figures docs/fusion.md quotes
SAMPLE = 24
#: sampled runs where the fusion must be below both DR and DO, in RMSE and in maximum error: the
#: full sweeps hold 95 to 99 % (`make sweeps`; the sample of this seed, 22 and 23 of 24 in RMSE, 24
#: in maximum error); below 22 the fusion has lost ground
SAMPLE_WINS = 22


def test_a_sample_is_seeded_ordered_and_the_whole_sweeps_runs(bench) -> None:
    from sim_harness.studies.sweep import sample_runs

    sweep = load_sweep(REPO / "sweeps" / "robustness_linear.toml")
    runs = expand(sweep)
    picked = sample_runs(sweep, runs, SAMPLE)
    assert len(picked) == SAMPLE and picked == sample_runs(sweep, runs, SAMPLE)
    assert [r.index for r in picked] == sorted(r.index for r in picked)
    assert {r.run_id for r in picked} <= {r.run_id for r in runs}
    rng = np.random.default_rng([sweep.seed, 2**32 - 1])
    assert [r.index for r in picked] == sorted(int(i) for i in rng.choice(len(runs), SAMPLE, replace=False))
    assert sample_runs(sweep, runs, 10 ** 6) == runs
    with pytest.raises(SweepError, match="allowed an integer >= 1"):
        sample_runs(sweep, runs, 0)


@pytest.mark.parametrize("sweep_name, scenario, runs", [("robustness", "dlc_mu05.toml", 216),
                                                         ("robustness_linear", "sine_40kmh.toml", 300)])
def test_the_robustness_sweeps_sample_fusion_beats_dr_and_do(plant_fmus, tmp_path, sweep_name, scenario, runs) -> None:
    """A seeded sample of each robustness sweep, on this session's FMUs: the fusion's RMSE and its
    maximum error are below both DR's and DO's in at least SAMPLE_WINS of the sampled runs."""
    import tomllib

    from sim_harness.studies.sweep_report import fusion_wins

    system_on("sbw_hil.ssd", plant_fmus, tmp_path / "systems")
    (tmp_path / "scenarios" / "evaluation").mkdir(parents=True)
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "scenarios" / "evaluation" / scenario).write_text(
        (REPO / "scenarios" / "evaluation" / scenario).read_text(encoding="utf-8"), encoding="utf-8")
    text = (REPO / "sweeps" / f"{sweep_name}.toml").read_text(encoding="utf-8")
    path = tmp_path / "sweeps" / f"{sweep_name}.toml"
    path.write_text(text, encoding="utf-8")
    assert len(expand(load_sweep(path))) == runs
    result = run_sweep(path, tmp_path / "out", workers=2, sample=SAMPLE, **QUIET)
    assert len(result.runs) == SAMPLE and not result.failed
    wins = fusion_wins(result)
    assert wins["runs"] == SAMPLE
    for metric in ("rmse", "max_error"):
        worst = sorted(wins["margins"], key=lambda m: -m[2][metric])[:3]
        assert wins[metric]["vs_both"] >= SAMPLE_WINS, (metric, wins[metric], worst)
    assert tomllib.loads(text)["seed"] >= 0

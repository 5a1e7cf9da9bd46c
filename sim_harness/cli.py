"""``sbw-fusion``: build, validate and co-simulate the steer-by-wire bench's FMUs.

Commands::

    sbw-fusion build [--dest build/fmus] [--native [ID ...]]
    sbw-fusion validate [FMU_OR_FOLDER ...]                 (default: build/fmus)
    sbw-fusion simulate SYSTEM.ssd|.ssp|.fmu --output FILE.csv|.parquet
                        [--stop-time T] [--step H] [--output-interval DT]
                        [--algorithm gauss-seidel|jacobi] [--record comp.var ...]
                        [--set comp.var=VALUE ...] [--allow-outside-fmus]
                        [--max-record-mb MB] [--max-steps N]
    sbw-fusion run SCENARIO.toml --out DIR [--no-report] [--max-record-mb MB] [--max-steps N]
    sbw-fusion report DIR
    sbw-fusion calibrate [--out results/calibration] [--install]
    sbw-fusion paper --out DIR [--workers N] [--no-oracle] [--system SSD]
    sbw-fusion sweep SWEEP.toml --out DIR [--workers N | --scheduler tcp://HOST:PORT]
                        [--max-runs N] [--max-record-mb MB] [--max-steps N]
    sbw-fusion check SCENARIO.toml|DIR ... --out DIR [--junit FILE] [--workers N] [--update-reference]
    sbw-fusion replay LOG.csv|.parquet|.mf4 --map MAP.toml --out DIR [--fmu FMU]
    sbw-fusion pack SYSTEM.ssd OUT.ssp [--force] [--allow-outside-fmus]
    sbw-fusion host-env [--shell sh|fish]
    sbw-fusion drivability SCENARIO.toml [COMP.VAR=VALUE ...]
    sbw-fusion paper-docs [--readme docs/results.md] [--summary README.md] RUN_DIR
    sbw-fusion fmu-tables [--fmus build/fmus] [--check FILE | --write FILE]
    sbw-fusion plant-constants [--check]

Exit status: 0 success; 1 a run stopped early (its rows are written, marked incomplete), or an
internal error (a bug, not bad input: printed with its traceback and marked as such);
2 bad input (the message names the file, the element and what is allowed); 130 interrupted
(Ctrl-C; a sweep keeps its finished runs and resumes); 143 terminated (SIGTERM). On either
signal the FMU call under way finishes first; nothing half-written is kept and no lock is left.
``check``: 0 every acceptance criterion holds, 1 one fails (or its run does), 2 bad input.
``fmu-tables --check`` and ``plant-constants --check``: 1 the file is not current. A
system loads FMUs and parameter files (.ssv) only from inside its .ssp, or its .ssd's folder and
below (and build/fmus): ``--allow-outside-fmus``
(simulate, run, paper, sweep, pack) lifts that. Outputs (simulate, run, paper, sweep, pack) are checked before
any work, locked against a second writer and replaced whole; one holding something other than a
previous result of the same run is refused unless ``--force``. ``validate``:
0 all valid, 1 fmpy's validator found problems, 2 an archive refused by the check every
command uses (:func:`sim_harness.cosim.archive.check_archive`).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import signal
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

from .cosim.errors import (
    EXIT_BAD_INPUT,
    EXIT_INCOMPLETE,
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    HarnessError,
    InputError,
)


def _value(text: str):
    """A ``--set`` value: a TOML literal (number, true/false, "string"), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _parse_sets(items: Sequence[str]) -> dict:
    out = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or "." not in key:
            raise InputError(f"--set {item!r}: write component.variable=VALUE")
        out[key.strip()] = _value(text.strip())
    return out


def _add_outside_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--allow-outside-fmus", action="store_true",
                   help="let the system load FMUs and parameter files from outside its .ssp archive or its .ssd's "
                   "folder (default: refused; FMUs would run native code from anywhere, parameter files read any file)")


def _add_force_option(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true",
                   help=f"replace {what} even if it holds something other than a previous result of the same run "
                   "(default: refused)")


def _with_output(guard):
    """Run the command inside ``guard(args)``: its output checked (before any work), locked and
    refused if it holds something else (sim_harness.studies.outputs)."""
    def wrap(cmd):
        @functools.wraps(cmd)
        def run(args) -> int:
            with guard(args):
                return cmd(args)
        return run
    return wrap


def _simulate_output(args):
    from .cosim.results import FORMATS
    from .studies.outputs import simulation_file

    if Path(args.output).suffix.lower() not in FORMATS:
        return contextlib.nullcontext()  # the command refuses the extension
    return simulation_file(args.output, args.system, force=args.force)


def _pack_output(args):
    from .studies.outputs import archive_file

    if Path(args.system).suffix.lower() != ".ssd" or Path(args.archive).suffix.lower() != ".ssp":
        return contextlib.nullcontext()  # the command refuses them
    return archive_file(args.archive, args.system, force=args.force)


def _sweep_output(args):
    from .studies.outputs import sweep_folder
    from .studies.sweep import load_sweep

    return sweep_folder(load_sweep(args.sweep).name, args.out, force=args.force)  # in place: resumable


def _add_limit_options(p: argparse.ArgumentParser) -> None:
    from .cosim.limits import DEFAULT_MAX_RECORD_MB, DEFAULT_MAX_STEPS

    p.add_argument("--max-record-mb", type=float, default=None, metavar="MB",
                   help="refuse a run whose record (rows x columns x 8 bytes) is larger "
                   f"(default {DEFAULT_MAX_RECORD_MB:g})")
    p.add_argument("--max-steps", type=float, default=None, metavar="N",
                   help=f"refuse a run of more steps (default {DEFAULT_MAX_STEPS:.0e})")


def _limits(args):
    """The size limits of every run of the command (sim_harness.cosim.limits), as a context."""
    from .cosim.limits import Limits, allowing, current

    base, mb, steps = current(), getattr(args, "max_record_mb", None), getattr(args, "max_steps", None)
    return allowing(Limits(base.max_record_mb if mb is None else mb, base.max_steps if steps is None else steps))


def _cmd_build(args) -> int:
    if args.native is None:
        from fmu_src.builder.python_fmus import build_all

        build_all(Path(args.dest))
        return 0
    from fmu_src.builder.native_fmus import build_native_fmus
    from fmu_src.builder.python_fmus import FmuBuildError
    from fmu_src.native.specs import NATIVE_FMUS, NativeBuildError

    unknown = [name for name in args.native if name not in NATIVE_FMUS]
    if unknown:
        raise InputError(f"--native {unknown[0]}: no such native FMU; allowed {', '.join(NATIVE_FMUS)}")
    try:
        for fmu in build_native_fmus(Path(args.dest), only=args.native or None):
            print(f"built {fmu}")
    except NativeBuildError as exc:  # as `sbw-fusion build` reports it
        raise FmuBuildError(str(exc)) from None
    return 0


def _cmd_validate(args) -> int:
    from fmpy.validation import validate_fmu

    from .cosim.archive import UnsafeArchiveError, check_archive

    targets = [Path(p) for p in (args.paths or ["build/fmus"])]
    fmus: list[Path] = []
    for p in targets:
        if p.is_dir():
            fmus += sorted(p.glob("*.fmu"))
        elif p.is_file():
            fmus.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such FMU or folder")
    if not fmus:
        raise FileNotFoundError(f"no .fmu files in {', '.join(map(str, targets))} (run `sbw-fusion build`)")
    bad = refused = 0
    for fmu in fmus:
        try:  # the archive check extraction uses (simulate, run, ...): refused here too
            check_archive(fmu)
        except UnsafeArchiveError as exc:
            refused += 1
            print(f"{fmu}: 1 problem(s)\n  - {exc}")
            continue
        try:
            problems = validate_fmu(str(fmu))
        except Exception as exc:  # noqa: BLE001 - fmpy's validator raises on unreadable archives
            problems = [f"cannot read {fmu.name}: {exc}"]
        if problems:
            bad += 1
            print(f"{fmu}: {len(problems)} problem(s)")
            for problem in problems:
                print(f"  - {problem}")
        else:
            print(f"{fmu}: valid")
    if refused:
        print(f"sbw-fusion validate: error: {refused} archive(s) refused (unsafe or unreadable), "
              "as simulate and run refuse them", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 1 if bad else 0


def _report_run(result, written: Sequence[Path]) -> int:
    for path in written:
        print(f"wrote {path}")
    rows = len(result.columns["time"])
    wall = result.metadata.get("wall_time_s", float("nan"))
    if not result.complete:
        print(f"sbw-fusion: the run stopped early: {result.error}", file=sys.stderr)
        print(f"sbw-fusion: {rows} rows written and marked incomplete in the metadata", file=sys.stderr)
        return EXIT_INCOMPLETE
    if result.metadata.get("stopped"):  # an FMU ended the simulation: a complete run, shorter
        print(result.metadata["stopped"]["message"])
    t = result.columns["time"]
    print(f"{rows} rows, {t[-1] - t[0]:.6g} s simulated in {wall:.3g} s wall")
    return 0


@_with_output(_simulate_output)
def _cmd_simulate(args) -> int:
    from .cosim.master import fmu_system, simulate_system
    from .cosim.results import FORMATS, meta_path, write_result
    from .cosim.ssp import load_system

    out = Path(args.output)
    if out.suffix.lower() not in FORMATS:
        raise InputError(f"--output {out}: extension '{out.suffix}' is not supported; allowed {', '.join(FORMATS)}")
    load = fmu_system if Path(args.system).suffix.lower() == ".fmu" else load_system  # a bare FMU: one component
    with load(args.system) as system:
        result = simulate_system(system, args.stop_time, args.step, record=args.record or None,
                                 algorithm=args.algorithm, output_interval=args.output_interval,
                                 parameters=_parse_sets(args.set))
    write_result(result, out)
    written = [out] + ([meta_path(out)] if out.suffix.lower() == ".csv" else [])
    return _report_run(result, written)


def _cmd_run(args) -> int:
    from .studies.outputs import run_folder
    from .studies.report import write_report
    from .studies.scenario import load_scenario, run_scenario

    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    with run_folder(scenario.name, out, force=args.force) as folder:  # written beside, swapped in whole
        result = run_scenario(scenario, folder.work)
        if not args.no_report:
            write_report(folder.work)
    written = [out / "result.parquet", out / "result.csv", out / "result.meta.json"]
    if not args.no_report:
        written.append(out / "report.md")
    return _report_run(result, written)


def _cmd_report(args) -> int:
    from .studies.report import write_report

    print(f"wrote {write_report(Path(args.dir))}")
    return 0


def _cmd_calibrate(args) -> int:
    from .studies.calibrate import calibrate

    print(f"wrote {calibrate(Path(args.out), install=args.install)}")
    return 0


def _cmd_paper(args) -> int:
    from .studies.paper import run_paper

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: allowed an integer >= 1")
    result = run_paper(Path(args.out), workers=args.workers, oracle=not args.no_oracle, force=args.force,
                       system=args.system)
    print(f"wrote {Path(args.out) / 'report.md'} and {Path(args.out) / 'metrics.csv'}")
    for name in result.failed:
        print(f"FAILED {name}: {result.runs[name]['error']}", file=sys.stderr)
    print(f"paper: {len(result.runs)} scenarios, wall time {result.wall_time_s:.1f} s")
    return EXIT_INCOMPLETE if result.failed else 0


def _cmd_check(args) -> int:
    from .studies.check import render, run_check, write_junit

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: allowed an integer >= 1")
    if args.junit is not None and Path(args.junit).is_dir():
        raise InputError(f"--junit {args.junit}: a folder; allowed a file path")
    result = run_check(args.targets, Path(args.out), workers=args.workers, update_reference=args.update_reference)
    print(render(result), end="")
    if args.junit is not None:
        write_junit(result, args.junit)
        print(f"wrote {args.junit}")
    for name, verdicts in result.verdicts.items():
        for v in verdicts:
            if not v.passed:
                print(f"FAILED {name}: {v.criterion.text}: measured {v.measured}, bound {v.bound} "
                      f"({Path(args.out) / 'runs' / name})", file=sys.stderr)
    for name, error in result.errors.items():
        print(f"FAILED {name}: the run failed: {error}", file=sys.stderr)
    return 0 if result.passed else 1


def _cmd_replay(args) -> int:
    from .studies.replay import replay, replay_folder, write_replay

    fmu = Path(args.fmu) if args.fmu else Path(__file__).resolve().parents[1] / "build" / "fmus" / \
        "SbwTorqueEstimator.fmu"
    with replay_folder(args.log, args.out, force=args.force) as folder:  # checked before the run
        result = replay(args.log, args.map, fmu)
        write_replay(result, folder.work, Path(args.log), fmu)
    print(f"replay: {result.time.size} samples through {fmu.name}; wrote {Path(args.out) / 'estimates.parquet'} "
          f"and {Path(args.out) / 'report.md'}")
    for r in result.metrics or []:
        print(f"  {r['method']}: RMSE {r['rmse']:.4f} N.m, max error {r['max_error']:.4f} N.m")
    return 0


@_with_output(_sweep_output)
def _cmd_sweep(args) -> int:
    from .studies.sweep import DEFAULT_MAX_RUNS, run_sweep

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: allowed an integer >= 1")
    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers and --scheduler: give one (an existing cluster has its own workers)")
    max_runs = DEFAULT_MAX_RUNS if args.max_runs is None else args.max_runs
    if max_runs < 1:
        raise InputError(f"--max-runs {max_runs}: allowed an integer >= 1")
    if args.sample is not None and args.sample < 1:
        raise InputError(f"--sample {args.sample}: allowed an integer >= 1")
    result = run_sweep(args.sweep, Path(args.out), workers=args.workers, scheduler=args.scheduler,
                       max_runs=max_runs, sample=args.sample)
    for rec in result.failed:
        print(f"FAILED run {rec['run_id']} ({', '.join(f'{k}={v}' for k, v in rec.get('params', {}).items())}): "
              f"{rec.get('error')}", file=sys.stderr)
    print(f"sweep: {len(result.runs)} runs, {len(result.failed)} failed, {result.skipped} reused, "
          f"wall time {result.wall_time_s:.1f} s; wrote {Path(args.out) / 'metrics.parquet'} and report.md")
    return EXIT_INCOMPLETE if result.failed else 0


@_with_output(_pack_output)
def _cmd_pack(args) -> int:
    from .cosim.pack import partial_files
    from .studies.packing import pack_system

    for leftover in partial_files(args.archive):  # of a killed pack; no other pack writes it now (the lock)
        leftover.unlink(missing_ok=True)
    packed = pack_system(args.system, args.archive)
    print(f"wrote {args.archive}: system '{packed.system}', {len(packed.entries)} entries, {packed.size} bytes")
    for name, size in packed.entries:
        print(f"  {name} ({size} bytes)")
    return 0


def _cmd_host_env(args) -> int:
    from .cosim.hostenv import format_environment, host_environment

    print(format_environment(host_environment(), shell=args.shell))
    return 0


def _cmd_drivability(args) -> int:
    import json

    from .studies.drivability import check, parse_value

    for item in args.set:
        if "=" not in item:
            raise InputError(f"{item!r}: write component.variable=VALUE")
    extra = {k: parse_value(v) for k, v in (item.split("=", 1) for item in args.set)}
    print(json.dumps({"scenario": args.scenario, "set": extra, **check(args.scenario, **extra)}))
    return 0


def _cmd_paper_docs(args) -> int:
    from .studies.paper_report import ResultsBlockError, write_readme, write_summary

    if not (args.readme or args.summary):
        raise InputError("give --readme FILE, --summary FILE or both")
    run_dir = Path(args.run_dir)
    try:
        if args.readme:
            write_readme(Path(args.readme), run_dir)
            print(f"wrote {args.readme}")
        if args.summary:
            write_summary(Path(args.summary), run_dir)
            print(f"wrote {args.summary}")
    except (OSError, ResultsBlockError) as exc:  # no run there, or a file without its block
        raise ResultsBlockError(f"{exc} (run `sbw-fusion paper --out {args.run_dir}` first)") from None
    return 0


def _cmd_fmu_tables(args) -> int:
    from fmu_src.builder.document import BEGIN, END, split_block, variable_tables

    from .cosim.results import atomic_write

    tables = variable_tables(args.fmus)
    if not (args.check or args.write):
        sys.stdout.write(tables)
        return 0
    path = Path(args.check or args.write)
    text = path.read_text(encoding="utf-8")
    try:
        head, body, tail = split_block(text)
    except ValueError as exc:  # the file has no block for the tables
        raise InputError(str(exc)) from None
    if args.check:
        if body.strip() != tables.strip():
            print(f"{path}: FMU variable tables are stale; run sbw-fusion fmu-tables --write {path}")
            return 1
        return 0
    atomic_write(path, lambda tmp: tmp.write_text(f"{head}{BEGIN}\n{tables}{END}{tail}", encoding="utf-8"))
    return 0


def _cmd_plant_constants(args) -> int:
    from vehicle_models.csrc_gen import HEADER, generate

    text = generate()
    current = HEADER.read_text(encoding="utf-8") if HEADER.exists() else ""
    if args.check:
        if current != text:
            print(f"{HEADER} is not current: run sbw-fusion plant-constants", file=sys.stderr)
            return 1
        return 0
    if current != text:
        HEADER.write_text(text, encoding="utf-8")
        print(f"wrote {HEADER}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sbw-fusion", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:]))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("build", help="build the FMUs")
    p.add_argument("--dest", default="build/fmus", help="output folder (default build/fmus)")
    p.add_argument("--native", nargs="*", default=None, metavar="ID",
                   help="build only the native FMUs, from their Python twins already in --dest: those named "
                   "(model identifiers, e.g. SbwTorqueEstimatorNative), or every one")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("validate", help="validate FMUs with fmpy's validator")
    p.add_argument("paths", nargs="*", help="FMU files or folders (default build/fmus)")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("simulate", help="co-simulate an SSP system (.ssd or .ssp) or a bare .fmu")
    p.add_argument("system", help="the .ssd file (FMUs beside it, as its sources say) or .ssp archive")
    p.add_argument("--output", "-o", required=True, help="result file, .csv or .parquet")
    p.add_argument("--stop-time", type=float, default=None, help="s (default: the system's DefaultExperiment)")
    p.add_argument("--step", type=float, default=None, help="communication step, s (default: the FMUs' smallest)")
    p.add_argument("--output-interval", type=float, default=None, help="s, a multiple of --step (default: every step)")
    p.add_argument("--algorithm", default="gauss-seidel", choices=("gauss-seidel", "jacobi"))
    p.add_argument("--record", nargs="+", default=None, metavar="COMP.VAR",
                   help="signals to record (default: every output of every FMU)")
    p.add_argument("--set", action="append", default=[], metavar="COMP.VAR=VALUE",
                   help="override a parameter (repeatable); VALUE is a TOML literal or a bare string")
    _add_outside_option(p)
    _add_force_option(p, "--output")
    _add_limit_options(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("run", help="run a scenario file into a folder")
    p.add_argument("scenario", help="scenario .toml file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-report", action="store_true", help="do not write report.md")
    _add_outside_option(p)
    _add_force_option(p, "--out")
    _add_limit_options(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("report", help="write report.md (figures, metrics) for a run folder")
    p.add_argument("dir", help="a folder written by `sbw-fusion run`")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("calibrate", help="run the calibration manoeuvres and fit the estimator's table, Q, R, L")
    p.add_argument("--out", default="results/calibration", help="output folder (default results/calibration)")
    p.add_argument("--install", action="store_true",
                   help="also make the result the estimator's defaults (sbw_estimator/data/calibration.toml)")
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("paper", help="reproduce the paper: every evaluation scenario, metrics.csv, report.md, figures")
    p.add_argument("--out", required=True, help="output folder (make demo: results/paper)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle (the slowest part)")
    p.add_argument("--system", default=None, metavar="SSD",
                   help="run every scenario on this system instead of its own (e.g. systems/sbw_hil_native.ssd)")
    _add_outside_option(p)
    _add_force_option(p, "--out")
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("sweep", help="run a sweep file (grid and Monte Carlo draws) on Dask")
    p.add_argument("sweep", help="sweep .toml file")
    p.add_argument("--out", required=True, help="output folder (reused: complete runs are skipped)")
    p.add_argument("--workers", type=int, default=None, help="worker processes of the embedded LocalCluster "
                   "(default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    _add_outside_option(p)
    _add_force_option(p, "--out (a sweep empties it first, then runs in place)")
    p.add_argument("--max-runs", type=int, default=None, metavar="N",
                   help="refuse a sweep of more runs (default 10000)")
    p.add_argument("--sample", type=int, metavar="N",
                   help="run a seeded sample of N of the sweep's runs (the same N every time)")
    _add_limit_options(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("check", help="run scenarios and judge their [acceptance] criteria (exit 1 if one fails)")
    p.add_argument("targets", nargs="+", metavar="SCENARIO", help="scenario .toml files or folders of them")
    p.add_argument("--out", required=True, help="output folder: runs/<scenario>/ and check.md")
    p.add_argument("--junit", default=None, metavar="FILE", help="also write JUnit XML to FILE")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--update-reference", action="store_true",
                   help="write each scenario's [regression] reference file from its run (atomically)")
    _add_outside_option(p)
    p.set_defaults(func=_cmd_check)

    p = sub.add_parser("replay", help="run an estimator FMU open loop over a measured log (CSV, Parquet, MDF4)")
    p.add_argument("log", help="the log: .csv or .parquet with a 'time' column, or MDF4 (.mf4)")
    p.add_argument("--map", required=True, help="the map file: the log's channel and unit for each input")
    p.add_argument("--fmu", default=None, help="the estimator FMU (default build/fmus/SbwTorqueEstimator.fmu)")
    p.add_argument("--out", required=True, help="output folder: estimates.parquet, report.md, estimates.png")
    _add_force_option(p, "--out")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("pack", help="pack an .ssd and its FMUs into a self-contained SSP archive (.ssp)")
    p.add_argument("system", help="the .ssd file")
    p.add_argument("archive", help="the archive to write, .ssp (written whole or not at all)")
    _add_outside_option(p)
    _add_force_option(p, "the archive")
    p.set_defaults(func=_cmd_pack)

    p = sub.add_parser("host-env", help="print the environment a host without Python needs for our FMUs")
    p.add_argument("--shell", default="sh", choices=("sh", "fish"))
    p.set_defaults(func=_cmd_host_env)

    p = sub.add_parser("drivability", help="is a scenario's manoeuvre drivable? its plant alone (no estimator): "
                       "course deviation, yaw, rear slip, peak a_y, torque and speed, as JSON")
    p.add_argument("scenario", help="scenario .toml file")
    p.add_argument("set", nargs="*", default=[], metavar="COMP.VAR=VALUE",
                   help="parameters to change (a number or a bare string)")
    p.set_defaults(func=_cmd_drivability)

    p = sub.add_parser("paper-docs", help="copy a paper run's tables into docs/results.md (--readme) and its "
                       "headline figures into the README (--summary)")
    p.add_argument("--readme", default=None, metavar="FILE",
                   help="the file with the paper-results markers: docs/results.md (the run's report.json "
                   "goes beside it: docs/results.json)")
    p.add_argument("--summary", default=None, metavar="FILE", help="the file with the paper-summary markers: README.md")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by `sbw-fusion paper` (for --summary "
                   "alone, also a file with the paper-results block that --readme wrote, such as docs/results.md)")
    p.set_defaults(func=_cmd_paper_docs)

    p = sub.add_parser("fmu-tables", help="print the Markdown tables of every FMU variable (the built FMUs'), or "
                       "check or rewrite a page's block of them (docs/fmu-reference.md)")
    p.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (default build/fmus)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--check", default=None, metavar="FILE", help="exit 1 if FILE's block is not the tables")
    group.add_argument("--write", default=None, metavar="FILE",
                       help="rewrite FILE's block between the markers <!-- fmu-tables:begin --> and "
                       "<!-- fmu-tables:end -->")
    p.set_defaults(func=_cmd_fmu_tables)

    p = sub.add_parser("plant-constants", help="rewrite vehicle_models/csrc/sbw_plant_constants.h (the numbers "
                       "and layouts the plant's C code takes from Python) if it is not current")
    p.add_argument("--check", action="store_true", help="only check that it is current (exit 1 if not)")
    p.set_defaults(func=_cmd_plant_constants)
    return parser


def _interrupted(who: str) -> int:
    """Say that SIGINT or SIGTERM stopped ``who``; its exit status (130, 143)."""
    from .cosim import interrupts

    signum = interrupts.received()
    how = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted (Ctrl-C)"
    print(f"{who}: {how}", file=sys.stderr)
    return interrupts.EXIT_STATUS.get(signum, EXIT_INTERRUPTED)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (see the module docstring). The project's
    own errors are reported here; any other exception is a bug and is raised (the command line,
    :func:`run_command_line`, prints it as one)."""
    from .cosim import interrupts

    with interrupts.handling():  # SIGINT and SIGTERM: acted on between FMU calls, exit 130 and 143
        try:
            from fmu_src.builder.python_fmus import FmuBuildError
            from sbw_common.params import ParameterError

            from .cosim.errors import exit_status

            args = build_parser().parse_args(argv)
        except KeyboardInterrupt:  # before the command started
            return _interrupted("sbw-fusion")
        allow_outside = os.environ.get("SBW_ALLOW_OUTSIDE_FMUS")
        if getattr(args, "allow_outside_fmus", False):  # for every system this process and its workers load
            os.environ["SBW_ALLOW_OUTSIDE_FMUS"] = "1"
        try:
            with _limits(args):
                return args.func(args)
        except KeyboardInterrupt:
            return _interrupted(f"sbw-fusion {args.command}")
        except (HarnessError, ParameterError, FmuBuildError, FileNotFoundError) as exc:
            # the project's own errors: the harness's carry their exit status; a parameter out of
            # its range (the models' check), a failed FMU build and a missing file are bad input
            text = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            status = exit_status(exc)
            if status == EXIT_INTERRUPTED:  # Ctrl-C is no error; a SIGTERM has its own status
                status = interrupts.EXIT_STATUS.get(interrupts.received(), status)
            label = "" if status in interrupts.EXIT_STATUS.values() else "error: "
            print(f"sbw-fusion {args.command}: {label}{text}", file=sys.stderr)
            return EXIT_BAD_INPUT if status is None else status
        finally:
            if getattr(args, "allow_outside_fmus", False):
                if allow_outside is None:
                    os.environ.pop("SBW_ALLOW_OUTSIDE_FMUS", None)
                else:
                    os.environ["SBW_ALLOW_OUTSIDE_FMUS"] = allow_outside


def run_command_line(argv: Sequence[str] | None = None) -> int:
    """:func:`main`, with a bug said as one: an exception that is none of the project's own errors
    (a ``KeyError`` or ``ValueError`` included) prints its traceback and a last line
    ``sbw-fusion COMMAND: internal error ...``, and the exit status is 1."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        return main(argv)
    except Exception as exc:  # noqa: BLE001 - main reported the project's own errors: this is a bug
        import traceback

        command = next((a for a in argv if not a.startswith("-")), None)
        traceback.print_exception(exc, file=sys.stderr)
        print(f"sbw-fusion{f' {command}' if command else ''}: internal error (a bug in sbw-fusion, not bad input; "
              f"please report it with the traceback above): {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


def console_main() -> None:
    """Entry point: leaves through :func:`sim_harness.cosim.process.exit_now` (FMUs were hosted)."""
    from .cosim.process import run_then_exit

    run_then_exit(run_command_line, usage_status=2, crash_status=3)


if __name__ == "__main__":
    console_main()

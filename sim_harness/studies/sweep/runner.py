"""The sweep on Dask: the runs not yet complete in the output folder are submitted to an
embedded LocalCluster or an existing scheduler, a window at a time, their records collected
(:func:`run_sweep`); Ctrl-C cancels them, stops the embedded cluster's workers and raises
:class:`SweepInterruptedError`. Then the metrics table and the report are written.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...cosim.errors import EXIT_INTERRUPTED, HarnessError
from ...cosim.limits import Limits, current
from .expansion import DEFAULT_MAX_RUNS, Run, check_size, expand, fingerprint, sample_runs, shape
from .schema import Sweep, SweepError
from .table import write_metrics
from .variables import load_sweep
from .worker import run_one, write_record


class SweepInterruptedError(HarnessError):
    """Ctrl-C stopped the sweep: the runs finished so far are kept, the next invocation resumes."""

    exit_status = EXIT_INTERRUPTED


@dataclass
class SweepResult:
    out: Path
    runs: list[Run]
    records: dict[str, dict[str, Any]]
    skipped: int
    wall_time_s: float
    compute_time_s: float = 0.0  # from the first submission to the last result (no cluster start-up)
    finished_at: list[float] = field(default_factory=list)  # s after the first submission, per result

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records.values() if r.get("status") != "ok"]


def _completed(out: Path, runs: list[Run]) -> dict[str, dict[str, Any]]:
    """The records of ``runs`` complete in ``out``: ``runs/<run_id>.json`` says ``ok``, is the
    record of this run (its id and parameters, not another file copied there) and the run's time
    series is there. Counted per distinct run id (every run has its own, :func:`expand`)."""
    done = {}
    for run in runs:
        path = out / "runs" / f"{run.run_id}.json"
        if path.is_file():
            try:
                rec = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if (isinstance(rec, dict) and rec.get("status") == "ok" and rec.get("run_id") == run.run_id
                    and rec.get("params") == run.params
                    and (out / "timeseries" / f"run_id={run.run_id}" / "data.parquet").is_file()):
                done[run.run_id] = rec
    return done


def _remove_partials(out: Path) -> None:
    """Temporary files of an interrupted sweep (``.<name>.<pid>.part``, see atomic_write)."""
    for path in out.rglob(".*.part"):
        path.unlink(missing_ok=True)


def _terminal_progress(total: int):
    """A progress bar on stderr: redrawn in place on a terminal, a line per tenth otherwise."""
    tty = sys.stderr.isatty()
    shown = [-1]

    def show(done: int, total: int, failed: int, elapsed: float) -> None:
        width = 30
        filled = width * done // max(total, 1)
        text = (f"sweep [{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs, {failed} failed, "
                f"{elapsed:.0f} s")
        if tty:
            print("\r" + text, end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif 10 * done // max(total, 1) > shown[0] or done == total:
            shown[0] = 10 * done // max(total, 1)
            print(text, file=sys.stderr, flush=True)

    return show


def run_sweep(sweep_file: str | Path, out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, connect_timeout: float = 20.0, progress=None,
              log=print, max_runs: int = DEFAULT_MAX_RUNS, limits: Limits | None = None,
              sample: int | None = None) -> SweepResult:
    """Run a sweep into ``out_dir`` on an embedded LocalCluster (``workers`` processes, default one
    per core) or on the Dask scheduler at ``scheduler`` (``tcp://host:port``, reached within
    ``connect_timeout`` s or a :class:`SweepError`).

    Before anything is written the sweep file is checked (:func:`load_sweep`), its runs counted
    from the grid sizes (more than ``max_runs``: refused, before any run is expanded) and each run's
    size checked against ``limits`` (default: those in force, :func:`sim_harness.cosim.limits.current`;
    the workers run under the same). At most a few runs per worker are submitted at a time.

    ``sample``: run only that many of the runs, drawn without replacement by
    ``numpy.random.default_rng([seed, 2**32 - 1])`` with the sweep's seed (:func:`sample_runs`): the same runs
    every time, with the run ids (and so the files) of the whole sweep's, which a later full run reuses.

    Ctrl-C (KeyboardInterrupt) cancels the runs not finished, stops the embedded cluster's workers
    (a run under way is lost: its files are temporary ones, removed on the next start) and raises
    :class:`SweepInterruptedError`; the runs finished are kept and the next invocation skips them.
    """
    start = time.perf_counter()
    sweep = load_sweep(sweep_file)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out}: exists and is not a folder")
    limits = limits or current()
    n_runs = check_size(sweep, max_runs, limits)
    log(f"sweep {sweep.name}: {n_runs} runs ({shape(sweep)})")
    runs = expand(sweep, fingerprint(sweep))
    if sample is not None:
        runs = sample_runs(sweep, runs, sample)
        log(f"sweep {sweep.name}: a seeded sample of {len(runs)} of the runs")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "timeseries").mkdir(exist_ok=True)
    _remove_partials(out)
    records = _completed(out, runs)
    todo = [r for r in runs if r.run_id not in records]
    skipped = len(records)
    log(f"sweep {sweep.name}: {skipped} already complete, {len(todo)} to run")
    if progress is None:
        progress = _terminal_progress(len(todo))
    compute = 0.0
    finished: list[float] = []
    if todo:
        try:
            compute = _compute(sweep, todo, out, records, finished, workers=workers, scheduler=scheduler,
                               connect_timeout=connect_timeout, progress=progress, limits=limits, start=start)
        except KeyboardInterrupt as exc:
            kept = len(_completed(out, runs))
            how = "terminated (SIGTERM)" if getattr(exc, "signum", None) == signal.SIGTERM else "interrupted (Ctrl-C)"
            raise SweepInterruptedError(
                f"{sweep.path}: {how}: {kept} of {len(runs)} runs complete, kept in {out}; the "
                "workers are stopped. Run the same command again to resume (complete runs are skipped)") from None
    ordered = {r.run_id: records[r.run_id] for r in runs}
    result = SweepResult(out, runs, ordered, skipped, time.perf_counter() - start, compute, finished)
    write_metrics(sweep, result)
    from ..sweep_report import write_sweep_report

    write_sweep_report(sweep, result)
    result.wall_time_s = time.perf_counter() - start
    return result


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def local_cluster(n: int):
    """A LocalCluster of ``n`` one-thread worker processes that ignore SIGINT: Ctrl-C at a terminal
    reaches the whole process group, and the client, not each worker, stops the sweep. (They
    inherit SIG_IGN when spawned; meanwhile, a few seconds, Ctrl-C is ignored.)"""
    from dask.distributed import LocalCluster

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _in_main_thread() else None
    try:
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _compute(sweep: Sweep, todo: list[Run], out: Path, records: dict[str, dict[str, Any]], finished: list[float],
             *, workers, scheduler, connect_timeout, progress, limits: Limits, start: float) -> float:
    """Run ``todo`` on the cluster, filling ``records`` and ``finished``; the compute time. On
    KeyboardInterrupt the cluster is shut down (at once for the embedded one) and it propagates."""
    from dask.distributed import Client, as_completed

    cluster = client = None
    in_flight: dict[str, tuple[Any, Run]] = {}
    interrupted = False
    try:
        if scheduler is None:
            cluster = local_cluster(max(1, workers or os.cpu_count() or 1))
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout=f"{connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc} "
                             "(allowed: the address of a running scheduler, tcp://HOST:PORT)") from None
        sweep_path, out_path = str(sweep.path.resolve()), str(out.resolve())
        window = max(32, 4 * sum(client.nthreads().values()))  # runs submitted ahead: memory stays bounded
        pending = iter(todo)
        done = as_completed()

        def submit_next() -> None:
            run = next(pending, None)
            if run is not None:
                future = client.submit(run_one, sweep_path, run, out_path, limits, key=f"{sweep.name}-{run.run_id}",
                                       pure=False, retries=0)
                in_flight[future.key] = (future, run)
                done.add(future)

        submitted = time.perf_counter()
        for _ in range(window):
            submit_next()
        failed = 0
        for i, future in enumerate(done, 1):
            _, run = in_flight.pop(future.key)
            try:
                rec = future.result()
            except Exception as exc:  # noqa: BLE001 - a worker died under the run
                rec = {"run_id": run.run_id, "index": run.index, "params": run.params,
                       "status": "error", "error": f"worker lost: {type(exc).__name__}: {exc}"}
                write_record(out, rec)
            future.release()
            records[rec["run_id"]] = rec
            finished.append(time.perf_counter() - submitted)
            failed += rec.get("status") != "ok"
            progress(i, len(todo), failed, time.perf_counter() - start)
            submit_next()
        return time.perf_counter() - submitted
    except KeyboardInterrupt:
        interrupted = True
        if _in_main_thread():  # a second Ctrl-C must not cut the shut-down short
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise
    finally:
        try:
            _shut_down(client, cluster, [f for f, _ in in_flight.values()], interrupted)
        finally:
            if interrupted and _in_main_thread():
                signal.signal(signal.SIGINT, signal.default_int_handler)


def _shut_down(client, cluster, futures: list, interrupted: bool) -> None:
    """Close the client and the embedded cluster. Interrupted: cancel the unfinished runs first
    (an external cluster's workers drop them) and kill the embedded cluster's workers, whose
    running runs no one waits for."""
    if client is not None:
        if interrupted and futures:
            try:
                client.cancel(futures, force=True)
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        try:
            client.close(timeout=5 if interrupted else None)
        except Exception:  # noqa: BLE001
            pass
    if cluster is None:
        return
    procs = []
    if interrupted:
        import psutil

        for worker in list(cluster.workers.values()):
            try:
                procs.append(psutil.Process(worker.pid))  # (psutil checks it is the same process at kill)
            except (psutil.Error, TypeError, ValueError):
                continue
    try:
        cluster.close(timeout=10 if interrupted else None)
    finally:
        for proc in procs:  # still there after the close: killed
            try:
                proc.kill()
            except Exception:  # noqa: BLE001 - gone already
                pass

"""``sbw-fusion sweep``: batch co-simulations over a grid and Monte Carlo draws, on Dask.

A sweep file (TOML; ``sweeps/`` has examples)::

    name = "mu_speed"                               # required, [A-Za-z0-9_-]+
    scenario = "../scenarios/evaluation/dlc_mu08.toml"   # required, relative to this file
    seed = 1                                        # seed of the Monte Carlo draws (default 0)
    timeout = 300.0                                 # s of wall time per run (default 600)
    oracle = false                                  # also run the oracle (slow: a UKF per sample)
    record = "metrics"                              # time series kept: "metrics" (truth and
                                                    # estimates) or "scenario" (its record list)

    [grid]                                          # every combination of these values
    "vehicle.mu" = [0.3, 0.5, 0.8]
    "driver.target_speed" = [15.0, 20.0]

    [random]                                        # per grid point, `draws` draws of these
    draws = 4
    "vehicle.sensor_seed" = { integers = [0, 1000000] }   # [low, high), integers
    "rack.current_noise" = { uniform = [0.4, 0.8] }       # [low, high)
    "vehicle.mass" = { normal = [1500.0, 50.0] }          # mean, standard deviation

    [same]                                          # parameters that copy another's value
    "vehicle.speed_init" = "driver.target_speed"

Swept names are ``component.variable`` (FMU parameters, estimator ones included: a sweep is a
sensitivity study, not an evaluation) or the scenario's ``stop_time`` and ``step_size``. Draw
``d`` uses ``numpy.random.default_rng([seed, d])``, the same for every grid point (common random
numbers), so a run is a pure function of the sweep file and the seed. A run's identity is a hash
of the scenario file, the GUIDs of the system's FMUs and its parameters: editing the sweep adds
or drops runs without touching the others' results.

Output, in ``DIR``:

- ``runs/<run_id>.json``: one per finished run (parameters, status, metric rows or the error,
  wall time, worker), written last and atomically: its presence marks the run complete;
- ``timeseries/run_id=<run_id>/data.parquet``: the run's recorded signals with units (a Hive-
  partitioned dataset: ``pyarrow.dataset.dataset(DIR / "timeseries", partitioning="hive")``);
- ``metrics.parquet``: one row per run and method (dr, do, fusion[, oracle]) with every swept
  parameter as a column, and one row per failed run (method null, ``error`` set);
- ``report.md`` and PNG plots of the error against the swept parameters
  (:mod:`sim_harness.studies.sweep_report`).

Running the same sweep again skips runs whose ``runs/<run_id>.json`` says ``ok``; failed runs
are tried again. Every file is written to a temporary name and renamed, so an interrupted
sweep leaves no partial file (and temporary names from a killed process are removed on the next
start). A failing run (FMU error, NaN, timeout, a parameter outside its FMU's range) is recorded
with its message and the sweep goes on; the exit status says how many failed.

Checked before anything is written: every swept name is a parameter (or input) of the scenario's
FMUs and every value is of its type (a string in a number grid is refused when the file is read,
naming the file, the key and the value); no grid lists a value twice (as its variable's type);
the ends of every draw are of the type and in the declared range (see
:func:`.variables.check_types`); the runs are counted from the grid sizes, printed, and more
than ``max_runs`` (default 10,000; ``--max-runs``) are refused without expanding one; each run's
size (record and steps) is checked against :mod:`sim_harness.cosim.limits`, which the workers
then run under. Ctrl-C cancels the unfinished runs, stops the embedded cluster's workers
(which ignore SIGINT themselves) and raises :class:`SweepInterruptedError` (exit 130): the
finished runs are kept and the next invocation resumes.

The package, a module per job (each imports only those above it):

- :mod:`.schema`: the sweep file's keys and sections, their types and allowed values, declared
  once; :func:`load_sweep` reads a file into a :class:`Sweep`;
- :mod:`.variables`: the swept values against the FMUs' variables (types, declared ranges);
- :mod:`.expansion`: the runs counted and sized, the grid times the seeded draws, the run ids;
- :mod:`.worker`: one run on a Dask worker, simulated, scored, recorded;
- :mod:`.table`: ``metrics.parquet``;
- :mod:`.runner`: the Dask cluster, the resumption and the interrupt handling (:func:`run_sweep`).
"""

from __future__ import annotations

from ..scenario import ScenarioError
from .expansion import DEFAULT_MAX_RUNS, Run, check_size, count_runs, expand, fingerprint, hash_fmu_guids, sample_runs
from .runner import SweepInterruptedError, SweepResult, _completed, local_cluster, run_sweep
from .schema import DISTRIBUTIONS, Sweep, SweepError
from .table import metrics_table, write_metrics
from .variables import load_sweep
from .worker import run_one

__all__ = ["DEFAULT_MAX_RUNS", "DISTRIBUTIONS", "Run", "Sweep", "SweepError", "SweepInterruptedError", "SweepResult",
           "check_size", "count_runs", "expand", "fingerprint", "hash_fmu_guids", "load_sweep", "local_cluster",
           "metrics_table", "run_one", "run_sweep", "sample_runs", "write_metrics", "ScenarioError", "_completed"]

"""Write the stored reference runs (``tests/reference/<scenario>.csv``) from a paper run.

    .venv/bin/python tests/reference/make_reference.py results/paper

Each file keeps, every 10th row (10 ms), the signals a change to the models, the FMU plumbing or
the master must not move: the truth, the estimator's torques and the sensor signals they come
from, written with 17 significant digits. Only the paper's eight scenarios have references (the
robustness block is scored, not stored). ``tests/studies/test_paper.py`` compares the session's
run of every evaluation scenario against them (within 1e-9). Regenerate only for a change that
is meant to change the results, and say so in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SIGNALS = ("vehicle.feedback_torque_true", "estimator.torque_dr", "estimator.torque_do", "estimator.torque_fusion",
           "estimator.torque_fusion_paper", "rack.steer_angle", "rack.motor_current", "vehicle.yaw_rate",
           "vehicle.lateral_accel")
#: the paper's evaluation scenarios, the ones with a stored reference
PAPER = ("dlc_low_mu", "dlc_mu05", "dlc_mu08", "dlc_uneven", "dr_logic_low_mu", "sine_1hz", "sine_1p5hz", "sine_2hz")
EVERY = 10


def main(run_dir: str) -> None:
    from sim_harness.cosim.results import read_result

    for name in PAPER:
        result = Path(run_dir, "runs", name, "result.parquet")
        columns, meta = read_result(result)
        rows = np.arange(0, len(columns["time"]), EVERY)
        names = ("time", *SIGNALS)
        data = np.column_stack([np.asarray(columns[n], dtype=float)[rows] for n in names])
        units = meta.get("units", {})
        header = ",".join(f"{n} [{units.get(n, 's' if n == 'time' else '?')}]" for n in names)
        np.savetxt(HERE / f"{result.parent.name}.csv", data, delimiter=",", header=header, comments="", fmt="%.17g")
        print(f"wrote {HERE / (result.parent.name + '.csv')} ({len(rows)} rows)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/paper")

"""The accuracy the plant's internal solver steps keep, and what coarser or finer steps cost.

    .venv/bin/python benchmarks/bench_solver_steps.py [--json FILE]

The vehicle integrates with the classical Runge-Kutta scheme at ``solver_step`` (shipped: 1 ms,
one step per 1 ms communication interval: it cannot be coarser than the interval) and the rack
actuator with a semi-implicit Euler step at ``rack_solver_step`` (shipped: 0.1 ms, ten per
interval). This runs two evaluation scenarios of ``systems/sbw_hil.ssd`` (the dry double lane
change and the one on the class-C road, whose quarter cars and tire relaxation are the vehicle's
fastest dynamics), with their seeds, at the shipped steps, at steps four times finer (the
reference), and with a rack step of 0.5 ms and 1 ms, and prints for each signal the largest
deviation from the reference in percent of the reference's peak, the fusion estimate's RMSE
against the truth (after the scenario's settle time: the paper's metric) and the wall time of
the run (one run each: a rough figure). The sensor noise is the same in every run (same seeds,
one draw per sample), so a deviation of a plant signal is the integration error alone; the
estimate also moves with the quantisation of the measured current (a level flips when the true
current moves by a little) and with the saturation logic's switching.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SCENARIOS = ("dlc_mu08", "dlc_uneven")
SIGNALS = {
    "vehicle.feedback_torque_true": "T_true",
    "vehicle.rack_force": "F_rack",
    "vehicle.yaw_rate_true": "r",
    "rack.motor_current_true": "I_true",
    "estimator.torque_fusion": "T_fusion",
}
VARIANTS = {  # name: (vehicle.solver_step, rack.rack_solver_step), s
    "shipped": (1e-3, 1e-4),
    "4x finer (reference)": (2.5e-4, 2.5e-5),
    "rack 0.5 ms": (1e-3, 5e-4),
    "rack 1 ms": (1e-3, 1e-3),
}


def main(argv: list[str] | None = None) -> int:
    from sim_harness.cosim.master import simulate_system
    from sim_harness.cosim.ssp import load_system
    from sim_harness.studies.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)

    figures: dict[str, dict] = {}
    for name in SCENARIOS:
        scenario = load_scenario(ROOT / "scenarios" / "evaluation" / f"{name}.toml")
        runs, walls = {}, {}
        with load_system(scenario.system) as system:
            for variant, (vehicle_step, rack_step) in VARIANTS.items():
                parameters = {**scenario.overrides, "vehicle.solver_step": vehicle_step,
                              "rack.rack_solver_step": rack_step}
                t0 = time.perf_counter()
                result = simulate_system(system, scenario.stop_time, scenario.step_size, record=list(SIGNALS),
                                         algorithm=scenario.algorithm, parameters=parameters)
                walls[variant] = time.perf_counter() - t0
                if not result.complete:
                    runs[variant] = None
                    print(f"{name}, {variant}: incomplete: {result.error}")
                    continue
                runs[variant] = result.columns
        reference = runs["4x finer (reference)"]
        figures[name] = {}
        for variant in VARIANTS:
            entry: dict = {"wall_s": walls[variant]}
            run = runs[variant]
            if run is not None:
                settled = run["time"] >= scenario.metrics.settle_time
                error = run["estimator.torque_fusion"][settled] - run["vehicle.feedback_torque_true"][settled]
                entry["fusion_rmse_Nm"] = float(np.sqrt(np.mean(error**2)))
            if run is not None and variant != "4x finer (reference)":
                entry["max_deviation_percent_of_peak"] = {
                    label: float(100.0 * np.max(np.abs(run[sig] - reference[sig])) / np.max(np.abs(reference[sig])))
                    for sig, label in SIGNALS.items()}
            figures[name][variant] = entry

    labels = list(SIGNALS.values())
    print("internal solver steps: largest deviation from 4x finer steps, % of the reference's peak")
    for name, by_variant in figures.items():
        print(f"  {name}")
        print(f"    {'variant':24s} " + " ".join(f"{lab:>9s}" for lab in labels)
              + "   fusion RMSE (N.m)   wall (s)")
        for variant, entry in by_variant.items():
            dev = entry.get("max_deviation_percent_of_peak")
            cells = " ".join(f"{dev[lab]:9.3g}" for lab in labels) if dev else " ".join(f"{'-':>9s}" for _ in labels)
            rmse = entry.get("fusion_rmse_Nm")
            print(f"    {variant:24s} {cells}   {'-' if rmse is None else f'{rmse:.4f}':>17s}   {entry['wall_s']:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"signals": labels, "variants": {k: list(v) for k, v in VARIANTS.items()},
                                         "scenarios": figures}, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    from sim_harness.cosim.process import run_then_exit

    run_then_exit(main)

"""``make demo``: a closed-loop ISO 3888-1 double lane change of the three plant FMUs.

Writes ``OUT/dlc.csv`` (every recorded signal, SI units) and ``OUT/dlc.png`` (path, steer
angles, true feedback torque) and prints its wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from vehicle_models.driver import ISO3888_OFFSET, ISO3888_SECTIONS

from .bench import run_plant
from .process import exit_now

DEMO_SPEED = 80.0 / 3.6
"""m/s: the ISO 3888-1 test speed of 80 km/h."""
DEMO_MU = 0.8


def plot_dlc(columns: dict[str, np.ndarray], course_start: float, path: Path) -> None:
    """Path with the course's lane centre lines, steering angles and feedback torque."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = columns["time"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), constrained_layout=True)
    ax = axes[0]
    ax.plot(columns["vehicle.x"], columns["driver.path_lateral_reference"], "k--", lw=1, label="reference line")
    ax.plot(columns["vehicle.x"], columns["vehicle.y"], "C0", label="CG path")
    edges = np.cumsum((0.0,) + ISO3888_SECTIONS) + course_start
    for k, y in ((0, 0.0), (2, ISO3888_OFFSET), (4, 0.0)):
        ax.plot([edges[k], edges[k + 1]], [y, y], "C3", lw=4, alpha=0.4)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("ISO 3888-1 double lane change (lane centres in red)")
    ax.legend(loc="upper right")
    ax = axes[1]
    ax.plot(t, columns["driver.handwheel_angle"], label="handwheel angle (rad)")
    ax.plot(t, 10 * columns["rack.steer_angle"], label="road-wheel angle x10 (rad)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (rad)")
    ax.legend(loc="upper right")
    ax = axes[2]
    ax.plot(t, columns["vehicle.feedback_torque_true"], "C2")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("true feedback torque T_std (N.m)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", default="build/fmus", help="folder with the built FMUs")
    parser.add_argument("--out", default="results/demo", help="output folder")
    parser.add_argument("--speed", type=float, default=DEMO_SPEED, help="test speed, m/s")
    parser.add_argument("--mu", type=float, default=DEMO_MU, help="road friction coefficient")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    course_start = 40.0
    stop = round((course_start + sum(ISO3888_SECTIONS) + 20.0) / args.speed, 1)
    result = run_plant(
        args.fmus,
        stop_time=stop,
        step_size=1e-3,
        output_interval=1e-2,
        driver={"maneuver": "dlc", "target_speed": args.speed, "course_start": course_start},
        vehicle={"speed_init": args.speed, "mu": args.mu},
    )
    result.to_csv(out / "dlc.csv")
    plot_dlc(result.columns, course_start, out / "dlc.png")
    wall = time.perf_counter() - wall
    c = result.columns
    print(f"double lane change at {args.speed:.2f} m/s, mu = {args.mu}: {stop} s simulated")
    print(f"  peak |T_std| = {np.max(np.abs(c['vehicle.feedback_torque_true'])):.2f} N.m, "
          f"peak |a_y| = {np.max(np.abs(c['vehicle.lateral_accel_true'])):.2f} m/s2")
    print(f"  wrote {out / 'dlc.csv'} and {out / 'dlc.png'}")
    if not result.complete:
        print(f"  INCOMPLETE: {result.error}")
        for line in result.log:
            print("   ", line)
        return 1
    print(f"wall time {wall:.1f} s")
    return 0


if __name__ == "__main__":
    exit_now(main())
